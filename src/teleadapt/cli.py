"""The ``teleadapt`` command line: thin wrappers over the library."""

from __future__ import annotations

import typer
from rich.console import Console

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Reproduce and explore the online-admittance teleoperation paper (Omni -> PUMA560).",
)
console = Console()


@app.callback()
def _root() -> None:
    """Reproduce and explore the online-admittance teleoperation paper (Omni -> PUMA560)."""


@app.command()
def models() -> None:
    """Print both robots' models (DH tables, masses, joint ranges)."""
    import numpy as np

    from teleadapt.robots import omni, puma560

    for arm in (omni(), puma560().locked(3)):
        console.print(arm.describe(), markup=False, highlight=False)
        q0 = arm.qlim.mean(axis=1)
        console.print(f"  flange at mid-range q = {np.round(q0, 3)}: {np.round(arm.fkine(q0), 4)} m")
        console.print()


def main() -> None:  # pragma: no cover - console entry
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
