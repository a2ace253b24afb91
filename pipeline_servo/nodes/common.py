"""Shared plumbing of the ROS 2 nodes: message ↔ numpy conversion, parameters, QoS, diagnostics.

Everything ROS-specific the nodes have in common lives here, so that each node converts its
messages to numpy exactly once, at its edges, and hands plain arrays to the pure cores
(``control/``, ``vision/``, ``sim/``).

Conventions (``CONTRACT.md``): SI units; body frame B is FRD; the IMU orientation is that of B
with respect to NED (``R`` maps body to world coordinates, ``g_b = Rᵀ e3``); stamps are carried
as integer nanoseconds (``stamp_ns``); border points are normalized undistorted optical
coordinates ``(x, y, 1)``.

Only rclpy API present in ROS 2 Jazzy (rclpy 7.x) is used.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from array import array as _byte_array_of
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import rclpy
import rclpy.exceptions
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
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
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerGuardCondition, SignalHandlerOptions
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu
from std_msgs.msg import Header

from pipeline_servo.geometry import GeometryError, Mat3, Vec3, quat_to_R
from pipeline_servo.nodes import cdr
from pipeline_servo.tools.run_summary import OUTPUTS_CLOSED

BorderArray = NDArray[np.float64]
"""Shape (2, 2, 3): ``[border i][point j] = y_i^j`` (normalized optical, z = 1)."""


class MessageError(ValueError):
    """A message whose content cannot be used (wrong size, non-finite values, bad layout)."""


class ParameterSpecError(ValueError):
    """A parameter value outside its documented domain (wrong length, range, choice)."""


# ======================================================================== QoS
SENSOR_QOS: QoSProfile = qos_profile_sensor_data
"""Camera, IMU and DVL: best effort, keep last 5, volatile (``rclpy.qos_profile_sensor_data``).

A best-effort subscriber matches both best-effort and reliable publishers.
"""

RELIABLE_SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Sensor streams when every sample matters (lockstep simulation): reliable, keep last 10."""

COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""References, wrench and borders: reliable, keep last 10, volatile."""

LATCHED_COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
""":data:`COMMAND_QOS` with transient-local durability: a reader that matches a writer late
still gets the writer's last 10 messages (both ends must be transient-local)."""


def command_qos(durability: str) -> QoSProfile:
    """QoS of borders, references and wrench for the parameter ``command_durability``."""
    if durability == "volatile":
        return COMMAND_QOS
    if durability == "transient_local":
        return LATCHED_COMMAND_QOS
    raise ParameterSpecError(
        f"command_durability must be 'volatile' or 'transient_local', got {durability!r}")


def sensor_qos(mode: str) -> QoSProfile:
    """QoS of the sensor topics for the node parameter ``sensor_qos`` (best_effort|reliable)."""
    if mode == "best_effort":
        return SENSOR_QOS
    if mode == "reliable":
        return RELIABLE_SENSOR_QOS
    raise ParameterSpecError(f"sensor_qos must be 'best_effort' or 'reliable', got {mode!r}")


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
def borders_from_polygon(msg: PolygonStamped, z_tol: float = 1e-3) -> BorderArray | None:
    """``/pipeline/borders`` → (2, 2, 3) border points, or ``None`` for an empty polygon.

    The contract allows exactly 0 points (no pipeline) or 4 points (border 1: points 0, 1;
    border 2: points 2, 3), finite, with ``z = 1`` (within ``z_tol``; the points are float32).
    Anything else raises :class:`MessageError`.
    """
    pts = msg.polygon.points
    if len(pts) == 0:
        return None
    if len(pts) != 4:
        raise MessageError(f"borders polygon must have 0 or 4 points, got {len(pts)}")
    a = np.array([[p.x, p.y, p.z] for p in pts], dtype=float)
    if not np.isfinite(a).all():
        raise MessageError("borders polygon has non-finite coordinates")
    if np.max(np.abs(a[:, 2] - 1.0)) > z_tol:
        raise MessageError(f"borders polygon points must have z = 1, got z = {a[:, 2]}")
    a[:, 2] = 1.0
    return a.reshape(2, 2, 3)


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


# ======================================================================== parameters
@dataclass(frozen=True)
class ParamSpec:
    """One declared node parameter.

    ``default`` fixes the type (bool, int, float, str, list of float). ``range`` = (low, high)
    applies to a number or to every element of a list; ``length`` is the required list length;
    ``choices`` the allowed strings. ``read_only`` parameters can only be set at start-up
    (overrides or a params file).
    """

    name: str
    default: Any
    description: str
    range: tuple[float, float] | None = None
    read_only: bool = False
    length: int | None = None
    choices: tuple[str, ...] | None = None

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` (description, constraints text, range, read-only)."""
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        constraints = []
        if self.range is not None:
            lo, hi = self.range
            constraints.append(f"each value in [{lo}, {hi}]")
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            elif isinstance(self.default, float):
                d.floating_point_range = [
                    FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)
                ]
        if self.length is not None:
            constraints.append(f"exactly {self.length} values")
        if self.choices is not None:
            constraints.append("one of " + ", ".join(self.choices))
        d.additional_constraints = "; ".join(constraints)
        return d

    def check(self, value: Any) -> str | None:
        """``None`` if ``value`` is acceptable, else the reason it is refused."""
        if self.choices is not None and value not in self.choices:
            return f"{self.name} must be one of {list(self.choices)}, got {value!r}"
        if isinstance(self.default, (list, tuple)):
            vals = list(value)
            if self.length is not None and len(vals) != self.length:
                return f"{self.name} must have {self.length} values, got {len(vals)}"
        elif isinstance(self.default, (int, float)) and not isinstance(self.default, bool):
            vals = [value]
        else:
            return None
        for v in vals:
            if not math.isfinite(float(v)):
                return f"{self.name} must be finite, got {value!r}"
            if self.range is not None and not (self.range[0] <= float(v) <= self.range[1]):
                return f"{self.name} must lie in [{self.range[0]}, {self.range[1]}], got {value!r}"
        return None


COMMAND_DURABILITY_SPEC = ParamSpec(
    "command_durability", "volatile",
    "durability of borders, references and wrench: volatile (matches every publisher and "
    "subscriber) or transient_local (a subscription that matches late still gets the last 10 "
    "messages; it then needs transient_local publishers: the lockstep scenarios, where a first "
    "message lost to a late DDS match would change the run)",
    read_only=True, choices=("volatile", "transient_local"))
"""The parameter of :func:`command_qos`, declared by the detector, the outer and the inner loop."""

OPENCV_THREADS_SPEC = ParamSpec(
    "opencv_threads", 1,
    "threads of OpenCV's parallel loops in this process (cv2.setNumThreads at start). 1 "
    "(default): the images here are small, and on a small computer a thread pool per process "
    "costs more CPU than it saves (in a lockstep run on 2 cores the detector used 15 % less CPU "
    "with 1 than with OpenCV's default of one per core)",
    (1, 64), read_only=True)
"""The parameter of :func:`set_opencv_threads`, declared by the detector and the simulator."""


def declare_parameters(
    node: Node,
    specs: Iterable[ParamSpec],
    validate: Callable[[dict[str, Any]], str | None] | None = None,
    on_change: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Declare ``specs`` on ``node`` and refuse invalid values, at start-up and at run time.

    A set-parameters callback is installed *before* the declaration, so an invalid override or
    params-file value makes the declaration raise (``InvalidParameterValueException``, with the
    reason) instead of starting a node with it. At run time an invalid ``set_parameters`` is
    refused with ``SetParametersResult(successful=False, reason=...)``. ``validate`` checks the
    whole candidate set (cross-parameter consistency, e.g. a positive-definite model) and returns
    a reason or ``None``; ``on_change`` receives the accepted full set after a run-time change.

    Returns the declared values by name (lists as Python lists).
    """
    specs = list(specs)
    by_name = {s.name: s for s in specs}
    current: dict[str, Any] = {s.name: _plain(s.default) for s in specs}
    declared: set[str] = set()

    def on_set(params: list[Parameter]) -> SetParametersResult:
        candidate = dict(current)
        mine = [p for p in params if p.name in by_name]
        for p in mine:
            reason = by_name[p.name].check(p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
            candidate[p.name] = _plain(p.value)
        complete = len(declared) == len(specs)  # declaration happens one parameter at a time
        if validate is not None and mine and complete:
            reason = validate(candidate)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        current.update({p.name: candidate[p.name] for p in mine})
        if on_change is not None and mine and complete:
            on_change(dict(current))
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    for s in specs:
        node.declare_parameter(s.name, _param_default(s.default), s.descriptor())
        declared.add(s.name)
        current[s.name] = _plain(node.get_parameter(s.name).value)
    if validate is not None:
        reason = validate(dict(current))
        if reason is not None:
            raise ParameterSpecError(reason)
    return dict(current)


def _param_default(v: Any) -> Any:
    if isinstance(v, tuple):
        return [float(x) for x in v]
    if isinstance(v, list):
        return [float(x) for x in v]
    return v


def _plain(v: Any) -> Any:
    if isinstance(v, (list, tuple, np.ndarray)) or type(v).__name__ == "array":
        return [float(x) for x in v]
    return v


# ======================================================================== diagnostics
class RateMeter:
    """Arrival rate [Hz] over a sliding window and age [s] of the last arrival (node clock)."""

    def __init__(self, window: int = 50) -> None:
        self._t: deque[float] = deque(maxlen=window)
        self.count = 0

    def tick(self, now_s: float) -> None:
        """Record one arrival at ``now_s`` [s]."""
        self._t.append(now_s)
        self.count += 1

    def rate(self) -> float:
        """Mean arrival rate over the window [Hz] (0 with fewer than two arrivals)."""
        if len(self._t) < 2 or self._t[-1] <= self._t[0]:
            return 0.0
        return (len(self._t) - 1) / (self._t[-1] - self._t[0])

    def age(self, now_s: float) -> float:
        """Time since the last arrival [s] (``inf`` before the first)."""
        return now_s - self._t[-1] if self._t else math.inf


class Diagnostics:
    """One ``diagnostic_msgs/DiagnosticStatus`` per node on ``/diagnostics`` (default 1 Hz).

    Inputs register with :meth:`tick` (rate and staleness are reported); counters and values
    (mode, confidence, ...) with :meth:`set`; the level and message with :meth:`status`.
    The timer uses the node's clock, so under ``use_sim_time`` it follows sim time.
    """

    def __init__(self, node: Node, period_s: float = 1.0, stale_after_s: float = 1.0) -> None:
        self._node = node
        self._rates: dict[str, RateMeter] = {}
        self._values: dict[str, Any] = {}
        self._level = DiagnosticStatus.OK
        self._message = "starting"
        self._stale_after_s = stale_after_s
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._timer = node.create_timer(period_s, self.publish)

    def _now_s(self) -> float:
        return self._node.get_clock().now().nanoseconds * 1e-9

    def tick(self, name: str, now_ns: int | None = None) -> None:
        """Record one arrival on input ``name``.

        ``now_ns``: the node clock's reading [ns] (read here when ``None``; a caller that reads
        the clock anyway passes its reading).
        """
        meter = self._rates.get(name)
        if meter is None:
            meter = self._rates[name] = RateMeter()
        meter.tick(self._now_s() if now_ns is None else now_ns * 1e-9)

    def set(self, key: str, value: Any) -> None:
        """Report ``key = value`` (converted with ``str`` when the array is built).

        A :class:`Lazy` value is evaluated only then (once per period, not per message).
        """
        self._values[key] = value

    def status(self, level: bytes, message: str) -> None:
        """Set the level (``DiagnosticStatus.OK|WARN|ERROR|STALE``) and summary message."""
        self._level = level
        self._message = message

    def build(self) -> DiagnosticArray:
        """The current ``DiagnosticArray`` (used by the timer; also handy in tests)."""
        now = self._now_s()
        values = []
        for name, meter in sorted(self._rates.items()):
            age = meter.age(now)
            values.append(KeyValue(key=f"{name}.rate_hz", value=f"{meter.rate():.3f}"))
            values.append(KeyValue(key=f"{name}.age_s", value=f"{age:.3f}"))
            values.append(KeyValue(key=f"{name}.count", value=str(meter.count)))
        for k, v in sorted(self._values.items()):
            values.append(KeyValue(key=k, value=str(v)))
        st = DiagnosticStatus(
            level=self._level, name=f"{self._node.get_name()}",
            message=self._message, hardware_id=self._node.get_fully_qualified_name(),
            values=values,
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self._node.get_clock().now().to_msg()
        return arr

    def publish(self) -> None:
        """Publish :meth:`build` on ``/diagnostics``."""
        self._pub.publish(self.build())


class Lazy:
    """A diagnostics value computed when the diagnostics are built: ``str(Lazy(f)) == str(f())``.

    For values that cost something to compute (a median over a window, a formatted vector) and
    change at every message, while ``/diagnostics`` goes out once a second.
    """

    __slots__ = ("_f",)

    def __init__(self, f: Callable[[], Any]) -> None:
        self._f = f

    def __str__(self) -> str:
        return str(self._f())


class Counters:
    """Named event counters (dropped or refused messages...), mirrored into diagnostics."""

    def __init__(self, diagnostics: Diagnostics | None = None) -> None:
        self._c: dict[str, int] = {}
        self._diag = diagnostics

    def inc(self, name: str, n: int = 1) -> int:
        """Add ``n`` to counter ``name``; returns its new value."""
        self._c[name] = self._c.get(name, 0) + n
        if self._diag is not None:
            self._diag.set(f"count.{name}", self._c[name])
        return self._c[name]

    def __getitem__(self, name: str) -> int:
        return self._c.get(name, 0)

    def as_dict(self) -> dict[str, int]:
        """A copy of all counters."""
        return dict(self._c)


# ======================================================================== tick grid
class TickGrid:
    """Control ticks on the absolute grid ``t_n = round(n · 10⁹ / rate_hz)`` ns.

    A tick happens on the first sample stamped ``≥ t_n`` (each grid time at most once; a gap
    skips the missed ones). The grid is anchored at stamp 0, not at the first sample, so a
    simulator that schedules its control ticks the same way (integer nanoseconds from 0) and
    this loop agree on which IMU samples are ticks whatever sample the node saw first.
    """

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self._n: int | None = None

    def nominal_ns(self, n: int) -> int:
        """Grid time ``t_n`` [ns]."""
        return round(n * 1_000_000_000 / self.rate_hz)

    def _first_at_or_after(self, t_ns: int) -> int:
        n = max(0, int(t_ns * self.rate_hz // 1_000_000_000) - 1)
        while self.nominal_ns(n) < t_ns:
            n += 1
        return n

    def due(self, t_ns: int) -> bool:
        """True (and the grid advances) when a sample stamped ``t_ns`` is a tick."""
        if self._n is None:
            self._n = self._first_at_or_after(t_ns)
        if t_ns < self.nominal_ns(self._n):
            return False
        self._n = self._first_at_or_after(t_ns + 1)
        return True


def set_opencv_threads(n: int) -> None:
    """``cv2.setNumThreads(n)`` (process-wide), for the parameter ``opencv_threads``."""
    import cv2

    cv2.setNumThreads(int(n))


# ======================================================================== stop signals
class _StopSignals:
    """SIGINT and SIGTERM handled by this process instead of rclpy's signal handler.

    rclpy's handler shuts every context down from its own thread, while the main thread may be
    inside a wait, a take or a publish on that context: a race that ends in a SIGSEGV now and
    then (seen in ``sim_loop.sh`` runs, before the node had closed its outputs). Here a signal
    only records its number (Python-level handlers) and, through the interpreter's wake-up file
    descriptor, makes a daemon thread trigger the guard conditions of the
    pumps (:class:`MessagePump`), so that a wait returns; the main thread raises
    ``KeyboardInterrupt`` at that point (:meth:`MessagePump.pump`) and then closes its outputs
    and shuts the middleware down itself, in order.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.installed = False
        self._lock = threading.Lock()
        self._guards: list[Any] = []
        self._sockets: tuple[Any, Any] | None = None  # the wake-up pair, open for life

    def install(self) -> None:
        """Handle SIGINT/SIGTERM as described above; from the main thread, before ``rclpy.init``."""
        if self.installed:
            return
        import socket

        r, w = socket.socketpair()
        w.setblocking(False)
        self._sockets = (r, w)
        signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)
        threading.Thread(target=self._wake, args=(r,), name="stop-signals", daemon=True).start()
        self.installed = True

    def _handler(self, signum: int, frame: object) -> None:
        self._record(signum)

    def _record(self, signum: int) -> None:
        with self._lock:
            if self.signum is None:
                self.signum = signum
            for gc in self._guards:
                gc.trigger()

    def _wake(self, r: Any) -> None:
        while True:
            data = r.recv(64)
            if not data:
                return
            for signum in data:
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self._record(signum)

    def register(self, gc: Any) -> None:
        with self._lock:
            self._guards.append(gc)
            if self.signum is not None:
                gc.trigger()

    def unregister(self, gc: Any) -> None:
        with self._lock:
            if gc in self._guards:
                self._guards.remove(gc)


STOP_SIGNALS = _StopSignals()
"""The process's SIGINT/SIGTERM state (:func:`init_without_signal_handlers` installs it)."""


def init_without_signal_handlers(args: list[str]) -> None:
    """``rclpy.init`` with SIGINT/SIGTERM taken by :data:`STOP_SIGNALS`, not by rclpy's handler.

    ``KeyboardInterrupt`` then comes from :meth:`MessagePump.pump` (see :class:`_StopSignals`).
    """
    STOP_SIGNALS.install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


def raise_if_stop_requested() -> None:
    """``KeyboardInterrupt`` once SIGINT or SIGTERM has come (:data:`STOP_SIGNALS`)."""
    if STOP_SIGNALS.signum is not None:
        raise KeyboardInterrupt


# ======================================================================== event loop
def take_waiting(sub: Any) -> int:
    """Run ``sub``'s callback on every message it has received but not taken yet; how many.

    ``take_message`` is the call ``rclpy.wait_for_message`` and rclpy's executor use. A node
    calls this to see, before it computes a tick, messages that arrived while its event loop
    was past their subscription (see the *Timing* notes of ``inner_loop`` and ``outer_loop``).
    """
    handle, msg_type, raw, cb = sub.handle, sub.msg_type, sub.raw, sub.callback
    n = 0
    while True:
        info = handle.take_message(msg_type, raw)
        if info is None:
            return n
        cb(info[0])
        n += 1


class MessagePump:
    """Single-threaded event loop of one node, a cheap stand-in for ``SingleThreadedExecutor``.

    ``SingleThreadedExecutor.spin_once`` rebuilds a wait set from every entity of the node at
    each call and runs *one* callback per call (≈ 0.5 ms of Python per callback on a small
    machine, which dominates a lockstep simulation: 100 Hz IMU and ``/clock``, 50 Hz control).
    This loop keeps one wait set and, at each wake-up, runs every ready callback:

    1. all messages already received on the subscriptions the wait reported ready,
       subscription by subscription in creation order (``take_message``, the call
       ``rclpy.wait_for_message`` uses), so the ``/clock`` of the time source is applied before
       the timers are looked at;
    2. every ready timer (``timers=True``): ``call_timer`` then its callback — timers of the
       node clock follow ``/clock`` under ``use_sim_time`` exactly as with the executor;
    3. every pending request of the services the wait reported ready (``services=True``), e.g.
       the parameter services (``get``/``set``/``list``/``describe_parameters``): callback,
       then the response.

    Only what the wait reported is looked at (``get_ready_entities``, as rclpy's executor
    does): polling every subscription and the node's six parameter services after each
    wake-up cost more than the callbacks of a lockstep tick.

    Quiet subscriptions: the subscriptions in the node's ``quiet_subscriptions`` set (an
    attribute the node may define and change at any time) are left out of the wait: their
    messages do not wake the loop and the pump does not take them; the node takes them itself
    (:func:`take_waiting`) when it needs them — the inner loop's references, which it needs only
    at its next IMU tick. A node that uses it must also drain them at a bounded period (a
    watchdog timer), so that none is lost to the subscription's history depth. (rclpy's executor,
    the fallback of :func:`run_node`, ignores the set and takes them as they come.)

    The SIGINT/SIGTERM guard condition wakes it up; :meth:`spin` returns when the context is
    shut down. Not covered (unused by these nodes): clients, waitables (QoS event handlers:
    their default callbacks only log), callback groups, coroutines.
    """

    def __init__(self, node: Node, *, timers: bool = True, services: bool = True) -> None:
        self._node = node
        self._use_timers = timers
        self._use_services = services
        # woken by rclpy's signal handler when it is installed, else by STOP_SIGNALS
        self._sigint = SignalHandlerGuardCondition(context=node.context)
        STOP_SIGNALS.register(self._sigint)
        self._ws: Any = None
        self._subset_ws: dict[tuple[int, ...], Any] = {}
        self._sizes: tuple[int, int, int] | None = None
        self._subs: list[Any] = []
        self._timers: list[Any] = []
        self._services: list[Any] = []
        self.taken = 0
        """Callbacks run so far (messages, timers and service requests)."""
        self.wakeups = 0
        """Waits made (the loop's wake-ups; a wait returns at once when something is ready)."""
        self.refresh()

    def refresh(self) -> None:
        """Pick up entities created after the pump was built (call it after creating them)."""
        node = self._node
        self._subs = list(node.subscriptions)
        self._timers = list(node.timers) if self._use_timers else []
        self._services = list(node.services) if self._use_services else []
        self._sub_ptrs = [(sub.handle.pointer, sub) for sub in self._subs]
        self._srv_ptrs = [(srv.handle.pointer, srv) for srv in self._services]
        sizes = (len(self._subs), len(self._timers), len(self._services))
        if sizes != self._sizes:
            self._ws = _rclpy.WaitSet(sizes[0], 1, sizes[1], 0, sizes[2], 0,
                                      node.context.handle)
            self._sizes = sizes

    def _run_timers(self) -> int:
        n = 0
        for tmr in self._timers:
            if tmr.handle.is_timer_ready():
                tmr.handle.call_timer()
                tmr.callback()
                n += 1
        return n

    @staticmethod
    def _serve(srv: Any) -> int:
        n = 0
        while True:
            request, header = srv.handle.service_take_request(srv.srv_type.Request)
            if header is None:
                return n
            srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
            n += 1

    def take_all(self) -> int:
        """Run the callbacks of all messages, timers and requests ready now; how many ran."""
        n = 0
        for sub in self._subs:
            n += take_waiting(sub)
        n += self._run_timers()
        for srv in self._services:
            n += self._serve(srv)
        self.taken += n
        return n

    def _take_ready(self, ws: Any) -> int:
        """Like :meth:`take_all`, for the subscriptions and services ``ws`` reported ready.

        Subscriptions and services are level-triggered in ``rcl_wait`` (ready while they hold
        data), so one that is not in the ready list has nothing to take; timers are few and
        polled (a ``/clock`` message taken in this pass can make one due).
        """
        n = 0
        ready = ws.get_ready_entities("subscription")
        if ready:
            for ptr, sub in self._sub_ptrs:
                if ptr in ready:
                    n += take_waiting(sub)
        n += self._run_timers()
        if self._srv_ptrs:
            ready = ws.get_ready_entities("service")
            if ready:
                for ptr, srv in self._srv_ptrs:
                    if ptr in ready:
                        n += self._serve(srv)
        self.taken += n
        return n

    def pump(self, timeout_s: float | None, wake_on: Sequence[Any] | None = None) -> int:
        """Run what is ready, else wait up to ``timeout_s`` and run what became ready.

        ``timeout_s`` is wall time [s]; ``None`` waits until something happens. ``wake_on``
        (subscriptions of the node) restricts what ends the wait: messages on the other
        subscriptions stay queued (no wake-up, no context switch) and are taken with the rest
        after the wait. Returns the number of callbacks run. Raises ``KeyboardInterrupt`` once
        SIGINT or SIGTERM has come (:data:`STOP_SIGNALS`), before and after the wait.
        """
        raise_if_stop_requested()
        if not self._node.context.ok():
            return 0
        timeout_ns = -1 if timeout_s is None else max(0, int(timeout_s * 1e9))
        if wake_on is not None:
            n = self.take_all()
            if n or timeout_ns == 0:
                return n
            key = tuple(id(sub) for sub in wake_on)
            ws = self._subset_ws.get(key)
            if ws is None:
                ws = _rclpy.WaitSet(len(wake_on), 1, 0, 0, 0, 0, self._node.context.handle)
                self._subset_ws[key] = ws
            ws.clear_entities()
            for sub in wake_on:
                ws.add_subscription(sub.handle)
            ws.add_guard_condition(self._sigint.handle)
            ws.wait(timeout_ns)
            self.wakeups += 1
            raise_if_stop_requested()
            return self.take_all()
        # the whole node: one wait (it returns at once when something is ready already), then
        # the callbacks of what it reported ready
        ws = self._ws
        ws.clear_entities()
        quiet = getattr(self._node, "quiet_subscriptions", None)
        for sub in self._subs:
            if not quiet or sub not in quiet:
                ws.add_subscription(sub.handle)
        for tmr in self._timers:
            ws.add_timer(tmr.handle)
        for srv in self._services:
            ws.add_service(srv.handle)
        ws.add_guard_condition(self._sigint.handle)
        ws.wait(timeout_ns)
        self.wakeups += 1
        raise_if_stop_requested()
        return self._take_ready(ws)

    def spin(self) -> None:
        """Run callbacks until the context is shut down (SIGINT, SIGTERM, ``rclpy.shutdown``)."""
        while self._node.context.ok():
            self.pump(None)

    def destroy(self) -> None:
        """Release the wait sets and the SIGINT guard condition (before the node is destroyed).

        The wait sets hold the rcl handles of the node's entities; they are emptied and destroyed
        here, while the node and the context still exist, not left to the garbage collector
        after ``rclpy.shutdown``.
        """
        for ws in [self._ws, *self._subset_ws.values()]:
            if ws is not None:
                ws.clear_entities()
                ws.destroy_when_not_in_use()
        self._ws = None
        self._subset_ws = {}
        STOP_SIGNALS.unregister(self._sigint)
        self._sigint.destroy()


# ======================================================================== main helper
TEARDOWN_TIMEOUT_S = 3.0
"""Longest wall time the middleware teardown (``destroy_node``, ``rclpy`` shutdown) may take
before the process exits without it (:func:`teardown_guard`); below the 5 s ``sim_loop.sh``
grants a node after SIGINT."""


@contextmanager
def teardown_guard(name: str, exit_status: Callable[[], int],
                   timeout_s: float = TEARDOWN_TIMEOUT_S) -> Iterator[None]:
    """Watchdog over the middleware teardown of a node whose outputs are complete.

    Rarely, rclpy/Fast DDS's shutdown hangs (or crashes; that cannot be guarded). If the block has
    not finished after ``timeout_s`` of wall time, the process says so on stderr and exits at
    once with ``exit_status()`` (``os._exit``: the outputs were closed before, see
    ``tools.run_summary.OUTPUTS_CLOSED``).
    """
    def expired() -> None:
        print(f"{name}: middleware teardown did not finish in {timeout_s} s: exiting without it",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(exit_status())

    timer = threading.Timer(timeout_s, expired)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


SPIN_ENV = "PIPELINE_SERVO_SPIN"
"""Environment variable choosing the loop of :func:`run_node`: ``pump`` (default,
:class:`MessagePump`) or ``executor`` (rclpy's ``SingleThreadedExecutor``, public API only — the
fallback should a future rclpy change the wait-set calls the pump makes)."""


def run_node(factory: Callable[..., Node], argv: list[str] | None = None) -> int:
    """Initialise rclpy, build the node, run it on a :class:`MessagePump`, and exit cleanly.

    ``argv`` is the full command line (program name first), ``sys.argv`` when ``None``; ROS
    arguments (``--ros-args --params-file ...``) are handled by rclpy. SIGINT (rclpy's handler:
    ``KeyboardInterrupt``) and SIGTERM / external shutdown (the context is shut down) end
    the loop; the node is destroyed, the context shut down and 0 returned. A node that cannot be
    built (invalid parameter values) makes it log the reason and return 1.
    """
    args = list(sys.argv if argv is None else argv)
    if not args or args[0].startswith("-"):
        args = ["pipeline_servo", *args]
    init_without_signal_handlers(args)
    node: Node | None = None
    rc = 0
    try:
        try:
            node = factory()
        except (ValueError, TypeError, rclpy.exceptions.ParameterException) as e:
            print(f"{args[0]}: cannot start: {e}", file=sys.stderr)
            return 1
        if os.environ.get(SPIN_ENV, "pump") == "executor":
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            try:
                while node.context.ok():  # SIGINT/SIGTERM: STOP_SIGNALS, seen within 0.1 s
                    raise_if_stop_requested()
                    executor.spin_once(timeout_sec=0.1)
            finally:
                executor.shutdown()
        else:
            pump = MessagePump(node)
            try:
                pump.spin()
            finally:
                pump.destroy()
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 0
    finally:
        if node is not None:
            close = getattr(node, "close_outputs", None)
            if close is not None:
                try:
                    close()
                except Exception as e:  # shutting down: report, never mask the exit status
                    print(f"close_outputs: {e}", file=sys.stderr)
            print(f"{node.get_name()}: {OUTPUTS_CLOSED}", file=sys.stderr, flush=True)
        with teardown_guard(args[0] if node is None else node.get_name(), lambda: rc):
            if node is not None:
                try:
                    node.destroy_node()
                except Exception as e:  # shutting down: report, never mask the exit status
                    print(f"destroy_node: {e}", file=sys.stderr)
            rclpy.try_shutdown()
    return rc


def monotonic_ns() -> int:
    """Wall-clock monotonic time [ns] (latency measurements only; control uses stamps)."""
    return time.monotonic_ns()


def params_subset(values: Mapping[str, Any], names: Iterable[str]) -> dict[str, Any]:
    """``{n: values[n]}`` for the given names (e.g. the model's keys for ``from_params``)."""
    return {n: values[n] for n in names}
