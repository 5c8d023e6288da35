"""Issue 12: health metrics, sensor bias/drift/taring, force-range gate, robust contact handling."""

import math

import numpy as np
import pytest
from numba import njit

from teleadapt.blocks.estimator import N_OUT, OUT_GATE, estimator_outputs, estimator_state, estimator_step, wrls
from teleadapt.blocks.sensor import sensor_params, sensor_read, sensor_state
from teleadapt.metrics import health_metrics
from teleadapt.trace import Trace

DT = 0.001
ROOT = __import__('pathlib').Path(__file__).resolve().parents[1]


def _trace(n, *, sel, fe, xf, xm, fh=None, K=None):
    """A synthetic trace with one object on x (rest 0.6 m, normal +1, K = 500 N/m)."""
    z = np.zeros((n, 3))
    sig = {"t": np.arange(n) * DT, "sel": sel, "F_e": fe, "X_f": xf, "X_m": xm,
           "F_hf": z.copy() if fh is None else fh, "K_hat": z.copy() if K is None else K, "B_hat": z.copy()}
    sc = {"objects": [{"axis": "x", "normal": 1, "rest": 0.6, "stiffness": 500.0, "damping": 10.0}],
          "operator": {"actions": [{"kind": "push", "object": 1}]}}
    return Trace(sig, {k: "" for k in sig}, {k: "" for k in sig}, sc, {"dt": DT})


def test_health_counts_pressing_while_free_and_contact_without_anything():
    n = 2000
    sel, fe, xf, xm = (np.zeros((n, 3)) for _ in range(4))
    xf[:, 0] = 0.59
    xm[:, 0] = 0.58
    # 0.2-0.5 s: the follower presses 1 N (penetration 2 mm) while the axis is free
    xf[200:500, 0] = 0.602
    fe[200:500, 0] = 1.0
    # 1.0-1.5 s: a contact state with the follower and the mapped leader both outside, the
    # operator pushing 0.3 s of it
    sel[1000:1500, 0] = 1.0
    fh = np.zeros((n, 3))
    fh[1000:1300, 0] = 0.2
    h = health_metrics(_trace(n, sel=sel, fe=fe, xf=xf, xm=xm, fh=fh))
    assert h["unhandled_contact_s"] == pytest.approx(0.3)
    assert h["unhandled_contact_max_s"] == pytest.approx(0.3)
    assert h["false_contact_s"] == pytest.approx(0.5)
    assert h["peak_force_N"] == 1.0
    assert h["sustained_force_max_N"] == pytest.approx(1.0)
    assert h["contacts_n"] == 1 and h["contacts"][0]["t_start_s"] == pytest.approx(1.0)
    assert h["contacts"][0]["admittance"] is False
    assert not h["healthy"]
    text = " ".join(h["problems"])
    assert "without a contact registered" in text and "neither the follower touched" in text
    assert "never engaged the admittance" in text
    # the sustained force (1 N) against twice the operator's peak push (0.2 N) plus 1 N
    assert "sustained force" not in text


def test_health_judges_every_contact_and_times_convergence_from_onset():
    n = 3000
    sel, fe, xf, xm, K = (np.zeros((n, 3)) for _ in range(5))
    xf[:, 0] = xm[:, 0] = 0.61
    fe[:, 0] = 5.0
    fh = np.zeros((n, 3))
    fh[:, 0] = 5.0
    # contact 1: 0.0-1.0 s, admittance from 0.3 s, K^ reaches 500 +- 10 % at 0.4 s
    sel[0:1000, 0] = 1.0
    sel[300:1000, 0] = 2.0
    K[0:400, 0] = 100.0
    K[400:1000, 0] = 520.0
    # contact 2: 2.0-3.0 s, admittance, K^ ends 20 % off
    sel[2000:3000, 0] = 2.0
    K[2000:3000, 0] = 600.0
    h = health_metrics(_trace(n, sel=sel, fe=fe, xf=xf, xm=xm, fh=fh, K=K))
    c1, c2 = h["contacts"]
    assert c1["admittance_after_s"] == pytest.approx(0.3)
    assert c1["K_converge_s"] == pytest.approx(0.4)
    assert c1["K_rel_error_end"] == pytest.approx(0.04)
    assert c2["K_rel_error_end"] == pytest.approx(0.2)
    assert math.isnan(c2["K_converge_s"])
    assert h["admittance_time_s"] == pytest.approx(1.7)
    assert h["operator_push_peak_N"] == 5.0
    assert [p for p in h["problems"] if "contact 2" in p] and not [p for p in h["problems"] if "contact 1" in p]


def test_impact_overshoot_is_the_longest_run_over_twice_the_push_plus_1_N():
    """``impact_overshoot_s``: within 50 ms before a contact's onset to 0.5 s after it, the
    longest run of samples whose force exceeds 2 F_hf + 1 N; a bounce is a run of its own, and
    what comes after the window (a later press) is not the impact."""
    n = 3000
    sel, fe, xf, xm, fh = (np.zeros((n, 3)) for _ in range(5))
    xf[:, 0] = xm[:, 0] = 0.61
    sel[1000:3000, 0] = 1.0  # the contact registered at 1.0 s
    fh[:, 0] = 1.0  # the operator pushes 1 N: the bound is 3 N
    fe[:, 0] = 2.0
    fe[980:1010, 0] = 8.0  # the impact, 20 ms before the onset to 10 ms after: 30 ms
    fe[1100:1145, 0] = 4.0  # a bounce: 45 ms
    fe[1800:2100, 0] = 9.0  # 0.8 s after the onset: not the impact
    h = health_metrics(_trace(n, sel=sel, fe=fe, xf=xf, xm=xm, fh=fh))
    assert h["contacts"][0]["impact_overshoot_s"] == pytest.approx(0.045)
    assert h["impact_overshoot_max_s"] == pytest.approx(0.045)
    fe[1100:1145, 0] = 3.0  # at the bound, not over it
    assert health_metrics(_trace(n, sel=sel, fe=fe, xf=xf, xm=xm, fh=fh))["impact_overshoot_max_s"] == pytest.approx(0.03)


def test_a_pull_away_from_a_stiff_object_lets_go_despite_a_drifted_reading():
    """envelope-interior variant 17 (0.15 N of noise, +0.73 N bias drifting 0.021 N/s, 5.6 kg,
    31 600 N/m): after the first push the drifted reading stays at 0.3-0.5 N while the follower
    withdraws. The release backed off at ``safety_rate F / K^``, 0.35 mm/s on that stiffness, and
    the contact state was held 0.84 s with nothing inside; it now backs off at least 10 mm/s
    while the operator pulls away (measured 0.12 s)."""
    from teleadapt.metrics import compute_metrics
    from teleadapt.sim import simulate
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    v = p.variants[17]
    assert v["objects.0.stiffness"] > 30_000 and v["sensor.drift"] > 0.02
    m = compute_metrics(simulate(p.scenarios[17]))
    assert m["false_contact_max_s"] < 0.3, m["problems"]
    assert m["healthy"], m["problems"]


@njit
def _read(p, s_rng, s_spare, s_tare, fe, t, sel, xdf, normal, out):
    F_e = np.zeros(3)
    F_em = np.zeros(3)
    for k in range(t.shape[0]):
        F_e[0] = fe[k]
        sensor_read(p, s_rng, s_spare, s_tare, F_e, F_em, t[k], sel[k], xdf[k], normal)
        out[k] = F_em[0]


def _run_sensor(p, fe, sel, xdf):
    n = len(fe)
    t = np.arange(n) * DT
    s = sensor_state(3)
    out = np.zeros(n)
    sel3 = np.zeros((n, 3))
    sel3[:, 0] = sel
    xd3 = np.zeros((n, 3))
    xd3[:, 0] = xdf
    _read(p, s.rng, s.spare, s.tare, fe, t, sel3, xd3, np.array([1.0, 0.0, 0.0]), out)
    return t, out


def test_sensor_bias_drift_and_taring():
    n = 20_000  # 20 s, free space, 1 N bias, 0.05 N/s drift
    fe, sel, xdf = np.zeros(n), np.zeros(n), np.zeros(n)
    raw = sensor_params(0.0, bias=1.0, drift=0.05, tare="none", dt=DT)
    t, f = _run_sensor(raw, fe, sel, xdf)
    np.testing.assert_allclose(f, 1.0 + 0.05 * t, rtol=0, atol=1e-12)
    start = sensor_params(0.0, bias=1.0, drift=0.05, tare="start", tare_time=0.2, dt=DT)
    t, f = _run_sensor(start, fe, sel, xdf)
    # tared at the start: the offset is the mean over 0.2 s; afterwards the drift remains
    assert abs(f[-1] - 0.05 * (t[-1] - 0.1)) < 1e-3
    track = sensor_params(0.0, bias=1.0, drift=0.05, tare="track", tare_tau=2.0, dt=DT)
    t, f = _run_sensor(track, fe, sel, xdf)
    # tracked: the lag of a first-order tracker on a ramp is drift * tau = 0.1 N, below the 0.3 N entry
    assert np.max(np.abs(f[t > 0.2])) < 0.101
    assert f[-1] == pytest.approx(0.1, abs=2e-3)
    # a real contact (force rising while the follower moves in) is not tared away
    fe2 = np.where(t > 5.0, 200.0 * 0.01 * (t - 5.0), 0.0)  # 200 N/m at 10 mm/s
    xd2 = np.where(t > 5.0, 0.01, 0.0)
    t, f = _run_sensor(track, fe2, sel, xd2)
    assert f[-1] == pytest.approx(fe2[-1] + 0.05 * (t[-1] - 5.0) + 0.1, abs=0.02)  # the drift since 5 s stays in it


def test_the_tare_lag_per_unit_drift_rate_is_exact():
    """Row 4 of the tare state is the offset's lag behind a drift of unit rate: on a noiseless
    0.037 N/s ramp the tared reading equals 0.037 times it at every tick, whether the tare
    tracks, pauses for the follower moving into its object, or pauses for a contact (random
    stretches of each over 30 s)."""
    rng = np.random.default_rng(5)
    n = 30_000
    sel = np.zeros(n)
    xdf = np.zeros(n)
    k = 500
    while k < n:
        m = int(rng.integers(50, 3000))
        kind = rng.integers(0, 3)
        if kind == 1:
            xdf[k:k + m] = 0.002  # moving into its object: paused
        elif kind == 2:
            sel[k:k + m] = 1.0  # a contact: paused
        k += m + int(rng.integers(50, 3000))
    fe = np.zeros(n)
    for mode in ("track", "start", "none"):
        p = sensor_params(0.0, bias=0.4, drift=0.037, tare=mode, tare_tau=2.0, tare_still_speed=2e-4, dt=DT)
        lag = np.zeros(n)
        t = np.arange(n) * DT
        s = sensor_state(3)
        F_e = np.zeros(3)
        F_em = np.zeros(3)
        normal = np.array([1.0, 0.0, 0.0])
        for i in range(n):
            sensor_read(p, s.rng, s.spare, s.tare, F_e, F_em, t[i], np.array([sel[i], 0.0, 0.0]),
                        np.array([xdf[i], 0.0, 0.0]), normal)
            fe[i] = F_em[0]
            lag[i] = s.tare[4, 0]
        after = t >= 0.2
        extra = 0.4 if mode == "none" else 0.0  # no taring: the bias stays in the reading
        np.testing.assert_allclose(fe[after], extra + 0.037 * lag[after], rtol=0, atol=1e-9)
        if mode == "track":
            assert lag.max() > 3.0 and lag[-1] > 0.0  # it paused for long stretches
        else:
            assert lag[-1] == pytest.approx(t[-1] - (0.0995 if mode == "start" else 0.0), abs=1e-6)


def test_sensor_bad_values_name_the_key():
    with pytest.raises(ValueError, match="sensor.tare"):
        sensor_params(0.0, tare="always")
    with pytest.raises(ValueError, match="sensor.bias"):
        sensor_params(0.0, bias=float("nan"))


@njit
def _gate_run(p, st, x, xd, f):
    out = np.zeros(N_OUT)
    first = -1
    for k in range(x.shape[0]):
        estimator_step(p, st, 0, x[k], xd[k], f[k])
        estimator_outputs(p, st, 0, out)
        if out[OUT_GATE] > 0.5 and first < 0:
            first = k
    return first


@pytest.mark.parametrize("K", [20_000.0, 50_000.0])
def test_force_range_gate_opens_on_a_stiff_object_touched_gently(K):
    # a gentle touch: 0.1 mm of penetration over 0.3 s (2-5 N), far below the 0.3 mm range
    n = 400
    t = np.arange(n) * DT
    pen = 1e-4 * np.clip(t / 0.3, 0, 1)
    x = 0.6 + pen
    xd = np.gradient(pen, DT)
    f = K * pen + 0.01 * np.sin(40 * t)  # a little unmodelled ripple
    f[0] = max(f[0], 0.3)
    p_pen = wrls(gate_min_range=3e-4)
    p_force = wrls(gate_min_range=3e-4, gate_min_force_range=0.3)
    assert _gate_run(p_pen, estimator_state(p_pen, 0.6), x, xd, f) == -1
    k = _gate_run(p_force, estimator_state(p_force, 0.6), x, xd, f)
    assert 0 <= k < n


# ------------------------------------------------------------------ the loop (issue 12's failures)

from pathlib import Path  # noqa: E402

from teleadapt.metrics import compute_metrics  # noqa: E402
from teleadapt.scenario import load_scenario  # noqa: E402
from teleadapt.sim import simulate  # noqa: E402

SESSION = Path(__file__).resolve().parents[1] / "docs" / "robustness-session.toml"
#: the session with every issue-12 setting back at its default (the presets' rule)
LEGACY = {"sensor.tare": "none", "selection.debounce": 1, "selection.noise_k": 0.0, "selection.noise_window": 1.0,
          "selection.press_entry": False, "selection.release_pull": False, "estimator.gate_min_force_range": 0.0,
          "safety.max_force": 0.0, "safety.approach_speed_max": 0.0, "safety.accel_jerk_max": 0.0}


def _session(legacy=False, **kw):
    ov = dict(LEGACY) if legacy else {}
    ov.update(kw)
    return compute_metrics(simulate(load_scenario(SESSION).override(ov)))


#: the estimator before 2026-12-17: exponential forgetting, the paper's prior, the force freeze
OLD_ESTIMATOR = {"estimator.forgetting": 0.9, "estimator.p0": 1e4, "estimator.offset_memory": 0.0,
                 "estimator.update_inside": False, "estimator.force_threshold": 0.2,
                 "estimator.retouch_prior": False}


@pytest.mark.slow
def test_sensor_noise_no_longer_enters_contact_in_free_space():
    noise = {"sensor.noise_std": 0.2}
    old = _session(legacy=True, **noise)
    assert old["false_contact_max_s"] > 5.0 and not old["healthy"]  # the failure, now visible
    new = _session(**noise)
    assert new["false_contact_max_s"] <= 0.3 and new["unhandled_contact_max_s"] <= 0.1
    assert new["contacts_n"] >= 2 and new["contacts_admittance_all"]
    assert all(c["K_rel_error_end"] <= 0.10 for c in new["contacts"])
    assert new["healthy"], new["problems"]


@pytest.mark.slow
def test_heavy_tool_without_follower_compensator_registers_its_contact():
    tool = {"follower.perturbation.payload_kg": 8.0, "follower.compensator.enabled": False}
    old = _session(legacy=True, **tool)
    assert old["unhandled_contact_max_s"] > 1.0 and old["sustained_force_max_N"] > 50.0
    new = _session(**tool)
    assert new["unhandled_contact_max_s"] <= 0.1
    assert new["sustained_force_max_N"] <= 12.0 * 1.05  # the safety layer's limit


@pytest.mark.slow
def test_jerk_limit_keeps_the_fed_forward_acceleration_from_jumping():
    """The mapped leader acceleration has a 165 m/s^2 spike here; rate-limited at 50 m/s^3 it cannot jump."""
    res = {}
    for jm in (0.0, 50.0):
        sc = load_scenario("paper-ideal-object1").override({
            "duration": 3.0, "objects": [], "safety.accel_jerk_max": jm,
            "operator.actions": [{"kind": "move", "t0": 0.3, "t1": 1.3, "target": [0.55, 0.0, 0.5]}]})
        tr = simulate(sc)
        res[jm] = (np.abs(tr["Xdd_m"]).max(), np.abs(np.diff(tr["tau_f"], axis=0)).max(),
                   np.abs(np.diff(tr["Xdd_r"], axis=0))[tr.t[1:] > 0.3].max())
    assert res[0.0][0] > 100.0 and res[50.0][0] > 100.0  # the same leader
    assert res[0.0][1] > 20.0  # N m per tick without the limit (measured 32)
    assert res[50.0][1] < 0.1 * res[0.0][1]


# ------------------------------------------------------------------ 2026-12-16: defaults and fixes


def test_contact_rule_fills_only_the_keys_a_scenario_does_not_give():
    from teleadapt.scenario import PAPER_CONTACT_RULE

    robust = load_scenario("paper-ideal-object1")
    assert robust.contact_rule == "robust" and robust.selection.debounce == 5 and robust.safety.max_force == 12.0
    paper = robust.override({"contact_rule": "paper", "selection.debounce": 3})
    for sec, keys in PAPER_CONTACT_RULE.items():
        for k, v in keys.items():
            if (sec, k) != ("selection", "debounce"):
                assert getattr(getattr(paper, sec), k) == v, f"{sec}.{k}"
    assert paper.selection.debounce == 3  # given: kept
    back = paper.override({"contact_rule": "robust"})  # the filled keys are not "given": they switch back
    assert back.safety.max_force == 12.0 and back.selection.noise_k == 5.0 and back.selection.debounce == 3


def test_servo_stop_time_is_the_peak_error_of_the_joint_loop():
    """The landing profile's T_stop: the peak of e with e'' + kv e' + kp e = 0, e(0) = 0,
    e'(0) = 1, against a fine explicit integration, under-, critically and over-damped."""
    from teleadapt.sim import servo_stop_time

    for kp, kv in ((800.0, 40.0), (400.0, 40.0), (100.0, 40.0), (800.0, 4.0)):
        dt, e, v, peak = 1e-6, 0.0, 1.0, 0.0
        for _ in range(400_000):
            v += dt * (-kv * v - kp * e)
            e += dt * v
            peak = max(peak, e)
        assert servo_stop_time(kp, kv) == pytest.approx(peak, rel=1e-3), (kp, kv)
    assert servo_stop_time([800.0, 100.0, 800.0], [40.0, 40.0, 40.0]) == pytest.approx(servo_stop_time(100.0, 40.0))


@pytest.mark.slow
@pytest.mark.parametrize("K", [20_000.0, 50_000.0])
def test_landing_on_a_known_stiff_surface_keeps_the_second_touch_within_the_limit(K):
    """The session's second touch lands on the surface the first one found: along the landing
    profile its sustained force stays near 2 push + 1 N; without it (landing_force = 0) and
    without the torque-level limit the 20 mm/s approach overshoots (measured 6.1 N / 7.6 N);
    the torque-level limit alone holds it under the limit (the layers back each other up).
    On 50 000 N/m the profile alone is 0.11 N over since 2026-12-17 (5.54 against 5.43 N: the
    servo still overshoots 0.1 mm, and the exact K^ trusts the admittance 0.2 s sooner; the
    forgetting estimator's 5.19 N was under)."""
    kw = {"follower.perturbation.payload_kg": 0.0, "objects.0.stiffness": K}
    no_torque = {"safety.force_gain": 0.0, "safety.force_rate": 0.0, "safety.force_damping": 0.0}
    on = _session(**kw, **no_torque)
    off = _session(**kw, **no_torque, **{"safety.landing_force": 0.0})
    torque_only = _session(**kw, **{"safety.landing_force": 0.0})
    limit = 2.0 * on["operator_push_peak_N"] + 1.0
    assert off["sustained_force_max_N"] > limit
    assert on["sustained_force_max_N"] < (limit if K < 50_000.0 else limit + 0.2), on["problems"]
    assert on["sustained_force_max_N"] < off["sustained_force_max_N"] - 1.0
    assert torque_only["sustained_force_max_N"] < limit, torque_only["problems"]
    assert _session(**kw)["healthy"]


@pytest.mark.slow
def test_a_drifting_reading_is_let_go_at_the_pull_away():
    """0.05 N/s of drift during a 14 s hold moves x^_e out with the follower; the release counts
    the withdrawal from the onset point too (past F_onset / K^ once K^ is trusted), so no
    contact state outlives the pull-away by 0.3 s (it was 8.6 s)."""
    m = _session(**{"sensor.bias": -1.0, "sensor.drift": 0.05})
    assert m["false_contact_max_s"] <= 0.3 and m["contacts_n"] >= 2 and m["contacts_admittance_all"]
    # and K^ stays: the drift moves the estimator's offset (a random walk), not K^ (it ended
    # 47 % low with exponential forgetting; measured now 5.7-6.0 % low, from the pull-away)
    assert all(c["K_rel_error_end"] <= 0.10 for c in m["contacts"]), m["problems"]
    fo = _session(**{"sensor.bias": -1.0, "sensor.drift": 0.05}, **OLD_ESTIMATOR)
    assert max(c["K_rel_error_end"] for c in fo["contacts"]) > 0.3



@pytest.mark.slow
@pytest.mark.parametrize("case, K_err_old", [
    # 0.3 N of noise on 50 000 N/m: the first touch bounces 0.6 mm off the surface, its
    # zero-force samples passed the force freeze on noise, and the forgetting estimator's short
    # memory kept them (K^ ended 63 % low; since 2026-12-17 a closed gate sends the axis back to
    # learning, which rescues that estimator here too: 1.0 % off, so no "before" is checked)
    ({"sensor.noise_std": 0.3, "follower.perturbation.payload_kg": 0.0, "objects.0.stiffness": 50_000.0}, None),
    # 0.3 N of noise on 50 N/m (71 % low)
    ({"sensor.noise_std": 0.3, "follower.perturbation.payload_kg": 0.0, "objects.0.stiffness": 50.0}, 0.3),
    # no follower compensator on 50 000 N/m: 0.008 mm of penetration range (13.9 % off before;
    # with forgetting = 1 the paper's prior P(0) = 1e4 would never fade and held K^ at 4 800 N/m)
    ({"follower.perturbation.payload_kg": 0.0, "follower.compensator.enabled": False,
      "objects.0.stiffness": 50_000.0}, 0.1),
    # a 100 mm/s first touch on 50 000 N/m, then a 0.5 N rest (0.01 mm deep): behind the
    # debounced onset point, so only the last position before the touch lets it update
    ({"objects.0.stiffness": 50_000.0, "operator.approach_speed": 0.0357,
      "operator.actions.2.profile": [[0.0, 0.5], [13.5, 0.5], [14.0, 0.0]]}, None),
])
def test_k_hat_is_right_where_the_spring_damper_law_holds(case, K_err_old):
    """K and B constant with the offset a random walk (guard d), samples only in contact, inside
    the surface, where the model predicts a push (guard e): every contact reaches admittance with
    K^ within 10 % (paper-envelope variants 51, 48, 39, 30)."""
    m = _session(**case)
    assert m["contacts_admittance_all"], m["problems"]
    assert all(c["K_rel_error_end"] <= 0.10 for c in m["contacts"]), m["problems"]
    if K_err_old is not None:  # the estimator before
        old = _session(**case, **OLD_ESTIMATOR)
        assert max(c["K_rel_error_end"] for c in old["contacts"]) > K_err_old


@pytest.mark.slow
def test_the_relaxed_gate_engages_the_admittance_under_heavy_noise():
    """0.3 N of noise on 500 N/m: a still light touch never reaches the 1 % K^ standard error.
    After 0.5 s the gate accepts 5 %, every contact reaches admittance and K^ ends within 10 %
    (measured 0.86 and 1.04 s after the onsets). With the relaxed limit off the learning phase's
    probe still excites the estimate to 1 % (2.6 and 3.3 s); with the probe off too the gate
    stays shut. Every contact learns afresh here (``retouch_prior`` off); with the defaults the
    second contact starts from the first one's estimate and also engages within 10 %."""
    default = _session(**{"sensor.noise_std": 0.3})
    assert default["contacts_n"] >= 2 and default["contacts_admittance_all"], default["problems"]
    assert all(c["K_rel_error_end"] <= 0.10 for c in default["contacts"])
    noise = {"sensor.noise_std": 0.3, "estimator.retouch_prior": False}
    m = _session(**noise)
    assert m["contacts_n"] >= 2 and m["contacts_admittance_all"], m["problems"]
    assert all(c["K_rel_error_end"] <= 0.10 for c in m["contacts"])
    strict = _session(**noise, **{"estimator.gate_relaxed_k_std": 0.0})
    assert strict["contacts_admittance_all"], strict["problems"]
    assert all(c["K_rel_error_end"] <= 0.03 for c in strict["contacts"])
    assert min(c["admittance_after_s"] for c in strict["contacts"]) > max(c["admittance_after_s"] for c in m["contacts"])
    shut = _session(**noise, **{"estimator.gate_relaxed_k_std": 0.0, "selection.probe_noise_k": 0.0})
    assert not shut["contacts_admittance_all"]


@pytest.mark.slow
def test_a_soft_object_under_heavy_noise_is_pressed_only_inside_a_registered_contact():
    """0.3 N of noise on 50 N/m, no follower compensator: the drift test reads the slow force
    average, so the object's slow rise is not re-tared away (measured before: 2.9 s pressing
    unregistered, 20 short contacts, 9 N sustained)."""
    m = _session(**{"sensor.noise_std": 0.3, "objects.0.stiffness": 50.0, "follower.perturbation.payload_kg": 0.0,
                    "follower.compensator.enabled": False})
    assert m["unhandled_contact_max_s"] <= 0.1 and m["false_contact_max_s"] <= 0.3
    assert m["contacts_n"] <= 4 and m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0


# ------------------------------------------------------------------ the torque-level force limit


def test_torque_level_force_limit_law():
    """One tick of blocks.reference.force_limit_torque against its docstring's law, by hand:
    over the limit (P, damper, integral), pressing below it (the integral unwinds), lifted off
    (the integral holds back, decaying over 1 s), and the PID integral held while it acts."""
    from teleadapt.blocks.reference import _FORCE_LIMIT_SHARE, force_limit_torque
    from teleadapt.blocks.selection import selection_params

    sp = selection_params(max_force=12.0, force_gain=1.5, force_rate=20.0, force_damping=800.0)
    dt = 1e-3
    normal = np.array([-1.0, 0.0, 0.0])  # the object's inward normal is -x
    has = np.array([True, False, False])
    J = np.array([[0.2, -0.1, 0.05], [0.3, 0.4, 0.0], [0.0, 0.1, 0.6]])
    rob = np.zeros((3, 15))
    rob[:, 12] = 5.0 / _FORCE_LIMIT_SHARE  # the reference layer's limit; the torque layer holds 0.90 of it: 5 N
    e = np.array([0.01, -0.02, 0.03])
    push = np.zeros(3)

    rob[0, 10] = 0.6  # where the touch began
    onset_out = 0.6 + sp.exit_margin  # exit_margin outside it (the inward normal is -x)

    def tick(F_n, v_n, x=0.6):
        tau, ei = np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.5, 0.5])
        F = np.array([-F_n, 7.0, 9.0])  # large forces on the axes without an object: ignored
        X = np.array([x, 0.0, 0.0])
        Xd = np.array([-v_n, 1.0, 1.0])
        acted = force_limit_torque(sp.force_gain, sp.force_rate, sp.force_damping, sp.max_force, sp.exit_margin,
                                   normal, has, F, X, Xd, rob, J, tau, ei, e, dt, push)
        return acted, tau, ei

    z0 = 0.0
    acted, tau, ei = tick(8.0, 0.01)  # 3 N over, moving in at 10 mm/s
    z1 = z0 + 20.0 * 3.0 * dt
    p = z1 + 1.5 * 3.0 + 800.0 * 0.01
    assert acted and rob[0, 13] == pytest.approx(z1) and push[0] == pytest.approx(p) and push[1] == push[2] == 0.0
    np.testing.assert_allclose(tau, np.array([1.0, 2.0, 3.0]) - J[0] * (-1.0) * p)
    np.testing.assert_allclose(ei, 0.5 - e * dt)
    tick(20.0, -0.01)  # 15 N over, moving out: the integral takes at most max_force (12 N) times its rate
    z2 = z1 + 20.0 * 12.0 * dt
    assert rob[0, 13] == pytest.approx(z2) and push[0] == pytest.approx(z2 + 1.5 * 15.0)
    tick(4.0, 0.01)  # pressing 1 N below the limit: no P or damper, the integral unwinds
    z3 = z2 - 20.0 * 1.0 * dt
    assert rob[0, 13] == pytest.approx(z3) and push[0] == pytest.approx(z3)
    acted, tau, ei = tick(0.0, 0.0)  # lifted off: the integral holds back and decays
    z4 = z3 * (1.0 - dt / 1.0)
    assert acted and rob[0, 13] == pytest.approx(z4) and push[0] == pytest.approx(z4)
    tick(0.0, 0.0, x=onset_out + 1e-4)  # withdrawn exit_margin from the onset point: lets go over 20 ms
    z5 = z4 * (1.0 - dt / 0.02)
    assert rob[0, 13] == pytest.approx(z5)
    rob[0, 13] = 9e-4
    acted, tau, ei = tick(0.0, 0.0)  # under 1 mN: zero, nothing acts
    assert not acted and rob[0, 13] == 0.0
    rob[0, 13] = 0.0
    acted, tau, ei = tick(4.0, 0.05)  # below the limit with nothing held: nothing happens
    assert not acted and push[0] == 0.0
    np.testing.assert_array_equal(tau, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ei, [0.5, 0.5, 0.5])


@pytest.mark.slow
def test_torque_level_limit_bounds_the_force_of_a_follower_that_does_not_track():
    """A 10 kg tool without the follower's compensator runs 10-35 mm from its reference. The
    reference-level layer alone held 12.7 N on 20 000 N/m and 6.3 N on 2000 N/m (68 N and
    12.2 N before the reference stayed put at a leading follower's touch, 2026-12-17); with
    the torque-level limit both stay under twice the operator's peak push plus 1 N (measured
    5.34 N against 5.42 N, 5.35 N against 5.41 N)."""
    tool = {"follower.perturbation.payload_kg": 10.0, "follower.compensator.enabled": False}
    no_torque = {"safety.force_gain": 0.0, "safety.force_rate": 0.0, "safety.force_damping": 0.0}
    for K in (20_000.0, 2000.0):
        stiff = {"objects.0.stiffness": K}
        off = _session(**tool, **stiff, **no_torque)
        assert off["sustained_force_max_N"] > 2.0 * off["operator_push_peak_N"] + 1.0, K
        m = _session(**tool, **stiff)
        assert m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0, K
        assert m["unhandled_contact_max_s"] <= 0.1 and m["healthy"], (K, m["problems"])


@pytest.mark.slow
def test_a_follower_ahead_of_its_reference_touches_at_the_approach_speed_without_a_jump():
    """A 10 kg tool without the follower's compensator sags 9-14 mm ahead of its reference
    along object 1's normal. Before 2026-12-17 it struck 50 000 N/m at the operator's 181 mm/s
    (the reference still 9 mm away), and the learning phase then moved the reference those 9 mm
    to the contact point in one tick, taking away the servo's pull that held the sag: 12.07 N
    over the first 100 ms. Now the approach limit acts wherever the follower leads by more than
    safety.lead_margin, and the reference stays where it was at the touch (measured 5.07 N
    against 5.42 N). Since the torque-level limit's gain of 10 the run without the rule holds its
    100 ms mean within the bound too (4.90 N against 5.39 N; 6.42 N with the gain of 3), but it
    still strikes at 181 mm/s and peaks at 32.6 N, against 20 mm/s and 8.5 N with the rule."""
    tool = {"follower.perturbation.payload_kg": 10.0, "follower.compensator.enabled": False,
            "objects.0.stiffness": 50_000.0}
    off_tr = simulate(load_scenario(SESSION).override({**tool, "safety.lead_margin": 0.0}))
    off = compute_metrics(off_tr)
    F_off = np.asarray(off_tr["F_e"])[:, 0]
    assert np.asarray(off_tr["Xd_f"])[int(np.flatnonzero(F_off > 0.0)[0]) - 1, 0] > 0.1  # the operator's pace
    tr = simulate(load_scenario(SESSION).override(tool))
    m = compute_metrics(tr)
    assert m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0 and m["healthy"], m["problems"]
    assert off["peak_force_N"] > 3.0 * m["peak_force_N"]
    F = np.asarray(tr["F_e"])[:, 0]
    Xd_f = np.asarray(tr["Xd_f"])[:, 0]
    X_r = np.asarray(tr["X_r"])[:, 0]
    sel = np.asarray(tr["sel"])[:, 0]
    first = int(np.flatnonzero(F > 0.0)[0])
    assert Xd_f[first - 1] <= 0.02 * 1.1  # safety.approach_speed_max, the follower's own speed
    enter = int(np.flatnonzero(sel > 0.5)[0])
    assert abs(X_r[enter] - X_r[enter - 1]) < 5e-4  # was 8.6 mm in one tick


@pytest.mark.slow
def test_a_slow_approach_keeps_its_light_touch_while_the_operator_advances():
    """At 1 mm/s the operator pushes 0.06 N through the soft leader, under leave_force (0.1 N).
    The learning phase took that for letting go: the follower waited 0.05 mm off 20 000 N/m at
    zero force for 1.4 s while the mapped leader went 0.8 mm in, and the second contact never
    reached admittance (envelope variant 24). While the mapped leader is ahead and advancing it
    keeps its light touch: both contacts reach admittance, the second within 0.5 s (measured
    0.13 s). Since 2026-12-22 the release back-off comes back at the force's pace and is kept
    through the hand-on: the second contact is handed on after 0.445 s, and the follower then
    waits 0.70 s off the surface while 0.56 mm of back-off comes back at 1.7 mm/s (30 (1.1 N) /
    20 000 N/m, the operator pushing 0.08 N), pressing from there on."""
    tr = simulate(load_scenario(SESSION).override({
        "objects.0.stiffness": 20_000.0, "operator.approach_speed": 0.000357,
        "operator.actions.2.profile": [[0.0, 0.5], [13.5, 0.5], [14.0, 0.0]]}))
    m = compute_metrics(tr)
    assert m["healthy"], m["problems"]
    assert len(m["contacts"]) == 2 and all(c["admittance"] for c in m["contacts"])
    c2 = m["contacts"][1]
    assert c2["admittance_after_s"] < 0.5
    t = np.asarray(tr["t"])
    F = np.asarray(tr["F_e"])[:, 0]
    sel = np.asarray(tr["sel"])[:, 0]
    adm = (t >= c2["t_start_s"]) & (t < c2["t_start_s"] + c2["duration_s"]) & (sel == 2)
    touch = int(np.flatnonzero(adm & (F > 0.0))[0])
    assert t[touch] - t[np.flatnonzero(adm)[0]] < 0.8  # the back-off back at the force's pace
    after = adm & (t >= t[touch])
    assert np.mean(F[after] > 0.0) > 0.9  # then pressing, not waiting off the surface


def test_actuator_limits_hold_the_omnis_tip_force_and_the_pumas_joint_torques():
    """``safety.leader_force_max``: the force the Omni's command renders at the stylus,
    ``J^-T tau_l`` (J of the robot model at the state the controller saw), stays within the
    rating at every tick (the paper's object-1 case commands up to 8.3 N at the start without it);
    ``safety.follower_torque_max`` clips each PUMA joint command."""
    from teleadapt.scenario import load_scenario
    from teleadapt.sim import models, simulate

    sc = load_scenario("paper-ideal-object1").override({"duration": 3.0})
    arm = models(sc)["leader_nominal"]

    def tip(tr):
        q = np.concatenate([np.asarray(sc.leader.q0, float)[None], tr["q_l"][:-1]])
        return np.array([np.linalg.norm(np.linalg.solve(arm.jacob0(q[k]).T, tr["tau_l"][k])) for k in range(len(q))])

    free = tip(simulate(sc))
    assert free.max() > 5.0
    tr = simulate(sc.override({"safety.leader_force_max": 3.3, "safety.follower_torque_max": [40.0, 20.0, 40.0]}))
    F = tip(tr)
    assert F.max() <= 3.3 * (1 + 1e-9) and F.max() > 3.2  # the start's pull reaches the rating
    tf = np.abs(tr["tau_f"]).max(axis=0)  # joint 2 holds the arm against gravity with 24-28 N m
    assert tf[1] == 20.0 and tf[0] < 40.0 and tf[2] < 40.0


def test_the_omnis_continuous_rating_holds_its_heat_state_and_a_held_force():
    """``safety.leader_force_continuous``: the heat state ``heat_l`` is the rendered tip force's
    square low-passed (``H += (|F|^2 - H) dt / tau``, recomputed here from ``tau_l`` through the
    model's ``J^-T``); at every tick the stylus force is within the derated peak,
    ``sqrt(3.3^2 - (3.3^2 - 0.88^2) min(H / 0.88^2, 1))``; with a 2 N push held for 4 s (heat time
    constant 0.5 s) the heat settles at the rating's square and the force at 0.88 N. Bursts up
    to the 3.3 N peak stay allowed while cold."""
    from teleadapt.scenario import load_scenario
    from teleadapt.sim import models, simulate

    sc = load_scenario("paper-ideal-object1").override(
        {"duration": 9.0, "safety.leader_force_max": 3.3, "safety.leader_force_continuous": 0.88,
         "safety.leader_heat_tau_s": 0.5})
    arm = models(sc)["leader_nominal"]
    tr = simulate(sc)
    q = np.concatenate([np.asarray(sc.leader.q0, float)[None], tr["q_l"][:-1]])
    F = np.array([np.linalg.norm(np.linalg.solve(arm.jacob0(q[k]).T, tr["tau_l"][k])) for k in range(len(q))])
    H = tr["heat_l"]
    c = sc.dt / 0.5
    H_prev = np.concatenate([[0.0], H[:-1]])
    np.testing.assert_allclose(H, H_prev + (F ** 2 - H_prev) * c, rtol=1e-9, atol=1e-12)
    lim = np.sqrt(3.3 ** 2 - (3.3 ** 2 - 0.88 ** 2) * np.minimum(H_prev / 0.88 ** 2, 1.0))  # the derating
    assert np.all(F <= lim * (1 + 1e-9))
    held = (tr.t >= 6.2) & (tr.t < 8.0)  # the push (2 N) held: the motors at the rating
    assert np.linalg.norm(tr["F_h"][held], axis=1).min() > 1.5
    np.testing.assert_allclose(F[held], 0.88, rtol=1e-3)
    assert F[H_prev < 0.1].max() > 3.2  # cold, the start's pull reaches the peak rating
    assert H.max() <= 0.88 ** 2 * (1 + 1e-9)  # the heat never passes the rating's square


def test_a_clipped_command_does_not_wind_up_the_pid_integral():
    """Anti-windup: in every tick whose command an actuator limit clips (the PUMA's joint torque,
    the Omni's tip force), the PID integral of eq. 11 / 29 keeps its value; without a limit it
    grows by ``e dt`` each tick."""
    from teleadapt.loop import N_REC, advance
    from teleadapt.scenario import load_scenario
    from teleadapt.sim import build

    def integrals(override, n=50):
        b = build(load_scenario("paper-ideal-object1").override({"duration": 1.0, **override}))
        rec = np.full((n, N_REC), np.nan)
        advance(b.params, b.state, rec, 5, 1, 0)  # a few ticks: the errors are non-zero
        ei_f, ei_l = b.state.follower.ei.copy(), b.state.leader.ei.copy()
        advance(b.params, b.state, rec, 20, 1, 0)
        return ei_f, b.state.follower.ei.copy(), ei_l, b.state.leader.ei.copy()

    f0, f1, l0, l1 = integrals({})
    assert np.abs(f1 - f0).max() > 1e-9 and np.abs(l1 - l0).max() > 1e-9
    f0, f1, l0, l1 = integrals({"safety.follower_torque_max": 1.0, "safety.leader_force_max": 0.01})
    np.testing.assert_allclose(f1, f0, rtol=0, atol=1e-14)  # (a + e dt) - e dt: rounding only
    np.testing.assert_allclose(l1, l0, rtol=0, atol=1e-14)


# ------------------------------------------------ 2026-12-17: drift apart from the surface, release, distrust


def _kalman4(p, x0, x, xd, f):
    """An independent reference: the Kalman filter over [K l, B v, c0, d] with regressor
    [(x - x0) / l, x' / v, 1, 1], c0 constant, d a random walk of variance q per sample from
    d(0) = 0 (P(0) = diag(p0, p0, p0, 0)), updated then walked, as guard (d) does."""
    th = np.array([p.k_prior * p.position_scale, p.b_prior * p.velocity_scale, 0.0, 0.0])
    P = np.diag([p.p0, p.p0, p.p0, 0.0])
    out = np.zeros((len(x), 3))
    for k in range(len(x)):
        h = np.array([(x[k] - x0) / p.position_scale, xd[k] / p.velocity_scale, 1.0, 1.0])
        g = P @ h
        L = g / (1.0 + h @ g)
        th = th + L * (f[k] - h @ th)
        P = P - np.outer(L, g)
        P[3, 3] += p.offset_walk
        out[k] = th[0] / p.position_scale, th[2], th[2] + th[3]
    return out


def test_the_surface_is_the_offset_at_the_onset_and_the_walk_since_is_drift():
    """Guard (d)'s fixed point: the estimator's c0 (the offset at the reset, smoothed by every
    later update) equals an independent 4-state Kalman filter's constant offset, its K^ and walked
    offset c that filter's; and under a drifting reading x^_e = x0 - c0 / K^ stays on the object
    while x0 - c / K^ runs out with the drift (what moved the surface, and with it the follower, before)."""
    from teleadapt.blocks.estimator import C0, OUT_XE, THETA

    K, B, xe, drift = 800.0, 5.0, 0.6, 0.05
    n = 6000
    t = np.arange(n) * DT
    pen = 1e-3 * (1.0 + 0.5 * np.sin(2 * np.pi * 2.0 * np.minimum(t, 1.0)))  # excited for 1 s, then held
    x = xe + pen
    xd = np.gradient(pen, DT)
    rng = np.random.default_rng(3)
    f = K * pen + B * xd + drift * np.maximum(t - 1.0, 0.0) + 0.05 * rng.standard_normal(n)
    p = wrls(forgetting=1.0, p0=1e8, p_max=1.0, force_threshold=0.0, offset_walk=DT ** 2)
    x0 = x[0]
    st = estimator_state(p, x0)
    ours = np.zeros((n, 3))
    out = np.zeros(N_OUT)
    for k in range(n):
        estimator_step(p, st, 0, x[k], xd[k], f[k])
        ours[k] = st[0, THETA] / p.position_scale, st[0, C0], st[0, THETA + 2]
    ref = _kalman4(p, x0, x, xd, f)
    np.testing.assert_allclose(ours[100:], ref[100:], rtol=1e-6, atol=1e-9)
    estimator_outputs(p, st, 0, out)
    k_hat = out[0]
    assert abs(k_hat - K) / K < 0.02
    assert abs(out[OUT_XE] - xe) < 2e-5  # on the object, within 0.02 mm
    walked = x0 - st[0, THETA + 2] / k_hat
    assert xe - walked > 2e-4  # the drift's 0.25 N over 800 N/m: 0.31 mm out


def test_the_second_push_presses_in_admittance_under_drift():
    """envelope-interior variant 20 (0.23 N of noise, 0.039 N/s of drift, 7.2 kg, 1480 N/m,
    0.5 N first push): the drifted reading ran K^ down to gate_k_min during the pull-away and
    the axis stayed in admittance on it, so the second, 2 N push held the follower 5 mm off the
    object (true force 0 for 6 s). Now the pull-away's samples are not used (the trusted
    release, and a sample counts only where the contact push predicted without the drift walked
    since the onset reaches 0.35 of the entry threshold): the second push presses the object, in
    admittance, on an estimate that never needed distrust (K^ ends within 10 % with the offset
    memory of 0.3 s; 23 % off with 1 s, 53 % before)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    v = p.variants[20]
    assert v["sensor.drift"] > 0.035 and 1000 < v["objects.0.stiffness"] < 2000
    tr = simulate(p.scenarios[20])
    t, fe = tr.t, tr["F_e"][:, 0]
    second = (t > 19.0) & (t < 23.5)
    assert fe[second].mean() > 1.0
    assert tr["sel"][second, 0].min() == 2  # the second push in admittance
    m = compute_metrics(tr)
    assert m["false_contact_max_s"] <= 0.3 and m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0


def test_a_distrusted_estimate_learns_again():
    """A trusted estimate whose gate closes sends the axis from admittance back to learning
    (EV_DISTRUST), bumpless, with the estimator reset: the next samples teach it again and K^
    ends within 10 %. Until the morning of 2026-12-22 this was envelope-interior variant 13 with
    an offset memory of 1 s, then variant 26 with the defaults; with the two safety layers
    holding one level (that afternoon) neither takes the path, and of the three interior draws
    two variants do. This is envelope-interior-s2 variant 34 (2.1 kg with both the follower's
    compensator and a 0.01 N/s drift, 151 N/m): its second contact is distrusted at 20.71 s
    (K^ 136 -> 0), the reference 1.06 mm outside the onset point, where the limiter's floor on
    the learning phase's penetration jumped it in until learning started where the reference is;
    the contact ends 0.1 % off (measured). Since the estimate holds the drift rate
    (``estimator.drift_rate_std``, 2026-12-22 afternoon) its gate no longer closes there (both contacts
    end within 1e-5 of K): the path is taken with the rate off, at 20.94 s."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s2.toml")
    assert p.variants[34]["follower.compensator.enabled"]
    m0 = compute_metrics(simulate(p.scenarios[34]))
    assert m0["healthy"] and all(c["admittance"] and c["K_rel_error_end"] < 1e-3 for c in m0["contacts"])
    tr = simulate(p.scenarios[34].override({"estimator": {"drift_rate_std": 0.0}}))
    sel = tr["sel"][:, 0]
    k = np.flatnonzero((sel[1:] == 1) & (sel[:-1] == 2)) + 1  # admittance -> learning
    assert len(k) == 1 and tr["gate"][k[0], 0] == 0.0
    x_r = tr["X_r"][:, 0]
    assert np.abs(np.diff(x_r[k[0] - 5:k[0] + 5])).max() < 1e-4  # bumpless
    m = compute_metrics(tr)
    assert m["healthy"], m["problems"]
    last = m["contacts"][-1]
    assert last["t_start_s"] < tr.t[k[0]] < last["t_start_s"] + last["duration_s"] and last["admittance"]
    assert last["K_rel_error_end"] < 0.1

def test_the_pull_away_of_a_drifted_hold_keeps_the_estimate():
    """envelope-interior variant 30 (0.033 N/s of drift, 723 N/m, a light second contact): at
    the pull-away the follower leaves the surface while the reading stays at the drift walked
    since the contact's onset (0.23 N on average, under 0.08 N of noise). The walked estimate predicted that reading as a push,
    and those samples ran K^ from 568 to 363 N/m in 0.5 s; the contact push without the walk
    predicts none, and K^ holds while the follower withdraws (the run healthy). Since 2026-12-22
    the release at the trusted surface takes that walked drift out of the reading, and the
    contact ends at 24.73 s, 0.5 mm out (0.43 mm past 24.75 s before); since the offset walks
    through held samples in admittance the walk holds more of the drift and it ends at 24.72 s,
    0.43 mm out, the follower having withdrawn 0.39 mm in the window; with the drift rate in the
    estimate (2026-12-22 afternoon) at 24.713 s, 0.25 mm out, withdrawn 0.32 mm."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    tr = simulate(p.scenarios[30])
    t = tr.t
    sel = tr["sel"][:, 0]
    end = t[np.flatnonzero((t > 24.0) & (sel == 0))[0]]  # the release
    assert 24.6 < end < 24.75
    w = (t > 24.35) & (t < end)
    assert np.all(tr["sel"][w, 0] == 2) and tr["F_em"][w, 0].mean() > 0.2 and np.all(tr["F_e"][w, 0] == 0.0)
    assert tr["X_f"][w, 0].max() - tr["X_f"][w, 0].min() > 3e-4  # the follower withdraws
    assert np.ptp(tr["K_hat"][w, 0]) == 0.0
    assert compute_metrics(tr)["healthy"]


def test_a_light_hold_with_a_residual_bias_keeps_its_estimate():
    """envelope-interior variant 13 (10 kg tool, 2266 N/m, 0.5 N pushes, 0.009 N/s of drift):
    the second contact's operator barely pushes (0.02-0.05 N) and the follower hovers at the
    surface, where the reading is the residual bias (0.15 N). Samples outside the object but
    inside the walked estimate ran K^ from 684 to 10 N/m, and the admittance then struck the
    object at 6.6 N (6.09 N sustained against a 2 N bound). Now a sample counts only where the
    estimate predicts at least 0.35 of the entry threshold as the contact's push (without the
    drift walked since the onset): K^ ends 5.6 % off (14.5 % with the walked offset, 70 % before
    the threshold), with the offset memory of 1 s. With the default 0.3 s the force stays
    bounded (1.47 N against 2 N), but K^ ends 83 % off: a known failure (docs/robustness.md)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    m = compute_metrics(simulate(p.scenarios[13]))
    assert m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0
    m = compute_metrics(simulate(p.scenarios[13].override({"estimator.offset_memory": 1.0})))
    assert m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0
    assert all(c["K_rel_error_end"] < 0.1 for c in m["contacts"] if c["admittance"]), m["problems"]


def test_a_contact_the_operator_does_not_push_is_not_asked_for_admittance():
    n = 3000
    sel, fe, xf, xm = (np.zeros((n, 3)) for _ in range(4))
    fh = np.zeros((n, 3))
    xf[:, 0] = xm[:, 0] = 0.6005
    fe[:, 0] = 0.3
    sel[0:1000, 0] = 1.0  # contact 1: 1 s of a light touch, the operator pushing 0.15 s of it
    fh[0:150, 0] = 0.5
    sel[2000:3000, 0] = 1.0  # contact 2: the same, pushed 0.3 s
    fh[2000:2300, 0] = 0.5
    h = health_metrics(_trace(n, sel=sel, fe=fe, xf=xf, xm=xm, fh=fh))
    c1, c2 = h["contacts"]
    assert c1["pushed_s"] == pytest.approx(0.15) and c2["pushed_s"] == pytest.approx(0.3)
    text = " ".join(h["problems"])
    assert "contact 2" in text and "never engaged the admittance" in text
    assert "contact 1" not in text


def test_the_learning_probe_opens_the_gate_of_a_light_noisy_touch():
    """envelope-interior variant 46 (0.16 N of noise, 8.3 kg, 205 N/m, a 0.5 N first push):
    the learning phase's light touch is constant, so nothing moves the penetration and K^'s
    standard error stays 8-10 % (the relaxed gate asks for 5 %) for the whole 13 s contact. The
    probe's dither (2 sigma of the noise, 4 Hz, after 0.5 s with the gate shut) excites it: the
    gate opens, K^ ends within 10 %, and the dither's crest stays under the force limit. Off
    (``probe_noise_k = 0``) the gate stays shut through the contact."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    v = p.variants[46]
    assert v["sensor.noise_std"] > 0.15 and v["operator.actions.2.profile"][0][1] == 0.5
    first = []
    for k in (2.0, 0.0):
        tr = simulate(p.scenarios[46].override({"selection": {"probe_noise_k": k}}))
        m = compute_metrics(tr)
        first.append((tr, m, m["contacts"][0]))
    (tr, m, c), (_, m_off, c_off) = first
    assert c_off["duration_s"] > 10.0 and not c_off["admittance"]  # shut for the whole contact
    assert c["admittance"] and c["admittance_after_s"] < 4.0 and c["K_rel_error_end"] <= 0.10
    assert m["healthy"], m["problems"]
    # the probe ran before the gate opened: the follower's position moved at 4 Hz there
    t = tr.t
    k0 = np.searchsorted(t, c["t_start_s"])
    k1 = k0 + int(round(c["admittance_after_s"] / tr.meta["dt"]))
    xd = tr["Xd_r"][k0:k1, 0]
    assert np.abs(xd).max() > 0.005
    # under the force limit (2 x 0.5 N + 1 N) through the learning phase, and sustained too
    fe = tr["F_e"][k0:k1, 0]
    assert fe.max() < 2.0 and m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0


def test_a_released_light_touch_lets_go_by_its_estimate():
    """envelope-interior variant 46 again, its first contact's release (16.4 s): the reading
    carries 0.3 N of drift out, and before the withdrawal that ends a learning contact counted
    the full exit_margin (5 mm at the release's 10 mm/s: a contact state 0.39 s with nothing
    inside). Now it counts from the surface the untrusted estimate puts F_onset / K^ outside
    the onset point (its lower bound), once K^'s standard error is under 25 %; with the probe
    off the gate stays shut there and this path alone ends it."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    tr = simulate(p.scenarios[46].override({"selection": {"probe_noise_k": 0.0}}))
    m = compute_metrics(tr)
    c = m["contacts"][0]
    assert not c["admittance"] and 16.0 < c["t_start_s"] + c["duration_s"] < 16.8
    assert m["false_contact_max_s"] <= 0.3


def test_no_contact_begins_while_the_follower_withdraws():
    """envelope-interior variant 38 (0.23 N of noise, 0.034 N/s of drift, 64 N/m): at the end
    of the second push the follower withdraws at 20 mm/s and the reading carries 0.2-0.3 N of
    the contact's drift out; a noise peak entered a new contact 40 ms after the release, held
    0.5 s with nothing inside. A static object's force only falls while the follower leaves it:
    no entry while it withdraws faster than 5 mm/s."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    tr = simulate(p.scenarios[38])
    m = compute_metrics(tr)
    assert m["false_contact_max_s"] <= 0.3 and m["unhandled_contact_max_s"] <= 0.1
    assert all(c["t_start_s"] < 24.3 for c in m["contacts"])  # nothing after the release


def test_a_retouch_starts_from_the_last_trusted_estimate():
    """envelope-interior variants 13 and 55 (follower compensator on). 13: 0.076 N of noise,
    -0.55 N of bias, 2266 N/m; its second contact only rests on the object while the tare is
    0.13 N off, and learnt afresh the gate opened on the hover's samples at 772 N/m (K^ ended
    83 % off). 55: 0.19 N of noise on 54 N/m; its third contact, 0.68 s long, ended before a
    fresh estimate's gate opened. Started from the last trusted estimate (``retouch_prior``)
    every pushed contact engages the admittance with K^ within 10 %; a re-touch the operator does
    not push stays in the learning phase. Since 2026-12-22 (the release back-off's return at the
    force's pace) variant 13 learnt afresh ends within 10 % as well (0.6 %): only 55 still needs
    the prior."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior.toml")
    for idx in (13, 55):
        runs = {}
        for on in (True, False):
            tr = simulate(p.scenarios[idx].override({"estimator": {"retouch_prior": on}}))
            runs[on] = compute_metrics(tr)
        m, m_off = runs[True], runs[False]
        assert m["healthy"], (idx, m["problems"])
        if idx == 55:
            assert not m_off["healthy"]  # the failure the prior mends
        for c in m["contacts"]:
            if c["pushed_s"] > 0.1:
                assert c["admittance"] and c["K_rel_error_end"] <= 0.10, (idx, c)
            else:
                assert not c["admittance"], (idx, c)
        if idx == 55:
            # the pushed re-touch after the pull-away (found by time, not by its index: a brush
            # of the surface before it is a contact of its own since 2026-12-22's afternoon);
            # measured: admittance 0.063 s after the onset (off: never, in 0.48 s)
            def late(mm):
                return [c for c in mm["contacts"] if c["object"] == 1 and c["t_start_s"] > 20 and c["pushed_s"] > 0.1]

            (c,), (c_off,) = late(m), late(m_off)
            assert c["admittance_after_s"] < 0.2 and not c_off["admittance"]


def test_a_released_trusted_contact_ends_at_its_surface():
    """envelope-interior-s2 variant 37 (9.1 kg without the follower's compensator, 8514 N/m,
    0.036 N/s of drift): after the second pull-away the drifted reading stays at 0.2-0.38 N while
    the follower is 0.42 mm outside the trusted surface, where the trusted K^ would read -3.5 N.
    Counted from the onset point the sagging follower took 0.5 s to creep out the 1 mm; at the
    trusted surface (plus what the reading could press it in, plus 0.25 mm) the contact ends at
    once: no false contact over 0.1 s (measured 0.062 s, 0.515 s before)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s2.toml")
    v = p.variants[37]
    assert not v["follower.compensator.enabled"] and v["sensor.drift"] > 0.03
    m = compute_metrics(simulate(p.scenarios[37]))
    assert m["healthy"], m["problems"]
    assert m["false_contact_max_s"] < 0.1


def test_a_soft_trusted_release_reads_the_reading_less_its_drift():
    """envelope-interior-s2 variant 47 (98 N/m, 0.011 N/s of drift, 0.054 N of noise): after a
    15 s hold the reading carries 0.17-0.25 N of drift out of the contact. Floored at the entry
    threshold (0.3 N, 3 mm on 98 N/m) and with the drift in it, the release at the trusted
    surface waited until the follower was 3.3 mm out: 0.35 s of contact state with nothing
    inside. The slow average less the drift the estimate's offset walked (``estimator_drift``),
    floored at its noise floor, ends it 0.11 s after the mapped leader left the object
    (0.348 s before 2026-12-22)."""
    from teleadapt.blocks import estimator as E
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s2.toml")
    v = p.variants[47]
    assert v["objects.0.stiffness"] < 100 and v["sensor.drift"] > 0.01
    tr = simulate(p.scenarios[47])
    m = compute_metrics(tr)
    assert m["healthy"], m["problems"]
    assert m["false_contact_max_s"] < 0.15
    # the walked drift is what the reading held at the release
    st = E.estimator_state(E.wrls(offset_walk=1e-5))
    st[0, E.THETA + 2], st[0, E.C0] = 0.4, 0.15
    assert E.estimator_drift(E.wrls(offset_walk=1e-5), st, 0) == pytest.approx(0.25)
    assert E.estimator_drift(E.wrls(), st, 0) == 0.0


def test_a_release_back_off_comes_back_at_the_force_laws_pace():
    """envelope-interior-s2 variant 44 and envelope-interior variant 33 (both compensators off,
    a sagging 1.7 / 3.2 kg tool on 17 000 / 18 000 N/m, an operator whose push never exceeds
    0.12 N): each time the learning phase stopped releasing, what was left of its back-off came
    back at 25 mm/s and ran the sagging follower 0.3-0.9 mm into the object: 2.1-2.6 N spikes,
    1.50 and 1.21 N sustained against bounds of 1.24 and 1.18 N. It now waits for the safety
    back-off and comes back no faster than the safety law lets the force rise to its limit:
    0.99 and 0.90 N (measured), both runs healthy."""
    from teleadapt.sweep import plan

    for spec, i, bound_share in (("envelope-interior-s2.toml", 44, 0.85), ("envelope-interior.toml", 33, 0.85)):
        p = plan(ROOT / "sweeps" / spec)
        v = p.variants[i]
        assert not v["follower.compensator.enabled"] and v["objects.0.stiffness"] > 15000
        m = compute_metrics(simulate(p.scenarios[i]))
        assert m["healthy"], (spec, i, m["problems"])
        assert m["sustained_force_max_N"] < bound_share * (2 * m["operator_push_peak_N"] + 1), (spec, i)


def test_the_reference_does_not_go_deeper_while_the_torque_layer_holds_the_force():
    """envelope-interior-s3 variant 5 (both compensators off, a 6.6 kg tool, 2168 N/m, a 5 N
    push): the sagging follower pressed 11.3 N (100 ms mean, 11.33 N peak) against the bound
    of twice the push plus 1 N, 11.0 N. The torque-level layer holds the force at 0.9 of the
    limit (9.9 N) while the reference-level back-off returned toward the limit itself and the
    admittance's reference went deeper: each pushed against the other for 0.1 s after the
    impact. Now, between the two levels the reference goes no deeper and below them the
    back-off returns toward the torque layer's level: 10.21 N sustained, 10.33 N peak, no
    impact overshoot (measured; seed 4's 14, 46 and 51, the same family, 11.1-11.3 N before,
    10.2-10.4 N now)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s3.toml")
    v = p.variants[5]
    assert not v["follower.compensator.enabled"] and v["follower.perturbation.payload_kg"] > 6
    m = compute_metrics(simulate(p.scenarios[5]))
    assert m["healthy"], m["problems"]
    bound = 2 * m["operator_push_peak_N"] + 1
    assert m["sustained_force_max_N"] < 0.95 * bound
    assert m["peak_force_N"] < 0.96 * bound
    assert m["impact_overshoot_max_s"] <= 0.05


def test_a_drifted_entry_near_a_known_surface_is_let_go_in_time():
    """Two drift or noise entries outside a surface the loop already knows, both let go within
    the issue's 0.3 s. envelope-interior-s3 variant 41 (0.24 N of noise, 25 000 N/m): a reading
    entered 3 mm outside the surface trusted at 25 600 N/m; learning from the re-touch prior,
    the release is judged against the prior's surface as a trusted contact's is, and ends it at
    once (0.616 s before). envelope-interior-s2 variant 24 (0.043 N/s of drift, 5833 N/m): a
    drifted 0.25 N entered 0.7 mm outside the object with no prior; a reading that does not fall
    over exit_margin of withdrawal is drift, and the learning release now withdraws at 20 mm/s
    (0.518 s at 10 mm/s, measured)."""
    from teleadapt.sweep import plan

    for spec, i in (("envelope-interior-s3.toml", 41), ("envelope-interior-s2.toml", 24)):
        p = plan(ROOT / "sweeps" / spec)
        assert p.variants[i]["follower.compensator.enabled"]
        m = compute_metrics(simulate(p.scenarios[i]))
        assert m["healthy"], (spec, i, m["problems"])
        assert m["false_contact_max_s"] < 0.3, (spec, i)


def test_a_released_trusted_contact_is_judged_against_its_surface_less_the_untared_drift():
    """envelope-interior-s3 variant 55 (7.7 kg without the follower's compensator, 265 N/m,
    0.037 N/s of drift) and envelope-interior-s4 variant 52 (59 N/m, 0.040 N/s): the tare pauses
    through the approach, so the reading at the onset held 0.15-0.28 N of drift, which the
    estimate took for the surface (1 mm and 2.5 mm outside the object). After the pull-away the
    release waited for the leader to pass that surface and then for the follower to be the
    reading's worth outside it again: 0.323 s and 0.311 s with nothing touched. The drift's rate,
    from the estimate's offset walk through the contact, times the tare's lag per unit rate at
    the onset tells that drift: the surface lies that much over K^ deeper (0.209 s and 0.056 s,
    measured)."""
    from teleadapt.sweep import plan

    for spec, i in (("envelope-interior-s3.toml", 55), ("envelope-interior-s4.toml", 52)):
        p = plan(ROOT / "sweeps" / spec)
        assert p.variants[i]["sensor.drift"] > 0.035
        m = compute_metrics(simulate(p.scenarios[i]))
        assert m["healthy"], (spec, i, m["problems"])
        assert m["false_contact_max_s"] < 0.3, (spec, i)


def test_a_follower_wandering_in_free_space_does_not_hold_the_tare_back():
    """envelope-interior-s2 variants 33 and 50 (0.26-0.27 N of noise, 0.044-0.050 N/s of drift):
    on object 2's axis, which the follower never touches, it wanders toward the object faster
    than 0.2 mm/s about half the time; with the tracked tare paused for that (tare_still_speed
    0.2 mm/s) its lag grew to 5 s of drift and noise entries held the contact state 0.303 s and
    0.305 s. Pausing only above 0.5 mm/s (the default): 0.080 s and 0.142 s, measured."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s2.toml")
    for i in (33, 50):
        sc = p.scenarios[i]
        assert sc.sensor.tare_still_speed == pytest.approx(5e-4)
        m = compute_metrics(simulate(sc))
        assert m["healthy"], (i, m["problems"])
        assert m["false_contact_max_s"] < 0.3, i


def test_a_hold_in_admittance_walks_the_offset_in_time():
    """envelope-interior-s6 variant 5 (978 N/m, 0.043 N/s of drift, a light push): in admittance
    the operator pushes 0.05-0.1 N, under the estimator's usable push, and its samples are held
    for 6 s while the reading drifts 0.26 N; when samples resumed, the first of them took K^ from
    933 to 545 N/m (44 % off at the end). With the offset's random walk going on through the hold
    the drift is the offset's: healthy, measured."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s6.toml")
    m = compute_metrics(simulate(p.scenarios[5]))
    assert m["healthy"], m["problems"]
    assert all(abs(c["K_rel_error_end"]) < 0.1 for c in m["contacts"] if c["admittance"])


def test_a_noise_fit_estimate_does_not_refuse_every_later_sample():
    """envelope-interior-s4 variant 16 (396 N/m, 8.9 kg with the follower's compensator, 0.19 N
    of noise, 0.032 N/s of drift): on a soft object the onset lies inside it, and ten updates
    fitted to noise there put K^ at 8 963 N/m with its surface 0.86 mm deep. Guard (e)'s
    predicted-push test then refused every sample wherever the follower pressed less deep: the
    estimate locked itself. The test now waits for K^ known to within half, and the two long
    contacts learn K: 334 and 368 N/m at their ends (measured). Their gate still stayed shut:
    the operator pushes at most 0.10 N (docs/robustness.md, "A self-locking estimate"). Since an
    operator who runs the mapped leader ahead counts as pushing (2026-12-22 afternoon) the first
    contact (13 s) and the last (2.6 s) are handed to the admittance, K^ 398.5 N/m in both."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s4.toml")
    v = p.variants[16]
    assert v["follower.compensator.enabled"] and 300 < v["objects.0.stiffness"] < 500
    m = compute_metrics(simulate(p.scenarios[16]))
    long = [c for c in m["contacts"] if c["duration_s"] > 2.0]
    assert len(long) == 2 and long[0]["duration_s"] > 10.0, m["contacts"]
    assert all(c["admittance"] and abs(c["K_hat_end"] / c["K_true"] - 1.0) < 0.02 for c in long), long


def test_a_starved_estimate_presses_until_it_learns():
    """envelope-interior-s8 variant 46 (14 500 N/m, 7.7 kg with the follower's compensator, 0.27 N
    of noise): the 3.9 s touch leaves 9 updates and the last position that did not read as a
    touch 0.031 mm deep (0.45 N), where the onset's 10-sample average crossed the threshold. The
    learning hold at the hand's 0.1-0.3 N stayed outside that point for 12 s: guard (e) took no
    sample, so no probe (it needs 50 updates) and no gate, and the contact never reached the
    admittance (measured before the rule). A contact pushed ``probe_after`` without an update now
    presses at the probe's trough (the entry threshold plus its amplitude): the first contact is
    handed on 7.6 s after its onset with K^ 1.1 % off at its end, and the next one too (measured)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s8.toml")
    v = p.variants[46]
    assert v["follower.compensator.enabled"] and 10_000 < v["objects.0.stiffness"] < 20_000
    assert v["sensor.noise_std"] > 0.25
    m = compute_metrics(simulate(p.scenarios[46]))
    first = m["contacts"][0]
    assert first["duration_s"] > 10.0 and first["admittance"], m["contacts"]
    assert all(c["admittance"] and abs(c["K_rel_error_end"]) < 0.1 for c in m["contacts"] if c["duration_s"] > 2.0)
    assert m["healthy"], m["problems"]


def test_a_starved_retouch_takes_samples_from_its_prior_surface():
    """envelope-interior-s6 variant 59 (27 100 N/m, 4.7 kg without compensators, 0.22 N of noise,
    a 5 N push): the re-touch at 19.0 s strikes at 15 mm/s (2.3 N, 0.086 mm deep) and leaves the
    last position that did not read as a touch 0.05 mm deep (1.4 N). The starved hold, raised to
    the probe's trough, presses 0.5-0.8 N, 0.02-0.03 mm deep: outside that point, so guard (e)
    took no sample for 5.2 s and the contact never reached the admittance, although the re-touch
    prior (K^ 0.2 % off) knew the surface (measured before the rule). A starved re-touch now
    takes the prior's surface as that point: handed on 2.3 s after its onset (measured)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s6.toml")
    v = p.variants[59]
    assert not v["follower.compensator.enabled"] and v["objects.0.stiffness"] > 20_000
    m = compute_metrics(simulate(p.scenarios[59]))
    retouch = [c for c in m["contacts"] if 18.9 < c["t_start_s"] < 19.1]
    assert len(retouch) == 1 and retouch[0]["duration_s"] > 2.0, m["contacts"]
    assert retouch[0]["admittance"] and abs(retouch[0]["K_rel_error_end"]) < 0.1, retouch
    assert m["healthy"], m["problems"]


def test_an_unknown_estimate_does_not_take_samples_outside_the_touch():
    """envelope-interior-s7 variant 53 (1134 N/m, 0.55 kg with the follower's compensator, 0.25 N
    of noise, 0.043 N/s of drift, a 0.5 N push): ten updates of the light touch at 5.46 s put K^ at
    300-1300 N/m and the surface 0.2-1.4 mm out; guard (e) took that surface as the bound of its
    samples, and 68 samples of the follower's rebound outside the object (no force) kept K^ at
    893-897 N/m, 21 % low, at the end of both long contacts (measured before the rule; a
    least-squares fit of the same samples without those of no force gives 1134.1 N/m on the
    noise-free force). Under the robust rule the estimated surface bounds the samples only once
    K^ is known to better than half (or the contact starved): K^ ends within 0.2 % (measured)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s7.toml")
    v = p.variants[53]
    assert v["follower.compensator.enabled"] and 1000 < v["objects.0.stiffness"] < 1300
    assert v["sensor.noise_std"] > 0.2 and v["sensor.drift"] > 0.04
    m = compute_metrics(simulate(p.scenarios[53]))
    long = [c for c in m["contacts"] if c["duration_s"] > 2.0]
    assert len(long) == 2, m["contacts"]
    assert all(c["admittance"] and abs(c["K_rel_error_end"]) < 0.05 for c in long), long
    assert m["healthy"], m["problems"]


def test_a_release_from_admittance_re_tares_the_drift_its_estimate_holds():
    """envelope-interior-s4 variant 24 (0.29 N of noise, 0.042 N/s of drift, 8.4 kg, 1199 N/m):
    the third contact held 5.8 s and its reading 0.245 N of drift. It is let go with the
    10-sample average near half the entry threshold, so the average's noise decided whether that
    drift was re-tared: carried into free space, with the tare paused by the follower's 0.3 m/s
    move away, it entered a contact 63 mm off the object at 24.68 s. The release now re-tares the
    drift the estimate holds (the onset's untared drift and the offset's walk): the free-space
    reading after it is centred and no contact follows (measured)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s4.toml")
    assert p.variants[24]["sensor.drift"] > 0.04
    tr = simulate(p.scenarios[24])
    t = tr.t
    after = (t > 24.3) & (t < 24.65)
    assert tr["sel"][after, 0].max() == 0 and tr["X_f"][after, 0].max() < 0.598  # free, off the object
    assert abs(tr["F_em"][after, 0].mean()) < 0.1
    m = compute_metrics(tr)
    assert len(m["contacts"]) == 3 and m["healthy"], m["problems"]


def test_a_steady_approach_under_drift_does_not_read_as_stiffness():
    """envelope-interior-s4 variant 7 (54 N/m, 0.048 N/s of drift, 0.05 N of noise, 4.7 kg with both
    compensators, a 0.5 N push): the follower presses at about 1.7 mm/s for 2.5 s and then holds,
    and the reading's drift over the approach is indistinguishable from stiffness, K^ + r / v: the
    first contact ended at K^ 69 N/m (27.8 % off; 78 N/m through its hold). With the drift rate as
    a parameter of the estimate (guard f, ``estimator.drift_rate_std``) the hold tells the rate and,
    through the approach's covariance of K with it, K: both contacts within 3 % (measured 0.09 %
    and 0.24 %)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s4.toml")
    v = p.variants[7]
    assert v["sensor.drift"] > 0.045 and v["objects.0.stiffness"] < 60
    m = compute_metrics(simulate(p.scenarios[7]))
    assert m["healthy"], m["problems"]
    assert len(m["contacts"]) == 2
    assert all(c["admittance"] and abs(c["K_rel_error_end"]) < 0.03 for c in m["contacts"]), m["contacts"]
    off = simulate(p.scenarios[7].override({"estimator": {"drift_rate_std": 0.0}}))
    assert compute_metrics(off)["contacts"][0]["K_rel_error_end"] > 0.2  # measured: 27.8 %


def test_an_operator_who_pushes_by_position_is_not_let_go():
    """envelope-interior-s3 variant 20 (88 N/m, 0.18 N of noise, without the leader's
    compensator, a 5 N push): the operator model pushes what it feels, so the hand's force stays
    at 0.01-0.1 N while it runs the mapped leader 15 mm into the object. The learning phase took
    that hand force for a release and held the follower at the onset point for the whole contact
    (11 s), unexcited, its estimate a noise fit of 29 514 N/m. A mapped leader that advances
    ``exit_margin`` or more ahead of the follower is now an operator who pushes on (and the probe
    runs for it): the contact is handed to the admittance, K^ within 10 % (measured)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s3.toml")
    v = p.variants[20]
    assert v["operator.actions.2.profile"][0][1] == 5.0 and v["objects.0.stiffness"] < 100
    tr = simulate(p.scenarios[20])
    m = compute_metrics(tr)
    assert m["healthy"], m["problems"]
    first = m["contacts"][0]
    assert first["duration_s"] > 10 and first["admittance"], first
    assert abs(first["K_rel_error_end"]) < 0.1, first
    t = tr.t
    during = (t > 6.0) & (t < 10.0)
    assert (tr["X_m"][during, 0] - tr["X_f"][during, 0]).max() > 0.005  # the leader ran ahead


def test_learning_regulates_the_reading_less_its_estimated_drift():
    """envelope-interior-s6 variant 42 (268 N/m, 0.05 N/s of drift, 9.2 kg with the follower's
    compensator, 0.6 mm/s): with the operator pushing by position the second contact is not let
    go, and the learning phase, which regulates the reading to the entry threshold, saw 0.35-0.9 N
    of drift rise while the follower held still 0.19 N into the object: it kept the follower at
    the onset point for 9 s and K^ ended at 8.9 N/m. It now regulates the reading less the drift
    the estimate's offset took since the onset: healthy (measured)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s6.toml")
    assert p.variants[42]["sensor.drift"] > 0.045
    m = compute_metrics(simulate(p.scenarios[42]))
    assert m["healthy"], m["problems"]
    assert all(abs(c["K_rel_error_end"]) < 0.1 for c in m["contacts"] if c["admittance"])


@pytest.mark.parametrize("spec, i, before", [("envelope-interior-s4.toml", 4, 0.397), ("envelope-interior-s3.toml", 19, 0.796)])
def test_a_learning_release_backed_off_the_object_lets_go(spec, i, before):
    """envelope-interior-s4 variant 4 (20 090 N/m, 0.29 N of noise): a touch, a learning release
    that backs the follower 3.6 mm off, then the operator's hand at 0.10-0.125 N, just over the
    leave force, with the mapped leader 0.1-0.6 mm outside the surface: the contact state held
    while the back-off came back at the force law's pace, 0.397 s with nothing touching.
    envelope-interior-s3 variant 19 (158 N/m, 0.22 N of noise, 0.05 N/s of drift): noise and drift
    entries with nothing touching, the hand at the leave force, the release starting and stopping,
    the follower swinging 3.7 mm out and back, never the 5 mm that tells drift: 0.796 s. A learning
    contact whose release back-off holds the follower outside where the touch began, with the
    mapped leader outside it too and nothing read, now ends: both healthy (measured). Seed 3's 19
    is judged over its first 20 s: since the torque-level limit's gain of 10 (docs/robustness.md,
    "The torque-level limit's gain") its re-touch at 21.5 s fails otherwise (the next test)."""
    from teleadapt.sweep import plan

    sc = plan(ROOT / "sweeps" / spec).scenarios[i]
    if i == 19:
        sc = sc.override({"duration": 20.0})
    m = compute_metrics(simulate(sc))
    assert m["healthy"], m["problems"]
    assert m["false_contact_max_s"] < 0.3  # before: the `before` column (s)


def test_a_drifted_retouch_on_a_soft_object_does_not_trust_a_surface_outside_it():
    """envelope-interior-s3 variant 19, the whole 25 s (158 N/m, 0.22 N of noise, 0.05 N/s of
    drift, a 0.46 mm/s approach): the reading, untared while the follower moved, held 0.21 N of
    drift when it entered two contacts on nothing at 4.2 and 4.5 s; the long contact learnt its
    surface with that drift in it, and at 21.5 s the re-touch prior trusted that surface 2.6 mm
    outside the object and held the admittance off it for 1.1 s (until 2026-12-24, a strict
    xfail). The second of those contacts' release, latched behind the onset point, now
    withdraws to its exit and re-tares its slow average: the reading is centred before the
    object is touched, and both long contacts end with K^ within 5 % (measured 2.9 % and 2.5 %)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s3.toml")
    v = p.variants[19]
    assert v["follower.compensator.enabled"] and v["sensor.drift"] > 0.04 and v["objects.0.stiffness"] < 200
    tr = simulate(p.scenarios[19])
    t = tr.t
    before = (t > 4.9) & (t < 5.1)  # free, after the two contacts on drift, before the touch
    assert tr["sel"][before, 0].max() == 0
    assert abs((tr["F_em"][before, 0] - tr["F_e"][before, 0]).mean()) < 0.1
    m = compute_metrics(tr)
    long = [c for c in m["contacts"] if c["duration_s"] > 1.0]
    assert len(long) == 2 and all(c["admittance"] and c["K_rel_error_end"] < 0.05 for c in long), long
    assert m["healthy"], m["problems"]


def test_a_learning_release_under_a_hand_at_the_leave_force_withdraws_to_its_exit():
    """envelope-interior-s2 variant 26 (1600 N/m, 0.16 N of noise, 0.046 N/s of drift, a 0.45 mm/s
    approach under a hand of 0.04-0.11 N): the reading held 0.19-0.25 N of drift, untared while the
    follower moved, over half the entry threshold. The contact entered at 4.83 s; its learning
    release backed the follower 3-3.5 mm off, which pulled the hand (the leader tracks the
    follower) over the leave force, and the back-off's return let it under again: a 4 Hz swing
    that never reached the object, a false contact of 0.39 s (measured before the latch). Latched
    2 mm behind the onset point while the hand stays under twice the leave force, the release
    withdraws to its exit and re-tares the drift; the next touch is learnt and handed on (K^ ends
    its two long contacts 6.7 % and 6.5 % off, measured; 2.0 % and 1.9 % on the swing's code, whose
    false contact failed the run)."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s2.toml")
    v = p.variants[26]
    assert v["sensor.drift"] > 0.04 and v["operator.approach_speed"] < 1e-3 and v["follower.compensator.enabled"]
    tr = simulate(p.scenarios[26])
    m = compute_metrics(tr)
    assert m["false_contact_max_s"] < 0.3, m["false_contact_max_s"]
    t = tr.t
    swing = (t > 4.9) & (t < 5.6)  # the swing's span before: the follower withdrew at most 3.6 mm
    assert tr["X_f"][swing, 0].min() < 0.6 - 0.0045  # now it withdraws to its exit
    long = [c for c in m["contacts"] if c["duration_s"] > 2.0]
    assert len(long) == 2 and all(c["admittance"] and c["K_rel_error_end"] < 0.1 for c in long), long
    assert m["healthy"], m["problems"]


def test_a_released_trusted_contact_judges_the_reading_now_not_its_lagging_average():
    """envelope-interior-s15 variant 41 (1880 N/m, 6.5 kg without the follower's compensator,
    0.044 N/s of drift): the operator lets go of the trusted contact at 24.2 s and the force falls
    from 2 N to the 0.33 N of drift within 0.1 s, but the 100-sample average took 0.3 s to follow it.
    Judged on that average, the follower had to be 0.3-0.9 mm outside the trusted surface, and the
    uncompensated tool's sag held it 0.14-0.33 mm outside: a false contact of 0.506 s (measured
    before). The reading now counts at most the 10-sample average plus its noise (noise_k
    sigma) and the damper's share of a withdrawal, and the contact ends within 0.1 s of the
    follower leaving the object."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s15.toml")
    v = p.variants[41]
    assert not v["follower.compensator.enabled"] and v["follower.perturbation.payload_kg"] > 6.0
    tr = simulate(p.scenarios[41])
    m = compute_metrics(tr)
    assert m["false_contact_max_s"] < 0.3, m["false_contact_max_s"]
    t, sel, x = tr.t, tr["sel"][:, 0], tr["X_f"][:, 0]
    after = t > 24.15
    left = after & (x < 0.6)  # the follower off the object (rest 0.6 m, normal +1)
    t_left = t[left][0]
    assert 24.15 < t_left < 24.3, t_left
    t_free = t[after & (sel == 0)][0]
    assert t_free < t_left + 0.1, (t_left, t_free)
    long = [c for c in m["contacts"] if c["duration_s"] > 2.0]
    assert len(long) == 2 and all(c["admittance"] and c["K_rel_error_end"] < 0.05 for c in long), long
    assert m["healthy"], m["problems"]


def test_a_return_onto_a_surface_learnt_but_not_yet_trusted_lands():
    """envelope-interior-s20 variant 47 (18 400 N/m, both compensators, 0.26 N of noise, a 0.5 N
    push, a 0.4 mm/s approach): the first touches come under a hand of 0.02-0.05 N, under the
    leave force, and each learning release backs the follower off 5 mm with the gate shut. The
    hand meanwhile runs the free leader 14 mm into the object, and the free reference came back
    at the approach limit (20 mm/s): the landing profile waited for a trusted K^. The touch at
    5.86 s peaked 2.2 N and held 1.8 N at the learning phase's floor, a sustained 2.07 N against a
    bound of 2.06 N (measured before). Now a return onto a surface learnt to better than half
    lands on K^ at its upper bound, K^ (1 + 2 rel): the touch comes at about 2 mm/s."""
    from teleadapt.sweep import plan

    p = plan(ROOT / "sweeps" / "envelope-interior-s20.toml")
    v = p.variants[47]
    assert v["follower.compensator.enabled"] and v["objects.0.stiffness"] > 15000.0
    tr = simulate(p.scenarios[47])
    m = compute_metrics(tr)
    assert m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0, m["sustained_force_max_N"]
    t, sel, xd = tr.t, tr["sel"][:, 0], tr["Xd_f"][:, 0]
    on = np.flatnonzero((sel[1:] > 0) & (sel[:-1] == 0)) + 1
    later = [j for j in on if 5.5 < t[j] < 7.0]  # the return after the hand ran the leader in
    assert later, t[on]
    assert all(xd[j - 6] < 0.005 for j in later), [(t[j], xd[j - 6]) for j in later]
    assert m["healthy"], m["problems"]
