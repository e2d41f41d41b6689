"""Replay one recorded input at a time through the node's own controller: the node's cycle by construction.

The batch engine (:mod:`.engine`) rebuilds the cycle's rules in (N, n) array form for speed. This
one calls the very :class:`~lagrange_dynamics.feedforward.FeedforwardController` methods the node
calls (``ros/node.py``), at the node times the recording holds, in the node's order:

- a watchdog send (``~/watchdog_sends``) at t: ``watchdog_due(t)``; one call gives every output due
  then, and the node recorded a send for each (the next ones at t are its own, not new calls);
- a joint state at t: ``watchdog_due(t)`` first (what the callback catches up), then the node's
  decoding (:func:`~lagrange_dynamics.feedforward.messages.joint_state_to_lists`) and
  ``set_measured``; with ``trigger: joint_states`` its cycle at t;
- a cycle tick (``~/cycle_ticks``, recorded by a node with ``trigger: timer`` after each timer
  cycle) at t: the cycle at t; the wrenches that cycle took are recorded before it, at t;
- a wrench at t: ``set_wrench`` (the cycle at t took it);
- a trajectory at t: ``take_trajectory`` at t (when the node activated or refused it);
- a parameter set at t: ``watchdog_due(t)``, then ``set_parameters`` (all or nothing);
- a stop event at t: ``stop(t)``; a failed cycle's (:data:`FAILED_CYCLE`) replaces the cycle of
  the state or tick at t (the node sent that zero instead of the cycle's command). What the failed
  cycle did before it raised (a wrench it found stale and dropped) is not known, so not replayed.

It is the only way to replay a timer-triggered recording (the batch engine computes one cycle per
joint state) and, for a ``joint_states`` recording, a check on the batch engine
(``lagrange-replay --stepped``; the property test asserts both equal the node's outputs). Cost,
measured on two demo recordings (2-core machine under load, 2026-12-22): 115-127 µs a state in
feedforward mode (the batch engine 24-42 µs), 175 µs in compensation mode (the batch engine
250-276 µs: its estimator is stepped per state too). Memory holds one chunk of outputs. Times in ns.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Iterator

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ReplayError, StateError
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.messages import JointIndex, joint_state_to_lists, take_trajectory
from lagrange_dynamics.recording.names import CYCLE_TICKS, CYCLE_TICKS_TYPE, FAILED_CYCLE, WATCHDOG_SENDS, \
    WATCHDOG_SENDS_TYPE

__all__ = ["replay_stepped"]

_STORE = get_typestore(Stores.ROS2_JAZZY)


class _Rows:
    """Outputs gathered into ReplayChunks of ``chunk`` rows."""

    def __init__(self, n: int, chunk: int) -> None:
        self.n, self.chunk = n, chunk
        self.stamps: list[int] = []
        self.values: tuple[list, list, list, list] = ([], [], [], [])

    def add(self, out) -> None:
        self.stamps.append(out.stamp_ns)
        for column, value in zip(self.values, (out.q, out.qd, out.effort, out.command)):
            column.append(value)

    def full(self) -> bool:
        return len(self.stamps) >= self.chunk

    def take(self):
        from lagrange_dynamics.replay.engine import ReplayChunk
        arrays = [np.asarray(column, dtype=float).reshape(-1, self.n) for column in self.values]
        chunk = ReplayChunk(np.asarray(self.stamps, dtype=np.int64), *arrays)
        self.stamps, self.values = [], ([], [], [], [])
        return chunk


def _state_message(raw: bytes):
    """A recorded JointState as the node's decoding reads it (lists, as rclpy gives them) and its stamp [ns]."""
    msg = _STORE.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
    plain = SimpleNamespace(name=list(msg.name), position=msg.position.tolist(), velocity=msg.velocity.tolist(),
                            effort=msg.effort.tolist())
    return plain, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def replay_stepped(source: BagSource, device: Device, settings, counts, topics: dict[str, str],
                   controller: FeedforwardController, trigger: str) -> Iterator:
    """Yield the node's outputs for the recording, in ReplayChunks of ``settings.chunk`` rows.

    Args:
        source: the open recording. device: the model. settings, counts: the engine's
            ReplaySettings and ReplayCounts. topics: role → topic of the recording's inputs (``states``,
            ``trajectories``, ``parameters``, ``stops``, ``sends``, ``ticks``; each may be absent) plus
            ``wrench:<arm>`` per arm. controller: the controller at the run's start (the engine made it
            from the settings). trigger: the run's (``joint_states`` or ``timer``).

    Raises:
        ReplayError: a timer recording without cycle ticks (made before they were recorded).
    """
    from lagrange_dynamics.replay.engine import _deserialize_trajectory, _parameter_changes
    if trigger == "timer" and "ticks" not in topics:
        raise ReplayError(f"{source.path}: recorded with trigger 'timer' but holds no {CYCLE_TICKS} (the times of the "
                          "node's timer cycles, recorded since lagrange_dynamics 0.31): replay cannot know which "
                          "state each cycle took")
    index = JointIndex.of_device(device)
    wrench_arms = {topic: role.split(":", 1)[1] for role, topic in topics.items() if role.startswith("wrench:")}
    by_topic = {topic: role for role, topic in topics.items()}
    rows = _Rows(device.n, settings.chunk)
    failed_at: int | None = None  # a failed cycle's stop event: its state's (or tick's) cycle is that zero
    send_time, sends_owed = None, 0

    def emit(out) -> Iterator:
        if out is None:
            return
        rows.add(out)
        if rows.full():
            yield rows.take()

    def watchdog(t: int) -> Iterator:
        for out in controller.watchdog_due(t):
            counts.watchdog_zeros += bool(out.zero)
            counts.watchdog_arm_stops += not out.zero
            yield from emit(out)

    def cycle_or_failure(t: int) -> Iterator:
        nonlocal failed_at
        if failed_at == t:
            failed_at = None
            out = controller.stop(t, FAILED_CYCLE)
            counts.stop_zeros += out is not None
            yield from emit(out)
        else:
            yield from emit(controller.cycle(t))

    for topic, t, raw in source.messages(list(by_topic) + list(wrench_arms)):
        if failed_at is not None and t > failed_at:  # its state or tick was not recorded: the zero alone
            at, failed_at = failed_at, None
            out = controller.stop(at, FAILED_CYCLE)
            counts.stop_zeros += out is not None
            yield from emit(out)
        if topic in wrench_arms:
            arm = wrench_arms[topic]
            msg = _STORE.deserialize_cdr(raw, "geometry_msgs/msg/WrenchStamped")
            f, m = msg.wrench.force, msg.wrench.torque
            try:
                controller.set_wrench(arm, (f.x, f.y, f.z), (m.x, m.y, m.z), msg.header.frame_id, t,
                                      msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
            except StateError as exc:
                counts.reject(topic, f"{arm}: {exc}")
            continue
        role = by_topic[topic]
        if role == "sends":
            if sends_owed and t == send_time:  # recorded by the call that already sent it
                sends_owed -= 1
                continue
            outs = controller.watchdog_due(t)
            send_time, sends_owed = t, max(len(outs) - 1, 0)
            for out in outs:
                counts.watchdog_zeros += bool(out.zero)
                counts.watchdog_arm_stops += not out.zero
                yield from emit(out)
        elif role == "states":
            msg, stamp = _state_message(raw)
            try:
                arms, q, qd = joint_state_to_lists(msg, index)
            except StateError as exc:
                counts.reject(topic, str(exc))
                continue
            yield from watchdog(t)
            try:
                controller.set_measured(q, qd, t, stamp, arms)
            except StateError as exc:
                counts.reject(topic, str(exc))
                continue
            counts.states += 1
            if trigger == "joint_states":
                yield from cycle_or_failure(t)
        elif role == "ticks":
            yield from cycle_or_failure(t)
        elif role == "trajectories":
            try:
                take_trajectory(_deserialize_trajectory(raw), controller, t, settings.max_trajectory_points)
                counts.trajectories += 1
            except StateError as exc:
                counts.reject(topic, str(exc))
        elif role == "parameters":
            changes = _parameter_changes(raw, settings.node_name)
            changes.pop("trigger", None)
            changes.pop("rate_hz", None)
            if changes:
                yield from watchdog(t)
                try:
                    controller.set_parameters(changes)
                except ValueError as exc:
                    counts.reject(topic, str(exc))
                else:
                    counts.parameter_changes += 1
        elif role == "stops":
            reason = _STORE.deserialize_cdr(raw, "std_msgs/msg/String").data
            if reason.startswith(FAILED_CYCLE):  # (what the watchdog owed before it: its recorded sends, taken
                failed_at = t                      # already; a timer cycle catches nothing up: review of issue 27)
                continue
            out = controller.stop(t, reason)
            counts.stop_zeros += out is not None
            yield from emit(out)
    if failed_at is not None:
        out = controller.stop(failed_at, FAILED_CYCLE)
        counts.stop_zeros += out is not None
        yield from emit(out)
    if rows.stamps:
        yield rows.take()


def stepped_topics(source: BagSource, device: Device, settings) -> dict[str, str]:
    """role → topic of the inputs :func:`replay_stepped` takes, those the recording holds (types checked)."""
    node = settings.node_name.rstrip("/")
    wanted = {"states": (settings.joint_states_topic, "sensor_msgs/msg/JointState"),
              "trajectories": (settings.trajectory_topic, "trajectory_msgs/msg/JointTrajectory"),
              "parameters": ("/parameter_events", "rcl_interfaces/msg/ParameterEvent"),
              "stops": (f"{node}/stop_events", "std_msgs/msg/String"),
              "sends": (f"{node}/{WATCHDOG_SENDS}", WATCHDOG_SENDS_TYPE),
              "ticks": (f"{node}/{CYCLE_TICKS}", CYCLE_TICKS_TYPE)}
    wanted.update({f"wrench:{arm}": (f"{settings.wrench_topic_prefix.rstrip('/')}/{arm}/wrench",
                                     "geometry_msgs/msg/WrenchStamped") for arm in device.arms})
    if not settings.apply_parameter_changes:
        del wanted["parameters"]
    out = {}
    for role, (topic, msgtype) in wanted.items():
        if topic in source.topics:
            source.require(topic, msgtype)
            out[role] = topic
    return out
