"""Metrics: pure functions of a trace (docs/metrics.md says how each is computed).

All positions in m, forces in N, times in s. "Contact" means the pushed object's axis is
not free (selection state learning or admittance); "free space" means every axis is free.
"""

from __future__ import annotations

import math

import numpy as np

from teleadapt.trace import Trace

__all__ = ["compute_metrics", "channel_metrics", "contact_mask", "free_mask", "pushed_object", "steady_force_mask",
           "phases", "health_metrics", "PRESS_N", "SUSTAIN_S", "UNHANDLED_MAX_S", "FALSE_CONTACT_MAX_S", "K_TOL"]

SETTLE_S = 1.0  # the robots start apart: errors count after the first second
STEADY_S = 0.5  # the operator's force must have been constant this long
# health (issue 12): docs/metrics.md "Health"
PRESS_N = 0.5  # the follower "presses" an object when its true force along the normal exceeds this, N
# (above the 0.3 N entry force and 5 sigma of a 0.3 N noise averaged over 10 samples, 0.34 N)
SUSTAIN_S = 0.1  # window of the sustained force (moving mean), s
UNHANDLED_MAX_S = 0.1  # pressing while the axis is free longer than this is a problem, s
FALSE_CONTACT_MAX_S = 0.3  # a contact state with neither follower nor mapped leader in the object, s
K_TOL = 0.10  # K^ within 10 % of the truth at the end of an admittance contact
IMPACT_WINDOW_S = 0.5  # a contact's impact: from IMPACT_LEAD_S before its onset to this after it, s
IMPACT_LEAD_S = 0.05  # the entry's debounce and averaging register a touch a few ms after it, s
IMPACT_FACTOR, IMPACT_OFFSET_N = 2.0, 1.0  # the impact overshoots above 2 x the present push + 1 N
BRUSH_S = 0.2  # a contact shorter than this is a brush: nothing to learn from, s
PUSHED_N = 0.1  # the operator pushes when its force along the normal exceeds this (selection.leave_force), N
PUSHED_S = 0.2  # ... for at least this long within a contact: only then is the admittance expected, s


def pushed_object(trace: Trace) -> dict | None:
    """The object of the first push action in the trace's scenario (with its axis index)."""
    sc = trace.scenario
    for a in sc.get("operator", {}).get("actions", []):
        if a.get("kind") == "push":
            o = dict(sc["objects"][a["object"] - 1])
            o["index"] = a["object"] - 1
            o["axis_index"] = "xyz".index(o["axis"])
            return o
    return None


def free_mask(trace: Trace) -> np.ndarray:
    return np.all(trace["sel"] == 0, axis=1)


def contact_mask(trace: Trace, axis: int | None = None) -> np.ndarray:
    sel = trace["sel"]
    if axis is None:
        return np.any(sel > 0, axis=1)
    return sel[:, axis] > 0


def phases(mask: np.ndarray) -> list[tuple[int, int]]:
    """Start (inclusive) and end (exclusive) indices of each run of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.where(d == 1)[0], np.where(d == -1)[0]))


def steady_force_mask(trace: Trace, axis: int, hold_s: float = STEADY_S, rel_tol: float = 0.02,
                      abs_tol: float = 0.01) -> np.ndarray:
    """Admittance-contact samples where the operator's force has been constant for ``hold_s``.

    "Constant": over the trailing ``hold_s`` the forwarded operator force along the axis
    stayed within ``rel_tol`` of its magnitude (plus ``abs_tol`` N).
    """
    from numpy.lib.stride_tricks import sliding_window_view

    t = trace.t
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    w = max(1, int(round(hold_s / dt)))
    f = trace["F_hf"][:, axis]
    ok = np.zeros(len(t), bool)
    if len(t) > w:
        if np.all(np.isfinite(f)):
            # running min/max over the trailing w + 1 samples in O(n): the same numbers as the
            # window view below (min and max are exact), without its n x (w + 1) passes
            from scipy.ndimage import maximum_filter1d, minimum_filter1d

            origin = w - (w + 1) // 2  # window [i - w, i]
            lo = minimum_filter1d(f, w + 1, origin=origin)[w:]
            hi = maximum_filter1d(f, w + 1, origin=origin)[w:]
            mag = np.maximum(np.abs(lo), np.abs(hi))
        else:  # NaN/inf propagate through the window view as before
            win = sliding_window_view(f, w + 1)
            lo, hi = win.min(axis=1), win.max(axis=1)
            mag = np.abs(win).max(axis=1)
        ok[w:] = (hi - lo) <= rel_tol * mag + abs_tol
    adm = trace["sel"][:, axis] == 2
    return ok & adm & (np.abs(f) > 0.1)


def _first(cond: np.ndarray) -> int | None:
    i = int(np.argmax(cond)) if len(cond) else 0
    return i if len(cond) and cond[i] else None


def compute_metrics(trace: Trace) -> dict:
    """The metrics of issue 4 and 5 for one trace (NaN where a quantity does not apply)."""
    t = trace.t
    out: dict = {}
    after = t >= t[0] + SETTLE_S
    free = free_mask(trace)
    Xf, Xm, Xr = trace["X_f"], trace["X_m"], trace["X_r"]
    e_free = np.linalg.norm(Xf - Xm, axis=1)
    m = free & after
    out["position_error_free_rms_m"] = float(np.sqrt(np.mean(e_free[m] ** 2))) if m.any() else math.nan
    out["position_error_free_max_m"] = float(e_free[m].max()) if m.any() else math.nan
    e_ref = np.linalg.norm(Xf - Xr, axis=1)
    out["position_error_max_m"] = float(e_ref[after].max()) if after.any() else math.nan
    contact = contact_mask(trace)
    out["leader_follower_shift_contact_m"] = float(e_free[contact].mean()) if contact.any() else math.nan
    out["leader_follower_shift_free_m"] = float(e_free[m].mean()) if m.any() else math.nan
    out["contact_time_s"] = float(contact.sum() * (t[1] - t[0])) if len(t) > 1 else 0.0
    obj = pushed_object(trace)
    out["K_true"] = obj["stiffness"] if obj else math.nan
    out["B_true"] = obj["damping"] if obj else math.nan
    out["xe_true"] = obj["rest"] if obj else math.nan
    for key in ("force_error_steady_rel", "force_error_steady_abs_N", "K_hat_contact", "B_hat_contact",
                "xe_hat_contact", "stiffness_converge_s", "damping_converge_s", "handed_K_max_rel_error",
                "penetration_max_m"):
        out[key] = math.nan
    if obj is not None:
        a = obj["axis_index"]
        n = obj["normal"]
        fh = n * trace["F_hf"][:, a]
        fe = n * trace["F_e"][:, a]
        steady = steady_force_mask(trace, a)
        if steady.any():
            err = np.abs(fh[steady] - fe[steady])
            out["force_error_steady_abs_N"] = float(err.max())
            out["force_error_steady_rel"] = float((err / np.abs(fh[steady])).max())
        adm = trace["sel"][:, a] == 2
        if adm.any():
            out["K_hat_contact"] = float(np.median(trace["K_hat"][adm, a]))
            out["B_hat_contact"] = float(np.median(trace["B_hat"][adm, a]))
            out["xe_hat_contact"] = float(np.median(trace["xe_hat"][adm, a]))
            Ku = trace["K_used"][:, a]
            ok = adm & np.isfinite(Ku)
            if ok.any() and obj["stiffness"] > 0:
                out["handed_K_max_rel_error"] = float(np.max(np.abs(Ku[ok] - obj["stiffness"])) / obj["stiffness"])
        pen = n * (trace["X_f"][:, a] - obj["rest"])
        out["penetration_max_m"] = float(max(pen.max(), 0.0))
        # convergence: from the operator's force first exceeding 0.5 N, in the first contact the
        # operator pushes in (a touch the operator never pushes on, e.g. a sagging follower let
        # go before the operator arrives, starts no clock; every contact is in "contacts")
        for i0, i1 in phases(contact_mask(trace, a)):
            k05 = _first(fh[i0:i1] > 0.5)
            if k05 is not None:
                s = i0 + k05
                out["stiffness_converge_s"] = _settle_time(t, trace["K_hat"][:, a], obj["stiffness"], 0.05, 0.0, s, i1)
                out["damping_converge_s"] = _settle_time(t, trace["B_hat"][:, a], obj["damping"], 0.20, 0.5, s, i1)
                break
    out.update(channel_metrics(trace, after & free, contact))
    finite = all(np.all(np.isfinite(v[~np.isnan(v)])) for v in trace.signals.values())
    state_ok = all(np.all(np.isfinite(trace[k])) for k in ("q_l", "qd_l", "q_f", "qd_f"))
    out["finite"] = bool(finite and state_ok and not trace.meta.get("stopped_nonfinite", False))
    out["ticks"] = int(trace.meta.get("ticks", len(t)))
    out["wall_s"] = float(trace.meta.get("loop_wall_s", math.nan))
    out.update(health_metrics(trace, out))
    return out


def _runs_max(mask: np.ndarray, dt: float) -> float:
    """Longest run of True in ``mask``, s."""
    ph = phases(mask)
    return float(max((b - a for a, b in ph), default=0) * dt)


def _impact_overshoot(fe: np.ndarray, fh: np.ndarray, k0: int, k1: int, dt: float) -> float:
    """A contact's impact: the longest run of samples in ``[k0, k1)`` whose true force exceeds
    ``IMPACT_FACTOR`` times the operator's present push plus ``IMPACT_OFFSET_N`` (the force safety
    layer's own relative limit), s; 0 if none. A bounce is a run of its own."""
    if k1 <= k0:
        return 0.0
    return _runs_max(fe[k0:k1] > IMPACT_FACTOR * np.maximum(fh[k0:k1], 0.0) + IMPACT_OFFSET_N, dt)


def _moving_mean(x: np.ndarray, w: int) -> np.ndarray:
    if w <= 1 or len(x) < w:
        return x.copy() if len(x) >= 1 and w <= 1 else (np.array([x.mean()]) if len(x) else x)
    c = np.concatenate([[0.0], np.cumsum(x)])
    return (c[w:] - c[:-w]) / w


def health_metrics(trace: Trace, m: dict | None = None) -> dict:
    """Health of a run (issue 12): forces, contact bookkeeping per object axis, every contact judged.

    Every object of the scenario is judged on its own axis (not only the pushed one). A
    sample "presses" object j when its true force along the inward normal ``n F_e`` exceeds
    :data:`PRESS_N`; the follower "touches" it when its position is beyond the rest position,
    the mapped leader is "inside" when ``n (X_m - rest) > 0``. ``problems`` holds one sentence
    per failed check; ``healthy`` is True when there is none.
    """
    m = m or {}
    t = trace.t
    n_s = len(t)
    dt = float(np.median(np.diff(t))) if n_s > 1 else float(trace.meta.get("dt", 0.001))
    sc = trace.scenario
    objs = sc.get("objects", [])
    sel = trace["sel"]
    Fe, Fhf, Xf, Xm = trace["F_e"], trace["F_hf"], trace["X_f"], trace["X_m"]
    Kh, Bh = trace["K_hat"], trace["B_hat"]
    problems: list[str] = []
    press_all = np.zeros(n_s)
    unhandled = np.zeros(n_s, bool)
    false_c = np.zeros(n_s, bool)
    push_peak = 0.0
    contacts: list[dict] = []
    unh_max = fc_max = 0.0
    w_lead = int(round(IMPACT_LEAD_S / dt))
    w_imp = int(round(IMPACT_WINDOW_S / dt))
    for j, o in enumerate(objs):
        a = "xyz".index(o["axis"])
        n = float(o["normal"])
        fe = n * Fe[:, a]
        fe = np.where(np.isfinite(fe), fe, 0.0)
        press_all = np.maximum(press_all, fe)
        c = sel[:, a] > 0
        pressing = fe > PRESS_N
        touching = n * (Xf[:, a] - o["rest"]) > 0.0
        inside = n * (Xm[:, a] - o["rest"]) > 0.0
        u = pressing & ~c
        f = c & ~touching & ~inside
        unhandled |= u
        false_c |= f
        unh_max = max(unh_max, _runs_max(u, dt))
        fc_max = max(fc_max, _runs_max(f, dt))
        fh = n * Fhf[:, a]
        fh = np.where(np.isfinite(fh), fh, 0.0)
        if c.any() or pressing.any():
            push_peak = max(push_peak, float(fh[c | pressing].max(initial=0.0)))
        for i0, i1 in phases(c):
            adm = sel[i0:i1, a] == 2
            overshoot_s = _impact_overshoot(fe, fh, max(0, i0 - w_lead), min(i1, i0 + w_imp), dt)
            d = {"object": j + 1, "axis": o["axis"], "t_start_s": float(t[i0]), "duration_s": float((i1 - i0) * dt),
                 "admittance": bool(adm.any()),
                 "pushed_s": float(np.count_nonzero(fh[i0:i1] > PUSHED_N) * dt),
                 "admittance_after_s": float(np.argmax(adm) * dt) if adm.any() else math.nan,
                 "peak_force_N": float(fe[i0:i1].max()), "impact_overshoot_s": overshoot_s,
                 "K_true": float(o["stiffness"]),
                 "B_true": float(o["damping"]), "K_hat_end": float(Kh[i1 - 1, a]), "B_hat_end": float(Bh[i1 - 1, a]),
                 "K_rel_error_end": math.nan, "K_converge_s": math.nan, "B_converge_s": math.nan}
            if adm.any():
                iend = i0 + int(np.where(adm)[0][-1]) + 1  # last admittance sample of the contact
                d["K_hat_end"] = float(Kh[iend - 1, a])
                d["B_hat_end"] = float(Bh[iend - 1, a])
                if o["stiffness"] > 0:
                    d["K_rel_error_end"] = float(abs(Kh[iend - 1, a] - o["stiffness"]) / o["stiffness"])
                d["K_converge_s"] = _settle_time(t, Kh[:, a], o["stiffness"], K_TOL, 0.0, i0, iend)
                d["B_converge_s"] = _settle_time(t, Bh[:, a], o["damping"], 0.20, 0.5, i0, iend)
            contacts.append(d)
    out: dict = {}
    out["peak_force_N"] = float(press_all.max(initial=0.0)) if n_s else math.nan
    w = max(1, int(round(SUSTAIN_S / dt)))
    out["sustained_force_max_N"] = float(_moving_mean(press_all, w).max(initial=0.0)) if n_s else math.nan
    out["operator_push_peak_N"] = push_peak
    out["admittance_time_s"] = float(np.any(sel == 2, axis=1).sum() * dt)
    out["false_contact_s"] = float(false_c.sum() * dt)
    out["false_contact_max_s"] = fc_max
    out["unhandled_contact_s"] = float(unhandled.sum() * dt)
    out["unhandled_contact_max_s"] = unh_max
    out["impact_overshoot_max_s"] = max((c["impact_overshoot_s"] for c in contacts), default=0.0)
    out["contacts_n"] = len(contacts)
    out["contacts"] = contacts
    out["contacts_admittance_all"] = bool(contacts) and all(c["admittance"] for c in contacts)
    # problems, one sentence each
    if m.get("finite") is False or trace.meta.get("stopped_nonfinite", False):
        problems.append("the run diverged or produced non-finite values (the guard stopped it or a signal is inf)")
    if unh_max > UNHANDLED_MAX_S:
        problems.append(f"the follower pressed an object for {unh_max:.3g} s without a contact registered "
                        f"(limit {UNHANDLED_MAX_S:g} s)")
    if fc_max > FALSE_CONTACT_MAX_S:
        problems.append(f"a contact state was held for {fc_max:.3g} s while neither the follower touched nor the "
                        f"mapped leader was inside the object (limit {FALSE_CONTACT_MAX_S:g} s)")
    lim = 2.0 * push_peak + 1.0
    if out["sustained_force_max_N"] > lim:
        problems.append(f"the sustained force reached {out['sustained_force_max_N']:.3g} N, above twice the "
                        f"operator's peak push plus 1 N ({lim:.3g} N)")
    fmax = sc.get("safety", {}).get("max_force", math.inf) if isinstance(sc.get("safety"), dict) else math.inf
    if fmax is not None and 0 < float(fmax) < math.inf and out["sustained_force_max_N"] > float(fmax) * 1.05:
        problems.append(f"the sustained force reached {out['sustained_force_max_N']:.3g} N, above the safety "
                        f"limit safety.max_force = {float(fmax):g} N")
    for k, cd in enumerate(contacts, 1):
        if cd["duration_s"] < BRUSH_S:
            continue  # a brush, not a push: nothing to learn from
        if not cd["admittance"]:
            if cd["pushed_s"] >= PUSHED_S:  # (an operator who does not push has nothing to admit)
                problems.append(f"contact {k} (object {cd['object']}, t = {cd['t_start_s']:.2f} s, "
                                f"{cd['duration_s']:.2f} s, pushed {cd['pushed_s']:.2f} s) never engaged the "
                                f"admittance (the estimator's gate stayed shut)")
        elif not (cd["K_rel_error_end"] <= K_TOL):
            problems.append(f"contact {k} (object {cd['object']}): K^ ended {cd['K_hat_end']:.4g} N/m against "
                            f"{cd['K_true']:.4g} N/m ({100 * cd['K_rel_error_end']:.3g} % off, limit "
                            f"{100 * K_TOL:g} %)")
    if pushed_object(trace) is not None and not contacts:
        problems.append("the session pushes an object but no contact was ever registered")
    headline = ("force_error_steady_rel", "K_hat_contact", "position_error_free_rms_m")
    if m and pushed_object(trace) is not None and all(not math.isfinite(float(m.get(k, math.nan))) for k in headline):
        problems.append("every headline metric is NaN (no free space after settling, no admittance, no steady force)")
    out["problems"] = problems
    out["healthy"] = not problems
    return out


def _settle_time(t, est, true, rel, abs_tol, i_start, i_end) -> float:
    """Time from ``t[i_start]`` until ``est`` stays within tolerance up to ``i_end``.

    Tolerance ``max(rel |true|, abs_tol)``. NaN if it never settles.
    """
    tol = max(rel * abs(true), abs_tol)
    seg = est[i_start:i_end]
    bad = ~(np.abs(seg - true) <= tol)
    if not len(seg) or bad[-1]:
        return math.nan
    last_bad = np.where(bad)[0]
    k = 0 if len(last_bad) == 0 else last_bad[-1] + 1
    return float(t[i_start + k] - t[i_start])


CHANNEL_KEYS = ("position_error_free_rms_undelayed_m", "position_error_free_max_undelayed_m",
                "leader_follower_shift_contact_undelayed_m", "energy_min_J", "energy_ports_min_J", "energy_ends_min_J",
                "dissipated_J",
                "packets_lost", "delay_seen_round_trip_mean_s", "F_e_max_N", "F_h_max_N")


def channel_metrics(trace: Trace, free_after: np.ndarray, contact: np.ndarray) -> dict:
    """The channel's metrics (issue 14, docs/channel.md); NaN for a trace without its signals."""
    out = {k: math.nan for k in CHANNEL_KEYS}
    m = trace.scenario.get("mapping", {})
    from teleadapt.blocks.mapping import Mapping

    mp = Mapping(scale=m.get("scale", (2.8, 2.9, 4.3)), translation=m.get("translation", (0.0, 0.0, 0.0)),
                 delta=m.get("delta", 0.0))
    # what the operator sees: the follower against the leader's own, undelayed position
    e = np.linalg.norm(trace["X_f"] - mp.forward(trace["X_l"]), axis=1)
    if free_after.any():
        out["position_error_free_rms_undelayed_m"] = float(np.sqrt(np.mean(e[free_after] ** 2)))
        out["position_error_free_max_undelayed_m"] = float(e[free_after].max())
    if contact.any():
        out["leader_follower_shift_contact_undelayed_m"] = float(e[contact].mean())
    if len(trace.t):
        out["F_e_max_N"] = float(np.nanmax(np.linalg.norm(trace["F_e"], axis=1)))
        out["F_h_max_N"] = float(np.nanmax(np.linalg.norm(trace["F_h"], axis=1)))
    if "E_l" not in trace or not len(trace.t):
        return out
    ports = trace["E_l"] + trace["E_f"]
    out["energy_ports_min_J"] = float(min(0.0, np.nanmin(ports)))
    # at the actuators the observers see the torque before the passivity controllers, so the
    # network's energy adds what they dissipated; at the ends they see the flows after them
    ends_min = None
    if "E_end_l" in trace:
        ends_min = float(min(0.0, np.nanmin(trace["E_end_l"] + trace["E_end_f"])))
        out["energy_ends_min_J"] = ends_min
    if (trace.scenario.get("channel") or {}).get("tdpa_ports") == "ends" and ends_min is not None:
        out["energy_min_J"] = ends_min
    else:
        out["energy_min_J"] = float(min(0.0, np.nanmin(ports + trace["D_l"] + trace["D_f"])))
    out["dissipated_J"] = float(trace["D_l"][-1] + trace["D_f"][-1])
    out["packets_lost"] = int(trace["lost_fwd"][-1] + trace["lost_bwd"][-1])
    out["delay_seen_round_trip_mean_s"] = float(np.mean(trace["delay_fwd"] + trace["delay_bwd"]))
    return out
