"""Process runtime of a node: stop signals, the event loop, the teardown watchdog, ``run_node``.

:data:`STOP_SIGNALS` takes SIGINT/SIGTERM instead of rclpy's handler
(:func:`init_without_signal_handlers`); :class:`MessagePump` is the single-threaded event loop of
a node (:func:`take_waiting` runs the callbacks of a subscription's waiting messages);
:func:`teardown_guard` bounds the middleware teardown; :func:`run_node` is the ``main`` of the
detector, the outer and the inner loop (the simulator runs its own loop on the same parts);
:func:`set_opencv_threads` applies the parameter ``opencv_threads``.

Only rclpy API present in ROS 2 Jazzy (rclpy 7.x) is used.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import rclpy
import rclpy.exceptions
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition, SignalHandlerOptions

from pipeline_servo.tools.run_summary import OUTPUTS_CLOSED


def set_opencv_threads(n: int) -> None:
    """``cv2.setNumThreads(n)`` (process-wide), for the parameter ``opencv_threads``."""
    import cv2

    cv2.setNumThreads(int(n))


# ======================================================================== stop signals
class _StopSignals:
    """SIGINT and SIGTERM handled by this process instead of rclpy's signal handler.

    rclpy's handler shuts every context down from its own thread, while the main thread may be
    inside a wait, a take or a publish on that context: a race that ends in a SIGSEGV now and
    then (seen in ``sim_loop.sh`` runs, before the node had closed its outputs). Here a signal
    only records its number (Python-level handlers) and, through the interpreter's wake-up file
    descriptor, makes a daemon thread trigger the guard conditions of the
    pumps (:class:`MessagePump`), so that a wait returns; the main thread raises
    ``KeyboardInterrupt`` at that point (:meth:`MessagePump.pump`) and then closes its outputs
    and shuts the middleware down itself, in order.
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self.installed = False
        self._lock = threading.Lock()
        self._guards: list[Any] = []
        self._sockets: tuple[Any, Any] | None = None  # the wake-up pair, open for life

    def install(self) -> None:
        """Handle SIGINT/SIGTERM as described above; from the main thread, before ``rclpy.init``."""
        if self.installed:
            return
        import socket

        r, w = socket.socketpair()
        w.setblocking(False)
        self._sockets = (r, w)
        signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handler)
        threading.Thread(target=self._wake, args=(r,), name="stop-signals", daemon=True).start()
        self.installed = True

    def _handler(self, signum: int, frame: object) -> None:
        self._record(signum)

    def _record(self, signum: int) -> None:
        with self._lock:
            if self.signum is None:
                self.signum = signum
            for gc in self._guards:
                gc.trigger()

    def _wake(self, r: Any) -> None:
        while True:
            data = r.recv(64)
            if not data:
                return
            for signum in data:
                if signum in (signal.SIGINT, signal.SIGTERM):
                    self._record(signum)

    def register(self, gc: Any) -> None:
        with self._lock:
            self._guards.append(gc)
            if self.signum is not None:
                gc.trigger()

    def unregister(self, gc: Any) -> None:
        with self._lock:
            if gc in self._guards:
                self._guards.remove(gc)


STOP_SIGNALS = _StopSignals()
"""The process's SIGINT/SIGTERM state (:func:`init_without_signal_handlers` installs it)."""


def init_without_signal_handlers(args: list[str]) -> None:
    """``rclpy.init`` with SIGINT/SIGTERM taken by :data:`STOP_SIGNALS`, not by rclpy's handler.

    ``KeyboardInterrupt`` then comes from :meth:`MessagePump.pump` (see :class:`_StopSignals`).
    """
    STOP_SIGNALS.install()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


def raise_if_stop_requested() -> None:
    """``KeyboardInterrupt`` once SIGINT or SIGTERM has come (:data:`STOP_SIGNALS`)."""
    if STOP_SIGNALS.signum is not None:
        raise KeyboardInterrupt


# ======================================================================== event loop
def take_waiting(sub: Any) -> int:
    """Run ``sub``'s callback on every message it has received but not taken yet; how many.

    ``take_message`` is the call ``rclpy.wait_for_message`` and rclpy's executor use. A node
    calls this to see, before it computes a tick, messages that arrived while its event loop
    was past their subscription (see the *Timing* notes of ``inner_loop`` and ``outer_loop``).
    """
    handle, msg_type, raw, cb = sub.handle, sub.msg_type, sub.raw, sub.callback
    n = 0
    while True:
        info = handle.take_message(msg_type, raw)
        if info is None:
            return n
        cb(info[0])
        n += 1


class MessagePump:
    """Single-threaded event loop of one node, a cheap stand-in for ``SingleThreadedExecutor``.

    ``SingleThreadedExecutor.spin_once`` rebuilds a wait set from every entity of the node at
    each call and runs *one* callback per call (≈ 0.5 ms of Python per callback on a small
    machine, which dominates a lockstep simulation: 100 Hz IMU and ``/clock``, 50 Hz control).
    This loop keeps one wait set and, at each wake-up, runs every ready callback:

    1. all messages already received on the subscriptions the wait reported ready,
       subscription by subscription in creation order (``take_message``, the call
       ``rclpy.wait_for_message`` uses), so the ``/clock`` of the time source is applied before
       the timers are looked at;
    2. every ready timer (``timers=True``): ``call_timer`` then its callback — timers of the
       node clock follow ``/clock`` under ``use_sim_time`` exactly as with the executor;
    3. every pending request of the services the wait reported ready (``services=True``), e.g.
       the parameter services (``get``/``set``/``list``/``describe_parameters``): callback,
       then the response.

    Only what the wait reported is looked at (``get_ready_entities``, as rclpy's executor
    does): polling every subscription and the node's six parameter services after each
    wake-up cost more than the callbacks of a lockstep tick.

    Quiet subscriptions: the subscriptions in the node's ``quiet_subscriptions`` set (an
    attribute the node may define and change at any time) are left out of the wait: their
    messages do not wake the loop and the pump does not take them; the node takes them itself
    (:func:`take_waiting`) when it needs them — the inner loop's references, which it needs only
    at its next IMU tick. A node that uses it must also drain them at a bounded period (a
    watchdog timer), so that none is lost to the subscription's history depth. (rclpy's executor,
    the fallback of :func:`run_node`, ignores the set and takes them as they come.)

    The SIGINT/SIGTERM guard condition wakes it up; :meth:`spin` returns when the context is
    shut down. Not covered (unused by these nodes): clients, waitables (QoS event handlers:
    their default callbacks only log), callback groups, coroutines.
    """

    def __init__(self, node: Node, *, timers: bool = True, services: bool = True) -> None:
        self._node = node
        self._use_timers = timers
        self._use_services = services
        # woken by rclpy's signal handler when it is installed, else by STOP_SIGNALS
        self._sigint = SignalHandlerGuardCondition(context=node.context)
        STOP_SIGNALS.register(self._sigint)
        self._ws: Any = None
        self._subset_ws: dict[tuple[int, ...], Any] = {}
        self._sizes: tuple[int, int, int] | None = None
        self._subs: list[Any] = []
        self._timers: list[Any] = []
        self._services: list[Any] = []
        self.taken = 0
        """Callbacks run so far (messages, timers and service requests)."""
        self.wakeups = 0
        """Waits made (the loop's wake-ups; a wait returns at once when something is ready)."""
        self.refresh()

    def refresh(self) -> None:
        """Pick up entities created after the pump was built (call it after creating them)."""
        node = self._node
        self._subs = list(node.subscriptions)
        self._timers = list(node.timers) if self._use_timers else []
        self._services = list(node.services) if self._use_services else []
        self._sub_ptrs = [(sub.handle.pointer, sub) for sub in self._subs]
        self._srv_ptrs = [(srv.handle.pointer, srv) for srv in self._services]
        sizes = (len(self._subs), len(self._timers), len(self._services))
        if sizes != self._sizes:
            self._ws = _rclpy.WaitSet(sizes[0], 1, sizes[1], 0, sizes[2], 0,
                                      node.context.handle)
            self._sizes = sizes

    def _run_timers(self) -> int:
        n = 0
        for tmr in self._timers:
            if tmr.handle.is_timer_ready():
                tmr.handle.call_timer()
                tmr.callback()
                n += 1
        return n

    @staticmethod
    def _serve(srv: Any) -> int:
        n = 0
        while True:
            request, header = srv.handle.service_take_request(srv.srv_type.Request)
            if header is None:
                return n
            srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
            n += 1

    def take_all(self) -> int:
        """Run the callbacks of all messages, timers and requests ready now; how many ran."""
        n = 0
        for sub in self._subs:
            n += take_waiting(sub)
        n += self._run_timers()
        for srv in self._services:
            n += self._serve(srv)
        self.taken += n
        return n

    def _take_ready(self, ws: Any) -> int:
        """Like :meth:`take_all`, for the subscriptions and services ``ws`` reported ready.

        Subscriptions and services are level-triggered in ``rcl_wait`` (ready while they hold
        data), so one that is not in the ready list has nothing to take; timers are few and
        polled (a ``/clock`` message taken in this pass can make one due).
        """
        n = 0
        ready = ws.get_ready_entities("subscription")
        if ready:
            for ptr, sub in self._sub_ptrs:
                if ptr in ready:
                    n += take_waiting(sub)
        n += self._run_timers()
        if self._srv_ptrs:
            ready = ws.get_ready_entities("service")
            if ready:
                for ptr, srv in self._srv_ptrs:
                    if ptr in ready:
                        n += self._serve(srv)
        self.taken += n
        return n

    def pump(self, timeout_s: float | None, wake_on: Sequence[Any] | None = None) -> int:
        """Run what is ready, else wait up to ``timeout_s`` and run what became ready.

        ``timeout_s`` is wall time [s]; ``None`` waits until something happens. ``wake_on``
        (subscriptions of the node) restricts what ends the wait: messages on the other
        subscriptions stay queued (no wake-up, no context switch) and are taken with the rest
        after the wait. Returns the number of callbacks run. Raises ``KeyboardInterrupt`` once
        SIGINT or SIGTERM has come (:data:`STOP_SIGNALS`), before and after the wait.
        """
        raise_if_stop_requested()
        if not self._node.context.ok():
            return 0
        timeout_ns = -1 if timeout_s is None else max(0, int(timeout_s * 1e9))
        if wake_on is not None:
            n = self.take_all()
            if n or timeout_ns == 0:
                return n
            key = tuple(id(sub) for sub in wake_on)
            ws = self._subset_ws.get(key)
            if ws is None:
                ws = _rclpy.WaitSet(len(wake_on), 1, 0, 0, 0, 0, self._node.context.handle)
                self._subset_ws[key] = ws
            ws.clear_entities()
            for sub in wake_on:
                ws.add_subscription(sub.handle)
            ws.add_guard_condition(self._sigint.handle)
            ws.wait(timeout_ns)
            self.wakeups += 1
            raise_if_stop_requested()
            return self.take_all()
        # the whole node: one wait (it returns at once when something is ready already), then
        # the callbacks of what it reported ready
        ws = self._ws
        ws.clear_entities()
        quiet = getattr(self._node, "quiet_subscriptions", None)
        for sub in self._subs:
            if not quiet or sub not in quiet:
                ws.add_subscription(sub.handle)
        for tmr in self._timers:
            ws.add_timer(tmr.handle)
        for srv in self._services:
            ws.add_service(srv.handle)
        ws.add_guard_condition(self._sigint.handle)
        ws.wait(timeout_ns)
        self.wakeups += 1
        raise_if_stop_requested()
        return self._take_ready(ws)

    def spin(self) -> None:
        """Run callbacks until the context is shut down (SIGINT, SIGTERM, ``rclpy.shutdown``)."""
        while self._node.context.ok():
            self.pump(None)

    def destroy(self) -> None:
        """Release the wait sets and the SIGINT guard condition (before the node is destroyed).

        The wait sets hold the rcl handles of the node's entities; they are emptied and destroyed
        here, while the node and the context still exist, not left to the garbage collector
        after ``rclpy.shutdown``.
        """
        for ws in [self._ws, *self._subset_ws.values()]:
            if ws is not None:
                ws.clear_entities()
                ws.destroy_when_not_in_use()
        self._ws = None
        self._subset_ws = {}
        STOP_SIGNALS.unregister(self._sigint)
        self._sigint.destroy()


# ======================================================================== main helper
TEARDOWN_TIMEOUT_S = 3.0
"""Longest wall time the middleware teardown (``destroy_node``, ``rclpy`` shutdown) may take
before the process exits without it (:func:`teardown_guard`); below the 5 s ``sim_loop.sh``
grants a node after SIGINT."""


@contextmanager
def teardown_guard(name: str, exit_status: Callable[[], int],
                   timeout_s: float = TEARDOWN_TIMEOUT_S) -> Iterator[None]:
    """Watchdog over the middleware teardown of a node whose outputs are complete.

    Rarely, rclpy/Fast DDS's shutdown hangs (or crashes; that cannot be guarded). If the block has
    not finished after ``timeout_s`` of wall time, the process says so on stderr and exits at
    once with ``exit_status()`` (``os._exit``: the outputs were closed before, see
    ``tools.run_summary.OUTPUTS_CLOSED``).
    """
    def expired() -> None:
        print(f"{name}: middleware teardown did not finish in {timeout_s} s: exiting without it",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(exit_status())

    timer = threading.Timer(timeout_s, expired)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


SPIN_ENV = "PIPELINE_SERVO_SPIN"
"""Environment variable choosing the loop of :func:`run_node`: ``pump`` (default,
:class:`MessagePump`) or ``executor`` (rclpy's ``SingleThreadedExecutor``, public API only — the
fallback should a future rclpy change the wait-set calls the pump makes)."""


def run_node(factory: Callable[..., Node], argv: list[str] | None = None) -> int:
    """Initialise rclpy, build the node, run it on a :class:`MessagePump`, and exit cleanly.

    ``argv`` is the full command line (program name first), ``sys.argv`` when ``None``; ROS
    arguments (``--ros-args --params-file ...``) are handled by rclpy. SIGINT (rclpy's handler:
    ``KeyboardInterrupt``) and SIGTERM / external shutdown (the context is shut down) end
    the loop; the node is destroyed, the context shut down and 0 returned. A node that cannot be
    built (invalid parameter values) makes it log the reason and return 1.
    """
    args = list(sys.argv if argv is None else argv)
    if not args or args[0].startswith("-"):
        args = ["pipeline_servo", *args]
    init_without_signal_handlers(args)
    node: Node | None = None
    rc = 0
    try:
        try:
            node = factory()
        except (ValueError, TypeError, rclpy.exceptions.ParameterException) as e:
            print(f"{args[0]}: cannot start: {e}", file=sys.stderr)
            return 1
        if os.environ.get(SPIN_ENV, "pump") == "executor":
            executor = SingleThreadedExecutor(context=node.context)
            executor.add_node(node)
            try:
                while node.context.ok():  # SIGINT/SIGTERM: STOP_SIGNALS, seen within 0.1 s
                    raise_if_stop_requested()
                    executor.spin_once(timeout_sec=0.1)
            finally:
                executor.shutdown()
        else:
            pump = MessagePump(node)
            try:
                pump.spin()
            finally:
                pump.destroy()
    except (KeyboardInterrupt, ExternalShutdownException):
        rc = 0
    finally:
        if node is not None:
            close = getattr(node, "close_outputs", None)
            if close is not None:
                try:
                    close()
                except Exception as e:  # shutting down: report, never mask the exit status
                    print(f"close_outputs: {e}", file=sys.stderr)
            print(f"{node.get_name()}: {OUTPUTS_CLOSED}", file=sys.stderr, flush=True)
        with teardown_guard(args[0] if node is None else node.get_name(), lambda: rc):
            if node is not None:
                try:
                    node.destroy_node()
                except Exception as e:  # shutting down: report, never mask the exit status
                    print(f"destroy_node: {e}", file=sys.stderr)
            rclpy.try_shutdown()
    return rc
