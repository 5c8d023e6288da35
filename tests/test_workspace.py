"""Workspace sampling, volumes, the eq. 9 mapping and the overlap analysis (paper sec. 3)."""

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from teleadapt.cli import app
from teleadapt.robots import omni, puma560
from teleadapt.workspace import (
    Mapping,
    WorkspaceField,
    ik_volume,
    inside,
    map_forward_into,
    map_inverse_into,
    map_rate_forward_into,
    map_rate_inverse_into,
    mapped_inside_fraction,
    propose_mapping,
    sample,
    singularity_margins,
    volume,
    workspace_report,
)

PUMA3 = puma560().locked(3)
OMNI = omni()
ARMS = pytest.mark.parametrize("arm", [PUMA3, OMNI], ids=["puma3", "omni"])


# ------------------------------------------------------------------------------ mapping

finite = {"allow_nan": False, "allow_infinity": False}
scales = st.tuples(*[st.floats(0.1, 10.0, **finite).flatmap(lambda s: st.sampled_from([s, -s]))] * 3)
translations = st.tuples(*[st.floats(-2.0, 2.0, **finite)] * 3)
deltas = st.floats(-math.pi, math.pi, **finite)
points = st.lists(st.tuples(*[st.floats(-3.0, 3.0, **finite)] * 3), min_size=1, max_size=20)


@settings(max_examples=200, deadline=None)
@given(scales, translations, deltas, points)
def test_inverse_undoes_forward(s, t, d, pts):
    m = Mapping(scale=s, translation=t, delta=d)
    X = np.array(pts)
    # round-off only: |S^-1| <= 10 and |T| <= 2 amplify it by at most a few hundred ulps
    tol = 1e-12 * (1.0 + np.abs(X).max())
    np.testing.assert_allclose(m.inverse(m.forward(X)), X, rtol=0, atol=tol)
    np.testing.assert_allclose(m.forward(m.inverse(X)), X, rtol=0, atol=10 * tol)
    np.testing.assert_allclose(m.inverse_rate(m.forward_rate(X)), X, rtol=0, atol=tol)
    np.testing.assert_allclose(m.forward_rate(m.inverse_rate(X)), X, rtol=0, atol=10 * tol)
    # one point at a time gives the same as the batch, to the round-off of the largest term: the
    # two paths may add the same products in another order (measured in CI: 1.3e-15 on a
    # component of 0.099 beside one of 19)
    Y = m.forward(X)
    np.testing.assert_allclose(m.forward(X[0]), Y[0], rtol=0, atol=8 * np.finfo(float).eps * (1.0 + np.abs(Y).max()))


@settings(max_examples=100, deadline=None)
@given(scales, translations, deltas, st.tuples(*[st.floats(-3.0, 3.0, **finite)] * 3))
def test_compiled_kernels_agree_with_methods(s, t, d, x):
    m = Mapping(scale=s, translation=t, delta=d)
    R, S, T = m.packed()
    x = np.array(x)
    out = np.empty(3)
    map_forward_into(R, S, T, x, out)
    np.testing.assert_allclose(out, m.forward(x), rtol=1e-13, atol=1e-13)
    map_inverse_into(R, S, T, x, out)
    np.testing.assert_allclose(out, m.inverse(x), rtol=1e-13, atol=1e-13)
    map_rate_forward_into(R, S, x, out)
    np.testing.assert_allclose(out, m.forward_rate(x), rtol=1e-13, atol=1e-13)
    map_rate_inverse_into(R, S, x, out)
    np.testing.assert_allclose(out, m.inverse_rate(x), rtol=1e-13, atol=1e-13)
    # in place (out is x) round trip
    y = x.copy()
    map_forward_into(R, S, T, y, y)
    map_inverse_into(R, S, T, y, y)
    np.testing.assert_allclose(y, x, atol=1e-11 * (1 + np.abs(x).max()))


def test_paper_defaults_and_eq9():
    m = Mapping()
    np.testing.assert_array_equal(m.scale, [2.8, 2.9, 4.3])
    np.testing.assert_array_equal(m.translation, [0, 0, 0])
    assert m.delta == 0.0 and m == Mapping.paper()
    np.testing.assert_allclose(m.forward([1.0, 1.0, 1.0]), [2.8, 2.9, 4.3])
    # eq. 9 written out: Rz(delta) (S x + T)
    q = Mapping(scale=(2.0, 3.0, 4.0), translation=(0.1, -0.2, 0.3), delta=math.pi / 2)
    np.testing.assert_allclose(q.forward([1.0, 0.0, 0.0]), [0.2, 2.1, 0.3], atol=1e-15)
    np.testing.assert_allclose(q.forward_rate([1.0, 0.0, 0.0]), [0.0, 2.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(q.jacobian @ [1.0, 2.0, 3.0], q.forward_rate([1.0, 2.0, 3.0]))
    assert q.volume_gain == pytest.approx(24.0)


def test_packed_is_contiguous_float64():
    R, S, T = Mapping(delta=0.3).packed()
    for a, shape in ((R, (3, 3)), (S, (3,)), (T, (3,))):
        assert a.dtype == np.float64 and a.shape == shape and a.flags.c_contiguous
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)


def test_mapping_is_a_validated_value():
    m = Mapping(scale=(1, 2, 3), translation=(0.5, 0, 0), delta=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.delta = 1.0
    with pytest.raises(ValueError):
        m.scale[0] = 5.0  # read-only array
    assert Mapping.from_dict(json.loads(json.dumps(m.to_dict()))) == m
    assert hash(m) == hash(Mapping(scale=(1, 2, 3), translation=(0.5, 0, 0), delta=0.1))
    assert Mapping(scale=2.0).scale.tolist() == [2.0, 2.0, 2.0]
    with pytest.raises(ValueError, match="nonzero"):
        Mapping(scale=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="3 components"):
        Mapping(translation=(1.0, 2.0))
    with pytest.raises(ValueError, match="finite"):
        Mapping(delta=float("nan"))
    with pytest.raises(ValueError, match=r"\(3,\) or \(k, 3\)"):
        Mapping().forward(np.zeros((2, 2)))


# ------------------------------------------------------------------------------ volumes


def _ball(rng, n, r=1.0):
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    return r * x * rng.uniform(0, 1, n)[:, None] ** (1 / 3)


def _shell(rng, n, r0=0.6):
    x = rng.normal(size=(n, 3))
    x /= np.linalg.norm(x, axis=1)[:, None]
    return x * rng.uniform(r0**3, 1, n)[:, None] ** (1 / 3)


# (name, generator, volume, surface area). Tolerance from the sampling density: a cloud
# of n uniform points spans its body less a boundary layer; with mean spacing
# h = (V / n)^(1/3) both estimators lie in [V - 0.35 A h, V] (measured: hull 0.03-0.26,
# alpha 0.22-0.32 A h at n = 2000-7000). For a 7000-point unit ball that is -8.9 %.
SHAPES = [
    ("ball", lambda rng, n: _ball(rng, n, 0.5), 4 / 3 * math.pi * 0.125, 4 * math.pi * 0.25),
    ("box", lambda rng, n: rng.uniform([0, 0, 0], [1.0, 2.0, 0.5], (n, 3)), 1.0, 7.0),
]


@pytest.mark.parametrize("method", ["hull", "alpha"])
@pytest.mark.parametrize("name,gen,V,A", SHAPES, ids=[s[0] for s in SHAPES])
@pytest.mark.parametrize("seed", [0, 1])
def test_volume_of_known_shapes(name, gen, V, A, method, seed):
    n = 7000
    h = (V / n) ** (1 / 3)
    est = volume(gen(np.random.default_rng(seed), n), method)
    assert V - 0.35 * A * h <= est <= V * (1 + 1e-9), (name, method, est / V)


def test_alpha_shape_follows_a_hole_the_hull_fills():
    V = 4 / 3 * math.pi * (1 - 0.6**3)
    A = 4 * math.pi * (1 + 0.6**2)
    n = 7000
    h = (V / n) ** (1 / 3)
    P = _shell(np.random.default_rng(3), n)
    assert volume(P, "hull") > 1.2 * V  # the hull fills the hole
    assert V - 0.35 * A * h <= volume(P) <= V * 1.01


def test_volume_scales_with_the_cube_and_rejects_bad_input():
    P = _ball(np.random.default_rng(0), 3000)
    for method in ("hull", "alpha"):
        assert volume(2.0 * P, method) == pytest.approx(8.0 * volume(P, method), rel=1e-9)
    with pytest.raises(ValueError, match="no volume"):
        volume(np.c_[np.random.default_rng(0).random((50, 2)), np.zeros(50)])
    with pytest.raises(ValueError, match="method"):
        volume(P, "voxels")
    with pytest.raises(ValueError, match=r"\(k, 3\)"):
        volume(P[:, :2])


# ------------------------------------------------------------------------------ sampling


@ARMS
def test_same_seed_same_cloud(arm):
    a = sample(arm, 2000, seed=7)
    np.testing.assert_array_equal(a, sample(arm, 2000, seed=7))
    assert not np.allclose(a, sample(arm, 2000, seed=8))
    # the first k points do not depend on how many were asked for
    np.testing.assert_array_equal(sample(arm, 300, seed=7), a[:300])
    assert a.shape == (2000, 3)


@ARMS
def test_sampled_configurations_are_admissible_and_map_to_the_points(arm):
    P, Q = sample(arm, 3000, seed=0, return_joints=True)
    assert all(arm.within_limits(q, tol=0.0) for q in Q)
    for k in range(0, 3000, 37):
        np.testing.assert_allclose(arm.fkine(Q[k]), P[k], atol=1e-12)
    # uniform over the ranges: every joint comes close to both ends (the Omni's absolute q3
    # reaches its ends only in a corner of the coupled range, hence 3 %)
    span = arm.qlim[:, 1] - arm.qlim[:, 0]
    assert np.all(Q.min(axis=0) - arm.qlim[:, 0] < 0.03 * span)
    assert np.all(arm.qlim[:, 1] - Q.max(axis=0) < 0.03 * span)
    # the exact inside test agrees with the cloud (up to the IK's reach margin)
    assert inside(arm, P).mean() > 0.999


def test_omni_coupled_range_is_respected_by_rejection():
    _, Q = sample(OMNI, 5000, seed=1, return_joints=True)
    rel = Q[:, 2] - Q[:, 1]
    assert rel.min() >= -0.81 and rel.max() <= 1.25
    # the box alone would put about half the draws outside the coupled range
    assert rel.min() < -0.79 and rel.max() > 1.23


def test_sample_rejects_bad_arguments():
    with pytest.raises(ValueError):
        sample(PUMA3, 0)
    with pytest.raises(TypeError):
        sample("puma", 10)


# ------------------------------------------------------------------------------ reference volume, fields


@ARMS
def test_cloud_estimators_against_the_ik_volume(arm):
    ref = ik_volume(arm, 60_000, seed=2)
    assert ref.std_error < 0.01 * ref.value
    P = sample(arm, 7000, 0)
    alpha = volume(P)
    assert 0.85 * ref.value < alpha < 1.0 * ref.value  # boundary layer, as for the known shapes
    hull = volume(P, "hull")
    if arm is OMNI:  # a wedge of a spherical shell: far from convex
        assert hull > 1.1 * ref.value


def test_field_of_a_ball_gives_its_signed_distance():
    r, h = 0.5, 0.02
    F = WorkspaceField.from_predicate(lambda X: np.linalg.norm(X, axis=1) <= r, [-0.6] * 3, [0.6] * 3, h)
    rng = np.random.default_rng(0)
    X = rng.uniform(F.lo, F.hi, (2000, 3))
    exact = r - np.linalg.norm(X, axis=1)
    np.testing.assert_allclose(F.signed_distance(X), exact, atol=h)
    # at the centre (the medial axis, where the distance has a kink) interpolation loses more
    assert F.signed_distance(np.zeros(3)) == pytest.approx(r, abs=1.5 * h)
    # beyond the grid: outside, and at least as far out as the truth (within a cell)
    Y = rng.uniform(-2.0, 2.0, (2000, 3))
    Y = Y[np.any((Y < F.lo) | (Y > F.hi), axis=1)]
    d = F.signed_distance(Y)
    assert np.all(d < 0) and np.all(d <= r - np.linalg.norm(Y, axis=1) + h)
    with pytest.raises(ValueError, match="border"):
        WorkspaceField.from_predicate(lambda X: np.linalg.norm(X, axis=1) <= 1.0, [-0.6] * 3, [0.6] * 3, h)


def test_field_of_the_puma():
    F = WorkspaceField.of_arm(PUMA3, cells=40)
    P = sample(PUMA3, 2000, 0)
    d = F.signed_distance(P)
    assert np.all(d > -1.5 * F.h)
    reach = 0.4318 + math.hypot(0.0203, 0.4318)  # shoulder to wrist centre, stretched
    far = np.array([[1.5 * reach, 0.0, 0.0], [0.0, 0.0, -1.5 * reach]])
    assert np.all(F.signed_distance(far) < -0.45 * reach)
    # inside the cylinder of radius d3 about the base axis nothing is reachable
    assert F.signed_distance(np.array([0.0, 0.0, 0.3])) < 0


def test_singularity_margins_factor_det_j():
    for arm, k in ((PUMA3, PUMA3.ik_params[0] * math.hypot(PUMA3.ik_params[1], PUMA3.ik_params[3])),
                   (OMNI, OMNI.ik_params[0] * OMNI.ik_params[1])):
        _, Q = sample(arm, 500, 4, return_joints=True)
        sm = singularity_margins(arm, Q)
        np.testing.assert_allclose(sm.manipulability, k * np.sin(sm.elbow) * sm.axis, rtol=1e-9, atol=1e-14)
        dets = np.array([abs(np.linalg.det(arm.jacob0(q))) for q in Q[:50]])
        np.testing.assert_allclose(sm.manipulability[:50], dets, rtol=1e-9, atol=1e-14)
    # the PUMA's elbow folds at q3 = pi - atan2(d4, a3), inside table 1's range
    q_fold = np.array([0.0, -0.5, math.pi - math.atan2(0.4318, 0.0203)])
    assert singularity_margins(PUMA3, q_fold).elbow[0] == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------------------------ overlap


def test_mapped_inside_fraction_is_sane():
    PL = sample(OMNI, 2000, 0)
    PF = sample(PUMA3, 2000, 0)
    # (a few points sit within the IK's 0.1 % reach margin of a singular shell)
    assert mapped_inside_fraction(Mapping.identity(), PF, PUMA3) >= 0.998
    assert mapped_inside_fraction(Mapping(translation=(10.0, 0, 0)), PL, PUMA3) == 0.0
    paper = mapped_inside_fraction(Mapping(), PL, PUMA3)
    assert 0.7 < paper < 0.9  # measured 0.81 at 7000 points: the top of the mapped Omni is out of reach


def test_propose_mapping_beats_a_bad_mapping():
    F = WorkspaceField.of_arm(PUMA3, cells=40)
    PL = sample(OMNI, 600, 0)
    kw = {"follower_field": F, "leader_points": PL, "maxiter": 12, "seed": 0}
    prop = propose_mapping(OMNI, PUMA3, **kw)
    bad = Mapping(scale=(6.0, 6.0, 6.0))
    assert prop.inside_fraction >= mapped_inside_fraction(bad, PL, PUMA3)
    assert prop.inside_fraction >= mapped_inside_fraction(Mapping(), PL, PUMA3)
    assert prop.clear_fraction > 0.95 and prop.inside_fraction > 0.97
    s = prop.mapping.scale
    assert s.max() / s.min() <= 2.0 + 1e-6 and prop.scale_geomean > 1.5
    assert propose_mapping(OMNI, PUMA3, **kw).mapping == prop.mapping  # deterministic


# ------------------------------------------------------------------------------ report and CLI


def test_cli_workspace_writes_figures_and_json(tmp_path):
    res = CliRunner().invoke(app, ["workspace", "--points", "300", "--seed", "1", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    for stem in ("fig4a_workspace_before", "fig4b_workspace_after"):
        for ext in ("png", "svg"):
            f = tmp_path / f"{stem}.{ext}"
            assert f.is_file() and f.stat().st_size > 1000
    data = json.loads((tmp_path / "workspace.json").read_text())
    for key in ("leader_volume_m3", "follower_volume_m3", "volume_ratio", "mapped_inside_fraction", "scale",
                "translation", "delta"):
        assert key in data
    assert data["scale"] == [2.8, 2.9, 4.3] and data["translation"] == [0.0, 0.0, 0.0] and data["delta"] == 0.0
    assert data["volume_ratio"] == pytest.approx(data["leader_volume_m3"] / data["follower_volume_m3"])
    assert 0.0 < data["mapped_inside_fraction"] < 1.0
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_report_numbers_are_consistent():
    rep = workspace_report(n=500, seed=0, ik_samples=20_000, field_cells=32)
    d = rep.to_dict()
    json.dumps(d)  # plain numbers only
    np.testing.assert_array_equal(rep.follower_points, sample(PUMA3, 500, 0))
    np.testing.assert_array_equal(rep.mapped_points, Mapping().forward(sample(OMNI, 500, 0)))
    assert d["mapped_inside_fraction"] == pytest.approx(rep.mapped_inside.mean())
    assert d["mapped_clear_fraction"] <= d["mapped_inside_fraction"] + 0.02
    assert 1 / 400 < d["volume_ratio_ik"] < 1 / 50
