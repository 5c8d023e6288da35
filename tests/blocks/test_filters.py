"""Butterworth filter of eq. 27 and the limiter of sec. 4.2.2, against scipy.signal."""

import numpy as np
import pytest
import scipy.signal as sig
from numba import njit

from teleadapt.blocks.filters import (
    METHOD_BILINEAR,
    METHOD_ZOH,
    butterworth,
    butterworth_reset,
    butterworth_state,
    butterworth_step,
    limiter,
    limiter_step,
)
from _alloc import allocations  # tests/blocks/_alloc.py (pytest puts this folder on sys.path)

DT = 1e-3
FC = 8.0
WC = 2 * np.pi * FC


def eq27_tf(power=0):
    """Eq. 27 as printed, times ``s**power`` (power 1, 2: transfer to y', y'')."""
    num = np.zeros(power + 1)
    num[0] = WC**3
    # (s/wc)^3 + 2 (s/wc)^2 + 2 (s/wc) + 1, multiplied through by wc^3
    den = [1.0, 2 * WC, 2 * WC**2, WC**3]
    return num, den


@njit
def run_filter(p, state, axis, u, out):
    """Feed ``u`` through the compiled step; rows of ``out`` get (y, y', y'')."""
    o = np.zeros(3)
    for k in range(u.shape[0]):
        butterworth_step(p, state, axis, u[k], o)
        out[k, 0] = o[0]
        out[k, 1] = o[1]
        out[k, 2] = o[2]


def filt(p, u, axis=0, state=None):
    state = butterworth_state(p) if state is None else state
    out = np.zeros((len(u), 3))
    run_filter(p, state, axis, np.ascontiguousarray(u, dtype=np.float64), out)
    return out


def test_defaults_and_method_codes():
    p = butterworth()
    assert p.dt == DT and p.cutoff_hz == FC and p.method == METHOD_ZOH
    assert p.Ad.shape == (3, 3) and p.Bd.shape == (3,)
    assert butterworth(method="bilinear").method == METHOD_BILINEAR


def test_zoh_step_equals_cont2discrete_dlsim_and_lsim():
    p = butterworth()
    n = 1500
    u = np.ones(n)
    u[:10] = 0.0  # step at sample 10
    u[800:] = -0.3  # and a second step down
    y = filt(p, u)
    # independent: transfer function of eq. 27 -> ZOH discretization -> dlsim
    num, den = eq27_tf()
    A, B, C, D = sig.tf2ss(num, den)  # controllable canonical form: another state basis
    Ad, Bd, Cd, Dd, _ = sig.cont2discrete((A, B, C, D), DT, method="zoh")
    _, yd, _ = sig.dlsim((Ad, Bd, Cd, Dd, DT), np.append(u, u[-1]))
    # the kernel returns the state after the update: the response at t[k+1]
    np.testing.assert_allclose(y[:, 0], yd[1:, 0], rtol=0, atol=1e-10)
    # and the analog eq. 27 driven by the held input, sampled at t[k+1]
    t = np.arange(n + 1) * DT
    _, yl, _ = sig.lsim((num, den), np.append(u, u[-1]), t, interp=False)
    np.testing.assert_allclose(y[:, 0], yl[1:], rtol=0, atol=1e-10)


def test_zoh_derivative_states_equal_analog_derivatives():
    p = butterworth()
    n = 1200
    t = np.arange(n + 1) * DT
    rng = np.random.default_rng(4)
    u = np.cumsum(rng.standard_normal(n)) * 1e-3  # a rough input: every mode is excited
    y = filt(p, u)
    for power, col, scale in ((1, 1, 1.0), (2, 2, 1.0)):
        num, den = eq27_tf(power)
        _, yl, _ = sig.lsim((num, den), np.append(u, u[-1]), t, interp=False)
        ref = yl[1:]
        np.testing.assert_allclose(y[:, col], ref, rtol=0, atol=1e-10 * max(1.0, np.abs(ref).max()))


def test_zoh_derivatives_match_finite_differences():
    p = butterworth()
    n = 2000
    t = np.arange(1, n + 1) * DT  # output k is the filter at t[k+1]
    u = 0.02 * np.sin(2 * np.pi * 1.5 * np.arange(n) * DT) + 0.01
    s = butterworth_state(p, y0=0.01)  # bumpless: no step at the start
    y = filt(p, u, state=s)
    yd_fd = np.gradient(y[:, 0], t)
    ydd_fd = np.gradient(y[:, 1], t)
    sl = slice(5, -5)
    assert np.max(np.abs(y[sl, 1] - yd_fd[sl])) < 1e-3 * np.max(np.abs(y[sl, 1]))
    # the jerk jumps at every sample (held input), so the central difference of y' is
    # only first-order accurate here: 1e-2 (measured 1.1e-3); the exact check is the
    # lsim test above
    assert np.max(np.abs(y[sl, 2] - ydd_fd[sl])) < 1e-2 * np.max(np.abs(y[sl, 2]))


def test_bilinear_equals_lfilter_with_butter():
    p = butterworth(method="bilinear")
    b, a = sig.butter(3, 8, fs=1000)
    np.testing.assert_allclose(p.b, b, rtol=1e-14)
    np.testing.assert_allclose(p.a, a, rtol=1e-14)
    rng = np.random.default_rng(0)
    u = rng.standard_normal(3000)
    y = filt(p, u)
    ref = sig.lfilter(b, a, u)
    np.testing.assert_allclose(y[:, 0], ref, rtol=0, atol=1e-12)
    # derivatives are backward differences of the output (from rest at 0)
    yprev = np.concatenate(([0.0], ref[:-1]))
    v = (ref - yprev) / DT
    np.testing.assert_allclose(y[:, 1], v, rtol=0, atol=1e-8)
    vprev = np.concatenate(([0.0], v[:-1]))
    np.testing.assert_allclose(y[:, 2], (v - vprev) / DT, rtol=0, atol=1e-4)


@pytest.mark.parametrize("method", ["zoh", "bilinear"])
def test_dc_gain_is_one(method):
    p = butterworth(method=method)
    y = filt(p, np.full(4000, 0.123))
    assert y[-1, 0] == pytest.approx(0.123, abs=1e-12)
    assert abs(y[-1, 1]) < 1e-9 and abs(y[-1, 2]) < 1e-6


def _gain_db(p, f_hz, seconds=6.0):
    n = int(seconds / p.dt)
    t = np.arange(n) * p.dt
    u = np.sin(2 * np.pi * f_hz * t)
    y = filt(p, u)[:, 0]
    tail = slice(n // 2, n)  # transient gone (time constants ~ 1/w_c = 20 ms)
    # least-squares amplitude of the output sinusoid (time of output k is t[k+1] for zoh)
    tt = t[tail] + (p.dt if p.method == METHOD_ZOH else 0.0)
    M = np.column_stack([np.sin(2 * np.pi * f_hz * tt), np.cos(2 * np.pi * f_hz * tt)])
    c, *_ = np.linalg.lstsq(M, y[tail], rcond=None)
    return 20 * np.log10(np.hypot(*c))


@pytest.mark.parametrize("method", ["zoh", "bilinear"])
def test_gain_at_cutoff_is_minus_3db(method):
    p = butterworth(method=method)
    g = _gain_db(p, FC)
    assert abs(g - 20 * np.log10(np.sqrt(0.5))) < 0.1
    # and the kernel agrees with the frequency response computed by scipy
    if method == "bilinear":
        _, h = sig.freqz(p.b, p.a, worN=[FC], fs=1 / DT)
    else:
        num, den = eq27_tf()
        _, h = sig.freqs(num, den, worN=[WC])
    assert g == pytest.approx(20 * np.log10(abs(h[0])), abs=0.01)


def test_gain_falls_60db_per_decade():
    p = butterworth()
    g80 = _gain_db(p, 80.0, seconds=2.0)
    assert g80 == pytest.approx(-60.0, abs=1.0)  # 3rd order: -60 dB one decade above w_c


@pytest.mark.parametrize("method", ["zoh", "bilinear"])
def test_reset_is_bumpless(method):
    p = butterworth(method=method)
    s = butterworth_state(p)
    filt(p, np.random.default_rng(1).standard_normal(300), state=s)  # dirty state
    butterworth_reset(p, s, 0, 0.617)
    y = filt(p, np.full(500, 0.617), state=s)
    np.testing.assert_allclose(y[:, 0], 0.617, rtol=0, atol=1e-10)  # bilinear DC gain 1 +- 5e-12
    # backward differences amplify the rounding of y by 1/dt and 1/dt^2 (bilinear)
    atol = 1e-9 if method == "zoh" else 1e-5
    np.testing.assert_allclose(y[:, 1:], 0.0, rtol=0, atol=atol)
    # the state constructor starts at rest too, per axis
    s2 = butterworth_state(p, y0=[0.1, -0.2, 0.3])
    for ax, y0 in enumerate((0.1, -0.2, 0.3)):
        assert filt(p, np.full(50, y0), axis=ax, state=s2)[-1, 0] == pytest.approx(y0, abs=1e-12)


def test_axes_are_independent():
    p = butterworth()
    s = butterworth_state(p)
    rng = np.random.default_rng(2)
    u = rng.standard_normal((3, 400))
    out = np.zeros((3, 400, 3))
    o = np.zeros(3)
    for k in range(400):  # interleaved calls through the compiled kernel
        for ax in range(3):
            butterworth_step(p, s, ax, u[ax, k], o)
            out[ax, k] = o
    for ax in range(3):
        np.testing.assert_array_equal(out[ax], filt(p, u[ax]))


def test_higher_order_is_butterworth():
    p = butterworth(order=5, cutoff_hz=8.0)
    assert p.Ad.shape == (5, 5)
    assert abs(_gain_db(p, FC) + 3.0103) < 0.1
    s = butterworth_state(p)
    assert s.shape == (3, 10)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"order": 2}, "order"),
        ({"order": 3.0}, "order"),
        ({"cutoff_hz": 0.0}, "cutoff_hz"),
        ({"cutoff_hz": 600.0}, "cutoff_hz"),  # above Nyquist at 1 kHz
        ({"dt": -1e-3}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"method": "tustin"}, "method"),
    ],
)
def test_butterworth_validation_names_argument(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}: .*(allowed|expected)"):
        butterworth(**kwargs)


# --------------------------------------------------------------------------------------
# limiter (sec. 4.2.2)
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "pva, expected, hit",
    [
        ((0.01, 0.1, 2.0), (0.01, 0.1, 2.0), 0.0),  # inside: untouched
        ((-0.002, -0.1, -3.0), (0.0, 0.0, 0.0), 1.0),  # below 0: clipped, outward zeroed
        ((-0.002, 0.1, 3.0), (0.0, 0.1, 3.0), 1.0),  # below 0 but moving back in
        ((0.0, -0.1, 1.0), (0.0, 0.0, 1.0), 1.0),  # at 0, velocity outward
        ((0.07, 0.2, 1.0), (0.05, 0.0, 0.0), 1.0),  # beyond x_max
        ((0.05, -0.1, -1.0), (0.05, -0.1, -1.0), 0.0),  # at x_max moving back in
        ((0.02, 0.4, 1.0), (0.02, 0.25, 0.0), 1.0),  # too fast inward, still accelerating
        ((0.02, -0.4, 1.0), (0.02, -0.25, 1.0), 1.0),  # too fast outward, decelerating
        ((0.02, -0.4, -1.0), (0.02, -0.25, 0.0), 1.0),
    ],
)
def test_limiter_by_hand(pva, expected, hit):
    p = limiter(x_max=0.05, v_max=0.25)
    a = np.array(pva, dtype=np.float64)
    assert limiter_step(p, 1, a) == hit
    np.testing.assert_array_equal(a, np.array(expected))


def test_limiter_per_axis_bounds():
    p = limiter(x_max=[0.01, 0.02, 0.03], v_max=[0.1, 0.2, 0.3])
    for ax in range(3):
        a = np.array([1.0, 10.0, 0.0])
        limiter_step(p, ax, a)
        assert a[0] == p.x_max[ax] and a[1] == 0.0
        a = np.array([0.005, 10.0, 0.0])
        limiter_step(p, ax, a)
        assert a[1] == p.v_max[ax]


@pytest.mark.parametrize(
    "kwargs, name",
    [({"x_max": 0.0}, r"x_max\[0\]"), ({"x_max": [0.1, -1, 0.1]}, r"x_max\[1\]"),
     ({"v_max": float("inf")}, r"v_max\[0\]"), ({"v_max": [1, 2]}, "v_max")],
)
def test_limiter_validation(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}"):
        limiter(**kwargs)




@njit
def _drive_all(p, s, lp, pva, out, n):
    for k in range(n):
        butterworth_step(p, s, k % 3, 0.001 * k, out)
        pva[0] = 0.01 * k
        limiter_step(lp, k % 3, pva)
        if k % 7 == 0:
            butterworth_reset(p, s, 1, 0.002)


@pytest.mark.parametrize("method", ["zoh", "bilinear"])
def test_kernels_do_not_allocate(method):
    p = butterworth(method=method)
    args = (p, butterworth_state(p), limiter(), np.zeros(3), np.zeros(3))
    _drive_all(*args, 1)  # compile
    # argument unboxing costs a fixed number of allocations; the kernels add none
    assert allocations(lambda: _drive_all(*args, 10_000)) == allocations(
        lambda: _drive_all(*args, 1))
