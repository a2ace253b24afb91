r"""Pipeline border detector: Canny + Hough, pairing, sub-pixel refinement, tracking (Sec. 5.2).

The paper extracts the two borders of the pipeline with the Hough transform (Fig. 9). This module
keeps Canny + ``cv2.HoughLines`` at its heart and adds what makes it reliable:

1. **Input checks**: structure (type, dtype, shape, zero size, size ≠ the camera's →
   :class:`DetectorInputError`) and content (black, saturated, constant, pure noise →
   :class:`UnusableImageError`, a subclass; ``reason`` says which; the tracker is reset). Pure
   noise is recognised by ``var(pyrDown(I)) / var(I) < min_structure_ratio`` (white noise ≈ 0.08,
   natural images ≈ 1).
2. **Edges**: grey image, ``pyramid_levels`` ``cv2.pyrDown`` steps (the pyramid's Gaussian is the
   blur), local-contrast normalisation ``I / boxFilter(I)`` (borders in dark image parts count as
   much), Sobel, Canny with thresholds from the gradient distribution (``canny_auto``) or fixed.
3. **Hough**: ``cv2.HoughLinesWithAccumulator`` per gradient-orientation bin (an edge pixel only
   votes for line angles near its gradient direction: texture stops piling up spurious lines, and
   each pixel casts fewer votes), greedy non-maximum suppression.
4. **Screening** of all candidates at once (vectorised, one ``cv2.remap``), then **sub-pixel
   refinement** of the best ``max_refined`` on the full-resolution image: ``n_stations`` intensity
   profiles across the line (each point the mean of 5 samples along it), the gradient maximum on
   each (either sign: textured floors flip a border's polarity locally) with a parabolic fit, and
   Tukey-weighted total-least-squares refits in *undistorted* coordinates. On images narrower
   than ``pixel_scale_width`` the two borders of a detection are then **polished**
   (``polish_borders``, :meth:`LineDetector._polish`): measured again on profiles sampled
   (bicubic) at the pixel spacing of a ``pixel_scale_width`` image, with the search window and
   inlier tolerance of that size, so that at 320×240 a pipe's dark rim, field joints and growth
   patches 2–5 px inside no longer pull a border off the rim.
5. **Per-line tests** (distractor rejection): support (fraction of stations with an inlier edge
   point), step contrast between side windows 3–10 px away, step fraction (step / profile range),
   sharpness in ``[min_sharpness, max_sharpness]`` (soft shadow edges are too soft, the sides of
   thin grout lines or ropes too sharp for their step), the far-window step (12–20 px: a border's
   step persists, a thin line's does not), opposite-polarity twins closer than
   ``thin_line_max_px`` (both sides of a thin line), lines along the image border. Pixel
   distances tuned at 640 px width (side and far windows, NMS distance, band step) are scaled
   with the image width (``pixel_scale_width``; the near side window not below
   ``side_window_min_px``): at 320×240 a pipe's dark rim and its lit inside fit within the
   unscaled side windows, which then measured the inside's shading instead of the border.
6. **Pairing**: near-parallel (``max_pair_angle_deg``) after undistortion, not crossing inside the
   image, apparent width in range (and within ``track_width_tolerance`` of the tracked width), no
   other good parallel line strictly between them (the pair would be a border and a shadow edge),
   the pipe brighter or darker than both sides (score bonus), on the grey channel a step that
   mostly keeps its sign along each border (``grey_step_consistency``: ``|median(step)| /
   median(|step|)``; a line chained from the edges of unrelated stones flips it at random, which
   gave pairs on gravel with no pipe in view), and, for pairs of confidence up to
   ``band_check_confidence``, three tests on the **band profile** (the median over the band's
   length of the image across it, a Radon-like projection that averages floor texture out):
   the weaker border's step must be ``band_min_salience`` of the strongest step inside the
   band (a border paired with a growth or shadow edge or a line of stones has a stronger step
   inside), no border may dip or peak beyond its side levels by ``band_max_overshoot`` steps
   (the side of a thin line), and the inside must be smooth (``band_max_roughness``: no
   parallel thin lines inside), and no stronger step may lie just outside either border
   (``band_min_outer_salience``: a border paired with an edge inside the pipe). In a full
   search (acquisition; the tracker then follows the pair) every pair, however confident, is
   also rejected when the floor's pattern runs through its band (``band_max_inside_texture``,
   ``band_texture_continuity``: narrow ridges and valleys of the band profile, measured by a
   grey opening and closing, as strong inside the band as outside it: tile grout lines
   between two grout-line edges; a pipe hides the floor) and when both borders are sharp and
   one overshoots (``band_max_overshoot_confident``: two grout-line sides around one tile).
   The softer border of a pair must be ``pair_min_sharpness`` sharp (a border paired with
   the soft edge of its own shadow), and a weak border as sharp as a thin line's side is not
   paired with a much stronger one (``thin_partner_sharpness``, ``thin_partner_step_ratio``:
   a pipe border and a grout line).
   If only one good border was found, a
   **partner search** repeats the Hough within ``max_pair_angle_deg`` of it with a lower vote
   threshold (short or weak second border). The two borders of the pair chosen are then
   **strip-polished** (``strip_polish``, :meth:`LineDetector._strip_polish`): each is
   re-located on projections of a strip along it (as the projection search's refinement,
   step 7) and measured again, and replaced when that measurement passes the per-line tests
   with a larger support. A Hough line can be refined into a line that follows the border
   along part of its length and leaves it a few degrees off elsewhere (a field joint or
   growth where the pipe's step fades); the projection along the whole border finds it.
7. **Decision**: the most likely pair whose ``confidence`` ≥ ``min_confidence``, else "no
   pipeline" (``status`` ``"no_pipe"`` or ``"single_border"``; it never invents a border).
   **Colour fallback** (``colour_fallback``, BGR input only): when the grey search finds no pair,
   steps 2–7 run again on a colour-opponent channel ``w·(B, G, R)`` (``colour_weights``, default
   ``2R − B − G``, image mean shifted to 128 DN). A brown-orange pipe on grey gravel has a weak
   grey step whose sign changes along the border (bright and dark stones), but a strong colour
   step of one sign. A colour pair must have the pipe on the ``colour_polarity`` side of both
   borders and a centre line that differs from the floor outside both borders by
   ``colour_interior_ratio`` of their steps (rejects bands between the edges of different grout
   lines). The track remembers the channel it was found on.
   **Projection search** (``projection_search``, colour input at least
   ``proj_min_image_width`` wide): when the colour search finds no pair either. A thin pipe
   far away (3–4 m, 30–45 px wide at 640 px) on gravel in turbid water is visible by eye but
   gives no Canny edge chain (the floor's stones break it), and even its true borders fail
   the per-line tests (edge points of 5-sample profiles scatter over the stones). Instead:
   projections ``P(φ, ρ)`` (mean along the line; :meth:`LineDetector._radon`) of the
   ``proj_weights`` channel (minus blue) on the pyramid level about ``proj_width_px`` wide, every
   ``proj_angle_step_deg``; a step filter along ``ρ``; pairs of opposite-sign steps of
   ``proj_min_snr`` robust spreads, ``min_width_px``–``max_width_px`` apart, with no step
   inside as strong as the weaker border (:meth:`LineDetector._projection_pairs`).
   The ``proj_max_candidates`` best are refined border by border on strip projections at
   full resolution (fine angle and offset, :meth:`LineDetector._strip_refine`), measured
   with ``proj_stations`` long-averaged profiles and the per-line tests (refitted, and with
   ``proj_keep_strip_line`` also on the strip line itself, the better supported passing
   measurement taken), and paired with every pair test of step 6 and of the colour channel
   (the interior test with ``proj_interior_ratio``, across the band with
   ``proj_interior_across``), the band-profile tests whatever the
   confidence (a pair too narrow for them, ``≤ 4 band_step_px``, is rejected), and the
   outer-return test (``proj_max_outer_return``, :meth:`LineDetector._outer_return`: beyond
   each border the floor's level, not the pipe again, as beyond a growth edge inside a pipe
   partly in view).
8. **Tracking** (``tracking``): the borders are predicted with constant velocity; the predicted
   borders are first re-measured directly (``track_direct``, search ``±track_search_px``, no
   Canny/Hough); when that fails, Canny + Hough run in a band of ``±track_roi_px`` around each
   predicted border within ``±track_angle_deg``; when that fails too, a full search. The track is
   dropped after ``track_max_misses`` frames without detection.

Output: the two borders as two points each in normalized undistorted optical coordinates
``(x, y, 1)`` (contract), far apart (the extreme inlier edge points of each border).

Line representation (internal): ``l = (a, b, c)`` with ``a² + b² = 1`` and ``a u + b v + c = 0`` in
*undistorted pixel* coordinates ``u = fx x + cx``, ``v = fy y + cy``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.camera import CameraModel

Line = NDArray[np.float64]
"""Shape (3,): ``(a, b, c)``, ``a² + b² = 1``, undistorted pixel coordinates."""


class DetectorInputError(ValueError):
    """The image cannot be processed: wrong type, shape or size (``reason`` says which)."""

    def __init__(self, message: str, reason: str = "invalid") -> None:
        super().__init__(message)
        self.reason = reason


class UnusableImageError(DetectorInputError):
    """A well-formed image without usable content: ``reason`` ∈ black, white, constant, noise."""


def _p(default: Any, lo: float | None, hi: float | None, doc: str) -> Any:
    return field(default=default, metadata={"range": (lo, hi), "doc": doc})


@dataclass(frozen=True)
class DetectorParams:
    """Every threshold of the detector (ROS parameters of ``line_detector`` under these names).

    Use :meth:`field_ranges` for ``name → (min, max, description)``.
    """

    # -- input checks
    min_mean_intensity: float = _p(4.0, 0.0, 128.0, "mean grey below this: black image [DN]")
    max_mean_intensity: float = _p(251.0, 128.0, 255.0, "mean grey above this: saturated [DN]")
    min_std_intensity: float = _p(1.5, 0.0, 50.0, "grey std below this: constant image [DN]")
    min_structure_ratio: float = _p(
        0.3, 0.0, 1.0,
        "var(pyrDown(I)) / var(I) below this: pure noise (white noise gives ~0.08)")
    # -- edges
    pyramid_levels: int = _p(1, 0, 2, "pyrDown steps before Canny/Hough (0 = full resolution)")
    local_contrast_window: int = _p(
        31, 0, 255, "edges on I / boxFilter(I) (Weber contrast) with this window [px of the "
        "level], so that borders in dark parts of the image count as much (0 = off)")
    canny_auto: bool = _p(True, None, None, "Canny thresholds from the gradient distribution")
    canny_high_percentile: float = _p(
        90.0, 50.0, 99.9, "auto: high threshold = this percentile of |Sobel gradient|")
    canny_low_ratio: float = _p(0.4, 0.05, 1.0, "Canny low threshold = ratio × high threshold")
    canny_high_min: float = _p(20.0, 1.0, 2000.0, "lower bound of the (auto) high threshold")
    canny_high: float = _p(120.0, 1.0, 2000.0, "fixed Canny high threshold (canny_auto false)")
    hough_orientation_bins: int = _p(
        12, 1, 36, "edge pixels vote only for line angles near their gradient direction: the "
        "angle range is split into this many bins, one HoughLines call each (1 = plain Hough)")
    hough_bin_margin_deg: float = _p(
        4.0, 0.0, 20.0, "gradient-angle tolerance of a bin beyond its edges [deg]")
    # -- Hough
    hough_rho_px: float = _p(1.0, 0.25, 5.0, "Hough distance resolution [px of the level]")
    hough_theta_deg: float = _p(1.0, 0.1, 5.0, "Hough angle resolution [deg]")
    hough_min_votes_fraction: float = _p(
        0.15, 0.02, 1.0, "min Hough votes as a fraction of the level's smaller side")
    hough_lines_per_bin: int = _p(20, 1, 200, "strongest Hough lines kept per orientation bin")
    max_candidates: int = _p(40, 2, 200, "Hough lines kept after non-maximum suppression")
    n_screen_stations: int = _p(16, 4, 100, "profiles per line when screening candidates")
    max_refined: int = _p(8, 2, 100, "candidates refined after screening (best first)")
    nms_angle_deg: float = _p(2.0, 0.0, 20.0, "candidates closer in angle are merged [deg]")
    nms_distance_px: float = _p(5.0, 0.0, 50.0, "… and closer in distance [full-res px at "
                                "pixel_scale_width; scaled with the image width]")
    # -- refinement
    n_stations: int = _p(40, 8, 400, "intensity profiles across each line")
    screen_search_px: float = _p(6.0, 1.0, 40.0, "edge search half-width when screening [px]")
    refine_search_px: float = _p(3.0, 1.0, 40.0, "edge search half-width, first pass [px]")
    pixel_scale_width: int = _p(
        640, 0, 8192, "image width [px] at which the distances marked 'scaled' are given; at "
        "another width they are scaled by width / this (the scene's features shrink with the "
        "image; 0 = never scale)")
    side_window_px: tuple[float, float] = _p(
        (3.0, 10.0), 0.0, 60.0, "distances [px, scaled] of the side windows of the step test")
    side_window_min_px: float = _p(
        3.0, 0.0, 20.0, "the near side window is not scaled below this distance [px, not "
        "scaled: the edge's own blur] (its far end moves with it)")
    polarity_free: bool = _p(True, None, None, "edge points are gradient maxima of either sign "
                             "(textured floors flip a border's polarity locally)")
    inlier_tol_px: float = _p(1.0, 0.1, 10.0, "edge points farther from the fit are outliers")
    polish_borders: bool = _p(
        True, None, None, "images narrower than pixel_scale_width: the two borders of a "
        "detection are measured once more with profiles sampled every width / "
        "pixel_scale_width px (bicubic) and refine_search_px, inlier_tol_px, edge_min_gradient "
        "and the sharpness in px at pixel_scale_width, and replaced when they pass the "
        "per-line tests (at 320×240 a pipe's dark rim, field joints and growth lie within "
        "the 1 px sampled profiles' search window and tolerance and pull a border off the "
        "rim; benchmark, seed 1, at 320×240: offset error median 0.31 → 0.19 px, p95 1.08 → "
        "0.82 px at 640 px width, correct 552 → 554, wrong 35 → 33; tracked sequences at "
        "320×240: wrong 12 → 5 of 1200 frames; +1.3 ms a frame at 320×240)")
    edge_min_gradient: float = _p(3.0, 0.0, 255.0, "min |gradient| of an edge point [DN/px]")
    # -- per-line tests
    min_support: float = _p(0.4, 0.0, 1.0, "min fraction of stations with an inlier edge")
    min_step_contrast: float = _p(5.0, 0.0, 255.0, "min |mean(side+) − mean(side−)| [DN]")
    min_step_fraction: float = _p(
        0.3, 0.0, 1.0, "min step / (max − min) of the profile (rejects grout lines, ropes)")
    min_sharpness: float = _p(
        0.12, 0.0, 1.0, "min peak gradient / step [1/px] (rejects soft shadow edges)")
    max_sharpness: float = _p(
        1.2, 0.1, 10.0, "max peak gradient / step [1/px]: a blurred step has about 0.6; the "
        "side of a thin dark or bright line (grout, rope) has more")
    border_margin_px: float = _p(4.0, 0.0, 100.0, "lines within this of an image edge: rejected")
    min_border_length_px: float = _p(60.0, 2.0, 2000.0, "min length of a border's inlier span")
    # -- pairing
    max_pair_angle_deg: float = _p(12.0, 0.0, 45.0, "max angle between the two borders [deg]")
    min_width_px: float = _p(8.0, 1.0, 2000.0, "min apparent pipe width [px]")
    max_width_px: float = _p(560.0, 2.0, 4000.0, "max apparent pipe width [px]")
    far_window_px: tuple[float, float] = _p(
        (12.0, 20.0), 0.0, 100.0, "distances [px, scaled] of the far side windows: a border's step "
        "persists there, the step of a thin line's side does not")
    min_far_step_ratio: float = _p(
        0.25, 0.0, 2.0, "min (step between the far windows) / (step between the near windows)")
    thin_line_max_px: float = _p(
        12.0, 0.0, 100.0, "two near-parallel (≤ 2°) opposite-polarity edges closer than this "
        "are the sides of a thin line (grout, rope, cable): both rejected (0 = off)")
    thin_line_twin_sharpness_ratio: float = _p(
        0.4, 0.0, 1.0, "an opposite-polarity twin counts (thin_line_max_px) only if it is at "
        "least this fraction as sharp as the line: the two sides of one thin line are blurred "
        "alike (tiles, benchmark at 640×480: ratio ≥ 0.5), while a sharp pipe border next to "
        "the soft edge of its own shadow or of shading has a twin 0.15–0.4 as sharp; 0 = "
        "every twin counts")
    reject_enclosing_pairs: bool = _p(
        True, None, None, "reject a pair that encloses another good near-parallel line (the "
        "pair would be a border and a shadow edge around the other border)")
    colour_fallback: bool = _p(
        True, None, None, "colour images: when the grey search finds no pair, search again "
        "(same tests) on the colour-opponent channel (see colour_weights); a brown-orange pipe "
        "on a grey, textured floor has a weak, sign-changing grey step but a strong colour step")
    colour_weights: tuple[float, float, float] = _p(
        (-1.0, -1.0, 2.0), -4.0, 4.0, "colour-opponent channel = w_B B + w_G G + w_R R, "
        "shifted so that its image mean is 128 DN, saturated to [0, 255] (default: twice red "
        "minus the mean of blue and green)")
    colour_blur_sigma: float = _p(
        0.0, 0.0, 5.0, "Gaussian blur of the colour-opponent channel [px] (colour is noisier "
        "than grey and, after JPEG, has half the resolution; 0 = off)")
    colour_polarity: int = _p(
        1, -1, 1, "colour channel: +1 = a pair is accepted only if the pipe is brighter in the "
        "colour-opponent channel than the floor on both sides (a red-brown pipe is redder than "
        "the floor), −1 = darker, 0 = either")
    colour_interior_ratio: float = _p(
        0.8, 0.0, 2.0, "colour channel: the pipe's centre line must differ from the floor "
        "(far_window_px outside each border, median along the borders) by at least this "
        "fraction of that border's step, with the colour_polarity sign (a band between two "
        "edges of different tile grout lines is not a coloured pipe)")
    grey_step_consistency: float = _p(
        0.5, 0.0, 1.0, "grey channel: min |median(step)| / median(|step|) of both borders of a "
        "pair (1 = the step keeps its sign all along the border; an edge chained from unrelated "
        "stones flips it at random; 0 = off)")
    colour_step_consistency: float = _p(
        0.8, 0.0, 2.0, "colour images: a grey pair that fails grey_step_consistency is still "
        "accepted when, in the colour-opponent channel (colour_weights), both borders' steps "
        "across the grey-refined lines keep their sign with the pipe on the colour_polarity "
        "side (min median(polarity × step towards the pipe) / median(|step|) over 16 stations "
        "of each border, and median |step| ≥ min_step_contrast): a brown pipe on gravel is "
        "between the bright and the dark stones in grey, so its grey step flips along the "
        "border, but it is redder than every stone (> 1 = off)")
    band_check_confidence: float = _p(
        0.8, 0.0, 1.0, "the band-profile tests (band_*) check pairs of at most this "
        "confidence (1 = every pair): a confident pair of long, well-supported borders is "
        "taken as is (large growth patches along a close pipe upset its median profile)")
    band_min_salience: float = _p(
        0.5, 0.0, 5.0, "min salience of a pair's weaker border in the band's projection "
        "profile: its step over the strongest step inside the band (0 = off)")
    band_max_overshoot: float = _p(
        2.0, 0.0, 10.0, "max overshoot of a border in the band profile: its excursion beyond "
        "its side levels within the near side-window distance, over its step (10 = off)")
    band_max_roughness: float = _p(
        1.0, 0.0, 10.0, "max roughness of the band profile inside a pair: max |P − running "
        "median| over the weaker border's step (10 = off)")
    band_step_px: float = _p(
        4.0, 1.0, 40.0, "half-width of the step filter on the band profile [px at 640 px image "
        "width; scaled with the image width]")
    band_max_overshoot_confident: float = _p(
        2.0, 0.0, 10.0, "band_max_overshoot for the pairs of a full search above "
        "band_check_confidence whose two borders are both at least "
        "band_overshoot_min_sharpness sharp: two sides of "
        "different tile grout lines around one tile make a confident pair (10 = off)")
    band_overshoot_min_sharpness: float = _p(
        0.75, 0.0, 10.0, "see band_max_overshoot_confident [1/px]: the sides of thin lines "
        "are sharp (about 1), the dark rim of a close lit pipe is a softer step (about 0.5), "
        "which the band profile also shows as an overshoot")
    pair_min_sharpness: float = _p(
        0.15, 0.0, 10.0, "min sharpness [1/px] of the softer border of a pair (stricter than "
        "min_sharpness for single lines): a pipe border paired with the soft edge of its own "
        "shadow on the floor, or with a soft shading edge, has one border near min_sharpness; "
        "a pipe's two silhouette edges are both blurred steps (about 0.3-0.6)")
    thin_partner_sharpness: float = _p(
        0.85, 0.0, 10.0, "a pair is rejected when its weaker border (smaller step) is at least "
        "this sharp [1/px], like the side of a thin line, and has less than "
        "thin_partner_step_ratio of the other border's step: a pipe border paired with a tile "
        "grout line (10 = off)")
    thin_partner_step_ratio: float = _p(
        0.4, 0.0, 1.0, "see thin_partner_sharpness: max step ratio weaker / stronger border")
    band_min_outer_salience: float = _p(
        1.0, 0.0, 10.0, "band test (pairs up to band_check_confidence): min step of each "
        "border in the band profile over the strongest step outside it within "
        "band_outer_reach_px (a border paired with a growth-patch or shading edge inside the "
        "pipe has the pipe's other border just outside; 0 = off)")
    band_outer_reach_px: float = _p(
        40.0, 0.0, 400.0, "see band_min_outer_salience: how far outside each border [px, "
        "scaled; also at most 0.6 of the pair's width, the extent of the band profile]")
    band_texture_window_px: float = _p(
        8.0, 1.0, 60.0, "length of the grey opening/closing that measures narrow ridges and "
        "valleys (tile grout, lines of stones) on the band profile [px, scaled]")
    band_max_inside_texture: float = _p(
        1.0, 0.0, 100.0, "texture continuation test of every pair of a full search (not "
        "gated by band_check_confidence; a tracked pair is checked only below it): a pair is "
        "rejected when the band profile's largest narrow "
        "ridge or valley strictly inside the band exceeds this fraction of the stronger "
        "border's step AND the floor outside has ridges or valleys of at least "
        "band_texture_continuity of that size (the floor's pattern continues through the band: "
        "two grout lines, not a pipe; 100 = off)")
    band_texture_continuity: float = _p(
        0.6, 0.0, 10.0, "see band_max_inside_texture: min (largest narrow ridge or valley "
        "outside the band) / (largest inside) of a band that the floor's texture runs through")
    polarity_bonus: float = _p(0.15, 0.0, 1.0, "score bonus when the pipe is brighter/darker "
                               "than both sides")
    partner_votes_ratio: float = _p(
        0.5, 0.05, 1.0, "one good border alone: Hough again within max_pair_angle_deg of it "
        "with this fraction of the vote threshold, to find the other border")
    min_confidence: float = _p(0.5, 0.0, 1.0, "below this: no pipeline")
    strip_polish: bool = _p(
        True, None, None, "the two borders of a full-search pair are re-located on strip "
        "projections along them (rotated within ±strip_polish_angle_deg, shifted within "
        "±strip_polish_shift_px) and measured again; a border is replaced when that "
        "measurement passes the per-line tests with a larger support (a Hough line refined "
        "into a line that leaves the border along part of its length)")
    strip_polish_angle_deg: float = _p(
        1.5, 0.25, 10.0, "see strip_polish: rotation range [deg] (steps of "
        "proj_refine_angle_deg about the chord's midpoint)")
    strip_polish_shift_px: float = _p(
        4.0, 1.0, 40.0, "see strip_polish: shift range [px, scaled]")
    # -- projection search (fallback when the Canny/Hough searches find no pair)
    projection_search: bool = _p(
        True, None, None, "colour images: when the Canny/Hough searches (grey, then colour) "
        "find no pair, search pairs of opposite steps in projections (Radon-like sums along "
        "lines) of the proj_weights channel on a coarse pyramid level: a faint, thin pipe "
        "on a textured floor in turbid water gives no Canny edge chain")
    proj_weights: tuple[float, float, float] = _p(
        (-1.0, 0.0, 0.0), -4.0, 4.0, "channel of the projection search, w_B B + w_G G + w_R R "
        "(as colour_weights; its tests use colour_polarity): default minus blue, in which a "
        "brown pipe on grey gravel under blue-green water light differs most and which, "
        "unlike the colour-opponent channel, keeps JPEG's full-resolution luma detail (benchmark "
        "at 640×480, interior ratio 0.8: 18 more correct than without the projection search, "
        "the colour-opponent channel 11; neither more wrong)")
    proj_min_image_width: int = _p(
        480, 0, 8192, "the projection search runs on images at least this wide [px]: at "
        "320×240 its borders were located only to 2–5 px often, and it added wrong "
        "detections there (benchmark, seed 1: 52 more correct, 6 more wrong; 0 = on)")
    proj_width_px: int = _p(
        160, 40, 1280, "the projections are taken on the first pyramid level at most 1.5 "
        "times this wide [px]")
    proj_angle_step_deg: float = _p(1.5, 0.25, 10.0, "angle step of the projections [deg]")
    proj_min_line_fraction: float = _p(
        0.4, 0.05, 1.0, "projection lines shorter (inside the image) than this fraction of "
        "the level's smaller side are not used")
    proj_border_px: int = _p(
        4, 0, 20, "rows and columns next to the level's border that are not projected (image "
        "border effects) [px of the level]")
    proj_step_px: int = _p(
        2, 1, 10, "half-width of the step filter on a projection profile [px of the level]")
    proj_min_snr: float = _p(
        5.0, 0.0, 100.0, "min step of a candidate pair's weaker border in its projection "
        "profile over the robust spread (1.48 MAD) of the steps of all projections "
        "(benchmark at 640×480: 4 gave 2 false and 2 more wrong detections, 4.5–6 none)")
    proj_max_candidates: int = _p(3, 1, 20, "candidate pairs of the projection search refined")
    proj_interior_ratio: float = _p(
        0.2, 0.0, 2.0, "colour_interior_ratio of a projection pair: in the minus-blue channel "
        "a far pipe's lit centre is nearer the floor's level than its dark rims, whose step "
        "the borders measure (0.8 rejected 25 of the benchmark's correct far pipes at "
        "640×480; 0.2 no more wrong)")
    proj_refine_angle_deg: float = _p(
        0.25, 0.05, 2.0, "strip refinement of each candidate border: projections of a strip "
        "along it at full resolution, rotated in steps of this [deg] within "
        "±proj_angle_step_deg")
    proj_refine_step_px: float = _p(
        3.0, 1.0, 20.0, "half-width of the step filter of the strip projection [px, scaled]")
    proj_stations: int = _p(
        12, 4, 100, "then the per-line measurement and tests: this many profiles across the "
        "line, each averaged along its share of the line (faint borders on texture)")
    proj_measure_search_px: float = _p(
        1.5, 0.25, 10.0, "edge search half-width of that measurement [px, scaled]")
    proj_smooth_px: int = _p(
        2, 0, 10, "that measurement locates an edge on the gradient averaged over 2 × this "
        "+ 1 px across the line [px, scaled] (soft, noisy borders)")
    proj_edge_min_gradient: float = _p(
        1.0, 0.0, 255.0, "edge_min_gradient of that measurement [DN/px] (the smoothed "
        "gradient of a soft border)")
    proj_inlier_tol_px: float = _p(
        2.0, 0.1, 10.0, "inlier_tol_px of that measurement [px, scaled; not below "
        "inlier_tol_px] (the edge points of a soft border scatter more)")
    proj_interior_across: bool = _p(
        True, None, None, "the interior test of a projection pair (proj_interior_ratio) takes "
        "the band at 1/4, 1/2 and 3/4 of its width, not only its centre line: in the minus-blue "
        "channel a far pipe's lit centre line is near the floor's level and growth patches "
        "along it hide the pipe there (benchmark at 640×480, seed 1: 1 more correct far pipe, "
        "nothing else changed)")
    proj_max_outer_return: float = _p(
        0.5, 0.0, 10.0, "a projection pair is rejected when, in the window beyond either border's "
        "outer side window (side_window_px, as wide), the band profile returns more than this "
        "fraction of the way from the level outside the border to the band's level inside it "
        "(0.5: nearer the band's level): outside a pipe lies the floor, while a border paired "
        "with the edge of a growth patch inside a pipe partly in view has the pipe again beyond "
        "the patch (10 = off)")
    proj_keep_strip_line: bool = _p(
        True, None, None, "a projection border is also measured on the strip-refined line "
        "itself (no refit), and that measurement is taken when it passes the per-line tests "
        "with a larger support (the refit on proj_stations profiles of a faint border drifts "
        "by 2-4 px; benchmark at 640×480, seed 1: 2 more correct far pipes, offset p95 0.78 → "
        "0.69 px, no more wrong)")
    # -- tracking
    tracking: bool = _p(True, None, None, "search around the previous borders first")
    track_roi_px: float = _p(24.0, 2.0, 200.0, "half-width of the band around a predicted border")
    track_direct: bool = _p(
        True, None, None, "tracking: first re-measure the predicted borders directly on the "
        "image (no Canny/Hough); the band Hough runs only when that fails")
    track_search_px: float = _p(10.0, 1.0, 100.0, "edge search half-width of the direct "
                                "re-measurement around a predicted border [px]")
    track_angle_deg: float = _p(6.0, 0.5, 90.0, "Hough angle window around a predicted border")
    track_width_tolerance: float = _p(0.3, 0.0, 2.0, "max relative change of the width")
    track_max_misses: int = _p(3, 0, 100, "frames without detection before the track is dropped")

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            lo, hi = f.metadata["range"]
            v = getattr(self, f.name)
            if lo is None:
                if not isinstance(v, (bool, np.bool_)):
                    raise ValueError(f"{f.name} must be a bool, got {v!r}")
                continue
            vals = v if isinstance(v, tuple) else (v,)
            for x in vals:
                if not (isinstance(x, (int, float, np.integer, np.floating)) and math.isfinite(x)
                        and lo <= x <= hi):
                    raise ValueError(f"{f.name} = {v!r} outside [{lo}, {hi}]")
            if isinstance(f.default, int) and not isinstance(f.default, bool):
                if int(v) != v:
                    raise ValueError(f"{f.name} must be an integer, got {v!r}")
                object.__setattr__(self, f.name, int(v))
        if self.side_window_px[0] >= self.side_window_px[1]:
            raise ValueError("side_window_px must be (near, far) with near < far")
        if self.min_width_px >= self.max_width_px:
            raise ValueError("min_width_px must be < max_width_px")
        if self.min_mean_intensity >= self.max_mean_intensity:
            raise ValueError("min_mean_intensity must be < max_mean_intensity")

    @classmethod
    def field_ranges(cls) -> dict[str, tuple[float | None, float | None, str]]:
        """``name → (min, max, description)`` (``None`` bounds for booleans)."""
        return {
            f.name: (f.metadata["range"][0], f.metadata["range"][1], f.metadata["doc"])
            for f in dataclasses.fields(cls)
        }

    @classmethod
    def from_params(cls, mapping: Mapping[str, Any], strict: bool = True) -> DetectorParams:
        """Build from a ``name → value`` mapping (e.g. ROS parameters); missing names default.

        Unknown names raise ``ValueError`` when ``strict`` (catches typos), else are ignored.
        Lists are converted to tuples.
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(mapping) - names
        if unknown and strict:
            raise ValueError(f"unknown detector parameters: {sorted(unknown)}")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in mapping.items() if k in names}
        return cls(**kw)

    def as_params(self) -> dict[str, Any]:
        """``name → value`` (tuples as lists), the inverse of :meth:`from_params`."""
        return {
            f.name: (list(getattr(self, f.name)) if isinstance(getattr(self, f.name), tuple)
                     else getattr(self, f.name))
            for f in dataclasses.fields(self)
        }


@dataclass(frozen=True)
class Detection:
    """Result of one image.

    Attributes:
        borders: (2, 2, 3) two points per border, normalized undistorted optical ``(x, y, 1)``;
            ``None`` when no pipeline was detected.
        confidence: in [0, 1] (0 when nothing detected).
        borders_px: (2, 2, 2) the same points in (distorted) image pixels, or ``None``.
        status: ``"detected"``, ``"tracked"`` (found in the tracking window), ``"single_border"``,
            ``"no_pipe"``.
        single_border: (2, 3) the one good border when ``status == "single_border"``.
        lines_px: (2, 3) the border lines ``(a, b, c)`` in undistorted pixels, or ``None``.
        n_candidates: Hough candidates examined (diagnostics).
    """

    borders: NDArray[np.float64] | None
    confidence: float
    borders_px: NDArray[np.float64] | None
    status: str
    single_border: NDArray[np.float64] | None = None
    lines_px: NDArray[np.float64] | None = None
    n_candidates: int = 0


@dataclass(frozen=True)
class _Measured:
    """A refined candidate line with its test values (internal)."""

    line: Line
    support: float
    step: float  # median of mean(+n side) − mean(−n side) [DN]
    abs_step: float  # median of |…| [DN]
    step_fraction: float
    sharpness: float
    grad: float  # median peak |gradient| [DN/px]
    ends: NDArray[np.float64]  # (2, 2) extreme inlier points, undistorted px
    ok: bool


@dataclass(frozen=True)
class _Track:
    lines: NDArray[np.float64]  # (2, 3) last detected borders
    width: float
    misses: int = 0
    predicted: NDArray[np.float64] | None = None  # (2, 3) constant-velocity prediction
    channel: str = "grey"  # image channel the borders were found on ("grey" | "colour")


def _predict(prev: NDArray[np.float64], cur: NDArray[np.float64], cu: float, cv: float
             ) -> NDArray[np.float64]:
    """Constant-velocity extrapolation of two borders in (normal angle, distance to ``(cu, cv)``).

    Each current border is matched to the previous border with the closer distance at the
    image centre (after orienting both normals alike).
    """
    out = np.empty_like(cur)
    ctr = np.array([cu, cv])
    for i in range(2):
        c = cur[i]
        d_c = float(c[:2] @ ctr + c[2])
        best = None
        for k in range(2):
            q = prev[k] if float(prev[k, :2] @ c[:2]) >= 0 else -prev[k]
            d_q = float(q[:2] @ ctr + q[2])
            if best is None or abs(d_q - d_c) < abs(best[1] - d_c):
                best = (q, d_q)
        assert best is not None
        q, d_q = best
        a_c, a_q = math.atan2(c[1], c[0]), math.atan2(q[1], q[0])
        da = (a_c - a_q + math.pi) % (2 * math.pi) - math.pi
        a = a_c + da
        n = np.array([math.cos(a), math.sin(a)])
        out[i] = np.array([n[0], n[1], (2 * d_c - d_q) - float(n @ ctr)])
    return out


def _normalize_line(l: NDArray[np.float64]) -> Line:
    n = math.hypot(l[0], l[1])
    return np.asarray(l, dtype=float) / n


def _line_angle(l: Line) -> float:
    """Direction angle of the line in [0, π)."""
    return math.atan2(l[0], -l[1]) % math.pi


@functools.lru_cache(maxsize=8)
def _radon_geometry(
    H: int, W: int, step_deg: float, border: int, min_fraction: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Geometry of the projections of an ``H × W`` image (see :meth:`LineDetector._radon`).

    Returns ``(phis (A,), mats (A, 2, 3), counts (A, D))``: the angles, the ``warpAffine``
    matrices and the lengths of the lines inside the image (without ``border`` px along its
    edges; 0 for lines shorter than ``min_fraction`` of the smaller side), read-only.
    """
    D = math.ceil(math.hypot(H, W)) + 2
    cx, cy, dc = (W - 1) / 2.0, (H - 1) / 2.0, (D - 1) / 2.0
    phis = np.radians(np.arange(0.0, 180.0, step_deg))
    ones = np.zeros((H, W), np.float32)
    ones[border:H - border, border:W - border] = 1.0
    mats = np.empty((len(phis), 2, 3))
    counts = np.zeros((len(phis), D))
    for i, ph in enumerate(phis):
        co, si = math.cos(ph), math.sin(ph)
        mats[i] = [[co, si, dc - co * cx - si * cy], [-si, co, dc + si * cx - co * cy]]
        r = cv2.warpAffine(ones, mats[i], (D, D), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        n = cv2.reduce(r, 0, cv2.REDUCE_SUM, dtype=cv2.CV_32F)[0]
        counts[i] = np.where(n >= min_fraction * min(H, W), n, 0.0)
    for a in (phis, mats, counts):
        a.flags.writeable = False
    return phis, mats, counts


class LineDetector:
    """Stateful border detector (see the module docstring). ``detect(image) -> Detection``."""

    def __init__(self, params: DetectorParams | None = None, camera: CameraModel | None = None):
        self.params = params if params is not None else DetectorParams()
        self.camera = camera if camera is not None else CameraModel.default()
        self._track: _Track | None = None
        self._colour_src: NDArray[np.uint8] | None = None
        self._colour_f: NDArray[np.float32] | None = None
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
        gray = self._check(image)
        p = self.params
        self._grey_small = self._small
        colour = (image[:, :, :3] if p.colour_fallback and image.ndim == 3
                  and image.shape[2] in (3, 4) else None)
        self._colour_src = colour  # for _colour_steps_consistent (computed when needed)
        self._colour_f = None
        det: Detection | None = None
        channel = "grey"
        if p.tracking and self._track is not None:
            channel = self._track.channel if colour is not None else "grey"
            work = gray if channel == "grey" else self._use_colour(colour)
            self._use(work, channel)
            det = self._detect_tracked(work)
            if det is not None:
                self._count("tracked")
        if det is None:
            channel = "grey"
            self._use(gray, channel)
            det = self._detect_full(gray)
            if det.borders is None and colour is not None:
                work = self._use_colour(colour)
                self._use(work, "colour")
                det_c = self._detect_full(work)
                if det_c.borders is not None:
                    det, channel = det_c, "colour"
                    self._count("colour")
            if (det.borders is None and p.projection_search and colour is not None
                    and self.camera.width >= p.proj_min_image_width):
                self._use(self._use_colour(colour, p.proj_weights), "colour")
                det_p = self._detect_projection()
                if det_p is not None:
                    det, channel = det_p, "colour"
                    self._count("projection")
        if det.borders is not None and det.lines_px is not None:
            w = self._pair_width(det.lines_px[0], det.lines_px[1])
            pred = None
            if self._track is not None and self._track.misses == 0:
                cam = self.camera
                pred = _predict(self._track.lines, det.lines_px, (cam.width - 1) / 2.0,
                                (cam.height - 1) / 2.0)
            self._track = _Track(lines=det.lines_px.copy(), width=w, predicted=pred,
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
        """The channel ``w_B B + w_G G + w_R R`` shifted to mean 128 (uint8, saturated).

        ``weights`` default to ``colour_weights`` (the colour-opponent channel).
        """
        w = self.params.colour_weights if weights is None else weights
        mean = cv2.mean(colour)
        off = 128.0 - sum(w[i] * mean[i] for i in range(3))  # image mean → 128 (no clipping)
        m = np.array([[w[0], w[1], w[2], off]], dtype=np.float32)
        out = cv2.transform(np.ascontiguousarray(colour), m)
        s = self.params.colour_blur_sigma
        return cv2.GaussianBlur(out, (0, 0), s) if s > 0 else out

    def _use(self, work: NDArray[np.uint8], channel: str) -> None:
        """Make ``work`` the image that edges and profiles are computed on."""
        self._gray_f = work.astype(np.float32)  # profiles are sampled from this
        self._small = self._grey_small if channel == "grey" else cv2.pyrDown(work)
        self._polarity = 0 if channel == "grey" else self.params.colour_polarity

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def _check(self, image: Any) -> NDArray[np.uint8]:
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
            small = cv2.pyrDown(gray)
            self._small = small  # reused as the first pyramid level
            s2 = float(cv2.meanStdDev(small)[1][0, 0])
            if (s2 * s2) / (s * s) < p.min_structure_ratio:
                reason = "noise"
        if reason is not None:
            self.reset()
            self._count("unusable_" + reason)
            raise UnusableImageError(
                f"unusable image ({reason}: mean {m:.1f}, std {s:.1f})", reason)
        return gray

    # ------------------------------------------------------------------ edges / Hough
    def _edge_map(self, gray: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], int]:
        """Canny edges on the pyramid level; also keeps the gradient angle for the Hough bins."""
        p = self.params
        levels = p.pyramid_levels
        img = gray
        for k in range(levels):
            img = self._small if k == 0 else cv2.pyrDown(img)
        if levels == 0:
            img = cv2.GaussianBlur(img, (5, 5), 1.0)
        if p.local_contrast_window > 0:
            k = (p.local_contrast_window, p.local_contrast_window)
            mean = cv2.boxFilter(img, cv2.CV_32F, k) + 8.0
            img = cv2.convertScaleAbs(cv2.divide(img.astype(np.float32), mean), alpha=100.0)
        dx = cv2.Sobel(img, cv2.CV_16S, 1, 0, ksize=3)
        dy = cv2.Sobel(img, cv2.CV_16S, 0, 1, ksize=3)
        if p.canny_auto:
            mag = np.abs(dx[::3, ::3]).astype(np.float32) + np.abs(dy[::3, ::3])
            hi = float(np.percentile(mag, p.canny_high_percentile))
            hi = max(hi, p.canny_high_min)
        else:
            hi = p.canny_high
        edges = cv2.Canny(dx, dy, p.canny_low_ratio * hi, hi, L2gradient=False)
        self._dxdy = (dx, dy)  # for the gradient angles of the Hough bins
        return edges, levels

    def _hough(
        self, edges: NDArray[np.uint8], level: int,
        theta_range: tuple[float, float] | None = None, votes: int | None = None,
    ) -> NDArray[np.float64]:
        """Hough lines ``(N, 4)``: full-res distorted-pixel ``(a, b, c, votes)``, by votes."""
        p = self.params
        if votes is None:
            votes = max(3, int(p.hough_min_votes_fraction * min(edges.shape)))
        res = self._hough_binned(edges, votes, theta_range)
        if len(res) == 0:
            return np.zeros((0, 4))
        res = res[np.argsort(-res[:, 2], kind="stable")][: 4 * p.max_candidates]
        sc = 2.0**level
        off = (sc - 1.0) / 2.0
        rho, th = res[:, 0], res[:, 1]
        a, b = np.cos(th), np.sin(th)
        # level coords x_l = (u - off)/sc: a x_l + b y_l = rho  ->  a u + b v - (sc rho + off(a+b))
        c = -(sc * rho + off * (a + b))
        lines = np.column_stack([a, b, c, res[:, 2]])
        # non-maximum suppression (greedy by votes) in (angle, signed distance to the centre)
        cu, cv_ = (self.camera.width - 1) / 2.0, (self.camera.height - 1) / 2.0
        ang = np.mod(np.arctan2(lines[:, 0], -lines[:, 1]), math.pi)
        # orient every normal to the lower half-plane so that the distances are comparable
        flip = (lines[:, 1] < 0) | ((lines[:, 1] == 0) & (lines[:, 0] < 0))
        dist = np.where(flip, -1.0, 1.0) * (lines[:, 0] * cu + lines[:, 1] * cv_ + lines[:, 2])
        da = np.abs(ang[:, None] - ang[None, :])
        wrap = da > 0.5 * math.pi
        da = np.where(wrap, math.pi - da, da)
        dd = np.abs(np.where(wrap, -dist[None, :], dist[None, :]) - dist[:, None])
        close = ((da <= math.radians(p.nms_angle_deg))
                 & (dd <= p.nms_distance_px * self._px_scale)).tolist()
        kept: list[int] = []
        for i in range(len(lines)):
            row = close[i]
            if any(row[j] for j in kept):
                continue
            kept.append(i)
            if len(kept) >= p.max_candidates:
                break
        return lines[kept]

    def _hough_binned(
        self, edges: NDArray[np.uint8], votes: int, theta_range: tuple[float, float] | None
    ) -> NDArray[np.float64]:
        """``cv2.HoughLinesWithAccumulator`` per gradient-orientation bin → ``(N, 3)``.

        The Hough normal angle θ of a line equals the gradient direction (mod π) of its edge
        pixels; an edge pixel with gradient angle φ only votes in the bin(s) whose θ range,
        widened by ``hough_bin_margin_deg``, contains φ. Texture edges, whose directions are
        spread, no longer pile up votes on spurious lines, and each pixel casts fewer votes.
        """
        p = self.params
        res_th = math.radians(p.hough_theta_deg)
        lo_all, hi_all = (0.0, math.pi) if theta_range is None else theta_range
        nb = p.hough_orientation_bins if theta_range is None else 1
        out = []
        if nb == 1:
            r = cv2.HoughLinesWithAccumulator(edges, p.hough_rho_px, res_th, votes,
                                              min_theta=lo_all, max_theta=hi_all)
            return np.zeros((0, 3)) if r is None else r.reshape(-1, 3).astype(float)
        margin = math.radians(p.hough_bin_margin_deg)
        ys, xs = np.nonzero(edges)
        dx, dy = self._dxdy
        ph = np.mod(np.arctan2(dy[ys, xs].astype(np.float32), dx[ys, xs].astype(np.float32)),
                    math.pi)  # gradient direction mod π
        width = math.pi / nb
        b_lo = np.floor(np.mod(ph - margin, math.pi) / width).astype(np.int32) % nb
        b_hi = np.floor(np.mod(ph + margin, math.pi) / width).astype(np.int32) % nb
        e = np.empty_like(edges)
        for k in range(nb):
            sel = (b_lo == k) | (b_hi == k)
            if int(np.count_nonzero(sel)) < votes:
                continue
            e.fill(0)
            e[ys[sel], xs[sel]] = 255
            r = cv2.HoughLinesWithAccumulator(e, p.hough_rho_px, res_th, votes,
                                              min_theta=k * width, max_theta=(k + 1) * width)
            if r is not None and len(r):
                r = r.reshape(-1, 3).astype(float)
                out.append(r[np.argsort(-r[:, 2], kind="stable")[: p.hough_lines_per_bin]])
        return np.concatenate(out) if out else np.zeros((0, 3))

    def _undistort_line(self, l: NDArray[np.float64]) -> Line:
        """Hough line in distorted pixels → line in undistorted pixels (through 2 far points)."""
        ln = _normalize_line(l[:3])
        if not self._distorted:
            return ln
        seg = self._chord(ln, margin=0.0)
        if seg is None:
            return ln
        cam = self.camera
        n = cam.normalize(seg)
        pu = np.column_stack([cam.fx * n[:, 0] + cam.cx, cam.fy * n[:, 1] + cam.cy])
        return self._line_through(pu[0], pu[1])

    @staticmethod
    def _line_through(p0: NDArray[np.float64], p1: NDArray[np.float64]) -> Line:
        d = p1 - p0
        n = np.array([-d[1], d[0]])
        n /= max(float(np.hypot(*n)), 1e-12)
        return np.array([n[0], n[1], -float(n @ p0)])

    def _chord(self, l: Line, margin: float) -> NDArray[np.float64] | None:
        """The part ``(2, 2)`` of line ``l`` inside the image shrunk by ``margin`` pixels."""
        cam = self.camera
        a, b, c = l
        p0 = -c * np.array([a, b])
        w = np.array([-b, a])
        lo, hi = -np.inf, np.inf
        for q0, dq, bmin, bmax in (
            (p0[0], w[0], margin, cam.width - 1 - margin),
            (p0[1], w[1], margin, cam.height - 1 - margin),
        ):
            if abs(dq) < 1e-12:
                if not bmin <= q0 <= bmax:
                    return None
                continue
            t1, t2 = (bmin - q0) / dq, (bmax - q0) / dq
            lo, hi = max(lo, min(t1, t2)), min(hi, max(t1, t2))
        if not hi > lo:
            return None
        return np.array([p0 + lo * w, p0 + hi * w])

    # ------------------------------------------------------------------ refinement
    def _to_image_px(self, pu: NDArray[np.float64]) -> NDArray[np.float64]:
        """Undistorted pixels ``(..., 2)`` → distorted image pixels."""
        if not self._distorted:
            return pu
        cam = self.camera
        sh = pu.shape
        q = pu.reshape(-1, 2)
        xy = np.column_stack([(q[:, 0] - cam.cx) / cam.fx, (q[:, 1] - cam.cy) / cam.fy])
        return cam.project_normalized(xy).reshape(sh)

    def _side_windows(self) -> tuple[float, float]:
        """Side windows ``(near, far)`` [px] at this image size.

        ``near = max(s·n, side_window_min_px)``, ``far = near + s·(f − n)`` with
        ``side_window_px = (n, f)`` and ``s`` the pixel scale: the windows shrink with the
        image, but not closer to the edge than its own blur (a thin line's darkness there
        would count as a step).
        """
        p = self.params
        n, f = p.side_window_px
        sc = self._px_scale
        near = max(n * sc, min(p.side_window_min_px, n))
        return near, near + (f - n) * sc

    def _measure_batch(
        self, lines: list[Line] | NDArray[np.float64], n_st: int, half: float, n_iter: int,
        along: tuple[float, ...], far_step: bool = False, smooth: int = 0,
        min_gradient: float | None = None, inlier_tol: float | None = None,
        fine: bool = False, refit: bool = True,
    ) -> dict[str, NDArray[np.float64]] | None:
        """Refine many lines at once on the full-resolution grey image (vectorised).

        For each line: ``n_st`` stations on its chord, an intensity profile across it at each
        (offsets ``−reach … reach`` px, each sample the mean of samples ``along`` the line, one
        ``cv2.remap`` for everything), the gradient maximum within ``±half`` px (either sign
        when ``polarity_free``) with a parabolic sub-pixel fit, then ``n_iter`` Tukey-weighted
        total-least-squares refits (scale ``3 × inlier_tol_px``, the first weights from the
        offsets to the input line), and the test values on the inliers. ``smooth > 0``: the
        edge is located on the gradient averaged over ``2 smooth + 1`` offsets (soft, noisy
        borders of the projection search; the sharpness still uses the unsmoothed gradient).
        ``fine`` (:meth:`_polish`): on an image narrower than ``pixel_scale_width`` the profiles
        are sampled (bicubic) every ``q = width / pixel_scale_width`` px, and ``half``, the
        inlier tolerance, the near-edge window of the peak gradient and the gradient itself
        are in px at ``pixel_scale_width`` (distances × ``q``, gradient per ``q`` px).
        """
        p = self.params
        sc = self._px_scale
        near, far = self._side_windows()
        q = min(1.0, sc) if fine else 1.0  # profile sample spacing [px]
        half = half * q
        reach = half + max(far, p.far_window_px[1] * sc if far_step else 0.0) + 2.0
        L0, S = [], []
        for ln in lines:
            seg = self._chord(np.asarray(ln, dtype=float), margin=reach + 1.0)
            if seg is None or float(np.hypot(*(seg[1] - seg[0]))) < p.min_border_length_px:
                continue
            L0.append(ln)
            S.append(seg)
        if not L0:
            return None
        L = np.array(L0, dtype=float)
        Sg = np.array(S)
        N, K = L.shape[0], n_st
        t = (np.arange(K) + 0.5) / K
        st = Sg[:, None, 0, :] + t[None, :, None] * (Sg[:, None, 1, :] - Sg[:, None, 0, :])
        offs = np.arange(-math.ceil(reach / q), math.ceil(reach / q) + 1, dtype=float) * q
        T = offs.size
        al = np.asarray(along, dtype=float)
        A = al.size
        w_dir = np.stack([-L[:, 1], L[:, 0]], axis=1)
        P = (st[:, :, None, None, :] + offs[None, None, :, None, None] * L[:, None, None, None, :2]
             + al[None, None, None, :, None] * w_dir[:, None, None, None, :])
        Pi = self._to_image_px(P).astype(np.float32).reshape(N * K, T * A, 2)
        interp = cv2.INTER_CUBIC if q < 1.0 else cv2.INTER_LINEAR
        prof = cv2.remap(self._gray_f, Pi, None, interp,
                         borderMode=cv2.BORDER_REPLICATE).reshape(N, K, T, A).mean(axis=3)
        g = np.zeros_like(prof)
        g[:, :, 1:-1] = 0.5 * (prof[:, :, 2:] - prof[:, :, :-2])
        win = np.abs(offs) <= half
        gl = g
        if smooth > 0:
            gl = cv2.blur(g.reshape(N * K, T).astype(np.float32), (2 * smooth + 1, 1),
                          borderType=cv2.BORDER_REPLICATE).reshape(N, K, T).astype(float)
        if p.polarity_free:
            gw = np.where(win[None, None, :], np.abs(gl), -np.inf)
        else:
            pol = np.where(np.sum(gl[:, :, win], axis=(1, 2)) >= 0, 1.0, -1.0)
            gw = np.where(win[None, None, :], pol[:, None, None] * gl, -np.inf)
        km = np.clip(np.argmax(gw, axis=2), 1, T - 2)
        g1 = np.take_along_axis(gw, km[:, :, None], axis=2)[:, :, 0]
        g0 = np.take_along_axis(gw, km[:, :, None] - 1, axis=2)[:, :, 0]
        g2 = np.take_along_axis(gw, km[:, :, None] + 1, axis=2)[:, :, 0]
        g0 = np.where(np.isfinite(g0), g0, g1)
        g2 = np.where(np.isfinite(g2), g2, g1)
        den = g0 - 2.0 * g1 + g2
        safe = np.where(den < -1e-9, den, -1.0)
        dlt = np.clip(np.where(den < -1e-9, 0.5 * (g0 - g2) / safe, 0.0), -0.5, 0.5)
        e_off = offs[km] + dlt * q
        valid = g1 >= (p.edge_min_gradient if min_gradient is None else min_gradient)
        pts = st + e_off[:, :, None] * L[:, None, :2]
        tol = (p.inlier_tol_px if inlier_tol is None else inlier_tol) * q
        c_t = max(3.0 * tol, q)
        r = e_off
        nrm, c = L[:, :2], L[:, 2]
        for _ in range(max(1, n_iter) if refit else 0):
            u = np.clip(r / c_t, -1.0, 1.0)
            w = np.where(valid & (np.abs(r) < c_t), (1.0 - u * u) ** 2, 0.0)
            nrm, c = self._tls_batch(pts, w, L)
            r = np.sum(pts * nrm[:, None, :], axis=2) + c[:, None]
        inl = valid & (np.abs(r) <= tol)
        n_in = inl.sum(axis=1)
        # the refined edge crosses each profile at offset ≈ e_off − r (along the old normal)
        e_ref = e_off - r * np.sum(nrm * L[:, :2], axis=1)[:, None]
        rel = offs[None, None, :] - e_ref[:, :, None]
        mp = (rel >= near) & (rel <= far)
        mm = (rel <= -near) & (rel >= -far)
        side_p = (prof * mp).sum(axis=2) / np.maximum(mp.sum(axis=2), 1)
        side_m = (prof * mm).sum(axis=2) / np.maximum(mm.sum(axis=2), 1)
        stepk = side_p - side_m
        band = np.abs(rel) <= far
        rng_k = np.maximum(np.where(band, prof, -np.inf).max(axis=2)
                           - np.where(band, prof, np.inf).min(axis=2), 1e-6)
        near_edge = np.abs(rel) <= 1.5 * q
        peak = np.where(near_edge, np.abs(g), 0.0).max(axis=2)

        lo_i = np.maximum(n_in - 1, 0) // 2
        hi_i = np.maximum(n_in, 1) // 2
        rows_n = np.arange(N)

        def med(x: NDArray[np.float64]) -> NDArray[np.float64]:
            """Median over each line's inliers (nan without inliers)."""
            y = np.sort(np.where(inl, x, np.inf), axis=1)
            out = 0.5 * (y[rows_n, lo_i] + y[rows_n, hi_i])
            return np.where(n_in > 0, out, np.nan)

        step = med(stepk)
        abs_step = med(np.abs(stepk))
        if far_step:
            f0, f1 = p.far_window_px[0] * sc, p.far_window_px[1] * sc
            fp = (rel >= f0) & (rel <= f1)
            fm = (rel <= -f0) & (rel >= -f1)
            far_k = ((prof * fp).sum(axis=2) / np.maximum(fp.sum(axis=2), 1)
                     - (prof * fm).sum(axis=2) / np.maximum(fm.sum(axis=2), 1))
            # |.| per station: on textured floors a border's polarity flips along it
            far_ratio = med(np.abs(far_k)) / np.maximum(abs_step, 1e-6)
        else:
            far_ratio = np.ones(N)
        frac = med(np.abs(stepk) / rng_k)
        grad = med(peak)
        # extreme inlier points, projected on the refined line
        proj_pts = pts - r[:, :, None] * nrm[:, None, :]
        wdir = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
        tt = np.sum(proj_pts * wdir[:, None, :], axis=2)
        t_lo = np.where(inl, tt, np.inf).argmin(axis=1)
        t_hi = np.where(inl, tt, -np.inf).argmax(axis=1)
        rows = np.arange(N)
        ends = np.stack([proj_pts[rows, t_lo], proj_pts[rows, t_hi]], axis=1)
        return {
            "line": np.column_stack([nrm, c]),
            "support": n_in / K,
            "n_inliers": n_in.astype(float),
            "step": step,
            "abs_step": abs_step,
            "frac": frac,
            "far_ratio": far_ratio,
            "grad": grad,
            "ends": ends,
        }

    def _screen(self, lines: NDArray[np.float64]) -> list[Line]:
        """Cheap vectorised first look at all candidates; returns the promising ones, best first.

        One pass of ``n_screen_stations`` profiles per line, search ``±screen_search_px``, two
        refits, and lenient (60 %) versions of the support, step and step-fraction tests.
        """
        p = self.params
        if len(lines) == 0:
            return []
        L = [self._undistort_line(ln) for ln in lines]
        m = self._measure_batch(L, p.n_screen_stations, p.screen_search_px, 2, (0.0,))
        if m is None:
            return []
        step = np.nan_to_num(m["abs_step"])
        frac = np.nan_to_num(m["frac"])
        keep = (
            (m["support"] >= 0.6 * p.min_support)
            & (step >= 0.6 * p.min_step_contrast)
            & (frac >= 0.6 * p.min_step_fraction)
            & (m["n_inliers"] >= 3)
        )
        score = m["support"] * np.minimum(step / max(p.min_step_contrast, 1e-6), 3.0) * frac
        order = [int(i) for i in np.argsort(-score) if keep[i]]
        return [m["line"][i] for i in order[: p.max_refined]]

    def _measure_many(self, lines: list[Line], fast: bool = False) -> list[_Measured]:
        """Final refinement and tests of the screened lines (see :meth:`_measure_batch`).

        ``fast`` (tracking): 3 instead of 5 samples along the line per profile point.
        """
        p = self.params
        if not lines:
            return []
        along = (-1.0, 0.0, 1.0) if fast else (-2.0, -1.0, 0.0, 1.0, 2.0)
        m = self._measure_batch(lines, p.n_stations, p.refine_search_px, 3, along, far_step=True)
        if m is None:
            return []
        return self._measured_from(m)

    def _measured_from(self, m: dict[str, NDArray[np.float64]]) -> list[_Measured]:
        """The per-line tests on the values of :meth:`_measure_batch` (lines with ≥ 3 inliers)."""
        p = self.params
        out = []
        for i in range(len(m["support"])):
            if m["n_inliers"][i] < 3:
                continue
            ln = m["line"][i]
            ends = m["ends"][i]
            sharp = float(m["grad"][i] / max(m["abs_step"][i], 1e-6))
            length = float(np.hypot(*(ends[1] - ends[0])))
            ok = (
                m["support"][i] >= p.min_support
                and m["abs_step"][i] >= p.min_step_contrast
                and m["frac"][i] >= p.min_step_fraction
                and p.min_sharpness <= sharp <= p.max_sharpness
                and m["far_ratio"][i] >= p.min_far_step_ratio
                and length >= p.min_border_length_px
                and not self._along_image_border(ln)
            )
            out.append(_Measured(ln, float(m["support"][i]), float(m["step"][i]),
                                 float(m["abs_step"][i]), float(m["frac"][i]), sharp,
                                 float(m["grad"][i]), ends, bool(ok)))
        return out

    @staticmethod
    def _tls_batch(
        pts: NDArray[np.float64], w: NDArray[np.float64], ref: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Weighted total least squares lines of ``pts (N, K, 2)``, normals oriented as ``ref``."""
        sw = np.maximum(w.sum(axis=1), 1e-9)
        mu = (w[:, :, None] * pts).sum(axis=1) / sw[:, None]
        X = pts - mu[:, None, :]
        sxx = (w * X[:, :, 0] ** 2).sum(axis=1)
        syy = (w * X[:, :, 1] ** 2).sum(axis=1)
        sxy = (w * X[:, :, 0] * X[:, :, 1]).sum(axis=1)
        ang = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # direction of the line
        nrm = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
        flip = np.sum(nrm * ref[:, :2], axis=1) < 0
        nrm[flip] *= -1.0
        c = -np.sum(nrm * mu, axis=1)
        return nrm, c

    def _along_image_border(self, l: Line) -> bool:
        cam, m = self.camera, self.params.border_margin_px
        seg = self._chord(l, margin=0.0)
        if seg is None:
            return True
        for axis, lim in ((0, cam.width - 1), (1, cam.height - 1)):
            if np.all(seg[:, axis] <= m) or np.all(seg[:, axis] >= lim - m):
                return True
        return False

    def _dedupe(self, cands: list[_Measured]) -> list[_Measured]:
        """Drop refined lines that coincide (within 1° and 2 px) with a better-supported one."""
        out: list[_Measured] = []
        for m in sorted(cands, key=lambda m: -m.support):
            dup = False
            for k in out:
                da = abs(_line_angle(m.line) - _line_angle(k.line))
                if min(da, math.pi - da) < math.radians(1.0):
                    mid = m.ends.mean(axis=0)
                    if abs(float(k.line[:2] @ mid + k.line[2])) < 2.0:
                        dup = True
                        break
            if not dup:
                out.append(m)
        return out

    # ------------------------------------------------------------------ pairing
    def _pair_width(self, l1: Line, l2: Line) -> float:
        """Mean distance between the two lines along the chord of ``l1`` [px]."""
        seg = self._chord(l1, margin=0.0)
        if seg is None:
            return math.nan
        mid = seg.mean(axis=0)
        d1 = abs(float(l2[:2] @ mid + l2[2]))
        seg2 = self._chord(l2, margin=0.0)
        if seg2 is None:
            return d1
        mid2 = seg2.mean(axis=0)
        d2 = abs(float(l1[:2] @ mid2 + l1[2]))
        return 0.5 * (d1 + d2)

    def _cross_inside(self, l1: Line, l2: Line) -> bool:
        x = np.cross(l1, l2)
        if abs(x[2]) < 1e-12:
            return False
        u, v = x[0] / x[2], x[1] / x[2]
        cam = self.camera
        return bool(-0.5 <= u <= cam.width - 0.5 and -0.5 <= v <= cam.height - 0.5)

    def _is_thin_line_side(self, m: _Measured, cands: list[_Measured]) -> bool:
        """Whether ``m`` has an opposite-polarity twin within ``thin_line_max_px`` (see params).

        The twin must be at least ``thin_line_twin_sharpness_ratio`` as sharp as ``m``: both
        sides of a thin line have the same blur; a pipe border's soft shadow edge beside it is
        no twin (but the border is the shadow edge's sharp twin, so that edge is rejected).
        """
        p = self.params
        if p.thin_line_max_px <= 0:
            return False
        mid = m.ends.mean(axis=0)
        for k in cands:
            if k is m or k.support < 0.8 * p.min_support:
                continue
            da = abs(_line_angle(k.line) - _line_angle(m.line))
            if min(da, math.pi - da) > math.radians(2.0):
                continue
            dist = float(k.line[:2] @ mid + k.line[2])
            if not 1.0 < abs(dist) < p.thin_line_max_px:
                continue
            if k.sharpness < p.thin_line_twin_sharpness_ratio * m.sharpness:
                continue  # a soft shadow or shading edge beside a sharp edge, not a thin line
            same_dir = float(k.line[:2] @ m.line[:2]) > 0
            if (k.step if same_dir else -k.step) * m.step < 0:
                return True
        return False

    def _encloses(self, m1: _Measured, m2: _Measured, good: list[_Measured]) -> bool:
        """Whether another good line, near-parallel to both, lies between ``m1`` and ``m2``."""
        p = self.params
        c1, c2 = m1.ends.mean(axis=0), m2.ends.mean(axis=0)
        s1 = float(m1.line[:2] @ c2 + m1.line[2])
        s2 = float(m2.line[:2] @ c1 + m2.line[2])
        lim = math.radians(p.max_pair_angle_deg)
        for k in good:
            if k is m1 or k is m2:
                continue
            ck = k.ends.mean(axis=0)
            a = float(m1.line[:2] @ ck + m1.line[2])
            b = float(m2.line[:2] @ ck + m2.line[2])
            # strictly inside, and not just a second edge hugging one of the borders
            gap = max(6.0, 0.15 * min(abs(s1), abs(s2)))
            if a * s1 <= 0 or b * s2 <= 0 or abs(a) < gap or abs(b) < gap:
                continue
            ok = True
            for m in (m1, m2):
                da = abs(_line_angle(k.line) - _line_angle(m.line))
                ok &= min(da, math.pi - da) <= lim
            if ok:
                return True
        return False

    def _coloured_interior(self, m1: _Measured, m2: _Measured, ratio: float,
                           fractions: tuple[float, ...] = (0.5,)) -> bool:
        """Colour channel: whether the centre line between the borders differs from the floor.

        At 16 stations along ``m1``'s inlier span: the points at ``fractions`` of the way
        between the borders (the centre point by default; 1/4, 1/2, 3/4 for a projection pair
        with ``proj_interior_across``) and the points ``mean(far_window_px)`` outside each
        border; the medians of ``polarity × (inside − outside_i)`` must reach ``ratio ×
        |step_i|`` (``ratio``: ``colour_interior_ratio``, or ``proj_interior_ratio`` for a
        projection pair).
        """
        p = self.params
        l1, l2 = m1.line, m2.line
        c1, c2 = m1.ends.mean(axis=0), m2.ends.mean(axis=0)
        s1 = math.copysign(1.0, float(l1[:2] @ c2 + l1[2]))  # towards the inside from m1
        s2 = math.copysign(1.0, float(l2[:2] @ c1 + l2[2]))
        t = (np.arange(16) + 0.5) / 16.0
        pts = m1.ends[0][None, :] + t[:, None] * (m1.ends[1] - m1.ends[0])[None, :]
        d2 = pts @ l2[:2] + l2[2]
        on2 = pts - d2[:, None] * l2[None, :2]
        fr = np.asarray(fractions, dtype=float)
        mid = (pts[None, :, :] + fr[:, None, None] * (on2 - pts)[None, :, :]).reshape(-1, 2)
        far = 0.5 * (p.far_window_px[0] + p.far_window_px[1]) * self._px_scale
        out1 = pts - (s1 * far) * l1[None, :2]
        out2 = on2 - (s2 * far) * l2[None, :2]
        P = self._to_image_px(np.concatenate([mid, out1, out2])).astype(np.float32)
        v = cv2.remap(self._gray_f, P.reshape(1, -1, 2), None, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REPLICATE).reshape(fr.size + 2, 16).astype(float)
        pol = float(self._polarity)
        d_1 = float(np.median(pol * (v[:-2] - v[-2][None, :])))
        d_2 = float(np.median(pol * (v[:-2] - v[-1][None, :])))
        return d_1 >= ratio * m1.abs_step and d_2 >= ratio * m2.abs_step

    def _colour_steps_consistent(self, m1: _Measured, m2: _Measured) -> bool:
        """Whether a grey pair's borders keep one colour step sign (``colour_step_consistency``).

        At 16 stations along each border's inlier span (3 samples along it), the mean of the
        colour-opponent channel in the side windows (:meth:`_side_windows`) towards the other
        border minus the mean away from it, times ``colour_polarity``: its median over its
        median absolute value must reach ``colour_step_consistency`` and its median absolute
        value ``min_step_contrast``, for both borders. ``False`` on mono input.
        """
        p = self.params
        if p.colour_step_consistency > 1.0 or self._colour_src is None:
            return False
        if self._colour_f is None:
            self._colour_f = self._use_colour(self._colour_src).astype(np.float32)
        near = self._side_windows()[0]
        offs = np.linspace(1.0, near, max(2, math.ceil(near)))
        pol = float(p.colour_polarity) or 1.0
        t = (np.arange(16) + 0.5) / 16.0
        for m, other in ((m1, m2), (m2, m1)):
            c_o = other.ends.mean(axis=0)
            n_in = m.line[:2] * math.copysign(1.0, float(m.line[:2] @ c_o + m.line[2]))
            w = np.array([-n_in[1], n_in[0]])
            st = m.ends[0][None, :] + t[:, None] * (m.ends[1] - m.ends[0])[None, :]
            al = np.array([-1.0, 0.0, 1.0])
            o = np.concatenate([offs, -offs])
            P = (st[:, None, None, :] + o[None, :, None, None] * n_in[None, None, None, :]
                 + al[None, None, :, None] * w[None, None, None, :])
            Pi = self._to_image_px(P).astype(np.float32).reshape(16, -1, 2)
            v = cv2.remap(self._colour_f, Pi, None, cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE).reshape(16, 2, -1).mean(axis=2)
            step = pol * (v[:, 0] - v[:, 1])
            a = float(np.median(np.abs(step)))
            if a < p.min_step_contrast or float(np.median(step)) < p.colour_step_consistency * a:
                return False
        return True

    def _band_profile(
        self, m1: _Measured, m2: _Measured, n_stations: int = 32, span: float = 0.6
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        r"""Projection profile across the band of a pair: ``(u, P(u), width_px)``.

        Band coordinate ``u``: 0 on ``m1``, 1 on ``m2``, along the local perpendicular from
        ``m1`` (stations on the overlap of the two borders' inlier spans). ``P(u)`` is the
        median over the stations of the image (the current channel) at ``u`` — a robust
        Radon-like projection along the pipe that averages out floor texture, growth patches
        and field joints. Samples outside the image are ``nan`` (so is ``P`` where every
        station is outside). ``u`` spans ``[-span, 1 + span]`` with about 1 px steps (at most
        481 samples at the default ``span`` 0.6).
        """
        l1, l2 = m1.line, m2.line
        w1 = np.array([-l1[1], l1[0]])
        w2 = np.array([-l2[1], l2[0]])
        t1 = np.sort(m1.ends @ w1)
        t = np.linspace(t1[0], t1[1], 4 * n_stations)
        base = -l1[2] * l1[:2]
        pts = base[None, :] + t[:, None] * w1[None, :]
        d2 = pts @ l2[:2] + l2[2]
        on2 = pts - d2[:, None] * l2[None, :2]
        s2 = np.sort(m2.ends @ w2)
        tt = on2 @ w2
        sel = (tt >= s2[0]) & (tt <= s2[1])
        if int(sel.sum()) >= n_stations // 2:
            pts, on2 = pts[sel], on2[sel]
        k = np.linspace(0, len(pts) - 1, min(n_stations, len(pts))).round().astype(int)
        pts, on2 = pts[k], on2[k]
        width = float(np.median(np.hypot(*(on2 - pts).T)))
        ext = (1.0 + 2.0 * span) / 2.2  # about 1 px steps (1 at the default span)
        n_u = int(np.clip(round(2.2 * width * ext), 44, 480 * ext)) + 1
        u = np.linspace(-span, 1.0 + span, n_u)
        P = pts[:, None, :] + u[None, :, None] * (on2 - pts)[:, None, :]
        Pi = self._to_image_px(P).astype(np.float32)
        v = cv2.remap(self._gray_f, Pi, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=float("nan")).astype(float)
        fin = np.isfinite(v)
        if fin.all():
            prof = np.median(v, axis=0)
        else:  # = np.nanmedian(v, axis=0) (nan where a whole column is nan), without its cost
            srt = np.sort(v, axis=0)  # nan last
            n_f = fin.sum(axis=0)
            cols = np.arange(v.shape[1])
            lo = np.maximum(n_f - 1, 0) // 2
            hi = np.maximum(n_f, 1) // 2
            prof = np.where(n_f > 0, 0.5 * (srt[lo, cols] + srt[hi, cols]), np.nan)
        return u, prof, width

    def _band_tests(
        self, m1: _Measured, m2: _Measured
    ) -> tuple[float, float, float, float, float, float]:
        r"""Tests of a pair on its band profile ``P(x)`` (:meth:`_band_profile`, ``x`` in px).

        Windows: the side windows ``(n, f)`` (:meth:`_side_windows`) and ``w = band_step_px``
        scaled with the image width. Returns ``(salience, overshoot, roughness, texture_in,
        texture_out, outer_salience)``:

        * **salience** of the weaker border: with ``D(x) = mean P(x, x + w) − mean P(x − w,
          x)``, ``min(|D(0)|, |D(W)|)`` (largest ``|D|`` within 1.5 px of each border) over
          the largest ``|D|`` strictly inside the band (farther than ``2w`` from both borders);
          a pair of a border and a growth edge or shadow edge has the other border's step inside;
        * **overshoot** (the larger of the two borders): how far ``P`` within ``±n`` of a
          border leaves the range of its side levels (``median P`` over ``[n, f]`` inside and
          outside), over its step ``|inside − outside|``. A blurred step, also a pipe's
          darker rim, stays near that range; the side of a thin line (grout, or at low
          resolution a line of stones, whose two sides merged into one edge) dips or peaks
          several steps beyond it;
        * **roughness**: ``max |P − running median over 2w + 1 px|`` inside the band (farther
          than ``n`` from the borders) over the weaker border's step: narrow dips or ridges inside
          are parallel thin lines (more grout lines between two grout-line edges); a pipe's
          projection is smooth (its texture, growth patches and field joints average out
          along it).
        * **texture_in / texture_out**: the largest narrow ridge or valley of ``P`` strictly
          inside the band / outside it (farther than ``max(n, L)`` from both borders), over
          the stronger border's step. With ``L = band_texture_window_px`` (scaled), the
          residual is ``max(closing_L(P) − P, P − opening_L(P))`` (grey morphology along
          ``x``: features narrower than ``L``), taken only where the whole window is in the
          image. Two grout lines of a tiled floor enclose more grout lines, as deep as the
          ones outside (the floor's pattern runs through the band); a pipe's projection hides
          the floor's pattern.

        * **outer_salience**: for each border, ``|D|`` at it over the largest ``|D|`` outside
          it (farther than ``2w`` from it, up to ``band_outer_reach_px``, scaled); the
          smaller of the two. A true border paired with an edge inside the pipe (a growth
          patch, the lit cylinder's shading) has the pipe's other, stronger border just
          outside the pair.

        Salience and outer_salience ``inf``, roughness and texture_in 0 when the band is too
        narrow to have an inside.
        """
        p = self.params
        u, P, W = self._band_profile(m1, m2)
        sc = self._px_scale
        w = p.band_step_px * sc
        n_px, f_px = self._side_windows()
        x = u * W
        dx = float(x[1] - x[0])
        n = max(1, round(w / dx))
        fin = np.isfinite(P)
        c = np.concatenate([[0.0], np.cumsum(np.where(fin, P, 0.0))])
        m = np.concatenate([[0], np.cumsum(fin)])
        idx = np.arange(P.size)
        lo = np.clip(idx - n, 0, P.size)
        hi = np.clip(idx + n, 0, P.size)
        n_l, n_r = m[idx] - m[lo], m[hi] - m[idx]
        ok = (n_l >= n) & (n_r >= n)
        D = np.where(ok, (c[hi] - c[idx]) / np.maximum(n_r, 1)
                     - (c[idx] - c[lo]) / np.maximum(n_l, 1), 0.0)
        A = np.abs(D)
        near = max(1.5, 0.5 * dx)
        b = [A[np.abs(x - x0) <= near].max(initial=0.0) for x0 in (0.0, W)]

        def level(a: float, z: float) -> float:
            v = P[(x >= a) & (x <= z) & fin]
            return float(np.median(v)) if v.size else math.nan

        steps, over = [], 0.0
        for x0, s_in in ((0.0, 1.0), (W, -1.0)):
            l_in = level(*sorted((x0 + s_in * n_px, x0 + s_in * f_px)))
            l_out = level(*sorted((x0 - s_in * n_px, x0 - s_in * f_px)))
            vz = P[(np.abs(x - x0) <= n_px) & fin]
            if not (math.isfinite(l_in) and math.isfinite(l_out)) or vz.size == 0:
                continue
            st = abs(l_in - l_out)
            steps.append(st)
            ex = (max(float(vz.max()) - max(l_in, l_out), 0.0)
                  + max(min(l_in, l_out) - float(vz.min()), 0.0))
            over = max(over, ex / max(st, 1e-6))
        tex_in, tex_out = self._band_texture(x, P, fin, W, max(steps, default=0.0))
        inside = (x > 2.0 * w) & (x < W - 2.0 * w) & ok
        if not inside.any():
            return math.inf, over, 0.0, tex_in, tex_out, math.inf
        sal = min(b) / max(float(A[inside].max()), 1e-6)
        reach = self.params.band_outer_reach_px * sc
        o1 = A[(x < -2.0 * w) & (x > -reach) & ok].max(initial=0.0)
        o2 = A[(x > W + 2.0 * w) & (x < W + reach) & ok].max(initial=0.0)
        outer = min(b[0] / max(o1, 1e-6), b[1] / max(o2, 1e-6))
        k = 2 * n + 1
        Pin = P[(x > n_px) & (x < W - n_px) & fin]
        rough = 0.0
        if Pin.size >= k + 2 and steps:
            pad = np.pad(Pin, k // 2, mode="edge")
            run = np.median(np.lib.stride_tricks.sliding_window_view(pad, k), axis=1)
            rough = float(np.abs(Pin - run).max()) / max(min(steps), 1e-6)
        return sal, over, rough, tex_in, tex_out, outer

    def _outer_return(self, m1: _Measured, m2: _Measured) -> float:
        """How far the profile beyond a border returns to the band's level (the larger of two).

        On the band profile (:meth:`_band_profile`, extended beyond the borders as needed):
        with the medians ``in_i`` over the side window ``[n, f]`` (:meth:`_side_windows`)
        inside border ``i``, ``out_i`` over ``[n, f]`` outside it and ``beyond_i`` over the
        next window out, ``[f, 2f − n]``, ``(beyond_i − out_i) / (in_i − out_i)``. Outside a
        pipe's border lies the floor, which stays at the floor's level beyond the side window
        (about 0); a border paired with the edge of a growth patch inside a pipe that is only
        partly in view has the pipe again beyond the patch, at the band's level (about 1).
        The window is as narrow as the side windows so that the floor's own shading (the
        light cone's fall-off) changes little across it. A side whose windows are not in the
        image gives no value (``-inf`` when neither does).
        """
        n_px, f_px = self._side_windows()
        w0 = self._pair_width(m1.line, m2.line)
        if not w0 >= 1.0:
            return -math.inf
        reach = 2.0 * f_px - n_px
        u, P, W = self._band_profile(m1, m2, span=max(0.6, (reach + 1.0) / w0))
        x = u * W
        fin = np.isfinite(P)

        def level(a: float, z: float) -> float:
            v = P[(x >= a) & (x <= z) & fin]
            return float(np.median(v)) if v.size else math.nan

        worst = -math.inf
        for x0, s_in in ((0.0, 1.0), (W, -1.0)):
            l_in = level(*sorted((x0 + s_in * n_px, x0 + s_in * f_px)))
            l_out = level(*sorted((x0 - s_in * n_px, x0 - s_in * f_px)))
            l_far = level(*sorted((x0 - s_in * f_px, x0 - s_in * reach)))
            st = l_in - l_out
            if not (math.isfinite(st) and math.isfinite(l_far)) or abs(st) < 1e-6:
                continue
            worst = max(worst, (l_far - l_out) / st)
        return worst

    def _band_texture(
        self, x: NDArray[np.float64], P: NDArray[np.float64], fin: NDArray[np.bool_],
        W: float, step: float,
    ) -> tuple[float, float]:
        """``(texture_in, texture_out)`` of a band profile (see :meth:`_band_tests`)."""
        if int(fin.sum()) < 3 or not step > 0:
            return 0.0, 0.0
        dx = float(x[1] - x[0])
        L = max(3, round(self.params.band_texture_window_px * self._px_scale / dx) | 1)
        idx = np.arange(P.size)
        Pf = np.interp(idx, idx[fin], P[fin]).astype(np.float32)[None, :]
        ker = np.ones((1, L), np.uint8)
        clo = cv2.morphologyEx(Pf, cv2.MORPH_CLOSE, ker, borderType=cv2.BORDER_REPLICATE)
        ope = cv2.morphologyEx(Pf, cv2.MORPH_OPEN, ker, borderType=cv2.BORDER_REPLICATE)
        res = np.maximum(clo - Pf, Pf - ope)[0].astype(float)
        # only where the whole (2L − 1)-sample support of the closing/opening is in the image
        valid = cv2.erode(fin.astype(np.uint8)[None, :], np.ones((1, 2 * L - 1), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0)[0].astype(bool)
        ex = max(self._side_windows()[0], L * dx)
        ins = valid & (x > ex) & (x < W - ex)
        out = valid & ((x < -ex) | (x > W + ex))
        t_in = float(res[ins].max()) if ins.any() else 0.0
        t_out = float(res[out].max()) if out.any() else 0.0
        return t_in / step, t_out / step

    def _best_pair(
        self, cands: list[_Measured], track: _Track | None, projected: bool = False
    ) -> tuple[_Measured, _Measured, float] | None:
        p = self.params
        good = [m for m in cands if m.ok and not self._is_thin_line_side(m, cands)]
        pairs: list[tuple[float, _Measured, _Measured]] = []
        for i in range(len(good)):
            for j in range(i + 1, len(good)):
                m1, m2 = good[i], good[j]
                a1, a2 = _line_angle(m1.line), _line_angle(m2.line)
                da = abs(a1 - a2)
                da = min(da, math.pi - da)
                if da > math.radians(p.max_pair_angle_deg):
                    continue
                if self._cross_inside(m1.line, m2.line):
                    continue
                w = self._pair_width(m1.line, m2.line)
                if not (p.min_width_px <= w <= p.max_width_px):
                    continue
                if track is not None and np.isfinite(track.width):
                    if abs(w - track.width) > p.track_width_tolerance * track.width:
                        continue
                # inside contrast: step towards the other line
                c2 = m2.ends.mean(axis=0)
                c1 = m1.ends.mean(axis=0)
                in1 = m1.step * np.sign(m1.line[:2] @ c2 + m1.line[2])
                in2 = m2.step * np.sign(m2.line[:2] @ c1 + m2.line[2])
                same = in1 * in2 > 0
                if self._polarity and not (in1 * self._polarity > 0 and in2 * self._polarity > 0):
                    continue
                score = min(m1.support, m2.support) + (p.polarity_bonus if same else 0.0)
                score += 0.3 * min(m1.sharpness / 0.5, m2.sharpness / 0.5, 1.0)
                pairs.append((score, m1, m2))
        pairs.sort(key=lambda t: -t[0])
        for _, m1, m2 in pairs:
            if p.reject_enclosing_pairs and self._encloses(m1, m2, good):
                continue
            conf = min(1.0, min(m1.support, m2.support) / 0.8)
            c2 = m2.ends.mean(axis=0)
            c1 = m1.ends.mean(axis=0)
            in1 = m1.step * np.sign(m1.line[:2] @ c2 + m1.line[2])
            in2 = m2.step * np.sign(m2.line[:2] @ c1 + m2.line[2])
            if in1 * in2 <= 0:
                conf *= 1.0 - 0.5 * p.polarity_bonus
            contrast = min(m1.abs_step, m2.abs_step)
            conf *= min(1.0, contrast / (1.5 * max(p.min_step_contrast, 1e-6)))
            if conf < p.min_confidence:
                continue  # a less likely pair may still be confident enough
            gated = (projected or conf <= p.band_check_confidence) and (
                p.band_min_salience > 0 or p.band_max_overshoot < 10.0
                or p.band_max_roughness < 10.0)
            if min(m1.sharpness, m2.sharpness) < p.pair_min_sharpness:
                continue  # one border is a soft shadow or shading edge
            weak, strong = (m1, m2) if m1.abs_step <= m2.abs_step else (m2, m1)
            if (weak.sharpness >= p.thin_partner_sharpness
                    and weak.abs_step < p.thin_partner_step_ratio * strong.abs_step):
                continue  # a border paired with the side of a thin line (grout, rope)
            # the tests of every pair run when a pipe is acquired (full search, no track): the
            # tracker then follows that pair (tracked width, predicted borders)
            acquire = track is None and (p.band_max_inside_texture < 100.0
                                         or p.band_max_overshoot_confident < 10.0)
            if gated or acquire:
                sal, over, rough, t_in, t_out, outer = self._band_tests(m1, m2)
                if projected and math.isinf(sal):
                    continue  # too narrow for the band tests a projection pair must pass
                if projected and self._outer_return(m1, m2) > p.proj_max_outer_return:
                    self._count("rejected_outer_return")
                    continue  # a border paired with an edge inside a pipe partly in view
                if gated and (sal < p.band_min_salience or over > p.band_max_overshoot
                              or rough > p.band_max_roughness
                              or outer < p.band_min_outer_salience):
                    continue  # not the two borders of one pipe (see _band_tests)
                if (not gated and over > p.band_max_overshoot_confident
                        and min(m1.sharpness, m2.sharpness) >= p.band_overshoot_min_sharpness):
                    self._count("rejected_thin_line_pair")
                    continue  # both borders are sides of thin lines (see _band_tests)
                if (t_in > p.band_max_inside_texture
                        and t_out >= p.band_texture_continuity * t_in):
                    self._count("rejected_floor_texture")
                    continue  # the floor's pattern runs through the band
            if self._polarity:
                ratio = p.proj_interior_ratio if projected else p.colour_interior_ratio
                fr = (0.25, 0.5, 0.75) if projected and p.proj_interior_across else (0.5,)
                if not self._coloured_interior(m1, m2, ratio, fr):
                    continue
            elif (min(abs(m1.step) / max(m1.abs_step, 1e-6),
                      abs(m2.step) / max(m2.abs_step, 1e-6)) < p.grey_step_consistency
                  and not self._colour_steps_consistent(m1, m2)):
                continue  # grey: a border whose step keeps flipping sign is chained texture
            return m1, m2, float(np.clip(conf, 0.0, 1.0))
        return None

    # ------------------------------------------------------------------ outputs
    def _polish(self, m1: _Measured, m2: _Measured, fast: bool = False
                ) -> tuple[_Measured, _Measured]:
        """The two borders measured once more with ``fine`` profiles (see ``polish_borders``).

        Each is replaced by its fine measurement when that passes the per-line tests (the
        far-window step, which the border passed within 1.5 px of here, is not measured
        again); else it is kept as it is. ``fast`` (tracking): 3 samples along the line per
        profile point, as :meth:`_measure_many`. On images at least ``pixel_scale_width``
        wide: unchanged.
        """
        p = self.params
        if not p.polish_borders or self._px_scale >= 1.0:
            return m1, m2
        along = (-1.0, 0.0, 1.0) if fast else (-2.0, -1.0, 0.0, 1.0, 2.0)
        m = self._measure_batch([m1.line, m2.line], p.n_stations, p.refine_search_px, 3,
                                along, fine=True)
        if m is None or len(m["support"]) != 2 or np.any(m["n_inliers"] < 3):
            return m1, m2
        new = self._measured_from(m)
        out = [n if n.ok else o for o, n in zip((m1, m2), new, strict=True)]
        return out[0], out[1]

    def _make_detection(self, m1: _Measured, m2: _Measured, conf: float, status: str,
                        n_cand: int) -> Detection:
        m1, m2 = self._polish(m1, m2, fast=status == "tracked")
        cam = self.camera
        ends = np.stack([m1.ends, m2.ends])  # (2, 2, 2) undistorted px
        xy = np.stack([(ends[..., 0] - cam.cx) / cam.fx, (ends[..., 1] - cam.cy) / cam.fy], -1)
        borders = np.concatenate([xy, np.ones((2, 2, 1))], axis=2)
        px = self._to_image_px(ends)
        return Detection(borders=borders, confidence=conf, borders_px=px, status=status,
                         lines_px=np.stack([m1.line, m2.line]), n_candidates=n_cand)

    def _single(self, m: _Measured, n_cand: int) -> Detection:
        cam = self.camera
        xy = np.column_stack([(m.ends[:, 0] - cam.cx) / cam.fx, (m.ends[:, 1] - cam.cy) / cam.fy])
        return Detection(None, 0.0, None, "single_border",
                         single_border=np.column_stack([xy, np.ones(2)]), n_candidates=n_cand)

    # ------------------------------------------------------------------ searches
    def _detect_full(self, gray: NDArray[np.uint8]) -> Detection:
        edges, level = self._edge_map(gray)
        lines = self._hough(edges, level)
        cands = self._dedupe(self._measure_many(self._screen(lines)))
        best = self._best_pair(cands, None)
        p = self.params
        good = [m for m in cands if m.ok]
        if best is None and good:
            # partner search: the other border may be short or weak; look near the best one's angle
            m0 = max(good, key=lambda m: m.support)
            th = math.atan2(m0.line[1], m0.line[0]) % math.pi
            win = math.radians(p.max_pair_angle_deg)
            votes = max(3, int(p.partner_votes_ratio * p.hough_min_votes_fraction
                               * min(edges.shape)))
            extra = self._hough(edges, level, (max(0.0, th - win), min(math.pi, th + win)),
                                votes=votes)
            if th - win < 0.0 or th + win > math.pi:  # the window wraps around θ = 0 = π
                lo, hi = ((th - win) % math.pi, math.pi) if th - win < 0 else (
                    0.0, (th + win) % math.pi)
                extra = np.concatenate([extra, self._hough(edges, level, (lo, hi), votes=votes)])
            cands = self._dedupe(cands + self._measure_many(self._screen(extra)))
            best = self._best_pair(cands, None)
        if best is not None and best[2] >= p.min_confidence:
            m1, m2 = self._strip_polish(best[0], best[1])
            return self._make_detection(m1, m2, best[2], "detected", len(lines))
        good = [m for m in cands if m.ok]
        if good:
            return self._single(max(good, key=lambda m: m.support), len(lines))
        return Detection(None, 0.0, None, "no_pipe", n_candidates=len(lines))

    def _strip_polish(self, m1: _Measured, m2: _Measured) -> tuple[_Measured, _Measured]:
        """The borders of a full-search pair re-located on strip projections (``strip_polish``).

        Each border is refined by :meth:`_strip_refine` (rotations within
        ``±strip_polish_angle_deg``, shifts within ``±strip_polish_shift_px``, the step of its
        sign), then measured again (:meth:`_measure_many`); it is replaced when that
        measurement passes the per-line tests with a larger support. A Hough line refined into
        a line that follows the border along part of its length and leaves it elsewhere
        (interior detail, a field joint where the pipe's step vanishes) is tilted by a few
        degrees; the strip projection along the whole border finds the straight line.
        """
        p = self.params
        if not p.strip_polish:
            return m1, m2
        refined = [self._strip_refine(m.line, math.copysign(1.0, m.step),
                                      p.strip_polish_shift_px * self._px_scale / 2.0,
                                      angle_deg=p.strip_polish_angle_deg)
                   for m in (m1, m2)]
        lines = [lr for lr in refined if lr is not None]
        m = self._measure_batch(lines, p.n_stations, p.refine_search_px, 3,
                                (-2.0, -1.0, 0.0, 1.0, 2.0), far_step=True) if lines else None
        if m is None or len(m["support"]) != len(lines) or np.any(m["n_inliers"] < 3):
            return m1, m2
        new = iter(self._measured_from(m))
        out = [(next(new) if lr is not None else old) for old, lr in zip((m1, m2), refined,
                                                                          strict=True)]
        out = [n if n.ok and n.support > o.support else o
               for o, n in zip((m1, m2), out, strict=True)]
        return out[0], out[1]

    # ------------------------------------------------------------------ projection search
    def _radon(self) -> tuple[NDArray[np.float64], NDArray[np.float64], int, tuple[float, float]]:
        """Projection profiles of the current channel's coarse level: ``(phis, P, level, (h, w))``.

        ``P[i, j]``: mean of the level image along the line ``cos φ_i (x − c_x) + sin φ_i
        (y − c_y) = j − (D − 1)/2`` (``c`` the level's centre, ``D`` its diagonal + 2), ``nan``
        where the line inside the image is shorter than ``proj_min_line_fraction`` of the
        smaller side. One ``warpAffine`` of (image, ones) per angle, columns summed.
        """
        p = self.params
        img = self._small
        level = 1
        while img.shape[1] > 1.5 * p.proj_width_px:
            img = cv2.pyrDown(img)
            level += 1
        f = img.astype(np.float32)
        H, W = f.shape
        b = p.proj_border_px
        if b > 0:
            f[:b], f[H - b:], f[:, :b], f[:, W - b:] = 0.0, 0.0, 0.0, 0.0
        phis, mats, counts = _radon_geometry(H, W, p.proj_angle_step_deg, b,
                                             p.proj_min_line_fraction)
        D = counts.shape[1]
        sums = np.empty(counts.shape, np.float32)
        for i in range(len(phis)):
            r = cv2.warpAffine(f, mats[i], (D, D), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            cv2.reduce(r, 0, cv2.REDUCE_SUM, dst=sums[i:i + 1], dtype=cv2.CV_32F)
        ok = counts > 0
        P = np.where(ok, sums / np.where(ok, counts, 1.0), np.nan)
        return phis, P, level, (H, W)

    def _projection_pairs(
        self, phis: NDArray[np.float64], P: NDArray[np.float64], H: int, W: int
    ) -> list[tuple[float, int, float, float, float]]:
        """Candidate pairs ``(snr, angle index, ρ1, ρ2, sign of the step at ρ1)``, best first.

        ``ρ`` in level px from the level's centre.

        Step filter ``S(j) = mean P[j, j + s) − mean P[j − s, j)`` (``s = proj_step_px``); its
        local extrema beyond ``proj_min_snr`` robust spreads pair up when they have opposite
        signs (one border darkens, the other brightens: the pipe differs from the floor on
        both sides), a width in ``[min_width_px, max_width_px]`` (scaled to the level) and no
        step inside the band as strong as the weaker border.
        """
        p = self.params
        s = p.proj_step_px
        n_a, n = P.shape
        fin = np.isfinite(P)
        cs = np.concatenate([np.zeros((n_a, 1)), np.cumsum(np.where(fin, P, 0.0), axis=1)], 1)
        cn = np.concatenate([np.zeros((n_a, 1)), np.cumsum(fin, axis=1)], 1)
        j = np.arange(s, n - s + 1)
        okj = ((cn[:, j + s] - cn[:, j]) == s) & ((cn[:, j] - cn[:, j - s]) == s)
        S = np.where(okj, (cs[:, j + s] - 2.0 * cs[:, j] + cs[:, j - s]) / s, 0.0)
        A = np.abs(S)
        if int(okj.sum()) < 20:
            return []
        sigma = 1.4826 * float(np.median(A[okj])) + 1e-6
        thr = p.proj_min_snr * sigma
        scale = self.camera.width / W
        w_lo, w_hi = p.min_width_px / scale, min(p.max_width_px / scale, float(min(H, W)))
        rho = j - 0.5 - (n - 1) / 2.0
        ext = np.zeros_like(okj)
        ext[:, 1:-1] = (A[:, 1:-1] >= thr) & (A[:, 1:-1] >= A[:, :-2]) & (A[:, 1:-1] > A[:, 2:])
        out = []
        for i in np.nonzero(ext.sum(axis=1) >= 2)[0]:
            ks = np.nonzero(ext[i])[0]
            for a in range(len(ks)):
                for b in range(a + 1, len(ks)):
                    ka, kb = ks[a], ks[b]
                    wd = rho[kb] - rho[ka]
                    if wd > w_hi:
                        break
                    if wd < w_lo or S[i, ka] * S[i, kb] >= 0:
                        continue
                    weak = min(A[i, ka], A[i, kb])
                    lo, hi = ka + 2 * s, kb - 2 * s
                    if hi > lo and float(A[i, lo:hi].max()) >= weak:
                        continue
                    out.append((weak / sigma, int(i), float(rho[ka]), float(rho[kb]),
                                float(np.sign(S[i, ka]))))
        out.sort(key=lambda t: -t[0])
        return out

    def _detect_projection(self) -> Detection | None:
        """Projection search on the current channel (see the module docstring, step 7)."""
        p = self.params
        phis, P, level, (H, W) = self._radon()
        cands = self._projection_pairs(phis, P, H, W)
        step = p.proj_angle_step_deg
        chosen: list[tuple[float, int, float, float, float]] = []
        for c in cands:
            if any(min(abs(c[1] - k[1]), len(phis) - abs(c[1] - k[1])) * step < 4.0 * step
                   and abs(c[2] - k[2]) < 3 and abs(c[3] - k[3]) < 3 for k in chosen):
                continue
            chosen.append(c)
            if len(chosen) >= p.proj_max_candidates:
                break
        sc = 2.0**level
        off = (sc - 1.0) / 2.0
        cx, cy = (W - 1) / 2.0, (H - 1) / 2.0
        for _, i, r1, r2, sg1 in chosen:
            co, si = math.cos(phis[i]), math.sin(phis[i])
            ms = []
            for r, sg in ((r1, sg1), (r2, -sg1)):
                l0 = np.array([co, si, -(sc * (r + co * cx + si * cy) + off * (co + si))])
                lu = self._undistort_line(l0)
                if float(lu[:2] @ l0[:2]) < 0:
                    lu = -lu
                lr = self._strip_refine(lu, sg, sc)
                ms.append(None if lr is None else self._measure_projected(lr))
            if any(m is None or not m.ok for m in ms):
                self._count("projection_line_failed")
                continue
            pair = self._best_pair([m for m in ms if m is not None], None, projected=True)
            if pair is None:
                self._count("projection_pair_failed")
                continue
            return self._make_detection(pair[0], pair[1], pair[2], "detected", len(chosen))
        return None

    def _strip_refine(self, ln: Line, sign: float, level_scale: float,
                      angle_deg: float | None = None) -> Line | None:
        """Refine a coarse border by projections of a strip along it (full resolution).

        The line is rotated about its chord's midpoint by ``±proj_angle_step_deg`` (or
        ``±angle_deg``) in steps of ``proj_refine_angle_deg`` and shifted by ``±2`` level px
        (``±2 level_scale`` full-resolution px); for each rotation the strip
        is averaged along the line and the step filter (half-width ``proj_refine_step_px``)
        applied across it; the largest step of the expected sign ``sign`` (along the normal),
        refined by parabolas in offset and angle, gives the line. A blurred, noisy border
        is located by its projection to a fraction of a pixel, and its angle to a fraction
        of a degree, where edge points of single profiles scatter over pixels.
        """
        p = self.params
        seg = self._chord(ln, margin=0.0)
        if seg is None:
            return None
        mid = seg.mean(axis=0)
        half_len = 0.5 * float(np.hypot(*(seg[1] - seg[0])))
        h = max(1, round(p.proj_refine_step_px * self._px_scale))
        R = math.ceil(2.0 * level_scale) + h
        offs = np.arange(-R, R + 1, dtype=float)
        t = np.arange(-half_len, half_len + 1e-9, max(1.0, 2.0 * self._px_scale))
        span = p.proj_angle_step_deg if angle_deg is None else angle_deg
        n_d = max(1, round(span / p.proj_refine_angle_deg))
        dd = np.radians(p.proj_refine_angle_deg) * np.arange(-n_d, n_d + 1)
        a0 = math.atan2(ln[1], ln[0])
        nrm = np.stack([np.cos(a0 + dd), np.sin(a0 + dd)], axis=1)  # (A, 2)
        wdir = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
        pts = (mid[None, None, None, :] + offs[None, :, None, None] * nrm[:, None, None, :]
               + t[None, None, :, None] * wdir[:, None, None, :])  # (A, O, T, 2)
        Pi = self._to_image_px(pts).astype(np.float32).reshape(len(dd), -1, 2)
        v = cv2.remap(self._gray_f, Pi, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=float("nan")).reshape(len(dd), offs.size, t.size)
        inside = np.isfinite(v).all(axis=1)  # (A, T): whole strip across in the image
        n_in = inside.sum(axis=1)
        if int(n_in.min()) < 8:
            return None
        prof = np.where(inside[:, None, :], v, 0.0).sum(axis=2) / n_in[:, None]  # (A, O)
        c = np.concatenate([np.zeros((len(dd), 1)), np.cumsum(prof, axis=1)], axis=1)
        k = np.arange(h, offs.size - h + 1)  # step between samples k − 1 and k
        S = sign * (c[:, k + h] - 2.0 * c[:, k] + c[:, k - h]) / h
        ia, ik = np.unravel_index(int(np.argmax(S)), S.shape)
        if S[ia, ik] <= 0:
            return None

        def vertex(y0: float, y1: float, y2: float) -> float:
            den = y0 - 2.0 * y1 + y2
            return float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5)) if den < -1e-12 else 0.0

        do = vertex(S[ia, ik - 1], S[ia, ik], S[ia, ik + 1]) if 0 < ik < S.shape[1] - 1 else 0.0
        da = vertex(S[ia - 1, ik], S[ia, ik], S[ia + 1, ik]) if 0 < ia < len(dd) - 1 else 0.0
        o = offs[k[ik]] - 0.5 + do
        ang = a0 + dd[ia] + da * (dd[1] - dd[0] if len(dd) > 1 else 0.0)
        n = np.array([math.cos(ang), math.sin(ang)])
        return np.array([n[0], n[1], -float(n @ (mid + o * np.array([math.cos(a0 + dd[ia]),
                                                                      math.sin(a0 + dd[ia])])))])

    def _measure_projected(self, ln: Line) -> _Measured | None:
        """Measure a strip-refined projection candidate and run the per-line tests.

        ``proj_stations`` profiles, each averaged along its share of the line, the edge
        located on the smoothed gradient (:meth:`_measure_batch`).
        """
        p = self.params
        seg = self._chord(ln, margin=0.0)
        if seg is None:
            return None
        half = 0.5 * float(np.hypot(*(seg[1] - seg[0]))) / p.proj_stations
        along = tuple(np.linspace(-half, half, max(3, int(half) + 1)))
        sc = self._px_scale
        smooth = max(1, round(p.proj_smooth_px * sc)) if p.proj_smooth_px else 0
        kw: dict[str, Any] = dict(far_step=True, smooth=smooth,
                                  min_gradient=p.proj_edge_min_gradient,
                                  inlier_tol=max(p.proj_inlier_tol_px * sc, p.inlier_tol_px))
        best: _Measured | None = None
        for refit in (True, False) if p.proj_keep_strip_line else (True,):
            m = self._measure_batch([ln], p.proj_stations, p.proj_measure_search_px * sc, 3,
                                    along, refit=refit, **kw)
            out = self._measured_from(m) if m is not None else []
            if out and (best is None or (out[0].ok and (not best.ok
                                                        or out[0].support > best.support))):
                best = out[0]
        return best

    def _track_direct(self, refs: NDArray[np.float64], tr: _Track) -> Detection | None:
        """Re-measure the two predicted borders directly (search ``±track_search_px``)."""
        p = self.params
        m = self._measure_batch(list(refs), p.n_screen_stations, p.track_search_px, 2, (0.0,))
        if m is None or len(m["support"]) != 2:
            return None
        if np.any(m["support"] < 0.6 * p.min_support):
            return None
        found = [x for x in self._measure_many(list(m["line"]), fast=True) if x.ok]
        if len(found) != 2:
            return None
        pair = self._best_pair(found, tr)
        if pair is None:
            return None
        return self._make_detection(pair[0], pair[1], pair[2], "tracked", 0)

    def _detect_tracked(self, gray: NDArray[np.uint8]) -> Detection | None:
        """Search near the tracked borders; ``None`` when either is not found.

        Hough in a band of ``±track_roi_px`` around each predicted border with the angle window
        ``±track_angle_deg``, refinement, then the pair tests with the tracked width. The caller
        falls back to a full search on ``None``.
        """
        p = self.params
        tr = self._track
        assert tr is not None
        refs = tr.predicted if tr.predicted is not None else tr.lines
        if p.track_direct:
            det = self._track_direct(refs, tr)
            if det is not None:
                return det
        edges, level = self._edge_map(gray)
        sc = 2.0**level
        off = (sc - 1.0) / 2.0
        win = math.radians(p.track_angle_deg)
        seeds: list[Line] = []
        n_cand = 0
        # search around the constant-velocity prediction (or the last borders without one)
        targets = tr.lines if tr.predicted is None else tr.predicted
        for lp in targets:
            seg = self._chord(lp, margin=0.0)
            if seg is None:
                continue
            mask = np.zeros_like(edges)
            segl = (self._to_image_px(seg) - off) / sc
            thick = max(1, round(2 * p.track_roi_px / sc))
            cv2.line(mask, tuple(round(v) for v in segl[0]), tuple(round(v) for v in segl[1]),
                     255, thick)
            band = cv2.bitwise_and(edges, mask)
            th = math.atan2(lp[1], lp[0]) % math.pi  # Hough normal angle in [0, π)
            rng = None if (th - win < 0.0 or th + win > math.pi) else (th - win, th + win)
            lines = self._hough(band, level, rng)
            n_cand += len(lines)
            mid = seg.mean(axis=0)
            kept = 0
            for ln in lines:
                l_u = self._undistort_line(ln)
                da = abs(_line_angle(l_u) - _line_angle(lp))
                if min(da, math.pi - da) > win:
                    continue
                if abs(float(l_u[:2] @ mid + l_u[2])) > p.track_roi_px:
                    continue
                seeds.append(l_u)
                kept += 1
                if kept >= 2:
                    break
        if not seeds:
            return None
        found = self._dedupe([m for m in self._measure_many(seeds, fast=True) if m.ok])
        best: list[_Measured] = []
        for k in range(2):
            near: list[_Measured] = []
            for lp in (refs[k], tr.lines[k]):
                seg = self._chord(lp, margin=0.0)
                if seg is None:
                    continue
                c = seg.mean(axis=0)
                for m in found:
                    da = abs(_line_angle(m.line) - _line_angle(lp))
                    if (abs(float(m.line[:2] @ c + m.line[2])) <= p.track_roi_px
                            and min(da, math.pi - da) <= win):
                        near.append(m)
            if not near:
                return None
            best.append(max(near, key=lambda m: m.support))
        if best[0] is best[1]:
            return None
        pair = self._best_pair(best, tr)
        if pair is None or pair[2] < p.min_confidence:
            return None
        return self._make_detection(pair[0], pair[1], pair[2], "tracked", n_cand)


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
            if camera is not None and detection.borders is not None:
                pass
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
