"""The feedforward node's diagnostics: rejections named and throttled, the period's notes, the
status and its key values on ``/diagnostics``.

A part of :class:`~lagrange_dynamics.ros.node.FeedforwardNode` (a mixin: the node sets the
attributes in its ``__init__``), split out of ``node.py`` along this seam.
"""

from __future__ import annotations

import time

import numpy as np

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message

from lagrange_dynamics.feedforward import Level
from lagrange_dynamics.feedforward.rates import rate_problems
from lagrange_dynamics.ros.ros_io import ns_to_time

__all__ = ["MAX_NOTES", "NodeDiagnostics", "WARN_THROTTLE_S"]

WARN_THROTTLE_S = 1.0
MAX_NOTES = 8  # distinct problems listed in one diagnostics message


class NodeDiagnostics:
    """Diagnostics (mixin of FeedforwardNode)."""

    def _reject(self, topic: str, reason: str) -> None:
        self.rejected[topic] += 1
        self._last_rejection = f"{topic}: {reason}"
        self._note(Level.WARN, f"rejected {topic} message: {reason}")
        if topic == "joint_states" and reason.startswith("header.stamp") and \
                all(age is None for age in self.controller.arm_state_ages(0).values()):
            reason += ("; no state was accepted yet, so most likely the backlog a new publisher sends "
                       "while discovery completes (it passes by itself; turn stamp checks off only if it does not)")
        self._warn(topic, f"rejected {topic} message: {reason}")

    def _warn(self, key: str, text: str) -> None:
        """Log at most once a second per key, saying how many were suppressed in between."""
        now = time.monotonic()
        last, suppressed = self._warned.get(key, (-1e9, 0))
        if now - last >= WARN_THROTTLE_S:
            extra = f" ({suppressed} similar suppressed)" if suppressed else ""
            self.get_logger().warning(text + extra)
            self._warned[key] = (now, 0)
        else:
            self._warned[key] = (last, suppressed + 1)

    def _note(self, level: Level, message: str) -> None:
        with self._notes_lock:
            if message in self._notes or len(self._notes) < MAX_NOTES or level >= Level.ERROR:  # an ERROR is always said
                self._notes[message] = max(level, self._notes.get(message, Level.OK))
            else:
                key = "(more problems not listed)"
                self._notes[key] = max(level, self._notes.get(key, Level.OK))

    def _status(self, cycles: int, rates: dict) -> tuple[Level, str]:
        """Worst level of the period and its distinct problems, worst first."""
        with self._notes_lock:  # the period's notes, taken whole: none added meanwhile is lost
            notes, self._notes = self._notes, {}
        if cycles == 0:
            notes["no cycle ran in this period (no joint_states?)"] = Level.ERROR
        for text in rates["problems"]:
            notes[text] = max(notes.get(text, Level.OK), Level.WARN)
        if not notes:
            return Level.OK, "ok"
        ordered = sorted(notes.items(), key=lambda item: -item[1])
        return ordered[0][1], "; ".join(text for text, _ in ordered)

    def _publish_diagnostics(self) -> None:
        now = self._now_ns()
        data = serialize_message(self._diagnostics_message(now))
        self.diagnostics_pub.publish(data)
        if self.recorder is not None:
            self._record_outputs([(self.diagnostics_pub, data)], now)

    def _rates(self, stats: dict) -> dict:
        """The period's input and cycle rates, and what is wrong with them (README "Safety behaviour")."""
        period = self.settings.diagnostics_period
        inputs = self.state_rate.summary()
        ages = np.asarray(self._state_ages_ns, dtype=float) * 1e-9
        self._state_ages_ns = []
        expected, achieved, problems = rate_problems(
            trigger=self.settings.trigger, period_s=period, cycles=stats["count"], compute_p99_us=stats["p99_us"],
            inputs=inputs, rate_hz=self.settings.rate_hz)
        return {"expected_hz": expected, "achieved_hz": achieved, "inputs": inputs, "problems": problems,
                "age_p50": float(np.median(ages)) if ages.size else float("nan"),
                "age_max": float(ages.max()) if ages.size else float("nan")}

    def _diagnostics_message(self, now: int) -> DiagnosticArray:
        """The status of the period that ends now (and start a new period)."""
        stats = self.times.summary()
        c = self.controller.counters
        rates = self._rates(stats)
        level, message = self._status(stats["count"], rates)
        state_age, setpoint_age = self.controller.state_age(now), self.controller.setpoint_age(now)
        values = {
            "state_source": self.controller.state_source, "trigger": self.settings.trigger,
            "cycles_run": c.cycles_run, "cycles_skipped": c.cycles_skipped, "missed_timer_ticks": self.times.missed_ticks,
            "cycles_in_period": stats["count"], "compute_p50_us": f"{stats['p50_us']:.1f}",
            "compute_p99_us": f"{stats['p99_us']:.1f}", "compute_max_us": f"{stats['max_us']:.1f}",
            "state_age_s": "never" if state_age is None else f"{state_age:.4f}",
            "state_stamp_age_p50_s": f"{rates['age_p50']:.4f}", "state_stamp_age_max_s": f"{rates['age_max']:.4f}",
            "input_rate_hz": f"{rates['expected_hz']:.1f}", "cycle_rate_hz": f"{rates['achieved_hz']:.1f}",
            "inputs_in_period": rates["inputs"]["count"], "inputs_lost": self.state_rate.lost_total,
            "stale_states": c.stale_states,
            "setpoint_age_s": "never" if setpoint_age is None else f"{setpoint_age:.4f}",
            "saturations": c.saturations, "gravity_only_arm_cycles": c.gravity_only, "zero_commands": c.zero_commands,
            "non_finite_outputs": c.non_finite, "rejected_joint_states": self.rejected["joint_states"],
            "rejected_trajectories": self.rejected["joint_trajectory"], "last_rejection": self._last_rejection,
            "setpoints_superseded": self.setpoints_superseded,
            "mode": self.controller.mode, "wrench_cycles": c.wrench_cycles, "stale_wrenches": c.stale_wrenches,
            "implausible_estimates": c.implausible_estimates,
            "rejected_wrenches": self.rejected["wrench"], "wrenches_superseded": self.hand.superseded,
            "internal_errors": self.internal_errors,
        }
        for arm, age in self.controller.arm_state_ages(now).items():
            values[f"state_age_{arm}_s"] = "never" if age is None else f"{age:.4f}"
        values["stale_arm_cycles"] = c.stale_arm_cycles
        intake = self.side.intake
        if intake is not None:
            values["trajectory_intake_restarts"] = intake.deaths
            if intake.deaths > self._intake_deaths_reported:  # never a silent loss
                level = Level.ERROR
                message = (f"trajectory intake process ended ({intake.last_death}), restarted: trajectories "
                           "sent meanwhile were lost; " + message)
                self._intake_deaths_reported = intake.deaths
        if self.recorder is not None:
            rec = self.recorder.stats
            values.update({"record_file": str(self.recorder.paths[-1]), "record_files": rec.files,
                           "recorded_messages": rec.written, "record_dropped": rec.dropped,
                           "record_backlog": self.recorder.backlog,
                           "record_error": self.recorder.error or ""})
            if self.recorder.error:
                level, message = Level.ERROR, f"recording failed: {self.recorder.error}; " + message
                if not self._recording_error_logged:
                    self._recording_error_logged = True
                    self.get_logger().error(f"recording to {self.recorder.paths[-1]} stopped: {self.recorder.error} "
                                            "(control goes on; nothing more is recorded)")
            elif rec.dropped > self._record_dropped_reported:
                level = max(level, Level.WARN)
                message = f"recording dropped {rec.dropped - self._record_dropped_reported} messages; " + message
            self._record_dropped_reported = rec.dropped
        status = DiagnosticStatus(level=bytes([int(level)]), name=f"{self.get_name()}: feedforward",
                                  message=message, hardware_id=self.device.name,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        array_msg = DiagnosticArray(status=[status])
        array_msg.header.stamp = ns_to_time(now)
        return array_msg
