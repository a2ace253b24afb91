"""The node executables as separate processes: start, join the ROS graph, exit 0 on a signal.

Each process runs on this test's own ROS domain, localhost only, started the way ``ros2 run``
would (the console script next to the interpreter, else ``python -m``) with a params file.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
import rclpy.context
from rclpy.node import Node

from pipeline_servo.tools.run_summary import OUTPUTS_CLOSED

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
DOMAIN = 100 + (os.getpid() + 71) % 100
NODES = ("line_detector", "outer_loop", "inner_loop")
SEC = 1_000_000_000


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(DOMAIN)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _command(name: str) -> list[str]:
    script = Path(sys.executable).parent / name
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", f"pipeline_servo.nodes.{name}"]


def _start(name: str, *ros_args: str, env: dict[str, str] | None = None
           ) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*_command(name), "--ros-args", *ros_args], cwd=ROOT, env=env or _env(),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


@pytest.fixture
def graph(monkeypatch):
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=DOMAIN)
    node = Node("process_test_observer", context=ctx)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def _wait_for_nodes(observer: Node, names: set[str], procs, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if names <= set(observer.get_node_names()):
            return
        for name, p in procs.items():
            if p.poll() is not None:
                _, err = p.communicate()
                pytest.fail(f"{name} exited early with {p.returncode}:\n{err}")
        time.sleep(0.1)
    pytest.fail(f"nodes not on the graph after {timeout} s: "
                f"{sorted(names - set(observer.get_node_names()))}")


def _stop(procs: dict[str, subprocess.Popen[str]], sig: int) -> dict[str, tuple[int, str]]:
    for p in procs.values():
        p.send_signal(sig)
    t0 = time.monotonic()
    results = {}
    for name, p in procs.items():
        try:
            _, err = p.communicate(timeout=max(0.1, 5.0 - (time.monotonic() - t0)))
        except subprocess.TimeoutExpired:
            p.kill()
            _, err = p.communicate()
            results[name] = (-999, err)
            continue
        results[name] = (p.returncode, err)
    return results


def _kill_leftovers(procs: dict[str, subprocess.Popen[str]]) -> None:
    """Kill (and reap) every process of a test that is still running, whatever happened."""
    for p in procs.values():
        if p.poll() is None:
            p.kill()
            p.communicate()


def test_nodes_join_the_graph_and_exit_0_on_sigint(graph):
    procs = {n: _start(n, "--params-file", str(ROOT / "config" / "simulation.yaml"))
             for n in NODES}
    try:
        _wait_for_nodes(graph, set(NODES), procs)
        results = _stop(procs, signal.SIGINT)
    finally:
        _kill_leftovers(procs)
    for name, (rc, err) in results.items():
        assert rc == 0, f"{name} exited with {rc} within 5 s of SIGINT:\n{err}"
        assert "Traceback" not in err, f"{name}:\n{err}"
        # what sim_loop.sh looks for to tell a crash in the middleware's teardown from a failure
        assert f"{name}: {OUTPUTS_CLOSED}" in err, f"{name}:\n{err}"


def test_node_exits_0_on_sigterm(graph):
    procs = {"outer_loop": _start("outer_loop")}
    try:
        _wait_for_nodes(graph, {"outer_loop"}, procs)
        (rc, err), = _stop(procs, signal.SIGTERM).values()
    finally:
        _kill_leftovers(procs)
    assert rc == 0, err
    assert "Traceback" not in err, err


@pytest.mark.parametrize(("name", "arg", "word"), [
    ("outer_loop", "k_u:=-1.0", "k_u"),
    ("inner_loop", "F_max:=[1.0,2.0]", "F_max"),
])
def test_invalid_parameter_refuses_to_start(name, arg, word):
    p = subprocess.run([*_command(name), "--ros-args", "-p", arg], cwd=ROOT, env=_env(),
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 1
    assert word in p.stderr and "cannot start" in p.stderr


def test_outer_and_inner_loop_processes_chain_every_tick(graph, capsys):
    """IMU tick → outer_loop → references → inner_loop → wrench, across processes.

    Every control tick (50 Hz on a 100 Hz IMU) yields exactly one wrench stamped with the
    tick's IMU stamp. The round trip (IMU published → wrench received, wall clock) is printed.
    """
    import numpy as np
    from geometry_msgs.msg import WrenchStamped
    from rclpy.executors import SingleThreadedExecutor

    from pipeline_servo.geometry import R_to_quat, euler_to_R
    from pipeline_servo.nodes.messages import (
        dvl_msg,
        imu_msg,
        make_header,
        polygon_from_borders,
        stamp_to_ns,
    )
    from pipeline_servo.nodes.qos import COMMAND_QOS, RELIABLE_SENSOR_QOS

    qos = ["-p", "sensor_qos:=reliable"]
    procs = {"outer_loop": _start("outer_loop", *qos, "-p", "sync_with_camera:=false"),
             "inner_loop": _start("inner_loop", *qos)}
    node = graph
    ex = SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    got: list[WrenchStamped] = []

    def stamps() -> list[int]:
        return [stamp_to_ns(m.header.stamp) for m in got]

    node.create_subscription(WrenchStamped, "/control/wrench", got.append, COMMAND_QOS)
    pub_imu = node.create_publisher(type(imu_msg(0, "b", (0, 0, 0, 1), (0, 0, 0))),
                                    "/imu/data", RELIABLE_SENSOR_QOS)
    pub_dvl = node.create_publisher(type(dvl_msg(0, "b", (0, 0, 0))), "/dvl/twist",
                                    RELIABLE_SENSOR_QOS)
    pub_b = node.create_publisher(type(polygon_from_borders(make_header(0, "c"), None)),
                                  "/pipeline/borders", COMMAND_QOS)
    try:
        _wait_for_nodes(node, {"outer_loop", "inner_loop"}, procs)
        end = time.monotonic() + 20.0
        while not (pub_imu.get_subscription_count() >= 2 and pub_dvl.get_subscription_count()
                   >= 1 and pub_b.get_subscription_count() >= 1 and
                   node.count_publishers("/control/wrench") >= 1):
            assert time.monotonic() < end, "controller topics not matched"
            ex.spin_once(timeout_sec=0.05)
        ex.spin_once(timeout_sec=0.3)
        q = R_to_quat(euler_to_R(0.02, -0.01, 0.1))
        pub_b.publish(polygon_from_borders(make_header(0, "c"), None))

        def tick(k: int, wait_s: float) -> bool:
            """Publish IMU sample k (and a DVL sample every 20th); on a control tick wait
            up to ``wait_s`` for its wrench. True when the tick's wrench came."""
            t = k * 10_000_000
            if k % 20 == 0:
                pub_dvl.publish(dvl_msg(t, "base_link", (0.1, 0.0, 0.0)))
            pub_imu.publish(imu_msg(t, "base_link", q, (0.0, 0.01, 0.0)))
            if k % 2:
                return True
            deadline = time.monotonic() + wait_s
            while t not in stamps():
                if time.monotonic() > deadline:
                    return False
                ex.spin_once(timeout_sec=0.005)
            return True

        # Warm-up: the test sees its own readers matched, not the outer loop's writers matched
        # with the inner loop's readers, so the first references may still be lost on a loaded
        # machine. Tick until one tick's wrench comes; counting starts at the next tick.
        k0 = 0
        warm_end = time.monotonic() + 20.0
        while not tick(k0, 0.5):
            assert time.monotonic() < warm_end, "no wrench for any tick within 20 s"
            k0 += 2
        k0 += 2
        lat = []
        n_ticks = 100
        for k in range(k0, k0 + 2 * n_ticks):
            t0 = time.perf_counter()
            assert tick(k, 5.0), f"no wrench for the tick at {k * 10_000_000} ns"
            if k % 2 == 0:
                lat.append(time.perf_counter() - t0)
        ex.spin_once(timeout_sec=0.1)
        # exactly one wrench per tick from the first counted one on (the watchdogs' hold
        # wrenches before the first IMU sample carry wall-clock stamps, far from these)
        ticks = [s for s in stamps() if k0 * 10_000_000 <= s < 100 * SEC]
        assert ticks == [(k0 + 2 * j) * 10_000_000 for j in range(n_ticks)]
        results = _stop(procs, signal.SIGINT)
    finally:
        ex.shutdown()
        _kill_leftovers(procs)
    assert all(rc == 0 for rc, _ in results.values()), results
    with capsys.disabled():
        print(f"\nIMU tick -> wrench round trip over 2 processes: median "
              f"{np.median(lat) * 1e3:.2f} ms, p95 {np.percentile(lat, 95) * 1e3:.2f} ms")


def test_rclpy_executor_fallback_serves_parameters_and_exits_0(graph):
    """``PIPELINE_SERVO_SPIN=executor``: rclpy's own executor instead of the message pump."""
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    env = _env()
    env["PIPELINE_SERVO_SPIN"] = "executor"
    procs = {"outer_loop": _start("outer_loop", "-p", "k_u:=2.5", env=env)}
    try:
        _wait_for_nodes(graph, {"outer_loop"}, procs)
        client = graph.create_client(GetParameters, "/outer_loop/get_parameters")
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(GetParameters.Request(names=["k_u"]))
        ex = SingleThreadedExecutor(context=graph.context)
        ex.add_node(graph)
        ex.spin_until_future_complete(future, timeout_sec=10.0)
        ex.remove_node(graph)
        ex.shutdown()
        assert future.done(), "no answer from the parameter service"
        assert future.result().values[0].double_value == 2.5
        (rc, err), = _stop(procs, signal.SIGINT).values()
    finally:
        _kill_leftovers(procs)
    assert rc == 0, err
    assert "Traceback" not in err, err


@pytest.mark.parametrize("hang", [True, False])
def test_teardown_guard_exits_when_the_teardown_hangs(hang):
    """``teardown_guard``: a teardown that hangs past the timeout ends the process with the exit
    status it was going to have, saying so; one that finishes in time changes nothing."""
    code = (
        "import sys, time\n"
        "from pipeline_servo.nodes.runtime import teardown_guard\n"
        "with teardown_guard('probe', lambda: 3, timeout_s=0.5):\n"
        f"    time.sleep({30.0 if hang else 0.1})\n"
        "print('after the teardown')\n"
        "sys.exit(5)\n"
    )
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=20.0, cwd=ROOT)
    if hang:
        assert p.returncode == 3 and time.monotonic() - t0 < 10.0
        assert "probe: middleware teardown did not finish in 0.5 s" in p.stderr
        assert "after the teardown" not in p.stdout
    else:
        assert p.returncode == 5 and "after the teardown" in p.stdout and p.stderr == ""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("spin", ["pump", "executor"])
def test_a_signal_leaves_the_context_to_the_main_thread(sig, spin):
    """SIGINT/SIGTERM (``runtime.STOP_SIGNALS``): the main thread leaves its loop and closes its
    outputs while the context is still valid, and shuts it down itself. rclpy's own handler
    shut the context down from another thread while the main thread could be inside a wait,
    a take or a publish on it (the SIGSEGV seen now and then in ``sim_loop.sh`` runs); with it,
    ``close_outputs`` here sees the context already shut down."""
    code = (
        "import sys\n"
        "from rclpy.node import Node\n"
        "from pipeline_servo.nodes import runtime\n"
        "class Probe(Node):\n"
        "    def __init__(self):\n"
        "        super().__init__('signal_probe')\n"
        "        self.create_timer(0.05, self.tick)\n"
        "        self.ticks = 0\n"
        "    def tick(self):\n"
        "        self.ticks += 1\n"
        "        if self.ticks == 1:\n"
        "            print('spinning', flush=True)\n"
        "    def close_outputs(self):\n"
        "        print(f'context ok at close: {self.context.ok()}', flush=True)\n"
        "sys.exit(runtime.run_node(Probe, ['signal_probe']))\n"
    )
    env = _env()
    env["PIPELINE_SERVO_SPIN"] = spin
    p = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "spinning"
        time.sleep(0.2)  # inside the loop's wait
        p.send_signal(sig)
        out, err = p.communicate(timeout=10.0)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, err
    assert "context ok at close: True" in out, out + err
    assert f"signal_probe: {OUTPUTS_CLOSED}" in err and "Traceback" not in err, err
