"""The tick as stages (issue 9): no allocation per tick, a random state per run, continuity
of the reference across a transfer, every scenario field documented."""

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from teleadapt.loop import N_REC, advance, channel_index
from teleadapt.scenario import Scenario, load_scenario
from teleadapt.sim import build, run_built, simulate

from blocks._alloc import allocations

NOISY = {"duration": 2.0, "sensor.noise_std": 0.1, "seed": 11}


def _noisy():
    return load_scenario("paper-ideal-object1").override(NOISY)


def test_advance_allocates_nothing_per_tick():
    b = build(load_scenario("paper-perturbed-both").override({"substeps": 2, "sensor.noise_std": 0.05}))
    rec = np.empty((3000, N_REC))
    advance(b.params, b.state, rec, 10, 1, 0)  # compile / load, first allocations
    n0 = allocations(lambda: advance(b.params, b.state, rec, 0, 1, 0))  # the call itself (unboxing)
    n1 = allocations(lambda: advance(b.params, b.state, rec, 100, 1, 0))
    n2 = allocations(lambda: advance(b.params, b.state, rec, 2000, 1, 0))
    assert n0 == n1 == n2, f"{n0} allocations for 0 ticks, {n1} for 100, {n2} for 2000: the tick allocates"


def test_interleaved_runs_each_reproduce_their_own_noise():
    """Two noisy runs advanced alternately in one thread equal the same runs made alone."""
    sa, sb = _noisy(), _noisy().override({"seed": 12})
    alone_a, alone_b = simulate(sa), simulate(sb)
    ba, bb = build(sa), build(sb)
    ra, rb = np.full((ba.n_ticks, N_REC), np.nan), np.full((bb.n_ticks, N_REC), np.nan)
    pa = pb = 0
    for _ in range(ba.n_ticks // 137 + 1):
        pa = advance(ba.params, ba.state, ra, min(137, ba.n_ticks - int(ba.state.tick[0])), 1, pa)
        pb = advance(bb.params, bb.state, rb, min(137, bb.n_ticks - int(bb.state.tick[0])), 1, pb)
    idx = channel_index()["F_em"]
    np.testing.assert_array_equal(ra[:, idx], alone_a["F_em"])
    np.testing.assert_array_equal(rb[:, idx], alone_b["F_em"])
    assert not np.array_equal(alone_a["F_em"], alone_b["F_em"])


def test_a_copied_state_resumes_the_same_noise():
    b = build(_noisy())
    rec = np.full((b.n_ticks, N_REC), np.nan)
    pos = advance(b.params, b.state, rec, 700, 1, 0)
    snap = copy.deepcopy(b.state)
    advance(b.params, b.state, rec, b.n_ticks - 700, 1, pos)
    rec2 = rec.copy()
    advance(b.params, snap, rec2, b.n_ticks - 700, 1, pos)
    np.testing.assert_array_equal(rec2, rec)


def test_noise_reproduces_across_processes():
    here = simulate(_noisy())
    code = ("import json, sys; from teleadapt.scenario import load_scenario; from teleadapt.sim import simulate; "
            f"tr = simulate(load_scenario('paper-ideal-object1').override({NOISY!r})); "
            "print(json.dumps(tr['F_em'][::50].tolist()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    np.testing.assert_array_equal(np.array(json.loads(out.strip().splitlines()[-1])), here["F_em"][::50])


def test_noise_statistics_on_the_recorded_sensor():
    tr = simulate(_noisy().override({"sensor.tare": "none"}))  # the tracked tare would follow the noise's mean
    noise = tr["F_em"] - tr["F_e"]
    assert abs(noise.std() - 0.1) < 0.005 and np.all(np.abs(noise.mean(0)) < 0.01)
    c = np.corrcoef(noise.T)
    assert np.all(np.abs(c[np.triu_indices(3, 1)]) < 0.05)  # the axes draw independent noise


def test_reference_is_continuous_across_a_transfer():
    """A free axis's reference moves from its anchor to a moving mapped leader along a
    minimum-jerk transfer: the recorded velocity and acceleration are the derivatives of the
    position throughout, and nothing jumps where the transfer starts or joins the leader."""
    from teleadapt.blocks.reference import OUTPUTS, ReferenceParams, reference_state, reference_step

    b = build(load_scenario("paper-ideal-object1"))
    p = b.params.ref._replace(has_object=np.zeros(3, np.bool_))
    rows = {k: np.zeros(3) for k in OUTPUTS}
    s = reference_state(rows, est=b.state.ref.est.copy(), est_out=np.zeros((3, 5)), adm=np.zeros((3, 3)),
                        bw=b.state.ref.bw.copy())
    dt, n = 1e-3, 1500
    t = np.arange(n) * dt
    w = 2 * np.pi * 0.7
    Xm = np.stack([0.5 + 0.05 * np.sin(w * t), 0.02 * np.cos(w * t), -0.1 + 0.0 * t], 1)
    Xdm = np.stack([0.05 * w * np.cos(w * t), -0.02 * w * np.sin(w * t), 0.0 * t], 1)
    Xddm = np.stack([-0.05 * w * w * np.sin(w * t), -0.02 * w * w * np.cos(w * t), 0.0 * t], 1)
    s.X_r[:] = [0.40, 0.10, -0.05]  # the follower starts elsewhere
    out = np.zeros((n, 3, 3))
    z = np.zeros(3)
    for k in range(n):
        reference_step(p, s, k, t[k], dt, Xm[k], Xdm[k], Xddm[k], z, z, z, z)
        out[k] = s.X_r, s.Xd_r, s.Xdd_r
    X, Xd, Xdd = out[:, 0], out[:, 1], out[:, 2]
    np.testing.assert_allclose(X[0], [0.40, 0.10, -0.05], atol=1e-6)  # starts at the anchor
    np.testing.assert_allclose(X[-1], Xm[-1], atol=1e-15)  # ends on the mapped leader
    assert np.all(s.blend_active == 0.0)
    # central differences are exact to h^2/6 times the jerk (up to about 750 m/s^3 here)
    np.testing.assert_allclose((X[2:] - X[:-2]) / (2 * dt), Xd[1:-1], atol=3e-4)
    # a minimum-jerk blend's jerk is not zero at its ends (d s'''(1) / T^3 = 60 d / T^3): a central
    # difference straddling the start or the join is off by up to h/2 times that jump
    np.testing.assert_allclose((Xd[2:] - Xd[:-2]) / (2 * dt), Xdd[1:-1], atol=0.15)
    T = s.blend_T.copy()
    assert np.all(T >= p.transfer_min_time)
    # no jump in acceleration at the start or the join: per tick it changes by at most the
    # blend's largest jerk, 60 |X_m - anchor| / T^3, times dt (plus the leader's own, a few m/s^3)
    d = np.abs(Xm - np.array([0.40, 0.10, -0.05])).max(axis=0)  # the leader moves: d = X_m(t) - anchor
    jerk = 60.0 * d / T**3 + 5.0
    assert np.all(np.abs(np.diff(Xdd, axis=0)) <= 1.05 * jerk * dt)


def _fields(model, prefix=""):
    for name, f in model.model_fields.items():
        yield f"{prefix}{name}", f
        ann = f.annotation
        sub = getattr(ann, "model_fields", None)
        if sub is not None:
            yield from _fields(ann, f"{prefix}{name}.")


def test_every_scenario_field_has_a_description():
    from teleadapt import scenario as scm

    missing = [k for k, f in _fields(Scenario) if not (f.description or "").strip()]
    for cls in (scm.Move, scm.Push, scm.Obj):
        missing += [f"{cls.__name__}.{k}" for k, f in _fields(cls) if not (f.description or "").strip()]
    assert not missing, f"scenario fields without a description: {missing}"


def test_run_built_progress_and_meta():
    b = build(load_scenario("paper-ideal-object1").override({"duration": 0.5}))
    seen = []
    tr = run_built(b, progress=lambda d, n: seen.append((d, n)), chunk=200)
    assert seen[-1] == (500, 500) and len(tr) == 500
