"""PHANTOM Omni: kinematics (eq. 5-8), parallel-drive joint, dynamics structure."""

import numpy as np
import pytest

from teleadapt.robots import omni
from teleadapt.robots.omni import (
    OMNI_ELBOW_REL_LIM,
    OMNI_L1,
    OMNI_L2,
    corrected_to_device,
    device_position,
    device_to_corrected,
)


def _random_q(arm, rng, k=50):
    out = []
    while len(out) < k:
        q = rng.uniform(arm.qlim[:, 0], arm.qlim[:, 1])
        if arm.within_limits(q):
            out.append(q)
    return np.array(out)


def test_zero_pose_is_an_L():
    arm = omni()
    assert arm.n == 3
    np.testing.assert_allclose(arm.fkine([0, 0, 0]), [OMNI_L1, 0, -OMNI_L2], atol=1e-15)
    # forearm horizontal forward: fully stretched along x
    np.testing.assert_allclose(arm.fkine([0, 0, np.pi / 2]), [OMNI_L1 + OMNI_L2, 0, 0], atol=1e-15)


def test_fkine_matches_reference_formula(rng):
    """shared/reference/omni_params.json frame A: p = (c1 R, s1 R, L1 s2 - L2 c3), R = L1 c2 + L2 s3."""
    arm = omni()
    for q in _random_q(arm, rng):
        R = OMNI_L1 * np.cos(q[1]) + OMNI_L2 * np.sin(q[2])
        expect = [np.cos(q[0]) * R, np.sin(q[0]) * R, OMNI_L1 * np.sin(q[1]) - OMNI_L2 * np.cos(q[2])]
        np.testing.assert_allclose(arm.fkine(q), expect, atol=1e-14)


def test_third_joint_is_absolute():
    """Moving the shoulder alone translates the forearm without turning it (parallel drive)."""
    arm = omni()
    p0 = arm.fkine([0.0, 0.3, 0.8])
    p1 = arm.fkine([0.0, 0.6, 0.8])
    elbow0 = OMNI_L1 * np.array([np.cos(0.3), 0, np.sin(0.3)])
    elbow1 = OMNI_L1 * np.array([np.cos(0.6), 0, np.sin(0.6)])
    np.testing.assert_allclose(p1 - elbow1, p0 - elbow0, atol=1e-15)


def test_eq5_frame_correction_round_trip(rng):
    arm = omni()
    qs = _random_q(arm, rng)
    pdev = device_position(qs)
    np.testing.assert_allclose(device_to_corrected(pdev), np.array([arm.fkine(q) for q in qs]), atol=1e-14)
    np.testing.assert_allclose(corrected_to_device(device_to_corrected(pdev)), pdev, atol=1e-15)
    # the device frame is y up: raising the upper arm raises the stylus in y
    assert device_position([0, 0.5, 0])[1] > device_position([0, 0.0, 0])[1]


def test_joint_ranges_include_the_relative_elbow():
    arm = omni()
    assert arm.within_limits([0.0, 0.0, 0.0])
    assert not arm.within_limits([0.0, 0.0, 1.3])  # elbow beyond +1.25 rad relative
    assert arm.within_limits([0.0, 1.0, 2.2])
    assert not arm.within_limits([0.0, 1.0, 1.0 + OMNI_ELBOW_REL_LIM[0] - 0.01])


def test_inertia_structure_matches_cavusoglu_form(rng):
    """Cavusoglu et al. (2002) closed form for this kinematic family: M12 = M13 = 0,
    M23 proportional to sin(q2 - q3), G2 proportional to cos q2, G3 to sin q3."""
    arm = omni()
    k23, g2, g3 = [], [], []
    for q in _random_q(arm, rng):
        M = arm.inertia(q)
        assert abs(M[0, 1]) < 1e-15 and abs(M[0, 2]) < 1e-15
        if abs(np.sin(q[1] - q[2])) > 0.2:
            k23.append(M[1, 2] / np.sin(q[1] - q[2]))
        G = arm.gravload(q)
        assert abs(G[0]) < 1e-15
        if abs(np.cos(q[1])) > 0.2:
            g2.append(G[1] / np.cos(q[1]))
        if abs(np.sin(q[2])) > 0.2:
            g3.append(G[2] / np.sin(q[2]))
    for ratios in (k23, g2, g3):
        assert np.ptp(ratios) < 1e-12 * max(1e-6, np.abs(ratios).max()) + 1e-15


def test_inertial_parameters_are_plausible():
    """Shoulder inertia near an identified 2-DOF Omni model's 1.9e-3 kg m^2 (order of magnitude)."""
    M = omni().inertia([0.0, 0.0, 0.0])
    assert 1.0e-3 < M[1, 1] < 4.0e-3
    assert 1.0e-3 < M[0, 0] < 9.0e-3
    # a few tenths of a newton-metre hold the arm: what the Omni's motors can give
    assert np.abs(omni().gravload([0, 0, np.pi / 2])).max() < 0.4


def test_inertial_parameters_are_replaceable():
    heavy = omni(mass=(0.2, 0.1, 0.15))
    assert heavy.inertia([0, 0, 0])[1, 1] > omni().inertia([0, 0, 0])[1, 1]
    with pytest.raises(ValueError, match="m"):
        omni(mass=(0.2, -0.1, 0.15))
