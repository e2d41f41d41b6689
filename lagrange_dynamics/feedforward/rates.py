"""Input rates for diagnostics: how many inputs came in a period, and how many were lost before the node.

Losses are counted from the inputs' stamps, where the stream is periodic (nine in ten intervals
within 25 % of the median, as a driver's state broadcaster is): a gap of k median intervals
between two stamps then means k − 1 states never reached the node (lost in DDS or dropped from a
full subscription queue). A gap longer than the pause threshold (the node passes its
``state_timeout``) after which the next state arrived as fresh as the stream's others is the
publisher pausing, not losses: a driver stopped for 3 s at 500 Hz is not 1500 states lost (the
watchdog says it stopped); it is counted as a pause. After a stall of the node (or of its
executor) the next state taken is an old one from the queue, older at receipt than the stream's
others by more than two intervals: that gap stays losses. An irregular stream (a simulator catching up, several publishers) says
nothing about losses, and none are counted. Zero stamps are not counted. Where the DDS message info
is available (the node's ``--executor single``), the publisher's sequence numbers count losses
instead, exactly, as long as they come from one publisher (they only grow). Times in ns.
"""

from __future__ import annotations

import numpy as np

__all__ = ["InputRate", "rate_problems"]


class InputRate:
    """Counts inputs per diagnostics period and the gaps in their stamps."""

    def __init__(self) -> None:
        self._count = 0
        self._last_stamp = 0
        self._deltas: list[int] = []
        self._ages_after: list[int] = []  # receipt − stamp of the state after each delta [ns]
        self._ages: list[int] = []
        self.lost_total = 0
        self._last_sequence: int | None = None
        self._sequence_lost = 0  # this period's losses by sequence number
        self._sequences_usable = True  # false once they went back (a second publisher, a restart)
        self.pauses_total = 0

    def add(self, stamp_ns: int, sequence: int | None = None, receipt_ns: int | None = None) -> None:
        """Note one input (its header stamp, 0 = none; its DDS publication sequence number, if known;
        its receipt time on the node's clock, if known: without it no gap is taken for a pause)."""
        self._count += 1
        if sequence is not None:
            if self._last_sequence is not None:
                if sequence > self._last_sequence:
                    self._sequence_lost += sequence - self._last_sequence - 1
                else:
                    self._sequences_usable = False
            self._last_sequence = sequence
        if stamp_ns > 0:
            age = None if receipt_ns is None else receipt_ns - stamp_ns
            if age is not None:
                self._ages.append(age)
            if self._last_stamp and stamp_ns > self._last_stamp:
                self._deltas.append(stamp_ns - self._last_stamp)
                self._ages_after.append(age)
            self._last_stamp = max(stamp_ns, self._last_stamp)

    def summary(self, pause_ns: int = 0) -> dict[str, float]:
        """count, median interval [s] (nan without stamps), inputs lost and pauses in the period; starts
        a new one. ``pause_ns``: a gap in the stamps longer than this is a pause (0: no gap is)."""
        count, deltas = self._count, np.asarray(self._deltas, dtype=float)
        ages_after, ages = self._ages_after, self._ages
        self._count, self._deltas, self._ages_after, self._ages = 0, [], [], []
        known = self._last_sequence is not None and self._sequences_usable
        by_sequence, self._sequence_lost = (self._sequence_lost if known else None), 0
        if deltas.size < 3:
            lost = by_sequence or 0
            self.lost_total += lost
            return {"count": count, "interval_s": float("nan"), "lost": lost, "regular": False, "pauses": 0}
        median = float(np.median(deltas))
        regular = np.mean(np.abs(deltas - median) <= 0.25 * median) >= 0.9
        paused = np.zeros(deltas.size, dtype=bool)
        if pause_ns > 0 and ages:  # a long gap whose next state came fresh: the publisher paused
            typical = float(np.median(ages))
            fresh = np.asarray([a is not None and a - typical <= 2.0 * median for a in ages_after], dtype=bool)
            paused = (deltas > pause_ns) & fresh
        long = deltas[(deltas > 1.5 * median) & ~paused]
        lost = int(np.round(long / median).sum() - long.size) if regular else 0
        if by_sequence is not None:
            lost = by_sequence
        self.lost_total += lost
        self.pauses_total += int(paused.sum())
        return {"count": count, "interval_s": median * 1e-9 if regular else float("nan"), "lost": lost,
                "regular": bool(regular), "pauses": int(paused.sum())}


def rate_problems(*, trigger: str, period_s: float, cycles: int, compute_p99_us: float, inputs: dict,
                  rate_hz: float, answer_p99_us: float | None = None) -> tuple[float, float, list[str]]:
    """The diagnostics rules on rates (README "Safety behaviour", rule 8), for one period.

    Args: trigger ``joint_states`` or ``timer``; period_s: the diagnostics period; cycles: cycles
    computed in it; compute_p99_us: the cycle's CPU time, answer_p99_us: its wall time, receipt to
    command (:class:`~lagrange_dynamics.feedforward.stats.CycleTimes`; None: not measured); inputs:
    :meth:`InputRate.summary` of the period; rate_hz: the timer rate. Returns (expected rate [Hz],
    achieved rate [Hz], problems: each a WARN). WARN when the cycle rate is below 90 % of the input
    (publisher) or timer rate, when the compute time (p99) exceeds half the cycle period (the node
    cannot keep up however it is scheduled), when the answer time (p99) exceeds the cycle period
    (the next state came before the answer: the cycle waited for a CPU), or when inputs were lost
    before the node.
    """
    achieved = cycles / period_s
    if trigger == "timer":
        expected, cycle_period, source = rate_hz, 1.0 / rate_hz, "timer"
    else:  # the publisher's rate: what arrived, and what its stamps say was lost on the way
        expected, source = (inputs["count"] + inputs["lost"]) / period_s, "input"
        cycle_period = inputs["interval_s"] if inputs["regular"] else (1.0 / expected if expected else float("nan"))
    problems = []
    if cycles and achieved < 0.9 * expected:
        problems.append(f"cycle rate {achieved:.0f} Hz below 90 % of the {source} rate {expected:.0f} Hz")
    if cycles and cycle_period == cycle_period and compute_p99_us * 1e-6 > 0.5 * cycle_period:
        basis = "timer period" if trigger == "timer" else f"period of the states as they arrived, {1.0 / cycle_period:.0f} Hz"
        problems.append(f"compute time (CPU) p99 {compute_p99_us:.0f} us above half the cycle period "
                        f"({cycle_period * 1e3:.2f} ms: the {basis})")
    elif cycles and cycle_period == cycle_period and answer_p99_us is not None and answer_p99_us * 1e-6 > cycle_period:
        basis = "timer period" if trigger == "timer" else f"period of the states as they arrived, {1.0 / cycle_period:.0f} Hz"
        problems.append(f"answer time p99 {answer_p99_us:.0f} us above the cycle period ({cycle_period * 1e3:.2f} ms: "
                        f"the {basis}), the compute itself p99 {compute_p99_us:.0f} us: the cycle waited for a CPU "
                        "(a loaded machine; thread_priority gives the cycle a real-time priority)")
    if inputs["lost"]:
        problems.append(f"{inputs['lost']} joint_states lost before the node (gaps in their stamps)")
    return expected, achieved, problems
