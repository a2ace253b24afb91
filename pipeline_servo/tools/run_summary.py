"""Run records (CSV) and the convergence criteria of a closed-loop run.

The run-record table has the columns of :data:`RUN_COLUMNS` (SI units, world NED positions, Euler
ZYX angles, body FRD velocities and wrench; an empty cell is an unknown value). This module reads
and writes it and evaluates, over the last ``window_s`` seconds of a run, the criteria of the
closed visual loop:

* ``|δ1| < delta1_max`` (Eq. 9, as recorded from the outer loop) at every sample;
* the angle between ``U`` and ``e1`` below ``U_angle_max_deg`` at every sample;
* the speed along the pipeline, ``uᵀ R V`` with ``u = (cos β, 0, sin β)``, within
  ``speed_rel_tol · v_r`` of ``v_r`` at every sample (true pose and velocity);
* ``|lateral_err| < lateral_max`` and ``|height_err| < height_max`` at every sample (camera
  centre, height w.r.t. ``desired_distance(|q*|)``);
* no non-finite value anywhere in the file, and no unknown value inside the window;
* the steady heave force, mean of ``F_z`` over the window, within ``heave_rel_tol`` of
  ``(F_b/(m g) − 1) · m g`` (≈ 0.047 m g ≈ 73.8 N for Table 1; paper, Sec. 5.2: ≈ 75 N).

Pure (numpy and the standard library); ``python -m pipeline_servo.tools.run_summary RUN.csv``
prints the evaluation as JSON.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline_servo.geometry import euler_to_R
from pipeline_servo.model import GRAVITY

Columns = dict[str, NDArray[np.float64]]
"""A run record: column name → (N,) float array (NaN where unknown)."""

RUN_COLUMNS: tuple[str, ...] = (
    "t", "p_x", "p_y", "p_z", "roll", "pitch", "yaw", "V_x", "V_y", "V_z",
    "Omega_x", "Omega_y", "Omega_z", "U_x", "U_y", "U_z", "q_x", "q_y", "q_z",
    "delta1_x", "delta1_y", "delta1_z", "F_x", "F_y", "F_z", "Gamma_x", "Gamma_y", "Gamma_z",
    "V_r_x", "V_r_y", "V_r_z", "Omega_r_x", "Omega_r_y", "Omega_r_z",
    "lateral_err", "height_err", "detected",
)
"""Header of the run-record table (COMMON run-record format)."""

SERVO_COLUMNS: tuple[str, ...] = (
    "t", "U_x", "U_y", "U_z", "q_x", "q_y", "q_z", "delta1_x", "delta1_y", "delta1_z",
    "V_r_x", "V_r_y", "V_r_z", "Omega_r_x", "Omega_r_y", "Omega_r_z",
)
"""Header of the outer loop's own record (``outer_loop`` parameter ``record_csv``): what it
published at each tick, ``t`` = the stamp [s]. :func:`merge_servo_record` puts it into a run
record."""


class RunRecordError(ValueError):
    """A run record that cannot be evaluated (missing columns, too short, unreadable)."""


# ------------------------------------------------------------------------------- processes
OUTPUTS_CLOSED = "outputs closed, shutting down"
"""What a node logs (stderr) once its outputs are complete (records closed and flushed), just
before rclpy and the middleware are torn down (``nodes.runtime.run_node``, the simulator's
``main``)."""

TEARDOWN_SIGNALS = (6, 11)
"""SIGABRT and SIGSEGV: how a crash in the middleware's teardown ends a process."""


def process_outcome(exit_status: int, log_text: str) -> str:
    """How a node of a run ended, from its exit status and its log.

    ``"ok"``: status 0, or 130 (stopped by SIGINT before it could exit 0). ``"teardown_crash"``:
    killed by SIGABRT or SIGSEGV (status ``128 + n`` from a shell, ``-n`` from Python) *after*
    it logged :data:`OUTPUTS_CLOSED`; ``"teardown_hang"``: killed by SIGKILL after that line (it
    did not exit within the grace period ``sim_loop.sh`` gives after SIGINT). Either way
    everything it had to write was written; the fault lies in rclpy/Fast DDS's own shutdown (a
    known, rare race) and changes nothing of the run; it is reported, not hidden. Anything
    else: ``"failed"``.
    """
    if exit_status in (0, 130):
        return "ok"
    signal_no = exit_status - 128 if exit_status > 128 else -exit_status
    if OUTPUTS_CLOSED in log_text:
        if signal_no in TEARDOWN_SIGNALS:
            return "teardown_crash"
        if signal_no == 9:
            return "teardown_hang"
    return "failed"


# ------------------------------------------------------------------------------------------ I/O
def format_cell(x: float | None) -> str:
    """CSV text of a value: ``""`` for unknown (``None`` or NaN), ``repr``-exact otherwise."""
    if x is None:
        return ""
    v = float(x)
    if math.isnan(v):
        return ""
    return repr(v)


def write_run_csv(path: str | Path, rows: Sequence[Sequence[float | None]]) -> Path:
    """Write rows (each in :data:`RUN_COLUMNS` order) with the header; returns the path."""
    return _write_table(path, RUN_COLUMNS, rows)


def write_servo_csv(path: str | Path, rows: Sequence[Sequence[float | None]]) -> Path:
    """Write the outer loop's record (rows in :data:`SERVO_COLUMNS` order); returns the path.

    The node's own writer (:class:`ServoRecordWriter`), given all rows at once.
    """
    w = ServoRecordWriter(path)
    try:
        for r in rows:
            w.write(r)
    finally:
        w.close()
    return w.path


class ServoRecordWriter:
    """The outer loop's record, written as it goes.

    The header at once, then one flushed line per :meth:`write` (a process that dies keeps every
    row it wrote). Raises ``OSError`` when the file cannot be created or written.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(SERVO_COLUMNS)
        self._f.flush()
        self.rows = 0

    def write(self, row: Sequence[float | None]) -> None:
        """One row in :data:`SERVO_COLUMNS` order."""
        if len(row) != len(SERVO_COLUMNS):
            raise RunRecordError(f"row has {len(row)} values, expected {len(SERVO_COLUMNS)}")
        self._w.writerow([format_cell(x) for x in row])
        self._f.flush()
        self.rows += 1

    def close(self) -> None:
        """Close the file (idempotent)."""
        if not self._f.closed:
            self._f.close()


def _write_table(path: str | Path, header: Sequence[str],
                 rows: Sequence[Sequence[float | None]]) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for r in rows:
            if len(r) != len(header):
                raise RunRecordError(f"row has {len(r)} values, expected {len(header)}")
            w.writerow([format_cell(x) for x in r])
    return p


@dataclass(frozen=True)
class RunRecord:
    """A parsed run record: its columns and how many cells held a non-finite number."""

    columns: Columns
    nonfinite_cells: int


def _read_table(path: Path, required: Sequence[str]) -> tuple[list[str], list[list[str]]]:
    """Header and rows (text) of a CSV table with the ``required`` columns.

    Raises :class:`RunRecordError` when unreadable, a column is missing or a row is not as long
    as the header.
    """
    try:
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = [h.strip() for h in next(reader)]
            rows = list(reader)
    except (OSError, StopIteration, csv.Error) as exc:
        raise RunRecordError(f"cannot read {path}: {exc}") from exc
    missing = [c for c in required if c not in header]
    if missing:
        raise RunRecordError(f"{path}: missing columns {missing}")
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise RunRecordError(f"{path}: row {i + 2} has {len(row)} cells, header {len(header)}")
    return header, rows


def read_run_csv(path: str | Path) -> RunRecord:
    """Read a run-record CSV.

    Empty cells become NaN (unknown); literal ``nan``/``inf`` cells also become NaN but are
    counted in :attr:`RunRecord.nonfinite_cells`.

    Raises :class:`RunRecordError` when the file is unreadable or lacks a column of
    :data:`RUN_COLUMNS` (extra columns are kept).
    """
    p = Path(path)
    header, rows = _read_table(p, RUN_COLUMNS)
    data = np.full((len(rows), len(header)), np.nan)
    bad = 0
    for i, row in enumerate(rows):
        for j, cell in enumerate(row):
            s = cell.strip()
            if not s:
                continue
            try:
                v = float(s)
            except ValueError as exc:
                raise RunRecordError(f"{p}: row {i + 2}, column {header[j]}: {s!r}") from exc
            if math.isfinite(v):
                data[i, j] = v
            else:
                bad += 1
    return RunRecord({h: data[:, j].copy() for j, h in enumerate(header)}, bad)


@dataclass(frozen=True)
class MergeResult:
    """What :func:`merge_servo_record` did: rows of each record and run rows filled."""

    run_rows: int
    servo_rows: int
    matched: int


def _stamp_key(cell: str, where: str) -> int:
    try:
        return round(float(cell) * 1e9)
    except ValueError as exc:
        raise RunRecordError(f"{where}: stamp {cell!r} is not a number") from exc


def merge_servo_record(run_csv: str | Path, servo_csv: str | Path,
                       out_csv: str | Path | None = None) -> MergeResult:
    """Put the outer loop's record into a run record, row by row at equal stamps.

    The cells of :data:`SERVO_COLUMNS` (but ``t``) of every run row whose ``t`` equals a stamp
    of ``servo_csv`` (compared in integer nanoseconds) are replaced by that row's cells, text
    for text (values stay exact); the other run rows are left as they are (unknown cells stay
    unknown, and the criteria then fail inside the window). Written to ``out_csv`` (default:
    ``run_csv`` itself). Raises :class:`RunRecordError` on an unreadable or incomplete file.
    """
    run_p, servo_p = Path(run_csv), Path(servo_csv)
    header, rows = _read_table(run_p, RUN_COLUMNS)
    s_header, s_rows = _read_table(servo_p, SERVO_COLUMNS)
    cols = [c for c in SERVO_COLUMNS if c != "t"]
    src = [s_header.index(c) for c in cols]
    dst = [header.index(c) for c in cols]
    st = s_header.index("t")
    by_stamp = {_stamp_key(r[st], f"{servo_p} row {i + 2}"): r for i, r in enumerate(s_rows)}
    t = header.index("t")
    matched = 0
    merged: list[list[str]] = []
    for i, row in enumerate(rows):
        got = by_stamp.get(_stamp_key(row[t], f"{run_p} row {i + 2}"))
        if got is None:
            merged.append(row)
            continue
        new = list(row)
        for j_src, j_dst in zip(src, dst, strict=True):
            new[j_dst] = got[j_src]
        merged.append(new)
        matched += 1
    out = Path(out_csv) if out_csv is not None else run_p
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(merged)
    return MergeResult(run_rows=len(rows), servo_rows=len(s_rows), matched=matched)


# ------------------------------------------------------------------------------------- criteria
@dataclass(frozen=True)
class Criteria:
    """Thresholds of the run criteria (defaults: the closed-loop acceptance of the project).

    Attributes:
        window_s: evaluation window at the end of the run [s], (0, ∞); default 20.
        delta1_max: bound on |δ1| (Eq. 9) [-], (0, 2); default 0.02.
        U_angle_max_deg: bound on ∠(U, e1) [deg], (0, 90); default 2.
        speed_rel_tol: relative tolerance of the speed along the pipe, (0, 1); default 0.10.
        lateral_max: bound on |lateral error| of the camera centre [m], (0, ∞); default 0.05.
        height_max: bound on |height error| of the camera centre [m], (0, ∞); default 0.05.
        heave_rel_tol: relative tolerance of the steady heave force, (0, 1); default 0.10.
    """

    window_s: float = 20.0
    delta1_max: float = 0.02
    U_angle_max_deg: float = 2.0
    speed_rel_tol: float = 0.10
    lateral_max: float = 0.05
    height_max: float = 0.05
    heave_rel_tol: float = 0.10

    def __post_init__(self) -> None:
        checks = {
            "window_s": (0.0, math.inf), "delta1_max": (0.0, 2.0),
            "U_angle_max_deg": (0.0, 90.0), "speed_rel_tol": (0.0, 1.0),
            "lateral_max": (0.0, math.inf), "height_max": (0.0, math.inf),
            "heave_rel_tol": (0.0, 1.0),
        }
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (math.isfinite(v) and lo < v < hi):
                raise ValueError(f"criterion {name} = {v} must lie in ({lo}, {hi})")


def expected_heave_force(mass: float, buoyancy_ratio: float, g: float = GRAVITY) -> float:
    """Steady heave control force at rest, level: ``F_c3 = (F_b − m g) = (ratio − 1) m g`` [N]."""
    return (float(buoyancy_ratio) - 1.0) * float(mass) * float(g)


def _vec(columns: Mapping[str, NDArray[np.float64]], stem: str) -> NDArray[np.float64]:
    return np.column_stack([columns[f"{stem}_{a}"] for a in "xyz"])


def speed_along_pipe(columns: Mapping[str, NDArray[np.float64]],
                     slope: float = 0.0) -> NDArray[np.float64]:
    """``uᵀ R V`` per row [m/s], with R from the recorded Euler angles and V the body velocity."""
    u = np.array([math.cos(slope), 0.0, math.sin(slope)])
    V = _vec(columns, "V")
    out = np.full(len(V), np.nan)
    for i, (r, p, y) in enumerate(zip(columns["roll"], columns["pitch"], columns["yaw"],
                                      strict=True)):
        if np.all(np.isfinite([r, p, y])) and np.all(np.isfinite(V[i])):
            out[i] = u @ (euler_to_R(r, p, y) @ V[i])
    return out


def _check(value: float, limit: float, ok: bool) -> dict[str, Any]:
    return {"value": _num(value), "limit": _num(limit), "pass": bool(ok)}


def _num(x: float) -> float | None:
    """A JSON-safe number: ``None`` for NaN/inf."""
    v = float(x)
    return v if math.isfinite(v) else None


def _max_abs(x: NDArray[np.float64]) -> float:
    return float(np.max(np.abs(x))) if x.size and np.all(np.isfinite(x)) else math.nan


REQUIRED_IN_WINDOW: tuple[str, ...] = tuple(c for c in RUN_COLUMNS if c != "detected")


def evaluate_run(
    record: RunRecord | Mapping[str, NDArray[np.float64]],
    v_r: float,
    mass: float = 160.0,
    buoyancy_ratio: float = 1.047,
    slope: float = 0.0,
    criteria: Criteria | None = None,
) -> dict[str, Any]:
    """Evaluate the criteria (module docstring) over the last ``criteria.window_s`` seconds.

    ``record`` is a :class:`RunRecord` or a bare column mapping (then no non-finite cell is
    assumed outside the arrays themselves). Returns a JSON-ready dict with ``criteria`` (each
    ``{value, limit, pass}``), ``passed`` and ``steady`` statistics. Raises
    :class:`RunRecordError` when the run is shorter than the window or lacks columns.
    """
    crit = criteria or Criteria()
    if isinstance(record, RunRecord):
        cols, nonfinite = record.columns, record.nonfinite_cells
    else:
        cols = {k: np.asarray(v, dtype=float) for k, v in record.items()}
        nonfinite = int(sum(np.count_nonzero(np.isinf(v)) for v in cols.values()))
    missing = [c for c in RUN_COLUMNS if c not in cols]
    if missing:
        raise RunRecordError(f"run record lacks columns {missing}")
    if not (math.isfinite(v_r) and v_r > 0):
        raise RunRecordError(f"v_r must be positive, got {v_r}")
    t = cols["t"]
    if t.size < 2 or not np.all(np.isfinite(t)):
        raise RunRecordError("run record has no valid time column")
    t_end = float(t[-1])
    duration = t_end - float(t[0])
    if duration < crit.window_s:
        raise RunRecordError(f"run lasts {duration:.2f} s, shorter than the {crit.window_s} s "
                             "evaluation window")
    w = t >= t_end - crit.window_s
    win = {k: v[w] for k, v in cols.items()}

    unknown_in_window = int(sum(np.count_nonzero(~np.isfinite(win[c]))
                                for c in REQUIRED_IN_WINDOW))
    d1 = np.linalg.norm(_vec(win, "delta1"), axis=1)
    U = _vec(win, "U")
    with np.errstate(invalid="ignore", divide="ignore"):
        U_angle = np.degrees(np.arccos(np.clip(U[:, 0] / np.linalg.norm(U, axis=1), -1, 1)))
    speed = speed_along_pipe(win, slope)
    speed_dev = np.abs(speed - v_r)
    heave = float(np.mean(win["F_z"])) if np.all(np.isfinite(win["F_z"])) else math.nan
    heave_ref = expected_heave_force(mass, buoyancy_ratio)

    checks = {
        "delta1_norm_max": _check(_max_abs(d1), crit.delta1_max,
                                  _max_abs(d1) < crit.delta1_max),
        "U_angle_deg_max": _check(_max_abs(U_angle), crit.U_angle_max_deg,
                                  _max_abs(U_angle) < crit.U_angle_max_deg),
        "speed_along_pipe_dev_max": _check(_max_abs(speed_dev), crit.speed_rel_tol * v_r,
                                           _max_abs(speed_dev) < crit.speed_rel_tol * v_r),
        "lateral_err_max": _check(_max_abs(win["lateral_err"]), crit.lateral_max,
                                  _max_abs(win["lateral_err"]) < crit.lateral_max),
        "height_err_max": _check(_max_abs(win["height_err"]), crit.height_max,
                                 _max_abs(win["height_err"]) < crit.height_max),
        "no_nan": {"value": {"nonfinite_cells": nonfinite,
                             "unknown_in_window": unknown_in_window},
                   "limit": 0, "pass": nonfinite == 0 and unknown_in_window == 0},
        "heave_force": _check(heave, crit.heave_rel_tol * abs(heave_ref),
                              abs(heave - heave_ref) < crit.heave_rel_tol * abs(heave_ref)),
    }
    det = win["detected"]
    det_all = cols["detected"]

    def _stat(x: NDArray[np.float64]) -> dict[str, float | None]:
        if x.size == 0 or not np.all(np.isfinite(x)):
            return {"mean": None, "std": None}
        return {"mean": _num(np.mean(x)), "std": _num(np.std(x))}

    steady = {
        "window_s": crit.window_s,
        "t_start": _num(t_end - crit.window_s),
        "t_end": _num(t_end),
        "heave_force_N": _num(heave),
        "heave_force_expected_N": _num(heave_ref),
        "force_N": {a: _stat(win[f"F_{a}"]) for a in "xyz"},
        "torque_Nm": {a: _stat(win[f"Gamma_{a}"]) for a in "xyz"},
        "speed_along_pipe": _stat(speed),
        "lateral_err": _stat(win["lateral_err"]),
        "height_err": _stat(win["height_err"]),
        "delta1_norm": _stat(d1),
        "U_angle_deg": _stat(U_angle),
        "roll_deg": _stat(np.degrees(win["roll"])),
        "pitch_deg": _stat(np.degrees(win["pitch"])),
        "yaw_deg": _stat(np.degrees(win["yaw"])),
        "detected_fraction_window": _num(np.nanmean(det)) if np.any(np.isfinite(det))
        else None,
        "detected_fraction_run": _num(np.nanmean(det_all)) if np.any(np.isfinite(det_all))
        else None,
    }
    return {
        "criteria": checks,
        "passed": all(c["pass"] for c in checks.values()),
        "steady": steady,
        "thresholds": asdict(crit),
        "v_r": float(v_r),
        "samples": int(t.size),
        "duration_s": duration,
    }


def params_from_file(path: str | Path) -> dict[str, float]:
    """Evaluation settings found in a ROS params file.

    ``v_r`` from ``outer_loop``, ``mass``, ``buoyancy_ratio`` and ``pipe_slope`` from
    ``simulator``, where present. Raises ``ValueError`` on a file that is not such a mapping.
    """
    import yaml

    doc = yaml.safe_load(Path(path).read_text())
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: not a ROS params file")

    def section(node: str) -> dict[str, Any]:
        part = doc.get(node, {}) or {}
        return part.get("ros__parameters", {}) or {}

    found: dict[str, float] = {}
    outer, sim = section("outer_loop"), section("simulator")
    if "v_r" in outer:
        found["v_r"] = float(outer["v_r"])
    for k in ("mass", "buoyancy_ratio", "pipe_slope"):
        if k in sim:
            found[k] = float(sim[k])
    return found


def main(argv: list[str] | None = None) -> int:
    """``python -m pipeline_servo.tools.run_summary RUN.csv [--v-r 0.15] [--out summary.json]``.

    Exit status 0 when the criteria are met, 1 when not, 2 on an unusable record. An ``--extra``
    JSON object with ``"ok": false`` (e.g. a simulator that timed out) also fails the run.
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("csv", type=Path)
    ap.add_argument("--v-r", type=float, default=0.15, help="reference speed v_r [m/s]")
    ap.add_argument("--mass", type=float, default=160.0)
    ap.add_argument("--buoyancy-ratio", type=float, default=1.047)
    ap.add_argument("--slope", type=float, default=0.0, help="pipeline slope β [rad]")
    ap.add_argument("--window", type=float, default=20.0, help="evaluation window [s]")
    ap.add_argument("--params-file", type=Path,
                    help="ROS params file of the run: v_r (outer_loop), mass, buoyancy_ratio "
                         "and pipe_slope (simulator) override the options above")
    ap.add_argument("--extra", type=Path, action="append", default=[],
                    help="JSON file(s) merged into the summary (e.g. the simulator's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra top-level string entries of the summary")
    ap.add_argument("--out", type=Path, help="write the summary JSON here")
    ap.add_argument("--servo-record", type=Path, metavar="FILE",
                    help="the outer loop's record (SERVO_COLUMNS): merged into the run record "
                         "at equal stamps first, and the run record rewritten with it")
    a = ap.parse_args(argv)
    merge: dict[str, Any] | None = None
    if a.servo_record is not None:
        try:
            m = merge_servo_record(a.csv, a.servo_record)
        except RunRecordError as exc:
            merge = {"ok": False, "error": str(exc)}
        else:
            merge = {"file": str(a.servo_record), **asdict(m)}
    if a.params_file is not None:
        try:
            over = params_from_file(a.params_file)
        except (OSError, ValueError) as exc:
            print(f"run_summary: {exc}", file=sys.stderr)
            return 2
        a.v_r = over.get("v_r", a.v_r)
        a.mass = over.get("mass", a.mass)
        a.buoyancy_ratio = over.get("buoyancy_ratio", a.buoyancy_ratio)
        a.slope = over.get("pipe_slope", a.slope)
    try:
        result = evaluate_run(read_run_csv(a.csv), a.v_r, a.mass, a.buoyancy_ratio, a.slope,
                              Criteria(window_s=a.window))
    except (RunRecordError, ValueError) as exc:
        result = {"passed": False, "error": str(exc)}
        status = 2
    else:
        status = 0 if result["passed"] else 1
    for kv in a.set:
        key, _, value = kv.partition("=")
        result[key] = value
    failures = [k for k, c in result.get("criteria", {}).items() if not c["pass"]]
    if merge is not None:
        result["servo_record"] = merge
        if merge.get("ok") is False:
            failures.append("servo_record: not merged")
    for extra in a.extra:
        try:
            part = json.loads(extra.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            part = {"ok": False, "error": f"unreadable: {exc}"}
        result[extra.stem] = part
        if isinstance(part, dict) and part.get("ok") is False:
            failures.append(f"{extra.stem}: not ok")
    result["failures"] = failures
    if failures and status == 0:
        result["passed"] = False
        status = 1
    text = json.dumps(result, indent=2, sort_keys=False)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")
    print(text)
    return status


if __name__ == "__main__":
    sys.exit(main())
