"""Torques from a topic other than the JointStates' effort: ``lagrange-identify --effort-topic``.

Many recordings carry the torques only as the commands a controller sent: ros2_control's
``effort_controllers/JointGroupEffortController`` takes ``std_msgs/msg/Float64MultiArray`` on
``<controller>/commands`` (the values in the order of its ``joints`` parameter, which the bag does
not record), and a driver may publish measured torques as a second ``sensor_msgs/msg/JointState``.
Either is read here as one stream of (log time, torque per joint).

Matching a state to a torque: the effort interface holds a command until the next one, so each
state takes the latest torque logged at or before its own log time (both log times are the
recorder's receive clock; the states' header stamps may be another clock, such as Gazebo's sim
time, and are kept for differentiating q). A state with no torque before it, or whose latest
torque is older than ``hold`` (default: 3 median intervals of the torque stream: the controller
stopped), is dropped and counted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lagrange_dynamics.errors import LagrangeError

__all__ = ["EFFORT_TYPES", "EffortStream", "held_efforts", "read_efforts"]

FLOAT_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"
EFFORT_TYPES = (FLOAT_ARRAY, JOINT_STATE)


@dataclass
class EffortStream:
    """Torques of one topic: ``t`` (M,) log times [s], increasing; ``effort`` (M, n) [N m | N] in the
    order of ``names``; ``non_finite``: messages dropped for a NaN or inf; ``topic`` where from."""

    topic: str
    names: tuple[str, ...]
    t: np.ndarray
    effort: np.ndarray
    non_finite: int = 0


def read_efforts(source, topic: str, names: Sequence[str], value_order: Sequence[str]) -> EffortStream:
    """The torques of ``names`` on ``topic`` of ``source`` (a :class:`~lagrange_dynamics.codecs.bag.BagSource`).

    Args:
        names: the joints wanted, in the order of the returned columns.
        value_order: for a Float64MultiArray, the joint each value belongs to (``--effort-joints``;
            the bag does not say). Ignored for a JointState, whose messages name their joints.

    Raises:
        LagrangeError: no such topic, a type that carries no torques, a message with the wrong
            number of values (named by its index and log time), or nothing left.
    """
    info = source.topics.get(topic)
    if info is None:
        listed = ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(source.topics.items()))
        raise LagrangeError(f"{source.path}: --effort-topic {topic}: no such topic (the bag has: {listed})")
    if info.msgtype not in EFFORT_TYPES:
        raise LagrangeError(f"{source.path}: --effort-topic {topic} is {info.msgtype}: torques are read from "
                            f"{' or '.join(EFFORT_TYPES)}")
    names = tuple(names)
    if info.msgtype == JOINT_STATE:
        from lagrange_dynamics.identification.joint_samples import arm_samples, read_joint_states
        samples = arm_samples(read_joint_states(source, topic), names)
        if samples.t.size == 0:
            raise LagrangeError(f"{source.path}: --effort-topic {topic}: no message names all of {list(names)} "
                                "with efforts")
        order = np.argsort(samples.log_t, kind="stable")
        return EffortStream(topic, names, samples.log_t[order], samples.effort[order], samples.non_finite)
    missing = [name for name in names if name not in value_order]
    if missing:
        raise LagrangeError(f"--effort-joints: {missing} not among {list(value_order)} (the joint of each value "
                            f"of {topic}, in order)")
    columns = [list(value_order).index(name) for name in names]
    times, rows = [], []
    for k, (_, log_ns, raw) in enumerate(source.messages([topic])):
        data = np.asarray(source.deserialize(raw, FLOAT_ARRAY).data, float)
        if data.size != len(value_order):
            raise LagrangeError(f"{source.path}: {topic} message {k} (log time {log_ns * 1e-9:.6f} s): {data.size} "
                                f"values for the {len(value_order)} joints of --effort-joints {list(value_order)}")
        times.append(log_ns)
        rows.append(data[columns])
    if not rows:
        raise LagrangeError(f"{source.path}: --effort-topic {topic}: no messages")
    t, effort = np.asarray(times, np.int64) * 1e-9, np.asarray(rows)
    finite = np.isfinite(effort).all(axis=1)
    return EffortStream(topic, names, t[finite], effort[finite], int((~finite).sum()))


def held_efforts(stream: EffortStream, log_t: np.ndarray, hold: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """Each state's torque: the latest of ``stream`` at or before its log time (module docstring).

    Args:
        log_t: (N,) the states' log times [s]. hold: the oldest torque a state may take [s]; None:
            3 median intervals of the stream.

    Returns:
        effort (N, n) (rows of dropped states are NaN), keep (N,) bool, and the hold used [s].
    """
    if stream.t.size == 0:
        raise LagrangeError(f"--effort-topic {stream.topic}: no finite torques")
    if hold is None:
        hold = 3.0 * float(np.median(np.diff(stream.t))) if stream.t.size > 1 else 0.0
    index = np.searchsorted(stream.t, log_t, side="right") - 1
    keep = (index >= 0) & (log_t - stream.t[np.maximum(index, 0)] <= hold)
    effort = np.full((log_t.size, len(stream.names)), np.nan)
    effort[keep] = stream.effort[index[keep]]
    return effort, keep, hold
