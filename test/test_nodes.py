"""In-process tests of the ROS 2 nodes: each node's outputs against its pure core's results.

Every test runs in a private rclpy Context on its own ROS domain, localhost only; the nodes are
built with ``parameter_overrides`` and spun by a SingleThreadedExecutor of that context. The
probe node publishes hand-built messages on the contract's topics and records the outputs.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import rclpy
import rclpy.context
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import (
    AccelStamped,
    PolygonStamped,
    TwistStamped,
    TwistWithCovarianceStamped,
    Vector3Stamped,
    WrenchStamped,
)
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, Imu

from pipeline_servo.control.features import (
    delta1,
    features_from_borders,
    propagate_features,
)
from pipeline_servo.control.outer_loop import (
    OuterLoopParams,
    compute_reference,
    step_delta2,
)
from pipeline_servo.geometry import (
    R_BODY_FROM_OPTICAL_DOWN,
    R_to_quat,
    euler_to_R,
)
from pipeline_servo.nodes.messages import (
    MessageError,
    accel_stamped_msg,
    borders_from_polygon,
    camera_info_msg,
    compressed_image_msg,
    dvl_msg,
    image_from_msg,
    image_msg,
    imu_from_msg,
    imu_msg,
    make_header,
    ns_to_stamp,
    polygon_from_borders,
    stamp_to_ns,
    twist_stamped_msg,
)
from pipeline_servo.nodes.qos import COMMAND_QOS, SENSOR_QOS, command_qos
from pipeline_servo.nodes.runtime import MessagePump, take_waiting
from pipeline_servo.sim.pipe_geometry import Pipeline, silhouette

pytestmark = pytest.mark.ros

DOMAIN = 100 + (os.getpid() + 37) % 100
R_BO = R_BODY_FROM_OPTICAL_DOWN
SEC = 1_000_000_000


# ------------------------------------------------------------------ fixtures and helpers
@pytest.fixture
def ctx(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    c = rclpy.context.Context()
    rclpy.init(context=c, domain_id=DOMAIN)
    yield c
    rclpy.try_shutdown(context=c)


class Rig:
    """A node under test plus a probe node, spun together by one executor.

    With ``Rig.pumped`` set (see ``test_nodes_on_the_message_pump``) the node under test runs on
    a :class:`MessagePump` instead, as in its process (``run_node``), and the probe on
    the executor; the two are spun in turn.
    """

    pumped = False

    def __init__(self, ctx: rclpy.context.Context, node: Node) -> None:
        self.node = node
        self.probe = Node("probe", context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.pump: MessagePump | None = None
        if self.pumped:
            self.pump = MessagePump(node)
        else:
            self.ex.add_node(node)
        self.ex.add_node(self.probe)
        self._pubs: dict[str, Any] = {}
        self.got: dict[str, list[Any]] = {}

    def pub(self, topic: str, msg: Any, qos: Any = COMMAND_QOS) -> None:
        if topic not in self._pubs:
            self._pubs[topic] = self.probe.create_publisher(type(msg), topic, qos)
            self.wait(lambda: self._pubs[topic].get_subscription_count() > 0)
            # the writer has matched the reader; give the reader time to match the writer
            # too, else a best-effort first sample can be dropped
            self.settle(0.05)
        self._pubs[topic].publish(msg)

    def listen(self, topic: str, msg_type: Any, qos: Any = COMMAND_QOS) -> list[Any]:
        box: list[Any] = []
        self.got[topic] = box
        self.probe.create_subscription(msg_type, topic, box.append, qos)
        return box

    def wait(self, pred: Callable[[], bool], timeout: float = 5.0) -> None:
        end = time.monotonic() + timeout
        while not pred():
            assert time.monotonic() < end, "timed out waiting for a condition"
            self.spin_once()

    def settle(self, seconds: float = 0.1) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin_once()

    def spin_once(self) -> None:
        if self.pump is None:
            self.ex.spin_once(timeout_sec=0.01)
        else:
            self.pump.pump(0.005)
            self.ex.spin_once(timeout_sec=0.005)

    def close(self) -> None:
        self.ex.shutdown()
        if self.pump is not None:
            self.pump.destroy()
        self.node.destroy_node()
        self.probe.destroy_node()


def border_points(pipe: Pipeline, p_C, R, s_values=(-0.7, 1.3)) -> np.ndarray:
    """Two points per exact silhouette border, normalized optical coordinates (z = 1)."""
    sil = silhouette(pipe, p_C, R)
    pts = np.empty((2, 2, 3))
    for i in range(2):
        for j, s in enumerate(s_values):
            X_C = R.T @ (sil.tangent_points_world[i] + s * pipe.direction - np.asarray(p_C))
            X_opt = R_BO.T @ X_C
            assert X_opt[2] > 0.0
            pts[i, j] = X_opt / X_opt[2]
    return pts.astype(np.float32).astype(float)  # what a Point32 carries over the wire


def imu(stamp_ns: int, R: np.ndarray, Omega) -> Imu:
    return imu_msg(stamp_ns, "base_link", R_to_quat(R), Omega)


def vec(v3) -> np.ndarray:
    return np.array([v3.x, v3.y, v3.z])


# ------------------------------------------------------------------ messages.py
def test_polygon_roundtrip_and_validation():
    pts = border_points(Pipeline(), (0.0, 0.2, -1.0), euler_to_R(0.05, 0.0, 0.2))
    msg = polygon_from_borders(make_header(7, "camera"), pts)
    back = borders_from_polygon(msg)
    np.testing.assert_allclose(back, pts, atol=1e-6)  # Point32 is float32
    empty = polygon_from_borders(make_header(7, "camera"), None)
    assert borders_from_polygon(empty) is None
    three = PolygonStamped()
    three.polygon.points = msg.polygon.points[:3]
    with pytest.raises(MessageError, match="0 or 4"):
        borders_from_polygon(three)
    bad_z = polygon_from_borders(make_header(7, "c"), pts * 2.0)
    with pytest.raises(MessageError, match="z = 1"):
        borders_from_polygon(bad_z)
    nan = polygon_from_borders(make_header(7, "c"), pts)
    nan.polygon.points[1].x = float("nan")
    with pytest.raises(MessageError, match="non-finite"):
        borders_from_polygon(nan)


@pytest.mark.parametrize("eul", [(0.0, 0.0, 0.0), (0.3, -0.2, 1.0), (-1.0, 0.7, -2.5)])
def test_imu_conversion_gives_R_and_gravity_in_body(eul):
    R = euler_to_R(*eul)
    s = imu_from_msg(imu(123 * SEC + 5, R, (0.1, -0.2, 0.3)))
    np.testing.assert_allclose(s.R, R, atol=1e-12)
    np.testing.assert_allclose(s.g_b, R.T @ np.array([0.0, 0.0, 1.0]), atol=1e-12)
    np.testing.assert_allclose(s.Omega, [0.1, -0.2, 0.3])
    assert s.stamp_ns == 123 * SEC + 5


def test_imu_without_orientation_is_refused():
    m = imu(0, np.eye(3), (0, 0, 0))
    m.orientation_covariance[0] = -1.0
    with pytest.raises(MessageError, match="no orientation"):
        imu_from_msg(m)
    m = imu(0, np.eye(3), (0, 0, 0))
    m.orientation.w = 0.0
    with pytest.raises(MessageError):
        imu_from_msg(m)


def test_stamp_roundtrip():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1234 * SEC + 567):
        assert stamp_to_ns(ns_to_stamp(ns)) == ns
    with pytest.raises(MessageError):
        ns_to_stamp(-1)


# ------------------------------------------------------------------ outer loop
def _outer(ctx, **overrides):
    from pipeline_servo.nodes.outer_loop import OuterLoopNode

    params = [Parameter(k, value=v) for k, v in overrides.items()]
    return OuterLoopNode(context=ctx, parameter_overrides=params)


def _outer_rig(ctx, **overrides) -> Rig:
    # the IMU watchdog (zero references stamped with the wall clock) only where tested
    overrides.setdefault("imu_timeout_s", 60.0)
    rig = Rig(ctx, _outer(ctx, **overrides))
    for topic, t in (("/servo/velocity_ref", TwistStamped), ("/servo/accel_ref", AccelStamped),
                     ("/servo/U", Vector3Stamped), ("/servo/q", Vector3Stamped),
                     ("/servo/delta1", Vector3Stamped)):
        rig.listen(topic, t)
    return rig


POSE = ((0.5, 0.3, -1.2), (0.08, -0.05, 0.25))  # camera centre (NED), (roll, pitch, yaw)


POSE_OMEGA = np.array([0.02, -0.03, 0.05])


def _send_pose_borders(rig: Rig, t0: int) -> tuple[PolygonStamped, np.ndarray, np.ndarray]:
    """Publish the exact borders seen from :data:`POSE` stamped ``t0``; (msg, R, Ω) for the
    IMU samples that follow."""
    p_C, eul = POSE
    R = euler_to_R(*eul)
    msg = polygon_from_borders(make_header(t0, "camera"),
                               border_points(Pipeline(), p_C, R))
    rig.pub("/pipeline/borders", msg)
    rig.settle(0.05)
    return msg, R, POSE_OMEGA.copy()


def test_outer_loop_matches_pure_core_on_frame_and_between_frames(ctx):
    rig = _outer_rig(ctx, sync_with_camera=False)
    try:
        t0 = 10 * SEC
        msg, R, Omega = _send_pose_borders(rig, t0)
        rig.pub("/imu/data", imu(t0, R, Omega), SENSOR_QOS)
        vel = rig.got["/servo/velocity_ref"]
        rig.wait(lambda: len(vel) >= 1 and len(rig.got["/servo/accel_ref"]) >= 1
                 and len(rig.got["/servo/delta1"]) >= 1)
        # the same computation with the pure core, on the same (float32) border points
        params = OuterLoopParams()
        f = features_from_borders(borders_from_polygon(msg), R_BO)
        g_b = R.T @ np.array([0.0, 0.0, 1.0])
        ref = compute_reference(params, f.U, f.q, g_b, Omega, np.zeros(2))
        assert stamp_to_ns(vel[0].header.stamp) == t0
        np.testing.assert_allclose(vec(vel[0].twist.linear), ref.V_r, atol=1e-9)
        np.testing.assert_allclose(vec(vel[0].twist.angular), ref.Omega_r, atol=1e-9)
        acc = rig.got["/servo/accel_ref"][0]
        assert stamp_to_ns(acc.header.stamp) == t0
        np.testing.assert_allclose(vec(acc.accel.linear), ref.dV_r, atol=1e-9)
        np.testing.assert_allclose(vec(acc.accel.angular), ref.dOmega_r, atol=1e-9)
        np.testing.assert_allclose(vec(rig.got["/servo/U"][0].vector), f.U, atol=1e-12)
        np.testing.assert_allclose(vec(rig.got["/servo/q"][0].vector), f.q, atol=1e-12)
        np.testing.assert_allclose(vec(rig.got["/servo/delta1"][0].vector),
                                   delta1(f.q, f.U, params.q_star), atol=1e-12)

        # an IMU sample between ticks (100 Hz IMU, 50 Hz loop) publishes nothing
        rig.pub("/imu/data", imu(t0 + 10_000_000, R, Omega), SENSOR_QOS)
        # the next tick, no new image: gyro propagation and one Eq. (15) step
        rig.pub("/imu/data", imu(t0 + 20_000_000, R, Omega), SENSOR_QOS)
        rig.wait(lambda: len(vel) >= 2)
        rig.settle(0.05)
        assert len(vel) == 2
        U1, q1 = propagate_features(f.U, f.q, Omega, 0.02)
        d2 = step_delta2(params, np.zeros(2), ref.delta1, 0.02)
        ref1 = compute_reference(params, U1, q1, g_b, Omega, d2)
        assert stamp_to_ns(vel[1].header.stamp) == t0 + 20_000_000
        np.testing.assert_allclose(vec(vel[1].twist.linear), ref1.V_r, atol=1e-9)
        np.testing.assert_allclose(vec(vel[1].twist.angular), ref1.Omega_r, atol=1e-9)
        np.testing.assert_allclose(vec(rig.got["/servo/accel_ref"][1].accel.linear), ref1.dV_r,
                                   atol=1e-9)
        np.testing.assert_allclose(rig.node.delta2_bar, d2, atol=1e-12)
    finally:
        rig.close()


def test_outer_loop_feature_latency_uses_borders_from_stamp_plus_latency(ctx):
    """feature_latency_s = 50 ms: borders stamped t0 are not used by the ticks at t0 .. t0 + 40
    ms (hold: no valid borders yet), and are used at t0 + 60 ms, propagated over 60 ms with the
    gyro, exactly as the pure core computes it."""
    rig = _outer_rig(ctx, sync_with_camera=False, feature_latency_s=0.05)
    try:
        t0 = 10 * SEC
        msg, R, Omega = _send_pose_borders(rig, t0)
        vel = rig.got["/servo/velocity_ref"]
        for k in range(4):
            rig.pub("/imu/data", imu(t0 + k * 20_000_000, R, Omega), SENSOR_QOS)
            rig.wait(lambda k=k: len(vel) > k and len(rig.got["/servo/U"]) > k)
        for m in vel[:3]:
            assert vec(m.twist.linear).tolist() == [0.0, 0.0, 0.0]  # hold, V_r = 0
        params = OuterLoopParams()
        f = features_from_borders(borders_from_polygon(msg), R_BO)
        U, q = propagate_features(f.U, f.q, Omega, 0.06)
        ref = compute_reference(params, U, q, R.T @ np.array([0.0, 0.0, 1.0]), Omega,
                                np.zeros(2))
        assert stamp_to_ns(vel[3].header.stamp) == t0 + 60_000_000
        np.testing.assert_allclose(vec(vel[3].twist.linear), ref.V_r, atol=1e-9)
        np.testing.assert_allclose(vec(vel[3].twist.angular), ref.Omega_r, atol=1e-9)
        np.testing.assert_allclose(vec(rig.got["/servo/U"][3].vector), U, atol=1e-12)
        assert rig.node.mode == "servoing"
    finally:
        rig.close()


def test_outer_loop_record_csv_holds_what_it_published(ctx, tmp_path):
    """record_csv: one flushed row per published tick, written as it goes (complete while the
    node runs), the values of the published messages exactly (the simulator's record merges it
    by stamp); an unwritable path is refused at start."""
    from pipeline_servo.tools.run_summary import SERVO_COLUMNS

    path = tmp_path / "outer.csv"
    rig = _outer_rig(ctx, sync_with_camera=False, record_csv=str(path))
    closed = False
    try:
        p_C, eul = POSE
        R = euler_to_R(*eul)
        Omega = np.array([0.02, -0.03, 0.05])
        t0 = 10 * SEC
        rig.pub("/pipeline/borders", polygon_from_borders(
            make_header(t0, "camera"), border_points(Pipeline(), p_C, R)))
        rig.settle(0.05)
        vel, d1 = rig.got["/servo/velocity_ref"], rig.got["/servo/delta1"]
        for k in range(3):
            rig.pub("/imu/data", imu(t0 + k * 20_000_000, R, Omega), SENSOR_QOS)
            rig.wait(lambda k=k: len(vel) > k and len(d1) > k)
        lines = path.read_text().splitlines()  # before shutdown: flushed per tick
        rig.close()
        closed = True
        assert path.read_text().splitlines() == lines
        assert lines[0].split(",") == list(SERVO_COLUMNS)
        rows = [[float(c) for c in line.split(",")] for line in lines[1:]]
        assert len(rows) == 3
        for k, row in enumerate(rows):
            assert round(row[0] * 1e9) == t0 + k * 20_000_000
            assert row[1:4] == vec(rig.got["/servo/U"][k].vector).tolist()
            assert row[7:10] == vec(d1[k].vector).tolist()
            assert row[10:13] == vec(vel[k].twist.linear).tolist()
            assert row[13:16] == vec(vel[k].twist.angular).tolist()
    finally:
        if not closed:
            rig.close()
    (tmp_path / "a_file").write_text("not a directory")
    with pytest.raises(ValueError, match="record_csv"):
        _outer(ctx, record_csv=str(tmp_path / "a_file" / "x.csv"))


def _announce_image(rig: Rig, t0: int) -> tuple[tuple[float, float, float], np.ndarray, int]:
    """Announce an image stamped ``t0`` (its ``camera_info``) seen from :data:`POSE`;
    (camera centre, R, t0) for the IMU samples and borders that follow."""
    p_C, eul = POSE
    info = CameraInfo(header=make_header(t0, "camera"), width=640, height=480)
    rig.pub("/camera/camera_info", info, SENSOR_QOS)
    rig.settle(0.05)
    return p_C, euler_to_R(*eul), t0


def test_outer_loop_waits_for_announced_borders(ctx):
    """sync_with_camera: a tick at t waits for the borders of an image announced at s <= t."""
    rig = _outer_rig(ctx, sync_with_camera=True, borders_wait_s=3.0)
    try:
        p_C, R, t0 = _announce_image(rig, 5 * SEC)
        rig.pub("/imu/data", imu(t0, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.settle(0.3)
        vel = rig.got["/servo/velocity_ref"]
        assert vel == []  # held back: the image of t0 has no borders yet
        msg = polygon_from_borders(make_header(t0, "camera"),
                                   border_points(Pipeline(), p_C, R))
        rig.pub("/pipeline/borders", msg)
        rig.wait(lambda: len(vel) >= 1)
        assert stamp_to_ns(vel[0].header.stamp) == t0
        assert rig.node.last_output is not None and rig.node.last_output.detected
        assert rig.node.mode == "servoing"
    finally:
        rig.close()


@pytest.mark.parametrize("max_waiting", [1, 3])
def test_outer_loop_later_ticks_wait_in_order_behind_announced_borders(ctx, max_waiting):
    """Ticks arriving while one waits for announced borders queue behind it (up to
    ``max_waiting_ticks``) and are served in order once the borders come, the oldest with them;
    with 1 (the vehicle default) a newer tick serves the waiting one with the borders it has."""
    rig = _outer_rig(ctx, sync_with_camera=True, borders_wait_s=3.0,
                     max_waiting_ticks=max_waiting)
    try:
        p_C, R, t0 = _announce_image(rig, 5 * SEC)
        vel = rig.got["/servo/velocity_ref"]
        outputs = []
        for k in range(3):
            rig.pub("/imu/data", imu(t0 + k * 20_000_000, R, (0.0, 0.0, 0.0)),
                    SENSOR_QOS)
            rig.settle(0.1)
            if rig.node.last_output is not None and (
                    not outputs or outputs[-1] is not rig.node.last_output):
                outputs.append(rig.node.last_output)
        if max_waiting == 1:
            # each newer tick served the waiting one without borders
            assert [stamp_to_ns(v.header.stamp) for v in vel] == \
                [t0, t0 + 20_000_000]
            assert rig.node.counters["borders_wait_superseded"] == 2
        else:
            assert vel == []  # all three wait: the first for the image, the others behind it
            assert len(rig.node._pending) == 3
        rig.pub("/pipeline/borders", polygon_from_borders(
            make_header(t0, "camera"), border_points(Pipeline(), p_C, R)))
        rig.wait(lambda: len(vel) >= 3)
        assert [stamp_to_ns(v.header.stamp) for v in vel] == \
            [t0 + k * 20_000_000 for k in range(3)]
        assert len(rig.node._pending) == 0
        if max_waiting == 1:
            assert rig.node.mode == "servoing"  # only the last tick had the borders
        else:
            assert rig.node.counters["borders_wait_superseded"] == 0
            assert rig.node.counters["borders_wait_timeouts"] == 0
            # the first tick used the image's borders: servoing references from t0 on
            assert np.linalg.norm(vec(vel[0].twist.linear)) > 0.0
    finally:
        rig.close()


def test_outer_loop_wait_timeout_serves_every_waiting_tick(ctx):
    """When announced borders do not come within ``borders_wait_s``, the waiting ticks are
    served in order with the borders they have, and the image is not waited for again."""
    rig = _outer_rig(ctx, sync_with_camera=True, borders_wait_s=0.2, max_waiting_ticks=5)
    try:
        _, R, t0 = _announce_image(rig, 5 * SEC)
        vel = rig.got["/servo/velocity_ref"]
        rig.pub("/imu/data", imu(t0, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.pub("/imu/data", imu(t0 + 20_000_000, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.wait(lambda: len(vel) >= 2)
        assert [stamp_to_ns(v.header.stamp) for v in vel] == [t0, t0 + 20_000_000]
        assert rig.node.counters["borders_wait_timeouts"] == 1
        rig.pub("/imu/data", imu(t0 + 40_000_000, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.wait(lambda: len(vel) >= 3)  # at once: the image was given up
        assert rig.node.counters["borders_wait_timeouts"] == 1
    finally:
        rig.close()


def test_outer_loop_takes_a_waiting_announcement_before_a_tick(ctx):
    """An image announcement received but not yet taken when the tick's IMU sample is handled
    still makes the tick wait for that image's borders (the event loop takes subscriptions one
    after the other, so it may have passed camera_info when the announcement arrived)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    rig = _outer_rig(ctx, sync_with_camera=True, borders_wait_s=3.0)
    try:
        p_C, eul = POSE
        R = euler_to_R(*eul)
        t0 = 7 * SEC
        info = CameraInfo(header=make_header(t0, "camera"), width=640, height=480)
        rig.pub("/camera/camera_info", info, SENSOR_QOS)  # not spun: stays queued
        ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, ctx.handle)
        ws.add_subscription(rig.node._sub_info.handle)
        ws.wait(5 * SEC)
        assert ws.is_ready("subscription", 0)
        rig.node._on_imu(imu(t0, R, (0.0, 0.0, 0.0)))
        assert len(rig.node._pending) == 1  # waits for the borders of the image at t0
        rig.settle(0.2)
        vel = rig.got["/servo/velocity_ref"]
        assert vel == []
        msg = polygon_from_borders(make_header(t0, "camera"),
                                   border_points(Pipeline(), p_C, R))
        rig.pub("/pipeline/borders", msg)
        rig.wait(lambda: len(vel) >= 1)
        assert stamp_to_ns(vel[0].header.stamp) == t0
        assert rig.node.last_output is not None and rig.node.last_output.detected
    finally:
        rig.close()


def test_outer_loop_failsafe_on_empty_polygons_and_recovery(ctx):
    rig = _outer_rig(ctx, sync_with_camera=False, feature_timeout_s=0.1)
    try:
        p_C, eul = POSE
        R = euler_to_R(*eul)
        Omega = np.array([0.01, 0.02, -0.03])
        g_b = R.T @ np.array([0.0, 0.0, 1.0])
        vel = rig.got["/servo/velocity_ref"]
        acc = rig.got["/servo/accel_ref"]
        t = 20 * SEC
        good = border_points(Pipeline(), p_C, R)
        rig.pub("/pipeline/borders", polygon_from_borders(make_header(t, "c"),
                                                          good))
        rig.settle(0.05)
        for k in range(10):  # 0.2 s of ticks with empty polygons after the first image
            if k > 0:
                rig.pub("/pipeline/borders",
                        polygon_from_borders(make_header(t, "c"), None))
                rig.settle(0.02)
            rig.pub("/imu/data", imu(t, R, Omega), SENSOR_QOS)
            rig.wait(lambda k=k: len(vel) >= k + 1)
            t += 20_000_000
        assert rig.node.mode == "hold_no_borders"
        k_omega = OuterLoopParams().k_omega
        # hold: no forward motion, only roll and pitch levelling
        np.testing.assert_allclose(vec(vel[-1].twist.linear), 0.0, atol=1e-15)
        w = vec(vel[-1].twist.angular)
        np.testing.assert_allclose(w, [-k_omega * g_b[1], k_omega * g_b[0], 0.0], atol=1e-12)
        np.testing.assert_allclose(vec(acc[-1].accel.linear), 0.0, atol=1e-15)
        g_dot = -np.cross(Omega, g_b)
        np.testing.assert_allclose(vec(acc[-1].accel.angular),
                                   [-k_omega * g_dot[1], k_omega * g_dot[0], 0.0], atol=1e-12)
        assert rig.node.counters["empty_borders"] >= 9
        st = rig.node.diag.build().status[0]
        kv = {v.key: v.value for v in st.values}
        assert st.level == DiagnosticStatus.WARN and kv["mode"] == "hold_no_borders"
        assert int(kv["imu.count"]) == 10 and int(kv["count.entered_hold_no_borders"]) == 1
        # recovery with fresh borders: servoing again, δ̄2 restarted from 0
        rig.pub("/pipeline/borders", polygon_from_borders(make_header(t, "c"),
                                                          good))
        rig.settle(0.05)
        n = len(vel)
        rig.pub("/imu/data", imu(t, R, Omega), SENSOR_QOS)
        rig.wait(lambda: len(vel) > n)
        assert rig.node.mode == "servoing"
        f = features_from_borders(borders_from_polygon(
            polygon_from_borders(make_header(t, "c"), good)), R_BO)
        ref = compute_reference(OuterLoopParams(), f.U, f.q, g_b, Omega, np.zeros(2))
        np.testing.assert_allclose(vec(vel[-1].twist.linear), ref.V_r, atol=1e-9)
    finally:
        rig.close()


def test_outer_loop_waits_in_hold_before_any_borders(ctx):
    rig = _outer_rig(ctx, sync_with_camera=False)
    try:
        R = euler_to_R(0.1, 0.0, 0.0)
        rig.pub("/imu/data", imu(SEC, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        vel = rig.got["/servo/velocity_ref"]
        rig.wait(lambda: len(vel) >= 1)
        np.testing.assert_allclose(vec(vel[0].twist.linear), 0.0, atol=1e-15)
        assert vec(vel[0].twist.angular)[0] < 0.0  # rolled right → roll back
        assert rig.node.mode == "waiting_for_borders"
    finally:
        rig.close()


def test_outer_loop_ignores_invalid_polygons_with_a_counter(ctx):
    rig = _outer_rig(ctx, sync_with_camera=False)
    try:
        bad = PolygonStamped(header=make_header(SEC, "c"))
        bad.polygon.points = polygon_from_borders(
            make_header(SEC, "c"), border_points(Pipeline(), *POSE[:1],
                                                 euler_to_R(*POSE[1]))).polygon.points[:3]
        rig.pub("/pipeline/borders", bad)
        rig.wait(lambda: rig.node.counters["invalid_borders"] == 1)
        rig.pub("/imu/data", imu(SEC, np.eye(3), (0.0, 0.0, 0.0)), SENSOR_QOS)
        vel = rig.got["/servo/velocity_ref"]
        rig.wait(lambda: len(vel) >= 1)
        assert rig.node.mode == "waiting_for_borders"
        np.testing.assert_allclose(vec(vel[0].twist.linear), 0.0, atol=1e-15)
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("name", "value"),
    [("k_u", -1.0), ("K1", [1.0, 2.0, 3.0]), ("K2", [0.0, 1.0]), ("q_star", [0.0, 0.0, 0.0]),
     ("mu_epsilon", 1.5), ("pipeline_direction", 0), ("feature_timeout_s", 0.0),
     ("v_r", float("nan"))],
)
def test_outer_loop_refuses_invalid_parameters(ctx, name, value):
    node = _outer(ctx, sync_with_camera=False)
    try:
        before = node.get_parameter(name).value
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful and res.reason
        after = node.get_parameter(name).value
        assert list(np.atleast_1d(after)) == list(np.atleast_1d(before))
    finally:
        node.destroy_node()


def test_outer_loop_refuses_invalid_override_at_start(ctx):
    with pytest.raises(rclpy.exceptions.InvalidParameterValueException):
        _outer(ctx, q_star=[0.0, 2.5, 0.0])


def test_outer_loop_runtime_gain_change_is_used(ctx):
    rig = _outer_rig(ctx, sync_with_camera=False)
    try:
        res = rig.node.set_parameters([Parameter("k_u", value=2.0), Parameter("v_r", value=0.3)])
        assert all(r.successful for r in res)
        msg, R, _ = _send_pose_borders(rig, SEC)
        rig.pub("/imu/data", imu(SEC, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        vel = rig.got["/servo/velocity_ref"]
        rig.wait(lambda: len(vel) >= 1)
        f = features_from_borders(borders_from_polygon(msg), R_BO)
        ref = compute_reference(OuterLoopParams(k_u=2.0, v_r=0.3), f.U, f.q,
                                R.T @ np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(2))
        np.testing.assert_allclose(vec(vel[0].twist.angular), ref.Omega_r, atol=1e-9)
        np.testing.assert_allclose(vec(vel[0].twist.linear), ref.V_r, atol=1e-9)
    finally:
        rig.close()




# ------------------------------------------------------------------ command durability
_COMMAND_TOPICS = {  # node factory → (published, subscribed) command topics
    "outer_loop": (("/servo/velocity_ref", "/servo/accel_ref"), ("/pipeline/borders",)),
    "inner_loop": (("/control/wrench",), ("/servo/velocity_ref", "/servo/accel_ref")),
    "line_detector": (("/pipeline/borders",), ()),
}


def _command_node(ctx, name: str, **overrides):
    if name == "outer_loop":
        return _outer(ctx, **overrides)
    if name == "inner_loop":
        return _inner(ctx, **overrides)
    from pipeline_servo.nodes.line_detector import LineDetectorNode

    return LineDetectorNode(context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])


@pytest.mark.parametrize("durability", ["volatile", "transient_local"])
@pytest.mark.parametrize("name", sorted(_COMMAND_TOPICS))
def test_command_endpoints_follow_command_durability(ctx, name, durability):
    from rclpy.qos import DurabilityPolicy

    want = {"volatile": DurabilityPolicy.VOLATILE,
            "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}[durability]
    node = _command_node(ctx, name, command_durability=durability)
    try:
        pubs, subs = _COMMAND_TOPICS[name]
        me = node.get_name()
        for topic in pubs:
            infos = [i for i in node.get_publishers_info_by_topic(topic) if i.node_name == me]
            assert len(infos) == 1 and infos[0].qos_profile.durability == want, topic
        for topic in subs:
            infos = [i for i in node.get_subscriptions_info_by_topic(topic)
                     if i.node_name == me]
            assert len(infos) == 1 and infos[0].qos_profile.durability == want, topic
    finally:
        node.destroy_node()


def test_command_durability_is_validated(ctx):
    with pytest.raises(Exception, match="command_durability"):
        _outer(ctx, command_durability="durable")


@pytest.mark.parametrize("durability", ["volatile", "transient_local"])
def test_late_outer_loop_gets_earlier_borders_only_when_transient_local(ctx, durability):
    """``command_durability: transient_local`` (the lockstep scenarios): an outer loop whose
    borders subscription matches the detector's publisher after borders were published still
    gets them; volatile (the default) does not, which is what made a lockstep run differ
    when the first borders were lost to a late DDS match."""
    probe = Node("late_probe", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(probe)
    pub = probe.create_publisher(PolygonStamped, "/pipeline/borders",
                                 command_qos(durability))
    p_C, eul = POSE
    t0 = 3 * SEC
    pub.publish(polygon_from_borders(make_header(t0, "camera"),
                                     border_points(Pipeline(), p_C, euler_to_R(*eul))))
    node = _outer(ctx, command_durability=durability, sync_with_camera=False,
                  imu_timeout_s=60.0)
    ex.add_node(node)
    try:
        end = time.monotonic() + 1.0
        while time.monotonic() < end and not node._borders:
            ex.spin_once(timeout_sec=0.01)
        assert pub.get_subscription_count() == 1  # matched either way
        stamps = [s for s, _ in node._borders]
        assert stamps == ([t0] if durability == "transient_local" else [])
    finally:
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()


# ------------------------------------------------------------------ inner loop
def _inner(ctx, **overrides):
    from pipeline_servo.nodes.inner_loop import InnerLoopNode

    params = [Parameter(k, value=v) for k, v in overrides.items()]
    return InnerLoopNode(context=ctx, parameter_overrides=params)


def _inner_rig(ctx, **overrides) -> Rig:
    # the reference watchdog (hold wrenches stamped with the wall clock) only where tested
    overrides.setdefault("ref_timeout_s", 60.0)
    rig = Rig(ctx, _inner(ctx, **overrides))
    rig.listen("/control/wrench", WrenchStamped)
    return rig


def _pure_inner(**overrides):
    from pipeline_servo.nodes.inner_loop import PARAMS, build_controller

    values = {s.name: s.default for s in PARAMS}
    values.update(overrides)
    return build_controller(values)


def dvl(stamp_ns: int, V) -> TwistWithCovarianceStamped:
    return dvl_msg(stamp_ns, "base_link", V)


def send_ref(rig: Rig, stamp_ns: int, V_r, W_r, dV_r, dW_r, accel_first=False) -> None:
    vel = twist_stamped_msg(stamp_ns, "base_link", V_r, W_r)
    acc = accel_stamped_msg(stamp_ns, "base_link", dV_r, dW_r)
    for topic, m in ((("/servo/accel_ref", acc), ("/servo/velocity_ref", vel)) if accel_first
                     else (("/servo/velocity_ref", vel), ("/servo/accel_ref", acc))):
        rig.pub(topic, m)


def test_inner_loop_matches_pure_core_with_integrals(ctx):
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    gains = {"K_iV": [14.5, 41.8, 48.0], "K_iOmega": [9.7, 12.5, 7.0]}
    rig = _inner_rig(ctx, **gains)
    try:
        ctrl = _pure_inner(**gains)
        rng = np.random.default_rng(3)
        t = 30 * SEC
        state = InnerLoopState()
        out = rig.got["/control/wrench"]
        V = np.array([0.4, -0.05, 0.02])
        for k in range(3):
            R = euler_to_R(*(0.1 * rng.standard_normal(3)))
            W = 0.05 * rng.standard_normal(3)
            ref = Reference(V_r=np.array([0.5, 0.01, -0.02]) + 0.05 * rng.standard_normal(3),
                            Omega_r=0.05 * rng.standard_normal(3),
                            dV_r=0.1 * rng.standard_normal(3),
                            dOmega_r=0.1 * rng.standard_normal(3))
            if k == 0:
                rig.pub("/dvl/twist", dvl(t, V), SENSOR_QOS)
            rig.pub("/imu/data", imu(t, R, W), SENSOR_QOS)
            rig.settle(0.03)
            send_ref(rig, t, ref.V_r, ref.Omega_r, ref.dV_r, ref.dOmega_r, accel_first=k == 1)
            rig.wait(lambda k=k: len(out) >= k + 1)
            w, state = ctrl.step(ref, V, W, R.T @ np.array([0.0, 0.0, 1.0]),
                                 0.0 if k == 0 else 0.02, state)
            assert stamp_to_ns(out[k].header.stamp) == t
            np.testing.assert_allclose(vec(out[k].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(vec(out[k].wrench.torque)[1:], w.Gamma_c[1:],
                                       rtol=1e-12, atol=1e-9)
            assert vec(out[k].wrench.torque)[0] == 0.0  # Gamma_max roll = 0 (Girona 500)
            t += 20_000_000
        assert np.any(state.z_V != 0.0)
        np.testing.assert_allclose(rig.node.state.z_V, state.z_V, rtol=1e-12)
        np.testing.assert_allclose(rig.node.state.z_Omega[1:], state.z_Omega[1:], rtol=1e-12)
        assert rig.node.mode == "tracking"
    finally:
        rig.close()


def test_inner_loop_trigger_imu_uses_the_previous_ticks_reference(ctx):
    """trigger imu: a tick on each IMU sample of the 50 Hz grid with the references of the
    previous tick — none before the first (hold wrench), waited for when they are late — and the
    wrench stamped with the IMU sample, against the pure core."""
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    gains = {"K_iV": [14.5, 41.8, 48.0], "K_iOmega": [9.7, 12.5, 7.0]}
    rig = _inner_rig(ctx, trigger="imu", imu_match_timeout_s=5.0, **gains)
    try:
        ctrl = _pure_inner(**gains)
        out = rig.got["/control/wrench"]
        t0 = 50 * SEC
        V = np.array([0.3, -0.02, 0.01])
        R = euler_to_R(0.05, -0.1, 0.3)
        W = np.array([0.01, -0.02, 0.03])
        g_b = R.T @ np.array([0.0, 0.0, 1.0])
        refs = [Reference(V_r=np.array([0.5, 0.01 * k, 0.0]), Omega_r=np.array([0.0, 0.0, 0.02]),
                          dV_r=np.array([0.01, 0.0, 0.0]), dOmega_r=np.zeros(3))
                for k in range(2)]
        rig.pub("/dvl/twist", dvl(t0, V), SENSOR_QOS)
        rig.settle(0.03)
        rig.pub("/imu/data", imu(t0, R, W), SENSOR_QOS)  # first tick: no reference
        rig.wait(lambda: len(out) >= 1)
        hold, _ = ctrl.step(Reference.zero(), V, W, g_b, 0.0, InnerLoopState())
        assert stamp_to_ns(out[0].header.stamp) == t0
        np.testing.assert_allclose(vec(out[0].wrench.force), hold.F_c, rtol=1e-12, atol=1e-9)
        send_ref(rig, t0, *(refs[0].V_r, refs[0].Omega_r, refs[0].dV_r, refs[0].dOmega_r))
        rig.settle(0.03)
        assert len(out) == 1  # a reference alone computes nothing
        rig.pub("/imu/data", imu(t0 + 10_000_000, R, W), SENSOR_QOS)  # between ticks
        rig.pub("/imu/data", imu(t0 + 20_000_000, R, W), SENSOR_QOS)
        rig.wait(lambda: len(out) >= 2)
        w1, state = ctrl.step(refs[0], V, W, g_b, 0.0, InnerLoopState())
        assert stamp_to_ns(out[1].header.stamp) == t0 + 20_000_000
        np.testing.assert_allclose(vec(out[1].wrench.force), w1.F_c, rtol=1e-12, atol=1e-9)
        # the next tick comes before the references of t0 + 20 ms: it waits for them
        rig.pub("/imu/data", imu(t0 + 40_000_000, R, W), SENSOR_QOS)
        rig.settle(0.2)
        assert len(out) == 2
        send_ref(rig, t0 + 20_000_000,
                 *(refs[1].V_r, refs[1].Omega_r, refs[1].dV_r, refs[1].dOmega_r))
        rig.wait(lambda: len(out) >= 3)
        w2, state = ctrl.step(refs[1], V, W, g_b, 0.02, state)
        assert stamp_to_ns(out[2].header.stamp) == t0 + 40_000_000
        np.testing.assert_allclose(vec(out[2].wrench.force), w2.F_c, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(vec(out[2].wrench.torque)[1:], w2.Gamma_c[1:], rtol=1e-12,
                                   atol=1e-9)
        np.testing.assert_allclose(rig.node.state.z_V, state.z_V, rtol=1e-12)
        assert rig.node.counters["reference_match_timeouts"] == 0
        assert rig.node.counters["ticks_without_reference"] == 1
    finally:
        rig.close()


def test_inner_loop_trigger_imu_late_reference_times_out_to_the_newest(ctx):
    """trigger imu: when the previous tick's references never come, the tick is served after
    imu_match_timeout_s with the newest references kept, and counted."""
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    rig = _inner_rig(ctx, trigger="imu", imu_match_timeout_s=0.1)
    try:
        ctrl = _pure_inner()
        out = rig.got["/control/wrench"]
        t0 = 60 * SEC
        V, R, W = np.array([0.2, 0.0, 0.0]), np.eye(3), np.zeros(3)
        ref = Reference(V_r=np.array([0.4, 0.0, 0.0]), Omega_r=np.zeros(3), dV_r=np.zeros(3),
                        dOmega_r=np.zeros(3))
        rig.pub("/dvl/twist", dvl(t0, V), SENSOR_QOS)
        send_ref(rig, t0 - 40_000_000, ref.V_r, ref.Omega_r, ref.dV_r, ref.dOmega_r)
        rig.settle(0.03)
        rig.pub("/imu/data", imu(t0 - 20_000_000, R, W), SENSOR_QOS)  # first tick
        rig.wait(lambda: len(out) >= 1)
        rig.pub("/imu/data", imu(t0, R, W), SENSOR_QOS)  # needs t0 - 20 ms: never sent
        rig.settle(0.05)
        assert len(out) == 1
        rig.wait(lambda: len(out) >= 2, timeout=3.0)
        w, _ = ctrl.step(ref, V, W, np.array([0.0, 0.0, 1.0]), 0.0, InnerLoopState())
        assert stamp_to_ns(out[1].header.stamp) == t0
        np.testing.assert_allclose(vec(out[1].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
        assert rig.node.counters["reference_match_timeouts"] == 1
    finally:
        rig.close()


def test_inner_loop_reference_waits_for_its_imu_sample(ctx):
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    rig = _inner_rig(ctx, imu_match_timeout_s=5.0)
    try:
        t = 40 * SEC
        V = np.array([0.3, 0.0, 0.0])
        R_old, R_new = euler_to_R(0.0, 0.0, 0.0), euler_to_R(0.2, -0.1, 0.4)
        rig.pub("/dvl/twist", dvl(t, V), SENSOR_QOS)
        rig.pub("/imu/data", imu(t - 10_000_000, R_old, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.settle(0.03)
        ref = Reference(V_r=np.array([0.5, 0.0, 0.0]), Omega_r=np.zeros(3),
                        dV_r=np.zeros(3), dOmega_r=np.zeros(3))
        send_ref(rig, t, ref.V_r, ref.Omega_r, ref.dV_r, ref.dOmega_r)
        rig.settle(0.2)
        out = rig.got["/control/wrench"]
        assert out == []  # its IMU sample (stamp t) is not in yet
        rig.pub("/imu/data", imu(t, R_new, (0.01, 0.0, 0.0)), SENSOR_QOS)
        rig.wait(lambda: len(out) >= 1)
        w, _ = _pure_inner().step(ref, V, np.array([0.01, 0.0, 0.0]),
                                  R_new.T @ np.array([0.0, 0.0, 1.0]), 0.0, InnerLoopState())
        np.testing.assert_allclose(vec(out[0].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
        assert rig.node.counters["imu_not_matched"] == 0
    finally:
        rig.close()


def test_inner_loop_without_dvl_holds(ctx):
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    rig = _inner_rig(ctx)
    try:
        t = 50 * SEC
        R = euler_to_R(0.05, 0.1, 0.0)
        W = np.array([0.02, -0.01, 0.03])
        rig.pub("/imu/data", imu(t, R, W), SENSOR_QOS)
        rig.settle(0.03)
        send_ref(rig, t, (1.0, 0.0, 0.0), (0.0, 0.0, 0.1), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        out = rig.got["/control/wrench"]
        rig.wait(lambda: len(out) >= 1)
        assert rig.node.mode == "hold_no_dvl"
        w, _ = _pure_inner().step(Reference.zero(), np.zeros(3), W,
                                  R.T @ np.array([0.0, 0.0, 1.0]), 0.0, InnerLoopState())
        np.testing.assert_allclose(vec(out[0].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(vec(out[0].wrench.torque)[1:], w.Gamma_c[1:], atol=1e-9)
        # the hold keeps the buoyancy compensation: F_c = -F_gb pushes down (FRD z > 0)
        assert vec(out[0].wrench.force)[2] > 50.0
    finally:
        rig.close()


def test_inner_loop_takes_a_waiting_dvl_sample_before_computing(ctx):
    """A DVL sample received but not yet taken when the references complete is used.

    The event loop takes messages subscription by subscription; the DVL sample of a lockstep
    tick may arrive while it is past the DVL subscription and before it takes the references.
    """
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    rig = _inner_rig(ctx)
    try:
        t = 60 * SEC
        R = euler_to_R(0.02, -0.03, 0.5)
        W = np.array([0.01, 0.02, -0.01])
        V_old, V_new = np.array([0.1, 0.0, 0.0]), np.array([0.35, -0.04, 0.02])
        rig.pub("/dvl/twist", dvl(t - 200_000_000, V_old), SENSOR_QOS)
        rig.pub("/imu/data", imu(t, R, W), SENSOR_QOS)
        rig.wait(lambda: rig.node._dvl is not None and len(rig.node._imu) == 1)
        rig.pub("/dvl/twist", dvl(t, V_new), SENSOR_QOS)  # not spun: stays queued
        ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, ctx.handle)
        ws.add_subscription(rig.node._dvl_sub.handle)
        ws.wait(5 * SEC)
        assert ws.is_ready("subscription", 0)
        assert rig.node._dvl[0] == t - 200_000_000
        ref = Reference(V_r=np.array([0.5, 0.0, 0.0]), Omega_r=np.array([0.0, 0.0, 0.05]),
                        dV_r=np.zeros(3), dOmega_r=np.zeros(3))
        rig.node._on_vel(twist_stamped_msg(t, "base_link", ref.V_r, ref.Omega_r))
        rig.node._on_acc(accel_stamped_msg(t, "base_link", ref.dV_r, ref.dOmega_r))
        out = rig.got["/control/wrench"]
        rig.wait(lambda: len(out) >= 1)
        assert rig.node._dvl[0] == t
        w, _ = _pure_inner().step(ref, V_new, W, R.T @ np.array([0.0, 0.0, 1.0]), 0.0,
                                  InnerLoopState())
        np.testing.assert_allclose(vec(out[0].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
    finally:
        rig.close()


def test_inner_loop_watchdog_holds_without_references(ctx):
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    rig = _inner_rig(ctx, ref_timeout_s=0.05)
    try:
        R = euler_to_R(0.0, 0.05, 0.0)
        W = np.array([0.0, 0.01, 0.0])
        V = np.array([0.2, 0.0, 0.0])
        rig.pub("/dvl/twist", dvl(SEC, V), SENSOR_QOS)
        rig.pub("/imu/data", imu(SEC, R, W), SENSOR_QOS)
        out = rig.got["/control/wrench"]
        rig.wait(lambda: rig.node.mode == "hold_no_reference")
        n = len(out)
        rig.wait(lambda: len(out) > n)
        w, _ = _pure_inner().step(Reference.zero(), V, W, R.T @ np.array([0.0, 0.0, 1.0]), 0.0,
                                  InnerLoopState())
        np.testing.assert_allclose(vec(out[-1].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
    finally:
        rig.close()


def test_inner_loop_saturates_and_drops_roll(ctx):
    rig = _inner_rig(ctx, F_max=[10.0, 10.0, 10.0], Gamma_max=[0.0, 1.0, 1.0],
                     roll_actuated=True)
    try:
        t = 60 * SEC
        R = euler_to_R(0.3, 0.2, 0.0)
        rig.pub("/dvl/twist", dvl(t, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.pub("/imu/data", imu(t, R, (0.2, 0.1, 0.3)), SENSOR_QOS)
        rig.settle(0.03)
        send_ref(rig, t, (1.0, 0.5, 0.5), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        out = rig.got["/control/wrench"]
        rig.wait(lambda: len(out) >= 1)
        F, G = vec(out[0].wrench.force), vec(out[0].wrench.torque)
        np.testing.assert_allclose(np.abs(F), 10.0)  # every axis asks for more than 10 N
        assert G[0] == 0.0
        assert np.all(np.abs(G[1:]) <= 1.0)
    finally:
        rig.close()


@pytest.mark.parametrize(
    ("name", "value"),
    [("K_V", [0.0, 1.0, 1.0]), ("K_iV", [-1.0, 0.0, 0.0]), ("mass", -5.0),
     ("J", [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0]), ("F_max", [1.0, 2.0]),
     ("buoyancy_ratio", 3.0), ("D_Vq", [float("inf"), 0.0, 0.0])],
)
def test_inner_loop_refuses_invalid_parameters(ctx, name, value):
    node = _inner(ctx)
    try:
        before = node.get_parameter(name).value
        res = node.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful and res.reason
        assert list(np.atleast_1d(node.get_parameter(name).value)) == \
            list(np.atleast_1d(before))
    finally:
        node.destroy_node()


# ------------------------------------------------------------------ tick grid
@pytest.mark.parametrize("rate_hz", [50.0, 30.0, 7.0, 100.0])
def test_tick_grid_agrees_with_the_simulator_schedule(rate_hz):
    """The outer loop and the simulator pick the same IMU samples as control ticks."""
    from pipeline_servo.nodes.outer_loop import TickGrid
    from pipeline_servo.sim.sensors import SampleSchedule

    grid, sched = TickGrid(rate_hz), SampleSchedule(rate_hz, "control")
    stamps = [k * 10_000_000 for k in range(1000)]  # 100 Hz physics/IMU, 10 s
    ours = [t for t in stamps if grid.due(t)]
    theirs = [t for t in stamps if sched.due(t)]
    assert ours == theirs
    assert len(ours) == pytest.approx(10 * rate_hz, abs=1)


def test_tick_grid_is_anchored_at_zero_not_at_the_first_sample():
    from pipeline_servo.nodes.outer_loop import TickGrid

    grid = TickGrid(50.0)
    stamps = [k * 10_000_000 for k in range(3, 12)]  # first sample seen: 30 ms
    assert [t for t in stamps if grid.due(t)] == [40_000_000, 60_000_000, 80_000_000,
                                                  100_000_000]
    grid = TickGrid(50.0)
    # IMU at an arbitrary phase (5 ms): one tick per grid interval, at the first sample after
    # each grid time; grid times before the first sample are not ticks
    stamps = [5_000_000 + k * 10_000_000 for k in range(8)]
    assert [t for t in stamps if grid.due(t)] == [25_000_000, 45_000_000, 65_000_000]
    # a gap skips the missed grid times
    assert not grid.due(70_000_000) and grid.due(200_000_000) and not grid.due(210_000_000)


# ------------------------------------------------------------------ per-message cost
def test_controller_nodes_per_message_cost(ctx, capsys):
    """Callback cost of one control tick (outer loop) and one wrench (inner loop).

    The callbacks are called directly (no transport), 250 ticks each; the numbers are printed
    (``pytest -s``), not asserted. What is asserted: every tick produced its output.
    """
    outer = _outer(ctx, sync_with_camera=False)
    inner = _inner(ctx)
    try:
        p_C, eul = POSE
        R = euler_to_R(*eul)
        borders = polygon_from_borders(make_header(0, "c"),
                                       border_points(Pipeline(), p_C, R))
        n = 250
        t_outer = []
        for k in range(n):
            t = k * 20_000_000
            if k % 7 == 0:
                borders.header = make_header(t, "c")
                outer._on_borders(borders)
            m = imu(t, R, (0.01, 0.0, 0.02))
            t0 = time.perf_counter_ns()
            outer._on_imu(m)
            t_outer.append(time.perf_counter_ns() - t0)
        assert outer.counters["ticks"] == n and outer.mode == "servoing"
        t_inner = []
        inner._on_dvl(dvl(0, (0.5, 0.0, 0.0)))
        for k in range(n):
            t = k * 20_000_000
            inner._on_imu(imu(t, R, (0.01, 0.0, 0.02)))
            vel = twist_stamped_msg(t, "base_link", (0.5, 0.0, 0.0), (0.0, 0.0, 0.1))
            acc = accel_stamped_msg(t, "base_link", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            if k % 25 == 0:
                inner._on_dvl(dvl(t, (0.5, 0.0, 0.0)))
            t0 = time.perf_counter_ns()
            inner._on_vel(vel)
            inner._on_acc(acc)
            t_inner.append(time.perf_counter_ns() - t0)
        assert inner.counters["wrenches"] == n and inner.mode == "tracking"
        with capsys.disabled():
            print(f"\nouter_loop tick: median {np.median(t_outer) / 1e3:.0f} µs, "
                  f"p95 {np.percentile(t_outer, 95) / 1e3:.0f} µs; inner_loop wrench: median "
                  f"{np.median(t_inner) / 1e3:.0f} µs, "
                  f"p95 {np.percentile(t_inner, 95) / 1e3:.0f} µs")
    finally:
        outer.destroy_node()
        inner.destroy_node()


def test_outer_loop_rives_borrelly_matches_pure_core(ctx):
    from pipeline_servo.control.features import ImageFeatures
    from pipeline_servo.control.rives_borrelly import (
        RivesBorrellyParams,
        RivesBorrellyState,
        desired_lines,
        rives_borrelly_step,
    )
    from pipeline_servo.geometry import so3_exp

    rig = _outer_rig(ctx, sync_with_camera=False, controller="rives_borrelly")
    try:
        p_C, eul = POSE
        R = euler_to_R(*eul)
        W = np.array([0.01, -0.02, 0.03])
        g_b = R.T @ np.array([0.0, 0.0, 1.0])
        t0 = 3 * SEC
        msg = polygon_from_borders(make_header(t0, "c"),
                                   border_points(Pipeline(), p_C, R))
        rig.pub("/pipeline/borders", msg)
        rig.settle(0.05)
        vel = rig.got["/servo/velocity_ref"]
        acc = rig.got["/servo/accel_ref"]
        for k in range(2):
            rig.pub("/imu/data", imu(t0 + k * 20_000_000, R, W), SENSOR_QOS)
            rig.wait(lambda k=k: len(vel) > k and len(acc) > k)
        params = RivesBorrellyParams()
        desired = desired_lines(params, R_BO)
        f = features_from_borders(borders_from_polygon(msg), R_BO)
        ref0, st = rives_borrelly_step(params, f, g_b, W, 0.02, RivesBorrellyState(),
                                       desired=desired)
        Rm = so3_exp(-0.02 * W)
        f1 = ImageFeatures(h=f.h @ Rm.T, U=Rm @ f.U, q=Rm @ f.q)
        ref1, _ = rives_borrelly_step(params, f1, g_b, W, 0.02, st, desired=desired)
        for k, ref in enumerate((ref0, ref1)):
            np.testing.assert_allclose(vec(vel[k].twist.linear), ref.V_r, atol=1e-9)
            np.testing.assert_allclose(vec(vel[k].twist.angular), ref.Omega_r, atol=1e-9)
            np.testing.assert_allclose(vec(acc[k].accel.linear), ref.dV_r, atol=1e-9)
            np.testing.assert_allclose(vec(acc[k].accel.angular), ref.dOmega_r, atol=1e-9)
        assert np.linalg.norm(ref1.dV_r) > 0.0  # the PD state moved
    finally:
        rig.close()


# ------------------------------------------------------------------ line detector
def _detector_rig(ctx, **overrides) -> Rig:
    from pipeline_servo.nodes.line_detector import LineDetectorNode

    params = [Parameter(k, value=v) for k, v in overrides.items()]
    rig = Rig(ctx, LineDetectorNode(context=ctx, parameter_overrides=params))
    rig.listen("/pipeline/borders", PolygonStamped)
    return rig


def _camera_info(camera, stamp_ns: int) -> CameraInfo:
    info = camera.to_camera_info_dict()
    return camera_info_msg(make_header(stamp_ns, "camera"), info["width"],
                           info["height"], info["k"], info["d"],
                           info["distortion_model"])


DETECTOR_POSES = [((0.0, -0.1, -1.0), 0.2), ((0.0, -0.1, -1.0), 0.0), ((0.0, 3.0, -1.2), 0.1)]


@functools.cache
def _renderer():
    from pipeline_servo.vision.render import Renderer

    return Renderer()  # deterministic; built once (its textures take a while)


def _render(p_B, yaw, stamp_s=1.0):
    r = _renderer()
    return r, r.render(np.asarray(p_B, float), euler_to_R(0.0, 0.0, yaw), stamp_s)


@pytest.mark.parametrize(("p_B", "yaw"), DETECTOR_POSES)
def test_line_detector_matches_pure_detector_on_rendered_image(ctx, p_B, yaw):
    from pipeline_servo.vision.detector import DetectorParams, LineDetector

    renderer, res = _render(p_B, yaw)
    rig = _detector_rig(ctx)
    try:
        t = 2 * SEC + 142_000_000
        rig.pub("/camera/camera_info", _camera_info(renderer.camera, t), SENSOR_QOS)
        rig.wait(lambda: rig.node._camera is not None)
        header = make_header(t, "camera_optical")
        rig.pub("/camera/image_raw", image_msg(res.image, header, "bgr8"),
                SENSOR_QOS)
        out = rig.got["/pipeline/borders"]
        rig.wait(lambda: len(out) >= 1, timeout=10.0)
        assert out[0].header.frame_id == "camera_optical"
        assert stamp_to_ns(out[0].header.stamp) == t
        det = LineDetector(DetectorParams(), renderer.camera).detect(res.image)
        got = borders_from_polygon(out[0])
        if det.borders is None:
            assert got is None
        else:
            np.testing.assert_allclose(got, det.borders, atol=1e-6)  # float32 on the wire
        if not res.truth.in_view:
            assert got is None
    finally:
        rig.close()


def test_line_detector_detects_the_rendered_pipe(ctx):
    """One frame where the detector finds the pipe: the reply is the 4-point polygon."""
    renderer, res = _render(*DETECTOR_POSES[0])
    rig = _detector_rig(ctx)
    try:
        rig.pub("/camera/camera_info", _camera_info(renderer.camera, SEC), SENSOR_QOS)
        rig.wait(lambda: rig.node._camera is not None)
        rig.pub("/camera/image_raw",
                image_msg(res.image, make_header(SEC, "camera"), "bgr8"),
                SENSOR_QOS)
        out = rig.got["/pipeline/borders"]
        rig.wait(lambda: len(out) >= 1, timeout=10.0)
        got = borders_from_polygon(out[0])
        assert got is not None
        # each detected border lies on the true border line (normalized coordinates)
        lines = res.truth.lines_norm
        for b in got:
            d = np.abs(b @ lines.T) / np.linalg.norm(lines[:, :2], axis=1)
            assert d.min(axis=1).max() < 0.01
        assert rig.node.counters["detections"] == 1
    finally:
        rig.close()


def test_line_detector_compressed_input_and_debug_image(ctx):
    from pipeline_servo.vision.detector import DetectorParams, LineDetector, draw_debug
    from pipeline_servo.vision.image_codec import decode_compressed

    renderer, res = _render(*DETECTOR_POSES[0])
    rig = _detector_rig(ctx, use_compressed=True, publish_debug_image=True)
    try:
        dbg = rig.listen("/pipeline/debug_image", Image, 2)
        rig.pub("/camera/camera_info", _camera_info(renderer.camera, SEC), SENSOR_QOS)
        rig.wait(lambda: rig.node._camera is not None and
                 rig.node._pub_debug.get_subscription_count() > 0)
        cmsg = compressed_image_msg(res.image, make_header(SEC, "camera"),
                                    "jpeg", 90)
        rig.pub("/camera/image_raw/compressed", cmsg, SENSOR_QOS)
        out = rig.got["/pipeline/borders"]
        rig.wait(lambda: len(out) >= 1 and len(dbg) >= 1, timeout=10.0)
        decoded = decode_compressed(cmsg.format, bytes(cmsg.data))
        det = LineDetector(DetectorParams(), renderer.camera).detect(decoded)
        got = borders_from_polygon(out[0])
        assert (got is None) == (det.borders is None)
        if got is not None:
            np.testing.assert_allclose(got, det.borders, atol=1e-6)
        assert dbg[0].header.stamp == cmsg.header.stamp
        np.testing.assert_array_equal(image_from_msg(dbg[0]),
                                      draw_debug(decoded, det, renderer.camera))
    finally:
        rig.close()


def test_line_detector_answers_bad_input_with_empty_polygons(ctx):
    renderer, res = _render(*DETECTOR_POSES[0])
    rig = _detector_rig(ctx)
    try:
        out = rig.got["/pipeline/borders"]
        good = image_msg(res.image, make_header(SEC, "camera"), "bgr8")
        # 1. an image before any camera_info
        rig.pub("/camera/image_raw", good, SENSOR_QOS)
        rig.wait(lambda: len(out) >= 1)
        rig.pub("/camera/camera_info", _camera_info(renderer.camera, SEC), SENSOR_QOS)
        rig.wait(lambda: rig.node._camera is not None)
        # 2. a buffer shorter than height*step
        bad = image_msg(res.image, make_header(2 * SEC, "camera"), "bgr8")
        bad.data = bad.data[:-10]
        rig.pub("/camera/image_raw", bad, SENSOR_QOS)
        # 3. an unknown encoding
        enc = image_msg(res.image, make_header(3 * SEC, "camera"), "bgr8")
        enc.encoding = "yuv422"
        rig.pub("/camera/image_raw", enc, SENSOR_QOS)
        # 4. an image of another size than camera_info's
        small = image_msg(res.image[:240, :320].copy(),
                          make_header(4 * SEC, "camera"), "bgr8")
        rig.pub("/camera/image_raw", small, SENSOR_QOS)
        # 5. a black image
        black = image_msg(np.zeros_like(res.image), make_header(5 * SEC, "c"))
        rig.pub("/camera/image_raw", black, SENSOR_QOS)
        rig.wait(lambda: len(out) >= 5, timeout=10.0)
        assert [stamp_to_ns(m.header.stamp) for m in out] == [SEC * k for k in range(1, 6)]
        assert all(len(m.polygon.points) == 0 for m in out)
        c = rig.node.counters
        assert c["images_without_camera_info"] == 1
        assert c["bad_images"] == 2
        assert c["size_mismatch"] == 1
        assert c["unusable_images_black"] == 1
        assert c["empty_replies"] == 5
        # and the node still works
        rig.pub("/camera/image_raw",
                image_msg(res.image, make_header(6 * SEC, "camera"), "bgr8"),
                SENSOR_QOS)
        rig.wait(lambda: len(out) >= 6, timeout=10.0)
        assert len(out[5].polygon.points) == 4
    finally:
        rig.close()


def test_line_detector_refuses_invalid_parameters(ctx):
    from pipeline_servo.nodes.line_detector import DETECTOR_SPECS

    rig = _detector_rig(ctx)
    try:
        ranged = [s for s in DETECTOR_SPECS if s.range is not None and s.length is None]
        assert ranged
        for s in ranged[:5]:
            bad = type(s.default)(s.range[1] + 1)
            res = rig.node.set_parameters([Parameter(s.name, value=bad)])[0]
            assert not res.successful, s.name
        res = rig.node.set_parameters([Parameter("use_compressed", value=True)])[0]
        assert not res.successful  # read-only
    finally:
        rig.close()


def test_outer_loop_borders_wait_times_out(ctx):
    rig = _outer_rig(ctx, sync_with_camera=True, borders_wait_s=0.1)
    try:
        t0 = 7 * SEC
        info = CameraInfo(header=make_header(t0, "camera"), width=640, height=480)
        rig.pub("/camera/camera_info", info, SENSOR_QOS)
        rig.settle(0.05)
        rig.pub("/imu/data", imu(t0, np.eye(3), (0.0, 0.0, 0.0)), SENSOR_QOS)
        vel = rig.got["/servo/velocity_ref"]
        rig.wait(lambda: len(vel) >= 1)
        assert stamp_to_ns(vel[0].header.stamp) == t0
        assert rig.node.counters["borders_wait_timeouts"] == 1
        # the next tick does not wait again for the same image
        rig.pub("/imu/data", imu(t0 + 20_000_000, np.eye(3), (0.0, 0.0, 0.0)),
                SENSOR_QOS)
        rig.wait(lambda: len(vel) >= 2)
        assert rig.node.counters["borders_wait_timeouts"] == 1
    finally:
        rig.close()


def test_inner_loop_imu_wait_times_out_and_uses_the_newest_sample(ctx):
    from pipeline_servo.control.inner_loop import InnerLoopState
    from pipeline_servo.control.outer_loop import Reference

    rig = _inner_rig(ctx, imu_match_timeout_s=0.1)
    try:
        t = 70 * SEC
        R = euler_to_R(0.1, 0.0, 0.0)
        V = np.array([0.1, 0.0, 0.0])
        rig.pub("/dvl/twist", dvl(t, V), SENSOR_QOS)
        rig.pub("/imu/data", imu(t - 10_000_000, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.settle(0.03)
        ref = Reference(V_r=np.array([0.2, 0.0, 0.0]), Omega_r=np.zeros(3), dV_r=np.zeros(3),
                        dOmega_r=np.zeros(3))
        send_ref(rig, t, ref.V_r, ref.Omega_r, ref.dV_r, ref.dOmega_r)
        out = rig.got["/control/wrench"]
        rig.wait(lambda: len(out) >= 1)
        assert rig.node.counters["imu_match_timeouts"] == 1
        assert rig.node.counters["imu_not_matched"] == 1
        w, _ = _pure_inner().step(ref, V, np.zeros(3), R.T @ np.array([0.0, 0.0, 1.0]), 0.0,
                                  InnerLoopState())
        np.testing.assert_allclose(vec(out[0].wrench.force), w.F_c, rtol=1e-12, atol=1e-9)
        assert stamp_to_ns(out[0].header.stamp) == t
    finally:
        rig.close()


def test_nodes_recover_from_a_clock_reset(ctx):
    """Stamps jumping back (> 1 s: sim restart, bag loop) reset the state, not the output."""
    rig = _outer_rig(ctx, sync_with_camera=False)
    try:
        vel = rig.got["/servo/velocity_ref"]
        for t in (100 * SEC, 100 * SEC + 20_000_000, SEC, SEC + 20_000_000):
            rig.pub("/imu/data", imu(t, np.eye(3), (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.wait(lambda: len(vel) >= 4)
        assert [stamp_to_ns(m.header.stamp) for m in vel] == \
            [100 * SEC, 100 * SEC + 20_000_000, SEC, SEC + 20_000_000]
        assert rig.node.counters["time_jumps_back"] == 1
    finally:
        rig.close()
    rig = _inner_rig(ctx)
    try:
        out = rig.got["/control/wrench"]

        def stamps():
            return [stamp_to_ns(m.header.stamp) for m in out]

        for t in (100 * SEC, SEC):
            rig.pub("/dvl/twist", dvl(t, (0.0, 0.0, 0.0)), SENSOR_QOS)
            rig.pub("/imu/data", imu(t, np.eye(3), (0.0, 0.0, 0.0)), SENSOR_QOS)
            rig.settle(0.03)
            send_ref(rig, t, (0.1, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            rig.wait(lambda t=t: t in stamps())
        # (hold wrenches of the reference watchdog carry wall-clock stamps)
        assert [s for s in stamps() if s <= 100 * SEC] == [100 * SEC, SEC]
        assert rig.node.counters["time_jumps_back"] == 1
        assert rig.node.mode == "tracking"
    finally:
        rig.close()


def test_line_detector_publishes_diagnostics(ctx):
    renderer, res = _render(*DETECTOR_POSES[0])
    rig = _detector_rig(ctx)
    try:
        diag = rig.listen("/diagnostics", DiagnosticArray, 10)
        rig.pub("/camera/camera_info", _camera_info(renderer.camera, SEC), SENSOR_QOS)
        rig.wait(lambda: rig.node._camera is not None)
        rig.pub("/camera/image_raw",
                image_msg(res.image, make_header(SEC, "camera"), "bgr8"),
                SENSOR_QOS)
        rig.wait(lambda: len(rig.got["/pipeline/borders"]) >= 1, timeout=10.0)
        n = len(diag)
        rig.wait(lambda: len(diag) > n, timeout=3.0)  # 1 Hz
        st = diag[-1].status[0]
        kv = {v.key: v.value for v in st.values}
        assert st.name == "line_detector"
        det = rig.node.last_detection
        assert float(kv["confidence"]) == pytest.approx(det.confidence, abs=1e-3)
        assert kv["status"] == det.status and int(kv["image.count"]) == 1
        assert "latency_ms_median" in kv
    finally:
        rig.close()


def test_watchdog_follows_sim_time(ctx):
    """With use_sim_time the inner loop's watchdog runs on /clock: silent before the clock
    starts, and its hold wrench carries the sim time."""
    from rosgraph_msgs.msg import Clock

    rig = _inner_rig(ctx, use_sim_time=True, ref_timeout_s=0.05)
    try:
        out = rig.got["/control/wrench"]
        rig.pub("/imu/data", imu(SEC, np.eye(3), (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.settle(0.3)
        assert out == []  # sim time is still 0: no watchdog
        for k in range(30):  # sim time 10.00 .. 10.29 s, IMU alive
            t = 10 * SEC + k * 10_000_000
            rig.pub("/clock", Clock(clock=ns_to_stamp(t)), COMMAND_QOS)
            rig.pub("/imu/data", imu(t, np.eye(3), (0.0, 0.0, 0.0)), SENSOR_QOS)
            rig.settle(0.01)
        rig.wait(lambda: len(out) >= 1)
        stamps = [stamp_to_ns(m.header.stamp) for m in out]
        assert all(10 * SEC <= s <= 10 * SEC + 300_000_000 for s in stamps)
        assert rig.node.mode == "hold_no_reference"
    finally:
        rig.close()


# ------------------------------------------------------------------ the nodes' event loop
@pytest.mark.parametrize("case", [
    "test_outer_loop_matches_pure_core_on_frame_and_between_frames",
    "test_outer_loop_waits_for_announced_borders",
    "test_outer_loop_borders_wait_times_out",
    "test_outer_loop_failsafe_on_empty_polygons_and_recovery",
    "test_inner_loop_matches_pure_core_with_integrals",
    "test_inner_loop_reference_waits_for_its_imu_sample",
    "test_inner_loop_imu_wait_times_out_and_uses_the_newest_sample",
    "test_inner_loop_watchdog_holds_without_references",
    "test_inner_loop_trigger_imu_uses_the_previous_ticks_reference",
    "test_inner_loop_trigger_imu_late_reference_times_out_to_the_newest",
    "test_watchdog_follows_sim_time",
    "test_line_detector_detects_the_rendered_pipe",
    "test_line_detector_publishes_diagnostics",
])
def test_nodes_on_the_message_pump(ctx, monkeypatch, case):
    """The node tests above hold with the node on ``MessagePump`` (as ``run_node`` runs it):
    messages, wall-clock and sim-time timers (waits, watchdogs, diagnostics)."""
    monkeypatch.setattr(Rig, "pumped", True)
    globals()[case](ctx)


def test_message_pump_takes_every_pending_message_in_one_pass(ctx, monkeypatch):
    monkeypatch.setattr(Rig, "pumped", True)
    rig = Rig(ctx, _inner(ctx, ref_timeout_s=60.0))
    pump = rig.pump
    assert pump is not None
    try:
        R = np.eye(3)
        rig.pub("/imu/data", imu(SEC, R, (0.0, 0.0, 0.0)), SENSOR_QOS)
        rig.wait(lambda: len(rig.node._imu) > 0)
        for k in range(1, 6):  # the publisher exists: rig.pub publishes without spinning
            rig.pub("/imu/data", imu(SEC + k * 10_000_000, R, (0.0, 0.0, 0.0)),
                    SENSOR_QOS)
        time.sleep(0.3)  # delivered, not taken yet
        before = pump.wakeups
        n = pump.pump(1.0)
        assert n >= 5 and pump.wakeups == before + 1  # all taken in one pass, one wait
        assert [s.stamp_ns for s in rig.node._imu][-5:] == [SEC + k * 10_000_000
                                                             for k in range(1, 6)]
    finally:
        rig.close()


def test_message_pump_serves_the_parameter_services(ctx):
    """``ros2 param set/get`` keep working on a pumped node: valid values are applied, invalid
    ones refused with the reason."""
    from rcl_interfaces.srv import GetParameters, SetParameters

    node = _outer(ctx, imu_timeout_s=60.0)
    pump = MessagePump(node)
    client_node = Node("param_client", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(client_node)
    try:
        set_cli = client_node.create_client(SetParameters, "/outer_loop/set_parameters")
        get_cli = client_node.create_client(GetParameters, "/outer_loop/get_parameters")

        def call(cli, req):
            end = time.monotonic() + 5.0
            while not cli.service_is_ready():
                assert time.monotonic() < end, "service not discovered"
                pump.pump(0.01)
                ex.spin_once(timeout_sec=0.01)
            fut = cli.call_async(req)
            while not fut.done():
                assert time.monotonic() < end, "no response"
                pump.pump(0.01)
                ex.spin_once(timeout_sec=0.01)
            return fut.result()

        ok = call(set_cli, SetParameters.Request(
            parameters=[Parameter("k_u", value=2.5).to_parameter_msg()]))
        assert ok.results[0].successful
        assert node._params.k_u == 2.5
        bad = call(set_cli, SetParameters.Request(
            parameters=[Parameter("q_star", value=[0.0, 2.5, 0.0]).to_parameter_msg()]))
        assert not bad.results[0].successful and "q_star" in bad.results[0].reason
        got = call(get_cli, GetParameters.Request(names=["k_u", "v_r"]))
        assert got.values[0].double_value == 2.5
        assert got.values[1].double_value == OuterLoopParams().v_r
    finally:
        pump.destroy()
        ex.shutdown()
        client_node.destroy_node()
        node.destroy_node()


def test_message_pump_wake_on_waits_for_the_listed_subscriptions_only(ctx):
    """``pump(timeout, wake_on=[sub])``: a message on another subscription does not end the
    wait, but it is taken together with what comes after the wait."""
    node = Node("pumped", context=ctx)
    a: list[Any] = []
    b: list[Any] = []
    sub_a = node.create_subscription(TwistStamped, "/a", a.append, COMMAND_QOS)
    node.create_subscription(TwistStamped, "/b", b.append, COMMAND_QOS)
    pump = MessagePump(node, timers=False, services=False)
    probe = Node("probe", context=ctx)
    pub_a = probe.create_publisher(TwistStamped, "/a", COMMAND_QOS)
    pub_b = probe.create_publisher(TwistStamped, "/b", COMMAND_QOS)
    try:
        end = time.monotonic() + 5.0
        while pub_a.get_subscription_count() < 1 or pub_b.get_subscription_count() < 1:
            assert time.monotonic() < end
            time.sleep(0.01)
        time.sleep(0.1)
        later = threading.Timer(0.05, lambda: pub_b.publish(TwistStamped()))
        t0 = time.monotonic()
        later.start()
        n = pump.pump(0.4, [sub_a])
        later.join()
        # the only message came on /b during the wait: the wait ran to its end, then /b was taken
        assert time.monotonic() - t0 >= 0.35 and n == 1 and len(b) == 1 and a == []
        pub_a.publish(TwistStamped())
        pub_b.publish(TwistStamped())
        end = time.monotonic() + 5.0
        while not a:
            assert time.monotonic() < end
            pump.pump(1.0, [sub_a])
        assert len(a) == 1 and len(b) == 2
    finally:
        pump.destroy()
        probe.destroy_node()
        node.destroy_node()


def test_message_pump_quiet_subscriptions_do_not_wake_it(ctx):
    """A subscription in the node's ``quiet_subscriptions``: its messages neither end a wait nor
    are taken by the pump; the node takes them itself (``take_waiting``); once out of the set
    it wakes the pump again."""
    node = Node("pumped", context=ctx)
    b: list[Any] = []
    sub_b = node.create_subscription(TwistStamped, "/b", b.append, COMMAND_QOS)
    node.quiet_subscriptions = {sub_b}
    pump = MessagePump(node, timers=False, services=False)
    probe = Node("probe", context=ctx)
    pub_b = probe.create_publisher(TwistStamped, "/b", COMMAND_QOS)
    try:
        end = time.monotonic() + 5.0
        while pub_b.get_subscription_count() < 1:
            assert time.monotonic() < end
            time.sleep(0.01)
        time.sleep(0.1)
        pub_b.publish(TwistStamped())
        time.sleep(0.1)  # delivered
        t0 = time.monotonic()
        assert pump.pump(0.3) == 0
        assert time.monotonic() - t0 >= 0.25 and b == []  # no wake-up, not taken
        assert take_waiting(sub_b) == 1 and len(b) == 1
        node.quiet_subscriptions = set()
        pub_b.publish(TwistStamped())
        end = time.monotonic() + 5.0
        while len(b) < 2:
            assert time.monotonic() < end
            pump.pump(1.0)
        assert time.monotonic() - t0 < 5.0
    finally:
        pump.destroy()
        probe.destroy_node()
        node.destroy_node()


def test_inner_loop_trigger_imu_references_are_quiet_until_a_tick_waits(ctx, monkeypatch):
    """trigger imu on the pump: references alone do not wake the loop (they are taken at the
    next IMU tick), but they do while a tick waits for them; the watchdog drains them."""
    monkeypatch.setattr(Rig, "pumped", True)
    rig = _inner_rig(ctx, trigger="imu", imu_match_timeout_s=5.0, ref_timeout_s=60.0)
    try:
        node = rig.node
        assert node.quiet_subscriptions == {node._vel_sub, node._acc_sub}
        for tmr in node.timers:  # the watchdog (50 Hz wall clock here) is called by hand below
            if tmr.callback == node._on_watchdog:
                tmr.cancel()
        out = rig.got["/control/wrench"]
        t0 = 70 * SEC
        R, W = np.eye(3), np.zeros(3)
        rig.pub("/dvl/twist", dvl(t0, np.zeros(3)), SENSOR_QOS)
        rig.pub("/imu/data", imu(t0, R, W), SENSOR_QOS)
        rig.wait(lambda: len(out) >= 1)
        rig.pub("/imu/data", imu(t0 + 20_000_000, R, W), SENSOR_QOS)  # waits for t0's
        rig.wait(lambda: node._tick_pending is not None)
        assert node.quiet_subscriptions == set()
        send_ref(rig, t0, np.array([0.3, 0.0, 0.0]), np.zeros(3), np.zeros(3), np.zeros(3))
        rig.wait(lambda: len(out) >= 2)  # the waiting tick woke on them
        assert node.quiet_subscriptions == {node._vel_sub, node._acc_sub}
        send_ref(rig, t0 + 20_000_000, np.array([0.3, 0.0, 0.0]), np.zeros(3), np.zeros(3),
                 np.zeros(3))
        rig.settle(0.2)
        assert t0 + 20_000_000 not in node._refs  # quiet: not taken yet
        node._on_watchdog()
        assert t0 + 20_000_000 in node._refs  # drained by the watchdog
    finally:
        rig.close()


@pytest.mark.parametrize("n", [1, 2])
def test_line_detector_sets_opencv_threads(ctx, n):
    """``opencv_threads``: the process's OpenCV thread count, set when the node starts."""
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(4 if n != 4 else 3)
    try:
        rig = _detector_rig(ctx, opencv_threads=n)
        try:
            assert cv2.getNumThreads() == n
        finally:
            rig.close()
    finally:
        cv2.setNumThreads(before)
