"""Model torques at every point of a trajectory, for joint_trajectory_controller's ``effort`` field.

joint_trajectory_controller (JTC, ros2_controllers Jazzy, ``trajectory.cpp``) samples a trajectory
per segment, with the spline its points allow: positions only → linear, + velocities → cubic,
+ accelerations → quintic; it interpolates the points' ``effort`` linearly between them, adds it to
its PID output on an ``effort`` command interface (or passes it through with ``position, effort``),
and after the last point holds that point. So the effort at point k is the model's torque at the
state JTC will command when it reaches point k:

    P_k = P(q_k, q̇_k, q̈_k)

where q̇_k and q̈_k are the point's own values when it carries them, else those of the spline JTC
starts at point k (the segment k → k+1): linear segments have q̇ = Δq / Δt and q̈ = 0; cubic segments
the second derivative at their start. At the last point, missing values are 0 (JTC holds it at rest).
The first point, when later than 0, is reached from a state this module does not know (JTC's
current state): its effort is that of the segment it starts, as for any other point.

The checks are the feedforward node's for what it knows: the points, and every segment between
them whole (the extrema of the spline JTC will sample, :func:`~lagrange_dynamics.feedforward.messages.check_point_segments`),
inside the model's limits widened by ``limit_margin``. The lead segment, from JTC's current state
to the first point, cannot be checked here: JTC's own limits (its ``constraints``) and the
feedforward node, where it runs beside JTC, are what guard it.

No ROS: the node (:mod:`lagrange_dynamics.ros.trajectory_feedforward_node`) converts messages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.messages import TrajectoryFields, check_point_segments, check_points
from lagrange_dynamics.feedforward.policy import CyclePolicy
from lagrange_dynamics.feedforward.setpoints import SetpointStore
from lagrange_dynamics.feedforward.trajectory import TrajectoryPoints

__all__ = ["PointEfforts", "point_efforts", "point_states"]


@dataclass(frozen=True)
class PointEfforts:
    """Efforts for a trajectory's points, in its ``joint_names`` order.

    Attributes:
        effort: (K, m) the commands [N m | N]: P scaled by torque_scale and clamped to the effort limits.
        model_effort: (K, m) P before scale and clamp. saturated: (K, m) bool, where the clamp acted.
        arms: the arms the trajectory covers.
    """

    effort: np.ndarray
    model_effort: np.ndarray
    saturated: np.ndarray
    arms: tuple[str, ...]


def point_states(times: np.ndarray, positions: np.ndarray, velocities: np.ndarray | None,
                 accelerations: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """q, q̇, q̈ (K, m) each at the K points, as JTC's spline has them (module docstring).

    Args:
        times: (K,) time_from_start [s], strictly increasing. positions: (K, m).
        velocities, accelerations: (K, m) or None where the points carry none.
    """
    q = np.asarray(positions, float)
    count, m = q.shape
    dt = np.diff(np.asarray(times, float))[:, None]  # (K-1, 1)
    if velocities is None:
        qd = np.zeros((count, m))
        qd[:-1] = np.diff(q, axis=0) / dt  # linear segments: constant velocity, no acceleration
        return q, qd, np.zeros((count, m))
    qd = np.asarray(velocities, float)
    if accelerations is not None:
        return q, qd, np.asarray(accelerations, float)
    qdd = np.zeros((count, m))  # cubic segments: c2 = (3 h − (2 v0 + v1) T) / T², q̈(0) = 2 c2
    h = np.diff(q, axis=0)
    qdd[:-1] = 2.0 * (3.0 * h - (2.0 * qd[:-1] + qd[1:]) * dt) / dt ** 2
    return q, qd, qdd


def point_efforts(fields: TrajectoryFields, device: Device, policy: CyclePolicy,
                  store: SetpointStore | None = None) -> PointEfforts:
    """The effort of every point of a trajectory (module docstring), after the node's checks.

    Checks, as the feedforward node's trajectory intake: whole arms of the model, every point with
    the fields of points[0], accelerations only with velocities, increasing times, finite values,
    positions/velocities/accelerations inside the model's limits widened by ``limit_margin`` at the
    points and everywhere on the segments between them (not the lead segment: module docstring);
    and a finite P at every point.

    Raises:
        StateError: naming the field, point and joint; SetpointLimitError (a StateError) for limits,
            naming the point or segment, joint, value and limit.
    """
    store = store or SetpointStore(device)
    joints = list(fields.joint_names)
    if not joints:
        raise StateError("joint_names: empty")
    arms = store.arms_of(joints)
    if fields.count == 0:
        empty = np.zeros((0, len(joints)))
        return PointEfforts(empty, empty, empty.astype(bool), arms)
    has_vel, has_acc = check_points(fields)
    indices = list(store.indices(joints))
    q, qd, qdd = point_states(fields.times, fields.positions, fields.velocities if has_vel else None,
                              fields.accelerations if has_acc else None)
    policy.check_setpoints(indices, q, qd, qdd)
    check_point_segments(TrajectoryPoints(fields.times, fields.positions, fields.velocities if has_vel else None,
                                          fields.accelerations if has_acc else None), indices, policy)
    full = [np.zeros((fields.count, device.n)) for _ in range(3)]
    for arr, values in zip(full, (q, qd, qdd)):
        arr[:, indices] = values
    model = np.zeros((fields.count, device.n))
    for arm in arms:
        part = device.slices[arm]
        model[:, part] = device.arms[arm].inverse_dynamics(full[0][:, part], full[1][:, part], full[2][:, part])
    commands, saturated, finite = policy.commands(model)
    if not finite.all():
        k = int(np.argmin(finite))
        bad = device.joint_names[int(np.argmax(~np.isfinite(model[k])))]
        raise StateError(f"points[{k}]: the model's torque for {bad} is not finite (no effort trajectory sent)")
    return PointEfforts(commands[:, indices], model[:, indices], saturated[:, indices], arms)
