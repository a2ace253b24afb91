"""The simulator as a process: starts, registers on the graph, publishes, exits 0 on SIGINT."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def ros_env():
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(100 + (os.getpid() + 37) % 100)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(env, tmp_path, *extra):
    cmd = [sys.executable, "-m", "pipeline_servo.nodes.simulator", "--ros-args",
           "--params-file", str(REPO / "config" / "scenario_pool.yaml"),
           "-p", "mode:=realtime", "-p", "duration_s:=0.0", "-p", "wait_for_peers_s:=0.0",
           "-p", f"record_csv:={tmp_path / 'run.csv'}",
           "-p", f"summary_json:={tmp_path / 'sim.json'}", *extra]
    return subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _serve_until_exit(proc, ex, node, ctx) -> None:
    """Spin the probe ``node`` until the simulator ``proc`` ends (≤ 60 s), which must be with
    status 0; then stop everything (the simulator killed if it is still running)."""
    import rclpy

    try:
        deadline = time.monotonic() + 60.0
        while proc.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        out = proc.stdout.read().decode()
        assert proc.poll() == 0, out
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _probe_node(ros_env, name: str):
    """A node on a private context of the test's domain, playing the detector and the
    controllers: ``(ctx, node, borders publisher, wrench publisher, velocity_ref publisher)``."""
    import rclpy
    from geometry_msgs.msg import PolygonStamped, TwistStamped, WrenchStamped

    from pipeline_servo.nodes.qos import COMMAND_QOS

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node(name, context=ctx)
    return (ctx, node,
            node.create_publisher(PolygonStamped, "/pipeline/borders", COMMAND_QOS),
            node.create_publisher(WrenchStamped, "/control/wrench", COMMAND_QOS),
            node.create_publisher(TwistStamped, "/servo/velocity_ref", COMMAND_QOS))


def _run_lockstep_probe(ros_env, tmp_path, node, ctx, on_image, on_imu, *params) -> None:
    """The probe ``node`` answers the simulator's images (``on_image``) and IMU samples
    (``on_imu``; a second IMU subscriber stands for the other control loop the simulator waits
    for); the simulator runs in lockstep with ``params`` until it ends, with status 0. The
    camera is rendered in the simulator's process (``render_process`` false) unless ``params``
    say otherwise: the probes time their answers by the IMU samples around each image."""
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image, Imu

    from pipeline_servo.nodes.qos import RELIABLE_SENSOR_QOS

    node.create_subscription(Image, "/camera/image_raw", on_image, RELIABLE_SENSOR_QOS)
    node.create_subscription(Imu, "/imu/data", on_imu, RELIABLE_SENSOR_QOS)
    node.create_subscription(Imu, "/imu/data", lambda m: None, RELIABLE_SENSOR_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = _start(ros_env, tmp_path, "-p", "mode:=lockstep", "-p", "render_process:=false",
                  *params)
    _serve_until_exit(proc, ex, node, ctx)


def test_simulator_registers_publishes_and_exits_on_sigint(ros_env, tmp_path, monkeypatch):
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID"):
        monkeypatch.setenv(k, ros_env[k])
    import rclpy
    from geometry_msgs.msg import TwistWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import CameraInfo, Image, Imu

    from pipeline_servo.nodes.qos import RELIABLE_SENSOR_QOS

    proc = _start(ros_env, tmp_path)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("sim_probe", context=ctx)
        got: dict[str, list] = {k: [] for k in ("clock", "imu", "image", "info", "gt", "dvl")}
        node.create_subscription(TwistWithCovarianceStamped, "/dvl/twist",
                                 lambda m: got["dvl"].append(m), RELIABLE_SENSOR_QOS)
        node.create_subscription(Clock, "/clock", lambda m: got["clock"].append(m), 10)
        node.create_subscription(Imu, "/imu/data", lambda m: got["imu"].append(m),
                                 RELIABLE_SENSOR_QOS)
        node.create_subscription(Image, "/camera/image_raw", lambda m: got["image"].append(m),
                                 RELIABLE_SENSOR_QOS)
        node.create_subscription(CameraInfo, "/camera/camera_info",
                                 lambda m: got["info"].append(m), RELIABLE_SENSOR_QOS)
        node.create_subscription(Odometry, "/sim/ground_truth", lambda m: got["gt"].append(m),
                                 10)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        deadline = time.monotonic() + 30.0
        registered = False
        while time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.1)
            registered = registered or "simulator" in node.get_node_names()
            if registered and all(len(v) >= 3 for v in got.values()):
                break
            assert proc.poll() is None, proc.stdout.read().decode()
        assert registered, "simulator not on the graph"
        assert all(len(v) >= 3 for v in got.values()), {k: len(v) for k, v in got.items()}
        # sim time advances; IMU and images are stamped on the physics grid
        clocks = [m.clock.sec + 1e-9 * m.clock.nanosec for m in got["clock"]]
        assert clocks == sorted(clocks) and clocks[-1] > clocks[0]
        for m in got["clock"]:  # on the physics grid, at clock_rate_hz (10 Hz in scenario_pool)
            assert m.clock.nanosec % 100_000_000 == 0
        for m in got["imu"]:
            assert m.header.stamp.nanosec % 10_000_000 == 0
            q = m.orientation
            assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-9
        img = got["image"][-1]
        assert (img.encoding, img.width, img.height) == ("bgr8", 320, 240)  # scenario_pool
        assert len(img.data) == img.step * img.height
        info = got["info"][-1]
        assert info.distortion_model == "plumb_bob" and info.k[0] > 0 and len(info.d) == 5
        for m in got["dvl"]:  # 5 Hz, measurement stamps on the 0.2 s grid
            assert (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec) % 200_000_000 == 0
            assert m.twist.covariance[0] > 0.0 and m.twist.covariance[21] == -1.0
        gt = got["gt"][-1]
        assert gt.pose.pose.position.z < -1.0  # above the pipe, NED
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            pytest.fail("simulator did not exit within 5 s of SIGINT")
    out = proc.stdout.read().decode()
    assert rc == 0, out
    assert time.monotonic() - t0 < 5.0
    summary = json.loads((tmp_path / "sim.json").read_text())
    assert summary["interrupted"] and summary["images"] >= 3 and summary["steps"] > 0
    assert (tmp_path / "run.csv").read_text().startswith("t,p_x,p_y,p_z")


def test_simulator_refuses_invalid_parameters(ros_env, tmp_path):
    proc = _start(ros_env, tmp_path, "-p", "camera_rate_hz:=-3.0")
    rc = proc.wait(timeout=30.0)
    out = proc.stdout.read().decode()
    assert rc == 1
    assert "camera_rate_hz" in out


def test_lockstep_waits_for_each_answer_and_records_the_wrench(ros_env, tmp_path, monkeypatch):
    """A probe plays detector and controllers: every image gets (empty) borders, every control
    tick a wrench with the IMU's stamp. The run then ends by itself with no timeout, and the
    record holds the probe's wrench at every tick."""
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID"):
        monkeypatch.setenv(k, ros_env[k])
    from geometry_msgs.msg import PolygonStamped, WrenchStamped

    from pipeline_servo.nodes.messages import stamp_to_ns
    from pipeline_servo.tools.run_summary import read_run_csv

    ctx, node, pub_b, pub_w, _ = _probe_node(ros_env, "lockstep_probe")
    ticks: list[int] = []
    imu_stamps: list[int] = []

    def on_image(m):
        pub_b.publish(PolygonStamped(header=m.header))

    def on_imu(m):
        t = stamp_to_ns(m.header.stamp)
        imu_stamps.append(t)
        if t % 20_000_000 == 0:  # 50 Hz control ticks on the 100 Hz IMU grid
            w = WrenchStamped(header=m.header)
            w.wrench.force.z = 73.5 + (t // 20_000_000) % 7
            pub_w.publish(w)
            ticks.append(t)

    _run_lockstep_probe(ros_env, tmp_path, node, ctx, on_image, on_imu, "-p", "duration_s:=2.0",
                  "-p", "wait_for_peers_s:=20.0", "-p", "lockstep_timeout_s:=5.0")
    summary = json.loads((tmp_path / "sim.json").read_text())
    assert summary["ok"] and summary["finished"] and summary["peers_found"]
    assert summary["lockstep_timeouts"] == 0
    assert summary["images"] == 15  # 7 Hz over [0, 2] s, both ends included
    # every image's borders were waited for but the last one's (camera_latency_s = 0.05 s of
    # scenario_pool.yaml reaches past the end of the run): it may or may not have come yet
    assert summary["images"] - 1 <= summary["borders_received"] <= summary["images"]
    assert summary["detection_rate"] == 0.0
    rec = read_run_csv(tmp_path / "run.csv").columns
    assert len(rec["t"]) == 101  # 50 Hz over [0, 2] s
    expected_fz = 73.5 + (rec["t"] / 0.02).round() % 7
    assert (rec["F_z"] == expected_fz).all()
    # the record shows the borders the lockstep waited for: none before the first image's
    # (awaited camera_latency_s = 0.05 s after it, scenario_pool.yaml), the probe's empty
    # polygons after
    early = rec["t"] < 0.05
    assert np.isnan(rec["detected"][early]).all() and early.sum() == 3
    assert (rec["detected"][~early] == 0.0).all()
    assert len(ticks) == 101
    # every IMU sample once, in order (those between ticks go out with the next step's)
    assert imu_stamps == [k * 10_000_000 for k in range(201)]


def test_lockstep_without_answers_ends_after_consecutive_timeouts(ros_env, tmp_path):
    proc = _start(ros_env, tmp_path, "-p", "mode:=lockstep", "-p", "duration_s:=10.0",
                  "-p", "lockstep_timeout_s:=0.2", "-p", "max_consecutive_timeouts:=3")
    rc = proc.wait(timeout=60.0)
    assert rc == 1, proc.stdout.read().decode()
    summary = json.loads((tmp_path / "sim.json").read_text())
    assert not summary["ok"] and not summary["finished"]
    assert summary["lockstep_timeouts"] == 3
    assert "lockstep timeouts in a row" in summary["error"]


@pytest.mark.parametrize("record_servo", [True, False])
def test_lockstep_records_the_outer_loop_topics_of_each_tick(ros_env, tmp_path, monkeypatch,
                                                             record_servo):
    """A probe plays all controllers and publishes /servo/U, q, delta1 and velocity_ref of each
    tick only *after* its wrench (as the outer loop does, references first): the record still
    holds, at every tick, the values stamped with that tick. With ``record_servo_topics:
    false`` the simulator does not subscribe to them (the outer loop keeps its own record) and
    leaves those columns unknown."""
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID"):
        monkeypatch.setenv(k, ros_env[k])
    from geometry_msgs.msg import (
        AccelStamped,
        PolygonStamped,
        TwistStamped,
        Vector3Stamped,
        WrenchStamped,
    )

    from pipeline_servo.nodes.messages import stamp_to_ns
    from pipeline_servo.nodes.qos import COMMAND_QOS
    from pipeline_servo.tools.run_summary import read_run_csv

    ctx, node, pub_b, pub_w, pub_v = _probe_node(ros_env, "lockstep_probe")
    pub_vec = {n: node.create_publisher(Vector3Stamped, f"/servo/{n}", COMMAND_QOS)
               for n in ("U", "q", "delta1")}
    # the controllers' inputs the simulator checks for once an outer loop is on the graph
    node.create_subscription(PolygonStamped, "/pipeline/borders", lambda m: None, COMMAND_QOS)
    node.create_subscription(TwistStamped, "/servo/velocity_ref", lambda m: None, COMMAND_QOS)
    node.create_subscription(AccelStamped, "/servo/accel_ref", lambda m: None, COMMAND_QOS)

    def on_image(m):
        pub_b.publish(PolygonStamped(header=m.header))

    readers: list[int] = []

    def on_imu(m):
        t = stamp_to_ns(m.header.stamp)
        if t % 20_000_000:
            return
        n = t // 20_000_000
        if n == 10:
            readers.extend(node.count_subscribers(f"/servo/{name}") for name in
                           ("U", "q", "delta1", "velocity_ref"))
        pub_w.publish(WrenchStamped(header=m.header))
        time.sleep(0.01)  # the plot topics well after the wrench
        for i, name in enumerate(("U", "q", "delta1")):
            v = Vector3Stamped(header=m.header)
            v.vector.x = float(n + 1000 * i)
            pub_vec[name].publish(v)
        tw = TwistStamped(header=m.header)
        tw.twist.linear.x = float(-n)
        pub_v.publish(tw)

    _run_lockstep_probe(ros_env, tmp_path, node, ctx, on_image, on_imu, "-p", "duration_s:=1.0",
                  "-p", "wait_for_peers_s:=20.0", "-p", "lockstep_timeout_s:=5.0",
                  "-p", f"record_servo_topics:={str(record_servo).lower()}")
    summary = json.loads((tmp_path / "sim.json").read_text())
    assert summary["ok"] and summary["peers_found"] and summary["lockstep_timeouts"] == 0
    assert summary["counters"].get("servo_topics_late", 0) == 0
    rec = read_run_csv(tmp_path / "run.csv").columns
    n = (rec["t"] / 0.02).round()
    assert len(n) == 51
    if not record_servo:
        # the probe's own velocity_ref subscription is the only reader left
        assert readers == [0, 0, 0, 1]
        for c in ("U_x", "q_x", "delta1_x", "V_r_x"):
            assert np.isnan(rec[c]).all()
        return
    assert readers == [1, 1, 1, 2]
    assert (rec["U_x"] == n).all() and (rec["q_x"] == n + 1000).all()
    assert (rec["delta1_x"] == n + 2000).all() and (rec["V_r_x"] == -n).all()


def test_lockstep_camera_latency_waits_for_borders_only_after_it(ros_env, tmp_path,
                                                                 monkeypatch):
    """camera_latency_s = 50 ms: a probe answers each image only once it has seen an IMU sample
    of the two steps before image + 50 ms (a simulator that waited right after the image would
    never send it: lockstep timeouts), and no IMU sample stamped at or after image + 50 ms comes
    before the image's borders were sent."""
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID"):
        monkeypatch.setenv(k, ros_env[k])
    from geometry_msgs.msg import PolygonStamped, WrenchStamped

    from pipeline_servo.nodes.messages import stamp_to_ns

    latency = 50_000_000
    ctx, node, pub_b, pub_w, _ = _probe_node(ros_env, "latency_probe")
    images: dict[int, object] = {}  # image stamp -> header, until answered
    answered: list[int] = []
    early: list[tuple[int, int]] = []  # (IMU stamp, image stamp) sent before the borders

    def on_image(m):
        images[stamp_to_ns(m.header.stamp)] = m.header

    def on_imu(m):
        t = stamp_to_ns(m.header.stamp)
        early.extend((t, s) for s in images if t >= s + latency)
        # one of the two steps before image + latency is a control tick, whose IMU sample goes
        # out at once (that of a step without a tick goes out with the next step's)
        for s in [s for s in images if t >= s + latency - 20_000_000]:
            pub_b.publish(PolygonStamped(header=images.pop(s)))
            answered.append(s)
        if t % 20_000_000 == 0:
            pub_w.publish(WrenchStamped(header=m.header))

    _run_lockstep_probe(ros_env, tmp_path, node, ctx, on_image, on_imu, "-p", "duration_s:=1.0",
                  "-p", "wait_for_peers_s:=20.0", "-p", "lockstep_timeout_s:=2.0",
                  "-p", "camera_latency_s:=0.05")
    summary = json.loads((tmp_path / "sim.json").read_text())
    assert summary["ok"] and summary["lockstep_timeouts"] == 0
    assert summary["images"] == 8  # 7 Hz over [0, 1] s
    assert early == []
    # every image answered but the last (its latency reaches past the end of the run)
    assert len(answered) == 7 and answered == sorted(answered)


@pytest.mark.parametrize("latency", ["0.0", "0.05"])
def test_render_process_gives_the_same_images_and_record(ros_env, tmp_path, monkeypatch,
                                                         latency):
    """``render_process: true`` (the camera rendered in a child process, beside the loop): the
    images, their stamps and the run record are those of the in-process renderer, with and
    without a camera latency (the frame of a step may go out steps later, but before the
    lockstep waits for its borders)."""
    for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID"):
        monkeypatch.setenv(k, ros_env[k])
    import hashlib

    from geometry_msgs.msg import PolygonStamped, WrenchStamped

    from pipeline_servo.nodes.messages import stamp_to_ns

    runs = []
    for render_process in ("false", "true"):
        out = tmp_path / render_process
        out.mkdir()
        ctx, node, pub_b, pub_w, _ = _probe_node(ros_env, "render_probe")
        images: dict[int, str] = {}

        def on_image(m, images=images, pub_b=pub_b):
            images[stamp_to_ns(m.header.stamp)] = hashlib.sha256(bytes(m.data)).hexdigest()
            pub_b.publish(PolygonStamped(header=m.header))

        def on_imu(m, pub_w=pub_w):
            if stamp_to_ns(m.header.stamp) % 20_000_000 == 0:
                w = WrenchStamped(header=m.header)
                w.wrench.force.z = 70.0 + stamp_to_ns(m.header.stamp) * 1e-9
                pub_w.publish(w)

        _run_lockstep_probe(ros_env, out, node, ctx, on_image, on_imu, "-p", "duration_s:=1.5",
                            "-p", "wait_for_peers_s:=20.0", "-p", "lockstep_timeout_s:=5.0",
                            "-p", f"camera_latency_s:={latency}",
                            "-p", f"render_process:={render_process}")
        summary = json.loads((out / "sim.json").read_text())
        assert summary["ok"] and summary["lockstep_timeouts"] == 0
        runs.append((images, (out / "run.csv").read_bytes(), summary))
    (img_a, rec_a, sum_a), (img_b, rec_b, sum_b) = runs
    # 7 Hz, each frame at the first 100 Hz step at or after its nominal time
    assert sorted(img_a) == [-(-round(k * 1e9 / 7.0) // 10_000_000) * 10_000_000
                             for k in range(11)]
    assert img_b == img_a  # same frames, same stamps, same bytes
    assert rec_b == rec_a
    assert sum_a["images"] == sum_b["images"] == 11
    assert "camera_frames_unpublished_at_end" not in sum_b["counters"]
