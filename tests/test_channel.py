"""The channel in the loop (issue 14): exact delays, the passivity observer against the trace's
port powers, the passivity layer keeping a delay-destabilised loop bounded, the keys."""

import numpy as np
import pytest

from teleadapt.metrics import compute_metrics
from teleadapt.scenario import ScenarioError, load_scenario
from teleadapt.sim import build, mapping_of, models, simulate


def _before(x, first):
    """The recorded rows shifted one tick later: the state each tick started from."""
    return np.concatenate([np.asarray(first, float)[None], x[:-1]])


@pytest.fixture(scope="module")
def obj1():
    return load_scenario("paper-ideal-object1")


def test_per_direction_delays_and_the_shared_key(obj1):
    b = build(obj1.override({"channel.delay_s": 0.02}))
    assert b.params.fwd.delay_ticks == 20.0 and b.params.bwd.delay_ticks == 20.0
    b = build(obj1.override({"channel.delay_s": 0.02, "channel.backward.delay_s": 0.0375}))
    assert b.params.fwd.delay_ticks == 20.0 and b.params.bwd.delay_ticks == 37.5 and b.params.bwd.delay == 38


def test_bad_channel_keys_name_the_key(obj1):
    with pytest.raises(ScenarioError, match="channel.forward.loss"):
        obj1.override({"channel.forward.loss": 1.5})
    with pytest.raises(ScenarioError, match="channel.passivity"):
        obj1.override({"channel.passivity": "wave"})
    with pytest.raises(ScenarioError, match="channel.tdpa_ports"):
        obj1.override({"channel.tdpa_ports": "hands"})
    with pytest.raises(ScenarioError, match="channel.tdpa_controller"):
        obj1.override({"channel.tdpa_controller": "wave"})
    with pytest.raises(ScenarioError, match="channel.backward"):
        obj1.override({"channel.backward.loss": 0.9, "channel.backward.burst": 2.0})


def test_loop_delays_each_direction_by_the_configured_time(obj1):
    """X_m at tick n is the mapped leader of the first tick whose packet has arrived by n."""
    sc = obj1.override({"duration": 1.5, "channel.forward.delay_s": 0.0125, "channel.backward.delay_s": 0.007})
    tr = simulate(sc)
    Xm_sent = mapping_of(sc).forward(tr["X_l"])
    D = 13  # 12.5 ticks, served at the first tick at or after the arrival
    np.testing.assert_allclose(tr["X_m"][D:], Xm_sent[:-D], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr["X_m"][:D], np.broadcast_to(Xm_sent[0], (D, 3)), rtol=0, atol=1e-12)
    assert np.all(tr["delay_fwd"][D:] == pytest.approx(0.013)) and np.all(tr["delay_bwd"][7:] == pytest.approx(0.007))
    Xfl = mapping_of(sc).inverse(tr["X_f"])
    np.testing.assert_allclose(tr["X_fl"][7:], Xfl[:-7], rtol=0, atol=1e-12)


def test_observer_energy_is_the_integral_of_the_port_powers(obj1):
    """E_l, E_f against the sums of -(tau - h) . qd dt, h = C(q, qd) qd + g(q) of the nominal arms
    (the robot models, not the loop's kernels), from the trace's joint states and torques; the end
    ports E_end_l, E_end_f against the work of the tick's port force, held over the tick, along
    the joint step the arm took: (J^T k S F_h) . (q_n+1 - q_n) at the hand (the operator's force
    as forwarded, against the mapped velocity), -(J^T F_e,measured) . (q_n+1 - q_n) at the object."""
    sc = obj1.override({"duration": 5.5, "channel.delay_s": 0.03})
    tr = simulate(sc)
    arms = models(sc)
    for side, key, arm, q0 in (("l", "E_l", arms["leader_nominal"], sc.leader.q0),
                               ("f", "E_f", arms["follower_nominal"], sc.follower.q0)):
        # a row records the joint state after the tick's physics: tick n's controller saw row n - 1
        q, qd = _before(tr[f"q_{side}"], q0), _before(tr[f"qd_{side}"], np.zeros(3))
        tau = tr[f"tau_{side}"]
        h = np.array([arm.coriolis(q[k], qd[k]) + arm.gravload(q[k]) for k in range(len(q))])
        P = -np.sum((tau - h) * qd, axis=1)
        np.testing.assert_allclose(tr[key], np.cumsum(P) * sc.dt, rtol=1e-6, atol=1e-9 * np.abs(P).sum() * sc.dt)
    # the Cartesian rows are the tick's own measurements (taken before its physics); the object
    # port counts the axes the contact logic holds in contact (sel > 0); a row's energy counts
    # the ticks before it
    w = np.asarray(sc.mapping.scale) * sc.mapping.force_scale
    for key, arm, q0, F in (("E_end_l", arms["leader_nominal"], sc.leader.q0, w * tr["F_h"]),
                            ("E_end_f", arms["follower_nominal"], sc.follower.q0,
                             -tr["F_em"] * (tr["sel"] != 0))):
        q = np.concatenate([np.asarray(q0, float)[None], tr[f"q_{key[-1]}"]])
        W = np.array([(arm.jacob0(q[k])[:3].T @ F[k]) @ (q[k + 1] - q[k]) for k in range(len(F))])
        E = np.concatenate([[0.0], np.cumsum(W)[:-1]])
        np.testing.assert_allclose(tr[key], E, rtol=1e-9, atol=1e-12 * np.abs(W).sum())
    assert np.ptp(tr["E_l"]) > 1e-3 and np.ptp(tr["E_f"]) > 1e-3
    assert np.ptp(tr["E_end_l"]) > 0.1 and np.ptp(tr["E_end_f"]) > 1e-4  # the start, the first 2 N push (0.34 mJ)
    m = compute_metrics(tr)
    assert m["energy_ports_min_J"] == pytest.approx(min(0.0, float(np.min(tr["E_l"] + tr["E_f"]))))
    assert m["energy_ends_min_J"] == pytest.approx(min(0.0, float(np.min(tr["E_end_l"] + tr["E_end_f"]))))
    assert m["energy_min_J"] == m["energy_ends_min_J"]  # the layer's default ports, off: nothing dissipated
    assert m["energy_min_J"] < -0.1  # the leader's pull to the follower at the start (no layer)
    assert m["dissipated_J"] == 0.0 and m["packets_lost"] == 0
    m = compute_metrics(simulate(sc.override({"channel.tdpa_ports": "actuators"})))
    assert m["energy_min_J"] == m["energy_ports_min_J"]


def test_live_runner_with_a_channel_equals_the_batch_run(obj1):
    """The real-time runner (devices/_rt.py) drives the same loop: a delayed, jittered, lossy
    channel with the layer on gives the batch run's trace tick for tick."""
    from teleadapt.devices.runner import run_headless

    sc = obj1.override({"duration": 1.5, "record_every": 1, "channel.delay_s": 0.03, "channel.forward.jitter_s": 0.01,
                        "channel.backward.loss": 0.2, "channel.backward.burst": 3.0, "channel.passivity": "tdpa"})
    batch = simulate(sc)
    res = run_headless(sc, "scripted", period=2.5e-4, priority=False)
    assert res.timing["stop_reason"] == "done"
    for name in batch.names():
        np.testing.assert_array_equal(res.trace[name], batch[name], err_msg=name)
    assert batch["lost_bwd"][-1] > 100 and batch["delay_fwd"].max() > 0.03


def test_live_cli_accepts_the_channel_keys(tmp_path):
    import json

    from typer.testing import CliRunner

    from teleadapt.cli import app

    out = tmp_path / "live"
    sets = ["channel.forward.delay_s=0.05", "channel.backward.delay_s=0.02", "channel.forward.loss=0.1",
            "channel.passivity=tdpa"]
    r = CliRunner().invoke(app, ["live", "paper-ideal-object1", "--device", "scripted", "--duration", "0.5",
                                 "--out", str(out), *[a for s in sets for a in ("--set", s)]])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    # the age of the packets in use: 70 ms round trip once the first packets have arrived
    assert m["packets_lost"] > 20 and 0.06 < m["delay_seen_round_trip_mean_s"] <= 0.0705
    r = CliRunner().invoke(app, ["live", "paper-ideal-object1", "--device", "scripted", "--duration", "0.5",
                                 "--out", str(tmp_path / "bad"), "--set", "channel.forward.loss=2"])
    assert r.exit_code == 2 and "channel.forward.loss" in r.output and not (tmp_path / "bad").exists()


def test_the_robust_rule_bounds_the_force_of_a_delay_destabilised_loop_and_the_layer_stabilises_it(obj1):
    """The same loop with the default (robust) contact rule: its safety layers keep the unstable
    loop's contact force bounded (against 25 kN with the paper rule, below: 41 N sustained before
    2026-12-17; now the follower, swinging up to 60 mm ahead of its delayed reference, is held to
    the approach speed and does not reach the object in 7 s), but the loop still generates energy
    (-17 J at the actuators, -8.4 J at the ends) and the operator meets 58 N; with the passivity
    layer on it is bounded, reaches the object, and its ledger holds to rounding (the port guard;
    -0.68 mJ before it, when the stiff leader's limit cycle let energy out within ticks).
    Unstable as in the maps (docs/channel.md): a force above ten times the 2 N push."""
    sc = obj1.override({"duration": 7.0, "channel.delay_s": 0.1, "leader.gains.kp": 10000.0})
    off = compute_metrics(simulate(sc))
    on = compute_metrics(simulate(sc.override({"channel.passivity": "tdpa"})))
    assert max(off["F_e_max_N"], off["F_h_max_N"]) > 20.0 and off["F_e_max_N"] < 1000  # the operator pushes 2 N
    assert off["energy_ports_min_J"] < -10 and off["energy_min_J"] < -5
    assert on["finite"] and max(on["F_e_max_N"], on["F_h_max_N"]) < 20.0 and on["F_e_max_N"] > 1.5
    assert on["energy_min_J"] >= -1e-12 and on["dissipated_J"] > 0


def test_the_layer_keeps_a_delay_destabilised_loop_bounded(obj1):
    """100 ms each way with a stiff leader (K_p = 10 000), the paper's contact rule (no force
    safety layer): unbounded without the layer (25 kN); bounded with the default layer (end
    ports, the position-modifying controller and the port guard), which keeps the follower on the
    leader in free space (< 3 mm RMS; measured 2.2 mm, 1.1 mm before the guard) and its ledger to
    rounding (-0.68 mJ before the guard); bounded also with the
    first layer (actuator ports, joint damping, strict split: explicit keys), whose dissipation
    is the damping it recorded and whose ledger holds exactly, at 30 mm of free-space error."""
    sc = obj1.override({"duration": 7.0, "channel.delay_s": 0.1, "leader.gains.kp": 10000.0,
                        "contact_rule": "paper"})
    off = compute_metrics(simulate(sc))
    assert off["F_e_max_N"] > 1000 and off["energy_min_J"] < -1e3  # the operator pushes 2 N at most
    on = compute_metrics(simulate(sc.override({"channel.passivity": "tdpa"})))
    assert on["finite"] and max(on["F_e_max_N"], on["F_h_max_N"]) < 20.0
    assert on["energy_min_J"] >= -1e-12 and on["dissipated_J"] > 0 and on["position_error_free_rms_m"] < 3e-3
    tr = simulate(sc.override({"channel.passivity": "tdpa", "channel.tdpa_ports": "actuators",
                               "channel.tdpa_controller": "damping", "channel.tdpa_damping_ratio": 10.0,
                               "channel.tdpa_local_share": 0.0}))
    old = compute_metrics(tr)
    # bounded (25 kN without a layer); the peak of its limit cycle follows the machine's rounding:
    # under 50 N where this was written, 52.7 N on an AMD EPYC (znver3) host, the same code
    assert old["finite"] and old["F_e_max_N"] < 100 and old["F_h_max_N"] < 100
    assert old["energy_min_J"] >= -1e-9 and old["dissipated_J"] > 0 and old["position_error_free_rms_m"] > 0.01
    for side in ("l", "f"):
        dD = np.diff(np.concatenate([[0.0], tr[f"D_{side}"]]))
        qd = _before(tr[f"qd_{side}"], np.zeros(3))
        np.testing.assert_allclose(dD, tr[f"alpha_{side}"] * np.sum(qd ** 2, axis=1) * sc.dt,
                                   rtol=1e-9, atol=1e-14 * max(1.0, tr[f"D_{side}"][-1]))  # a running sum's difference


def test_the_position_controller_does_not_chatter_on_a_stiff_object(obj1):
    """20 000 N/m at zero delay, the layer on: joint damping at the actuators fights the follower's
    servo pressing into the object and the two chatter (350 N measured); the position-modifying
    controller lets the servo's target slip instead: bounded at the operator's 2 N, the ledger to
    rounding (-1.4 uJ before the port guard: the leader's compensator, untrained, drove the Omni
    against the hand at the start). The largest force is a re-strike's: 2.80 N with the torque-level
    limit's gain of 3, 3.06 N with 10 (the layer off: 3.08 and 3.11 N)."""
    sc = obj1.override({"duration": 7.0, "objects.0.stiffness": 20000.0, "channel.passivity": "tdpa"})
    new = compute_metrics(simulate(sc))
    old = compute_metrics(simulate(sc.override({"channel.tdpa_ports": "actuators", "channel.tdpa_controller": "damping",
                                                "channel.tdpa_damping_ratio": 10.0, "channel.tdpa_local_share": 0.0})))
    assert old["F_e_max_N"] > 100.0
    assert new["F_e_max_N"] < 3.1 and new["energy_min_J"] >= -1e-12 and new["contact_time_s"] > 1.0
    assert abs(new["force_error_steady_rel"]) < 0.05


def test_the_layer_starts_the_leader_where_it_is(obj1):
    """The leader starts 0.47 rad (joint 2) from the mapped follower: its servo holds energy the
    network never received. With the layer on, the first tick's offset takes that error (e_l = 0),
    the start does not jerk the hand (F_h < 1 N in the first 0.1 s, against 7 N without), and the
    drift compensation brings the target back as the operator's input pays for it: in contact the
    leader-follower shift is the layer-off run's within 5 %."""
    sc = obj1.override({"duration": 7.0})
    off = simulate(sc)
    tr = simulate(sc.override({"channel.passivity": "tdpa"}))
    assert abs(off["e_l"][0, 1]) > 0.4 and np.all(np.abs(tr["e_l"][0]) < 1e-12)
    first = tr.t < 0.1
    assert np.linalg.norm(off["F_h"][first], axis=1).max() > 5.0 and np.linalg.norm(tr["F_h"][first], axis=1).max() < 1.0
    m_off, m_on = compute_metrics(off), compute_metrics(tr)
    assert m_on["leader_follower_shift_contact_m"] == pytest.approx(m_off["leader_follower_shift_contact_m"], rel=0.05)


def test_the_layer_does_not_let_a_heavy_tool_slip_down_into_the_object():
    """paper-envelope variant 60: a 10 kg tool without the follower's compensator, 0.3 N of sensor
    noise, 50 N/m, two pushes in 25 s. The tool's weight does work on the object that the operator
    never put in, so the follower's budget stays exceeded; a slip on that old excess while the
    follower bounced back out let its target slip, bounce by bounce, down into the object (772 N,
    61.7 N sustained). The slip now acts only while energy flows out at the port, and the
    compensators' output is never scaled: the force stays bounded (measured 4.9 N sustained)."""
    from teleadapt.sweep import plan

    p = plan("paper-envelope")
    v = p.variants[60]
    assert v["follower.perturbation.payload_kg"] == 10.0 and v["follower.compensator.enabled"] is False
    assert v["sensor.noise_std"] == 0.3 and v["objects.0.stiffness"] == 50.0
    m = compute_metrics(simulate(p.scenarios[60].override({"channel.passivity": "tdpa"})))
    assert m["finite"] and m["F_e_max_N"] < 12.0  # safety.max_force
    assert m["sustained_force_max_N"] <= 2.0 * m["operator_push_peak_N"] + 1.0


def test_the_followers_target_never_slips():
    """paper-envelope variant 44: the same tool without noise. The follower's servo is what holds
    the arm up where its model lacks the load; while its target could slip, the layer let the
    tool sink 150 mm into the 50 N/m object (63.5 N sustained, 768 N at a bounce). The follower's
    controller now only scales its active torque, damps and, as the port guard, pulls back along
    the port's force: the run stays healthy (measured 2.6 N sustained). With a local share of 1
    (the follower may give the object only what the object gave back) the follower's controller
    works through every contact (measured 0.96 J), and its servo target is still the reference's
    inverse kinematics, unslipped."""
    from teleadapt.sweep import plan

    p = plan("paper-envelope")
    v = p.variants[44]
    assert v["follower.perturbation.payload_kg"] == 10.0 and v["follower.compensator.enabled"] is False
    assert v["sensor.noise_std"] == 0.0 and v["objects.0.stiffness"] == 50.0
    sc = p.scenarios[44].override({"channel.passivity": "tdpa"})
    m = compute_metrics(simulate(sc))
    assert m["healthy"], m["problems"]
    assert m["sustained_force_max_N"] < 4.0
    # the guard's prediction carries what the model missed of the last step (the 10 kg it lacks):
    # -0.33 mJ without, -0.62 uJ with it (the leader's start: friction its model lacks)
    assert m["energy_min_J"] > -1e-6
    sc = sc.override({"channel.tdpa_local_share": 1.0})
    tr = simulate(sc)
    assert tr["D_f"][-1] > 0.1 and compute_metrics(tr)["sustained_force_max_N"] < 4.0  # the follower's controller acted
    # a slip would show as a joint-target offset that the reference does not explain
    arm = models(sc)["follower_nominal"]
    k = np.flatnonzero(tr["sel"][:, 0] != 0)[::500]  # in contact with object 1
    assert len(k) > 5
    for i in k:
        np.testing.assert_allclose(arm.fkine(tr["q_ft"][i]), tr["X_r"][i], atol=1e-6)


@pytest.mark.parametrize("over", [{"leader.gains.kp": 100000.0, "channel.delay_s": 0.2},
                                  {"leader.gains.kp": 10000.0, "channel.delay_s": 0.0},
                                  {"objects.0.stiffness": 100.0},
                                  {"operator.kh": 5000.0, "channel.delay_s": 0.05}])
def test_the_port_guard_holds_the_ledger(obj1, over):
    """The worst ledgers of the maps before the port guard (docs/channel.md): the stiff leader's
    limit cycle against the hand (-0.16 J at K_p 100 000, -0.7 mJ at 10 000) and the softest
    object without delay (-6.1 mJ). The guard predicts the tick's port work from the model and
    yields along the port's force where it would exceed the side's budget: with the model exact
    the ledger holds to rounding, the forces stay bounded, and what the guard took is in D; and
    the sum of both sides' ledgers is what each side's budget bounds (a side lets out at most
    half its own input and half the other's as received)."""
    sc = obj1.override({"duration": 7.0, "record_every": 1, "channel.passivity": "tdpa", **over})
    tr = simulate(sc)
    m = compute_metrics(tr)
    assert m["finite"] and max(m["F_e_max_N"], m["F_h_max_N"]) < 20.0
    assert m["energy_min_J"] >= -1e-12
    off = compute_metrics(simulate(sc.override({"channel.passivity": "off"})))
    assert off["energy_min_J"] < -1e-4  # the loop without the layer lets energy out at its ends
    assert tr["D_l"][-1] + tr["D_f"][-1] > 0.0
