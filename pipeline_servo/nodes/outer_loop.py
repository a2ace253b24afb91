"""ROS 2 node ``outer_loop``: image features → reference velocities (Eqs. 6–9, 14a, 15, 22).

Topics (``CONTRACT.md``):

* in  ``/pipeline/borders`` (PolygonStamped, reliable), ``/imu/data`` (Imu, sensor QoS),
  ``/camera/camera_info`` (CameraInfo, sensor QoS; only its stamp is used, see *Sync*);
* out ``/servo/velocity_ref`` (TwistStamped: V_r, Ω_r in B), ``/servo/accel_ref``
  (AccelStamped: dV_r/dt, dΩ_r/dt), and for plots ``/servo/U``, ``/servo/q``, ``/servo/delta1``
  (Vector3Stamped, in C ∥ B; published only while a subscriber is matched, see
  ``record_csv`` for the same values without one) — all five with the same stamp, that of the
  triggering IMU sample; ``/diagnostics``.

Timing (lockstep protocol): the loop is *triggered by IMU messages*: on an IMU sample stamped
``t ≥ next_tick`` (period ``1/rate_hz``) it computes and publishes the references stamped ``t``
with the latest borders stamped ``≤ t``. Between camera frames ``U`` and ``q`` are propagated with
the gyro (``propagate_features``, rotational part of Eqs. 7–8) and ``δ̄2`` is integrated at the
tick rate (``step_delta2``, Eq. 15, ``δ̄1`` held over a tick).

Latency (parameter ``feature_latency_s`` = L, default 0): the borders of an image stamped ``s``
are used from the first tick at ``t ≥ s + L`` on, propagated from ``s`` to ``t`` with the gyro.
On a vehicle L = 0: borders are used when they arrive, already late by the detector's time. In
lockstep L models that latency deterministically (the simulator's ``camera_latency_s``, the same
value): the detector works while the loop runs on instead of holding it.

Sync (parameter ``sync_with_camera``): the camera's ``camera_info`` announces every image. When an
image stamped ``s ≤ t − L`` has been announced but its borders have not arrived yet, the tick
at ``t`` waits for them (at most ``borders_wait_s`` of wall time, once per image), so that which
image a tick uses does not depend on message delivery order: lockstep runs are reproducible.
Ticks whose IMU samples arrive meanwhile wait behind it, in order, up to ``max_waiting_ticks``
in all; one more serves the oldest with the borders it has (counted as
``borders_wait_superseded``). On a vehicle 1 (the default) bounds the delay a late detector
adds to the references to one tick; the lockstep scenarios allow more, because there the
borders of another process may reach this one after the simulator's next IMU samples.
Before a tick, the borders and ``camera_info`` messages already received are taken (the event
loop takes subscriptions one after the other and may have passed them when they arrived): an
announcement the simulator sent before the tick's IMU sample has reached this process before
that sample (one sender's samples reach a process's shared-memory port in order), so it is always
seen.

Record (parameter ``record_csv``): every published tick is written to the file as it is published
(stamp, ``U``, ``q``, ``δ1``, ``V_r``, ``Ω_r``; :data:`tools.run_summary.SERVO_COLUMNS`; one line
flushed per tick, so a process that is killed or crashes at shutdown leaves every tick it
published). ``sim_loop.sh`` merges it into the
simulator's run record by stamp, so that the simulator needs no subscription to ``/servo/*``: the
plot topics are then published to no reader, and cost next to nothing.

Failsafe: when no valid borders have been received for ``feature_timeout_s`` (empty polygons,
invalid polygons, degenerate features, or none at all since start), the node stops servoing on
stale features and *holds*: ``V_r = 0`` and ``Ω_r`` reduced to the levelling terms
``Ω_r = −k_ω e1 (e2ᵀ g_b) + k_ω e2 (e1ᵀ g_b)`` (the roll term of Eq. 14a and its pitch analogue),
with their analytic derivatives (``ġ_b = −Ω × g_b``) and ``dV_r = 0``. Entering and leaving the
failsafe are logged once per transition and the mode is in ``/diagnostics``. On recovery
``δ̄2`` is reset to 0 (its value belonged to features from before the loss) while ``U`` keeps the
sign of its gyro-propagated value. Without IMU for ``imu_timeout_s`` a watchdog publishes zero
references (``V_r = Ω_r = 0``) at ``rate_hz``, stamped with the node clock.

``controller: rives_borrelly`` replaces Eqs. (14a)/(15)/(22) by the comparison controller of
``control.rives_borrelly`` (its parameters ``rb_*``); the failsafe is the same.
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import (
    AccelStamped,
    PolygonStamped,
    TwistStamped,
    Vector3Stamped,
)
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Imu

from pipeline_servo.control.features import (
    BorderPoints,
    FeatureError,
    features_from_borders,
    propagate_features,
)
from pipeline_servo.control.outer_loop import (
    OuterLoopParams,
    Reference,
    compute_reference,
    step_delta2,
)
from pipeline_servo.geometry import E1, E2, R_BODY_FROM_OPTICAL_DOWN, Vec3, so3_exp
from pipeline_servo.nodes.cdr import vectors_cdr
from pipeline_servo.nodes.diagnostics import Counters, Diagnostics, Lazy
from pipeline_servo.nodes.messages import (
    ImuSample,
    MessageError,
    borders_from_polygon,
    imu_from_msg,
    stamp_to_ns,
)
from pipeline_servo.nodes.params import COMMAND_DURABILITY_SPEC, ParamSpec, declare_parameters
from pipeline_servo.nodes.qos import command_qos, sensor_qos
from pipeline_servo.nodes.runtime import run_node, take_waiting
from pipeline_servo.nodes.timing import TickGrid
from pipeline_servo.tools.run_summary import ServoRecordWriter

NODE_NAME = "outer_loop"

MODE_WAITING = "waiting_for_borders"
MODE_SERVO = "servoing"
MODE_HOLD = "hold_no_borders"
MODE_NO_IMU = "hold_no_imu"

_P = OuterLoopParams()

TIME_JUMP_BACK_NS = 1_000_000_000
"""Input stamps going back by more than this (1 s) mean a clock reset (sim restart, bag loop):
the controller state is reset instead of waiting for time to catch up."""

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("controller", "proposed", "outer loop: proposed (Eqs. 14a, 15, 22) or "
              "rives_borrelly (comparison controller)", read_only=True,
              choices=("proposed", "rives_borrelly")),
    ParamSpec("k_u", _P.k_u, "k_u of Eq. (14a) [1/s]", (1e-6, 100.0)),
    ParamSpec("k_omega", _P.k_omega, "k_ω of Eq. (14a) [1/s]; also the failsafe levelling "
              "gain", (0.0, 100.0)),
    ParamSpec("K1", list(_P.K1), "diag K1 of Eq. (15) [1/s] (vertical, lateral)",
              (1e-6, 1000.0), length=2),
    ParamSpec("K2", list(_P.K2), "diag K2 of Eq. (15) [1/s]", (1e-6, 1000.0), length=2),
    ParamSpec("q_star", list(_P.q_star), "desired centroid q* in C, 0 < |q*| < 2 (Remark 1)",
              (-2.0, 2.0), length=3),
    ParamSpec("v_r", _P.v_r, "reference speed along the pipeline [m/s]", (-5.0, 5.0)),
    ParamSpec("r_C", list(_P.r_C), "camera position in B [m] (Sec. 2.1)", (-5.0, 5.0),
              length=3),
    ParamSpec("mu_epsilon", _P.mu_epsilon, "ε of μ(x) = ε + (1 − ε) x^(2n) (Eq. 22)",
              (1e-6, 0.999999)),
    ParamSpec("mu_n", _P.mu_n, "n of μ (Eq. 22)", (1, 50)),
    ParamSpec("use_mu", _P.use_mu, "Eq. (22) when true, Eq. (14b) (μ ≡ 1) when false"),
    ParamSpec("pipeline_direction", 1, "sign of U: +1 keeps U·e1 > 0 at start (Sec. 3)",
              (-1, 1)),
    ParamSpec("R_body_from_optical", [float(v) for v in R_BODY_FROM_OPTICAL_DOWN.reshape(-1)],
              "rotation optical → B (row-major 3×3), v_B = R v_opt", (-1.0, 1.0),
              read_only=True, length=9),
    ParamSpec("rate_hz", 50.0, "control tick rate, triggered by IMU samples [Hz]",
              (1.0, 1000.0), read_only=True),
    ParamSpec("feature_timeout_s", 1.0, "no valid borders for this long → hold (failsafe) [s]",
              (0.01, 60.0)),
    ParamSpec("imu_timeout_s", 0.5, "no IMU for this long → zero references [s]",
              (0.01, 60.0)),
    ParamSpec("sync_with_camera", True, "a tick waits for the borders of an image announced "
              "by camera_info with a stamp ≤ the tick's (reproducible lockstep)", read_only=True),
    ParamSpec("borders_wait_s", 0.1, "longest wall-clock wait for announced borders [s]",
              (0.0, 10.0)),
    ParamSpec("max_waiting_ticks", 1, "ticks that may wait, in order, for announced borders; "
              "one more serves the oldest with the borders it has (1 on a vehicle: at most one "
              "tick of delay; more in lockstep, where the borders come from another process "
              "than the IMU samples)", (1, 100)),
    ParamSpec("feature_latency_s", 0.0, "the borders of an image stamped s are used from the "
              "first tick at s + feature_latency_s on (propagated over it with the gyro); 0 on "
              "a vehicle (borders are used when they arrive); in lockstep the simulator's "
              "camera_latency_s, which makes the run reproducible with the detector working "
              "while the loop runs on [s]", (0.0, 1.0), read_only=True),
    ParamSpec("rb_k", 0.3, "Rives–Borrelly: gain k", (1e-6, 100.0)),
    ParamSpec("rb_mu", 5.0 / 3.0, "Rives–Borrelly: gain μ", (1e-6, 100.0)),
    ParamSpec("rb_beta", 1.0, "Rives–Borrelly: gain β", (0.0, 100.0)),
    ParamSpec("rb_pipe_radius", 0.1, "Rives–Borrelly: pipe radius for the depth of the "
              "desired pose [m]", (1e-3, 10.0)),
    ParamSpec("frame_id", "base_link", "frame of the published references (body FRD)",
              read_only=True),
    ParamSpec("sensor_qos", "best_effort", "QoS of /imu/data and /camera/camera_info",
              read_only=True, choices=("best_effort", "reliable")),
    COMMAND_DURABILITY_SPEC,
    ParamSpec("record_csv", "", "write every published tick (stamp, U, q, δ1, V_r, Ω_r) to "
              "this CSV file, one flushed line per tick ('' = no record; "
              "tools.run_summary.SERVO_COLUMNS)", read_only=True),
)

OUTER_KEYS = ("k_u", "k_omega", "K1", "K2", "q_star", "v_r", "r_C", "mu_epsilon", "mu_n",
              "use_mu")


def _validate(values: dict[str, Any]) -> str | None:
    if values["pipeline_direction"] not in (1, -1):
        return f"pipeline_direction must be +1 or -1, got {values['pipeline_direction']}"
    try:
        OuterLoopParams.from_params({k: values[k] for k in OUTER_KEYS})
    except ValueError as e:
        return str(e)
    R = np.asarray(values["R_body_from_optical"], dtype=float).reshape(3, 3)
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0.0:
        return "R_body_from_optical is not a rotation matrix"
    if values["controller"] == "rives_borrelly":
        try:
            _rives_borrelly_params(values)
        except (ImportError, ValueError, TypeError) as e:
            return f"rives_borrelly: {e}"
    return None


def _rives_borrelly_params(values: dict[str, Any]) -> Any:
    from pipeline_servo.control.rives_borrelly import RivesBorrellyParams

    return RivesBorrellyParams.from_params(
        {
            "k": values["rb_k"], "mu": values["rb_mu"], "beta": values["rb_beta"],
            "k_omega": values["k_omega"], "q_star": values["q_star"], "v_r": values["v_r"],
            "r_C": values["r_C"], "pipe_radius": values["rb_pipe_radius"],
        }
    )


def hold_reference(k_omega: float, g_b: Vec3, Omega: Vec3) -> Reference:
    """Failsafe reference: ``V_r = 0``, ``Ω_r`` = roll and pitch levelling only.

    ``Ω_r = −k_ω e1 (e2ᵀ g_b) + k_ω e2 (e1ᵀ g_b)`` (the roll term of Eq. 14a and the same law for
    pitch), ``dΩ_r`` from ``ġ_b = −Ω × g_b``, ``dV_r = 0``. For a level vehicle ``Ω_r = 0``.
    """
    g = np.asarray(g_b, dtype=float)
    g_dot = -np.cross(np.asarray(Omega, dtype=float), g)
    Omega_r = k_omega * (-E1 * float(E2 @ g) + E2 * float(E1 @ g))
    dOmega_r = k_omega * (-E1 * float(E2 @ g_dot) + E2 * float(E1 @ g_dot))
    z = np.zeros(3)
    return Reference(V_r=z.copy(), Omega_r=Omega_r, dV_r=z.copy(), dOmega_r=dOmega_r)


def _rotate(h: np.ndarray, Omega: Vec3, dt: float) -> np.ndarray:
    """Border normals propagated like ``U`` and ``q``: ``h ← exp(−dt Ω_×) h`` (rows)."""
    return np.asarray(h, dtype=float) @ so3_exp(-float(dt) * np.asarray(Omega, dtype=float)).T


@dataclass(frozen=True)
class TickOutput:
    """What one tick published (kept for diagnostics and tests)."""

    stamp_ns: int
    mode: str
    ref: Reference
    U: Vec3
    q: Vec3
    delta1: Vec3
    detected: bool


class OuterLoopNode(Node):
    """The outer loop (see the module docstring for topics, timing and the failsafe)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.diag = Diagnostics(self)
        self.counters = Counters(self.diag)
        self._values = declare_parameters(self, PARAMS, _validate, self._on_params)
        self._apply(self._values)
        v = self._values
        self._sync = bool(v["sync_with_camera"])
        self._latency_ns = round(float(v["feature_latency_s"]) * 1e9)
        self._start_clock_ns: int | None = None
        self._last_imu_ns_clock: int | None = None
        self._mode = MODE_WAITING
        self._reset_state()
        self.last_output: TickOutput | None = None
        try:
            self._record: ServoRecordWriter | None = (
                ServoRecordWriter(v["record_csv"]) if v["record_csv"] else None)
        except OSError as e:
            raise ValueError(f"record_csv {v['record_csv']!r}: {e}") from e
        self._delta2_text = Lazy(lambda: np.round(self._delta2, 4).tolist())
        self._delta1_text = Lazy(lambda: f"{float(np.linalg.norm(self._delta1_prev)):.4f}")

        qos = sensor_qos(v["sensor_qos"])
        cmd_qos = command_qos(v["command_durability"])
        self._pub_vel = self.create_publisher(TwistStamped, "/servo/velocity_ref", cmd_qos)
        self._pub_acc = self.create_publisher(AccelStamped, "/servo/accel_ref", cmd_qos)
        self._pub_U = self.create_publisher(Vector3Stamped, "/servo/U", cmd_qos)
        self._pub_q = self.create_publisher(Vector3Stamped, "/servo/q", cmd_qos)
        self._pub_d1 = self.create_publisher(Vector3Stamped, "/servo/delta1", cmd_qos)
        # borders first: when both are ready in one executor pass, borders are handled first
        self._sub_borders = self.create_subscription(PolygonStamped, "/pipeline/borders",
                                                     self._on_borders, cmd_qos)
        self._sub_info = self.create_subscription(CameraInfo, "/camera/camera_info",
                                                  self._on_camera_info, qos)
        # IMU samples as serialized bytes (nodes.cdr: no message object per sample)
        self.create_subscription(Imu, "/imu/data", self._on_imu, qos, raw=True)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # wall-clock timer of the borders wait: running only while a tick waits
        self._wait_timer = self.create_timer(0.02, self._on_wait_timer, clock=self._steady)
        self._wait_timer.cancel()
        self.create_timer(1.0 / v["rate_hz"], self._on_watchdog)
        self.diag.set("mode", self._mode)
        self.diag.set("controller", v["controller"])
        self.get_logger().info(
            f"outer loop '{v['controller']}' at {v['rate_hz']} Hz (IMU-triggered), "
            f"v_r={v['v_r']} m/s, feature_timeout_s={v['feature_timeout_s']}, "
            f"feature_latency_s={v['feature_latency_s']}"
        )

    def _reset_state(self) -> None:
        """Controller state (never shared with anything else) at start and after a time jump."""
        self._grid = TickGrid(self._values["rate_hz"])
        self._U: Vec3 | None = None
        self._q: Vec3 | None = None
        self._h: np.ndarray | None = None  # (2, 3) border normals (Rives–Borrelly)
        self._rb_state: Any = None
        self._feat_stamp_ns: int | None = None  # stamp up to which (U, q) are propagated
        self._borders: deque[tuple[int, BorderPoints | None]] = deque(maxlen=32)
        self._last_valid_ns: int | None = None
        self._delta2 = np.zeros(2)
        self._delta1_prev = np.zeros(3)
        self._last_tick_ns: int | None = None
        self._last_seen_stamp: int | None = None  # newest borders stamp a tick has used
        self._last_imu: ImuSample | None = None
        self._announced: deque[int] = deque(maxlen=64)  # image stamps from camera_info
        self._given_up: set[int] = set()
        # ticks waiting for announced borders, oldest first; the wait of the oldest started at
        # _pending_since_ns (steady clock), None while nothing waits
        self._pending: deque[ImuSample] = deque()
        self._pending_since_ns: int | None = None
        if self._mode == MODE_SERVO:
            self._set_mode(MODE_WAITING, "state reset")

    # ------------------------------------------------------------------ parameters
    def _apply(self, values: dict[str, Any]) -> None:
        self._values = dict(values)
        self._params = OuterLoopParams.from_params({k: values[k] for k in OUTER_KEYS})
        self._R_bo = np.asarray(values["R_body_from_optical"], dtype=float).reshape(3, 3)
        self._rb = None
        self._rb_desired = None
        if values["controller"] == "rives_borrelly":
            from pipeline_servo.control.rives_borrelly import desired_lines

            self._rb = _rives_borrelly_params(values)
            self._rb_desired = desired_lines(self._rb, self._R_bo)

    def _on_params(self, values: dict[str, Any]) -> None:
        self._apply(values)
        self.get_logger().info("outer loop parameters updated")

    # ------------------------------------------------------------------ inputs
    def _on_camera_info(self, msg: CameraInfo) -> None:
        self.diag.tick("camera_info")
        if self._sync:
            self._announced.append(stamp_to_ns(msg.header.stamp))

    def _on_borders(self, msg: PolygonStamped) -> None:
        self.diag.tick("borders")
        stamp = stamp_to_ns(msg.header.stamp)
        try:
            pts = borders_from_polygon(msg)
        except MessageError as e:
            self.counters.inc("invalid_borders")
            self.get_logger().warning(f"invalid borders polygon ignored: {e}",
                                      throttle_duration_sec=5.0)
            pts = None
        if pts is None:
            self.counters.inc("empty_borders")
        if self._borders and stamp < self._borders[-1][0]:
            if stamp >= self._borders[-1][0] - TIME_JUMP_BACK_NS:
                self.counters.inc("out_of_order_borders")
                return
            self._borders.clear()  # time jumped back: the IMU handler resets the rest
        self._borders.append((stamp, pts))
        if self._pending:
            self._serve_pending()

    def _on_imu(self, msg: Imu | bytes) -> None:
        now_ns = self.get_clock().now().nanoseconds
        self.diag.tick("imu", now_ns)
        try:
            imu = imu_from_msg(msg)
        except MessageError as e:
            self.counters.inc("invalid_imu")
            self.get_logger().warning(f"IMU sample ignored: {e}", throttle_duration_sec=5.0)
            return
        if self._last_imu is not None and \
                imu.stamp_ns < self._last_imu.stamp_ns - TIME_JUMP_BACK_NS:
            self.counters.inc("time_jumps_back")
            self.get_logger().warning(
                f"IMU stamps jumped back by {(self._last_imu.stamp_ns - imu.stamp_ns) * 1e-9:.3f}"
                " s (clock reset?): controller state reset")
            self._reset_state()
        self._last_imu = imu
        self._last_imu_ns_clock = now_ns
        if self._mode == MODE_NO_IMU:
            self._set_mode(MODE_WAITING if self._last_valid_ns is None else MODE_HOLD,
                           "IMU back")
        if not self._grid.due(imu.stamp_ns):
            return
        # a tick: first take the borders and image announcements already received (the event
        # loop may have passed their subscriptions before they arrived; an announcement sent
        # before this IMU sample by the same sender has reached this process before it)
        take_waiting(self._sub_borders)
        take_waiting(self._sub_info)
        self._pending.append(imu)
        self._serve_pending()

    def _missing_images(self, t_ns: int) -> list[int]:
        """Announced image stamps ``≤ t − feature_latency`` whose borders are missing."""
        last_b = self._borders[-1][0] if self._borders else -1
        t_use = t_ns - self._latency_ns
        return [s for s in self._announced if last_b < s <= t_use and s not in self._given_up]

    def _missing_borders(self, t_ns: int) -> int | None:
        """Newest announced image stamp ``≤ t − feature_latency`` whose borders are missing."""
        return max(self._missing_images(t_ns), default=None)

    def _serve_pending(self) -> None:
        """Serve the waiting ticks in order, up to the first that still waits for borders.

        The oldest tick waits while an announced image it should use has no borders yet
        (``sync_with_camera``), unless more than ``max_waiting_ticks`` wait: then it is served
        with the borders it has. The wall-clock limit of a wait is :meth:`_on_wait_timer`'s.
        """
        while self._pending:
            head = self._pending[0]
            if self._sync and self._missing_borders(head.stamp_ns) is not None:
                if len(self._pending) <= self._values["max_waiting_ticks"]:
                    if self._pending_since_ns is None:
                        self._pending_since_ns = self._steady.now().nanoseconds
                        self._wait_timer.reset()
                    return
                self.counters.inc("borders_wait_superseded")
            self._pending.popleft()
            if self._pending_since_ns is not None:
                self._pending_since_ns = None
                self._wait_timer.cancel()
            self._tick(head)

    def _on_wait_timer(self) -> None:
        if not self._pending or self._pending_since_ns is None:
            self._wait_timer.cancel()
            return
        waited = (self._steady.now().nanoseconds - self._pending_since_ns) * 1e-9
        if waited < self._values["borders_wait_s"]:
            return
        missing = self._missing_images(self._pending[0].stamp_ns)
        if missing:
            # every image this tick waits for is given up, so that it is served now, with the
            # borders it has
            s = max(missing)
            self._given_up = {g for g in self._given_up if g in self._announced} | set(missing)
            self.counters.inc("borders_wait_timeouts")
            self.get_logger().warning(
                f"no borders for the image stamped {s * 1e-9:.3f} s after "
                f"{waited:.2f} s: tick served with older borders", throttle_duration_sec=5.0)
        self._pending_since_ns = None
        self._wait_timer.cancel()
        self._serve_pending()

    def _on_watchdog(self) -> None:
        now = self.get_clock().now().nanoseconds
        if now <= 0:
            return  # sim time not started yet
        if self._start_clock_ns is None:
            self._start_clock_ns = now
        last = self._last_imu_ns_clock if self._last_imu_ns_clock is not None \
            else self._start_clock_ns
        if (now - last) * 1e-9 <= self._values["imu_timeout_s"]:
            return
        if self._mode != MODE_NO_IMU:
            self._set_mode(MODE_NO_IMU, "no IMU data: publishing zero references")
        ref = Reference.zero()
        z = np.zeros(3)
        self._publish(now, ref, self._U if self._U is not None else z,
                      self._q if self._q is not None else z, z)

    # ------------------------------------------------------------------ the tick
    def _set_mode(self, mode: str, why: str) -> None:
        if mode == self._mode:
            return
        text = f"mode {self._mode} → {mode}: {why}"
        if mode in (MODE_HOLD, MODE_NO_IMU):
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)
        self._mode = mode
        self.diag.set("mode", mode)
        self.counters.inc(f"entered_{mode}")
        level = DiagnosticStatus.OK if mode == MODE_SERVO else DiagnosticStatus.WARN
        self.diag.status(level, mode)

    def _take_new_borders(self, t_ns: int) -> tuple[int, BorderPoints | None] | None:
        """Newest unused borders message stamped ``≤ t − feature_latency`` (else ``None``)."""
        newest = None
        t_use = t_ns - self._latency_ns
        for stamp, pts in self._borders:
            if stamp <= t_use and (self._last_seen_stamp is None or stamp > self._last_seen_stamp):
                newest = (stamp, pts)
        return newest

    def _tick(self, imu: ImuSample) -> None:
        t = imu.stamp_ns
        p = self._params
        dt = 0.0 if self._last_tick_ns is None else max(0.0, (t - self._last_tick_ns) * 1e-9)
        # Eq. (15) over the elapsed tick, δ̄1 held at its value of the previous tick
        if dt > 0.0 and self._mode == MODE_SERVO:
            self._delta2 = step_delta2(p, self._delta2, self._delta1_prev, dt)
        self._last_tick_ns = t

        # features: a new image, or propagation with the gyro
        detected = False
        new = self._take_new_borders(t)
        if new is not None:
            stamp, pts = new
            self._last_seen_stamp = stamp
            if pts is not None:
                try:
                    f = features_from_borders(pts, self._R_bo, U_prev=self._U,
                                              pipeline_direction=self._values[
                                                  "pipeline_direction"])
                except FeatureError as e:
                    self.counters.inc("degenerate_borders")
                    self.get_logger().warning(f"borders unusable: {e}",
                                              throttle_duration_sec=5.0)
                else:
                    dts = (t - stamp) * 1e-9
                    U, q = propagate_features(f.U, f.q, imu.Omega, dts)
                    self._U, self._q, self._feat_stamp_ns = U, q, t
                    if self._rb is not None:  # border normals: Rives–Borrelly only
                        self._h = _rotate(f.h, imu.Omega, dts)
                    self._last_valid_ns = stamp
                    detected = True
        if not detected and self._U is not None and self._q is not None:
            dtf = 0.0 if self._feat_stamp_ns is None else (t - self._feat_stamp_ns) * 1e-9
            self._U, self._q = propagate_features(self._U, self._q, imu.Omega, max(dtf, 0.0))
            if self._h is not None and self._rb is not None:
                self._h = _rotate(self._h, imu.Omega, max(dtf, 0.0))
            self._feat_stamp_ns = t

        fresh = self._last_valid_ns is not None and \
            (t - self._last_valid_ns) * 1e-9 <= self._values["feature_timeout_s"]
        if fresh and self._U is not None and self._q is not None:
            if self._mode != MODE_SERVO:
                if self._mode == MODE_HOLD:
                    self._delta2 = np.zeros(2)
                    self._rb_state = None
                self._set_mode(MODE_SERVO, "valid borders")
            try:
                ref = self._servo_reference(imu)
            except (FeatureError, ValueError) as e:
                self.counters.inc("reference_errors")
                self.get_logger().error(f"reference not computable, holding: {e}",
                                        throttle_duration_sec=5.0)
                ref = hold_reference(p.k_omega, imu.g_b, imu.Omega)
            d1 = ref.delta1
        else:
            if self._mode == MODE_SERVO:
                self._set_mode(MODE_HOLD, f"no valid borders for more than "
                                          f"{self._values['feature_timeout_s']} s: "
                                          "stop and hold")
            ref = hold_reference(p.k_omega, imu.g_b, imu.Omega)
            d1 = np.zeros(3)
        self._delta1_prev = np.asarray(d1, dtype=float)
        z = np.zeros(3)
        U = self._U if self._U is not None else z
        q = self._q if self._q is not None else z
        self._publish(t, ref, U, q, d1)
        self.last_output = TickOutput(t, self._mode, ref, U.copy(), q.copy(),
                                      np.asarray(d1, dtype=float).copy(), detected)
        # evaluated when /diagnostics is built (1 Hz), from the last tick's output
        self.diag.set("delta2_bar", self._delta2_text)
        self.diag.set("delta1_norm", self._delta1_text)

    def _servo_reference(self, imu: ImuSample) -> Reference:
        assert self._U is not None and self._q is not None
        if self._rb is None:
            return compute_reference(self._params, self._U, self._q, imu.g_b, imu.Omega,
                                     self._delta2)
        from pipeline_servo.control.features import ImageFeatures
        from pipeline_servo.control.rives_borrelly import RivesBorrellyState, rives_borrelly_step

        assert self._h is not None
        if self._rb_state is None:
            self._rb_state = RivesBorrellyState()
        f = ImageFeatures(h=self._h, U=self._U, q=self._q)
        ref, self._rb_state = rives_borrelly_step(
            self._rb, f, imu.g_b, imu.Omega, 1.0 / self._values["rate_hz"], self._rb_state,
            R_body_from_optical=self._R_bo, desired=self._rb_desired)
        return ref

    def _publish(self, stamp_ns: int, ref: Reference, U: Vec3, q: Vec3, d1: Vec3) -> None:
        fid = self._values["frame_id"]
        vals = np.concatenate([ref.V_r, ref.Omega_r, ref.dV_r, ref.dOmega_r])
        if not np.isfinite(vals).all():
            self.counters.inc("non_finite_references")
            self.get_logger().error("non-finite reference replaced by zero",
                                    throttle_duration_sec=5.0)
            ref = Reference.zero()
        # the references first: they are the inner loop's input, on the IMU → wrench path; the
        # plot topics after them (the simulator's record waits for those of its tick). Published
        # already serialized (nodes.cdr; the same bytes serialize_message gives).
        self._pub_vel.publish(vectors_cdr(stamp_ns, fid, ref.V_r, ref.Omega_r))
        self._pub_acc.publish(vectors_cdr(stamp_ns, fid, ref.dV_r, ref.dOmega_r))
        # the plot topics only when someone listens (a plotter, a recorder; not the lockstep
        # simulator, which reads this node's own record): three publishes a tick fewer
        for pub, v in ((self._pub_U, U), (self._pub_q, q), (self._pub_d1, d1)):
            if pub.get_subscription_count() > 0:
                pub.publish(vectors_cdr(stamp_ns, fid, v))
        self.counters.inc("ticks")
        if self._record is not None:
            try:
                self._record.write((stamp_ns * 1e-9, *U, *q, *d1, *ref.V_r, *ref.Omega_r))
            except OSError as e:
                self.counters.inc("record_errors")
                self.get_logger().error(f"record_csv: {e}; no more rows are recorded")
                self._record = None

    def close_outputs(self) -> None:
        """Close the record (``record_csv``); idempotent (``run_node`` calls it at shutdown)."""
        record = getattr(self, "_record", None)  # None too when __init__ failed before it
        if record is not None:
            record.close()
            self.get_logger().info(f"record of {record.rows} ticks: {record.path}")
            self._record = None  # rclpy may destroy the node twice

    def destroy_node(self) -> None:
        """Close the record (:meth:`close_outputs`), then destroy the node."""
        self.close_outputs()
        super().destroy_node()

    @property
    def mode(self) -> str:
        """Current mode (``servoing``, ``hold_no_borders``, ``waiting_for_borders``, ...)."""
        return self._mode

    @property
    def delta2_bar(self) -> np.ndarray:
        """Current ``δ̄2`` (copy)."""
        return self._delta2.copy()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run pipeline_servo outer_loop``."""
    return run_node(OuterLoopNode, argv)


if __name__ == "__main__":
    sys.exit(main())
