"""Line measurement: screening, sub-pixel refinement and the per-line tests (steps 4 and 5).

:func:`measure_batch` is the one vectorised measurement of many lines on the current channel
(intensity profiles across each line, the gradient maximum on each with a parabolic fit,
Tukey-weighted TLS refits, the step, sharpness, far-window step and extent of each line);
:func:`screen` takes a cheap first look at the Hough candidates, :func:`measure_many` refines
the screened ones and :func:`measured_from` runs the per-line tests on the values, giving
:class:`Measured` lines that :mod:`.pairing` pairs. :func:`side_windows` are the step test's
windows at the image's size. The polish (:mod:`.polish`), the projection search and the
tracker measure with the same function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.lines import (
    Line,
    along_image_border,
    chord,
    line_angle,
    tls_batch,
    to_image_px,
    undistort_line,
)
from pipeline_servo.vision.detector.params import DetectorParams


@dataclass(frozen=True)
class Measured:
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
    partner_ok: bool = False
    """The per-line tests with the ``colour_partner_*`` limits for the step fraction,
    sharpness and far-window ratio (a colour-verified partner,
    :func:`~.pairing.colour_partner_pair`)."""
    station_support: float | None = None
    """A projection border's support on its own stations, when ``support`` was raised to
    its pair's projection SNR (``proj_full_support_snr``, :func:`~.projection.measure_projected`)
    """


def side_windows(p: DetectorParams, sc: float) -> tuple[float, float]:
    """Side windows ``(near, far)`` [px] at this image size.

    ``near = max(s·n, side_window_min_px)``, ``far = near + s·(f − n)`` with
    ``side_window_px = (n, f)`` and ``s = sc`` the pixel scale: the windows shrink with the
    image, but not closer to the edge than its own blur (a thin line's darkness there
    would count as a step).
    """
    n, f = p.side_window_px
    near = max(n * sc, min(p.side_window_min_px, n))
    return near, near + (f - n) * sc


def parabola_vertex(g0: NDArray[np.float64], g1: NDArray[np.float64],
                    g2: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sub-pixel offset of a maximum ``g1`` between its neighbours ``g0`` and ``g2``.

    The vertex of the parabola through the three samples, in ``[−0.5, 0.5]`` samples (0
    where they are not concave).
    """
    den = g0 - 2.0 * g1 + g2
    safe = np.where(den < -1e-9, den, -1.0)
    return np.clip(np.where(den < -1e-9, 0.5 * (g0 - g2) / safe, 0.0), -0.5, 0.5)


def measure_batch(
    fr: Frame, lines: list[Line] | NDArray[np.float64], n_st: int, half: float, n_iter: int,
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
    ``fine`` (:func:`polish`): on an image narrower than ``pixel_scale_width`` the profiles
    are sampled (bicubic) every ``q = width / pixel_scale_width`` px, and ``half``, the
    inlier tolerance, the near-edge window of the peak gradient and the gradient itself
    are in px at ``pixel_scale_width`` (distances × ``q``, gradient per ``q`` px).
    """
    p = fr.params
    sc = fr.px_scale
    near, far = side_windows(fr.params, fr.px_scale)
    q = min(1.0, sc) if fine else 1.0  # profile sample spacing [px]
    half = half * q
    reach = half + max(far, p.far_window_px[1] * sc if far_step else 0.0) + 2.0
    L0, S = [], []
    for ln in lines:
        seg = chord(fr.camera, np.asarray(ln, dtype=float), margin=reach + 1.0)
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
    Pi = to_image_px(fr.camera, fr.distorted, P).astype(np.float32).reshape(N * K, T * A, 2)
    interp = cv2.INTER_CUBIC if q < 1.0 else cv2.INTER_LINEAR
    prof = cv2.remap(fr.image_f, Pi, None, interp,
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
    e_off = offs[km] + parabola_vertex(g0, g1, g2) * q
    valid = g1 >= (p.edge_min_gradient if min_gradient is None else min_gradient)
    pts = st + e_off[:, :, None] * L[:, None, :2]
    tol = (p.inlier_tol_px if inlier_tol is None else inlier_tol) * q
    c_t = max(3.0 * tol, q)
    r = e_off
    nrm, c = L[:, :2], L[:, 2]
    for _ in range(max(1, n_iter) if refit else 0):
        u = np.clip(r / c_t, -1.0, 1.0)
        w = np.where(valid & (np.abs(r) < c_t), (1.0 - u * u) ** 2, 0.0)
        nrm, c = tls_batch(pts, w, L)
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


def screen(fr: Frame, lines: NDArray[np.float64]) -> list[Line]:
    """Cheap vectorised first look at all candidates; returns the promising ones, best first.

    One pass of ``n_screen_stations`` profiles per line, search ``±screen_search_px``, two
    refits, and lenient (60 %) versions of the support, step and step-fraction tests.
    """
    p = fr.params
    if len(lines) == 0:
        return []
    L = [undistort_line(fr.camera, fr.distorted, ln) for ln in lines]
    m = measure_batch(fr, L, p.n_screen_stations, p.screen_search_px, 2, (0.0,))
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


def measure_many(fr: Frame, lines: list[Line], fast: bool = False) -> list[Measured]:
    """Final refinement and tests of the screened lines (see :func:`measure_batch`).

    ``fast`` (tracking): 3 instead of 5 samples along the line per profile point.
    """
    p = fr.params
    if not lines:
        return []
    along = (-1.0, 0.0, 1.0) if fast else (-2.0, -1.0, 0.0, 1.0, 2.0)
    m = measure_batch(fr, lines, p.n_stations, p.refine_search_px, 3, along, far_step=True)
    if m is None:
        return []
    return measured_from(fr, m)


def measured_from(fr: Frame, m: dict[str, NDArray[np.float64]]) -> list[Measured]:
    """The per-line tests on the values of :func:`measure_batch` (lines with ≥ 3 inliers)."""
    p = fr.params
    out = []
    for i in range(len(m["support"])):
        if m["n_inliers"][i] < 3:
            continue
        ln = m["line"][i]
        ends = m["ends"][i]
        sharp = float(m["grad"][i] / max(m["abs_step"][i], 1e-6))
        length = float(np.hypot(*(ends[1] - ends[0])))
        if "length" in m:  # the length the border is known over (proj_support_length)
            length = max(length, float(m["length"][i]))
        base = (
            m["support"][i] >= p.min_support
            and m["abs_step"][i] >= p.min_step_contrast
            and sharp >= p.min_sharpness
            and length >= p.min_border_length_px
            and not along_image_border(fr.camera, ln, p.border_margin_px)
        )
        ok = (base and m["frac"][i] >= p.min_step_fraction and sharp <= p.max_sharpness
              and m["far_ratio"][i] >= p.min_far_step_ratio)
        partner_ok = (base and m["frac"][i] >= p.colour_partner_min_fraction
                      and sharp <= p.colour_partner_max_sharpness
                      and m["far_ratio"][i] >= p.colour_partner_min_far_ratio)
        out.append(Measured(ln, float(m["support"][i]), float(m["step"][i]),
                            float(m["abs_step"][i]), float(m["frac"][i]), sharp,
                            float(m["grad"][i]), ends, bool(ok), bool(partner_ok)))
    return out


def dedupe(cands: list[Measured], prefer_ok: bool = False) -> list[Measured]:
    """Drop refined lines that coincide (within 1° and 2 px) with a better-supported one.

    ``prefer_ok`` (``dedupe_prefer_ok``): of lines with the same support, one that passes
    the per-line tests comes first (else the first measured).
    """
    out: list[Measured] = []
    key = (lambda m: (-m.support, not m.ok)) if prefer_ok else (lambda m: -m.support)
    for m in sorted(cands, key=key):
        dup = False
        for k in out:
            da = abs(line_angle(m.line) - line_angle(k.line))
            if min(da, math.pi - da) < math.radians(1.0):
                mid = m.ends.mean(axis=0)
                if abs(float(k.line[:2] @ mid + k.line[2])) < 2.0:
                    dup = True
                    break
        if not dup:
            out.append(m)
    return out
