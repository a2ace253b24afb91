"""Rotation and vector helpers shared by the control, vision and simulation cores.

Conventions (``../shared/CONTRACT.md``):

* World frame A is NED, body frame B is FRD; ``R`` maps body coordinates to world coordinates
  (``x_A = R x_B``), so ``R.T @ e3`` is the gravity direction seen in B.
* Euler angles follow the marine ZYX convention, ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* Quaternions are in ROS order ``(x, y, z, w)``.

Pure numpy; no function mutates its arguments.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec3 = NDArray[np.float64]
"""Shape (3,)."""
Mat3 = NDArray[np.float64]
"""Shape (3, 3)."""
Quat = NDArray[np.float64]
"""Shape (4,), ``(x, y, z, w)``."""

E1: Vec3 = np.array([1.0, 0.0, 0.0])
E2: Vec3 = np.array([0.0, 1.0, 0.0])
E3: Vec3 = np.array([0.0, 0.0, 1.0])


class GeometryError(ValueError):
    """An input that has no meaningful geometric answer (zero vector, non-finite values)."""


def as_vec3(x: ArrayLike, name: str = "vector") -> Vec3:
    """Return ``x`` as a finite float array of shape (3,), or raise :class:`GeometryError`."""
    v = np.asarray(x, dtype=float).reshape(-1)
    if v.shape != (3,):
        raise GeometryError(f"{name} must have 3 components, got shape {np.shape(x)}")
    if not np.isfinite(v).all():
        raise GeometryError(f"{name} has non-finite components: {v}")
    return v.copy()


def norm(v: NDArray[np.float64]) -> float:
    """Euclidean norm ``√(v·v)`` of a 1-D float array.

    The value ``np.linalg.norm(v)`` gives (it computes ``sqrt(v.dot(v))`` too, bit for bit),
    without its Python-level dispatch: this is on the control loops' per-tick path.
    """
    return math.sqrt(float(v.dot(v)))


def skew(u: ArrayLike) -> Mat3:
    r"""Skew-symmetric matrix ``u_×`` with ``u_× v = u × v`` (Sec. 2.1)."""
    x, y, z = np.asarray(u, dtype=float).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: ArrayLike, b: ArrayLike) -> Vec3:
    """``a × b`` of two 3-vectors, equal to ``np.cross(a, b)`` (float64) to the last bit.

    ``np.cross`` costs 10–20 µs on two 3-vectors (argument normalisation, axis moves); the
    control laws call it about ten times per tick. This evaluates the same three products and
    differences in the same order on Python floats (IEEE double, as numpy's elementwise ufuncs).
    """
    a0, a1, a2 = np.asarray(a, dtype=float).reshape(3).tolist()
    b0, b1, b2 = np.asarray(b, dtype=float).reshape(3).tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def proj(x: ArrayLike) -> Mat3:
    r"""Projection ``π_x = I₃ − x xᵀ`` onto the tangent space of S² at unit ``x`` (Sec. 2.1)."""
    v = np.asarray(x, dtype=float).reshape(3)
    return np.eye(3) - np.outer(v, v)


def unit(x: ArrayLike, name: str = "vector", eps: float = 1e-12) -> Vec3:
    """Return ``x / |x|``; raise :class:`GeometryError` when ``|x| <= eps``."""
    v = as_vec3(x, name)
    n = norm(v)
    if n <= eps:
        raise GeometryError(f"{name} has (near) zero norm {n:.3g}; its direction is undefined")
    return v / n


def rot_x(a: float) -> Mat3:
    """Elementary rotation about x by ``a`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> Mat3:
    """Elementary rotation about y by ``a`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> Mat3:
    """Elementary rotation about z by ``a`` [rad]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def euler_to_R(roll: float, pitch: float, yaw: float) -> Mat3:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (marine ZYX), body → world."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def R_to_euler(R: ArrayLike) -> Vec3:
    """Inverse of :func:`euler_to_R`: ``(roll, pitch, yaw)`` [rad], pitch in [−π/2, π/2]."""
    M = np.asarray(R, dtype=float)
    pitch = -np.arcsin(np.clip(M[2, 0], -1.0, 1.0))
    roll = np.arctan2(M[2, 1], M[2, 2])
    yaw = np.arctan2(M[1, 0], M[0, 0])
    return np.array([roll, pitch, yaw])


def quat_to_R(q: ArrayLike) -> Mat3:
    """Rotation matrix of a quaternion ``(x, y, z, w)``; the quaternion is normalised first."""
    v = np.asarray(q, dtype=float).reshape(4)
    n = float(np.sqrt(v.dot(v)))  # = np.linalg.norm(v); nan for a non-finite v
    if not np.isfinite(n) or n < 1e-9:
        raise GeometryError(f"quaternion {v} is not a rotation (norm {n:.3g})")
    x, y, z, w = (v / n).tolist()  # Python floats: the same IEEE products, less overhead
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def R_to_quat(R: ArrayLike) -> Quat:
    """Quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (Shepperd's method)."""
    return quat_of_rows(tuple(np.asarray(R, dtype=float).reshape(9).tolist()))


def quat_of_rows(M: tuple[float, ...]) -> Quat:
    """:func:`R_to_quat` of a row-major 9-tuple of floats (the simulator's per-sample path)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = M
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return np.array([x / n, y / n, z / n, w / n])


def reorthonormalize(R: ArrayLike) -> Mat3:
    """Nearest rotation matrix (polar decomposition by SVD) of an almost-orthonormal ``R``."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=float))
    Q = U @ Vt
    if np.linalg.det(Q) < 0.0:
        U = U.copy()
        U[:, -1] *= -1.0
        Q = U @ Vt
    return Q


def so3_exp(w: ArrayLike) -> Mat3:
    """Rodrigues' formula: ``exp(w_×)`` for a rotation vector ``w`` [rad]."""
    v = np.asarray(w, dtype=float).reshape(3)
    th = norm(v)
    K = skew(v)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + (np.sin(th) / th) * K + ((1.0 - np.cos(th)) / th**2) * (K @ K)


def gravity_in_body(R: ArrayLike) -> Vec3:
    """``Rᵀ e3``: the direction of gravity (down) expressed in body FRD."""
    return np.asarray(R, dtype=float).T @ E3


R_BODY_FROM_OPTICAL_DOWN: Mat3 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Default rotation optical → body of the downward camera, image top towards the bow.

``x_opt = y_B``, ``y_opt = −x_B``, ``z_opt = z_B`` (contract): ``v_B = R_BODY_FROM_OPTICAL_DOWN
@ v_opt``. Its columns are the optical axes expressed in B.
"""
