"""Static holds found in a recorded joint-state stream: where an arm stood still, and what held it.

A hold is a stretch of at least ``min_duration`` [s] in which every joint's speed stays below
``still_speed`` [rad/s | m/s] (speed from the positions, np.gradient over the samples' times, so
a stream without velocities works too). Its first ``settle`` [s] are dropped (the arm settling,
a drive's integrator winding up); over the rest, position and effort are averaged. With real
friction, approach each pose from both sides: the average of the two holds cancels the static
friction that the fit would otherwise take for weight. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["HoldSegments", "find_holds"]


@dataclass(frozen=True)
class HoldSegments:
    """Holds found: mean position (K, n) [rad | m], mean effort (K, n) [N m | N], and the
    [start, end] time of the averaged part of each (K, 2) [s]."""

    q: np.ndarray
    effort: np.ndarray
    spans: np.ndarray

    @property
    def count(self) -> int:
        return int(self.q.shape[0])


def find_holds(times: np.ndarray, q: np.ndarray, effort: np.ndarray, still_speed: float = 2e-3,
               min_duration: float = 0.5, settle: float = 0.2) -> HoldSegments:
    """The holds in samples at ``times`` (N,) [s, increasing] of positions and efforts (N, n)."""
    times, q, effort = np.asarray(times, float), np.asarray(q, float), np.asarray(effort, float)
    n = q.shape[1]
    if times.size < 3:
        return HoldSegments(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, 2)))
    speed = np.abs(np.gradient(q, times, axis=0)).max(axis=1)
    still = np.concatenate([[False], speed < still_speed, [False]])
    edges = np.flatnonzero(np.diff(still.astype(np.int8)))
    rows_q, rows_effort, spans = [], [], []
    for start, stop in zip(edges[::2], edges[1::2]):  # still over samples [start, stop)
        if times[stop - 1] - times[start] < min_duration:
            continue
        keep = np.arange(start, stop)[times[start:stop] >= times[start] + settle]
        if keep.size == 0:
            continue
        rows_q.append(q[keep].mean(axis=0))
        rows_effort.append(effort[keep].mean(axis=0))
        spans.append((times[keep[0]], times[keep[-1]]))
    if not rows_q:
        return HoldSegments(np.zeros((0, n)), np.zeros((0, n)), np.zeros((0, 2)))
    return HoldSegments(np.array(rows_q), np.array(rows_effort), np.array(spans))
