from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline_servo.tools import run_summary as rs

V_R = 0.15
MASS, RATIO = 160.0, 1.047


def _converging_run(duration=90.0, rate=50.0, slope=0.0):
    """A synthetic run that settles: errors decay as exp(-t/8) from large initial values."""
    t = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    n = t.size
    decay = np.exp(-t / 8.0)
    cols = {c: np.zeros(n) for c in rs.RUN_COLUMNS}
    cols["t"] = t
    cols["yaw"] = 0.3 * decay
    cols["pitch"] = np.full(n, slope)
    # body velocity such that the world velocity is v_r along the pipe (pitch = slope, yaw small)
    cols["V_x"] = np.full(n, V_R)
    cols["U_x"] = np.cos(0.3 * decay)
    cols["U_y"] = -np.sin(0.3 * decay)
    cols["q_y"] = np.full(n, 1.9901)
    cols["delta1_y"] = 0.4 * decay
    cols["delta1_z"] = -0.2 * decay
    cols["F_z"] = rs.expected_heave_force(MASS, RATIO) + 30.0 * decay
    cols["lateral_err"] = 0.4 * decay
    cols["height_err"] = -0.3 * decay
    cols["detected"] = np.ones(n)
    return cols


def _passes(cols, **kw):
    return rs.evaluate_run(cols, V_R, MASS, RATIO, **kw)


def test_expected_heave_force_is_0p047_mg():
    assert rs.expected_heave_force(160.0, 1.047) == pytest.approx(0.047 * 160 * 9.81)
    assert rs.expected_heave_force(160.0, 1.047) == pytest.approx(73.78, abs=0.01)


def test_converging_run_passes_all_criteria():
    out = _passes(_converging_run())
    assert out["passed"], out["criteria"]
    assert set(out["criteria"]) == {
        "delta1_norm_max", "U_angle_deg_max", "speed_along_pipe_dev_max", "lateral_err_max",
        "height_err_max", "no_nan", "heave_force"}
    assert out["steady"]["heave_force_N"] == pytest.approx(73.78, abs=0.05)


def test_sloped_pipe_speed_uses_the_slope():
    beta = 0.2
    cols = _converging_run(slope=beta)
    assert _passes(cols, slope=beta)["passed"]
    # evaluated against a level pipe, the same motion is still along x·cos β: within 10 %? no:
    # cos(0.2) = 0.980 -> 2 % slower, still passes; with a 0.6 rad slope mismatch it fails
    out = _passes(_converging_run(slope=0.6), slope=0.0)
    assert not out["criteria"]["speed_along_pipe_dev_max"]["pass"]


def test_speed_along_pipe_closed_form():
    cols = {"roll": np.array([0.0]), "pitch": np.array([0.0]), "yaw": np.array([math.pi / 2]),
            "V_x": np.array([0.2]), "V_y": np.array([0.1]), "V_z": np.array([0.0])}
    # yaw 90°: body x points east, body y points south (−x): along-pipe speed = −V_y
    assert rs.speed_along_pipe(cols)[0] == pytest.approx(-0.1)


FAILS = {
    "delta1_norm_max": lambda c, w: c["delta1_y"].__setitem__(w, 0.03),
    "U_angle_deg_max": lambda c, w: (c["U_x"].__setitem__(w, math.cos(math.radians(2.5))),
                                     c["U_y"].__setitem__(w, math.sin(math.radians(2.5)))),
    "speed_along_pipe_dev_max": lambda c, w: c["V_x"].__setitem__(w, 1.11 * V_R),
    "lateral_err_max": lambda c, w: c["lateral_err"].__setitem__(w, -0.06),
    "height_err_max": lambda c, w: c["height_err"].__setitem__(w, 0.051),
    "heave_force": lambda c, w: c["F_z"].__setitem__(np.ones_like(w, bool) & w, 50.0),
    "no_nan": lambda c, w: c["q_x"].__setitem__(w, np.nan),
}


@pytest.mark.parametrize("name", sorted(FAILS))
def test_each_criterion_can_fail_alone(name):
    cols = _converging_run()
    t = cols["t"]
    # a single sample (or the whole window for the mean force) 5 s before the end
    w = np.zeros(t.size, bool)
    if name == "heave_force":
        w[t >= t[-1] - 20.0] = True
    else:
        w[np.argmin(np.abs(t - (t[-1] - 5.0)))] = True
    FAILS[name](cols, w)
    out = _passes(cols)
    assert not out["passed"]
    failed = {k for k, c in out["criteria"].items() if not c["pass"]}
    assert failed == {name}


def test_transient_before_the_window_does_not_fail():
    cols = _converging_run()
    early = cols["t"] < cols["t"][-1] - 20.5
    cols["lateral_err"][early] = 1.0
    cols["q_x"][early] = np.nan  # unknown before the window is allowed
    assert _passes(cols)["passed"]


def test_too_short_or_incomplete_record_raises():
    with pytest.raises(rs.RunRecordError):
        _passes(_converging_run(duration=10.0))
    cols = _converging_run()
    del cols["height_err"]
    with pytest.raises(rs.RunRecordError):
        _passes(cols)


def test_csv_roundtrip_unknown_cells_and_literal_nan(tmp_path):
    cols = _converging_run(duration=60.0)
    rows = np.column_stack([cols[c] for c in rs.RUN_COLUMNS]).tolist()
    rows[0][rs.RUN_COLUMNS.index("U_x")] = None
    path = rs.write_run_csv(tmp_path / "run.csv", rows)
    rec = rs.read_run_csv(path)
    assert rec.nonfinite_cells == 0
    assert math.isnan(rec.columns["U_x"][0])
    np.testing.assert_array_equal(rec.columns["t"], cols["t"])
    np.testing.assert_array_equal(rec.columns["delta1_y"][1:], cols["delta1_y"][1:])
    assert rs.evaluate_run(rec, V_R)["passed"]
    # a literal nan anywhere (even early) fails no_nan
    text = path.read_text().splitlines()
    cells = text[2].split(",")
    cells[rs.RUN_COLUMNS.index("F_x")] = "nan"
    text[2] = ",".join(cells)
    path.write_text("\n".join(text) + "\n")
    rec = rs.read_run_csv(path)
    assert rec.nonfinite_cells == 1
    out = rs.evaluate_run(rec, V_R)
    assert not out["criteria"]["no_nan"]["pass"] and not out["passed"]


def test_cli_exit_status_and_extra_not_ok(tmp_path):
    cols = _converging_run(duration=60.0)
    rows = np.column_stack([cols[c] for c in rs.RUN_COLUMNS]).tolist()
    path = rs.write_run_csv(tmp_path / "run.csv", rows)
    out = tmp_path / "summary.json"
    assert rs.main([str(path), "--out", str(out), "--set", "scenario=pool"]) == 0
    summary = json.loads(out.read_text())
    assert summary["passed"] and summary["scenario"] == "pool"
    sim = tmp_path / "simulator.json"
    sim.write_text(json.dumps({"ok": False, "lockstep_timeouts": 3}))
    assert rs.main([str(path), "--out", str(out), "--extra", str(sim)]) == 1
    summary = json.loads(out.read_text())
    assert not summary["passed"] and summary["simulator"]["lockstep_timeouts"] == 3
    bad = tmp_path / "bad.csv"
    bad.write_text("t,p_x\n0,0\n")
    assert rs.main([str(bad), "--out", str(out)]) == 2


def _servo_part(cols, rows_idx):
    return [[cols[c][i] for c in rs.SERVO_COLUMNS] for i in rows_idx]


def test_merge_servo_record_fills_the_columns_at_equal_stamps_exactly(tmp_path):
    cols = _converging_run(duration=60.0)
    n = cols["t"].size
    servo_cols = [c for c in rs.SERVO_COLUMNS if c != "t"]
    empty = dict(cols)
    for c in servo_cols:
        empty[c] = np.full(n, np.nan)  # the simulator without /servo/* subscriptions
    rows = np.column_stack([empty[c] for c in rs.RUN_COLUMNS]).tolist()
    run = rs.write_run_csv(tmp_path / "run.csv", rows)
    assert not rs.evaluate_run(rs.read_run_csv(run), V_R)["passed"]  # unknown δ1, U
    # the outer loop's record, in another order and with one more row (a tick after the end)
    part = [*_servo_part(cols, range(n - 1, -1, -1)), [999.0] + [1.0] * 15]
    servo = rs.write_servo_csv(tmp_path / "outer.csv", part)
    out = tmp_path / "merged.csv"
    m = rs.merge_servo_record(run, servo, out)
    assert (m.run_rows, m.servo_rows, m.matched) == (n, n + 1, n)
    rec = rs.read_run_csv(out)
    for c in rs.RUN_COLUMNS:
        np.testing.assert_array_equal(rec.columns[c], cols[c])
    assert rs.evaluate_run(rec, V_R)["passed"]
    # identical to writing the complete record at once (text for text)
    full = rs.write_run_csv(tmp_path / "full.csv",
                            np.column_stack([cols[c] for c in rs.RUN_COLUMNS]).tolist())
    assert out.read_text() == full.read_text()


def test_merge_servo_record_leaves_unmatched_rows_unknown_and_refuses_bad_files(tmp_path):
    cols = _converging_run(duration=60.0)
    n = cols["t"].size
    rows = np.column_stack([cols[c] for c in rs.RUN_COLUMNS]).tolist()
    for r in rows:
        for c in rs.SERVO_COLUMNS[1:]:
            r[rs.RUN_COLUMNS.index(c)] = None
    run = rs.write_run_csv(tmp_path / "run.csv", rows)
    servo = rs.write_servo_csv(tmp_path / "outer.csv", _servo_part(cols, range(n - 10)))
    m = rs.merge_servo_record(run, servo)  # in place
    assert m.matched == n - 10
    rec = rs.read_run_csv(run)
    assert np.isnan(rec.columns["delta1_y"][-10:]).all()
    out = rs.evaluate_run(rec, V_R)
    assert not out["criteria"]["no_nan"]["pass"]  # unknown values inside the window
    bad = tmp_path / "bad.csv"
    bad.write_text("t,U_x\n0,1\n")
    with pytest.raises(rs.RunRecordError, match="missing columns"):
        rs.merge_servo_record(run, bad)
    with pytest.raises(rs.RunRecordError, match="cannot read"):
        rs.merge_servo_record(run, tmp_path / "absent.csv")


def test_cli_servo_record_is_merged_before_the_evaluation(tmp_path):
    cols = _converging_run(duration=60.0)
    rows = np.column_stack([cols[c] for c in rs.RUN_COLUMNS]).tolist()
    for r in rows:
        for c in rs.SERVO_COLUMNS[1:]:
            r[rs.RUN_COLUMNS.index(c)] = None
    run = rs.write_run_csv(tmp_path / "run.csv", rows)
    out = tmp_path / "summary.json"
    assert rs.main([str(run), "--out", str(out)]) == 1
    servo = rs.write_servo_csv(tmp_path / "outer.csv",
                               _servo_part(cols, range(cols["t"].size)))
    assert rs.main([str(run), "--out", str(out), "--servo-record", str(servo)]) == 0
    summary = json.loads(out.read_text())
    assert summary["servo_record"]["matched"] == cols["t"].size
    assert rs.main([str(run), "--out", str(out), "--servo-record",
                    str(tmp_path / "absent.csv")]) == 1
    assert "servo_record: not merged" in json.loads(out.read_text())["failures"]


def test_plot_run_writes_the_three_figures_and_the_errors(tmp_path):
    from pipeline_servo.tools.plot_run import main as plot_main
    from pipeline_servo.tools.plot_run import plot_run

    cols = _converging_run(duration=30.0)
    paths = plot_run(cols, tmp_path / "figs")
    names = sorted(p.name for p in paths)
    assert names == ["errors.png", "fig10_U_q.png", "fig11_delta1.png", "fig12_wrench.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    # without wrench columns the Fig. 12 file is not produced
    partial = {k: v for k, v in cols.items() if not k.startswith(("F_", "Gamma_"))}
    assert "fig12_wrench.png" not in {p.name for p in plot_run(partial, tmp_path / "p")}
    rows = np.column_stack([cols[c] for c in rs.RUN_COLUMNS]).tolist()
    csv_path = rs.write_run_csv(tmp_path / "run.csv", rows)
    assert plot_main([str(csv_path), "--out", str(tmp_path / "cli")]) == 0
    assert (tmp_path / "cli" / "fig11_delta1.png").exists()


@pytest.mark.parametrize(("status", "log", "expected"), [
    (0, "", "ok"),
    (130, "", "ok"),  # stopped by SIGINT before it could exit 0
    (139, f"... outer_loop: {rs.OUTPUTS_CLOSED}\n", "teardown_crash"),  # SIGSEGV from a shell
    (134, f"simulator: {rs.OUTPUTS_CLOSED}", "teardown_crash"),  # SIGABRT
    (-11, f"x: {rs.OUTPUTS_CLOSED}", "teardown_crash"),  # SIGSEGV seen from Python
    (139, "the run was still going", "failed"),  # a crash before its outputs were complete
    (1, f"x: {rs.OUTPUTS_CLOSED}", "failed"),  # an error exit is a failure whatever the log
    (137, f"x: {rs.OUTPUTS_CLOSED}", "teardown_hang"),  # SIGKILL after the outputs closed
    (137, "still running", "failed"),  # SIGKILL before: it hung in the run
    (-11, "", "failed"),
])
def test_process_outcome(status, log, expected):
    assert rs.process_outcome(status, log) == expected
