"""Unilateral spring-damper objects: eq. 4 and the paper's objects of eq. 49-51, by hand."""

import numpy as np
import pytest
from numba import njit

from teleadapt.blocks.environment import (
    SpringDamperObject,
    environment,
    environment_force,
    paper_environment,
    paper_objects,
)
from _alloc import allocations  # tests/blocks/_alloc.py (pytest puts this folder on sys.path)


def force(p, x, xd):
    f = np.zeros(3)
    c = np.zeros(3)
    environment_force(p, np.asarray(x, float), np.asarray(xd, float), f, c)
    return f, c


def test_paper_objects_are_eq_49_to_51():
    o1, o2, o3 = paper_objects()
    assert (o1.axis, o1.normal, o1.rest, o1.stiffness, o1.damping) == (0, 1, 0.60, 500.0, 10.0)
    assert (o2.axis, o2.normal, o2.rest, o2.stiffness, o2.damping) == (1, 1, 0.23, 900.0, 0.0)
    assert (o3.axis, o3.normal, o3.rest, o3.stiffness, o3.damping) == (2, -1, -0.284, 2000.0,
                                                                       20.0)
    p = paper_environment()
    np.testing.assert_array_equal(p.axis, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(p.normal, [1.0, 1.0, -1.0])
    assert p.lo.shape == (3, 3) and np.all(np.isneginf(p.lo)) and np.all(np.isposinf(p.hi))


def test_object1_eq49_by_hand():
    p = paper_environment()
    # x = 0.62, xdot = 0.05; y, z outside objects 2 and 3
    f, c = force(p, [0.62, 0.0, 0.0], [0.05, 0.3, -0.2])
    assert f[0] == pytest.approx(10 * 0.05 + 500 * (0.62 - 0.60), rel=1e-14)  # 10.5 N
    assert f[1] == 0.0 and f[2] == 0.0
    np.testing.assert_array_equal(c, [1.0, 0.0, 0.0])
    # moving out slowly, still pushing: 10 * (-0.1) + 500 * 0.02 = 9 N
    f, _ = force(p, [0.62, 0.0, 0.0], [-0.1, 0.0, 0.0])
    assert f[0] == pytest.approx(9.0, rel=1e-14)


def test_object2_eq50_by_hand():
    p = paper_environment()
    f, c = force(p, [0.0, 0.245, 0.0], [0.0, -0.7, 0.0])  # no damping: velocity irrelevant
    assert f[1] == pytest.approx(900 * (0.245 - 0.23), rel=1e-14)  # 13.5 N
    np.testing.assert_array_equal(c, [0.0, 1.0, 0.0])


def test_object3_eq51_approached_from_above():
    p = paper_environment()
    z, zd = -0.29, -0.02  # 6 mm below the surface, moving down (further in)
    f, c = force(p, [0.0, 0.0, z], [0.0, 0.0, zd])
    expected = 20 * zd + 2000 * (z + 0.284)  # eq. 51 as printed: -12.4 N
    assert f[2] == pytest.approx(expected, rel=1e-14)
    assert f[2] < 0  # the robot pushes down on the object; the reaction -F_e points up
    np.testing.assert_array_equal(c, [0.0, 0.0, 1.0])
    # above the surface: free space, whatever the velocity
    f, c = force(p, [0.0, 0.0, -0.28], [0.0, 0.0, -1.0])
    assert f[2] == 0.0 and c[2] == 0.0


def test_outside_contact_no_force():
    p = paper_environment()
    f, c = force(p, [0.59, 0.2, -0.1], [1.0, 1.0, -1.0])
    np.testing.assert_array_equal(f, 0.0)
    np.testing.assert_array_equal(c, 0.0)
    f, c = force(p, [0.60, 0.23, -0.284], [1.0, 1.0, -1.0])  # exactly on the surfaces
    np.testing.assert_array_equal(f, 0.0)
    np.testing.assert_array_equal(c, 0.0)


def test_all_three_objects_add_up():
    p = paper_environment()
    f, c = force(p, [0.61, 0.24, -0.285], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(f, [500 * 0.01, 900 * 0.01, 2000 * (-0.285 + 0.284)], rtol=1e-12)
    np.testing.assert_array_equal(c, 1.0)


def test_never_pulls_during_fast_retraction():
    p = paper_environment()
    # object 1: 1 mm in, retracting at 1 m/s: 10 * (-1) + 500 * 0.001 = -9.5 N would pull
    f, c = force(p, [0.601, 0.0, 0.0], [-1.0, 0.0, 0.0])
    assert f[0] == 0.0
    assert c[0] == 1.0  # still penetrated, but no force
    # object 3 retracting upwards fast: n = -1, 20 * 1 + 2000 * (-0.001) = +18 N would pull
    f, c = force(p, [0.0, 0.0, -0.285], [0.0, 0.0, 1.0])
    assert f[2] == 0.0 and c[2] == 1.0
    # exactly at the sign change the force is zero and continuous
    f, _ = force(p, [0.601, 0.0, 0.0], [-0.05, 0.0, 0.0])
    assert f[0] == pytest.approx(0.0, abs=1e-12)


def test_lateral_extent():
    p = environment([
        {"axis": 2, "normal": -1, "rest": 0.1, "stiffness": 1000.0, "damping": 5.0,
         "lateral": {0: (0.4, 0.6), 1: (-0.1, 0.1)}},
    ])
    f, c = force(p, [0.5, 0.0, 0.09], [0.0, 0.0, 0.0])
    assert f[2] == pytest.approx(-10.0) and c[2] == 1.0
    for x, y in ((0.39, 0.0), (0.61, 0.0), (0.5, 0.11), (0.5, -0.11)):
        f, c = force(p, [x, y, 0.09], [0.0, 0.0, 0.0])
        assert f[2] == 0.0 and c[2] == 0.0
    f, _ = force(p, [0.6, 0.1, 0.09], [0.0, 0.0, 0.0])  # bounds are inclusive
    assert f[2] == pytest.approx(-10.0)
    np.testing.assert_array_equal(p.lo[0], [0.4, -0.1, -np.inf])


def test_constructors_accept_objects_dicts_and_values():
    a = environment(paper_objects())
    b = environment([(0, 1, 0.6, 500.0, 10.0), {"axis": 1, "normal": 1, "rest": 0.23,
                                                 "stiffness": 900.0},
                     SpringDamperObject(2, -1, -0.284, 2000.0, 20.0)])
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa, fb)
    empty = environment([])
    f, c = force(empty, [1.0, 1.0, 1.0], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(f, 0.0)


@pytest.mark.parametrize(
    "obj, match",
    [
        ({"axis": 0, "normal": 1, "rest": 0.6, "stiffness": -1.0},
         r"objects\[0\]\.stiffness: got -1"),
        ({"axis": 0, "normal": 1, "rest": 0.6, "stiffness": 1.0, "damping": -2.0},
         r"objects\[0\]\.damping: got -2"),
        ({"axis": 3, "normal": 1, "rest": 0.6, "stiffness": 1.0},
         r"objects\[0\]\.axis: got 3, allowed 0, 1 or 2"),
        ({"axis": 0, "normal": 0, "rest": 0.6, "stiffness": 1.0},
         r"objects\[0\]\.normal: got 0, allowed \+1 or -1"),
        ({"axis": 0, "normal": 2, "rest": 0.6, "stiffness": 1.0}, r"objects\[0\]\.normal"),
        ({"axis": 0, "normal": 1, "rest": float("nan"), "stiffness": 1.0}, r"objects\[0\]\.rest"),
        ({"axis": 0, "normal": 1, "rest": 0.6, "stiffness": 1.0, "lateral": {0: (0, 1)}},
         r"objects\[0\]\.lateral: axis 0 not allowed"),
        ({"axis": 0, "normal": 1, "rest": 0.6, "stiffness": 1.0, "lateral": {1: (1, 0)}},
         r"objects\[0\]\.lateral\[1\]"),
        ({"axis": 0, "normal": 1, "rest": 0.6, "stiffness": 1.0, "colour": "red"},
         r"objects\[0\]: unknown field"),
        ({"axis": 0, "rest": 0.6, "stiffness": 1.0},
         r"objects\[0\]: missing field\(s\) \['normal'\]"),
    ],
)
def test_validation_names_the_field(obj, match):
    with pytest.raises(ValueError, match=match):
        environment([obj])


def test_validation_names_the_index():
    good = paper_objects()[0]
    with pytest.raises(ValueError, match=r"objects\[1\]\.stiffness"):
        environment([good, {"axis": 1, "normal": 1, "rest": 0.0, "stiffness": float("inf")}])




@njit
def _drive_all(p, x, xd, f, c, n):
    for k in range(n):
        x[0] = 0.6 + 1e-6 * k
        environment_force(p, x, xd, f, c)


def test_kernel_does_not_allocate():
    args = (paper_environment(), np.array([0.6, 0.24, -0.29]), np.zeros(3), np.zeros(3),
            np.zeros(3))
    _drive_all(*args, 1)  # compile
    # argument unboxing costs a fixed number of allocations; the kernel adds none
    assert allocations(lambda: _drive_all(*args, 10_000)) == allocations(
        lambda: _drive_all(*args, 1))
