"""Figures of the workspace analysis: paper fig. 4 (a) before and (b) after the mapping.

No numerics here: the functions draw arrays that :func:`teleadapt.workspace.workspace_report`
computed. Figures are built on :class:`matplotlib.figure.Figure` directly (the Agg canvas,
no pyplot state, nothing is shown) and written atomically as PNG and SVG.

Each figure has three panels in the follower's base frame (PUMA560: x forward, z up,
origin at the shoulder; the Omni's corrected frame of eq. 5 has the same axes, origin at
its own shoulder): a 3-D view, the top view (x-y) and the side view (x-z), the last two
with equal axis scales so that shapes and sizes read true. In fig. 4(b) the mapped leader
cloud is painted far to near in each view (seen from above, seen from -y), so a view shows
what faces the viewer, not a mix of front and back.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

__all__ = ["figure_before", "figure_after", "save_figure", "write_workspace_figures"]

FOLLOWER_COLOUR = "#5a6f8c"
LEADER_COLOUR = "#e07b00"
INSIDE_COLOUR = "#1a9850"
OUTSIDE_COLOUR = "#d73027"


def _panels(fig: Figure, title: str):
    fig.suptitle(title, fontsize=11)
    gs = fig.add_gridspec(1, 3, width_ratios=(1.25, 1.0, 1.0))
    ax3 = fig.add_subplot(gs[0, 0], projection="3d")
    axt = fig.add_subplot(gs[0, 1])
    axs = fig.add_subplot(gs[0, 2])
    ax3.set_xlabel("x [m]", labelpad=6)
    ax3.set_ylabel("y [m]", labelpad=6)
    ax3.set_zlabel("z [m]", labelpad=4)
    ax3.tick_params(labelsize=7)
    ax3.set_title("3-D view", fontsize=9)
    axt.set_xlabel("x [m] (forward)")
    axt.set_ylabel("y [m] (left)")
    axt.set_title("top view (x-y), seen from above", fontsize=9)
    axs.set_xlabel("x [m] (forward)")
    axs.set_ylabel("z [m] (up)")
    axs.set_title("side view (x-z), seen from -y", fontsize=9)
    for ax in (axt, axs):
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, linewidth=0.3, alpha=0.5)
    return ax3, axt, axs


def _cloud(axes, P, *, colour, label, size=1.0, alpha=0.35, zorder=1):
    ax3, axt, axs = axes
    P = np.asarray(P, float)
    if P.size == 0:
        return
    # rasterized: the clouds are pixels inside the SVG, axes and text stay vector
    kw = dict(s=size, c=colour, alpha=alpha, linewidths=0, label=label, rasterized=True)
    ax3.scatter(P[:, 0], P[:, 1], P[:, 2], depthshade=False, **kw)
    axt.scatter(P[:, 0], P[:, 1], zorder=zorder, **kw)
    axs.scatter(P[:, 0], P[:, 2], zorder=zorder, **kw)


def _cloud_by_depth(axes, P, colours, *, size=1.5, alpha=0.7, zorder=2):
    """One cloud with a colour per point, painted far to near in each 2-D view.

    Top view: seen from above, so higher points are drawn over lower ones. Side view (x
    right, z up): seen from -y, so points with smaller y are drawn over the others.
    """
    ax3, axt, axs = axes
    P = np.asarray(P, float)
    colours = np.asarray(colours)
    if P.size == 0:
        return
    kw = {"s": size, "alpha": alpha, "linewidths": 0, "rasterized": True}
    ax3.scatter(P[:, 0], P[:, 1], P[:, 2], c=colours, depthshade=False, **kw)
    order = np.argsort(P[:, 2], kind="stable")
    axt.scatter(P[order, 0], P[order, 1], c=colours[order], zorder=zorder, **kw)
    order = np.argsort(-P[:, 1], kind="stable")
    axs.scatter(P[order, 0], P[order, 2], c=colours[order], zorder=zorder, **kw)


def _equal_3d(ax3, clouds):
    P = np.concatenate([np.asarray(c, float).reshape(-1, 3) for c in clouds if np.size(c)])
    lo, hi = P.min(axis=0), P.max(axis=0)
    ax3.set_box_aspect(tuple(np.maximum(hi - lo, 1e-6)))


def _origin(axes):
    ax3, axt, axs = axes
    for ax in (axt, axs):
        ax.plot([0.0], [0.0], marker="+", color="k", markersize=8, zorder=5)
    ax3.scatter([0.0], [0.0], [0.0], marker="+", c="k", s=40)


def _legend(fig, axes, extra=()):
    handles, labels = axes[1].get_legend_handles_labels()
    for colour, label in extra:
        handles.append(Line2D([], [], linestyle="none", marker="o", markersize=1.2, color=colour))
        labels.append(label)
    leg = fig.legend(handles, labels, loc="outside lower center", ncol=max(len(labels), 1), markerscale=8,
                     frameon=False, fontsize=9)
    for h in leg.legend_handles:
        h.set_alpha(1.0)


def figure_before(leader_points, follower_points, *, leader_label: str = "leader (PHANTOM Omni)",
                  follower_label: str = "follower (PUMA560)", note: str = "") -> Figure:
    """Fig. 4(a): both Monte Carlo clouds before the mapping, in one frame.

    Parameters
    ----------
    leader_points, follower_points : (k, 3) array_like
        Clouds in their own base frames (axes aligned, origins at the shoulders), m.
    leader_label, follower_label : str
        Legend entries (volumes may be appended by the caller).
    note : str
        Second title line.
    """
    fig = Figure(figsize=(16, 6.2), layout="constrained")
    title = "Fig. 4(a): workspaces before mapping (Monte Carlo clouds; + = both shoulders, frames aligned)"
    axes = _panels(fig, title + ("\n" + note if note else ""))
    _cloud(axes, follower_points, colour=FOLLOWER_COLOUR, label=follower_label, size=1.5, alpha=0.45)
    _cloud(axes, leader_points, colour=LEADER_COLOUR, label=leader_label, size=1.5, alpha=0.6, zorder=2)
    _origin(axes)
    _equal_3d(axes[0], [leader_points, follower_points])
    _legend(fig, axes)
    return fig


def figure_after(mapped_points, follower_points, mapped_inside, *, mapping_label: str,
                 follower_label: str = "follower (PUMA560)", note: str = "") -> Figure:
    """Fig. 4(b): the follower's cloud and the mapped leader cloud, inside / outside marked.

    Parameters
    ----------
    mapped_points : (k, 3) array_like
        Leader cloud after the mapping, follower frame, m.
    follower_points : (m, 3) array_like
        Follower cloud, m.
    mapped_inside : (k,) bool array_like
        Whether each mapped point lies in the follower's workspace.
    mapping_label : str
        The mapping, for the title.
    """
    X = np.asarray(mapped_points, float)
    ok = np.asarray(mapped_inside, bool)
    fig = Figure(figsize=(16, 6.2), layout="constrained")
    title = f"Fig. 4(b): workspaces after mapping, {mapping_label}"
    axes = _panels(fig, title + ("\n" + note if note else ""))
    _cloud(axes, follower_points, colour=FOLLOWER_COLOUR, label=follower_label, size=1.5, alpha=0.45)
    frac = float(ok.mean()) if ok.size else float("nan")
    _cloud_by_depth(axes, X, np.where(ok, INSIDE_COLOUR, OUTSIDE_COLOUR))
    _origin(axes)
    _equal_3d(axes[0], [X, follower_points])
    _legend(fig, axes, extra=((INSIDE_COLOUR, f"mapped leader, inside follower workspace ({frac:.1%})"),
                              (OUTSIDE_COLOUR, f"mapped leader, outside ({1 - frac:.1%})")))
    return fig


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def save_figure(fig: Figure, stem, formats=("png", "svg"), *, dpi: int = 150) -> list[Path]:
    """Write ``stem.<format>`` for each format, atomically (temporary name, then rename)."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for fmt in formats:
        path = stem.with_name(f"{stem.name}.{fmt}")
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                fig.savefig(f, format=fmt, dpi=dpi)
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        out.append(path)
    return out


def write_workspace_figures(report, out_dir) -> list[Path]:
    """Fig. 4(a) and 4(b) of a :class:`teleadapt.workspace.WorkspaceReport`, PNG and SVG."""
    out_dir = Path(out_dir)
    m = report.mapping
    s = ", ".join(f"{x:g}" for x in m.scale)
    t = ", ".join(f"{x:.3g}" for x in m.translation)
    mapping_label = f"eq. 9 with S = diag({s}), T = ({t}) m, \u03b4 = {m.delta:.3g} rad"
    vol = report.volume_method
    note_a = (f"{report.n_points} points each; volumes ({vol}): leader {report.leader_volume_m3:.4f} m\u00b3, "
              f"follower {report.follower_volume_m3:.2f} m\u00b3, ratio 1/{1 / report.volume_ratio:.0f} "
              f"(paper: about 1/10)")
    note_b = (f"{report.mapped_inside_fraction:.1%} of mapped leader points inside the follower workspace; "
              f"{report.mapped_clear_fraction:.1%} at least {report.margin * 100:.0f} cm from its boundary")
    fa = figure_before(report.leader_points, report.follower_points,
                       leader_label=f"leader: {report.leader_name}, stylus gimbal",
                       follower_label=f"follower: {report.follower_name}, wrist centre", note=note_a)
    fb = figure_after(report.mapped_points, report.follower_points, report.mapped_inside,
                      mapping_label=mapping_label, follower_label=f"follower: {report.follower_name}, wrist centre",
                      note=note_b)
    paths = save_figure(fa, out_dir / "fig4a_workspace_before") + save_figure(fb, out_dir / "fig4b_workspace_after")
    return paths
