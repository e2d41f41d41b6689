"""Recordings of a known plant for the identification tests: a finite Fourier series per joint
(the classical excitation, exact derivatives) recorded as JointState (position, velocity,
effort = the plant's torque, or what ``torques`` gives) into a real MCAP file."""

from __future__ import annotations

import numpy as np
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from lagrange_dynamics.recording.mcap_file import Ros2McapFile
from lagrange_dynamics.ros.ros_io import ns_to_time

START_NS = 1_700_000_000_000_000_000


def fourier(seed: int, t: np.ndarray, revolute: np.ndarray, harmonics: int = 5, base_hz: float = 0.1):
    """q, q̇, q̈ (N, n) at times t (N,) [s]; prismatic joints at a fifth of the revolute amplitude."""
    rng = np.random.default_rng(seed)
    w = 2 * np.pi * base_hz * np.arange(1, harmonics + 1)
    a, b = rng.uniform(-0.3, 0.3, (2, harmonics, revolute.size))
    size = np.where(revolute, 1.0, 0.2)
    s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
    return ((s @ (a / w[:, None]) - c @ (b / w[:, None])) * size, (c @ a + s @ b) * size,
            (-s @ (a * w[:, None]) + c @ (b * w[:, None])) * size)


def record(path, plant, seed: int, seconds: float = 20.0, rate: float = 250.0, torques=None,
           corrupt=lambda q, qd, tau: None):
    """Write ``plant`` (a Device) moving along ``fourier(seed)`` to ``path``; returns the path.
    torques(t, q, q̇, q̈) → (N, n) replaces the plant's; corrupt(q, q̇, τ) edits the arrays in place."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    q, qd, qdd = fourier(seed, t, plant.revolute)
    tau = plant.inverse_dynamics(q, qd, qdd) if torques is None else torques(t, q, qd, qdd)
    corrupt(q, qd, tau)
    message = JointState(name=list(plant.joint_names))
    with Ros2McapFile(path) as out:
        out.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for k, seconds_k in enumerate(t):
            stamp = START_NS + int(round(seconds_k * 1e9))
            message.header.stamp = ns_to_time(stamp)
            message.position, message.velocity, message.effort = q[k].tolist(), qd[k].tolist(), tau[k].tolist()
            out.write("/joint_states", serialize_message(message), stamp, stamp)
    return path
