"""Message ↔ numpy conversion: stamps, IMU, DVL, borders, references, wrench, images, camera_info.

Each node converts its messages to numpy exactly once, at its edges, with these functions, and
hands plain arrays to the pure cores (``control/``, ``vision/``, ``sim/``). Messages taken as
serialized bytes (``raw=True`` subscriptions) are read by ``nodes.cdr``, with rclpy's
deserializer as the fallback. Unusable content raises :class:`MessageError`.

Conventions (``CONTRACT.md``): SI units; body frame B is FRD; the IMU orientation is that of B
with respect to NED (``R`` maps body to world coordinates, ``g_b = Rᵀ e3``); stamps are carried
as integer nanoseconds (``stamp_ns``); border points are normalized undistorted optical
coordinates ``(x, y, 1)``.

Only rclpy API present in ROS 2 Jazzy (rclpy 7.x) is used.
"""

from __future__ import annotations

import math
from array import array as _byte_array_of
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import (
    AccelStamped,
    Point32,
    PolygonStamped,
    TwistStamped,
    TwistWithCovarianceStamped,
    Vector3,
    Vector3Stamped,
    WrenchStamped,
)
from numpy.typing import ArrayLike, NDArray
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_msgs.msg import Header

from pipeline_servo.control.features import (
    DEFAULT_BORDERS_Z_TOL,
    BorderPoints,
    FeatureError,
    border_points_from_xyz,
)
from pipeline_servo.geometry import GeometryError, Mat3, Vec3, quat_to_R
from pipeline_servo.nodes import cdr


class MessageError(ValueError):
    """A message whose content cannot be used (wrong size, non-finite values, bad layout)."""


# ======================================================================== stamps
def stamp_to_ns(stamp: TimeMsg) -> int:
    """``builtin_interfaces/Time`` → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> TimeMsg:
    """Integer nanoseconds (≥ 0) → ``builtin_interfaces/Time``."""
    ns = int(ns)
    if ns < 0:
        raise MessageError(f"negative stamp {ns} ns")
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(stamp_ns: int, frame_id: str) -> Header:
    """A ``std_msgs/Header`` with the given stamp [ns] and frame."""
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


def _finite3(v: Vector3 | Point32 | Any, what: str) -> Vec3:
    a = np.array([v.x, v.y, v.z], dtype=float)
    if not np.isfinite(a).all():
        raise MessageError(f"{what} has non-finite components: {a}")
    return a


def _finite_seq3(v: Sequence[float], what: str) -> Vec3:
    a = np.array(v, dtype=float)
    if not np.isfinite(a).all():
        raise MessageError(f"{what} has non-finite components: {a}")
    return a


def header_stamp_ns(msg: Any) -> int:
    """Header stamp [ns] of a stamped message, or of its serialized bytes (``raw=True``)."""
    if isinstance(msg, bytes):
        try:
            return cdr.stamp_ns(msg)
        except cdr.CdrError as e:
            raise MessageError(f"serialized message: {e}") from e
    return stamp_to_ns(msg.header.stamp)


def _vectors_from_raw(raw: bytes, msg_type: type, n: int) -> tuple[int, tuple[float, ...]] | Any:
    """``cdr.vectors_fields`` of ``raw``, or the deserialized message when it is not plain CDR."""
    try:
        return cdr.vectors_fields(raw, n)
    except cdr.CdrError:
        try:
            return deserialize_message(raw, msg_type)
        except Exception as e:  # whatever the type support raises on garbage
            raise MessageError(f"cannot deserialize {msg_type.__name__}: {e}") from e


def _vector3(a: ArrayLike) -> Vector3:
    x, y, z = (float(c) for c in np.asarray(a, dtype=float).reshape(3))
    return Vector3(x=x, y=y, z=z)


# ======================================================================== IMU, DVL
@dataclass(frozen=True)
class ImuSample:
    """An IMU sample in numpy form.

    ``R`` body → world (NED) from the orientation quaternion; ``g_b = Rᵀ e3`` the gravity
    direction in B (used by Eqs. 14a and 24–25); ``Omega`` the gyro rate in B [rad/s].
    """

    stamp_ns: int
    R: Mat3
    g_b: Vec3
    Omega: Vec3


def imu_from_msg(msg: Imu | bytes) -> ImuSample:
    """``sensor_msgs/Imu`` → :class:`ImuSample`; :class:`MessageError` on unusable content.

    ``msg`` may also be the serialized message (a ``raw=True`` subscription, ``nodes.cdr``). An
    orientation covariance whose first element is −1 means "no orientation" (REP 145) and is
    refused, as is a zero or non-finite quaternion or gyro rate.
    """
    fields = None
    if isinstance(msg, bytes):
        try:
            fields = cdr.imu_fields(msg)
        except cdr.CdrError:  # not plain little-endian CDR: rclpy's deserializer
            try:
                msg = deserialize_message(msg, Imu)
            except Exception as e:  # whatever the type support raises on garbage
                raise MessageError(f"cannot deserialize Imu: {e}") from e
    if fields is None:
        o, w = msg.orientation, msg.angular_velocity
        fields = (stamp_to_ns(msg.header.stamp), (o.x, o.y, o.z, o.w),
                  msg.orientation_covariance[0], (w.x, w.y, w.z))
    stamp, quat, cov0, rate = fields
    if cov0 == -1.0:
        raise MessageError("IMU message carries no orientation (orientation_covariance[0] == -1)")
    try:
        R = quat_to_R(list(quat))
    except GeometryError as e:
        raise MessageError(f"IMU orientation: {e}") from e
    Omega = _finite_seq3(rate, "IMU angular_velocity")
    return ImuSample(stamp, R, R[2].copy(), Omega)  # Rᵀ e3 is the third row of R


def imu_msg(
    stamp_ns: int,
    frame_id: str,
    quat_xyzw: ArrayLike,
    Omega: ArrayLike,
    linear_acceleration: ArrayLike | None = None,
    orientation_var: float = 0.0,
    gyro_var: float = 0.0,
    accel_var: float = 0.0,
) -> Imu:
    """Build a ``sensor_msgs/Imu`` (orientation of B w.r.t. NED, gyro in B, diagonal variances).

    Without ``linear_acceleration`` its covariance[0] is −1 ("not provided", REP 145).
    """
    q = [float(c) for c in np.asarray(quat_xyzw, dtype=float).reshape(4)]
    m = Imu(header=make_header(stamp_ns, frame_id))
    m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = q
    m.angular_velocity = _vector3(Omega)
    m.orientation_covariance = _diag_cov(orientation_var)
    m.angular_velocity_covariance = _diag_cov(gyro_var)
    if linear_acceleration is None:
        cov = [0.0] * 9
        cov[0] = -1.0
        m.linear_acceleration_covariance = cov
    else:
        m.linear_acceleration = _vector3(linear_acceleration)
        m.linear_acceleration_covariance = _diag_cov(accel_var)
    return m


def _diag_cov(var: float, n: int = 3) -> list[float]:
    c = [0.0] * (n * n)
    for i in range(n):
        c[i * n + i] = float(var)
    return c


def dvl_from_msg(msg: TwistWithCovarianceStamped) -> tuple[int, Vec3]:
    """``/dvl/twist`` → ``(stamp_ns, V)``, V = velocity of B over ground, in B [m/s]."""
    V = _finite3(msg.twist.twist.linear, "DVL linear velocity")
    return stamp_to_ns(msg.header.stamp), V


def dvl_msg(stamp_ns: int, frame_id: str, V: ArrayLike, var: float = 0.0) -> (
        TwistWithCovarianceStamped):
    """Build ``/dvl/twist``: linear = V in B; angular unknown (its covariance diagonal −1)."""
    m = TwistWithCovarianceStamped(header=make_header(stamp_ns, frame_id))
    m.twist.twist.linear = _vector3(V)
    cov = [0.0] * 36
    for i in range(3):
        cov[i * 6 + i] = float(var)
        cov[(i + 3) * 6 + (i + 3)] = -1.0
    m.twist.covariance = cov
    return m


# ======================================================================== borders
def borders_from_polygon(msg: PolygonStamped, z_tol: float = DEFAULT_BORDERS_Z_TOL
                         ) -> BorderPoints | None:
    """``/pipeline/borders`` → (2, 2, 3) border points, or ``None`` for an empty polygon.

    The contract's checks are :func:`~pipeline_servo.control.features.border_points_from_xyz`'s
    (0 or 4 finite points with ``z = 1`` within ``z_tol``); anything else raises
    :class:`MessageError`.
    """
    try:
        return border_points_from_xyz([(p.x, p.y, p.z) for p in msg.polygon.points], z_tol)
    except FeatureError as e:
        raise MessageError(str(e)) from None


def polygon_from_borders(header: Header, borders: ArrayLike | None) -> PolygonStamped:
    """(2, 2, 3) border points (or ``None`` = no pipeline) → ``PolygonStamped`` with ``header``."""
    m = PolygonStamped(header=header)
    if borders is None:
        return m
    a = np.asarray(borders, dtype=float)
    if a.shape != (2, 2, 3) or not np.isfinite(a).all():
        raise MessageError(f"borders must be finite with shape (2, 2, 3), got {a.shape}")
    m.polygon.points = [
        Point32(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in a.reshape(4, 3)
    ]
    return m


# ======================================================================== references, wrench
def twist_stamped_msg(stamp_ns: int, frame_id: str, linear: ArrayLike, angular: ArrayLike) -> (
        TwistStamped):
    """``/servo/velocity_ref``: linear = V_r, angular = Ω_r, in B."""
    m = TwistStamped(header=make_header(stamp_ns, frame_id))
    m.twist.linear = _vector3(linear)
    m.twist.angular = _vector3(angular)
    return m


def accel_stamped_msg(stamp_ns: int, frame_id: str, linear: ArrayLike, angular: ArrayLike) -> (
        AccelStamped):
    """``/servo/accel_ref``: linear = dV_r/dt, angular = dΩ_r/dt, in B."""
    m = AccelStamped(header=make_header(stamp_ns, frame_id))
    m.accel.linear = _vector3(linear)
    m.accel.angular = _vector3(angular)
    return m


def wrench_msg(stamp_ns: int, frame_id: str, force: ArrayLike, torque: ArrayLike) -> (
        WrenchStamped):
    """``/control/wrench``: force = F_c, torque = Γ_c, in B at the centre of buoyancy."""
    m = WrenchStamped(header=make_header(stamp_ns, frame_id))
    m.wrench.force = _vector3(force)
    m.wrench.torque = _vector3(torque)
    return m


def vector3_stamped_msg(stamp_ns: int, frame_id: str, v: ArrayLike) -> Vector3Stamped:
    """``geometry_msgs/Vector3Stamped`` (``/servo/U``, ``/servo/q``, ``/servo/delta1``)."""
    return Vector3Stamped(header=make_header(stamp_ns, frame_id), vector=_vector3(v))


_VECTOR_LAYOUT: dict[type, tuple[str | None, tuple[str, ...]]] = {
    TwistStamped: ("twist", ("linear", "angular")),
    AccelStamped: ("accel", ("linear", "angular")),
    WrenchStamped: ("wrench", ("force", "torque")),
    Vector3Stamped: (None, ("vector",)),
}


def stamped_vectors(msg: Any, msg_type: type) -> tuple[int, NDArray[np.float64]]:
    """``(stamp_ns, components)`` of a stamped message of 3-vectors, not checked for finiteness.

    ``msg_type`` is ``TwistStamped``, ``AccelStamped``, ``WrenchStamped`` (6 components, in
    message order) or ``Vector3Stamped`` (3); ``msg`` the message or its serialized bytes.
    """
    field, names = _VECTOR_LAYOUT[msg_type]
    if isinstance(msg, bytes):
        got = _vectors_from_raw(msg, msg_type, len(names))
        if isinstance(got, tuple):
            return got[0], np.array(got[1], dtype=float)
        msg = got
    body = msg if field is None else getattr(msg, field)
    vals = []
    for n in names:
        v = getattr(body, n)
        vals += [v.x, v.y, v.z]
    return stamp_to_ns(msg.header.stamp), np.array(vals, dtype=float)


def _two_vectors(msg: Any, msg_type: type, what: str) -> tuple[int, Vec3, Vec3]:
    names = _VECTOR_LAYOUT[msg_type][1]
    t, v = stamped_vectors(msg, msg_type)
    if not np.isfinite(v).all():
        bad = names[0] if not np.isfinite(v[0:3]).all() else names[1]
        part = v[0:3] if bad == names[0] else v[3:6]
        raise MessageError(f"{what} {bad} has non-finite components: {part}")
    return t, v[0:3], v[3:6]


def twist_from_msg(msg: TwistStamped | bytes) -> tuple[int, Vec3, Vec3]:
    """``TwistStamped`` (or its serialized bytes) → ``(stamp_ns, linear, angular)``.

    :class:`MessageError` if non-finite (or not deserializable).
    """
    return _two_vectors(msg, TwistStamped, "twist")


def accel_from_msg(msg: AccelStamped | bytes) -> tuple[int, Vec3, Vec3]:
    """``AccelStamped`` (or its serialized bytes) → ``(stamp_ns, linear, angular)``.

    :class:`MessageError` if non-finite (or not deserializable).
    """
    return _two_vectors(msg, AccelStamped, "accel")


def wrench_from_msg(msg: WrenchStamped | bytes) -> tuple[int, Vec3, Vec3]:
    """``WrenchStamped`` (or its serialized bytes) → ``(stamp_ns, F, Γ)``.

    :class:`MessageError` if non-finite (or not deserializable).
    """
    return _two_vectors(msg, WrenchStamped, "wrench")


# ======================================================================== images
def image_from_msg(msg: Image) -> NDArray[np.uint8]:
    """``sensor_msgs/Image`` → numpy (mono8: (H, W); bgr8/rgb8: (H, W, 3) in BGR order).

    The buffer is checked against ``height·step`` by ``vision.image_codec.decode_image``; its
    ``ImageFormatError`` is re-raised as :class:`MessageError`.
    """
    from pipeline_servo.vision.image_codec import ImageFormatError, decode_image

    try:
        return decode_image(
            msg.encoding, msg.height, msg.width, msg.step, memoryview(msg.data), msg.is_bigendian
        )
    except ImageFormatError as e:
        raise MessageError(f"image: {e}") from e


def image_msg(array: NDArray[np.uint8], header: Header, encoding: str = "bgr8") -> Image:
    """Image array → ``sensor_msgs/Image`` with ``header`` (package codec, no cv_bridge)."""
    from pipeline_servo.vision.image_codec import encode_image

    height, width, step, data = encode_image(array, encoding)
    return Image(
        header=header, height=int(height), width=int(width), encoding=encoding,
        is_bigendian=0, step=int(step), data=_byte_array_of("B", data),
    )


def image_from_compressed_msg(msg: CompressedImage) -> NDArray[np.uint8]:
    """``sensor_msgs/CompressedImage`` (jpeg/png) → numpy (BGR or mono)."""
    from pipeline_servo.vision.image_codec import ImageFormatError, decode_compressed

    try:
        return decode_compressed(msg.format, memoryview(msg.data))
    except ImageFormatError as e:
        raise MessageError(f"compressed image: {e}") from e


def compressed_image_msg(
    array: NDArray[np.uint8], header: Header, fmt: str = "jpeg", quality: int = 90
) -> CompressedImage:
    """Image array → ``sensor_msgs/CompressedImage``."""
    from pipeline_servo.vision.image_codec import encode_compressed

    format_string, data = encode_compressed(array, fmt, quality)
    return CompressedImage(header=header, format=format_string, data=_byte_array_of("B", data))


@dataclass(frozen=True)
class CameraInfoFields:
    """The part of ``sensor_msgs/CameraInfo`` the detector needs (plumb_bob intrinsics)."""

    stamp_ns: int
    frame_id: str
    width: int
    height: int
    K: tuple[float, ...]
    D: tuple[float, ...]
    distortion_model: str


def camera_info_fields(msg: CameraInfo) -> CameraInfoFields:
    """``sensor_msgs/CameraInfo`` → :class:`CameraInfoFields`; checks size and K."""
    K = tuple(float(k) for k in msg.k)
    if msg.width <= 0 or msg.height <= 0:
        raise MessageError(f"camera_info has no image size ({msg.width}×{msg.height})")
    if len(K) != 9 or not all(math.isfinite(k) for k in K) or K[0] <= 0.0 or K[4] <= 0.0:
        raise MessageError(f"camera_info K is not a valid camera matrix: {K}")
    D = tuple(float(d) for d in msg.d)
    if not all(math.isfinite(d) for d in D):
        raise MessageError(f"camera_info D has non-finite entries: {D}")
    model = msg.distortion_model or "plumb_bob"  # the camera model checks it is supported
    return CameraInfoFields(
        stamp_to_ns(msg.header.stamp), msg.header.frame_id, int(msg.width), int(msg.height),
        K, D, model,
    )


def camera_info_msg(
    header: Header,
    width: int,
    height: int,
    K: Sequence[float],
    D: Sequence[float],
    distortion_model: str = "plumb_bob",
) -> CameraInfo:
    """Build a ``sensor_msgs/CameraInfo`` (R = I, P = [K | 0]) for a monocular camera."""
    k = [float(v) for v in K]
    if len(k) != 9:
        raise MessageError(f"K must have 9 numbers, got {len(k)}")
    p = [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0]
    return CameraInfo(
        header=header, width=int(width), height=int(height), distortion_model=distortion_model,
        d=[float(v) for v in D], k=k, r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], p=p,
    )
