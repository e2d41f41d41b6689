"""Real-rclpy test harness: the feedforward node and a peer node in one private context."""

from __future__ import annotations

import contextlib
import gc
import itertools
import time

import numpy as np
import rclpy
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from lagrange_dynamics.ros.node import FeedforwardNode

RELIABLE = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
_names = itertools.count()


GONE_BEFORE_TEARDOWN_S = 2.0  # s: see InProcess.close


@contextlib.contextmanager
def no_collector_pauses():
    """A timed publishing loop of the test process without the garbage collector's pauses.

    A full collection of pytest's heap (every test module, rosbags' typestore, rclpy) took 45-60 ms
    here, measured with ``gc.callbacks``; the loop then caught up in a burst larger than the node's
    queue of 10, and the losses were the peer's, not the node's."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def duration(seconds: float) -> Duration:
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_trajectory(joints, times, positions, velocities=None, accelerations=None, start_ns: int = 0):
    msg = JointTrajectory()
    msg.joint_names = list(joints)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(start_ns, 1_000_000_000)
    for k, t in enumerate(times):
        point = JointTrajectoryPoint(time_from_start=duration(t))
        point.positions = [float(v) for v in positions[k]]
        if velocities is not None:
            point.velocities = [float(v) for v in velocities[k]]
        if accelerations is not None:
            point.accelerations = [float(v) for v in accelerations[k]]
        msg.points.append(point)
    return msg


def matched_publisher(node_name: str, msg_type, topic: str):
    """For a helper process: rclpy up, a node and a RELIABLE publisher that a subscriber has matched."""
    rclpy.init()
    node = rclpy.create_node(node_name)
    pub = node.create_publisher(msg_type, topic, RELIABLE)
    while pub.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    return node, pub


def joint_state(names, q, qd=None) -> JointState:
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(v) for v in q]
    if qd is not None:
        msg.velocity = [float(v) for v in qd]
    return msg


class Peer:
    """A test node that talks to a feedforward node over DDS (in process or in another process)."""

    def __init__(self, context: Context, node_name: str = "feedforward", extra_nodes=()) -> None:
        self.node = rclpy.create_node(f"peer_{next(_names)}", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        for node in extra_nodes:
            self.executor.add_node(node)
        base = f"/{node_name}"
        self.state_pub = self.node.create_publisher(JointState, "/joint_states", RELIABLE)
        self.trajectory_pub = self.node.create_publisher(JointTrajectory, f"{base}/joint_trajectory", RELIABLE)
        self.commands: list[list[float]] = []
        self.torques: list[JointState] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.arm_commands: dict[str, list[list[float]]] = {}
        self.node.create_subscription(Float64MultiArray, f"{base}/effort_commands",
                                      lambda m: self.commands.append(list(m.data)), RELIABLE)
        self.torque_times: list[float] = []  # time.monotonic() at receipt of each torques message
        self.node.create_subscription(JointState, f"{base}/torques", self._on_torques, RELIABLE)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self.diagnostics.append, RELIABLE)
        self._base = base

    def _on_torques(self, msg: JointState) -> None:
        self.torques.append(msg)
        self.torque_times.append(time.monotonic())

    def listen_arm(self, arm: str) -> None:
        self.arm_commands[arm] = []
        self.node.create_subscription(Float64MultiArray, f"{self._base}/{arm}/effort_commands",
                                      lambda m: self.arm_commands[arm].append(list(m.data)), RELIABLE)

    def spin_until(self, condition, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_connected(self, timeout: float = 10.0) -> None:
        ok = self.spin_until(lambda: self.state_pub.get_subscription_count() > 0
                             and self.trajectory_pub.get_subscription_count() > 0
                             and self.node.count_publishers(f"{self._base}/torques") > 0, timeout)
        assert ok, "feedforward node not discovered"
        self.spin_for(0.2)

    def exchange(self, names, q, qd=None, timeout: float = 5.0) -> tuple[list[float], JointState]:
        """Publish one JointState; return the reply (command, torques) whose q is ours (measured mode) or the next."""
        before_c, before_t = len(self.commands), len(self.torques)
        self.state_pub.publish(joint_state(names, q, qd))
        assert self.spin_until(lambda: len(self.commands) > before_c and len(self.torques) > before_t, timeout), \
            "no reply to a joint state"
        return self.commands[-1], self.torques[-1]

    def first_answer(self, names, q, qd=None, timeout: float = 10.0) -> JointState:
        """Publish this state until the node answers one (discovery done both ways); that answer's ~/torques."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.state_pub.publish(joint_state(names, q, qd))
            if self.spin_until(lambda: self.torques, timeout=0.1):
                return self.torques[-1]
        raise AssertionError("the node never answered a joint state")

    def now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def latest_status(self):
        assert self.diagnostics, "no diagnostics received"
        return self.diagnostics[-1].status[0]

    def destroy(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def status_values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


class InProcess:
    """FeedforwardNode(**params) + Peer in a private context."""

    def __init__(self, **params) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        try:
            self.ff = FeedforwardNode(context=self.context,
                                      parameter_overrides=overrides)
        except Exception:
            rclpy.try_shutdown(context=self.context)
            raise
        try:
            self.ff.start()
        except Exception:
            self.ff.close()
            self.ff.destroy_node()
            rclpy.try_shutdown(context=self.context)
            raise
        self.peer = Peer(self.context, extra_nodes=[self.ff])
        self.peer.wait_connected()
        self.device = self.ff.device
        self.names = list(self.device.joint_names)
        self._warm_up()

    def _warm_up(self) -> None:
        """Publish states until one is answered: then the node's reader has matched our writer too."""
        for _ in range(100):
            self.peer.state_pub.publish(joint_state(self.names, [0.0] * len(self.names)))
            if self.peer.spin_until(lambda: self.peer.torques, timeout=0.1):
                break
        else:
            raise AssertionError("the node never answered a joint state")
        self.peer.spin_for(0.1)
        self.zero_commands_at_start = self.ff.controller.counters.zero_commands
        for received in (self.peer.commands, self.peer.torques, self.peer.diagnostics):
            received.clear()

    def close(self) -> None:
        self.peer.destroy()
        helpers = {child.node_name for child in (self.ff.trajectory_sub, self.ff.hand.intake) if child is not None}
        self.ff.close()
        # The node's destroy_node ends this context's DDS participant. ff.close() has just ended the
        # node's intake processes (trajectories, wrenches): every crash seen (a
        # segfault in destroy_node, about once in five full runs; doc/ecosystem_notes.md) was this
        # teardown, and rmw_fastrtps#478/#717 describe participants or listeners destroyed while
        # discovery events arrive. The intake children now leave the graph saying goodbye, so the
        # teardown waits until this participant has seen them all leave (bounded), not a fixed time.
        deadline = time.monotonic() + GONE_BEFORE_TEARDOWN_S
        while time.monotonic() < deadline and helpers & {name for name, _ in self.ff.get_node_names_and_namespaces()}:
            time.sleep(0.01)
        self.ff.destroy_node()
        rclpy.try_shutdown(context=self.context)


def interpolation_reference(t: float, T: float, start, end, order: int) -> np.ndarray:
    """Independent segment interpolation: solve the boundary conditions for the polynomial.

    start/end: (q, qd, qdd) rows (m,) each; order 1 uses q, 3 uses q and qd, 5 all three.
    Returns (3, m): q, qd, qdd at t.
    """
    def rows(s: float) -> np.ndarray:
        return np.array([[1, s, s ** 2, s ** 3, s ** 4, s ** 5], [0, 1, 2 * s, 3 * s ** 2, 4 * s ** 3, 5 * s ** 4],
                         [0, 0, 2, 6 * s, 12 * s ** 2, 20 * s ** 3]], float)
    used = {1: 1, 3: 2, 5: 3}[order]
    A = np.vstack([rows(0.0)[:used, :order + 1], rows(T)[:used, :order + 1]])
    b = np.vstack([np.asarray(start[:used]), np.asarray(end[:used])])
    coef = np.linalg.solve(A, b)
    return rows(t)[:, :order + 1] @ coef
