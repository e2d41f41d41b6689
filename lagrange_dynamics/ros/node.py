"""``lagrange_feedforward_node``: the thin rclpy adapter around the dynamics and the feedforward cycle.

Topics (relative names; remap as usual):

* in  ``joint_states`` (sensor_msgs/JointState): measured q, q̇ by joint name;
* in  ``~/joint_trajectory`` (trajectory_msgs/JointTrajectory): setpoints (whole arms);
* out ``~/effort_commands`` (std_msgs/Float64MultiArray) in ``command_joints`` order — remap to
  ``/<controller>/commands`` of a ForwardCommandController; with ``per_arm_commands`` also
  ``~/<arm>/effort_commands`` in each arm's order;
* out ``~/torques`` (sensor_msgs/JointState): the q, q̇ the model used and its torques P;
* out ``/diagnostics`` (diagnostic_msgs/DiagnosticArray) every ``diagnostics_period``;
* out ``~/stop_events`` (std_msgs/String): why the node zeroed the motors outside the cycle and the
  watchdog — its exit (``SIGINT``, ``SIGTERM``, …) or a failed cycle — one message each, also when
  nothing was left to zero; recorded, so that replay sends the same zero command there.

Clock: deadlines and receipt times are on a steady clock (the system time at start, then advancing
with ``CLOCK_MONOTONIC``), so a step of the system clock moves none of them; its cycle and
diagnostics timers are steady too. With ``use_sim_time`` (fixed at start: a run-time change is
refused) the node's clock is the simulated one (``/clock``), as the demo's lock step needs.

On every orderly exit, and after a cycle that failed, the node publishes one zero command (unless
the motors are at zero already) and waits up to ``ZERO_ACK_TIMEOUT_S`` for the controller to
acknowledge it: a ForwardCommandController holds the last command it got forever.

The cycle logic lives in :class:`~lagrange_dynamics.feedforward.FeedforwardController`; this file
converts messages, owns parameters, timers and diagnostics, and never lets a bad message or a
model error crash a callback. The state watchdog is a thread of its own, in every trigger mode: it
sleeps until the newest state would go stale and then sends the zero command.
Trajectories arrive as serialised bytes, taken by a child process of the node's own (:mod:`.intake_process`:
a 6.5 MB sample would otherwise hold up the joint states behind it, and rclpy's take holds the GIL
while it copies) and read from its pipe with the GIL released, then read with numpy on a
worker thread (:mod:`lagrange_dynamics.codecs.trajectory_cdr`), so a long one never stalls the cycle; the worker validates
them and builds their polynomials (:func:`~lagrange_dynamics.feedforward.messages.prepare_trajectory`)
off the lock, then activates them under the lock the cycle takes (microseconds).

One order for replay: every event that changes what the cycle computes — a state and its cycle, a
trajectory's activation, a parameter set, a wrench taken — reads the node's clock inside that
lock, and is recorded with that time as its log time. A trajectory is therefore recorded when it
became active (or was refused), not when it arrived, and replay, taking the recording in log-time
order, takes every input between the same two cycles as the node did. A trajectory the node
dropped unread (its queue full) is recorded on ``~/joint_trajectory/dropped``: kept in the log, not
applied by replay, as not by the node. Real-time options (``thread_priority``,
``cpu_affinity``, ``lock_memory``): every Python thread of the process and the middleware that
delivers the states are raised, so that no Python thread holding the GIL is preempted by what the
cycle preempts (:mod:`lagrange_dynamics.realtime`); wrenches are taken by a child process of the
node's own (:mod:`.wrench_intake`), read by the cycle from shared memory.
"""

from __future__ import annotations

import argparse
import gc
import queue
import sys
import threading
import time

import numpy as np

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.utilities import remove_ros_args
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward import CycleOutput, CycleTimes, FeedforwardController, Level
from lagrange_dynamics.feedforward.messages import JointIndex, joint_state_to_lists, stamp_to_ns
from lagrange_dynamics.feedforward.rates import InputRate
from lagrange_dynamics import realtime
from lagrange_dynamics.feedforward.controller import FEEDBACK_PARAMETERS, RUNTIME_PARAMETERS
from lagrange_dynamics.ros.hand_controller import HandControllerIO, gains_from
from lagrange_dynamics.ros.process import init_ros, make_executor, parse_error, spin_until_stopped, stop_on_signals
from lagrange_dynamics.ros.ros_io import TorqueMessages
from lagrange_dynamics.ros.child_node import (CHILD_SETTLE_S, CHILD_START_TIMEOUT_S, enclave_arguments,
                                              overridden_qos, qos_fields, wait_until_running)
from lagrange_dynamics.ros.intake_process import IntakeProcess
from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory, trajectory_bytes
from lagrange_dynamics.ros.node_diagnostics import NodeDiagnostics
from lagrange_dynamics.ros.node_intake import TrajectoryIntake
from lagrange_dynamics.ros.node_parameters import ConfigurationError, NodeParameters
from lagrange_dynamics.ros.node_recording import START_PARAMETERS, NodeRecording
from lagrange_dynamics.recording.names import FAILED_CYCLE

__all__ = ["ConfigurationError", "FeedforwardNode", "main"]

# Measured state at up to kHz rates: reliable like ros2_control's joint_state_broadcaster (a best-effort
# reader drops states under load: missed cycles). For a best-effort publisher override it with
# qos_overrides./joint_states.subscription.reliability: best_effort.
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Setpoints and commands must not be lost silently: reliable, a short queue.
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
DIAGNOSTICS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
WATCHDOG_IDLE_S = 0.05  # the watchdog thread's longest sleep while there is nothing to stop
ZERO_ACK_TIMEOUT_S = 0.5  # on the way out: how long the exit's zero command may wait for its acknowledgement


PLAIN_HELP = """Inverse-dynamics feedforward torques for the device model, every cycle.

Topics: joint_states (in), ~/joint_trajectory (in), ~/effort_commands (out), ~/torques (out),
/diagnostics (out). Parameters: --ros-args --params-file config/feedforward.yaml, or -p name:=value
(doc/nodes.md lists them all). Quote private remaps: -r '~/effort_commands:=/effort_controller/commands'."""


class FeedforwardNode(NodeParameters, NodeRecording, TrajectoryIntake, NodeDiagnostics, Node):
    """Inverse-dynamics feedforward: JointState + setpoints in, effort commands out, every cycle.

    Raises:
        ConfigurationError: invalid parameters or model file (message says which and why).
    """

    def __init__(self, node_name: str = "feedforward", *, message_info: bool = True, **kwargs) -> None:
        """Args: message_info: ask for DDS message info (the source timestamp recorded as publish time).
        rclpy 7.1's EventsExecutor cannot deliver it (SystemError in spin_once): pass False there."""
        super().__init__(node_name, **kwargs)
        # The node's clock (module docstring), fixed here: the simulated one, or steady from the system time now.
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._steady_offset_ns = time.time_ns() - time.monotonic_ns()
        #: the clock of every timer of the node (steady; None: the node clock, simulated under use_sim_time)
        self.timer_clock = None if self._sim_time else Clock(clock_type=ClockType.STEADY_TIME)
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
        self._state_index = JointIndex.of_device(self.device)
        self._messages = TorqueMessages(joints)
        self.rejected = {"joint_states": 0, "joint_trajectory": 0, "wrench": 0}
        self.internal_errors = 0
        self._started_ns = 0  # start(): when the node began to take inputs
        self.lock = threading.Lock()  # the controller: cycle and watchdog (executor) vs trajectory worker
        self.state_rate = InputRate()
        self._state_ages_ns: list[int] = []
        self._compute_ns: list[int] = []
        self._recording_error_logged = False
        self._trajectories: queue.Queue = queue.Queue(maxsize=16)
        self.setpoints_superseded = 0  # active, then replaced before any cycle used them
        self._last_cycle_ns = 0  # the node time of the newest cycle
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
        self.stop_pub = self.create_publisher(String, "~/stop_events", COMMAND_QOS)
        self.hand = HandControllerIO(self, COMMAND_QOS)
        self.recorder = self._start_recorder()
        self.state_sub = None
        # a long trajectory never holds up the states: taken by a child process (start()), read from its
        # pipe with the GIL released (wrenches: a child of their own, hand_controller.py); no input but
        # the states comes in on a participant of this process
        self.trajectory_sub: IntakeProcess | None = None
        self._child_deaths_reported: dict[str, int] = {}  # input child → its deaths the diagnostics said
        refused = realtime.reserve_heap(2 * trajectory_bytes(self.settings.max_trajectory_points, self.device.n))
        if refused:
            self.get_logger().warning(f"cannot keep heap resident for trajectory intake "
                                      f"({refused}): a long trajectory may delay the cycle more")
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

    def start(self, stop: threading.Event | None = None) -> None:
        """Subscribe and start the timers: the last step of start-up, after recorder, warm-up and
        GC freeze, so that no input waits in a queue while the node is still busy starting. ``stop``
        (a signal, the parent gone) ends the wait for the input children at once; the states are
        then not subscribed."""
        overridable = QoSOverridingOptions.with_default_policies()
        if not self._message_info:  # recorded publish time = receive time; losses from stamps only
            on_state = lambda msg: self._on_joint_state(msg, {})  # noqa: E731
        else:  # with the DDS message info, for the publish time of what is recorded
            on_state = lambda msg, info: self._on_joint_state(msg, info)  # noqa: E731
        # the intake child always gives the message info (its own executor): the source timestamp
        on_trajectory = lambda raw, info: self._on_trajectory(raw, info)  # noqa: E731
        if self.recorder is not None:  # the run-time parameters the cycle starts with: replay starts with them too
            self._record_parameter_set([self.get_parameter(name) for name in RUNTIME_PARAMETERS + START_PARAMETERS],
                                       self._now_ns())  # and the trigger and rate, which replay must know
        self._started_ns = self._now_ns()
        if self.settings.trigger == "timer":
            self.create_timer(1.0 / self.settings.rate_hz, self._on_timer, clock=self.timer_clock)
        self._watchdog.start()
        self.create_timer(self.settings.diagnostics_period, self._publish_diagnostics, clock=self.timer_clock)
        topic = self.resolve_topic_name("~/joint_trajectory")  # the owner's remaps and QoS overrides apply
        self.trajectory_sub = IntakeProcess(f"{self.get_name()}_trajectory_intake_take", self.get_namespace(),
                                            "trajectory_msgs/msg/JointTrajectory", topic,
                                            qos_fields(overridden_qos(self, topic, COMMAND_QOS)), on_trajectory,
                                            self.get_logger(), enclave_arguments(sys.argv), owner=self.get_name())
        self._bound_intake()
        # every child is started (a fork and exec, with this thread at normal policy for it) before the
        # states are subscribed: once they are, nothing but the executor may hold this thread
        self.hand.start()
        # and running, and answered once: the node's first send to a child's shared-memory port can hold
        # its DDS receive path 333 ms (child_node.wait_until_running)
        waited = time.monotonic()
        children = [self.trajectory_sub] + self.hand.children()
        missing = wait_until_running(children, stop=stop)
        if stop is not None and stop.is_set():
            return  # stopped while the children started: nothing to subscribe to
        if missing:
            self.get_logger().warning(f"input children not running after {CHILD_START_TIMEOUT_S:.0f} s: "
                                      f"{', '.join(child.node_name for child in missing)}; joint states subscribed "
                                      "anyway (the node's first answer to such a child can hold the states "
                                      "333 ms, doc/safety.md rule 14)")
        else:
            self.get_logger().info(f"input children running ({', '.join(child.node_name for child in children)}) "
                                   f"{time.monotonic() - waited:.2f} s after they were started; joint states "
                                   f"subscribed {CHILD_SETTLE_S:.1f} s later")
            if stop is None:
                time.sleep(CHILD_SETTLE_S)
            elif stop.wait(CHILD_SETTLE_S):
                return
        self.state_sub = self.create_subscription(JointState, "joint_states", on_state, STATE_QOS,
                                                  qos_overriding_options=overridable)
        self.get_logger().info(f"waiting for joint states on {self.state_sub.topic_name} (commands on "
                               f"{self.command_pub.topic_name}; nothing is sent before the first state)")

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

    def stop_motors(self, reason: str) -> bool:
        """Leave the motors at zero for ``reason`` (the exit: a signal's name): one zero command unless
        every arm's last command was zero already, its stop event published and recorded either way
        (replay decides the same), then up to ZERO_ACK_TIMEOUT_S for the command's acknowledgement.
        Returns whether a zero command was sent."""
        with self.lock:
            now = self._now_ns()
            while self._send_watchdog_due_locked(now):  # what the watchdog owes first, as before a state
                now = self._now_ns()
            out = self.controller.stop(now, reason)
            self._publish_stop_event(reason, now)
            if out is not None:
                self._publish(out)
        if out is None:
            return False
        # polled against the steady clock: the middleware's own timed wait runs on the system clock, and
        # after a step of that clock it waited an hour (the clock-step test left such a node behind)
        deadline = time.monotonic() + ZERO_ACK_TIMEOUT_S
        while not (acked := self.command_pub.wait_for_all_acked(Duration(nanoseconds=0))) and time.monotonic() < deadline:
            time.sleep(0.005)
        self.get_logger().info(f"{reason}: zero torques sent"
                               + ("" if acked else f", not acknowledged within {ZERO_ACK_TIMEOUT_S:g} s"))
        return True

    def _publish_stop_event(self, reason: str, now_ns: int) -> None:
        """``~/stop_events``: the reason, published and recorded at ``now_ns`` (``self.lock`` held)."""
        data = serialize_message(String(data=reason))
        self.stop_pub.publish(data)
        if self.recorder is not None:
            self._record_outputs([(self.stop_pub, data)], now_ns)

    def close(self, reason: str = "node closing") -> None:
        """Leave the motors at zero (:meth:`stop_motors`), stop the trajectory worker and finish the
        recording (summary and index). Idempotent."""
        if not self._closing:
            try:
                self.stop_motors(reason)
            except Exception as exc:  # noqa: BLE001 - the rest of the way out must still run
                self.get_logger().error(f"{reason}: the zero command failed: {type(exc).__name__}: {exc}")
            self._closing = True
            self._trajectories.put(None)
            self._state_event.set()
            self._worker.join(timeout=5.0)
            if self._watchdog.is_alive():
                self._watchdog.join(timeout=5.0)
            self.hand.close()
            if self.trajectory_sub is not None:
                self.trajectory_sub.close()
        if self.recorder is not None:
            self.recorder.close()

    def _now_ns(self) -> int:
        """The node's clock [ns] (module docstring): steady, or the simulated time with use_sim_time."""
        if self._sim_time:
            return self.get_clock().now().nanoseconds
        return time.monotonic_ns() + self._steady_offset_ns

    def run_summary(self) -> str:
        """The run in one line, for the log at the end: cycles and their rate, zero commands, refusals."""
        counters = self.controller.counters
        span = max((self._now_ns() - self._started_ns) * 1e-9, 1e-9) if self._started_ns else 0.0
        rate = f" ({counters.cycles_run / span:.0f} Hz over {span:.1f} s)" if span else ""
        rejected = ", ".join(f"{topic} {count}" for topic, count in self.rejected.items() if count) or "none"
        return (f"stopped: {counters.cycles_run} cycles{rate}, {counters.zero_commands} zero commands (watchdog, exit, failed cycles), "
                f"rejected: {rejected}")

    def _on_joint_state(self, msg: JointState, info: dict | None = None) -> None:
        started, cpu_started = time.perf_counter_ns(), time.thread_time_ns()
        stamp = stamp_to_ns(msg.header.stamp)
        self.state_rate.add(stamp, info.get("publication_sequence_number") if info else None, self._now_ns())
        out = failure = None
        overdue: list[CycleOutput] = []
        try:
            arms, q, qd = joint_state_to_lists(msg, self._state_index)
        except StateError as exc:
            now = self._now_ns()
            self._reject("joint_states", str(exc))
        else:
            with self.lock:  # the state's time, its taking and its cycle: one step in the order replay sees
                now = self._now_ns()
                while owed := self._send_watchdog_due_locked(now):  # a deadline before this receipt
                    overdue += owed
                    now = self._now_ns()  # the state is taken after those were sent
                try:
                    self.controller.set_measured(q, qd, now, stamp, arms)
                except StateError as exc:
                    failure = exc
                else:
                    if self.settings.trigger == "joint_states":
                        out = self._cycle_locked(now)
            for due in overdue:
                self._note(due.level, due.message)
            if failure is not None:
                self._reject("joint_states", str(failure))
            else:
                age = self.controller.policy.stamp_age_ns(stamp, now)
                if age is not None:
                    self._state_ages_ns.append(age)
                if self.settings.trigger == "joint_states":
                    self._after_cycle(out, started, cpu_started)
        if self.recorder is not None:
            self._record_input(self.state_sub, "sensor_msgs/msg/JointState", msg, info or {}, now)

    def _on_timer(self) -> None:
        started, cpu_started = time.perf_counter_ns(), time.thread_time_ns()
        self.times.tick(time.monotonic_ns())
        with self.lock:
            now = self._now_ns()
            out = self._cycle_locked(now)
            if self.recorder is not None:  # after the wrenches it took, failed or not: replay's cycle time
                self._record_cycle_tick(now)
        self._after_cycle(out, started, cpu_started)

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
                    outs = self._send_watchdog_due_locked(self._now_ns())
            except Exception as exc:  # noqa: BLE001 - the watchdog must live on
                self.internal_errors += 1
                self._warn("watchdog", f"watchdog failed: {type(exc).__name__}: {exc}")
                continue
            for out in outs:
                self._note(out.level, out.message)

    def _send_watchdog_due_locked(self, now_ns: int) -> list[CycleOutput]:
        """Publish what the watchdog owes at ``now_ns`` (``self.lock`` held): from its thread, and from
        a state's callback before the state is taken, where that state came after a deadline the
        thread had not reached yet (a late wake-up under load), so the node stops the arm exactly when
        replay does: at every deadline before the next state's receipt."""
        outs = self.controller.watchdog_due(now_ns)
        for out in outs:
            self._publish(out)
            if self.recorder is not None:
                self._record_watchdog_send(out.stamp_ns)
        return outs

    def _cycle_locked(self, now_ns: int) -> CycleOutput | Exception | None:
        """One cycle at ``now_ns`` and its publication, with ``self.lock`` held (so that the watchdog's
        zero cannot slip in between); returns its output, or the exception it failed with."""
        try:
            self.hand.take_wrenches(now_ns)
            out = self.controller.cycle(now_ns)
            if out is not None:
                self._last_cycle_ns = now_ns  # its setpoints were used
                self._publish(out)
        except Exception as exc:  # noqa: BLE001 - a control callback must never die; report instead
            reason = f"{FAILED_CYCLE}: {type(exc).__name__}: {exc}"
            try:  # what the motors got of this cycle is unknown: leave them at zero
                self._publish_stop_event(reason, now_ns)
                stop = self.controller.stop(now_ns, reason)
                if stop is not None:
                    self._publish(stop)
            except Exception as again:  # noqa: BLE001
                return RuntimeError(f"{reason}; then its zero command failed: {type(again).__name__}: {again}")
            return exc
        return out

    def _after_cycle(self, out: CycleOutput | Exception | None, started_ns: int, cpu_started_ns: int) -> None:
        """What follows a cycle outside the lock: failures and levels reported, its times measured
        (``started_ns`` perf_counter, ``cpu_started_ns`` the thread's CPU time, at the callback's start)."""
        if isinstance(out, Exception):
            self.internal_errors += 1
            self._note(Level.ERROR, f"cycle failed: {type(out).__name__}: {out}: zero torques sent")
            self._warn("cycle", f"cycle failed, zero torques sent: {type(out).__name__}: {out}", Level.ERROR)
            return
        if out is None:
            return
        if not out.zero and not self._state_event.is_set():
            self._state_event.set()  # something to stop now: the watchdog reads its deadline
        answer, compute = time.perf_counter_ns() - started_ns, time.thread_time_ns() - cpu_started_ns
        self.times.add(compute, answer)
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
        node.get_logger().info("real-time (every Python thread and the middleware that delivers states): "
                               + "; ".join(applied))
    if refused:
        node.get_logger().warning("real-time options refused by the OS, running without them: " + "; ".join(refused))
    # A full garbage collection scans every object start-up made (rclpy, numpy, the generated
    # dynamics): 9 ms measured here, nine 1 kHz cycles. Freezing them keeps later collections short.
    gc.collect()
    gc.freeze()
    node.start(stop)
    try:
        spin_until_stopped(executor, stop)
    finally:
        executor.remove_node(node)
        node.close(getattr(stop, "reason", "stopped") if stop.is_set() else "executor stopped")
        node.get_logger().info(node.run_summary())
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
