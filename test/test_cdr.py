"""Serialized messages of ``nodes.cdr`` against rclpy's own (de)serialization."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from geometry_msgs.msg import AccelStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu

from pipeline_servo.nodes import cdr
from pipeline_servo.nodes.messages import (
    MessageError,
    accel_from_msg,
    accel_stamped_msg,
    header_stamp_ns,
    imu_from_msg,
    imu_msg,
    ns_to_stamp,
    stamped_vectors,
    twist_from_msg,
    twist_stamped_msg,
    vector3_stamped_msg,
    wrench_from_msg,
    wrench_msg,
)

FRAMES = ["", "a", "base_link", "abcdefg", "abcdefgh", "camera_optical_frame_x"]
STAMPS = [0, 1, 123_456_789, 5_000_000_001, (2**31 - 1) * 1_000_000_000 + 999_999_999]
Q = [0.1, -0.2, 0.3, 0.9]
W = [1e-3, 2.0, -3.0]

TWO_VECTORS = [(TwistStamped, twist_stamped_msg, twist_from_msg),
               (AccelStamped, accel_stamped_msg, accel_from_msg),
               (WrenchStamped, wrench_msg, wrench_from_msg)]


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_imu_bytes_deserialize_to_the_message_the_builder_makes(frame: str, stamp: int) -> None:
    built = imu_msg(stamp, frame, Q, W, orientation_var=2.5e-7, gyro_var=1e-6)
    raw = cdr.imu_cdr(stamp, frame, Q, W, 2.5e-7, 1e-6)
    assert deserialize_message(raw, Imu) == built
    assert len(raw) == len(serialize_message(built))  # same layout (padding bytes aside)


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS)
def test_imu_fields_of_rclpy_serialized_messages(frame: str, stamp: int) -> None:
    m = imu_msg(stamp, frame, Q, W, orientation_var=4e-6)
    t, q, cov0, w = cdr.imu_fields(serialize_message(m))
    assert (t, q, cov0, w) == (stamp, tuple(Q), 4e-6, tuple(W))
    a, b = imu_from_msg(serialize_message(m)), imu_from_msg(m)
    assert a.stamp_ns == b.stamp_ns
    for x, y in ((a.R, b.R), (a.g_b, b.g_b), (a.Omega, b.Omega)):
        assert np.array_equal(x, y)


@pytest.mark.parametrize("msg_type,build,parse", TWO_VECTORS)
@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("stamp", STAMPS[:3] + STAMPS[-1:])
def test_two_vector_messages_round_trip(msg_type: type, build, parse, frame: str,
                                        stamp: int) -> None:
    lin, ang = np.array([1.0, -2.5, 3e-9]), np.array([4.0, 5.0, -6.25])
    built = build(stamp, frame, lin, ang)
    raw = cdr.vectors_cdr(stamp, frame, lin, ang)
    assert deserialize_message(raw, msg_type) == built
    ser = serialize_message(built)
    assert cdr.vectors_fields(ser, 2) == (stamp, (*lin, *ang))
    for got in (parse(raw), parse(ser), parse(built)):
        assert got[0] == stamp
        assert np.array_equal(got[1], lin) and np.array_equal(got[2], ang)
    assert header_stamp_ns(raw) == header_stamp_ns(built) == stamp


@pytest.mark.parametrize("frame", FRAMES)
def test_vector3_stamped_round_trip(frame: str) -> None:
    v = np.array([0.5, -0.25, 1.0 / 3.0])
    built = vector3_stamped_msg(42, frame, v)
    raw = cdr.vectors_cdr(42, frame, v)
    assert deserialize_message(raw, Vector3Stamped) == built
    for m in (raw, serialize_message(built), built):
        t, got = stamped_vectors(m, Vector3Stamped)
        assert t == 42 and np.array_equal(got, v)


@pytest.mark.parametrize("stamp", STAMPS)
def test_clock(stamp: int) -> None:
    assert deserialize_message(cdr.clock_cdr(stamp), Clock) == Clock(clock=ns_to_stamp(stamp))


def test_non_finite_values_are_refused_from_bytes_as_from_messages() -> None:
    raw = cdr.vectors_cdr(7, "base_link", [0.0, float("nan"), 0.0], [0.0, 0.0, 0.0])
    with pytest.raises(MessageError, match="twist linear"):
        twist_from_msg(raw)
    raw = cdr.vectors_cdr(7, "base_link", [0.0, 0.0, 0.0], [0.0, 0.0, float("inf")])
    with pytest.raises(MessageError, match="wrench torque"):
        wrench_from_msg(raw)
    no_orientation = imu_msg(1, "b", Q, W)
    no_orientation.orientation_covariance[0] = -1.0
    with pytest.raises(MessageError, match="no orientation"):
        imu_from_msg(serialize_message(no_orientation))
    with pytest.raises(MessageError, match="IMU orientation"):
        imu_from_msg(cdr.imu_cdr(1, "b", [0.0, 0.0, 0.0, 0.0], W))


def test_big_endian_cdr_falls_back_to_rclpy() -> None:
    """Another encapsulation than plain little-endian CDR still parses (through rclpy)."""
    frame = b"base_link\x00"
    pad = -(12 + len(frame)) % 8
    vals = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    raw = (b"\x00\x00\x00\x00" + struct.pack(">iII", 3, 500, len(frame)) + frame + b"\x00" * pad
           + struct.pack(">6d", *vals))
    with pytest.raises(cdr.CdrError):
        cdr.vectors_fields(raw, 2)
    t, lin, ang = twist_from_msg(raw)
    assert t == 3_000_000_500
    assert lin.tolist() == [1.0, 2.0, 3.0] and ang.tolist() == [4.0, 5.0, 6.0]


@pytest.mark.parametrize("raw", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00" + b"\xff" * 20])
def test_garbage_is_a_message_error(raw: bytes) -> None:
    with pytest.raises(MessageError):
        twist_from_msg(raw)
    with pytest.raises(MessageError):
        imu_from_msg(raw)
    with pytest.raises(MessageError):
        stamped_vectors(raw, Vector3Stamped)


def test_bad_input_to_the_packers() -> None:
    with pytest.raises(cdr.CdrError):
        cdr.clock_cdr(-1)
    with pytest.raises(cdr.CdrError):
        cdr.vectors_cdr(0, "b", [1.0, 2.0])
    with pytest.raises(cdr.CdrError):
        cdr.vectors_cdr(0, "b", [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], [1.0, 2.0, 3.0])
    with pytest.raises(cdr.CdrError):
        cdr.imu_cdr(0, "b", [0.0, 0.0, 1.0], W)


def _image_padding(frame: str, encoding: str) -> set[int]:
    """Offsets (in the serialized bytes) of the CDR alignment padding of a ``sensor_msgs/Image``
    (their content is unspecified: rclpy leaves whatever was in its buffer there)."""
    pad: set[int] = set()
    off = 8 + 4 + len(frame.encode()) + 1  # after the frame id (offsets past the 4-byte head)
    pad |= {4 + off + i for i in range(-off % 4)}
    off += -off % 4 + 8 + 4 + len(encoding) + 1 + 1  # height, width, encoding, is_bigendian
    pad |= {4 + off + i for i in range(-off % 4)}
    return pad


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize(("encoding", "shape"), [("bgr8", (5, 7, 3)), ("mono8", (3, 5)),
                                                 ("rgb8", (2, 3, 3)), ("bgr8", (240, 320, 3))])
def test_image_bytes_are_rclpys_but_for_the_padding(frame: str, encoding: str, shape) -> None:
    from sensor_msgs.msg import Image

    from pipeline_servo.nodes.messages import image_msg, make_header
    from pipeline_servo.vision.image_codec import encode_image

    a = np.random.default_rng(len(frame)).integers(0, 256, shape, dtype=np.uint8)
    stamp = 5_000_000_001
    h, w, step, data = encode_image(a, encoding)
    raw = cdr.image_cdr(stamp, frame, h, w, encoding, step, data)
    ref = bytes(serialize_message(image_msg(a, make_header(stamp, frame), encoding)))
    assert len(raw) == len(ref)
    pad = _image_padding(frame, encoding)
    assert [i for i in range(len(raw)) if raw[i] != ref[i] and i not in pad] == []
    msg = deserialize_message(raw, Image)
    assert (msg.height, msg.width, msg.encoding, msg.step, msg.header.frame_id) == (
        h, w, encoding, step, frame)
    assert header_stamp_ns(msg) == stamp and bytes(msg.data) == data


def test_image_cdr_refuses_inconsistent_sizes() -> None:
    with pytest.raises(cdr.CdrError, match="height·step"):
        cdr.image_cdr(0, "c", 2, 3, "mono8", 3, b"\x00" * 5)
    with pytest.raises(cdr.CdrError, match="uint32"):
        cdr.image_cdr(0, "c", -1, 3, "mono8", 3, b"")
