"""The scenario params files of ``sim_loop.sh`` against the Sec. 5.2 values they start from.

``config/experiment.yaml`` holds the paper's Sec. 5.2 controller. ``pool`` and ``offset`` use it
unchanged; ``current`` changes exactly the three gains its header documents (integral gains
``K_i = K`` and the vertical ``k21`` re-placed with the true ``Q̄22``). These tests pin that,
check the re-placement against the closed-form zero dynamics (20), and that the cross current is
not weakened. ``sim_loop.sh`` takes its default ``--duration`` from the file.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from pipeline_servo.sim.pipe_geometry import Pipeline, desired_distance, silhouette

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config"

OUTER_GAINS = ("controller", "k_u", "k_omega", "K1", "K2", "q_star", "v_r", "r_C",
               "mu_epsilon", "mu_n", "pipeline_direction", "use_mu", "R_body_from_optical")
INNER_GAINS = ("K_V", "K_Omega", "K_iV", "K_iOmega", "r_C", "roll_actuated", "mass", "r_G", "J",
               "M_A11", "M_A12", "D_Vl", "D_Vq", "D_Omega_l", "D_Omega_q", "buoyancy_ratio",
               "F_max", "Gamma_max")
CURRENT_DEVIATIONS = {("outer_loop", "K2"), ("inner_loop", "K_iV"), ("inner_loop", "K_iOmega")}


def _load(name: str) -> dict[str, dict[str, Any]]:
    doc = yaml.safe_load((CONFIG / name).read_text())
    return {node: sec["ros__parameters"] for node, sec in doc.items()}


def _controller_diff(scenario: str) -> set[tuple[str, str]]:
    exp, sc = _load("experiment.yaml"), _load(f"scenario_{scenario}.yaml")
    diff = set()
    for node, keys in (("outer_loop", OUTER_GAINS), ("inner_loop", INNER_GAINS)):
        for k in keys:
            if sc[node][k] != exp[node][k]:
                diff.add((node, k))
    return diff


def _simulator_diff(scenario: str) -> set[str]:
    pool, sc = _load("scenario_pool.yaml")["simulator"], _load(f"scenario_{scenario}.yaml")
    keys = set(pool) | set(sc["simulator"])
    return {k for k in keys if pool.get(k) != sc["simulator"].get(k)}


@pytest.mark.parametrize("scenario", ["pool", "offset"])
def test_pool_and_offset_use_the_sec_5_2_controller_unchanged(scenario):
    assert _controller_diff(scenario) == set()


def test_current_changes_exactly_the_documented_gains():
    assert _controller_diff("current") == CURRENT_DEVIATIONS
    inner = _load("scenario_current.yaml")["inner_loop"]
    # integral time constant K/K_i = 1 s on every axis (Sec. 5.2: 10 s)
    assert inner["K_iV"] == inner["K_V"]
    assert inner["K_iOmega"] == inner["K_Omega"]
    outer = _load("scenario_current.yaml")["outer_loop"]
    exp = _load("experiment.yaml")["outer_loop"]
    assert outer["K1"] == exp["K1"] and outer["K2"][1] == exp["K2"][1]


def _true_Q_bar() -> tuple[float, float]:
    """``(Q22, Q33)`` of Eq. (8) at the desired pose above the 0.2 m cylinder."""
    pipe = Pipeline()
    d = desired_distance(1.9901, pipe.radius)
    Q = silhouette(pipe, np.array([0.0, 0.0, -d]), np.eye(3)).Q
    return float(Q[1, 1]), float(Q[2, 2])


def test_current_vertical_pair_is_a_double_pole_with_the_true_Q22():
    q22, q33 = _true_Q_bar()
    k11, k12 = _load("scenario_current.yaml")["outer_loop"]["K1"]
    k21, k22 = _load("scenario_current.yaml")["outer_loop"]["K2"]
    # s^2 + k21 s + k11 Q22 (Eq. 20, vertical): critically damped to the 4th digit of k21
    assert k21 == pytest.approx(2.0 * math.sqrt(k11 * q22), abs=1e-4)
    slow_new = max(np.roots([1.0, k21, k11 * q22]).real)
    k21_paper = _load("experiment.yaml")["outer_loop"]["K2"][0]
    slow_paper = max(np.roots([1.0, k21_paper, k11 * q22]).real)
    assert slow_new < 3.0 * slow_paper < 0.0  # at least 3x faster slow mode (-0.229 vs -0.062)
    # the lateral pair s^2 + k22 s + k12 Q33 with the paper's k22 is critically damped within 3 %
    zeta = k22 / (2.0 * math.sqrt(k12 * q33))
    assert 0.95 < zeta <= 1.0


def test_current_keeps_a_0_2_m_s_cross_current():
    sim = _load("scenario_current.yaml")["simulator"]
    v_f = np.asarray(sim["current_v_f"], dtype=float)
    assert float(np.linalg.norm(v_f)) == pytest.approx(0.2)
    assert abs(float(v_f @ Pipeline().direction)) < 1e-12  # across the pipe
    assert _simulator_diff("current") == {"current_v_f", "duration_s"}


def test_offset_differs_from_pool_in_its_start_and_duration_only():
    assert _simulator_diff("offset") == {"initial_position", "initial_rpy_deg", "duration_s"}


def test_sim_loop_rejects_an_unreadable_duration_in_the_scenario(tmp_path):
    bad = tmp_path / "bad.yaml"
    doc = yaml.safe_load((CONFIG / "scenario_pool.yaml").read_text())
    doc["simulator"]["ros__parameters"]["duration_s"] = "ninety"
    bad.write_text(yaml.safe_dump(doc))
    proc = subprocess.run([str(REPO / "sim_loop.sh"), "--scenario", str(bad),
                           "--out", str(tmp_path / "out")],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "duration_s" in proc.stderr


@pytest.mark.parametrize("scenario", ["pool", "current", "offset"])
def test_camera_latency_is_the_outer_loops_feature_latency(scenario):
    """The simulator waits for an image's borders ``camera_latency_s`` after it; the outer loop
    uses them from ``feature_latency_s`` after it. Equal, so that the detector works while the
    loop runs on and no tick waits for borders the simulator does not wait for yet."""
    sc = _load(f"scenario_{scenario}.yaml")
    L = sc["simulator"]["camera_latency_s"]
    assert L == sc["outer_loop"]["feature_latency_s"]
    # at most one control tick short of the camera period: the borders of one image are in
    # before the next image is rendered
    assert 0.0 <= L <= 1.0 / sc["simulator"]["camera_rate_hz"] - 1.0 / sc["simulator"][
        "control_rate_hz"]
