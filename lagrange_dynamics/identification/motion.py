"""q̇ and q̈ estimated from recorded positions, for identification.

A recording holds q (and usually q̇) at the drives' rate; q̈ is never measured. A gap is a gap:
:func:`estimate_motions` splits the recording where consecutive samples are further apart than
:func:`max_bridged_gap` (the longer of 3 sample periods and a tenth of the cut-off's period: a
pause, a restart, a stretch of dropped messages) and estimates each piece on its own, so that
no motion or torque is invented across a pause. Inside a piece, the few samples lost on the way
(gaps longer than 1.5 periods, up to that bound) are filled by linear interpolation onto an
even grid at the median rate, as the filter needs; below a tenth of the cut-off's period that
interpolation is accurate to well under 1 % of what the filter passes. Each signal is
low-passed by a zero-phase Butterworth filter (order 4 forward and backward, scipy
``filtfilt``: no lag, so the estimate stays aligned with the torque, which gets the same filter so
that both see the same band), then differentiated by central differences on the samples' times.
The filter rings at the ends of a piece: ``trim_s`` seconds are dropped at each end of the
recording (where the motion itself starts and stops too), and at an end made by a gap only what
the filter needs to settle, :data:`SETTLE_PERIODS` cut-off periods (at most ``trim_s``): measured
on random smooth motions at 1 kHz and 10 Hz, q̈ is within 0.003 % of its range beyond 5 periods,
0.3 % beyond 3 (a 1 s trim at each end of every piece kept 20 % of a 20 s log with a 15 ms gap
every 2.5 s at 10 Hz; this keeps 54.5 %). A piece too short for its trims is dropped, and said. :func:`split_tail` keeps a recording's
last share out of a fit (a held-out tail, with a guard of one cut-off period on each side of
the split, so that the zero-phase filter carries nothing across it).
numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from lagrange_dynamics.errors import LagrangeError

__all__ = ["EstimatedMotion", "SplitMotion", "estimate_motion", "estimate_motions", "max_bridged_gap", "split_tail"]

MAX_GAP_PERIODS = 3.0  # a gap of up to this many sample periods is bridged, whatever the cut-off
SETTLE_PERIODS = 5.0  # cut-off periods trimmed at a piece's end made by a gap (module docstring)


@dataclass
class EstimatedMotion:
    """The samples kept: t (N,) [s]; q, q̇, q̈, τ (N, n); the sample rate [Hz] and the cut-off used."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    tau: np.ndarray
    rate_hz: float
    cutoff_hz: float


def _checked_samples(t, q, qd, effort, cutoff_hz: float) -> tuple:
    """(t, q, q̇ or None, effort, Δt, median rate [Hz]) with repeated stamps dropped (a state sent
    twice: the first kept); LagrangeError for too few samples, times not increasing, or a cut-off
    not below the Nyquist rate."""
    t = np.asarray(t, float)
    q, effort = np.asarray(q, float), np.asarray(effort, float)
    qd = None if qd is None else np.asarray(qd, float)
    if t.size > 1:
        unique = np.concatenate([[True], np.diff(t) > 0])
        t, q, effort = t[unique], q[unique], effort[unique]
        qd = None if qd is None else qd[unique]
    if t.size < 30:
        raise LagrangeError(f"{t.size} samples: too few to filter (at least 30)")
    dt = np.diff(t)
    if not (dt > 0).all():
        raise LagrangeError("sample times are not increasing (repeated or reordered stamps)")
    rate = 1.0 / float(np.median(dt))
    if not 0 < cutoff_hz < 0.5 * rate:
        raise LagrangeError(f"cut-off {cutoff_hz:g} Hz: must be above 0 and below half the sample rate "
                            f"({0.5 * rate:.1f} Hz)")
    return t, q, qd, effort, dt, rate


def estimate_motion(t: np.ndarray, q: np.ndarray, qd: np.ndarray | None, effort: np.ndarray, cutoff_hz: float,
                    trim_s: float = 0.5, trim_end_s: float | None = None) -> EstimatedMotion:
    """Filter and differentiate one recording's samples (module docstring).

    Args:
        t: (N,) [s], increasing. q, effort: (N, n). qd: (N, n) measured, or None (then from q).
        cutoff_hz: the filters' cut-off; below half the sample rate.
        trim_s: dropped at the start [s], and at the end unless ``trim_end_s`` [s] is given.

    Raises:
        LagrangeError: too few samples, times not increasing, or the cut-off above the Nyquist rate.
    """
    t, q, qd, effort, dt, rate = _checked_samples(t, q, qd, effort, cutoff_hz)
    if (dt > 1.5 / rate).any():  # states lost on the way: the filter needs even steps, so onto a uniform grid
        grid = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * rate + 1e-6)) + 1) / rate

        def even(x: np.ndarray) -> np.ndarray:
            x = np.asarray(x, float)
            return np.stack([np.interp(grid, t, x[:, j]) for j in range(x.shape[1])], axis=1)

        q, effort, qd = even(q), even(effort), (None if qd is None else even(qd))
        t = grid
    b, a = butter(4, cutoff_hz / (0.5 * rate))

    def smooth(x: np.ndarray) -> np.ndarray:
        return filtfilt(b, a, x, axis=0)

    q_f = smooth(np.asarray(q, float))
    qd_f = smooth(np.asarray(qd, float)) if qd is not None else np.gradient(q_f, t, axis=0)
    qdd = np.gradient(qd_f, t, axis=0)
    tau = smooth(np.asarray(effort, float))
    trim_end_s = trim_s if trim_end_s is None else trim_end_s
    keep = (t >= t[0] + trim_s) & (t <= t[-1] - trim_end_s)
    if keep.sum() < 10:
        raise LagrangeError(f"{t[-1] - t[0]:.2f} s of samples: nothing left after trimming {trim_s:g} s at the start "
                            f"and {trim_end_s:g} s at the end")
    return EstimatedMotion(t[keep], q_f[keep], qd_f[keep], qdd[keep], tau[keep], rate, cutoff_hz)


def max_bridged_gap(rate_hz: float, cutoff_hz: float) -> float:
    """The longest gap [s] between two samples that is bridged by interpolation (module docstring)."""
    return max(MAX_GAP_PERIODS / rate_hz, 0.1 / cutoff_hz)


@dataclass
class SplitMotion:
    """A recording's estimate, piece by piece: the pieces kept, the gaps split at [s] (their
    lengths), the pieces dropped as too short (start [s] from the first sample, duration [s])."""

    pieces: list[EstimatedMotion]
    gaps_s: list[float]
    dropped: list[tuple[float, float]]

    def describe(self) -> str:
        """One line for a tool's output: what was split and dropped, or ""."""
        if not self.gaps_s:
            return ""
        text = (f"{len(self.gaps_s)} gap(s) longer than the bridged limit (the longest {max(self.gaps_s):.3f} s): "
                f"split into {len(self.pieces) + len(self.dropped)} pieces, each filtered on its own")
        if self.dropped:
            text += (f"; {len(self.dropped)} too short to keep after trimming (the first at "
                     f"{self.dropped[0][0]:.2f} s, {self.dropped[0][1]:.2f} s long)")
        return text


def estimate_motions(t: np.ndarray, q: np.ndarray, qd: np.ndarray | None, effort: np.ndarray, cutoff_hz: float,
                     trim_s: float = 0.5, max_gap_s: float | None = None) -> SplitMotion:
    """:func:`estimate_motion` of every piece between gaps longer than ``max_gap_s`` [s] (default
    :func:`max_bridged_gap`); arrays as there.

    Raises:
        LagrangeError: nothing left (every piece too short), or the bad input :func:`estimate_motion` names.
    """
    t, q, qd, effort, dt, rate = _checked_samples(t, q, qd, effort, cutoff_hz)
    limit = max_bridged_gap(rate, cutoff_hz) if max_gap_s is None else float(max_gap_s)
    if not limit > 0:
        raise LagrangeError(f"max gap {limit:g} s: must be > 0")
    cuts = np.flatnonzero(dt > limit) + 1
    bounds = list(zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [t.size]])))
    pieces, dropped = [], []
    settle = min(trim_s, SETTLE_PERIODS / cutoff_hz)  # at an end made by a gap
    for k, (a, b) in enumerate(bounds):
        first, last = (trim_s if k == 0 else settle), (trim_s if k == len(bounds) - 1 else settle)
        if b - a < 30 or t[b - 1] - t[a] <= first + last + 10.0 / rate:
            dropped.append((float(t[a] - t[0]), float(t[b - 1] - t[a])))
            continue
        try:
            pieces.append(estimate_motion(t[a:b], q[a:b], None if qd is None else qd[a:b], effort[a:b], cutoff_hz,
                                          first, last))
        except LagrangeError:  # too short after its trims at its own rate, or a cut-off it cannot carry
            dropped.append((float(t[a] - t[0]), float(t[b - 1] - t[a])))
    if not pieces:
        raise LagrangeError(f"{t[-1] - t[0]:.2f} s of samples in {len(bounds)} piece(s) between gaps longer than "
                            f"{limit:.3f} s: none is long enough to keep after trimming {trim_s:g} s at each end of "
                            f"the recording and {settle:g} s at each gap")
    return SplitMotion(pieces, [float(v) for v in dt[cuts - 1]], dropped)


def split_tail(pieces: list[EstimatedMotion], share: float) -> tuple[list[EstimatedMotion], list[EstimatedMotion]]:
    """The pieces of one recording split at ``share`` of its span from the end: (before, after), a
    guard of one cut-off period dropped on each side of the split (module docstring). share in [0, 1)."""
    if share <= 0 or not pieces:
        return list(pieces), []
    start, end = pieces[0].t[0], pieces[-1].t[-1]
    at = end - share * (end - start)
    guard = 1.0 / pieces[0].cutoff_hz
    before, after = [], []
    for piece in pieces:
        for keep, out in ((piece.t < at - guard, before), (piece.t > at + guard, after)):
            if keep.sum() >= 10:
                out.append(EstimatedMotion(piece.t[keep], piece.q[keep], piece.qd[keep], piece.qdd[keep],
                                           piece.tau[keep], piece.rate_hz, piece.cutoff_hz))
    return before, after
