"""Stability maps of the channel sweep (sweeps/channel-delay.toml) for docs/channel.md.

    python sweeps/channel_maps.py SWEEP_DIR [OUT_DIR]     # OUT_DIR default docs/img
    python sweeps/channel_maps.py --by KEY SWEEP_DIR      # table only, one row per grid and KEY value
                                                          # (sweeps/channel-layer.toml, channel-ratio.toml)

Per grid (delay against one key) one PNG with four panels: the largest force (max of |F_e|
and |F_h|, log colour) with the layer off and on, a cross where the variant is unstable;
and, with the layer on, what it costs against the same point without delay and without the
layer (no price where that point is itself unstable): the shift between follower and the
operator's own leader in contact, and the steady force error. Unstable: not run to the end with finite values, or a force above F_LIMIT.
Prints a summary table (markdown) for the docs.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from teleadapt.sweep import read_results  # noqa: E402

F_LIMIT = 20.0  # N: ten times the operator's largest push (2 N)
ENERGY_TOL = 1e-6  # J
KEYS = {"objects.0.stiffness": ("object stiffness, N/m", "stiffness"), "leader.gains.kp": ("leader K_p, 1/s^2", "kp"),
        "operator.kh": ("hand stiffness K_h, N/m", "kh")}


def _f(r, k):
    v = r.get(k)
    return float(v) if v is not None and not (isinstance(v, float) and math.isnan(v)) else math.nan


def unstable(r) -> bool:
    if r["status"] != "ok":
        return True
    fmax = max(_f(r, "F_e_max_N"), _f(r, "F_h_max_N"))
    return not (fmax <= F_LIMIT)


def _least(rs) -> str:
    v = [_f(r, "energy_min_J") for r in rs]
    v = [x for x in v if math.isfinite(x)]
    return f"{min(v):.2g}" if v else "-"


def _order(x: str):
    try:
        return (0, float(x), "")
    except ValueError:
        return (1, 0.0, x)


def by_table(key: str, d: Path) -> None:
    """One row per grid (its second axis) and value of ``key``: unstable, ledger, worst force."""
    rows = read_results(d)
    print(f"| axis | {key} | variants | unstable | energy_min_J < -1e-6 | least energy_min_J, J | worst max force, N | "
          "free-space RMS, mm (median / max) | shift in contact, mm (median) | steady force error, % (median) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for gi in sorted({r["grid"] for r in rows}):
        grp = [r for r in rows if r["grid"] == gi]
        axis = next((k for k in KEYS if len({str(r.get(k)) for r in grp}) > 1), "-")  # the grid's varied key
        if len({str(r[key]) for r in grp}) < 2:
            continue  # a grid that does not vary ``key``
        for val in sorted({str(r[key]) for r in grp}, key=_order):
            rs = [r for r in grp if str(r[key]) == val]
            un = sum(unstable(r) for r in rs)
            neg = sum(not (_f(r, "energy_min_J") >= -ENERGY_TOL) for r in rs)
            worst = max(max(_f(r, "F_e_max_N"), _f(r, "F_h_max_N")) for r in rs)
            e = np.array([_f(r, "position_error_free_rms_m") * 1e3 for r in rs])
            e = e[np.isfinite(e)]
            rms = f"{np.median(e):.2g} / {e.max():.2g}" if e.size else "-"
            med = {}
            for metric, scale in (("leader_follower_shift_contact_m", 1e3), ("force_error_steady_rel", 100.0)):
                v = np.array([_f(r, metric) * scale for r in rs])
                v = v[np.isfinite(v)]
                med[metric] = f"{np.median(v):.3g}" if v.size else "-"
            print(f"| {axis} | {val} | {len(rs)} | {un} | {neg} | {_least(rs)} | {worst:.3g} | {rms} | "
                  f"{med['leader_follower_shift_contact_m']} | {med['force_error_steady_rel']} |")


def main():
    if sys.argv[1] == "--by":
        by_table(sys.argv[2], Path(sys.argv[3]))
        return
    d = Path(sys.argv[1])
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).resolve().parents[1] / "docs" / "img"
    rows = read_results(d)
    lines = ["| axis | layer | variants | unstable | energy_min_J < -1e-6 | least energy_min_J, J | worst max force, N | "
             "shift price, mm (median / max) | force error price, % (median / max) |",
             "|---|---|---|---|---|---|---|---|---|"]
    grids = sorted({r["grid"] for r in rows})  # the spec's groups, in its order: stiffness, kp, kh
    for gi, (key, (label, short)) in zip(grids, KEYS.items()):
        grp = [r for r in rows if r["grid"] == gi]
        if not grp:
            continue
        delays = sorted({float(r["channel.delay_s"]) for r in grp})
        ys = sorted({float(r[key]) for r in grp})
        cell = {(float(r["channel.delay_s"]), float(r[key]), r["channel.passivity"]): r for r in grp}
        fig, axs = plt.subplots(1, 4, figsize=(17, 3.9), constrained_layout=True)
        for ax, pc in zip(axs[:2], ("off", "tdpa")):
            M = np.full((len(ys), len(delays)), np.nan)
            for i, y in enumerate(ys):
                for j, dl in enumerate(delays):
                    r = cell.get((dl, y, pc))
                    if r is not None:
                        M[i, j] = max(_f(r, "F_e_max_N"), _f(r, "F_h_max_N"))
                        if unstable(r):
                            ax.text(j, i, "×", ha="center", va="center", color="w", fontsize=14)
            im = ax.imshow(np.log10(np.clip(M, 1e-3, None)), origin="lower", aspect="auto", cmap="viridis",
                           vmin=0, vmax=3)
            ax.set_title(f"largest force, layer {pc} (× unstable)")
            fig.colorbar(im, ax=ax, label="log10 N")
        for ax, (metric, scale, title) in zip(axs[2:], (("leader_follower_shift_contact_undelayed_m", 1e3, "shift price, mm"),
                                                         ("force_error_steady_rel", 100.0, "force error price, %"))):
            M = np.full((len(ys), len(delays)), np.nan)
            for i, y in enumerate(ys):
                r0 = cell.get((0.0, y, "off"))
                for j, dl in enumerate(delays):
                    r = cell.get((dl, y, "tdpa"))
                    if r is not None and r0 is not None and not unstable(r) and not unstable(r0):
                        M[i, j] = (_f(r, metric) - _f(r0, metric)) * scale
            im = ax.imshow(M, origin="lower", aspect="auto", cmap="magma")
            for i in range(len(ys)):
                for j in range(len(delays)):
                    if np.isnan(M[i, j]):
                        ax.text(j, i, "-", ha="center", va="center", color="grey")
            ax.set_title(f"layer on: {title}")
            fig.colorbar(im, ax=ax)
        for ax in axs:
            ax.set_xticks(range(len(delays)), [f"{2e3 * x:g}" for x in delays])
            ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
            ax.set_xlabel("round-trip delay, ms")
            ax.set_ylabel(label)
        fig.suptitle(f"paper-ideal-object1, 7 s: round-trip delay against {label}")
        p = out / f"channel-map-{short}.png"
        fig.savefig(p.with_suffix(".tmp.png"), dpi=90)
        p.with_suffix(".tmp.png").replace(p)
        plt.close(fig)
        for pc in ("off", "tdpa"):
            rs = [r for r in grp if r["channel.passivity"] == pc]
            un = sum(unstable(r) for r in rs)
            neg = sum(not (_f(r, "energy_min_J") >= -ENERGY_TOL) for r in rs)
            worst = max(max(_f(r, "F_e_max_N"), _f(r, "F_h_max_N")) for r in rs)
            pr = {}
            for metric, scale in (("leader_follower_shift_contact_undelayed_m", 1e3), ("force_error_steady_rel", 100.0)):
                v = []
                for r in rs:
                    r0 = cell.get((0.0, float(r[key]), "off"))
                    if not unstable(r) and r0 is not None and not unstable(r0):
                        v.append((_f(r, metric) - _f(r0, metric)) * scale)
                v = np.array(v)
                v = v[np.isfinite(v)]
                pr[metric] = f"{np.median(v):.2g} / {v.max():.2g}" if v.size else "-"
            lines.append(f"| {key} | {pc} | {len(rs)} | {un} | {neg} | {_least(rs)} | {worst:.3g} | "
                         f"{pr['leader_follower_shift_contact_undelayed_m']} | {pr['force_error_steady_rel']} |")
        print("wrote", p)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
