"""Time in the nodes: the control-tick grid on message stamps, the wall clock of latencies.

:class:`TickGrid` decides which IMU samples are control ticks (an absolute grid of integer
nanoseconds from stamp 0, the simulator's schedule); :func:`monotonic_ns` is the wall clock of
latency measurements only (control uses stamps).
"""

from __future__ import annotations

import time


# ======================================================================== tick grid
class TickGrid:
    """Control ticks on the absolute grid ``t_n = round(n · 10⁹ / rate_hz)`` ns.

    A tick happens on the first sample stamped ``≥ t_n`` (each grid time at most once; a gap
    skips the missed ones). The grid is anchored at stamp 0, not at the first sample, so a
    simulator that schedules its control ticks the same way (integer nanoseconds from 0) and
    this loop agree on which IMU samples are ticks whatever sample the node saw first.
    """

    def __init__(self, rate_hz: float) -> None:
        self.rate_hz = float(rate_hz)
        self._n: int | None = None

    def nominal_ns(self, n: int) -> int:
        """Grid time ``t_n`` [ns]."""
        return round(n * 1_000_000_000 / self.rate_hz)

    def _first_at_or_after(self, t_ns: int) -> int:
        n = max(0, int(t_ns * self.rate_hz // 1_000_000_000) - 1)
        while self.nominal_ns(n) < t_ns:
            n += 1
        return n

    def due(self, t_ns: int) -> bool:
        """True (and the grid advances) when a sample stamped ``t_ns`` is a tick."""
        if self._n is None:
            self._n = self._first_at_or_after(t_ns)
        if t_ns < self.nominal_ns(self._n):
            return False
        self._n = self._first_at_or_after(t_ns + 1)
        return True


def monotonic_ns() -> int:
    """Wall-clock monotonic time [ns] (latency measurements only; control uses stamps)."""
    return time.monotonic_ns()
