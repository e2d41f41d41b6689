"""Input rates for diagnostics: how many inputs came in a period, and how many were lost before the node.

Losses are counted from the inputs' stamps, where the stream is periodic (nine in ten intervals
within 25 % of the median, as a driver's state broadcaster is): a gap of k median intervals
between two stamps then means k − 1 states never reached the node (lost in DDS or dropped from a
full subscription queue). An irregular stream (a simulator catching up, several publishers) says
nothing about losses, and none are counted. Zero stamps are not counted. Times in ns.
"""

from __future__ import annotations

import numpy as np

__all__ = ["InputRate"]


class InputRate:
    """Counts inputs per diagnostics period and the gaps in their stamps."""

    def __init__(self) -> None:
        self._count = 0
        self._last_stamp = 0
        self._deltas: list[int] = []
        self.lost_total = 0

    def add(self, stamp_ns: int, now_ns: int) -> None:
        """Note one input (its header stamp, 0 = none)."""
        self._count += 1
        if stamp_ns > 0:
            if self._last_stamp and stamp_ns > self._last_stamp:
                self._deltas.append(stamp_ns - self._last_stamp)
            self._last_stamp = max(stamp_ns, self._last_stamp)

    def summary(self) -> dict[str, float]:
        """count, median interval [s] (nan without stamps) and inputs lost in the period; starts a new one."""
        count, deltas = self._count, np.asarray(self._deltas, dtype=float)
        self._count, self._deltas = 0, []
        if deltas.size < 3:
            return {"count": count, "interval_s": float("nan"), "lost": 0, "regular": False}
        median = float(np.median(deltas))
        regular = np.mean(np.abs(deltas - median) <= 0.25 * median) >= 0.9
        long = deltas[deltas > 1.5 * median]
        lost = int(np.round(long / median).sum() - long.size) if regular else 0
        self.lost_total += lost
        return {"count": count, "interval_s": median * 1e-9 if regular else float("nan"), "lost": lost,
                "regular": bool(regular)}
