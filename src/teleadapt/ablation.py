"""Compensator variants on the perturbed preset (issue 5): which reading of eq. 19-25 works.

``python -m teleadapt.ablation`` prints the tables of ``docs/compensator.md`` (markdown).
Each variant is the preset ``paper-perturbed-both`` with one compensator option changed;
the reference levels are the same preset without compensators (``paper-perturbed-none``)
and the ideal case.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from teleadapt.metrics import compute_metrics, free_mask
from teleadapt.scenario import load_scenario
from teleadapt.sim import simulate
from teleadapt.trace import Trace

__all__ = ["FOLLOWER_VARIANTS", "LEADER_VARIANTS", "aligned", "error_decay", "run_variants", "markdown_table"]

#: follower compensator readings (SYSTEM.md sec. 3): name -> scenario overrides
FOLLOWER_VARIANTS = {
    "printed E = Phi - tau_N, per-tick sum (default)": {},
    "printed E = Phi - tau_N, time integral": {"follower.compensator.integral": "time"},
    "classic E = Phi, time integral": {"follower.compensator.error": "classic", "follower.compensator.integral": "time"},
}

#: leader compensator readings: training signal with or without e'', integral mode
LEADER_VARIANTS = {
    "feedback Phi, time integral (default)": {},
    "feedback Phi, per-tick sum": {"leader.compensator.integral": "sum"},
    "printed Phi (with e''), time integral": {"leader.compensator.training": "printed"},
    "printed Phi (with e''), per-tick sum": {"leader.compensator.training": "printed", "leader.compensator.integral": "sum"},
}


def _rolling_rms(x: np.ndarray, w: int) -> np.ndarray:
    c = np.cumsum(np.concatenate([[0.0], x * x]))
    out = np.full(x.shape, np.nan)
    if len(x) >= w:
        out[w - 1:] = np.sqrt((c[w:] - c[:-w]) / w)
    return out


def aligned(sc):
    """The scenario with the leader starting exactly where the follower is (mapped back).

    Then the only error at t = 0 is the perturbation's, and the compensator's learning
    curve is not hidden by the start-apart transient.
    """
    from teleadapt.robots import omni, puma560
    from teleadapt.sim import mapping_of

    xf = puma560().locked(3).fkine(sc.follower.q0)
    ql = omni().ikine(mapping_of(sc).inverse(xf), np.asarray(sc.leader.q0, float))
    return sc.override({"leader.q0": [float(x) for x in ql]})


def error_decay(trace: Trace, *, window_s: float = 0.05, t_max: float = 3.0) -> tuple[float, float, float]:
    """The compensator's learning curve on a run that starts aligned.

    The perturbation first drives the follower off its reference (the 5 kg tool sags), the
    compensator then takes the error back. With ``e`` the rolling RMS of ``|X_r - X_f|``
    over ``window_s`` (free space only), returns ``(e_peak, t_half, t_tenth)``: the peak in
    the first ``t_max`` seconds (m) and the times from the peak until ``e`` first falls to
    half and to a tenth of it (s; NaN if never).
    """
    t = trace.t
    dt = float(t[1] - t[0])
    e = np.linalg.norm(trace["X_r"] - trace["X_f"], axis=1)
    e = np.where(free_mask(trace), e, 0.0)
    r = _rolling_rms(e, max(1, int(round(window_s / dt))))
    early = (t <= t_max) & np.isfinite(r)
    if not early.any():
        return math.nan, math.nan, math.nan
    k = int(np.nanargmax(np.where(early, r, -np.inf)))
    peak = float(r[k])
    out = [peak]
    for frac in (0.5, 0.1):
        ok = (np.arange(len(t)) > k) & (r <= frac * peak)
        out.append(float(t[np.argmax(ok)] - t[k]) if ok.any() else math.nan)
    return out[0], out[1], out[2]


def run_variants(variants: dict, base: str = "paper-perturbed-both") -> list[dict]:
    """Simulate every variant; rows of metrics plus error-decay times."""
    rows = []
    for name, changes in variants.items():
        sc = load_scenario(base).override(changes)
        tr = simulate(sc)
        m = compute_metrics(tr)
        peak = half = tenth = math.nan
        if m["finite"]:
            tra = simulate(aligned(sc))
            if compute_metrics(tra)["finite"]:
                peak, half, tenth = error_decay(tra)
        rows.append({"variant": name, **m, "error_peak_m": peak, "time_to_half_s": half, "time_to_tenth_s": tenth})
    return rows


def _fmt(v, scale=1.0, nd=2):
    if isinstance(v, float) and not math.isfinite(v):
        return "—"
    return f"{v * scale:.{nd}f}"


def markdown_table(rows: list[dict]) -> str:
    head = ("| variant | free-space RMS [mm] | max error vs reference [mm] | steady force error [N] | "
            "leader–follower shift in contact [mm] | initial (peak) error [mm] | time to 1/2 [s] | "
            "time to 1/10 [s] | finite |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        lines.append(
            f"| {r['variant']} | {_fmt(r['position_error_free_rms_m'], 1e3)} | {_fmt(r['position_error_max_m'], 1e3)} | "
            f"{_fmt(r['force_error_steady_abs_N'], 1, 3)} | {_fmt(r['leader_follower_shift_contact_m'], 1e3, 1)} | "
            f"{_fmt(r['error_peak_m'], 1e3)} | {_fmt(r['time_to_half_s'])} | {_fmt(r['time_to_tenth_s'])} | {'yes' if r['finite'] else 'no'} |"
        )
    return head + "\n".join(lines) + "\n"


def main(argv=None) -> int:
    for title, variants in (("Follower compensator", FOLLOWER_VARIANTS), ("Leader compensator", LEADER_VARIANTS)):
        rows = run_variants(variants)
        print(f"### {title} (paper-perturbed-both)\n")
        print(markdown_table(rows))
    print("Errors and forces from the preset; the learning curve (peak error and the times from the peak "
          "to half and a tenth of it) from the same scenario with the leader starting aligned with the "
          "follower, so that the start-apart transient does not hide it.")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
