"""Bag I/O without ROS: opening, topic choice, message ↔ numpy, CameraInfo YAML, writing."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Reader as Ros2Reader
from rosbags.typesys import Stores, get_typestore

from pipeline_servo.tools import bagio
from pipeline_servo.tools.bagio import (
    BagOpenError,
    BagReadError,
    CameraIntrinsics,
    IntrinsicsError,
    OutputExistsError,
    ParamsFileError,
    TopicSelectionError,
)
from pipeline_servo.tools.make_sample_bags import CameraBagWriter, intrinsics_for, write_camera_bag

NS = 1_000_000_000
W, H = 64, 48


def frames(n: int, seed: int = 0) -> list[tuple[int, np.ndarray]]:
    """Smooth random images (low-resolution noise, upsampled) so JPEG stays close."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        small = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
        img = cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)
        out.append((NS + i * 142_857_142, img))
    return out


def read_images(path: Path, topic: str | None = None) -> list[tuple[int, int, np.ndarray]]:
    """(bag time, header stamp, image) of every frame."""
    out = []
    with bagio.open_bag(path) as r:
        t = bagio.select_image_topic(r, topic)
        for conn, log_ns, raw in bagio.iter_messages(r, bagio.connections_of(r, t.name)):
            msg = r.deserialize(raw, conn.msgtype)
            out.append((log_ns, bagio.stamp_ns(msg.header), bagio.image_from_msg(msg, t.msgtype)))
    return out


# ------------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("compressed", [False, True])
def test_camera_bag_round_trip(tmp_path, storage, compressed):
    src = frames(5)
    path = write_camera_bag(
        tmp_path / "b", src, intrinsics_for(W, H), storage=storage, compressed=compressed,
        jpeg_quality=95,
    )
    got = read_images(path)
    assert [g[1] for g in got] == [s for s, _ in src]
    assert [g[0] for g in got] == [s for s, _ in src]
    for (_, _, img), (_, ref) in zip(got, src, strict=True):
        assert img.shape == ref.shape
        if compressed:  # JPEG: lossy but close on average
            assert np.mean(np.abs(img.astype(int) - ref.astype(int))) < 6
        else:
            assert np.array_equal(img, ref)


def test_storage_file_path_is_accepted(tmp_path):
    path = write_camera_bag(tmp_path / "b", frames(2), intrinsics_for(W, H), storage="mcap")
    mcap = next(path.glob("*.mcap"))
    assert bagio.resolve_bag_path(mcap) == path
    assert len(read_images(mcap)) == 2


def test_ros1_bag_is_read(tmp_path):
    ts1 = get_typestore(Stores.ROS1_NOETIC)
    Image = ts1.types["sensor_msgs/msg/Image"]
    Header = ts1.types["std_msgs/msg/Header"]
    Time = ts1.types["builtin_interfaces/msg/Time"]
    CameraInfo = ts1.types["sensor_msgs/msg/CameraInfo"]
    src = frames(3)
    path = tmp_path / "old.bag"
    with Ros1Writer(path) as w:
        ci = w.add_connection("/cam/camera_info", CameraInfo.__msgtype__, typestore=ts1)
        im = w.add_connection("/cam/image_raw", Image.__msgtype__, typestore=ts1)
        for i, (stamp, img) in enumerate(src):
            hdr = Header(seq=i, stamp=Time(sec=stamp // NS, nanosec=stamp % NS), frame_id="cam")
            msg = Image(header=hdr, height=H, width=W, encoding="rgb8", is_bigendian=0,
                        step=3 * W, data=img[:, :, ::-1].reshape(-1).copy())
            w.write(im, stamp, ts1.serialize_ros1(msg, Image.__msgtype__))
            info = CameraInfo(
                header=hdr, height=H, width=W, distortion_model="plumb_bob",
                D=np.array([0.1, -0.01, 0.0, 0.0, 0.0]),
                K=np.array([50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1]), R=np.eye(3).reshape(-1),
                P=np.zeros(12), binning_x=0, binning_y=0,
                roi=ts1.types["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
            )
            w.write(ci, stamp, ts1.serialize_ros1(info, CameraInfo.__msgtype__))
    got = read_images(path)
    assert [g[1] for g in got] == [s for s, _ in src]
    for (_, _, img), (_, ref) in zip(got, src, strict=True):
        assert np.array_equal(img, ref)  # rgb8 on the wire → BGR in numpy
    with bagio.open_bag(path) as r:
        assert bagio.camera_info_topic_for(r, "/cam/image_raw") == "/cam/camera_info"
        intr = bagio.first_camera_info(r, "/cam/camera_info")
    assert intr is not None
    assert intr.K[0] == 50.0 and intr.plumb_bob()[:2] == (0.1, -0.01)


# ------------------------------------------------------------------------------------ opening
def test_missing_input(tmp_path):
    with pytest.raises(BagOpenError, match="does not exist"):
        bagio.resolve_bag_path(tmp_path / "nope")


def test_not_a_bag(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("hello")
    with pytest.raises(BagOpenError, match="not a bag"):
        bagio.resolve_bag_path(f)
    d = tmp_path / "dir"
    d.mkdir()
    (d / "x.db3").write_bytes(b"junk")
    with pytest.raises(BagOpenError, match=r"no metadata\.yaml.*reindex"):
        bagio.resolve_bag_path(d)


def test_garbage_with_a_bag_name_cannot_be_opened(tmp_path):
    f = tmp_path / "fake.bag"
    f.write_bytes(os.urandom(2000))
    with pytest.raises(BagOpenError, match="cannot open bag"):
        with bagio.open_bag(f):
            pass


def test_truncated_sqlite3_bag_is_refused_with_a_message(tmp_path):
    path = write_camera_bag(tmp_path / "b", frames(20), intrinsics_for(W, H), storage="sqlite3")
    f = next(path.glob("*.db3"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagOpenError, match="cannot open bag"):
        with bagio.open_bag(path):
            pass


@pytest.mark.parametrize("metadata", [True, False])
def test_truncated_mcap_is_salvaged_up_to_the_break(tmp_path, metadata):
    src = frames(300)
    path = write_camera_bag(tmp_path / "b", src, intrinsics_for(W, H), storage="mcap")
    f = next(path.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    if not metadata:  # a recorder that died writes no metadata.yaml
        (path / "metadata.yaml").unlink()
    with bagio.open_bag(path) as r:
        assert isinstance(r, bagio.McapSalvageReader)
        assert r.broken and "incomplete record" in r.broken
        n = r.topics["/camera/image_raw"].msgcount
    assert 0 < n < len(src)
    got = read_images(path)
    assert len(got) == n
    for (_, stamp, img), (s0, ref) in zip(got, src, strict=False):
        assert stamp == s0 and np.array_equal(img, ref)


def test_standalone_mcap_reads_like_the_bag(tmp_path):
    src = frames(12)
    path = write_camera_bag(tmp_path / "b", src, intrinsics_for(W, H), storage="mcap",
                            chunk_compression=True)
    lone = tmp_path / "lone.mcap"
    lone.write_bytes(next(path.glob("*.mcap")).read_bytes())
    with bagio.open_bag(path) as r:
        whole = [(c.topic, t, bytes(d)) for c, t, d in bagio.iter_messages(r, r.connections)]
    with bagio.open_bag(lone) as r:
        assert isinstance(r, bagio.McapSalvageReader) and r.broken is None
        scanned = [(c.topic, t, bytes(d)) for c, t, d in bagio.iter_messages(r, r.connections)]
    key = lambda m: (m[1], m[0])  # noqa: E731
    assert sorted(whole, key=key) == sorted(scanned, key=key)


def test_file_that_is_not_mcap(tmp_path):
    f = tmp_path / "x.mcap"
    f.write_bytes(b"PK\x03\x04 a zip file")
    with pytest.raises(BagOpenError, match="not an MCAP file"):
        with bagio.open_bag(f):
            pass


def test_corrupt_database_page_raises_bag_read_error(tmp_path):
    path = write_camera_bag(tmp_path / "b", frames(200), intrinsics_for(W, H), storage="sqlite3")
    f = next(path.glob("*.db3"))
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 8192] = bytes(8192)  # zero two pages of the message table
    f.write_bytes(bytes(data))
    with pytest.raises(BagReadError, match="truncated or corrupt"):
        read_images(path)


# ------------------------------------------------------------------------------------ topics
def _multi_topic_bag(tmp_path: Path) -> Path:
    path = tmp_path / "multi"
    intr = intrinsics_for(W, H)
    with bagio.BagWriter(path) as w:
        for t in ("/a/image_raw", "/b/image_raw/compressed"):
            w.add_topic(t, bagio.COMPRESSED_IMAGE_TYPE if t.endswith("compressed")
                        else bagio.IMAGE_TYPE)
        w.add_topic("/a/camera_info", bagio.CAMERA_INFO_TYPE)
        w.add_topic("/b/camera_info", bagio.CAMERA_INFO_TYPE)
        w.add_topic("/imu/data", "sensor_msgs/msg/Imu")
        hdr = bagio.make_header(NS, "cam")
        img = frames(1)[0][1]
        w.write("/a/image_raw", NS, bagio.image_msg(hdr, img))
        w.write("/a/camera_info", NS, bagio.camera_info_msg(hdr, intr))
    return path


def test_topic_selection(tmp_path):
    path = _multi_topic_bag(tmp_path)
    with bagio.open_bag(path) as r:
        names = [t.name for t in bagio.image_topics(r)]
        assert names == ["/a/image_raw", "/b/image_raw/compressed"]
        with pytest.raises(TopicSelectionError, match=r"several image topics.*--topic"):
            bagio.select_image_topic(r)
        t = bagio.select_image_topic(r, "/b/image_raw/compressed")
        assert t.compressed and t.count == 0
        with pytest.raises(TopicSelectionError, match="not in the bag"):
            bagio.select_image_topic(r, "/c/image")
        with pytest.raises(TopicSelectionError, match="not sensor_msgs/Image"):
            bagio.select_image_topic(r, "/imu/data")
        assert bagio.camera_info_topic_for(r, "/b/image_raw/compressed") == "/b/camera_info"
        assert bagio.camera_info_topic_for(r, "/a/image_raw") == "/a/camera_info"
        assert bagio.camera_info_topic_for(r, "/z/image") is None  # two candidates, none sibling


def test_no_image_topic(tmp_path):
    path = tmp_path / "imu_only"
    with bagio.BagWriter(path) as w:
        w.add_topic("/imu/data", "sensor_msgs/msg/Imu")
    with bagio.open_bag(path) as r:
        with pytest.raises(TopicSelectionError, match=r"no sensor_msgs/Image.*/imu/data"):
            bagio.select_image_topic(r)


# ------------------------------------------------------------------------------------ intrinsics
CALIBRATION_YAML = """\
image_width: 640
image_height: 480
camera_name: downward
camera_matrix:
  rows: 3
  cols: 3
  data: [612.5, 0.0, 321.25, 0.0, 611.0, 238.75, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.21, 0.05, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [612.5, 0, 321.25, 0, 0, 611.0, 238.75, 0, 0, 0, 1, 0]
"""


def test_camera_calibration_yaml(tmp_path):
    f = tmp_path / "cam.yaml"
    f.write_text(CALIBRATION_YAML)
    intr = bagio.load_camera_info_yaml(f)
    assert (intr.width, intr.height) == (640, 480)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (612.5, 611.0, 321.25, 238.75)
    assert intr.plumb_bob() == (-0.21, 0.05, 0.001, -0.002, 0.0)
    g = tmp_path / "again.yaml"
    g.write_text(bagio.camera_info_yaml_text(intr))
    assert bagio.load_camera_info_yaml(g) == intr


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("image_width: 640\n", "image_width and image_height"),
        ("image_width: 640\nimage_height: 480\n", "no 'camera_matrix'"),
        ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n",
         "9 numbers"),
        ("image_width: 640\nimage_height: 480\n"
         "camera_matrix: {rows: 3, cols: 3, data: [0, 0, 0, 0, 0, 0, 0, 0, 0]}\n",
         "not calibrated"),
        ("image_width: 640\nimage_height: 480\n"
         "camera_matrix: {rows: 3, cols: 3, data: [500, 0, 320, 0, 500, 240, 0, 0, 1]}\n"
         "distortion_model: equidistant\ndistortion_coefficients: {data: [0.1, 0, 0, 0]}\n",
         "not supported"),
        ("[1, 2", "not valid YAML"),
        ("- 1\n- 2\n", "mapping"),
    ],
)
def test_bad_camera_calibration_yaml(tmp_path, text, match):
    f = tmp_path / "cam.yaml"
    f.write_text(text)
    with pytest.raises(IntrinsicsError, match=match):
        bagio.load_camera_info_yaml(f)


def test_missing_camera_calibration_file(tmp_path):
    with pytest.raises(IntrinsicsError, match="cannot read"):
        bagio.load_camera_info_yaml(tmp_path / "none.yaml")


@pytest.mark.parametrize(
    ("model", "D", "expected"),
    [
        ("plumb_bob", (0.1, 0.2, 0.3, 0.4, 0.5), (0.1, 0.2, 0.3, 0.4, 0.5)),
        ("plumb_bob", (0.1, 0.2, 0.3, 0.4), (0.1, 0.2, 0.3, 0.4, 0.0)),
        ("", (), (0.0,) * 5),
        ("rational_polynomial", (0.1, 0.2, 0.3, 0.4, 0.5, 0, 0, 0), (0.1, 0.2, 0.3, 0.4, 0.5)),
    ],
)
def test_plumb_bob_conversion(model, D, expected):
    intr = CameraIntrinsics(10, 10, (5.0, 0, 5, 0, 5.0, 5, 0, 0, 1), D, model)
    assert intr.plumb_bob() == expected


@pytest.mark.parametrize(
    ("model", "D"),
    [("rational_polynomial", (0.1, 0, 0, 0, 0, 0.3, 0, 0)), ("fisheye", (0.1,)),
     ("plumb_bob", (0.1,) * 6)],
)
def test_unsupported_distortion(model, D):
    with pytest.raises(IntrinsicsError, match="not supported"):
        CameraIntrinsics(10, 10, (5.0, 0, 5, 0, 5.0, 5, 0, 0, 1), D, model)


def test_camera_info_message_round_trip():
    intr = CameraIntrinsics(320, 240, (300.0, 0, 159.5, 0, 301.0, 119.5, 0, 0, 1),
                            (-0.05, 0.01, 0.0, 0.0, 0.0))
    msg = bagio.camera_info_msg(bagio.make_header(5, "cam"), intr)
    raw = bagio.serialize(msg, bagio.CAMERA_INFO_TYPE)
    back = bagio.TYPESTORE.deserialize_cdr(raw, bagio.CAMERA_INFO_TYPE)
    assert bagio.intrinsics_from_msg(back) == intr
    assert list(back.p) == [300.0, 0, 159.5, 0, 0, 301.0, 119.5, 0, 0, 0, 1, 0]


# ------------------------------------------------------------------------------------ params file
def test_node_params_sections(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    use_sim_time: true\n    canny_low: 10\n"
        "line_detector:\n  ros__parameters:\n    canny_low: 40\n    hough:\n      rho: 2.0\n"
        "outer_loop:\n  ros__parameters:\n    k_u: 6.0\n"
    )
    p = bagio.load_node_params(f)
    assert p == {"use_sim_time": True, "canny_low": 40, "hough.rho": 2.0}
    g = tmp_path / "ns.yaml"
    g.write_text("/auv/line_detector:\n  ros__parameters:\n    canny_low: 7\n")
    assert bagio.load_node_params(g) == {"canny_low": 7}


def test_node_params_errors(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("outer_loop:\n  ros__parameters:\n    k_u: 6.0\n")
    with pytest.raises(ParamsFileError, match="no 'line_detector: ros__parameters:'"):
        bagio.load_node_params(f)
    f.write_text("a: [1,")
    with pytest.raises(ParamsFileError, match="not valid YAML"):
        bagio.load_node_params(f)
    with pytest.raises(ParamsFileError, match="cannot read"):
        bagio.load_node_params(tmp_path / "none.yaml")


# ------------------------------------------------------------------------------------ messages
def test_polygon_round_trip():
    b = np.array([[[-0.2, -0.4, 1.0], [-0.1, 0.4, 1.0]], [[0.1, -0.4, 1.0], [0.25, 0.4, 1.0]]])
    hdr = bagio.make_header(3 * NS + 7, "camera_optical")
    raw = bagio.serialize(bagio.polygon_stamped(hdr, b), bagio.POLYGON_STAMPED_TYPE)
    back = bagio.TYPESTORE.deserialize_cdr(raw, bagio.POLYGON_STAMPED_TYPE)
    assert bagio.stamp_ns(back.header) == 3 * NS + 7
    assert back.header.frame_id == "camera_optical"
    np.testing.assert_allclose(bagio.borders_from_polygon(back), b, rtol=0, atol=1e-7)  # float32
    empty = bagio.TYPESTORE.deserialize_cdr(
        bagio.serialize(bagio.polygon_stamped(hdr, None), bagio.POLYGON_STAMPED_TYPE),
        bagio.POLYGON_STAMPED_TYPE,
    )
    assert bagio.borders_from_polygon(empty) is None
    three = bagio.TYPESTORE.types["geometry_msgs/msg/PolygonStamped"](
        header=hdr, polygon=bagio.TYPESTORE.types["geometry_msgs/msg/Polygon"](
            points=back.polygon.points[:3]))
    with pytest.raises(ValueError, match="0 or 4 points"):  # the contract's checks, as live
        bagio.borders_from_polygon(three)


@pytest.mark.parametrize("encoding", ["bgr8", "mono8"])
def test_image_message_round_trip(encoding):
    img = frames(1)[0][1]
    if encoding == "mono8":
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    msg = bagio.image_msg(bagio.make_header(1, "c"), img)
    assert msg.encoding == encoding
    back = bagio.TYPESTORE.deserialize_cdr(bagio.serialize(msg, bagio.IMAGE_TYPE), bagio.IMAGE_TYPE)
    assert np.array_equal(bagio.image_from_msg(back, bagio.IMAGE_TYPE), img)


def test_undecodable_messages_raise_frame_decode_error():
    hdr = bagio.make_header(1, "c")
    bad_jpeg = bagio.compressed_image_msg(hdr, "jpeg", b"\xff\xd8 not a jpeg")
    with pytest.raises(bagio.FrameDecodeError):
        bagio.image_from_msg(bad_jpeg, bagio.COMPRESSED_IMAGE_TYPE)
    short = bagio.image_msg(hdr, frames(1)[0][1])
    short.data = short.data[:-10]
    with pytest.raises(bagio.FrameDecodeError, match="data length"):
        bagio.image_from_msg(short, bagio.IMAGE_TYPE)
    odd = bagio.image_msg(hdr, frames(1)[0][1])
    odd.encoding = "yuv422"
    with pytest.raises(bagio.FrameDecodeError, match="unsupported"):
        bagio.image_from_msg(odd, bagio.IMAGE_TYPE)


def test_navigation_messages_serialize():
    hdr = bagio.make_header(NS, "base_link")
    q = np.array([0.0, 0.0, math.sin(0.25), math.cos(0.25)])
    imu = bagio.TYPESTORE.deserialize_cdr(
        bagio.serialize(bagio.imu_msg(hdr, q, (0.1, 0.2, 0.3), 1e-6, 2e-6), "sensor_msgs/msg/Imu"),
        "sensor_msgs/msg/Imu",
    )
    np.testing.assert_array_equal(bagio.quaternion_xyzw(imu.orientation), q)
    assert imu.linear_acceleration_covariance[0] == -1.0  # REP 145: not provided
    assert imu.orientation_covariance[4] == 1e-6
    odo = bagio.odometry_msg(hdr, "base_link", (1, 2, 3), q, (0.5, 0, 0), (0, 0, 0.1))
    back = bagio.TYPESTORE.deserialize_cdr(bagio.serialize(odo, "nav_msgs/msg/Odometry"),
                                           "nav_msgs/msg/Odometry")
    np.testing.assert_array_equal(bagio.vector3(back.pose.pose.position), [1, 2, 3])
    assert back.child_frame_id == "base_link"


# ------------------------------------------------------------------------------------ writing
def test_prepare_output(tmp_path):
    free = tmp_path / "free"
    assert bagio.prepare_output(free, force=False) == free
    bag = write_camera_bag(tmp_path / "bag", frames(1), intrinsics_for(W, H))
    with pytest.raises(OutputExistsError, match="--force"):
        bagio.prepare_output(bag, force=False)
    bagio.prepare_output(bag, force=True)
    assert not bag.exists()
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("x")
    with pytest.raises(OutputExistsError, match="not a bag"):
        bagio.prepare_output(precious, force=True)
    assert (precious / "thesis.tex").exists()


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_writer_is_closed_into_a_readable_bag_when_the_body_raises(tmp_path, storage):
    path = tmp_path / "partial"
    intr = intrinsics_for(W, H)
    with pytest.raises(RuntimeError, match="boom"):
        with CameraBagWriter(path, intr, storage=storage) as w:
            for stamp, img in frames(3):
                w.frame(stamp, img)
            raise RuntimeError("boom")
    with Ros2Reader(path) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts == {"/camera/image_raw": 3, "/camera/camera_info": 3}
    assert len(read_images(path)) == 3


def test_written_bags_carry_jazzy_definitions(tmp_path):
    path = write_camera_bag(tmp_path / "b", frames(1), intrinsics_for(W, H))
    meta = (path / "metadata.yaml").read_text()
    assert "version: 9" in meta
    jazzy = get_typestore(Stores.ROS2_JAZZY)
    with Ros2Reader(path) as r:
        for c in r.connections:
            assert c.digest == jazzy.hash_rihs01(c.msgtype)


# ------------------------------------------------------------------------------------ fast path
def _all_messages(path: Path, fast: bool, topic: str | None = None) -> list[tuple[str, int, bytes]]:
    with bagio.open_bag(path) as r:
        if not fast:
            r._pipeline_servo_fast = None  # force the rosbags iteration
        conns = r.connections if topic is None else bagio.connections_of(r, topic)
        out = [(c.topic, t, bytes(d)) for c, t, d in bagio.iter_messages(r, conns)]
        used = bagio._fast_path_for(r) is not None
    assert used == fast
    return out


@pytest.mark.parametrize("chunk_compression", [False, True])
def test_mcap_fast_path_yields_what_rosbags_yields(tmp_path, chunk_compression):
    big = [(NS + i * 1000, np.full((300, 400, 3), i, np.uint8)) for i in range(9)]  # ~2/chunk
    path = write_camera_bag(tmp_path / "b", big, intrinsics_for(400, 300), storage="mcap",
                            chunk_compression=chunk_compression)
    for topic in (None, "/camera/image_raw"):
        fast = _all_messages(path, True, topic)
        assert fast == _all_messages(path, False, topic)
        assert len(fast) == (18 if topic is None else 9)


def test_mcap_fast_path_declines_overlapping_chunks(tmp_path):
    stamps = [5, 1, 6, 2, 7, 3]  # out of order: chunk time ranges overlap
    big = [(NS + s, np.full((300, 400, 3), s, np.uint8)) for s in stamps]
    path = write_camera_bag(tmp_path / "b", big, intrinsics_for(400, 300), storage="mcap")
    assert bagio.McapFastPath.plan(next(path.glob("*.mcap"))) is None
    got = _all_messages(path, False, "/camera/image_raw")
    assert [t for _, t, _ in got] == sorted(NS + s for s in stamps)
