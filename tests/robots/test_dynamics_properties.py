"""Physical properties of every model on random configurations."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from teleadapt.robots import omni, puma560


def _models():
    return {
        "puma6": puma560(),
        "puma6-no-motor": puma560(motor_inertia=False),
        "puma3": puma560().locked(3),
        "puma3+5kg": puma560().locked(3).payload(5.0),
        "omni": omni(),
        "omni-no-motor": omni(motor_inertia=False),
    }


MODELS = _models()


def _random_q(arm, rng):
    lo, hi = arm.qlim[:, 0], arm.qlim[:, 1]
    return rng.uniform(lo, hi)


@pytest.mark.parametrize("name", MODELS)
def test_inertia_symmetric_positive_definite(name, rng):
    arm = MODELS[name]
    for _ in range(30):
        M = arm.inertia(_random_q(arm, rng))
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.parametrize("name", MODELS)
def test_mdot_minus_2c_is_skew(name, rng):
    arm = MODELS[name]
    h = 1e-6
    for _ in range(10):
        q = _random_q(arm, rng)
        qd = rng.normal(size=arm.n)
        Mdot = (arm.inertia(q + h * qd) - arm.inertia(q - h * qd)) / (2 * h)
        C = arm.coriolis_matrix(q, qd)
        S = Mdot - 2 * C
        scale = max(np.abs(Mdot).max(), 1e-3)
        np.testing.assert_allclose(S, -S.T, atol=1e-6 * scale)
        np.testing.assert_allclose(C @ qd, arm.coriolis(q, qd), atol=1e-10 * max(1, np.abs(C).max()))
        # a non-skew part would make qd^T (Mdot - 2C) qd nonzero: energy not conserved
        assert abs(qd @ S @ qd) < 1e-6 * scale * (qd @ qd)


@pytest.mark.parametrize("name", MODELS)
def test_gravity_is_gradient_of_potential(name, rng):
    arm = MODELS[name]
    h = 1e-6
    for _ in range(10):
        q = _random_q(arm, rng)
        grad = np.array(
            [(arm.potential(q + h * e) - arm.potential(q - h * e)) / (2 * h) for e in np.eye(arm.n)]
        )
        np.testing.assert_allclose(arm.gravload(q), grad, atol=1e-6 * max(1.0, np.abs(grad).max()))


@pytest.mark.parametrize("name", MODELS)
def test_rne_is_m_qdd_plus_c_qd_plus_g(name, rng):
    arm = MODELS[name]
    for _ in range(10):
        q = _random_q(arm, rng)
        qd, qdd = rng.normal(size=arm.n), rng.normal(size=arm.n)
        expect = arm.inertia(q) @ qdd + arm.coriolis(q, qd) + arm.gravload(q)
        np.testing.assert_allclose(arm.rne(q, qd, qdd), expect, atol=1e-10 * max(1, np.abs(expect).max()))


@pytest.mark.parametrize("name", MODELS)
def test_jacobian_and_jdot_by_finite_differences(name, rng):
    arm = MODELS[name]
    h = 1e-6
    for _ in range(10):
        q = _random_q(arm, rng)
        qd = rng.normal(size=arm.n)
        J = arm.jacob0(q)
        Jfd = np.column_stack([(arm.fkine(q + h * e) - arm.fkine(q - h * e)) / (2 * h) for e in np.eye(arm.n)])
        np.testing.assert_allclose(J, Jfd, atol=1e-8)
        Jdot = (arm.jacob0(q + h * qd) - arm.jacob0(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(arm.jdot_qd(q, qd), Jdot @ qd, atol=1e-7)


@pytest.mark.parametrize("name", ["puma3", "puma3+5kg", "omni"])
def test_energy_is_conserved_without_friction(name):
    """Free fall of the arm (no torque, no friction): kinetic + potential energy is constant."""
    arm = MODELS[name]
    q0 = arm.qlim.mean(axis=1)
    qd0 = 0.5 * np.ones(arm.n)

    def f(t, x):
        q, qd = x[: arm.n], x[arm.n :]
        return np.concatenate([qd, arm.accel(q, qd, np.zeros(arm.n), friction=False)])

    sol = solve_ivp(f, (0.0, 1.0), np.concatenate([q0, qd0]), rtol=1e-10, atol=1e-12, t_eval=np.linspace(0, 1, 21))
    E = [arm.kinetic(x[: arm.n], x[arm.n :]) + arm.potential(x[: arm.n]) for x in sol.y.T]
    Ek = [arm.kinetic(x[: arm.n], x[arm.n :]) for x in sol.y.T]
    assert np.ptp(Ek) > 1e-3 * max(Ek)  # the motion really exchanges energy
    assert np.ptp(E) < 1e-7 * max(1e-3, max(np.abs(E)))


def test_friction_dissipates_what_it_works():
    arm = puma560().locked(3).with_friction(0.8, 0.5)
    q0 = np.array([0.2, -0.8, 1.9])
    x0 = np.concatenate([q0, [1.0, -0.5, 0.7]])

    def f(t, x):
        q, qd = x[:3], x[3:6]
        fr = arm.friction(qd)
        return np.concatenate([qd, arm.accel(q, qd, arm.gravload(q)), [qd @ fr]])

    sol = solve_ivp(f, (0, 0.5), np.concatenate([x0, [0.0]]), rtol=1e-10, atol=1e-12)
    xe = sol.y[:, -1]
    # with gravity compensated, kinetic energy changes only by the friction work
    dE = arm.kinetic(xe[:3], xe[3:6]) - arm.kinetic(q0, x0[3:])
    assert dE < 0
    np.testing.assert_allclose(dE, xe[6], rtol=1e-6)


def test_friction_values_and_smooth_sign():
    arm = puma560().locked(3).with_friction(0.8, 0.5, smoothing=0.01)
    np.testing.assert_allclose(arm.friction([1.0, -2.0, 0.0]), [-(0.8 + 0.5 * np.tanh(100)), 1.6 + 0.5, 0.0])
    qd = np.linspace(-0.05, 0.05, 101)
    tau = np.array([arm.friction([v, 0, 0])[0] for v in qd])
    assert np.all(np.diff(tau) < 0)  # continuous and strictly opposing motion
    with pytest.raises(ValueError, match="smoothing"):
        arm.with_friction(1, 1, smoothing=0)


def test_locked_model_matches_full_model(rng):
    full, arm3 = puma560(), puma560().locked(3)
    for _ in range(20):
        q3 = _random_q(arm3, rng)
        qd3, qdd3 = rng.normal(size=3), rng.normal(size=3)
        q, qd, qdd = (np.concatenate([x, np.zeros(3)]) for x in (q3, qd3, qdd3))
        np.testing.assert_allclose(arm3.fkine(q3), full.fkine(q), atol=1e-12)
        np.testing.assert_allclose(arm3.jacob0(q3), full.jacob0(q)[:, :3], atol=1e-12)
        np.testing.assert_allclose(arm3.inertia(q3), full.inertia(q)[:3, :3], atol=1e-10)
        np.testing.assert_allclose(arm3.rne(q3, qd3, qdd3), full.rne(q, qd, qdd)[:3], atol=1e-9)
        np.testing.assert_allclose(arm3.potential(q3), full.potential(q), atol=1e-9)


def test_payload_is_a_point_mass_at_the_flange(rng):
    for base in (puma560(), puma560().locked(3), omni()):
        m = 5.0 if base.n != 3 or base.name.startswith("PUMA") else 0.05
        loaded = base.payload(m)
        assert loaded.payload_mass == m
        g = np.asarray(base.gravity)
        for _ in range(10):
            q = _random_q(base, rng)
            J = base.jacob0(q)
            np.testing.assert_allclose(loaded.inertia(q) - base.inertia(q), m * J.T @ J, atol=1e-10)
            np.testing.assert_allclose(loaded.gravload(q) - base.gravload(q), -m * J.T @ g, atol=1e-9)
            np.testing.assert_allclose(loaded.fkine(q), base.fkine(q), atol=1e-12)


def test_payload_and_locking_commute(rng):
    a = puma560().payload(5.0).locked(3)
    b = puma560().locked(3).payload(5.0)
    for _ in range(10):
        q = _random_q(a, rng)
        qd = rng.normal(size=3)
        np.testing.assert_allclose(a.inertia(q), b.inertia(q), atol=1e-10)
        np.testing.assert_allclose(a.coriolis(q, qd) + a.gravload(q), b.coriolis(q, qd) + b.gravload(q), atol=1e-9)


def test_bad_input_is_named():
    arm = puma560().locked(3)
    with pytest.raises(ValueError, match=r"q: expected shape \(3,\)"):
        arm.fkine([0, 0])
    with pytest.raises(ValueError, match="payload"):
        arm.payload(-1)
    with pytest.raises(ValueError, match="locked"):
        arm.locked(7)
    with pytest.raises(ValueError, match="ikine"):
        puma560().ikine([0.5, 0, 0])
