"""Parameters, errors and result of the border detector.

:class:`DetectorParams` holds every threshold of every stage (the ``line_detector`` node
declares one ROS parameter per field, with the range and description of its metadata);
:class:`Detection` is what :meth:`~.core.LineDetector.detect`
returns; :class:`DetectorInputError` and :class:`UnusableImageError` are what it raises on
images it cannot use (step 1 of the pipeline, see the package docstring).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray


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
    pair_max_axis_tilt_deg: float = _p(
        35.0, 0.0, 90.0, "max tilt [deg] of the pipe's axis out of the image plane implied by "
        "the convergence of a pair's borders (lines.axis_tilt_deg: the borders of a straight "
        "pipe meet at its axis's vanishing point, f cot(tilt) from the principal point). The "
        "tilt is the camera's roll and pitch over the floor plus the floor's slope: up to 28° "
        "in the benchmark (roll and pitch ±20°), 31° at most for a correct pair of seeds 1-3 "
        "(line-fit error); a border paired with a line a few degrees off it (a chain of stones, "
        "a Hough line across a border) converges like a pipe tilted 35-67° (28 wrong pairs of "
        "seeds 1-3, 26 of them at 320×240); 90 = off")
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
    thin_line_twin_support_ratio: float = _p(
        0.6, 0.0, 1.0, "images at least pixel_scale_width wide: an opposite-polarity twin "
        "counts (thin_line_max_px) only if its support is at least this fraction of the "
        "line's: both sides of one thin line run its whole visible length, while the outer "
        "edge of a pipe's shadow beside its border, or a chain of stones there, is shorter "
        "(benchmark seeds 2-4 at 640x480: twins 3-8 px away with 0.38-0.55 of the true "
        "border's support removed it; with this test 5 more pipes correct, 2 of them wrong before, "
        "no detection lost or made wrong on seeds 1-4). Off below that width: at 320x240 it "
        "found 7 more pipes on seeds 1-3 but made 2 detections wrong (seed 1 frame 1458, "
        "seed 3 frame 464); 0 = off")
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
    colour_interior_along: float = _p(
        0.3, 0.05, 0.5, "colour channel, full search, images at least pixel_scale_width wide, pairs"
        " whose borders both have colour_interior_along_support: colour_interior_ratio need only "
        "hold over this fraction of the 16 stations along the band (the quantile 1 - this of the "
        "centre's contrast to the floor beyond each border; 0.5 = the median = off). Marine growth "
        "patches and field joints cover a close pipe's centre line over half its length or more, "
        "and on the colour-opponent channel they are no more red than the floor (0.4-2 of the "
        "border's step less, where the coating shows 1-5 steps more): the median rejected the "
        "pipe's own pair (detected with it 0.1-0.6 px from the truth; 4 of the 7 gains in clear or "
        "moderate water at 0.9-1.6 m). Benchmark seeds 1-18 at 640x480, all waters, colour pairs "
        "failing the median test: with borders of support >= 0.7 the true pairs reach the ratio at "
        "0.30-0.49 of the stations (148 pairs), the others (37: 35 tile bands, 2 gravel) at most"
        " 0.24 (seed 13 frame 1420). 32 frames gained (clear 1, moderate 6, murky 25: seed 18 "
        "frames 472, 560, 1367, seed 6 frame 366, seed 16 frames 693, 929, seed 13 frame 1083), "
        "none lost, false + wrong 80 -> 74; not measured at 320x240 (gated)")
    colour_interior_along_support: float = _p(
        0.7, 0.0, 1.0, "colour_interior_along applies only to a pair whose borders both have "
        "this support: a pipe's coating steps against the floor along its whole outline "
        "(growth and joints reach the outline in patches only); a band of gravel between "
        "chance chains of stone edges, coloured stones in it, has shorter borders. Seeds 1-18 "
        "at 640x480: the colour pairs failing the median test whose centre reaches the ratio "
        "at 0.3 of the stations or more and that are not the pipe have support at most 0.65 "
        "(seed 4 frame 114, seed 6 frame 1258; 0 = no such gate: seed 18 frames 626 false, "
        "1042 wrong)")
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
    grey_step_max_sign_changes: int = _p(
        4, -1, 31, "grey channel of colour input, images at least pixel_scale_width wide: a "
        "pair (with grey_step_runs_min_colour) that fails grey_step_consistency and "
        "colour_step_consistency is still accepted when each border that fails "
        "grey_step_consistency changes its grey step sign at most this often along "
        "it (32 stations over its inlier span, side windows, 5 samples along it; stations "
        "under min_step_contrast keep the previous sign): a pipe's border between bright and "
        "dark floor, or with a field joint or growth patch along it, has a step of one sign "
        "over runs of tens of px (the coating, the joint, the patch; the floor beside it), a "
        "line chained from unrelated stones flips it between neighbouring stations. "
        "Benchmark seeds 1-12, 640x480: the true borders it keeps change sign 1-4 times, "
        "and no pair on a frame without a pipe in view reached the test; 7 pipes found, "
        "and one (seed 6 frame 277, moderate water) with a border 3.09 px off, where the "
        "true border is too faint to measure (step fraction 0.25): a trade (-1 = off)")
    grey_step_runs_min_support: float = _p(
        0.5, 0.0, 1.0, "see grey_step_max_sign_changes: each border it keeps must have at "
        "least this support (a line crossing the true border at 2-4 degrees, from a growth "
        "patch's edge inside the pipe to the floor beyond, changes its step sign once too, "
        "where it crosses, but is near an edge over part of its length only: support "
        "0.40-0.45 on benchmark seed 10, the true borders kept 0.53-1.0)")
    grey_step_runs_min_colour: float = _p(
        5.0, -255.0, 255.0, "see grey_step_max_sign_changes: the pair's band must be more "
        "coloured than the floor beyond both borders by at least this [DN, colour_polarity "
        "sign] (pairing.colour_band_contrast, 1/4, 1/2, 3/4 of the way across): a line along "
        "growth patches inside the pipe, whose step flips at each patch, has the pipe beyond "
        "it (0-1.4 DN on benchmark seeds 9 and 12, 640x480; the true pairs kept 11-57 DN in "
        "clear and moderate water, 19-24 DN in murky water; one murky pipe at 4.7 DN stays "
        "unfound; = min_step_contrast, -255 = off)")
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
        "band_check_confidence, applied to each border that is at least "
        "band_overshoot_min_sharpness sharp: two sides of different tile grout lines around "
        "one tile, or a close pipe's border and a grout line parallel to it just outside the "
        "pipe, make a confident pair (10 = off)")
    band_max_outer_return: float = _p(
        0.5, 0.0, 10.0, "colour input, full search (no track), grey pairs whatever their "
        "confidence: a pair is rejected when, beyond either border, the band profile returns "
        "more than this (and at most band_outer_return_max) of the way from the level "
        "outside the border to the band's level inside it (band.outer_returns, as "
        "proj_max_outer_return) and the band is at most band_outer_return_colour more "
        "coloured than the floor beyond (10 = off). Beyond a pipe's border lies the floor; "
        "beyond the side of a tile grout line lies the next tile, at the level of the tile "
        "inside the band: two grout-line sides around one tile, or a close pipe's border "
        "paired with a grout line, made confident pairs that every other test passed. "
        "Benchmark 640x480, seeds 1-12, clear and moderate water, final full-search grey "
        "pairs: 12 of 39 wrong or false ones returned 0.55-1.15 with a band colour contrast "
        "of -58 to 0 DN (9 on tiles, 3 on gravel); every correct one (7034) that returned "
        "more than 0.45 is on gravel (the pipe's shadow or a stone row beside it, lit stones "
        "beyond), and "
        "those returning 0.5-1.5 have the pipe's colour inside, 10.9 DN or more. Seeds 1-12, "
        "all waters: 11 wrong or false detections gone at 640x480 (3 now correct), 5 at "
        "320x240 (2 now correct), none lost, none added. Mono input: not applied (the colour "
        "tells the tile from the pipe)")
    band_outer_return_max: float = _p(
        1.5, 0.0, 100.0, "see band_max_outer_return: a return beyond this is not counted: the "
        "profile goes past the band's level by half a step, which the same tile on both "
        "sides of a grout line does not do (wrong ones at most 1.15); the floor beyond is "
        "another edge's side (a bright stone row, the light cone), correct pipes on gravel "
        "returned 2.0-2.7 with band colour contrasts of -39 to -6 DN")
    band_outer_return_colour: float = _p(
        5.0, -255.0, 255.0, "see band_max_outer_return: the rule applies to a grey pair whose "
        "band's centre (1/4, 1/2, 3/4 of the way across) is at most this [DN, "
        "colour_polarity sign] more coloured than the floor beyond either border "
        "(pairing.colour_band_contrast): a tile or floor between the borders, not the "
        "red-brown pipe (wrong ones -58 to 0 DN, correct pipes returning 0.5-1.5 at 10.9 DN "
        "or more; margin 5 DN each way, on seeds 1-12; held-out seed 13 frame 113, gravel at "
        "0.75 m, a correct pair returning 1.25 at 2.6 DN, is lost to it)")
    band_overshoot_min_sharpness: float = _p(
        0.75, 0.0, 10.0, "see band_max_overshoot_confident [1/px]: a border this sharp that "
        "overshoots is the side of a thin line (about 1); the dark rim of a close lit pipe is "
        "a softer step (about 0.5), which the band profile also shows as an overshoot, so only "
        "the overshoot of the sharp border counts (benchmark seed 2, 640×480: a close pipe's "
        "border paired with a grout line, wrong 23 → 16)")
    band_check_mixed_polarity: bool = _p(
        True, None, None, "a pair of a full search whose band is brighter than one side and "
        "darker than the other (no polarity_bonus) must pass band_min_salience whatever its "
        "confidence: a pipe on a floor is brighter or darker than both sides, so such a pair "
        "is either two unrelated edges of a shaded floor (the sides of two tile grout lines "
        "around one tile under the light cone's fall-off, with the stronger grout edge inside "
        "the band) or a border and an edge beyond the pipe; benchmark seeds 1+2: no correct "
        "detection of a confident pair failed it, 6 false or wrong ones did")
    pair_min_sharpness: float = _p(
        0.15, 0.0, 10.0, "min sharpness [1/px] of the softer border of a pair (stricter than "
        "min_sharpness for single lines): a pipe border paired with the soft edge of its own "
        "shadow on the floor, or with a soft shading edge, has one border near min_sharpness; "
        "a pipe's two silhouette edges are both blurred steps (about 0.3-0.6)")
    grey_pair_min_sharpness: float = _p(
        0.2, 0.0, 10.0, "pair_min_sharpness on the grey channel (the larger of the two "
        "applies): a pipe's silhouette edges in grey are blurred steps (benchmark seeds 1+2: "
        "the softer border of every correct grey pair at least 0.22 sharp), the soft edge of "
        "the pipe's shadow on sand or gravel, or a shading edge, 0.15-0.19 (9 wrong grey "
        "pairs of seeds 1+2, 3 at 640×480, 6 at 320×240); the colour channels are softer "
        "(JPEG's half-resolution chroma) and keep pair_min_sharpness")
    thin_partner_sharpness: float = _p(
        0.85, 0.0, 10.0, "a pair is rejected when its weaker border (smaller step) is at least "
        "this sharp [1/px], like the side of a thin line, and has less than "
        "thin_partner_step_ratio of the other border's step: a pipe border paired with a tile "
        "grout line (10 = off)")
    colour_vetoes_thin_line: bool = _p(
        True, None, None, "colour input: a grey pair with the pipe's colour between its "
        "borders (pairing.coloured_pair: each border's colour-opponent step has the "
        "colour_polarity sign towards the other border all along it, colour_step_consistency "
        "and min_step_contrast, and the band's centre is not less coloured than the floor "
        "beyond either border, thin_line_colour_min_interior) is not rejected as a border "
        "paired with the side of a thin line (thin_partner_sharpness, "
        "band_max_overshoot_confident). A thin line (tile grout, rope) lies on the floor, so "
        "a border paired with it has floor between them; but a pipe's lit side against a "
        "bright floor, in clear water, is a weak step as sharp as a thin line's side, and its "
        "dark rim, where the cylinder turns away from the light, or its shadow beside it "
        "overshoots in the band profile. The pipe is red-brown, the floor is not (benchmark "
        "seeds 1-4: 7 pipes fully in view on gravel at 0.9-1.9 m found, 6 of them lost and "
        "1 wrong before, at both sizes; no detection lost, no false or wrong one added)")
    colour_vetoes_band_overshoot: bool = _p(
        True, None, None, "colour input, full search, images at least pixel_scale_width "
        "wide: a grey pair of at most band_check_confidence with the pipe's colour between "
        "its borders (pairing.coloured_pair, as for colour_vetoes_thin_line) is not rejected "
        "by band_max_overshoot or band_max_roughness (band_min_salience and "
        "band_min_outer_salience still apply). Both are measured in units of the weaker "
        "border's step: a pipe's faint side (3-8 DN in grey) has its dark rim, where the "
        "cylinder turns away from the light, overshoot by 2-5 steps, and the coating's "
        "shading across the band is rough at that scale (1.8-2.0), as beside a thin line; "
        "the pipe is red-brown, the floor and a thin line on it are not (benchmark seeds "
        "1-12, 640x480: 5 pipes fully in view found, 1 wrong pair now correct, nothing "
        "lost; at 320x240 it found 16 more on seeds 1-11 but made 6 new wrong or false "
        "detections, so it runs at pixel_scale_width and above, a compromise)")
    thin_line_colour_min_interior: float = _p(
        -10.0, -255.0, 255.0, "see colour_vetoes_thin_line: min colour-opponent contrast "
        "[DN, colour_polarity sign] of the band's centre (1/4, 1/2, 3/4 of the way across, "
        "median over 16 stations) against the floor far_window_px beyond each border. The "
        "two sides of parallel grout lines a tile apart have colour steps of the pipe's sign "
        "(a dark grout line is less cyan than the tiles) but a tile between them: benchmark "
        "seed 2, 640x480, frame 1213, -48 DN, wrong without this test; a pipe's centre is "
        "redder than the floor unless a field joint and its shaded half cover it (seed 4, "
        "frame 1118: -5 DN); -255 = off")
    pair_colour_min_interior: float = _p(
        -60.0, -255.0, 255.0, "colour input, full search: a grey pair is rejected when the "
        "colour-opponent channel at its band's centre (1/4, 1/2, 3/4 of the way across, median "
        "over 16 stations) is more than this [DN, colour_polarity sign] below the floor "
        "far_window_px beyond either border (pairing.colour_outside): the red-brown pipe is "
        "beyond that border and the band is floor, a pipe's border paired with a grout line "
        "or a line of stones beside it. Benchmark seeds 1-4, final grey pairs at both sizes: "
        "every correct one at -43 DN or more (8 of 4603 below -25), 18 wrong or false ones at "
        "-62 to -155 (11 on tiles, 7 on gravel), all rejected by it; -255 = off")
    thin_partner_step_ratio: float = _p(
        0.4, 0.0, 1.0, "see thin_partner_sharpness: max step ratio weaker / stronger border")
    mixed_polarity_min_step_ratio: float = _p(
        0.27, 0.0, 1.0, "min step ratio weaker / stronger border of a pair whose band is "
        "brighter than one side and darker than the other (whatever its confidence and "
        "sharpness): a pipe's two borders are both pipe against floor, so when the floor's "
        "shading makes them differ in sign each still carries much of the pipe's contrast; a "
        "pipe's border paired with a faint floor edge beside it (the near side of a tile grout "
        "line, a gravel ridge) has the band on the floor, between the pipe and the floor edge, "
        "and that edge's step is the floor's faint texture (benchmark seeds 1-3, grey pairs of "
        "mixed polarity: 12 wrong ones at ratio 0.16-0.25, every correct one at 0.296 or more, "
        "most of them close pipes at 320×240 on tiles 2.7-3.8 m up, where the grout line's "
        "side is too blurred for thin_partner_sharpness); 0 = off")
    mixed_polarity_smooth_band: float = _p(
        0.5, 0.0, 10.0, "full search, grey channel, images at least pixel_scale_width wide: a "
        "pair that fails mixed_polarity_min_step_ratio is kept when its band is this smooth "
        "(pairing.band_smoothness: the band's median Weber texture, std / (mean + 1) of "
        "band_smooth_window_px of samples along the border, over the smaller of the floor's "
        "beyond the two borders). That rule rejects a pipe's border paired with a faint "
        "floor edge beside it, whose band is floor, as textured as the floor beyond; but a "
        "close dark pipe between a lit and a shaded stretch of gravel (0.5-0.6 m, the light "
        "cone's edge) has a faint border against the shaded floor too, and the pipe hides the "
        "gravel: its coated surface is uniform along its axis. Benchmark seeds 1-6 at 640x480, "
        "pairs at the pair tests such evidence could overrule: bands of floor (no pipe, pipe "
        "partly in view, or 30 px and more off) 0.67 or more (24 pairs), correct pipes median "
        "0.51 (34 pairs, 10 % under 0.35); "
        "1 more correct (seed 5, frame 1220: 0.45), no detection lost, none false or wrong "
        "more. Off below pixel_scale_width: at 320x240 it made seed 3's frame 531 (murky, "
        "0.43) wrong, a border 13 px off; a compromise, as partner_direct's, not a physical "
        "rule; 0 = off")
    band_smooth_window_px: float = _p(
        12.0, 2.0, 60.0, "see mixed_polarity_smooth_band: length [px, scaled] of the samples "
        "along the border whose std / mean is the local texture (gravel stones are 5-20 px)")
    mixed_polarity_max_sharpness: float = _p(
        0.7, 0.0, 10.0, "max sharpness [1/px] of the sharper border of a pair whose band is "
        "brighter than one side and darker than the other: the floor's shading differs that "
        "much across a pipe only at the edge of the light cone in turbid water, where "
        "backscatter blurs the pipe's silhouette (benchmark seeds 1-3: every correct "
        "mixed-polarity pair on gravel in moderate or murky water, both borders at most 0.69 "
        "sharp); a mixed-polarity pair with a border as sharp as the side of a thin line is a "
        "pipe's border (or a grout line's side) paired with the side of a grout line or a "
        "stone edge (14 false or wrong, 11 of them on tiles, none correct); 10 = off")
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
    colour_max_inside_texture: float = _p(
        0.7, 0.0, 100.0, "band_max_inside_texture on the colour channels (colour fallback "
        "and projection search; the smaller of the two applies): the colour-opponent channel "
        "cancels the shading that gives a pipe's grey band profile narrow structure (the lit "
        "cylinder's highlight, its dark rim), and the median along the band averages its "
        "growth patches out, so a ridge or valley inside of even half a border's step, with "
        "the floor's pattern as strong outside, is the floor: the sides of two tile grout "
        "lines several tiles apart (benchmark seeds 1+2: correct colour pairs with texture "
        "inside above 0.5 have less than 0.25 of it outside; the two false colour pairs, "
        "tiles, 0.88 and 0.98 with 0.76-1.06 of it outside; 100 = off)")
    polarity_bonus: float = _p(0.15, 0.0, 1.0, "score bonus when the pipe is brighter/darker "
                               "than both sides")
    partner_votes_ratio: float = _p(
        0.5, 0.05, 1.0, "one good border alone: Hough again within max_pair_angle_deg of it "
        "with this fraction of the vote threshold, to find the other border")
    partner_direct: int = _p(
        4, 0, 20, "partner search: at most this many of its Hough lines near-parallel to the "
        "good border at a pipe width from it are refined and tested although the screen "
        "dropped them (a long, faint border ranked under shorter texture lines; grey channel "
        "only, images at least pixel_scale_width wide; 0 = off)")
    partner_direct_support_ratio: float = _p(
        0.7, 0.0, 1.0, "see partner_direct: such a line is kept only with this fraction of "
        "the good border's support (the two borders of a pipe in view run the same length; "
        "a texture line the screen ranked low is short)")
    partner_edge: bool = _p(
        True, None, None, "partner search, grey channel, images at least pixel_scale_width "
        "wide: its Hough lines near-parallel to the good border at a pipe width from it that "
        "run too near the image's edge for the far windows (far_window_px beyond "
        "refine_search_px: about 25 px at 640 px width; the measurement dropped them, however "
        "strong their step) are measured with the side windows only, the far-window test "
        "skipped, and kept as partner_direct's lines (core.edge_partners): a pipe along the "
        "image's edge has its other border there (benchmark seeds 1-6 at 640x480: 2 more pipes "
        "fully in view correct, seed 3 frame 437 and seed 5 frame 336, borders 9-22 px from "
        "the edge, and 33 more pipes partly in view detected, all within 0.6 px; no detection "
        "lost, no false or wrong one more)")
    colour_partner: bool = _p(
        True, None, None, "colour input, grey channel, images at least pixel_scale_width "
        "wide, full search: when one good border alone was found (after the partner search), "
        "a refined line that fails only the step-fraction, sharpness or far-window test (within "
        "the colour_partner_* limits; support, step contrast, length and the image-border "
        "test as for every line) may be its partner when the pair has the pipe's colour "
        "between its borders (pairing.coloured_pair) and a band colour_partner_min_colour "
        "more coloured than the floor beyond both borders, and the line has "
        "partner_direct_support_ratio of the other border's support (both borders of a pipe "
        "in view run the same length; pairing.colour_partner_pair); every pair test applies. "
        "Those three tests tell a border from a thin line's side "
        "or texture on the grey channel alone; a close pipe's dark rim, its lit side against "
        "a bright floor or bright stones beside it make its border fail them, and the colour "
        "tells it from tile grout lines and floor edges. Benchmark 640x480, seeds 1-14, all "
        "waters: the 28 pairs it made (all correct) had relaxed lines of step fraction "
        "0.21-0.86, sharpness 0.57-1.88, far-window ratio 0.107-2.57, 0.70-1.0 of the other "
        "border's support and band colour contrasts of 17-113 DN; a tile grout-line pair had "
        "far ratio 0.075 at -4 DN (seed 7 frame 684), a line along growth inside a pipe "
        "partly in view 0.53 of the other border's support (seed 8 frame 590, 5-9 px off). "
        "With the limits below: 9 more correct detections (7 in clear or moderate water), 3 "
        "wrong ones fewer, none lost, none added; 320x240 unchanged. Also lets "
        "partner_direct keep a line with colour_partner_support_ratio of the good border's "
        "support when the pair is so coloured. False = off")
    colour_partner_min_fraction: float = _p(
        0.15, 0.0, 1.0, "see colour_partner: the step fraction (min_step_fraction for other "
        "lines) a colour-verified partner needs: bright stones or growth beside a border "
        "widen the profile's range (correct partners 0.21 and up)")
    colour_partner_max_sharpness: float = _p(
        2.0, 0.0, 10.0, "see colour_partner: the sharpness (max_sharpness for other lines) "
        "a colour-verified partner may have [1/px]: a pipe's dark rim makes its border "
        "sharp for its side-window step (correct partners up to 1.88; the sides of tile "
        "grout lines beside the pipe 1.9-4)")
    colour_partner_min_far_ratio: float = _p(
        0.1, 0.0, 10.0, "see colour_partner: the far-window step ratio (min_far_step_ratio "
        "for other lines) a colour-verified partner needs: the lit pipe 12-20 px inside a "
        "border can be as bright as the floor beyond (correct partners 0.107 and up; a tile "
        "grout line's side 0.075: a thin margin, colour_partner_min_colour rejects that "
        "pair too)")
    colour_partner_min_colour: float = _p(
        5.0, -255.0, 255.0, "see colour_partner: the band of a pair with a colour-verified "
        "partner must be this much more coloured than the floor beyond both borders [DN, "
        "colour_polarity sign, pairing.colour_band_contrast] (correct pairs 17-113 DN, a tile "
        "grout-line pair -4 DN; coloured_pair alone admits -10 DN. With no limit, two murky "
        "pipes at 1.0 and 4.0 DN were found too)")
    colour_partner_support_ratio: float = _p(
        0.5, 0.0, 1.0, "see colour_partner and partner_direct: a partner_direct line under "
        "partner_direct_support_ratio of the good border's support is kept with this ratio "
        "when the pair is colour-verified (colour_partner): the far end of a close pipe's "
        "border in the light cone's shade loses stations (correct partners at 0.67-0.68 of "
        "the good border's support)")
    dedupe_prefer_ok: bool = _p(
        True, None, None, "two refined lines that coincide (within 1 degree and 2 px: two "
        "Hough lines refined onto one border) with the same support: the one that passes "
        "the per-line tests is kept (measure.dedupe). Their test values differ by the "
        "stations' positions along the line (seed 7 frame 495: sharpness 1.53 and 1.09, "
        "support 0.97 both); before, the first measured was kept and the border could not "
        "pair. Images at least pixel_scale_width wide: at 320x240 (seeds 1-14) it gave 2 "
        "more correct detections and 1 wrong one less but 1 new wrong one (seed 3 frame 394, "
        "a pipe partly in view, 5.7 px off). False = off")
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
    strip_polish_support_slack: float = _p(
        0.05, 0.0, 0.3, "see strip_polish: a re-located border that passes the per-line "
        "tests with a larger |step| also replaces the border when its support is less than "
        "this much smaller (0 = off: only a larger support replaces it). A refined Hough "
        "line crossing the true border at 1-2 deg collects edge points of the border along "
        "one half and of stones or the rim beside it along the other, as many stations as "
        "the border itself, so support does not tell them apart; its side windows straddle "
        "the border where it has left it, so its median step is smaller (benchmark 640x480, "
        "seeds 1-10: 3 wrong made correct, supports 0.62 -> 0.62, 0.42 -> 0.40, 0.57 -> "
        "0.55, steps 10.8 -> 11.8, 11.9 -> 19.7, 32.4 -> 34.9 DN, the borders then within "
        "0.8 px; margin 0.03 over the 0.02 needed). Images at least pixel_scale_width wide "
        "only: at 320x240 the strip line of a close pipe's border (0.9 m, gravel) moved "
        "onto its dark rim, 4 px off, with a larger step at 0.04 less support")
    segment_polish: int = _p(
        6, 0, 64, "images at least pixel_scale_width wide: after strip_polish, each border of "
        "a full-search pair is re-located on strip projections cut into this many segments "
        "along it (polish.segment_refine: rotations within ±segment_polish_angle_deg, shifts "
        "within ±segment_polish_shift_px; a line's score is the length-weighted mean of the "
        "segments' |step| [DN], each segment's step of its own sign; 0 or 1 = off). Where "
        "bright green growth patches or a light field joint touch the silhouette over part of "
        "its length, the floor-to-pipe step there has the other sign than along bare coating: "
        "the signed projection of strip_polish averages it to about 0, and the stations' edge "
        "points (±refine_search_px) follow the growth's inner edge a few px inside, so the "
        "border is refined 1-3 deg tilted, 3-12 px off at one end. The re-located line "
        "replaces the border when its score is segment_polish_min_gain of the border's and, "
        "measured with the edge search ±segment_polish_search_px, it passes the per-line "
        "tests with at least the support of the border measured the same way and turns at "
        "most segment_polish_max_turn_deg from the re-located line (benchmark "
        "seeds 1-14 at 640x480, all waters: 7 wrong detections made correct, 5 of them of "
        "pipes fully in view, the borders then within 0.1-1.4 px; no correct detection "
        "lost, no new false or wrong; 15 of 9733 correct detections moved, 12 nearer the "
        "truth, offset p95 0.782 -> 0.780 px). Images narrower than pixel_scale_width: off "
        "(their borders are polished by polish_borders)")
    segment_polish_angle_deg: float = _p(
        3.0, 0.25, 10.0, "see segment_polish: rotation range [deg] about the chord's midpoint "
        "(steps of proj_refine_angle_deg)")
    segment_polish_shift_px: float = _p(
        6.0, 1.0, 40.0, "see segment_polish: shift range [px, scaled]")
    segment_polish_min_gain: float = _p(
        1.1, 1.0, 10.0, "see segment_polish: min score of the re-located line / score of the "
        "border (the best line of a correct border is the border itself: ratio 1.000 at the "
        "median, 1.04 at p99, 1.16 at most over 1285 borders of 700 correct detections of "
        "seeds 1-14; the 7 wrong borders re-located: 1.135-1.80; above the gain, the "
        "support and turn tests decide)")
    segment_polish_search_px: float = _p(
        1.5, 0.5, 10.0, "see segment_polish: edge search half-width [px, scaled] of the "
        "measurements of both lines (the growth's inner edge 3 px inside stays outside it)")
    segment_polish_max_turn_deg: float = _p(
        1.0, 0.0, 90.0, "see segment_polish: max angle [deg] between the re-located line and "
        "its measurement: the stations' edge points must confirm the projection's line (the "
        "7 wrong borders re-located: 0.04-0.64 deg, the 15 correct ones moved: at most 0.76; "
        "on two short borders across an image corner of pipes partly in view, seed 7 frame "
        "914 and seed 10 frame 266, the segments followed the soft shading of the pipe's lit "
        "side and the measured line turned 1.28 and 1.58 deg, 7.7 and 8.7 px off; 90 = off)")
    inlier_polish: bool = _p(
        True, None, None, "images at least pixel_scale_width wide: after segment_polish, each "
        "border of a full-search pair is re-located on the straight line with the most "
        "stations' edge points near it (polish.inlier_search: of the lines within "
        "±inlier_polish_angle_deg and ±inlier_polish_shift_px of the border, the one with the "
        "most of its n_stations profiles whose strongest gradient within ±refine_search_px "
        "lies within inlier_polish_tol_px of it, a fine Hough transform of the edge points) "
        "when that line has inlier_polish_min_gain more stations than the border, measured "
        "from it (edge search ±segment_polish_search_px) stays within "
        "inlier_polish_max_drift_px of it and passes the per-line tests "
        "(inlier_polish_partner_limits). The Tukey refit of a Hough line is a local optimum: "
        "where growth patches or a field joint touch the silhouette, or stones lie along it, "
        "the border was refined through the silhouette over part of its length and along the "
        "growth's inner edge or the stones over the rest, 0.6-2.2 deg tilted, 3-10 px off at "
        "one end (wrong detections, strip_polish and segment_polish kept it); the silhouette "
        "is straight and sharp over the whole chord, so its edge points lie on one line (the "
        "tilted border's within 0.5 px at 3-11 of 40 stations, the silhouette's at 14-35). "
        "Benchmark seeds 1-26 at 640x480, all waters, against round 9: 17 more correct "
        "detections (clear 4, moderate 7, murky 6), none lost, false+wrong 122 -> 100 of "
        "39000; 177 borders re-located, their median offset from the truth 0.86 -> 0.40 px "
        "(88 nearer by more than 0.3 px, 6 farther), the 127 of them within 1.5 px before "
        "within 1.52 px after. Grey channel only: on the colour-opponent channel the pipe's "
        "colour edges are soft (10-12 of 40 stations within 0.5 px), and on tiles a line along "
        "tile edges beside a correct colour-fallback border won (seed 3 frame 850, seed 9 "
        "frame 716: made wrong, 1.7 -> 3.5 and 0.6 -> 8.6 px; 2 made correct, seed 21 frame "
        "1155 and seed 22 frame 783, raw images). False = off")
    inlier_polish_angle_deg: float = _p(
        3.0, 0.25, 10.0, "see inlier_polish: rotation range [deg] about the chord's midpoint "
        "(steps of proj_refine_angle_deg; the tilted borders: 0.2-2.2 deg)")
    inlier_polish_shift_px: float = _p(
        8.0, 1.0, 40.0, "see inlier_polish: shift range [px, scaled] (steps of 0.25 px; the "
        "tilted borders: up to 8.3 px off at the chord's midpoint, seed 22 frame 783)")
    inlier_polish_tol_px: float = _p(
        0.5, 0.05, 10.0, "see inlier_polish: a station counts for a line when its edge point "
        "lies within this of it [px]. A sharp silhouette's edge points lie within it; on "
        "gravel, lines through stones collect edge points within inlier_tol_px (1 px) at "
        "9-24 of 40 stations (the tilted borders), and with 1 px the best of the ~4000 lines "
        "searched was a line across a correct border 5-7 stations ahead of it (seed 2 frame "
        "606: made wrong, 0.2 -> 4.1 px; seed 3 frame 1086: 0.2 -> 2.1 px); with 0.5 px they "
        "are 1-2 stations ahead")
    inlier_polish_min_gain: float = _p(
        0.15, 0.0, 1.0, "see inlier_polish: min gain in stations of the searched line over the "
        "border, as a fraction of n_stations (6 of 40; the 22 borders of seeds 1-26 it moved "
        "from more than 3 px off to within 3 px: 6-25). With 0.1 (4 of 40), on seeds 1-5, "
        "twice as many borders were re-located (98 against 47, without the drift test and "
        "the grey-channel gate), none more made correct, and seed 4 frame 1320's correct "
        "border 0.6 -> 2.6 px")
    inlier_polish_max_drift_px: float = _p(
        2.0, 0.0, 100.0, "see inlier_polish: max distance [px, scaled] of the measured line from "
        "the searched one at the ends of its chord: the refit of edge points that cover part "
        "of the chord only can tilt (seed 4 frame 1320: 4.4 px, the border 0.6 -> 2.6 px off "
        "the truth; seed 5 frame 1020: 2.3 px, 0.4 -> 1.7 px; the 22 borders made correct: at "
        "most 1.85 px)")
    inlier_polish_partner_limits: bool = _p(
        True, None, None, "see inlier_polish: the re-located border may pass the per-line "
        "tests with the colour_partner_* limits of the step fraction, sharpness and far-window "
        "ratio (Measured.partner_ok): it is the border of a pair already accepted, on a line "
        "with many more stations' edge points; bright growth beside a silhouette widens the "
        "profile's range (step fraction 0.21 and 0.25, seed 20 frame 1352, seed 26 frame 951), "
        "a pipe's dark rim makes it sharp (1.27 there, 1.49 seed 4 frame 1202), its lit "
        "inside can be as bright as the floor (far ratio 0.24, seed 4 frame 819; 9 of the 177 "
        "re-located borders of seeds 1-26). False: the per-line tests' own limits")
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
    proj_flatten_px: float = _p(
        48.0, 0.0, 200.0, "the projected level image minus its Gaussian blur of this sigma "
        "[px of the level, about proj_width_px wide] (0 = off): the light cone's shading "
        "(in the minus-blue channel the image's edges are up to 25 DN brighter than its "
        "centre) varies along every projection line, so the step filter's robust spread, "
        "the noise proj_min_snr is measured against, was mostly the shading's slope, not the "
        "floor's texture (far pipes' weaker borders at 3.8-4.8 spreads), and lines clipped by "
        "the image's corners average another part of the cone than their neighbours (steps "
        "at the image's top and bottom that took candidate slots). A far pipe is 8-12 px "
        "wide at the level, far narrower than the blur. Benchmark seeds 1-4 at 640×480: "
        "15 more correct (3 of them far pipes in moderate water, most others in murky "
        "water), no more false or wrong, the same wrong with 64 (fewer correct); 40 gave 1 "
        "more wrong, 24 four more (close pipes' borders paired with growth edges inside "
        "them, murky pipes 3.5 px off)")
    proj_linear_pass: bool = _p(
        True, None, None, "when the projection search finds no pair and the grey search found "
        "no good border (a far pipe gives none), on images at least pixel_scale_width wide: a "
        "second pass with the light cone's shading estimated as the Gaussian-weighted "
        "least-squares plane about each pixel (first-order normalised convolution, same "
        "proj_flatten_px) instead of the weighted mean, on the level image and, upsampled, on "
        "the full-resolution channel its borders are refined and measured on. The weighted mean "
        "lags behind the shading where it slopes, most near the image's edges, where the kernel "
        "is cut off on one side and in the minus-blue channel the cone's shading rises steeply: "
        "a residual ramp of 4-13 DN over the 10 level px (40 px) on the inner side of a "
        "pipe near the edge, which adds to the step of the pipe's inner border and takes from "
        "its outer one. In all 27 far pipes (3.3-4 m, moderate water, seeds 1-26 at 640x480) "
        "that were not found (no_pipe) the weaker border was the outer one, at 0.2-5.6 robust "
        "spreads in the projection (inner 5.0-10.9), so that the pair was no candidate (23) or "
        "a border failed the per-line or pair tests (4; seed 19 frame 565: 3.3 DN against "
        "proj_min_step_contrast 3.5); with the plane 1.1-8.6 (inner 6.6-14.1), the true pair "
        "among the proj_max_candidates best in 22 (the best in 20). A second pass, not a "
        "replacement: "
        "the plane in the first pass (both flattened alike) found 42 more pipes on seeds 1-3, "
        "lost 3 and made 11 more false or wrong (close pipes' borders paired with growth "
        "edges inside them, sand ripples), as its lower noise lets more through every "
        "threshold set with the mean. Benchmark seeds 1-26 at 640x480, all waters, tracking off, "
        "with proj_linear_min_width_px and proj_linear_max_width_px: 75 more correct (19 far "
        "pipes in moderate water, 56 pipes at 2.5-3.1 m in murky water, mostly on tiles), none "
        "lost, false + wrong 122 -> 131: one false (seed 3 frame 1083, a sand ripple in clear "
        "water at 1.9 m, 37 px wide) and 8 wrong, pipes found with a border 3.1-7.2 px off (seed 9 "
        "frame 530, seed 10 frame 367, seed 23 frame 1347, seed 25 frame 146: far pipes at the "
        "image's edge in moderate water; seed 13 frame 86, seed 18 frame 982, seed 22 frame "
        "1131: murky tiles at 2.8-3.1 m; seed 19 frame 766: murky gravel, a pipe partly in view "
        "paired 50 px off): a TRADE; 320x240 unchanged (no projection search there)")
    proj_linear_max_width_px: float = _p(
        48.0, 0.0, 2000.0, "max width of a pair of the proj_linear_pass [px at "
        "pixel_scale_width, scaled] (0 = max_width_px): a far pipe's, the 0.2 m pipe at 2.7 m "
        "or more (f 0.2 / (h - r), f = 615 px at 640 px width): the pairs gained were 31-47.5 "
        "px wide; without a limit, close murky pipes at 1.5-1.7 m were paired 69 and 88 px "
        "wide with a border on growth or a field joint, 4-12.5 px off (seed 1 frame 640, seed 2 "
        "frame 260); nearer pipes' borders are stronger and the other searches' task")
    proj_linear_min_width_px: float = _p(
        26.0, 0.0, 2000.0, "min width of a pair of the proj_linear_pass [px at "
        "pixel_scale_width, scaled] (0 = off): the 0.2 m pipe at 4 m seen 35 deg off the "
        "optical axis is 26 px wide, the narrowest pipe gained 31 (seed 25 frame 271, 3.9 m); "
        "without it, five false or wrong pairs 16.4-22.5 px wide between stones on gravel at "
        "0.65-1.6 m (seed 4 frames 352 and 979, seed 6 frame 485, seed 8 frame 1193, seed 9 "
        "frame 702): the band between two chance chains of stones differs from both flanks "
        "at 47-80 % of 24 stations along it (both with the pair's sign), a far pipe's at "
        "70-100 %: a sign test along the band does not tell them apart")
    proj_step_px: int = _p(
        2, 1, 10, "half-width of the step filter on a projection profile [px of the level]")
    proj_min_snr: float = _p(
        5.0, 0.0, 100.0, "min step of a candidate pair's weaker border in its projection "
        "profile over the robust spread (1.48 MAD) of the steps of all projections "
        "(benchmark at 640×480: 4 gave 2 false and 2 more wrong detections, 4.5–6 none)")
    proj_faint_pair_snr: float = _p(
        4.5, 0.0, 100.0, "a candidate pair whose weaker border stands between this and "
        "proj_min_snr robust spreads is kept too (after every stronger candidate; 0 = off) when "
        "its band is wider than 4 proj_step_px at the level (8 level px, 32 px at 640 px "
        "width), so that the projection's test for a step inside the band as strong as the "
        "weaker border has run on it (the two border steps' filter windows do not reach into "
        "the band's middle), and its borders are measured on their strip lines "
        "(proj_weak_border_strip_line), not the refit on the few stations that found such a "
        "faint edge. A far pipe at 3.5-4 m in moderate water has its weaker border at 4.57-4.91 "
        "spreads, its band 9-10 level px. proj_min_snr 4.5 for every pair (with "
        "proj_faint_min_gradient; seeds 1-6 at 640×480): 25 more correct, 4 more wrong: bands "
        "of 4-6 level px inside a close pipe or between stones (seed 4 frame 1166, seed 6 frame "
        "485), a far border refitted 3.4 px off while its strip line was 0.1 px off (seed 1 "
        "frame 1173) and a murky pipe's borders 2.3 and 3.5 px off (seed 1 frame 16, 0.6 and "
        "1.1 on the strip lines). As here: 26 more correct (5 far pipes at 3.5-4 m in moderate "
        "water, 21 pipes in murky water), none lost, no false or wrong detection more. Margins: "
        "the band width is 1 level px from the narrowest far pipe (9) and 2 from the widest of "
        "the wrong bands (6); 4.0 found 10 more murky pipes but made 3 detections wrong, wide "
        "pairs at 4.03-4.33 spreads (close pipes; seed 1 frame 640, seed 2 frame 209, seed 6 "
        "frame 1431): 4.5 lies in the gap 4.33-4.57 between them and the far pipes, 0.07 from "
        "the weakest far pipe. Held-out seeds 7-10 (never looked at while deciding), "
        "640×480, against 0: 13 more correct (4 far pipes in moderate water, 9 in murky "
        "water), none lost, 2 more wrong, both on gravel in murky water at 1.4-1.6 m (seed 7 "
        "frame 881: a faint pair 37 px wide with one border 56 px off; seed 8 frame 1048: a "
        "border 3.1 px off, at the 3 px limit); the band width does not tell them apart")
    proj_max_candidates: int = _p(3, 1, 20, "candidate pairs of the projection search refined")
    proj_min_step_contrast: float = _p(
        3.5, 0.0, 255.0, "min_step_contrast of a projection border [DN], in its per-line test "
        "and in its pair's confidence (which reaches 1 at 1.5 times it): a far pipe at 3.5-4 m "
        "in moderately turbid water differs from the floor by only 4-6 DN in the minus-blue "
        "channel, and min_step_contrast (5 DN, set against the faint texture edges a Canny "
        "line can follow) rejected its borders; a projection border has already passed "
        "proj_min_snr robust spreads along its whole length, a texture edge does not "
        "(benchmark seeds 1-4 at 640×480: 15 more correct, 3 of them far pipes, the same false "
        "and wrong detections with any value from 2.5 to 4; 5 = as min_step_contrast)")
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
    proj_faint_min_gradient: float = _p(
        0.7, 0.0, 255.0, "a projection border whose stations found its edge at fewer "
        "than 3 of them (no measurement at all) is measured again with this "
        "proj_edge_min_gradient [DN/px] (0 = off), when neither border of its pair has a step "
        "of proj_strong_step or more: the smoothed gradient (2 proj_smooth_px + 1 = 5 px) of a "
        "border of s DN is at most s / 5 DN/px, so proj_edge_min_gradient 1.0 needs 5 DN at "
        "every station while the contrast floor proj_min_step_contrast admits 3.5 DN (0.7 = 3.5 "
        "/ 5); a far pipe's border at 3.9-4 m in moderate water (5-7 DN) reached it at 2 of 12 "
        "stations, so it had no measurement, and 0.7 at 9-10, the strip line within 1.5 px of "
        "the truth. Only for such a border: 0.7 for every projection border changed the "
        "measurements of others (seeds 1-5: 7 correct murky pipes lost, 4 more wrong). A pair "
        "with a strong border is a close or clear-water pipe, where a border the stations miss "
        "at 1 DN/px is no blurred border but texture or a growth patch (seed 2 frame 1322: a 31 "
        "DN border paired with a 10 DN edge inside the pipe, 57 px off). Benchmark seeds 1-6 at "
        "640×480: 19 more correct (3 far pipes at 3.9-4 m in moderate water, 16 pipes at "
        "1.8-2.8 m in murky water), none lost, no false or wrong detection more; 320×240 "
        "unchanged (no projection search there)")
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
    proj_strong_step: float = _p(
        20.0, 0.0, 255.0, "a projection border whose step is at least this [DN] must have "
        "the support proj_strong_min_support (255 = off): the stations of a faint border "
        "lose its edge to the floor's texture (far pipes, 4-10 DN: support 0.4-0.8), but a "
        "strong step is found at every station where it exists, so a strong border found at "
        "fewer of them follows an edge over part of the line only: a close pipe's border "
        "paired with the edge of a growth patch inside the pipe, or a border that leaves the "
        "image (benchmark seeds 1-4 at 640×480: projection borders of 20 DN or more have "
        "support 0.83-1 in correct pairs, 0.5-0.67 in 4 wrong ones of close pipes, which it "
        "removes; 15 DN loses 2 correct pipes in murky water)")
    proj_strong_min_support: float = _p(
        0.7, 0.0, 1.0, "see proj_strong_step: the support a strong projection border needs "
        "(of proj_stations = 12 stations, 9; every correct strong border had 10 or more)")
    proj_full_support_snr: float = _p(
        8.0, 0.0, 100.0, "a projection border's support (per-line test, pair score and "
        "confidence) is at least its candidate pair's projection SNR (proj_min_snr) over "
        "this, at most 1 (0 = off, station support only): the stations measure a 4-6 DN far "
        "border each on 1/proj_stations of its length and lose it to the floor's texture at "
        "most of them (support 0.25-0.42 with the strip line within 2 px of the truth), "
        "while the projection measured it along its whole length (benchmark seeds 1-5 at "
        "640×480, with proj_weak_border_strip_line: 20 more correct, 5 far pipes at 3.8-4 m "
        "in moderate water, 15 pipes at 1.8-2.8 m in murky water; no false or wrong "
        "detection more, 320×240 unchanged; 7 gave the same detections on every seed)")
    proj_weak_border_strip_line: bool = _p(
        True, None, None, "with proj_full_support_snr: a projection border whose refit "
        "line has a station support under min_support (so it passes on its projection SNR) "
        "takes the measurement of the strip line itself when that passes: the refit on the "
        "few stations that found the faint edge drifts, the strip line averages the whole "
        "border (benchmark at 640×480: without it 4 of the new pairs, murky pipes at 1.8-2.7 "
        "m, had a border 3-4.5 px off)")
    proj_support_length: bool = _p(
        True, None, None, "a projection border whose support was raised to its pair's "
        "projection SNR (proj_full_support_snr) also has that share of its chord as its "
        "length in the min_border_length_px test (images at least pixel_scale_width wide): "
        "the few stations (3-4 of 12) that find a far or murky pipe's faint border lie "
        "together along the part of it where its step is strongest (seed 1 frame 697: 8.5 and "
        "5 DN on the two halves of its chord), an inlier span of 41-60 px, while the "
        "projection found the step along the whole chord (credited 175-234 px in moderate "
        "water, the strip lines 0.5-0.9 px from the truth). Such a border is strip-refined "
        "again from its partner's direction (projection.refine_along, as an anchored pair's "
        "partner): its few inliers do not fix "
        "its angle, and the coarse projection's, 3 deg off on seed 2 frame 436, left it 6.7 "
        "px off (1.8 after). Only when the partner's own inliers span min_border_length_px "
        "and it passes min_support on its own stations (station_support; 6-8 of 12 in the "
        "pairs gained, 4 in a wrong one: seed 18 frame 700, a close pipe at the image's edge "
        "in murky water, its partner 4.4 deg off); else the pair is rejected, as before. "
        "Benchmark seeds 1-18 at 640x480, all waters, tracking off: 6 more correct (3 far "
        "pipes at 3.3-4 m on gravel in moderate water: seed 1 frame 697, seed 2 frame 436, "
        "seed 15 frame 144; 3 pipes at 2.2-2.5 m in murky water), none lost, no false or "
        "wrong detection more. No projection search at 320x240")
    proj_support_length_max_width_px: float = _p(
        80.0, 0.0, 2000.0, "proj_support_length applies only to a pair at most this wide "
        "[px at pixel_scale_width, scaled] (0 = no limit): a faint border found at a few "
        "stations is a far or murky pipe's, whose silhouette is narrow (the 0.2 m pipe is "
        "f 0.2 / h px wide, 80 px at 1.5 m); a close pipe's borders are strong, and a short one "
        "beside a wide band is floor texture. The pairs gained were 36-61 px wide (far gravel "
        "pipes in moderate water 36-41 px, murky 50-61 px); a pair 122 px wide was a wrong "
        "detection (held-out seed 19 frame 1318: a murky pipe at 0.83 m, partly in view, its one "
        "visible border paired with a short line; found after round 9 was measured there)")
    proj_keep_strip_line: bool = _p(
        True, None, None, "a projection border is also measured on the strip-refined line "
        "itself (no refit), and that measurement is taken when it passes the per-line tests "
        "with a larger support (the refit on proj_stations profiles of a faint border drifts "
        "by 2-4 px; benchmark at 640×480, seed 1: 2 more correct far pipes, offset p95 0.78 → "
        "0.69 px, no more wrong)")
    proj_anchor_min_px: float = _p(
        3.0, 0.0, 100.0, "a projection pair is checked against the border the grey "
        "Canny/Hough search found alone (its single_border, measured on n_stations "
        "full-resolution edge profiles, 0.0-0.5 px from the truth in every correct "
        "projection detection that had one): when that border lies more than this, and at "
        "most proj_anchor_max_px, from the nearest border of the pair (the larger distance "
        "of its two extreme edge points from that border's line), the two measurements of "
        "one border contradict each other. The strip projection of a border with growth, a "
        "field joint or stones along it, or along the image's edge, tilts by 1-8 deg, and "
        "the projection pair with it. The pair is then replaced by the grey border "
        "(measured on the projection channel on its own line) and its partner strip-refined "
        "again from the grey border's direction (within proj_angle_step_deg), when that "
        "pair passes the pair tests; else it is rejected (a wrong border is worse than a "
        "miss). Benchmark seeds 1-12 at 640×480, all waters: in the 251 correct projection "
        "detections with a grey single border, it was at most 2.88 px from a border of the "
        "pair; in the wrong ones 3.8, 7.1 and 17.1 px (seed 2 frame 475 and seed 3 frame 453 "
        "now correct, seed 9 frame 952 now no detection) [px at 640 px width]")
    proj_anchor_max_px: float = _p(
        20.0, 0.0, 1000.0, "see proj_anchor_min_px: a grey single border farther than this "
        "from both borders of a projection pair is not taken for one of them (a line "
        "elsewhere on the floor or the pipe's other border) and does not change the pair. "
        "Seeds 1-12 at 640×480: no projection pair had its grey border between 2.88 and 40 "
        "px away other than the three wrong ones of proj_anchor_min_px; beyond 20 px two "
        "more wrong ones (40 and 97 px; with 1000: one correct, one no detection), while "
        "1040 grey single borders were no pipe border (floor lines, no pipe in view) "
        "[px at 640 px width]; <= proj_anchor_min_px = off")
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
