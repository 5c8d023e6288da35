"""Figures from traces (no numerics beyond selecting what to draw).

Each function takes a :class:`~teleadapt.trace.Trace` and returns a matplotlib Figure;
:func:`save_figure` writes PNG and SVG atomically. The layouts follow the paper: fig. 8
(a)-(e) for one run, fig. 9 subsets as the same panels for perturbed runs.
"""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from teleadapt.metrics import contact_mask, pushed_object  # noqa: E402
from teleadapt.trace import Trace, atomic_write_bytes  # noqa: E402

__all__ = [
    "fig8_tracking",
    "fig8_force",
    "fig8_position_errors",
    "fig8_force_error",
    "fig8_impedance",
    "fig8_panels",
    "save_figure",
]

AXES = "xyz"
C_LEADER = "#1f77b4"
C_FOLLOWER = "#d62728"
C_ADM = "#2ca02c"
C_TARGET = "#7f7f7f"


def _shade_contact(ax, trace: Trace, axis: int | None = None, label: bool = False):
    t = trace.t
    mask = contact_mask(trace, axis)
    if not mask.any():
        return
    m = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(m)
    first = True
    for i0, i1 in zip(np.where(d == 1)[0], np.where(d == -1)[0]):
        ax.axvspan(t[i0], t[i1 - 1], color="#f2e6c9", alpha=0.6, lw=0,
                   label="in contact" if (label and first) else None)
        first = False


def _title(trace: Trace, what: str) -> str:
    return f"{what} — {trace.scenario.get('name', '')}"


def fig8_tracking(trace: Trace):
    """Fig. 8 (a): mapped leader, follower and admittance ('modified') trajectory per axis."""
    t = trace.t
    fig, axs = plt.subplots(3, 1, figsize=(8, 7), sharex=True, constrained_layout=True)
    for i, ax in enumerate(axs):
        _shade_contact(ax, trace, None, label=(i == 0))
        ax.plot(t, trace["X_m"][:, i], color=C_LEADER, lw=1.4, label="leader (mapped, eq. 9)")
        ax.plot(t, trace["X_f"][:, i], color=C_FOLLOWER, lw=1.4, ls="--", label="follower")
        if np.isfinite(trace["X_adm"][:, i]).any():
            ax.plot(t, trace["X_adm"][:, i], color=C_ADM, lw=1.0, label="modified (admittance)")
        obj = pushed_object(trace)
        if obj is not None and obj["axis_index"] == i:
            ax.axhline(obj["rest"], color="k", lw=0.8, ls=":", label=f"{obj['name']} surface")
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best", fontsize=8, ncol=2)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(_title(trace, "(a) tracking: leader, follower and modified trajectories"))
    return fig


def _pushed(trace: Trace):
    obj = pushed_object(trace)
    if obj is None:
        return 0, 1.0, "x"
    return obj["axis_index"], float(obj["normal"]), obj["axis"]


def fig8_force(trace: Trace):
    """Fig. 8 (b): operator force against environment force along the pushed axis."""
    a, n, name = _pushed(trace)
    t = trace.t
    fig, ax = plt.subplots(figsize=(8, 3.6), constrained_layout=True)
    _shade_contact(ax, trace, a, label=True)
    ax.plot(t, n * trace["F_hf"][:, a], color=C_LEADER, lw=1.4, label="operator $F_h$ (forwarded)")
    ax.plot(t, n * trace["F_e"][:, a], color=C_FOLLOWER, lw=1.4, ls="--", label="environment $F_e$")
    fs = trace["F_star"]
    if np.isfinite(fs).any():
        ax.plot(t, fs, color=C_TARGET, lw=0.9, ls=":", label="operator's target force")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"force along the {name} normal [N]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(_title(trace, f"(b) applied force along {name}"))
    return fig


def fig8_position_errors(trace: Trace):
    """Fig. 8 (c): follower error against its own reference per axis, during contact."""
    t = trace.t
    e = trace["X_r"] - trace["X_f"]
    fig, axs = plt.subplots(3, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    mask = contact_mask(trace)
    for i, ax in enumerate(axs):
        _shade_contact(ax, trace, None, label=(i == 0))
        ax.plot(t, 1e3 * e[:, i], color=C_FOLLOWER, lw=1.0, label="reference $-$ follower")
        if mask.any():
            ax.set_xlim(t[mask].min() - 0.5, t[mask].max() + 0.5)
        ax.set_ylabel(f"$e_{AXES[i]}$ [mm]")
        ax.grid(alpha=0.3)
    axs[0].legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(_title(trace, "(c) trajectory errors during the interaction"))
    return fig


def fig8_force_error(trace: Trace):
    """Fig. 8 (d): force error ``F_h - F_e`` along the pushed axis during contact."""
    a, n, name = _pushed(trace)
    t = trace.t
    mask = contact_mask(trace, a)
    err = n * (trace["F_hf"][:, a] - trace["F_e"][:, a])
    fig, ax = plt.subplots(figsize=(8, 3.2), constrained_layout=True)
    _shade_contact(ax, trace, a, label=True)
    ax.plot(t, np.where(mask, err, np.nan), color=C_FOLLOWER, lw=1.0, label="$F_h - F_e$")
    if mask.any():
        ax.set_xlim(t[mask].min() - 0.5, t[mask].max() + 0.5)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force error [N]")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(_title(trace, f"(d) force error along {name}"))
    return fig


def fig8_impedance(trace: Trace):
    """Fig. 8 (e): real against estimated stiffness, damping and rest position."""
    a, n, name = _pushed(trace)
    obj = pushed_object(trace)
    t = trace.t
    fig, axs = plt.subplots(3, 1, figsize=(8, 6.5), sharex=True, constrained_layout=True)
    rows = (("K_hat", "stiffness", "N/m", "stiffness"), ("B_hat", "damping", "N s/m", "damping"),
            ("xe_hat", "rest position", "m", "rest"))
    for ax, (sig, label, unit, key) in zip(axs, rows):
        _shade_contact(ax, trace, a, label=(sig == "K_hat"))
        est = trace[sig][:, a]
        ax.plot(t, est, color=C_FOLLOWER, lw=1.2, label=f"estimated {label}")
        used = "K_used" if sig == "K_hat" else ("B_used" if sig == "B_hat" else None)
        if used is not None and np.isfinite(trace[used][:, a]).any():
            ax.plot(t, trace[used][:, a], color=C_ADM, lw=1.0, ls="-.", label="handed to the admittance")
        if obj is not None:
            ax.axhline(obj[key], color="k", lw=1.0, ls="--", label=f"real {label}")
            lo, hi = sorted([0.0, 1.5 * obj[key]]) if key != "rest" else (obj[key] - 0.01, obj[key] + 0.01)
            if hi > lo:
                ax.set_ylim(lo - 0.05 * abs(hi - lo) - (1 if key == "damping" and obj[key] == 0 else 0),
                            hi + 0.05 * abs(hi - lo) + (1 if key == "damping" and obj[key] == 0 else 0))
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axs[-1].set_xlabel("time [s]")
    fig.suptitle(_title(trace, f"(e) real against estimated impedance along {name}"))
    return fig


def fig8_panels(trace: Trace) -> dict:
    """All five fig. 8 panels: ``{"a": fig, ..., "e": fig}``."""
    return {
        "a": fig8_tracking(trace),
        "b": fig8_force(trace),
        "c": fig8_position_errors(trace),
        "d": fig8_force_error(trace),
        "e": fig8_impedance(trace),
    }


def save_figure(fig, path, formats=("png", "svg"), dpi: int = 130) -> list[Path]:
    """Write ``fig`` as ``path.<fmt>`` for each format (atomically) and close it."""
    path = Path(path)
    out = []
    for fmt in formats:
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=dpi)
        out.append(atomic_write_bytes(path.with_suffix(f".{fmt}"), buf.getvalue()))
    plt.close(fig)
    return out
