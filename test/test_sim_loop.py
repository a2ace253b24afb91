"""End to end: ``./sim_loop.sh`` runs the closed visual loop in lockstep and meets its criteria.

Each case runs the four executables as separate processes (rendered camera at 7 Hz, Hough
detector, outer and inner loop) for the scenario's full duration (``duration_s`` of its params
file, the default of ``--duration``), then checks the summary and that no process of the run is
left. ``pool`` uses the Sec. 5.2 values unchanged; ``current`` (0.2 m/s cross current) uses the
scenario-level gains documented in ``config/scenario_current.yaml``.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest
import yaml

pytestmark = [pytest.mark.e2e, pytest.mark.slow, pytest.mark.ros]

REPO = Path(__file__).resolve().parents[1]
EXECUTABLES = ("simulator", "line_detector", "outer_loop", "inner_loop")


def _processes_of(out_dir: Path) -> list[str]:
    """Command lines of live processes that belong to the run writing into ``out_dir``."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if str(out_dir) in cmd and any(e in cmd for e in EXECUTABLES):
            found.append(f"{d.name}: {cmd}")
    return found


def _domain_processes(domain: str) -> list[str]:
    """Live processes whose environment has ROS_DOMAIN_ID == domain (the run's nodes)."""
    found = []
    needle = f"ROS_DOMAIN_ID={domain}".encode()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            env = (d / "environ").read_bytes().split(b"\0")
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if needle in env and any(e in cmd for e in EXECUTABLES):
            found.append(f"{d.name}: {cmd}")
    return found


def _scenario_duration(scenario: str) -> float:
    """``simulator.ros__parameters.duration_s`` of ``config/scenario_<scenario>.yaml``."""
    doc = yaml.safe_load((REPO / "config" / f"scenario_{scenario}.yaml").read_text())
    return float(doc["simulator"]["ros__parameters"]["duration_s"])


@pytest.mark.parametrize("scenario", ["pool", "current"])
def test_sim_loop_lockstep_meets_the_criteria(scenario, tmp_path):
    out = tmp_path / scenario
    domain = str(10 + (os.getpid() + len(scenario)) % 90)
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    t0 = time.monotonic()
    proc = subprocess.run(
        [str(REPO / "sim_loop.sh"), "--scenario", scenario, "--mode", "lockstep",
         "--domain", domain, "--out", str(out)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=900,
    )
    wall = time.monotonic() - t0
    summary_path = out / "summary.json"
    assert summary_path.exists(), proc.stdout + proc.stderr
    summary = json.loads(summary_path.read_text())
    sim = summary["simulator"]
    report = (f"{scenario}: wall {wall:.1f} s, real-time factor {sim['real_time_factor']:.2f}, "
              f"timeouts {sim['lockstep_timeouts']}, detection {sim['detection_rate']}, "
              f"heave {summary['steady']['heave_force_N']:.2f} N")
    print(report)
    (tmp_path / f"e2e_{scenario}.txt").write_text(report + "\n")
    failed = {k: c for k, c in summary["criteria"].items() if not c["pass"]}
    # the run itself went through cleanly, whatever its criteria say
    assert sim["ok"] and sim["finished"] and sim["lockstep_timeouts"] == 0, sim
    assert summary["processes"]["ok"], summary["processes"]
    # every process exited 0, or crashed in rclpy/Fast DDS's teardown after its outputs were
    # complete (a rare upstream race, reported as such: tools.run_summary.process_outcome)
    procs = summary["processes"]
    for name, rc in procs["exit_status"].items():
        assert rc == 0 or procs["outcome"][name] in ("teardown_crash", "teardown_hang"), procs
    assert procs["teardown_crashes"] == [n for n, o in procs["outcome"].items()
                                         if o in ("teardown_crash", "teardown_hang")]
    for name in ("run.csv", "plots/fig10_U_q.png", "plots/fig11_delta1.png",
                 "plots/fig12_wrench.png"):
        assert (out / name).stat().st_size > 0, name
    # nothing left behind
    time.sleep(0.5)
    assert _processes_of(out) == []
    assert _domain_processes(domain) == []
    # no --duration given: the run lasted the scenario's own duration_s
    assert sim["sim_time_s"] == pytest.approx(_scenario_duration(scenario), abs=0.02)
    # the criteria, and the exit status that reflects them
    assert proc.returncode == 0, (failed, summary.get("failures"), proc.stdout[-3000:])
    assert summary["passed"] and not failed


def _renice_controllers(domain: str, niceness: int, deadline_s: float) -> set[str]:
    """Lower the priority of the run's ``line_detector`` and ``outer_loop`` processes (found by
    their ``ROS_DOMAIN_ID``) once they exist; the names of those reniced."""
    done: dict[str, int] = {}
    t_end = time.monotonic() + deadline_s
    while len(done) < 2 and time.monotonic() < t_end:
        for line in _domain_processes(domain):
            pid, cmd = line.split(":", 1)
            for name in ("line_detector", "outer_loop"):
                if f"bin/{name} " in cmd and name not in done:
                    try:
                        os.setpriority(os.PRIO_PROCESS, int(pid), niceness)
                        done[name] = int(pid)
                    except OSError:
                        pass
        time.sleep(0.05)
    return set(done)


def test_sim_loop_lockstep_is_reproducible_under_load(tmp_path):
    """Lockstep runs are deterministic for a seed: the same record, byte for byte, when the
    detector and the outer loop are starved of CPU (reniced, with a busy process beside them),
    so that their messages reach the other processes late and in other orders. The outer loop
    then waits for announced borders with several ticks queued behind (``max_waiting_ticks``),
    and the inner loop for late references (``imu_match_timeout_s``)."""
    records = []
    for k, loaded in enumerate((False, True)):
        out = tmp_path / f"run{k}"
        domain = str(10 + (os.getpid() + 11 + k) % 90)
        cmd = [str(REPO / "sim_loop.sh"), "--scenario", "pool", "--duration", "8",
               "--domain", domain, "--out", str(out)]
        hog = None
        if loaded:
            hog = subprocess.Popen(["python3", "-c", "while True: pass"])
        try:
            proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
            if loaded:
                assert _renice_controllers(domain, 10, 30.0) == {"line_detector", "outer_loop"}
            stdout, _ = proc.communicate(timeout=600)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
        summary = json.loads((out / "summary.json").read_text())
        assert summary["simulator"]["ok"] and summary["simulator"]["finished"], stdout[-3000:]
        assert summary["simulator"]["lockstep_timeouts"] == 0
        for log in ("outer_loop.log", "inner_loop.log"):
            text = (out / "logs" / log).read_text()
            assert "tick served with older borders" not in text and \
                "using the newest" not in text, text
        records.append((out / "run.csv").read_bytes())
    assert len(records[0]) > 1000
    assert records[0] == records[1]


def test_sim_loop_timing_synchronous_overrides_the_scenario(tmp_path):
    """``--timing synchronous``: no camera latency and the inner loop on the references of the
    same tick, whatever the scenario file says (its values are 50 ms and ``trigger: imu``)."""
    sc = yaml.safe_load((REPO / "config" / "scenario_pool.yaml").read_text())
    assert sc["simulator"]["ros__parameters"]["camera_latency_s"] > 0.0
    assert sc["inner_loop"]["ros__parameters"]["trigger"] == "imu"
    out = tmp_path / "sync"
    domain = str(10 + (os.getpid() + 7) % 90)
    proc = subprocess.run(
        [str(REPO / "sim_loop.sh"), "--duration", "3", "--timing", "synchronous",
         "--domain", domain, "--out", str(out)],
        cwd=REPO, capture_output=True, text=True, timeout=300,
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["timing"] == "synchronous", proc.stdout + proc.stderr
    assert summary["simulator"]["ok"] and summary["simulator"]["camera_latency_s"] == 0.0
    assert "trigger=reference" in (out / "logs" / "inner_loop.log").read_text()
    assert "feature_latency_s=0.0" in (out / "logs" / "outer_loop.log").read_text()
    assert summary["servo_record"]["matched"] == summary["simulator"]["rows"] > 100
    bad = subprocess.run([str(REPO / "sim_loop.sh"), "--timing", "sometimes"], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--timing must be" in bad.stderr
