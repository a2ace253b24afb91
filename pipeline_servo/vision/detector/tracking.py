"""Tracking: prediction of the borders and the tracked search (step 8).

:class:`Track` is the pair the detector follows; :func:`predict` extrapolates its borders with
constant velocity. :func:`detect_tracked` first re-measures the predicted borders directly
(:func:`track_direct`), then runs Canny + Hough in a band around each; on ``None`` the
detector falls back to a full search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.vision.detector.edges import edge_map, hough
from pipeline_servo.vision.detector.frame import Frame
from pipeline_servo.vision.detector.lines import (
    Line,
    chord,
    line_angle,
    to_image_px,
    undistort_line,
)
from pipeline_servo.vision.detector.measure import Measured, dedupe, measure_batch, measure_many
from pipeline_servo.vision.detector.pairing import best_pair
from pipeline_servo.vision.detector.params import Detection
from pipeline_servo.vision.detector.polish import make_detection


@dataclass(frozen=True)
class Track:
    """The tracked pair: its last borders, width, misses, prediction and channel."""

    lines: NDArray[np.float64]  # (2, 3) last detected borders
    width: float
    misses: int = 0
    predicted: NDArray[np.float64] | None = None  # (2, 3) constant-velocity prediction
    channel: str = "grey"  # image channel the borders were found on ("grey" | "colour")


def predict(prev: NDArray[np.float64], cur: NDArray[np.float64], cu: float, cv: float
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


def track_direct(fr: Frame, refs: NDArray[np.float64], tr: Track) -> Detection | None:
    """Re-measure the two predicted borders directly (search ``±track_search_px``)."""
    p = fr.params
    m = measure_batch(fr, list(refs), p.n_screen_stations, p.track_search_px, 2, (0.0,))
    if m is None or len(m["support"]) != 2:
        return None
    if np.any(m["support"] < 0.6 * p.min_support):
        return None
    found = [x for x in measure_many(fr, list(m["line"]), fast=True) if x.ok]
    if len(found) != 2:
        return None
    pair = best_pair(fr, found, tr)
    if pair is None:
        return None
    return make_detection(fr, pair[0], pair[1], pair[2], "tracked", 0)


def detect_tracked(fr: Frame, gray: NDArray[np.uint8], tr: Track) -> Detection | None:
    """Search near the tracked borders; ``None`` when either is not found.

    Hough in a band of ``±track_roi_px`` around each predicted border with the angle window
    ``±track_angle_deg``, refinement, then the pair tests with the tracked width. The caller
    falls back to a full search on ``None``.
    """
    p = fr.params
    refs = tr.predicted if tr.predicted is not None else tr.lines
    if p.track_direct:
        det = track_direct(fr, refs, tr)
        if det is not None:
            return det
    edges, level, dxdy = edge_map(fr, gray)
    sc = 2.0**level
    off = (sc - 1.0) / 2.0
    win = math.radians(p.track_angle_deg)
    seeds: list[Line] = []
    n_cand = 0
    # search around the constant-velocity prediction (or the last borders without one)
    for lp in refs:
        seg = chord(fr.camera, lp, margin=0.0)
        if seg is None:
            continue
        mask = np.zeros_like(edges)
        segl = (to_image_px(fr.camera, fr.distorted, seg) - off) / sc
        thick = max(1, round(2 * p.track_roi_px / sc))
        cv2.line(mask, tuple(round(v) for v in segl[0]), tuple(round(v) for v in segl[1]),
                 255, thick)
        band = cv2.bitwise_and(edges, mask)
        th = math.atan2(lp[1], lp[0]) % math.pi  # Hough normal angle in [0, π)
        rng = None if (th - win < 0.0 or th + win > math.pi) else (th - win, th + win)
        lines = hough(fr, band, level, dxdy, rng)
        n_cand += len(lines)
        mid = seg.mean(axis=0)
        kept = 0
        for ln in lines:
            l_u = undistort_line(fr.camera, fr.distorted, ln)
            da = abs(line_angle(l_u) - line_angle(lp))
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
    found = dedupe([m for m in measure_many(fr, seeds, fast=True) if m.ok])
    best: list[Measured] = []
    for k in range(2):
        near: list[Measured] = []
        for lp in (refs[k], tr.lines[k]):
            seg = chord(fr.camera, lp, margin=0.0)
            if seg is None:
                continue
            c = seg.mean(axis=0)
            for m in found:
                da = abs(line_angle(m.line) - line_angle(lp))
                if (abs(float(m.line[:2] @ c + m.line[2])) <= p.track_roi_px
                        and min(da, math.pi - da) <= win):
                    near.append(m)
        if not near:
            return None
        best.append(max(near, key=lambda m: m.support))
    if best[0] is best[1]:
        return None
    pair = best_pair(fr, best, tr)
    if pair is None or pair[2] < p.min_confidence:
        return None
    return make_detection(fr, pair[0], pair[1], pair[2], "tracked", n_cand)
