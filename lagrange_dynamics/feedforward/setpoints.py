"""Per-arm setpoints: which trajectory drives each arm, and whether it is still fresh.

Apart from the torque cycle so that anything that follows setpoints (the feedforward node,
replay, the demo's simulated device and its PD loop) keeps them the same way. A trajectory covers
whole arms and replaces the older setpoint of those arms. A streaming setpoint (one point at
time 0) is fresh for ``setpoint_timeout`` after it arrived; a multi-point trajectory runs to its
end and then holds its last point; a hold (an empty trajectory, as joint_trajectory_controller
takes one) keeps the measured position of its arms at rest, for ever. Node times in ns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.checks import check_setting
from lagrange_dynamics.feedforward.trajectory import Trajectory

__all__ = ["ActiveTrajectory", "SetpointStore"]


@dataclass(frozen=True)
class ActiveTrajectory:
    """A trajectory and where its joints are in the device vector.

    Attributes:
        indices: device index of each trajectory joint. arms: the arms it covers.
        picks: per arm, the trajectory positions of that arm's joints in device order (a slice
            when they are contiguous and in order, the usual case).
        received_ns: when it became active [ns, node clock] (its freshness counts from there).
    """

    trajectory: Trajectory
    indices: tuple[int, ...]
    arms: tuple[str, ...]
    picks: dict[str, slice | list[int]]
    received_ns: int


class SetpointStore:
    """The setpoint source of every arm of a device.

    Args:
        device: the model (its arms and joint order). setpoint_timeout: [s] > 0, for streaming setpoints.
    """

    def __init__(self, device: Device, setpoint_timeout: float = 0.1) -> None:
        self.device = device
        self.set_timeout(setpoint_timeout)
        self._arms = [(name, list(chain.joint_names)) for name, chain in device.arms.items()]
        self._arm_of_joint = {j: name for name, chain in device.arms.items() for j in chain.joint_names}
        self._index = {j: i for i, j in enumerate(device.joint_names)}
        self._active: dict[str, ActiveTrajectory] = {}

    def set_timeout(self, setpoint_timeout: float) -> None:
        """Change ``setpoint_timeout`` [s] (> 0)."""
        check_setting("setpoint_timeout", setpoint_timeout)
        self.setpoint_timeout, self._timeout_ns = float(setpoint_timeout), int(setpoint_timeout * 1e9)

    def indices(self, joints: Sequence[str]) -> tuple[int, ...]:
        """Device indices of known joint names."""
        return tuple(self._index[j] for j in joints)

    def arms_of(self, joints: Sequence[str]) -> tuple[str, ...]:
        """The arms a joint list covers; raises StateError unless it names whole arms exactly once."""
        unknown = [j for j in joints if j not in self._arm_of_joint]
        if unknown:
            raise StateError(f"joint_names: unknown joints {unknown}")
        if len(set(joints)) != len(joints):
            raise StateError("joint_names: duplicate joint names")
        wanted = set(joints)
        arms = tuple(name for name, names in self._arms if wanted & set(names))
        missing = [j for name, names in self._arms if name in arms for j in names if j not in wanted]
        if missing:
            raise StateError(f"joint_names: missing joints {missing} (a trajectory covers whole arms)")
        return arms

    def arms_of_joint_names(self, joints: Sequence[str]) -> tuple[str, ...]:
        """Like :meth:`arms_of`; an empty list means every arm."""
        return tuple(name for name, _ in self._arms) if not joints else self.arms_of(joints)

    def start_state(self, indices: Sequence[int], now_ns: int, measured: tuple[list[float], list[float] | None] | None
                    ) -> tuple[list[float], list[float]] | None:
        """Where a new trajectory on these joints starts: the current setpoint, else the measured state."""
        current: dict[int, tuple[float, float]] = {}
        for active in {id(a): a for a in self._active.values()}.values():
            if self.is_fresh(active, now_ns):
                sp = active.trajectory.sample(now_ns)
                current.update({i: (sp.q[k], sp.qd[k]) for k, i in enumerate(active.indices)})
        if all(i in current for i in indices):
            return [current[i][0] for i in indices], [current[i][1] for i in indices]
        if measured is not None:
            q, qd = measured
            qd = qd or [0.0] * len(q)
            return [q[i] for i in indices], [qd[i] for i in indices]
        return None

    def activate(self, joints: Sequence[str], trajectory: Trajectory, now_ns: int) -> ActiveTrajectory:
        """Make a trajectory on these joints the setpoint source of its arms (replacing older ones)."""
        arms = self.arms_of(joints)
        position = {j: k for k, j in enumerate(joints)}
        picks: dict[str, slice | list[int]] = {}
        for name, names in self._arms:
            if name in arms:
                pick = [position[j] for j in names]
                contiguous = pick == list(range(pick[0], pick[0] + len(pick)))
                picks[name] = slice(pick[0], pick[0] + len(pick)) if contiguous else pick
        active = ActiveTrajectory(trajectory, self.indices(joints), arms, picks, now_ns)
        for arm in arms:
            self._active[arm] = active
        return active

    def hold(self, arms: Sequence[str], q_measured: list[float] | None, now_ns: int) -> None:
        """Stop the motion of these arms: hold the measured position at rest (no measured state: drop
        their setpoints, so they get gravity compensation at the measured state when it comes)."""
        for arm in arms:
            joints = list(self.device.arms[arm].joint_names)
            if q_measured is None:
                self._active.pop(arm, None)
                continue
            held = [q_measured[i] for i in self.indices(joints)]
            self.activate(joints, Trajectory.hold(now_ns, held), now_ns)

    def setpoint_for(self, arm: str, now_ns: int) -> ActiveTrajectory | None:
        """The arm's trajectory if it is fresh at ``now_ns``, else None (gravity compensation)."""
        active = self._active.get(arm)
        return active if active is not None and self.is_fresh(active, now_ns) else None

    def active_trajectories(self) -> dict[str, ActiveTrajectory]:
        """The current setpoint source of each arm that has one (fresh or not)."""
        return dict(self._active)

    def setpoint_age(self, now_ns: int) -> float | None:
        """Seconds since the newest setpoint message, None if there was none."""
        if not self._active:
            return None
        return (now_ns - max(a.received_ns for a in self._active.values())) * 1e-9

    def is_fresh(self, active: ActiveTrajectory, now_ns: int) -> bool:
        """Whether ``active`` may still drive its arms at ``now_ns``."""
        if active.trajectory.streaming:
            return now_ns - active.received_ns <= self._timeout_ns
        return True  # a multi-point trajectory runs to its end and then holds its last point

    def fresh_mask(self, active: ActiveTrajectory, now_ns: np.ndarray) -> np.ndarray:
        """For node times (N,) [ns]: whether ``active`` is fresh then (the vector form of :meth:`is_fresh`)."""
        if active.trajectory.streaming:
            return (np.asarray(now_ns) - active.received_ns) <= self._timeout_ns
        return np.ones(np.shape(now_ns), dtype=bool)

    def sample_arm(self, arm: str, active: ActiveTrajectory, now_ns: int, cache: dict | None = None
                   ) -> tuple[list[float], list[float], list[float]]:
        """The arm's setpoint (q_d, q̇_d, q̈_d) at ``now_ns`` from ``active`` (its fresh trajectory,
        :meth:`setpoint_for`), in the arm's joint order.

        ``cache``: a dict kept over one cycle, so a trajectory that covers several arms is sampled once.
        """
        if cache is None:
            sp = active.trajectory.sample(now_ns)
        else:
            sp = cache.get(id(active))
            if sp is None:
                sp = cache[id(active)] = active.trajectory.sample(now_ns)
        pick = active.picks[arm]
        if type(pick) is slice:
            return sp.q[pick], sp.qd[pick], sp.qdd[pick]
        return [sp.q[k] for k in pick], [sp.qd[k] for k in pick], [sp.qdd[k] for k in pick]
