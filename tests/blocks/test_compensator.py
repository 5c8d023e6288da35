"""Tests of the neural-network compensator, eq. 12-25 and 30-33.

Every check calls the compiled kernels; reference numbers are computed here with numpy or
by hand, never with the package's own formulas.
"""

from __future__ import annotations

import inspect
import math
import re

import numpy as np
import pytest
from numba import njit

from teleadapt.blocks import compensator as C
from teleadapt.blocks.compensator import (
    CompensatorParams,
    CompensatorState,
    bipolar_sigmoid,
    compensator_forward,
    compensator_params,
    compensator_reset,
    compensator_state,
    compensator_step,
    check_compatible,
    follower_defaults,
    leader_defaults,
    scaling_from_ranges,
)

WEIGHTS = ("W1", "b1", "W2", "b2")


def copy_state(s: CompensatorState) -> CompensatorState:
    return CompensatorState(*(a.copy() for a in s))


def net_output(p, s, u_raw):
    out = np.zeros(p.n_out)
    compensator_forward(p, s, u_raw, out)
    return out


def cost(p, s, u_raw, phi):
    """``J = 0.5 |Phi - tau_N(W)|^2`` of eq. 19 with the printed error."""
    e = phi - net_output(p, s, u_raw)
    return 0.5 * float(e @ e)


def fd_gradient(p, s, u_raw, phi, h=1e-5):
    """Central finite differences of ``J`` with respect to every weight and bias."""
    grads = {}
    for name in WEIGHTS:
        arr = getattr(s, name)
        g = np.zeros_like(arr)
        for idx in np.ndindex(arr.shape):
            w0 = arr[idx]
            arr[idx] = w0 + h
            jp = cost(p, s, u_raw, phi)
            arr[idx] = w0 - h
            jm = cost(p, s, u_raw, phi)
            arr[idx] = w0
            g[idx] = (jp - jm) / (2.0 * h)
        grads[name] = g
    return grads


def rel_err(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


# --------------------------------------------------------------------------------------
# 1. the learning update is the gradient of J (eq. 19-25, derivative corrected)
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def gradient_case():
    p = compensator_params(
        k_p=1.0, k_i=0.0, offset=np.linspace(-0.2, 0.3, 12), scale=np.linspace(0.5, 2.0, 12)
    )
    s = compensator_state(p, 3, init_scale=2.0, output_init_scale=2.0)
    rng = np.random.default_rng(7)
    u_raw = rng.uniform(-1.5, 1.5, 12)
    phi = rng.normal(0.0, 1.0, 3)
    grads = fd_gradient(p, s, u_raw, phi)
    before = copy_state(s)
    out = np.zeros(3)
    compensator_step(p, s, u_raw, phi, out)
    change = {n: getattr(s, n) - getattr(before, n) for n in WEIGHTS}
    return p, before, s, u_raw, phi, grads, change


def test_update_equals_minus_eta_gradient(gradient_case):
    p, before, after, u_raw, phi, grads, change = gradient_case
    assert p.eta == 0.008 and p.mu == 0.0
    # hidden activations are spread out, so the derivative matters
    assert np.ptp(after.Y) > 1.0
    for name in WEIGHTS:
        expected = -p.eta * grads[name]
        scale = np.max(np.abs(expected))
        assert scale > 1e-4, name
        np.testing.assert_allclose(
            change[name], expected, rtol=1e-6, atol=1e-8 * scale, err_msg=name
        )
        assert rel_err(change[name], expected) < 1e-7, name  # measured about 1e-10


def test_misprinted_derivative_fails_the_gradient_check(gradient_case):
    p, before, after, u_raw, phi, grads, change = gradient_case
    u, Y = after.u, after.Y  # activations of the pre-update forward pass
    E = phi - after.tau
    back = before.W2 @ E  # sum_k E_k W2_jk, pre-update W2
    misprint = 0.5 * (1.0 - Y) ** 2  # eq. 22 and 24 as printed
    right = 0.5 * (1.0 - Y**2)
    dW1_misprint = p.eta * np.outer(u, misprint * back)
    db1_misprint = p.eta * misprint * back
    dW1_right = p.eta * np.outer(u, right * back)
    assert rel_err(dW1_right, -p.eta * grads["W1"]) < 1e-7
    # the misprint is off by a factor (1 - Y) / (1 + Y) per hidden unit: order-one errors
    assert rel_err(dW1_misprint, -p.eta * grads["W1"]) > 0.5
    assert rel_err(db1_misprint, -p.eta * grads["b1"]) > 0.5
    # and the kernel used the pre-update W2: with the post-update one the check fails too
    dW1_post = p.eta * np.outer(u, right * (after.W2 @ E))
    assert rel_err(dW1_post, -p.eta * grads["W1"]) > 1e-3


# --------------------------------------------------------------------------------------
# 2. the network learns a fixed smooth map online, sample by sample
# --------------------------------------------------------------------------------------


def smooth_map(U):
    return np.stack(
        [
            np.sin(U[:, 0]) + 0.5 * U[:, 1] * U[:, 2],
            0.8 * np.tanh(U[:, 3] - 0.5 * U[:, 4]) + 0.3 * U[:, 5],
            0.5 * np.sin(U[:, 6] + U[:, 7]) + 0.3 * U[:, 8] * np.cos(U[:, 9]),
        ],
        axis=1,
    )


@njit
def _train(p, s, U, T, out):
    for n in range(U.shape[0]):
        compensator_step(p, s, U[n], T[n], out)


@njit
def _predict(p, s, U, P):
    for n in range(U.shape[0]):
        compensator_forward(p, s, U[n], P[n])


def learn_map(seed, steps=1_000_000, chunk=100_000):
    """Train online on ``steps`` random samples; return (before, after) normalised RMS."""
    p = compensator_params(k_p=1.0, k_i=0.0)  # eta = 0.008, mu = 0, E = Phi - tau_N
    s = compensator_state(p, seed)
    test_rng = np.random.default_rng(1)
    Ut = test_rng.uniform(-1.0, 1.0, (4000, 12))
    Tt = smooth_map(Ut)
    sd = Tt.std(axis=0)

    def score():
        P = np.zeros_like(Tt)
        _predict(p, s, Ut, P)
        per_output = np.sqrt(np.mean((P - Tt) ** 2, axis=0)) / sd
        pooled = np.sqrt(np.mean((P - Tt) ** 2)) / np.sqrt(np.mean(sd**2))
        return per_output, pooled

    r0 = score()
    rng = np.random.default_rng(100 + seed)
    out = np.zeros(3)
    for _ in range(steps // chunk):
        U = rng.uniform(-1.0, 1.0, (chunk, 12))
        _train(p, s, U, smooth_map(U), out)
    assert np.all(np.isfinite(s.W1))
    return r0, score()


def test_learns_smooth_map_one_seed():
    (r0, pooled0), (r1, pooled1) = learn_map(seed=1)
    assert np.all(r0 > 0.9)  # the untrained net explains nothing
    # measured after 10^6 steps: per output [0.024, 0.012, 0.072], pooled 0.037
    assert np.all(r1 < 0.10), r1
    assert pooled1 < 0.05, pooled1


def test_learns_smooth_map_across_seeds():
    pooled = np.array([learn_map(seed)[1][1] for seed in range(10)])
    # measured: median 0.041, nine seeds in [0.037, 0.048], seed 0 stuck at 0.115
    # (a plateau: the product u1 u2 never gets its own hidden units)
    assert np.median(pooled) < 0.06, pooled
    assert np.sum(pooled < 0.10) >= 8, pooled
    assert np.max(pooled) < 0.2, pooled


# --------------------------------------------------------------------------------------
# 3. output path, switches and modes, checked by hand
# --------------------------------------------------------------------------------------


def constant_net(p, b2):
    """Zero weights: Y = 0, so tau_N = b2 whatever the inputs."""
    s = compensator_state(p, 0, init_scale=0.0, output_init_scale=0.0)
    s.b2[:] = b2
    return s


@pytest.mark.parametrize("mode", ["sum", "time"])
def test_integral_modes_and_gains_by_hand(mode):
    k_p = np.array([5.0, 1.5, 2.0])
    k_i = np.array([0.07, 0.01, 0.5])
    dt = 0.002
    p = compensator_params(eta=0.0, k_p=k_p, k_i=k_i, integral=mode, dt=dt)
    b2 = np.array([1.0, -2.0, 0.5])
    s = constant_net(p, b2)
    out = np.zeros(3)
    rng = np.random.default_rng(0)
    for n in range(1, 5):
        compensator_step(p, s, rng.normal(size=12), rng.normal(size=3), out)
        integral = n * b2 if mode == "sum" else n * dt * b2
        np.testing.assert_allclose(s.integral, integral, rtol=1e-15)
        np.testing.assert_allclose(out, k_p * b2 + k_i * integral, rtol=1e-15)
    # after 4 ticks, sum mode: u_N = 5*1 + 0.07*4 = 5.28 for the first output
    if mode == "sum":
        assert out[0] == pytest.approx(5.28, rel=1e-15)
        assert out[1] == pytest.approx(-3.0 - 0.08, rel=1e-15)
    else:
        assert out[0] == pytest.approx(5.0 + 0.07 * 0.008, rel=1e-15)
    np.testing.assert_array_equal(s.u_N, out)


@pytest.mark.parametrize("mode", ["sum", "time"])
def test_output_uses_this_ticks_pre_update_tau(mode):
    """While learning: u_N from the forward pass of the weights before the update."""
    p = leader_defaults(integral=mode, dt=1e-3)
    s = compensator_state(p, 5, output_init_scale=1.0)
    rng = np.random.default_rng(11)
    out = np.zeros(3)
    taus = []
    for _ in range(6):
        u_raw, phi = rng.normal(size=12), rng.normal(size=3)
        taus.append(net_output(p, copy_state(s), u_raw))
        compensator_step(p, s, u_raw, phi, out)
        integral = np.sum(taus, axis=0) * (1.0 if mode == "sum" else 1e-3)
        np.testing.assert_allclose(s.tau, taus[-1], rtol=1e-14)
        np.testing.assert_allclose(out, 5.0 * taus[-1] + 0.07 * integral, rtol=1e-13)


def test_defaults_are_the_papers():
    lp, fp = leader_defaults(), follower_defaults()
    for p in (lp, fp):
        assert (p.n_in, p.n_hidden, p.n_out) == (12, 9, 3)
        assert (p.eta, p.mu) == (0.008, 0.0)
        assert p.error_mode == C.ERROR_PRINTED and p.integral_mode == C.INTEGRAL_SUM
        assert p.enabled and p.dt == 1e-3
        np.testing.assert_array_equal(p.offset, np.zeros(12))
        np.testing.assert_array_equal(p.scale, np.ones(12))
    np.testing.assert_array_equal(lp.k_p, [5.0] * 3)
    np.testing.assert_array_equal(lp.k_i, [0.07] * 3)
    np.testing.assert_array_equal(fp.k_p, [1.5] * 3)
    np.testing.assert_array_equal(fp.k_i, [0.01] * 3)
    assert follower_defaults(mu=0.5).mu == 0.5


def test_disabled_outputs_zeros_and_keeps_everything():
    p = leader_defaults()
    s = compensator_state(p, 2)
    out = np.zeros(3)
    rng = np.random.default_rng(3)
    for _ in range(3):
        compensator_step(p, s, rng.normal(size=12), rng.normal(size=3), out)
    assert np.all(s.integral != 0.0)
    frozen = copy_state(s)
    n_sigs = len(compensator_step.signatures)
    off = p._replace(enabled=False)
    out[:] = 123.0
    for _ in range(5):
        compensator_step(off, s, rng.normal(size=12), rng.normal(size=3), out)
        np.testing.assert_array_equal(out, 0.0)
    for a, b in zip(s, frozen):
        np.testing.assert_array_equal(a, b)
    assert len(compensator_step.signatures) == n_sigs  # switching off did not recompile
    compensator_step(p, s, rng.normal(size=12), rng.normal(size=3), out)
    assert np.all(out != 0.0)


def tiny_params(**kw):
    return compensator_params(
        n_in=1, n_hidden=1, n_out=1, offset=0.25, scale=2.0, k_p=1.0, k_i=0.0, **kw
    )


def tiny_state(p, w1, b1, w2, b2):
    s = compensator_state(p, 0)
    s.W1[0, 0], s.b1[0], s.W2[0, 0], s.b2[0] = w1, b1, w2, b2
    return s


def hand_step(w, x_raw, phi, *, eta, mu=0.0, prev=(0.0, 0.0, 0.0, 0.0), classic=False):
    """Eq. 16-25 for a 1-1-1 network in plain scalars; returns new weights and changes."""
    w1, b1, w2, b2 = w
    x = (x_raw - 0.25) * 2.0
    a = w1 * x + b1
    y = (1.0 - math.exp(-a)) / (1.0 + math.exp(-a))  # eq. 16 as printed
    tau = w2 * y + b2
    e = phi if classic else phi - tau
    d_hidden = 0.5 * (1.0 - y * y) * e * w2
    dw1 = eta * d_hidden * x + mu * prev[0]
    db1 = eta * d_hidden + mu * prev[1]
    dw2 = eta * e * y + mu * prev[2]
    db2 = eta * e + mu * prev[3]
    new = (w1 + dw1, b1 + db1, w2 + dw2, b2 + db2)
    return new, (dw1, db1, dw2, db2), tau


def weights_of(s):
    return (s.W1[0, 0], s.b1[0], s.W2[0, 0], s.b2[0])


@pytest.mark.parametrize("error", ["printed", "classic"])
def test_error_modes_by_hand_on_tiny_network(error):
    p = tiny_params(eta=0.1, error=error)
    w = (0.7, -0.3, 1.2, 0.4)
    s = tiny_state(p, *w)
    x_raw, phi = 0.9, 2.0
    new, _, tau = hand_step(w, x_raw, phi, eta=0.1, classic=(error == "classic"))
    out = np.zeros(1)
    compensator_step(p, s, np.array([x_raw]), np.array([phi]), out)
    assert out[0] == pytest.approx(tau, rel=1e-14)
    np.testing.assert_allclose(weights_of(s), new, rtol=1e-14)
    # the two modes differ by E: phi vs phi - tau (tau = 1.2 * f(0.95) + 0.4)
    assert s.E[0] == pytest.approx(2.0 if error == "classic" else 2.0 - tau, rel=1e-14)
    if error == "classic":
        # b2 moves by eta * Phi = 0.2 exactly
        assert s.b2[0] - 0.4 == pytest.approx(0.2, rel=1e-12)


def test_momentum_two_steps_by_hand():
    mu, eta = 0.6, 0.05
    p = tiny_params(eta=eta, mu=mu)
    w0 = (0.7, -0.3, 1.2, 0.4)
    s = tiny_state(p, *w0)
    out = np.zeros(1)
    w1, d1, _ = hand_step(w0, 0.9, 2.0, eta=eta, mu=mu)
    compensator_step(p, s, np.array([0.9]), np.array([2.0]), out)
    np.testing.assert_allclose(weights_of(s), w1, rtol=1e-14)
    w2, d2, _ = hand_step(w1, -0.4, -1.0, eta=eta, mu=mu, prev=d1)
    compensator_step(p, s, np.array([-0.4]), np.array([-1.0]), out)
    np.testing.assert_allclose(weights_of(s), w2, rtol=1e-14)
    np.testing.assert_allclose((s.dW1[0, 0], s.db1[0], s.dW2[0, 0], s.db2[0]), d2, rtol=1e-14)
    # the output bias sees no hidden derivative: db2(2) = eta E2 + mu eta E1 by hand
    e1 = 2.0 - (1.2 * math.tanh(0.5 * (0.7 * 1.3 - 0.3)) + 0.4)
    assert d1[3] == pytest.approx(eta * e1, rel=1e-14)


def test_momentum_is_plain_step_plus_mu_times_previous_change():
    """Full size: W(2) - W(1) = [change of a mu = 0 twin from W(1)] + mu (W(1) - W(0))."""
    p = leader_defaults(mu=0.7)
    p0 = p._replace(mu=0.0)
    s = compensator_state(p, 9, output_init_scale=1.0)
    rng = np.random.default_rng(4)
    inputs = [(rng.normal(size=12), rng.normal(size=3)) for _ in range(2)]
    out = np.zeros(3)
    s0 = copy_state(s)
    compensator_step(p, s, *inputs[0], out)
    s1 = copy_state(s)
    compensator_step(p, s, *inputs[1], out)
    twin = copy_state(s1)
    compensator_step(p0, twin, *inputs[1], out)
    for name in WEIGHTS:
        plain = getattr(twin, name) - getattr(s1, name)
        first = getattr(s1, name) - getattr(s0, name)
        np.testing.assert_allclose(
            getattr(s, name) - getattr(s1, name), plain + 0.7 * first, rtol=1e-10, atol=1e-15
        )
        np.testing.assert_allclose(getattr(s, "d" + name), plain + 0.7 * first, atol=1e-15)


def test_reset_zeroes_integral_and_momentum_keeps_weights():
    p = leader_defaults(mu=0.5)
    s = compensator_state(p, 1)
    out = np.zeros(3)
    rng = np.random.default_rng(5)
    for _ in range(4):
        compensator_step(p, s, rng.normal(size=12), rng.normal(size=3), out)
    kept = {n: getattr(s, n).copy() for n in WEIGHTS}
    compensator_reset(p, s)
    for n in ("integral", "dW1", "db1", "dW2", "db2", "u_N"):
        np.testing.assert_array_equal(getattr(s, n), 0.0)
    for n in WEIGHTS:
        np.testing.assert_array_equal(getattr(s, n), kept[n])


def test_input_scaling():
    lo = np.array([-2.0, 0.0, 10.0])
    hi = np.array([2.0, 4.0, 30.0])
    offset, scale = scaling_from_ranges(lo, hi)
    np.testing.assert_allclose((lo - offset) * scale, -1.0)
    np.testing.assert_allclose((hi - offset) * scale, 1.0)
    p = compensator_params(n_in=3, offset=offset, scale=scale, input_limit=1.5)
    s = compensator_state(p, 0)
    compensator_forward(p, s, np.array([1.0, 100.0, 10.0]), np.zeros(3))
    np.testing.assert_allclose(s.u, [0.5, 1.5, -1.0])  # the middle one clipped at 1.5


# --------------------------------------------------------------------------------------
# 4. seeds and robustness
# --------------------------------------------------------------------------------------


def test_seeds():
    p = leader_defaults()
    a, b, c = compensator_state(p, 42), compensator_state(p, 42), compensator_state(p, 43)
    for n in ("W1", "b1", "W2"):
        np.testing.assert_array_equal(getattr(a, n), getattr(b, n))
        assert not np.any(getattr(a, n) == getattr(c, n))
    np.testing.assert_array_equal(a.b2, 0.0)
    # documented init scale: W1 ~ N(0, 1/13), W2 ~ N(0, 0.01/10)
    big = compensator_params(n_in=400, n_hidden=400, n_out=100)
    s = compensator_state(big, 0)
    assert s.W1.std() == pytest.approx(1.0 / math.sqrt(401), rel=0.01)
    assert s.W2.std() == pytest.approx(0.1 / math.sqrt(401), rel=0.01)


def test_sigmoid_is_eq16_and_saturates():
    x = np.linspace(-30.0, 30.0, 601)
    printed = (1.0 - np.exp(-x)) / (1.0 + np.exp(-x))
    ours = np.array([bipolar_sigmoid(v) for v in x])
    np.testing.assert_allclose(ours, printed, rtol=0, atol=2e-16)
    with np.errstate(over="ignore", invalid="ignore"):
        naive = (1.0 - np.exp(800.0)) / (1.0 + np.exp(800.0))
    assert math.isnan(naive)
    assert bipolar_sigmoid(-800.0) == -1.0 and bipolar_sigmoid(1e300) == 1.0


@pytest.mark.parametrize("limit", [1e3, math.inf])
def test_no_nan_for_huge_inputs(limit):
    p = leader_defaults(input_limit=limit)
    s = compensator_state(p, 0, init_scale=1.0, output_init_scale=1.0)
    out = np.zeros(3)
    huge = 1e300 if math.isfinite(limit) else 1e6
    signs = np.where(np.arange(12) % 2 == 0, 1.0, -1.0)
    u_raw = huge * signs
    if math.isfinite(limit):
        u_raw[0] = math.inf
    for _ in range(50):
        compensator_step(p, s, u_raw, np.ones(3), out)
        assert np.all(np.isfinite(out))
    for a in s:
        assert np.all(np.isfinite(a))
    assert np.all(np.abs(s.Y) <= 1.0)


def test_closed_loop_variants_at_rest():
    """Why the per-tick sum: the fixed point of the printed rule is tau_N = Phi.

    With a constant acceleration disturbance ``d``, the identity of eq. 31 gives
    ``Phi = -(d + u_N)`` one tick later whatever the PID gains. The printed rule then leaves
    ``Phi = -(d + K_i I) / (1 + K_p)``, decaying with time constant ``(1 + K_p) / K_i`` in the
    time-integral reading (250 s for the follower) but ``(1 + K_p) dt / K_i`` (0.25 s) in the
    per-tick reading; classic learning drives ``Phi`` to nearly zero.
    """
    d = 2.0
    u_raw = np.full(12, 0.3)

    def run(**kw):
        p = follower_defaults(**kw)
        s = compensator_state(p, 0)
        out = np.zeros(3)
        phi = np.full(3, -d)
        hist = []
        for _ in range(2000):
            compensator_step(p, s, u_raw, phi, out)
            phi = -(d + out)
            hist.append(phi[0])
        return np.abs(np.array(hist)) / d

    time_mode = run(integral="time")
    sum_mode = run(integral="sum")
    classic = run(error="classic", integral="time")
    # time integral: stuck near 1 / (1 + 1.5) = 0.4 of the disturbance
    assert time_mode[999] == pytest.approx(0.4 * math.exp(-1.0 / 250.0), rel=0.02)
    # per-tick sum: decays like exp(-t / T). T -> (1 + K_p) dt / K_i = 0.25 s for infinitely
    # fast learning; the finite learning rate (about eta (1 + |Y|^2) per tick) makes the slow
    # root of s^2 + a (1 + K_p) s + a K_i / dt a little faster: measured T = 0.210 s
    T = 0.5 / math.log(sum_mode[999] / sum_mode[1499])
    assert 0.18 < T < 0.25, T
    assert sum_mode[1999] < 1e-4  # measured 2.6e-5
    assert classic[999] < 1e-3  # measured 2.6e-4


# --------------------------------------------------------------------------------------
# edges: validation, documentation, no allocation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, needle",
    [
        (dict(eta=-0.1), "eta"),
        (dict(mu=1.0), "mu"),
        (dict(n_hidden=0), "n_hidden"),
        (dict(n_in=2.5), "n_in"),
        (dict(k_p=[1.0, 2.0]), "k_p"),
        (dict(k_i=-0.01), "k_i"),
        (dict(scale=np.full(12, np.nan)), "scale"),
        (dict(offset=np.zeros(11)), "offset"),
        (dict(error="feedback"), "error"),
        (dict(integral="trapezoid"), "integral"),
        (dict(dt=0.0), "dt"),
        (dict(input_limit=0.0), "input_limit"),
        (dict(enabled="yes"), "enabled"),
    ],
)
def test_params_validation(kw, needle):
    with pytest.raises(ValueError, match=rf"^{needle}: .*got"):
        compensator_params(**kw)


def test_state_validation_and_kernel_size_guards():
    p = leader_defaults()
    with pytest.raises(ValueError, match="seed"):
        compensator_state(p, -1)
    with pytest.raises(ValueError, match="output_init_scale"):
        compensator_state(p, 0, output_init_scale=-1.0)
    s = compensator_state(p, 0)
    check_compatible(p, s)
    small = compensator_state(compensator_params(n_hidden=4), 0)
    with pytest.raises(ValueError, match=r"^state\.W1: .*\(12, 9\)"):
        check_compatible(p, small)
    # the kernels do not raise: a size mismatch writes NaN and leaves the state alone
    frozen = copy_state(s)
    out = np.zeros(3)
    compensator_step(p, s, np.zeros(11), np.zeros(3), out)
    assert np.all(np.isnan(out))
    compensator_step(p, s, np.zeros(12), np.zeros(2), out)
    assert np.all(np.isnan(out))
    compensator_step(p, small, np.zeros(12), np.zeros(3), out)
    assert np.all(np.isnan(out))
    compensator_forward(p, s, np.zeros(12), out[:2])
    assert np.all(np.isnan(out[:2]))
    for a, b in zip(s, frozen):
        np.testing.assert_array_equal(a, b)


def test_every_argument_documented():
    for f in (compensator_params, compensator_state, scaling_from_ranges, check_compatible):
        doc = inspect.getdoc(f)
        for name in inspect.signature(f).parameters:
            assert re.search(rf"\b{name}\b", doc), (f.__name__, name)
    for cls in (CompensatorParams, CompensatorState):
        doc = inspect.getdoc(cls)
        for name in cls._fields:
            assert re.search(rf"\b{name}\b", doc), (cls.__name__, name)


@pytest.mark.parametrize("kernel", ["step", "forward"])
def test_kernels_do_not_allocate_or_refcount(kernel):
    """The LLVM of a fresh (uncached) compile: no NRT allocation, no reference counting.

    The second is a speed guard: a kernel that reference-counts its ~20 arrays runs about
    twice as slow (see the layout comment in the module).
    """
    p = leader_defaults()
    s = compensator_state(p, 0)
    if kernel == "step":
        f = njit(compensator_step.py_func)
        f(p, s, np.zeros(12), np.zeros(3), np.zeros(3))
    else:
        f = njit(compensator_forward.py_func)
        f(p, s, np.zeros(12), np.zeros(3))
    ir = "\n".join(f.inspect_llvm().values())
    body = ir.split("define ")[1]  # the kernel itself, before its Python wrapper
    assert "compensator_" in body.split("(")[0]  # sanity: we read the right function
    assert "NRT_MemInfo_alloc" not in ir and "NRT_Allocate" not in ir
    assert "NRT_incref" not in body
