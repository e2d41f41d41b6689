"""The hand scenario's physics (no ROS): an operator's hand drives the device through a grip.

The grip is a stiff spring–damper between the hand and the device's tool frame, translational
and rotational, per arm (world frame):

    F = K (x_h − p) + D (ẋ_h − ṗ),   M = K_r log(R_h R_tᵀ) − D_r ω_t

and acts on the device as τ_grip = J(q)ᵀ (F, M). The hand moves along a smooth, recorded-looking
path (a few incommensurate sines per axis, a few centimetres, below 1 Hz) around the tool's start
pose; in the contact phase the left hand pushes through a virtual wall (normal +y in the device
frame: the direction the left arm moves most easily) and holds. The remote side renders the wall as a wrench F_w = −k_w · penetration · n, sent
to the node, which adds J(q)ᵀ F_w. The plant is the model with honest errors
(:func:`~lagrange_dynamics.demo.plant.perturbed_spec`), integrated with RK4 (the grip evaluated in
every stage, the node's torque held over the step).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lagrange_dynamics.dynamics.device import Device

__all__ = ["GripParameters", "HandScenario", "log_rotation"]


def log_rotation(rotation: np.ndarray) -> np.ndarray:
    """The rotation vector (3,) [rad] of a rotation matrix (its axis times its angle)."""
    cos = max(-1.0, min(1.0, 0.5 * (np.trace(rotation) - 1.0)))
    angle = math.acos(cos)
    skew = np.array([rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0], rotation[1, 0] - rotation[0, 1]])
    if angle < 1e-9:
        return 0.5 * skew
    return angle / (2.0 * math.sin(angle)) * skew


@dataclass(frozen=True)
class GripParameters:
    """K [N/m], D [N s/m], K_r [N m/rad], D_r [N m s/rad]; the wall's stiffness k_w [N/m], its
    position beyond the left tool's start [m], how far the hand pushes past it [m]; the hand path's
    amplitude per device axis [m]."""

    stiffness: float = 800.0
    damping: float = 150.0
    rotational_stiffness: float = 2.0
    rotational_damping: float = 0.2
    wall_stiffness: float = 1000.0
    wall_offset: float = 0.025  # beyond the free motion's reach (amplitude 0.015 m along y)
    push_depth: float = 0.025
    amplitude: tuple[float, float, float] = (0.03, 0.015, 0.01)  # per axis [m]: the device is heavy in z


CONTACT_SHARE = 0.4  # the last share of a hand run: the left arm at the wall


class HandScenario:
    """The plant, the hand path and the wall.

    Args:
        plant: the simulated device (not the model). q0: (n,) start, at rest. duration: [s];
        the last ``contact_share`` of it is the contact phase. grip: the grip and wall.
    """

    def __init__(self, plant: Device, q0: np.ndarray, duration: float, grip: GripParameters = GripParameters(),
                 contact_share: float = CONTACT_SHARE, seed: int = 0) -> None:
        self.plant, self.grip, self.duration = plant, grip, duration
        self.q, self.qd, self.t = np.array(q0, float), np.zeros(plant.n), 0.0
        self.arms = list(plant.arms)
        self.start = {arm: plant.arms[arm].tool_pose(self.q[plant.slices[arm]]) for arm in self.arms}
        rng = np.random.default_rng(seed)
        self._freq = {arm: rng.uniform(0.1, 0.35, (3, 3)) for arm in self.arms}
        self._phase = {arm: rng.uniform(0, 2 * math.pi, (3, 3)) for arm in self.arms}
        self.contact_from = duration * (1.0 - contact_share)
        self.wall_y = self.start["left"][1, 3] + grip.wall_offset if "left" in self.arms else math.inf

    # --- the hand and the wall ---------------------------------------------------------------------------
    def _ease(self, t: float, t0: float, span: float) -> tuple[float, float]:
        """A smooth 0 → 1 (value, rate) from t0 over span (a cubic)."""
        s = min(max((t - t0) / span, 0.0), 1.0)
        return s * s * (3.0 - 2.0 * s), (6.0 * s * (1.0 - s) / span if 0.0 < s < 1.0 else 0.0)

    def hand(self, arm: str, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The hand's target position (3,) and velocity (3,) in the device frame at t [s]."""
        f, ph, a = self._freq[arm], self._phase[arm], np.asarray(self.grip.amplitude, float)
        w = 2 * math.pi * f
        ramp, ramp_rate = self._ease(t, 0.0, 1.0)  # from rest
        wave = (a / 3.0) * np.sin(w * t + ph).sum(axis=1)
        wave_rate = (a / 3.0) * (w * np.cos(w * t + ph)).sum(axis=1)
        x = self.start[arm][:3, 3] + ramp * wave
        v = ramp * wave_rate + ramp_rate * wave
        if arm == "left" and t >= self.contact_from - 1.0:  # settle the wave, then press through the wall
            hold, hold_rate = self._ease(t, self.contact_from - 1.0, 1.0)
            x, v = x * (1 - hold) + hold * self.start[arm][:3, 3], v * (1 - hold) - hold_rate * (x - self.start[arm][:3, 3])
            press, press_rate = self._ease(t, self.contact_from, 0.8)
            target = self.wall_y + self.grip.push_depth - self.start[arm][1, 3]
            x = x + np.array([0.0, press * target, 0.0])
            v = v + np.array([0.0, press_rate * target, 0.0])
        return x, v

    def grip_wrench(self, arm: str, q_arm: np.ndarray, qd_arm: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(wrench (6,) the hand applies at the tool, world frame; the world Jacobian (6, n))."""
        chain = self.plant.arms[arm]
        pose, jac = chain.tool_pose(q_arm), chain.jacobian(q_arm, "world")
        twist = jac @ qd_arm
        x, v = self.hand(arm, t)
        g = self.grip
        force = g.stiffness * (x - pose[:3, 3]) + g.damping * (v - twist[:3])
        moment = g.rotational_stiffness * log_rotation(self.start[arm][:3, :3] @ pose[:3, :3].T) \
            - g.rotational_damping * twist[3:]
        return np.r_[force, moment], jac

    def wall_force(self, q: np.ndarray | None = None) -> np.ndarray:
        """The remote side's wall force on the left tool (3,), world frame [N]: −k_w · penetration along +y."""
        if "left" not in self.arms:
            return np.zeros(3)
        q = self.q if q is None else q
        y = self.plant.arms["left"].tool_pose(q[self.plant.slices["left"]])[1, 3]
        return np.array([0.0, -self.grip.wall_stiffness * max(y - self.wall_y, 0.0), 0.0])

    # --- the plant ---------------------------------------------------------------------------------------
    def _acceleration(self, q: np.ndarray, qd: np.ndarray, command: np.ndarray, t: float) -> np.ndarray:
        out = np.empty(self.plant.n)
        for arm in self.arms:
            part = self.plant.slices[arm]
            wrench, jac = self.grip_wrench(arm, q[part], qd[part], t)
            out[part] = self.plant.arms[arm].forward_dynamics(q[part], qd[part], command[part] + jac.T @ wrench)
        return out

    def step(self, command: np.ndarray, dt: float) -> None:
        """Advance by dt [s] with the device command (n,) [N m | N] held; the grip acts in every stage."""
        q, qd, t = self.q, self.qd, self.t
        k1v, k1a = qd, self._acceleration(q, qd, command, t)
        k2v, k2a = qd + 0.5 * dt * k1a, self._acceleration(q + 0.5 * dt * k1v, qd + 0.5 * dt * k1a, command, t + 0.5 * dt)
        k3v, k3a = qd + 0.5 * dt * k2a, self._acceleration(q + 0.5 * dt * k2v, qd + 0.5 * dt * k2a, command, t + 0.5 * dt)
        k4v, k4a = qd + dt * k3a, self._acceleration(q + dt * k3v, qd + dt * k3a, command, t + dt)
        self.q = q + dt / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        self.qd = qd + dt / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        self.t = t + dt

    def hand_forces(self) -> dict[str, np.ndarray]:
        """Per arm, the translational force (3,) [N] the hand exerts now (world frame)."""
        return {arm: self.grip_wrench(arm, self.q[self.plant.slices[arm]], self.qd[self.plant.slices[arm]],
                                      self.t)[0][:3] for arm in self.arms}
