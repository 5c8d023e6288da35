"""Save golden traces of every embedded preset from the current loop.

    python tests/golden/make_golden.py          # rewrites tests/golden/<preset>.npz
    python tests/golden/make_golden.py paper    # rewrites tests/golden/paper-rule/<preset>.npz

The first set is the presets as they are (the robust contact rule); the second the same presets
with ``contact_rule = "paper"``, the loop before issue 12's rule became the default (those files
were saved before the change and are the regression test of the paper rule).

Each file holds, per recorded signal, every ``STRIDE``-th row of the full-rate trace and
full-rate column statistics (sum, sum of squares, min, max over the whole run, NaN-aware), so a
one-tick difference anywhere in the run shows up although only a subsample is stored.
Regenerate only for a deliberate change of results, written in docs/deviations.md.

Each file also records the environment that wrote it (:func:`environment`: the CPU numba
compiles for and the numeric libraries' versions). The loop's arithmetic is the same
everywhere, but the machine code is not: on another CPU or library version the traces differ
by rounding that the closed loop carries on (measured 2026-12-21: up to 8.3e-6 of a signal's
scale, B^ of paper-ideal-object2, between the files' writer and an AMD EPYC ``znver3`` host
with numba 0.68.1, numpy 2.4.6, scipy 1.17.1). ``tests/test_golden.py`` holds the writer's
environment to 1e-9 and any other to ``RTOL_OTHER_ENV``.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

STRIDE = 20


def environment() -> str:
    """The CPU numba compiles for (name and a digest of its features) and the versions of
    numba, llvmlite, numpy and scipy, as one string."""
    import hashlib

    import llvmlite
    import llvmlite.binding as llb
    import numba
    import scipy

    feats = hashlib.sha1(llb.get_host_cpu_features().flatten().encode()).hexdigest()[:12]
    return (f"cpu={llb.get_host_cpu_name()}:{feats} numba={numba.__version__} llvmlite={llvmlite.__version__} "
            f"numpy={np.__version__} scipy={scipy.__version__}")
HERE = Path(__file__).resolve().parent
#: golden set -> (folder, scenario override)
SETS = {"robust": (HERE, {}), "paper": (HERE / "paper-rule", {"contact_rule": "paper"})}


def column_stats(x2: np.ndarray) -> np.ndarray:
    """(5, columns): NaN-aware sum, sum of squares, min, max, and the count of NaNs."""
    fin = np.isfinite(x2)
    z = np.where(fin, x2, 0.0)
    lo = np.where(fin, x2, np.inf).min(0)
    hi = np.where(fin, x2, -np.inf).max(0)
    return np.stack([z.sum(0), (z * z).sum(0), lo, hi, np.isnan(x2).sum(0).astype(float)])


def summarize(trace) -> dict[str, np.ndarray]:
    out = {}
    for name in trace.names():
        x = np.asarray(trace[name], float)
        x2 = x.reshape(x.shape[0], -1)
        out[f"rows/{name}"] = x2[::STRIDE]
        out[f"stat/{name}"] = column_stats(x2)
    return out


def main(which: str = "robust") -> None:
    from teleadapt.scenario import list_presets, load_scenario
    from teleadapt.sim import simulate

    folder, override = SETS[which]

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    for name in list_presets():
        tr = simulate(load_scenario(name).override(override))
        data = summarize(tr)
        data["meta/commit"] = np.array(commit)
        data["meta/environment"] = np.array(environment())
        data["meta/ticks"] = np.array(tr.meta["ticks"])
        np.savez_compressed(folder / f"{name}.npz", **data)
        print(name, tr.meta["ticks"], "ticks", file=sys.stderr)


if __name__ == "__main__":
    main(*(sys.argv[1:2] or ["robust"]))
