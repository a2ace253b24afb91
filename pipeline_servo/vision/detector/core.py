"""The detector: :class:`LineDetector` ties the stages together (see the package docstring).

:meth:`LineDetector.detect` checks the image (step 1), then searches: around the tracked
borders (:func:`~.tracking.detect_tracked`), else the full search :func:`detect_full` on
the grey channel, on the colour-opponent channel (colour fallback) and finally the projection
search (:func:`~.projection.detect_projection`); it updates the track (step 8). Each
search runs on a :class:`~.frame.Frame` of its channel (:meth:`LineDetector._frame_of`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector.edges import edge_map, hough
from pipeline_servo.vision.detector.frame import ColourOpponent, Frame, colour_channel
from pipeline_servo.vision.detector.lines import Line, chord, line_angle, pair_width, undistort_line
from pipeline_servo.vision.detector.measure import (
    Measured,
    dedupe,
    measure_batch,
    measure_many,
    measured_from,
    screen,
    side_windows,
)
from pipeline_servo.vision.detector.pairing import (
    best_pair,
    colour_partner_pair,
    colour_verified,
)
from pipeline_servo.vision.detector.params import (
    Detection,
    DetectorInputError,
    DetectorParams,
    UnusableImageError,
)
from pipeline_servo.vision.detector.polish import (
    inlier_polish,
    make_detection,
    segment_polish,
    single_detection,
    strip_polish,
)
from pipeline_servo.vision.detector.projection import detect_projection
from pipeline_servo.vision.detector.tracking import Track, detect_tracked, predict


def partner_lines(fr: Frame, m0: Measured, extra: NDArray[np.float64], screened: list[Line]
                  ) -> list[Line]:
    """Partner-search Hough lines measured without the screening cut (``partner_direct``).

    The lines of ``extra`` (best first) within ``max_pair_angle_deg`` of the good border
    ``m0`` at a pipe width from it (``min_width_px`` … ``max_width_px``) that :func:`screen`
    dropped and that lie more than 2 px from every screened line, at most ``partner_direct``
    of them. The screen keeps the ``max_refined`` best by support × contrast × step
    fraction: the long but faint other border of a pipe whose first border is known ranks
    under shorter, stronger texture lines (benchmark seed 4, 640×480, frame 131: support
    0.62 at the screen, ninth or later), or its one pass of few profiles misses it. Only
    those refined with ``partner_direct_support_ratio`` of ``m0``'s support are kept (see
    :func:`detect_full`); the per-line and pair tests apply to them as to every candidate.
    Grey channel only: on the colour-opponent channel (the fallback, mostly murky water,
    where the first border is itself weak) such lines on sand were as long as that border
    and made a wrong pair (benchmark seed 3, 320×240, frame 599), and no frame gained.
    Only on images at least ``pixel_scale_width`` wide: at 320×240 it found 4 more pipes on
    seeds 1-3 but made a false and a wrong detection on seed 5 (795, 1296); a compromise,
    as ``thin_line_twin_support_ratio``'s, not a physical rule.
    """
    p = fr.params
    if p.partner_direct <= 0 or fr.polarity or fr.px_scale < 1.0 or len(extra) == 0:
        return []
    lim = math.radians(p.max_pair_angle_deg)
    a0 = line_angle(m0.line)
    mid0 = m0.ends.mean(axis=0)
    out: list[Line] = []
    for row in extra:
        ln = undistort_line(fr.camera, fr.distorted, row)
        da = abs(line_angle(ln) - a0)
        if min(da, math.pi - da) > lim:
            continue
        w = pair_width(fr.camera, m0.line, ln)
        if not (p.min_width_px <= w <= p.max_width_px):
            continue
        mid = chord(fr.camera, ln, margin=0.0)
        if mid is None:
            continue
        c = mid.mean(axis=0)
        if any(abs(float(k[:2] @ c + k[2])) <= 2.0 for k in screened + out):
            continue
        if abs(float(ln[:2] @ mid0 + ln[2])) <= 2.0:
            continue
        out.append(ln)
        if len(out) >= p.partner_direct:
            break
    return out


def edge_partners(fr: Frame, m0: Measured, extra: NDArray[np.float64]) -> list[Measured]:
    """Partner lines along the image's edge, measured without the far windows (``partner_edge``).

    :func:`~.measure.measure_many` needs the far windows (``far_window_px``, 20 px at 640 px
    width, beyond the ``refine_search_px`` search) on both sides of a line at every station,
    so it drops a line that runs within about 25 px of the image's edge along most of its
    length: the other border of a pipe whose axis runs along the image's edge is never
    measured, whatever its step (benchmark, 640×480: seed 3 frame 437 and seed 5 frame 336,
    9-22 px from the left edge; and 33 pipes partly in view on seeds 1-6). The lines of
    ``extra`` that it would drop, near-parallel to the good border ``m0`` at a pipe width
    from it (:func:`partner_lines`, at most ``partner_direct``, whether or not the screen
    kept them: it too dropped or mis-measured them), are measured with the side windows only
    (the far-window step ratio, which tells a thin line's side from a border, is not tested;
    ``thin_line_max_px`` still finds a thin line's twin) and kept, as ``partner_direct``'s
    lines, with ``partner_direct_support_ratio`` of ``m0``'s support; every pair test
    applies. Grey channel, images at least ``pixel_scale_width`` wide, as ``partner_direct``.
    """
    p = fr.params
    if not p.partner_edge or fr.polarity or fr.px_scale < 1.0 or len(extra) == 0:
        return []
    far = side_windows(p, fr.px_scale)[1]
    reach = p.refine_search_px + max(far, p.far_window_px[1] * fr.px_scale) + 2.0
    rows = []
    for row in extra:
        ln = undistort_line(fr.camera, fr.distorted, row)
        seg = chord(fr.camera, ln, margin=reach + 1.0)
        if seg is None or float(np.hypot(*(seg[1] - seg[0]))) < p.min_border_length_px:
            rows.append(row)
    # not skipped when near a screened line: measure_many drops such a line at the edge
    lines = partner_lines(fr, m0, np.array(rows), []) if rows else []
    if not lines:
        return []
    m = measure_batch(fr, lines, p.n_stations, p.refine_search_px, 3,
                      (-2.0, -1.0, 0.0, 1.0, 2.0))
    return measured_from(fr, m) if m is not None else []


def detect_full(fr: Frame, gray: NDArray[np.uint8]) -> tuple[Detection, Measured | None]:
    """Full search on the current channel (steps 2-7 up to the colour fallback).

    Edges and Hough (:mod:`.edges`), screening and refinement (:mod:`.measure`), pairing
    (:mod:`.pairing`), the partner search when only one good border was found (with the
    lines near-parallel to it measured without the screening cut, :func:`partner_lines`),
    strip, segment and inlier polish and output (:mod:`.polish`); when that finds no pair,
    a colour-verified partner (:func:`~.pairing.colour_partner_pair`, ``colour_partner``).
    Also returns, when the result is ``"single_border"``, that border's measurement (the
    projection search's anchor, ``proj_anchor_min_px``), else ``None``.
    """
    edges, level, dxdy = edge_map(fr, gray)
    lines = hough(fr, edges, level, dxdy)
    p = fr.params
    prefer_ok = p.dedupe_prefer_ok and fr.px_scale >= 1.0  # dedupe_prefer_ok: 640 px and up
    cands = dedupe(measure_many(fr, screen(fr, lines)), prefer_ok)
    best = best_pair(fr, cands, None)
    good = [m for m in cands if m.ok]
    if best is None and good:
        # partner search: the other border may be short or weak; look near the best one's angle
        m0 = max(good, key=lambda m: m.support)
        th = math.atan2(m0.line[1], m0.line[0]) % math.pi
        win = math.radians(p.max_pair_angle_deg)
        votes = max(3, int(p.partner_votes_ratio * p.hough_min_votes_fraction
                           * min(edges.shape)))
        extra = hough(fr, edges, level, dxdy, (max(0.0, th - win), min(math.pi, th + win)),
                      votes=votes)
        if th - win < 0.0 or th + win > math.pi:  # the window wraps around θ = 0 = π
            lo, hi = ((th - win) % math.pi, math.pi) if th - win < 0 else (
                0.0, (th + win) % math.pi)
            extra = np.concatenate([extra, hough(fr, edges, level, dxdy, (lo, hi), votes=votes)])
        scr = screen(fr, extra)
        direct = [m for m in measure_many(fr, partner_lines(fr, m0, extra, scr))
                  + edge_partners(fr, m0, extra)
                  if m.support >= p.partner_direct_support_ratio * m0.support
                  or (p.colour_partner and m.support >= p.colour_partner_support_ratio
                      * m0.support and colour_verified(fr, m0, m))]
        cands = dedupe(cands + measure_many(fr, scr) + direct, prefer_ok)
        best = best_pair(fr, cands, None)
        if best is None:  # a partner failing a grey per-line test, with the pipe's colour
            best = colour_partner_pair(fr, cands)
    if best is not None and best[2] >= p.min_confidence:
        m1, m2 = inlier_polish(fr, *segment_polish(fr, *strip_polish(fr, best[0], best[1])))
        return make_detection(fr, m1, m2, best[2], "detected", len(lines)), None
    good = [m for m in cands if m.ok]
    if good:
        m0 = max(good, key=lambda m: m.support)
        return single_detection(fr.camera, m0, len(lines)), m0
    return Detection(None, 0.0, None, "no_pipe", n_candidates=len(lines)), None


class LineDetector:
    """Stateful border detector (see the package docstring). ``detect(image) -> Detection``.

    Holds the parameters, the camera, the track and the diagnostic ``counters``; each
    search runs the stage functions on the :class:`~.frame.Frame` of the channel searched.
    """

    def __init__(self, params: DetectorParams | None = None, camera: CameraModel | None = None
                 ) -> None:
        self.params = params if params is not None else DetectorParams()
        self.camera = camera if camera is not None else CameraModel.default()
        self._track: Track | None = None
        self._colour: ColourOpponent | None = None  # the frame's, see detect
        cam = self.camera
        self._distorted = cam.has_distortion
        ref = self.params.pixel_scale_width
        # factor of the pixel distances given at pixel_scale_width (side/far windows, NMS)
        self._px_scale = cam.width / ref if ref > 0 else 1.0
        self.counters: dict[str, int] = {}

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget the tracked borders (next frame: full search)."""
        self._track = None

    def detect(self, image: NDArray[np.uint8]) -> Detection:
        """Detect the pipeline's two borders in a mono8 ``(H, W)`` or BGR ``(H, W, 3)`` image.

        Raises:
            DetectorInputError: wrong dtype/shape, zero size, size different from the camera's.
            UnusableImageError: black, saturated, constant or pure-noise image (tracker reset).
        """
        gray, grey_small = self._check(image)
        p = self.params
        colour = (image[:, :, :3] if p.colour_fallback and image.ndim == 3
                  and image.shape[2] in (3, 4) else None)
        # for colour_steps_consistent (converted when needed)
        self._colour = None if colour is None else ColourOpponent(colour, p)
        det: Detection | None = None
        channel = "grey"
        if p.tracking and self._track is not None:
            channel = self._track.channel if colour is not None else "grey"
            work = gray if channel == "grey" else self._use_colour(colour)
            fr = self._frame_of(work, channel, grey_small)
            det = detect_tracked(fr, work, self._track)
            if det is not None:
                self._count("tracked")
        if det is None:
            channel = "grey"
            fr = self._frame_of(gray, channel, grey_small)
            det, grey_single = detect_full(fr, gray)  # grey_single: the projection's anchor
            if det.borders is None and colour is not None:
                work = self._use_colour(colour)
                fr = self._frame_of(work, "colour", grey_small)
                det_c, _ = detect_full(fr, work)
                if det_c.borders is not None:
                    det, channel = det_c, "colour"
                    self._count("colour")
            if (det.borders is None and p.projection_search and colour is not None
                    and self.camera.width >= p.proj_min_image_width):
                fr = self._frame_of(self._use_colour(colour, p.proj_weights), "colour",
                                    grey_small)
                det_p = detect_projection(fr, grey_single)
                if det_p is not None:
                    det, channel = det_p, "colour"
                    self._count("projection")
        if det.borders is not None and det.lines_px is not None:
            w = pair_width(self.camera, det.lines_px[0], det.lines_px[1])
            pred = None
            if self._track is not None and self._track.misses == 0:
                cam = self.camera
                pred = predict(self._track.lines, det.lines_px, (cam.width - 1) / 2.0,
                               (cam.height - 1) / 2.0)
            self._track = Track(lines=det.lines_px.copy(), width=w, predicted=pred,
                                channel=channel)
        elif self._track is not None:
            misses = self._track.misses + 1
            self._track = (None if misses > p.track_max_misses
                           else dataclasses.replace(self._track, misses=misses))
        self._count(det.status)
        return det

    # ------------------------------------------------------------------ input
    def _use_colour(self, colour: NDArray[np.uint8],
                    weights: tuple[float, float, float] | None = None) -> NDArray[np.uint8]:
        """:func:`~.frame.colour_channel` with these parameters."""
        return colour_channel(colour, self.params, weights)

    def _frame_of(self, work: NDArray[np.uint8], channel: str,
                  grey_small: NDArray[np.uint8]) -> Frame:
        """The :class:`Frame` of channel ``work``: the image edges and profiles are computed on.

        ``grey_small``: the grey image's first pyramid level (:meth:`_check` made it), reused
        for the grey channel.
        """
        image_f = work.astype(np.float32)  # profiles are sampled from this
        small = grey_small if channel == "grey" else cv2.pyrDown(work)
        return Frame(
            params=self.params, camera=self.camera, distorted=self._distorted,
            px_scale=self._px_scale, image_f=image_f, small=small,
            polarity=0 if channel == "grey" else self.params.colour_polarity,
            colour=self._colour, count=self._count)

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _check(self, image: Any) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
        """The grey image and its first pyramid level, or the documented input errors."""
        cam, p = self.camera, self.params
        if not isinstance(image, np.ndarray):
            raise DetectorInputError(f"image must be a numpy array, got {type(image).__name__}",
                                     "type")
        if image.dtype != np.uint8:
            raise DetectorInputError(f"image must be uint8, got {image.dtype}", "dtype")
        if image.size == 0:
            raise DetectorInputError(f"image has zero size {image.shape}", "empty")
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim == 2:
            gray = np.ascontiguousarray(image)
        elif image.ndim == 3 and image.shape[2] in (3, 4):
            code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
            gray = cv2.cvtColor(np.ascontiguousarray(image), code)
        else:
            raise DetectorInputError(f"image must be (H, W) or (H, W, 3), got {image.shape}",
                                     "shape")
        if gray.shape != (cam.height, cam.width):
            raise DetectorInputError(
                f"image is {gray.shape[1]}x{gray.shape[0]}, camera model is "
                f"{cam.width}x{cam.height}", "size_mismatch")
        mean, std = cv2.meanStdDev(gray)
        m, s = float(mean[0, 0]), float(std[0, 0])
        reason = None
        if m < p.min_mean_intensity:
            reason = "black"
        elif m > p.max_mean_intensity:
            reason = "white"
        elif s < p.min_std_intensity:
            reason = "constant"
        else:
            small = cv2.pyrDown(gray)  # reused as the first pyramid level
            s2 = float(cv2.meanStdDev(small)[1][0, 0])
            if (s2 * s2) / (s * s) < p.min_structure_ratio:
                reason = "noise"
        if reason is not None:
            self.reset()
            self._count("unusable_" + reason)
            raise UnusableImageError(
                f"unusable image ({reason}: mean {m:.1f}, std {s:.1f})", reason)
        return gray, small
