"""The hand controller's ROS side of ``lagrange_feedforward_node``: compensation mode parameters,
force feedback wrenches in, tool poses out.

* parameters ``mode`` (``feedforward`` | ``compensation``), ``compensation_gravity``,
  ``compensation_friction``, ``compensation_coriolis``, ``compensation_inertia`` (gains in [0, 1]),
  ``friction_band``, ``acceleration_cutoff_hz``, ``wrench_timeout``, ``force_feedback_scale``,
  ``max_wrench_force``, ``max_wrench_torque``, ``tool_pose_rate_hz`` — all but the rate can change
  at run time (:mod:`lagrange_dynamics.feedforward.compensation` says what each does);
* in  ``~/<arm>/wrench`` (geometry_msgs/WrenchStamped): the remote side's force at the arm's tool
  point, in the frame its ``header.frame_id`` names — the arm's base frame or its tool frame (for
  the default device ``left_base`` / ``left_tool``; for a URDF the base and tip links). An
  auxiliary input must never take the cycle's time: wrenches are taken in a child process of the
  node's own (:mod:`.wrench_intake`), which hands the newest of each arm to the cycle through shared
  memory (latest value only: a history of one). Each cycle reads each arm's slot once (no callback,
  no thread in the node process), checks a new wrench
  (:meth:`~lagrange_dynamics.feedforward.FeedforwardController.set_wrench`: frame, bounds, finite,
  and its ``header.stamp`` aged like a state's) and records it, with its bytes as received, at that
  cycle's time, so that replay applies it where the node did. Wrenches replaced by a newer one
  before a cycle took them are counted (``wrenches_superseded``), not lost silently; QoS overrides
  (``qos_overrides./<ns>/<node>/<arm>/wrench.subscription.*``) apply as to any subscription of the node;
* out ``~/<arm>/tool_pose`` (geometry_msgs/PoseStamped) at ``tool_pose_rate_hz``: the tool frame
  in the arm's base frame, from the newest measured state (what a teleoperation pipeline maps to
  the remote robot's target).
"""

from __future__ import annotations

import math
import sys

import numpy as np
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.qos import QoSProfile, ReliabilityPolicy

from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.compensation import CompensationGains
from lagrange_dynamics.feedforward.controller import GAIN_PARAMETERS, MODES
from lagrange_dynamics.latest_slots import PAYLOAD_BYTES
from lagrange_dynamics.ros.child_node import enclave_arguments, overridden_qos, qos_fields
from lagrange_dynamics.ros.ros_io import ns_to_time, setting_range
from lagrange_dynamics.ros.wrench_intake import TYPE_NAME, WrenchIntake

__all__ = ["GAIN_PARAMETERS", "HandControllerIO", "WRENCH_QOS", "declare_hand_parameters", "matrix_to_quaternion"]

WRENCH_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)  # latest value only


def _range(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=low, to_value=high, step=0.0)]


def declare_hand_parameters(node) -> None:
    """Declare the hand controller's parameters on ``node``."""
    d = ParameterDescriptor
    node.declare_parameter("mode", "feedforward", d(
        description="feedforward: the model torque of the setpoints (a robot following a planner); compensation: "
                    "a hand controller, every arm's weight (and, with their gains, friction, Coriolis forces and "
                    "inertia) compensated from the measured state alone, no setpoints needed",
        additional_constraints="one of: " + ", ".join(MODES)))
    for term, default, what in (("gravity", 1.0, "G(q)"), ("friction", 0.0, "friction (Coulomb smoothed)"),
                                ("coriolis", 0.0, "C(q, q̇) q̇"), ("inertia", 0.0, "M(q) q̈̂ (q̈̂ filtered)")):
        node.declare_parameter(f"compensation_{term}", default, d(
            description=f"compensation mode: gain on {what}", floating_point_range=setting_range(f"compensation_{term}")))
    node.declare_parameter("friction_band", 0.01, d(
        description="compensation: the Coulomb term ramps from −1 to 1 over ±this velocity [rad/s | m/s] "
                    "instead of switching sign (no chatter at rest)", floating_point_range=setting_range("friction_band")))
    node.declare_parameter("acceleration_cutoff_hz", 20.0, d(
        description="compensation: cut-off of the causal filtered derivative giving q̈̂ from q̇ [Hz]",
        floating_point_range=setting_range("acceleration_cutoff_hz")))
    node.declare_parameter("wrench_timeout", 0.1, d(
        description="a wrench older than this is dropped, WARN [s]", floating_point_range=setting_range("wrench_timeout")))
    node.declare_parameter("force_feedback_scale", 1.0, d(
        description="factor on J(q)ᵀ w, the force feedback torque", floating_point_range=setting_range("force_feedback_scale")))
    node.declare_parameter("max_wrench_force", 50.0, d(
        description="wrenches with |force| above this are refused [N]", floating_point_range=setting_range("max_wrench_force")))
    node.declare_parameter("max_wrench_torque", 5.0, d(
        description="wrenches with |torque| above this are refused [N m]", floating_point_range=setting_range("max_wrench_torque")))
    node.declare_parameter("tool_pose_rate_hz", 0.0, d(
        description="publish ~/<arm>/tool_pose at this rate [Hz]; 0 = off", read_only=True,
        floating_point_range=_range(0.0, 1000.0)))


def gains_from(node) -> CompensationGains:
    """CompensationGains from the node's parameters (ValueError naming a bad one); GAIN_PARAMETERS
    are in CompensationGains' order."""
    return CompensationGains(*(float(node.get_parameter(name).value) for name in GAIN_PARAMETERS))


def matrix_to_quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (3, 3), w ≥ 0 (Shepperd's method)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0.0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    x, y, z, w = (float(v) for v in q)
    return (-x, -y, -z, -w) if w < 0.0 else (x, y, z, w)


class HandControllerIO:
    """Wrench subscriptions and tool pose publishers of a FeedforwardNode (module docstring)."""

    def __init__(self, node, qos) -> None:
        self.node = node
        self._qos = qos
        device = node.device
        self.pose_pubs = {}
        self.rate_hz = float(node.get_parameter("tool_pose_rate_hz").value)
        if self.rate_hz > 0.0:
            self.pose_pubs = {arm: node.create_publisher(PoseStamped, f"~/{arm}/tool_pose", qos)
                              for arm in device.arms}
        self._pose = PoseStamped()
        self.intake: WrenchIntake | None = None  #: the child taking the wrenches, once :meth:`start` made it
        self.subscriptions: dict[str, _WrenchTopic] = {}  # arm → its topic (as the recorder names it)

    def children(self) -> list:
        """The children :meth:`start` started (the wrench intake), for :func:`~lagrange_dynamics.ros.child_node.wait_until_running`."""
        return [] if self.intake is None else [self.intake]

    def start(self) -> None:
        """Start the wrench intake child and the pose timer (in the node's start-up, before the states are subscribed)."""
        node = self.node
        topics = {arm: node.resolve_topic_name(f"~/{arm}/wrench") for arm in node.device.arms}
        qos = {arm: qos_fields(overridden_qos(node, topic, WRENCH_QOS)) for arm, topic in topics.items()}
        self.subscriptions = {arm: _WrenchTopic(topic) for arm, topic in topics.items()}
        self.intake = WrenchIntake(f"{node.get_name()}_wrench_intake", node.get_namespace(), topics, qos,
                                   node.get_logger(), enclave_arguments(sys.argv), owner=node.get_name())
        # on the node's timer clock (steady unless use_sim_time): a step of the system clock moves neither
        node.create_timer(0.2, self.intake.poll, clock=node.timer_clock)  # dead or hung: ERROR, restarted
        if self.pose_pubs:
            node.create_timer(1.0 / self.rate_hz, self._publish_poses, clock=node.timer_clock)

    def close(self) -> None:
        """Stop the intake child (it leaves the DDS graph). Idempotent."""
        if self.intake is not None:
            self.intake.close()

    @property
    def received(self) -> dict[str, int]:
        """Wrenches the intake child received, per arm."""
        return self.intake.received if self.intake is not None else {arm: 0 for arm in self.node.device.arms}

    @property
    def superseded(self) -> int:
        """Wrenches received but replaced by a newer one before a cycle took them."""
        return self.intake.superseded if self.intake is not None else 0

    def take_wrenches(self, now_ns: int) -> None:
        """In the cycle, under the controller lock: hand each arm's newest wrench (read from its slot) to
        the controller at ``now_ns`` (refused ones are named and counted) and record it, with its bytes
        as received, at that time, as replay applies it."""
        intake = self.intake
        if intake is None:
            return
        node = self.node
        for index, arm in enumerate(intake.arms):
            wrench = intake.take(index)
            if wrench is None:
                continue
            if wrench.oversize:
                node._reject("wrench", f"{arm}: a message of {wrench.oversize} bytes, more than the "
                                       f"{PAYLOAD_BYTES} a wrench may have (its header.frame_id is too long)")
                continue
            try:
                node.controller.set_wrench(arm, wrench.force, wrench.torque, wrench.frame_id, now_ns, wrench.stamp_ns)
            except StateError as exc:
                node._reject("wrench", f"{arm}: {exc}")
            if node.recorder is not None:  # every wrench a cycle took is recorded, refused ones included
                node._record_input(self.subscriptions[arm], TYPE_NAME, wrench.cdr,
                                   {"source_timestamp": wrench.source_timestamp}, now_ns)

    def _publish_poses(self) -> None:
        node = self.node
        with node.lock:
            measured = node.controller.measured
        if measured is None:
            return
        q = measured[0]
        stamp = ns_to_time(node.get_clock().now().nanoseconds)
        for arm, pub in self.pose_pubs.items():
            chain = node.device.arms[arm]
            pose = chain.tool_pose(np.asarray(q[node.device.slices[arm]]), "base")
            msg = self._pose
            msg.header.stamp, msg.header.frame_id = stamp, chain.spec.base_frame_name
            p, o = msg.pose.position, msg.pose.orientation
            p.x, p.y, p.z = (float(v) for v in pose[:3, 3])
            o.x, o.y, o.z, o.w = matrix_to_quaternion(pose[:3, :3])
            pub.publish(msg)


class _WrenchTopic:
    """An arm's wrench topic as the recorder names inputs (``topic_name``, as a subscription has it)."""

    def __init__(self, topic_name: str) -> None:
        self.topic_name = topic_name
