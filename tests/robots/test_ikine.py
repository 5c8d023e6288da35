"""Inverse kinematics round trips, branches and clipping (both arms)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleadapt.robots import IK_JOINT_LIMIT, IK_OK, IK_UNREACHABLE, omni, puma560

PUMA3 = puma560().locked(3)
OMNI = omni()


def _inside(arm, rng, k):
    out = []
    while len(out) < k:
        q = rng.uniform(arm.qlim[:, 0], arm.qlim[:, 1])
        if arm.within_limits(q):
            out.append(q)
    return out


def _well_conditioned(arm, q):
    return np.linalg.svd(arm.jacob0(q), compute_uv=False).min() > 0.02 * (arm.a.sum() + arm.d.sum())


@pytest.mark.parametrize("arm", [PUMA3, OMNI], ids=["puma3", "omni"])
def test_round_trip_inside_ranges(arm, rng):
    n_checked = 0
    for q in _inside(arm, rng, 400):
        p = arm.fkine(q)
        res = arm.ikine(p, q, report=True)
        assert res.status == IK_OK, res.message
        np.testing.assert_allclose(arm.fkine(res.q), p, atol=1e-9)
        assert arm.within_limits(res.q)
        if _well_conditioned(arm, q):
            # started at the true posture, the solver stays on its branch
            np.testing.assert_allclose(res.q, q, atol=1e-7)
            n_checked += 1
    assert n_checked > 100


@pytest.mark.parametrize("arm", [PUMA3, OMNI], ids=["puma3", "omni"])
def test_branch_follows_a_continuous_path(arm):
    """Along a smooth Cartesian path, seeding with the previous solution gives a smooth joint path."""
    q = arm.qlim.mean(axis=1)
    if not arm.within_limits(q):
        q = np.array([0.0, 0.5, 0.9])
    p0 = arm.fkine(q)
    prev = q
    for s in np.linspace(0, 1, 200):
        p = p0 + 0.03 * np.array([np.sin(2 * np.pi * s), np.cos(2 * np.pi * s) - 1, np.sin(4 * np.pi * s)])
        res = arm.ikine(p, prev, report=True)
        assert res.status == IK_OK
        assert np.abs(res.q - prev).max() < 0.05
        prev = res.q


def test_puma_target_outside_workspace_is_projected():
    res = PUMA3.ikine(np.array([3.0, 0.0, 0.2]), PUMA3.qlim.mean(axis=1), report=True)
    assert res.status & IK_UNREACHABLE
    assert np.all(np.isfinite(res.q)) and PUMA3.within_limits(res.q)
    p = PUMA3.fkine(res.q)
    # the reached point lies on the outer shell, in the target's direction
    assert np.linalg.norm(p) > 0.8 and p[0] > 0.8


def test_omni_target_beyond_elbow_stop_is_clipped():
    # stretched straight forward needs a relative elbow of pi/2, beyond the +1.25 rad stop
    res = OMNI.ikine(np.array([0.268, 0.0, 0.0]), np.array([0.0, 0.05, 1.3]), report=True)
    assert res.status & IK_JOINT_LIMIT
    assert OMNI.within_limits(res.q) and np.all(np.isfinite(res.q))


@settings(max_examples=300, deadline=None)
@given(st.tuples(*[st.floats(-5, 5, allow_nan=False)] * 3), st.sampled_from(["puma3", "omni"]))
def test_never_nan_and_always_inside_ranges(p, which):
    arm = PUMA3 if which == "puma3" else OMNI
    q0 = np.array([0.0, 0.5, 0.9]) if which == "omni" else PUMA3.qlim.mean(axis=1)
    res = arm.ikine(np.array(p), q0, report=True)
    assert np.all(np.isfinite(res.q))
    assert arm.within_limits(res.q)
    if res.status == IK_OK:
        np.testing.assert_allclose(arm.fkine(res.q), p, atol=1e-8)


def test_numeric_solver_agrees_with_analytic(rng):
    from teleadapt.robots.ik import IK_NUMERIC

    num = PUMA3.with_ik(IK_NUMERIC, [0.0])
    for q in _inside(PUMA3, rng, 30):
        if not _well_conditioned(PUMA3, q):
            continue
        p = PUMA3.fkine(q)
        res = num.ikine(p, q + 0.05, report=True)
        assert res.status == IK_OK
        np.testing.assert_allclose(PUMA3.fkine(res.q), p, atol=1e-8)
