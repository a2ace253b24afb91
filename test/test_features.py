"""Image features (Eqs. 6–9): exact silhouettes, kinematics (Eqs. 7–8), degenerate input."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline_servo.control.features import (
    FeatureError,
    border_points_from_xyz,
    delta1,
    features_from_borders,
    propagate_features,
)
from pipeline_servo.geometry import E1, E2, R_BODY_FROM_OPTICAL_DOWN, euler_to_R, proj, so3_exp
from pipeline_servo.sim.pipe_geometry import Pipeline, desired_distance, silhouette

R_BO = R_BODY_FROM_OPTICAL_DOWN


def border_points(pipe: Pipeline, p_C, R, s_values=(-0.7, 1.3), R_bo=R_BO) -> np.ndarray:
    """Two points per silhouette border, in normalized optical coordinates (z = 1)."""
    sil = silhouette(pipe, p_C, R)
    pts = np.empty((2, 2, 3))
    for i in range(2):
        for j, s in enumerate(s_values):
            X_C = R.T @ (sil.tangent_points_world[i] + s * pipe.direction - np.asarray(p_C))
            X_opt = R_bo.T @ X_C
            assert X_opt[2] > 0.0  # poses below are chosen with the points in front
            pts[i, j] = X_opt / X_opt[2]
    return pts


POSES = [
    # (p_C, (roll, pitch, yaw), slope)
    ((0.0, 0.0, -1.0), (0.0, 0.0, 0.0), 0.0),
    ((0.3, 0.4, -2.0), (0.1, -0.05, 0.3), 0.0),
    ((-1.0, -0.6, -1.5), (-0.2, 0.15, -0.4), 0.0),
    ((2.0, 1.5, -3.5), (5 * np.pi / 180, 0.0, -25 * np.pi / 180), 0.0),
    ((0.5, -0.2, -1.2), (0.05, 0.2, 0.1), 0.15),
]


@pytest.mark.parametrize(("p_C", "eul", "slope"), POSES)
def test_features_match_exact_silhouette(p_C, eul, slope):
    pipe = Pipeline(slope=slope)
    R = euler_to_R(*eul)
    sil = silhouette(pipe, p_C, R)
    f = features_from_borders(border_points(pipe, p_C, R))
    np.testing.assert_allclose(f.U, sil.U, atol=1e-12)
    # borders may come in either order: compare as a set
    if np.linalg.norm(f.h[0] - sil.h[0]) > 1e-6:
        np.testing.assert_allclose(f.h[::-1], sil.h, atol=1e-12)
    else:
        np.testing.assert_allclose(f.h, sil.h, atol=1e-12)
    np.testing.assert_allclose(f.q, sil.q, atol=1e-12)
    np.testing.assert_allclose(f.h @ f.U, 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(f.h, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize(("p_C", "eul", "slope"), POSES)
def test_order_of_borders_and_points_carries_no_meaning(p_C, eul, slope):
    pipe = Pipeline(slope=slope)
    R = euler_to_R(*eul)
    pts = border_points(pipe, p_C, R)
    ref = features_from_borders(pts)
    for variant in (pts[::-1], pts[:, ::-1], pts[::-1, ::-1]):
        f = features_from_borders(variant)
        np.testing.assert_allclose(f.U, ref.U, atol=1e-12)
        np.testing.assert_allclose(f.q, ref.q, atol=1e-12)


def test_q_star_one_metre_above_pipe():
    """|q*| = 2 cos α: cylinder (sin α = r/d) gives 1.98997, the flat strip (tan α = r/d) 1.9901."""
    pipe = Pipeline(radius=0.1)
    R = np.eye(3)
    f = features_from_borders(border_points(pipe, (0.0, 0.0, -1.0), R))
    np.testing.assert_allclose(f.U, E1, atol=1e-12)
    np.testing.assert_allclose(f.q, 2.0 * np.cos(np.arcsin(0.1)) * E2, atol=1e-12)
    assert abs(np.linalg.norm(f.q) - 1.98997487) < 1e-8
    # Remark 1 (flat strip of width l_p = 0.2 m at d* = 1 m) gives the paper's value
    assert round(2.0 * np.cos(np.arctan(0.2 / 2.0)), 4) == 1.9901
    # the cylinder reaches 1.9901 at the desired distance given by pipe_geometry
    d_star = desired_distance(1.9901)
    f2 = features_from_borders(border_points(pipe, (0.0, 0.0, -d_star), R))
    np.testing.assert_allclose(f2.q, 1.9901 * E2, atol=1e-12)
    np.testing.assert_allclose(delta1(f2.q, f2.U, (0.0, 1.9901, 0.0)), 0.0, atol=1e-12)


@pytest.mark.parametrize(("p_C", "eul", "slope"), POSES)
def test_delta1_orthogonal_to_U(p_C, eul, slope):
    pipe = Pipeline(slope=slope)
    R = euler_to_R(*eul)
    f = features_from_borders(border_points(pipe, p_C, R))
    for q_star in ((0.0, 1.9901, 0.0), (0.3, 1.5, -0.2)):
        d1 = delta1(f.q, f.U, q_star)
        assert abs(d1 @ f.U) < 1e-12
        np.testing.assert_allclose(d1, f.q - proj(f.U) @ np.asarray(q_star), atol=1e-15)


def test_sign_of_U_follows_direction_and_previous_value():
    pipe = Pipeline()
    R = euler_to_R(0.1, 0.0, 0.3)
    pts = border_points(pipe, (0.0, 0.2, -1.5), R)
    plus = features_from_borders(pts, pipeline_direction=1)
    minus = features_from_borders(pts, pipeline_direction=-1)
    assert plus.U @ E1 > 0.0 and minus.U @ E1 < 0.0
    np.testing.assert_allclose(minus.U, -plus.U, atol=1e-12)
    # h_i ∝ P_i × U flips with U: q flips sign too
    np.testing.assert_allclose(minus.q, -plus.q, atol=1e-12)
    # continuity wins over the operator's direction once a previous U exists
    cont = features_from_borders(pts, U_prev=-plus.U, pipeline_direction=1)
    np.testing.assert_allclose(cont.U, -plus.U, atol=1e-12)


def test_yaw_beyond_90_deg_keeps_continuous_U():
    pipe = Pipeline()
    U_prev = None
    for yaw in np.linspace(0.0, 2.0, 21):  # crosses 90°: U·e1 changes sign
        R = euler_to_R(0.0, 0.0, yaw)
        pts = border_points(pipe, (0.0, 0.0, -1.5), R, (-2.0, 2.5))
        f = features_from_borders(pts, U_prev=U_prev)
        np.testing.assert_allclose(f.U, R.T @ pipe.direction, atol=1e-12)
        U_prev = f.U


def test_optical_rotation_parameter():
    """Points given in another optical mounting give the same features in C."""
    pipe = Pipeline()
    R = euler_to_R(0.05, 0.1, -0.2)
    R_bo2 = so3_exp([0.0, 0.0, 0.7]) @ R_BO
    a = features_from_borders(border_points(pipe, (0.0, 0.3, -1.4), R))
    b = features_from_borders(border_points(pipe, (0.0, 0.3, -1.4), R, R_bo=R_bo2), R_bo2)
    np.testing.assert_allclose(a.U, b.U, atol=1e-12)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)


GOOD = border_points(Pipeline(), (0.0, 0.2, -1.5), euler_to_R(0.1, 0.0, 0.3))


def _with(idx, value):
    p = GOOD.copy()
    p[idx] = value
    return p


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (_with((0, 1), GOOD[0, 0]), "coincide"),
        (_with(1, GOOD[0]), "parallel"),
        (_with(1, GOOD[0, ::-1]), "parallel"),
        (_with((0, 0, 2), -1.0), "behind"),
        (_with((1, 1, 2), 0.0), "behind"),
        (_with((0, 0, 0), np.nan), "non-finite"),
        (_with((1, 0, 1), np.inf), "non-finite"),
        (GOOD[:, :1], "shape"),
        (GOOD.reshape(-1)[:9], "shape"),
    ],
)
def test_degenerate_input_raises(points, match):
    with pytest.raises(FeatureError, match=match):
        features_from_borders(points)


def test_border_points_from_contract_polygon_points():
    xyz = GOOD.reshape(4, 3).copy()
    xyz[:, 2] = 1.0 + 5e-4  # within the float32 tolerance: returned as exactly 1
    before = xyz.copy()
    out = border_points_from_xyz(xyz)
    assert out.shape == (2, 2, 3)
    np.testing.assert_array_equal(out[..., :2], before.reshape(2, 2, 3)[..., :2])
    assert (out[..., 2] == 1.0).all()
    np.testing.assert_array_equal(xyz, before)  # the argument is not modified
    assert border_points_from_xyz([]) is None  # no pipeline in the image


@pytest.mark.parametrize(
    ("xyz", "match"),
    [
        (GOOD.reshape(4, 3)[:3], "0 or 4 points, got 3"),
        (np.vstack([GOOD.reshape(4, 3)] * 2), "0 or 4 points, got 8"),
        (GOOD.reshape(4, 3)[:, :2], "shape"),
        (_with((1, 0, 2), 1.01).reshape(4, 3), "z = 1"),
        (_with((0, 1, 0), np.nan).reshape(4, 3), "non-finite"),
    ],
)
def test_border_points_outside_the_contract_raise(xyz, match):
    with pytest.raises(FeatureError, match=match):
        border_points_from_xyz(xyz)


def test_bad_parameters_raise():
    with pytest.raises(FeatureError):
        features_from_borders(GOOD, pipeline_direction=0)
    with pytest.raises(FeatureError):
        features_from_borders(GOOD, R_body_from_optical=2.0 * np.eye(3))
    with pytest.raises(FeatureError):
        features_from_borders(GOOD, U_prev=[np.nan, 0.0, 0.0])
    with pytest.raises(FeatureError):
        delta1([0.0, np.nan, 0.0], E1, [0.0, 1.99, 0.0])


def test_non_z1_depth_is_normalised():
    scaled = GOOD * np.array([2.0, 3.0]).reshape(1, 2, 1)
    a, b = features_from_borders(GOOD), features_from_borders(scaled)
    np.testing.assert_allclose(a.q, b.q, atol=1e-12)


# ---------------------------------------------------------------- kinematics, Eqs. (7)–(8)
TRAJ = [
    # p0, a (m/s), b (m/s²), euler0, Omega (rad/s, body, constant), slope
    ((0, 0.5, -1.5), (1.0, -0.2, 0.1), (0.05, 0.1, -0.03), (0.1, 0.05, 0.2), (0.2, -0.1, 0.3), 0),
    ((1, -1, -3.0), (0.3, 0.4, -0.2), (0.0, -0.1, 0.05), (-0.2, 0.1, -0.5), (-0.3, 0.2, 0.1), 0),
    ((0, 0.2, -1.1), (0.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.0), 0.1),
]


def _pose(traj, t):
    p0, a, b, eul, w, _ = traj
    p = np.asarray(p0) + np.asarray(a) * t + np.asarray(b) * t * t
    pdot = np.asarray(a) + 2.0 * np.asarray(b) * t
    R = euler_to_R(*eul) @ so3_exp(np.asarray(w) * t)
    return p, pdot, R, np.asarray(w, dtype=float)


@pytest.mark.parametrize("traj", TRAJ)
@pytest.mark.parametrize("t", [0.0, 0.37, 1.1])
def test_feature_kinematics_match_eqs_7_and_8(traj, t):
    pipe = Pipeline(slope=traj[5])
    dt = 1e-5

    def feats(tt):
        p, _, R, _ = _pose(traj, tt)
        return features_from_borders(border_points(pipe, p, R))

    fp, fm = feats(t + dt), feats(t - dt)
    dq_fd = (fp.q - fm.q) / (2 * dt)
    dU_fd = (fp.U - fm.U) / (2 * dt)
    p, pdot, R, w = _pose(traj, t)
    f = feats(t)
    V_C = R.T @ pdot
    Q = silhouette(pipe, p, R).Q
    np.testing.assert_allclose(dU_fd, -np.cross(w, f.U), atol=1e-8)  # Eq. (7)
    np.testing.assert_allclose(dq_fd, -np.cross(w, f.q) - Q @ np.cross(V_C, f.U), atol=1e-7)
    if np.linalg.norm(np.cross(V_C, f.U)) > 0.1:  # the translational part of Eq. (8) matters
        assert np.linalg.norm(dq_fd + np.cross(w, f.q)) > 1e-2


@pytest.mark.parametrize("w", [(0.3, -0.2, 0.5), (0.0, 0.0, 1.0), (1.2, 0.4, -0.3)])
def test_propagation_exact_for_pure_rotation(w):
    pipe = Pipeline()
    p = np.array([0.0, 0.4, -1.3])
    R0 = euler_to_R(0.1, -0.1, 0.2)
    dt = 0.14
    f0 = features_from_borders(border_points(pipe, p, R0))
    U1, q1 = propagate_features(f0.U, f0.q, w, dt)
    R1 = R0 @ so3_exp(np.asarray(w) * dt)
    f1 = features_from_borders(border_points(pipe, p, R1), U_prev=f0.U)
    np.testing.assert_allclose(U1, f1.U, atol=1e-12)
    np.testing.assert_allclose(q1, f1.q, atol=1e-12)


def test_propagation_rejects_bad_dt():
    with pytest.raises(FeatureError):
        propagate_features(E1, E2, (0.0, 0.0, 0.1), -0.1)
    with pytest.raises(FeatureError):
        propagate_features(E1, E2, (0.0, np.nan, 0.1), 0.1)
