"""Edges and Hough lines: steps 2 and 3 of the pipeline (see the package docstring).

:func:`edge_map`: the pyramid level, local-contrast normalisation, Sobel and Canny (automatic
thresholds); :func:`hough`: ``cv2.HoughLinesWithAccumulator`` per gradient-orientation bin
(:func:`hough_binned`) and greedy non-maximum suppression, the lines returned in full-resolution
distorted pixels. The full search (:func:`~.core.detect_full`) and the tracker's band
search (:func:`~.tracking.detect_tracked`) call them; the lines go on to
:func:`~.measure.screen`.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.params import DetectorParams

DxDy = tuple[NDArray[np.int16], NDArray[np.int16]]
"""The Sobel gradients ``(dx, dy)`` of the edge map's level (for the Hough bins)."""


def edge_map(fr: Frame, gray: NDArray[np.uint8]) -> tuple[NDArray[np.uint8], int, DxDy]:
    """Canny edges on the pyramid level, the level, and the Sobel gradients (Hough bins)."""
    p = fr.params
    levels = p.pyramid_levels
    img = gray
    for k in range(levels):
        img = fr.small if k == 0 else cv2.pyrDown(img)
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
    return edges, levels, (dx, dy)  # (dx, dy): for the gradient angles of the Hough bins


def hough(
    fr: Frame, edges: NDArray[np.uint8], level: int, dxdy: DxDy,
    theta_range: tuple[float, float] | None = None, votes: int | None = None,
) -> NDArray[np.float64]:
    """Hough lines ``(N, 4)``: full-res distorted-pixel ``(a, b, c, votes)``, by votes."""
    p = fr.params
    if votes is None:
        votes = max(3, int(p.hough_min_votes_fraction * min(edges.shape)))
    res = hough_binned(p, edges, dxdy, votes, theta_range)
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
    cu, cv_ = (fr.camera.width - 1) / 2.0, (fr.camera.height - 1) / 2.0
    ang = np.mod(np.arctan2(lines[:, 0], -lines[:, 1]), math.pi)
    # orient every normal to the lower half-plane so that the distances are comparable
    flip = (lines[:, 1] < 0) | ((lines[:, 1] == 0) & (lines[:, 0] < 0))
    dist = np.where(flip, -1.0, 1.0) * (lines[:, 0] * cu + lines[:, 1] * cv_ + lines[:, 2])
    da = np.abs(ang[:, None] - ang[None, :])
    wrap = da > 0.5 * math.pi
    da = np.where(wrap, math.pi - da, da)
    dd = np.abs(np.where(wrap, -dist[None, :], dist[None, :]) - dist[:, None])
    close = ((da <= math.radians(p.nms_angle_deg))
             & (dd <= p.nms_distance_px * fr.px_scale)).tolist()
    kept: list[int] = []
    for i in range(len(lines)):
        row = close[i]
        if any(row[j] for j in kept):
            continue
        kept.append(i)
        if len(kept) >= p.max_candidates:
            break
    return lines[kept]


def hough_binned(
    p: DetectorParams, edges: NDArray[np.uint8], dxdy: DxDy, votes: int,
    theta_range: tuple[float, float] | None,
) -> NDArray[np.float64]:
    """``cv2.HoughLinesWithAccumulator`` per gradient-orientation bin → ``(N, 3)``.

    The Hough normal angle θ of a line equals the gradient direction (mod π) of its edge
    pixels; an edge pixel with gradient angle φ only votes in the bin(s) whose θ range,
    widened by ``hough_bin_margin_deg``, contains φ. Texture edges, whose directions are
    spread, no longer pile up votes on spurious lines, and each pixel casts fewer votes.
    """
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
    dx, dy = dxdy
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
