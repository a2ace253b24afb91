"""Line geometry shared by the stages: representation, chords, (un)distortion, TLS fits.

A line is ``l = (a, b, c)`` with ``a² + b² = 1`` and ``a u + b v + c = 0`` in *undistorted
pixel* coordinates ``u = fx x + cx``, ``v = fy y + cy`` (:data:`Line`). Hough lines are found
in distorted image pixels and converted with :func:`undistort_line`; profiles are sampled in
the (distorted) image through :func:`to_image_px`. ``distorted`` is the camera's
``has_distortion``, computed once by the detector.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.camera import CameraModel, box_interval

Line = NDArray[np.float64]
"""Shape (3,): ``(a, b, c)``, ``a² + b² = 1``, undistorted pixel coordinates."""


def normalize_line(l: NDArray[np.float64]) -> Line:
    """``l`` scaled to a unit normal ``(a, b)``."""
    n = math.hypot(l[0], l[1])
    return np.asarray(l, dtype=float) / n


def line_angle(l: Line) -> float:
    """Direction angle of the line in [0, π)."""
    return math.atan2(l[0], -l[1]) % math.pi


def line_through(p0: NDArray[np.float64], p1: NDArray[np.float64]) -> Line:
    """The line through the points ``p0`` and ``p1``."""
    d = p1 - p0
    n = np.array([-d[1], d[0]])
    n /= max(float(np.hypot(*n)), 1e-12)
    return np.array([n[0], n[1], -float(n @ p0)])


def chord(camera: CameraModel, l: Line, margin: float) -> NDArray[np.float64] | None:
    """The part ``(2, 2)`` of line ``l`` inside the image shrunk by ``margin`` pixels."""
    a, b, c = l
    p0 = -c * np.array([a, b])
    w = np.array([-b, a])
    span = box_interval((
        (p0[0], w[0], margin, camera.width - 1 - margin),
        (p0[1], w[1], margin, camera.height - 1 - margin),
    ))
    if span is None:
        return None
    lo, hi = span
    if not hi > lo:
        return None
    return np.array([p0 + lo * w, p0 + hi * w])


def to_image_px(camera: CameraModel, distorted: bool, pu: NDArray[np.float64]
                ) -> NDArray[np.float64]:
    """Undistorted pixels ``(..., 2)`` → distorted image pixels."""
    if not distorted:
        return pu
    sh = pu.shape
    q = pu.reshape(-1, 2)
    xy = np.column_stack([(q[:, 0] - camera.cx) / camera.fx, (q[:, 1] - camera.cy) / camera.fy])
    return camera.project_normalized(xy).reshape(sh)


def undistort_line(camera: CameraModel, distorted: bool, l: NDArray[np.float64]) -> Line:
    """Hough line in distorted pixels → line in undistorted pixels (through 2 far points)."""
    ln = normalize_line(l[:3])
    if not distorted:
        return ln
    seg = chord(camera, ln, margin=0.0)
    if seg is None:
        return ln
    n = camera.normalize(seg)
    pu = np.column_stack([camera.fx * n[:, 0] + camera.cx, camera.fy * n[:, 1] + camera.cy])
    return line_through(pu[0], pu[1])


def tls_batch(
    pts: NDArray[np.float64], w: NDArray[np.float64], ref: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Weighted total least squares lines of ``pts (N, K, 2)``, normals oriented as ``ref``."""
    sw = np.maximum(w.sum(axis=1), 1e-9)
    mu = (w[:, :, None] * pts).sum(axis=1) / sw[:, None]
    X = pts - mu[:, None, :]
    sxx = (w * X[:, :, 0] ** 2).sum(axis=1)
    syy = (w * X[:, :, 1] ** 2).sum(axis=1)
    sxy = (w * X[:, :, 0] * X[:, :, 1]).sum(axis=1)
    ang = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of the line
    nrm = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
    flip = np.sum(nrm * ref[:, :2], axis=1) < 0
    nrm[flip] *= -1.0
    c = -np.sum(nrm * mu, axis=1)
    return nrm, c


def pair_width(camera: CameraModel, l1: Line, l2: Line) -> float:
    """Mean distance between the two lines along the chord of ``l1`` [px]."""
    seg = chord(camera, l1, margin=0.0)
    if seg is None:
        return math.nan
    mid = seg.mean(axis=0)
    d1 = abs(float(l2[:2] @ mid + l2[2]))
    seg2 = chord(camera, l2, margin=0.0)
    if seg2 is None:
        return d1
    mid2 = seg2.mean(axis=0)
    d2 = abs(float(l1[:2] @ mid2 + l1[2]))
    return 0.5 * (d1 + d2)


def axis_tilt_deg(camera: CameraModel, l1: Line, l2: Line) -> float:
    """The tilt out of the image plane [deg] of a straight pipe whose borders are ``l1``, ``l2``.

    The two silhouette borders of a straight cylinder pass through the vanishing point of its
    axis; a direction at angle ``τ`` to the image plane vanishes at ``f cot τ`` from the
    principal point. So the lines' intersection ``X`` gives ``τ = atan2(f, |X − c|)``
    (0 for parallel lines; ``f`` = ``fx``, undistorted pixels).
    """
    x = np.cross(l1, l2)
    if abs(x[2]) < 1e-12:
        return 0.0
    d = math.hypot(x[0] / x[2] - camera.cx, x[1] / x[2] - camera.cy)
    return math.degrees(math.atan2(camera.fx, d))


def cross_inside(camera: CameraModel, l1: Line, l2: Line) -> bool:
    """Whether the two lines cross inside the image."""
    x = np.cross(l1, l2)
    if abs(x[2]) < 1e-12:
        return False
    u, v = x[0] / x[2], x[1] / x[2]
    return bool(-0.5 <= u <= camera.width - 0.5 and -0.5 <= v <= camera.height - 0.5)


def along_image_border(camera: CameraModel, l: Line, margin: float) -> bool:
    """Whether ``l`` runs along an image edge (its chord within ``margin`` px of it)."""
    cam, m = camera, margin
    seg = chord(camera, l, margin=0.0)
    if seg is None:
        return True
    for axis, lim in ((0, cam.width - 1), (1, cam.height - 1)):
        if np.all(seg[:, axis] <= m) or np.all(seg[:, axis] >= lim - m):
            return True
    return False
