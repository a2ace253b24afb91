"""ROS 2 node ``line_detector``: camera images → the two pipeline borders (Sec. 4, Fig. 9).

Topics (``CONTRACT.md``):

* in  ``/camera/image_raw`` (sensor_msgs/Image: mono8, bgr8, rgb8, ...) or, with
  ``use_compressed: true``, ``/camera/image_raw/compressed`` (CompressedImage: jpeg, png);
  ``/camera/camera_info`` (CameraInfo: K, D plumb_bob, size); sensor QoS;
* out ``/pipeline/borders`` (PolygonStamped, reliable): header = the image's header; 4 points
  ``(x, y, 1)`` in normalized undistorted optical coordinates (border 1: points 0–1, border 2:
  points 2–3), or an **empty polygon** when there is no pipeline in the image;
  ``/pipeline/debug_image`` (Image bgr8, with ``publish_debug_image: true``): the image with the
  detected borders in red; ``/diagnostics`` (rates, confidence, status, counters, latency).

Every image gets exactly one borders reply (the lockstep simulator waits for it): an image that
cannot be used — no ``camera_info`` received yet, an undecodable buffer (checked against
``height·step``), a size different from ``camera_info``'s, or a detector error — is counted,
logged (throttled) and answered with an empty polygon. The node never stops on bad input.

Image ↔ numpy conversion is the package's own (``vision.image_codec``), no cv_bridge. The
detector's thresholds are ROS parameters generated from ``DetectorParams`` (same names,
defaults, descriptions and ranges); a run-time change rebuilds the detector (its tracking state
restarts).
"""

from __future__ import annotations

import dataclasses
import sys
import traceback
from collections import deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PolygonStamped
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from pipeline_servo.nodes.diagnostics import Counters, Diagnostics
from pipeline_servo.nodes.messages import (
    CameraInfoFields,
    MessageError,
    camera_info_fields,
    image_from_compressed_msg,
    image_from_msg,
    image_msg,
    polygon_from_borders,
)
from pipeline_servo.nodes.params import (
    COMMAND_DURABILITY_SPEC,
    OPENCV_THREADS_SPEC,
    ParamSpec,
    declare_parameters,
)
from pipeline_servo.nodes.qos import command_qos, sensor_qos
from pipeline_servo.nodes.runtime import run_node, set_opencv_threads
from pipeline_servo.nodes.timing import monotonic_ns
from pipeline_servo.vision.camera import CameraModel, CameraModelError
from pipeline_servo.vision.detector import (
    DetectorInputError,
    DetectorParams,
    LineDetector,
    UnusableImageError,
    draw_debug,
)

NODE_NAME = "line_detector"


def detector_param_specs() -> tuple[ParamSpec, ...]:
    """One :class:`ParamSpec` per field of ``DetectorParams`` (default, description, range).

    The field metadata (``doc``, ``range`` = (min, max) or (None, None), optional ``unit``) is
    the single source of the documentation; tuples become float lists.
    """
    specs = []
    defaults = DetectorParams()
    for f in dataclasses.fields(DetectorParams):
        md = dict(f.metadata)
        default = getattr(defaults, f.name)
        if isinstance(default, (tuple, list, np.ndarray)):
            default = [float(x) for x in default]
            length: int | None = len(default)
        else:
            length = None
            if isinstance(default, np.generic):
                default = default.item()
        desc = str(md.get("description", md.get("doc", f.name)))
        unit = md.get("unit")
        if unit:
            desc = f"{desc} [{unit}]"
        rng = md.get("range")
        choices = md.get("choices")
        specs.append(ParamSpec(
            f.name, default, f"detector: {desc}",
            (float(rng[0]), float(rng[1]))
            if rng is not None and rng[0] is not None and rng[1] is not None else None,
            length=length, choices=tuple(choices) if choices else None,
        ))
    return tuple(specs)


DETECTOR_SPECS = detector_param_specs()
DETECTOR_KEYS = tuple(s.name for s in DETECTOR_SPECS)

NODE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("use_compressed", False, "subscribe to /camera/image_raw/compressed instead of "
              "/camera/image_raw", read_only=True),
    ParamSpec("publish_debug_image", False, "publish /pipeline/debug_image (borders in red)"),
    ParamSpec("R_body_from_optical", [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
              "rotation optical → B (row-major 3×3), v_B = R v_opt; passed to the camera model",
              (-1.0, 1.0), read_only=True, length=9),
    ParamSpec("sensor_qos", "best_effort", "QoS of the image and camera_info topics",
              read_only=True, choices=("best_effort", "reliable")),
    COMMAND_DURABILITY_SPEC,
    OPENCV_THREADS_SPEC,
)


def _validate(values: dict[str, Any]) -> str | None:
    try:
        DetectorParams.from_params({k: values[k] for k in DETECTOR_KEYS})
    except (ValueError, TypeError) as e:
        return str(e)
    R = np.asarray(values["R_body_from_optical"], dtype=float).reshape(3, 3)
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0.0:
        return "R_body_from_optical is not a rotation matrix"
    return None


class LineDetectorNode(Node):
    """The border detector (see the module docstring for topics and behaviour)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.diag = Diagnostics(self)
        self.counters = Counters(self.diag)
        self._values = declare_parameters(self, DETECTOR_SPECS + NODE_SPECS, _validate,
                                          self._on_params)
        set_opencv_threads(self._values["opencv_threads"])
        self._dparams = DetectorParams.from_params({k: self._values[k] for k in DETECTOR_KEYS})
        self._info: CameraInfoFields | None = None
        self._info_key: tuple[Any, ...] | None = None
        self._camera: CameraModel | None = None
        self._detector: LineDetector | None = None
        self.latency_ns: deque[int] = deque(maxlen=1000)
        self.last_detection: Any = None

        qos = sensor_qos(self._values["sensor_qos"])
        self._pub = self.create_publisher(PolygonStamped, "/pipeline/borders",
                                          command_qos(self._values["command_durability"]))
        self._pub_debug = self.create_publisher(Image, "/pipeline/debug_image", 2)
        self.create_subscription(CameraInfo, "/camera/camera_info", self._on_info, qos)
        if self._values["use_compressed"]:
            self.create_subscription(CompressedImage, "/camera/image_raw/compressed",
                                     self._on_compressed, qos)
            topic = "/camera/image_raw/compressed"
        else:
            self.create_subscription(Image, "/camera/image_raw", self._on_image, qos)
            topic = "/camera/image_raw"
        self.diag.status(DiagnosticStatus.WARN, "waiting for camera_info")
        self.get_logger().info(f"line detector on {topic}")

    # ------------------------------------------------------------------ parameters
    def _on_params(self, values: dict[str, Any]) -> None:
        self._values = dict(values)
        self._dparams = DetectorParams.from_params({k: values[k] for k in DETECTOR_KEYS})
        if self._camera is not None:
            self._detector = LineDetector(self._dparams, self._camera)
        self.get_logger().info("detector parameters updated (tracking restarted)")

    # ------------------------------------------------------------------ inputs
    def _on_info(self, msg: CameraInfo) -> None:
        self.diag.tick("camera_info")
        try:
            info = camera_info_fields(msg)
        except MessageError as e:
            self.counters.inc("invalid_camera_info")
            self.get_logger().warning(f"camera_info ignored: {e}", throttle_duration_sec=5.0)
            return
        key = (info.width, info.height, info.K, info.D, info.distortion_model)
        if key == self._info_key:
            return
        try:
            camera = CameraModel.from_camera_info(
                info.width, info.height, info.K, info.D, info.distortion_model,
                R_body_from_optical=np.asarray(self._values["R_body_from_optical"]).reshape(3, 3),
            )
        except CameraModelError as e:
            self.counters.inc("invalid_camera_info")
            self.get_logger().warning(f"camera_info unusable: {e}", throttle_duration_sec=5.0)
            return
        self._info, self._info_key, self._camera = info, key, camera
        self._detector = LineDetector(self._dparams, camera)
        self.get_logger().info(
            f"camera model {info.width}×{info.height}, fx={camera.fx:.1f}, fy={camera.fy:.1f}")

    def _on_image(self, msg: Image) -> None:
        t0 = monotonic_ns()
        self.diag.tick("image")
        try:
            image = image_from_msg(msg)
        except MessageError as e:
            self._reject(msg, "bad_images", f"image ignored: {e}")
            return
        self._detect(msg, image, t0)

    def _on_compressed(self, msg: CompressedImage) -> None:
        t0 = monotonic_ns()
        self.diag.tick("image")
        try:
            image = image_from_compressed_msg(msg)
        except MessageError as e:
            self._reject(msg, "bad_images", f"compressed image ignored: {e}")
            return
        self._detect(msg, image, t0)

    # ------------------------------------------------------------------ detection
    def _reject(self, msg: Image | CompressedImage, counter: str, text: str) -> None:
        n = self.counters.inc(counter)
        self.get_logger().warning(f"{text} ({counter}: {n}); empty borders sent",
                                  throttle_duration_sec=5.0)
        self._pub.publish(polygon_from_borders(msg.header, None))
        self.counters.inc("empty_replies")

    def _detect(self, msg: Image | CompressedImage, image: np.ndarray, t0: int) -> None:
        if self._detector is None or self._camera is None:
            self._reject(msg, "images_without_camera_info", "no camera_info yet")
            return
        h, w = image.shape[:2]
        if (w, h) != (self._camera.width, self._camera.height):
            self._reject(msg, "size_mismatch",
                         f"image {w}×{h} but camera_info {self._camera.width}×"
                         f"{self._camera.height}")
            return
        try:
            det = self._detector.detect(image)
        except UnusableImageError as e:  # black, saturated, constant, pure noise: no pipe seen
            self._reject(msg, f"unusable_images_{e.reason}", f"unusable image: {e}")
            return
        except DetectorInputError as e:
            self._reject(msg, "bad_images", f"detector refused the image: {e}")
            return
        except Exception as e:  # a detector bug must not stop the vehicle's perception
            self._reject(msg, "detector_errors", f"detector error {e!r}")
            self.get_logger().error(traceback.format_exc(), throttle_duration_sec=30.0)
            return
        borders = det.borders
        if borders is not None and not np.all(np.isfinite(np.asarray(borders))):
            self.counters.inc("non_finite_borders")
            borders = None
        self._pub.publish(polygon_from_borders(msg.header, borders))
        self.latency_ns.append(monotonic_ns() - t0)
        self.last_detection = det
        self.counters.inc("detections" if borders is not None else "no_pipeline")
        self.diag.set("confidence", f"{float(det.confidence):.3f}")
        self.diag.set("status", det.status)
        self.diag.set("latency_ms_median", f"{np.median(self.latency_ns) * 1e-6:.2f}")
        self.diag.status(DiagnosticStatus.OK if borders is not None else DiagnosticStatus.WARN,
                         "pipeline detected" if borders is not None else "no pipeline")
        if self._values["publish_debug_image"] and self._pub_debug.get_subscription_count() > 0:
            try:
                self._pub_debug.publish(image_msg(draw_debug(image, det, self._camera), msg.header,
                                                 "bgr8"))
            except (ValueError, MessageError) as e:
                self.counters.inc("debug_image_errors")
                self.get_logger().warning(f"debug image: {e}", throttle_duration_sec=10.0)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``ros2 run pipeline_servo line_detector``."""
    return run_node(LineDetectorNode, argv)


if __name__ == "__main__":
    sys.exit(main())
