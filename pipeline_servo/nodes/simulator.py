"""ROS 2 node ``simulator``: vehicle, thrusters, camera, IMU, DVL and the pool stand-in.

The plant is the true model of Table 1 (parameters ``mass``, ``r_G``, ``J``, ``M_A11``, ...,
``buoyancy_ratio``) integrated by ``sim.dynamics.step`` (RKMK4 on SO(3)) at ``physics_rate_hz``
with the constant current ``current_v_f`` (world NED). ``/control/wrench`` (F_c, Γ_c in B at
the CoB) goes through the Girona 500 thruster model (``sim.thrusters``: 5 thrusters, allocation,
saturation at ``thruster_max_N``, first-order lag ``thruster_time_constant_s``; no roll torque);
saturation is counted and reported.

Published (``CONTRACT.md``): ``/camera/image_raw`` (bgr8, or ``/camera/image_raw/compressed``
with ``image_transport: compressed``) and ``/camera/camera_info`` (K, D plumb_bob) at
``camera_rate_hz``, rendered by ``vision.render.Renderer`` (in this process: with a camera
latency the frame of a step is drawn from that step's plant state after the sensors of the step's
control tick, or of the next one, are out, while the inner loop computes the wrench; or,
``render_process: true``, in a child process, ``sim.render_process``, the same images, each
published once it is back and at the latest before the lockstep waits for its borders);
``/imu/data`` at ``imu_rate_hz``
(orientation of B w.r.t. NED, Ω in B; ``sim.sensors.Imu``); ``/dvl/twist`` at ``dvl_rate_hz``
(V over ground in B, noise, bias, latency, dropouts; ``sim.sensors.Dvl``); ``/sim/ground_truth``
(nav_msgs/Odometry: pose of B in NED, twist in B) at ``ground_truth_rate_hz``, ``/clock`` at
``clock_rate_hz`` (see *Time*) and ``/diagnostics``.

Time. Physics step ``k`` is at ``t_k = k·dt`` (integer nanoseconds). ``mode: lockstep`` follows
the lockstep protocol: after publishing an image stamped ``t_k`` the simulator waits for
``/pipeline/borders`` stamped ``t_k`` — right away by default, or, with ``camera_latency_s`` =
L > 0, only before the sensors of the first step at or after ``t_k + L`` go out, so that the
detector works while the loop runs on (the outer loop then uses those borders from the tick at
``t_k + L``, its ``feature_latency_s``, and propagates them over the latency with the gyro, as
on a vehicle whose detector answers late); it then publishes the DVL (when due), IMU and ground
truth (the IMU sample of a step without control tick is published just before the next step's
messages, so that the controllers take both in one wake-up: same sample, same stamp); at a
control tick (``control_rate_hz``) it waits for ``/control/wrench`` stamped
``t_k``; then it publishes ``/clock = t_k`` when due (``clock_rate_hz``, default 50 Hz: every
control tick; after the wrench so that the nodes handle it while the physics runs, off the
IMU → wrench path) and integrates to ``t_{k+1}``. The nodes' timers (watchdogs, diagnostics)
follow this clock, so they see ``t_k`` up to one ``/clock`` period late; control uses stamps.
A wait longer than ``lockstep_timeout_s`` (wall clock) is logged and counted and the last
wrench is kept;
``max_consecutive_timeouts`` in a row end the run (controllers gone). ``mode: realtime`` never
waits and paces the steps with the wall clock (``realtime_speed`` × real time). Before the first
step the simulator waits (at most ``wait_for_peers_s``) until the detector, the outer loop and
the inner loop are on the graph.

Recording. At every control tick a row of the run-record table (``tools.run_summary``) is kept:
true pose and velocities, the outer loop's ``/servo/U``, ``/servo/q``, ``/servo/delta1`` and
``/servo/velocity_ref``, the commanded wrench, the camera centre's lateral and height errors
(``sim.pipe_geometry.lateral_and_height_errors`` w.r.t. ``desired_distance(|q_star|)``) and
whether the borders of the last image the lockstep waited for were a detection (realtime: the
latest borders received), so that the record does not depend on delivery times. In lockstep,
once the tick's wrench is in, the simulator also waits (≤ ``SERVO_WAIT_S``) for the outer
loop's ``/servo/*`` of that tick when an outer loop publishes them, so the record does not
depend on delivery order. With
``record_servo_topics: false`` the simulator does not subscribe to ``/servo/*`` at all and leaves
those columns empty: the outer loop then keeps its own record (its ``record_csv``), which
``sim_loop.sh`` merges into this one by stamp (``tools.run_summary.merge_servo_record``). After
``duration_s`` of simulated time (or on SIGINT/SIGTERM) the rows go to ``record_csv`` and the
run's figures (real-time factor, lockstep timeouts, detection rate, saturation, sensor counters)
to ``summary_json``; the node exits 0.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
import rclpy.exceptions
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import (
    PolygonStamped,
    TwistStamped,
    TwistWithCovarianceStamped,
    Vector3Stamped,
    WrenchStamped,
)
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from sensor_msgs.msg import Imu as ImuMsg

from pipeline_servo.geometry import (
    R_BODY_FROM_OPTICAL_DOWN,
    GeometryError,
    R_to_euler,
    R_to_quat,
    euler_to_R,
)
from pipeline_servo.model import ModelError, VehicleModel
from pipeline_servo.nodes.cdr import clock_cdr, image_cdr, imu_cdr
from pipeline_servo.nodes.diagnostics import Counters, Diagnostics
from pipeline_servo.nodes.messages import (
    MessageError,
    camera_info_msg,
    compressed_image_msg,
    dvl_msg,
    make_header,
    stamp_to_ns,
    stamped_vectors,
    wrench_from_msg,
)
from pipeline_servo.nodes.params import OPENCV_THREADS_SPEC, ParamSpec, declare_parameters
from pipeline_servo.nodes.qos import COMMAND_QOS, sensor_qos
from pipeline_servo.nodes.runtime import (
    MessagePump,
    init_without_signal_handlers,
    set_opencv_threads,
    teardown_guard,
)
from pipeline_servo.sim import dynamics, thrusters
from pipeline_servo.sim.pipe_geometry import Pipeline, desired_distance, lateral_and_height_errors
from pipeline_servo.sim.render_process import RenderProcess, RenderProcessError
from pipeline_servo.sim.sensors import (
    NS_PER_S,
    Dvl,
    DvlParams,
    Imu,
    ImuParams,
    SampleSchedule,
    SensorError,
)
from pipeline_servo.tools.run_summary import OUTPUTS_CLOSED, RUN_COLUMNS, write_run_csv
from pipeline_servo.vision.image_codec import encode_image

_TABLE1 = VehicleModel.table1().as_params()
_MODEL_KEYS = tuple(_TABLE1)
_IMU = ImuParams()
_DVL = DvlParams()
_THR = thrusters.ThrusterConfig()

PARAMS: tuple[ParamSpec, ...] = (
    # --- time
    ParamSpec("mode", "lockstep", "lockstep: wait for the controllers at every image and "
              "control tick; realtime: paced by the wall clock", read_only=True,
              choices=("lockstep", "realtime")),
    ParamSpec("physics_rate_hz", 100.0, "integration rate [Hz]", (100.0, 5000.0),
              read_only=True),
    ParamSpec("control_rate_hz", 50.0, "control ticks (the outer loop's rate_hz) [Hz]",
              (1.0, 1000.0), read_only=True),
    ParamSpec("camera_rate_hz", 7.0, "camera frame rate [Hz] (Sec. 5.2: 5–7 Hz)", (0.1, 100.0),
              read_only=True),
    ParamSpec("imu_rate_hz", _IMU.rate_hz, "IMU rate [Hz]", (1.0, 1000.0), read_only=True),
    ParamSpec("dvl_rate_hz", _DVL.rate_hz, "DVL rate [Hz]", (0.1, 100.0), read_only=True),
    ParamSpec("ground_truth_rate_hz", 50.0, "/sim/ground_truth rate [Hz]", (0.1, 5000.0),
              read_only=True),
    ParamSpec("dvl_lead_s", 0.0, "lockstep: wall-clock pause between a DVL sample and the "
              "IMU sample of the same step [s]; 0: not needed, the inner loop takes every DVL "
              "sample received before it computes a tick", (0.0, 0.1), read_only=True),
    ParamSpec("camera_latency_s", 0.0, "lockstep: the simulation waits for the borders of an "
              "image stamped s before the sensors of the first step at s + camera_latency_s, "
              "not before those of step s: detection runs while the loop goes on, as on a "
              "vehicle (set the outer loop's feature_latency_s to the same value) [s]",
              (0.0, 1.0), read_only=True),
    ParamSpec("clock_rate_hz", 50.0, "/clock rate [Hz] on the physics grid (default: the "
              "control rate; the nodes' timers and watchdogs advance with it; ≥ "
              "physics_rate_hz = every step)", (0.1, 5000.0), read_only=True),
    ParamSpec("duration_s", 90.0, "simulated duration [s]; 0 = until SIGINT", (0.0, 1e6),
              read_only=True),
    ParamSpec("lockstep_timeout_s", 5.0, "longest wall-clock wait for borders or wrench [s]",
              (0.01, 600.0), read_only=True),
    ParamSpec("max_consecutive_timeouts", 5, "this many lockstep timeouts in a row end the run",
              (1, 1000000), read_only=True),
    ParamSpec("wait_for_peers_s", 30.0, "longest wall-clock wait for the detector and control "
              "nodes at start [s]; 0 = do not wait", (0.0, 600.0), read_only=True),
    ParamSpec("startup_settle_s", 0.5, "wall-clock pause after the peers appeared [s]",
              (0.0, 60.0), read_only=True),
    ParamSpec("realtime_speed", 1.0, "realtime mode: simulated seconds per wall second",
              (0.01, 100.0), read_only=True),
    # --- scene and plant
    ParamSpec("seed", 1, "seed of the sensors' and the renderer's random generators",
              (0, 2**31 - 1), read_only=True),
    ParamSpec("current_v_f", [0.0, 0.0, 0.0], "constant current v_f, world NED [m/s]",
              (-3.0, 3.0), read_only=True, length=3),
    ParamSpec("pipe_slope", 0.0, "pipeline slope β in the x–z plane [rad] (Sec. 3)",
              (-1.2, 1.2), read_only=True),
    ParamSpec("pipe_radius", 0.1, "pipeline radius [m] (Sec. 5.2: diameter ≈ 0.2 m)",
              (0.01, 2.0), read_only=True),
    ParamSpec("initial_position", [0.0, 0.3, -1.7], "initial p of B, world NED [m]",
              (-1e4, 1e4), read_only=True, length=3),
    ParamSpec("initial_rpy_deg", [0.0, 0.0, 15.0], "initial roll, pitch, yaw (ZYX) [deg]",
              (-180.0, 180.0), read_only=True, length=3),
    ParamSpec("initial_velocity", [0.0, 0.0, 0.0], "initial V in B [m/s]", (-5.0, 5.0),
              read_only=True, length=3),
    ParamSpec("initial_omega", [0.0, 0.0, 0.0], "initial Ω in B [rad/s]", (-5.0, 5.0),
              read_only=True, length=3),
    ParamSpec("floor_texture", "sand", "sea floor texture of the renderer", read_only=True,
              choices=("sand", "gravel", "tiles")),
    ParamSpec("turbidity", 0.3, "water turbidity of the renderer [-]", (0.0, 1.0),
              read_only=True),
    ParamSpec("image_noise_std", 2.0, "renderer pixel noise std [grey levels]", (0.0, 30.0),
              read_only=True),
    # --- camera
    ParamSpec("image_transport", "raw", "raw: /camera/image_raw bgr8; compressed: "
              "/camera/image_raw/compressed jpeg", read_only=True, choices=("raw", "compressed")),
    ParamSpec("render_process", False, "render the camera in a child process "
              "(sim.render_process), beside the loop: same images; the frame of step t is "
              "published once it is back, at the latest before the simulation waits for its "
              "borders (with camera_latency_s > 0 the rendering overlaps the control ticks)",
              read_only=True),
    ParamSpec("jpeg_quality", 90, "JPEG quality of the compressed transport", (1, 100),
              read_only=True),
    ParamSpec("camera_width", 640, "image width [px]", (32, 4096), read_only=True),
    ParamSpec("camera_height", 480, "image height [px]", (32, 4096), read_only=True),
    ParamSpec("camera_hfov_deg", 55.0, "horizontal field of view [deg]", (5.0, 170.0),
              read_only=True),
    ParamSpec("camera_D", [0.0, 0.0, 0.0, 0.0, 0.0], "plumb_bob distortion (k1, k2, p1, p2, k3)",
              (-10.0, 10.0), read_only=True, length=5),
    ParamSpec("r_C", [0.5, 0.0, 0.5], "camera position in B [m] (Sec. 5.2)", (-5.0, 5.0),
              read_only=True, length=3),
    ParamSpec("R_body_from_optical", [float(v) for v in R_BODY_FROM_OPTICAL_DOWN.reshape(-1)],
              "rotation optical → B, row-major", (-1.0, 1.0), read_only=True, length=9),
    ParamSpec("q_star", [0.0, 1.9901, 0.0], "desired q* (for the recorded height error only)",
              (-2.0, 2.0), read_only=True, length=3),
    # --- sensors
    ParamSpec("imu_gyro_noise_std", _IMU.gyro_noise_std, "gyro white noise [rad/s]", (0.0, 1.0),
              read_only=True),
    ParamSpec("imu_gyro_bias", list(_IMU.gyro_bias), "gyro bias [rad/s]", (-0.1, 0.1),
              read_only=True, length=3),
    ParamSpec("imu_gyro_bias_walk_std", _IMU.gyro_bias_walk_std, "gyro bias random walk "
              "[rad/s/√s]", (0.0, 0.01), read_only=True),
    ParamSpec("imu_attitude_noise_std", _IMU.attitude_noise_std, "attitude noise per axis [rad]",
              (0.0, 0.2), read_only=True),
    ParamSpec("dvl_noise_std", _DVL.noise_std, "DVL white noise [m/s]", (0.0, 1.0),
              read_only=True),
    ParamSpec("dvl_bias", list(_DVL.bias), "DVL bias in B [m/s]", (-0.5, 0.5), read_only=True,
              length=3),
    ParamSpec("dvl_latency_s", _DVL.latency_s, "DVL delivery delay [s]", (0.0, 2.0),
              read_only=True),
    ParamSpec("dvl_dropout_prob", _DVL.dropout_prob, "probability a DVL sample is lost",
              (0.0, 0.999), read_only=True),
    # --- thrusters
    ParamSpec("thruster_max_N", _THR.max_thrust, "thrust of each thruster at full speed [N]",
              (1.0, 1000.0), read_only=True),
    ParamSpec("thruster_time_constant_s", _THR.time_constant, "first-order thrust lag [s]",
              (0.0, 5.0), read_only=True),
    ParamSpec("thruster_lever_horizontal", _THR.lever_horizontal, "surge/yaw pair lever [m]",
              (0.01, 2.0), read_only=True),
    ParamSpec("thruster_lever_vertical", _THR.lever_vertical, "heave/pitch pair lever [m]",
              (0.01, 2.0), read_only=True),
    # --- I/O
    OPENCV_THREADS_SPEC,
    ParamSpec("sensor_qos", "reliable", "QoS of camera, IMU and DVL publishers "
              "(reliable also serves best-effort subscribers)", read_only=True,
              choices=("best_effort", "reliable")),
    ParamSpec("record_csv", "", "run-record CSV written at the end ('' = none)",
              read_only=True),
    ParamSpec("record_servo_topics", True, "record the outer loop's /servo/velocity_ref, U, "
              "q, delta1 (subscribing to them); false when the outer loop keeps its own record "
              "(its record_csv, merged by stamp: sim_loop.sh), which spares four deliveries a "
              "tick", read_only=True),
    ParamSpec("summary_json", "", "simulator summary JSON written at the end ('' = none)",
              read_only=True),
    ParamSpec("world_frame", "world_ned", "frame of the ground-truth pose (NED)",
              read_only=True),
    ParamSpec("base_frame", "base_link", "body frame (FRD)", read_only=True),
    ParamSpec("camera_frame", "camera_optical", "optical frame of the camera", read_only=True),
    # --- true model (Table 1)
    ParamSpec("mass", _TABLE1["mass"], "m [kg] (Table 1)", (1.0, 1e5), read_only=True),
    ParamSpec("r_G", _TABLE1["r_G"], "r_G, CoM in B [m]", (-5.0, 5.0), read_only=True,
              length=3),
    ParamSpec("J", _TABLE1["J"], "J0 + M_A22 [kg m²], row-major", (-1e5, 1e5), read_only=True,
              length=9),
    ParamSpec("M_A11", _TABLE1["M_A11"], "added mass [kg], row-major", (-1e5, 1e5),
              read_only=True, length=9),
    ParamSpec("M_A12", _TABLE1["M_A12"], "added mass coupling [kg m], row-major", (-1e5, 1e5),
              read_only=True, length=9),
    ParamSpec("D_Vl", _TABLE1["D_Vl"], "linear translational damping (diag)", (0.0, 1e5),
              read_only=True, length=3),
    ParamSpec("D_Vq", _TABLE1["D_Vq"], "quadratic translational damping (diag)", (0.0, 1e5),
              read_only=True, length=3),
    ParamSpec("D_Omega_l", _TABLE1["D_Omega_l"], "linear rotational damping (diag)",
              (0.0, 1e5), read_only=True, length=3),
    ParamSpec("D_Omega_q", _TABLE1["D_Omega_q"], "quadratic rotational damping (diag)",
              (0.0, 1e5), read_only=True, length=3),
    ParamSpec("buoyancy_ratio", _TABLE1["buoyancy_ratio"], "F_b / (m g) (Table 1: 1.047)",
              (0.5, 1.5), read_only=True),
)


SERVO_RECORDED = ("U", "q", "delta1", "V_r")
"""The outer loop's topics recorded at each control tick (``V_r`` carries Ω_r too)."""
_SERVO_COLUMNS = ("U", "q", "delta1", "V_r", "Omega_r")
SERVO_WAIT_S = 0.5
"""Longest wall-clock wait for them once the tick's wrench is in [s]."""


class SimulatorError(RuntimeError):
    """The simulation cannot go on (plant diverged, renderer failed)."""


def _validate(v: dict[str, Any]) -> str | None:
    try:
        VehicleModel.from_params({k: v[k] for k in _MODEL_KEYS})
    except ModelError as e:
        return f"true model: {e}"
    R = np.asarray(v["R_body_from_optical"], float).reshape(3, 3)
    if np.max(np.abs(R.T @ R - np.eye(3))) > 1e-6 or np.linalg.det(R) < 0:
        return "R_body_from_optical is not a rotation matrix"
    try:
        desired_distance(float(np.linalg.norm(v["q_star"])), float(v["pipe_radius"]))
    except GeometryError as e:
        return f"q_star: {e}"
    return None


def _renderer_args(v: dict[str, Any], pipe: Pipeline) -> tuple[Any, Any]:
    """The camera model and the scene of the renderer from the node parameters (``vision``)."""
    from pipeline_servo.vision.camera import CameraModel
    from pipeline_servo.vision.render import SceneParams

    camera = CameraModel.default(
        width=int(v["camera_width"]), height=int(v["camera_height"]),
        hfov_deg=float(v["camera_hfov_deg"]), D=np.asarray(v["camera_D"], float),
        R_body_from_optical=np.asarray(v["R_body_from_optical"], float).reshape(3, 3),
        r_C=np.asarray(v["r_C"], float),
    )
    scene = SceneParams(floor=v["floor_texture"], turbidity=float(v["turbidity"]),
                        noise_sigma=float(v["image_noise_std"]), seed=int(v["seed"]))
    return camera, scene


class SimulatorNode(Node):
    """The simulator (see the module docstring); :meth:`run` is its main loop.

    Parameters are read at start-up only (the node offers no parameter services: its loop never
    spins an executor, see :class:`MessagePump`).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("simulator", start_parameter_services=False, **kwargs)
        if self.get_parameter("use_sim_time").value:
            # The simulator *is* the clock: its own clock stays the system clock (it would
            # otherwise subscribe to the /clock it publishes); every stamp it publishes is sim time.
            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, False)])
            self.get_logger().info("use_sim_time ignored: the simulator publishes /clock")
        v = declare_parameters(self, PARAMS, validate=_validate)
        self.v = v
        set_opencv_threads(v["opencv_threads"])  # the renderer's remaps and filters
        self.counters = Counters()
        self.diag = Diagnostics(self)  # published from the loop (its timer never fires here)
        # --- pure cores (the plant state is never shared with a controller)
        self.model = VehicleModel.from_params({k: v[k] for k in _MODEL_KEYS})
        self.constants = dynamics.PlantConstants.from_model(self.model)
        self.pipe = Pipeline(radius=float(v["pipe_radius"]), slope=float(v["pipe_slope"]))
        self.d_star = desired_distance(float(np.linalg.norm(v["q_star"])), self.pipe.radius)
        self.v_f = np.asarray(v["current_v_f"], float)
        self.r_C = np.asarray(v["r_C"], float)
        self.thr_cfg = thrusters.ThrusterConfig(
            lever_horizontal=float(v["thruster_lever_horizontal"]),
            lever_vertical=float(v["thruster_lever_vertical"]),
            max_thrust=float(v["thruster_max_N"]),
            time_constant=float(v["thruster_time_constant_s"]),
        )
        self.thr_state = thrusters.ThrusterState()
        self.thr_cmd = np.zeros(thrusters.N_THRUSTERS)
        self.thr_roll = False
        rng = np.random.default_rng(int(v["seed"]))
        imu_rng, dvl_rng = rng.spawn(2)
        self.imu = Imu(ImuParams.from_params(v), imu_rng)  # the imu_* parameters
        self.dvl = Dvl(DvlParams.from_params(v), dvl_rng)  # the dvl_* parameters
        rpy = np.radians(np.asarray(v["initial_rpy_deg"], float))
        self.state = dynamics.PlantState(
            p=np.asarray(v["initial_position"], float), R=euler_to_R(*rpy),
            V=np.asarray(v["initial_velocity"], float),
            Omega=np.asarray(v["initial_omega"], float),
        )
        self.camera, scene = _renderer_args(v, self.pipe)
        self.renderer: Any = None
        self.render_proc: RenderProcess | None = None
        if v["render_process"]:
            try:
                self.render_proc = RenderProcess(self.camera, scene, self.pipe)
            except RenderProcessError as e:
                self.counters.inc("render_process_failed")
                self.get_logger().warning(f"render process not started ({e}): rendering in "
                                          "this process instead (same images, slower)")
        if self.render_proc is None:
            from pipeline_servo.vision.render import Renderer

            self.renderer = Renderer(self.camera, scene, self.pipe)
        self._frames_out: deque[int] = deque()  # stamps of frames in the render process [ns]
        # in-process renderer with a camera latency: the frame (stamp [ns], plant state of its
        # step) drawn after the sensors of the next control tick are out
        self._frame_later: tuple[int, dynamics.PlantState] | None = None
        self.dt_ns = round(NS_PER_S / float(v["physics_rate_hz"]))
        self.lockstep = v["mode"] == "lockstep"
        self.dvl_lead_s = float(v["dvl_lead_s"])
        # --- publishers
        qos = sensor_qos(v["sensor_qos"])
        if v["image_transport"] == "raw":
            self.pub_image = self.create_publisher(Image, "/camera/image_raw", qos)
        else:
            self.pub_image = self.create_publisher(
                CompressedImage, "/camera/image_raw/compressed", qos)
        self.pub_info = self.create_publisher(CameraInfo, "/camera/camera_info", qos)
        self.pub_imu = self.create_publisher(ImuMsg, "/imu/data", qos)
        self.pub_dvl = self.create_publisher(TwistWithCovarianceStamped, "/dvl/twist", qos)
        self.pub_gt = self.create_publisher(Odometry, "/sim/ground_truth", 10)
        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        # --- subscriptions (lockstep answers and the run record)
        self.sub_borders = self.create_subscription(PolygonStamped, "/pipeline/borders",
                                                    self._on_borders, COMMAND_QOS)
        # the high-rate answers come as serialized bytes (nodes.cdr: no message objects)
        self.sub_wrench = self.create_subscription(WrenchStamped, "/control/wrench",
                                                   self._on_wrench, COMMAND_QOS, raw=True)
        self.record_servo = bool(self.v["record_servo_topics"])
        if self.record_servo:
            self.create_subscription(TwistStamped, "/servo/velocity_ref", self._on_vref,
                                     COMMAND_QOS, raw=True)
            for name in ("U", "q", "delta1"):
                self.create_subscription(Vector3Stamped, f"/servo/{name}",
                                         self._make_vec_cb(name), COMMAND_QOS, raw=True)
        # --- what came back
        self.borders_stamp = -1
        self.borders_detected = False
        self._detected_at: dict[int, bool] = {}  # lockstep: borders not yet waited for, by stamp
        # what the record's "detected" column shows: in lockstep the borders of the last image
        # the loop waited for (whatever else arrived meanwhile, so the record is deterministic),
        # in realtime the latest borders received; None before any
        self._record_detected: bool | None = None
        self.borders_received = 0
        self.borders_nonempty = 0
        self.wrench_stamp = -1
        self.wrench = (np.zeros(3), np.zeros(3))
        self.wrenches_received = 0
        self.servo: dict[str, tuple[int, np.ndarray]] = {}
        # --- bookkeeping
        self._ticks: list[tuple[Any, ...]] = []  # what each control tick's row needs
        self._rows: list[list[float | None]] = []  # rows built from _ticks so far
        self.timeouts = {"borders": 0, "wrench": 0}
        self.consecutive_timeouts = 0
        self.images = 0
        self.k = 0
        self.timing = {"render_s": 0.0, "physics_s": 0.0, "wait_borders_s": 0.0,
                       "wait_wrench_s": 0.0, "publish_image_s": 0.0, "publish_s": 0.0,
                       "publish_cpu_s": 0.0, "record_s": 0.0, "render_wait_s": 0.0}
        self._imu_wall: dict[int, float] = {}  # IMU stamp → wall time of its publication
        self._imu_held: bytes | None = None  # lockstep: IMU sample of a step without a tick
        self.camera_latency_ns = round(float(self.v["camera_latency_s"]) * NS_PER_S)
        self._borders_due: deque[tuple[int, int]] = deque()  # (wait at, image stamp) [ns]
        self._lat = {"s": 0.0, "n": 0}  # IMU → wrench wall time, ticks
        self.wall_start: float | None = None
        self.cpu_start = self.cpu_end = 0.0
        self.wall_end: float | None = None
        self.peers_found = False
        self.servo_expected = False  # an outer loop publishing /servo/* (known after the peers)
        self.startup_wait_s = 0.0
        self.error: str | None = None
        self.interrupted = False
        self.finished = False
        self._written = False
        self.get_logger().info(
            f"simulator: mode {v['mode']}, physics {v['physics_rate_hz']} Hz, camera "
            f"{v['camera_rate_hz']} Hz, IMU {v['imu_rate_hz']} Hz, DVL {v['dvl_rate_hz']} Hz, "
            f"duration {v['duration_s']} s, current {self.v_f.tolist()} m/s, seed {v['seed']}")

    # ------------------------------------------------------------------ callbacks
    def _on_borders(self, msg: PolygonStamped) -> None:
        stamp = stamp_to_ns(msg.header.stamp)
        self.borders_received += 1
        detected = len(msg.polygon.points) == 4
        self.borders_nonempty += int(detected)
        newest = stamp >= self.borders_stamp
        if newest:
            self.borders_stamp = stamp
            self.borders_detected = detected
        if self.lockstep:
            self._detected_at[stamp] = detected
        elif newest:
            self._record_detected = detected
        self.diag.tick("borders")

    def _on_wrench(self, msg: WrenchStamped | bytes) -> None:
        try:
            stamp, F, G = wrench_from_msg(msg)
        except MessageError as e:
            self.counters.inc("invalid_wrench")
            self.get_logger().warning(f"wrench ignored: {e}", throttle_duration_sec=5.0)
            return
        self.wrenches_received += 1
        if stamp < self.wrench_stamp:
            self.counters.inc("out_of_order_wrench")
            return
        self.wrench_stamp = stamp
        if stamp in self._imu_wall:  # round trip: IMU published → wrench taken
            self._lat["s"] += time.monotonic() - self._imu_wall.pop(stamp)
            self._lat["n"] += 1
        self.wrench = (F, G)
        self.thr_cmd, self.thr_roll = thrusters.wrench_request(self.thr_cfg, F, G)
        self.diag.tick("wrench")

    def _on_vref(self, msg: TwistStamped | bytes) -> None:
        try:
            stamp, v = stamped_vectors(msg, TwistStamped)
        except MessageError as e:
            self.counters.inc("invalid_servo_topics")
            self.get_logger().warning(f"velocity_ref ignored: {e}", throttle_duration_sec=5.0)
            return
        self.servo["V_r"] = (stamp, v[0:3])
        self.servo["Omega_r"] = (stamp, v[3:6])

    def _make_vec_cb(self, name: str) -> Callable[[Vector3Stamped | bytes], None]:
        def cb(msg: Vector3Stamped | bytes) -> None:
            try:
                self.servo[name] = stamped_vectors(msg, Vector3Stamped)
            except MessageError as e:
                self.counters.inc("invalid_servo_topics")
                self.get_logger().warning(f"/servo/{name} ignored: {e}",
                                          throttle_duration_sec=5.0)
        return cb

    # ------------------------------------------------------------------ start-up
    def _peers_ready(self) -> bool:
        image_topic = ("/camera/image_raw" if self.v["image_transport"] == "raw"
                       else "/camera/image_raw/compressed")
        ready = (self.count_subscribers(image_topic) >= 1
                 and self.count_publishers("/pipeline/borders") >= 1
                 and self.count_subscribers("/imu/data") >= 2
                 and self.count_publishers("/servo/velocity_ref") >= 1
                 and self.count_publishers("/control/wrench") >= 1)
        if ready and self.count_publishers("/servo/delta1") >= 1:
            # with the outer loop on the graph, also the controllers' own inputs (borders → outer
            # loop, references → inner loop): a first message lost there would change the run
            mine = 1 if self.record_servo else 0  # this node's own subscriptions
            ready = (self.count_subscribers("/pipeline/borders") >= 2
                     and self.count_subscribers("/servo/velocity_ref") >= 1 + mine
                     and self.count_subscribers("/servo/accel_ref") >= 1)
        # the graph is what the discovery data says; this node's own endpoints must also be
        # matched in the middleware (DDS readers and writers), or their first samples are lost
        return (ready
                and self.pub_image.get_subscription_count() >= 1
                and self.pub_imu.get_subscription_count() >= 2
                and self.sub_borders.get_publisher_count() >= 1
                and self.sub_wrench.get_publisher_count() >= 1)

    def wait_for_peers(self, pump: MessagePump) -> bool:
        """Wait (bounded, wall clock) until detector, outer and inner loop are on the graph."""
        limit = float(self.v["wait_for_peers_s"])
        t0 = time.monotonic()
        if limit <= 0.0:
            return False
        self.pub_clock.publish(clock_cdr(0))
        while time.monotonic() - t0 < limit and self.context.ok():
            if self._peers_ready():
                self.peers_found = True
                break
            pump.pump(0.05)
            time.sleep(0.05)
        if self.peers_found:
            self.servo_expected = (self.record_servo
                                   and self.count_publishers("/servo/delta1") >= 1
                                   and self.count_publishers("/servo/velocity_ref") >= 1)
            settle_end = time.monotonic() + float(self.v["startup_settle_s"])
            while time.monotonic() < settle_end and self.context.ok():
                pump.pump(0.05)
                time.sleep(0.01)
            self.get_logger().info(f"peers found after {time.monotonic() - t0:.2f} s")
        else:
            self.get_logger().warning(
                f"detector/outer/inner loop not all on the graph after {limit:.1f} s; "
                "starting anyway")
        self.startup_wait_s = time.monotonic() - t0
        return self.peers_found

    # ------------------------------------------------------------------ lockstep waits
    def _wait(self, pump: MessagePump, what: str, t_ns: int) -> bool:
        stamp_of = (lambda: self.borders_stamp) if what == "borders" else (
            lambda: self.wrench_stamp)
        timeout = float(self.v["lockstep_timeout_s"])
        wake_on = [self.sub_borders if what == "borders" else self.sub_wrench]
        t0 = time.monotonic()
        while stamp_of() < t_ns:
            remaining = timeout - (time.monotonic() - t0)
            if remaining <= 0.0:
                self.timeouts[what] += 1
                self.consecutive_timeouts += 1
                self.get_logger().warning(
                    f"lockstep: no {what} stamped {t_ns * 1e-9:.3f} s after {timeout:.1f} s "
                    f"(timeout #{self.timeouts[what]}); continuing with the last wrench")
                self.timing[f"wait_{what}_s"] += time.monotonic() - t0
                return False
            # only the awaited answer wakes the loop; the rest is taken along with it
            pump.pump(min(remaining, 0.5), wake_on)
            if not self.context.ok():
                return False
        self.consecutive_timeouts = 0
        if what == "borders":
            self._record_detected = self._detected_at.get(t_ns, self.borders_detected)
            for s in [s for s in self._detected_at if s <= t_ns]:
                del self._detected_at[s]
        if what == "wrench" and self.servo_expected:
            self._wait_servo(pump, t_ns)
        self.timing[f"wait_{what}_s"] += time.monotonic() - t0
        return True

    def _wait_servo(self, pump: MessagePump, t_ns: int) -> None:
        """Wait (≤ ``SERVO_WAIT_S``) until the outer loop's plot topics of tick ``t_ns`` are in.

        The outer loop publishes its references first (the inner loop's input) and ``/servo/U``,
        ``q``, ``delta1`` after them, so they may come after the wrench; the record of the tick
        must hold the values of that tick whatever the delivery order.
        """
        t0 = time.monotonic()
        while not all(self.servo.get(n, (-1,))[0] >= t_ns for n in SERVO_RECORDED):
            remaining = SERVO_WAIT_S - (time.monotonic() - t0)
            if remaining <= 0.0 or not self.context.ok():
                self.counters.inc("servo_topics_late")
                self.get_logger().warning(
                    f"no /servo/U, q, delta1 stamped {t_ns * 1e-9:.3f} s after "
                    f"{SERVO_WAIT_S} s: recorded with older values", throttle_duration_sec=5.0)
                return
            pump.pump(remaining)

    # ------------------------------------------------------------------ publishing
    def _camera_frame(self, t_ns: int, st: dynamics.PlantState | None = None) -> None:
        """The frame of step ``t_ns``: rendered and published now, or sent to the render process.

        ``st`` is the plant state of that step (the current one when ``None``).
        """
        if st is None:
            st = self.state
        if self.render_proc is not None:
            try:
                self.render_proc.submit(st.p, st.R, t_ns * 1e-9)
            except RenderProcessError as e:
                raise SimulatorError(str(e)) from e
            self._frames_out.append(t_ns)
            return
        t0 = time.monotonic()
        try:
            result = self.renderer.render(np.asarray(st.p), np.asarray(st.R), t_ns * 1e-9)
        except Exception as e:  # a renderer failure must end the run cleanly
            raise SimulatorError(f"renderer failed at t = {t_ns * 1e-9:.3f} s: {e}") from e
        self.timing["render_s"] += time.monotonic() - t0
        self._publish_image(t_ns, result)

    def _frames_back(self, through_ns: int | None = None) -> None:
        """Publish the render process's frames that are back; wait for those up to ``through_ns``.

        ``through_ns`` is the stamp of a frame whose borders the lockstep is about to wait for:
        its image must be out first. ``None``: publish only what is back, never wait.
        """
        proc = self.render_proc
        while self._frames_out:
            stamp = self._frames_out[0]
            must = through_ns is not None and stamp <= through_ns
            if not must and not proc.ready():
                return
            t0 = time.monotonic()
            try:
                frame = proc.take(timeout_s=float(self.v["lockstep_timeout_s"]))
            except RenderProcessError as e:
                raise SimulatorError(str(e)) from e
            self._frames_out.popleft()
            self.timing["render_wait_s"] += time.monotonic() - t0
            self.timing["render_s"] += frame.render_s
            self._publish_image(stamp, frame.result)

    def _publish_image(self, t_ns: int, result: Any) -> None:
        t1 = time.monotonic()
        header = make_header(t_ns, self.v["camera_frame"])
        if self.v["image_transport"] == "raw":  # serialized directly (nodes.cdr, no message copy)
            h, w, step, data = encode_image(result.image, "bgr8")
            msg = image_cdr(t_ns, self.v["camera_frame"], h, w, "bgr8", step, data)
        else:
            msg = compressed_image_msg(result.image, header, "jpeg", int(self.v["jpeg_quality"]))
        info = self.camera.to_camera_info_dict()
        self.pub_info.publish(camera_info_msg(header, info["width"], info["height"], info["k"],
                                              info["d"], info["distortion_model"]))
        self.pub_image.publish(msg)
        self.images += 1
        if bool(getattr(result.truth, "in_view", True)):
            self.counters.inc("images_pipe_in_view")
        self.timing["publish_image_s"] += time.monotonic() - t1

    def _publish_sensors(self, t_ns: int, imu_due: bool, dvl_due: bool, gt_due: bool,
                         hold_imu: bool = False) -> None:
        """DVL (when due), IMU and ground truth of step ``t_ns``.

        ``hold_imu`` (lockstep, a step without control tick): the IMU sample is measured now but
        published just before the next step's messages, so that the controllers get it in the
        same wake-up as those (its content and stamp are the same; no sim time passes between
        the two in lockstep, and a controller acts on the tick's sample only).
        """
        if self._imu_held is not None:
            self.pub_imu.publish(self._imu_held)
            self._imu_held = None
        st = self.state
        t = t_ns * 1e-9
        if dvl_due:
            if self.dvl.measure(t, st.V) is None:
                self.counters.inc("dvl_dropouts")
        delivered = False
        for s in self.dvl.deliver(t):
            self.pub_dvl.publish(dvl_msg(round(s.stamp_s * NS_PER_S), self.v["base_frame"],
                                         s.velocity, s.variance))
            delivered = True
        if delivered and self.lockstep and self.dvl_lead_s > 0.0:
            # optional head start of the DVL sample on the IMU sample of the same step (not
            # needed by this package's inner loop, which takes every DVL sample received before
            # it computes a tick; kept for controllers that read "the newest DVL" lazily)
            time.sleep(self.dvl_lead_s)
        if imu_due:
            s = self.imu.measure(t, st.R, st.Omega)
            if len(self._imu_wall) > 100:  # unanswered ticks (realtime mode, no controllers)
                self._imu_wall.clear()
            raw = imu_cdr(t_ns, self.v["base_frame"], s.orientation, s.angular_velocity,
                          orientation_var=s.orientation_var, gyro_var=s.angular_velocity_var)
            if hold_imu:
                self._imu_held = raw
            else:
                self._imu_wall[t_ns] = time.monotonic()
                self.pub_imu.publish(raw)
        if gt_due and self.pub_gt.get_subscription_count() > 0:  # unused: not even built
            odo = Odometry(header=make_header(t_ns, self.v["world_frame"]))
            odo.child_frame_id = self.v["base_frame"]
            pp = odo.pose.pose
            pp.position.x, pp.position.y, pp.position.z = (float(x) for x in st.p)
            q = R_to_quat(st.R)
            pp.orientation.x, pp.orientation.y, pp.orientation.z, pp.orientation.w = (
                float(x) for x in q)
            tw = odo.twist.twist
            tw.linear.x, tw.linear.y, tw.linear.z = (float(x) for x in st.V)
            tw.angular.x, tw.angular.y, tw.angular.z = (float(x) for x in st.Omega)
            self.pub_gt.publish(odo)

    # ------------------------------------------------------------------ record
    def _record(self, t_ns: int) -> None:
        """Keep what the row of tick ``t_ns`` needs; the row itself is built by :attr:`rows`.

        Everything kept is immutable (the plant state, the wrench arrays and the ``/servo/*``
        arrays are replaced, never modified), so building the row later gives the same row;
        the geometry (camera centre errors, Euler angles) is off the lockstep path this way.
        """
        self._ticks.append((t_ns, self.state, self.wrench_stamp >= 0, self.wrench,
                            {n: self.servo.get(n) for n in _SERVO_COLUMNS},
                            self._record_detected))

    def _row(self, tick: tuple[Any, ...]) -> list[float | None]:
        t_ns, st, have_wrench, wrench, servo, detected = tick

        def servo_at(name: str) -> list[float | None]:
            got = servo[name]
            if got is None or got[0] > t_ns:
                return [None, None, None]
            return [float(x) for x in got[1]]

        p_C = np.asarray(st.p) + np.asarray(st.R) @ self.r_C
        try:
            lat, hgt = lateral_and_height_errors(self.pipe, p_C, self.d_star)
        except GeometryError:
            lat = hgt = math.nan
        F, G = wrench
        row: list[float | None] = [t_ns * 1e-9, *st.p.tolist(), *R_to_euler(st.R).tolist(),
                                   *st.V.tolist(), *st.Omega.tolist()]
        row += servo_at("U") + servo_at("q")
        row += servo_at("delta1")
        row += (F.tolist() + G.tolist()) if have_wrench else [None] * 6
        row += servo_at("V_r") + servo_at("Omega_r")
        row += [lat, hgt, None if detected is None else (1.0 if detected else 0.0)]
        assert len(row) == len(RUN_COLUMNS)
        return row

    @property
    def rows(self) -> list[list[float | None]]:
        """The run-record rows of the ticks so far (``tools.run_summary.RUN_COLUMNS``)."""
        built = self._rows
        for tick in self._ticks[len(built):]:
            built.append(self._row(tick))
        return built

    # ------------------------------------------------------------------ main loop
    def run(self, pump: MessagePump) -> None:
        """Step the simulation until ``duration_s`` (or shutdown); see the module docstring."""
        v = self.v
        duration = float(v["duration_s"])
        n_steps = None if duration <= 0.0 else round(duration * NS_PER_S / self.dt_ns)
        cam = SampleSchedule(float(v["camera_rate_hz"]), "camera")
        imu = SampleSchedule(float(v["imu_rate_hz"]), "imu")
        dvl = SampleSchedule(float(v["dvl_rate_hz"]), "dvl")
        ctrl = SampleSchedule(float(v["control_rate_hz"]), "control")
        gt = SampleSchedule(float(v["ground_truth_rate_hz"]), "ground truth")
        clock = SampleSchedule(float(v["clock_rate_hz"]), "clock")
        dt = self.dt_ns * 1e-9
        speed = float(v["realtime_speed"])
        max_consecutive = int(v["max_consecutive_timeouts"])
        self.wall_start = time.monotonic()
        self.cpu_start = time.process_time()
        k = 0
        while self.context.ok() and (n_steps is None or k <= n_steps):
            t_ns = k * self.dt_ns
            if not self.lockstep:
                # realtime: take what came in; lockstep takes everything in its waits (each
                # control tick's wrench wait runs all ready callbacks before and after it)
                pump.pump(0.0)
            # in-process renderer with a camera latency: the frame of this step is rendered
            # from this step's plant state after the sensors of this or the next control tick
            # are out, while the inner loop computes (same state, same frame)
            if cam.due(t_ns):
                if self.render_proc is None and self.camera_latency_ns > 0:
                    self._frame_later = (t_ns, self.state)
                else:
                    self._camera_frame(t_ns)
                if self.lockstep:
                    self._borders_due.append((t_ns + self.camera_latency_ns, t_ns))
            if self._frames_out:
                self._frames_back()
            # lockstep: the borders of every image whose latency has elapsed are in before the
            # sensors of this step go out (camera_latency_s = 0: those of this step's image)
            while self._borders_due and self._borders_due[0][0] <= t_ns:
                image_ns = self._borders_due.popleft()[1]
                if self._frames_out:
                    self._frames_back(through_ns=image_ns)
                if self._frame_later is not None and self._frame_later[0] <= image_ns:
                    self._camera_frame(*self._frame_later)
                    self._frame_later = None
                self._wait(pump, "borders", image_ns)
            t0, c0 = time.monotonic(), time.thread_time()
            tick = ctrl.due(t_ns)
            self._publish_sensors(t_ns, imu.due(t_ns), dvl.due(t_ns), gt.due(t_ns),
                                  hold_imu=self.lockstep and not tick)
            self.timing["publish_s"] += time.monotonic() - t0
            self.timing["publish_cpu_s"] += time.thread_time() - c0
            if self._frame_later is not None and (tick or not self.lockstep):
                # a frame drawn while the inner loop computes this tick's wrench: in lockstep
                # that of this step or of the step before (no controller computes on a step
                # without a control tick)
                self._camera_frame(*self._frame_later)
                self._frame_later = None
            if tick:
                if self.lockstep:
                    self._wait(pump, "wrench", t_ns)
                else:
                    pump.take_all()
                t0 = time.monotonic()
                self._record(t_ns)
                self.timing["record_s"] += time.monotonic() - t0
            if clock.due(t_ns):
                # after the tick's wrench: the nodes handle it while the physics runs
                self.pub_clock.publish(clock_cdr(t_ns))
            if t_ns % NS_PER_S == 0:
                self._diagnostics(t_ns)
            if self.consecutive_timeouts >= max_consecutive:
                self.error = (f"{self.consecutive_timeouts} lockstep timeouts in a row: the "
                              "controllers do not answer")
                self.get_logger().error(self.error)
                break
            if n_steps is not None and k == n_steps:
                break
            t0 = time.monotonic()
            self.thr_state = thrusters.step_thrusters(self.thr_cfg, self.thr_state, self.thr_cmd,
                                                      dt, self.thr_roll)
            F_app, G_app = thrusters.applied_wrench(self.thr_cfg, self.thr_state.thrust)
            try:
                self.state = dynamics.step(self.model, self.state, F_app, G_app, dt, self.v_f,
                                           self.constants)
            except dynamics.DynamicsError as e:
                self.error = f"plant integration failed at t = {t_ns * 1e-9:.3f} s: {e}"
                self.get_logger().error(self.error)
                break
            self.timing["physics_s"] += time.monotonic() - t0
            k += 1
            self.k = k
            if not self.lockstep:
                lag = self.wall_start + k * dt / speed - time.monotonic()
                while lag > 0.0 and self.context.ok():
                    pump.pump(lag)
                    lag = self.wall_start + k * dt / speed - time.monotonic()
        if self._frames_out and self.error is None and self.context.ok():
            # frames still in the render process (the last ones of the run): out as well, as
            # the in-process renderer would have published them
            self._frames_back(through_ns=self._frames_out[-1])
        if self._frame_later is not None and self.error is None and self.context.ok():
            self._camera_frame(*self._frame_later)  # the run ended on the step of a frame
            self._frame_later = None
        self.k = k
        self.wall_end = time.monotonic()
        self.cpu_end = time.process_time()
        self.finished = n_steps is not None and k >= n_steps and self.error is None
        self.stop_render_process()

    def stop_render_process(self) -> None:
        """End the render process (idempotent); frames it still held are counted, not published."""
        if self.render_proc is not None:
            dropped = self.render_proc.close()
            if dropped:
                self.counters.inc("camera_frames_unpublished_at_end", dropped)
            self._frames_out.clear()

    def _diagnostics(self, t_ns: int) -> None:
        """Publish ``/diagnostics`` (once per simulated second; the loop has no timers)."""
        wall = time.monotonic() - (self.wall_start or time.monotonic())
        self.diag.set("mode", self.v["mode"])
        self.diag.set("sim_time_s", f"{t_ns * 1e-9:.2f}")
        self.diag.set("real_time_factor", f"{(t_ns * 1e-9 / wall) if wall > 0 else 0.0:.2f}")
        self.diag.set("lockstep_timeouts", sum(self.timeouts.values()))
        self.diag.set("images", self.images)
        self.diag.set("thruster_saturated_steps", self.thr_state.saturated_steps)
        level = DiagnosticStatus.OK if not any(self.timeouts.values()) else DiagnosticStatus.WARN
        self.diag.status(level, "running")
        self.diag.publish()

    # ------------------------------------------------------------------ outputs
    def summary(self) -> dict[str, Any]:
        """The simulator's part of the run summary (JSON-ready)."""
        wall = ((self.wall_end or time.monotonic()) - self.wall_start) if self.wall_start else 0.0
        sim_s = self.k * self.dt_ns * 1e-9
        ts = self.thr_state
        steps = max(ts.steps, 1)
        return {
            "ok": self.error is None and not self.interrupted and self.finished,
            "error": self.error,
            "interrupted": self.interrupted,
            "finished": self.finished,
            "mode": self.v["mode"],
            "seed": int(self.v["seed"]),
            "sim_time_s": sim_s,
            "camera_latency_s": self.camera_latency_ns * 1e-9,
            "wall_time_s": wall,
            "real_time_factor": (sim_s / wall) if wall > 0 else None,
            "cpu_time_s": (self.cpu_end or time.process_time()) - self.cpu_start,
            "startup_wait_s": self.startup_wait_s,
            "peers_found": self.peers_found,
            "steps": self.k,
            "images": self.images,
            "borders_received": self.borders_received,
            "borders_nonempty": self.borders_nonempty,
            "detection_rate": (self.borders_nonempty / self.images) if self.images else None,
            "wrenches_received": self.wrenches_received,
            "lockstep_timeouts": sum(self.timeouts.values()),
            "lockstep_timeouts_by_wait": dict(self.timeouts),
            "thruster_saturated_fraction": ts.saturated_steps / steps,
            "thruster_saturation_counts": [int(c) for c in ts.saturation_counts],
            "roll_torque_requests": ts.roll_requests,
            "imu_samples": self.imu.samples,
            "dvl": {"taken": self.dvl.counters.taken, "dropped": self.dvl.counters.dropped,
                    "delivered": self.dvl.counters.delivered},
            "counters": self.counters.as_dict(),
            "timing_s": {k: round(val, 3) for k, val in self.timing.items()},
            "round_trip_ms": {
                # the legs are not seen here (the lockstep wait wakes on the wrench only);
                # the inner loop reports its own in /diagnostics (latency_ms_median)
                "imu_to_wrench": (1e3 * self._lat["s"] / self._lat["n"])
                if self._lat["n"] else None,
            },
            "current_v_f": self.v_f.tolist(),
            "pipe_slope": float(self.v["pipe_slope"]),
            "mass": float(self.v["mass"]),
            "buoyancy_ratio": float(self.v["buoyancy_ratio"]),
            "d_star": self.d_star,
            "rows": len(self.rows),
        }

    def write_outputs(self) -> None:
        """Write the run record and the summary (once)."""
        if self._written:
            return
        self._written = True
        self.stop_render_process()
        if self.v["record_csv"]:
            path = write_run_csv(self.v["record_csv"], self.rows)
            print(f"simulator: run record {path} ({len(self.rows)} rows)", file=sys.stderr)
        s = self.summary()
        if self.v["summary_json"]:
            p = Path(self.v["summary_json"])
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(json.dumps(s, indent=2) + "\n")
        print(f"simulator: {s['sim_time_s']:.2f} s simulated in {s['wall_time_s']:.2f} s wall "
              f"(real-time factor {s['real_time_factor'] or 0:.2f}), lockstep timeouts "
              f"{s['lockstep_timeouts']}, images {s['images']}, detection rate "
              f"{s['detection_rate']}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run pipeline_servo simulator``.

    Exit status 0 at the end of ``duration_s`` or on SIGINT/SIGTERM, 1 when the run broke off
    (invalid parameters, plant divergence, renderer failure, controllers not answering).
    """
    args = list(sys.argv if argv is None else argv)
    # SIGINT and SIGTERM end the loop at its next wait (KeyboardInterrupt from the pump); the
    # outputs are written, then the middleware is shut down: exit 0
    init_without_signal_handlers(args)
    node: SimulatorNode | None = None
    rc = 0
    try:
        try:
            node = SimulatorNode()
        except (ValueError, TypeError, SensorError, rclpy.exceptions.ParameterException) as e:
            print(f"simulator: cannot start: {e}", file=sys.stderr)
            return 1
        # subscriptions only: no timers (diagnostics come from the loop), no services
        pump = MessagePump(node, timers=False, services=False)
        try:
            node.wait_for_peers(pump)
            node.run(pump)
        except (KeyboardInterrupt, ExternalShutdownException):
            node.interrupted = True
            node.wall_end = time.monotonic()
        except SimulatorError as e:
            node.error = str(e)
            node.wall_end = time.monotonic()
            node.get_logger().error(node.error)
            rc = 1
        if not node.context.ok() and not node.finished:
            node.interrupted = True
        if node.error is not None:
            rc = 1  # diverged plant, renderer failure or controllers that stopped answering
        node.write_outputs()
        pump.destroy()
    except (KeyboardInterrupt, ExternalShutdownException):
        if node is not None:
            node.interrupted = True
            node.write_outputs()
    finally:
        if node is not None:
            node.stop_render_process()
            if node._written:
                print(f"simulator: {OUTPUTS_CLOSED}", file=sys.stderr, flush=True)
        with teardown_guard("simulator", lambda: rc):
            if node is not None:
                try:
                    node.destroy_node()
                except Exception as e:  # shutting down: report, keep the exit status
                    print(f"simulator: destroy_node: {e}", file=sys.stderr)
            rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
