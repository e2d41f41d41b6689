"""Issue 27 item 9: the cycle attacked with generated input (Hypothesis, stateful).

A :class:`hypothesis.stateful.RuleBasedStateMachine` drives the real
:class:`~lagrange_dynamics.feedforward.FeedforwardController` the way the node does
(``ros/node.py``: a state's callback catches up the watchdog's overdue outputs, takes the state and
runs the cycle, which takes the waiting wrenches; the watchdog thread sends what is due; a
trajectory is taken and a parameter set applied under the same lock) with random sequences of
joint states (gaps, with and without velocity, jumps, out of limits, NaN, stale stamps, one arm or
both), trajectories (streaming, multi-point, lead jumps, malformed, huge, empty = hold), parameter
sets (valid, invalid, inf, NaN, mixed), wrenches (fresh, stale, NaN, too large, wrong frame) and
clock steps, and records every input as the node does (``ros/node_recording.py``: rclpy's CDR or
canonical CDR, at the node time the cycle took it; accepted parameter sets on /parameter_events;
every watchdog send on ``~/watchdog_sends``) into a real MCAP file with the package's
:class:`~lagrange_dynamics.recording.recorder.TorqueRecorder`.

Invariants: every command finite and within the effort limits; after the watchdog ran, an arm
whose state is older than ``state_timeout`` has a zero command; a refused parameter set changed
nothing; and at the end, replay of the recording gives every output the controller sent, watchdog
rows included, stamp for stamp, to 1e-9: the batch engine (``replay/engine.py``) and the stepped
one (``replay/stepped.py``, the node's controller one input at a time). A third of the runs use
``trigger: timer`` (cycles at ticks, recorded on ``~/cycle_ticks``; only the stepped engine). The sampled setpoints within the
limits (every segment checked at take, issue 27 item 2): :class:`TestSampledSetpoints`.

Budget: profile ``ci`` (the default: a few seconds) or ``HYPOTHESIS_PROFILE=long`` (the long run,
``HYPOTHESIS_EXAMPLES`` examples, default 2000).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, settings, strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from geometry_msgs.msg import WrenchStamped
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ros_harness import make_trajectory

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.codecs import canonical_cdr
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.controller import GAIN_PARAMETERS, RUNTIME_PARAMETERS
from lagrange_dynamics.feedforward.messages import JointIndex, joint_state_to_lists, take_trajectory
from lagrange_dynamics.recording.names import CYCLE_TICKS, CYCLE_TICKS_TYPE, FAILED_CYCLE, WATCHDOG_SENDS, \
    WATCHDOG_SENDS_TYPE
from lagrange_dynamics.recording.recorder import TorqueRecorder
from lagrange_dynamics.replay.engine import ReplaySettings, replay_chunks
from lagrange_dynamics.ros.node_recording import PARAMETER_EVENTS_TOPIC, cycle_tick_bytes, parameter_event_bytes, \
    watchdog_send_bytes

PROFILES = {  # ci: no shrinking (each example writes and replays a recording: shrinking took minutes)
    "ci": settings(max_examples=8, stateful_step_count=25, deadline=None, derandomize=True,
                   phases=(Phase.explicit, Phase.reuse, Phase.generate),
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]),
    "long": settings(max_examples=int(os.environ.get("HYPOTHESIS_EXAMPLES", "2000")), stateful_step_count=60,
                     deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]),
}
PROFILE = PROFILES[os.environ.get("HYPOTHESIS_PROFILE", "ci")]

DEVICE = load_device(default_model_path())
NAMES = list(DEVICE.joint_names)
ARMS = {name: list(chain.joint_names) for name, chain in DEVICE.arms.items()}
FRAMES = {name: (chain.spec.base_frame_name, chain.spec.tool_frame_name) for name, chain in DEVICE.arms.items()}
LOWER, UPPER = DEVICE.position_limits[:, 0], DEVICE.position_limits[:, 1]
NODE = "/feedforward"
STATES, TRAJECTORIES = "/joint_states", f"{NODE}/joint_trajectory"
WRENCH_TOPICS = {arm: f"{NODE}/{arm}/wrench" for arm in ARMS}
SENDS = f"{NODE}/{WATCHDOG_SENDS}"
TICKS = f"{NODE}/{CYCLE_TICKS}"
STOPS = f"{NODE}/stop_events"
T0 = 1_700_000_000 * 1_000_000_000
MAX_POINTS = 5000
MS = 1_000_000

unit = st.floats(0.0, 1.0)


def inside(fractions) -> np.ndarray:
    """Positions at these fractions (n,) of each joint's range."""
    return LOWER + np.asarray(fractions) * (UPPER - LOWER)


def serialized(msg, type_name: str) -> bytes:
    """The bytes the node records for an input (``NodeRecording._record_input``)."""
    if canonical_cdr.needs_canonical_cdr(msg, type_name):
        return canonical_cdr.canonical_cdr(msg, type_name)
    return serialize_message(msg)


def stamp(msg, ns: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(ns), 1_000_000_000)


# --- parameter values: valid, out of range, inf, NaN ---------------------------------------------------
VALID = {
    "state_source": st.sampled_from(["setpoint", "measured"]),
    "mode": st.sampled_from(["feedforward", "compensation"]),
    "setpoint_timeout": st.sampled_from([0.02, 0.1, 0.5, 30.0]),
    "state_timeout": st.sampled_from([0.005, 0.02, 0.05, 0.2]),
    "torque_scale": st.sampled_from([0.0, 0.5, 1.0, 2.0]),
    "limit_margin": st.sampled_from([0.0, 0.05, 0.5]),
    "check_state_stamps": st.booleans(),
    "compensation_gravity": st.sampled_from([0.0, 1.0]),
    "compensation_friction": st.sampled_from([0.0, 0.5]),
    "compensation_coriolis": st.sampled_from([0.0, 1.0]),
    "compensation_inertia": st.sampled_from([0.0, 0.5]),
    "friction_band": st.sampled_from([0.01, 0.5]),
    "acceleration_cutoff_hz": st.sampled_from([5.0, 20.0, 200.0]),
    "wrench_timeout": st.sampled_from([0.005, 0.1, 1.0]),
    "force_feedback_scale": st.sampled_from([0.0, 1.0, 2.0]),
    "max_wrench_force": st.sampled_from([1.0, 50.0]),
    "max_wrench_torque": st.sampled_from([0.5, 5.0]),
}
assert set(VALID) == set(RUNTIME_PARAMETERS)
BAD_NUMBER = st.sampled_from([-1.0, 0.0, 3.0, 1e300, math.inf, -math.inf, math.nan])
# (this test found state_timeout inf raising OverflowError after the earlier values of its set were
# applied: issue 27 item 6, now one rule in feedforward/checks.py)
TIMEOUTS = ("state_timeout", "setpoint_timeout", "wrench_timeout")
BAD_TIMEOUT = BAD_NUMBER
BAD = {name: (st.sampled_from(["", "position", "torque"]) if name in ("state_source", "mode")
              else st.sampled_from([1, "yes"]) if name == "check_state_stamps"
              else BAD_TIMEOUT if name in TIMEOUTS else BAD_NUMBER)
       for name in RUNTIME_PARAMETERS}


@st.composite
def parameter_sets(draw) -> dict:
    names = draw(st.lists(st.sampled_from(RUNTIME_PARAMETERS), min_size=1, max_size=4, unique=True))
    bad = draw(st.sets(st.sampled_from(names), max_size=len(names)))  # empty: a valid set; else mixed or all bad
    return {name: draw(BAD[name] if name in bad else VALID[name]) for name in names}


def settings_of(c: FeedforwardController) -> tuple:
    """Everything a parameter set can change."""
    return (c.state_source, c.setpoint_timeout, c.state_timeout, c.torque_scale, c.policy.limit_margin,
            c.check_stamps, c.mode, c.gains, c.wrench_timeout_ns, c.force_feedback_scale, c.max_wrench_force,
            c.max_wrench_torque)


def start_parameters(c: FeedforwardController) -> dict:
    """The run-time parameters the controller starts with, by the node's names (recorded at start)."""
    g = c.gains
    gains = dict(zip(GAIN_PARAMETERS, (g.gravity, g.friction, g.coriolis, g.inertia, g.friction_band, g.cutoff_hz)))
    return {"state_source": c.state_source, "setpoint_timeout": c.setpoint_timeout, "state_timeout": c.state_timeout,
            "torque_scale": c.torque_scale, "limit_margin": c.policy.limit_margin, "check_state_stamps": c.check_stamps,
            "mode": c.mode, **gains, "wrench_timeout": c.wrench_timeout_ns * 1e-9,
            "force_feedback_scale": c.force_feedback_scale, "max_wrench_force": c.max_wrench_force,
            "max_wrench_torque": c.max_wrench_torque}


class CycleMachine(RuleBasedStateMachine):
    """The node's cycle, its inputs recorded; see the module docstring."""

    check_setpoints = False  # TestSampledSetpoints checks them too

    def __init__(self) -> None:
        super().__init__()
        self.folder = tempfile.TemporaryDirectory()
        self.path = Path(self.folder.name) / "run.mcap"
        self.recorder = TorqueRecorder(self.path)
        for topic, type_name in ((STATES, "sensor_msgs/msg/JointState"),
                                 (TRAJECTORIES, "trajectory_msgs/msg/JointTrajectory"),
                                 (PARAMETER_EVENTS_TOPIC, "rcl_interfaces/msg/ParameterEvent"),
                                 (SENDS, WATCHDOG_SENDS_TYPE), (TICKS, CYCLE_TICKS_TYPE), (STOPS, "std_msgs/msg/String"),
                                 *((topic, "geometry_msgs/msg/WrenchStamped") for topic in WRENCH_TOPICS.values())):
            self.recorder.add_topic(topic, type_name, "")
        self.index = JointIndex.of_device(DEVICE)
        self.now = T0
        self.sent: list = []  # every output, in the order the node would publish them
        self.wrenches: dict[str, WrenchStamped] = {}  # waiting for the next cycle (the newest per arm)
        self.controller: FeedforwardController | None = None
        self.trigger = "joint_states"

    # --- the node's steps ------------------------------------------------------------------------------
    def record(self, topic: str, data: bytes) -> None:
        self.recorder.write(topic, data, self.now, self.now)

    def tick(self, ns: int = 1000) -> None:
        """The node's clock moves on (a read of it after some work)."""
        self.now += ns

    def watchdog_thread(self) -> None:
        """``FeedforwardNode._send_watchdog_due_locked`` at the current time: publish, record the sends."""
        outs = self.controller.watchdog_due(self.now)
        for out in outs:
            self.sent.append(out)
            self.record(SENDS, watchdog_send_bytes(out.stamp_ns))
            self.check_command(out.command)
        if outs:
            self.tick()  # publishing took time: what comes next reads a later clock

    def catch_up(self) -> None:
        """What a state's callback does first: send what the watchdog owes, reading the clock again."""
        while True:
            before = len(self.sent)
            self.watchdog_thread()
            if len(self.sent) == before:
                return
            self.tick()

    def check_command(self, command) -> None:
        command = np.asarray(command, float)
        assert command.shape == (DEVICE.n,) and np.isfinite(command).all(), command
        assert (np.abs(command) <= DEVICE.effort_limit).all(), (command, DEVICE.effort_limit)

    # --- rules -------------------------------------------------------------------------------------------
    @initialize(mode=VALID["mode"], source=VALID["state_source"], state_timeout=VALID["state_timeout"],
                setpoint_timeout=VALID["setpoint_timeout"], scale=VALID["torque_scale"],
                trigger=st.sampled_from(["joint_states", "joint_states", "timer"]))
    def start(self, mode, source, state_timeout, setpoint_timeout, scale, trigger) -> None:
        self.controller = FeedforwardController(DEVICE, state_source=source, setpoint_timeout=setpoint_timeout,
                                                state_timeout=state_timeout, torque_scale=scale, mode=mode)
        self.trigger = trigger
        params = [Parameter(name, value=value) for name, value in start_parameters(self.controller).items()]
        params += [Parameter("trigger", value=trigger), Parameter("rate_hz", value=1000.0)]
        self.record(PARAMETER_EVENTS_TOPIC, parameter_event_bytes(NODE, params, self.now))

    @rule(gap_ms=st.sampled_from([0.0, 0.5, 1.0, 1.0, 4.0, 30.0, 60.0, 300.0]),
          arms=st.sampled_from([("left", "right"), ("left", "right"), ("left",), ("right",)]),
          fractions=st.lists(unit, min_size=12, max_size=12), velocity=st.booleans(),
          jump=st.sampled_from(["none", "none", "none", "small", "outside", "nan", "fast"]),
          stamp_kind=st.sampled_from(["zero", "now", "now", "old", "future"]), watchdog_on_time=st.booleans())
    def joint_state(self, gap_ms, arms, fractions, velocity, jump, stamp_kind, watchdog_on_time) -> None:
        self.tick(int(gap_ms * MS))
        if watchdog_on_time:  # else the thread woke late: the callback catches up
            self.watchdog_thread()
        q = inside(np.asarray(fractions) * 0.6 + 0.2)
        qd = np.sin(np.arange(DEVICE.n) + self.now * 1e-9)
        if jump == "small":
            q = q + 0.05
        elif jump == "outside":
            q[3] = UPPER[3] + 1.0
        elif jump == "nan":
            q[1] = math.nan
        elif jump == "fast":
            qd = qd * 100.0
        names = [j for arm in arms for j in ARMS[arm]]
        pick = [NAMES.index(j) for j in names]
        msg = JointState()
        msg.name = names
        msg.position = [float(v) for v in q[pick]]
        if velocity:
            msg.velocity = [float(v) for v in qd[pick]]
        stamp(msg, {"zero": 0, "now": self.now, "old": self.now - 500 * MS, "future": self.now + 5 * MS}[stamp_kind])
        stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        try:
            taken_arms, q_list, qd_list = joint_state_to_lists(msg, self.index)
        except StateError:
            pass
        else:
            self.catch_up()
            try:
                self.controller.set_measured(q_list, qd_list, self.now, stamp_ns, taken_arms)
            except StateError:
                pass
            else:
                if self.trigger == "joint_states":
                    self.cycle()
        self.record(STATES, serialized(msg, "sensor_msgs/msg/JointState"))

    def cycle(self) -> None:
        """``FeedforwardNode._cycle_locked``: the waiting wrenches taken, the cycle, its output published."""
        self.take_wrenches()
        out = self.controller.cycle(self.now)
        if out is not None:
            self.sent.append(out)
            self.check_command(out.command)

    @precondition(lambda self: self.trigger == "timer")
    @rule(gap_ms=st.sampled_from([0.5, 1.0, 1.0, 1.0, 3.0, 30.0, 100.0]), watchdog_on_time=st.booleans())
    def timer_cycle(self, gap_ms, watchdog_on_time) -> None:
        """``FeedforwardNode._on_timer``: a cycle at the tick's time, the tick recorded after it."""
        self.tick(int(gap_ms * MS))
        if watchdog_on_time:
            self.watchdog_thread()
        self.cycle()
        self.record(TICKS, cycle_tick_bytes(self.now))

    @precondition(lambda self: self.trigger == "timer")
    @rule(gap_ms=st.sampled_from([1.0, 3.0, 30.0]), watchdog_on_time=st.booleans())
    def failed_timer_cycle(self, gap_ms, watchdog_on_time) -> None:
        """``FeedforwardNode._cycle_locked``'s failure in a timer cycle: the stop event, the zero, the
        tick; no watchdog catch-up (review of issue 27: replay had put the late watchdog's output first)."""
        from std_msgs.msg import String
        self.tick(int(gap_ms * MS))
        if watchdog_on_time:
            self.watchdog_thread()
        reason = f"{FAILED_CYCLE}: RuntimeError: injected"
        self.record(STOPS, serialize_message(String(data=reason)))
        out = self.controller.stop(self.now, reason)
        if out is not None:
            self.sent.append(out)
        self.record(TICKS, cycle_tick_bytes(self.now))

    def take_wrenches(self) -> None:
        """``HandControllerIO.take_wrenches``: the newest wrench per arm, at the cycle's time, recorded."""
        for arm, msg in sorted(self.wrenches.items()):
            f, m = msg.wrench.force, msg.wrench.torque
            try:
                self.controller.set_wrench(arm, (f.x, f.y, f.z), (m.x, m.y, m.z), msg.header.frame_id, self.now,
                                           msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            except StateError:
                pass
            self.record(WRENCH_TOPICS[arm], serialized(msg, "geometry_msgs/msg/WrenchStamped"))
        self.wrenches.clear()

    @rule(gap_ms=st.sampled_from([0.0, 1.0, 20.0, 100.0]), arms=st.sampled_from([("left", "right"), ("left",), ("right",)]),
          kind=st.sampled_from(["stream", "stream", "points", "lead_jump", "huge", "empty", "malformed", "past"]),
          fractions=st.lists(unit, min_size=12, max_size=12), bad=st.sampled_from(["partial", "nan", "times", "limits",
                                                                                      "lengths", "unknown"]))
    def trajectory(self, gap_ms, arms, kind, fractions, bad) -> None:
        self.tick(int(gap_ms * MS))
        self.watchdog_thread()
        names = [j for arm in arms for j in ARMS[arm]]
        pick = [NAMES.index(j) for j in names]
        goal = inside(np.asarray(fractions) * 0.6 + 0.2)[pick]
        start_ns = 0
        if kind == "stream":
            msg = make_trajectory(names, [0.0], [goal], [np.full(len(goal), 0.1)], [np.full(len(goal), -0.2)])
        elif kind == "points":
            times = [0.01, 0.05, 0.2]
            msg = make_trajectory(names, times, [goal, goal * 0.9, goal * 0.8], [np.zeros(len(goal))] * 3)
        elif kind == "lead_jump":  # item 2's case: 0.5 rad away at 20 ms
            msg = make_trajectory(names, [0.02], [np.clip(goal + 0.5, LOWER[pick], UPPER[pick])])
        elif kind == "huge":
            times = np.linspace(0.001, 5.0, 2000)
            msg = make_trajectory(names, times, goal[None, :] + 0.1 * np.sin(times)[:, None])
        elif kind == "empty":
            msg = make_trajectory(names if arms != ("left", "right") else [], [], [])
        elif kind == "past":  # stamped, ended before now: refused
            start_ns = self.now - 2_000 * MS
            msg = make_trajectory(names, [0.01, 0.1], [goal, goal], start_ns=start_ns)
        else:
            positions = [goal.copy(), goal.copy()]
            times = [0.01, 0.05]
            if bad == "partial":
                names, positions = names[:-1], [p[:-1] for p in positions]
            elif bad == "nan":
                positions[1][0] = math.nan
            elif bad == "times":
                times = [0.05, 0.01]
            elif bad == "limits":
                positions[1][0] = 10.0
            elif bad == "unknown":
                names = names[:-1] + ["no_such_joint"]
            msg = make_trajectory(names, times, positions)
            if bad == "lengths":
                msg.points[1].positions = list(msg.points[1].positions)[:-1]
        try:
            take_trajectory(msg, self.controller, self.now, MAX_POINTS)
        except StateError:
            pass
        self.record(TRAJECTORIES, serialized(msg, "trajectory_msgs/msg/JointTrajectory"))

    @rule(changes=parameter_sets(), gap_ms=st.sampled_from([0.0, 1.0, 50.0]), watchdog_on_time=st.booleans())
    def parameter_set(self, changes, gap_ms, watchdog_on_time) -> None:
        self.tick(int(gap_ms * MS))
        if watchdog_on_time:
            self.watchdog_thread()
        before = settings_of(self.controller)
        self.catch_up()  # the node sends what is due before a parameter set moves the deadlines
        try:
            self.controller.set_parameters(changes)
        except ValueError:
            assert settings_of(self.controller) == before, changes  # all or nothing
            return
        params = [Parameter(name, value=float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
                  for name, v in changes.items()]
        self.record(PARAMETER_EVENTS_TOPIC, parameter_event_bytes(NODE, params, self.now))

    @rule(arm=st.sampled_from(sorted(ARMS)), kind=st.sampled_from(["fresh", "fresh", "stale", "nan", "huge", "frame"]),
          tool=st.booleans(), force=st.lists(st.floats(-0.5, 0.5), min_size=6, max_size=6))
    def wrench(self, arm, kind, tool, force) -> None:
        msg = WrenchStamped()
        msg.header.frame_id = FRAMES[arm][1 if tool else 0] if kind != "frame" else "world"
        stamp(msg, self.now - (500 * MS if kind == "stale" else 0))
        values = [v * (1e3 if kind == "huge" else 1.0) for v in force]
        if kind == "nan":
            values[2] = math.nan
        (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z,
         msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z) = values
        self.wrenches[arm] = msg  # taken by the next cycle (the newest per arm)

    @rule(step_ms=st.sampled_from([0.5, 5.0, 20.0, 49.0, 51.0, 200.0, 5000.0]))
    def clock_step(self, step_ms) -> None:
        """Time passes without a state; the watchdog thread wakes and sends what is due."""
        self.tick(int(step_ms * MS))
        woke = self.now  # the thread's time: sending moves the clock on (an arm may go stale just after it)
        self.watchdog_thread()
        if self.sent:  # every arm without a fresh state when the thread woke has a zero command now
            last = np.asarray(self.sent[-1].command)
            for arm in ARMS:
                if not self.controller.arm_is_fresh(arm, woke):
                    assert not last[DEVICE.slices[arm]].any(), (arm, last)

    @invariant()
    def sampled_setpoints_within_limits(self) -> None:
        if not self.check_setpoints or self.controller is None or self.controller.mode != "feedforward":
            return
        policy = self.controller.policy
        for arm, active in self.controller.active_trajectories().items():
            if active.trajectory.is_hold or self.controller.setpoint_for(arm, self.now) is None:
                continue
            q, qd, qdd = (np.asarray(v) for v in self.controller.setpoints.sample_arm(arm, active, self.now))
            part = DEVICE.slices[arm]
            assert ((q >= policy.lower[part]) & (q <= policy.upper[part])).all(), (arm, q)
            assert (np.abs(qd) <= policy.velocity_bound[part]).all(), (arm, qd)
            assert (np.abs(qdd) <= policy.acceleration_bound[part]).all(), (arm, qdd)

    def teardown(self) -> None:
        """Replay of the recording gives every output the controller sent, watchdog rows included."""
        try:
            self.recorder.close()
            if self.controller is None:
                return
            # the batch engine (a timer run goes to the stepped one) and the stepped one (the node's controller)
            for stepped in (False, True):
                with BagSource(self.path) as source:
                    try:
                        chunks = list(replay_chunks(source, DEVICE, ReplaySettings(chunk=7, stepped=stepped)))
                    except Exception as exc:  # noqa: BLE001 - no state accepted: nothing sent either
                        assert not self.sent, exc
                        continue
                stamps = np.concatenate([c.stamp_ns for c in chunks]) if chunks else np.zeros(0, np.int64)
                rows = {name: (np.concatenate([getattr(c, name) for c in chunks]) if chunks else np.zeros((0, DEVICE.n)))
                        for name in ("q", "qd", "effort", "command")}
                live_stamps = np.asarray([o.stamp_ns for o in self.sent], dtype=np.int64)
                assert stamps.tolist() == live_stamps.tolist(), (stepped, stamps - T0, live_stamps - T0)
                for name in ("q", "qd", "effort", "command"):
                    live = np.asarray([getattr(o, name) for o in self.sent], float).reshape(-1, DEVICE.n)
                    np.testing.assert_allclose(rows[name], live, rtol=0, atol=1e-9, err_msg=f"{name} (stepped {stepped})")
        finally:
            self.folder.cleanup()


TestCycle = CycleMachine.TestCase
TestCycle.settings = PROFILE


class SampledSetpointsMachine(CycleMachine):
    check_setpoints = True


TestSampledSetpoints = SampledSetpointsMachine.TestCase
TestSampledSetpoints.settings = PROFILE


def test_a_wrench_dropped_as_stale_stays_dropped_when_wrench_timeout_grows():
    """Found by the long run (divergence of 0.24 N m): a wrench a cycle found stale is dropped by the
    node; a later, longer wrench_timeout must not revive it in replay either."""
    state = CycleMachine()
    state.start(mode="feedforward", source="setpoint", state_timeout=0.005, setpoint_timeout=0.02, scale=0.0, trigger="joint_states")
    state.wrench(arm="left", kind="fresh", tool=False, force=[0.25, 0.0, 0.0, 0.0, 0.0, 0.0])
    rest = dict(arms=("left", "right"), fractions=[0.0] * 12, jump="none", stamp_kind="zero", velocity=False,
                watchdog_on_time=False)
    state.joint_state(gap_ms=0.0, **rest)  # the wrench applied
    state.parameter_set(changes={"state_source": "setpoint"}, gap_ms=50.0, watchdog_on_time=False)
    state.parameter_set(changes={"state_source": "setpoint"}, gap_ms=50.0, watchdog_on_time=False)
    state.joint_state(gap_ms=0.0, **rest)  # 100 ms later: stale, dropped
    assert any("force feedback dropped" in o.message for o in state.sent)
    state.parameter_set(changes={"wrench_timeout": 1.0}, gap_ms=0.0, watchdog_on_time=False)
    state.joint_state(gap_ms=0.0, **rest)  # under 1 s it would be fresh again: it is gone
    state.teardown()  # replay equals every output


def test_a_failed_cycle_drops_its_own_row_only_when_states_share_its_time():
    """Review of issue 27: a failed cycle's row is left out by replay, and a later state at the same
    node time (a coarse clock: use_sim_time with /clock slower than the states) keeps its row; the
    closing zero after it is replayed too."""
    from std_msgs.msg import String

    from lagrange_dynamics.recording.names import FAILED_CYCLE

    state = CycleMachine()
    state.start(mode="feedforward", source="measured", state_timeout=0.2, setpoint_timeout=0.5, scale=1.0, trigger="joint_states")
    stop_topic = f"{NODE}/stop_events"
    state.recorder.add_topic(stop_topic, "std_msgs/msg/String", "")
    c = state.controller

    def joint_state(k: int, fail: bool) -> None:
        msg = JointState()
        msg.name = NAMES
        msg.position = [float(v) for v in inside(np.full(12, 0.3 + 0.05 * k))]
        taken_arms, q, qd = joint_state_to_lists(msg, state.index)
        c.set_measured(q, qd, state.now, 0, taken_arms)
        if fail:  # the node: the stop event recorded, then the zero; the state is recorded after
            state.record(stop_topic, serialize_message(String(data=f"{FAILED_CYCLE}: RuntimeError: injected")))
            state.sent.append(c.stop(state.now, "cycle failed"))
        else:
            state.sent.append(c.cycle(state.now))
        state.record(STATES, serialized(msg, "sensor_msgs/msg/JointState"))

    joint_state(0, fail=False)
    state.tick(10 * MS)
    joint_state(1, fail=True)
    joint_state(2, fail=False)  # the same node time
    state.tick(10 * MS)
    state.record(stop_topic, serialize_message(String(data="node closing")))
    state.sent.append(c.stop(state.now, "node closing"))
    assert [o is not None for o in state.sent] == [True] * 4
    assert [bool(np.any(o.command)) for o in state.sent] == [True, False, True, False]
    state.teardown()  # replay equals every output, stamp for stamp


def test_a_failed_timer_cycle_while_the_watchdog_is_late_replays_as_the_node_sent_it():
    """Review of issue 27 (the reviewer's case): with trigger timer, the right arm's deadline passed
    and the watchdog thread not yet awake when a timer cycle fails: the node sends the zero alone (a
    timer cycle catches nothing up), and replay must not put the late watchdog's one-arm stop first."""
    state = CycleMachine()
    state.start(mode="feedforward", source="measured", state_timeout=0.005, setpoint_timeout=0.5, scale=1.0,
                trigger="timer")

    def measured(arms) -> None:
        names = [j for arm in arms for j in ARMS[arm]]
        q = inside(np.full(12, 0.4))
        msg = JointState()
        msg.name, msg.position = names, [float(q[NAMES.index(j)]) for j in names]
        taken, q_list, qd_list = joint_state_to_lists(msg, state.index)
        state.catch_up()
        state.controller.set_measured(q_list, qd_list, state.now, 0, taken)
        state.record(STATES, serialized(msg, "sensor_msgs/msg/JointState"))

    state.tick(MS)
    measured(("left", "right"))
    state.timer_cycle(gap_ms=1.0, watchdog_on_time=True)  # a good cycle: both arms
    state.tick(2 * MS)
    measured(("left",))  # the right arm's broadcaster falls silent
    state.failed_timer_cycle(gap_ms=3.0, watchdog_on_time=False)  # its deadline passed, the thread is late
    assert len(state.sent) == 2 and not any(state.sent[-1].command)
    state.teardown()  # both replays give exactly the node's two rows
