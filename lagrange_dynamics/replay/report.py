"""Torque statistics over a whole replay, accumulated chunk by chunk (bounded memory)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["TorqueStatistics"]


class TorqueStatistics:
    """Per joint: min and max with their times, RMS, share of samples at the effort limit.

    Args:
        names: joint names (n). limits: (n,) effort limits (inf: none).
        units: (n,) each joint's torque unit (``N m`` revolute, ``N`` prismatic); None: ``N m | N``.
    """

    def __init__(self, names: Sequence[str], limits: np.ndarray, units: Sequence[str] | None = None) -> None:
        n = len(names)
        self.names, self.limits = list(names), np.asarray(limits, float)
        self.units = list(units) if units is not None else ["N m | N"] * n
        self.count = 0
        self.min, self.max = np.full(n, np.inf), np.full(n, -np.inf)
        self.t_min, self.t_max = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
        self._sum_squares = np.zeros(n)
        self._at_limit = np.zeros(n, dtype=np.int64)
        self.first_ns: int | None = None
        self.last_ns: int | None = None

    def add(self, stamp_ns: np.ndarray, effort: np.ndarray) -> None:
        """Take one chunk: stamps (N,), torques (N, n)."""
        if not len(stamp_ns):
            return
        self.first_ns = int(stamp_ns[0]) if self.first_ns is None else self.first_ns
        self.last_ns = int(stamp_ns[-1])
        self.count += len(stamp_ns)
        lo, hi = effort.argmin(axis=0), effort.argmax(axis=0)
        cols = np.arange(effort.shape[1])
        better_lo, better_hi = effort[lo, cols] < self.min, effort[hi, cols] > self.max
        self.min = np.where(better_lo, effort[lo, cols], self.min)
        self.t_min = np.where(better_lo, stamp_ns[lo], self.t_min)
        self.max = np.where(better_hi, effort[hi, cols], self.max)
        self.t_max = np.where(better_hi, stamp_ns[hi], self.t_max)
        self._sum_squares += (effort ** 2).sum(axis=0)
        self._at_limit += (np.abs(effort) >= self.limits).sum(axis=0)

    @property
    def rms(self) -> np.ndarray:
        return np.sqrt(self._sum_squares / max(self.count, 1))

    @property
    def share_at_limit(self) -> np.ndarray:
        return self._at_limit / max(self.count, 1)

    def table(self) -> str:
        """A text table; times in seconds from the first sample; torques in each row's unit."""
        t0 = self.first_ns or 0
        width = max([5] + [len(name) for name in self.names])
        unit_width = max([4] + [len(unit) for unit in self.units])
        head = (f"{'joint':{width}} {'unit':{unit_width}} {'min':>11} {'at [s]':>9} {'max':>11} {'at [s]':>9} "
                f"{'RMS':>10} {'limit':>8} {'at limit':>9}")
        lines = [head, "-" * len(head)]
        for k, name in enumerate(self.names):
            limit = "-" if not np.isfinite(self.limits[k]) else f"{self.limits[k]:.1f}"
            lines.append(f"{name:{width}} {self.units[k]:{unit_width}} {self.min[k]:11.4f} "
                         f"{(self.t_min[k] - t0) * 1e-9:9.3f} {self.max[k]:11.4f} "
                         f"{(self.t_max[k] - t0) * 1e-9:9.3f} {self.rms[k]:10.4f} {limit:>8} "
                         f"{100 * self.share_at_limit[k]:8.2f}%")
        return "\n".join(lines)
