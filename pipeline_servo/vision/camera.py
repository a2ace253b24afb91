"""Pinhole camera with plumb_bob distortion, mounted on the vehicle (Sec. 2.1, contract frames).

Frames (``CONTRACT.md``):

* optical frame: x right, y down in the image, z along the optical axis;
* camera frame C: parallel to the body frame B (FRD), origin displaced by ``r_C`` [m] from B;
* ``R_body_from_optical`` maps optical coordinates to C (= B orientation): ``v_C = R v_opt``.
  The default is :data:`~pipeline_servo.geometry.R_BODY_FROM_OPTICAL_DOWN` (downward camera,
  image top towards the bow).

Pixel coordinates ``(u, v)`` follow the ROS/OpenCV convention: the centre of the top-left pixel is
``(0, 0)``. Normalized (metric) coordinates are ``x = (u − cx)/fx``, ``y = (v − cy)/fy`` after
removing the lens distortion, with ``z = 1`` — the ``y_i^j`` of Eq. (6).

Distortion model (plumb_bob, OpenCV ``D = (k1, k2, p1, p2, k3)``), from undistorted normalized
``(x, y)`` with ``r² = x² + y²``::

    x_d = x (1 + k1 r² + k2 r⁴ + k3 r⁶) + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y (1 + k1 r² + k2 r⁴ + k3 r⁶) + p1 (r² + 2 y²) + 2 p2 x y
    u = fx x_d + cx,   v = fy y_d + cy

Pure numpy; nothing here mutates its arguments.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline_servo.geometry import R_BODY_FROM_OPTICAL_DOWN, Mat3, Vec3

DEFAULT_WIDTH = 640
DEFAULT_HEIGHT = 480
DEFAULT_HFOV_DEG = 55.0
"""Horizontal field of view of the Girona 500's downward camera in its public simulator scene."""

Pixels = NDArray[np.float64]
"""Shape (N, 2): pixel coordinates ``(u, v)``."""
Normalized = NDArray[np.float64]
"""Shape (N, 3): undistorted normalized optical coordinates ``(x, y, 1)``."""


def box_interval(
    axes: Sequence[tuple[float, float, float, float]],
) -> tuple[float, float] | None:
    """Parameter interval ``[lo, hi]`` of a line ``q(λ) = q0 + λ dq`` inside a box (Liang–Barsky).

    ``axes``: one ``(q0, dq, q_min, q_max)`` per coordinate of the box. A coordinate along which
    the line does not move (``|dq| < 1e-12``) only checks ``q_min ≤ q0 ≤ q_max``. Returns
    ``None`` when the line misses the box; the interval may be empty (``hi ≤ lo``) or unbounded
    (no axes), which the caller tests.
    """
    lo, hi = -math.inf, math.inf
    for q0, dq, bmin, bmax in axes:
        if abs(dq) < 1e-12:
            if not bmin <= q0 <= bmax:
                return None
            continue
        t1, t2 = (bmin - q0) / dq, (bmax - q0) / dq
        lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
    return lo, hi


class CameraModelError(ValueError):
    """Invalid camera parameters or points that cannot be projected (behind the camera)."""


def _as_matrix3(R: ArrayLike, name: str) -> Mat3:
    M = np.array(R, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(M)):
        raise CameraModelError(f"{name} has non-finite entries")
    if not np.allclose(M @ M.T, np.eye(3), atol=1e-6) or np.linalg.det(M) < 0.0:
        raise CameraModelError(f"{name} is not a rotation matrix: {M.tolist()}")
    M.setflags(write=False)
    return M


@dataclass(frozen=True, eq=False)
class CameraModel:
    """Intrinsics, plumb_bob distortion and mounting of the camera.

    Attributes:
        width, height: image size [px].
        fx, fy: focal lengths [px].
        cx, cy: principal point [px] (pixel-centre convention, top-left pixel centre = (0, 0)).
        D: ``(k1, k2, p1, p2, k3)`` plumb_bob distortion (read-only array of 5).
        R_body_from_optical: rotation optical → C (∥ B); ``v_C = R v_opt`` (read-only (3, 3)).
        r_C: position of the camera centre in B [m] (read-only (3,)); ``p_C = p_B + R r_C``.
    """

    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    fx: float = 0.5 * DEFAULT_WIDTH / math.tan(math.radians(DEFAULT_HFOV_DEG) / 2.0)
    fy: float = 0.5 * DEFAULT_WIDTH / math.tan(math.radians(DEFAULT_HFOV_DEG) / 2.0)
    cx: float = (DEFAULT_WIDTH - 1) / 2.0
    cy: float = (DEFAULT_HEIGHT - 1) / 2.0
    D: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))
    R_body_from_optical: Mat3 = field(default_factory=lambda: R_BODY_FROM_OPTICAL_DOWN.copy())
    r_C: Vec3 = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height:
            raise CameraModelError("width and height must be integers")
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f"image size must be positive, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "cx", "cy"):
            v = float(getattr(self, name))
            if not math.isfinite(v):
                raise CameraModelError(f"{name} must be finite, got {v}")
            object.__setattr__(self, name, v)
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise CameraModelError(f"focal lengths must be positive, got {self.fx}, {self.fy}")
        d = np.array(self.D, dtype=float).reshape(-1)
        if d.size > 5:
            if np.any(d[5:] != 0.0):
                raise CameraModelError(
                    "only plumb_bob distortion (k1, k2, p1, p2, k3) is supported; "
                    f"got {d.size} non-zero coefficients"
                )
            d = d[:5]
        d = np.concatenate([d, np.zeros(5 - d.size)])
        if not np.all(np.isfinite(d)):
            raise CameraModelError(f"distortion coefficients must be finite, got {d}")
        d.setflags(write=False)
        object.__setattr__(self, "D", d)
        R_bo = _as_matrix3(self.R_body_from_optical, "R_body_from_optical")
        object.__setattr__(self, "R_body_from_optical", R_bo)
        r = np.array(self.r_C, dtype=float).reshape(-1)
        if r.shape != (3,) or not np.all(np.isfinite(r)):
            raise CameraModelError(f"r_C must be 3 finite numbers, got {self.r_C}")
        r.setflags(write=False)
        object.__setattr__(self, "r_C", r)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraModel):
            return NotImplemented
        return (
            (self.width, self.height, self.fx, self.fy, self.cx, self.cy)
            == (other.width, other.height, other.fx, other.fy, other.cx, other.cy)
            and np.array_equal(self.D, other.D)
            and np.array_equal(self.R_body_from_optical, other.R_body_from_optical)
            and np.array_equal(self.r_C, other.r_C)
        )

    __hash__ = None  # type: ignore[assignment]

    # ------------------------------------------------------------------ construction
    @classmethod
    def default(
        cls,
        width: int = DEFAULT_WIDTH,
        height: int = DEFAULT_HEIGHT,
        hfov_deg: float = DEFAULT_HFOV_DEG,
        **kwargs: Any,
    ) -> CameraModel:
        """Square pixels, centred principal point, ``hfov_deg`` horizontal field of view."""
        if not 0.0 < hfov_deg < 180.0:
            raise CameraModelError(f"hfov_deg must lie in (0, 180), got {hfov_deg}")
        f = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(
            width=width, height=height, fx=f, fy=f,
            cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, **kwargs,
        )

    @classmethod
    def from_camera_info(
        cls,
        width: int,
        height: int,
        K: Sequence[float] | ArrayLike,
        D: Sequence[float] | ArrayLike = (),
        distortion_model: str = "plumb_bob",
        R_body_from_optical: ArrayLike = R_BODY_FROM_OPTICAL_DOWN,
        r_C: ArrayLike = (0.0, 0.0, 0.0),
    ) -> CameraModel:
        """Build from the fields of a ``sensor_msgs/CameraInfo`` (``k`` row-major 9, ``d``).

        ``distortion_model`` must be ``plumb_bob`` (or empty / ``rational_polynomial`` whose
        extra coefficients are all zero). ``K`` must be an upper-triangular camera matrix without
        skew.
        """
        model = (distortion_model or "plumb_bob").strip().lower()
        if model not in ("plumb_bob", "rational_polynomial", "none"):
            raise CameraModelError(f"unsupported distortion model {distortion_model!r}")
        k = np.asarray(K, dtype=float).reshape(-1)
        if k.size != 9:
            raise CameraModelError(f"K must have 9 entries, got {k.size}")
        k = k.reshape(3, 3)
        if abs(k[0, 1]) > 1e-9 or np.any(np.abs(k[2] - (0.0, 0.0, 1.0)) > 1e-9) or k[1, 0] != 0:
            raise CameraModelError(f"K is not a skew-free camera matrix: {k.tolist()}")
        return cls(
            width=width, height=height, fx=k[0, 0], fy=k[1, 1], cx=k[0, 2], cy=k[1, 2],
            D=np.asarray(D, dtype=float), R_body_from_optical=R_body_from_optical, r_C=r_C,
        )

    def to_camera_info_dict(self) -> dict[str, Any]:
        """Fields of a ``sensor_msgs/CameraInfo`` (lower-case ROS 2 names; lists of floats)."""
        K = self.K
        P = np.zeros((3, 4))
        P[:, :3] = K
        return {
            "width": self.width,
            "height": self.height,
            "distortion_model": "plumb_bob",
            "d": [float(x) for x in self.D],
            "k": [float(x) for x in K.reshape(-1)],
            "r": [float(x) for x in np.eye(3).reshape(-1)],
            "p": [float(x) for x in P.reshape(-1)],
        }

    # ------------------------------------------------------------------ properties
    @property
    def K(self) -> Mat3:
        """Camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view [deg] of the undistorted pinhole (``2 atan(W / 2 fx)``)."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.fx))

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return bool(np.any(self.D != 0.0))

    # ------------------------------------------------------------------ distortion
    def distort_normalized(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Apply plumb_bob distortion to undistorted normalized ``(N, 2)`` coordinates."""
        p = np.asarray(xy, dtype=float).reshape(-1, 2)
        if not self.has_distortion:
            return p.copy()
        k1, k2, p1, p2, k3 = self.D
        x, y = p[:, 0], p[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def undistort_normalized(
        self, xy_d: ArrayLike, iterations: int = 30, tol: float = 1e-12
    ) -> NDArray[np.float64]:
        """Invert :meth:`distort_normalized` by Gauss–Newton iterations (``(N, 2)`` → ``(N, 2)``).

        Converges to machine precision within a few iterations for the distortion of real
        lenses; raises :class:`CameraModelError` when it does not converge (distortion so strong
        that the model is not invertible there).
        """
        pd = np.asarray(xy_d, dtype=float).reshape(-1, 2)
        if not self.has_distortion or pd.shape[0] == 0:
            return pd.copy()
        k1, k2, p1, p2, k3 = self.D
        p = pd.copy()
        for _ in range(iterations):
            x, y = p[:, 0], p[:, 1]
            r2 = x * x + y * y
            radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
            fx_ = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - pd[:, 0]
            fy_ = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - pd[:, 1]
            a = radial + 2.0 * x * x * drad + 2.0 * p1 * y + 6.0 * p2 * x
            b = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            c = 2.0 * x * y * drad + 2.0 * p1 * x + 2.0 * p2 * y
            d = radial + 2.0 * y * y * drad + 6.0 * p1 * y + 2.0 * p2 * x
            det = a * d - b * c
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (d * fx_ - b * fy_) / det
            dy = (-c * fx_ + a * fy_) / det
            p = p - np.stack([dx, dy], axis=1)
            if float(np.max(np.abs(dx) + np.abs(dy))) < tol:
                break
        res = self.distort_normalized(p) - pd
        if not np.all(np.isfinite(res)) or float(np.max(np.abs(res))) > 1e-9:
            raise CameraModelError("undistortion did not converge (distortion too strong here)")
        return p

    # ------------------------------------------------------------------ pixels <-> rays
    def normalize(self, uv: ArrayLike) -> Normalized:
        """Pixels ``(N, 2)`` → undistorted normalized optical coordinates ``(N, 3)``, z = 1."""
        p = np.asarray(uv, dtype=float).reshape(-1, 2)
        xd = np.stack([(p[:, 0] - self.cx) / self.fx, (p[:, 1] - self.cy) / self.fy], axis=1)
        xy = self.undistort_normalized(xd)
        return np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)

    def project_normalized(self, xy: ArrayLike) -> Pixels:
        """Undistorted normalized ``(N, 2)`` or ``(N, 3)`` (z = 1 assumed) → pixels ``(N, 2)``."""
        a = np.asarray(xy, dtype=float)
        a = a.reshape(-1, a.shape[-1])[:, :2]
        d = self.distort_normalized(a)
        return np.stack([self.fx * d[:, 0] + self.cx, self.fy * d[:, 1] + self.cy], axis=1)

    def project_optical(self, points_opt: ArrayLike) -> Pixels:
        """3-D points in the optical frame ``(N, 3)`` → pixels ``(N, 2)`` with distortion.

        Raises :class:`CameraModelError` for points not in front of the camera (z ≤ 0).
        """
        P = np.asarray(points_opt, dtype=float).reshape(-1, 3)
        z = P[:, 2]
        if np.any(~(z > 0.0)):
            raise CameraModelError("points at or behind the camera (z <= 0) cannot be projected")
        return self.project_normalized(P[:, :2] / z[:, None])

    def optical_to_camera(self, v_opt: ArrayLike) -> NDArray[np.float64]:
        """Vectors ``(…, 3)`` from the optical frame to C (∥ B): ``v_C = R_body_from_optical v``."""
        return np.asarray(v_opt, dtype=float) @ self.R_body_from_optical.T

    def camera_to_optical(self, v_C: ArrayLike) -> NDArray[np.float64]:
        """Vectors ``(…, 3)`` from C (∥ B) to the optical frame."""
        return np.asarray(v_C, dtype=float) @ self.R_body_from_optical

    def pixel_grid_normalized(self, step: int = 1) -> NDArray[np.float64]:
        """Undistorted normalized coordinates ``(H', W', 2)`` of the pixel centres every ``step``.

        With ``step > 1`` the samples are the centres of ``step × step`` blocks, i.e. pixel
        ``(step·j + (step−1)/2, step·i + (step−1)/2)`` for row ``i``, column ``j``.
        """
        s = int(step)
        if s < 1:
            raise CameraModelError(f"step must be >= 1, got {step}")
        us = np.arange(self.width // s) * s + (s - 1) / 2.0
        vs = np.arange(self.height // s) * s + (s - 1) / 2.0
        uu, vv = np.meshgrid(us, vs)
        xy = self.normalize(np.stack([uu.ravel(), vv.ravel()], axis=1))[:, :2]
        return xy.reshape(vv.shape[0], vv.shape[1], 2)
