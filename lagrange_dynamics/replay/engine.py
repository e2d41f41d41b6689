"""Replay: the node's torques for every recorded joint state, batched, chunk by chunk.

For each JointState in the bag (as the node with ``trigger: joint_states`` computes one cycle per
message) the node time is the message's log time, which is the time the node itself used when it
recorded the bag. Trajectories become setpoints through the same
:class:`~lagrange_dynamics.feedforward.FeedforwardController` bookkeeping (arms, start states,
timeouts) and the same message validation as in the node; then every arm's torques are computed
for the whole chunk in one call of the same dynamics (setpoint: P = M(q_d) q̈_d + U(q_d, q̇_d);
measured: P = M(q) q̈_d + U(q, q̇); no fresh setpoint: U(q, 0)). Memory holds one chunk.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import numpy as np
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ReplayError, StateError
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.messages import trajectory_from_msg
from lagrange_dynamics.replay.bag import BagSource
from lagrange_dynamics.replay.joint_state_codec import decode_joint_states

__all__ = ["ReplayChunk", "ReplayCounts", "ReplaySettings", "replay_chunks"]

_STORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = "sensor_msgs/msg/JointState"
TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"


@dataclass(frozen=True)
class ReplaySettings:
    """What to replay and how (the node's meanings).

    Attributes:
        state_source: ``setpoint`` or ``measured``. setpoint_timeout: [s].
        joint_states_topic, trajectory_topic: topics in the bag (the trajectory topic may be absent).
        chunk: joint states per batch.
    """

    state_source: str = "setpoint"
    setpoint_timeout: float = 0.1
    joint_states_topic: str = "/joint_states"
    trajectory_topic: str = "/feedforward/joint_trajectory"
    chunk: int = 50_000


@dataclass
class ReplayChunk:
    """One batch of results, device joint order: stamp_ns (N,) node times; q, qd, effort (N, n)."""

    stamp_ns: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray


@dataclass
class ReplayCounts:
    """What replay met: per topic, messages used and rejected (with the first reasons)."""

    states: int = 0
    trajectories: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    reasons: list[str] = field(default_factory=list)

    def reject(self, topic: str, reason: str) -> None:
        self.rejected[topic] = self.rejected.get(topic, 0) + 1
        text = f"{topic}: {reason}"
        if len(self.reasons) < 5 and text not in self.reasons:
            self.reasons.append(text)


def _state_rows(device: Device, raws: list[bytes], topic: str, counts: ReplayCounts):
    """Decode and validate a batch of JointStates like the node: rows of (q, qd or None), or None if rejected."""
    decoded = decode_joint_states(raws)
    joints = list(device.joint_names)
    index_cache: dict[tuple[str, ...], list[int] | str] = {}
    rows: list[tuple[np.ndarray, np.ndarray | None] | None] = []
    for k in range(len(raws)):
        if decoded.errors[k] is not None:
            counts.reject(topic, decoded.errors[k])
            rows.append(None)
            continue
        names = decoded.names[k]
        index = index_cache.get(names)
        if index is None:
            position = {name: i for i, name in enumerate(names)}
            missing = [j for j in joints if j not in position]
            index = (f"name: missing required joints {missing} (the message names {list(names)})" if missing else
                     "name: duplicate joint names" if len(position) != len(names) else [position[j] for j in joints])
            index_cache[names] = index
        pos, vel, eff = decoded.position[k], decoded.velocity[k], decoded.effort[k]
        reason = None
        if isinstance(index, str):
            reason = index
        elif len(pos) != len(names):
            reason = f"position: {len(pos)} values for {len(names)} names"
        elif len(vel) not in (0, len(names)):
            reason = f"velocity: {len(vel)} values for {len(names)} names"
        elif len(eff) not in (0, len(names)):
            reason = f"effort: {len(eff)} values for {len(names)} names"
        if reason is None:
            q = pos[index]
            qd = vel[index] if len(vel) else None
            if not np.isfinite(q).all() or (qd is not None and not np.isfinite(qd).all()):
                reason = "non-finite position or velocity"
        if reason is not None:
            counts.reject(topic, reason)
            rows.append(None)
            continue
        rows.append((q, qd))
    return rows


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
    controller = FeedforwardController(device, state_source=settings.state_source,
                                       setpoint_timeout=settings.setpoint_timeout, state_timeout=1e9)
    events: list[tuple[str, int, bytes]] = []
    pending_states = 0
    for event in source.messages(topics):
        events.append(event)
        if event[0] == settings.joint_states_topic:
            pending_states += 1
            if pending_states >= settings.chunk:
                yield from _compute(events, device, controller, settings, counts)
                events, pending_states = [], 0
    if events:
        yield from _compute(events, device, controller, settings, counts)
    if counts.states == 0:
        why = "; ".join(counts.reasons) or "the topic has no messages"
        raise ReplayError(f"{source.path}: none of the joint states could be used: {why}")


def _compute(events, device: Device, controller: FeedforwardController, settings: ReplaySettings,
             counts: ReplayCounts) -> Iterator[ReplayChunk]:
    state_events = [(t, raw) for topic, t, raw in events if topic == settings.joint_states_topic]
    rows = iter(_state_rows(device, [raw for _, raw in state_events], settings.joint_states_topic, counts))
    n = device.n
    times, q_rows, qd_rows, has_qd = [], [], [], []
    active_rows: dict[str, list] = {name: [] for name in device.arms}
    for topic, t, raw in events:
        if topic == settings.joint_states_topic:
            row = next(rows)
            if row is None:
                continue
            q, qd = row
            controller.set_measured(q.tolist(), None if qd is None else qd.tolist(), t)
            times.append(t)
            q_rows.append(q)
            qd_rows.append(qd if qd is not None else np.zeros(n))
            has_qd.append(qd is not None)
            for name in device.arms:
                active_rows[name].append(controller.setpoint_for(name, t))
        else:
            try:
                msg = _deserialize_trajectory(raw)
                joints, trajectory = trajectory_from_msg(msg, controller, t)
                controller.activate(joints, trajectory, t)
                counts.trajectories += 1
            except StateError as exc:
                counts.reject(topic, str(exc))
    if not times:
        return
    counts.states += len(times)
    stamp = np.asarray(times, dtype=np.int64)
    q_all, qd_all = np.vstack(q_rows), np.vstack(qd_rows)
    measured_velocity = np.asarray(has_qd)
    q_used, qd_used, effort = q_all.copy(), np.where(measured_velocity[:, None], qd_all, 0.0), np.empty_like(q_all)
    for name, chain in device.arms.items():
        part = device.slices[name]
        actives = active_rows[name]
        groups: dict[int, list[int]] = {}
        for k, active in enumerate(actives):
            groups.setdefault(-1 if active is None else id(active), []).append(k)
        for key, members in groups.items():
            idx = np.asarray(members)
            if key == -1:
                effort[idx, part] = chain.gravity_forces(q_all[idx, part])
                continue
            active = actives[members[0]]
            sq, sqd, sqdd = active.trajectory.sample_many(stamp[idx])
            pick = active.picks[name]
            q_d, qd_d, qdd_d = sq[:, pick], sqd[:, pick], sqdd[:, pick]
            if settings.state_source == "measured":
                vel = np.where(measured_velocity[idx, None], qd_all[idx, part], qd_d)
                effort[idx, part] = chain.inverse_dynamics(q_all[idx, part], vel, qdd_d)
                qd_used[idx, part] = vel
            else:
                effort[idx, part] = chain.inverse_dynamics(q_d, qd_d, qdd_d)
                q_used[idx, part], qd_used[idx, part] = q_d, qd_d
    yield ReplayChunk(stamp, q_used, qd_used, effort)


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
