"""Cycle timing statistics for diagnostics: compute-time percentiles and missed timer ticks.

Two times per cycle, named apart: the *compute time* is the CPU time the cycle's thread spent on it
(what the cycle costs; ``time.thread_time_ns``), the *answer time* the wall time from the callback's
start to its command sent (the compute plus any wait for a CPU or the GIL: on a loaded machine
without ``thread_priority`` most of it is waiting)."""

from __future__ import annotations

import numpy as np

__all__ = ["CycleTimes"]


class CycleTimes:
    """Collects per-cycle compute times [ns] over one diagnostics window, and tick gaps.

    Args:
        period_ns: the timer period, for counting missed ticks (0: not a timer).
    """

    def __init__(self, period_ns: int = 0) -> None:
        self.period_ns = period_ns
        self._window: list[int] = []
        self._wall: list[int] = []
        self._last_tick_ns: int | None = None
        self.missed_ticks = 0

    def tick(self, now_ns: int) -> None:
        """Note a timer callback at ``now_ns`` (monotonic); a gap of k periods counts k − 1 missed."""
        if self.period_ns and self._last_tick_ns is not None:
            gap = now_ns - self._last_tick_ns
            if gap > 1.5 * self.period_ns:
                self.missed_ticks += int(round(gap / self.period_ns)) - 1
        self._last_tick_ns = now_ns

    def add(self, compute_ns: int, answer_ns: int | None = None) -> None:
        """Record one cycle's compute (CPU) time and answer (wall) time [ns]; without ``answer_ns``
        the two are the same."""
        self._window.append(compute_ns)
        self._wall.append(compute_ns if answer_ns is None else answer_ns)

    def summary(self) -> dict[str, float]:
        """Compute time p50/p99/max and answer time p99/max [µs], and count, of the window so far;
        then start a new window."""
        if not self._window:
            nan = float("nan")
            return {"count": 0, "p50_us": nan, "p99_us": nan, "max_us": nan, "answer_p99_us": nan, "answer_max_us": nan}
        times = np.asarray(self._window, dtype=float) / 1e3
        wall = np.asarray(self._wall, dtype=float) / 1e3
        self._window, self._wall = [], []
        return {"count": int(times.size), "p50_us": float(np.percentile(times, 50)),
                "p99_us": float(np.percentile(times, 99)), "max_us": float(times.max()),
                "answer_p99_us": float(np.percentile(wall, 99)), "answer_max_us": float(wall.max())}
