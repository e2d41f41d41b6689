"""Cycle timing statistics for diagnostics: compute-time percentiles and missed timer ticks."""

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
        self._last_tick_ns: int | None = None
        self.missed_ticks = 0

    def tick(self, now_ns: int) -> None:
        """Note a timer callback at ``now_ns`` (monotonic); a gap of k periods counts k − 1 missed."""
        if self.period_ns and self._last_tick_ns is not None:
            gap = now_ns - self._last_tick_ns
            if gap > 1.5 * self.period_ns:
                self.missed_ticks += int(round(gap / self.period_ns)) - 1
        self._last_tick_ns = now_ns

    def add(self, compute_ns: int) -> None:
        """Record one cycle's compute time."""
        self._window.append(compute_ns)

    def summary(self) -> dict[str, float]:
        """p50/p99/max [µs] and count of the window so far, then start a new window."""
        if not self._window:
            return {"count": 0, "p50_us": float("nan"), "p99_us": float("nan"), "max_us": float("nan")}
        times = np.asarray(self._window, dtype=float) / 1e3
        self._window = []
        return {"count": int(times.size), "p50_us": float(np.percentile(times, 50)),
                "p99_us": float(np.percentile(times, 99)), "max_us": float(times.max())}
