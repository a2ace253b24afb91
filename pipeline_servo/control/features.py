"""Image features of the pipeline borders: Plücker normals, direction and centroid (Eqs. 6–9).

Input are the border points of the contract: two points per border in *normalized* optical
coordinates ``y = (x, y, 1)`` (undistorted, ``z = 1``), shape ``(2, 2, 3)`` =
``[border i][point j]``. They are rotated once into the camera frame C (parallel to body FRD)
with ``R_body_from_optical`` (``v_C = R v_opt``); everything below is in C.

* Eq. (6):   ``h_i = (y_i¹ × y_i²) / |y_i¹ × y_i²|``,  ``U = ± (h_1 × h_2) / |h_1 × h_2|``.
* Orientation: ``h_i`` is the unit normal of the interpretation plane of border ``i``; its sign
  is fixed so that ``h_i ∝ P_i × U`` (``P_i`` = closest point of the border line to the camera
  centre, Sec. 3). Any point ``X`` of the line has ``X × U = P_i × U``, and ``y_i¹ + y_i²`` is a
  positive multiple of such a point (both points have positive depth), so the sign is that of
  ``h_i · ((y_i¹ + y_i²) × U)``. With this orientation ``q* = |q*| e2`` above the pipe.
* The sign of ``U`` is kept continuous with the previous frame (``U · U_prev > 0``); without a
  previous value it is fixed by the operator's pipeline direction: ``pipeline_direction · U·e1 >
  0`` (Sec. 3, "specified up to a sign that should be assigned by the operator").
* ``q = h_1 + h_2`` (Sec. 3) and the visual error ``δ1 = q − π_U q*`` (Eq. 9), ``δ1 ⟂ U``.

Between two images the features can be propagated with the gyro only (:func:`propagate_features`,
rotational part of Eqs. 7–8).

Pure numpy; no function mutates its arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.geometry import E1, R_BODY_FROM_OPTICAL_DOWN, Mat3, Vec3, norm, proj, so3_exp

BorderPoints = NDArray[np.float64]
"""Shape (2, 2, 3): ``[border i][point j] = y_i^j``, normalized optical coordinates (x, y, 1)."""

DEFAULT_MIN_POINT_SEPARATION = 1e-6
"""Default of ``min_point_separation``: smallest ``sin`` of the angle between the two viewing
rays of a border (``|y¹ × y²| / (|y¹||y²|)``); range (0, 0.1]."""

DEFAULT_MIN_PLANE_ANGLE = 1e-6
"""Default of ``min_plane_angle``: smallest ``|h_1 × h_2|`` (sine of the angle between the two
interpretation planes) for which ``U`` is defined; range (0, 0.1]."""

DEFAULT_MIN_DEPTH = 1e-9
"""Smallest optical ``z`` a border point may have (``z ≤ 0`` is behind the camera)."""


class FeatureError(ValueError):
    """Border points from which no image feature can be computed (degenerate or invalid)."""


DEFAULT_BORDERS_Z_TOL = 1e-3
"""Tolerance on ``z = 1`` of the contract's border points (they travel as float32)."""


def border_points_from_xyz(xyz: ArrayLike, z_tol: float = DEFAULT_BORDERS_Z_TOL
                           ) -> BorderPoints | None:
    """The contract's ``/pipeline/borders`` polygon points → (2, 2, 3) border points, or ``None``.

    The contract allows exactly 0 points (no pipeline in the image) or 4 (border 1: points 0,
    1; border 2: points 2, 3), finite, with ``z = 1`` within ``z_tol``; ``z`` is returned as
    exactly 1. Anything else raises :class:`FeatureError`. ``xyz``: the points as an (n, 3)
    sequence (an empty sequence for no pipeline); it is not modified.
    """
    a = np.array(xyz, dtype=float)
    if a.size == 0:
        return None
    if a.ndim != 2 or a.shape[1] != 3:
        raise FeatureError(f"borders polygon points must be (n, 3), got shape {a.shape}")
    if len(a) != 4:
        raise FeatureError(f"borders polygon must have 0 or 4 points, got {len(a)}")
    if not np.isfinite(a).all():
        raise FeatureError("borders polygon has non-finite coordinates")
    if np.max(np.abs(a[:, 2] - 1.0)) > z_tol:
        raise FeatureError(f"borders polygon points must have z = 1, got z = {a[:, 2]}")
    a[:, 2] = 1.0
    return a.reshape(2, 2, 3)


@dataclass(frozen=True)
class ImageFeatures:
    """Features of one image, all expressed in the camera frame C (∥ body FRD).

    Attributes:
        h: (2, 3) unit normals ``h_i`` of the interpretation planes, oriented ``∝ P_i × U``.
        U: (3,) unit direction of the pipeline (Eq. 6), sign as described in the module.
        q: (3,) centroid vector ``q = h_1 + h_2``.
    """

    h: NDArray[np.float64]
    U: Vec3
    q: Vec3


def _finite(x: ArrayLike, shape: tuple[int, ...], name: str) -> NDArray[np.float64]:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise FeatureError(f"{name} is not numeric: {exc}") from exc
    if a.shape != shape:
        try:
            a = a.reshape(shape)
        except ValueError as exc:
            raise FeatureError(f"{name} must have shape {shape}, got {a.shape}") from exc
    if not np.isfinite(a).all():
        raise FeatureError(f"{name} has non-finite entries")
    return a.copy()


def features_from_borders(
    points_opt: ArrayLike,
    R_body_from_optical: ArrayLike = R_BODY_FROM_OPTICAL_DOWN,
    U_prev: ArrayLike | None = None,
    pipeline_direction: int = 1,
    *,
    min_point_separation: float = DEFAULT_MIN_POINT_SEPARATION,
    min_plane_angle: float = DEFAULT_MIN_PLANE_ANGLE,
) -> ImageFeatures:
    """Plücker features ``(h_1, h_2, U)`` and centroid ``q`` of two borders (Eq. 6, Sec. 3).

    Args:
        points_opt: (2, 2, 3) border points ``y_i^j`` in normalized optical coordinates; the
            third component is the depth-normalised ``z`` (1 by the contract; any ``z > 0`` is
            accepted and divided out).
        R_body_from_optical: (3, 3) rotation optical → C (= B orientation), ``v_C = R v_opt``.
        U_prev: previous ``U`` (in C) for sign continuity, or ``None``.
        pipeline_direction: ``+1`` or ``−1``: sign of ``U·e1`` when there is no ``U_prev``.
        min_point_separation: see :data:`DEFAULT_MIN_POINT_SEPARATION`.
        min_plane_angle: see :data:`DEFAULT_MIN_PLANE_ANGLE`.

    Raises:
        FeatureError: wrong shape or non-finite values, a point behind the camera (``z ≤ 0``),
            two coincident points on a border, or two (nearly) parallel interpretation planes
            (the borders project to the same image line, ``U`` undefined).
    """
    pts = _finite(points_opt, (2, 2, 3), "border points")
    R = _finite(R_body_from_optical, (3, 3), "R_body_from_optical")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0.0:
        raise FeatureError("R_body_from_optical is not a rotation matrix")
    if pipeline_direction not in (1, -1):
        raise FeatureError(f"pipeline_direction must be +1 or -1, got {pipeline_direction}")
    if not (0.0 < min_point_separation <= 0.1 and 0.0 < min_plane_angle <= 0.1):
        raise FeatureError("min_point_separation and min_plane_angle must lie in (0, 0.1]")
    z = pts[:, :, 2]
    if (z <= DEFAULT_MIN_DEPTH).any():
        raise FeatureError(f"border point behind the camera (optical z = {z.min():.3g} <= 0)")
    pts = pts / z[:, :, None]
    y = pts @ R.T  # rotate every point into C: y_C = R y_opt
    h = np.empty((2, 3))
    for i in range(2):
        a, b = y[i]
        c = np.cross(a, b)
        n = float(np.linalg.norm(c))
        if n <= min_point_separation * float(np.linalg.norm(a) * np.linalg.norm(b)):
            raise FeatureError(f"the two points of border {i} coincide (|y1 x y2| = {n:.3g})")
        h[i] = c / n
    w = np.cross(h[0], h[1])
    nw = float(np.linalg.norm(w))
    if nw <= min_plane_angle:
        raise FeatureError(f"the two borders lie in parallel planes (|h1 x h2| = {nw:.3g})")
    U = w / nw
    if U_prev is not None:
        up = _finite(U_prev, (3,), "U_prev")
        if float(U @ up) < 0.0:
            U = -U
    elif pipeline_direction * float(U @ E1) < 0.0:
        U = -U
    for i in range(2):
        m = y[i, 0] + y[i, 1]  # positive multiple of a point of line i
        if float(h[i] @ np.cross(m, U)) < 0.0:
            h[i] = -h[i]
    return ImageFeatures(h=h, U=U, q=h[0] + h[1])


def delta1(q: ArrayLike, U: ArrayLike, q_star: ArrayLike) -> Vec3:
    """Visual error ``δ1 = q − π_U q*`` (Eq. 9); orthogonal to ``U`` when ``q ⟂ U``.

    All vectors in C; ``U`` must be a unit vector. Raises :class:`FeatureError` on
    non-finite input.
    """
    qv = _finite(q, (3,), "q")
    Uv = _finite(U, (3,), "U")
    qs = _finite(q_star, (3,), "q_star")
    return qv - proj(Uv) @ qs


def propagate_features(
    U: ArrayLike, q: ArrayLike, Omega: ArrayLike, dt: float
) -> tuple[Vec3, Vec3]:
    """Propagate ``(U, q)`` over ``dt`` [s] with the body angular velocity ``Omega`` [rad/s] only.

    ``U̇ = −Ω × U`` (Eq. 7) is integrated exactly for constant ``Ω``:
    ``U(t+dt) = exp(−dt Ω_×) U(t)``. Of Eq. (8), ``q̇ = −Ω × q − Q (V_C × U)``, only the
    rotational part is known (``Q`` depends on the unknown distances), so ``q`` is rotated the
    same way and the translational part is neglected: the result is exact for a pure rotation
    and first-order accurate in ``|V_C| dt / |H_i|`` otherwise. Used between camera frames.
    """
    Uv = _finite(U, (3,), "U")
    qv = _finite(q, (3,), "q")
    w = _finite(Omega, (3,), "Omega")
    if not np.isfinite(dt) or dt < 0.0:
        raise FeatureError(f"dt must be finite and non-negative, got {dt}")
    Rm: Mat3 = so3_exp(-float(dt) * w)
    U_new = Rm @ Uv
    return U_new / norm(U_new), Rm @ qv
