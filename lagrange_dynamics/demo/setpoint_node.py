"""``lagrange_setpoint_source``: the demo's sum-of-sines motion as short JointTrajectory windows.

Every 1/``rate_hz`` s it publishes a trajectory stamped now with ``points`` points ``spacing`` s
apart (positions, velocities, accelerations: quintic segments), which each consumer samples at its
own cycle time, as joint_trajectory_controller is fed; a new window replaces the last. The
motion starts at ``start_ns`` (node time; 0 = when the node starts) and holds q0 before that;
``start_ns: -1`` holds q0 until ``start_ns`` is set at run time (``lagrange-demo`` sets it once the
node and the device report the source's setpoints: a start that does not depend on how fast this
machine starts processes and matches DDS participants).
"""

from __future__ import annotations

import math
import sys

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from builtin_interfaces.msg import Duration
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from lagrange_dynamics.demo.setpoints import SumOfSines
from lagrange_dynamics.demo.sim_node import HOME
from lagrange_dynamics.dynamics.device import load_device
from lagrange_dynamics.ros.process import run_node
from lagrange_dynamics.resources import default_model_path

__all__ = ["SetpointSourceNode", "main"]


class SetpointSourceNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("setpoint_source", **kwargs)
        d = ParameterDescriptor
        self.declare_parameter("model_file", str(default_model_path()), d(
            read_only=True, description="device model (YAML or URDF): its joints and home pose"))
        self.declare_parameter("rate_hz", 20.0, d(read_only=True, description="windows per second"))
        self.declare_parameter("points", 51, d(read_only=True, description="points per window (0.5 s look-ahead: "
                                                                           "a stalled consumer still has setpoints)"))
        self.declare_parameter("spacing", 0.01, d(read_only=True, description="time between points [s]"))
        self.declare_parameter("start_ns", 0, d(description="when the motion starts [ns, node time]; 0: now (at "
                                                    "start-up: when this node starts); -1: hold q0 until set at run time (refused once the "
                                                    "motion has started: the setpoint would jump)"))
        self.declare_parameter("amplitude", 0.5, d(read_only=True, description="revolute amplitude [rad]"))
        self.declare_parameter("seed", 0, d(read_only=True, description="random phases and frequencies of the sines"))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        device = load_device(p("model_file"))
        self.motion = SumOfSines(device, HOME(device), amplitude=p("amplitude"), seed=p("seed"))
        self.start_ns = self._checked_start(p("start_ns"))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.pub = self.create_publisher(JointTrajectory, "joint_trajectory",
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self._names = list(device.joint_names)
        self._offsets = np.arange(p("points")) * p("spacing")
        self._offsets_ns = [int(round(offset * 1e9)) for offset in self._offsets]
        self._rate_hz, self._sent, self._started = p("rate_hz"), 0, self.get_clock().now().nanoseconds
        self.create_timer(1.0 / p("rate_hz"), self._tick)
        self.get_logger().info(f"sending {p('points')}-point setpoint windows at {self._rate_hz:g} Hz on "
                               f"{self.pub.topic_name} for {len(self._names)} joints")
        self._tick()

    def _checked_start(self, value) -> int:
        """``start_ns`` as node time [ns], -1 for "not yet"; ValueError naming the field otherwise."""
        if isinstance(value, bool) or not isinstance(value, int) or value < -1:
            raise ValueError(f"start_ns: an integer >= -1 [ns], got {value!r}")
        return self.get_clock().now().nanoseconds if value == 0 else value

    def _on_set_parameters(self, params) -> SetParametersResult:
        starts = [param.value for param in params if param.name == "start_ns"]
        try:
            checked = [self._checked_start(value) for value in starts]
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if checked and 0 <= self.start_ns <= self.get_clock().now().nanoseconds:
            return SetParametersResult(successful=False, reason=(
                f"start_ns: the motion started at {self.start_ns} ns; a new start would make the setpoint jump"))
        if checked:
            self.start_ns = checked[-1]
            self.get_logger().info(f"motion starts at {self.start_ns} ns" if self.start_ns >= 0 else "holding q0")
        return SetParametersResult(successful=True)

    def _tick(self) -> None:
        self.pub.publish(self.window(self.get_clock().now()))
        self._sent += 1

    def window(self, now) -> JointTrajectory:
        """The window stamped ``now`` (an rclpy Time): the motion from there, or q0 at rest before its start."""
        t = -math.inf if self.start_ns < 0 else (now.nanoseconds - self.start_ns) * 1e-9
        msg = JointTrajectory(joint_names=self._names)
        msg.header.stamp = now.to_msg()
        q, qd, qdd = self.motion(np.maximum(0.0, t + self._offsets))  # (points, n) each, in one call
        for k, ns in enumerate(self._offsets_ns):
            msg.points.append(JointTrajectoryPoint(positions=q[k].tolist(), velocities=qd[k].tolist(),
                                                   accelerations=qdd[k].tolist(),
                                                   time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9)))
        return msg

    def destroy_node(self) -> None:
        span = max((self.get_clock().now().nanoseconds - self._started) * 1e-9, 1e-9)
        self.get_logger().info(f"sent {self._sent / span:.1f} windows/s of {self._rate_hz:g} Hz over {span:.1f} s")
        super().destroy_node()


def main(argv: list[str] | None = None) -> int:
    return run_node(SetpointSourceNode, argv, "lagrange_setpoint_source")


if __name__ == "__main__":
    sys.exit(main())
