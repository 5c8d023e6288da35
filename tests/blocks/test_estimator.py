"""WRLS estimator of eq. 42-48: batch least squares, synthetic contacts, guards, noise."""

import numpy as np
import pytest
from numba import njit

from teleadapt.blocks import estimator as E
from teleadapt.blocks.estimator import (
    N_OUT,
    OUT_B,
    OUT_GATE,
    OUT_K,
    OUT_TRACE,
    OUT_XE,
    estimator_outputs,
    estimator_reset,
    estimator_reset_prior,
    estimator_state,
    estimator_step,
    estimator_theta,
    wrls,
)
from _alloc import allocations  # tests/blocks/_alloc.py (pytest puts this folder on sys.path)

DT = 1e-3
# (K N/m, B N s/m, x_e m, inward normal): eq. 49-51
OBJECTS = {
    "object1": (500.0, 10.0, 0.60, 1.0),
    "object2": (900.0, 0.0, 0.23, 1.0),
    "object3": (2000.0, 20.0, -0.284, -1.0),
}
GUARDS_OFF = dict(force_threshold=0.0, p_max=np.inf, auto_reset_after=np.inf)


# ---------------------------------------------------------------------------------------
# compiled drivers (they call the package's kernels, nothing else)
# ---------------------------------------------------------------------------------------


@njit
def run(p, st, axis, x, xd, f, res):
    """Step through the samples; ``res[k] = [outputs (6), K, B, c unclipped]``."""
    out = np.zeros(N_OUT)
    th = np.zeros(3)
    for k in range(x.shape[0]):
        estimator_step(p, st, axis, x[k], xd[k], f[k])
        estimator_outputs(p, st, axis, out)
        estimator_theta(p, st, axis, th)
        for j in range(N_OUT):
            res[k, j] = out[j]
        res[k, 6] = th[0]
        res[k, 7] = th[1]
        res[k, 8] = th[2]


def estimate(p, x, xd, f, st=None, axis=0):
    st = estimator_state(p) if st is None else st
    res = np.zeros((len(x), 9))
    run(p, st, axis, np.ascontiguousarray(x), np.ascontiguousarray(xd), np.ascontiguousarray(f),
        res)
    return res


@njit
def run_const(p, st, axis, x, xd, f, n):
    """``n`` identical samples (steady contact or free space); returns the largest trace."""
    out = np.zeros(N_OUT)
    tr_max = 0.0
    for _ in range(n):
        estimator_step(p, st, axis, x, xd, f)
        estimator_outputs(p, st, axis, out)
        if out[OUT_TRACE] > tr_max:
            tr_max = out[OUT_TRACE]
    return tr_max


@njit
def run_free_space(p, st, axis, n, dt):
    """Free-space motion (a slow figure, f = 0) for ``n`` samples; largest trace and the
    largest asymmetry of P seen."""
    out = np.zeros(N_OUT)
    tr_max = 0.0
    skew = 0.0
    for k in range(n):
        t = k * dt
        x = 0.5 + 0.05 * np.sin(0.7 * t) + 0.01 * np.sin(13.0 * t)
        xd = 0.035 * np.cos(0.7 * t) + 0.13 * np.cos(13.0 * t)
        estimator_step(p, st, axis, x, xd, 0.0)
        estimator_outputs(p, st, axis, out)
        if out[OUT_TRACE] > tr_max:
            tr_max = out[OUT_TRACE]
        for i in range(3):
            for j in range(3):
                d = abs(st[axis, 3 + 3 * i + j] - st[axis, 3 + 3 * j + i])
                if d > skew:
                    skew = d
    return tr_max, skew


# ---------------------------------------------------------------------------------------
# synthetic contacts: eq. 4 with a smooth push
# ---------------------------------------------------------------------------------------


def _smooth(s):
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4


def push(depth, *, t_pre=0.2, t_rise=0.3, t_hold=0.5, t_fall=0.3, t_post=0.2, approach=0.005):
    """Penetration history (m, m/s): approach from ``-approach`` to the surface, rise to
    ``depth`` over ``t_rise``, hold, fall back to the surface, leave."""
    T = t_pre + t_rise + t_hold + t_fall + t_post
    t = np.arange(int(round(T / DT))) * DT
    d = np.zeros_like(t)
    v = np.zeros_like(t)
    q, dq = _smooth(t / t_pre)
    pre = t < t_pre
    d[pre] = -approach * (1 - q[pre])
    v[pre] = approach * dq[pre] / t_pre
    u = t - t_pre
    q, dq = _smooth(u / t_rise)
    m = (u >= 0) & (u < t_rise)
    d[m], v[m] = depth * q[m], depth * dq[m] / t_rise
    d[(u >= t_rise) & (u < t_rise + t_hold)] = depth
    w = u - t_rise - t_hold
    q, dq = _smooth(w / t_fall)
    m = (w >= 0) & (w < t_fall)
    d[m], v[m] = depth * (1 - q[m]), -depth * dq[m] / t_fall
    m = w >= t_fall
    d[m] = -approach * _smooth((w[m] - t_fall) / t_post)[0]
    v[m] = -approach * _smooth((w[m] - t_fall) / t_post)[1] / t_post
    return t, d, v


def contact(K, B, xe, n, d, v):
    """Positions, velocities and the unilateral eq. 4 force (robot-exerted, N)."""
    x = xe + n * d
    xd = n * v
    fn = np.where(d > 0, np.maximum(0.0, K * d + B * v), 0.0)
    return x, xd, n * fn


def converged(res, K, B, xe):
    """Samples at which K^ is within 1 %, B^ within 5 % (0.05 N s/m when B = 0), x_e within
    0.1 mm."""
    b_tol = 0.05 * B if B > 0 else 0.05
    return ((np.abs(res[:, OUT_K] / K - 1) <= 0.01) & (np.abs(res[:, 7] - B) <= b_tol)
            & (np.abs(res[:, OUT_XE] - xe) <= 1e-4))


# ---------------------------------------------------------------------------------------
# (1) the recursion is the weighted, regularised least-squares problem of eq. 45
# ---------------------------------------------------------------------------------------


def batch_solution(phi, f, lam, p0, theta0):
    """argmin sum lam^(N-i) (f_i - phi_i theta)^2 + lam^N (theta-theta0)^T P0^-1 (theta-theta0)."""
    N = len(f)
    w = lam ** (N - 1 - np.arange(N))
    H = (phi * w[:, None]).T @ phi + lam**N * np.eye(3) / p0
    g = (phi * w[:, None]).T @ f + lam**N * theta0 / p0
    return np.linalg.solve(H, g), np.linalg.inv(H)


@pytest.mark.parametrize("lam", [0.98, 0.9])
@pytest.mark.parametrize("N", [1, 2, 5, 40, 300])
def test_recursion_equals_batch_least_squares(lam, N):
    rng = np.random.default_rng(N)
    p = wrls(forgetting=lam, position_scale=1.0, velocity_scale=1.0, **GUARDS_OFF)
    x = rng.standard_normal(N)
    xd = rng.standard_normal(N)
    f = 3.0 * x - 1.5 * xd + 0.7 + 0.3 * rng.standard_normal(N)
    st = estimator_state(p, x0=0.0)
    res = estimate(p, x, xd, f, st=st)
    phi = np.column_stack([x, xd, np.ones(N)])
    theta, P = batch_solution(phi, f, lam, 1e4, np.zeros(3))
    np.testing.assert_allclose(res[-1, 6:9], theta, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(st[0, 3:12].reshape(3, 3), P, rtol=1e-7, atol=1e-9 * 1e4)


def test_recursion_with_scaled_regressor_origin_and_prior():
    rng = np.random.default_rng(7)
    N = 200
    p = wrls(forgetting=0.95, k_prior=300.0, b_prior=4.0, **GUARDS_OFF)  # default scales
    l, v = p.position_scale, p.velocity_scale
    x0 = 0.6
    x = x0 + 0.01 * rng.standard_normal(N)
    xd = 0.1 * rng.standard_normal(N)
    f = 450.0 * (x - 0.601) + 8.0 * xd + 0.02 * rng.standard_normal(N)
    st = estimator_state(p, x0=x0)
    res = estimate(p, x, xd, f, st=st)
    phi = np.column_stack([(x - x0) / l, xd / v, np.ones(N)])
    theta, _ = batch_solution(phi, f, 0.95, p.p0, np.array([300.0 * l, 4.0 * v, 0.0]))
    np.testing.assert_allclose(res[-1, 6:9], theta * [1 / l, 1 / v, 1.0], rtol=1e-8)


@pytest.mark.parametrize("N", [1, 3, 40])
def test_offset_walk_equals_least_squares_with_a_moving_offset(N):
    """Guard (d) with lambda = 1 is the MAP estimate of K, B constant and c a random walk of
    variance q per sample: the recursion's last theta equals the batch solution over
    [K, B, c_0 .. c_N-1] of  sum (f_i - K x_i - B x'_i - c_i)^2 + sum (c_i - c_i-1)^2 / q
    + the prior on [K, B, c_0]."""
    rng = np.random.default_rng(11 + N)
    q, p0 = 0.05, 1e4
    p = wrls(forgetting=1.0, position_scale=1.0, velocity_scale=1.0, offset_walk=q, **GUARDS_OFF)
    x, xd = rng.standard_normal(N), rng.standard_normal(N)
    c = 0.7 + np.cumsum(np.sqrt(q) * rng.standard_normal(N))
    f = 3.0 * x - 1.5 * xd + c + 0.3 * rng.standard_normal(N)
    st = estimator_state(p, x0=0.0)
    res = estimate(p, x, xd, f, st=st)
    A = np.zeros((N + N - 1 + 3, N + 2))  # unknowns K, B, c_0..c_N-1; rows: data, walk, prior
    y = np.zeros(A.shape[0])
    for i in range(N):
        A[i, 0], A[i, 1], A[i, 2 + i], y[i] = x[i], xd[i], 1.0, f[i]
    for i in range(1, N):
        r = N + i - 1
        A[r, 2 + i], A[r, 1 + i] = 1.0 / np.sqrt(q), -1.0 / np.sqrt(q)
    for j, col in enumerate((0, 1, 2)):
        A[2 * N - 1 + j, col] = 1.0 / np.sqrt(p0)
    sol = np.linalg.lstsq(A, y, rcond=None)[0]
    np.testing.assert_allclose(res[-1, 6:9], [sol[0], sol[1], sol[-1]], rtol=1e-7, atol=1e-8)


def test_a_drifting_reading_in_a_steady_hold_moves_the_offset_not_k():
    """A push into object 1, then 14 s of steady hold while the reading drifts by 0.05 N/s
    (issue 12): with exponential forgetting (lambda = 0.9, trace bound 1) the hold forgets what
    the push taught about K and K^ slides with the drift (here, the follower held still, to
    559 N/m; in the closed loop, where the admittance also backs the follower off, to 144 N/m);
    with lambda = 1 and the offset a random walk of 1 s memory, K^ stays within 1 % and the
    offset takes the drift."""
    K, B, xe, n = OBJECTS["object1"]
    t, d, v = push(0.004, t_hold=14.0, t_fall=1e-3, t_post=1e-3)
    x, xd, f = contact(K, B, xe, n, d, v)
    hold = (t > 0.5) & (d > 0.0039)
    f = f + n * np.where(hold, 0.05 * (t - t[np.argmax(hold)]), 0.0)
    x, xd, f = x[d > 0], xd[d > 0], f[d > 0]  # in contact only (guard e)
    base = dict(force_threshold=0.0, auto_reset_after=np.inf)
    fo = estimate(wrls(forgetting=0.9, p_max=1.0, **base), x, xd, f, st=estimator_state(wrls(), x0=xe))
    rw = estimate(wrls(forgetting=1.0, offset_walk=DT ** 2, **base), x, xd, f,
                  st=estimator_state(wrls(), x0=xe))
    assert abs(fo[-1, OUT_K] / K - 1) > 0.1  # measured: 500 -> 559 N/m (the closed loop: 144)
    assert abs(rw[-1, OUT_K] / K - 1) < 0.03  # measured: 508 N/m (the offset lags the drift by ~0.05 N)
    assert rw[-1, 8] == pytest.approx(n * 0.05 * 14.0, abs=0.1)  # c took the 0.7 N of drift (1 s lag: 0.05 N)


@pytest.mark.parametrize("N", [1, 4, 300])
def test_drift_rate_equals_least_squares_with_a_time_column(N):
    """Guard (f) with lambda = 1 and no walk is plain least squares on [x, x', 1, t]: t the time
    since the reset (dt at the first update), the drift rate r its parameter, every one of the
    four under the prior P(0) = p0 I; holds between the updates advance t and change nothing else."""
    rng = np.random.default_rng(5 + N)
    p0 = 1e4
    p = wrls(forgetting=1.0, p0=p0, position_scale=1.0, velocity_scale=1.0, drift_dt=DT, **GUARDS_OFF)
    st = estimator_state(p, x0=0.0)
    gaps = rng.integers(0, 3, N)  # held samples before each update
    tau = (np.cumsum(gaps) + np.arange(1, N + 1)) * DT
    x, xd = rng.standard_normal(N), rng.standard_normal(N)
    f = 3.0 * x - 1.5 * xd + 0.7 + 40.0 * tau + 0.3 * rng.standard_normal(N)
    for k in range(N):
        for _ in range(gaps[k]):
            E.estimator_hold(st, 0, 0.0, p.drift_dt)
        estimator_step(p, st, 0, x[k], xd[k], f[k])
    phi = np.column_stack([x, xd, np.ones(N), tau])
    H = phi.T @ phi + np.eye(4) / p0
    theta = np.linalg.solve(H, phi.T @ f)
    Pb = np.linalg.inv(H)
    got = np.r_[st[0, E.THETA:E.THETA + 3], st[0, E.THETA_R]]
    np.testing.assert_allclose(got, theta, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(st[0, E.P:E.P + 9].reshape(3, 3), Pb[:3, :3], rtol=1e-6, atol=1e-9 * p0)
    np.testing.assert_allclose(st[0, E.PR:E.PR + 4], Pb[3], rtol=1e-6, atol=1e-9 * p0)
    assert st[0, E.TAU] == pytest.approx(tau[-1], abs=1e-12)
    # the prediction and the drift since the reset carry r on in time
    assert E.estimator_predict(p, st, 0, 0.1, 0.2) == pytest.approx(theta.dot([0.1, 0.2, 1.0, tau[-1]]), rel=1e-7)
    assert E.estimator_drift(wrls(forgetting=1.0, offset_walk=1e-9, drift_dt=DT), st, 0) == pytest.approx(
        theta[2] + theta[3] * tau[-1] - st[0, E.C0], rel=1e-9)


def test_a_steady_approach_under_drift_reads_as_stiffness_without_the_drift_rate():
    """envelope-interior-s4 variant 7's first contact, on its own: a 54 N/m object pressed at a
    steady 1.7 mm/s for 2.5 s and then held 10 s while the reading drifts 0.048 N/s (issue 12's
    largest drift) under 0.05 N of noise. With the offset a random walk alone (guard d) the drift
    of the approach is indistinguishable from stiffness, K^ + r / v, and the hold, with the
    follower still, cannot mend it: measured 81.6 N/m, K + r / v = 82.2. With the drift rate as a
    parameter (guard f) the hold tells the rate, and through the approach's covariance of K with r
    the rate tells K: measured 53.2 N/m. A prior on the rate (the state's DRIFT_P0, which a reset
    keeps) narrows it: at a variance of zero the rate stays 0 and K^ is the walk's."""
    K, B, xe, n = 54.0, 10.0, 0.60, 1.0
    t = np.arange(int(12.5 / DT)) * DT
    v = np.where(t < 2.5, 1.7e-3, 0.0)
    d = np.minimum(t, 2.5) * 1.7e-3
    x, xd, f = contact(K, B, xe, n, d, v)
    rng = np.random.default_rng(3)
    f = f + 0.048 * t + 0.05 * rng.standard_normal(t.size)
    base = dict(forgetting=1.0, p0=1e8, p_max=1.0, force_threshold=0.0, auto_reset_after=np.inf,
                offset_walk=(DT / 0.3) ** 2)
    walk = estimate(wrls(**base), x, xd, f, st=estimator_state(wrls(**base), x0=xe))
    pr = wrls(drift_dt=DT, **base)
    rate = estimate(pr, x, xd, f, st=estimator_state(pr, x0=xe))
    assert walk[-1, OUT_K] == pytest.approx(K + 0.048 / 1.7e-3, rel=0.03)
    assert abs(rate[-1, OUT_K] / K - 1) < 0.03
    st = estimator_state(pr, x0=xe)
    st[0, E.DRIFT_P0] = 1e-300  # a prior that knows the rate is 0
    estimator_reset(pr, st, 0, xe)
    assert st[0, E.PR + 3] == 1e-300 and st[0, E.DRIFT_P0] == 1e-300
    none = estimate(pr, x, xd, f, st=st)
    assert none[-1, OUT_K] == pytest.approx(walk[-1, OUT_K], rel=1e-3)


def test_the_prediction_is_the_a_priori_residuals_model():
    p = wrls()
    st = estimator_state(p, x0=0.6)
    for x, xd, f in ((0.601, 0.01, 0.5), (0.603, 0.004, 1.6), (0.6025, -0.002, 1.2)):
        f_hat = E.estimator_predict(p, st, 0, x, xd)
        estimator_step(p, st, 0, x, xd, f)
        assert st[0, E.RESID] == f - f_hat


def test_a_held_sample_changes_only_the_frozen_count():
    p = wrls()
    st = estimator_state(p, x0=0.6)
    estimator_step(p, st, 1, 0.601, 0.0, 5.0)
    before = st.copy()
    E.estimator_hold(st, 1)
    E.estimator_hold(st, 1)
    np.testing.assert_array_equal(st[:, :E.FROZEN], before[:, :E.FROZEN])
    assert st[1, E.FROZEN] == 1.0 and st[1, E.FROZEN_RUN] == 2.0
    np.testing.assert_array_equal(np.delete(st, 1, axis=0), np.delete(before, 1, axis=0))


def test_a_held_sample_walks_the_offset_in_time():
    """Guard (d) in time: a held sample with ``walk = q`` adds q to P_cc and nothing else; a
    hold of n samples then leaves the offset as uncertain as n updates' walk would."""
    p = wrls(forgetting=1.0, p0=1e8, offset_walk=(1e-3 / 0.3) ** 2)
    st = estimator_state(p, x0=0.6)
    for k in range(200):
        estimator_step(p, st, 1, 0.601 + 1e-5 * k, 0.01, 5.0 + 0.01 * k)
    before = st.copy()
    for _ in range(1000):
        E.estimator_hold(st, 1, p.offset_walk)
    d = st[1] - before[1]
    assert d[E.P + 8] == pytest.approx(1000 * p.offset_walk, rel=1e-4)  # a difference of two sums
    d[E.P + 8] = 0.0
    d[E.FROZEN] = 0.0
    d[E.FROZEN_RUN] = 0.0
    np.testing.assert_array_equal(d, 0.0)


# ---------------------------------------------------------------------------------------
# (2) synthetic contacts with the paper's objects, default parameters
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(OBJECTS))
def test_contact_converges_and_gate_opens_after_convergence(name):
    K, B, xe, n = OBJECTS[name]
    p = wrls()
    t, d, v = push(10.0 / K)  # a 10 N push
    x, xd, f = contact(K, B, xe, n, d, v)
    res = estimate(p, x, xd, f)
    onset = np.argmax(np.abs(f) >= p.force_threshold)
    last = np.nonzero(np.abs(f) >= p.force_threshold)[0][-1]
    ok = converged(res, K, B, xe)
    bad = np.nonzero(~ok[onset:last + 1])[0]
    t_conv = (bad[-1] + 1) * DT  # from onset until converged for good
    # measured: 0.055 s (object 1), 0.096 s (object 2), 0.087 s (object 3)
    assert t_conv < 0.12
    hold = (t > 0.2 + 0.3) & (t < 0.2 + 0.3 + 0.5)
    assert np.all(ok[hold])
    assert np.max(np.abs(res[hold, OUT_K] / K - 1)) < 1e-3
    assert np.max(np.abs(res[hold, OUT_XE] - xe)) < 1e-6
    # gate: opens once, after convergence, never while K^ is more than 5 % off
    g = res[:, OUT_GATE] > 0.5
    assert g[hold].all()
    i_open = np.argmax(g)
    assert i_open - onset >= p.gate_min_updates - 1
    assert np.max(np.abs(res[g, OUT_K] / K - 1)) < 0.05
    assert np.count_nonzero(np.diff(g.astype(int)) == 1) == 1
    # the estimate is held (frozen) after the contact ends, in free space
    np.testing.assert_array_equal(res[-1], res[last])


def test_explicit_reset_at_onset_equals_automatic_reset():
    K, B, xe, n = OBJECTS["object3"]
    p = wrls()
    t, d, v = push(0.005)
    x, xd, f = contact(K, B, xe, n, d, v)
    auto = estimate(p, x, xd, f)
    onset = np.argmax(np.abs(f) >= p.force_threshold)
    st = estimator_state(wrls(), x0=0.0)
    r1 = estimate(p, x[:onset], xd[:onset], f[:onset], st=st)  # free space: frozen
    estimator_reset(p, st, 0, x[onset])
    r2 = estimate(p, x[onset:], xd[onset:], f[onset:], st=st)
    np.testing.assert_array_equal(np.vstack([r1, r2])[onset:], auto[onset:])


def test_axes_are_independent():
    p = wrls()
    st = estimator_state(p)
    K, B, xe, n = OBJECTS["object1"]
    t, d, v = push(0.02)
    x, xd, f = contact(K, B, xe, n, d, v)
    ref = estimate(p, x, xd, f)
    res = estimate(p, x, xd, f, st=st, axis=1)
    np.testing.assert_array_equal(res, ref)
    fresh = estimator_state(p)
    np.testing.assert_array_equal(st[0], fresh[0])
    np.testing.assert_array_equal(st[2], fresh[2])


# ---------------------------------------------------------------------------------------
# the gate must not open on a lucky sample
# ---------------------------------------------------------------------------------------


def test_gate_needs_several_updates():
    p = wrls()
    K, B, xe = 500.0, 10.0, 0.6
    rng = np.random.default_rng(3)
    # fewer than gate_min_updates samples, perfectly consistent, 10 mm of range
    x = xe + 0.001 + 0.01 * rng.random(40)
    xd = 0.1 * rng.standard_normal(40)
    f = K * (x - xe) + B * xd
    res = estimate(p, x, xd, f)
    assert np.all(res[:, OUT_GATE] == 0.0)
    assert res[-1, OUT_K] == pytest.approx(K, rel=1e-5)  # already right, but not trusted
    assert res[-1, OUT_XE] == pytest.approx(xe, abs=1e-7)
    # more of the same: opens once the residual averages have forgotten the first,
    # uninformed samples (measured: after 117 updates)
    res = estimate(p, np.tile(x, 4), np.tile(xd, 4), np.tile(f, 4))
    assert res[-1, OUT_GATE] == 1.0


def test_gentle_touch_keeps_gate_closed_for_ten_minutes_then_push_converges():
    """SYSTEM.md sec. 6 trap: a touch that holds almost no force leaves K unidentifiable."""
    K, B, xe, n = OBJECTS["object3"]
    p = wrls()
    # touch to 0.2 mm (0.4 N, below the 0.3 mm gate range) over 50 ms, then hold still
    assert p.gate_min_range > 0.0002
    t, d, v = push(0.0002, t_rise=0.05, t_hold=0.1, t_fall=1e-9, t_post=0.0)
    d, v, t = d[:300], v[:300], t[:300]  # stop before the fall: still touching
    x, xd, f = contact(K, B, xe, n, d, v)
    st = estimator_state(p)
    res = estimate(p, x, xd, f, st=st)
    assert np.all(res[:, OUT_GATE] == 0.0)
    tr_max = run_const(p, st, 0, x[-1], 0.0, f[-1], 600_000)
    assert np.all(np.isfinite(st)) and st[0, E.GATE] == 0.0
    assert tr_max <= 3 * p.p0 + 1e-9  # P bounded by its reset value
    # now push to 20 mm: converged within 0.5 s of the start of the push
    t2, d2, v2 = push(0.02, t_pre=1e-9, t_rise=0.3, t_hold=0.5, t_fall=1e-9, t_post=0.0)
    d2 = 0.0002 + d2 * (0.0198 / 0.02)
    v2 = v2 * (0.0198 / 0.02)
    x2, xd2, f2 = contact(K, B, xe, n, d2, v2)
    res2 = estimate(p, x2, xd2, f2, st=st)
    ok = converged(res2, K, B, xe)
    bad = np.nonzero(~ok)[0]
    assert bad[-1] * DT < 0.5  # measured: 0.031 s
    g = res2[:, OUT_GATE] > 0.5
    assert g[-1] and np.max(np.abs(res2[g, OUT_K] / K - 1)) < 0.05


def test_gate_rejects_negative_stiffness_and_outputs_are_clipped():
    p = wrls()
    t, d, v = push(0.01)
    # a "spring" that pushes less the deeper it goes, and negative damping
    x, xd, _ = contact(1.0, 0.0, 0.6, 1.0, d, v)
    f = np.where(d > 0, 5.0 - 200.0 * d - 3.0 * v, 0.0)
    res = estimate(p, x, xd, f)
    inside = np.abs(f) >= p.force_threshold
    assert np.all(res[:, OUT_GATE] == 0.0)
    assert res[inside, 6][-1] == pytest.approx(-200.0, rel=1e-3)
    assert res[inside, 7][-1] == pytest.approx(-3.0, rel=1e-2)
    assert np.all(res[:, OUT_K] >= 0.0) and np.all(res[:, OUT_B] >= 0.0)


# ---------------------------------------------------------------------------------------
# (3) robustness: an hour of free space, ten minutes of steady contact
# ---------------------------------------------------------------------------------------


def test_one_hour_of_free_space():
    K, B, xe, n = OBJECTS["object1"]
    t, d, v = push(0.02)
    x, xd, f = contact(K, B, xe, n, d, v)
    p = wrls()
    st = estimator_state(p)
    before = st.copy()
    run_free_space(p, st, 0, 3_600_000, DT)  # frozen: nothing moves
    np.testing.assert_array_equal(st[:, :E.FROZEN], before[:, :E.FROZEN])
    res = estimate(p, x, xd, f, st=st)  # then a contact: the automatic reset fires
    onset = np.argmax(np.abs(f) >= p.force_threshold)
    bad = np.nonzero(~converged(res, K, B, xe)[onset:800])[0]
    assert (bad[-1] + 1) * DT < 0.5  # measured: 0.055 s, as from a fresh state


def test_one_hour_of_free_space_with_only_the_covariance_bound():
    """Freeze and automatic reset off: an hour of f = 0 with a moving regressor."""
    K, B, xe, n = OBJECTS["object1"]
    p = wrls(force_threshold=0.0, auto_reset_after=np.inf)
    st = estimator_state(p, x0=0.5)
    tr_max, skew = run_free_space(p, st, 0, 3_600_000, DT)
    assert np.all(np.isfinite(st))
    assert tr_max <= 3 * p.p0 * (1 + 1e-12)
    assert skew == 0.0  # P is symmetric by construction, every step
    assert np.all(np.linalg.eigvalsh(st[0, 3:12].reshape(3, 3)) > 0)
    t, d, v = push(0.02, t_pre=1e-9)
    x, xd, f = contact(K, B, xe, n, d, v)
    on = np.abs(f) >= 0.2  # the freeze is off: feed the contact samples only
    # with a reset at contact onset: as from a fresh state
    st_reset = st.copy()
    estimator_reset(p, st_reset, 0, x[on][0])
    res = estimate(p, x[on], xd[on], f[on], st=st_reset)
    assert (np.nonzero(~converged(res, K, B, xe))[0][-1] + 1) * DT < 0.5
    # without one, an hour of f = 0 is unlearnt at the rate the bound allows: slower
    res = estimate(p, x[on], xd[on], f[on], st=st)
    bad = np.nonzero(~converged(res, K, B, xe))[0]
    assert (bad[-1] + 1) * DT < 1.5  # measured: 0.99 s


def test_without_guards_steady_contact_blows_up_the_covariance():
    """Why guard (b) exists: at lambda = 0.9 the unexcited directions grow 1/lambda a tick."""
    p = wrls(p_max=np.inf)
    st = estimator_state(p, x0=0.6)
    tr = run_const(p, st, 0, 0.61, 0.0, 5.0, 1000)  # one second of steady contact
    assert tr > 1e40 or not np.isfinite(tr)


def test_ten_minutes_of_steady_contact_then_a_new_object():
    K, B, xe, n = OBJECTS["object1"]
    p = wrls()
    st = estimator_state(p)
    t, d, v = push(0.02, t_fall=1e-9, t_post=0.0)
    t, d, v = t[:900], d[:900], v[:900]  # push and hold, no release
    x, xd, f = contact(K, B, xe, n, d, v)
    estimate(p, x, xd, f, st=st)
    tr_max = run_const(p, st, 0, x[-1], 0.0, f[-1], 600_000)  # 10 min, zero velocity
    assert np.all(np.isfinite(st))
    assert tr_max <= p.p_max * (1 + 1e-12)
    out = np.zeros(N_OUT)
    estimator_outputs(p, st, 0, out)
    assert out[OUT_K] == pytest.approx(K, rel=1e-3) and out[OUT_GATE] == 1.0
    # release, free space, then a different object on the same axis: the automatic
    # reset at the new contact onset gives convergence within 0.5 s
    K2, B2, xe2 = 2000.0, 20.0, 0.61
    t2, d2, v2 = push(0.005)
    x2, xd2, f2 = contact(K2, B2, xe2, 1.0, d2, v2)
    res = estimate(p, x2, xd2, f2, st=st)
    onset = np.argmax(np.abs(f2) >= p.force_threshold)
    hold = (t2 > 0.5) & (t2 < 1.0)
    ok = converged(res, K2, B2, xe2)
    assert ok[hold].all()
    assert (np.nonzero(~ok[onset:np.argmax(hold)])[0][-1] + 1) * DT < 0.5  # measured 0.08 s
    g = res[:, OUT_GATE] > 0.5
    assert np.max(np.abs(res[g & (np.arange(len(g)) >= onset), OUT_K] / K2 - 1)) < 0.05


def test_without_reset_a_new_object_is_tracked_slowly():
    """The cost of the small covariance bound: with no reset at contact onset the estimator
    barely forgets, and a different object is not learnt within 0.5 s (measured: K^ 1588
    instead of 2000 after 0.5 s, converged after 0.77 s), while the gate, latched since the
    first contact, stays open: the reset at contact onset is part of the design."""
    p = wrls(auto_reset_after=np.inf)
    st = estimator_state(p, x0=0.6)
    t, d, v = push(0.02)
    x, xd, f = contact(500.0, 10.0, 0.60, 1.0, d, v)
    estimate(p, x, xd, f, st=st)
    t2, d2, v2 = push(0.005)
    x2, xd2, f2 = contact(2000.0, 20.0, 0.61, 1.0, d2, v2)
    res = estimate(p, x2, xd2, f2, st=st)
    onset = np.argmax(np.abs(f2) >= p.force_threshold)
    assert abs(res[onset + 500, OUT_K] / 2000.0 - 1) > 0.05


# ---------------------------------------------------------------------------------------
# (4) sensor noise
# ---------------------------------------------------------------------------------------

SEEDS = range(20)


def noisy_runs(name, p, force_std=0.05, vel_std=0.0):
    K, B, xe, n = OBJECTS[name]
    t, d, v = push(10.0 / K)
    x, xd, f = contact(K, B, xe, n, d, v)
    end_hold = int(round((0.2 + 0.3 + 0.5) / DT)) - 1
    rows = []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        fm = f + force_std * rng.standard_normal(len(f))
        xdm = xd + vel_std * rng.standard_normal(len(f))
        res = estimate(p, x, xdm, fm)
        g = res[:, OUT_GATE] > 0.5
        k_err_gate = np.max(np.abs(res[g, OUT_K] / K - 1)) if g.any() else np.nan
        onset = np.argmax(np.abs(fm) >= p.force_threshold)
        rows.append((k_err_gate, res[end_hold, OUT_K] / K - 1, res[end_hold, 7] - B,
                     res[end_hold, OUT_XE] - xe, g[end_hold], (np.argmax(g) - onset) * DT,
                     np.count_nonzero(np.diff(g.astype(int)) != 0)))
    return np.array(rows, dtype=float)


@pytest.mark.parametrize("name", list(OBJECTS))
def test_force_noise(name):
    K, B, xe, n = OBJECTS[name]
    r = noisy_runs(name, wrls())
    # the gate opens in every run, once, within 0.3 s of onset (measured: 0.12-0.18 s;
    # noise-free 0.08 s)
    assert np.all(r[:, 4] == 1.0) and np.all(r[:, 6] == 1)
    assert np.all(r[:, 5] < 0.3)
    # and never while K^ is more than 5 % off (measured worst over the seeds: 2.8 %, 2.2 %,
    # 2.0 %)
    assert np.nanmax(r[:, 0]) < 0.05
    # at the end of the hold: K^ within 5 % (measured: sd 0.56 %, 0.39 %, 0.17 %)
    assert np.max(np.abs(r[:, 1])) < 0.05
    # B^ (unclipped): bias over 20 seeds, measured +0.03, +0.05, -0.15 N s/m
    assert abs(r[:, 2].mean()) < 0.3
    assert np.max(np.abs(r[:, 3])) < 5e-4  # x_e within 0.5 mm


def test_paper_memory_alone_is_too_short_for_a_noisy_sensor():
    """With the covariance bound at trace(P(0)) the estimator keeps lambda = 0.9's memory of
    ~10 samples: K^ at the end of the hold is 11 % off (RMS over the seeds), and the gate's
    covariance criterion rightly never opens (why p_max defaults to 10)."""
    for name in ("object1", "object3"):
        r = noisy_runs(name, wrls(p_max=3e4))
        assert np.sqrt(np.mean(r[:, 1] ** 2)) > 0.05
        assert np.all(r[:, 4] == 0.0) and np.all(r[:, 6] == 0)


def test_velocity_noise_biases_damping_low():
    """Errors in the regressor (velocity noise 2 mm/s) attenuate B^: measured -9 %
    (object 1, 20 mm push) and -50 % (object 3, 5 mm push: slower, so a worse ratio of
    velocity to noise)."""
    for name, frac in (("object1", 0.05), ("object3", 0.3)):
        K, B, _, _ = OBJECTS[name]
        r = noisy_runs(name, wrls(), vel_std=0.002)
        assert r[:, 2].mean() < -frac * B


# ---------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"forgetting": 0.0}, "forgetting"),
        ({"forgetting": 1.01}, "forgetting"),
        ({"p0": -1.0}, "p0"),
        ({"p_max": 0.0}, "p_max"),
        ({"p_max": float("nan")}, "p_max"),
        ({"force_threshold": -0.1}, "force_threshold"),
        ({"position_scale": 0.0}, "position_scale"),
        ({"velocity_scale": float("inf")}, "velocity_scale"),
        ({"k_prior": -1.0}, "k_prior"),
        ({"gate_min_updates": 0}, "gate_min_updates"),
        ({"gate_max_residual": 0.5, "gate_close_residual": 0.1}, "gate_close_residual"),
        ({"auto_reset_after": 0.0}, "auto_reset_after"),
        ({"residual_window": "long"}, "residual_window"),
        ({"offset_walk": -1e-6}, "offset_walk"),
    ],
)
def test_validation_names_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}: (got .* allowed range|expected)"):
        wrls(**kwargs)


def test_invalid_samples_are_ignored():
    p = wrls()
    st = estimator_state(p, x0=0.6)
    before = st.copy()
    for x, xd, f in ((np.nan, 0.0, 5.0), (0.61, np.inf, 5.0), (0.61, 0.0, np.nan),
                     (0.61, 0.0, np.inf)):
        estimator_step(p, st, 0, x, xd, f)
    np.testing.assert_array_equal(st[:, :E.FROZEN], before[:, :E.FROZEN])




@njit
def _drive_all(p, s, out, th, n):
    for k in range(n):
        f = 5.0 + 0.001 * (k % 100) if k % 3 else 0.0  # excited and frozen steps
        estimator_step(p, s, 0, 0.61 + 1e-5 * (k % 100), 0.01, f)
        estimator_outputs(p, s, 0, out)
        estimator_theta(p, s, 0, th)
        if k % 500 == 0:
            estimator_reset(p, s, 0, 0.6)


def test_kernels_do_not_allocate():
    p = wrls()
    args = (p, estimator_state(p), np.zeros(N_OUT), np.zeros(3))
    _drive_all(*args, 1)  # compile
    # argument unboxing costs a fixed number of allocations; the kernels add none
    assert allocations(lambda: _drive_all(*args, 10_000)) == allocations(
        lambda: _drive_all(*args, 1))


# ---------------------------------------------------------------------------------------
# (5) a re-touch from the last trusted estimate (estimator_reset_prior)
# ---------------------------------------------------------------------------------------

# the robust rule's estimator (scenario defaults; sim.build's conversions at dt = 1 ms)
ROBUST = dict(forgetting=1.0, p0=1e8, force_threshold=0.0, p_max=1.0, gate_max_residual=0.12,
              gate_close_residual=0.4, residual_force_floor=3.0, gate_min_force_range=0.3,
              gate_relaxed_k_std=0.05, gate_relax_updates=500, offset_walk=(DT / 0.3) ** 2,
              auto_reset_after=np.inf)


def _learnt(K, noise, seed=1):
    """A 2 N push with a 3 s hold on ``(K, 10 N s/m, 0.6 m)`` under ``noise``: the estimator's
    state and its last outputs (the contact samples only, reset at the onset)."""
    p = wrls(**ROBUST)
    t, d, v = push(2.0 / K, t_hold=3.0)
    x, xd, f = contact(K, 10.0, 0.6, 1.0, d, v)
    m = d > 0
    st = estimator_state(p, x0=x[m][0])
    f_m = f[m] + noise * np.random.default_rng(seed).standard_normal(m.sum())
    res = estimate(p, x[m], xd[m], f_m, st=st)
    return p, st, res[-1]


def _retouch(p, st, last, x, xd, f, prior=True):
    st2 = estimator_state(p, x0=x[0])
    if prior:
        estimator_reset_prior(p, st2, 0, x[0], last[OUT_K], last[7], last[OUT_XE], st[0, E.P], st[0, E.P + 1],
                              st[0, E.P + 4], st[0, E.RESID_MS])
    return estimate(p, x, xd, f, st=st2)


def test_a_prior_starts_from_the_estimate_no_stronger_than_the_gate():
    p, st, last = _learnt(2000.0, 0.05)
    k, b, xe = last[OUT_K], last[7], last[OUT_XE]
    rel_before = np.sqrt(st[0, E.RESID_MS] * st[0, E.P]) / (k * p.position_scale)
    assert rel_before < p.gate_max_k_std  # measured 0.2 %: 3 s of hold teach K well
    st2 = estimator_state(p, x0=0.6003)
    estimator_reset_prior(p, st2, 0, 0.6003, k, b, xe, st[0, E.P], st[0, E.P + 1], st[0, E.P + 4],
                          st[0, E.RESID_MS])
    out = np.zeros(N_OUT)
    estimator_outputs(p, st2, 0, out)
    th = np.zeros(3)
    estimator_theta(p, st2, 0, th)
    assert out[OUT_K] == pytest.approx(k) and th[1] == pytest.approx(b)
    assert out[OUT_XE] == pytest.approx(xe, abs=1e-12) and out[OUT_GATE] == 0.0
    # the prior is raised to the strict gate's standard error, its K-B correlation kept
    rel = np.sqrt(st2[0, E.RESID_MS] * st2[0, E.P]) / (k * p.position_scale)
    assert rel == pytest.approx(p.gate_max_k_std)
    corr = lambda s: s[0, E.P + 1] / np.sqrt(s[0, E.P] * s[0, E.P + 4])
    assert corr(st2) == pytest.approx(corr(st))
    assert st2[0, E.P + 8] == p.p0 and st2[0, E.P + 2] == 0.0  # the offset learnt afresh
    assert st2[0, E.PRIOR_BAND] == pytest.approx(3 * p.gate_max_k_std * k)


def test_a_light_retouch_is_trusted_on_the_prior_and_not_without_it():
    """A re-touch that only rests on the object (0.1 N, constant, over 0.13 N of residual bias
    and 0.076 N of noise) tells nothing of K: learnt afresh the gate stays shut (K^ unknown);
    from the last contact's estimate it opens after gate_min_updates and K^ stays right."""
    K = 2266.0
    p, st, last = _learnt(K, 0.076)
    n = 3000
    d = np.full(n, 0.1 / K)
    x, xd, f = contact(K, 10.0, 0.6, 1.0, d, np.zeros(n))
    f = f + 0.13 + 0.076 * np.random.default_rng(7).standard_normal(n)
    fresh = _retouch(p, st, last, x, xd, f, prior=False)
    assert not (fresh[:, OUT_GATE] > 0.5).any()
    res = _retouch(p, st, last, x, xd, f)
    g = res[:, OUT_GATE] > 0.5
    n_min = int(p.gate_min_updates)
    assert g[n_min:].all() and not g[: n_min - 1].any()
    assert np.max(np.abs(res[g, OUT_K] / K - 1)) < 0.02  # measured 0.5 %
    assert np.max(np.abs(res[g, OUT_XE] - 0.6)) < 2e-4  # the bias read as 0.06 mm of surface


@pytest.mark.parametrize("K1, K2", [(500.0, 2000.0), (2000.0, 500.0), (54.0, 200.0)])
def test_a_push_on_a_different_object_refutes_the_prior(K1, K2):
    """The object is not the one the prior learnt (which a scenario cannot do: its objects do
    not change): as the push rises K^ leaves the prior's band and the estimator learns afresh.
    The wrong prior is trusted only until then, and no wrong estimate after it."""
    p, st, last = _learnt(K1, 0.05)
    t, d, v = push(2.0 / K2, t_hold=1.0)
    x, xd, f = contact(K2, 10.0, 0.6002, 1.0, d, v)
    m = d > 0
    x, xd, f = x[m], xd[m], f[m] + 0.05 * np.random.default_rng(7).standard_normal(m.sum())
    res = _retouch(p, st, last, x, xd, f)
    g = res[:, OUT_GATE] > 0.5
    wrong = g & (np.abs(res[:, OUT_K] / K2 - 1) > 0.1)
    # trusted on the old estimate for 95, 51 and 313 samples (the soft prior is the strongest:
    # its contact's 37 mm of penetration taught it most), all in one run from the onset
    assert np.count_nonzero(wrong) * DT < 0.4
    w = np.nonzero(wrong)[0]
    assert w.size == 0 or w[-1] - w[0] + 1 == w.size  # one run: none after the refutation
    assert abs(res[-1, OUT_K] / K2 - 1) < 0.05 and g[-1]  # measured 0.3 %, 0.3 %, 2.1 %


# ---------------------------------------------------------------------------------------
# (6) the relaxed gate's ramp (gate_relax_ramp_updates)
# ---------------------------------------------------------------------------------------

def _dithered(K, noise, seed, n=8000):
    """A 1 mm hold on ``(K, 10 N s/m, 0.6 m)`` with a 0.4 mm, 4 Hz dither (the learning phase's
    probe) under ``noise``: positions, velocities, forces."""
    t = np.arange(n) * DT
    d = 1e-3 + 4e-4 * np.sin(2 * np.pi * 4.0 * t)
    v = 4e-4 * 2 * np.pi * 4.0 * np.cos(2 * np.pi * 4.0 * t)
    x, xd, f = contact(K, 10.0, 0.6, 1.0, d, v)
    return x, xd, f + noise * np.random.default_rng(seed).standard_normal(n)


def _opening(p, x, xd, f):
    st = estimator_state(p, x0=0.6)
    res = estimate(p, x, xd, f, st=st)
    return int(np.argmax(res[:, OUT_GATE] > 0.5)) if res[:, OUT_GATE].any() else None, res


def test_the_relaxed_limit_rises_over_the_ramp():
    """With the ramp the gate opens where the standard error of K^ first meets
    ``gate_max_k_std + (gate_relaxed_k_std - gate_max_k_std) (n - gate_relax_updates) / ramp``,
    later than with the step and on a smaller standard error."""
    K = 500.0
    x, xd, f = _dithered(K, 0.3, seed=3)
    step = wrls(**ROBUST)
    ramp = wrls(**ROBUST, gate_relax_ramp_updates=4000)
    i_step, _ = _opening(step, x, xd, f)
    i_ramp, _ = _opening(ramp, x, xd, f)
    assert i_step is not None and i_ramp is not None and i_ramp > i_step

    def rel_and_limit(i):
        st = estimator_state(ramp, x0=0.6)
        estimate(ramp, x[:i + 1], xd[:i + 1], f[:i + 1], st=st)
        n = st[0, E.N_UPD]
        lim = 0.01 + 0.04 * min(1.0, (n - 500) / 4000)
        return E.estimator_k_rel_std(ramp, st, 0), lim

    rel, lim = rel_and_limit(i_ramp)
    rel_prev, lim_prev = rel_and_limit(i_ramp - 1)
    assert rel <= lim and rel_prev > lim_prev
    assert 0.01 < lim < 0.05  # opened on the ramp, not at its end
    rel_step, _ = rel_and_limit(i_step)
    assert rel < rel_step


def test_the_ramp_hands_on_fewer_coarse_estimates():
    """Over 200 noise draws of the same dithered hold (0.3 N of noise on 500 N/m, no
    excitation after the hand-on to mend it), K^ at the gate's opening: with the step 18 draws
    are more than 10 % off, with the ramp 2; the 90th percentile of the error falls from
    8.8 % to 6.3 % (measured)."""
    K = 500.0
    step = wrls(**ROBUST)
    ramp = wrls(**ROBUST, gate_relax_ramp_updates=4000)
    err = {"step": [], "ramp": []}
    for seed in range(200):
        x, xd, f = _dithered(K, 0.3, seed=100 + seed)
        for name, p in (("step", step), ("ramp", ramp)):
            i, res = _opening(p, x, xd, f)
            assert i is not None
            err[name].append(abs(res[i, OUT_K] / K - 1.0))
    e_s, e_r = np.array(err["step"]), np.array(err["ramp"])
    assert (e_r > 0.1).sum() < (e_s > 0.1).sum()
    assert np.percentile(e_r, 90) < 0.8 * np.percentile(e_s, 90)
