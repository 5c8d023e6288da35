"""PUMA560 against published numbers and against robotics-toolbox-python."""

import numpy as np
import pytest

from teleadapt.robots import puma560
from teleadapt.robots.puma560 import QN, toolbox_friction

# Published values from robotics-toolbox-python's test suite (tests/test_DHRobot.py),
# themselves from the MATLAB toolbox: same Armstrong/Corke model, motor inertia on.
GRAVLOAD_QN = [0.0, 31.6399, 6.0351, 0.0, 0.0283, 0.0]
RNE_QN_QDD1 = [3.35311, 36.0025, 7.42596, 0.190043, 0.203441, 0.194133]  # qd = 0, qdd = 1
RNE_QN_QD1_QDD1 = [32.4952, 60.867, 17.7436, 1.45452, 1.29911, 0.713781]  # friction included
RNE_QN_QD1 = [29.1421, 56.5044, 16.3528, 1.26448, 1.12392, 0.519648]  # friction included
RNE_QN_QD1_QDD1_NOGRAV = [32.4952, 29.2271, 11.7085, 1.45452, 1.27086, 0.713781]
ITORQUE_QN = [3.1500, 9.4805, 3.6189, 0.1901, 0.3519, 0.5823]  # M(qn) @ [1,2,3,1,2,3]
INERTIA_QN = [
    [3.6594, -0.4044, 0.1006, -0.0025, 0.0000, -0.0000],
    [-0.4044, 4.4137, 0.3509, 0.0000, 0.0024, 0.0000],
    [0.1006, 0.3509, 0.9378, 0.0000, 0.0015, 0.0000],
    [-0.0025, 0.0000, 0.0000, 0.1925, 0.0000, 0.0000],
    [0.0000, 0.0024, 0.0015, 0.0000, 0.1713, 0.0000],
    [-0.0000, 0.0000, 0.0000, 0.0000, 0.0000, 0.1941],
]
CORIOLIS_QN = [  # C(qn, qd) with qd = [1, 2, 3, 1, 2, 3]
    [-0.1735, -2.0494, -0.1178, -0.0002, -0.0045, 0.0001],
    [0.6274, 1.1572, 1.9287, -0.0015, -0.0003, -0.0000],
    [-0.3608, -0.7734, -0.0018, -0.0009, -0.0064, -0.0000],
    [0.0011, 0.0005, -0.0001, 0.0002, 0.0002, -0.0001],
    [-0.0002, 0.0028, 0.0046, -0.0002, -0.0000, -0.0000],
    [0.0001, 0.0000, 0.0000, 0.0000, 0.0000, 0],
]
ACCEL_QN = [-7.4102, -9.8432, -10.9694, -4.4314, -0.9881, 21.0228]  # friction included


def test_model_shape():
    arm = puma560()
    assert arm.n == 6
    assert arm.qlim.shape == (6, 2)
    np.testing.assert_allclose(np.degrees(arm.qlim[1]), [-225, 45])
    np.testing.assert_allclose(np.degrees(arm.qlim[2]), [-45, 255])
    assert arm.motor_inertia and not puma560(motor_inertia=False).motor_inertia


def test_published_gravload_inertia_rne():
    arm = puma560()
    z, o = np.zeros(6), np.ones(6)
    np.testing.assert_allclose(arm.gravload(QN), GRAVLOAD_QN, atol=1e-4)
    np.testing.assert_allclose(arm.inertia(QN), INERTIA_QN, atol=1e-4)
    np.testing.assert_allclose(arm.rne(QN, z, o), RNE_QN_QDD1, atol=1e-4)
    np.testing.assert_allclose(arm.inertia(QN) @ [1, 2, 3, 1, 2, 3], ITORQUE_QN, atol=1e-4)
    np.testing.assert_allclose(arm.coriolis_matrix(QN, [1, 2, 3, 1, 2, 3]), CORIOLIS_QN, atol=1e-4)


def test_published_values_with_toolbox_friction():
    vis, cp, cn = toolbox_friction()
    arm = puma560().with_friction(vis, cp, coulomb_neg=cn, smoothing=1e-6)
    z, o = np.zeros(6), np.ones(6)
    # the toolbox's rne adds the torque that overcomes friction
    np.testing.assert_allclose(arm.rne(QN, o, o) - arm.friction(o), RNE_QN_QD1_QDD1, atol=1e-3)
    np.testing.assert_allclose(arm.rne(QN, o, z) - arm.friction(o), RNE_QN_QD1, atol=1e-3)
    np.testing.assert_allclose(
        arm.rne(QN, o, o, gravity=False) - arm.friction(o), RNE_QN_QD1_QDD1_NOGRAV, atol=1e-3
    )
    qd = np.array([0.1, 0.2, 0.8, 0.2, 0.5, 1.0])
    tau = np.array([1.0, 3.2, 1.8, 0.1, 0.7, 4.6])
    np.testing.assert_allclose(arm.accel(QN, qd, tau), ACCEL_QN, atol=1e-3)
    np.testing.assert_allclose(arm.friction(o)[0], -(5.8018217679508 + 24.7313845), rtol=1e-9)


def test_no_motor_inertia_removes_g2jm():
    a, b = puma560(), puma560(motor_inertia=False)
    G = np.array([-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686])
    Jm = np.array([200e-6] * 3 + [33e-6] * 3)
    np.testing.assert_allclose(np.diag(a.inertia(QN) - b.inertia(QN)), G**2 * Jm, rtol=1e-12)


def test_table1_forward_kinematics_by_hand(rng):
    """Wrist centre from the closed form derived from table 1 (d1 = 0)."""
    arm = puma560()
    a2, a3, d3, d4 = 0.4318, 0.0203, 0.15005, 0.4318
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        c1, s1 = np.cos(q[0]), np.sin(q[0])
        u = a2 * np.cos(q[1]) + a3 * np.cos(q[1] + q[2]) - d4 * np.sin(q[1] + q[2])
        v = a2 * np.sin(q[1]) + a3 * np.sin(q[1] + q[2]) + d4 * np.cos(q[1] + q[2])
        np.testing.assert_allclose(arm.fkine(q), [c1 * u + s1 * d3, s1 * u - c1 * d3, v], atol=1e-12)


rtb = pytest.importorskip("roboticstoolbox")


@pytest.fixture(scope="module")
def rtb_puma():
    return rtb.models.DH.Puma560()


def test_against_toolbox_random(rtb_puma, rng):
    arm = puma560()
    base = np.array([0.0, 0.0, rtb_puma.links[0].d])  # the toolbox adds a 26.45 in pedestal
    for _ in range(25):
        q = rng.uniform(-np.pi, np.pi, 6)
        qd = rng.normal(size=6)
        qdd = rng.normal(size=6)
        np.testing.assert_allclose(arm.fkine(q) + base, rtb_puma.fkine(q).t, atol=1e-12)
        np.testing.assert_allclose(arm.jacob0(q), rtb_puma.jacob0(q)[:3], atol=1e-12)
        np.testing.assert_allclose(arm.inertia(q), rtb_puma.inertia(q), atol=1e-10)
        np.testing.assert_allclose(arm.gravload(q), rtb_puma.gravload(q), atol=1e-10)
        np.testing.assert_allclose(arm.coriolis_matrix(q, qd), rtb_puma.coriolis(q, qd), atol=1e-10)
        np.testing.assert_allclose(
            arm.rne(q, qd, qdd), rtb_puma.nofriction(coulomb=True, viscous=True).rne(q, qd, qdd), atol=1e-9
        )
