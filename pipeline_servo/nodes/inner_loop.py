"""ROS 2 node ``inner_loop``: reference velocities → control wrench (Eqs. 23–25).

Topics (``CONTRACT.md``):

* in  ``/servo/velocity_ref`` (TwistStamped) + ``/servo/accel_ref`` (AccelStamped, same stamp),
  reliable; ``/imu/data`` (Imu: Ω, ``g_b = Rᵀe3``) and ``/dvl/twist`` (V of B over ground, in
  B), sensor QoS;
* out ``/control/wrench`` (WrenchStamped: F_c, Γ_c in B at the centre of buoyancy), reliable,
  stamped with the reference's stamp; ``/diagnostics``.

Timing (lockstep protocol): the loop is *triggered by references*. When the velocity and
acceleration references of one stamp ``t`` are both in, the wrench is computed with the IMU
sample stamped ``t`` (the one that triggered the outer loop; if it has not arrived yet the
reference waits for it, at most ``imu_match_timeout_s`` of wall time, then the newest sample is
used and counted) and the latest DVL sample. Before computing, every DVL sample already
received is taken: a sample published before the IMU sample of the tick (as the lockstep
simulator does) has reached this process before the references, which the outer loop sends only
after that IMU sample (DDS does not order topics in general, but one sender's samples reach a
process's shared-memory port in order, and the references are caused by the IMU sample), so the
tick uses it even when the event loop had already passed the DVL subscription when it arrived.
The integral states of Eq. (24) are advanced by the stamp difference to the previous reference
(clipped to ``max_dt_s``).

``trigger: imu`` instead ticks on the IMU samples of the ``rate_hz`` grid (the outer loop's, see
``TickGrid``) with the references of the *previous* tick, one period old: the two loops run side
by side, as on a vehicle where they tick at the same rate unsynchronised, and the wrench of a
tick no longer waits for the outer loop's answer to the same IMU sample (in lockstep the chain
IMU → wrench loses a hop). The references of the previous tick are taken before the tick (sent
before the tick's IMU sample was published, they have reached this process); when they have
not come they are waited for (at most ``imu_match_timeout_s`` of wall time, then the newest
references kept are used and counted). The first tick has none: the hold wrench (zero
reference velocities with the DVL velocity, integrators frozen). The wrench is stamped with the
IMU sample.

Model and gains: the controller's own :class:`~pipeline_servo.model.VehicleModel` (parameters
``mass``, ``r_G``, ``J``, ``M_A11``, ``M_A12``, damping diagonals, ``buoyancy_ratio``; Table 1 by
default) and ``K_V``, ``K_Omega``, ``K_iV``, ``K_iOmega``; ``roll_actuated: false`` forces
``Γ_c1 ≡ 0``. Saturation to the thrusters' capability ``F_max``, ``Gamma_max`` (defaults: the
Girona 500 layout, 98 N thrusters: ``F_max = (196, 98, 196)`` N, ``Γ_max = (0, 68.6, 78.4)``
N·m), with anti-windup (an integrator is frozen on an axis while it is saturated and its error
pushes further into the limit).

Failsafe (logged once per transition, mode in ``/diagnostics``): with stale DVL (none for
``dvl_timeout_s``) the wrench is computed for a *hold*: zero reference velocities
``V_r = Ω_r = 0`` with V taken as 0 (no translational feedback without a velocity measurement),
so it keeps the restoring compensation (buoyancy, gravity torque) and the attitude-rate
damping ``K_Ω``; the integrators are frozen. With stale references (none for
``ref_timeout_s``) a watchdog publishes that hold wrench at ``rate_hz``, stamped with the node
clock (using the DVL velocity when it is fresh). With stale IMU too it publishes a zero wrench
(the vehicle's own restoring forces act).
"""

from __future__ import annotations

import sys
from collections import deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import AccelStamped, TwistStamped, TwistWithCovarianceStamped, WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu

from pipeline_servo.control.inner_loop import InnerLoop, InnerLoopGains, InnerLoopState, Wrench
from pipeline_servo.control.outer_loop import Reference
from pipeline_servo.model import ModelError, VehicleModel
from pipeline_servo.nodes.cdr import vectors_cdr
from pipeline_servo.nodes.diagnostics import Counters, Diagnostics, Lazy
from pipeline_servo.nodes.messages import (
    ImuSample,
    MessageError,
    accel_from_msg,
    dvl_from_msg,
    header_stamp_ns,
    imu_from_msg,
    twist_from_msg,
)
from pipeline_servo.nodes.params import COMMAND_DURABILITY_SPEC, ParamSpec, declare_parameters
from pipeline_servo.nodes.qos import command_qos, sensor_qos
from pipeline_servo.nodes.runtime import run_node, take_waiting
from pipeline_servo.nodes.timing import TickGrid, monotonic_ns

NODE_NAME = "inner_loop"

MODE_TRACK = "tracking"
MODE_HOLD_DVL = "hold_no_dvl"
MODE_HOLD_REF = "hold_no_reference"
MODE_NO_IMU = "zero_wrench_no_imu"
MODE_WAITING = "waiting_for_reference"

_M = VehicleModel.table1().as_params()

REFS_KEPT = 8
"""Trigger ``imu``: paired references kept by stamp (the newest ones)."""

TIME_JUMP_BACK_NS = 1_000_000_000
"""Input stamps going back by more than this (1 s) mean a clock reset (sim restart, bag loop):
integrators and buffers are reset instead of dropping everything until time catches up."""

MODEL_KEYS = ("mass", "r_G", "J", "M_A11", "M_A12", "D_Vl", "D_Vq", "D_Omega_l", "D_Omega_q",
              "buoyancy_ratio")
GAIN_KEYS = ("K_V", "K_Omega", "K_iV", "K_iOmega", "roll_actuated")

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("K_V", [330.8, 922.1, 960.0], "diag K_V of Eq. (24) [N·s/m]", (0.0, 1e5),
              length=3),
    ParamSpec("K_Omega", [351.8, 438.7, 280.0], "diag K_Ω of Eq. (24) [N·m·s/rad]", (0.0, 1e5),
              length=3),
    ParamSpec("K_iV", [0.0, 0.0, 0.0], "diag of the integral gain on Ṽ [N/m]", (0.0, 1e5),
              length=3),
    ParamSpec("K_iOmega", [0.0, 0.0, 0.0], "diag of the integral gain on Ω̃ [N·m/rad]",
              (0.0, 1e5), length=3),
    ParamSpec("roll_actuated", True, "false: Γ_c1 ≡ 0 (no roll authority, Girona 500)"),
    ParamSpec("r_C", [0.0, 0.0, 0.0], "camera position in B [m]; the wrench is at the CoB and V "
              "is B's velocity, so Eqs. (24)–(25) do not use it (declared for the shared "
              "parameter files)", (-5.0, 5.0), length=3),
    ParamSpec("mass", float(_M["mass"]), "m [kg] (Table 1)", (1.0, 1e4)),
    ParamSpec("r_G", list(_M["r_G"]), "centre of gravity in B [m] (Table 1)", (-5.0, 5.0),
              length=3),
    ParamSpec("J", list(_M["J"]), "J [kg·m²], row-major 3×3 (Table 1)", (-1e4, 1e4), length=9),
    ParamSpec("M_A11", list(_M["M_A11"]), "added mass M_A¹¹ [kg], row-major (Table 1)",
              (-1e4, 1e4), length=9),
    ParamSpec("M_A12", list(_M["M_A12"]), "added mass M_A¹² [kg·m], row-major (Table 1)",
              (-1e4, 1e4), length=9),
    ParamSpec("D_Vl", list(_M["D_Vl"]), "linear translational damping diagonal [N·s/m]",
              (0.0, 1e5), length=3),
    ParamSpec("D_Vq", list(_M["D_Vq"]), "quadratic translational damping diagonal [N·s²/m²]",
              (0.0, 1e5), length=3),
    ParamSpec("D_Omega_l", list(_M["D_Omega_l"]), "linear rotational damping diagonal",
              (0.0, 1e5), length=3),
    ParamSpec("D_Omega_q", list(_M["D_Omega_q"]), "quadratic rotational damping diagonal",
              (0.0, 1e5), length=3),
    ParamSpec("buoyancy_ratio", float(_M["buoyancy_ratio"]), "F_b/(m g) (Table 1: 1.047)",
              (0.5, 1.5)),
    ParamSpec("F_max", [196.0, 98.0, 196.0], "force saturation |F_c,i| ≤ F_max,i [N] "
              "(Girona 500: 2×98 N surge, 98 N sway, 2×98 N heave)", (0.0, 1e5), length=3),
    ParamSpec("Gamma_max", [0.0, 68.6, 78.4], "torque saturation |Γ_c,i| ≤ Γ_max,i [N·m] "
              "(Girona 500: no roll, 2×98 N at ±0.35 m pitch, at ±0.4 m yaw)", (0.0, 1e5),
              length=3),
    ParamSpec("rate_hz", 50.0, "control rate (watchdog hold wrench rate; trigger imu: the tick "
              "grid, the outer loop's rate_hz) [Hz]", (1.0, 1000.0), read_only=True),
    ParamSpec("trigger", "reference", "reference: a tick when the references of a stamp are in, "
              "with the IMU sample of that stamp; imu: a tick on each IMU sample of the rate_hz "
              "grid, with the references of the previous tick (one period old, as two loops "
              "running side by side on a vehicle; the wrench then does not wait for the outer "
              "loop)", read_only=True, choices=("reference", "imu")),
    ParamSpec("ref_timeout_s", 0.5, "no reference for this long → hold wrench [s]",
              (0.01, 60.0)),
    ParamSpec("dvl_timeout_s", 1.0, "no DVL for this long → hold (no velocity feedback) [s]",
              (0.01, 60.0)),
    ParamSpec("imu_timeout_s", 0.5, "no IMU for this long → zero wrench [s]", (0.01, 60.0)),
    ParamSpec("imu_match_timeout_s", 0.2, "longest wall-clock wait of a reference for the "
              "IMU sample of its stamp [s]", (0.0, 10.0)),
    ParamSpec("max_dt_s", 0.1, "largest integration step of the integrators [s]",
              (1e-4, 10.0)),
    ParamSpec("frame_id", "base_link", "frame of the published wrench (body FRD, CoB)",
              read_only=True),
    ParamSpec("sensor_qos", "best_effort", "QoS of /imu/data and /dvl/twist", read_only=True,
              choices=("best_effort", "reliable")),
    COMMAND_DURABILITY_SPEC,
)


def _validate(values: dict[str, Any]) -> str | None:
    try:
        build_controller(values)
    except (ModelError, ValueError) as e:
        return str(e)
    return None


def _limit_for_core(limits: Any) -> np.ndarray:
    """Node limits (0 = axis without authority) → the core's (positive, ``inf`` = no limit)."""
    a = np.asarray(limits, dtype=float)
    return np.where(a > 0.0, a, np.inf)


def build_controller(values: dict[str, Any]) -> InnerLoop:
    """The pure :class:`InnerLoop` for a full parameter set (model, gains, saturation).

    A zero limit (e.g. the Girona 500's roll torque) is passed as "no limit" and the node then
    forces that component to 0 and freezes its integrator (:func:`control_step`).
    """
    model = VehicleModel.from_params({k: values[k] for k in MODEL_KEYS})
    gains = InnerLoopGains.from_params({k: values[k] for k in GAIN_KEYS})
    return InnerLoop(model, gains, F_max=_limit_for_core(values["F_max"]),
                     Gamma_max=_limit_for_core(values["Gamma_max"]))


def control_step(
    ctrl: InnerLoop,
    F_max: Any,
    Gamma_max: Any,
    ref: Reference,
    V: Any,
    Omega: Any,
    g_b: Any,
    dt: float,
    state: InnerLoopState,
) -> tuple[Wrench, InnerLoopState]:
    """``ctrl.step`` plus the axes without authority (limit 0): output 0, integrator frozen."""
    w, new = ctrl.step(ref, V, Omega, g_b, dt, state)
    dead_F = np.asarray(F_max, dtype=float) <= 0.0
    dead_G = np.asarray(Gamma_max, dtype=float) <= 0.0
    if not (dead_F.any() or dead_G.any()):
        return w, new
    F = np.where(dead_F, 0.0, w.F_c)
    G = np.where(dead_G, 0.0, w.Gamma_c)
    z_V = np.where(dead_F, state.z_V, new.z_V)
    z_W = np.where(dead_G, state.z_Omega, new.z_Omega)
    return Wrench(F_c=F, Gamma_c=G), InnerLoopState(z_V=z_V, z_Omega=z_W)


class InnerLoopNode(Node):
    """The inner loop (see the module docstring for topics, timing and the failsafe)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.diag = Diagnostics(self)
        self.counters = Counters(self.diag)
        self._values = declare_parameters(self, PARAMS, _validate, self._on_params)
        self._ctrl = build_controller(self._values)
        v = self._values
        self._dvl_clock_ns: int | None = None
        self._imu_clock_ns: int | None = None
        self._ref_clock_ns: int | None = None
        self._start_clock_ns: int | None = None
        self._reset_state()
        self._mode = MODE_WAITING
        self.last_wrench: Wrench | None = None
        self.latency_ns: deque[int] = deque(maxlen=1000)  # reference arrival → wrench [ns]
        self._saturated_axes = Lazy(self._saturated_text)
        self._latency_median = Lazy(self._latency_text)
        self._arrival_ns: int | None = None

        qos = sensor_qos(v["sensor_qos"])
        cmd_qos = command_qos(v["command_durability"])
        self._pub = self.create_publisher(WrenchStamped, "/control/wrench", cmd_qos)
        # the high-rate inputs as serialized bytes (nodes.cdr: no message object per sample)
        self.create_subscription(Imu, "/imu/data", self._on_imu, qos, raw=True)
        self._dvl_sub = self.create_subscription(TwistWithCovarianceStamped, "/dvl/twist",
                                                 self._on_dvl, qos)
        self._vel_sub = self.create_subscription(TwistStamped, "/servo/velocity_ref",
                                                 self._on_vel, cmd_qos, raw=True)
        self._acc_sub = self.create_subscription(AccelStamped, "/servo/accel_ref", self._on_acc,
                                                 cmd_qos, raw=True)
        # trigger imu: the references are needed only at the next IMU tick, which takes them
        # (take_waiting): they do not wake the event loop (MessagePump's quiet subscriptions),
        # except while a tick waits for them; the watchdog drains them at rate_hz otherwise
        self._ref_subs = {self._vel_sub, self._acc_sub}
        self.quiet_subscriptions: set[Any] = set()
        self._set_tick_pending(None)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        # wall-clock timer of the IMU wait: running only while a reference waits
        self._wait_timer = self.create_timer(0.02, self._on_wait_timer, clock=self._steady)
        self._wait_timer.cancel()
        self.create_timer(1.0 / v["rate_hz"], self._on_watchdog)
        self.diag.set("mode", self._mode)
        self.get_logger().info(
            f"inner loop: trigger={v['trigger']}, roll_actuated={v['roll_actuated']}, "
            f"F_max={v['F_max']}, Gamma_max={v['Gamma_max']}"
        )

    def _reset_state(self) -> None:
        """Integrators and buffers at start and after a time jump (never shared)."""
        self._state = InnerLoopState()
        self._vel: dict[int, TwistStamped | bytes] = {}
        self._acc: dict[int, AccelStamped | bytes] = {}
        self._imu: deque[ImuSample] = deque(maxlen=256)
        self._dvl: tuple[int, np.ndarray] | None = None
        self._last_ref_stamp: int | None = None  # stamp of the last computed tick
        self._pending: list[tuple[int, Reference, int]] = []  # (stamp, ref, wall since)
        # trigger imu: the tick grid, paired references by stamp, the previous tick's stamp and
        # a tick waiting for its reference (tick stamp, reference stamp needed, wall since)
        self._grid = (TickGrid(self._values["rate_hz"]) if self._values["trigger"] == "imu"
                      else None)
        self._refs: dict[int, Reference] = {}
        self._last_pair_stamp: int | None = None
        self._prev_tick: int | None = None
        self._tick_pending: tuple[int, int, int] | None = None
        self._set_tick_pending(None)

    def _time_jump(self, what: str, back_ns: int) -> None:
        self.counters.inc("time_jumps_back")
        self.get_logger().warning(f"{what} stamps jumped back by {back_ns * 1e-9:.3f} s "
                                  "(clock reset?): integrators and buffers reset")
        self._reset_state()

    # ------------------------------------------------------------------ parameters
    def _on_params(self, values: dict[str, Any]) -> None:
        self._values = dict(values)
        self._ctrl = build_controller(values)
        self.get_logger().info("inner loop parameters updated")

    # ------------------------------------------------------------------ inputs
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_imu(self, msg: Imu | bytes) -> None:
        now_ns = self._now_ns()
        self.diag.tick("imu", now_ns)
        try:
            s = imu_from_msg(msg)
        except MessageError as e:
            self.counters.inc("invalid_imu")
            self.get_logger().warning(f"IMU sample ignored: {e}", throttle_duration_sec=5.0)
            return
        if self._imu and s.stamp_ns < self._imu[-1].stamp_ns:
            if s.stamp_ns >= self._imu[-1].stamp_ns - TIME_JUMP_BACK_NS:
                self.counters.inc("out_of_order_imu")
                return
            self._time_jump("IMU", self._imu[-1].stamp_ns - s.stamp_ns)
        self._imu.append(s)
        self._imu_clock_ns = now_ns
        if self._grid is not None:
            if self._grid.due(s.stamp_ns):
                self._imu_tick(s.stamp_ns)
            return
        if self._pending:
            ready = [p for p in self._pending if p[0] <= s.stamp_ns]
            self._pending = [p for p in self._pending if p[0] > s.stamp_ns]
            for stamp, ref, _ in ready:
                self._compute(stamp, ref)

    def _on_dvl(self, msg: TwistWithCovarianceStamped) -> None:
        self.diag.tick("dvl")
        try:
            self._dvl = dvl_from_msg(msg)
        except MessageError as e:
            self.counters.inc("invalid_dvl")
            self.get_logger().warning(f"DVL sample ignored: {e}", throttle_duration_sec=5.0)
            return
        self._dvl_clock_ns = self._now_ns()

    def _on_vel(self, msg: TwistStamped | bytes) -> None:
        self._on_reference("velocity_ref", self._vel, msg)

    def _on_acc(self, msg: AccelStamped | bytes) -> None:
        self._on_reference("accel_ref", self._acc, msg)

    def _on_reference(self, name: str, halves: dict[int, TwistStamped | AccelStamped | bytes],
                      msg: TwistStamped | AccelStamped | bytes) -> None:
        """Keep one half of a reference pair by its stamp; compute when both are in."""
        self.diag.tick(name)
        self._arrival_ns = monotonic_ns()
        try:
            stamp = header_stamp_ns(msg)
        except MessageError as e:
            self.counters.inc("invalid_references")
            self.get_logger().warning(f"reference ignored: {e}", throttle_duration_sec=5.0)
            return
        halves[stamp] = msg
        self._try_pair(stamp)

    def _try_pair(self, stamp: int) -> None:
        if stamp not in self._vel or stamp not in self._acc:
            return
        vel, acc = self._vel.pop(stamp), self._acc.pop(stamp)
        for d in (self._vel, self._acc):  # unmatched halves older than this pair: dropped
            old = [s for s in d if s < stamp]
            for s in old:
                del d[s]
            if old:
                self.counters.inc("unpaired_references", len(old))
        try:
            _, V_r, Omega_r = twist_from_msg(vel)
            _, dV_r, dOmega_r = accel_from_msg(acc)
        except MessageError as e:
            self.counters.inc("invalid_references")
            self.get_logger().warning(f"reference ignored: {e}", throttle_duration_sec=5.0)
            return
        last = self._last_pair_stamp if self._grid is not None else self._last_ref_stamp
        if last is not None and stamp <= last:
            if stamp >= last - TIME_JUMP_BACK_NS:
                self.counters.inc("out_of_order_references")
                return
            self._time_jump("reference", last - stamp)
        self._ref_clock_ns = self._now_ns()
        ref = Reference(V_r=V_r, Omega_r=Omega_r, dV_r=dV_r, dOmega_r=dOmega_r)
        if self._grid is not None:
            self._last_pair_stamp = stamp
            self._refs[stamp] = ref
            for old in sorted(self._refs)[:-REFS_KEPT]:
                del self._refs[old]
            tp = self._tick_pending
            if tp is not None and stamp >= tp[1]:
                self._set_tick_pending(None)
                self._compute(tp[0], ref)
            return
        if not self._imu or self._imu[-1].stamp_ns < stamp:
            self._pending.append((stamp, ref, self._steady.now().nanoseconds))
            self._wait_timer.reset()
            return
        self._compute(stamp, ref)

    def _imu_tick(self, t: int) -> None:
        """Trigger ``imu``: the tick at IMU stamp ``t`` with the previous tick's references."""
        # references already received first (the event loop may have passed their
        # subscriptions; the outer loop sent them before this IMU sample was published)
        take_waiting(self._vel_sub)
        take_waiting(self._acc_sub)
        if self._tick_pending is not None:  # a newer tick while one waits: serve it now
            self._serve_late_tick()
        prev, self._prev_tick = self._prev_tick, t
        if prev is None:  # no tick before: no reference of it
            self._compute(t, None)
        elif prev in self._refs:
            self._compute(t, self._refs[prev])
        else:
            self._set_tick_pending((t, prev, self._steady.now().nanoseconds))
            self._wait_timer.reset()

    def _set_tick_pending(self, pending: tuple[int, int, int] | None) -> None:
        """Set the tick waiting for its references; they wake the loop only while one waits."""
        self._tick_pending = pending
        subs = getattr(self, "_ref_subs", None)  # None while __init__ builds the node
        if subs is not None and self._grid is not None:
            self.quiet_subscriptions = set() if pending is not None else set(subs)

    def _serve_late_tick(self) -> None:
        """A tick whose references did not come: the newest references kept, else a hold."""
        assert self._tick_pending is not None
        t, need, _ = self._tick_pending
        self._set_tick_pending(None)
        self.counters.inc("reference_match_timeouts")
        self.get_logger().warning(
            f"no references stamped {need * 1e-9:.3f} s for the tick at {t * 1e-9:.3f} s: "
            "using the newest ones", throttle_duration_sec=5.0)
        newest = max((s for s in self._refs if s < t), default=None)
        self._compute(t, None if newest is None else self._refs[newest])

    def _on_wait_timer(self) -> None:
        if self._tick_pending is not None:
            waited = self._steady.now().nanoseconds - self._tick_pending[2]
            if waited >= self._values["imu_match_timeout_s"] * 1e9:
                self._serve_late_tick()
        if not self._pending:
            if self._tick_pending is None:
                self._wait_timer.cancel()
            return
        now = self._steady.now().nanoseconds
        limit = self._values["imu_match_timeout_s"] * 1e9
        late = [p for p in self._pending if now - p[2] >= limit]
        if not late:
            return
        self._pending = [p for p in self._pending if now - p[2] < limit]
        for stamp, ref, _ in late:
            self.counters.inc("imu_match_timeouts")
            self.get_logger().warning(
                f"no IMU sample stamped {stamp * 1e-9:.3f} s: using the newest one",
                throttle_duration_sec=5.0)
            self._compute(stamp, ref)

    # ------------------------------------------------------------------ the control step
    def _imu_for(self, stamp: int) -> ImuSample | None:
        best = None
        for s in reversed(self._imu):  # in stamp order: the match is near the end
            if s.stamp_ns == stamp:
                return s
            if best is None and s.stamp_ns <= stamp:
                best = s
        if best is None and self._imu:
            best = self._imu[-1]
        self.counters.inc("imu_not_matched")
        return best

    def _set_mode(self, mode: str, why: str) -> None:
        if mode == self._mode:
            return
        text = f"mode {self._mode} → {mode}: {why}"
        if mode == MODE_TRACK:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)
        self._mode = mode
        self.diag.set("mode", mode)
        self.counters.inc(f"entered_{mode}")
        self.diag.status(DiagnosticStatus.OK if mode == MODE_TRACK else DiagnosticStatus.WARN,
                         mode)

    def _dvl_fresh(self, stamp: int) -> bool:
        if self._dvl is None:
            return False
        return (stamp - self._dvl[0]) * 1e-9 <= self._values["dvl_timeout_s"]

    def _compute(self, stamp: int, ref: Reference | None) -> None:
        """The wrench of the tick ``stamp``.

        ``ref=None`` (trigger ``imu``, no reference of a previous tick yet): the hold wrench,
        integrators frozen.
        """
        # every DVL sample already received first (module docstring, *Timing*)
        take_waiting(self._dvl_sub)
        imu = self._imu_for(stamp)
        if imu is None:
            self.counters.inc("no_imu")
            self._publish(stamp, Wrench(F_c=np.zeros(3), Gamma_c=np.zeros(3)))
            return
        if ref is None:
            self.counters.inc("ticks_without_reference")
            V = self._dvl[1] if self._dvl is not None and self._dvl_fresh(stamp) else np.zeros(3)
            self._publish(stamp, self._hold(V, imu))
            return
        dt = 0.0 if self._last_ref_stamp is None else \
            min(max(0.0, (stamp - self._last_ref_stamp) * 1e-9), self._values["max_dt_s"])
        self._last_ref_stamp = stamp
        if self._dvl_fresh(stamp):
            assert self._dvl is not None
            self._set_mode(MODE_TRACK, "references, IMU and DVL in")
            wrench, self._state = self._step(ref, self._dvl[1], imu, dt)
        else:
            self._set_mode(MODE_HOLD_DVL, f"no DVL for more than "
                                          f"{self._values['dvl_timeout_s']} s: hold")
            wrench = self._hold(np.zeros(3), imu)
        self._publish(stamp, wrench)
        if self._arrival_ns is not None:
            self.latency_ns.append(monotonic_ns() - self._arrival_ns)

    def _hold(self, V: np.ndarray, imu: ImuSample) -> Wrench:
        """The hold wrench: zero reference velocities, integrators frozen (not advanced)."""
        return self._step(Reference.zero(), V, imu, 0.0)[0]

    def _step(self, ref: Reference, V: np.ndarray, imu: ImuSample, dt: float) -> (
            tuple[Wrench, InnerLoopState]):
        try:
            return control_step(self._ctrl, self._values["F_max"], self._values["Gamma_max"],
                                ref, V, imu.Omega, imu.g_b, dt, self._state)
        except ValueError as e:  # InnerLoopError: inputs were validated, so a bug: hold 0
            self.counters.inc("control_errors")
            self.get_logger().error(f"inner loop step failed: {e}", throttle_duration_sec=5.0)
            return Wrench(F_c=np.zeros(3), Gamma_c=np.zeros(3)), self._state

    def _on_watchdog(self) -> None:
        if self.quiet_subscriptions:  # references that did not wake the loop: take them now
            take_waiting(self._vel_sub)
            take_waiting(self._acc_sub)
        now = self._now_ns()
        if now <= 0:
            return  # sim time not started yet
        if self._start_clock_ns is None:
            self._start_clock_ns = now
        last_ref = self._ref_clock_ns if self._ref_clock_ns is not None else self._start_clock_ns
        if (now - last_ref) * 1e-9 <= self._values["ref_timeout_s"]:
            return
        last_imu = self._imu_clock_ns if self._imu_clock_ns is not None else self._start_clock_ns
        if not self._imu or (now - last_imu) * 1e-9 > self._values["imu_timeout_s"]:
            self._set_mode(MODE_NO_IMU, "no references and no IMU: zero wrench")
            self._publish(now, Wrench(F_c=np.zeros(3), Gamma_c=np.zeros(3)))
            return
        self._set_mode(MODE_HOLD_REF, f"no references for more than "
                                      f"{self._values['ref_timeout_s']} s: hold")
        imu = self._imu[-1]
        dvl_fresh = self._dvl is not None and self._dvl_clock_ns is not None and \
            (now - self._dvl_clock_ns) * 1e-9 <= self._values["dvl_timeout_s"]
        V = self._dvl[1] if dvl_fresh and self._dvl is not None else np.zeros(3)
        self._publish(now, self._hold(V, imu))

    def _publish(self, stamp: int, w: Wrench) -> None:
        F, G = np.asarray(w.F_c, dtype=float), np.asarray(w.Gamma_c, dtype=float)
        if not (np.isfinite(F).all() and np.isfinite(G).all()):
            self.counters.inc("non_finite_wrench")
            self.get_logger().error("non-finite wrench replaced by zero",
                                    throttle_duration_sec=5.0)
            F, G = np.zeros(3), np.zeros(3)
            w = Wrench(F_c=F, Gamma_c=G)
        self._pub.publish(vectors_cdr(stamp, self._values["frame_id"], F, G))  # serialized
        self.last_wrench = w
        self.counters.inc("wrenches")
        # evaluated when /diagnostics is built (1 Hz), not at every wrench
        self.diag.set("saturated_axes", self._saturated_axes)
        if self.latency_ns:
            self.diag.set("latency_ms_median", self._latency_median)

    def _saturated_text(self) -> str:
        """Axes of the last wrench at their limit (``FxFyFzGxGyGz`` letters, or ``none``)."""
        if self.last_wrench is None:
            return "none"
        F = np.asarray(self.last_wrench.F_c, dtype=float)
        G = np.asarray(self.last_wrench.Gamma_c, dtype=float)
        fm = np.asarray(self._values["F_max"])
        gm = np.asarray(self._values["Gamma_max"])
        sat = np.concatenate([np.abs(F) >= fm - 1e-9, np.abs(G) >= gm - 1e-9]) & \
            np.concatenate([fm > 0.0, gm > 0.0])
        return "".join("FxFyFzGxGyGz"[2 * i:2 * i + 2] for i in np.flatnonzero(sat)) or "none"

    def _latency_text(self) -> str:
        return f"{np.median(self.latency_ns) * 1e-6:.3f}" if self.latency_ns else "nan"

    @property
    def mode(self) -> str:
        """Current mode (``tracking``, ``hold_no_dvl``, ``hold_no_reference``, ...)."""
        return self._mode

    @property
    def state(self) -> InnerLoopState:
        """Current integrator state."""
        return self._state


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run pipeline_servo inner_loop``."""
    return run_node(InnerLoopNode, argv)


if __name__ == "__main__":
    sys.exit(main())
