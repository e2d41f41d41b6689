"""q̇ and q̈ estimated from recorded positions, for identification.

A recording holds q (and usually q̇) at the drives' rate; q̈ is never measured. Samples lost on
the way (gaps longer than 1.5 periods) are filled by linear interpolation onto an even grid at the
median rate, as the filter needs. Each signal is
low-passed by a zero-phase Butterworth filter (order 4 forward and backward, scipy
``filtfilt``: no lag, so the estimate stays aligned with the torque, which gets the same filter so
that both see the same band), then differentiated by central differences on the samples' times.
The filter rings at the ends of a recording: ``trim_s`` seconds at each end are dropped.
numpy and scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from lagrange_dynamics.errors import LagrangeError

__all__ = ["EstimatedMotion", "estimate_motion"]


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


def estimate_motion(t: np.ndarray, q: np.ndarray, qd: np.ndarray | None, effort: np.ndarray, cutoff_hz: float,
                    trim_s: float = 0.5) -> EstimatedMotion:
    """Filter and differentiate one recording's samples (module docstring).

    Args:
        t: (N,) [s], increasing. q, effort: (N, n). qd: (N, n) measured, or None (then from q).
        cutoff_hz: the filters' cut-off; below half the sample rate.

    Raises:
        LagrangeError: too few samples, times not increasing, or the cut-off above the Nyquist rate.
    """
    t = np.asarray(t, float)
    if t.size > 1:  # a state sent twice (the same stamp): keep the first
        unique = np.concatenate([[True], np.diff(t) > 0])
        t, q, effort = t[unique], np.asarray(q)[unique], np.asarray(effort)[unique]
        qd = None if qd is None else np.asarray(qd)[unique]
    if t.size < 30:
        raise LagrangeError(f"{t.size} samples: too few to filter (at least 30)")
    dt = np.diff(t)
    if not (dt > 0).all():
        raise LagrangeError("sample times are not increasing (repeated or reordered stamps)")
    rate = 1.0 / float(np.median(dt))
    if not 0 < cutoff_hz < 0.5 * rate:
        raise LagrangeError(f"cut-off {cutoff_hz:g} Hz: must be above 0 and below half the sample rate "
                            f"({0.5 * rate:.1f} Hz)")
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
    keep = (t >= t[0] + trim_s) & (t <= t[-1] - trim_s)
    if keep.sum() < 10:
        raise LagrangeError(f"{t[-1] - t[0]:.2f} s of samples: nothing left after trimming {trim_s:g} s at each end")
    return EstimatedMotion(t[keep], q_f[keep], qd_f[keep], qdd[keep], tau[keep], rate, cutoff_hz)
