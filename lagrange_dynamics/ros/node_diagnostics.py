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
STATUS_LOG_REPEAT_S = 10.0  # a status that stays the same is said again in the log after this long
MAX_NOTES = 8  # distinct problems listed in one diagnostics message


class NodeDiagnostics:
    """Diagnostics (mixin of FeedforwardNode)."""

    def _reject(self, topic: str, reason: str, level: Level = Level.WARN) -> None:
        """Count and name a refused message: WARN, or ERROR for a rule that protects the motors (a
        setpoint outside the model's limits); logged at most once a second per topic."""
        self.rejected[topic] += 1
        self._last_rejection = f"{topic}: {reason}"
        self._note(level, f"rejected {topic} message: {reason}")
        if topic == "joint_states" and reason.startswith("header.stamp") and \
                all(age is None for age in self.controller.arm_state_ages(0).values()):
            reason += ("; no state was accepted yet, so most likely the backlog a new publisher sends "
                       "while discovery completes (it passes by itself; turn stamp checks off only if it does not)")
        self._warn(topic, f"rejected {topic} message: {reason}", level)

    def _warn(self, key: str, text: str, level: Level = Level.WARN) -> None:
        """Log at most once a second per key (as a warning, or an error for ``level`` ERROR), saying
        how many were suppressed in between."""
        now = time.monotonic()
        last, suppressed = self._warned.get(key, (-1e9, 0))
        if now - last >= WARN_THROTTLE_S:
            extra = f" ({suppressed} similar suppressed)" if suppressed else ""
            # one call site per severity: rclpy's logger raises ValueError when one line logs at a
            # second severity (that killed the trajectory worker, or the node from its state callback)
            if level >= Level.ERROR:
                self.get_logger().error(text + extra)
            else:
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
        message = self._diagnostics_message(now)
        data = serialize_message(message)
        self.diagnostics_pub.publish(data)
        self._log_status(message.status[0])
        if self.recorder is not None:
            self._record_outputs([(self.diagnostics_pub, data)], now)

    def _log_status(self, status) -> None:
        """Say a WARN or ERROR status in the log at its level (an ERROR on /diagnostics is an ERROR line
        too), when it changes or every STATUS_LOG_REPEAT_S while it lasts, and once when it is ok again.
        Before the first state the node is waiting, which start() said at INFO: not an error to repeat."""
        level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
        if self.controller.state_age(self._now_ns()) is None and all(
                age is None for age in self.controller.arm_state_ages(0).values()):
            return
        now = time.monotonic()
        last_level, last_message, said = getattr(self, "_logged_status", (0, "ok", -1e9))
        if level == Level.OK:
            if last_level != Level.OK:
                self.get_logger().info("diagnostics ok again")
                self._logged_status = (0, "ok", now)
            return
        if level == last_level and status.message == last_message and now - said < STATUS_LOG_REPEAT_S:
            return
        # one call site per severity: rclpy's logger refuses a second severity at the same line
        if level >= Level.ERROR:
            self.get_logger().error(f"diagnostics ERROR: {status.message}")
        else:
            self.get_logger().warning(f"diagnostics WARN: {status.message}")
        self._logged_status = (level, status.message, now)

    def _rates(self, stats: dict) -> dict:
        """The period's input and cycle rates, and what is wrong with them (README "Safety behaviour")."""
        period = self.settings.diagnostics_period
        inputs = self.state_rate.summary(pause_ns=self.controller.policy.state_timeout_ns)
        ages = np.asarray(self._state_ages_ns, dtype=float) * 1e-9
        self._state_ages_ns = []
        expected, achieved, problems = rate_problems(
            trigger=self.settings.trigger, period_s=period, cycles=stats["count"], compute_p99_us=stats["p99_us"],
            inputs=inputs, rate_hz=self.settings.rate_hz, answer_p99_us=stats["answer_p99_us"])
        return {"expected_hz": expected, "achieved_hz": achieved, "inputs": inputs, "problems": problems,
                "age_p50": float(np.median(ages)) if ages.size else float("nan"),
                "age_max": float(ages.max()) if ages.size else float("nan")}

    def _diagnostics_message(self, now: int) -> DiagnosticArray:
        """The status of the period that ends now (and start a new period)."""
        stats = self.times.summary()
        c = self.controller.counters
        rates = self._rates(stats)
        level, message = self._status(stats["count"], rates)
        with self.lock:  # what the cycle and the trajectory worker change, read whole
            state_age, setpoint_age = self.controller.state_age(now), self.controller.setpoint_age(now)
            arm_ages = self.controller.arm_state_ages(now)
        values = {
            "state_source": self.controller.state_source, "trigger": self.settings.trigger,
            "cycles_run": c.cycles_run, "cycles_skipped": c.cycles_skipped, "missed_timer_ticks": self.times.missed_ticks,
            "cycles_in_period": stats["count"], "compute_p50_us": f"{stats['p50_us']:.1f}",
            "compute_p99_us": f"{stats['p99_us']:.1f}", "compute_max_us": f"{stats['max_us']:.1f}",
            "answer_p99_us": f"{stats['answer_p99_us']:.1f}", "answer_max_us": f"{stats['answer_max_us']:.1f}",
            "state_age_s": "never" if state_age is None else f"{state_age:.4f}",
            "state_stamp_age_p50_s": f"{rates['age_p50']:.4f}", "state_stamp_age_max_s": f"{rates['age_max']:.4f}",
            "input_rate_hz": f"{rates['expected_hz']:.1f}", "cycle_rate_hz": f"{rates['achieved_hz']:.1f}",
            "inputs_in_period": rates["inputs"]["count"], "inputs_lost": self.state_rate.lost_total,
            "input_pauses": self.state_rate.pauses_total,
            "stale_states": c.stale_states,
            "setpoint_age_s": "never" if setpoint_age is None else f"{setpoint_age:.4f}",
            "saturations": c.saturations, "gravity_only_arm_cycles": c.gravity_only, "zero_commands": c.zero_commands,
            "non_finite_outputs": c.non_finite, "rejected_joint_states": self.rejected["joint_states"],
            "rejected_trajectories": self.rejected["joint_trajectory"], "last_rejection": self._last_rejection,
            "setpoints_superseded": self.setpoints_superseded,
            "mode": self.controller.mode, "wrench_cycles": c.wrench_cycles, "stale_wrenches": c.stale_wrenches,
            "implausible_estimates": c.implausible_estimates, "implausible_setpoints": c.implausible_setpoints,
            "rejected_wrenches": self.rejected["wrench"], "wrenches_superseded": self.hand.superseded,
            "internal_errors": self.internal_errors,
        }
        for arm, age in arm_ages.items():
            values[f"state_age_{arm}_s"] = "never" if age is None else f"{age:.4f}"
        values["stale_arm_cycles"] = c.stale_arm_cycles
        for key, child, what in (("trajectory_intake", self.trajectory_sub, "trajectories"),
                                 ("wrench_intake", self.hand.intake, "wrenches")):
            if child is None:
                continue
            values[f"{key}_restarts"] = child.deaths
            if child.deaths > self._child_deaths_reported.get(key, 0):  # never a silent loss
                level = Level.ERROR
                message = (f"{key.replace('_', ' ')} process ended ({child.last_death}), restarted: "
                           f"{what} sent meanwhile were lost; " + message)
                self._child_deaths_reported[key] = child.deaths
        if self.recorder is not None:
            self.recorder.poll()  # the writer process's last report (shared memory, no thread of ours reads it)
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
