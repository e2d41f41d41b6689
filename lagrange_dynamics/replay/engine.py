"""Replay: the node's torques and commands for every recorded joint state, batched, chunk by chunk.

For each JointState in the bag (as the node with ``trigger: joint_states`` computes one cycle per
message) the node time is the message's log time, which is the time the node itself used when it
recorded the bag. The rules are the node's own, in their (N, n) forms: the cycle policy
(:mod:`lagrange_dynamics.feedforward.policy`: plausibility limits, stale stamps, the model inputs
per mode, finite output, scale and clamp) and the setpoint store (arms, start states, timeouts,
holds) with the same trajectory validation; then every arm's torques are computed for the whole
chunk in one call of the same dynamics (setpoint: P = M(q_d) q̈_d + U(q_d, q̇_d); measured:
P = M(q) q̈_d + U(q, q̇); no fresh setpoint: U(q, 0)), and the commands the robot received from
them. A JointState may carry some arms only (a broadcaster per arm): as in the node, each arm keeps
its newest accepted state, and an arm whose newest state is older than ``state_timeout`` at a
sample gets zero torque there. In ``mode: compensation`` (a hand controller's recording) every arm's
torque is the node's compensation from its measured state alone, through the same causal filters,
and the recorded wrenches add their force feedback as in the node. Memory holds one chunk.
A ``trigger: timer`` recording (and any with ``ReplaySettings.stepped``) is replayed by
:mod:`.stepped` instead: the node's controller, one recorded input at a time.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ReplayError, StateError
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.compensation import CompensationGains, compensation_torques, derivative_estimator, \
    force_feedback, wrench_is_fresh
from lagrange_dynamics.feedforward.controller import RUNTIME_PARAMETERS
from lagrange_dynamics.feedforward.messages import JointIndex, check_layout, non_finite_reason, take_trajectory
from lagrange_dynamics.feedforward.policy import model_inputs_many, placeholder_position
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.recording.names import FAILED_CYCLE, START_PARAMETERS, WATCHDOG_SENDS, WATCHDOG_SENDS_TYPE
from lagrange_dynamics.codecs.joint_state_cdr import decode_joint_states

__all__ = ["ReplayChunk", "ReplayCounts", "ReplaySettings", "replay_chunks"]

_STORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"
PARAMETER_EVENT = "rcl_interfaces/msg/ParameterEvent"
PARAMETER_EVENTS_TOPIC = "/parameter_events"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
WRENCH = "geometry_msgs/msg/WrenchStamped"
STOP_EVENT = "std_msgs/msg/String"
STOP_EVENTS_SUFFIX = "/stop_events"  # the node's ~/stop_events: its exit, a failed cycle (a zero command there)


@dataclass(frozen=True)
class ReplaySettings:
    """What to replay and how (the node's meanings).

    Attributes:
        state_source: ``setpoint`` or ``measured``. setpoint_timeout: [s].
        joint_states_topic, trajectory_topic: topics in the bag (the trajectory topic may be absent).
        chunk: joint states per batch. torque_scale, limit_margin, state_timeout [s],
        check_state_stamps, max_trajectory_points, mode, gains (the compensation_* parameters),
        wrench_timeout, force_feedback_scale, max_wrench_force, max_wrench_torque: as the node's parameters.
    """

    state_source: str = "setpoint"
    setpoint_timeout: float = 0.1
    joint_states_topic: str = "/joint_states"
    trajectory_topic: str = "/feedforward/joint_trajectory"
    chunk: int = 50_000
    torque_scale: float = 1.0
    limit_margin: float = 0.05
    state_timeout: float = 0.05
    check_state_stamps: bool = True
    max_trajectory_points: int = 50_000
    mode: str = "feedforward"
    gains: CompensationGains = field(default_factory=CompensationGains)
    wrench_topic_prefix: str = "/feedforward"  # ~/<arm>/wrench of the node: <prefix>/<arm>/wrench
    wrench_timeout: float = 0.1
    force_feedback_scale: float = 1.0
    max_wrench_force: float = 50.0
    max_wrench_torque: float = 5.0
    node_name: str = "/feedforward"  # whose /parameter_events are the cycle's (the node's full name)
    apply_parameter_changes: bool = True  # the recorded run-time parameter changes, at their log time
    stepped: bool = False  # one input at a time through the node's controller (replay/stepped.py); timer runs always


@dataclass
class ReplayChunk:
    """One batch of results, device joint order: stamp_ns (N,) node times; q, qd, effort (N, n) the
    model's inputs and P; command (N, n) what the node sent (P scaled and clamped, zero where P was
    not finite)."""

    stamp_ns: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    command: np.ndarray


@dataclass
class ReplayCounts:
    """What replay met: per topic, messages used and rejected (with the first reasons)."""

    states: int = 0
    trajectories: int = 0
    watchdog_zeros: int = 0  # the state watchdog's zero commands reconstructed
    watchdog_arm_stops: int = 0  # its commands that stopped one arm while another ran on (one state per arm)
    stop_zeros: int = 0  # the zero commands of the node's stop events (its exit, a failed cycle)
    parameter_changes: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    reasons: list[str] = field(default_factory=list)

    def reject(self, topic: str, reason: str) -> None:
        self.rejected[topic] = self.rejected.get(topic, 0) + 1
        text = f"{topic}: {reason}"
        if len(self.reasons) < 5 and text not in self.reasons:
            self.reasons.append(text)


@dataclass
class _States:
    """A chunk's joint states, device order: valid (N,) the message was accepted; q, qd (N, n) its
    values for the arms it updates (the rest: placeholders); updated (N, A) which arms it updates
    (a broadcaster per arm sends some arms only); has_qd (N,): the message carried velocities."""

    valid: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    has_qd: np.ndarray
    updated: np.ndarray
    stamp_ns: np.ndarray


@dataclass
class _ArmCarry:
    """What carries over from chunk to chunk: each arm's newest accepted state (q, qd (n,), has_qd (A,),
    t_ns (A,), −1: never), its compensation filters and estimates, and its newest wrench."""

    q: np.ndarray
    qd: np.ndarray
    has_qd: np.ndarray
    t_ns: np.ndarray
    stamp_ns: np.ndarray = None  # (A,) each arm's newest state's header.stamp (0: none)
    watch: tuple | None = None  # the newest cycle, for the watchdog: arms fresh then, t_ns, stamp_ns (A,); q, q̇ measured; its q, q̇, P, command (n,)
    sends: collections.deque = field(default_factory=collections.deque)  # recorded ~/watchdog_sends times [ns], not yet used
    derivatives: dict = field(default_factory=dict)  # arm → its DerivativeEstimator (compensation), as the node's
    wrench: dict = field(default_factory=dict)  # arm → (log time, (6,) wrench, frame)


def _decode_states(device: Device, raws: list[bytes], log_ns: np.ndarray, controller: FeedforwardController,
                   topic: str, counts: ReplayCounts) -> _States:
    """Decode and check a chunk of JointStates with the node's rules and reasons (layout, finite
    values, the policy's limits, stamp age at log time ``log_ns`` (N,)): once per layout group, the
    reasons per refused row."""
    count, n = len(raws), device.n
    arms = list(device.arms)
    out = _States(np.zeros(count, dtype=bool), np.zeros((count, n)), np.zeros((count, n)), np.zeros(count, dtype=bool),
                  np.zeros((count, len(arms)), dtype=bool), np.zeros(count, dtype=np.int64))
    decoded = decode_joint_states(raws)
    for reason in decoded.errors.values():
        counts.reject(topic, reason)
    joints = list(device.joint_names)
    index = JointIndex.of_device(device)
    policy = controller.policy
    placeholder = np.clip(np.zeros(n), policy.lower, policy.upper)  # inside every limit
    for group in decoded.groups:
        rows = group.rows
        try:
            covered, columns, sources = check_layout(index, group.names, group.position.shape[1],
                                                     group.velocity.shape[1], group.effort.shape[1])
        except StateError as exc:
            for _ in rows:
                counts.reject(topic, str(exc))
            continue
        names = [joints[k] for k in columns]
        q = np.tile(placeholder, (len(rows), 1))
        qd = np.zeros_like(q)
        q[:, columns] = group.position[:, sources]
        has_qd = group.velocity.shape[1] > 0
        if has_qd:
            qd[:, columns] = group.velocity[:, sources]
        finite = np.isfinite(q).all(axis=1) & np.isfinite(qd).all(axis=1)
        for r in np.nonzero(~finite)[0]:
            counts.reject(topic, non_finite_reason("position", q[r, columns], names)
                          or non_finite_reason("velocity", qd[r, columns], names))
        outside = policy.state_violations(np.where(finite[:, None], q, 0.0), np.where(finite[:, None], qd, 0.0))
        for r in np.nonzero(outside & finite)[0]:
            counts.reject(topic, policy.state_violation(q[r].tolist(), qd[r].tolist() if has_qd else None, columns))
        ok = finite & ~outside
        if controller.check_stamps:
            stale = policy.stale_mask(group.stamp_ns, log_ns[rows]) & ok
            for r in np.nonzero(stale)[0]:
                counts.reject(topic, policy.stale_reason(int(log_ns[rows[r]] - group.stamp_ns[r])))
            ok &= ~stale
        good = rows[ok]
        out.valid[good] = True
        out.q[good], out.qd[good], out.has_qd[good] = q[ok], qd[ok], has_qd
        out.updated[np.ix_(good, [arms.index(arm) for arm in covered])] = True
        out.stamp_ns[good] = group.stamp_ns[ok]
    return out


def _merge_arms(device: Device, states: _States, times: np.ndarray, carry: _ArmCarry):
    """Each valid sample's full state: every arm's newest accepted state up to it (the node keeps
    one per arm). Returns q, qd (V, n), has_qd (V, A), t_last, s_last (V, A) [ns; t −1 = never;
    s: that state's header.stamp]; updates carry."""
    valid = np.nonzero(states.valid)[0]
    arms = list(device.arms)
    q, qd = np.empty((valid.size, device.n)), np.empty((valid.size, device.n))
    has_qd, t_last = np.empty((valid.size, len(arms)), dtype=bool), np.empty((valid.size, len(arms)), dtype=np.int64)
    s_last = np.empty_like(t_last)
    positions = np.arange(valid.size)
    for a, arm in enumerate(arms):
        part = device.slices[arm]
        updated = states.updated[valid, a]
        last = np.maximum.accumulate(np.where(updated, positions, -1))  # the newest update at or before each
        known = last >= 0
        source = valid[np.maximum(last, 0)]
        q[:, part] = np.where(known[:, None], states.q[source, part], carry.q[part])
        qd[:, part] = np.where(known[:, None], states.qd[source, part], carry.qd[part])
        has_qd[:, a] = np.where(known, states.has_qd[source], carry.has_qd[a])
        t_last[:, a] = np.where(known, times[source], carry.t_ns[a])
        s_last[:, a] = np.where(known, states.stamp_ns[source], carry.stamp_ns[a])
        if valid.size:
            carry.q[part], carry.qd[part] = q[-1, part], qd[-1, part]
            carry.has_qd[a], carry.t_ns[a], carry.stamp_ns[a] = has_qd[-1, a], t_last[-1, a], s_last[-1, a]
    return q, qd, has_qd, t_last, s_last


def replay_chunks(source: BagSource, device: Device, settings: ReplaySettings,
                  counts: ReplayCounts | None = None) -> Iterator[ReplayChunk]:
    """Yield the torques of every valid joint state of the bag, in chunks.

    Raises:
        ReplayError: the joint-states topic is missing, no state names the model's joints, or the
            bag is unreadable (after the chunks that could be computed).
    """
    counts = counts if counts is not None else ReplayCounts()
    source.require(settings.joint_states_topic, JOINT_STATE)
    topics = [settings.joint_states_topic]
    if settings.trajectory_topic in source.topics:
        source.require(settings.trajectory_topic, TRAJECTORY)
        topics.append(settings.trajectory_topic)
    for topic in _wrench_topics(device, settings):
        if topic in source.topics:
            source.require(topic, WRENCH)
            topics.append(topic)
    if PARAMETER_EVENTS_TOPIC in source.topics and settings.apply_parameter_changes:
        source.require(PARAMETER_EVENTS_TOPIC, PARAMETER_EVENT)
        topics.append(PARAMETER_EVENTS_TOPIC)
    stop_topic = settings.node_name.rstrip("/") + STOP_EVENTS_SUFFIX
    if stop_topic in source.topics:
        source.require(stop_topic, STOP_EVENT)
        topics.append(stop_topic)
    sends_topic = f"{settings.node_name.rstrip('/')}/{WATCHDOG_SENDS}"
    if sends_topic in source.topics:
        source.require(sends_topic, WATCHDOG_SENDS_TYPE)
        topics.append(sends_topic)
    controller = FeedforwardController(device, state_source=settings.state_source,
                                       setpoint_timeout=settings.setpoint_timeout, state_timeout=settings.state_timeout,
                                       torque_scale=settings.torque_scale, limit_margin=settings.limit_margin,
                                       check_stamps=settings.check_state_stamps, mode=settings.mode,
                                       gains=settings.gains, wrench_timeout=settings.wrench_timeout,
                                       force_feedback_scale=settings.force_feedback_scale,
                                       max_wrench_force=settings.max_wrench_force,
                                       max_wrench_torque=settings.max_wrench_torque)
    trigger = recorded_trigger(source, settings.node_name)  # read even where parameter changes are not applied
    if settings.stepped or trigger == "timer":  # the node's controller, one recorded input at a time
        from lagrange_dynamics.replay.stepped import replay_stepped, stepped_topics
        yield from replay_stepped(source, device, settings, counts, stepped_topics(source, device, settings),
                                  controller, trigger)
        _require_states(source, device, counts)
        return
    events: list[tuple[str, int, bytes]] = []
    pending_states = 0
    arm_count = len(device.arms)
    carry = _ArmCarry(placeholder_position(device),
                      np.zeros(device.n), np.zeros(arm_count, dtype=bool), np.full(arm_count, -1, dtype=np.int64),
                      np.zeros(arm_count, dtype=np.int64))
    # A failed cycle's stop event comes before its state (the node records the state after its cycle):
    # its zero carries that state's q, so it waits for it (the node times of such zeros still owed).
    failed_cycles: list[int] = []

    def failed_cycle(state_event) -> Iterator[ReplayChunk]:
        """The state of a failed cycle: taken as the node took it, its cycle's row left out (the node
        sent none), then the stop's zero at its q, and nothing watched after it (every arm zeroed)."""
        for chunk in _compute([state_event], device, controller, settings, counts, carry):
            rest = np.flatnonzero(chunk.stamp_ns != state_event[1])  # the state's own row is at its time
            if rest.size:
                yield ReplayChunk(chunk.stamp_ns[rest], chunk.q[rest], chunk.qd[rest], chunk.effort[rest],
                                  chunk.command[rest])
        stopped = _stop_zero(device, controller, carry, state_event[1], counts)
        if stopped is not None:
            yield stopped
        carry.watch = None

    for event in source.messages(topics):
        if event[0] == sends_topic:  # when the node sent a watchdog output: replay stamps it so
            carry.sends.append(event[1])
            continue
        if event[0] == PARAMETER_EVENTS_TOPIC:  # the node changed its cycle here: so does replay
            changes = _parameter_changes(event[2], settings.node_name)
            changes.pop("trigger", None)  # timer recordings went to replay_stepped above
            changes.pop("rate_hz", None)
            if changes:
                if events:
                    yield from _compute(events, device, controller, settings, counts, carry)
                    events, pending_states = [], 0
                due = _watchdog_due_before(device, controller, carry, event[1], counts)  # as the node, first
                if due is not None:
                    yield due
                try:
                    controller.set_parameters(changes)  # the node's own function: all or nothing
                except ValueError as exc:
                    counts.reject(PARAMETER_EVENTS_TOPIC, str(exc))
                else:
                    counts.parameter_changes += 1
            continue
        if event[0] == stop_topic:  # the node left the motors at zero here (FeedforwardController.stop)
            if events:
                yield from _compute(events, device, controller, settings, counts, carry)
                events, pending_states = [], 0
            if _STORE.deserialize_cdr(event[2], STOP_EVENT).data.startswith(FAILED_CYCLE):
                before = _watchdog_zero(device, controller, carry, event[1], counts)  # what was owed before it
                if before is not None:
                    yield before
                failed_cycles.append(event[1])  # its zero comes with its state, next at this time
                continue
            stopped = _stop_zero(device, controller, carry, event[1], counts)
            if stopped is not None:
                yield stopped
            continue
        while failed_cycles and event[1] > failed_cycles[0]:  # its state never came (not recorded): the zero alone
            if events:
                yield from _compute(events, device, controller, settings, counts, carry)
                events, pending_states = [], 0
            stopped = _stop_zero(device, controller, carry, failed_cycles.pop(0), counts)
            if stopped is not None:
                yield stopped
            carry.watch = None
        if failed_cycles and event[0] == settings.joint_states_topic and event[1] == failed_cycles[0]:
            if events:
                yield from _compute(events, device, controller, settings, counts, carry)
                events, pending_states = [], 0
            failed_cycles.pop(0)
            yield from failed_cycle(event)
            continue
        events.append(event)
        if event[0] == settings.joint_states_topic:
            pending_states += 1
            if pending_states >= settings.chunk:
                yield from _compute(events, device, controller, settings, counts, carry)
                events, pending_states = [], 0
    if events:
        yield from _compute(events, device, controller, settings, counts, carry)
    for t in failed_cycles:  # failed cycles whose state the recording does not hold
        stopped = _stop_zero(device, controller, carry, t, counts)
        if stopped is not None:
            yield stopped
        carry.watch = None
    # after the last state, what the node's watchdog sent before the recording ended: with
    # ~/watchdog_sends recorded, the outputs it recorded sending (not those due after the node stopped)
    last = _watchdog_zero(device, controller, carry, source.end_ns, counts, sent_only=sends_topic in source.topics)
    if last is not None:
        yield last
    _require_states(source, device, counts)


def _require_states(source: BagSource, device: Device, counts: ReplayCounts) -> None:
    """Raise ReplayError, naming why, when no joint state of the recording could be used."""
    if counts.states == 0:
        why = "; ".join(counts.reasons) or "the topic has no messages"
        hint = ""
        if "missing required joints" in why:
            hint = (f" — the model {device.name!r} has joints {list(device.joint_names)}: give the bag's own "
                    "model with --model (YAML or URDF)")
        raise ReplayError(f"{source.path}: none of the joint states could be used: {why}{hint}")


def recorded_trigger(source: BagSource, node_name: str) -> str:
    """The ``trigger`` the node ran with, from the start parameters it recorded on /parameter_events
    (``joint_states`` for a recording without them: the inputs of another recorder)."""
    if PARAMETER_EVENTS_TOPIC not in source.topics:
        return "joint_states"
    for _, _, raw in source.messages([PARAMETER_EVENTS_TOPIC], prefetch=False):
        trigger = _parameter_changes(raw, node_name).get("trigger")
        if trigger is not None:
            return trigger
    return "joint_states"


def _compute(events, device: Device, controller: FeedforwardController, settings: ReplaySettings,
             counts: ReplayCounts, carry: _ArmCarry) -> Iterator[ReplayChunk]:
    wrench_topics = _wrench_topics(device, settings)
    # log order decides which wrench a state's cycle took (the node records the wrenches a cycle takes
    # before the state, recorded after its cycle): node times alone tie under a coarse (simulated) clock
    wrenches = _take_wrenches([(k, e) for k, e in enumerate(events) if e[0] in wrench_topics], wrench_topics,
                              controller, counts, carry)
    kept = [(k, e) for k, e in enumerate(events) if e[0] not in wrench_topics]
    events = [e for _, e in kept]
    is_state = [topic == settings.joint_states_topic for topic, _, _ in events]
    state_order = np.asarray([k for k, e in kept if e[0] == settings.joint_states_topic], dtype=np.int64)
    times_all = np.asarray([t for (_, t, _), s in zip(events, is_state) if s], dtype=np.int64)
    states = _decode_states(device, [raw for (_, _, raw), s in zip(events, is_state) if s], times_all,
                            controller, settings.joint_states_topic, counts)
    valid = np.nonzero(states.valid)[0]
    q_all, qd_all, has_qd, t_last, s_last = _merge_arms(device, states, times_all, carry)
    arms = list(device.arms)

    def measure(k: int) -> None:  # the node's measured state at valid sample k (a trajectory's start state)
        known = tuple(arm for a, arm in enumerate(arms) if t_last[k, a] >= 0)
        velocity = qd_all[k].tolist() if has_qd[k].all() else None
        controller.set_measured(q_all[k].tolist(), velocity, int(times_all[valid[k]]), arms=known)

    # Between two trajectory messages every arm keeps one setpoint source: walk only the trajectories.
    segments: list[tuple[int, dict]] = [(0, controller.active_trajectories())]  # (first state, sources)
    seen = 0
    for (topic, t, raw), state in zip(events, is_state):
        if state:
            seen += 1
            continue
        before = int(np.searchsorted(valid, seen)) - 1
        if before >= 0:
            measure(before)
        try:
            take_trajectory(_deserialize_trajectory(raw), controller, t, settings.max_trajectory_points)
            counts.trajectories += 1
        except StateError as exc:
            counts.reject(topic, str(exc))
            continue
        segments.append((seen, controller.active_trajectories()))
    if not valid.size:
        return
    zero = _watchdog_zero(device, controller, carry, int(times_all[valid[0]]), counts)  # after the last chunk's last
    if zero is not None:
        yield zero
    measure(valid.size - 1)
    counts.states += int(valid.size)
    stamp = times_all[valid]
    order = state_order[valid]  # each valid state's place in the log
    segment_of = np.searchsorted([first for first, _ in segments], valid, side="right") - 1
    q_used, effort = q_all.copy(), np.zeros_like(q_all)
    qd_used = np.where(np.repeat(has_qd, [chain.n for chain in device.arms.values()], axis=1), qd_all, 0.0)
    compensating = controller.mode == "compensation"
    if compensating:
        qd_estimate, qdd_estimate = _estimate_derivatives(device, states, valid, times_all, controller, carry)
    until = controller.policy.fresh_until_many(t_last, s_last, controller.check_stamps)  # (V, A) the node's rule
    fresh_all = (t_last >= 0) & (stamp[:, None] <= until)
    for a, (name, chain) in enumerate(device.arms.items()):
        part = device.slices[name]
        fresh_arm = fresh_all[:, a]  # else: zero for this arm
        if compensating:  # from the measured state alone; no setpoints
            idx = np.nonzero(fresh_arm)[0]
            if idx.size:
                qd_arm, qdd_arm = qd_estimate[idx, part], qdd_estimate[idx, part]
                implausible = controller.policy.estimate_violations(part, qd_arm, qdd_arm)  # at rest, as the node
                qd_arm[implausible], qdd_arm[implausible] = 0.0, 0.0
                effort[idx, part] = compensation_torques(chain, q_all[idx, part], qd_arm, qdd_arm, controller.gains)
                qd_used[idx, part] = qd_arm
            _add_force_feedback(effort, q_all, stamp, order, idx, name, chain, part, wrenches.get(name, []), controller,
                                carry)
            continue
        source = np.full(valid.size, -1)  # per state: index into `actives`, −1 = gravity compensation
        actives = []
        for seg, (_, sources) in enumerate(segments):
            active = sources.get(name)
            members = np.nonzero(segment_of == seg)[0]
            if active is None or not members.size:
                continue
            fresh = members[controller.setpoints.fresh_mask(active, stamp[members])]
            if not fresh.size:
                continue
            source[fresh] = len(actives)
            actives.append(active)
        source[~fresh_arm] = -2
        gravity = np.nonzero(source == -1)[0]
        if gravity.size:
            effort[gravity, part] = chain.gravity_forces(q_all[gravity, part])
            qd_used[gravity, part] = 0.0  # the velocity the model used: U(q, 0)
        for k, active in enumerate(actives):
            idx = np.nonzero(source == k)[0]
            if not idx.size:
                continue
            sq, sqd, sqdd = active.trajectory.sample_many(stamp[idx])
            pick = active.picks[name]
            implausible = controller.policy.setpoint_violations(part, sq[:, pick], sqd[:, pick], sqdd[:, pick])
            if implausible.any():  # the node's rule at sample time: gravity compensation at the measured q
                rows = idx[implausible]
                effort[rows, part] = chain.gravity_forces(q_all[rows, part])
                qd_used[rows, part] = 0.0
                idx, sq, sqd, sqdd = idx[~implausible], sq[~implausible], sqd[~implausible], sqdd[~implausible]
            q_in, qd_in, qdd_in = model_inputs_many(controller.state_source, q_all[idx, part], qd_all[idx, part],
                                                    has_qd[idx, a], (sq[:, pick], sqd[:, pick], sqdd[:, pick]),
                                                    active.trajectory.is_hold)
            effort[idx, part] = chain.inverse_dynamics(q_in, qd_in, qdd_in)
            q_used[idx, part], qd_used[idx, part] = q_in, qd_in
        _add_force_feedback(effort, q_all, stamp, order, np.nonzero(source >= -1)[0], name, chain, part,
                            wrenches.get(name, []), controller, carry)
    command, _, finite = controller.policy.commands(effort)
    effort[~finite] = 0.0  # rule 4 as the node: ~/torques, and so every replay output, carries no non-finite P
    # The watchdog (its thread, at each deadline; trigger joint_states): after a cycle, each arm fresh
    # then that goes stale before the next state is stopped, and when the last one goes, the zero command.
    sizes = [chain.n for chain in device.arms.values()]
    measured_qd = np.where(np.repeat(has_qd, sizes, axis=1), qd_all, 0.0)  # the zero command carries the measured q̇
    carry.watch = (fresh_all[-1].copy(), t_last[-1].copy(), s_last[-1].copy(), q_all[-1].copy(), measured_qd[-1].copy(),
                   q_used[-1].copy(), qd_used[-1].copy(), effort[-1].copy(), command[-1].copy())
    if valid.size > 1:
        watched = fresh_all[:-1]
        first = np.where(watched, until[:-1], np.iinfo(np.int64).max).min(axis=1)  # the first arm to go stale
        rows = np.nonzero(watched.any(axis=1) & (first < stamp[1:]))[0]
        extra = [_watchdog_outputs(device, watched[k], until[k], int(stamp[k]), int(stamp[k + 1]), counts, carry.sends,
                                   q_all[k], measured_qd[k], q_used[k], qd_used[k], effort[k], command[k]) for k in rows]
        if extra:  # merged in time order (at a tie the state's own cycle first)
            stamp = np.concatenate([stamp] + [e.stamp_ns for e in extra])
            order = np.argsort(stamp, kind="stable")
            stamp = stamp[order]
            q_used = np.concatenate([q_used] + [e.q for e in extra])[order]
            qd_used = np.concatenate([qd_used] + [e.qd for e in extra])[order]
            effort = np.concatenate([effort] + [e.effort for e in extra])[order]
            command = np.concatenate([command] + [e.command for e in extra])[order]
    yield ReplayChunk(stamp, q_used, qd_used, effort, command)


def _send_times(sends: collections.deque, after_ns: int, until_ns: int, count: int) -> list[int]:
    """The recorded send times of the watchdog's outputs in (after_ns, until_ns], at most ``count``,
    in order, taken from ``sends`` (older ones are dropped: outputs replay did not owe)."""
    while sends and sends[0] <= after_ns:
        sends.popleft()
    out = []
    while sends and len(out) < count and sends[0] <= until_ns:
        out.append(sends.popleft())
    return out


def _watchdog_outputs(device: Device, fresh: np.ndarray, until: np.ndarray, cycle_ns: int, next_ns: int,
                      counts: ReplayCounts, sends: collections.deque, q: np.ndarray, measured_qd: np.ndarray,
                      q_used: np.ndarray, qd_used: np.ndarray, effort: np.ndarray, command: np.ndarray) -> ReplayChunk:
    """What the node's watchdog sent after one cycle at ``cycle_ns`` and before the next state at
    ``next_ns``, as the controller's ``watchdog_due`` does: at each deadline (``until`` (A,) of the
    arms ``fresh`` (A,) then) + 1 ns, that cycle's output with the arms stale by then zeroed; once
    every one is, the zero command (the measured q, q̇). Each is stamped when the node sent it (the
    recorded ``~/watchdog_sends`` in between, in order), or at its deadline + 1 ns in a recording
    without them (inputs only). The cycle's rows: q, measured_qd, q_used, qd_used, effort, command (n,)."""
    rows = []
    for deadline in sorted(set(until[fresh].tolist())):
        if deadline >= next_ns:
            break
        stopped = fresh & (until <= deadline)
        if stopped.sum() == fresh.sum():
            counts.watchdog_zeros += 1
            rows.append((deadline + 1, q, measured_qd, np.zeros(device.n), np.zeros(device.n)))
            break
        counts.watchdog_arm_stops += 1
        keep = ~np.repeat(stopped, [chain.n for chain in device.arms.values()])
        rows.append((deadline + 1, q_used, qd_used, np.where(keep, effort, 0.0), np.where(keep, command, 0.0)))
    if not rows:
        return ReplayChunk(np.zeros(0, np.int64), *(np.zeros((0, device.n)) for _ in range(4)))
    stamps = [r[0] for r in rows]
    sent = _send_times(sends, cycle_ns, next_ns, len(rows))
    stamps[:len(sent)] = sent
    return ReplayChunk(np.asarray(stamps, dtype=np.int64), *(np.stack([r[k] for r in rows]) for k in range(1, 5)))


def _watchdog_zero(device: Device, controller: FeedforwardController, carry: _ArmCarry, next_ns: int,
                   counts: ReplayCounts, sent_only: bool = False) -> ReplayChunk | None:
    """The watchdog's outputs after the previous chunk's last cycle (``carry.watch``) and before
    ``next_ns`` (the next state, or the end of the bag): :func:`_watchdog_outputs`, with the deadlines
    of the policy of now (a parameter set in between moves the node's deadlines too)."""
    watch, carry.watch = carry.watch, None
    if watch is None or not watch[0].any():
        return None
    until = controller.policy.fresh_until_many(watch[1], watch[2], controller.check_stamps)
    cycle_ns = int(watch[1].max())  # the newest state's receipt: that cycle's time
    if sent_only:  # no later than the last recorded send
        next_ns = min(next_ns, max((t for t in carry.sends if t > cycle_ns), default=cycle_ns))
    out = _watchdog_outputs(device, watch[0], until, cycle_ns, next_ns, counts, carry.sends, *watch[3:])
    return out if out.stamp_ns.size else None


def _stop_zero(device: Device, controller: FeedforwardController, carry: _ArmCarry, t_ns: int,
               counts: ReplayCounts) -> ReplayChunk | None:
    """The node's stop event at ``t_ns``: the watchdog's outputs before it, then, if an arm was still
    commanded at ``t_ns``, the zero command (the measured q, q̇), as ``FeedforwardController.stop``."""
    watch = carry.watch
    before = _watchdog_zero(device, controller, carry, t_ns, counts)  # and nothing is watched after it
    if watch is None or not watch[0].any():
        return before
    until = controller.policy.fresh_until_many(watch[1], watch[2], controller.check_stamps)
    if not (watch[0] & (until >= t_ns)).any():  # every arm zeroed by the watchdog already
        return before
    counts.stop_zeros += 1
    zeros = np.zeros((1, device.n))
    zero = ReplayChunk(np.asarray([t_ns], dtype=np.int64), watch[3][None, :], watch[4][None, :], zeros, zeros.copy())
    if before is None:
        return zero
    return ReplayChunk(*(np.concatenate([a, b]) for a, b in zip(
        (before.stamp_ns, before.q, before.qd, before.effort, before.command),
        (zero.stamp_ns, zero.q, zero.qd, zero.effort, zero.command))))


def _watchdog_due_before(device: Device, controller: FeedforwardController, carry: _ArmCarry, at_ns: int,
                         counts: ReplayCounts) -> ReplayChunk | None:
    """The watchdog's outputs due before a parameter set at ``at_ns`` (the node sends them first,
    under the deadlines of then): :func:`_watchdog_outputs`; the arms stopped are taken out of
    ``carry.watch`` (the rest go on under the new deadlines), which the zero command ends."""
    watch = carry.watch
    if watch is None or not watch[0].any():
        return None
    until = controller.policy.fresh_until_many(watch[1], watch[2], controller.check_stamps)
    out = _watchdog_outputs(device, watch[0], until, int(watch[1].max()), at_ns, counts, carry.sends, *watch[3:])
    if not out.stamp_ns.size:
        return None
    stopped = watch[0] & (until < at_ns)
    carry.watch = None if stopped.sum() == watch[0].sum() else (watch[0] & ~stopped,) + watch[1:]
    return out


def _parameter_changes(raw: bytes, node_name: str) -> dict:
    """The run-time parameters a recorded ParameterEvent of ``node_name`` changed (name → value),
    and the START_PARAMETERS the node records with them at start (``trigger``, ``rate_hz``)."""
    msg = _STORE.deserialize_cdr(raw, PARAMETER_EVENT)
    if msg.node != node_name:
        return {}
    kinds = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value"}
    return {p.name: getattr(p.value, kinds[p.value.type]) for p in msg.changed_parameters
            if p.name in RUNTIME_PARAMETERS + START_PARAMETERS and p.value.type in kinds}


def _wrench_topics(device: Device, settings: ReplaySettings) -> dict[str, str]:
    """The node's ``~/<arm>/wrench`` topics → arm."""
    return {f"{settings.wrench_topic_prefix.rstrip('/')}/{arm}/wrench": arm for arm in device.arms}


def _take_wrenches(events, wrench_topics: dict[str, str], controller: FeedforwardController,
                   counts: ReplayCounts, carry: _ArmCarry) -> dict[str, list]:
    """Per arm, the accepted wrenches [(place in the chunk's log, (log time, (6,) wrench, frame))] in
    order, the carried one first (place −1); ``events``: (place, event) of the chunk's wrenches.
    Refused ones are counted as the node counts them (frame, bounds, non-finite)."""
    out: dict[str, list] = {arm: [(-1, carry.wrench[arm])] for arm in carry.wrench}
    for place, (topic, t, raw) in events:
        arm = wrench_topics[topic]
        try:
            msg = _STORE.deserialize_cdr(raw, WRENCH)
            f, m = msg.wrench.force, msg.wrench.torque
            frame = controller.set_wrench(arm, (f.x, f.y, f.z), (m.x, m.y, m.z), msg.header.frame_id, t,
                                          msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)  # its checks
        except StateError as exc:
            counts.reject(topic, f"{arm}: {exc}")
            continue
        entry = (t, np.array([f.x, f.y, f.z, m.x, m.y, m.z], float), frame)
        out.setdefault(arm, []).append((place, entry))
        carry.wrench[arm] = entry
    return out


def _add_force_feedback(effort: np.ndarray, q_all: np.ndarray, stamp: np.ndarray, order: np.ndarray, rows: np.ndarray,
                        arm: str, chain, part: slice, wrenches: list, controller: FeedforwardController,
                        carry: _ArmCarry) -> None:
    """effort[rows, part] += s · J(q)ᵀ w for the samples whose newest wrench (the last before them in
    the log, ``order``) is fresh at their time (as the node). A wrench a cycle found stale is dropped,
    as the node drops it: no later ``wrench_timeout`` revives it."""
    if not wrenches or not rows.size:
        return
    places = np.asarray([w[0] for w in wrenches], dtype=np.int64)
    newest = np.searchsorted(places, order[rows], side="right") - 1
    timeout_ns = controller.wrench_timeout_ns
    for k in np.unique(newest[newest >= 0]):
        entry = wrenches[k][1]
        t, wrench, frame = entry
        uses = newest == k
        fresh = uses & wrench_is_fresh(t, stamp[rows], timeout_ns)
        idx = rows[fresh]
        if idx.size:
            effort[idx, part] += force_feedback(chain, q_all[idx, part], wrench, frame, controller.force_feedback_scale)
        if (uses & ~fresh).any() and carry.wrench.get(arm) is entry:
            del carry.wrench[arm]  # the carried one went stale at a cycle: the node dropped it there


def _estimate_derivatives(device: Device, states: _States, valid: np.ndarray, times_all: np.ndarray,
                          controller: FeedforwardController, carry: _ArmCarry) -> tuple[np.ndarray, np.ndarray]:
    """q̇ (measured, else filtered from q) and q̈̂ at every valid sample, per arm: the node's estimator
    (:func:`derivative_estimator`) stepped by each arm's accepted states in order, held between them."""
    qd_out, qdd_out = np.zeros((valid.size, device.n)), np.zeros((valid.size, device.n))
    for a, (arm, chain) in enumerate(device.arms.items()):
        part = device.slices[arm]
        held = carry.derivatives.get(arm)
        qd_now, qdd_now = (held.qd, held.qdd) if held is not None else ([0.0] * chain.n,) * 2
        for j, row in enumerate(valid):
            if states.updated[row, a]:
                estimator = derivative_estimator(carry.derivatives, arm, chain.n, controller.gains.cutoff_hz)
                qd_now, qdd_now = estimator.update(states.q[row, part].tolist(),
                                                   states.qd[row, part].tolist() if states.has_qd[row] else None,
                                                   int(states.stamp_ns[row]), int(times_all[row]))
            qd_out[j, part], qdd_out[j, part] = qd_now, qdd_now
    return qd_out, qdd_out


def _deserialize_trajectory(raw: bytes):
    """A JointTrajectory from CDR: rosbags, or rclpy for Fast CDR's padded encoding."""
    try:
        return _STORE.deserialize_cdr(raw, TRAJECTORY)
    except Exception as rosbags_error:  # noqa: BLE001
        try:
            from rclpy.serialization import deserialize_message
            from trajectory_msgs.msg import JointTrajectory
            return deserialize_message(raw, JointTrajectory)
        except Exception:  # noqa: BLE001
            raise StateError(f"cannot decode JointTrajectory: {rosbags_error}") from None
