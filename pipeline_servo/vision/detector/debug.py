"""Debug overlay of a detection (the ``line_detector`` node's debug image, ``replay_bag``)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector.params import Detection, DetectorInputError


def draw_debug(image: NDArray[np.uint8], detection: Detection,
               camera: CameraModel | None = None) -> NDArray[np.uint8]:
    """BGR copy of ``image`` with the detected borders in red (as Fig. 9) and the confidence.

    With a ``camera`` the full border lines are drawn across the image (curved when the lens
    distorts); without one the detected segments ``borders_px`` are drawn.
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.size == 0:
        raise DetectorInputError("draw_debug needs a non-empty uint8 image", "type")
    out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) if image.ndim == 2 else image[:, :, :3].copy()
    red = (0, 0, 255)
    if detection.borders_px is not None:
        for seg in detection.borders_px:
            p0 = tuple(round(v) for v in seg[0])
            p1 = tuple(round(v) for v in seg[1])
            cv2.line(out, p0, p1, red, 2, cv2.LINE_AA)
        if camera is not None and detection.borders is not None:
            for b in detection.borders:
                d = b[1, :2] - b[0, :2]
                t = np.linspace(-3.0, 4.0, 200)
                pts = camera.project_normalized(b[0, :2][None, :] + t[:, None] * d[None, :])
                ok = (np.abs(pts[:, 0] - camera.cx) < camera.width) & (
                    np.abs(pts[:, 1] - camera.cy) < camera.height)
                pts = np.round(pts[ok]).astype(np.int32)
                if len(pts) >= 2:
                    cv2.polylines(out, [pts.reshape(-1, 1, 2)], False, red, 1, cv2.LINE_AA)
    if detection.single_border is not None and camera is not None:
        seg = camera.project_normalized(detection.single_border)
        cv2.line(out, tuple(round(v) for v in seg[0]), tuple(round(v) for v in seg[1]),
                 (0, 165, 255), 2, cv2.LINE_AA)
    text = f"{detection.status} conf {detection.confidence:.2f}"
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, text, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, red, 1, cv2.LINE_AA)
    return out
