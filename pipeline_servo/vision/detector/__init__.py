r"""Pipeline border detector: Canny + Hough, pairing, sub-pixel refinement, tracking (Sec. 5.2).

The paper extracts the two borders of the pipeline with the Hough transform (Fig. 9). This package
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
   (``polish_borders``, :func:`~.polish.polish`): measured again on profiles sampled
   (bicubic) at the pixel spacing of a ``pixel_scale_width`` image, with the search window and
   inlier tolerance of that size, so that at 320×240 a pipe's dark rim, field joints and growth
   patches 2–5 px inside no longer pull a border off the rim.
5. **Per-line tests** (distractor rejection): support (fraction of stations with an inlier edge
   point), step contrast between side windows 3–10 px away, step fraction (step / profile range),
   sharpness in ``[min_sharpness, max_sharpness]`` (soft shadow edges are too soft, the sides of
   thin grout lines or ropes too sharp for their step), the far-window step (12–20 px: a border's
   step persists, a thin line's does not), opposite-polarity twins closer than
   ``thin_line_max_px`` (both sides of a thin line; at 640 px width and more the twin must
   have ``thin_line_twin_support_ratio`` of the line's support: a pipe's shadow edge or
   stones beside its border are shorter), lines along the image border. Pixel
   distances tuned at 640 px width (side and far windows, NMS distance, band step) are scaled
   with the image width (``pixel_scale_width``; the near side window not below
   ``side_window_min_px``): at 320×240 a pipe's dark rim and its lit inside fit within the
   unscaled side windows, which then measured the inside's shading instead of the border.
6. **Pairing**: near-parallel (``max_pair_angle_deg``) after undistortion, converging no faster
   than the borders of a straight pipe whose axis is tilted ``pair_max_axis_tilt_deg`` out of
   the image plane (they meet at the axis's vanishing point), not crossing inside the
   image, apparent width in range (and within ``track_width_tolerance`` of the tracked width), no
   other good parallel line strictly between them (the pair would be a border and a shadow edge),
   the pipe brighter or darker than both sides (score bonus), on the grey channel a step that
   mostly keeps its sign along each border (``grey_step_consistency``: ``|median(step)| /
   median(|step|)``; a line chained from the edges of unrelated stones flips it at random, which
   gave pairs on gravel with no pipe in view; else the colour steps keep their sign,
   ``colour_step_consistency``, or, on colour images at least ``pixel_scale_width`` wide,
   each inconsistent border of at least ``grey_step_runs_min_support`` changes the sign at
   most ``grey_step_max_sign_changes`` times along it and the band is
   ``grey_step_runs_min_colour`` more coloured than the floor beyond both borders: a field
   joint or growth patch along a close pipe's border, or bright gravel beside part of it,
   gives long runs of one sign; a line crossing the border at a few degrees is near an edge
   over part of its length only, and a line along growth patches inside the pipe has the
   pipe beyond it), and, for pairs of confidence up to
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
   between two grout-line edges; a pipe hides the floor) and when a border at least
   ``band_overshoot_min_sharpness`` sharp overshoots (``band_max_overshoot_confident``: it is
   the side of a thin line: two grout-line sides around one tile, or a grout line just
   outside a close pipe), on colour input when, beyond either border, the band profile
   returns to the band's level (``band_max_outer_return`` up to ``band_outer_return_max``
   of the way, :func:`~.band.outer_returns`) and the band is no more coloured than the floor
   beyond (``band_outer_return_colour``: the next tile beyond a grout line's side, a tile
   inside the band; beyond a pipe's border lies the floor, and a pipe is red-brown), and a
   pair whose band is brighter than one side and darker than
   the other must pass ``band_min_salience`` whatever its confidence
   (``band_check_mixed_polarity``).
   The softer border of a pair must be ``pair_min_sharpness`` sharp, on the grey channel
   ``grey_pair_min_sharpness`` (a border paired with the soft edge of its own shadow), and a
   weak border as sharp as a thin line's side is not paired with a much stronger one
   (``thin_partner_sharpness``, ``thin_partner_step_ratio``: a pipe border and a grout line).
   A pair whose band is brighter than one side and darker than the other needs its weaker
   step to be ``mixed_polarity_min_step_ratio`` of the stronger, however sharp (a pipe's
   border paired with a faint floor edge beside it, the band on the floor between them;
   kept, on the grey channel of images at least ``pixel_scale_width`` wide, when the band is
   ``mixed_polarity_smooth_band`` smoother than the floor beyond both borders: the pipe hides
   the gravel, a close dark pipe's border against shaded floor is faint too), and
   neither border sharper than ``mixed_polarity_max_sharpness``: the floor's shading differs
   that much across a pipe only at the light cone's edge in turbid water, where the pipe's
   silhouette is blurred; a sharper border is the side of a grout line or a stone edge.
   On colour input a grey pair with the pipe's colour between its borders
   (``colour_vetoes_thin_line``: both borders' colour-opponent steps point into the band,
   and its centre is not less coloured than the floor beyond them by more than
   ``-thin_line_colour_min_interior``) is exempt from the two thin-line rules
   (``thin_partner_*``, ``band_max_overshoot_confident``), and on images at least
   ``pixel_scale_width`` wide from ``band_max_overshoot`` and ``band_max_roughness``
   (``colour_vetoes_band_overshoot``: measured in units of a faint border's step, a pipe's
   dark rim overshoots and its shading is rough): in clear water a pipe's lit side
   against a bright floor is a weak, sharp step whose dark rim or shadow overshoots like a
   grout line's side, but the pipe is red-brown and the floor is not. Conversely, in a
   full search a grey pair whose band's centre is more than ``-pair_colour_min_interior``
   less red than the floor beyond either border is rejected: the pipe lies beyond that
   border and the band is floor (a border paired with a grout line or stones beside it).
   If only one good border was found, a
   **partner search** repeats the Hough within ``max_pair_angle_deg`` of it with a lower vote
   threshold (short or weak second border); on the grey channel of images at least
   ``pixel_scale_width`` wide it also refines up to ``partner_direct`` of its Hough lines that
   the screening dropped, near-parallel to the border at a pipe width from it, kept only with
   ``partner_direct_support_ratio`` of the border's support (both borders of a pipe in view
   are equally long), and measures those too near the image's edge for the far windows with
   the side windows only (``partner_edge``: a pipe along the image's edge). When that finds
   no pair either, on the grey channel of colour input at least ``pixel_scale_width`` wide, a
   refined line that fails only the step-fraction, sharpness or far-window test, within the
   ``colour_partner_*`` limits, may be the partner of a pair with the pipe's colour between
   its borders (``colour_partner``, :func:`~.pairing.colour_partner_pair`: ``coloured_pair``
   and a band ``colour_partner_min_colour`` more coloured than the floor beyond both; the
   line with ``partner_direct_support_ratio`` of the other border's support; every pair test
   applies): a close pipe's dark rim, its lit side against a bright floor or
   bright stones beside it make its border look like a thin line's side on the grey channel
   alone; and a direct partner line so coloured needs only ``colour_partner_support_ratio``
   of the border's support. (Two refinements of one border with the same support: the one
   passing the per-line tests is kept, ``dedupe_prefer_ok``.) The two borders
   of the pair chosen are then
   **strip-polished** (``strip_polish``, :func:`~.polish.strip_polish`): each is
   re-located on projections of a strip along it (as the projection search's refinement,
   step 7) and measured again, and replaced when that measurement passes the per-line tests
   with a larger support, or with a larger step and a support less than
   ``strip_polish_support_slack`` smaller on images at least ``pixel_scale_width`` wide (a
   line crossing the border at 1-2° has as many stations with edge points, half of them on
   stones beside the border, but a smaller step). A Hough line can be refined into a line
   that follows the border along part of its length and leaves it a few degrees off
   elsewhere (a field joint or growth where the pipe's step fades); the projection along the
   whole border finds it. On images at least ``pixel_scale_width`` wide each border is then
   **segment-polished** (``segment_polish``, :func:`~.polish.segment_polish`): re-located on
   strip projections cut into ``segment_polish`` segments along it, a line's score the mean
   of the segments' ``|step|`` (each segment's step of its own sign), within
   ``±segment_polish_angle_deg`` and ``±segment_polish_shift_px``, and replaced when the
   best line scores ``segment_polish_min_gain`` of the border and, measured with the edge
   search ``±segment_polish_search_px``, passes the per-line tests with at least the
   border's support in that measurement and turns at most ``segment_polish_max_turn_deg``
   from the projection's line: where bright growth patches or a light field joint
   touch the silhouette over part of its length the floor-to-pipe step has the other sign
   there, which the signed strip projection averages to about zero, and the stations follow
   the growth's inner edge; the border was refined 1-3° tilted, 3-12 px off at one end.
   Last, on images at least ``pixel_scale_width`` wide, each border is **inlier-polished**
   (``inlier_polish``, :func:`~.polish.inlier_polish`): of the lines within
   ``±inlier_polish_angle_deg`` and ``±inlier_polish_shift_px`` of it, the one with the most
   stations whose strongest edge point lies within ``inlier_polish_tol_px`` of it
   (:func:`~.polish.inlier_search`, a fine Hough transform of the stations' edge points)
   replaces it when it has ``inlier_polish_min_gain`` more of them and, measured, stays within
   ``inlier_polish_max_drift_px`` and passes the per-line tests (the ``colour_partner_*``
   limits with ``inlier_polish_partner_limits``): the refit of a Hough line is a local
   optimum, and a border refined through the silhouette over part of its length and along
   growth or stones over the rest is tilted 0.6-2.2°; the silhouette is straight and sharp.
7. **Decision**: the most likely pair whose ``confidence`` ≥ ``min_confidence``, else "no
   pipeline" (``status`` ``"no_pipe"`` or ``"single_border"``; it never invents a border).
   **Colour fallback** (``colour_fallback``, BGR input only): when the grey search finds no pair,
   steps 2–7 run again on a colour-opponent channel ``w·(B, G, R)`` (``colour_weights``, default
   ``2R − B − G``, image mean shifted to 128 DN). A brown-orange pipe on grey gravel has a weak
   grey step whose sign changes along the border (bright and dark stones), but a strong colour
   step of one sign. A colour pair must have the pipe on the ``colour_polarity`` side of both
   borders and a centre line that differs from the floor outside both borders by
   ``colour_interior_ratio`` of their steps (rejects bands between the edges of different grout
   lines), along half the band (the median of 16 stations), or, in a full search on images at
   least ``pixel_scale_width`` wide when both borders have ``colour_interior_along_support``,
   along ``colour_interior_along`` of it (marine growth and field joints, no more red than the
   floor, cover a close pipe's centre line over half its length or more; a band of gravel
   between chance chains of stone edges has shorter borders); the texture continuation test
   is stricter there (``colour_max_inside_texture``).
   The track remembers the channel it was found on.
   **Projection search** (``projection_search``, colour input at least
   ``proj_min_image_width`` wide): when the colour search finds no pair either. A thin pipe
   far away (3–4 m, 30–45 px wide at 640 px) on gravel in turbid water is visible by eye but
   gives no Canny edge chain (the floor's stones break it), and even its true borders fail
   the per-line tests (edge points of 5-sample profiles scatter over the stones). Instead:
   projections ``P(φ, ρ)`` (mean along the line; :func:`~.projection.radon`) of the
   ``proj_weights`` channel (minus blue) on the pyramid level about ``proj_width_px`` wide, every
   ``proj_angle_step_deg``, the light cone's shading removed first (``proj_flatten_px``: it
   varies along each line and dominated the noise the steps are measured against); a step
   filter along ``ρ``; pairs of opposite-sign steps of
   ``proj_min_snr`` robust spreads, ``min_width_px``–``max_width_px`` apart, with no step
   inside as strong as the weaker border (:func:`~.projection.projection_pairs`); after
   them pairs whose weaker border stands at ``proj_faint_pair_snr`` to ``proj_min_snr``
   spreads (a far pipe's in moderate water), only with a band wider than 4 ``proj_step_px``
   (the inside test ran on it; narrower ones were edges within a close pipe or between
   stones), their borders measured on their strip lines.
   The ``proj_max_candidates`` best are refined border by border on strip projections at
   full resolution (fine angle and offset, :func:`~.polish.strip_refine`), measured
   with ``proj_stations`` long-averaged profiles and the per-line tests (with the contrast
   floor ``proj_min_step_contrast``, also in the pair's confidence: a far pipe's borders
   differ from the floor by 4-6 DN, and the projection SNR already tells them from texture;
   a border of ``proj_strong_step`` or more needs the support ``proj_strong_min_support``:
   a strong edge found at few stations follows the line over part of its length only;
   refitted, and with ``proj_keep_strip_line`` also on the strip line itself, the better
   supported passing measurement taken; a border's support is at least its pair's projection
   SNR over ``proj_full_support_snr``: the stations lose a 4-6 DN edge to the texture, the
   projection measured it along its whole length, and such a border, failing on its
   stations alone, keeps its strip line, ``proj_weak_border_strip_line``; a border whose
   stations found its edge at fewer than 3 of them is measured again with the gradient floor
   ``proj_faint_min_gradient`` when neither border of the pair reaches ``proj_strong_step``:
   the 5 px smoothed gradient of a 3.5-5 DN border stays under ``proj_edge_min_gradient``;
   a border whose support was raised to its pair's SNR (``proj_full_support_snr``) counts
   that share of its chord as its length in the ``min_border_length_px`` test
   (``proj_support_length``: the few stations that find a far border's edge lie together
   along one part of it); when their span is shorter than ``min_border_length_px`` and the
   partner's is not, the border is strip-refined again from the partner's direction
   (:func:`~.projection.refine_along`: its few inliers do not fix its angle), in a pair at
   most ``proj_support_length_max_width_px`` wide (a far pipe's silhouette is narrow)),
   and paired
   with every pair test of step 6 and of the colour channel (the interior test with
   ``proj_interior_ratio``, across the band with ``proj_interior_across``), the band-profile
   tests whatever the confidence (a pair too narrow for them, ``≤ 4 band_step_px``, is
   rejected), and the outer-return test (``proj_max_outer_return``,
   :func:`~.band.outer_return`: beyond each border the floor's level, not the pipe again, as
   beyond a growth edge inside a pipe partly in view). When the grey search had found one
   good border alone, a pair with a border more than ``proj_anchor_min_px`` but at most
   ``proj_anchor_max_px`` from it is **anchored** on it (:func:`~.projection.anchored_pair`:
   the grey border, measured on full-resolution edge profiles, replaces that border, the
   partner is strip-refined again from its direction) or, when that pair fails the pair
   tests, rejected: the strip projection of a border with growth or stones along it, or
   along the image's edge, tilts by 1-8°, and the pair with it.
   When the projection search finds no pair and the grey search found no good border, on
   images at least ``pixel_scale_width`` wide, a **second pass** (``proj_linear_pass``,
   :func:`~.projection.projection_pass`) estimates the light cone's shading as the
   Gaussian-weighted least-squares plane about each pixel instead of the weighted mean (the
   mean lags behind the shading where it slopes, most near the image's edges, and the
   residual ramp takes from a far pipe's outer border what it adds to the inner one), on the
   level and on the full-resolution channel the borders are measured on, for pairs a far
   pipe's width (``proj_linear_min_width_px``–``proj_linear_max_width_px``).
8. **Tracking** (``tracking``): the borders are predicted with constant velocity; the predicted
   borders are first re-measured directly (``track_direct``, search ``±track_search_px``, no
   Canny/Hough); when that fails, Canny + Hough run in a band of ``±track_roi_px`` around each
   predicted border within ``±track_angle_deg``; when that fails too, a full search. The track is
   dropped after ``track_max_misses`` frames without detection.

Output: the two borders as two points each in normalized undistorted optical coordinates
``(x, y, 1)`` (contract), far apart (the extreme inlier edge points of each border).

Line representation (internal, :mod:`.lines`): ``l = (a, b, c)`` with ``a² + b² = 1`` and
``a u + b v + c = 0`` in *undistorted pixel* coordinates ``u = fx x + cx``, ``v = fy y + cy``.

Modules (each one stage; the stages are functions of the per-frame state
:class:`~.frame.Frame`, tied together by :class:`~.core.LineDetector`):

========================  ===================================================================
:mod:`.params`            :class:`DetectorParams` (every threshold), :class:`Detection`, the
                          input errors
:mod:`.core`              :class:`LineDetector`: input checks (1), the order of the searches,
                          the full search :func:`~.core.detect_full`, the track update
:mod:`.frame`             :class:`~.frame.Frame` (the channel searched), the colour channels
:mod:`.lines`             line geometry: chords, (un)distortion, TLS fits, pair width
:mod:`.edges`             edges and binned Hough with NMS (2, 3)
:mod:`.measure`           screening, refinement, per-line tests (4, 5)
:mod:`.band`              the band-profile tests of a pair (6)
:mod:`.pairing`           the pair tests and :func:`~.pairing.best_pair` (6)
:mod:`.polish`            polish and strip polish of the chosen pair, the output (4, 6)
:mod:`.projection`        the projection search (7)
:mod:`.tracking`          prediction and the tracked search (8)
:mod:`.debug`             :func:`draw_debug`
========================  ===================================================================
"""

from __future__ import annotations

from pipeline_servo.vision.detector.core import LineDetector
from pipeline_servo.vision.detector.debug import draw_debug
from pipeline_servo.vision.detector.lines import Line
from pipeline_servo.vision.detector.params import (
    Detection,
    DetectorInputError,
    DetectorParams,
    UnusableImageError,
)

__all__ = [
    "Detection",
    "DetectorInputError",
    "DetectorParams",
    "Line",
    "LineDetector",
    "UnusableImageError",
    "draw_debug",
]
