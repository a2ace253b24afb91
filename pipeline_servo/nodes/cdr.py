"""Serialized (CDR) form of the high-rate messages, packed and unpacked with :mod:`struct`.

A lockstep control tick moves about a dozen small messages between the four processes. Building
an rclpy message object (every setter validates), converting it to C and back on the other side
costs 25–40 µs per message in Python; packing the serialized bytes directly costs 1–3 µs. rclpy
publishes ``bytes`` as an already serialized message (``Publisher.publish(bytes)``, present in
ROS 2 Jazzy) and a subscription created with ``raw=True`` hands its callback the serialized bytes.
On the wire nothing changes: the bytes are exactly what ``rclpy.serialization.serialize_message``
produces for the same message (the tests check it byte for byte), so every other subscriber —
a vehicle node, a bag recorder — receives an ordinary message.

Layout: the 4-byte encapsulation header (``00 01 00 00`` = plain CDR, little endian), then the
fields in order, each aligned to its own size relative to the end of that header; a
``std_msgs/Header`` is ``int32 sec, uint32 nanosec, uint32 len, frame_id bytes + NUL``. Only the
messages of the control loop are covered, with these fields:

* ``sensor_msgs/Imu`` (:func:`imu_cdr`, :func:`imu_fields`);
* ``geometry_msgs/TwistStamped``, ``AccelStamped``, ``WrenchStamped`` (two ``Vector3``) and
  ``Vector3Stamped`` (one) (:func:`vectors_cdr`, :func:`vectors_fields`);
* ``rosgraph_msgs/Clock`` (:func:`clock_cdr`);
* ``sensor_msgs/Image`` (:func:`image_cdr`, packing only: the simulator's camera, whose
  230 kB–920 kB frames would otherwise be copied into a Python message first).

Unpacking accepts plain little-endian CDR (what every ROS 2 Jazzy middleware sends by default);
any other encapsulation (big endian, XCDR2) raises :class:`CdrError`, and the node helpers of
``nodes.messages`` then fall back to ``rclpy.serialization.deserialize_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import lru_cache

CDR_LE = b"\x00\x01\x00\x00"
"""Encapsulation header of plain little-endian CDR (options 0)."""

_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_NS = 1_000_000_000


class CdrError(ValueError):
    """Bytes that are not plain little-endian CDR of the expected message (or a bad stamp)."""


def _split_stamp(stamp_ns: int) -> tuple[int, int]:
    ns = int(stamp_ns)
    if ns < 0:
        raise CdrError(f"negative stamp {ns} ns")
    sec, nsec = divmod(ns, _NS)
    if sec > 0x7FFFFFFF:
        raise CdrError(f"stamp {ns} ns does not fit builtin_interfaces/Time")
    return sec, nsec


@lru_cache(maxsize=64)
def _header_struct(frame_id: str, n_doubles: int) -> tuple[struct.Struct, bytes]:
    """``Struct`` of ``header + n_doubles float64`` for a fixed frame id, and the frame bytes."""
    fid = frame_id.encode("utf-8") + b"\x00"
    pad = -(12 + len(fid)) % 8  # the first float64 is 8-aligned (offsets after the 4-byte head)
    return struct.Struct(f"<4siII{len(fid)}s{pad}x{n_doubles}d"), fid


def _pack(stamp_ns: int, frame_id: str, values: Sequence[float]) -> bytes:
    s, fid = _header_struct(frame_id, len(values))
    sec, nsec = _split_stamp(stamp_ns)
    return s.pack(CDR_LE, sec, nsec, len(fid), fid, *values)


def _body_offset(buf: bytes | memoryview, n_doubles: int) -> tuple[int, int]:
    """``(stamp_ns, offset of the first float64)`` of a stamped message; checks the size."""
    if len(buf) < 16 or bytes(buf[0:2]) != CDR_LE[0:2]:
        raise CdrError("not plain little-endian CDR")
    sec, nsec = _STAMP.unpack_from(buf, 4)
    (n,) = _U32.unpack_from(buf, 12)
    off = 16 + n
    off += -(off - 4) % 8
    if n < 1 or off + 8 * n_doubles > len(buf):
        raise CdrError(f"serialized message too short ({len(buf)} bytes)")
    return sec * _NS + nsec, off


def stamp_ns(buf: bytes | memoryview) -> int:
    """Header stamp [ns] of a serialized stamped message (any type with a leading Header)."""
    if len(buf) < 12 or bytes(buf[0:2]) != CDR_LE[0:2]:
        raise CdrError("not plain little-endian CDR")
    sec, nsec = _STAMP.unpack_from(buf, 4)
    return sec * _NS + nsec


# ------------------------------------------------------------------------ stamped vectors
def vectors_cdr(stamp_ns: int, frame_id: str, *vectors: Sequence[float]) -> bytes:
    """A stamped message of one or two 3-vectors, serialized.

    Two vectors: ``TwistStamped``/``AccelStamped`` (linear, angular) or ``WrenchStamped``
    (force, torque); one: ``Vector3Stamped``. The components are converted with ``float``.
    """
    vals = [float(c) for v in vectors for c in v]
    if len(vals) != 3 * len(vectors) or len(vectors) not in (1, 2):
        raise CdrError("one or two 3-vectors expected")
    return _pack(stamp_ns, frame_id, vals)


def vectors_fields(buf: bytes | memoryview, n_vectors: int) -> tuple[int, tuple[float, ...]]:
    """``(stamp_ns, the 3·n_vectors float64)`` of a serialized stamped 3-vector message."""
    t, off = _body_offset(buf, 3 * n_vectors)
    return t, struct.unpack_from(f"<{3 * n_vectors}d", buf, off)


# ------------------------------------------------------------------------ IMU
_IMU_DOUBLES = 4 + 9 + 3 + 9 + 3 + 9


def imu_cdr(
    stamp_ns: int,
    frame_id: str,
    quat_xyzw: Sequence[float],
    Omega: Sequence[float],
    orientation_var: float = 0.0,
    gyro_var: float = 0.0,
) -> bytes:
    """``sensor_msgs/Imu`` as ``nodes.messages.imu_msg`` builds it without linear acceleration.

    Orientation ``(x, y, z, w)``, diagonal covariances ``orientation_var`` and ``gyro_var``,
    ``linear_acceleration`` zero with covariance[0] = −1 ("not provided", REP 145).
    """
    q = [float(c) for c in quat_xyzw]
    w = [float(c) for c in Omega]
    if len(q) != 4 or len(w) != 3:
        raise CdrError("IMU: 4 quaternion and 3 rate components expected")
    ov, gv = float(orientation_var), float(gyro_var)
    vals = [*q, ov, 0.0, 0.0, 0.0, ov, 0.0, 0.0, 0.0, ov,  # orientation, its covariance
            *w, gv, 0.0, 0.0, 0.0, gv, 0.0, 0.0, 0.0, gv,  # angular velocity, its covariance
            0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # no linear acceleration
    return _pack(stamp_ns, frame_id, vals)


def imu_fields(buf: bytes | memoryview) -> tuple[int, tuple[float, ...], float, tuple[float, ...]]:
    """``(stamp_ns, quaternion (x, y, z, w), orientation_covariance[0], angular_velocity)``."""
    t, off = _body_offset(buf, _IMU_DOUBLES)
    v = struct.unpack_from("<17d", buf, off)  # orientation, its covariance, angular velocity
    return t, v[0:4], v[4], v[13:16]


# ------------------------------------------------------------------------ clock
_CLOCK = struct.Struct("<4siI")


def clock_cdr(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock`` at ``stamp_ns``, serialized."""
    sec, nsec = _split_stamp(stamp_ns)
    return _CLOCK.pack(CDR_LE, sec, nsec)


# ------------------------------------------------------------------------ image
def _string(s: str, offset: int) -> tuple[bytes, int]:
    """A CDR string at ``offset`` (counted after the encapsulation header), and the offset after.

    4-alignment padding, then ``uint32 len`` (NUL included), the UTF-8 bytes and the NUL.
    """
    b = s.encode("utf-8") + b"\x00"
    pad = -offset % 4
    return b"\x00" * pad + _U32.pack(len(b)) + b, offset + pad + 4 + len(b)


def image_cdr(stamp_ns: int, frame_id: str, height: int, width: int, encoding: str, step: int,
              data: bytes | bytearray | memoryview) -> bytes:
    """``sensor_msgs/Image`` serialized.

    Header, ``height``, ``width``, ``encoding``, ``is_bigendian = 0``, ``step`` and the pixel
    bytes ``data`` (``height · step`` of them). The alignment padding is zeros.
    """
    h, w, st = int(height), int(width), int(step)
    if min(h, w, st) < 0 or max(h, w, st) > 0xFFFFFFFF:
        raise CdrError(f"image size {h}×{w}, step {st} does not fit uint32")
    n = len(data) if not isinstance(data, memoryview) else data.nbytes
    if n != h * st:
        raise CdrError(f"image data has {n} bytes, height·step = {h * st}")
    sec, nsec = _split_stamp(stamp_ns)
    fid, off = _string(frame_id, 8)
    dims = b"\x00" * (-off % 4) + struct.pack("<II", h, w)
    off += len(dims)
    enc, off = _string(encoding, off)
    off += 1  # is_bigendian
    tail = b"\x00" * (-off % 4) + struct.pack("<II", st, n)
    return b"".join((CDR_LE, _STAMP.pack(sec, nsec), fid, dims, enc, b"\x00", tail, data))
