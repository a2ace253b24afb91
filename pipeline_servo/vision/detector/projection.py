"""Projection search: the fallback when the Canny/Hough searches find no pair (step 7).

A thin, faint pipe on a textured floor gives no Canny edge chain. :func:`radon` projects the
``proj_weights`` channel's coarse pyramid level, its light-cone shading removed
(:func:`shading`), along lines (:func:`radon_geometry`, cached per
image size), :func:`projection_pairs` finds pairs of opposite steps in the projections,
:func:`detect_projection` refines the best candidates border by border on strip projections
(:func:`~.polish.strip_refine`), measures them (:func:`measure_projected`) and pairs them
with :func:`~.pairing.best_pair` (``projected=True``); in both, a border's contrast floor is
``proj_min_step_contrast`` instead of ``min_step_contrast``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.lines import Line, chord, pair_width, undistort_line
from pipeline_servo.vision.detector.measure import Measured, measure_batch, measured_from
from pipeline_servo.vision.detector.pairing import best_pair
from pipeline_servo.vision.detector.params import Detection
from pipeline_servo.vision.detector.polish import make_detection, strip_refine


@functools.lru_cache(maxsize=8)
def radon_geometry(
    H: int, W: int, step_deg: float, border: int, min_fraction: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Geometry of the projections of an ``H × W`` image (see :func:`radon`).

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


def shading(f: NDArray[np.float32], border: int, sigma: float, order: int = 0
            ) -> tuple[NDArray[np.float32], float]:
    """The smooth shading of ``f`` (``proj_flatten_px``) and the mean of the part projected.

    A Gaussian of ``sigma`` px normalised over the image without ``border`` px along its
    edges (the part that is projected, so the blur does not mix in the zeroed border):
    ``order`` 0 its weighted mean, ``order`` 1 (``proj_linear_pass``) the weighted
    least-squares plane about each pixel (a first-order normalised convolution). Computed on
    the image reduced ``sigma // 8`` times (0.4 ms instead of 4 at 160×120; the same
    detections on the benchmark). The shading is a new array.
    """
    H, W = f.shape
    mask = np.zeros((H, W), np.float32)
    mask[border:H - border, border:W - border] = 1.0
    k = max(1, int(sigma // 8))  # the shading is smooth: blurred on an image k times smaller
    size = (math.ceil(W / k), math.ceil(H / k))

    def blur(a: NDArray[np.float32]) -> NDArray[np.float32]:
        return cv2.GaussianBlur(cv2.resize(a * mask, size, interpolation=cv2.INTER_AREA),
                                (0, 0), sigma / k, borderType=cv2.BORDER_CONSTANT)

    g_m, g_f = blur(np.ones_like(f)), blur(f)
    if order <= 0:
        est = g_f / np.maximum(g_m, 1e-6)
    else:  # the plane a + b x + c y fitted with the Gaussian's weights about each pixel
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        xx, yy = (xx - (W - 1) / 2.0) / sigma, (yy - (H - 1) / 2.0) / sigma
        g_x, g_y = blur(xx), blur(yy)
        a = np.stack([np.stack([g_m, g_x, g_y], -1),
                      np.stack([g_x, blur(xx * xx), blur(xx * yy)], -1),
                      np.stack([g_y, blur(xx * yy), blur(yy * yy)], -1)], -2).astype(np.float64)
        rhs = np.stack([g_f, blur(xx * f), blur(yy * f)], -1).astype(np.float64)[..., None]
        coef = np.linalg.solve(a + 1e-6 * np.eye(3), rhs)[..., 0]
        xs = cv2.resize(xx, size, interpolation=cv2.INTER_AREA)
        ys = cv2.resize(yy, size, interpolation=cv2.INTER_AREA)
        est = (coef[..., 0] + coef[..., 1] * xs + coef[..., 2] * ys).astype(np.float32)
    shade = cv2.resize(est, (W, H), interpolation=cv2.INTER_LINEAR)
    return shade, float((f * mask).sum() / max(float(mask.sum()), 1.0))


def radon(fr: Frame, order: int = 0
          ) -> tuple[NDArray[np.float64], NDArray[np.float64], int, tuple[int, int],
                     NDArray[np.float32] | None]:
    """Projection profiles of the current channel's coarse level.

    Returns ``(phis, P, level, (h, w), shade)``. The level image is flattened first
    (:func:`shading` of ``order``, ``proj_flatten_px``):
    ``shade`` is the shading removed, minus the mean of the part projected (``None`` when
    not flattened).
    ``P[i, j]``: mean of the level image along the line ``cos φ_i (x − c_x) + sin φ_i
    (y − c_y) = j − (D − 1)/2`` (``c`` the level's centre, ``D`` its diagonal + 2), ``nan``
    where the line inside the image is shorter than ``proj_min_line_fraction`` of the
    smaller side. One ``warpAffine`` of (image, ones) per angle, columns summed.
    """
    p = fr.params
    img = fr.small
    level = 1
    while img.shape[1] > 1.5 * p.proj_width_px:
        img = cv2.pyrDown(img)
        level += 1
    f = img.astype(np.float32)
    H, W = f.shape
    b = p.proj_border_px
    shade = None
    if p.proj_flatten_px > 0:
        sh, mean = shading(f, b, p.proj_flatten_px, order)
        shade = (sh - mean).astype(np.float32)
        f = (f - sh + mean).astype(np.float32)
    if b > 0:
        f[:b], f[H - b:], f[:, :b], f[:, W - b:] = 0.0, 0.0, 0.0, 0.0
    phis, mats, counts = radon_geometry(H, W, p.proj_angle_step_deg, b,
                                        p.proj_min_line_fraction)
    D = counts.shape[1]
    sums = np.empty(counts.shape, np.float32)
    for i in range(len(phis)):
        r = cv2.warpAffine(f, mats[i], (D, D), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cv2.reduce(r, 0, cv2.REDUCE_SUM, dst=sums[i:i + 1], dtype=cv2.CV_32F)
    ok = counts > 0
    P = np.where(ok, sums / np.where(ok, counts, 1.0), np.nan)
    return phis, P, level, (H, W), shade


def projection_pairs(
    fr: Frame, P: NDArray[np.float64], H: int, W: int
) -> list[tuple[float, int, float, float, float]]:
    """Candidate pairs ``(snr, angle index, ρ1, ρ2, sign of the step at ρ1)``, best first.

    ``ρ`` in level px from the level's centre.

    Step filter ``S(j) = mean P[j, j + s) − mean P[j − s, j)`` (``s = proj_step_px``); its
    local extrema beyond ``proj_min_snr`` robust spreads pair up when they have opposite
    signs (one border darkens, the other brightens: the pipe differs from the floor on
    both sides), a width in ``[min_width_px, max_width_px]`` (scaled to the level) and no
    step inside the band as strong as the weaker border. A pair whose weaker border stands
    between ``proj_faint_pair_snr`` and ``proj_min_snr`` spreads is kept only when its band
    is wider than ``4 s`` (the inside test ran on it); it sorts after every stronger pair.
    """
    p = fr.params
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
    thr_pair = p.proj_min_snr * sigma
    thr = (min(p.proj_faint_pair_snr, p.proj_min_snr) * sigma if p.proj_faint_pair_snr > 0
           else thr_pair)  # the extrema: faint pairs' borders too (proj_faint_pair_snr)
    scale = fr.camera.width / W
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
                if weak < thr_pair and hi <= lo:
                    continue  # a faint pair needs an inside (band over 4 s) the test ran on
                out.append((weak / sigma, int(i), float(rho[ka]), float(rho[kb]),
                            float(np.sign(S[i, ka]))))
    out.sort(key=lambda t: -t[0])
    return out


def anchored_pair(fr: Frame, m1: Measured, m2: Measured, anchor: Measured, snr: float
                  ) -> tuple[Measured, Measured] | None:
    """The projection pair ``(m1, m2)`` checked against the grey search's single border.

    ``anchor``: the good border the grey Canny/Hough search found alone (its
    ``"single_border"``), measured at full resolution on ``n_stations`` edge profiles. When
    a border of the pair lies within ``proj_anchor_max_px`` of it (the largest distance of
    the anchor's two ends from that border's line) but farther than ``proj_anchor_min_px``,
    the two measurements of one physical border contradict each other: the pair is then
    replaced by the anchor (measured on the projection channel on its own line, no refit)
    and the partner strip-refined again (:func:`~.polish.strip_refine`, within
    ``±proj_angle_step_deg`` of the anchor's direction, about the partner's midpoint) and
    measured (:func:`measure_projected`), if that pair passes :func:`~.pairing.best_pair`;
    else ``None`` (the projection pair is rejected). Otherwise ``(m1, m2)`` unchanged.
    """
    p = fr.params
    sc = fr.px_scale
    d = [float(np.max(np.abs(anchor.ends @ m.line[:2] + m.line[2]))) for m in (m1, m2)]
    i = int(np.argmin(d))
    if not (p.proj_anchor_min_px * sc < d[i] <= p.proj_anchor_max_px * sc):
        return m1, m2
    fr.count("projection_anchor_contradicted")
    partner = (m1, m2)[1 - i]
    m = measure_projected(fr, anchor.line, snr, strip=snr < p.proj_min_snr,
                          own_line=True)
    mp = refine_along(fr, partner, anchor.line, snr)
    if m is None or mp is None or not (m.ok and mp.ok):
        return None
    pair = best_pair(fr, [m, mp], None, projected=True)
    if pair is None:
        return None
    fr.count("projection_anchored")
    return pair[0], pair[1]


def refine_along(fr: Frame, m: Measured, ref: Line, snr: float) -> Measured | None:
    """Border ``m`` strip-refined again from the direction of line ``ref``, and measured.

    :func:`~.polish.strip_refine` within ``±proj_angle_step_deg`` of ``ref``'s direction,
    about ``m``'s midpoint, then :func:`measure_projected` (``snr``: its pair's).
    """
    p = fr.params
    n = ref[:2] if float(ref[:2] @ m.line[:2]) > 0 else -ref[:2]
    mid = m.ends.mean(axis=0)
    lr = strip_refine(fr, np.array([n[0], n[1], -float(n @ mid)]), math.copysign(1.0, m.step),
                      1.0)
    return None if lr is None else measure_projected(fr, lr, snr, strip=snr < p.proj_min_snr)


def short_border_pair(fr: Frame, m1: Measured, m2: Measured, snr: float
                      ) -> tuple[Measured | None, Measured | None] | None:
    """A projection pair with a border credited its projected length (``proj_support_length``).

    A border whose own inliers span less than ``min_border_length_px`` (it passed the
    length test on its credited length) is refined again from its partner's direction
    (:func:`refine_along`) when the partner's span is long enough, the partner passes
    ``min_support`` on its own stations and the pair is at most
    ``proj_support_length_max_width_px`` wide; otherwise the pair is rejected (``None``).
    ``(m1, m2)`` unchanged when neither border is short.
    """
    p = fr.params
    short = [float(np.hypot(*(m.ends[1] - m.ends[0]))) < p.min_border_length_px
             for m in (m1, m2)]
    if not any(short):
        return m1, m2
    ref = m2 if short[0] else m1
    wide = (p.proj_support_length_max_width_px > 0
            and pair_width(fr.camera, m1.line, m2.line)
            > p.proj_support_length_max_width_px * fr.px_scale)
    if wide or short[0] == short[1] or (ref.station_support is not None
                                        and ref.station_support < p.min_support):
        fr.count("projection_short_border_rejected")
        return None
    fr.count("projection_short_border_refined")
    if short[0]:
        return refine_along(fr, m1, m2.line, snr), m2
    return m1, refine_along(fr, m2, m1.line, snr)


def detect_projection(fr: Frame, anchor: Measured | None = None) -> Detection | None:
    """Projection search on the current channel (see the module docstring, step 7).

    ``anchor``: the grey search's single good border, if any (:func:`anchored_pair`). When
    it finds no pair and there is no anchor, a second pass with the light cone's shading
    removed as a local plane (``proj_linear_pass``, :func:`projection_pass`).
    """
    p = fr.params
    det = projection_pass(fr, anchor)
    if det is None and anchor is None and p.proj_linear_pass and fr.px_scale >= 1.0:
        fr.count("projection_linear_pass")
        det = projection_pass(fr, None, linear=True)
        if det is not None:
            fr.count("projection_linear")
    return det


def projection_pass(fr: Frame, anchor: Measured | None = None, linear: bool = False
                    ) -> Detection | None:
    """One pass of the projection search (:func:`detect_projection`).

    ``linear`` (``proj_linear_pass``): the level image is flattened by the local plane
    (:func:`shading` of order 1), pairs are ``proj_linear_min_width_px`` to
    ``proj_linear_max_width_px`` wide, and the borders are refined and measured on the
    full-resolution channel minus the same shading (upsampled).
    """
    p = fr.params
    phis, P, level, (H, W), shade = radon(fr, 1 if linear else 0)
    if linear and p.proj_linear_max_width_px > 0:
        fr = dataclasses.replace(fr, params=dataclasses.replace(
            p, max_width_px=min(p.max_width_px, p.proj_linear_max_width_px * fr.px_scale)))
    cands = projection_pairs(fr, P, H, W)
    if linear and shade is not None and cands:
        # cv2.resize maps the level's pixel centres onto the full image's as the pyramid does
        hf, wf = fr.image_f.shape
        up = cv2.resize(shade, (wf, hf), interpolation=cv2.INTER_LINEAR)
        fr = dataclasses.replace(fr, image_f=(fr.image_f - up).astype(np.float32))
    p = fr.params
    if p.proj_min_step_contrast != p.min_step_contrast:
        # the borders' contrast floor (per-line test, pair confidence): proj_min_step_contrast
        fr = dataclasses.replace(fr, params=dataclasses.replace(
            p, min_step_contrast=p.proj_min_step_contrast))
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
    for snr, i, r1, r2, sg1 in chosen:
        co, si = math.cos(phis[i]), math.sin(phis[i])
        ms: list[Measured | None] = []
        lrs: list[Line | None] = []
        for r, sg in ((r1, sg1), (r2, -sg1)):
            l0 = np.array([co, si, -(sc * (r + co * cx + si * cy) + off * (co + si))])
            lu = undistort_line(fr.camera, fr.distorted, l0)
            if float(lu[:2] @ l0[:2]) < 0:
                lu = -lu
            lr = strip_refine(fr, lu, sg, sc)
            lrs.append(lr)
            ms.append(None if lr is None else measure_projected(fr, lr, snr,
                                                                strip=snr < p.proj_min_snr))
        if (0.0 < p.proj_faint_min_gradient < p.proj_edge_min_gradient
                and any(m is None and lr is not None for m, lr in zip(ms, lrs, strict=True))
                and all(m is None or m.abs_step < p.proj_strong_step for m in ms)):
            # a faint far border whose stations found its edge at fewer than 3 of them: its
            # smoothed gradient stays under proj_edge_min_gradient (proj_faint_min_gradient)
            fr.count("projection_faint_border")
            ms = [measure_projected(fr, lr, snr, p.proj_faint_min_gradient,
                                    strip=snr < p.proj_min_snr)
                  if m is None and lr is not None else m for m, lr in zip(ms, lrs, strict=True)]
        m1, m2 = ms
        if (p.proj_support_length and fr.px_scale >= 1.0 and m1 is not None and m2 is not None
                and m1.ok and m2.ok):
            refined = short_border_pair(fr, m1, m2, snr)
            if refined is None:
                continue
            ms = list(refined)
        if any(m is None or not m.ok for m in ms):
            fr.count("projection_line_failed")
            continue
        pair = best_pair(fr, [m for m in ms if m is not None], None, projected=True)
        if pair is None:
            fr.count("projection_pair_failed")
            continue
        m1, m2 = pair[0], pair[1]
        if linear and (pair_width(fr.camera, m1.line, m2.line)
                       < p.proj_linear_min_width_px * fr.px_scale):
            fr.count("projection_linear_narrow")  # proj_linear_min_width_px
            continue
        if anchor is not None and p.proj_anchor_min_px < p.proj_anchor_max_px:
            checked = anchored_pair(fr, m1, m2, anchor, snr)
            if checked is None:
                fr.count("projection_anchor_rejected")
                continue
            m1, m2 = checked
        return make_detection(fr, m1, m2, pair[2], "detected", len(chosen))
    return None


def measure_projected(fr: Frame, ln: Line, snr: float = 0.0,
                      min_gradient: float | None = None, strip: bool = False,
                      own_line: bool = False) -> Measured | None:
    """Measure a strip-refined projection candidate and run the per-line tests.

    ``proj_stations`` profiles, each averaged along its share of the line, the edge
    located on the smoothed gradient (:func:`measure_batch`). A border whose step reaches
    ``proj_strong_step`` must also have the support ``proj_strong_min_support``: a faint
    border loses stations to the floor's texture, a strong one only where it ends.
    ``snr``: the candidate pair's projection SNR; with ``proj_full_support_snr`` the
    border's support is at least ``snr / proj_full_support_snr`` (at most 1), the station
    support still deciding the strong-border test and which measurement is taken, and with
    ``proj_support_length`` its length (per-line test) at least that support times its
    chord; with
    ``proj_weak_border_strip_line`` a border whose refit has a station support under
    ``min_support`` takes the strip line's measurement when it passes. ``min_gradient``:
    the edge points' gradient floor, ``proj_edge_min_gradient`` by default
    (:func:`detect_projection` passes ``proj_faint_min_gradient`` for a faint border its
    stations lost, see the params). ``strip``: a border of a pair under ``proj_min_snr``
    (``proj_faint_pair_snr``) takes the strip line's measurement whenever it passes (with
    ``proj_weak_border_strip_line``). ``own_line``: ``ln`` itself is measured, without the
    refit (the grey search's border, :func:`anchored_pair`).
    """
    p = fr.params
    seg = chord(fr.camera, ln, margin=0.0)
    if seg is None:
        return None
    chord_len = float(np.hypot(*(seg[1] - seg[0])))
    half = 0.5 * chord_len / p.proj_stations
    along = tuple(np.linspace(-half, half, max(3, int(half) + 1)))
    sc = fr.px_scale
    smooth = max(1, round(p.proj_smooth_px * sc)) if p.proj_smooth_px else 0
    kw: dict[str, Any] = dict(far_step=True, smooth=smooth,
                              min_gradient=(p.proj_edge_min_gradient if min_gradient is None
                                            else min_gradient),
                              inlier_tol=max(p.proj_inlier_tol_px * sc, p.inlier_tol_px))
    best: Measured | None = None
    best_station = 0.0
    boost = min(1.0, snr / p.proj_full_support_snr) if p.proj_full_support_snr > 0 else 0.0
    refits = (False,) if own_line else (True, False) if p.proj_keep_strip_line else (True,)
    for refit in refits:
        m = measure_batch(fr, [ln], p.proj_stations, p.proj_measure_search_px * sc, 3,
                          along, refit=refit, **kw)
        station = float(m["support"][0]) if m is not None and len(m["support"]) else 0.0
        if m is not None and boost > 0:
            m = {**m, "support": np.maximum(m["support"], boost)}
            if p.proj_support_length and sc >= 1.0:
                m["length"] = m["support"] * chord_len  # proj_support_length
        out = measured_from(fr, m) if m is not None else []
        if out and out[0].ok and (out[0].abs_step >= p.proj_strong_step
                                  and station < p.proj_strong_min_support):
            fr.count("rejected_partial_strong_border")
            out = [dataclasses.replace(out[0], ok=False)]
        if out and (best is None or (out[0].ok and (
                not best.ok or station > best_station
                or (not refit and (strip or best_station < p.min_support)
                    and p.proj_weak_border_strip_line)))):
            best, best_station = out[0], station
    if best is not None and boost > 0:
        best = dataclasses.replace(best, station_support=best_station)
    return best
