"""One feedforward cycle: measured state + setpoints → torque commands, with watchdogs.

Plain Python (no ROS): the node feeds it and publishes what it returns, the way ``ros2 topic hz``
keeps its math in a plain class. Joint vectors are lists in the device's joint order; times are
node times in ns, passed in by the caller (so tests inject them). The rules themselves live in
:mod:`lagrange_dynamics.feedforward.policy` (plausibility, staleness, modes, finite output, scale,
clamp) and :mod:`lagrange_dynamics.feedforward.setpoints` (which setpoint drives each arm), shared
with replay and the demo.

Modes (``state_source``) for an arm with a fresh setpoint (q_d, q̇_d, q̈_d):

* ``setpoint``: P = M(q_d) q̈_d + U(q_d, q̇_d) — the torque the planned motion needs;
* ``measured``: P = M(q) q̈_d + U(q, q̇) — the same at the measured state (q̇_d where the
  measured velocity is unknown).

Modes (``mode``): ``feedforward`` (above: a robot following setpoints) or ``compensation`` (a hand
controller: every arm's torque from its measured state only, the transparency compensation of
:mod:`lagrange_dynamics.feedforward.compensation`; setpoints are not used, and their absence is
normal, status OK). In both, a fresh wrench on an arm adds force feedback, s · J(q)ᵀ w; a wrench
older than ``wrench_timeout`` is dropped (WARN).

Watchdogs: an arm without a fresh setpoint (none yet, or a streaming setpoint older than
``setpoint_timeout``) gets gravity compensation at the measured state, U(q, 0), status WARN.
The measured state is kept per arm (a cell may run one joint_state_broadcaster per arm): each
arm's freshness is its own. An arm without a usable measured state within ``state_timeout`` (none
yet, none accepted since, or its stamp too old) gets zero torque while the other arms run on,
status ERROR. When no arm has one, :meth:`FeedforwardController.watchdog` — called by the node's
watchdog thread in every trigger mode, and by every cycle — returns zero torques once after the last
command, and later cycles return nothing until a fresh state comes: the measured state is the
robot's sign of life in both modes. Before the first command there is nothing to stop and nothing
is sent. A non-finite P never leaves as a command (zeros instead, ERROR), and is never clamped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from dataclasses import fields as dataclass_fields
from enum import IntEnum
from typing import Any, Mapping, Sequence

import numpy as np

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.compensation import CompensationGains, DerivativeEstimator, compensation_torque, \
    derivative_estimator, force_feedback, wrench_is_fresh
from lagrange_dynamics.feedforward.checks import check_setting, check_settings_given
from lagrange_dynamics.feedforward.policy import STATE_SOURCES, CyclePolicy, model_inputs, placeholder_position
from lagrange_dynamics.feedforward.setpoints import ActiveTrajectory, SetpointStore

__all__ = ["ActiveTrajectory", "CycleOutput", "FEEDBACK_PARAMETERS", "FeedforwardController", "GAIN_PARAMETERS", "Level",
           "MODES", "RUNTIME_PARAMETERS", "STATE_SOURCES", "WRENCH_FRAMES"]

MODES = ("feedforward", "compensation")
WRENCH_FRAMES = ("base", "tool")
# The node's parameters that change the cycle at run time, by the names the node declares them with.
# GAIN_PARAMETERS are in CompensationGains' field order.
GAIN_PARAMETERS = ("compensation_gravity", "compensation_friction", "compensation_coriolis", "compensation_inertia",
                   "friction_band", "acceleration_cutoff_hz")
FEEDBACK_PARAMETERS = ("wrench_timeout", "force_feedback_scale", "max_wrench_force", "max_wrench_torque")
SETTING_PARAMETERS = ("state_source", "setpoint_timeout", "state_timeout", "torque_scale", "limit_margin")
RUNTIME_PARAMETERS = SETTING_PARAMETERS + ("check_state_stamps", "mode") + GAIN_PARAMETERS + FEEDBACK_PARAMETERS


class Level(IntEnum):
    """Diagnostic levels, as diagnostic_msgs/DiagnosticStatus numbers them."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclass
class CycleOutput:
    """What one cycle produced (device joint order).

    Attributes:
        stamp_ns: the node time the setpoints were sampled at.
        q, qd: the joint state the model used. effort: the model's P [N m | N].
        command: P · torque_scale, clamped (what goes to the robot). level, message: status.
        saturated: names of the joints clamped this cycle. zero: this is the watchdog's zero command.
        non_finite: the model's P was not finite (the command is zeros).
    """

    stamp_ns: int
    q: list[float]
    qd: list[float]
    effort: list[float]
    command: list[float]
    level: Level
    message: str
    saturated: list[str] = field(default_factory=list)
    zero: bool = False
    non_finite: bool = False


@dataclass
class Counters:
    """Totals since start, reported in diagnostics."""

    cycles_run: int = 0
    cycles_skipped: int = 0
    zero_commands: int = 0
    saturations: int = 0
    non_finite: int = 0
    gravity_only: int = 0
    stale_states: int = 0
    stale_arm_cycles: int = 0
    wrench_cycles: int = 0
    stale_wrenches: int = 0
    implausible_estimates: int = 0  # arm cycles whose estimated q̇ or q̈̂ was outside the limits
    implausible_setpoints: int = 0  # arm cycles whose sampled setpoint was outside the limits (gravity instead)


class FeedforwardController:
    """The cycle logic of the feedforward node (see module docstring).

    Args:
        device: the model. state_source: ``setpoint`` or ``measured``.
        setpoint_timeout, state_timeout: [s], > 0. torque_scale: in [0, 2]. limit_margin: in [0, 1].
        check_stamps: refuse states whose ``header.stamp`` is on the node's clock and too old.
    """

    def __init__(self, device: Device, state_source: str = "setpoint", setpoint_timeout: float = 0.1,
                 state_timeout: float = 0.05, torque_scale: float = 1.0, limit_margin: float = 0.05,
                 check_stamps: bool = True, mode: str = "feedforward", gains: CompensationGains | None = None,
                 wrench_timeout: float = 0.1, force_feedback_scale: float = 1.0, max_wrench_force: float = 50.0,
                 max_wrench_torque: float = 5.0) -> None:
        self.device = device
        self.policy = CyclePolicy(device, torque_scale=torque_scale, limit_margin=limit_margin,
                                  state_timeout=state_timeout)
        self.setpoints = SetpointStore(device, setpoint_timeout=setpoint_timeout)
        self.check_stamps = bool(check_stamps)
        self.configure(state_source=state_source, setpoint_timeout=setpoint_timeout,
                       state_timeout=state_timeout, torque_scale=torque_scale, limit_margin=limit_margin)
        self.counters = Counters()
        self._arm_parts = [(name, device.slices[name], chain.dynamics) for name, chain in device.arms.items()]
        self._arm_indices = {name: list(range(device.n))[part] for name, part, _ in self._arm_parts}
        self._all_arms = tuple(device.arms)
        self._q: list[float] | None = None  # device order; arms never measured hold placeholder_position
        self._qd: list[float] = [0.0] * device.n  # 0 where the arm's last state had no velocities
        self._qd_known = {name: False for name in device.arms}  # whether the arm's last state had velocities
        self._state_ns: dict[str, int | None] = {name: None for name in device.arms}  # receipt [ns], per arm
        self._stamp_ns = {name: 0 for name in device.arms}  # header stamp [ns], per arm (0 = none)
        # Per arm: its last command was zero (nothing to stop). Nothing commanded yet: no zero before
        # the first command.
        self._zeroed = {name: True for name in device.arms}
        self._last_output: CycleOutput | None = None  # the newest cycle's (the watchdog stops arms from it)
        self.mode = "feedforward"
        self.gains = gains or CompensationGains()
        self._chains = dict(device.arms)
        self.derivatives: dict[str, DerivativeEstimator] = {}  # arm → its q̇, q̈̂ estimator (compensation)
        self._wrench: dict[str, tuple[list[float], str, int]] = {}  # arm → ((6,) f, m; frame; receipt ns)
        self.configure_force_feedback(wrench_timeout=wrench_timeout, force_feedback_scale=force_feedback_scale,
                                      max_wrench_force=max_wrench_force, max_wrench_torque=max_wrench_torque)
        self.set_mode(mode, self.gains)

    @staticmethod
    def check_settings(*, state_source: str | None = None, setpoint_timeout: float | None = None,
                       state_timeout: float | None = None, torque_scale: float | None = None,
                       limit_margin: float | None = None) -> None:
        """Raise ValueError naming the first invalid setting (None = not being changed)."""
        if state_source is not None and state_source not in STATE_SOURCES:
            raise ValueError(f"state_source: {state_source!r} is not one of {', '.join(STATE_SOURCES)}")
        if setpoint_timeout is not None:
            check_setting("setpoint_timeout", setpoint_timeout)
        CyclePolicy.check_settings(torque_scale=torque_scale, limit_margin=limit_margin, state_timeout=state_timeout)

    def configure(self, *, state_source: str | None = None, setpoint_timeout: float | None = None,
                  state_timeout: float | None = None, torque_scale: float | None = None,
                  limit_margin: float | None = None) -> None:
        """Change settings, all or none (raises ValueError naming the invalid one)."""
        self.check_settings(state_source=state_source, setpoint_timeout=setpoint_timeout,
                            state_timeout=state_timeout, torque_scale=torque_scale, limit_margin=limit_margin)
        if state_source is not None:
            self.state_source = state_source
        if setpoint_timeout is not None:
            self.setpoints.set_timeout(setpoint_timeout)
        if state_timeout is not None:
            self.state_timeout, self._state_timeout_ns = float(state_timeout), int(state_timeout * 1e9)
        self.policy.configure(torque_scale=torque_scale, limit_margin=limit_margin, state_timeout=state_timeout)

    def set_mode(self, mode: str, gains: CompensationGains | None = None) -> None:
        """``feedforward`` or ``compensation`` (with these gains; None keeps the current ones).

        Raises:
            ValueError: an unknown mode.
        """
        if mode not in MODES:
            raise ValueError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
        self.mode = mode
        if gains is not None:  # a new cut-off restarts the filters at the next state (derivative_estimator)
            self.gains = gains

    def configure_force_feedback(self, *, wrench_timeout: float | None = None, force_feedback_scale: float | None = None,
                                 max_wrench_force: float | None = None, max_wrench_torque: float | None = None) -> None:
        """Change the force feedback settings (None: unchanged); raises ValueError naming a bad one."""
        self.check_force_feedback(wrench_timeout=wrench_timeout, force_feedback_scale=force_feedback_scale,
                                  max_wrench_force=max_wrench_force, max_wrench_torque=max_wrench_torque)
        if wrench_timeout is not None:
            self._wrench_timeout_ns = int(wrench_timeout * 1e9)
        if force_feedback_scale is not None:
            self.force_feedback_scale = float(force_feedback_scale)
        if max_wrench_force is not None:
            self.max_wrench_force = float(max_wrench_force)
        if max_wrench_torque is not None:
            self.max_wrench_torque = float(max_wrench_torque)

    @staticmethod
    def check_force_feedback(*, wrench_timeout: float | None = None, force_feedback_scale: float | None = None,
                             max_wrench_force: float | None = None, max_wrench_torque: float | None = None) -> None:
        """Raise ValueError naming the first invalid force feedback setting (None: not being changed)."""
        check_settings_given(wrench_timeout=wrench_timeout, force_feedback_scale=force_feedback_scale,
                             max_wrench_force=max_wrench_force, max_wrench_torque=max_wrench_torque)

    def set_parameters(self, changes: Mapping[str, Any]) -> None:
        """Apply a set of run-time parameter changes (RUNTIME_PARAMETERS names → values) all or none:
        every value is validated first, then all are applied. The node calls this for each accepted
        parameter set, and replay for each recorded one, at the same cycle.

        Raises:
            ValueError: naming the first invalid value or an unknown name; nothing has changed.
        """
        unknown = sorted(set(changes) - set(RUNTIME_PARAMETERS))
        if unknown:
            raise ValueError(f"{unknown[0]}: not a run-time parameter of the cycle")
        settings = {name: changes[name] for name in SETTING_PARAMETERS if name in changes}
        feedback = {name: changes[name] for name in FEEDBACK_PARAMETERS if name in changes}
        self.check_settings(**settings)
        self.check_force_feedback(**feedback)
        mode = changes.get("mode", self.mode)
        if mode not in MODES:
            raise ValueError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
        gains = None
        if set(changes) & set(GAIN_PARAMETERS):
            fields = [f.name for f in dataclass_fields(CompensationGains)]
            gains = replace(self.gains, **{field_name: changes[name] for field_name, name
                                           in zip(fields, GAIN_PARAMETERS) if name in changes})  # validates
        stamps = changes.get("check_state_stamps")
        if stamps is not None and not isinstance(stamps, bool):
            raise ValueError(f"check_state_stamps: expected true or false, got {stamps!r}")
        # everything is valid: apply it all
        self.configure(**settings)
        self.configure_force_feedback(**feedback)
        if stamps is not None:
            self.check_stamps = stamps
        self.set_mode(mode, gains)

    def set_wrench(self, arm: str, force: Sequence[float], torque: Sequence[float], frame_id: str,
                   now_ns: int, stamp_ns: int = 0) -> str:
        """Take a wrench for ``arm``: force [N] and torque [N m] at its tool point, expressed in the
        frame ``frame_id`` names — the arm's base frame or its tool frame — taken at ``now_ns``, with
        its ``header.stamp`` ``stamp_ns`` (0 = none). Returns which axes that is: ``base`` or ``tool``
        (WRENCH_FRAMES).

        Raises:
            StateError: unknown arm or frame, non-finite values, beyond max_wrench_force/torque, or
                (with ``check_stamps``) a stamp on the node's clock older than ``wrench_timeout``.
        """
        if arm not in self._chains:
            raise StateError(f"arm: {arm!r} is not one of {list(self._chains)}")
        spec = self._chains[arm].spec
        frames = {spec.base_frame_name: "base", spec.tool_frame_name: "tool"}
        frame = frames.get(frame_id)
        if frame is None:
            raise StateError(f"header.frame_id: frame {frame_id!r} is neither the arm's base frame nor its tool "
                             f"frame ({', '.join(repr(f) for f in frames)})")
        try:  # on floats, not numpy: this runs in the cycle, per arm
            f3, m3 = [float(v) for v in force], [float(v) for v in torque]
        except (TypeError, ValueError):
            raise StateError("wrench: not numbers") from None
        wrench = f3 + m3
        if len(f3) != 3 or len(m3) != 3 or not all(map(math.isfinite, wrench)):
            raise StateError("wrench: non-finite value")
        f, m = math.hypot(*wrench[:3]), math.hypot(*wrench[3:])
        if f > self.max_wrench_force:
            raise StateError(f"wrench.force: |F| = {f:.4g} N is above max_wrench_force {self.max_wrench_force:g} N")
        if m > self.max_wrench_torque:
            raise StateError(f"wrench.torque: |M| = {m:.4g} N m is above max_wrench_torque "
                             f"{self.max_wrench_torque:g} N m")
        age = self.policy.stamp_age_ns(stamp_ns, now_ns) if self.check_stamps else None
        if age is not None and age > self._wrench_timeout_ns:
            self.counters.stale_wrenches += 1
            raise StateError(f"header.stamp: {age * 1e-9:.4f} s old, more than wrench_timeout "
                             f"{self._wrench_timeout_ns * 1e-9:g} s (check_state_stamps false if the sender's "
                             "clock is not the node's)")
        self._wrench[arm] = (wrench, frame, now_ns)
        return frame

    @property
    def wrench_timeout_ns(self) -> int:
        """``wrench_timeout`` [ns]."""
        return self._wrench_timeout_ns

    @property
    def torque_scale(self) -> float:
        return self.policy.torque_scale

    @property
    def setpoint_timeout(self) -> float:
        return self.setpoints.setpoint_timeout

    # --- inputs ------------------------------------------------------------------------------------
    def set_measured(self, q: list[float], qd: list[float] | None, now_ns: int, stamp_ns: int = 0,
                     arms: tuple[str, ...] | None = None) -> None:
        """Take a measured state (device order; qd None when the velocity is unknown; ``stamp_ns`` its
        header stamp, 0 = none) for ``arms`` (None: every arm); values of other arms are ignored.

        Raises:
            StateError: outside the model's limits, or stale by its stamp (the state is not taken).
        """
        arms = self._all_arms if arms is None else arms
        indices = None if len(arms) == len(self._all_arms) else [k for arm in arms for k in self._arm_indices[arm]]
        self.policy.check_state(q, qd, indices)
        if self.check_stamps and stamp_ns > 0:
            age = self.policy.stamp_age_ns(stamp_ns, now_ns)
            if age is not None and age > self._state_timeout_ns:
                self.counters.stale_states += 1
                raise StateError(self.policy.stale_reason(age))
        if indices is None:
            self._q = list(q)
            self._qd = list(qd) if qd is not None else [0.0] * self.device.n
        else:
            if self._q is None:
                self._q = placeholder_position(self.device).tolist()
            for k in indices:
                self._q[k] = q[k]
                self._qd[k] = qd[k] if qd is not None else 0.0
        for arm in arms:
            self._state_ns[arm], self._stamp_ns[arm], self._qd_known[arm] = now_ns, stamp_ns, qd is not None
        if self.mode == "compensation":
            self._estimate_derivatives(arms, q, qd, stamp_ns, now_ns)

    def _estimate_derivatives(self, arms: tuple[str, ...], q: list[float], qd: list[float] | None,
                              stamp_ns: int, now_ns: int) -> None:
        """Step these arms' q̇, q̈̂ estimators with the state just taken (replay steps the same ones)."""
        for arm in arms:
            idx = self._arm_indices[arm]
            estimator = derivative_estimator(self.derivatives, arm, len(idx), self.gains.cutoff_hz)
            estimator.update([q[k] for k in idx], None if qd is None else [qd[k] for k in idx], stamp_ns, now_ns)

    @property
    def measured(self) -> tuple[list[float], list[float] | None] | None:
        """The newest accepted measured state of every arm (q, q̇; q̇ None unless every arm's last
        state had velocities); None until every arm has had one."""
        if self._q is None or None in self._state_ns.values():
            return None
        return self._q, (self._qd if all(self._qd_known.values()) else None)

    def state_age(self, now_ns: int) -> float | None:
        """Seconds since the last accepted measured state of the arm that had one longest ago; None
        if some arm had none yet."""
        received = self._state_ns.values()
        return None if None in received else (now_ns - min(received)) * 1e-9

    def arm_state_ages(self, now_ns: int) -> dict[str, float | None]:
        """Seconds since each arm's last accepted measured state (None: never)."""
        return {arm: None if t is None else (now_ns - t) * 1e-9 for arm, t in self._state_ns.items()}

    def setpoint_age(self, now_ns: int) -> float | None:
        """Seconds since the newest setpoint message, None if there was none."""
        return self.setpoints.setpoint_age(now_ns)

    def arms_of(self, joints: list[str]) -> tuple[str, ...]:
        """The arms a joint list covers; raises StateError unless it names whole arms exactly once."""
        return self.setpoints.arms_of(joints)

    def start_state(self, indices: tuple[int, ...], now_ns: int) -> tuple[list[float], list[float]] | None:
        """Where a new trajectory on these joints starts: the current setpoint, else the measured state."""
        return self.setpoints.start_state(indices, now_ns, self.measured)

    def activate(self, joints: list[str], trajectory, now_ns: int) -> ActiveTrajectory:
        """Make a trajectory on these joints the setpoint source of its arms (replacing older ones)."""
        return self.setpoints.activate(joints, trajectory, now_ns)

    def hold(self, arms: tuple[str, ...], now_ns: int) -> None:
        """Stop these arms: hold the measured position at rest (an empty trajectory)."""
        measured = self.measured
        self.setpoints.hold(arms, measured[0] if measured else None, now_ns)

    def setpoint_for(self, arm: str, now_ns: int) -> ActiveTrajectory | None:
        """The arm's trajectory if it is fresh at ``now_ns``, else None (gravity compensation)."""
        return self.setpoints.setpoint_for(arm, now_ns)

    def active_trajectories(self) -> dict[str, ActiveTrajectory]:
        """The current setpoint source of each arm that has one (fresh or not)."""
        return self.setpoints.active_trajectories()

    # --- the cycle ------------------------------------------------------------------------------------
    def arm_is_fresh(self, arm: str, now_ns: int) -> bool:
        """Whether the arm's measured state is younger than ``state_timeout`` at ``now_ns`` (by its
        receipt, and by its stamp where that is on the node's clock)."""
        received = self._state_ns[arm]
        return received is not None and now_ns <= self.policy.fresh_until_ns(received, self._stamp_ns[arm],
                                                                               self.check_stamps)

    def state_is_fresh(self, now_ns: int) -> bool:
        """Whether some arm has a fresh measured state at ``now_ns``."""
        return any(self.arm_is_fresh(arm, now_ns) for arm in self._zeroed)

    def watchdog_deadline_ns(self) -> int | None:
        """Node time at which the state of an arm still commanded stops being fresh; None when there
        is nothing to stop (every arm zero since its last state): what the node's watchdog thread sleeps until."""
        deadlines = []
        for arm, zeroed in self._zeroed.items():
            received = self._state_ns[arm]
            if zeroed or received is None:
                continue
            deadlines.append(self.policy.fresh_until_ns(received, self._stamp_ns[arm], self.check_stamps))
        return min(deadlines) if deadlines else None

    def watchdog(self, now_ns: int) -> CycleOutput | None:
        """The state watchdog alone: when an arm still commanded has no fresh state, the command that
        stops it, once; else None. Every arm stale: the zero command. Some arm still fresh: the last
        cycle's output with the expired arms zeroed (no new state came, so nothing else changes;
        replay rebuilds it from the recorded inputs, :mod:`lagrange_dynamics.replay.engine`)."""
        expired = [arm for arm, zeroed in self._zeroed.items() if not zeroed and not self.arm_is_fresh(arm, now_ns)]
        if not expired:
            return None
        if self.state_is_fresh(now_ns):
            return self._stop_arms(expired, now_ns)
        return self._zero_output(now_ns)

    def watchdog_due(self, now_ns: int) -> list[CycleOutput]:
        """Every output the watchdog owes at ``now_ns``, in order: one per deadline passed, each decided
        as :meth:`watchdog` at that deadline + 1 ns (so a late watchdog thread, or a state taken before
        the thread woke, sends what replay rebuilds from the recorded receipt times), each stamped
        ``now_ns`` (when it is sent). Empty when nothing is due."""
        outs = []
        while (deadline := self.watchdog_deadline_ns()) is not None and deadline < now_ns:
            out = self.watchdog(deadline + 1)
            if out is None:
                break
            outs.append(replace(out, stamp_ns=now_ns))
        return outs

    def stop(self, now_ns: int, reason: str) -> CycleOutput | None:
        """The zero command that leaves every arm at rest at ``now_ns`` for ``reason`` (the node's exit,
        a failed cycle): every arm zeroed, as the watchdog's zero, until a fresh state; None when
        every arm's last command was zero already (nothing to stop). Replay sends the same at the
        recorded stop event (:mod:`lagrange_dynamics.replay.engine`)."""
        if all(self._zeroed.values()):
            return None
        return replace(self._zero_output(now_ns), message=f"{reason}: zero torques sent")

    def _stop_arms(self, arms: list[str], now_ns: int) -> CycleOutput:
        last = self._last_output  # an arm still commanded: there was a cycle
        effort, command = list(last.effort), list(last.command)
        notes = []
        for arm in arms:
            self._zeroed[arm] = True
            self.counters.stale_arm_cycles += 1
            for k in self._arm_indices[arm]:
                effort[k] = command[k] = 0.0
            notes.append(f"{arm}: no fresh joint_states ({(now_ns - self._state_ns[arm]) * 1e-9:.3f} s old): zero torque")
        return CycleOutput(now_ns, list(last.q), list(last.qd), effort, command, Level.ERROR, "; ".join(notes))

    def _zero_output(self, now_ns: int) -> CycleOutput:
        self._zeroed = dict.fromkeys(self._zeroed, True)
        self.counters.zero_commands += 1
        n = self.device.n
        received = [t for t in self._state_ns.values() if t is not None]
        age = f"{(now_ns - max(received)) * 1e-9:.3f} s old" if received else "never received"
        zeros = [0.0] * n
        q = self._q if self._q is not None else placeholder_position(self.device).tolist()
        return CycleOutput(now_ns, list(q), list(self._qd), zeros, list(zeros),
                           Level.ERROR, f"no fresh joint_states ({age}): zero torques sent, waiting", zero=True)

    def cycle(self, now_ns: int) -> CycleOutput | None:
        """Compute one cycle at node time ``now_ns``; None when nothing is to be published."""
        fresh = {arm: self.arm_is_fresh(arm, now_ns) for arm in self._zeroed}
        if not any(fresh.values()):
            if all(self._zeroed.values()):
                self.counters.cycles_skipped += 1
                return None
            return self._zero_output(now_ns)
        self.counters.cycles_run += 1
        stale_wrenches = self.counters.stale_wrenches
        q, qd_measured = self._q, self._qd
        cache: dict = {}
        q_used, qd_used, effort = [], [], []
        level, notes = Level.OK, []
        source = self.state_source
        for name, part, gen in self._arm_parts:
            q_arm = q[part]
            if not fresh[name]:  # this arm's broadcaster is silent: zero for it, the others run on
                self._zeroed[name] = True
                self.counters.stale_arm_cycles += 1
                received = self._state_ns[name]
                age = "never received" if received is None else f"{(now_ns - received) * 1e-9:.3f} s old"
                effort += [0.0] * len(q_arm)
                q_used += q_arm
                qd_used += qd_measured[part]
                level = Level.ERROR
                notes.append(f"{name}: no fresh joint_states ({age}): zero torque")
                continue
            self._zeroed[name] = False
            if self.mode == "compensation":
                held = self.derivatives.get(name)
                qd_arm, qdd_arm = (held.qd, held.qdd) if held is not None else ([0.0] * len(q_arm),) * 2
                implausible = self.policy.estimate_violation(self._arm_indices[name], qd_arm, qdd_arm)
                if implausible is not None:  # an estimate is an input: never turned into torque
                    qd_arm, qdd_arm = [0.0] * len(q_arm), [0.0] * len(q_arm)
                    self.counters.implausible_estimates += 1
                    level = max(level, Level.WARN)
                    notes.append(f"{name}: {implausible}: compensation at rest (gravity only)")
                chain = self._chains[name]
                tau = compensation_torque(gen, chain.params, q_arm, qd_arm, qdd_arm, self.gains)
                effort += self._with_wrench(name, q_arm, tau, now_ns, notes)
                q_used += q_arm
                qd_used += qd_arm
                continue
            qd_arm = qd_measured[part] if self._qd_known[name] else None
            active = self.setpoints.setpoint_for(name, now_ns)
            if active is None:
                effort += self._with_wrench(name, q_arm, gen.gravity_list(q_arm), now_ns, notes)
                q_used += q_arm
                qd_used += [0.0] * len(q_arm)  # the velocity the model used: U(q, 0)
                level = max(level, Level.WARN)
                notes.append(f"{name}: no fresh setpoint, gravity compensation")
                self.counters.gravity_only += 1
                continue
            setpoint = self.setpoints.sample_arm(name, active, now_ns, cache)
            implausible = self.policy.setpoint_violation(self._arm_indices[name], *setpoint)
            if implausible is not None:  # checked at take, so only after the limits changed: never torque
                effort += self._with_wrench(name, q_arm, gen.gravity_list(q_arm), now_ns, notes)
                q_used += q_arm
                qd_used += [0.0] * len(q_arm)
                level = Level.ERROR
                notes.append(f"{name}: {implausible}: gravity compensation")
                self.counters.implausible_setpoints += 1
                continue
            hold = active.trajectory.is_hold  # an empty trajectory's hold: gravity compensation in both sources
            if source == "measured" and qd_arm is None and not hold:
                level = max(level, Level.WARN)
                notes.append(f"{name}: velocity not measured, using the setpoint velocity")
            q_in, qd_in, qdd_in = model_inputs(source, q_arm, qd_arm, setpoint, hold)
            effort += self._with_wrench(name, q_arm, gen.inverse_dynamics_list(q_in, qd_in, qdd_in), now_ns, notes)
            q_used += q_in
            qd_used += qd_in
        if self.counters.stale_wrenches > stale_wrenches:
            level = max(level, Level.WARN)  # a wrench went stale this cycle (said once)
        return self._finish(now_ns, q_used, qd_used, effort, level, notes)

    def _with_wrench(self, arm: str, q_arm: list[float], tau: list[float], now_ns: int, notes: list[str]) -> list[float]:
        """τ plus the arm's force feedback s · J(q)ᵀ w when its wrench is fresh; a stale one is dropped."""
        held = self._wrench.get(arm)
        if held is None:
            return tau
        wrench, frame, received = held
        if not wrench_is_fresh(received, now_ns, self._wrench_timeout_ns):
            del self._wrench[arm]
            self.counters.stale_wrenches += 1
            notes.append(f"{arm}: wrench {(now_ns - received) * 1e-9:.3f} s old, older than wrench_timeout: "
                         "force feedback dropped")
            return tau
        self.counters.wrench_cycles += 1
        feedback = self._chains[arm].wrench_torques_list(q_arm, wrench, frame, self.force_feedback_scale)
        return [t + f for t, f in zip(tau, feedback)]

    def _finish(self, now_ns: int, q_used, qd_used, effort, level: Level, notes: list[str]) -> CycleOutput:
        result = self.policy.command(effort)
        if not result.finite:
            self.counters.non_finite += 1
            level = Level.ERROR
            bad = [self.device.joint_names[k] for k, p in enumerate(effort) if not math.isfinite(p)]
            notes.append(f"non-finite torque from the model ({', '.join(bad)}): zero torques sent")
            effort = [0.0] * len(effort)  # ~/torques carries no non-finite number either
        elif result.saturated:
            self.counters.saturations += len(result.saturated)
            level = max(level, Level.WARN)
            notes.append(f"clamped to effort_limit: {', '.join(result.saturated)}")
        self._last_output = CycleOutput(now_ns, q_used, qd_used, effort, result.command, level,
                                        "; ".join(notes) or "ok", result.saturated, non_finite=not result.finite)
        return self._last_output
