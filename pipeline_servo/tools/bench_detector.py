"""Benchmark of the border detector on rendered frames: accuracy over a grid, speed vs OpenCV.

``python -m pipeline_servo.tools.bench_detector --out DIR [--quick] [--frames N] [--seed S]``

Accuracy (single frames, tracking off, a fresh detector each frame): random poses and scenes
drawn over the grid of conditions — camera height above the floor 0.5–4 m, lateral offset across
the field of view, yaw ±80°, roll and pitch ±20°, clear / moderate / murky water, sensor noise,
JPEG quality 50–95 (or none), sand / gravel / pool tiles, motion blur, and frames without the
pipe. Reported per condition group and overall:

* detection rate on frames with the pipe fully in view (both borders cross the image over ≥ 40 %
  of its smaller side, the vanishing point outside): the fraction with a *correct* detection,
  i.e. both reported borders within ``WRONG_OFFSET_PX`` of the true ones;
* false detections on frames without the pipe, and **wrong detections**: frames with the pipe
  (partly) in view whose reported borders are not both the true ones (a border farther than
  ``WRONG_OFFSET_PX`` from the truth, or a pair where only one border is visible); the summary
  ``false+wrong`` counts both over all frames (every frame where the detector reports a border
  that is not there);
* border angle error [deg] and offset error [px] (mean distance of the true visible segment's
  end points to the detected line, undistorted pixels), median and 95th percentile, over all
  detections on full-view frames (wrong ones included);
* the error of q (``|q − q_true|``) and the angle of U to the true U [deg], through
  :func:`pipeline_servo.control.features.features_from_borders`.

Offsets are in pixels of a 640 px wide image: at other image sizes (``--sizes``, default
640×480 and 320×240, the size of the simulator and the sample bags; the same frames, the camera's
field of view unchanged) they are scaled by ``640 / width``.

Speed (same run, one OpenCV thread, CPU time of the thread — ``time.thread_time`` — so that other
processes on the machine do not count): the full detector with tracking on along smooth
trajectories vs a plain OpenCV baseline ``GaussianBlur(5×5) + Canny(50, 150) +
HoughLines(1 px, 1°, 100)`` on the same frames, as a time ratio, plus frames per second; and the
renderer's time per frame.

Writes ``DIR/bench_detector.json`` and ``DIR/bench_detector.md`` (the markdown table).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from pipeline_servo.control.features import FeatureError, features_from_borders
from pipeline_servo.geometry import GeometryError, euler_to_R
from pipeline_servo.sim.pipe_geometry import Pipeline
from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector import Detection, DetectorParams, LineDetector
from pipeline_servo.vision.render import GroundTruth, Renderer, SceneParams

TURBIDITY = {"clear": 0.1, "moderate": 0.35, "murky": 0.7}
IMAGING = {  # name -> (noise_sigma, jpeg_quality)
    "raw": (2.0, 0),
    "jpeg95": (2.0, 95),
    "jpeg75_noisy": (4.0, 75),
    "jpeg50_noisy": (5.0, 50),
}
FLOORS = ("sand", "gravel", "tiles")
WRONG_OFFSET_PX = 3.0
"""A detection whose larger border offset error exceeds this (px at 640 px width) is wrong."""
REFERENCE_WIDTH = 640
"""Offsets are reported in pixels of an image this wide."""


@dataclass(frozen=True)
class Frame:
    """One rendered test frame and its conditions."""

    group: str
    floor: str
    water: str
    imaging: str
    height: float
    lateral: float
    roll: float
    pitch: float
    yaw: float
    pipe_expected: bool


def line_px_from_norm(m: NDArray[np.float64], cam: CameraModel) -> NDArray[np.float64]:
    """Line ``m·(x, y, 1) = 0`` (normalized) → ``(a, b, c)``, ``a²+b² = 1`` (undistorted px)."""
    c = m[2] - m[0] * cam.cx / cam.fx - m[1] * cam.cy / cam.fy
    l = np.array([m[0] / cam.fx, m[1] / cam.fy, c])
    return l / math.hypot(l[0], l[1])


def border_errors(
    det: Detection, truth: GroundTruth, cam: CameraModel
) -> tuple[list[float], list[float]]:
    """Angle [deg] and offset [px] errors of both borders (best assignment to the true ones)."""
    assert det.borders is not None and truth.borders_norm is not None
    assert truth.lines_norm is not None
    true_l = [line_px_from_norm(m, cam) for m in truth.lines_norm]
    true_seg = [np.column_stack([cam.fx * e[:, 0] + cam.cx, cam.fy * e[:, 1] + cam.cy])
                for e in truth.borders_norm]
    det_l = []
    for b in det.borders:
        pu = np.column_stack([cam.fx * b[:, 0] + cam.cx, cam.fy * b[:, 1] + cam.cy])
        d = pu[1] - pu[0]
        n = np.array([-d[1], d[0]]) / max(math.hypot(*d), 1e-12)
        det_l.append(np.array([n[0], n[1], -float(n @ pu[0])]))

    def errs(i: int, j: int) -> tuple[float, float]:
        a = true_l[i]
        b = det_l[j]
        cosang = abs(float(a[:2] @ b[:2]))
        ang = math.degrees(math.acos(min(1.0, cosang)))
        off = float(np.mean(np.abs(true_seg[i] @ b[:2] + b[2])))
        return ang, off

    best = None
    for perm in ((0, 1), (1, 0)):
        e = [errs(0, perm[0]), errs(1, perm[1])]
        tot = sum(x[1] for x in e)
        if best is None or tot < best[0]:
            best = (tot, e)
    assert best is not None
    return [x[0] for x in best[1]], [x[1] for x in best[1]]


def feature_errors(det: Detection, truth: GroundTruth, cam: CameraModel) -> tuple[float, float]:
    """``|q − q_true|`` and the angle [deg] between U and ±U_true."""
    assert det.borders is not None and truth.silhouette is not None
    f = features_from_borders(det.borders, cam.R_body_from_optical)
    sil = truth.silhouette
    dq = float(np.linalg.norm(f.q - sil.q))
    cu = abs(float(f.U @ sil.U)) / (np.linalg.norm(f.U) * np.linalg.norm(sil.U))
    return dq, math.degrees(math.acos(min(1.0, cu)))


def sample_frames(n: int, rng: np.random.Generator, no_pipe_fraction: float = 0.15) -> list[Frame]:
    """Random frames over the grid of conditions (see the module docstring)."""
    half_fov = math.radians(27.5)
    out = []
    for _ in range(n):
        floor = FLOORS[rng.integers(len(FLOORS))]
        water = list(TURBIDITY)[rng.integers(len(TURBIDITY))]
        imaging = list(IMAGING)[rng.integers(len(IMAGING))]
        h = float(rng.uniform(0.5, 4.0))
        yaw = math.radians(rng.uniform(-80, 80))
        roll = math.radians(rng.uniform(-20, 20))
        pitch = math.radians(rng.uniform(-20, 20))
        no_pipe = bool(rng.uniform() < no_pipe_fraction)
        if no_pipe:
            lat = float(rng.choice([-1, 1]) * h * rng.uniform(2.2, 4.0))
        else:
            lat = float(rng.uniform(-0.9, 0.9) * h * math.tan(half_fov))
        out.append(Frame(f"{floor}/{water}/{imaging}", floor, water, imaging, h, lat, roll,
                         pitch, yaw, not no_pipe))
    return out


def pose_of(fr: Frame, pipe: Pipeline) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Body pose: camera at ``height`` above the floor, ``lateral`` east of the pipe."""
    z_floor = pipe.radius
    return np.array([0.37 * fr.height, fr.lateral, z_floor - fr.height]), euler_to_R(
        fr.roll, fr.pitch, fr.yaw)


def baseline(gray: NDArray[np.uint8]) -> Any:
    """The plain OpenCV pipeline the detector is compared with."""
    blur = cv2.GaussianBlur(gray, (5, 5), 1.2)
    edges = cv2.Canny(blur, 50, 150)
    return cv2.HoughLines(edges, 1, math.pi / 180, 100)


def _stats(x: list[float]) -> dict[str, float]:
    if not x:
        return {"n": 0, "median": math.nan, "p95": math.nan}
    a = np.asarray(x)
    return {"n": len(x), "median": float(np.median(a)), "p95": float(np.percentile(a, 95))}


def accuracy(frames: list[Frame], seed: int, params: DetectorParams,
             cam: CameraModel | None = None) -> dict[str, Any]:
    """Run the detector (tracking off) on every frame; collect the error statistics.

    ``cam`` defaults to :meth:`CameraModel.default` (640×480); offsets are scaled to
    ``REFERENCE_WIDTH`` px (see the module docstring).
    """
    cam = cam if cam is not None else CameraModel.default()
    px_scale = REFERENCE_WIDTH / cam.width
    pipe = Pipeline()
    renderers: dict[tuple[str, str, str], Renderer] = {}
    rows = []
    p_single = DetectorParams.from_params({**params.as_params(), "tracking": False})
    for k, fr in enumerate(frames):
        key = (fr.floor, fr.water, fr.imaging)
        if key not in renderers:
            noise, jpeg = IMAGING[fr.imaging]
            renderers[key] = Renderer(cam, SceneParams(
                floor=fr.floor, turbidity=TURBIDITY[fr.water], noise_sigma=noise,
                jpeg_quality=jpeg, seed=seed + len(renderers)), pipe)
        p_B, R = pose_of(fr, pipe)
        try:
            res = renderers[key].render(p_B, R, stamp_s=0.1 * k)
        except (GeometryError, ValueError):
            continue
        det = LineDetector(p_single, cam)
        try:
            d = det.detect(res.image)
        except ValueError as exc:
            d = Detection(None, 0.0, None, f"error:{getattr(exc, 'reason', 'input')}")
        truth = res.truth
        row: dict[str, Any] = {
            "frame": fr, "truth_full": truth.fully_in_view, "truth_in_view": truth.in_view,
            "detected": d.borders is not None, "status": d.status, "wrong": False,
        }
        if d.borders is not None and truth.in_view:
            if truth.borders_norm is None:  # one border visible: the other one is invented
                row["wrong"] = True
            else:
                ang, off = border_errors(d, truth, cam)
                off = [o * px_scale for o in off]
                row["wrong"] = max(off) > WRONG_OFFSET_PX
                if truth.fully_in_view:
                    row["ang"], row["off"] = ang, off
        if d.borders is not None and truth.fully_in_view:
            try:
                row["dq"], row["dU"] = feature_errors(d, res.truth, cam)
            except FeatureError:
                pass
        rows.append(row)

    def summarize(sel: list[dict[str, Any]]) -> dict[str, Any]:
        full = [r for r in sel if r["truth_full"]]
        none = [r for r in sel if not r["truth_in_view"]]
        seen = [r for r in sel if r["truth_in_view"]]
        n_false = sum(r["detected"] for r in none)
        n_wrong = sum(r["wrong"] for r in seen)
        ang = [a for r in full if "ang" in r for a in r["ang"]]
        off = [o for r in full if "off" in r for o in r["off"]]
        dq = [r["dq"] for r in full if "dq" in r]
        dU = [r["dU"] for r in full if "dU" in r]
        n_correct = sum(r["detected"] and not r["wrong"] for r in full)
        return {
            "frames": len(sel),
            "full_view": len(full),
            "correct": n_correct,
            "detection_rate": (n_correct / len(full)) if full else math.nan,
            "detected_any_rate": (sum(r["detected"] for r in full) / len(full)) if full
            else math.nan,
            "no_pipe": len(none),
            "false_detections": n_false,
            "false_detection_rate": (n_false / len(none)) if none else math.nan,
            "in_view": len(seen),
            "wrong_detections": n_wrong,
            "wrong_detection_rate": (n_wrong / len(seen)) if seen else math.nan,
            "false_or_wrong_rate": ((n_false + n_wrong) / len(sel)) if sel else math.nan,
            "angle_deg": _stats(ang),
            "offset_px": _stats(off),
            "q_err": _stats(dq),
            "U_err_deg": _stats(dU),
        }

    out: dict[str, Any] = {"overall": summarize(rows)}
    for label, fn in (
        ("water", lambda f: f.water),
        ("floor", lambda f: f.floor),
        ("imaging", lambda f: f.imaging),
        ("floor_water", lambda f: f"{f.floor}/{f.water}"),
        ("height", lambda f: "0.5-1.5 m" if f.height < 1.5 else ("1.5-3 m" if f.height < 3 else
                                                                   "3-4 m")),
    ):
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            groups.setdefault(fn(r["frame"]), []).append(r)
        out[label] = {g: summarize(v) for g, v in sorted(groups.items())}
    misses = [r for r in rows if r["truth_full"] and not (r["detected"] and not r["wrong"])]
    out["statuses_of_misses"] = {s: sum(1 for r in misses if r["status"] == s)
                                 for s in sorted({r["status"] for r in misses})}
    out["image_size"] = f"{cam.width}x{cam.height}"
    return out


def speed(n_frames: int, seed: int, params: DetectorParams) -> dict[str, Any]:
    """Detector (tracking on) vs baseline on the same frames of smooth trajectories."""
    cam = CameraModel.default()
    pipe = Pipeline()
    rng = np.random.default_rng(seed + 1000)
    seqs = []
    per = 50
    for s_i in range(max(1, n_frames // per)):
        floor = FLOORS[s_i % len(FLOORS)]
        r = Renderer(cam, SceneParams(floor=floor, turbidity=0.3, seed=seed + s_i), pipe)
        h0, y0, yaw0 = rng.uniform(0.8, 2.5), rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6)
        imgs = []
        truths = []
        t_render = []
        for k in range(per):
            t = k / 7.0
            p_B = np.array([0.3 * t, y0 + 0.1 * math.sin(0.5 * t), pipe.radius - h0
                            - 0.1 * math.sin(0.3 * t)])
            R = euler_to_R(0.05 * math.sin(t), 0.05 * math.cos(0.7 * t),
                           yaw0 + 0.1 * math.sin(0.4 * t))
            t0 = time.thread_time()
            res = r.render(p_B, R, stamp_s=t)
            t_render.append(time.thread_time() - t0)
            imgs.append(res.image)
            truths.append(res.truth)
        seqs.append((imgs, truths, t_render))
    # timing: interleave baseline and detector per sequence to share machine conditions
    t_base, t_det, t_ren = [], [], []
    n_det = n_full = n_full_det = n_tracked = 0
    offs: list[float] = []
    for imgs, truths, t_render in seqs:
        grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in imgs]
        det = LineDetector(params, cam)
        for g, im, truth in zip(grays, imgs, truths, strict=True):
            t0 = time.thread_time()
            baseline(g)
            t1 = time.thread_time()
            d = None
            try:
                d = det.detect(im)
                n_det += d.borders is not None
            except ValueError:
                pass
            t2 = time.thread_time()
            if d is not None:
                n_tracked += d.status == "tracked"
                if truth.fully_in_view:
                    n_full += 1
                    if d.borders is not None:
                        n_full_det += 1
                        offs += border_errors(d, truth, cam)[1]
            t_base.append(t1 - t0)
            t_det.append(t2 - t1)
        t_ren.extend(t_render)
    tb, td, tr = np.array(t_base), np.array(t_det), np.array(t_ren)
    return {
        "frames": int(td.size),
        "detected_fraction": n_det / max(1, td.size),
        "tracked_fraction": n_tracked / max(1, td.size),
        "detection_rate_full_view": n_full_det / max(1, n_full),
        "offset_px_tracking": _stats(offs),
        "baseline_ms_median": float(np.median(tb) * 1e3),
        "detector_ms_median": float(np.median(td) * 1e3),
        "detector_ms_mean": float(np.mean(td) * 1e3),
        "detector_ms_p95": float(np.percentile(td, 95) * 1e3),
        "ratio_median": float(np.median(td) / np.median(tb)),
        "ratio_mean": float(np.mean(td) / np.mean(tb)),
        "detector_fps": float(1.0 / np.mean(td)),
        "renderer_ms_median": float(np.median(tr) * 1e3),
        "renderer_ms_p95": float(np.percentile(tr, 95) * 1e3),
    }


def _fmt(x: float, spec: str = ".2f") -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else format(x, spec)


def markdown(res: dict[str, Any]) -> str:
    """The results as markdown tables."""
    def row(name: str, s: dict[str, Any]) -> str:
        return (
            f"| {name} | {s['frames']} | {s['full_view']} "
            f"| {_fmt(100 * s['detection_rate'], '.1f')} % "
            f"| {s['no_pipe']} | {_fmt(100 * s['false_detection_rate'], '.1f')} % "
            f"| {s['wrong_detections']} ({_fmt(100 * s['wrong_detection_rate'], '.1f')} %) "
            f"| {_fmt(100 * s['false_or_wrong_rate'], '.1f')} % "
            f"| {_fmt(s['angle_deg']['median'], '.3f')} / {_fmt(s['angle_deg']['p95'], '.3f')} "
            f"| {_fmt(s['offset_px']['median'], '.3f')} / {_fmt(s['offset_px']['p95'], '.3f')} "
            f"| {_fmt(s['q_err']['median'], '.4f')} "
            f"| {_fmt(s['U_err_deg']['median'], '.3f')} / {_fmt(s['U_err_deg']['p95'], '.3f')} |"
        )

    lines: list[str] = []
    for acc in res["accuracy_by_size"]:
        lines += [
            f"Accuracy at {acc['image_size'].replace('x', '×')} (offsets in px at "
            f"{REFERENCE_WIDTH} px width; detection = correct detection, borders ≤ "
            f"{WRONG_OFFSET_PX:g} px off):",
            "",
            "| group | frames | full view | detection rate | no-pipe | false det. | wrong det. "
            "(of in-view) | false+wrong | angle med/p95 [deg] | offset med/p95 [px] "
            "| q err med | U err med/p95 [deg] |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        lines.append(row("**all**", acc["overall"]))
        for label in ("water", "floor", "imaging", "height", "floor_water"):
            for g, s in acc[label].items():
                lines.append(row(f"{label}: {g}", s))
        lines.append("")
    sp = res["speed"]
    lines += [
        "| speed (1 OpenCV thread, 640×480) | value |",
        "|---|---|",
        f"| frames (tracking on) | {sp['frames']} ({100 * sp['tracked_fraction']:.0f} % tracked, "
        f"detection rate {100 * sp['detection_rate_full_view']:.1f} %, offset median/p95 "
        f"{sp['offset_px_tracking']['median']:.3f} / {sp['offset_px_tracking']['p95']:.3f} px) |",
        f"| baseline GaussianBlur+Canny+HoughLines, median | {sp['baseline_ms_median']:.2f} ms |",
        f"| full detector, median / mean / p95 | {sp['detector_ms_median']:.2f} / "
        f"{sp['detector_ms_mean']:.2f} / {sp['detector_ms_p95']:.2f} ms |",
        f"| ratio detector / baseline (median, mean) | {sp['ratio_median']:.2f}, "
        f"{sp['ratio_mean']:.2f} |",
        f"| detector frames per second (mean) | {sp['detector_fps']:.0f} |",
        f"| renderer, median / p95 | {sp['renderer_ms_median']:.2f} / "
        f"{sp['renderer_ms_p95']:.2f} ms |",
    ]
    return "\n".join(lines) + "\n"


def write_results(out: Path, stem: str, res: dict[str, Any], md: str) -> None:
    """Write ``out/stem.json`` (``res``) and ``out/stem.md`` (``md``), and print ``md``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(res, indent=2, default=str))
    (out / f"{stem}.md").write_text(md)
    print(md)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--quick", action="store_true", help="small run (about a minute)")
    ap.add_argument("--frames", type=int, default=None, help="accuracy frames (default 1500)")
    ap.add_argument("--speed-frames", type=int, default=None, help="speed frames (default 600)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sizes", default="640x480,320x240",
                    help="image sizes of the accuracy runs, comma-separated WxH (same frames)")
    args = ap.parse_args(argv)
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",") if s]
    cv2.setNumThreads(1)
    n = args.frames or (240 if args.quick else 1500)
    ns = args.speed_frames or (150 if args.quick else 600)
    params = DetectorParams()
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    frames = sample_frames(n, rng)
    accs = [accuracy(frames, args.seed, params, CameraModel.default(w, h)) for w, h in sizes]
    sp = speed(ns, args.seed, params)
    res = {
        "command": "python -m pipeline_servo.tools.bench_detector "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "python": platform.python_version(),
        "opencv": cv2.__version__,
        "machine": platform.machine(),
        "wall_s": time.perf_counter() - t0,
        "accuracy": accs[0],
        "accuracy_by_size": accs,
        "speed": sp,
    }
    write_results(args.out, "bench_detector", res, markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
