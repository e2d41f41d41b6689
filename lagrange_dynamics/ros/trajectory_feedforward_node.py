"""``lagrange_trajectory_feedforward``: model effort in every point of a trajectory, for
joint_trajectory_controller.

Topics (relative names; remap as usual):

* in  ``~/joint_trajectory`` (trajectory_msgs/JointTrajectory), from any planner or teleop source;
* out ``~/effort_trajectory`` (trajectory_msgs/JointTrajectory): the same message (header, joint
  names, points, times untouched) with every point's ``effort`` = the model's torque there
  (:mod:`lagrange_dynamics.feedforward.effort_trajectory`), scaled by ``torque_scale`` and clamped to
  the effort limits. Remap it to ``/<jtc>/joint_trajectory``: JTC adds each point's effort to its
  PID output, so the feedback loop stays inside ros2_control and no DDS hop lies inside it;
* out ``/diagnostics`` every ``diagnostics_period``: counts, last rejection, saturations.

A trajectory that the feedforward node would refuse (unknown or partial arms, non-finite values,
outside the model's limits at a point or anywhere on a segment between points, too many points) is
not forwarded: the log and diagnostics say why (ERROR for the limits, WARN for the rest), and JTC
keeps what it had. This node knows no current state, so the lead segment from JTC's state to the
first point is not checked here (:mod:`lagrange_dynamics.feedforward.effort_trajectory`). An empty trajectory (JTC: stop), with or without joint names, is
forwarded as it is. The trajectory is taken as serialised bytes and its point count read from them
first (:mod:`lagrange_dynamics.codecs.trajectory_cdr`): one over ``max_trajectory_points`` is refused before any message
object is built, so a huge one costs milliseconds, and a stop sent after it is not held up.
"""

from __future__ import annotations

import array
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.serialization import deserialize_message
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics.errors import LagrangeError, SetpointLimitError, StateError
from lagrange_dynamics.feedforward.effort_trajectory import point_efforts
from lagrange_dynamics.feedforward.messages import trajectory_fields
from lagrange_dynamics.feedforward.policy import CyclePolicy
from lagrange_dynamics.feedforward.setpoints import SetpointStore
from lagrange_dynamics.ros.model_source import ModelSourceError, declare_model_parameters, load_model
from lagrange_dynamics.ros.process import run_node
from lagrange_dynamics.ros.ros_io import ns_to_time
from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory

__all__ = ["TrajectoryFeedforwardNode", "main"]

PLAIN_HELP = """usage: lagrange_trajectory_feedforward [--ros-args ...]

JointTrajectory in on ~/joint_trajectory; the same trajectory out on ~/effort_trajectory with every
point's effort = the model's torque there (scaled by torque_scale, clamped to the effort limits).
Remap the output to your joint_trajectory_controller, quoting private names:
  -r '~/effort_trajectory:=/arm_controller/joint_trajectory'
Parameters: doc/nodes.md."""

# JTC subscribes ~/joint_trajectory with rclcpp's SystemDefaultsQoS (reliable, volatile, keep last):
# a reliable publisher with a short queue matches it.
TRAJECTORY_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
WARN_THROTTLE_S = 1.0


class TrajectoryFeedforwardNode(Node):
    """JointTrajectory in, the same trajectory with model effort out.

    Raises:
        LagrangeError: an invalid model or parameter at start-up (message names it).
    """

    def __init__(self, node_name: str = "trajectory_feedforward", **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        declare_model_parameters(self)
        d = ParameterDescriptor
        self.declare_parameter("torque_scale", 1.0, d(
            description="factor on every effort before clamping to the model's effort limits",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=2.0, step=0.0)]))
        self.declare_parameter("limit_margin", 0.05, d(
            description="trajectories whose points, or segments between points, leave the model's "
                        "position/velocity/acceleration limits widened by this fraction are refused",
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0, step=0.0)]))
        self.declare_parameter("max_trajectory_points", 50000, d(
            description="trajectories with more points are refused", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=10_000_000, step=1)]))
        self.declare_parameter("diagnostics_period", 1.0, d(
            description="period of /diagnostics [s]", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=60.0, step=0.0)]))
        try:
            loaded = load_model(self)
        except ModelSourceError as exc:
            raise LagrangeError(str(exc)) from None
        self.device, self.model_source = loaded.device, loaded.source
        self.policy = CyclePolicy(self.device, torque_scale=self.get_parameter("torque_scale").value,
                                  limit_margin=self.get_parameter("limit_margin").value)
        self.store = SetpointStore(self.device)
        self.max_points = int(self.get_parameter("max_trajectory_points").value)
        self.lock = threading.Lock()
        self.counts = {"received": 0, "forwarded": 0, "rejected": 0, "saturated_points": 0}
        self.last_rejection = ""
        self._last_warning = -1e9
        self._problems: dict[str, bytes] = {}  # the period's problems and their levels
        self.publisher = self.create_publisher(JointTrajectory, "~/effort_trajectory", TRAJECTORY_QOS)
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.subscription = self.create_subscription(
            JointTrajectory, "~/joint_trajectory", self._on_trajectory, TRAJECTORY_QOS, raw=True,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())
        self.create_timer(float(self.get_parameter("diagnostics_period").value), self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f"{self.device!r} from {self.model_source}: effort for trajectories on "
                               f"{self.subscription.topic_name}, sent on {self.publisher.topic_name}")

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params if p.name in ("torque_scale", "limit_margin")}
        try:
            with self.lock:
                self.policy.configure(**changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _on_trajectory(self, raw: bytes) -> None:
        self.counts["received"] += 1
        try:
            fields = decode_trajectory(raw, self.max_points)  # the point count first: no message built yet
            msg = None
            if fields is None:  # an encoding the numpy reader does not take
                msg = deserialize_message(raw, JointTrajectory)
                fields = trajectory_fields(msg, self.max_points)
            if fields.count == 0 and not fields.joint_names:  # JTC's stop: forwarded as it is
                self.publisher.publish(raw)
                self.counts["forwarded"] += 1
                return
            with self.lock:
                efforts = point_efforts(fields, self.device, self.policy, self.store)
            msg = msg or deserialize_message(raw, JointTrajectory)  # only for a trajectory that is forwarded
        except SetpointLimitError as exc:  # the limits protect the motors: ERROR
            self._reject(str(exc), DiagnosticStatus.ERROR)
            return
        except StateError as exc:
            self._reject(str(exc))
            return
        except Exception as exc:  # noqa: BLE001 - a callback must never die; report instead
            self._reject(f"internal error: {type(exc).__name__}: {exc}")
            return
        for point, effort in zip(msg.points, efforts.effort):
            point.effort = array.array("d", effort)
        saturated = int(efforts.saturated.any(axis=1).sum())
        if saturated:
            self.counts["saturated_points"] += saturated
            self._problem(f"{saturated} points clamped to the effort limits", DiagnosticStatus.WARN)
        self.publisher.publish(msg)
        self.counts["forwarded"] += 1

    def _problem(self, text: str, level: bytes) -> None:
        self._problems[text] = max(level, self._problems.get(text, DiagnosticStatus.OK))

    def _reject(self, reason: str, level: bytes = DiagnosticStatus.WARN) -> None:
        self.counts["rejected"] += 1
        self.last_rejection = reason
        self._problem(f"rejected joint_trajectory: {reason}", level)
        now = time.monotonic()
        if now - self._last_warning >= WARN_THROTTLE_S:
            self._last_warning = now
            text = f"rejected joint_trajectory message (not forwarded): {reason}"
            if level == DiagnosticStatus.ERROR:  # one call site per severity (rclpy's logger refuses a second)
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)

    def _publish_diagnostics(self) -> None:
        found, self._problems = self._problems, {}
        problems = sorted(found, key=lambda text: (-found[text][0], text))  # worst first
        level = max(found.values()) if found else DiagnosticStatus.OK
        values = {**self.counts, "last_rejection": self.last_rejection, "torque_scale": self.policy.torque_scale}
        status = DiagnosticStatus(level=level, name=f"{self.get_name()}: trajectory feedforward",
                                  message="; ".join(problems) or "ok", hardware_id=self.device.name,
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        message = DiagnosticArray(status=[status])
        message.header.stamp = ns_to_time(self.get_clock().now().nanoseconds)
        self.diagnostics_pub.publish(message)


def main(argv: list[str] | None = None) -> int:
    """Run until SIGINT/SIGTERM; exit 0 on a clean stop, 2 on a configuration error."""
    argv = sys.argv if argv is None else argv
    if any(arg in ("-h", "--help") for arg in argv[1:argv.index("--ros-args") if "--ros-args" in argv else None]):
        print(PLAIN_HELP)
        return 0
    return run_node(TrajectoryFeedforwardNode, argv, "lagrange_trajectory_feedforward", executor="single")


if __name__ == "__main__":
    sys.exit(main())
