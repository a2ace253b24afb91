"""CameraModel: intrinsics, plumb_bob round trips against OpenCV, CameraInfo conversion."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pipeline_servo.geometry import R_BODY_FROM_OPTICAL_DOWN, euler_to_R
from pipeline_servo.vision.camera import CameraModel, CameraModelError, box_interval

DISTORTIONS = [
    (0.0, 0.0, 0.0, 0.0, 0.0),
    (-0.25, 0.08, 0.001, -0.0015, -0.01),
    (0.12, -0.05, -0.002, 0.001, 0.0),
]


def test_default_field_of_view_and_principal_point():
    cam = CameraModel.default()
    assert cam.width == 640 and cam.height == 480
    assert cam.hfov_deg == pytest.approx(55.0, abs=1e-9)
    assert cam.fx == pytest.approx(320.0 / math.tan(math.radians(27.5)))
    assert (cam.cx, cam.cy) == (319.5, 239.5)
    assert np.array_equal(cam.R_body_from_optical, R_BODY_FROM_OPTICAL_DOWN)
    assert CameraModel() == cam


@pytest.mark.parametrize("D", DISTORTIONS)
def test_project_matches_opencv(D):
    cam = CameraModel.default(D=D)
    rng = np.random.default_rng(1)
    P = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.4, 0.4, 50),
                         rng.uniform(0.8, 3.0, 50)])
    uv = cam.project_optical(P)
    ref, _ = cv2.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K,
                               np.asarray(D, dtype=float))
    np.testing.assert_allclose(uv, ref.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("D", DISTORTIONS)
def test_normalize_inverts_projection(D):
    cam = CameraModel.default(D=D)
    uu, vv = np.meshgrid(np.linspace(0, 639, 17), np.linspace(0, 479, 13))
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    n = cam.normalize(uv)
    assert n.shape == (uv.shape[0], 3)
    np.testing.assert_array_equal(n[:, 2], 1.0)
    np.testing.assert_allclose(cam.project_normalized(n), uv, atol=1e-8)
    # agrees with OpenCV's iterative undistortion where that one converges well
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), cam.K, np.asarray(D, dtype=float),
                              None, None, None, crit).reshape(-1, 2)
    np.testing.assert_allclose(n[:, :2], ref, atol=1e-7)


def test_normalize_without_distortion_is_the_contract_formula():
    cam = CameraModel(fx=500.0, fy=520.0, cx=300.0, cy=250.0)
    n = cam.normalize([[400.0, 100.0]])
    np.testing.assert_allclose(n, [[(400 - 300) / 500, (100 - 250) / 520, 1.0]])


def test_camera_info_round_trip():
    cam = CameraModel.default(D=DISTORTIONS[1], r_C=(0.5, 0.0, 0.5))
    info = cam.to_camera_info_dict()
    assert info["distortion_model"] == "plumb_bob" and len(info["k"]) == 9 and len(info["p"]) == 12
    back = CameraModel.from_camera_info(info["width"], info["height"], info["k"], info["d"],
                                        info["distortion_model"], r_C=(0.5, 0.0, 0.5))
    assert back == cam


def test_optical_to_camera_frame_follows_contract():
    cam = CameraModel.default()
    # x_opt = y_B, y_opt = -x_B, z_opt = z_B
    np.testing.assert_allclose(cam.optical_to_camera([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(cam.optical_to_camera([0.0, 1.0, 0.0]), [-1.0, 0.0, 0.0])
    v = np.array([0.3, -0.2, 0.9])
    np.testing.assert_allclose(cam.camera_to_optical(cam.optical_to_camera(v)), v)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"width": 0},
        {"height": -3},
        {"fx": 0.0},
        {"fy": float("nan")},
        {"D": (0.1, 0.0, 0.0, 0.0, 0.0, 0.3)},
        {"R_body_from_optical": np.eye(3) * 2.0},
        {"R_body_from_optical": euler_to_R(0.1, 0.2, 0.3) @ np.diag([1.0, 1.0, -1.0])},
        {"r_C": (0.0, 1.0)},
    ],
)
def test_invalid_parameters_raise(kwargs):
    with pytest.raises(CameraModelError):
        CameraModel(**kwargs)


def test_bad_camera_info_and_points_behind_raise():
    with pytest.raises(CameraModelError):
        CameraModel.from_camera_info(640, 480, [1, 0, 0, 0, 1, 0, 0, 0, 1], [], "equidistant")
    with pytest.raises(CameraModelError):
        CameraModel.from_camera_info(640, 480, [1, 2, 3])
    with pytest.raises(CameraModelError):
        CameraModel.default().project_optical([[0.0, 0.0, -1.0]])


def test_pixel_grid_matches_normalize():
    cam = CameraModel.default(D=DISTORTIONS[2])
    g = cam.pixel_grid_normalized(4)
    assert g.shape == (120, 160, 2)
    np.testing.assert_allclose(g[10, 20], cam.normalize([[20 * 4 + 1.5, 10 * 4 + 1.5]])[0, :2])


@pytest.mark.parametrize(
    ("axes", "expected"),
    [
        # the diagonal (0, 0) + λ (1, 1) through the box [1, 3] × [2, 5]: λ ∈ [2, 3]
        (((0.0, 1.0, 1.0, 3.0), (0.0, 1.0, 2.0, 5.0)), (2.0, 3.0)),
        # backwards along x: q = 4 − 2λ in [1, 3] → λ ∈ [0.5, 1.5]
        (((4.0, -2.0, 1.0, 3.0),), (0.5, 1.5)),
        # a horizontal line inside the y range: only x bounds the interval
        (((0.0, 1.0, -1.0, 1.0), (0.5, 0.0, 0.0, 1.0)), (-1.0, 1.0)),
        # a horizontal line outside the y range misses the box
        (((0.0, 1.0, -1.0, 1.0), (2.0, 0.0, 0.0, 1.0)), None),
        # disjoint ranges: an empty interval, hi ≤ lo
        (((0.0, 1.0, 0.0, 1.0), (0.0, 1.0, 2.0, 3.0)), (2.0, 1.0)),
    ],
)
def test_box_interval_is_liang_barsky(axes, expected):
    assert box_interval(axes) == expected
