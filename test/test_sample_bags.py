"""The committed sample bags: they open, hold the topics bags/README.md describes, and are what
``python -m pipeline_servo.tools.make_sample_bags`` regenerates."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline_servo.geometry import quat_to_R
from pipeline_servo.sim.pipe_geometry import Pipeline, desired_distance, lateral_and_height_errors
from pipeline_servo.tools import bagio, make_sample_bags
from pipeline_servo.tools.make_sample_bags import RUNS, SampleRun
from pipeline_servo.vision.render import Renderer

BAGS = Path(__file__).resolve().parents[1] / "bags"
NAV = {
    "/camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/dvl/twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
    "/sim/ground_truth": "nav_msgs/msg/Odometry",
}
BY_NAME = {r.name: r for r in RUNS}


def storage_files(path: Path) -> list[Path]:
    return sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))


def test_the_three_runs_are_committed_and_small():
    assert set(BY_NAME) == {"pool_clear", "murky_compressed", "pipe_lost"}
    total = 0
    for name in BY_NAME:
        files = storage_files(BAGS / name)
        assert len(files) == 1, name
        assert files[0].stat().st_size < 5e6, files[0]
        total += sum(f.stat().st_size for f in (BAGS / name).iterdir())
    assert total < 20e6
    readme = (BAGS / "README.md").read_text()
    for name in BY_NAME:
        assert name in readme
    assert "python -m pipeline_servo.tools.make_sample_bags --out bags/" in readme


@pytest.mark.parametrize("name", sorted(BY_NAME))
def test_topics_types_and_rates(name):
    run: SampleRun = BY_NAME[name]
    image_topic = "/camera/image_raw/compressed" if run.compressed else "/camera/image_raw"
    image_type = bagio.COMPRESSED_IMAGE_TYPE if run.compressed else bagio.IMAGE_TYPE
    with bagio.open_bag(BAGS / name) as r:
        topics = {n: (i.msgtype, i.msgcount) for n, i in r.topics.items()}
        assert {n: t for n, (t, _) in topics.items()} == {image_topic: image_type, **NAV}
        n_cam = int(run.duration_s * make_sample_bags.CAMERA_HZ) + 1
        n_phys = round(run.duration_s * make_sample_bags.PHYSICS_HZ) + 1
        assert topics[image_topic][1] == n_cam
        assert topics["/camera/camera_info"][1] == n_cam
        assert topics["/imu/data"][1] == n_phys
        assert topics["/sim/ground_truth"][1] == n_phys
        n_dvl = topics["/dvl/twist"][1]
        assert 0.8 * run.duration_s * make_sample_bags.DVL_HZ < n_dvl <= run.duration_s * 5 + 1
        assert bagio.select_image_topic(r).name == image_topic
        intr = bagio.first_camera_info(r, "/camera/camera_info")
        assert intr is not None and (intr.width, intr.height) == (run.width, run.height)
        assert intr.plumb_bob() == tuple(run.distortion)
        stamps = {}
        for conn, log_ns, raw in bagio.iter_messages(r, r.connections):
            msg = r.deserialize(raw, conn.msgtype)
            st = bagio.stamp_ns(msg.header)
            stamps.setdefault(conn.topic, []).append(st)
            if conn.topic == "/dvl/twist":
                assert log_ns >= st  # delivered after its measurement (latency)
            else:
                assert log_ns == st
            if conn.topic == image_topic and len(stamps[image_topic]) == 1:
                img = bagio.image_from_msg(msg, conn.msgtype)
                assert img.shape[:2] == (run.height, run.width)
                assert (img.ndim == 2) == run.mono
    for s in stamps.values():
        assert s == sorted(s)
    assert stamps[image_topic] == stamps["/camera/camera_info"]


def _camera_poses(name: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Ground-truth pose at every camera stamp."""
    truth, cams = {}, []
    wanted = ["/sim/ground_truth", "/camera/camera_info"]
    for topic, _, msg in bagio.read_topic(BAGS / name, wanted):
        st = bagio.stamp_ns(msg.header)
        if topic == "/sim/ground_truth":
            truth[st] = (bagio.vector3(msg.pose.pose.position),
                         quat_to_R(bagio.quaternion_xyzw(msg.pose.pose.orientation)))
        else:
            cams.append(st)
    return [truth[s] for s in cams]


def test_pipe_leaves_the_view_and_comes_back():
    run = BY_NAME["pipe_lost"]
    intr = make_sample_bags.intrinsics_for(run.width, run.height, run.distortion)
    r = Renderer(make_sample_bags.camera_model_for(intr))
    seen = [r.ground_truth(p, R).in_view for p, R in _camera_poses("pipe_lost")]
    assert seen[0] and seen[-1]
    lost = [i for i, s in enumerate(seen) if not s]
    assert len(lost) >= 14  # at least 2 s without the pipe at 7 Hz
    assert lost == list(range(lost[0], lost[-1] + 1))  # one excursion


def test_pool_run_converges_above_the_pipe():
    poses = _camera_poses("pool_clear")
    d_star = desired_distance(1.9901)
    first = lateral_and_height_errors(Pipeline(), poses[0][0], d_star)
    last = lateral_and_height_errors(Pipeline(), poses[-1][0], d_star)
    assert abs(first[0]) > 0.25 and abs(last[0]) < 0.02 and abs(last[1]) < 0.02


FLOAT_TOL = 1e-9
"""Relative tolerance of floating-point fields between the committed bags and a fresh run: the
generator is deterministic, but numpy's CPU-dispatched kernels (SIMD variants of exp, sin, ...)
may round the last bit differently on another machine (seen: 2e-16 m in a pose)."""
PIXEL_TOL = (2, 1e-3)
"""Images: at most this fraction of pixels may differ, by at most this many grey levels (a
last-bit pose difference can flip the rounding of a pixel; JPEG spreads it over its block)."""


def _compare(a, b, where: str) -> None:
    """Field by field: exact for integers and strings, within :data:`FLOAT_TOL` for floats."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.shape == b.shape and a.dtype == b.dtype, where
        if a.dtype.kind == "f":
            np.testing.assert_allclose(b, a, rtol=FLOAT_TOL, atol=FLOAT_TOL, err_msg=where)
        else:
            assert np.array_equal(a, b), where
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=FLOAT_TOL, abs=FLOAT_TOL), where
    elif isinstance(a, (int, str, bytes)) or a is None:
        assert a == b, where
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _compare(x, y, f"{where}[{i}]")
    else:  # a message
        for f in a.__dataclass_fields__:
            if f != "__msgtype__":
                _compare(getattr(a, f), getattr(b, f), f"{where}.{f}")


def _messages(path: Path) -> list[tuple[str, int, str, object]]:
    with bagio.open_bag(path) as r:
        return [(c.topic, log_ns, c.msgtype, r.deserialize(raw, c.msgtype))
                for c, log_ns, raw in bagio.iter_messages(r, r.connections)]


@pytest.mark.parametrize("name", sorted(BY_NAME))
def test_regeneration_reproduces_the_committed_bags(tmp_path, name):
    """The documented command reproduces the committed bags: the same messages in the same order
    with the same stamps, every field equal (floats to :data:`FLOAT_TOL`, images to
    :data:`PIXEL_TOL`). On the machine that wrote them the files are byte-identical too."""
    run = BY_NAME[name]
    path = make_sample_bags.generate(run, tmp_path)
    hint = ("regenerate with python -m pipeline_servo.tools.make_sample_bags --out bags/ "
            "--force")
    old, new = _messages(BAGS / run.name), _messages(path)
    assert [m[:3] for m in new] == [m[:3] for m in old], hint
    n_images = 0
    for i, ((topic, _, msgtype, a), (_, _, _, b)) in enumerate(zip(old, new, strict=True)):
        where = f"{name} message {i} on {topic}"
        if "image" in topic:
            ia = bagio.image_from_msg(a, msgtype).astype(int)
            ib = bagio.image_from_msg(b, msgtype).astype(int)
            d = np.abs(ia - ib)
            assert d.max() <= PIXEL_TOL[0] and (d > 0).mean() <= PIXEL_TOL[1], (where, hint)
            n_images += 1
            continue
        _compare(a, b, where)
    assert n_images == int(run.duration_s * make_sample_bags.CAMERA_HZ) + 1
