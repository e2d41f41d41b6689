"""The feedforward node in lock step with a simulation of the demo's own, on simulated time.

``lagrange_feedforward_node`` runs as its own process over DDS with ``use_sim_time``: before each
step the simulation publishes ``/clock`` (rosgraph_msgs/Clock) and then the plant's JointState
stamped with the same time, and waits for the node's effort command, which it integrates the
step with. The node's clock, its trajectories, watchdogs, stamp checks and recording all run on
that simulated time, as they would beside Gazebo; the physics does not depend on this machine's
load (a slow step is only slower, never different). No real-time claim is made here
(doc/safety.md has those).
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np

from lagrange_dynamics.demo.processes import demo_env, spawn_node

__all__ = ["ANSWER_TIMEOUT_S", "LockStepNode"]

ANSWER_TIMEOUT_S = 5.0


class LockStepNode:
    """The node with ``params`` (``use_sim_time`` added), its log in ``log``; :meth:`answer` per step.

    Raises RuntimeError when the node does not come up within 20 s or does not answer a state
    within ``ANSWER_TIMEOUT_S``.
    """

    def __init__(self, params: dict, names: list[str], log: Path, start_ns: int = 1_000_000_000) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from trajectory_msgs.msg import JointTrajectory

        env = demo_env()
        self.process = spawn_node("lagrange_feedforward_node", {**params, "use_sim_time": "true"}, {}, env, log)
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)  # cli/demo.py's
        self.node = rclpy.create_node("lockstep_demo", context=self._context)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self._commands: list[np.ndarray] = []
        self.node.create_subscription(Float64MultiArray, "/feedforward/effort_commands",
                                      lambda m: self._commands.append(np.asarray(m.data)), qos)
        self._clock_pub = self.node.create_publisher(Clock, "/clock", qos)
        self._state_pub = self.node.create_publisher(JointState, "/joint_states", qos)
        self._trajectory_pub = self.node.create_publisher(JointTrajectory, "/feedforward/joint_trajectory", qos)
        self._clock = Clock()
        self._state = JointState(name=list(names))
        self.start_ns = start_ns  # simulated time of step 0
        self._tick(start_ns)
        deadline = time.monotonic() + 20.0
        while not (self._state_pub.get_subscription_count() and self._trajectory_pub.get_subscription_count()
                   and self._clock_pub.get_subscription_count()
                   and self.node.count_publishers("/feedforward/effort_commands")):
            if time.monotonic() > deadline or self.process.poll() is not None:
                self.close()
                raise RuntimeError(f"the feedforward node did not come up (its log: {log})")
            self._executor.spin_once(timeout_sec=0.05)
        self._executor.spin_once(timeout_sec=0.3)

    def _tick(self, stamp_ns: int) -> None:
        self._clock.clock.sec, self._clock.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
        self._clock_pub.publish(self._clock)

    def send_trajectory(self, message) -> None:
        """Publish a JointTrajectory to the node (its header stamp on simulated time) and give the
        node's intake a moment of wall time to take it; simulated time does not move meanwhile."""
        self._trajectory_pub.publish(message)
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            self._executor.spin_once(timeout_sec=0.05)

    def answer(self, stamp_ns: int, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """The node's command (n,) for the state (q, q̇) at simulated time ``stamp_ns``."""
        self._tick(stamp_ns)
        state = self._state
        state.header.stamp = self._clock.clock
        state.position, state.velocity = q.tolist(), qd.tolist()
        before = len(self._commands)
        self._state_pub.publish(state)
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while len(self._commands) == before:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the feedforward node did not answer the state at {stamp_ns * 1e-9:.3f} s "
                                   "(simulated time)")
            self._executor.spin_once(timeout_sec=0.01)
        return self._commands[-1]

    def close(self) -> None:
        """Stop the node (SIGINT: it finishes its recording) and leave DDS."""
        import rclpy
        self._executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self._context)
        self.process.send_signal(signal.SIGINT)
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
