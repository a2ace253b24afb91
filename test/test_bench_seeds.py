"""The multi-seed benchmark: seed parsing, Wilson intervals, pooling and a small real run."""

from __future__ import annotations

import json
import math

import pytest

from pipeline_servo.tools import bench_seeds as bs

Z = bs.Z_95


@pytest.mark.parametrize(("text", "seeds"), [
    ("1-3,7", [1, 2, 3, 7]),
    ("7, 1-3", [1, 2, 3, 7]),
    ("5", [5]),
    ("2-2,2", [2]),
])
def test_seed_lists_and_ranges(text, seeds):
    assert bs.parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["", ",", "a", "3-1", "-2", "1-x"])
def test_bad_seed_specs_raise_the_module_error(text):
    with pytest.raises(bs.SeedSpecError):
        bs.parse_seeds(text)


@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    # closed forms: k = 0 -> [0, z^2/(n+z^2)], k = n -> [n/(n+z^2), 1]
    (0, 10, 0.0, Z * Z / (10 + Z * Z)),
    (10, 10, 10 / (10 + Z * Z), 1.0),
    # k = n/2: centre 1/2, half-width z/(1+z^2/n) * sqrt(1/(4n) + z^2/(4n^2))
    (5, 10, 0.5 - Z / (1 + Z * Z / 10) * math.sqrt(1 / 40 + Z * Z / 400),
     0.5 + Z / (1 + Z * Z / 10) * math.sqrt(1 / 40 + Z * Z / 400)),
])
def test_wilson_interval_closed_forms(k, n, lo, hi):
    got = bs.wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-12)


def test_wilson_interval_of_a_benchmark_sized_sample():
    # 287 of 290 (99.0 %): the interval holds the estimate and is about +-1.2 points wide
    lo, hi = bs.wilson_interval(287, 290)
    assert lo < 287 / 290 < hi
    assert 0.965 < lo < 0.975 and 0.995 < hi < 0.999
    # ten times the frames at the same rate: about sqrt(10) times narrower
    lo10, hi10 = bs.wilson_interval(2870, 2900)
    assert (hi - lo) / (hi10 - lo10) == pytest.approx(math.sqrt(10), rel=0.25)


@pytest.mark.parametrize(("k", "n"), [(-1, 5), (6, 5), (0, -1)])
def test_wilson_interval_rejects_impossible_counts(k, n):
    with pytest.raises(ValueError):
        bs.wilson_interval(k, n)


def test_wilson_interval_of_no_frames_is_nan():
    assert all(math.isnan(v) for v in bs.wilson_interval(0, 0))


def _counts(full_c, ok_c, full_m, ok_m, false, wrong, frames):
    return {"frames": frames, "no_pipe": 10, "in_view": frames - 10, "false": false,
            "wrong": wrong, "water": {"clear": {"full_view": full_c, "correct": ok_c},
                                      "moderate": {"full_view": full_m, "correct": ok_m}}}


def test_pooling_adds_counts_and_rates_follow():
    a = _counts(100, 99, 120, 118, 1, 2, 300)
    b = _counts(80, 80, 90, 87, 0, 1, 250)
    pl = bs.pool([a, b])
    assert pl["water"]["clear"]["full_view"] == 180 and pl["water"]["clear"]["correct"] == 179
    assert pl["water"]["moderate"]["rate"] == pytest.approx(205 / 210)
    assert pl["water"]["moderate"]["interval"] == bs.wilson_interval(205, 210)
    assert math.isnan(pl["water"]["murky"]["rate"])  # no murky counts in either seed
    assert pl["false_or_wrong"] == 4 and pl["false_or_wrong_rate"] == pytest.approx(4 / 550)
    assert pl["frames"] == 550
    # the inputs are not changed
    assert a["water"]["clear"]["correct"] == 99 and "rate" not in a["water"]["clear"]


def test_a_small_run_writes_per_seed_and_pooled_tables(tmp_path):
    rc = bs.main(["--seeds", "1-2", "--frames", "12", "--sizes", "320x240",
                  "--out", str(tmp_path)])
    assert rc == 0
    res = json.loads((tmp_path / "bench_seeds.json").read_text())
    # the same counts from two worker processes
    assert bs.main(["--seeds", "1-2", "--frames", "12", "--sizes", "320x240", "--jobs", "2",
                    "--out", str(tmp_path / "par")]) == 0
    par = json.loads((tmp_path / "par" / "bench_seeds.json").read_text())
    assert json.dumps(par["sizes"]) == json.dumps(res["sizes"])  # NaN-safe
    block = res["sizes"]["320x240"]
    assert sorted(block["seeds"]) == ["1", "2"]
    per = list(block["seeds"].values())
    assert block["pooled"]["frames"] == sum(c["frames"] for c in per) > 0
    for w in ("clear", "moderate", "murky"):
        n = sum(c["water"].get(w, {}).get("full_view", 0) for c in per)
        assert block["pooled"]["water"][w]["full_view"] == n
        k = block["pooled"]["water"][w]["correct"]
        assert 0 <= k <= n
    md = (tmp_path / "bench_seeds.md").read_text()
    assert "| **pooled** |" in md and md.count("\n| 1 |") == 1 and md.count("\n| 2 |") == 1


def test_bad_arguments_exit_with_a_usage_error(tmp_path):
    for argv in (["--seeds", "4-2"], ["--sizes", "640"], ["--frames", "0"]):
        with pytest.raises(SystemExit) as e:
            bs.main([*argv, "--out", str(tmp_path)])
        assert e.value.code == 2
