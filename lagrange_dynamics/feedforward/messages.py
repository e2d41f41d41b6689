"""Parse joint-state and trajectory messages into the library's lists, naming what is wrong.

Duck-typed: works on rclpy messages (the node) and on rosbags messages (replay) alike, so a
message is accepted or refused the same way live and offline. Every function raises
:class:`~lagrange_dynamics.errors.StateError`. JointState arrays are mapped by name (ros2_control
does not guarantee their order); extra joints are ignored.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.controller import FeedforwardController
from lagrange_dynamics.feedforward.trajectory import Trajectory

__all__ = ["JointIndex", "joint_state_to_lists", "stamp_to_ns", "trajectory_from_msg"]


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (any object with sec, nanosec) → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class JointIndex:
    """Where each wanted joint sits in a message's ``name`` list; rebuilt only when names change.

    Args:
        joints: the joints wanted, in the order the caller wants them (the device order).
    """

    def __init__(self, joints: Sequence[str]) -> None:
        self.joints = list(joints)
        self._names: list[str] | None = None
        self._index: list[int] = []

    def lookup(self, names: list[str]) -> list[int]:
        """Positions in ``names`` of the wanted joints; raises StateError on missing/duplicate names."""
        if names == self._names:
            return self._index
        position: dict[str, int] = {}
        for k, name in enumerate(names):
            if name in position:
                raise StateError(f"name: joint {name!r} appears twice")
            position[name] = k
        missing = [j for j in self.joints if j not in position]
        if missing:
            raise StateError(f"name: missing required joints {missing}")
        self._names, self._index = list(names), [position[j] for j in self.joints]
        return self._index


def joint_state_to_lists(msg: Any, index: JointIndex) -> tuple[list[float], list[float] | None]:
    """(q, q̇) in the index's joint order; q̇ is None when the message carries no velocities."""
    names, position, velocity = msg.name, msg.position, msg.velocity
    count = len(names)
    if len(position) != count:
        raise StateError(f"position: {len(position)} values for {count} names")
    if len(velocity) not in (0, count):
        raise StateError(f"velocity: {len(velocity)} values for {count} names")
    if len(msg.effort) not in (0, count):
        raise StateError(f"effort: {len(msg.effort)} values for {count} names")
    idx = index.lookup(names)
    q = [float(position[i]) for i in idx]
    if not all(map(math.isfinite, q)):
        bad = next(index.joints[k] for k, v in enumerate(q) if not math.isfinite(v))
        raise StateError(f"position: non-finite value for {bad}")
    if not velocity:
        return q, None
    qd = [float(velocity[i]) for i in idx]
    if not all(map(math.isfinite, qd)):
        bad = next(index.joints[k] for k, v in enumerate(qd) if not math.isfinite(v))
        raise StateError(f"velocity: non-finite value for {bad}")
    return q, qd


def trajectory_from_msg(msg: Any, controller: FeedforwardController,
                        now_ns: int) -> tuple[list[str], Trajectory]:
    """Validate a JointTrajectory and build the sampler (start: header.stamp, zero stamp = now)."""
    joints = list(msg.joint_names)
    if not joints:
        raise StateError("joint_names: empty")
    if not msg.points:
        raise StateError("points: empty")
    controller.arms_of(joints)  # unknown, duplicate or partial-arm joint names
    m = len(joints)
    first = msg.points[0]
    has_vel, has_acc = len(first.velocities) > 0, len(first.accelerations) > 0
    if has_acc and not has_vel:
        raise StateError("points[0]: accelerations without velocities")
    times, positions, velocities, accelerations = [], [], [], []
    for k, point in enumerate(msg.points):
        if len(point.positions) != m:
            raise StateError(f"points[{k}].positions: {len(point.positions)} values for {m} joint_names")
        for fieldname, values, wanted in (("velocities", point.velocities, has_vel),
                                          ("accelerations", point.accelerations, has_acc)):
            expected = m if wanted else 0
            if len(values) != expected:
                raise StateError(f"points[{k}].{fieldname}: {len(values)} values, expected {expected} "
                                 "(every point carries the same fields as points[0])")
        if len(point.effort) not in (0, m):
            raise StateError(f"points[{k}].effort: {len(point.effort)} values for {m} joint_names")
        times.append(int(point.time_from_start.sec) + int(point.time_from_start.nanosec) * 1e-9)
        positions.append(list(point.positions))
        velocities.append(list(point.velocities))
        accelerations.append(list(point.accelerations))
    start_ns = stamp_to_ns(msg.header.stamp) or now_ns
    index = {j: i for i, j in enumerate(controller.device.joint_names)}
    start_state = controller.start_state(tuple(index[j] for j in joints), now_ns)
    trajectory = Trajectory(start_ns, times, positions, velocities if has_vel else None,
                            accelerations if has_acc else None, start_state=start_state)
    return joints, trajectory
