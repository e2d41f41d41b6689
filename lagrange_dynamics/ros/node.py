"""``lagrange_feedforward_node``: the thin rclpy adapter around the dynamics and the feedforward cycle.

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
model error crash a callback. The state watchdog is a thread of its own, in every trigger mode: it
sleeps until the newest state would go stale and then sends the zero command.
Trajectories arrive as serialised bytes, taken by a child process of the node's own (:mod:`.intake_process`:
a 6.5 MB sample would otherwise hold up the joint states behind it, and rclpy's take holds the GIL
while it copies) and read from its pipe with the GIL released, then read with numpy on a
worker thread (:mod:`.trajectory_cdr`), so a long one never stalls the cycle; the worker validates
them and builds their polynomials (:func:`~lagrange_dynamics.feedforward.messages.prepare_trajectory`)
off the lock, then activates them under the lock the cycle takes (microseconds).

One order for replay: every event that changes what the cycle computes — a state and its cycle, a
trajectory's activation, a parameter set, a wrench taken — reads the node's clock inside that
lock, and is recorded with that time as its log time. A trajectory is therefore recorded when it
became active (or was refused), not when it arrived, and replay, taking the recording in log-time
order, takes every input between the same two cycles as the node did. A trajectory the node
dropped unread (its queue full) is recorded on ``~/joint_trajectory/dropped``: kept in the log, not
applied by replay, as not by the node. Real-time options (``thread_priority``,
``cpu_affinity``, ``lock_memory``): the cycle, the watchdog and the middleware that delivers the
states are raised, the auxiliary threads stay below (:mod:`lagrange_dynamics.realtime`).
"""

from __future__ import annotations

import argparse
import difflib
import gc
import importlib
import queue
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterEvent, \
    SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_parameter_events
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import LagrangeError, RecordingError, StateError
from lagrange_dynamics.feedforward import STATE_SOURCES, CycleOutput, CycleTimes, FeedforwardController, Level
from lagrange_dynamics.feedforward.messages import JointIndex, activate_trajectory, apply_intake, \
    joint_state_to_lists, prepare_trajectory, stamp_to_ns, trajectory_fields
from lagrange_dynamics.feedforward.rates import InputRate, rate_problems
from lagrange_dynamics import realtime
from lagrange_dynamics.ros.model_source import ModelSourceError, array_parameter, declare_model_parameters, \
    load_model
from lagrange_dynamics.feedforward.controller import FEEDBACK_PARAMETERS, RUNTIME_PARAMETERS
from lagrange_dynamics.ros.hand_controller import HandControllerIO, declare_hand_parameters, gains_from
from lagrange_dynamics.ros.process import init_ros, make_executor, parse_error, spin_until_stopped, stop_on_signals
from lagrange_dynamics.ros.ros_io import TorqueMessages, ns_to_time, qos_profiles_yaml
from lagrange_dynamics.ros.side_participant import SideParticipant
from lagrange_dynamics.ros.trajectory_cdr import decode_trajectory, trajectory_bytes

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
WATCHDOG_IDLE_S = 0.05  # the watchdog thread's longest sleep while there is nothing to stop
SMALL_TRAJECTORY_BYTES = 2048  # up to here rclpy's decoder is faster than the numpy one (1–3 points of 12 joints)
DROPPED_SUFFIX = "/dropped"  # ~/joint_trajectory/dropped: trajectories dropped unread (queue full), recorded
PARAMETER_EVENTS_TOPIC = "/parameter_events"  # accepted parameter sets are recorded here (replay applies them)
# Parameters every rclpy node may be given that this node does not declare itself.
FOREIGN_PARAMETERS = ("use_sim_time", "start_type_description_service", "qos_overrides.")


PLAIN_HELP = """Inverse-dynamics feedforward torques for the device model, every cycle.

Topics: joint_states (in), ~/joint_trajectory (in), ~/effort_commands (out), ~/torques (out),
/diagnostics (out). Parameters: --ros-args --params-file config/feedforward.yaml, or -p name:=value
(doc/nodes.md lists them all). Quote private remaps: -r '~/effort_commands:=/effort_controller/commands'."""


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
    max_trajectory_points: int
    thread_priority: int
    cpu_affinity: list[int]
    lock_memory: bool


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
                limit_margin=self._param("limit_margin"),
                check_stamps=self._param("check_state_stamps"),
                mode=self._param("mode"),
                gains=gains_from(self),
                **{name: self._param(name) for name in FEEDBACK_PARAMETERS},
            )
        except ValueError as exc:
            raise ConfigurationError(str(exc)) from None
        self.unknown_parameters = self._undeclared_parameters()
        joints = list(self.device.joint_names)
        self.command_joints = self.settings.command_joints or joints
        unknown = [j for j in self.command_joints if j not in joints]
        if unknown or len(set(self.command_joints)) != len(self.command_joints):
            raise ConfigurationError(f"command_joints: unknown or repeated joints {unknown or self.command_joints} "
                                     f"(model joints: {joints})")
        position = {j: k for k, j in enumerate(joints)}
        self._command_pick = [position[j] for j in self.command_joints]
        self._identity_command = self._command_pick == list(range(len(joints)))
        self._state_index = JointIndex(joints, {name: chain.joint_names for name, chain in self.device.arms.items()})
        self._messages = TorqueMessages(joints)
        self.rejected = {"joint_states": 0, "joint_trajectory": 0, "wrench": 0}
        self.internal_errors = 0
        self.lock = threading.Lock()  # the controller: cycle and watchdog (executor) vs trajectory worker
        self.state_rate = InputRate()
        self._state_ages_ns: list[int] = []
        self._compute_ns: list[int] = []
        self._recording_error_logged = False
        self._trajectories: queue.Queue = queue.Queue(maxsize=16)
        self._closing = False
        self._record_dropped_reported = 0
        self._last_rejection = ""
        self._warned: dict[str, tuple[float, int]] = {}
        self._notes: dict[str, Level] = {}  # distinct problems seen in this diagnostics period
        self._notes_lock = threading.Lock()  # notes come from the cycle, the watchdog and the intake threads
        self.times = CycleTimes(int(1e9 / self.settings.rate_hz) if self.settings.trigger == "timer" else 0)
        self.command_pub = self.create_publisher(Float64MultiArray, "~/effort_commands", COMMAND_QOS)
        self.arm_pubs = []
        if self.settings.per_arm_commands:
            self.arm_pubs = [(self.device.slices[name], TorqueMessages([]), self.create_publisher(
                Float64MultiArray, f"~/{name}/effort_commands", COMMAND_QOS)) for name in self.device.arms]
        self.torque_pub = self.create_publisher(JointState, "~/torques", COMMAND_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self.hand = HandControllerIO(self, COMMAND_QOS)
        self.recorder = self._start_recorder()
        self.state_sub = self.trajectory_sub = None
        # a long trajectory never holds up the states: taken by a child process, read from its pipe with
        # the GIL released; wrenches on a participant of their own
        self.side = SideParticipant(self, "trajectory_intake", reserve_bytes=2 * trajectory_bytes(
            self.settings.max_trajectory_points, self.device.n))
        self._intake_deaths_reported = 0
        if self.side.reserve_refused:
            self.get_logger().warning(f"cannot keep heap resident for trajectory intake "
                                      f"({self.side.reserve_refused}): a long trajectory may delay the cycle more")
        self._worker = threading.Thread(target=self._trajectory_worker, name="trajectory_intake", daemon=True)
        self._worker.start()
        self._state_event = threading.Event()  # set after each command: the watchdog re-reads its deadline
        self._watchdog = threading.Thread(target=self._watchdog_loop, name="state_watchdog", daemon=True)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.times.add(0)
        self._diagnostics_message(self._now_ns())  # first use loads lazily (8 ms measured): not in a cycle
        self._warm_up()
        for name, closest in self.unknown_parameters:
            hint = f" (did you mean '{closest}'?)" if closest else ""
            self.get_logger().warning(f"parameter '{name}' is not a parameter of this node: ignored{hint}")
        self.get_logger().info(
            f"{self.device!r} from {self.model_source}; trigger {self.settings.trigger}"
            f"{f' at {self.settings.rate_hz:g} Hz' if self.settings.trigger == 'timer' else ''}, "
            f"mode {self.controller.mode}, state_source {self.controller.state_source}; "
            f"commands in order {self.command_joints}")

    def start(self) -> None:
        """Subscribe and start the timers: the last step of start-up, after recorder, warm-up and
        GC freeze, so that no input waits in a queue while the node is still busy starting."""
        overridable = QoSOverridingOptions.with_default_policies()
        if not self._message_info:  # recorded publish time = receive time; losses from stamps only
            on_state = lambda msg: self._on_joint_state(msg, {})  # noqa: E731
        else:  # with the DDS message info, for the publish time of what is recorded
            on_state = lambda msg, info: self._on_joint_state(msg, info)  # noqa: E731
        # the intake child always gives the message info (its own executor): the source timestamp
        on_trajectory = lambda raw, info: self._on_trajectory(raw, info)  # noqa: E731
        if self.recorder is not None:  # the run-time parameters the cycle starts with: replay starts with them too
            self._record_parameter_set([self.get_parameter(name) for name in RUNTIME_PARAMETERS], self._now_ns())
        if self.settings.trigger == "timer":
            self.create_timer(1.0 / self.settings.rate_hz, self._on_timer)
        self._watchdog.start()
        self.create_timer(self.settings.diagnostics_period, self._publish_diagnostics)
        self.trajectory_sub = self.side.subscribe(JointTrajectory, "~/joint_trajectory", on_trajectory,
                                                   COMMAND_QOS, raw=True)
        self.state_sub = self.create_subscription(JointState, "joint_states", on_state, STATE_QOS,
                                                  qos_overriding_options=overridable)
        self.hand.start()

    def _warm_up(self) -> None:
        """Run every first-use path of a cycle once on a scratch controller (nothing is published)."""
        scratch = FeedforwardController(self.device, state_source=self.controller.state_source)
        now = self._now_ns()
        q = np.clip(np.zeros(self.device.n), scratch.policy.lower, scratch.policy.upper).tolist()
        scratch.set_measured(q, [0.0] * self.device.n, now)
        out = scratch.cycle(now)
        serialize_message(self._messages.command(out.command))
        serialize_message(self._messages.torques(out.stamp_ns, out.q, out.qd, out.effort))
        decode_trajectory(serialize_message(JointTrajectory()))
        if self.recorder is not None:  # the input schemas, read from the installed .msg files once
            from lagrange_dynamics.recording.schemas import ros2msg_schema
            for type_name in ("sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
                              "geometry_msgs/msg/WrenchStamped"):
                ros2msg_schema(type_name)

    def _undeclared_parameters(self) -> list[tuple[str, str | None]]:
        """Parameters given to the node (params file, command line) that it does not declare, with the
        closest declared name."""
        declared = list(self._parameters)
        given = getattr(self, "_parameter_overrides", {}) or {}
        unknown = []
        for name in given:
            if name in declared or name.startswith(FOREIGN_PARAMETERS):
                continue
            close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
            unknown.append((name, close[0] if close else None))
        return unknown

    # --- parameters ---------------------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        d = ParameterDescriptor
        declare_model_parameters(self)
        declare_hand_parameters(self)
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
        self.declare_parameter("limit_margin", 0.05, d(
            description="states and setpoints outside the model's position/velocity/acceleration limits, widened "
                        "by this fraction (of the position range, of the bound), are rejected",
            floating_point_range=_range(0.0, 1.0)))
        self.declare_parameter("check_state_stamps", True, d(
            description="refuse joint_states whose header.stamp is on the node's clock (non-zero, not in the "
                        "future) and older than state_timeout; false for drivers whose clock is not the node's"))
        self.declare_parameter("max_trajectory_points", 50000, d(
            description="trajectories with more points are refused", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=10_000_000, step=1)]))
        self.declare_parameter("thread_priority", 0, d(
            description="0: normal scheduling; 1-99: SCHED_FIFO at this priority for every thread of the node, "
                        "the middleware's included (as ros2_control's controller_manager)", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=99, step=1)]))
        self.declare_parameter("cpu_affinity", Parameter.Type.INTEGER_ARRAY, d(
            description="cores every thread of the node may run on; unset or empty = any", read_only=True))
        self.declare_parameter("lock_memory", False, d(
            description="mlockall: keep every page of the process in RAM (no page faults in the cycle)",
            read_only=True))
        self.declare_parameter("command_joints", Parameter.Type.STRING_ARRAY, d(
            description="joint order of ~/effort_commands (the controller's 'joints'); unset = model order",
            read_only=True))
        self.declare_parameter("per_arm_commands", False, d(
            description="also publish ~/<arm>/effort_commands, one per arm", read_only=True))
        self.declare_parameter("diagnostics_period", 1.0, d(
            description="period of /diagnostics [s]", floating_point_range=_range(0.05, 60.0), read_only=True))
        self.declare_parameter("record_path", "", d(
            description="record inputs, outputs and diagnostics; empty = off. A .mcap path: one MCAP file; any "
                        "other path (a directory, or ending in /): a rosbag2 bag directory as ros2 bag record -o "
                        "writes it (metadata.yaml + <name>_<k>.mcap). Nothing existing is ever overwritten (a "
                        "free name <stem>_<k> is used)", read_only=True))
        self.declare_parameter("record_split_mb", 0.0, d(
            description="start a new MCAP file after this many MB (0 = never)",
            floating_point_range=_range(0.0, 1e6), read_only=True))
        self.declare_parameter("record_split_s", 0.0, d(
            description="start a new MCAP file after this many seconds (0 = never)",
            floating_point_range=_range(0.0, 1e7), read_only=True))

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _load_model(self) -> Device:
        try:
            loaded = load_model(self)
        except ModelSourceError as exc:
            raise ConfigurationError(str(exc)) from None
        self.model_source = loaded.source
        return loaded.device

    def _read_settings(self) -> NodeSettings:
        trigger = self._param("trigger")
        if trigger not in TRIGGERS:
            raise ConfigurationError(f"trigger: {trigger!r} is not one of {', '.join(TRIGGERS)}")
        command_joints = array_parameter(self, "command_joints")
        cores = [int(c) for c in array_parameter(self, "cpu_affinity")]
        return NodeSettings(self._param("model_file"), trigger, float(self._param("rate_hz")), command_joints,
                            bool(self._param("per_arm_commands")), float(self._param("diagnostics_period")),
                            str(self._param("record_path")), float(self._param("record_split_mb")),
                            float(self._param("record_split_s")), int(self._param("max_trajectory_points")),
                            int(self._param("thread_priority")), cores, bool(self._param("lock_memory")))

    # --- recording ------------------------------------------------------------------------------------
    def _start_recorder(self):
        """The recorder (a writer process: recording/writer_process.py), or None with recording off (then
        mcap and rosbags are never imported)."""
        if not self.settings.record_path:
            return None
        try:
            importlib.import_module("mcap")  # the writer process needs it: say so now, at start-up
            from lagrange_dynamics.recording.writer_process import RecorderProcess
            from lagrange_dynamics.ros import canonical_cdr
        except ImportError as exc:
            raise ConfigurationError(
                f"record_path is set but recording needs the Python package '{exc.name}' ({exc}): "
                "pip install mcap rosbags") from None
        self._canonical = canonical_cdr
        try:
            recorder = RecorderProcess(self.settings.record_path, split_bytes=int(self.settings.record_split_mb * 1e6),
                                       split_seconds=self.settings.record_split_s)
            outputs = [(self.command_pub, "std_msgs/msg/Float64MultiArray"), (self.torque_pub, "sensor_msgs/msg/JointState"),
                       (self.diagnostics_pub, "diagnostic_msgs/msg/DiagnosticArray")]
            outputs += [(pub, "std_msgs/msg/Float64MultiArray") for _, _, pub in self.arm_pubs]
            for pub, type_name in outputs:
                recorder.add_topic(pub.topic_name, type_name, qos_profiles_yaml([pub.qos_profile]))
            recorder.add_topic(PARAMETER_EVENTS_TOPIC, "rcl_interfaces/msg/ParameterEvent",
                               qos_profiles_yaml([qos_profile_parameter_events]))  # rclpy's own publisher's
        except RecordingError as exc:
            raise ConfigurationError(f"record_path: {exc}") from None
        if recorder.renamed:
            self.get_logger().warning(f"{self.settings.record_path} exists: recording to {recorder.path} instead")
        else:
            self.get_logger().info(f"recording to {recorder.path}")
        return recorder

    def _record_input(self, subscription, type_name: str, msg, info: dict, now: int, suffix: str = "") -> None:
        """Record an input: a message, or its serialised bytes as received (trajectories), on the
        subscription's topic (+ ``suffix``: trajectories dropped unread)."""
        topic = subscription.topic_name + suffix
        if not self.recorder.has_topic(topic):  # the publishers' offered QoS, as rosbag2 records it
            offered = [endpoint.qos_profile for endpoint in self.get_publishers_info_by_topic(topic)]
            self.recorder.add_topic(topic, type_name, qos_profiles_yaml(offered))
        if isinstance(msg, (bytes, memoryview)):
            data = msg
        elif self._canonical.needs_canonical_cdr(msg, type_name):
            data = lambda: self._canonical.canonical_cdr(msg, type_name)  # noqa: E731 - in the writer thread
        else:
            data = lambda: serialize_message(msg)  # noqa: E731 - in the writer thread (rclpy gave us this object)
        self.recorder.write(topic, data, now, info.get("source_timestamp") or now)

    def _record_outputs(self, sent, now: int) -> None:
        """Record outputs, already serialised, at the node time of the cycle that made them."""
        for pub, data in sent:
            self.recorder.write(pub.topic_name, data, now, now)

    def close(self) -> None:
        """Stop the trajectory worker and finish the recording (summary and index). Idempotent."""
        if not self._closing:
            self._closing = True
            self._trajectories.put(None)
            self._state_event.set()
            self._worker.join(timeout=5.0)
            if self._watchdog.is_alive():
                self._watchdog.join(timeout=5.0)
            self.side.close()
        if self.recorder is not None:
            self.recorder.close()

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """One parameter set (``set_parameters_atomically``, or one of ``set_parameters``): validated
        whole, then applied whole by the controller, or refused with nothing changed."""
        changes = {p.name: p.value for p in params if p.name in RUNTIME_PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            with self.lock:
                self.controller.set_parameters(changes)
                if self.recorder is not None:  # at the time the cycle changed: replay applies it there
                    self._record_parameter_set(params, self._now_ns())
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _record_parameter_set(self, params: list[Parameter], now: int) -> None:
        """Record an accepted parameter set as the ParameterEvent rclpy publishes for it, on
        /parameter_events, at the node time the controller took it."""
        event = ParameterEvent(node=self.get_fully_qualified_name(),
                               changed_parameters=[p.to_parameter_msg() for p in params])
        event.stamp = ns_to_time(now)
        self.recorder.write(PARAMETER_EVENTS_TOPIC, self._canonical.canonical_cdr(event, "rcl_interfaces/msg/ParameterEvent"),
                            now, now)  # rosbags-readable bytes (rclpy pads some messages: ros/canonical_cdr.py)

    # --- callbacks ------------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_joint_state(self, msg: JointState, info: dict | None = None) -> None:
        started = time.perf_counter_ns()
        stamp = stamp_to_ns(msg.header.stamp)
        self.state_rate.add(stamp, info.get("publication_sequence_number") if info else None)
        out = failure = None
        try:
            arms, q, qd = joint_state_to_lists(msg, self._state_index)
        except StateError as exc:
            now = self._now_ns()
            self._reject("joint_states", str(exc))
        else:
            with self.lock:  # the state's time, its taking and its cycle: one step in the order replay sees
                now = self._now_ns()
                try:
                    self.controller.set_measured(q, qd, now, stamp, arms)
                except StateError as exc:
                    failure = exc
                else:
                    if self.settings.trigger == "joint_states":
                        out = self._cycle_locked(now)
            if failure is not None:
                self._reject("joint_states", str(failure))
            else:
                age = self.controller.policy.stamp_age_ns(stamp, now)
                if age is not None:
                    self._state_ages_ns.append(age)
                if self.settings.trigger == "joint_states":
                    self._after_cycle(out, started)
        if self.recorder is not None:
            self._record_input(self.state_sub, "sensor_msgs/msg/JointState", msg, info or {}, now)

    def _on_trajectory(self, raw: bytes | memoryview, info: dict | None = None) -> None:
        """Hand the serialised trajectory to the worker thread (the cycle never waits for intake)."""
        try:
            self._trajectories.put_nowait((raw, info or {}))
        except queue.Full:
            self._reject("joint_trajectory", f"{self._trajectories.maxsize} trajectories already waiting: dropped")
            if self.recorder is not None:  # kept in the log; not applied, by the node nor by replay
                self._record_input(self.trajectory_sub, "trajectory_msgs/msg/JointTrajectory", raw, info or {},
                                   self._now_ns(), suffix=DROPPED_SUFFIX)

    def _trajectory_worker(self) -> None:
        realtime.mark_auxiliary("traj_worker")  # its validations never take a real-time priority
        while True:
            item = self._trajectories.get()
            if item is None:
                return
            raw, info = item
            decided = None
            try:
                decided = self._take_trajectory(raw)
            except StateError as exc:
                self._reject("joint_trajectory", str(exc))
            except Exception as exc:  # noqa: BLE001 - the worker must live on
                self.internal_errors += 1
                self._reject("joint_trajectory", f"cannot decode: {type(exc).__name__}: {exc}")
            if self.recorder is not None:  # when it became active or was refused: where replay takes it
                self._record_input(self.trajectory_sub, "trajectory_msgs/msg/JointTrajectory", raw, info,
                                   decided if decided is not None else self._now_ns())

    def _take_trajectory(self, raw: bytes | memoryview) -> int:
        """Decode, validate and activate one serialised trajectory; returns the node time it became
        active. Raises StateError (naming what is wrong) when it is refused."""
        limit = self.settings.max_trajectory_points
        fields = None if len(raw) <= SMALL_TRAJECTORY_BYTES else decode_trajectory(raw, limit)
        if fields is None:  # small (a streaming setpoint: 46 µs against 171 µs with numpy), or not for numpy
            fields = trajectory_fields(deserialize_message(bytes(raw), JointTrajectory), limit)
        # Validate and build the polynomials without the lock (60 ms for 20,000 points here): the rules
        # they need (model, arms, limits) change only by a parameter set, checked below; the cycle
        # waits only for the activation itself, which reads the time and the measured state.
        controller = self.controller
        while True:
            margin = controller.policy.limit_margin
            prepared = prepare_trajectory(fields, controller.setpoints, controller.policy)
            with self.lock:
                if controller.policy.limit_margin != margin:
                    continue  # the limits changed meanwhile: validate again against the new ones
                now = self._now_ns()
                intake = activate_trajectory(prepared, controller.setpoints, now, controller.measured)  # may refuse
                measured = controller.measured
                apply_intake(intake, controller.setpoints, measured[0] if measured else None, now)
                return now

    def _on_timer(self) -> None:
        started = time.perf_counter_ns()
        self.times.tick(time.monotonic_ns())
        with self.lock:
            out = self._cycle_locked(self._now_ns())
        self._after_cycle(out, started)

    def _watchdog_loop(self) -> None:
        """The state watchdog, in every trigger mode and independent of any input: a thread that sleeps
        until the current state would go stale, then sends the zero command once (as the cycle would)."""
        realtime.name_thread("state_watchdog")  # real-time with the cycle under thread_priority
        while not self._closing:
            with self.lock:
                deadline = self.controller.watchdog_deadline_ns()
            if deadline is None:
                self._state_event.wait(WATCHDOG_IDLE_S)
                self._state_event.clear()
                continue
            wait = (deadline - self._now_ns()) * 1e-9
            if wait > 0:
                time.sleep(min(wait + 1e-4, WATCHDOG_IDLE_S))
                continue  # the deadline may have moved (a fresh state came): read it again
            try:
                with self.lock:
                    out = self.controller.watchdog(self._now_ns())
                    if out is not None:
                        self._publish(out)
            except Exception as exc:  # noqa: BLE001 - the watchdog must live on
                self.internal_errors += 1
                self._warn("watchdog", f"watchdog failed: {type(exc).__name__}: {exc}")
                continue
            if out is not None:
                self._note(out.level, out.message)

    def _cycle_locked(self, now_ns: int) -> CycleOutput | Exception | None:
        """One cycle at ``now_ns`` and its publication, with ``self.lock`` held (so that the watchdog's
        zero cannot slip in between); returns its output, or the exception it failed with."""
        try:
            self.hand.take_wrenches(now_ns)
            out = self.controller.cycle(now_ns)
            if out is not None:
                self._publish(out)
        except Exception as exc:  # noqa: BLE001 - a control callback must never die; report instead
            return exc
        return out

    def _after_cycle(self, out: CycleOutput | Exception | None, started_ns: int) -> None:
        """What follows a cycle outside the lock: failures and levels reported, the time measured."""
        if isinstance(out, Exception):
            self.internal_errors += 1
            self._note(Level.ERROR, f"cycle failed: {type(out).__name__}: {out}")
            self._warn("cycle", f"cycle failed, nothing published: {type(out).__name__}: {out}")
            return
        if out is None:
            return
        if not out.zero and not self._state_event.is_set():
            self._state_event.set()  # something to stop now: the watchdog reads its deadline
        elapsed = time.perf_counter_ns() - started_ns
        self.times.add(elapsed)
        if out.level > Level.OK:
            self._note(out.level, out.message)

    def _publish(self, out: CycleOutput) -> None:
        """Serialise each output once; publish those bytes and record the same bytes."""
        command = out.command if self._identity_command else [out.command[k] for k in self._command_pick]
        sent = [(self.command_pub, serialize_message(self._messages.command(command)))]
        sent += [(pub, serialize_message(messages.command(out.command[part]))) for part, messages, pub in self.arm_pubs]
        sent.append((self.torque_pub, serialize_message(self._messages.torques(out.stamp_ns, out.q, out.qd, out.effort))))
        for pub, data in sent:
            pub.publish(data)
        if self.recorder is not None:
            self._record_outputs(sent, out.stamp_ns)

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


def main(argv: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; exit 0 on a clean stop, 2 on a configuration error."""
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="lagrange_feedforward_node", description=PLAIN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--executor", choices=("events", "single"), default="events",
                        help="rclpy executor: events (less CPU, lower latency) or single-threaded")
    try:
        args = parser.parse_args(remove_ros_args(argv)[1:])
    except Exception as exc:  # noqa: BLE001 - rcl's argument parser: an unreadable --params-file, a bad -p
        print(f"lagrange_feedforward_node: error: cannot read the ROS arguments (--params-file, -p): {parse_error(exc)}",
              file=sys.stderr)
        return 2
    if not init_ros(argv, "lagrange_feedforward_node"):
        return 2
    stop = stop_on_signals()
    try:
        node = FeedforwardNode(message_info=args.executor != "events")
    except ConfigurationError as exc:
        print(f"lagrange_feedforward_node: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    except Exception as exc:  # noqa: BLE001 - e.g. rclpy refusing a parameter file's value
        print(f"lagrange_feedforward_node: error: {type(exc).__name__}: {parse_error(exc)}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    # The trajectory worker must get the GIL back to the cycle quickly (default: every 5 ms).
    sys.setswitchinterval(0.0005)
    executor = make_executor(args.executor)
    executor.add_node(node)
    settings = node.settings
    applied, refused = realtime.apply_realtime(settings.thread_priority, settings.cpu_affinity, settings.lock_memory)
    if applied:
        node.get_logger().info("real-time: " + "; ".join(applied))
    if refused:
        node.get_logger().warning("real-time options refused by the OS, running without them: " + "; ".join(refused))
    # A full garbage collection scans every object start-up made (rclpy, numpy, the generated
    # dynamics): 9 ms measured here, nine 1 kHz cycles. Freezing them keeps later collections short.
    gc.collect()
    gc.freeze()
    node.start()
    try:
        spin_until_stopped(executor, stop)
    finally:
        executor.remove_node(node)
        node.close()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
