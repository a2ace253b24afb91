"""replay_bag end to end on bags written into tmp_path: round trips, options, every error case."""

from __future__ import annotations

import csv
import io
import math
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.typesys import Stores, get_typestore

from pipeline_servo.geometry import euler_to_R
from pipeline_servo.sim.pipe_geometry import Pipeline
from pipeline_servo.tools import bagio, replay_bag
from pipeline_servo.tools.bagio import CameraIntrinsics
from pipeline_servo.tools.make_sample_bags import (
    CameraBagWriter,
    camera_model_for,
    intrinsics_for,
    write_camera_bag,
)
from pipeline_servo.vision.detector import DetectorParams, LineDetector, draw_debug
from pipeline_servo.vision.image_codec import decode_compressed, encode_compressed
from pipeline_servo.vision.render import Renderer, SceneParams

NS = 1_000_000_000
W, H = 320, 240
DT_NS = 142_857_143
T0 = 5 * NS


# ------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def rendered() -> list[np.ndarray]:
    """Frames along a sideways path: pipe in view, pipe leaving the view, pipe back."""
    intr = intrinsics_for(W, H)
    r = Renderer(camera_model_for(intr), SceneParams(floor="sand", turbidity=0.2, seed=3),
                 Pipeline())
    ys = [0.0, 0.1, 0.25, 0.5, 1.5, 1.6, 0.3, 0.05, -0.1, 0.0]
    return [
        r.render(np.array([0.1 * i, y, -1.0]), euler_to_R(0, 0, math.radians(4 * (i % 3))),
                 i / 7.0).image
        for i, y in enumerate(ys)
    ]


def stamped(images: list[np.ndarray]) -> list[tuple[int, np.ndarray]]:
    return [(T0 + i * DT_NS, img) for i, img in enumerate(images)]


def pure_detections(images: list[np.ndarray], intr: CameraIntrinsics, params=None) -> list:
    det = LineDetector(params or DetectorParams(), camera_model_for(intr))
    return [det.detect(img) for img in images]


def output_borders(path: Path) -> list[tuple[int, int, str, np.ndarray | None]]:
    """(bag time, header stamp, frame_id, borders) of /pipeline/borders."""
    out = []
    for _, log_ns, msg in bagio.read_topic(path, ["/pipeline/borders"]):
        out.append((log_ns, bagio.stamp_ns(msg.header), msg.header.frame_id,
                    bagio.borders_from_polygon(msg)))
    return out


def assert_same_detections(got, expected) -> None:
    assert len(got) == len(expected)
    for g, e in zip(got, expected, strict=True):
        if e.borders is None:
            assert g is None
        else:
            assert g is not None
            np.testing.assert_allclose(g, e.borders, rtol=0, atol=2e-7)  # float32 points


def run(capsys, *args) -> tuple[int, str, str]:
    rc = replay_bag.main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


# ------------------------------------------------------------------------------------ round trips
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("compressed", [False, True])
def test_round_trip(tmp_path, capsys, rendered, storage, compressed):
    intr = intrinsics_for(W, H)
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intr, storage=storage,
                           compressed=compressed, jpeg_quality=85)
    out, table = tmp_path / "out", tmp_path / "det.csv"
    rc, stdout, err = run(capsys, src, out, "--csv", table)
    assert rc == 0, err
    images = rendered
    if compressed:  # the detector sees what the bag holds: the decoded JPEGs
        images = [decode_compressed(*encode_compressed(im, "jpeg", 85)) for im in rendered]
    expected = pure_detections(images, intr)
    got = output_borders(out)
    assert [g[1] for g in got] == [T0 + i * DT_NS for i in range(len(rendered))]
    assert [g[0] for g in got] == [g[1] for g in got]
    assert {g[2] for g in got} == {"camera_optical"}
    assert_same_detections([g[3] for g in got], expected)
    n_det = sum(e.borders is not None for e in expected)
    assert 0 < n_det < len(rendered)  # the path has frames with and without the pipe
    assert (f"{len(rendered)} frames read, {n_det} detections, {len(rendered) - n_det} without "
            "the pipe, 0 undecodable") in stdout
    assert next(out.glob("*.mcap"))  # MCAP is the default output storage
    rows = list(csv.DictReader(table.open()))
    assert [int(r["stamp_ns"]) for r in rows] == [g[1] for g in got]
    for r, e in zip(rows, expected, strict=True):
        assert int(r["detected"]) == (e.borders is not None)
        assert float(r["confidence"]) == float(e.confidence)
        if e.borders is not None:
            vals = [float(r[k]) for k in ("x11", "y11", "x12", "y12", "x21", "y21", "x22", "y22")]
            assert vals == [float(v) for v in e.borders[:, :, :2].reshape(-1)]  # exact


def test_sqlite3_output_storage(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:3]), intrinsics_for(W, H))
    rc, _, err = run(capsys, src, tmp_path / "out", "--storage", "sqlite3")
    assert rc == 0, err
    assert next((tmp_path / "out").glob("*.db3"))
    assert len(output_borders(tmp_path / "out")) == 3


def test_distortion_is_honoured(tmp_path, capsys, rendered):
    D = (-0.25, 0.08, 0.002, -0.001, 0.0)
    intr = intrinsics_for(W, H, D)
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intr)
    rc, _, err = run(capsys, src, tmp_path / "out")
    assert rc == 0, err
    got = [g[3] for g in output_borders(tmp_path / "out")]
    assert_same_detections(got, pure_detections(rendered, intr))
    undistorted = pure_detections(rendered, intrinsics_for(W, H))
    diffs = [np.max(np.abs(g - u.borders)) for g, u in zip(got, undistorted, strict=True)
             if g is not None and u.borders is not None]
    assert diffs and max(diffs) > 1e-3  # the distortion changes the normalized borders


def test_camera_info_file_when_the_bag_has_none(tmp_path, capsys, rendered):
    intr = intrinsics_for(W, H, (0.05, 0.0, 0.0, 0.0, 0.0))
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intr, camera_info=False)
    rc, _, err = run(capsys, src, tmp_path / "out")
    assert rc == 2
    assert "no sensor_msgs/CameraInfo" in err and "--camera-info" in err
    assert not (tmp_path / "out").exists()
    yml = tmp_path / "cam.yaml"
    yml.write_text(bagio.camera_info_yaml_text(intr))
    rc, _, err = run(capsys, src, tmp_path / "out", "--camera-info", yml)
    assert rc == 0, err
    assert_same_detections([g[3] for g in output_borders(tmp_path / "out")],
                           pure_detections(rendered, intr))


def test_camera_info_file_overrides_the_bag(tmp_path, capsys, rendered):
    in_bag = intrinsics_for(W, H)
    given = intrinsics_for(W, H, (-0.2, 0.05, 0.0, 0.0, 0.0))
    src = write_camera_bag(tmp_path / "in", stamped(rendered), in_bag)
    yml = tmp_path / "cam.yaml"
    yml.write_text(bagio.camera_info_yaml_text(given))
    rc, _, err = run(capsys, src, tmp_path / "out", "--camera-info", yml)
    assert rc == 0, err
    assert_same_detections([g[3] for g in output_borders(tmp_path / "out")],
                           pure_detections(rendered, given))


def test_ros1_bag(tmp_path, capsys, rendered):
    ts1 = get_typestore(Stores.ROS1_NOETIC)
    T = ts1.types
    intr = intrinsics_for(W, H)
    path = tmp_path / "survey.bag"
    with Ros1Writer(path) as w:
        im = w.add_connection("/camera/image_raw", "sensor_msgs/msg/Image", typestore=ts1)
        ci = w.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=ts1)
        for i, (stamp, img) in enumerate(stamped(rendered)):
            hdr = T["std_msgs/msg/Header"](
                seq=i, stamp=T["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS),
                frame_id="cam")
            w.write(im, stamp, ts1.serialize_ros1(T["sensor_msgs/msg/Image"](
                header=hdr, height=H, width=W, encoding="bgr8", is_bigendian=0, step=3 * W,
                data=img.reshape(-1)), "sensor_msgs/msg/Image"))
            w.write(ci, stamp, ts1.serialize_ros1(T["sensor_msgs/msg/CameraInfo"](
                header=hdr, height=H, width=W, distortion_model="plumb_bob", D=np.zeros(5),
                K=np.asarray(intr.K), R=np.eye(3).reshape(-1), P=np.zeros(12), binning_x=0,
                binning_y=0, roi=T["sensor_msgs/msg/RegionOfInterest"](
                    x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)),
                "sensor_msgs/msg/CameraInfo"))
    rc, _, err = run(capsys, path, tmp_path / "out")
    assert rc == 0, err
    got = output_borders(tmp_path / "out")
    assert [g[1] for g in got] == [s for s, _ in stamped(rendered)]
    assert {g[2] for g in got} == {"cam"}
    assert_same_detections([g[3] for g in got], pure_detections(rendered, intr))


def test_debug_images_and_video(tmp_path, capsys, rendered):
    intr = intrinsics_for(W, H)
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intr)
    video = tmp_path / "overlay.mp4"
    rc, _, err = run(capsys, src, tmp_path / "out", "--debug-images", "--video", video)
    if rc == 2 and "cannot write video" in err:
        pytest.skip("this OpenCV build has no mp4v encoder (reported as such)")
    assert rc == 0, err
    expected = pure_detections(rendered, intr)
    n = 0
    for i, (_, _, msg) in enumerate(bagio.read_topic(tmp_path / "out", ["/pipeline/debug_image"])):
        assert bagio.stamp_ns(msg.header) == T0 + i * DT_NS
        img = bagio.image_from_msg(msg, bagio.IMAGE_TYPE)
        assert np.array_equal(img, draw_debug(rendered[i], expected[i]))
        n += 1
    assert n == len(rendered)
    cap = cv2.VideoCapture(str(video))
    frames = 0
    while cap.read()[0]:
        frames += 1
    cap.release()
    assert frames == len(rendered)


def test_params_file_reaches_the_detector(tmp_path, capsys, rendered):
    intr = intrinsics_for(W, H)
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intr)
    default = DetectorParams()
    name, value = _changed_parameter(default)
    yml = tmp_path / "node.yaml"
    yml.write_text(f"line_detector:\n  ros__parameters:\n    {name}: {value!r}\n")
    params = DetectorParams.from_params({name: value})
    assert params != default
    rc, _, err = run(capsys, src, tmp_path / "out", "--params-file", yml)
    assert rc == 0, err
    assert_same_detections([g[3] for g in output_borders(tmp_path / "out")],
                           pure_detections(rendered, intr, params))
    assert replay_bag.detector_params(yml) == params


def _changed_parameter(p: DetectorParams) -> tuple[str, object]:
    """A numeric detector parameter and a valid different value for it."""
    for name, v in vars(p).items():
        if isinstance(v, bool) or not isinstance(v, int | float):
            continue
        for cand in (v * 1.1, v * 0.9, v + 1) if isinstance(v, float) else (v + 1, v - 1):
            try:
                DetectorParams.from_params({name: cand})
            except (ValueError, TypeError):
                continue
            return name, cand
    raise AssertionError("no numeric detector parameter")


def test_bad_params_file(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:2]), intrinsics_for(W, H))
    yml = tmp_path / "node.yaml"
    yml.write_text("outer_loop:\n  ros__parameters:\n    k_u: 1.0\n")
    rc, _, err = run(capsys, src, tmp_path / "out", "--params-file", yml)
    assert rc == 2 and "line_detector: ros__parameters:" in err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------------ errors
def test_missing_input(tmp_path, capsys):
    rc, _, err = run(capsys, tmp_path / "nope", tmp_path / "out")
    assert rc == 2 and "does not exist" in err


def test_not_a_bag(tmp_path, capsys):
    f = tmp_path / "x.txt"
    f.write_text("not a bag")
    rc, _, err = run(capsys, f, tmp_path / "out")
    assert rc == 2 and "not a bag" in err


def test_truncated_mcap_keeps_what_was_done(tmp_path, capsys, rendered):
    many = [rendered[i % len(rendered)] for i in range(40)]
    src = write_camera_bag(tmp_path / "in", stamped(many), intrinsics_for(W, H))
    f = next(src.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size * 2 // 3])
    rc, _, err = run(capsys, src, tmp_path / "out")
    assert rc == 1
    assert "read record by record" in err and "truncated or corrupt" in err
    got = output_borders(tmp_path / "out")
    assert 0 < len(got) < len(many)
    assert [g[1] for g in got] == [T0 + i * DT_NS for i in range(len(got))]


def test_truncated_sqlite3_bag(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intrinsics_for(W, H),
                           storage="sqlite3")
    f = next(src.glob("*.db3"))
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    rc, _, err = run(capsys, src, tmp_path / "out")
    assert rc == 2 and "cannot open bag" in err
    assert not (tmp_path / "out").exists()


def test_corruption_part_way_keeps_what_was_done(tmp_path, capsys):
    rng = np.random.default_rng(1)
    imgs = [cv2.resize(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), (160, 120))
            for _ in range(150)]
    intr = intrinsics_for(160, 120)
    src = write_camera_bag(tmp_path / "in", stamped(imgs), intr, storage="sqlite3")
    f = next(src.glob("*.db3"))
    data = bytearray(f.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 8192] = bytes(8192)
    f.write_bytes(bytes(data))
    rc, _, err = run(capsys, src, tmp_path / "out")
    assert rc == 1
    assert "truncated or corrupt" in err and "holds the" in err
    got = output_borders(tmp_path / "out")  # closed properly: readable
    assert 0 < len(got) < len(imgs)
    assert [g[1] for g in got] == [T0 + i * DT_NS for i in range(len(got))]


def test_no_image_topic(tmp_path, capsys):
    path = tmp_path / "nav"
    with bagio.BagWriter(path) as w:
        w.add_topic("/imu/data", "sensor_msgs/msg/Imu")
    rc, _, err = run(capsys, path, tmp_path / "out")
    assert rc == 2 and "no sensor_msgs/Image or sensor_msgs/CompressedImage topic" in err


def test_several_image_topics_need_topic(tmp_path, capsys, rendered):
    intr = intrinsics_for(W, H)
    path = tmp_path / "two"
    with bagio.BagWriter(path) as w:
        w.add_topic("/left/image_raw", bagio.IMAGE_TYPE)
        w.add_topic("/right/image_raw", bagio.IMAGE_TYPE)
        w.add_topic("/left/camera_info", bagio.CAMERA_INFO_TYPE)
        for stamp, img in stamped(rendered[:3]):
            hdr = bagio.make_header(stamp, "left")
            w.write("/left/image_raw", stamp, bagio.image_msg(hdr, img))
            w.write("/right/image_raw", stamp, bagio.image_msg(hdr, img[:, ::-1]))
            w.write("/left/camera_info", stamp, bagio.camera_info_msg(hdr, intr))
    rc, _, err = run(capsys, path, tmp_path / "out")
    assert rc == 2 and "several image topics" in err and "--topic" in err
    rc, out, err = run(capsys, path, tmp_path / "out", "--topic", "/left/image_raw")
    assert rc == 0, err
    assert "/left/image_raw: 3 frames read" in out
    rc, _, err = run(capsys, path, tmp_path / "out2", "--topic", "/nope")
    assert rc == 2 and "not in the bag" in err


def test_undecodable_frames_are_counted_and_skipped(tmp_path, capsys, rendered):
    intr = intrinsics_for(W, H)
    path = tmp_path / "in"
    bad = {2, 5}
    with CameraBagWriter(path, intr, compressed=True) as w:
        for i, (stamp, img) in enumerate(stamped(rendered)):
            if i in bad:
                hdr = bagio.make_header(stamp, "camera_optical")
                w.writer.write(w.image_topic, stamp,
                               bagio.compressed_image_msg(hdr, "jpeg", b"\xff\xd8broken"))
            else:
                w.frame(stamp, img)
    rc, out, err = run(capsys, path, tmp_path / "out")
    assert rc == 0, err
    assert f"{len(rendered)} frames read" in out and "2 undecodable" in out
    assert "2 of 10 frames could not be decoded" in err
    got = output_borders(tmp_path / "out")
    assert [g[1] for g in got] == [T0 + i * DT_NS for i in range(len(rendered)) if i not in bad]


def test_all_frames_undecodable_is_a_failure(tmp_path, capsys):
    intr = intrinsics_for(W, H)
    path = tmp_path / "in"
    with CameraBagWriter(path, intr, compressed=True) as w:
        for i in range(3):
            hdr = bagio.make_header(T0 + i, "c")
            w.writer.write(w.image_topic, T0 + i, bagio.compressed_image_msg(hdr, "png", b"xx"))
            w.writer.write("/camera/camera_info", T0 + i, bagio.camera_info_msg(hdr, intr))
    rc, _, err = run(capsys, path, tmp_path / "out")
    assert rc == 1 and "no frame of the bag could be decoded" in err
    assert output_borders(tmp_path / "out") == []


def test_image_size_differing_from_intrinsics_is_counted(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:3]), intrinsics_for(640, 480))
    rc, out, _ = run(capsys, src, tmp_path / "out")
    assert rc == 1
    assert "3 undecodable" in out and "differs from the intrinsics" in out


def test_existing_output_needs_force(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:2]), intrinsics_for(W, H))
    out = tmp_path / "out"
    assert run(capsys, src, out)[0] == 0
    before = (out / "out.mcap").read_bytes()
    rc, _, err = run(capsys, src, out)
    assert rc == 2 and "exists" in err and "--force" in err
    assert (out / "out.mcap").read_bytes() == before
    table = tmp_path / "t.csv"
    table.write_text("keep")
    rc, _, err = run(capsys, src, tmp_path / "out2", "--csv", table)
    assert rc == 2 and "--force" in err and table.read_text() == "keep"
    rc, _, err = run(capsys, src, out, "--force")
    assert rc == 0, err
    assert len(output_borders(out)) == 2


def test_output_equal_to_input_is_refused(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:1]), intrinsics_for(W, H))
    rc, _, err = run(capsys, src, src, "--force")
    assert rc == 2 and "must differ" in err
    assert len(list(bagio.read_topic(src, ["/camera/image_raw"]))) == 1


def test_missing_positionals(capsys):
    rc, _, err = run(capsys)
    assert rc == 2 and "INPUT_BAG and OUTPUT_BAG are required" in err


def test_interrupt_closes_the_output_with_what_was_done(tmp_path, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered), intrinsics_for(W, H))
    seen = []

    def stop_after_four(stamp, detection):
        seen.append(stamp)
        if len(seen) == 4:
            raise KeyboardInterrupt

    s = replay_bag.replay(src, tmp_path / "out", progress_stream=io.StringIO(),
                          on_frame=stop_after_four)
    assert s.stopped == "interrupted" and s.processed == 4
    assert [g[1] for g in output_borders(tmp_path / "out")] == seen


def test_intrinsics_changing_mid_bag_rebuild_the_detector(tmp_path, capsys, rendered):
    a = intrinsics_for(W, H)
    b = intrinsics_for(W, H, (-0.3, 0.1, 0.0, 0.0, 0.0))
    path = tmp_path / "in"
    with CameraBagWriter(path, a) as w:
        for i, (stamp, img) in enumerate(stamped(rendered)):
            w.intr = a if i < 5 else b
            w.frame(stamp, img)
    rc, out, err = run(capsys, path, tmp_path / "out")
    assert rc == 0, err
    assert "intrinsics changed 1×" in out
    expected = pure_detections(rendered[:5], a) + pure_detections(rendered[5:], b)
    assert_same_detections([g[3] for g in output_borders(tmp_path / "out")], expected)


class _FlakyDetector:
    """Raises on frame 2, returns NaN points on frame 3, otherwise a fixed detection."""

    def __init__(self, params, intr):
        self.n = 0

    def detect(self, image):
        from pipeline_servo.vision.detector import Detection

        self.n += 1
        if self.n == 2:
            raise RuntimeError("bug")
        b = np.array([[[-0.1, -0.3, 1], [-0.1, 0.3, 1]], [[0.1, -0.3, 1], [0.1, 0.3, 1]]])
        if self.n == 3:
            b = b * np.nan
        return Detection(b, 0.9, None, "detected")


def test_detector_errors_and_non_finite_borders_never_reach_the_output(tmp_path, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:4]), intrinsics_for(W, H))
    s = replay_bag.replay(src, tmp_path / "out", progress_stream=io.StringIO(),
                          detector_factory=_FlakyDetector)
    assert s.stopped is None and s.frames_read == 4
    assert s.undecodable == 1 and "detector error RuntimeError('bug')" in s.line()
    assert s.non_finite == 1 and s.no_pipe == 1 and s.detections == 2
    got = output_borders(tmp_path / "out")
    assert [g[1] for g in got] == [T0, T0 + 2 * DT_NS, T0 + 3 * DT_NS]
    assert got[1][3] is None and got[0][3] is not None and np.all(np.isfinite(got[2][3]))


# ------------------------------------------------------------------------------------ progress
class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_only_on_a_terminal():
    tty, pipe = _Tty(), io.StringIO()
    for stream in (tty, pipe):
        bar = replay_bag.Progress(10, stream)
        bar.update(5, force=True)
        bar.finish(10)
    assert "10/10 frames" in tty.getvalue() and "fps" in tty.getvalue()
    assert pipe.getvalue() == ""


def test_quiet_without_a_terminal(tmp_path, capsys, rendered):
    src = write_camera_bag(tmp_path / "in", stamped(rendered[:2]), intrinsics_for(W, H))
    _, _, err = run(capsys, src, tmp_path / "out")
    assert "\r" not in err and err == ""


# ------------------------------------------------------------------------------------ streaming
def test_memory_does_not_grow_with_the_bag_length(tmp_path):
    """Streaming: 10× more frames cost far less than 10× the memory (a reader or writer that kept
    the frames would grow by at least their size; rosbags keeps O(1) per MCAP chunk). The
    detector is replaced by a stand-in so that only the bag side is measured.

    Each peak is the smaller of two replays of the same bag: a table of the interpreter that
    grows once, whenever the process crosses its size (the interned strings, which
    ``pathlib`` fills: 1.9 MB after the detector tests), would otherwise count as growth of
    the run it happens in."""
    rng = np.random.default_rng(2)
    intr = intrinsics_for(160, 120)
    frame_bytes = 160 * 120 * 3
    peaks = {}
    for n in (30, 300):
        imgs = (cv2.resize(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), (160, 120))
                for _ in range(n))
        src = write_camera_bag(tmp_path / f"in{n}", ((T0 + i * DT_NS, im)
                                                     for i, im in enumerate(imgs)), intr)
        runs = []
        for k in range(2):
            tracemalloc.start()
            s = replay_bag.replay(src, tmp_path / f"out{n}_{k}", progress_stream=io.StringIO(),
                                  detector_factory=replay_bag.NoPipeDetector)  # the bag side
            runs.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()
            assert s.frames_read == n
        peaks[n] = min(runs)
    growth = peaks[300] - peaks[30]
    assert growth < 0.1 * 270 * frame_bytes, peaks


# ------------------------------------------------------------------------------------ live way
SAMPLE_BAGS = Path(__file__).resolve().parents[1] / "bags"


@pytest.fixture
def ros_ctx(monkeypatch):
    import os

    import rclpy

    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    c = rclpy.context.Context()
    rclpy.init(context=c, domain_id=100 + (os.getpid() + 53) % 100)
    yield c
    rclpy.try_shutdown(context=c)


@pytest.mark.ros
@pytest.mark.parametrize(("bag", "compressed"), [("pool_clear", False),
                                                 ("murky_compressed", True)])
def test_line_detector_under_bag_play_answers_like_replay_bag(ros_ctx, tmp_path, bag, compressed):
    """``ros2 bag play`` publishes the recorded CDR bytes: do that with rclpy and compare the
    node's /pipeline/borders with replay_bag's output for the same frames."""
    import time

    from geometry_msgs.msg import PolygonStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    from pipeline_servo.nodes.line_detector import LineDetectorNode
    from pipeline_servo.nodes.messages import borders_from_polygon, stamp_to_ns
    from pipeline_servo.nodes.qos import SENSOR_QOS

    n_frames = 8
    summary = replay_bag.replay(SAMPLE_BAGS / bag, tmp_path / "out", progress_stream=io.StringIO())
    assert summary.stopped is None
    expected = output_borders(tmp_path / "out")[:n_frames]

    node = LineDetectorNode(context=ros_ctx,
                            parameter_overrides=[Parameter("use_compressed", value=compressed)])
    player = Node("player", context=ros_ctx)
    ex = SingleThreadedExecutor(context=ros_ctx)
    ex.add_node(node)
    ex.add_node(player)
    got: list = []
    player.create_subscription(PolygonStamped, "/pipeline/borders", got.append, 10)
    image_topic = "/camera/image_raw/compressed" if compressed else "/camera/image_raw"
    pubs = {
        "/camera/camera_info": player.create_publisher(CameraInfo, "/camera/camera_info",
                                                       SENSOR_QOS),
        image_topic: player.create_publisher(CompressedImage if compressed else Image,
                                             image_topic, SENSOR_QOS),
    }

    def spin_until(pred, timeout=10.0):
        end = time.monotonic() + timeout
        while not pred():
            assert time.monotonic() < end, "timed out"
            ex.spin_once(timeout_sec=0.01)

    try:
        spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
        spin_until(lambda: player.count_publishers("/pipeline/borders") > 0)
        frames = 0
        with bagio.open_bag(SAMPLE_BAGS / bag) as r:
            conns = [c for c in r.connections if c.topic in pubs]
            for conn, _, raw in bagio.iter_messages(r, conns):
                pubs[conn.topic].publish(bytes(raw))  # the recorded bytes, as bag play does
                if conn.topic == "/camera/camera_info":
                    spin_until(lambda: node._camera is not None)
                    continue
                frames += 1
                spin_until(lambda n=frames: len(got) >= n)
                if frames == n_frames:
                    break
    finally:
        ex.shutdown()
        node.destroy_node()
        player.destroy_node()
    assert [stamp_to_ns(m.header.stamp) for m in got] == [e[1] for e in expected]
    assert [m.header.frame_id for m in got] == [e[2] for e in expected]
    for m, e in zip(got, expected, strict=True):
        b = borders_from_polygon(m)
        if e[3] is None:
            assert b is None
        else:
            np.testing.assert_array_equal(b.astype(np.float32), e[3].astype(np.float32))
