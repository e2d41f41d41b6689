"""Parse joint-state and trajectory messages into the library's lists, naming what is wrong.

Duck-typed: works on rclpy messages (the node) and on rosbags messages (replay) alike, so a
message is accepted or refused the same way live and offline. Every function raises
:class:`~lagrange_dynamics.errors.StateError`. JointState arrays are mapped by name (ros2_control
does not guarantee their order); extra joints are ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.controller import FeedforwardController
from lagrange_dynamics.feedforward.policy import CyclePolicy
from lagrange_dynamics.feedforward.setpoints import SetpointStore
from lagrange_dynamics.feedforward.trajectory import Trajectory, TrajectoryPoints

__all__ = ["JointIndex", "LEAD_LABEL", "PreparedTrajectory", "TrajectoryFields", "TrajectoryIntake",
           "activate_trajectory", "apply_intake", "check_layout", "check_lead_segment", "check_point_segments",
           "check_points", "joint_state_to_lists", "non_finite_reason", "prepare_trajectory", "stamp_to_ns",
           "take_fields", "take_trajectory", "trajectory_fields", "trajectory_intake"]


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time (any object with sec, nanosec) → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class JointIndex:
    """Where each wanted joint sits in a message's ``name`` list; rebuilt only when names change.

    A message may carry some arms only (a joint_state_broadcaster per arm): the arms all of whose
    joints it names are taken, the others are left as they were.

    Args:
        joints: the joints wanted, in the order the caller wants them (the device order).
        arms: ``{arm: its joints}`` (each a run of ``joints``); None: one group, every joint required.
    """

    def __init__(self, joints: Sequence[str], arms: dict[str, Sequence[str]] | None = None) -> None:
        self.joints = list(joints)
        self.arms = {name: list(names) for name, names in (arms or {"all": self.joints}).items()}
        self._position = {j: k for k, j in enumerate(self.joints)}
        self._names: list[str] | None = None
        self._found: tuple[tuple[str, ...], list[int], list[int]] = ((), [], [])

    @classmethod
    def of_device(cls, device: Any) -> "JointIndex":
        """The device's joints, one group per arm: what the node and replay read JointStates by."""
        return cls(list(device.joint_names), {name: chain.joint_names for name, chain in device.arms.items()})

    def lookup(self, names: list[str]) -> tuple[tuple[str, ...], list[int], list[int]]:
        """(arms the message covers, their joints' positions in ``joints``, and in ``names``).

        Raises:
            StateError: a name twice, or no arm covered whole (naming the missing joints).
        """
        if names == self._names:
            return self._found
        position: dict[str, int] = {}
        for k, name in enumerate(names):
            if name in position:
                raise StateError(f"name: joint {name!r} appears twice")
            position[name] = k
        covered = tuple(arm for arm, joints in self.arms.items() if all(j in position for j in joints))
        if not covered:
            partial = [j for joints in self.arms.values() if any(j in position for j in joints)
                       for j in joints if j not in position]
            missing = partial or [j for joints in self.arms.values() for j in joints]
            raise StateError(f"name: missing required joints {missing} (the message names {list(names)}"
                             + ("; a message covers whole arms)" if len(self.arms) > 1 else ")"))
        joints = [j for arm in covered for j in self.arms[arm]]
        self._names = list(names)
        self._found = (covered, [self._position[j] for j in joints], [position[j] for j in joints])
        return self._found


def check_layout(index: JointIndex, names: Sequence[str], positions: int, velocities: int,
                 efforts: int) -> tuple[tuple[str, ...], list[int], list[int]]:
    """A JointState's layout, the node's and replay's one check: ``names`` and how many position,
    velocity and effort values it carries. Returns :meth:`JointIndex.lookup` of the names.

    Raises:
        StateError: the first fault, named (a count that does not match the names, a name twice,
            no arm covered whole).
    """
    count = len(names)
    if positions != count:
        raise StateError(f"position: {positions} values for {count} names")
    if velocities not in (0, count):
        raise StateError(f"velocity: {velocities} values for {count} names")
    if efforts not in (0, count):
        raise StateError(f"effort: {efforts} values for {count} names")
    return index.lookup(list(names))


def non_finite_reason(field: str, values: Sequence[float], joints: Sequence[str]) -> str | None:
    """``"<field>: non-finite value for <joint>"`` for the first non-finite value, None if all are finite."""
    for value, joint in zip(values, joints):
        if not math.isfinite(value):
            return f"{field}: non-finite value for {joint}"
    return None


def joint_state_to_lists(msg: Any, index: JointIndex
                         ) -> tuple[tuple[str, ...], list[float], list[float] | None]:
    """(arms covered, q, q̇) with q, q̇ in the index's joint order — only the covered arms' entries
    are set, the others are 0.0; q̇ is None when the message carries no velocities."""
    names, position, velocity = msg.name, msg.position, msg.velocity
    arms, targets, sources = check_layout(index, names, len(position), len(velocity), len(msg.effort))
    full = len(targets) == len(index.joints)
    q = [float(position[i]) for i in sources]
    if not all(map(math.isfinite, q)):
        raise StateError(non_finite_reason("position", q, [index.joints[t] for t in targets]))
    if not full:
        q = _scatter(q, targets, len(index.joints))
    if not velocity:
        return arms, q, None
    qd = [float(velocity[i]) for i in sources]
    if not all(map(math.isfinite, qd)):
        raise StateError(non_finite_reason("velocity", qd, [index.joints[t] for t in targets]))
    return arms, q, (qd if full else _scatter(qd, targets, len(index.joints)))


def _scatter(values: list[float], targets: list[int], n: int) -> list[float]:
    out = [0.0] * n
    for k, v in zip(targets, values):
        out[k] = v
    return out


@dataclass
class TrajectoryFields:
    """A JointTrajectory as arrays: stamp_ns; joint_names (m,); times (K,) [s]; positions (K, m);
    velocities, accelerations, effort (K, m) or (K, 0) where the points carry none; size: the bytes
    the message used (without trailing bytes: what rosbags reads), 0 when not from bytes."""

    stamp_ns: int
    joint_names: list[str]
    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray
    size: int = 0

    @property
    def count(self) -> int:
        return int(self.times.shape[0])


@dataclass
class TrajectoryIntake:
    """A validated trajectory message: the joints and arms it covers, and its sampler (None: an
    empty trajectory, which stops those arms: hold the measured position)."""

    joints: list[str]
    arms: tuple[str, ...]
    trajectory: Trajectory | None


def trajectory_fields(msg: Any, max_points: int | None = None) -> TrajectoryFields:
    """A JointTrajectory message (rclpy or rosbags) as arrays, checking every point's sizes."""
    joints = list(msg.joint_names)
    points = msg.points
    if max_points is not None and len(points) > max_points:
        raise StateError(f"points: {len(points)} points, more than max_trajectory_points ({max_points})")
    m = len(joints)
    widths = [m, 0, 0, 0]
    if points:
        widths = [m, len(points[0].velocities), len(points[0].accelerations), len(points[0].effort)]
    rows: list[list] = [[], [], [], []]
    times = []
    for k, point in enumerate(points):
        if len(point.positions) != m:
            raise StateError(f"points[{k}].positions: {len(point.positions)} values for {m} joint_names")
        for f, (fieldname, values) in enumerate((("velocities", point.velocities),
                                                  ("accelerations", point.accelerations)), start=1):
            if len(values) != widths[f]:
                raise StateError(f"points[{k}].{fieldname}: {len(values)} values, expected {widths[f]} "
                                 "(every point carries the same fields as points[0])")
        if len(point.effort) not in (0, m):
            raise StateError(f"points[{k}].effort: {len(point.effort)} values for {m} joint_names")
        times.append(int(point.time_from_start.sec) + int(point.time_from_start.nanosec) * 1e-9)
        rows[0].append(list(point.positions))
        rows[1].append(list(point.velocities))
        rows[2].append(list(point.accelerations))
        rows[3].append(list(point.effort) if len(point.effort) == widths[3] else [0.0] * widths[3])
    count = len(points)
    arrays = [np.asarray(r, float).reshape(count, widths[f]) for f, r in enumerate(rows)]
    return TrajectoryFields(stamp_to_ns(msg.header.stamp), joints, np.asarray(times, float), *arrays)


def check_points(fields: TrajectoryFields) -> tuple[bool, bool]:
    """The point rules every trajectory meets: accelerations only with velocities, finite values,
    times ≥ 0 and strictly increasing. Returns (has velocities, has accelerations).

    Raises:
        StateError: naming the point and field.
    """
    has_vel, has_acc = fields.velocities.shape[1] > 0, fields.accelerations.shape[1] > 0
    if has_acc and not has_vel:
        raise StateError("points[0]: accelerations without velocities")
    for name, arr in (("time_from_start", fields.times), ("positions", fields.positions),
                      ("velocities", fields.velocities), ("accelerations", fields.accelerations)):
        if not np.isfinite(arr).all():
            bad = int(np.argmax(~np.isfinite(arr).reshape(arr.shape[0], -1).all(axis=1)))
            raise StateError(f"points[{bad}].{name}: non-finite value")
    if fields.count and fields.times[0] < 0.0:
        raise StateError(f"points[0].time_from_start: negative ({fields.times[0]} s)")
    late = np.nonzero(np.diff(fields.times) <= 0.0)[0]
    if late.size:
        k = int(late[0]) + 1
        raise StateError(f"points[{k}].time_from_start: {fields.times[k]:.9g} s is not after points[{k - 1}] "
                         f"({fields.times[k - 1]:.9g} s)")
    return has_vel, has_acc


@dataclass
class PreparedTrajectory:
    """A trajectory message validated on its own (no time, no state yet): its joints and arms, the
    joint indices, and its points with their segment polynomials (None: an empty trajectory).
    :func:`activate_trajectory` turns it into a :class:`TrajectoryIntake` at the moment it is taken."""

    joints: list[str]
    arms: tuple[str, ...]
    indices: list[int]
    stamp_ns: int
    points: TrajectoryPoints | None


def prepare_trajectory(fields: TrajectoryFields, store: SetpointStore,
                       policy: CyclePolicy | None = None) -> PreparedTrajectory:
    """Every rule of :func:`trajectory_intake` that needs neither the time nor the measured state,
    and the costly part (the segment polynomials): the node runs this off the cycle.

    Raises:
        StateError: naming the field, point and joint.
    """
    joints = list(fields.joint_names)
    if fields.count == 0:
        return PreparedTrajectory(joints, store.arms_of_joint_names(joints), [], fields.stamp_ns, None)
    if not joints:
        raise StateError("joint_names: empty")
    arms = store.arms_of(joints)  # unknown, duplicate or partial-arm joint names
    has_vel, has_acc = check_points(fields)
    indices = store.indices(joints)
    if policy is not None:
        policy.check_setpoints(indices, fields.positions, fields.velocities if has_vel else None,
                               fields.accelerations if has_acc else None)
    points = TrajectoryPoints(fields.times, fields.positions, fields.velocities if has_vel else None,
                              fields.accelerations if has_acc else None)
    if policy is not None:
        check_point_segments(points, indices, policy)
    return PreparedTrajectory(joints, arms, indices, fields.stamp_ns, points)


def check_point_segments(points: TrajectoryPoints, indices: Sequence[int], policy: CyclePolicy) -> None:
    """The segments between a trajectory's points, whole, against the model's limits widened by
    ``limit_margin`` (:meth:`CyclePolicy.check_segments`): the feedforward node and replay at take,
    and the trajectory feedforward node (which knows no start state). Raises SetpointLimitError."""
    policy.check_segments(indices, points.coefficients, np.diff(points.times), points.times[:-1])


LEAD_LABEL = "segments[lead] (the start state → points[0])"


def check_lead_segment(trajectory: Trajectory, indices: Sequence[int], policy: CyclePolicy) -> None:
    """The segment from the start state (the current setpoint, else the measured state) to point 0,
    where the trajectory has one, against the same limits. Raises SetpointLimitError naming 'lead'."""
    lead = trajectory.lead_segment
    if lead is not None:
        policy.check_segments(indices, lead[0][None], [lead[1]], [0.0], labels=[LEAD_LABEL])


def activate_trajectory(prepared: PreparedTrajectory, store: SetpointStore, now_ns: int,
                        measured: tuple[list[float], list[float] | None] | None = None,
                        policy: CyclePolicy | None = None) -> TrajectoryIntake:
    """The rules of :func:`trajectory_intake` that need the time and the state: the start (stamp, zero
    = ``now_ns``), the refusal of a trajectory that ended before ``now_ns``, the start state (the
    current setpoint, else ``measured``) and, with ``policy``, the segment from it to point 0 inside
    the limits (:func:`check_lead_segment`). No point-sized work (a few hundred µs on a loaded 2-core
    machine, doc/safety.md rule 3): the node runs it where the cycle waits.

    Raises:
        StateError: the trajectory ended in the past (naming its stamp); SetpointLimitError: the
            lead segment leaves the limits (naming 'lead', the joint, the value and the limit).
    """
    points = prepared.points
    if points is None:
        return TrajectoryIntake(prepared.joints, prepared.arms, None)
    start_ns = prepared.stamp_ns or now_ns
    end_ns = start_ns + int(round(float(points.times[-1]) * 1e9))
    if prepared.stamp_ns and end_ns < now_ns:
        raise StateError(f"header.stamp: {prepared.stamp_ns * 1e-9:.9f} s + last time_from_start "
                         f"{float(points.times[-1]):.9g} s ends {(now_ns - end_ns) * 1e-9:.3f} s in the past "
                         "(as joint_trajectory_controller, a trajectory that ends in the past is refused)")
    start_state = store.start_state(prepared.indices, now_ns, measured)
    trajectory = Trajectory.from_points(start_ns, points, start_state)
    if policy is not None:
        check_lead_segment(trajectory, prepared.indices, policy)
    return TrajectoryIntake(prepared.joints, prepared.arms, trajectory)


def trajectory_intake(fields: TrajectoryFields, store: SetpointStore, now_ns: int, policy: CyclePolicy | None = None,
                      measured: tuple[list[float], list[float] | None] | None = None) -> TrajectoryIntake:
    """Validate a trajectory as joint_trajectory_controller would and build its sampler, taken at ``now_ns``.

    Start: ``header.stamp``, zero = now. Rules: whole arms; every point the fields of points[0];
    accelerations only with velocities; increasing times; finite values inside the model's
    limits, and every segment the sampler interpolates between them, the lead one from the start
    state included (``policy``, where given); no points = stop those arms (no joint names = every arm); a
    trajectory with a non-zero stamp that ends before now is refused, naming the stamp. A first
    point later than 0 is reached from the current setpoint, else from ``measured`` (q, q̇).
    :func:`prepare_trajectory` then :func:`activate_trajectory`, in one step.

    Raises:
        StateError: naming the field, point and joint.
    """
    return activate_trajectory(prepare_trajectory(fields, store, policy), store, now_ns, measured, policy)


def apply_intake(intake: TrajectoryIntake, store: SetpointStore, q_measured: list[float] | None, now_ns: int) -> None:
    """Make a validated trajectory the setpoint of its arms (or hold them at ``q_measured``, for an empty one)."""
    if intake.trajectory is None:
        store.hold(intake.arms, q_measured, now_ns)
    else:
        store.activate(intake.joints, intake.trajectory, now_ns)


def take_trajectory(msg: Any, controller: FeedforwardController, now_ns: int,
                    max_points: int | None = None) -> TrajectoryIntake:
    """Validate a JointTrajectory message (rclpy or rosbags) against the controller's model, limits
    and setpoints, and make it the setpoint of its arms (see :func:`trajectory_intake`)."""
    return take_fields(trajectory_fields(msg, max_points), controller, now_ns)


def take_fields(fields: TrajectoryFields, controller: FeedforwardController, now_ns: int) -> TrajectoryIntake:
    """:func:`take_trajectory` for a trajectory already read into arrays."""
    measured = controller.measured
    intake = trajectory_intake(fields, controller.setpoints, now_ns, controller.policy, measured)
    apply_intake(intake, controller.setpoints, measured[0] if measured else None, now_ns)
    return intake
