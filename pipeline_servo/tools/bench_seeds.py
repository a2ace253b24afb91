"""The detector benchmark's accuracy over many seeds, per seed and pooled, with intervals.

``python -m pipeline_servo.tools.bench_seeds --seeds 1-14 --out DIR [--sizes 640x480]
[--frames 1500] [--jobs 2]``

One seed of :mod:`pipeline_servo.tools.bench_detector` has about 290 frames with the pipe fully
in view per water class. Its detection rate there is a binomial estimate with a standard error
of ``sqrt(p (1 − p) / n)`` ≈ 0.6 percentage points at ``p = 0.99``: a detector whose true rate
is exactly 99 % reaches 99 % on only about half of the seeds. This tool runs the benchmark's
accuracy part (:func:`~pipeline_servo.tools.bench_detector.accuracy`: the same frames, tracking
off, a fresh detector each frame) for each seed and image size, and reports

* per seed: the correct-detection rate with the pipe fully in view in clear and moderately
  turbid water, and the false and wrong detections;
* pooled over the seeds: the same counts summed, each rate with its Wilson score interval
  (:func:`wilson_interval`, 95 %), per water class (clear, moderate, murky) and for false +
  wrong over all frames.

Writes ``DIR/bench_seeds.json`` and ``DIR/bench_seeds.md``. No timing: the speed is measured by
``bench_detector`` alone.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline_servo.tools.bench_detector import accuracy, sample_frames, write_results
from pipeline_servo.vision.camera import CameraModel
from pipeline_servo.vision.detector import DetectorParams

WATERS = ("clear", "moderate", "murky")
Z_95 = 1.959963984540054
"""Standard normal quantile of a two-sided 95 % interval."""


class SeedSpecError(ValueError):
    """A ``--seeds`` text that is not a list of positive integers and ranges."""


def parse_seeds(text: str) -> list[int]:
    """``"1-3,7"`` → ``[1, 2, 3, 7]`` (sorted, without repeats).

    Raises:
        SeedSpecError: empty text, a part that is not ``N`` or ``A-B`` with ``0 ≤ A ≤ B``.
    """
    out: set[int] = set()
    for part in (s.strip() for s in text.split(",")):
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise SeedSpecError(f"seed range {part!r} is not N or A-B") from None
        if a < 0 or b < a:
            raise SeedSpecError(f"seed range {part!r}: need 0 <= A <= B")
        out.update(range(a, b + 1))
    if not out:
        raise SeedSpecError(f"no seeds in {text!r}")
    return sorted(out)


def wilson_interval(k: int, n: int, z: float = Z_95) -> tuple[float, float]:
    r"""Wilson score interval of a binomial proportion ``k / n``.

    .. math::
        \frac{\hat p + z^2/2n}{1 + z^2/n} \pm \frac{z}{1 + z^2/n}
        \sqrt{\frac{\hat p (1 - \hat p)}{n} + \frac{z^2}{4 n^2}},
        \qquad \hat p = k / n.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at ``k = 0`` or
    ``k = n`` (``k = 0``: ``[0, z² / (n + z²)]``). ``n = 0`` gives ``(nan, nan)``.

    Raises:
        ValueError: ``k`` outside ``0 … n`` or ``n < 0``.
    """
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, math.nan
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


def seed_counts(acc: dict[str, Any]) -> dict[str, Any]:
    """The counts of one accuracy run (:func:`~.bench_detector.accuracy`) that pool by adding."""
    ov = acc["overall"]
    water = {w: {"full_view": acc["water"][w]["full_view"], "correct": acc["water"][w]["correct"]}
             for w in WATERS if w in acc["water"]}
    return {
        "frames": ov["frames"],
        "no_pipe": ov["no_pipe"],
        "in_view": ov["in_view"],
        "false": ov["false_detections"],
        "wrong": ov["wrong_detections"],
        "water": water,
    }


def pool(counts: list[dict[str, Any]]) -> dict[str, Any]:
    """Sum of per-seed :func:`seed_counts`, with rates and 95 % Wilson intervals."""
    tot: dict[str, Any] = {key: sum(c[key] for c in counts)
                           for key in ("frames", "no_pipe", "in_view", "false", "wrong")}
    water: dict[str, Any] = {}
    for w in WATERS:
        n = sum(c["water"].get(w, {}).get("full_view", 0) for c in counts)
        k = sum(c["water"].get(w, {}).get("correct", 0) for c in counts)
        water[w] = {"full_view": n, "correct": k, "rate": k / n if n else math.nan,
                    "interval": wilson_interval(k, n)}
    fw = tot["false"] + tot["wrong"]
    tot["false_or_wrong"] = fw
    tot["false_or_wrong_rate"] = fw / tot["frames"] if tot["frames"] else math.nan
    tot["false_or_wrong_interval"] = wilson_interval(fw, tot["frames"])
    tot["water"] = water
    return tot


def _run_one(task: tuple[int, int, int, int]) -> tuple[int, str, dict[str, Any]]:
    """One seed at one image size: ``(seed, "WxH", seed_counts)``."""
    seed, w, h, n = task
    cv2.setNumThreads(1)
    frames = sample_frames(n, np.random.default_rng(seed))
    acc = accuracy(frames, seed, DetectorParams(), CameraModel.default(w, h))
    return seed, f"{w}x{h}", seed_counts(acc)


def _pct(k: int, n: int) -> str:
    return "–" if n == 0 else f"{100.0 * k / n:.1f} %"


def _ci(iv: tuple[float, float]) -> str:
    lo, hi = iv
    return "–" if math.isnan(lo) else f"{100 * lo:.1f}–{100 * hi:.1f} %"


def markdown(res: dict[str, Any]) -> str:
    """Per-seed and pooled tables of a run."""
    lines: list[str] = []
    for size, block in res["sizes"].items():
        lines += [
            f"Pipe fully in view, correct detections at {size.replace('x', '×')} "
            "(tracking off); false = detections on frames without the pipe, wrong = borders "
            "not both the true ones:",
            "",
            "| seed | clear | moderate | murky | false / wrong | false + wrong |",
            "|---|---|---|---|---|---|",
        ]
        for seed, c in block["seeds"].items():
            wt = c["water"]
            cells = [_pct(wt[w]["correct"], wt[w]["full_view"]) if w in wt else "–"
                     for w in WATERS]
            lines.append(f"| {seed} | {' | '.join(cells)} | {c['false']} / {c['wrong']} "
                         f"| {_pct(c['false'] + c['wrong'], c['frames'])} |")
        pl = block["pooled"]
        cells = [f"{_pct(pl['water'][w]['correct'], pl['water'][w]['full_view'])} "
                 f"({pl['water'][w]['correct']}/{pl['water'][w]['full_view']}; "
                 f"95 % {_ci(pl['water'][w]['interval'])})" for w in WATERS]
        lines.append(f"| **pooled** | {' | '.join(cells)} | {pl['false']} / {pl['wrong']} "
                     f"| {_pct(pl['false_or_wrong'], pl['frames'])} "
                     f"(95 % {_ci(pl['false_or_wrong_interval'])}) |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--seeds", default="1-14", help="seeds, e.g. 1-14 or 15,16,17 (default 1-14)")
    ap.add_argument("--frames", type=int, default=1500, help="frames per seed (default 1500)")
    ap.add_argument("--sizes", default="640x480",
                    help="image sizes, comma-separated WxH (default 640x480)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        sizes = [tuple(int(v) for v in s.lower().split("x")) for s in args.sizes.split(",") if s]
        if not sizes or any(len(s) != 2 or min(s) <= 0 for s in sizes):
            raise ValueError(f"bad --sizes {args.sizes!r}")
    except ValueError as exc:
        ap.error(str(exc))
    if args.frames <= 0 or args.jobs <= 0:
        ap.error("--frames and --jobs must be positive")
    tasks = [(s, w, h, args.frames) for (w, h) in sizes for s in seeds]
    t0 = time.perf_counter()
    if args.jobs == 1:
        results = [_run_one(t) for t in tasks]
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as ex:
            results = list(ex.map(_run_one, tasks))
    sizes_out: dict[str, Any] = {}
    for (w, h) in sizes:
        key = f"{w}x{h}"
        per = {seed: c for seed, sz, c in results if sz == key}
        sizes_out[key] = {"seeds": per, "pooled": pool(list(per.values()))}
    res = {
        "command": "python -m pipeline_servo.tools.bench_seeds "
        + " ".join(argv if argv is not None else sys.argv[1:]),
        "frames_per_seed": args.frames,
        "wall_s": time.perf_counter() - t0,
        "sizes": sizes_out,
    }
    write_results(args.out, "bench_seeds", res, markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
