"""The demo's gravity calibration: the simulated device held still at poses, its holding torques fitted.

What a haptic device's maker does before compensation can render forces faithfully: hold the
device at rest at a set of poses, read the torques that hold it, and fit the gravity parameters
to them (:mod:`lagrange_dynamics.identification.gravity`). Here the device is the demo's plant
(the model with honest errors, :mod:`.plant`), held by a computed-torque PD on the *model*,

    τ = G_model(q) + M_model(q) (K_p (q* − q) − K_d q̇),   K_p = ω², K_d = 2ω (critically damped),

stepped from rest at the target by the demo's simulator (RK4) until every joint is still (|q̇|
below ``still``).
At rest the plant's equations give τ = G_plant(q), whatever the model's error: that pair
(q, τ) is the measurement. The poses: ``count`` random ones within ``spread`` of the home pose,
inside the model's position limits. On a real device the same fit takes recorded holds (the node
has no hold controller yet).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lagrange_dynamics.demo.simulator import DeviceSimulator
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.identification.gravity import GravityFit, fit_device_gravity
from lagrange_dynamics.model import DeviceSpec

__all__ = ["Holds", "calibrate_gravity", "hold_poses", "simulate_holds"]


@dataclass(frozen=True)
class Holds:
    """Where the device came to rest (K, n) [rad | m], the torques holding it there (K, n)
    [N m | N], the largest |q̇| left at the end, and the longest simulated hold [s]."""

    q: np.ndarray
    effort: np.ndarray
    residual_speed: float
    seconds: float


def hold_poses(model: Device, home: np.ndarray, count: int, spread: float = 0.6, seed: int = 0) -> np.ndarray:
    """(count, n) poses: home + uniform ±spread [rad] (±spread/5 [m] on prismatic joints), inside the limits."""
    rng = np.random.default_rng(seed)
    scale = np.where(model.revolute, spread, spread / 5.0)
    poses = home + rng.uniform(-1.0, 1.0, (count, model.n)) * scale
    lower, upper = model.position_limits[:, 0], model.position_limits[:, 1]
    return np.clip(poses, lower + 0.05 * scale, upper - 0.05 * scale)


def simulate_holds(plant: Device, model: Device, targets: np.ndarray, omega: float = 20.0, step: float = 0.002,
                   seconds: float = 2.0, still: float = 1e-9) -> Holds:
    """Hold ``plant`` at each of ``targets`` (K, n) with the PD above until still (module docstring),
    stepped by the demo's :class:`~.simulator.DeviceSimulator` (RK4, torque held over the step)."""
    kp, kd = omega ** 2, 2.0 * omega
    zero = np.zeros(model.n)
    rest_q, rest_effort, speeds, longest = [], [], [], 0.0
    started = time.monotonic()
    for k, target in enumerate(targets):
        if k and k % 10 == 0:
            elapsed = time.monotonic() - started
            print(f"  calibration: pose {k} of {len(targets)} held, {elapsed:.0f} s so far, about "
                  f"{elapsed / k * (len(targets) - k):.0f} s to go", flush=True)
        sim = DeviceSimulator(plant, target, zero, zero, dt=step)  # no joint controller of its own: ours
        while True:
            sim.step(model.inverse_dynamics(sim.q, zero, kp * (target - sim.q) - kd * sim.qd))  # G + M a at q̇ = 0
            speed = float(np.abs(sim.qd).max())
            if (sim.time >= seconds and speed < still) or sim.time >= 10 * seconds:
                break
        rest_q.append(sim.q)
        rest_effort.append(model.inverse_dynamics(sim.q, zero, kp * (target - sim.q) - kd * sim.qd))
        speeds.append(speed)
        longest = max(longest, sim.time)
    return Holds(np.array(rest_q), np.array(rest_effort), max(speeds), longest)


def calibrate_gravity(plant: Device, model: Device, home: np.ndarray, count: int = 40,
                      seed: int = 0) -> tuple[DeviceSpec, dict[str, GravityFit], Holds]:
    """Holds at ``count`` poses on the plant, then the model's gravity fitted to them."""
    holds = simulate_holds(plant, model, hold_poses(model, home, count, seed=seed))
    spec, fits = fit_device_gravity(model.spec, holds.q, holds.effort)
    return spec, fits, holds


def write_holds_bag(path: Path, joint_names: list[str], holds: Holds, rate_hz: float = 100.0, hold_s: float = 1.0,
                    move_s: float = 0.3, start_ns: int = 1_700_000_000_000_000_000) -> Path:
    """The holds as a recording ``lagrange-calibrate`` reads: /joint_states (position, velocity, and
    the holding torque as ``effort``, as drives report it) at ``rate_hz``, each pose held still for
    ``hold_s`` and reached by a ``move_s`` linear move from the previous one. A sample to try the
    calibration with (doc/hand_controller.md), and its test: the fit from this file equals the demo's."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    from lagrange_dynamics.ros.ros_io import ns_to_time
    step = 1.0 / rate_hz
    message = JointState(name=list(joint_names))
    t = 0.0
    with Ros2McapFile(path) as out:
        out.add_topic("/joint_states", "sensor_msgs/msg/JointState")

        def emit(q: np.ndarray, qd: np.ndarray, effort: np.ndarray) -> None:
            nonlocal t
            stamp = start_ns + int(round(t * 1e9))
            message.header.stamp = ns_to_time(stamp)
            message.position, message.velocity, message.effort = q.tolist(), qd.tolist(), effort.tolist()
            out.write("/joint_states", serialize_message(message), stamp, stamp)
            t += step

        previous_q, previous_effort = holds.q[0], holds.effort[0]
        for q, effort in zip(holds.q, holds.effort):
            moves = int(round(move_s * rate_hz))
            for k in range(1, moves + 1):  # on the way: moving, so never taken for a hold
                a = k / moves
                emit(previous_q + a * (q - previous_q), (q - previous_q) / move_s,
                     previous_effort + a * (effort - previous_effort))
            for _ in range(int(round(hold_s * rate_hz))):
                emit(q, np.zeros_like(q), effort)
            previous_q, previous_effort = q, effort
    return path

