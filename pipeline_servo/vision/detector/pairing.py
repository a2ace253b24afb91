"""Pairing: the pair tests and the choice of the most likely pair (step 6).

:func:`best_pair` pairs the good :class:`~.measure.Measured` lines (near-parallel, meeting no
nearer than a straight pipe's borders can (:func:`~.lines.axis_tilt_deg`), not crossing in the
image, width in range and near the tracked width), scores the pairs and returns the first, best
first, that passes every test: no other good line between the borders (:func:`encloses`),
neither border the side of a thin line (:func:`is_thin_line_side`), sharpness, the step ratio
(a faint partner: ``thin_partner_*``; a faint partner of a band of mixed polarity:
``mixed_polarity_min_step_ratio``; a sharp border in a pair of mixed polarity:
``mixed_polarity_max_sharpness``), the band-profile tests (:mod:`.band`), on a colour channel
the coloured interior (:func:`coloured_interior`), on the grey channel a step that keeps its
sign (else :func:`colour_steps_consistent`, else :func:`step_runs_consistent`). On colour
input a grey pair with the pipe's colour between its borders (:func:`coloured_pair`) is not
rejected as a border paired with a thin line's side (``colour_vetoes_thin_line``), and in a
full search a grey pair with the pipe's colour beyond a border is rejected
(:func:`colour_outside`). The full search, the projection search and the tracker call it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.detector.band import band_tests, outer_return, outer_returns
from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.lines import (
    axis_tilt_deg,
    cross_inside,
    line_angle,
    pair_width,
    to_image_px,
)
from pipeline_servo.vision.detector.measure import Measured, side_windows
from pipeline_servo.vision.detector.params import DetectorParams

if TYPE_CHECKING:
    from pipeline_servo.vision.detector.tracking import Track


def is_thin_line_side(p: DetectorParams, m: Measured, cands: list[Measured],
                      px_scale: float = 1.0) -> bool:
    """Whether ``m`` has an opposite-polarity twin within ``thin_line_max_px`` (see params).

    The twin must be at least ``thin_line_twin_sharpness_ratio`` as sharp as ``m``: both
    sides of a thin line have the same blur; a pipe border's soft shadow edge beside it is
    no twin (but the border is the shadow edge's sharp twin, so that edge is rejected). On
    images at least ``pixel_scale_width`` wide (``px_scale`` ≥ 1) it must also have
    ``thin_line_twin_support_ratio`` of ``m``'s support: both sides of a thin line run its
    whole length.
    """
    if p.thin_line_max_px <= 0:
        return False
    mid = m.ends.mean(axis=0)
    for k in cands:
        if k is m or k.support < 0.8 * p.min_support:
            continue
        da = abs(line_angle(k.line) - line_angle(m.line))
        if min(da, math.pi - da) > math.radians(2.0):
            continue
        dist = float(k.line[:2] @ mid + k.line[2])
        if not 1.0 < abs(dist) < p.thin_line_max_px:
            continue
        if k.sharpness < p.thin_line_twin_sharpness_ratio * m.sharpness:
            continue  # a soft shadow or shading edge beside a sharp edge, not a thin line
        if px_scale >= 1.0 and k.support < p.thin_line_twin_support_ratio * m.support:
            continue  # a shorter edge beside the border (its shadow, stones), not a thin line
        same_dir = float(k.line[:2] @ m.line[:2]) > 0
        if (k.step if same_dir else -k.step) * m.step < 0:
            return True
    return False


def encloses(p: DetectorParams, m1: Measured, m2: Measured, good: list[Measured]
             ) -> bool:
    """Whether another good line, near-parallel to both, lies between ``m1`` and ``m2``."""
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
            da = abs(line_angle(k.line) - line_angle(m.line))
            ok &= min(da, math.pi - da) <= lim
        if ok:
            return True
    return False


def _band_stations(m1: Measured, m2: Measured, n: int, fractions: NDArray[np.float64]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                              float, float]:
    """Stations across the band of a pair (undistorted px).

    ``n`` points evenly along ``m1``'s inlier span (``pts``, (n, 2)), their feet on ``m2``'s
    line (``on2``, (n, 2)), the points ``fractions`` of the way from each to its foot
    (``mid``, (len(fractions)·n, 2), fraction-major), and the signs ``s1``, ``s2`` that point
    from each border's line towards the other border (the inside).
    """
    l1, l2 = m1.line, m2.line
    c1, c2 = m1.ends.mean(axis=0), m2.ends.mean(axis=0)
    s1 = math.copysign(1.0, float(l1[:2] @ c2 + l1[2]))
    s2 = math.copysign(1.0, float(l2[:2] @ c1 + l2[2]))
    t = (np.arange(n) + 0.5) / n
    pts = m1.ends[0][None, :] + t[:, None] * (m1.ends[1] - m1.ends[0])[None, :]
    d2 = pts @ l2[:2] + l2[2]
    on2 = pts - d2[:, None] * l2[None, :2]
    mid = (pts[None, :, :] + fractions[:, None, None] * (on2 - pts)[None, :, :]).reshape(-1, 2)
    return pts, on2, mid, s1, s2


def interior_contrast(fr: Frame, image_f: NDArray[np.float32], polarity: float,
                      m1: Measured, m2: Measured, fractions: tuple[float, ...] = (0.5,),
                      quantile: float = 0.5) -> tuple[float, float]:
    """How much the band between the borders differs from the floor beyond each of them.

    At 16 stations along ``m1``'s inlier span: ``image_f`` at the points ``fractions`` of
    the way between the borders and at the points ``mean(far_window_px)`` (scaled) outside
    each border; returns the medians (``quantile`` 0.5; else that quantile) of
    ``polarity × (inside − outside_i)``, ``i = 1, 2``.
    """
    p = fr.params
    l1, l2 = m1.line, m2.line
    fra = np.asarray(fractions, dtype=float)
    pts, on2, mid, s1, s2 = _band_stations(m1, m2, 16, fra)
    far = 0.5 * (p.far_window_px[0] + p.far_window_px[1]) * fr.px_scale
    out1 = pts - (s1 * far) * l1[None, :2]
    out2 = on2 - (s2 * far) * l2[None, :2]
    P = to_image_px(fr.camera, fr.distorted, np.concatenate([mid, out1, out2])).astype(np.float32)
    v = cv2.remap(image_f, P.reshape(1, -1, 2), None, cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).reshape(fra.size + 2, 16).astype(float)
    d = [polarity * (v[:-2] - v[k][None, :]) for k in (-2, -1)]
    if quantile == 0.5:
        return float(np.median(d[0])), float(np.median(d[1]))
    return float(np.quantile(d[0], quantile)), float(np.quantile(d[1], quantile))


def coloured_interior(fr: Frame, m1: Measured, m2: Measured, ratio: float,
                      fractions: tuple[float, ...] = (0.5,), along: float = 0.5) -> bool:
    """Colour channel: whether the centre line between the borders differs from the floor.

    :func:`interior_contrast` on the channel with its ``polarity``, at ``fractions`` of
    the way between the borders (the centre point by default; 1/4, 1/2, 3/4 for a
    projection pair with ``proj_interior_across``): each must reach ``ratio × |step_i|``
    (``ratio``: ``colour_interior_ratio``, or ``proj_interior_ratio`` for a projection
    pair) over at least the fraction ``along`` of the 16 stations along the band (0.5:
    the median; ``colour_interior_along`` for a long pair of the colour fallback's full
    search, see :func:`best_pair`).
    """
    d_1, d_2 = interior_contrast(fr, fr.image_f, float(fr.polarity), m1, m2, fractions,
                                 1.0 - along)
    return d_1 >= ratio * m1.abs_step and d_2 >= ratio * m2.abs_step


def station_steps(fr: Frame, image_f: NDArray[np.float32], m: Measured, other: Measured,
                  n: int, offs: NDArray[np.float64], along: NDArray[np.float64]
                  ) -> NDArray[np.float64]:
    """The step of border ``m`` towards ``other`` at ``n`` stations, (n,) [DN of ``image_f``].

    Stations evenly over ``m``'s inlier span (at ``(j + 0.5) / n``); at each, the mean of
    ``image_f`` over the offsets ``offs`` [px] along the normal towards ``other``'s midpoint
    and ``along`` [px] along the line, minus the same mean at ``-offs`` (bilinear, the image
    edge replicated). Used by :func:`colour_steps_consistent` and :func:`step_sign_changes`.
    """
    c_o = other.ends.mean(axis=0)
    n_in = m.line[:2] * math.copysign(1.0, float(m.line[:2] @ c_o + m.line[2]))
    w = np.array([-n_in[1], n_in[0]])
    t = (np.arange(n) + 0.5) / n
    st = m.ends[0][None, :] + t[:, None] * (m.ends[1] - m.ends[0])[None, :]
    o = np.concatenate([offs, -offs])
    P = (st[:, None, None, :] + o[None, :, None, None] * n_in[None, None, None, :]
         + along[None, None, :, None] * w[None, None, None, :])
    Pi = to_image_px(fr.camera, fr.distorted, P).astype(np.float32).reshape(n, -1, 2)
    v = cv2.remap(image_f, Pi, None, cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_REPLICATE).reshape(n, 2, -1).mean(axis=2)
    return v[:, 0] - v[:, 1]


def colour_steps_consistent(fr: Frame, m1: Measured, m2: Measured) -> bool:
    """Whether a grey pair's borders keep one colour step sign (``colour_step_consistency``).

    At 16 stations along each border's inlier span (3 samples along it), the mean of the
    colour-opponent channel in the side windows (:func:`side_windows`) towards the other
    border minus the mean away from it, times ``colour_polarity``: its median over its
    median absolute value must reach ``colour_step_consistency`` and its median absolute
    value ``min_step_contrast``, for both borders. ``False`` on mono input.
    """
    p = fr.params
    if p.colour_step_consistency > 1.0 or fr.colour is None:
        return False
    colour_f = fr.colour.image_f()  # converted on the frame's first use
    near = side_windows(fr.params, fr.px_scale)[0]
    offs = np.linspace(1.0, near, max(2, math.ceil(near)))
    pol = float(p.colour_polarity) or 1.0
    for m, other in ((m1, m2), (m2, m1)):
        step = pol * station_steps(fr, colour_f, m, other, 16, offs, np.array([-1.0, 0.0, 1.0]))
        a = float(np.median(np.abs(step)))
        if a < p.min_step_contrast or float(np.median(step)) < p.colour_step_consistency * a:
            return False
    return True


def step_sign_changes(fr: Frame, m: Measured, other: Measured, n: int = 32) -> int:
    """How often ``m``'s step changes sign along it (``grey_step_max_sign_changes``).

    At ``n`` stations evenly over ``m``'s inlier span: the mean of the frame's channel in
    the side windows (:func:`side_windows`, 5 samples along the line) towards ``other``
    minus the mean away from it; stations with ``|step| < min_step_contrast`` keep the
    previous sign. Returns the number of sign changes between consecutive signed stations.
    """
    p = fr.params
    near, far = side_windows(p, fr.px_scale)
    offs = np.arange(math.ceil(near), math.floor(far) + 1, dtype=float)
    step = station_steps(fr, fr.image_f, m, other, n, offs,
                         np.array([-2.0, -1.0, 0.0, 1.0, 2.0]))
    sg = np.sign(step[np.abs(step) >= p.min_step_contrast])
    return int(np.count_nonzero(sg[1:] != sg[:-1]))


def step_runs_consistent(fr: Frame, m1: Measured, m2: Measured) -> bool:
    """A grey pair whose inconsistent borders' steps change sign in few long runs.

    Each border of ``m1``, ``m2`` that fails ``grey_step_consistency`` has a support of at
    least ``grey_step_runs_min_support`` and changes its step sign at most
    ``grey_step_max_sign_changes`` times (:func:`step_sign_changes`), and the band is more
    coloured than the floor beyond both borders by ``grey_step_runs_min_colour``
    (:func:`colour_band_contrast`: a line along growth patches inside the pipe has the pipe
    beyond it). Grey channel of colour input, images at least ``pixel_scale_width`` wide;
    ``False`` when off.
    """
    p = fr.params
    if p.grey_step_max_sign_changes < 0 or fr.polarity or fr.px_scale < 1.0:
        return False
    for m, other in ((m1, m2), (m2, m1)):
        if abs(m.step) / max(m.abs_step, 1e-6) >= p.grey_step_consistency:
            continue
        if m.support < p.grey_step_runs_min_support:
            return False
        if step_sign_changes(fr, m, other) > p.grey_step_max_sign_changes:
            return False
    d = colour_band_contrast(fr, m1, m2)  # the floor, not the pipe, beyond both borders
    return d is not None and d >= p.grey_step_runs_min_colour


def colour_band_contrast(fr: Frame, m1: Measured, m2: Measured) -> float | None:
    """A grey pair's band against the floor on the colour-opponent channel [DN].

    ``min(d_1, d_2)`` of :func:`interior_contrast` on the colour-opponent channel with the
    ``colour_polarity`` sign, at 1/4, 1/2 and 3/4 of the way across the band: how much
    more coloured the band is than the floor beyond the less different border. ``None`` on
    a colour channel (its pairs pass :func:`coloured_interior`) and on mono input. Used by
    :func:`coloured_pair` and :func:`colour_outside`.
    """
    if fr.polarity or fr.colour is None:
        return None
    d_1, d_2 = interior_contrast(fr, fr.colour.image_f(), float(fr.params.colour_polarity or 1),
                                 m1, m2, (0.25, 0.5, 0.75))
    return min(d_1, d_2)


def coloured_pair(fr: Frame, m1: Measured, m2: Measured) -> bool:
    """A grey pair with the pipe's colour between its borders (``colour_vetoes_thin_line``).

    Both borders' colour-opponent steps have the pipe's ``colour_polarity`` towards the
    other border all along them (:func:`colour_steps_consistent`), and the band's centre
    (1/4, 1/2, 3/4 of the way across, :func:`interior_contrast`) is at most
    ``-thin_line_colour_min_interior`` DN less coloured than the floor beyond either border
    (the two sides of different grout lines, a dark thin line just inside each border, have
    colour steps of that sign too, but the floor between them). ``False`` on a colour
    channel (its pairs pass :func:`coloured_interior`), on mono input and when
    ``colour_vetoes_thin_line`` is off.
    """
    p = fr.params
    if not p.colour_vetoes_thin_line or fr.polarity or fr.colour is None:
        return False
    if not colour_steps_consistent(fr, m1, m2):
        return False
    d = colour_band_contrast(fr, m1, m2)
    return d is not None and d >= p.thin_line_colour_min_interior


def colour_outside(fr: Frame, m1: Measured, m2: Measured) -> bool:
    """A grey pair whose band is much less coloured than the floor beyond a border.

    :func:`interior_contrast` on the colour-opponent channel (1/4, 1/2, 3/4 of the way
    across, ``colour_polarity`` sign) below ``pair_colour_min_interior`` for either border:
    the red-brown pipe lies beyond that border and the band is floor (a pipe's border
    paired with a grout line or a line of stones beside the pipe). ``False`` on a colour
    channel (its pairs pass :func:`coloured_interior`) and on mono input.
    """
    p = fr.params
    if p.pair_colour_min_interior <= -255.0:
        return False
    d = colour_band_contrast(fr, m1, m2)
    return d is not None and d < p.pair_colour_min_interior


def band_smoothness(fr: Frame, m1: Measured, m2: Measured) -> float:
    """How much smoother the band of a pair is than the floor beyond it (grey channel).

    At 24 stations along ``m1``'s inlier span, points at 1/4, 1/2 and 3/4 of the way to
    ``m2`` (the band) and points ``far_window_px[1]`` and ``far_window_px[1] +
    band_smooth_window_px`` (scaled) beyond each border (the floor): at each, the Weber
    texture ``std / (mean + 1)`` of ``band_smooth_window_px`` (scaled) of samples along the
    border. Returns the band's median texture over the smaller of the two floors' (points
    outside the image are dropped; ``inf`` with fewer than 8 left in any of the three).
    Gravel is stones of 5-20 px, so its texture along any line is large; a pipe hides the
    floor, and its coated surface is uniform along its axis (shading varies across it, not
    along it): a pipe's band is much smoother than the gravel beyond both borders, a band
    of floor between a pipe's border and a floor edge is as textured as the floor. Used by
    ``mixed_polarity_smooth_band``.
    """
    p = fr.params
    sc = fr.px_scale
    l1, l2 = m1.line, m2.line
    pts, on2, mid, s1, s2 = _band_stations(m1, m2, 24, np.array([0.25, 0.5, 0.75]))
    far = p.far_window_px[1] * sc
    outs = [np.concatenate([q - ((s * (far + k * p.band_smooth_window_px * sc))
                                 * ln[None, :2]) for k in (0.0, 1.0)])
            for q, s, ln in ((pts, s1, l1), (on2, s2, l2))]
    w = np.array([-l1[1], l1[0]])
    half = p.band_smooth_window_px * sc / 2.0
    al = np.arange(-half, half + 1e-9, max(1.0, sc))
    vals = []
    for q in (mid, outs[0], outs[1]):
        P = q[:, None, :] + al[None, :, None] * w[None, None, :]
        Pi = to_image_px(fr.camera, fr.distorted, P).astype(np.float32)
        v = cv2.remap(fr.image_f, Pi, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=float("nan")).astype(float)
        v = v[np.isfinite(v).all(axis=1)]
        if len(v) < 8:
            return math.inf
        vals.append(float(np.median(v.std(axis=1) / (v.mean(axis=1) + 1.0))))
    return vals[0] / max(min(vals[1], vals[2]), 1e-6)


def inside_steps(m1: Measured, m2: Measured) -> tuple[float, float]:
    """Each border's step towards the other border (inside minus outside of the pair).

    Both positive: the band is brighter than both sides; both negative: darker; opposite
    signs: brighter than one side and darker than the other (no pipe does that).
    """
    c2 = m2.ends.mean(axis=0)
    c1 = m1.ends.mean(axis=0)
    in1 = m1.step * np.sign(m1.line[:2] @ c2 + m1.line[2])
    in2 = m2.step * np.sign(m2.line[:2] @ c1 + m2.line[2])
    return in1, in2


def colour_verified(fr: Frame, m1: Measured, m2: Measured) -> bool:
    """A grey pair with the pipe's colour between its borders, clearly (``colour_partner``).

    :func:`coloured_pair` and a band at least ``colour_partner_min_colour`` more coloured
    than the floor beyond both borders (:func:`colour_band_contrast`). ``False`` where
    :func:`coloured_pair` is.
    """
    if not coloured_pair(fr, m1, m2):
        return False
    d = colour_band_contrast(fr, m1, m2)
    return d is not None and d >= fr.params.colour_partner_min_colour


def colour_partner_pair(fr: Frame, cands: list[Measured]
                        ) -> tuple[Measured, Measured, float] | None:
    """A pair with a colour-verified partner (``colour_partner``), when no pair passed.

    The lines of ``cands`` that fail the per-line tests but pass them with the
    ``colour_partner_*`` limits (``partner_ok``: step fraction, sharpness, far-window
    ratio), most supported first: each in turn counts as good and :func:`best_pair` pairs
    it (only pairs with it, only :func:`colour_verified` ones, and only with a border of at
    most its support over ``partner_direct_support_ratio``; every pair test applies).
    A close pipe's dark rim, its lit side against a bright floor or bright stones beside it
    make its border fail those grey tests, which tell a border from a thin line's side;
    the pipe's colour between the borders tells it from a grout line or a floor edge.
    Grey channel of colour input, images at least ``pixel_scale_width`` wide, full search.
    """
    p = fr.params
    if not p.colour_partner or fr.polarity or fr.colour is None or fr.px_scale < 1.0:
        return None
    relaxed = sorted((m for m in cands if not m.ok and m.partner_ok), key=lambda m: -m.support)
    for r in relaxed:
        r_ok = dataclasses.replace(r, ok=True)
        res = best_pair(fr, [r_ok if m is r else m for m in cands], None, relaxed=r_ok)
        if res is not None:
            fr.count("colour_partner")
            return res
    return None


def best_pair(
    fr: Frame, cands: list[Measured], track: Track | None, projected: bool = False,
    relaxed: Measured | None = None,
) -> tuple[Measured, Measured, float] | None:
    """The most likely pair of ``cands`` that passes the pair tests: ``(m1, m2, confidence)``.

    ``None`` when no pair passes (see the module docstring and the package docstring, step
    6). ``track``: the tracked pair (the pair's width must be within
    ``track_width_tolerance`` of its width), ``None`` in a full search, which also runs the
    acquisition tests (``band_max_inside_texture``, ``band_max_overshoot_confident``) on
    every pair. ``projected``: a projection-search pair (band tests whatever its confidence,
    ``proj_max_outer_return``, ``proj_interior_ratio``). ``relaxed``: only pairs with this
    line of ``cands``, only :func:`colour_verified` ones, and only when it has
    ``partner_direct_support_ratio`` of the other border's support
    (:func:`colour_partner_pair`).
    """
    p = fr.params
    good = [m for m in cands if m.ok and not is_thin_line_side(p, m, cands, fr.px_scale)]
    pairs: list[tuple[float, Measured, Measured]] = []
    for i in range(len(good)):
        for j in range(i + 1, len(good)):
            m1, m2 = good[i], good[j]
            if relaxed is not None and m1 is not relaxed and m2 is not relaxed:
                continue
            a1, a2 = line_angle(m1.line), line_angle(m2.line)
            da = abs(a1 - a2)
            da = min(da, math.pi - da)
            if da > math.radians(p.max_pair_angle_deg):
                continue
            if cross_inside(fr.camera, m1.line, m2.line):
                continue
            if axis_tilt_deg(fr.camera, m1.line, m2.line) > p.pair_max_axis_tilt_deg:
                continue  # the borders converge faster than a straight pipe's can
            w = pair_width(fr.camera, m1.line, m2.line)
            if not (p.min_width_px <= w <= p.max_width_px):
                continue
            if track is not None and np.isfinite(track.width):
                if abs(w - track.width) > p.track_width_tolerance * track.width:
                    continue
            in1, in2 = inside_steps(m1, m2)
            same = in1 * in2 > 0
            if fr.polarity and not (in1 * fr.polarity > 0 and in2 * fr.polarity > 0):
                continue
            score = min(m1.support, m2.support) + (p.polarity_bonus if same else 0.0)
            score += 0.3 * min(m1.sharpness / 0.5, m2.sharpness / 0.5, 1.0)
            pairs.append((score, m1, m2))
    pairs.sort(key=lambda t: -t[0])
    for _, m1, m2 in pairs:
        if p.reject_enclosing_pairs and encloses(p, m1, m2, good):
            continue
        conf = min(1.0, min(m1.support, m2.support) / 0.8)
        in1, in2 = inside_steps(m1, m2)
        mixed = in1 * in2 <= 0  # brighter than one side, darker than the other
        if mixed:
            conf *= 1.0 - 0.5 * p.polarity_bonus
        contrast = min(m1.abs_step, m2.abs_step)
        conf *= min(1.0, contrast / (1.5 * max(p.min_step_contrast, 1e-6)))
        if conf < p.min_confidence:
            continue  # a less likely pair may still be confident enough
        gated = (projected or conf <= p.band_check_confidence) and (
            p.band_min_salience > 0 or p.band_max_overshoot < 10.0
            or p.band_max_roughness < 10.0)
        min_sharp = (p.pair_min_sharpness if fr.polarity
                     else max(p.pair_min_sharpness, p.grey_pair_min_sharpness))
        if min(m1.sharpness, m2.sharpness) < min_sharp:
            continue  # one border is a soft shadow or shading edge
        weak, strong = (m1, m2) if m1.abs_step <= m2.abs_step else (m2, m1)
        coloured: bool | None = None  # coloured_pair, computed when a rule needs it
        if relaxed is not None:
            other = m2 if m1 is relaxed else m1
            if relaxed.support < p.partner_direct_support_ratio * other.support:
                continue  # both borders of a pipe in view run the same length
            if not colour_verified(fr, m1, m2):
                continue
            coloured = True
        if (weak.sharpness >= p.thin_partner_sharpness
                and weak.abs_step < p.thin_partner_step_ratio * strong.abs_step):
            coloured = coloured_pair(fr, m1, m2)
            if not coloured:
                continue  # a border paired with the side of a thin line (grout, rope)
            fr.count("colour_kept_thin_partner")  # a pipe's weak, sharp lit side
        if mixed and weak.abs_step < p.mixed_polarity_min_step_ratio * strong.abs_step:
            if not (p.mixed_polarity_smooth_band > 0 and track is None and not fr.polarity
                    and not projected and fr.px_scale >= 1.0
                    and band_smoothness(fr, m1, m2) <= p.mixed_polarity_smooth_band):
                fr.count("rejected_faint_mixed_partner")
                continue  # a border paired with a faint floor edge beside the pipe
            fr.count("smooth_kept_faint_mixed_partner")  # the band hides the floor: a pipe
        if mixed and max(m1.sharpness, m2.sharpness) > p.mixed_polarity_max_sharpness:
            fr.count("rejected_sharp_mixed_pair")
            continue  # the side of a thin line (grout, stones) in a pair of mixed polarity
        if track is None and colour_outside(fr, m1, m2):
            fr.count("rejected_colour_outside")
            continue  # the pipe's colour lies beyond a border: the band is floor
        # the tests of every pair run when a pipe is acquired (full search, no track): the
        # tracker then follows that pair (tracked width, predicted borders)
        acquire = track is None and (p.band_max_inside_texture < 100.0
                                     or p.band_max_overshoot_confident < 10.0
                                     or p.band_max_outer_return < 10.0)
        if gated or acquire:
            bt = band_tests(fr, m1, m2)
            sal = bt.salience
            if projected and math.isinf(sal):
                continue  # too narrow for the band tests a projection pair must pass
            if projected and outer_return(fr, m1, m2) > p.proj_max_outer_return:
                fr.count("rejected_outer_return")
                continue  # a border paired with an edge inside a pipe partly in view
            if (not projected and track is None and p.band_max_outer_return < 10.0
                    and any(p.band_max_outer_return < r <= p.band_outer_return_max
                            for r in outer_returns(fr, m1, m2))):
                d = colour_band_contrast(fr, m1, m2)
                if d is not None and d <= p.band_outer_return_colour:
                    fr.count("rejected_tile_beyond")
                    continue  # a grout line's side: the next tile beyond it, tile inside
            if gated and (sal < p.band_min_salience
                          or bt.outer_salience < p.band_min_outer_salience):
                continue  # not the two borders of one pipe (see band_tests)
            if gated and (bt.overshoot > p.band_max_overshoot
                          or bt.roughness > p.band_max_roughness):
                if (not p.colour_vetoes_band_overshoot or track is not None
                        or fr.px_scale < 1.0):
                    continue  # not the two borders of one pipe (see band_tests)
                if coloured is None:
                    coloured = coloured_pair(fr, m1, m2)
                if not coloured:
                    continue
                fr.count("colour_kept_band_overshoot")  # a pipe's dark rim, growth inside
            if p.band_check_mixed_polarity and mixed and sal < p.band_min_salience:
                fr.count("rejected_mixed_polarity")
                continue  # two unrelated edges with a stronger step between them
            if not gated and any(
                    o > p.band_max_overshoot_confident
                    and m.sharpness >= p.band_overshoot_min_sharpness
                    for o, m in zip(bt.overshoots, (m1, m2), strict=True)):
                if coloured is None:
                    coloured = coloured_pair(fr, m1, m2)
                if not coloured:
                    fr.count("rejected_thin_line_pair")
                    continue  # a border is the side of a thin line (see band_tests)
                fr.count("colour_kept_thin_line_pair")  # a pipe's dark rim or shadow
            t_max = (min(p.band_max_inside_texture, p.colour_max_inside_texture)
                     if fr.polarity else p.band_max_inside_texture)
            if (bt.texture_in > t_max
                    and bt.texture_out >= p.band_texture_continuity * bt.texture_in):
                fr.count("rejected_floor_texture")
                continue  # the floor's pattern runs through the band
        if fr.polarity:
            ratio = p.proj_interior_ratio if projected else p.colour_interior_ratio
            fracs = (0.25, 0.5, 0.75) if projected and p.proj_interior_across else (0.5,)
            along = (p.colour_interior_along  # full search, long borders, 640 px and up
                     if not projected and track is None and fr.px_scale >= 1.0
                     and min(m1.support, m2.support) >= p.colour_interior_along_support
                     else 0.5)
            if not coloured_interior(fr, m1, m2, ratio, fracs, along):
                continue
        elif (min(abs(m1.step) / max(m1.abs_step, 1e-6),
                  abs(m2.step) / max(m2.abs_step, 1e-6)) < p.grey_step_consistency
              and not colour_steps_consistent(fr, m1, m2)):
            if not step_runs_consistent(fr, m1, m2):
                continue  # grey: a border whose step keeps flipping sign is chained texture
            fr.count("runs_kept_grey_pair")  # the step flips in long runs: coating, joint
        return m1, m2, float(np.clip(conf, 0.0, 1.0))
    return None
