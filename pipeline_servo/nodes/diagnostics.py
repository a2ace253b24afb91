"""Diagnostics of a node: its ``DiagnosticStatus`` on ``/diagnostics``, input rates, counters.

:class:`Diagnostics` publishes one status per node (default 1 Hz, node clock); :class:`RateMeter`
measures the rate and age of an input; :class:`Counters` counts events (dropped or refused
messages...) and mirrors them into the diagnostics; :class:`Lazy` is a value computed only when
the diagnostics are built.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node


# ======================================================================== diagnostics
class RateMeter:
    """Arrival rate [Hz] over a sliding window and age [s] of the last arrival (node clock)."""

    def __init__(self, window: int = 50) -> None:
        self._t: deque[float] = deque(maxlen=window)
        self.count = 0

    def tick(self, now_s: float) -> None:
        """Record one arrival at ``now_s`` [s]."""
        self._t.append(now_s)
        self.count += 1

    def rate(self) -> float:
        """Mean arrival rate over the window [Hz] (0 with fewer than two arrivals)."""
        if len(self._t) < 2 or self._t[-1] <= self._t[0]:
            return 0.0
        return (len(self._t) - 1) / (self._t[-1] - self._t[0])

    def age(self, now_s: float) -> float:
        """Time since the last arrival [s] (``inf`` before the first)."""
        return now_s - self._t[-1] if self._t else math.inf


class Diagnostics:
    """One ``diagnostic_msgs/DiagnosticStatus`` per node on ``/diagnostics`` (default 1 Hz).

    Inputs register with :meth:`tick` (rate and staleness are reported); counters and values
    (mode, confidence, ...) with :meth:`set`; the level and message with :meth:`status`.
    The timer uses the node's clock, so under ``use_sim_time`` it follows sim time.
    """

    def __init__(self, node: Node, period_s: float = 1.0, stale_after_s: float = 1.0) -> None:
        self._node = node
        self._rates: dict[str, RateMeter] = {}
        self._values: dict[str, Any] = {}
        self._level = DiagnosticStatus.OK
        self._message = "starting"
        self._stale_after_s = stale_after_s
        self._pub = node.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._timer = node.create_timer(period_s, self.publish)

    def _now_s(self) -> float:
        return self._node.get_clock().now().nanoseconds * 1e-9

    def tick(self, name: str, now_ns: int | None = None) -> None:
        """Record one arrival on input ``name``.

        ``now_ns``: the node clock's reading [ns] (read here when ``None``; a caller that reads
        the clock anyway passes its reading).
        """
        meter = self._rates.get(name)
        if meter is None:
            meter = self._rates[name] = RateMeter()
        meter.tick(self._now_s() if now_ns is None else now_ns * 1e-9)

    def set(self, key: str, value: Any) -> None:
        """Report ``key = value`` (converted with ``str`` when the array is built).

        A :class:`Lazy` value is evaluated only then (once per period, not per message).
        """
        self._values[key] = value

    def status(self, level: bytes, message: str) -> None:
        """Set the level (``DiagnosticStatus.OK|WARN|ERROR|STALE``) and summary message."""
        self._level = level
        self._message = message

    def build(self) -> DiagnosticArray:
        """The current ``DiagnosticArray`` (used by the timer; also handy in tests)."""
        now = self._now_s()
        values = []
        for name, meter in sorted(self._rates.items()):
            age = meter.age(now)
            values.append(KeyValue(key=f"{name}.rate_hz", value=f"{meter.rate():.3f}"))
            values.append(KeyValue(key=f"{name}.age_s", value=f"{age:.3f}"))
            values.append(KeyValue(key=f"{name}.count", value=str(meter.count)))
        for k, v in sorted(self._values.items()):
            values.append(KeyValue(key=k, value=str(v)))
        st = DiagnosticStatus(
            level=self._level, name=f"{self._node.get_name()}",
            message=self._message, hardware_id=self._node.get_fully_qualified_name(),
            values=values,
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self._node.get_clock().now().to_msg()
        return arr

    def publish(self) -> None:
        """Publish :meth:`build` on ``/diagnostics``."""
        self._pub.publish(self.build())


class Lazy:
    """A diagnostics value computed when the diagnostics are built: ``str(Lazy(f)) == str(f())``.

    For values that cost something to compute (a median over a window, a formatted vector) and
    change at every message, while ``/diagnostics`` goes out once a second.
    """

    __slots__ = ("_f",)

    def __init__(self, f: Callable[[], Any]) -> None:
        self._f = f

    def __str__(self) -> str:
        return str(self._f())


class Counters:
    """Named event counters (dropped or refused messages...), mirrored into diagnostics."""

    def __init__(self, diagnostics: Diagnostics | None = None) -> None:
        self._c: dict[str, int] = {}
        self._diag = diagnostics

    def inc(self, name: str, n: int = 1) -> int:
        """Add ``n`` to counter ``name``; returns its new value."""
        self._c[name] = self._c.get(name, 0) + n
        if self._diag is not None:
            self._diag.set(f"count.{name}", self._c[name])
        return self._c[name]

    def __getitem__(self, name: str) -> int:
        return self._c.get(name, 0)

    def as_dict(self) -> dict[str, int]:
        """A copy of all counters."""
        return dict(self._c)
