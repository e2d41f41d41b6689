"""``feedforward_node``: the thin rclpy adapter around the dynamics and the feedforward cycle.

Topics (relative names; remap as usual):

* in  ``joint_states`` (sensor_msgs/JointState): measured q, q̇ by joint name;
* in  ``~/joint_trajectory`` (trajectory_msgs/JointTrajectory): setpoints (whole arms);
* out ``~/effort_commands`` (std_msgs/Float64MultiArray) in ``command_joints`` order — remap to
  ``/<controller>/commands`` of a ForwardCommandController; with ``per_arm_commands`` also
  ``~/<arm>/effort_commands`` in each arm's order;
* out ``~/torques`` (sensor_msgs/JointState): the q, q̇ the model used and its torques P;
* out ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics_period``.

The cycle logic lives in :class:`~lagrange_dynamics.feedforward.FeedforwardController`; this file
converts messages, owns parameters, timers and diagnostics, and never lets a bad message or a
model error crash a callback.
"""

from __future__ import annotations

import argparse
import gc
import signal
import sys
import threading
import time
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics.dynamics.device import Device, load_device
from lagrange_dynamics.errors import LagrangeError, RecordingError, StateError
from lagrange_dynamics.feedforward import STATE_SOURCES, CycleOutput, CycleTimes, FeedforwardController, Level
from lagrange_dynamics.resources import default_model_path
from lagrange_dynamics.feedforward.messages import JointIndex, joint_state_to_lists, trajectory_from_msg
from lagrange_dynamics.recording import TorqueRecorder
from lagrange_dynamics.ros.canonical_cdr import canonical_cdr, needs_canonical_cdr
from lagrange_dynamics.ros.ros_io import TorqueMessages, ns_to_time, qos_profiles_yaml

__all__ = ["ConfigurationError", "FeedforwardNode", "main"]

TRIGGERS = ("joint_states", "timer")
# Measured state at up to kHz rates: reliable like ros2_control's joint_state_broadcaster (a best-effort
# reader drops states under load: missed cycles). For a best-effort publisher override it with
# qos_overrides./joint_states.subscription.reliability: best_effort.
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Setpoints and commands must not be lost silently: reliable, a short queue.
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
WARN_THROTTLE_S = 1.0
MAX_NOTES = 8  # distinct problems listed in one diagnostics message


class ConfigurationError(LagrangeError):
    """A parameter or the model file is invalid at start-up (the node exits with this message)."""


def _range(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=low, to_value=high, step=0.0)]


@dataclass(frozen=True)
class NodeSettings:
    """The start-up parameters, validated."""

    model_file: str
    trigger: str
    rate_hz: float
    command_joints: list[str]
    per_arm_commands: bool
    diagnostics_period: float
    record_path: str
    record_split_mb: float
    record_split_s: float


class FeedforwardNode(Node):
    """Inverse-dynamics feedforward: JointState + setpoints in, effort commands out, every cycle.

    Raises:
        ConfigurationError: invalid parameters or model file (message says which and why).
    """

    def __init__(self, node_name: str = "feedforward", *, message_info: bool = True, **kwargs) -> None:
        """Args: message_info: ask for DDS message info (the source timestamp recorded as publish time).
        rclpy 7.1's EventsExecutor cannot deliver it (SystemError in spin_once): pass False there."""
        super().__init__(node_name, **kwargs)
        self._message_info = message_info
        try:
            self._declare_parameters()
        except rclpy.exceptions.ParameterException as exc:
            raise ConfigurationError(f"invalid parameter: {exc}") from None
        self.settings = self._read_settings()
        self.device: Device = self._load_model()
        try:
            self.controller = FeedforwardController(
                self.device,
                state_source=self._param("state_source"),
                setpoint_timeout=self._param("setpoint_timeout"),
                state_timeout=self._param("state_timeout"),
                torque_scale=self._param("torque_scale"),
            )
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None
        joints = list(self.device.joint_names)
        self.command_joints = self.settings.command_joints or joints
        unknown = [j for j in self.command_joints if j not in joints]
        if unknown or len(set(self.command_joints)) != len(self.command_joints):
            raise ConfigurationError(f"command_joints: unknown or repeated joints {unknown or self.command_joints} "
                                     f"(model joints: {joints})")
        position = {j: k for k, j in enumerate(joints)}
        self._command_pick = [position[j] for j in self.command_joints]
        self._identity_command = self._command_pick == list(range(len(joints)))
        self._state_index = JointIndex(joints)
        self._messages = TorqueMessages(joints)
        self.rejected = {"joint_states": 0, "joint_trajectory": 0}
        self.internal_errors = 0
        self._record_dropped_reported = 0
        self._last_rejection = ""
        self._warned: dict[str, tuple[float, int]] = {}
        self._notes: dict[str, Level] = {}  # distinct problems seen in this diagnostics period
        self.times = CycleTimes(int(1e9 / self.settings.rate_hz) if self.settings.trigger == "timer" else 0)
        self.command_pub = self.create_publisher(Float64MultiArray, "~/effort_commands", COMMAND_QOS)
        self.arm_pubs = []
        if self.settings.per_arm_commands:
            self.arm_pubs = [(self.device.slices[name], TorqueMessages([]), self.create_publisher(
                Float64MultiArray, f"~/{name}/effort_commands", COMMAND_QOS)) for name in self.device.arms]
        self.torque_pub = self.create_publisher(JointState, "~/torques", COMMAND_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        overridable = QoSOverridingOptions.with_default_policies()
        self.recorder = self._start_recorder()
        if self.recorder is None:
            on_state, on_trajectory = self._on_joint_state, self._on_trajectory
        elif not self._message_info:  # recorded publish time = receive time
            on_state = lambda msg: self._on_joint_state(msg, {})  # noqa: E731
            on_trajectory = lambda msg: self._on_trajectory(msg, {})  # noqa: E731
        else:  # with the DDS message info, for the publish time of what is recorded
            on_state = lambda msg, info: self._on_joint_state(msg, info)  # noqa: E731
            on_trajectory = lambda msg, info: self._on_trajectory(msg, info)  # noqa: E731
        self.state_sub = self.create_subscription(JointState, "joint_states", on_state, STATE_QOS,
                                                  qos_overriding_options=overridable)
        self.trajectory_sub = self.create_subscription(JointTrajectory, "~/joint_trajectory", on_trajectory,
                                                       COMMAND_QOS, qos_overriding_options=overridable)
        if self.settings.trigger == "timer":
            self.create_timer(1.0 / self.settings.rate_hz, self._on_timer)
        self.create_timer(self.settings.diagnostics_period, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.times.add(0)
        self._diagnostics_message(self._now_ns())  # first use loads lazily (8 ms measured): not in a cycle
        self.get_logger().info(
            f"{self.device!r} from {self.settings.model_file}; trigger {self.settings.trigger}"
            f"{f' at {self.settings.rate_hz:g} Hz' if self.settings.trigger == 'timer' else ''}, "
            f"state_source {self.controller.state_source}; commands in order {self.command_joints}")

    # --- parameters ---------------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        d = ParameterDescriptor
        self.declare_parameter("model_file", str(default_model_path()), d(
            description="device model: YAML (see README 'Model file') or .urdf", read_only=True))
        self.declare_parameter("robot_description", "", d(
            description="URDF text, as robot_state_publisher publishes it; used instead of model_file when set",
            read_only=True))
        for key, what in (("arm_names", "names"), ("arm_base_links", "base links"), ("arm_tip_links", "tip links")):
            self.declare_parameter(key, Parameter.Type.STRING_ARRAY, d(
                description=f"with robot_description: the arms' {what}, one per arm (unset: the URDF's single chain)",
                read_only=True))
        self.declare_parameter("gravity", [0.0, 0.0, -9.81], d(
            description="with robot_description: gravity in the URDF root frame [m/s²]", read_only=True))
        self.declare_parameter("trigger", "joint_states", d(
            description="what starts a cycle: each joint_states message (lowest latency) or a timer at rate_hz",
            additional_constraints="one of: " + ", ".join(TRIGGERS), read_only=True))
        self.declare_parameter("rate_hz", 1000.0, d(
            description="cycle rate with trigger=timer [Hz]", floating_point_range=_range(1.0, 10000.0),
            read_only=True))
        self.declare_parameter("state_source", "setpoint", d(
            description="setpoint: P = M(q_d) qdd_d + U(q_d, qd_d); measured: P = M(q) qdd_d + U(q, qd)",
            additional_constraints="one of: " + ", ".join(STATE_SOURCES)))
        self.declare_parameter("setpoint_timeout", 0.1, d(
            description="max age of a streaming setpoint before gravity compensation [s]",
            floating_point_range=_range(1e-4, 3600.0)))
        self.declare_parameter("state_timeout", 0.05, d(
            description="max age of the measured joint state before zero torques [s]",
            floating_point_range=_range(1e-4, 3600.0)))
        self.declare_parameter("torque_scale", 1.0, d(
            description="factor on every command before clamping", floating_point_range=_range(0.0, 2.0)))
        self.declare_parameter("command_joints", Parameter.Type.STRING_ARRAY, d(
            description="joint order of ~/effort_commands (the controller's 'joints'); unset = model order",
            read_only=True))
        self.declare_parameter("per_arm_commands", False, d(
            description="also publish ~/<arm>/effort_commands, one per arm", read_only=True))
        self.declare_parameter("diagnostics_period", 1.0, d(
            description="period of /diagnostics [s]", floating_point_range=_range(0.05, 60.0), read_only=True))
        self.declare_parameter("record_path", "", d(
            description="MCAP file to record inputs, outputs and diagnostics to; empty = off. An existing "
                        "file is never overwritten (a free name <stem>_<k>.mcap is used)", read_only=True))
        self.declare_parameter("record_split_mb", 0.0, d(
            description="start a new MCAP file after this many MB (0 = never)",
            floating_point_range=_range(0.0, 1e6), read_only=True))
        self.declare_parameter("record_split_s", 0.0, d(
            description="start a new MCAP file after this many seconds (0 = never)",
            floating_point_range=_range(0.0, 1e7), read_only=True))

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _string_list(self, name: str) -> list[str]:
        try:
            return list(self._param(name))
        except rclpy.exceptions.ParameterUninitializedException:
            return []

    def _load_model(self) -> Device:
        """The model: ``robot_description`` (URDF text) with its arms when set, else ``model_file``."""
        description = self._param("robot_description")
        if not description:
            try:
                return load_device(self.settings.model_file)
            except LagrangeError as exc:
                raise ConfigurationError(f"model_file: {exc}") from None
        names, bases, tips = (self._string_list(k) for k in ("arm_names", "arm_base_links", "arm_tip_links"))
        if not (len(names) == len(bases) == len(tips)):
            raise ConfigurationError(f"arm_names, arm_base_links, arm_tip_links: {len(names)}, {len(bases)} and "
                                     f"{len(tips)} entries; give one of each per arm")
        from lagrange_dynamics.urdf import device_from_urdf
        try:
            return Device(device_from_urdf(description, list(zip(names, bases, tips)) or None,
                                           gravity=list(self._param("gravity"))))
        except LagrangeError as exc:
            raise ConfigurationError(f"robot_description: {exc}") from None

    def _read_settings(self) -> NodeSettings:
        trigger = self._param("trigger")
        if trigger not in TRIGGERS:
            raise ConfigurationError(f"trigger: {trigger!r} is not one of {', '.join(TRIGGERS)}")
        try:
            command_joints = list(self._param("command_joints"))
        except rclpy.exceptions.ParameterUninitializedException:
            command_joints = []
        return NodeSettings(self._param("model_file"), trigger, float(self._param("rate_hz")), command_joints,
                            bool(self._param("per_arm_commands")), float(self._param("diagnostics_period")),
                            str(self._param("record_path")), float(self._param("record_split_mb")),
                            float(self._param("record_split_s")))

    # --- recording ------------------------------------------------------------------------------------
    def _start_recorder(self) -> TorqueRecorder | None:
        if not self.settings.record_path:
            return None
        try:
            recorder = TorqueRecorder(self.settings.record_path, split_bytes=int(self.settings.record_split_mb * 1e6),
                                      split_seconds=self.settings.record_split_s)
            outputs = [(self.command_pub, "std_msgs/msg/Float64MultiArray"), (self.torque_pub, "sensor_msgs/msg/JointState"),
                       (self.diagnostics_pub, "diagnostic_msgs/msg/DiagnosticArray")]
            outputs += [(pub, "std_msgs/msg/Float64MultiArray") for _, _, pub in self.arm_pubs]
            for pub, type_name in outputs:
                recorder.add_topic(pub.topic_name, type_name, qos_profiles_yaml([pub.qos_profile]))
        except RecordingError as exc:
            raise ConfigurationError(f"record_path: {exc}") from None
        if recorder.renamed:
            self.get_logger().warning(f"{self.settings.record_path} exists: recording to {recorder.path} instead")
        else:
            self.get_logger().info(f"recording to {recorder.path}")
        return recorder

    def _record_input(self, subscription, type_name: str, msg, info: dict, now: int) -> None:
        topic = subscription.topic_name
        if not self.recorder.has_topic(topic):  # the publishers' offered QoS, as rosbag2 records it
            offered = [endpoint.qos_profile for endpoint in self.get_publishers_info_by_topic(topic)]
            self.recorder.add_topic(topic, type_name, qos_profiles_yaml(offered))
        data = (lambda: canonical_cdr(msg, type_name)) if needs_canonical_cdr(msg, type_name) else serialize_message(msg)
        self.recorder.write(topic, data, now, info.get("source_timestamp") or now)

    def _record_outputs(self, messages) -> None:
        now = self._now_ns()
        for pub, msg in messages:
            self.recorder.write(pub.topic_name, serialize_message(msg), now, now)

    def close(self) -> None:
        """Finish the recording (summary and index). Idempotent."""
        if self.recorder is not None:
            self.recorder.close()

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in
                   ("state_source", "setpoint_timeout", "state_timeout", "torque_scale")}
        try:
            self.controller.configure(**changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    # --- callbacks ------------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_joint_state(self, msg: JointState, info: dict | None = None) -> None:
        started = time.perf_counter_ns()
        now = self._now_ns()
        try:
            q, qd = joint_state_to_lists(msg, self._state_index)
        except StateError as exc:
            self._reject("joint_states", str(exc))
        else:
            self.controller.set_measured(q, qd, now)
            if self.settings.trigger == "joint_states":
                self._run_cycle(now, started)
        if info is not None:
            self._record_input(self.state_sub, "sensor_msgs/msg/JointState", msg, info, now)

    def _on_trajectory(self, msg: JointTrajectory, info: dict | None = None) -> None:
        now = self._now_ns()
        try:
            joints, trajectory = trajectory_from_msg(msg, self.controller, now)
            self.controller.activate(joints, trajectory, now)
        except StateError as exc:
            self._reject("joint_trajectory", str(exc))
        if info is not None:
            self._record_input(self.trajectory_sub, "trajectory_msgs/msg/JointTrajectory", msg, info, now)

    def _on_timer(self) -> None:
        started = time.perf_counter_ns()
        self.times.tick(time.monotonic_ns())
        self._run_cycle(self._now_ns(), started)

    def _run_cycle(self, now_ns: int, started_ns: int) -> None:
        try:
            out = self.controller.cycle(now_ns)
        except Exception as exc:  # noqa: BLE001 - a control callback must never die; report instead
            self.internal_errors += 1
            self._note(Level.ERROR, f"cycle failed: {type(exc).__name__}: {exc}")
            self._warn("cycle", f"cycle failed, nothing published: {type(exc).__name__}: {exc}")
            return
        if out is None:
            return
        self._publish(out)
        self.times.add(time.perf_counter_ns() - started_ns)
        if out.level > Level.OK:
            self._note(out.level, out.message)

    def _publish(self, out: CycleOutput) -> None:
        command = out.command if self._identity_command else [out.command[k] for k in self._command_pick]
        sent = [(self.command_pub, self._messages.command(command))]
        self.command_pub.publish(sent[0][1])
        for part, messages, pub in self.arm_pubs:
            sent.append((pub, messages.command(out.command[part])))
            pub.publish(sent[-1][1])
        sent.append((self.torque_pub, self._messages.torques(out.stamp_ns, out.q, out.qd, out.effort)))
        self.torque_pub.publish(sent[-1][1])
        if self.recorder is not None:
            self._record_outputs(sent)

    # --- reporting ------------------------------------------------------------------------------------
    def _reject(self, topic: str, reason: str) -> None:
        self.rejected[topic] += 1
        self._last_rejection = f"{topic}: {reason}"
        self._note(Level.WARN, f"rejected {topic} message: {reason}")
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
        if message in self._notes or len(self._notes) < MAX_NOTES:
            self._notes[message] = max(level, self._notes.get(message, Level.OK))
        else:
            self._notes["(more problems not listed)"] = level

    def _status(self, cycles: int) -> tuple[Level, str]:
        """Worst level of the period and its distinct problems, worst first."""
        notes = dict(self._notes)
        self._notes = {}
        if cycles == 0:
            notes["no cycle ran in this period (no joint_states?)"] = Level.ERROR
        if not notes:
            return Level.OK, "ok"
        ordered = sorted(notes.items(), key=lambda item: -item[1])
        return ordered[0][1], "; ".join(text for text, _ in ordered)

    def _publish_diagnostics(self) -> None:
        msg = self._diagnostics_message(self._now_ns())
        self.diagnostics_pub.publish(msg)
        if self.recorder is not None:
            self._record_outputs([(self.diagnostics_pub, msg)])

    def _diagnostics_message(self, now: int) -> DiagnosticArray:
        """The status of the period that ends now (and start a new period)."""
        stats = self.times.summary()
        c = self.controller.counters
        level, message = self._status(stats["count"])
        state_age, setpoint_age = self.controller.state_age(now), self.controller.setpoint_age(now)
        values = {
            "state_source": self.controller.state_source, "trigger": self.settings.trigger,
            "cycles_run": c.cycles_run, "cycles_skipped": c.cycles_skipped, "missed_timer_ticks": self.times.missed_ticks,
            "cycles_in_period": stats["count"], "compute_p50_us": f"{stats['p50_us']:.1f}",
            "compute_p99_us": f"{stats['p99_us']:.1f}", "compute_max_us": f"{stats['max_us']:.1f}",
            "state_age_s": "never" if state_age is None else f"{state_age:.4f}",
            "setpoint_age_s": "never" if setpoint_age is None else f"{setpoint_age:.4f}",
            "saturations": c.saturations, "gravity_only_arm_cycles": c.gravity_only, "zero_commands": c.zero_commands,
            "non_finite_outputs": c.non_finite, "rejected_joint_states": self.rejected["joint_states"],
            "rejected_trajectories": self.rejected["joint_trajectory"], "last_rejection": self._last_rejection,
            "internal_errors": self.internal_errors,
        }
        if self.recorder is not None:
            rec = self.recorder.stats
            values.update({"record_file": str(self.recorder.paths[-1]), "record_files": rec.files,
                           "recorded_messages": rec.written, "record_dropped": rec.dropped,
                           "record_error": self.recorder.error or ""})
            if self.recorder.error:
                level, message = Level.ERROR, f"recording failed: {self.recorder.error}; " + message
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


def _make_executor(kind: str):
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def main(argv: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit 0 on a clean stop, 2 on a configuration error."""
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="feedforward_node", description=__doc__.splitlines()[0])
    parser.add_argument("--executor", choices=("events", "single"), default="events",
                        help="rclpy executor: events (less CPU, lower latency) or single-threaded")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        node = FeedforwardNode(message_info=args.executor != "events")
    except ConfigurationError as exc:
        print(f"feedforward_node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = _make_executor(args.executor)
    executor.add_node(node)
    # A full garbage collection scans every object start-up made (rclpy, numpy, the generated
    # dynamics): 9 ms measured here, nine 1 kHz cycles. Freezing them keeps later collections short.
    gc.collect()
    gc.freeze()
    try:
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.remove_node(node)
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
