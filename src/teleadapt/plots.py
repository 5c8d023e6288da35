"""Figures from traces (no numerics beyond selecting what to draw).

Each function takes :class:`~teleadapt.trace.Trace` objects and returns a matplotlib Figure
(built on :class:`matplotlib.figure.Figure`, no pyplot state, nothing shown);
:func:`save_figure` writes PNG and SVG atomically. The layouts follow the paper:

* fig. 8 (a)-(e), one figure per panel for one run (:func:`fig8_panels`);
* fig. 9, one figure per subset (A, B, C) with the paper's three panels, (a) tracking,
  (b) applied force, (c) trajectory errors, plus the force error and the leader-follower
  shift that the subsets are about, each drawn over the ideal run in grey
  (:func:`fig9_subset`).

Colours: mapped leader blue, follower red (dashed where it lies on the leader), modified
(admittance) trajectory green, the ideal run for comparison grey; contact phases shaded.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from teleadapt.metrics import SETTLE_S, contact_mask, phases, pushed_object
from teleadapt.trace import Trace, atomic_write_bytes

__all__ = [
    "fig8_tracking",
    "fig8_force",
    "fig8_position_errors",
    "fig8_force_error",
    "fig8_impedance",
    "fig8_panels",
    "fig9_subset",
    "save_figure",
]

AXES = "xyz"
C_LEADER = "#1f77b4"
C_FOLLOWER = "#d62728"
C_ADM = "#2ca02c"
C_TARGET = "#7f7f7f"
C_IDEAL = "#9a9a9a"
C_CONTACT = "#f2e6c9"
C_STARTUP = "#e4e4e4"
STARTUP_LABEL = "start-up: the robots start apart (not counted in the metrics)"
PAD_S = 0.5  # contact-window panels show this much before and after contact


def _figure(nrows: int, ncols: int = 1, *, figsize, sharex=True) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=figsize, layout="constrained")
    axs = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axs


def _shade_contact(ax, trace: Trace, axis: int | None = None, label: bool = False):
    """Shade the contact phases: one artist of rectangles, however often the contact switches."""
    t = trace.t
    mask = contact_mask(trace, axis)
    if not mask.any():
        return
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    # a phase reaches to the sample after its last, so that one-tick phases stay visible
    spans = [(float(t[i0]), float(t[i1 - 1] - t[i0]) + dt) for i0, i1 in phases(mask)]
    ax.broken_barh(spans, (0, 1), transform=ax.get_xaxis_transform(), color=C_CONTACT, alpha=0.6, lw=0,
                   zorder=0, label="in contact" if label else None)


def _shade_startup(ax, trace: Trace, label: bool = False):
    """Shade the first SETTLE_S seconds, where the follower runs to the leader's posture."""
    t0 = float(trace.t[0])
    ax.axvspan(t0, t0 + SETTLE_S, color=C_STARTUP, alpha=0.7, lw=0, zorder=0, label=STARTUP_LABEL if label else None)


def _contact_window(trace: Trace, axis: int | None = None) -> tuple[float, float]:
    """Time window of the contact phases plus PAD_S either side (the whole run if no contact)."""
    t = trace.t
    mask = contact_mask(trace, axis)
    if not mask.any():
        return float(t[0]), float(t[-1])
    return max(float(t[mask].min()) - PAD_S, float(t[0])), min(float(t[mask].max()) + PAD_S, float(t[-1]))


def _win(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Samples inside ``[t0, t1]``: panels draw only what they show, so autoscaling fits it."""
    return (t >= t0) & (t <= t1)


def _title(trace: Trace, what: str) -> str:
    return f"{what} — {trace.scenario.get('name', '')}"


def _pushed(trace: Trace):
    obj = pushed_object(trace)
    if obj is None:
        return 0, 1.0, "x"
    return obj["axis_index"], float(obj["normal"]), obj["axis"]


def _legend_below(fig: Figure, axs, ncol: int = 4):
    """One legend below the panels, collecting every labelled artist once."""
    handles, labels = [], []
    for ax in np.ravel(axs):
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="outside lower center", ncol=min(ncol, len(labels)), fontsize=8, frameon=False)


# ------------------------------------------------------------------------------ fig. 8


def fig8_tracking(trace: Trace) -> Figure:
    """Fig. 8 (a): mapped leader, follower and admittance ('modified') trajectory per axis."""
    t = trace.t
    fig, axs = _figure(3, figsize=(8, 7.4))
    axs = axs[:, 0]
    obj = pushed_object(trace)
    for i, ax in enumerate(axs):
        _shade_startup(ax, trace, label=(i == 0))
        _shade_contact(ax, trace, None, label=(i == 0))
        ax.plot(t, trace["X_m"][:, i], color=C_LEADER, lw=1.4, label="leader (mapped by eq. 9)")
        ax.plot(t, trace["X_f"][:, i], color=C_FOLLOWER, lw=1.4, ls="--", label="follower")
        if np.isfinite(trace["X_adm"][:, i]).any():
            ax.plot(t, trace["X_adm"][:, i], color=C_ADM, lw=1.0, label="modified (admittance) trajectory")
        if obj is not None and obj["axis_index"] == i:
            ax.axhline(obj["rest"], color="k", lw=0.8, ls=":", label=f"{obj['name']} surface")
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("time [s]")
    _legend_below(fig, axs, ncol=3)
    fig.suptitle(_title(trace, "(a) tracking: leader, follower and modified trajectories"))
    return fig


def fig8_force(trace: Trace) -> Figure:
    """Fig. 8 (b): operator force against environment force along the pushed axis."""
    a, n, name = _pushed(trace)
    t = trace.t
    fig, axs = _figure(1, figsize=(8, 3.8))
    ax = axs[0, 0]
    _shade_startup(ax, trace, label=True)
    _shade_contact(ax, trace, a, label=True)
    ax.plot(t, n * trace["F_hf"][:, a], color=C_LEADER, lw=1.4, label="operator $F_h$ (forwarded)")
    ax.plot(t, n * trace["F_e"][:, a], color=C_FOLLOWER, lw=1.4, ls="--", label="environment $F_e$")
    fs = trace["F_star"]
    if np.isfinite(fs).any():
        ax.plot(t, fs, color=C_TARGET, lw=0.9, ls=":", label="operator's target force")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"force along the {name} normal [N]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(_title(trace, f"(b) applied force along {name}"))
    return fig


def fig8_position_errors(trace: Trace) -> Figure:
    """Fig. 8 (c): follower error against its own reference per axis, during contact."""
    t = trace.t
    e = trace["X_r"] - trace["X_f"]
    t0, t1 = _contact_window(trace)
    w = _win(t, t0, t1)
    fig, axs = _figure(3, figsize=(8, 6.4))
    axs = axs[:, 0]
    for i, ax in enumerate(axs):
        _shade_contact(ax, trace, None, label=(i == 0))
        ax.plot(t[w], 1e3 * e[w, i], color=C_FOLLOWER, lw=1.0,
                label="reference $X_r$ $-$ follower $X_f$ (reference: mapped leader on free axes, "
                      "modified trajectory in contact)")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlim(t0, t1)
        ax.set_ylabel(f"$e_{AXES[i]}$ [mm]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("time [s]")
    _legend_below(fig, axs, ncol=1)
    fig.suptitle(_title(trace, "(c) trajectory errors during the interaction"))
    return fig


def fig8_force_error(trace: Trace) -> Figure:
    """Fig. 8 (d): force error ``F_h - F_e`` along the pushed axis during contact."""
    a, n, name = _pushed(trace)
    t = trace.t
    mask = contact_mask(trace, a)
    err = n * (trace["F_hf"][:, a] - trace["F_e"][:, a])
    t0, t1 = _contact_window(trace, a)
    fig, axs = _figure(1, figsize=(8, 3.4))
    ax = axs[0, 0]
    _shade_contact(ax, trace, a, label=True)
    ax.plot(t, np.where(mask, err, np.nan), color=C_FOLLOWER, lw=1.0, label="$F_h - F_e$ (in contact)")
    ax.set_xlim(t0, t1)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force error [N]")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(_title(trace, f"(d) force error along {name}"))
    return fig


def fig8_impedance(trace: Trace) -> Figure:
    """Fig. 8 (e): real against estimated stiffness, damping and rest position."""
    a, _, name = _pushed(trace)
    obj = pushed_object(trace)
    t = trace.t
    fig, axs = _figure(3, figsize=(8, 6.8))
    axs = axs[:, 0]
    rows = (("K_hat", "stiffness", "N/m", "stiffness"), ("B_hat", "damping", "N s/m", "damping"),
            ("xe_hat", "rest position", "m", "rest"))
    for ax, (sig, label, unit, key) in zip(axs, rows):
        _shade_contact(ax, trace, a, label=(sig == "K_hat"))
        est = trace[sig][:, a]
        if key == "rest":  # x_e = -theta_3 / K is defined once K has been estimated
            est = np.where(trace["K_hat"][:, a] > 0, est, np.nan)
        used = "K_used" if sig == "K_hat" else ("B_used" if sig == "B_hat" else None)
        if used is not None and used in trace and np.isfinite(trace[used][:, a]).any():
            # wide and light under the estimate: where they coincide both stay visible
            ax.plot(t, trace[used][:, a], color=C_ADM, lw=3.5, alpha=0.45, solid_capstyle="butt",
                    label="handed to the admittance model (in contact)")
        ax.plot(t, est, color=C_FOLLOWER, lw=1.1,
                label="estimated (WRLS, eq. 42-48; rest position once $\\hat{K} > 0$)")
        if obj is not None:
            ax.axhline(obj[key], color="k", lw=1.0, ls="--", label="real (eq. 49-51)")
            if key == "rest":
                lo, hi = obj[key] - 0.01, obj[key] + 0.01
            else:
                top = max(1.5 * obj[key], 1.0)
                lo, hi = -0.05 * top, 1.05 * top
            ax.set_ylim(lo, hi)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
    axs[-1].set_xlabel("time [s]")
    _legend_below(fig, axs, ncol=2)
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


# ------------------------------------------------------------------------------ fig. 9


def fig9_subset(trace: Trace, ideal: Trace | None = None, *, title: str = "") -> Figure:
    """One subset of fig. 9: the perturbed run ``trace`` against the ideal run ``ideal``.

    Columns: (a) tracking per axis (mapped leader, follower, modified trajectory); (b)
    applied force, with the force error in contact and the leader-follower shift
    ``|X_m - X_f|`` below it (the subsets' subject: B loses the force, C the leader); (c)
    trajectory errors per axis, reference minus follower. The ideal run is drawn in grey in every panel
    but the tracking of the leader. Errors are drawn from ``SETTLE_S`` (the robots start apart).
    """
    a, n, name = _pushed(trace)
    obj = pushed_object(trace)
    t = trace.t
    fig = Figure(figsize=(16, 9.6), layout="constrained")
    gs = fig.add_gridspec(3, 3)
    ax_a = [fig.add_subplot(gs[i, 0]) for i in range(3)]
    ax_c = [fig.add_subplot(gs[i, 2], sharex=ax_a[0]) for i in range(3)]
    ax_b, ax_fe, ax_sh = (fig.add_subplot(gs[i, 1], sharex=ax_a[0]) for i in range(3))
    for ax in ax_a[1:]:
        ax.sharex(ax_a[0])
    after = t >= t[0] + SETTLE_S
    ti = ideal.t if ideal is not None else None
    after_i = (ti >= ti[0] + SETTLE_S) if ideal is not None else None
    # (a) tracking
    for ax in (*ax_a, *ax_c, ax_b, ax_sh):
        _shade_startup(ax, trace)
    for i, ax in enumerate(ax_a):
        _shade_contact(ax, trace, None, label=(i == 0))
        if ideal is not None:
            ax.plot(ti, ideal["X_f"][:, i], color=C_IDEAL, lw=2.4, alpha=0.6, label="ideal run (fig. 8): follower")
        ax.plot(t, trace["X_m"][:, i], color=C_LEADER, lw=1.3, label="leader (mapped by eq. 9)")
        ax.plot(t, trace["X_f"][:, i], color=C_FOLLOWER, lw=1.3, ls="--", label="follower")
        if np.isfinite(trace["X_adm"][:, i]).any():
            ax.plot(t, trace["X_adm"][:, i], color=C_ADM, lw=1.0, label="modified (admittance) trajectory")
        if obj is not None and obj["axis_index"] == i:
            ax.axhline(obj["rest"], color="k", lw=0.8, ls=":", label=f"{obj['name']} surface")
        ax.set_ylabel(f"{AXES[i]} [m]")
        ax.grid(alpha=0.3)
    ax_a[0].set_title("(a) tracking trajectories", fontsize=10)
    ax_a[-1].set_xlabel("time [s]")
    # (c) trajectory errors
    e = trace["X_r"] - trace["X_f"]
    for i, ax in enumerate(ax_c):
        _shade_contact(ax, trace, None)
        if ideal is not None:
            ei = ideal["X_r"] - ideal["X_f"]
            ax.plot(ti[after_i], 1e3 * ei[after_i, i], color=C_IDEAL, lw=2.0, alpha=0.7)
        ax.plot(t[after], 1e3 * e[after, i], color=C_FOLLOWER, lw=1.0, label="reference $X_r$ $-$ follower $X_f$")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(f"$e_{AXES[i]}$ [mm]")
        ax.grid(alpha=0.3)
    ax_c[0].set_title("(c) trajectory errors (follower against its reference)", fontsize=10)
    ax_c[-1].set_xlabel("time [s]")
    # (b) applied force
    _shade_contact(ax_b, trace, a)
    if ideal is not None:
        ax_b.plot(ti, n * ideal["F_e"][:, a], color=C_IDEAL, lw=2.4, alpha=0.6)
    ax_b.plot(t, n * trace["F_hf"][:, a], color=C_LEADER, lw=1.3, label="operator $F_h$ (forwarded)")
    ax_b.plot(t, n * trace["F_e"][:, a], color=C_FOLLOWER, lw=1.3, ls="--", label="environment $F_e$")
    ax_b.set_ylabel(f"force along the {name} normal [N]")
    ax_b.set_title(f"(b) applied force along {name}", fontsize=10)
    ax_b.grid(alpha=0.3)
    # force error in contact
    mask = contact_mask(trace, a)
    _shade_contact(ax_fe, trace, a)
    if ideal is not None:
        mi = contact_mask(ideal, a)
        ax_fe.plot(ti, np.where(mi, n * (ideal["F_hf"][:, a] - ideal["F_e"][:, a]), np.nan), color=C_IDEAL,
                   lw=2.0, alpha=0.7)
    ax_fe.plot(t, np.where(mask, n * (trace["F_hf"][:, a] - trace["F_e"][:, a]), np.nan), color=C_FOLLOWER, lw=1.0,
               label="$F_h - F_e$ (in contact)")
    ax_fe.axhline(0, color="k", lw=0.5)
    ax_fe.set_ylabel("force error [N]")
    ax_fe.set_title("force error in contact", fontsize=10)
    ax_fe.grid(alpha=0.3)
    # leader-follower shift
    _shade_contact(ax_sh, trace, None)
    if ideal is not None:
        ax_sh.plot(ti[after_i], 1e3 * np.linalg.norm(ideal["X_m"] - ideal["X_f"], axis=1)[after_i], color=C_IDEAL,
                   lw=2.0, alpha=0.7)
    ax_sh.plot(t[after], 1e3 * np.linalg.norm(trace["X_m"] - trace["X_f"], axis=1)[after], color=C_LEADER, lw=1.0,
               label="shift $|X_m - X_f|$")
    ax_sh.set_ylabel("leader-follower shift [mm]")
    ax_sh.set_title("shift between the mapped leader and the follower", fontsize=10)
    ax_sh.set_xlabel("time [s]")
    ax_sh.grid(alpha=0.3)
    # one legend for the figure
    handles = [Patch(color=C_CONTACT, alpha=0.6, label="in contact"),
               Patch(color=C_STARTUP, alpha=0.7, label=STARTUP_LABEL),
               Line2D([], [], color=C_LEADER, lw=1.3, label="leader (mapped by eq. 9) / operator force / shift"),
               Line2D([], [], color=C_FOLLOWER, lw=1.3, ls="--", label="follower / environment force"),
               Line2D([], [], color=C_FOLLOWER, lw=1.0, label="error of this run"),
               Line2D([], [], color=C_ADM, lw=1.0, label="modified (admittance) trajectory")]
    if obj is not None:
        handles.append(Line2D([], [], color="k", lw=0.8, ls=":", label=f"{obj['name']} surface"))
    if ideal is not None:
        handles.append(Line2D([], [], color=C_IDEAL, lw=2.4, alpha=0.6,
                              label=f"ideal run ({ideal.scenario.get('name', 'fig. 8')}), same quantity"))
    fig.legend(handles=handles, loc="outside lower center", ncol=4, fontsize=8.5, frameon=False)
    fig.suptitle(title or _title(trace, "fig. 9"), fontsize=12)
    return fig


# ------------------------------------------------------------------------------ output


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_figure(fig: Figure, path, formats=("png", "svg"), dpi: int = 130) -> list[Path]:
    """Write ``fig`` as ``path.<fmt>`` for each format, atomically, readable as the umask allows."""
    path = Path(path)
    if path.suffix.lower() in (".png", ".svg", ".pdf"):
        path = path.with_suffix("")
    out = []
    engine = fig.get_layout_engine()
    try:
        for i, fmt in enumerate(formats):
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=dpi)
            p = atomic_write_bytes(path.with_name(f"{path.name}.{fmt}"), buf.getvalue())
            os.chmod(p, 0o666 & ~_umask())
            out.append(p)
            if i == 0 and engine is not None:
                # the layout (in figure fractions) does not depend on the format: solve it once
                fig.set_layout_engine("none")
    finally:
        if engine is not None:
            fig.set_layout_engine(engine)
    # a pyplot figure (older callers) is released from pyplot's registry
    if getattr(fig, "number", None) is not None:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return out
