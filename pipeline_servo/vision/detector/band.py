"""Band-profile tests of a candidate pair (part of step 6, pairing).

:func:`band_profile` projects the image across the band between two borders (the median over
the band's length: floor texture averages out); :func:`band_tests` measures on it the weaker
border's salience, the overshoot of the borders, the roughness inside, the floor texture
inside and outside (:func:`band_texture`) and the outer salience; :func:`outer_return` how far
the profile beyond each border returns to the band's level (projection pairs; per border
:func:`outer_returns`, full-search pairs).
:func:`~.pairing.best_pair` applies the thresholds.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.lines import pair_width, to_image_px
from pipeline_servo.vision.detector.measure import Measured, side_windows


def band_profile(
    fr: Frame, m1: Measured, m2: Measured, n_stations: int = 32, span: float = 0.6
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
    Pi = to_image_px(fr.camera, fr.distorted, P).astype(np.float32)
    v = cv2.remap(fr.image_f, Pi, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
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


def _level(P: NDArray[np.float64], x: NDArray[np.float64], fin: NDArray[np.bool_],
           a: float, z: float) -> float:
    """Median of the band profile ``P`` (finite samples ``fin``) over ``a ≤ x ≤ z`` [px], or NaN."""
    v = P[(x >= a) & (x <= z) & fin]
    return float(np.median(v)) if v.size else math.nan


class BandTests(NamedTuple):
    """Measures of a pair on its band profile (see :func:`band_tests`)."""

    salience: float
    overshoot: float
    roughness: float
    texture_in: float
    texture_out: float
    outer_salience: float
    overshoots: tuple[float, float]
    """The overshoot of ``m1`` and of ``m2`` (``overshoot`` is the larger)."""


def band_tests(fr: Frame, m1: Measured, m2: Measured) -> BandTests:
    r"""Tests of a pair on its band profile ``P(x)`` (:func:`band_profile`, ``x`` in px).

    Windows: the side windows ``(n, f)`` (:func:`side_windows`) and ``w = band_step_px``
    scaled with the image width. Returns the :class:`BandTests` of the pair:

    * **salience** of the weaker border: with ``D(x) = mean P(x, x + w) − mean P(x − w,
      x)``, ``min(|D(0)|, |D(W)|)`` (largest ``|D|`` within 1.5 px of each border) over
      the largest ``|D|`` strictly inside the band (farther than ``2w`` from both borders);
      a pair of a border and a growth edge or shadow edge has the other border's step inside;
    * **overshoot** (the larger of the two borders): how far ``P`` within ``±n`` of a
      border leaves the range of its side levels (``median P`` over ``[n, f]`` inside and
      outside), over its step ``|inside − outside|``. A blurred step, also a pipe's
      darker rim, stays near that range; the side of a thin line (grout, or at low
      resolution a line of stones, whose two sides merged into one edge) dips or peaks
      several steps beyond it (``overshoots``: the overshoot of ``m1`` and of ``m2``);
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
    p = fr.params
    u, P, W = band_profile(fr, m1, m2)
    sc = fr.px_scale
    w = p.band_step_px * sc
    n_px, f_px = side_windows(fr.params, fr.px_scale)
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

    steps = []
    overs = [0.0, 0.0]  # the overshoot of each border (m1 at x = 0, m2 at x = W)
    for i_b, (x0, s_in) in enumerate(((0.0, 1.0), (W, -1.0))):
        l_in = _level(P, x, fin, *sorted((x0 + s_in * n_px, x0 + s_in * f_px)))
        l_out = _level(P, x, fin, *sorted((x0 - s_in * n_px, x0 - s_in * f_px)))
        vz = P[(np.abs(x - x0) <= n_px) & fin]
        if not (math.isfinite(l_in) and math.isfinite(l_out)) or vz.size == 0:
            continue
        st = abs(l_in - l_out)
        steps.append(st)
        ex = (max(float(vz.max()) - max(l_in, l_out), 0.0)
              + max(min(l_in, l_out) - float(vz.min()), 0.0))
        overs[i_b] = ex / max(st, 1e-6)
    over = max(overs)
    ovs = (overs[0], overs[1])
    tex_in, tex_out = band_texture(fr, x, P, fin, W, max(steps, default=0.0))
    inside = (x > 2.0 * w) & (x < W - 2.0 * w) & ok
    if not inside.any():
        return BandTests(math.inf, over, 0.0, tex_in, tex_out, math.inf, ovs)
    sal = min(b) / max(float(A[inside].max()), 1e-6)
    reach = fr.params.band_outer_reach_px * sc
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
    return BandTests(sal, over, rough, tex_in, tex_out, outer, ovs)


def outer_return(fr: Frame, m1: Measured, m2: Measured) -> float:
    """How far the profile beyond a border returns to the band's level (the larger of two).

    The larger of :func:`outer_returns` (``-inf`` when neither side gives a value).
    """
    return max(outer_returns(fr, m1, m2))


def outer_returns(fr: Frame, m1: Measured, m2: Measured) -> tuple[float, float]:
    """How far the profile beyond each border returns to the band's level (``m1``, ``m2``).

    On the band profile (:func:`band_profile`, extended beyond the borders as needed):
    with the medians ``in_i`` over the side window ``[n, f]`` (:func:`side_windows`)
    inside border ``i``, ``out_i`` over ``[n, f]`` outside it and ``beyond_i`` over the
    next window out, ``[f, 2f − n]``, ``(beyond_i − out_i) / (in_i − out_i)``. Outside a
    pipe's border lies the floor, which stays at the floor's level beyond the side window
    (about 0); a border paired with the edge of a growth patch inside a pipe that is only
    partly in view has the pipe again beyond the patch, at the band's level (about 1), and
    so has the side of a tile grout line the next tile beyond the grout line.
    The window is as narrow as the side windows so that the floor's own shading (the
    light cone's fall-off) changes little across it. A side whose windows are not in the
    image gives no value (``-inf``).
    """
    n_px, f_px = side_windows(fr.params, fr.px_scale)
    w0 = pair_width(fr.camera, m1.line, m2.line)
    if not w0 >= 1.0:
        return -math.inf, -math.inf
    reach = 2.0 * f_px - n_px
    u, P, W = band_profile(fr, m1, m2, span=max(0.6, (reach + 1.0) / w0))
    x = u * W
    fin = np.isfinite(P)

    out = [-math.inf, -math.inf]
    for i, (x0, s_in) in enumerate(((0.0, 1.0), (W, -1.0))):
        l_in = _level(P, x, fin, *sorted((x0 + s_in * n_px, x0 + s_in * f_px)))
        l_out = _level(P, x, fin, *sorted((x0 - s_in * n_px, x0 - s_in * f_px)))
        l_far = _level(P, x, fin, *sorted((x0 - s_in * f_px, x0 - s_in * reach)))
        st = l_in - l_out
        if not (math.isfinite(st) and math.isfinite(l_far)) or abs(st) < 1e-6:
            continue
        out[i] = (l_far - l_out) / st
    return out[0], out[1]


def band_texture(
    fr: Frame, x: NDArray[np.float64], P: NDArray[np.float64], fin: NDArray[np.bool_],
    W: float, step: float,
) -> tuple[float, float]:
    """``(texture_in, texture_out)`` of a band profile (see :func:`band_tests`)."""
    if int(fin.sum()) < 3 or not step > 0:
        return 0.0, 0.0
    dx = float(x[1] - x[0])
    L = max(3, round(fr.params.band_texture_window_px * fr.px_scale / dx) | 1)
    idx = np.arange(P.size)
    Pf = np.interp(idx, idx[fin], P[fin]).astype(np.float32)[None, :]
    ker = np.ones((1, L), np.uint8)
    clo = cv2.morphologyEx(Pf, cv2.MORPH_CLOSE, ker, borderType=cv2.BORDER_REPLICATE)
    ope = cv2.morphologyEx(Pf, cv2.MORPH_OPEN, ker, borderType=cv2.BORDER_REPLICATE)
    res = np.maximum(clo - Pf, Pf - ope)[0].astype(float)
    # only where the whole (2L − 1)-sample support of the closing/opening is in the image
    valid = cv2.erode(fin.astype(np.uint8)[None, :], np.ones((1, 2 * L - 1), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)[0].astype(bool)
    ex = max(side_windows(fr.params, fr.px_scale)[0], L * dx)
    ins = valid & (x > ex) & (x < W - ex)
    out = valid & ((x < -ex) | (x > W + ex))
    t_in = float(res[ins].max()) if ins.any() else 0.0
    t_out = float(res[out].max()) if out.any() else 0.0
    return t_in / step, t_out / step
