"""One feedforward cycle: measured state + setpoints → torque commands, with watchdogs.

Plain Python (no ROS): the node feeds it and publishes what it returns, the way ``ros2 topic hz``
keeps its math in a plain class. Joint vectors are lists in the device's joint order.

Modes (``state_source``) for an arm with a fresh setpoint (q_d, q̇_d, q̈_d):

* ``setpoint``: P = M(q_d) q̈_d + U(q_d, q̇_d) — the torque the planned motion needs;
* ``measured``: P = M(q) q̈_d + U(q, q̇) — the same at the measured state (q̇_d where the
  measured velocity is unknown).

Watchdogs: an arm without a fresh setpoint (none yet, or a streaming setpoint older than
``setpoint_timeout``) gets gravity compensation at the measured state, U(q, 0), status WARN.
Without a fresh measured state (none yet, or older than ``state_timeout``), one cycle returns zero
torques and later cycles return nothing until a fresh state comes, status ERROR: the measured
state is the sign of life of the robot in both modes. Commands are P · ``torque_scale`` clamped to
the model's effort limits; a non-finite P never leaves as a command (zeros instead, ERROR).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.trajectory import Setpoint, Trajectory

__all__ = ["ActiveTrajectory", "CycleOutput", "FeedforwardController", "Level", "STATE_SOURCES"]

STATE_SOURCES = ("setpoint", "measured")


class Level(IntEnum):
    """Diagnostic levels, as diagnostic_msgs/DiagnosticStatus numbers them."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclass(frozen=True)
class ActiveTrajectory:
    """A trajectory and where its joints are in the device vector.

    Attributes:
        indices: device index of each trajectory joint. arms: the arms it covers.
        picks: per arm, the trajectory positions of that arm's joints in device order (a slice
            when they are contiguous and in order, the usual case).
        received_ns: when it arrived [ns, node clock].
    """

    trajectory: Trajectory
    indices: tuple[int, ...]
    arms: tuple[str, ...]
    picks: dict[str, slice | list[int]]
    received_ns: int


@dataclass
class CycleOutput:
    """What one cycle produced (device joint order).

    Attributes:
        stamp_ns: the node time the setpoints were sampled at.
        q, qd: the joint state the model used. effort: the model's P [N m | N].
        command: P · torque_scale, clamped (what goes to the robot). level, message: status.
        saturated: names of the joints clamped this cycle.
    """

    stamp_ns: int
    q: list[float]
    qd: list[float]
    effort: list[float]
    command: list[float]
    level: Level
    message: str
    saturated: list[str] = field(default_factory=list)


@dataclass
class Counters:
    """Totals since start, reported in diagnostics."""

    cycles_run: int = 0
    cycles_skipped: int = 0
    zero_commands: int = 0
    saturations: int = 0
    non_finite: int = 0
    gravity_only: int = 0


class FeedforwardController:
    """The cycle logic of the feedforward node (see module docstring).

    Args:
        device: the model. state_source: ``setpoint`` or ``measured``.
        setpoint_timeout, state_timeout: [s], > 0. torque_scale: ≥ 0.
    """

    def __init__(self, device: Device, state_source: str = "setpoint", setpoint_timeout: float = 0.1,
                 state_timeout: float = 0.05, torque_scale: float = 1.0) -> None:
        self.device = device
        self.configure(state_source=state_source, setpoint_timeout=setpoint_timeout,
                       state_timeout=state_timeout, torque_scale=torque_scale)
        self.counters = Counters()
        self._arm_parts = [(name, device.slices[name], chain.generated, list(chain.joint_names))
                           for name, chain in device.arms.items()]
        self._arm_of_joint = {j: name for name, chain in device.arms.items() for j in chain.joint_names}
        self._limits = device.effort_limit.tolist()
        self._active: dict[str, ActiveTrajectory] = {}
        self._q: list[float] | None = None
        self._qd: list[float] | None = None
        self._state_ns = 0
        self._zero_sent = False

    @staticmethod
    def check_settings(*, state_source: str | None = None, setpoint_timeout: float | None = None,
                       state_timeout: float | None = None, torque_scale: float | None = None) -> None:
        """Raise ValueError naming the first invalid setting (None = not being changed)."""
        if state_source is not None and state_source not in STATE_SOURCES:
            raise ValueError(f"state_source: {state_source!r} is not one of {', '.join(STATE_SOURCES)}")
        for name, value in (("setpoint_timeout", setpoint_timeout), ("state_timeout", state_timeout)):
            if value is not None and not value > 0.0:
                raise ValueError(f"{name}: must be > 0 s, got {value}")
        if torque_scale is not None and not 0.0 <= torque_scale <= 2.0:
            raise ValueError(f"torque_scale: must be in [0, 2], got {torque_scale}")

    def configure(self, *, state_source: str | None = None, setpoint_timeout: float | None = None,
                  state_timeout: float | None = None, torque_scale: float | None = None) -> None:
        """Change settings, all or none (raises ValueError naming the invalid one)."""
        self.check_settings(state_source=state_source, setpoint_timeout=setpoint_timeout,
                            state_timeout=state_timeout, torque_scale=torque_scale)
        if state_source is not None:
            self.state_source = state_source
        if setpoint_timeout is not None:
            self.setpoint_timeout, self._setpoint_timeout_ns = float(setpoint_timeout), int(setpoint_timeout * 1e9)
        if state_timeout is not None:
            self.state_timeout, self._state_timeout_ns = float(state_timeout), int(state_timeout * 1e9)
        if torque_scale is not None:
            self.torque_scale = float(torque_scale)

    # --- inputs ------------------------------------------------------------------------------------
    def set_measured(self, q: list[float], qd: list[float] | None, now_ns: int) -> None:
        """Store the latest measured state (device order; qd None when the velocity is unknown)."""
        self._q, self._qd, self._state_ns = q, qd, now_ns

    def state_age(self, now_ns: int) -> float | None:
        """Seconds since the last measured state, None if there was none."""
        return None if self._q is None else (now_ns - self._state_ns) * 1e-9

    def setpoint_age(self, now_ns: int) -> float | None:
        """Seconds since the newest setpoint message, None if there was none."""
        if not self._active:
            return None
        return (now_ns - max(a.received_ns for a in self._active.values())) * 1e-9

    def arms_of(self, joints: list[str]) -> tuple[str, ...]:
        """The arms a joint list covers; raises StateError unless it names whole arms exactly once."""
        unknown = [j for j in joints if j not in self._arm_of_joint]
        if unknown:
            raise StateError(f"joint_names: unknown joints {unknown}")
        if len(set(joints)) != len(joints):
            raise StateError("joint_names: duplicate joint names")
        arms = tuple(name for name, _, _, names in self._arm_parts if set(names) & set(joints))
        missing = [j for name, _, _, names in self._arm_parts if name in arms for j in names if j not in joints]
        if missing:
            raise StateError(f"joint_names: missing joints {missing} (a trajectory covers whole arms)")
        return arms

    def start_state(self, indices: tuple[int, ...], now_ns: int) -> tuple[list[float], list[float]] | None:
        """Where a new trajectory on these joints starts: the current setpoint, else the measured state."""
        current: dict[int, tuple[float, float]] = {}
        for active in {id(a): a for a in self._active.values()}.values():
            if self._fresh(active, now_ns):
                sp = active.trajectory.sample(now_ns)
                current.update({i: (sp.q[k], sp.qd[k]) for k, i in enumerate(active.indices)})
        if all(i in current for i in indices):
            return [current[i][0] for i in indices], [current[i][1] for i in indices]
        if self._q is not None:
            qd = self._qd or [0.0] * len(self._q)
            return [self._q[i] for i in indices], [qd[i] for i in indices]
        return None

    def activate(self, joints: list[str], trajectory: Trajectory, now_ns: int) -> ActiveTrajectory:
        """Make a trajectory on these joints the setpoint source of its arms (replacing older ones)."""
        arms = self.arms_of(joints)
        position = {j: k for k, j in enumerate(joints)}
        index = {j: i for i, j in enumerate(self.device.joint_names)}
        picks: dict[str, slice | list[int]] = {}
        for name, _, _, names in self._arm_parts:
            if name in arms:
                pick = [position[j] for j in names]
                contiguous = pick == list(range(pick[0], pick[0] + len(pick)))
                picks[name] = slice(pick[0], pick[0] + len(pick)) if contiguous else pick
        active = ActiveTrajectory(trajectory, tuple(index[j] for j in joints), arms, picks, now_ns)
        for arm in arms:
            self._active[arm] = active
        return active

    def setpoint_for(self, arm: str, now_ns: int) -> ActiveTrajectory | None:
        """The arm's trajectory if it is fresh at ``now_ns``, else None (gravity compensation)."""
        active = self._active.get(arm)
        return active if active is not None and self._fresh(active, now_ns) else None

    def active_trajectories(self) -> dict[str, ActiveTrajectory]:
        """The current setpoint source of each arm that has one (fresh or not)."""
        return dict(self._active)

    def fresh_mask(self, active: ActiveTrajectory, now_ns: np.ndarray) -> np.ndarray:
        """For node times (N,) [ns]: whether ``active`` is fresh then (the vector form of the cycle's test)."""
        if active.trajectory.streaming:
            return (np.asarray(now_ns) - active.received_ns) <= self._setpoint_timeout_ns
        return np.ones(np.shape(now_ns), dtype=bool)

    def _fresh(self, active: ActiveTrajectory, now_ns: int) -> bool:
        if active.trajectory.streaming:
            return now_ns - active.received_ns <= self._setpoint_timeout_ns
        return True  # a multi-point trajectory runs to its end and then holds its last point

    # --- the cycle ------------------------------------------------------------------------------------
    def cycle(self, now_ns: int) -> CycleOutput | None:
        """Compute one cycle at node time ``now_ns``; None when nothing is to be published."""
        n = self.device.n
        if self._q is None or now_ns - self._state_ns > self._state_timeout_ns:
            if self._zero_sent:
                self.counters.cycles_skipped += 1
                return None
            self._zero_sent = True
            self.counters.zero_commands += 1
            age = "never received" if self._q is None else f"{(now_ns - self._state_ns) * 1e-9:.3f} s old"
            zeros = [0.0] * n
            return CycleOutput(now_ns, list(self._q or zeros), list(self._qd or zeros), zeros, list(zeros),
                               Level.ERROR, f"no fresh joint_states ({age}): zero torques sent, waiting")
        self._zero_sent = False
        self.counters.cycles_run += 1
        q, qd_measured = self._q, self._qd
        samples: dict[int, Setpoint] = {}
        q_used, qd_used, effort = [], [], []
        level, notes = Level.OK, []
        measured_mode = self.state_source == "measured"
        for name, part, gen, _ in self._arm_parts:
            q_arm = q[part]
            active = self.setpoint_for(name, now_ns)
            if active is None:
                qd_arm = qd_measured[part] if qd_measured is not None else [0.0] * len(q_arm)
                effort += gen.gravity_list(q_arm)
                q_used += q_arm
                qd_used += qd_arm
                level = Level.WARN
                notes.append(f"{name}: no fresh setpoint, gravity compensation")
                self.counters.gravity_only += 1
                continue
            sp = samples.get(id(active))
            if sp is None:
                sp = samples[id(active)] = active.trajectory.sample(now_ns)
            pick = active.picks[name]
            if type(pick) is slice:
                q_d, qd_d, qdd_d = sp.q[pick], sp.qd[pick], sp.qdd[pick]
            else:
                q_d, qd_d, qdd_d = [sp.q[k] for k in pick], [sp.qd[k] for k in pick], [sp.qdd[k] for k in pick]
            if measured_mode:
                if qd_measured is not None:
                    vel = qd_measured[part]
                else:
                    vel = qd_d
                    level = max(level, Level.WARN)
                    notes.append(f"{name}: velocity not measured, using the setpoint velocity")
                effort += gen.inverse_dynamics_list(q_arm, vel, qdd_d)
                q_used += q_arm
                qd_used += vel
            else:
                effort += gen.inverse_dynamics_list(q_d, qd_d, qdd_d)
                q_used += q_d
                qd_used += qd_d
        return self._finish(now_ns, q_used, qd_used, effort, level, notes)

    def _finish(self, now_ns: int, q_used, qd_used, effort, level: Level, notes: list[str]) -> CycleOutput:
        scale = self.torque_scale
        command = [p * scale for p in effort]
        saturated = []
        for k, limit in enumerate(self._limits):
            value = command[k]
            if value > limit:
                command[k] = limit
                saturated.append(self.device.joint_names[k])
            elif value < -limit:
                command[k] = -limit
                saturated.append(self.device.joint_names[k])
        if saturated:
            self.counters.saturations += len(saturated)
            level = max(level, Level.WARN)
            notes.append(f"clamped to effort_limit: {', '.join(saturated)}")
        if not all(map(math.isfinite, command)):
            self.counters.non_finite += 1
            command = [0.0] * len(command)
            level = Level.ERROR
            notes.append("non-finite torque from the model: zero torques sent")
        return CycleOutput(now_ns, q_used, qd_used, effort, command, level, "; ".join(notes) or "ok", saturated)
