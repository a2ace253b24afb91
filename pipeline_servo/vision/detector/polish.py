"""Polish of a chosen pair and the output :class:`Detection` (end of steps 4 and 6).

:func:`polish` (``polish_borders``): on images narrower than ``pixel_scale_width`` the two
borders are measured again on finely sampled profiles; :func:`strip_polish` (``strip_polish``,
full search): each border re-located on projections of a strip along it
(:func:`strip_refine`, which the projection search also uses) and measured again;
:func:`segment_polish` (``segment_polish``, full search, after it): re-located on strip
projections cut into segments, each of its own sign (:func:`segment_refine`);
:func:`inlier_polish` (``inlier_polish``, full search, last): re-located on the straight
line with the most stations' edge points near it (:func:`inlier_search`);
:func:`make_detection` builds the result of a pair (polished), :func:`single_detection` the
``"single_border"`` result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.lines import Line, chord, to_image_px
from pipeline_servo.vision.detector.measure import (
    Measured,
    measure_batch,
    measured_from,
    parabola_vertex,
)
from pipeline_servo.vision.detector.params import Detection


def polish(fr: Frame, m1: Measured, m2: Measured, fast: bool = False
           ) -> tuple[Measured, Measured]:
    """The two borders measured once more with ``fine`` profiles (see ``polish_borders``).

    Each is replaced by its fine measurement when that passes the per-line tests (the
    far-window step, which the border passed within 1.5 px of here, is not measured
    again); else it is kept as it is. ``fast`` (tracking): 3 samples along the line per
    profile point, as :func:`measure_many`. On images at least ``pixel_scale_width``
    wide: unchanged.
    """
    p = fr.params
    if not p.polish_borders or fr.px_scale >= 1.0:
        return m1, m2
    along = (-1.0, 0.0, 1.0) if fast else (-2.0, -1.0, 0.0, 1.0, 2.0)
    m = measure_batch(fr, [m1.line, m2.line], p.n_stations, p.refine_search_px, 3,
                      along, fine=True)
    if m is None or len(m["support"]) != 2 or np.any(m["n_inliers"] < 3):
        return m1, m2
    new = measured_from(fr, m)
    out = [n if n.ok else o for o, n in zip((m1, m2), new, strict=True)]
    return out[0], out[1]


def strip_polish(fr: Frame, m1: Measured, m2: Measured) -> tuple[Measured, Measured]:
    """The borders of a full-search pair re-located on strip projections (``strip_polish``).

    Each border is refined by :func:`strip_refine` (rotations within
    ``±strip_polish_angle_deg``, shifts within ``±strip_polish_shift_px``, the step of its
    sign), then measured again (:func:`measure_many`); it is replaced when that
    measurement passes the per-line tests with a larger support, or with a larger
    ``|step|`` and a support less than ``strip_polish_support_slack`` smaller (a line
    crossing the border at 1-2 degrees finds edge points beside the border where it has
    left it, as many as the border's own stations; images at least ``pixel_scale_width``
    wide only). A Hough line refined into
    a line that follows the border along part of its length and leaves it elsewhere
    (interior detail, a field joint where the pipe's step vanishes) is tilted by a few
    degrees; the strip projection along the whole border finds the straight line.
    """
    p = fr.params
    if not p.strip_polish:
        return m1, m2
    refined = [strip_refine(fr, m.line, math.copysign(1.0, m.step),
                            p.strip_polish_shift_px * fr.px_scale / 2.0,
                            angle_deg=p.strip_polish_angle_deg)
               for m in (m1, m2)]
    lines = [lr for lr in refined if lr is not None]
    m = measure_batch(fr, lines, p.n_stations, p.refine_search_px, 3,
                      (-2.0, -1.0, 0.0, 1.0, 2.0), far_step=True) if lines else None
    if m is None or len(m["support"]) != len(lines) or np.any(m["n_inliers"] < 3):
        return m1, m2
    new = iter(measured_from(fr, m))
    out = [(next(new) if lr is not None else old) for old, lr in zip((m1, m2), refined,
                                                                      strict=True)]
    slack = p.strip_polish_support_slack if fr.px_scale >= 1.0 else 0.0
    out = [n if n.ok and (n.support > o.support or (n.support > o.support - slack
                                                      and abs(n.step) > abs(o.step))) else o
           for o, n in zip((m1, m2), out, strict=True)]
    return out[0], out[1]


def segment_polish(fr: Frame, m1: Measured, m2: Measured) -> tuple[Measured, Measured]:
    """The borders of a full-search pair re-located by :func:`segment_refine` (``segment_polish``).

    Each border's best line ``l'`` (score ``S'``, the border's own ``S``) is measured
    together with the border on ``n_stations`` profiles with the edge search
    ``±segment_polish_search_px`` (:func:`~.measure.measure_batch`, refitted); ``l'``
    replaces the border when ``S' ≥ segment_polish_min_gain · S``, its measurement
    passes the per-line tests with a support at least the border's in that measurement,
    and the measured line is within ``segment_polish_max_turn_deg`` of ``l'`` (the
    stations' edge points confirm the projection's line).
    The narrow search keeps the edge points on the silhouette where growth patches along
    it have a stronger inner edge 3-5 px inside. Images at least ``pixel_scale_width``
    wide only.
    """
    p = fr.params
    if p.segment_polish < 2 or fr.px_scale < 1.0:
        return m1, m2
    out = []
    for m in (m1, m2):
        r = segment_refine(fr, m.line, p.segment_polish_shift_px * fr.px_scale,
                           p.segment_polish_angle_deg, p.segment_polish)
        if r is None or r[1] < p.segment_polish_min_gain * r[2]:
            out.append(m)
            continue
        mb = measure_batch(fr, [m.line, r[0]], p.n_stations,
                           p.segment_polish_search_px * fr.px_scale, 3,
                           (-2.0, -1.0, 0.0, 1.0, 2.0), far_step=True)
        if mb is None or len(mb["support"]) != 2 or mb["n_inliers"][1] < 3:
            out.append(m)
            continue
        new = measured_from(fr, mb)[-1]
        turn = math.degrees(math.acos(min(1.0, abs(float(new.line[:2] @ r[0][:2])))))
        out.append(new if (new.ok and mb["support"][1] >= mb["support"][0]
                           and turn <= p.segment_polish_max_turn_deg) else m)
    return out[0], out[1]


def inlier_search(fr: Frame, ln: Line, angle_deg: float, shift_px: float
                  ) -> tuple[Line, int, int, int] | None:
    """The straight line with the most stations' edge points near ``ln`` (``inlier_polish``).

    ``n_stations`` profiles across ``ln`` (each point the mean of 5 samples along it) cover
    every line rotated within ``±angle_deg`` (steps of ``proj_refine_angle_deg``, about the
    chord's midpoint) and shifted within ``±shift_px`` (0.25 px steps); a line's count is the
    number of stations whose strongest gradient (either sign, at least ``edge_min_gradient``)
    within ``±refine_search_px`` of it lies within ``inlier_polish_tol_px`` of it: the
    support of :func:`~.measure.measure_batch` without the refit, for all lines at once (a
    fine Hough transform of the edge points; the Tukey refit of a Hough line is a local
    optimum, the maximum over the window is not). Returns the best line (most stations, then
    the largest sum of their gradients), its count, the count of ``ln`` itself and the
    number of stations; ``None`` when ``ln`` does not cross the image.
    """
    p = fr.params
    half, tol = p.refine_search_px, p.inlier_polish_tol_px
    seg = chord(fr.camera, ln, margin=half + 3.0)
    if seg is None:
        return None
    n0 = ln[:2]
    w0 = np.array([-n0[1], n0[0]])
    mid = seg.mean(axis=0)
    half_len = 0.5 * float(np.hypot(*(seg[1] - seg[0])))
    n_d = max(1, round(angle_deg / p.proj_refine_angle_deg))
    dd = np.radians(p.proj_refine_angle_deg) * np.arange(-n_d, n_d + 1)
    hw = math.floor(half)
    R = math.ceil(shift_px + half_len * math.tan(float(dd[-1])) / math.cos(float(dd[-1]))
                  + half) + hw + 2
    offs = np.arange(-R, R + 1, dtype=float)
    K = p.n_stations
    st = seg[0] + ((np.arange(K) + 0.5) / K)[:, None] * (seg[1] - seg[0])  # (K, 2)
    al = np.arange(-2.0, 2.01, 1.0)
    P = (st[:, None, None, :] + offs[None, :, None, None] * n0
         + al[None, None, :, None] * w0)  # (K, O, A, 2)
    Pi = to_image_px(fr.camera, fr.distorted, P).astype(np.float32).reshape(K, -1, 2)
    prof = cv2.remap(fr.image_f, Pi, None, cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(K, offs.size, al.size).mean(axis=2)
    g = np.zeros_like(prof)
    g[:, 1:-1] = 0.5 * np.abs(prof[:, 2:] - prof[:, :-2])
    # strongest |g| in the window of 2 hw + 1 samples centred on each sample j
    win = np.lib.stride_tricks.sliding_window_view(g, 2 * hw + 1, axis=1)  # (K, O-2hw, W)
    arg = win.argmax(axis=2) + np.arange(win.shape[1])[None, :]  # index into offs
    ai = np.clip(arg, 1, offs.size - 2)
    rows = np.arange(K)[:, None]
    g0, g1, g2 = g[rows, ai - 1], g[rows, ai], g[rows, ai + 1]
    # (K, O - 2 hw): the edge point of the window centred at offs[j + hw]
    e_loc = offs[ai] + parabola_vertex(g0, g1, g2)
    strong = g1 >= p.edge_min_gradient
    a0 = math.atan2(float(n0[1]), float(n0[0]))
    shifts = np.arange(-shift_px, shift_px + 1e-9, 0.25)
    nrm = np.stack([np.cos(a0 + dd), np.sin(a0 + dd)], axis=1)  # (D, 2)
    c = -(nrm @ mid)[:, None] - shifts[None, :]  # (D, S): line n·x + c = 0
    # the line's offset along n0 at each station: n·(st + o n0) + c = 0
    o = -((st @ nrm.T).T[:, None, :] + c[:, :, None]) / (nrm @ n0)[:, None, None]  # (D, S, K)
    j = np.clip(np.rint(o).astype(int) + R - hw, 0, e_loc.shape[1] - 1)
    kk = np.broadcast_to(np.arange(K), j.shape)
    e = e_loc[kk, j]
    inl = strong[kk, j] & (np.abs(e - o) <= tol)
    cnt = inl.sum(axis=2)
    gs = np.where(inl, g1[kk, j], 0.0).sum(axis=2)
    key = cnt * 1e6 + gs
    ia, isf = np.unravel_index(int(np.argmax(key)), key.shape)
    i0 = int(np.argmin(np.abs(shifts)))
    best = np.array([nrm[ia, 0], nrm[ia, 1], float(c[ia, isf])])
    return best, int(cnt[ia, isf]), int(cnt[n_d, i0]), K


def inlier_polish(fr: Frame, m1: Measured, m2: Measured) -> tuple[Measured, Measured]:
    """The borders of a full-search pair re-located by :func:`inlier_search` (``inlier_polish``).

    A border whose best line in the window (``±inlier_polish_angle_deg``,
    ``±inlier_polish_shift_px``) has ``inlier_polish_min_gain`` more stations (a fraction
    of ``n_stations``) than the border itself is measured again from that line
    (:func:`~.measure.measure_batch`, refitted, with the edge search
    ``±segment_polish_search_px``) and replaced when the measured line lies within
    ``inlier_polish_max_drift_px`` of the searched one at the ends of its chord (the
    stations confirm it) and passes the per-line tests, or, with
    ``inlier_polish_partner_limits``, the tests with the ``colour_partner_*`` limits
    (``Measured.partner_ok``). Grey channel of images at least ``pixel_scale_width`` wide
    only.
    """
    p = fr.params
    if not p.inlier_polish or fr.px_scale < 1.0 or fr.polarity:
        return m1, m2
    out = []
    for m in (m1, m2):
        r = inlier_search(fr, m.line, p.inlier_polish_angle_deg,
                          p.inlier_polish_shift_px * fr.px_scale)
        if r is None or r[1] - r[2] < p.inlier_polish_min_gain * r[3]:
            out.append(m)
            continue
        mb = measure_batch(fr, [r[0]], p.n_stations, p.segment_polish_search_px * fr.px_scale,
                           3, (-2.0, -1.0, 0.0, 1.0, 2.0), far_step=True)
        new = measured_from(fr, mb) if mb is not None and len(mb["support"]) == 1 else []
        ends = chord(fr.camera, r[0], margin=0.0)
        if (not new or ends is None or float(np.abs(ends @ new[0].line[:2] + new[0].line[2]).max())
                > p.inlier_polish_max_drift_px * fr.px_scale):
            fr.count("inlier_polish_drifted")  # the border is kept as it was
            out.append(m)
        elif new[0].ok or (p.inlier_polish_partner_limits and new[0].partner_ok):
            fr.count("inlier_polished")
            out.append(new[0])
        else:
            fr.count("inlier_polish_failed")  # the re-measured line fails the per-line tests
            out.append(m)
    return out[0], out[1]


@dataclass(frozen=True)
class _Strip:
    """Samples of a strip along a line (:func:`_strip`), rotated and shifted.

    ``v[a, o, t]``: the channel at rotation ``dd[a]`` [rad] about the chord's midpoint
    ``mid`` (undistorted px), offset ``offs[o]`` [px] along the rotated normal and
    position ``t`` along the line (NaN outside the image); ``inside[a, t]``: the whole
    strip across lies in the image there; ``a0``: the input line's normal angle [rad];
    ``h``: the step filter's half-width [px].
    """

    v: NDArray[np.float64]
    inside: NDArray[np.bool_]
    offs: NDArray[np.float64]
    dd: NDArray[np.float64]
    mid: NDArray[np.float64]
    a0: float
    h: int


def _strip(fr: Frame, ln: Line, shift_px: float, angle_deg: float) -> _Strip | None:
    """The strip along ``ln`` for shifts ``±shift_px`` and rotations ``±angle_deg``.

    Rotations in steps of ``proj_refine_angle_deg`` (at least one each way), offsets every
    1 px over ``±(⌈shift_px⌉ + h)`` with ``h`` the step filter's half-width
    ``proj_refine_step_px`` (scaled), samples along the chord every ``max(1, 2 px_scale)``
    px. ``None`` when the line does not cross the image.
    """
    p = fr.params
    seg = chord(fr.camera, ln, margin=0.0)
    if seg is None:
        return None
    mid = seg.mean(axis=0)
    half_len = 0.5 * float(np.hypot(*(seg[1] - seg[0])))
    h = max(1, round(p.proj_refine_step_px * fr.px_scale))
    R = math.ceil(shift_px) + h
    offs = np.arange(-R, R + 1, dtype=float)
    t = np.arange(-half_len, half_len + 1e-9, max(1.0, 2.0 * fr.px_scale))
    n_d = max(1, round(angle_deg / p.proj_refine_angle_deg))
    dd = np.radians(p.proj_refine_angle_deg) * np.arange(-n_d, n_d + 1)
    a0 = math.atan2(ln[1], ln[0])
    nrm = np.stack([np.cos(a0 + dd), np.sin(a0 + dd)], axis=1)  # (A, 2)
    wdir = np.stack([-nrm[:, 1], nrm[:, 0]], axis=1)
    pts = (mid[None, None, None, :] + offs[None, :, None, None] * nrm[:, None, None, :]
           + t[None, None, :, None] * wdir[:, None, None, :])  # (A, O, T, 2)
    Pi = to_image_px(fr.camera, fr.distorted, pts).astype(np.float32).reshape(len(dd), -1, 2)
    v = cv2.remap(fr.image_f, Pi, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                  borderValue=float("nan")).reshape(len(dd), offs.size, t.size)
    inside = np.isfinite(v).all(axis=1)  # (A, T): whole strip across in the image
    return _Strip(v, inside, offs, dd, mid, a0, h)


def _step_filter(prof: NDArray[np.float64], h: int) -> NDArray[np.float64]:
    """Step of each profile ``prof[a, o]`` between samples ``k − 1`` and ``k``.

    ``(Σ_{k..k+h−1} − Σ_{k−h..k−1}) / h`` for ``k = h … O − h``: the mean of the ``h``
    samples after minus the mean of the ``h`` before.
    """
    c = np.concatenate([np.zeros((prof.shape[0], 1)), np.cumsum(prof, axis=1)], axis=1)
    k = np.arange(h, prof.shape[1] - h + 1)
    return (c[:, k + h] - 2.0 * c[:, k] + c[:, k - h]) / h


def _peak_line(st: _Strip, S: NDArray[np.float64]) -> tuple[Line, float]:
    """The line at the maximum of the score ``S[a, k]`` (:func:`_step_filter`'s layout).

    Refined by parabolas through the neighbours in offset and in angle; returns the line
    and the maximum.
    """
    ia, ik = np.unravel_index(int(np.argmax(S)), S.shape)

    def vertex(y0: float, y1: float, y2: float) -> float:
        den = y0 - 2.0 * y1 + y2
        return float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5)) if den < -1e-12 else 0.0

    dd = st.dd
    do = vertex(S[ia, ik - 1], S[ia, ik], S[ia, ik + 1]) if 0 < ik < S.shape[1] - 1 else 0.0
    da = vertex(S[ia - 1, ik], S[ia, ik], S[ia + 1, ik]) if 0 < ia < len(dd) - 1 else 0.0
    o = st.offs[ik + st.h] - 0.5 + do
    ang = st.a0 + dd[ia] + da * (dd[1] - dd[0] if len(dd) > 1 else 0.0)
    n = np.array([math.cos(ang), math.sin(ang)])
    n_rot = np.array([math.cos(st.a0 + dd[ia]), math.sin(st.a0 + dd[ia])])
    return np.array([n[0], n[1], -float(n @ (st.mid + o * n_rot))]), float(S[ia, ik])


def strip_refine(fr: Frame, ln: Line, sign: float, level_scale: float,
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
    p = fr.params
    span = p.proj_angle_step_deg if angle_deg is None else angle_deg
    st = _strip(fr, ln, 2.0 * level_scale, span)
    if st is None:
        return None
    n_in = st.inside.sum(axis=1)
    if int(n_in.min()) < 8:
        return None
    prof = np.where(st.inside[:, None, :], st.v, 0.0).sum(axis=2) / n_in[:, None]  # (A, O)
    line, peak = _peak_line(st, sign * _step_filter(prof, st.h))
    return line if peak > 0 else None


def segment_refine(fr: Frame, ln: Line, shift_px: float, angle_deg: float, n_seg: int
                   ) -> tuple[Line, float, float] | None:
    """Re-locate a border on strip projections per segment, of either sign (``segment_polish``).

    As :func:`strip_refine` (rotations about the chord's midpoint within ``±angle_deg`` in
    steps of ``proj_refine_angle_deg``, shifts within ``±shift_px``, step filter of
    half-width ``proj_refine_step_px``), but the strip is cut into ``n_seg`` segments along
    the line, each projected on its own, and the score of a line is the length-weighted
    mean of the segments' ``|step|``: ``S(φ, ρ) = Σ_j n_j |S_j(φ, ρ)| / Σ_j n_j`` [DN].
    Where growth patches or a light field joint touch the silhouette the floor-to-pipe
    step changes its sign along the border, and a signed projection along the whole
    border averages it to about zero there. Returns the line, its score and the score of
    the input line (rotation 0, shift 0), or None.
    """
    st = _strip(fr, ln, shift_px, angle_deg)
    if st is None:
        return None
    vz = np.where(st.inside[:, None, :], st.v, 0.0)
    n_a, n_t = st.inside.shape
    edges_t = np.linspace(0, n_t, n_seg + 1).round().astype(int)
    num = np.zeros((n_a, st.offs.size - 2 * st.h + 1))
    den = np.zeros((n_a, 1))
    for j in range(n_seg):
        sl = slice(edges_t[j], edges_t[j + 1])
        n_j = st.inside[:, sl].sum(axis=1)[:, None].astype(float)  # (A, 1)
        prof = vz[:, :, sl].sum(axis=2) / np.maximum(n_j, 1.0)  # (A, O)
        S_j = np.abs(_step_filter(prof, st.h))
        ok = n_j >= 8
        num += np.where(ok, n_j * S_j, 0.0)
        den += np.where(ok, n_j, 0.0)
    if float(den.min()) < 8:
        return None
    S = num / den
    R = (st.offs.size - 1) // 2
    n_d = (st.dd.size - 1) // 2
    s_in = float(S[n_d, R - st.h:R - st.h + 2].max())  # steps at offsets ∓0.5: the input line
    line, peak = _peak_line(st, S)
    return line, peak, s_in


def make_detection(fr: Frame, m1: Measured, m2: Measured, conf: float, status: str,
                   n_cand: int) -> Detection:
    """The :class:`Detection` of the pair ``(m1, m2)``, its borders polished first."""
    m1, m2 = polish(fr, m1, m2, fast=status == "tracked")
    cam = fr.camera
    ends = np.stack([m1.ends, m2.ends])  # (2, 2, 2) undistorted px
    xy = np.stack([(ends[..., 0] - cam.cx) / cam.fx, (ends[..., 1] - cam.cy) / cam.fy], -1)
    borders = np.concatenate([xy, np.ones((2, 2, 1))], axis=2)
    px = to_image_px(fr.camera, fr.distorted, ends)
    return Detection(borders=borders, confidence=conf, borders_px=px, status=status,
                     lines_px=np.stack([m1.line, m2.line]), n_candidates=n_cand)


def single_detection(camera: CameraModel, m: Measured, n_cand: int) -> Detection:
    """The ``"single_border"`` result: one good border ``m`` and no pair."""
    xy = np.column_stack([(m.ends[:, 0] - camera.cx) / camera.fx,
                          (m.ends[:, 1] - camera.cy) / camera.fy])
    return Detection(None, 0.0, None, "single_border",
                     single_border=np.column_stack([xy, np.ones(2)]), n_candidates=n_cand)
