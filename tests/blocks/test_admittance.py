"""Adaptive admittance model, eq. 26: backward Euler against closed forms."""

import numpy as np
import pytest
from numba import njit

from teleadapt.blocks.admittance import (
    admittance,
    admittance_reset,
    admittance_state,
    admittance_step,
)
from _alloc import allocations  # tests/blocks/_alloc.py (pytest puts this folder on sys.path)


@njit
def run_const(p, state, axis, f_h, k, b, n, out):
    """``n`` steps at constant force and estimate; rows of ``out``: (x, v, a)."""
    o = np.zeros(3)
    for i in range(n):
        admittance_step(p, state, axis, f_h, k, b, False, o)
        out[i, 0] = o[0]
        out[i, 1] = o[1]
        out[i, 2] = o[2]


def steps(p, f_h, k, b, n, state=None, axis=0):
    state = admittance_state() if state is None else state
    out = np.zeros((n, 3))
    run_const(p, state, axis, f_h, k, b, n, out)
    return out


@pytest.mark.parametrize("k, b", [(500.0, 10.0), (2000.0, 20.0), (900.0, 0.5)])
def test_step_response_equals_discrete_closed_form(k, b):
    dt = 1e-3
    p = admittance(dt)
    f = 7.5
    n = 400
    out = steps(p, f, k, b, n)
    kk = np.arange(1, n + 1)
    r = b / (b + dt * k)
    x = (f / k) * (1.0 - r**kk)
    np.testing.assert_allclose(out[:, 0], x, rtol=1e-12, atol=1e-15)
    # velocity and acceleration are the backward differences
    xp = np.concatenate(([0.0], x))
    v = np.diff(xp) / dt
    np.testing.assert_allclose(out[:, 1], v, rtol=1e-9, atol=1e-12)
    vp = np.concatenate(([0.0], v))
    np.testing.assert_allclose(out[:, 2], np.diff(vp) / dt, rtol=1e-6, atol=1e-9)


def test_converges_to_continuous_solution_first_order():
    k, b, f, T = 500.0, 10.0, 5.0, 0.05  # time constant B/K = 20 ms
    errors = []
    dts = np.array([1e-3, 5e-4, 2.5e-4, 1.25e-4])
    for dt in dts:
        n = int(round(T / dt))
        out = steps(admittance(dt), f, k, b, n)
        exact = (f / k) * (1.0 - np.exp(-k * T / b))
        errors.append(abs(out[-1, 0] - exact))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert slope == pytest.approx(1.0, abs=0.05)  # backward Euler is first order
    assert errors[0] < 2e-4 * f / k * 100  # and the 1 kHz error is small (< 2 % of F/K)


def test_pure_spring_reaches_f_over_k_at_once():
    p = admittance(1e-3)
    out = steps(p, 9.0, 900.0, 0.0, 5)
    np.testing.assert_allclose(out[:, 0], 9.0 / 900.0, rtol=1e-15)
    assert out[0, 1] == pytest.approx(0.01 / 1e-3)  # one-sample jump in velocity
    np.testing.assert_allclose(out[1:, 1], 0.0, atol=1e-12)


def test_pure_damper_integrates_force():
    p = admittance(1e-3)
    out = steps(p, 2.0, 0.0, 10.0, 100)
    # K = 0: B x' = F, x = F t / B
    np.testing.assert_allclose(out[:, 0], 2.0 / 10.0 * 1e-3 * np.arange(1, 101), rtol=1e-12)


def test_degenerate_estimate_holds_state():
    p = admittance(1e-3)
    s = admittance_state(0.004)
    o = np.zeros(3)
    for k, b in ((0.0, 0.0), (-5.0, -1.0), (np.nan, 1.0), (500.0, np.inf)):
        x = admittance_step(p, s, 2, 3.0, k, b, False, o)
        assert x == 0.004 and o[1] == 0.0 and o[2] == 0.0
        assert np.all(np.isfinite(s))


def test_hold_keeps_penetration():
    p = admittance(1e-3)
    s = admittance_state()
    steps(p, 5.0, 500.0, 10.0, 30, state=s)
    x_before = s[0, 0]
    o = np.zeros(3)
    for _ in range(50):
        admittance_step(p, s, 0, 9.0, 500.0, 10.0, True, o)
        assert o[0] == x_before and o[1] == 0.0 and o[2] == 0.0
    # releasing the hold resumes from the held penetration
    x_next = admittance_step(p, s, 0, 9.0, 500.0, 10.0, False, o)
    assert x_next == pytest.approx((10.0 * x_before + 1e-3 * 9.0) / (10.0 + 1e-3 * 500.0))


def test_reset_is_bumpless():
    p = admittance(1e-3)
    s = admittance_state()
    steps(p, 5.0, 500.0, 10.0, 30, state=s)  # some history
    x0 = 0.0123
    admittance_reset(p, s, 1, x0)
    np.testing.assert_array_equal(s[1], [x0, 0.0, 0.0])
    # at the force that the estimate maps to x0 the state does not move
    out = steps(p, 500.0 * x0, 500.0, 10.0, 20, state=s, axis=1)
    np.testing.assert_allclose(out[:, 0], x0, rtol=1e-14)
    np.testing.assert_allclose(out[:, 1:], 0.0, atol=1e-9)


def test_axes_are_independent():
    p = admittance(1e-3)
    s = admittance_state([0.0, 0.001, 0.002])
    o = np.zeros(3)
    admittance_step(p, s, 1, 3.0, 900.0, 0.0, False, o)
    assert s[0, 0] == 0.0 and s[2, 0] == 0.002 and s[1, 0] == pytest.approx(3.0 / 900.0)


@pytest.mark.parametrize("kwargs, name", [({"dt": 0.0}, "dt"), ({"dt": float("inf")}, "dt"),
                                          ({"tiny": -1.0}, "tiny")])
def test_validation(kwargs, name):
    with pytest.raises(ValueError, match=rf"^{name}: got .* allowed range"):
        admittance(**kwargs)




@njit
def _drive_all(p, s, out, n):
    for k in range(n):
        admittance_step(p, s, k % 3, 0.01 * k, 500.0, 10.0, k % 5 == 0, out)
        if k % 7 == 0:
            admittance_reset(p, s, 1, 0.002)


def test_kernels_do_not_allocate():
    args = (admittance(), admittance_state(), np.zeros(3))
    _drive_all(*args, 1)  # compile
    # argument unboxing costs a fixed number of allocations; the kernels add none
    assert allocations(lambda: _drive_all(*args, 10_000)) == allocations(
        lambda: _drive_all(*args, 1))
