"""Per-frame state of the detector, passed explicitly to the stage functions.

:meth:`~.core.LineDetector.detect` searches one or more *channels* of a frame: the grey
image, then (colour input) the colour-opponent channel ``colour_weights``, then the
projection search's channel ``proj_weights`` (:func:`colour_channel`). For each it builds a
:class:`Frame`: the channel as float32 (every profile is sampled from it), its first pyramid
level, the polarity the pair tests require, with the detector's parameters, camera and pixel
scale. The stage modules (:mod:`.edges`, :mod:`.measure`, :mod:`.band`, :mod:`.pairing`,
:mod:`.polish`, :mod:`.projection`, :mod:`.tracking`) are functions of a :class:`Frame`; they
keep no state of their own.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector.params import DetectorParams


def colour_channel(colour: NDArray[np.uint8], params: DetectorParams,
                   weights: tuple[float, float, float] | None = None) -> NDArray[np.uint8]:
    """The channel ``w_B B + w_G G + w_R R`` shifted to mean 128 (uint8, saturated).

    ``weights`` default to ``colour_weights`` (the colour-opponent channel).
    """
    w = params.colour_weights if weights is None else weights
    mean = cv2.mean(colour)
    off = 128.0 - sum(w[i] * mean[i] for i in range(3))  # image mean → 128 (no clipping)
    m = np.array([[w[0], w[1], w[2], off]], dtype=np.float32)
    out = cv2.transform(np.ascontiguousarray(colour), m)
    s = params.colour_blur_sigma
    return cv2.GaussianBlur(out, (0, 0), s) if s > 0 else out


class ColourOpponent:
    """The frame's colour-opponent channel (``colour_weights``) as float32, made on first use.

    Only :func:`~.pairing.colour_steps_consistent` needs it
    (``colour_step_consistency``: a grey pair whose grey step flips sign), on few frames.
    """

    def __init__(self, colour: NDArray[np.uint8], params: DetectorParams) -> None:
        self._colour = colour
        self._params = params
        self._f: NDArray[np.float32] | None = None

    def image_f(self) -> NDArray[np.float32]:
        """The channel (:func:`colour_channel` with the default weights) as float32."""
        if self._f is None:
            self._f = colour_channel(self._colour, self._params).astype(np.float32)
        return self._f


@dataclass(frozen=True)
class Frame:
    """The channel of the current frame that a search measures on (see the module docstring).

    Attributes:
        params: the detector's parameters.
        camera: the camera model (image size, intrinsics, distortion).
        distorted: ``camera.has_distortion``.
        px_scale: factor of the pixel distances given at ``pixel_scale_width`` (side and far
            windows, NMS distance, band step...): ``width / pixel_scale_width``.
        image_f: the channel (grey or colour channel, uint8 values) as float32: profiles are
            sampled from this.
        small: its first pyramid level (``cv2.pyrDown``), for the edges and the projections.
        polarity: 0 on the grey channel (the pipe may be brighter or darker), else
            ``colour_polarity``.
        colour: the colour-opponent channel of a colour frame (``None`` on mono input or
            without ``colour_fallback``).
        count: increments the detector's diagnostic counter of that name.
    """

    params: DetectorParams
    camera: CameraModel
    distorted: bool
    px_scale: float
    image_f: NDArray[np.float32]
    small: NDArray[np.uint8]
    polarity: int
    colour: ColourOpponent | None
    count: Callable[[str], None]
