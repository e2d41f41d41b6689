"""``lagrange_device_sim``: the simulated device over ROS, like a ros2_control effort interface.

Integrates the plant (:mod:`.simulator`, RK4 at ``rate_hz``) on a timer; publishes
``joint_states`` (position, velocity, effort = applied torque) every step; takes feedforward on
``effort_commands`` (std_msgs/Float64MultiArray, model joint order, held until the next one) and
setpoints for its own PD loop on ``joint_trajectory``, sampled each step exactly as the feedforward
node samples them (the same trajectory code). The plant differs from the model by ``mass_error`` and a ``payload_kg`` on each end link.

Honest about its own rate: every ``diagnostics_period`` it publishes a ``device_sim`` status on
``/diagnostics`` with the states it published per second, the steps it had to drop and the age of
its last setpoint (``setpoint_age_s``, "never" before the first); WARN when it
published fewer than 90 % of ``rate_hz`` (a late timer catches up several steps at once, and the
feedforward it holds is then older than the model assumes) or dropped steps. It logs its start
and, at the end, the rate it achieved.

``thread_priority`` 1–99 puts its threads under SCHED_FIFO, as a real device's own control loop
runs (its firmware, not the machine's other work, decides when a step happens); refused by the OS,
it says so and runs at normal priority. Measured at 1 kHz beside the node and the recorder on the
2-core development machine: 938 and 954 states/s at normal priority, 977 and 989 at priority 30.
"""

from __future__ import annotations

import array
import math
import sys

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics import realtime
from lagrange_dynamics.demo.plant import perturbed_spec
from lagrange_dynamics.demo.simulator import DeviceSimulator, default_gains
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.messages import apply_intake, trajectory_fields, trajectory_intake
from lagrange_dynamics.feedforward.setpoints import SetpointStore
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.resources import default_model_path
from lagrange_dynamics.ros.process import run_node

__all__ = ["DeviceSimNode", "HOME", "RATE_HELD", "main"]

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
RATE_HELD = 0.9  # below this fraction of rate_hz published, the simulator says it fell behind


def HOME(device: Device) -> np.ndarray:
    """The demo's start pose: every arm's second joint at 0.3 rad, the rest at 0."""
    q = np.zeros(device.n)
    for name in device.arms:
        q[device.slices[name].start + 1] = 0.3
    return q


class DeviceSimNode(Node):
    """Raises ValueError/LagrangeError on bad parameters or model."""

    def __init__(self, **kwargs) -> None:
        super().__init__("device_sim", **kwargs)
        d = ParameterDescriptor
        self.declare_parameter("model_file", str(default_model_path()), d(read_only=True, description="device model YAML"))
        self.declare_parameter("rate_hz", 1000.0, d(read_only=True, floating_point_range=[
            FloatingPointRange(from_value=10.0, to_value=20000.0, step=0.0)], description="integration and publish rate"))
        self.declare_parameter("mass_error", 0.1, d(read_only=True, description="plant masses/inertias = model × (1 + this)"))
        self.declare_parameter("payload_kg", 0.05, d(read_only=True, description="point mass on each end link [kg]"))
        self.declare_parameter("payload_offset", [0.0, 0.0, 0.03], d(read_only=True, description="from the end link COM [m]"))
        self.declare_parameter("bandwidth_hz", 4.0, d(read_only=True, description="PD loop bandwidth (0: no PD)"))
        self.declare_parameter("damping", 0.7, d(read_only=True, description="PD damping ratio"))
        self.declare_parameter("kp", [0.0], d(read_only=True, description="PD stiffness per joint [N m/rad | N/m]; "
                                                                            "[0.0] = from bandwidth_hz and the model"))
        self.declare_parameter("kd", [0.0], d(read_only=True, description="PD damping per joint; [0.0] = from damping"))
        self.declare_parameter("command_timeout", 0.05, d(
            read_only=True, description="a feedforward command older than this is dropped to zero [s] (a driver's "
                                        "watchdog: a stalled controller must not leave an old torque applied)"))
        self.declare_parameter("wait_for_command", False, d(
            read_only=True, description="hold the state frozen until the first effort command arrives"))
        self.declare_parameter("diagnostics_period", 1.0, d(read_only=True, floating_point_range=[
            FloatingPointRange(from_value=0.1, to_value=60.0, step=0.0)],
            description="how often the achieved rate is published on /diagnostics [s]"))
        self.declare_parameter("thread_priority", 0, d(read_only=True, integer_range=[
            IntegerRange(from_value=0, to_value=99, step=1)],
            description="0: normal scheduling; 1-99: SCHED_FIFO at this priority (a device's own real-time loop)"))
        p = lambda name: self.get_parameter(name).value  # noqa: E731
        spec = read_device_file(p("model_file"))
        model = Device(spec)
        self.plant = Device(perturbed_spec(spec, p("mass_error"), p("payload_kg"), p("payload_offset")))
        q0 = HOME(model)
        kp, kd = default_gains(model, q0, max(p("bandwidth_hz"), 1e-9), p("damping"))
        if p("bandwidth_hz") <= 0:
            kp, kd = np.zeros_like(kp), np.zeros_like(kd)
        for name, given in (("kp", p("kp")), ("kd", p("kd"))):
            if list(given) != [0.0]:
                if len(given) != model.n:
                    raise ValueError(f"{name}: {len(given)} values for {model.n} joints")
                if name == "kp":
                    kp = np.asarray(given, float)
                else:
                    kd = np.asarray(given, float)
        self.sim = DeviceSimulator(self.plant, q0, kp, kd, 1.0 / p("rate_hz"))
        self.names = list(model.joint_names)
        self.feedforward = np.zeros(model.n)
        self._no_command = np.zeros(model.n)
        self.setpoints = SetpointStore(model)  # the same setpoint rules as the feedforward node
        self.model = model
        self.q0 = q0
        self._frozen = bool(p("wait_for_command"))
        self._dt_ns = int(1e9 / p("rate_hz"))
        self._command_timeout_ns = int(p("command_timeout") * 1e9)
        self._command_ns = 0
        self._sim_ns: int | None = None  # node time the simulation has reached
        self.pub = self.create_publisher(JointState, "joint_states", QOS)
        self.create_subscription(Float64MultiArray, "effort_commands", self._on_command, QOS)
        self.create_subscription(JointTrajectory, "joint_trajectory", self._on_setpoint, QOS)
        self._msg = JointState()
        self._msg.name = self.names
        self.create_timer(1.0 / p("rate_hz"), self._tick)
        self._rate_hz = float(p("rate_hz"))
        self._published = self._dropped = 0  # since the last diagnostics
        self._published_total = self._dropped_total = 0
        self._window_start = self._start = self.get_clock().now().nanoseconds
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(p("diagnostics_period"), self._publish_diagnostics)
        self.get_logger().info(f"simulating {model.n} joints at {self._rate_hz:g} Hz "
                               f"(mass_error {p('mass_error'):g}, payload {p('payload_kg'):g} kg)")
        if p("thread_priority"):
            applied, refused = realtime.apply_realtime(int(p("thread_priority")), [], False)
            if applied:
                self.get_logger().info("real-time: " + "; ".join(applied))
            if refused:
                self.get_logger().warning("real-time refused by the OS, running without it: " + "; ".join(refused))

    def _publish_diagnostics(self) -> None:
        now = self.get_clock().now().nanoseconds
        span = max((now - self._window_start) * 1e-9, 1e-9)
        rate = self._published / span
        behind = rate < RATE_HELD * self._rate_hz or self._dropped > 0
        setpoint_age = self.setpoints.setpoint_age(now)  # seconds since its last trajectory (PD target)
        status = DiagnosticStatus(name="device_sim", hardware_id=self.get_fully_qualified_name())
        status.level = DiagnosticStatus.WARN if behind else DiagnosticStatus.OK
        status.message = (f"fell behind: published {rate:.0f} states/s of {self._rate_hz:g} Hz, dropped "
                          f"{self._dropped} steps" if behind else f"published {rate:.0f} states/s of {self._rate_hz:g} Hz")
        status.values = [KeyValue(key="publish_rate_hz", value=f"{rate:.1f}"),
                         KeyValue(key="rate_hz", value=f"{self._rate_hz:g}"),
                         KeyValue(key="steps_dropped", value=str(self._dropped)),
                         KeyValue(key="window_s", value=f"{span:.3f}"),
                         KeyValue(key="setpoint_age_s", value="never" if setpoint_age is None else f"{setpoint_age:.4f}")]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(msg)
        self._published = self._dropped = 0
        self._window_start = now

    def achieved_rate(self) -> str:
        """The whole run's publish rate, for the log at the end."""
        span = max((self.get_clock().now().nanoseconds - self._start) * 1e-9, 1e-9)
        return (f"published {self._published_total / span:.0f} states/s of {self._rate_hz:g} Hz over {span:.1f} s, "
                f"dropped {self._dropped_total} steps")

    def destroy_node(self) -> None:
        self.get_logger().info(self.achieved_rate())
        super().destroy_node()

    def _on_command(self, msg: Float64MultiArray) -> None:
        if len(msg.data) == len(self.names) and all(map(math.isfinite, msg.data)):
            self.feedforward = np.asarray(msg.data, float)
            self._command_ns = self.get_clock().now().nanoseconds
            self._frozen = False
        else:
            self.get_logger().warning(f"effort_commands: {len(msg.data)} values for {len(self.names)} joints, "
                                      "or non-finite: ignored", throttle_duration_sec=1.0)

    def _on_setpoint(self, msg: JointTrajectory) -> None:
        now = self.get_clock().now().nanoseconds
        measured = (self.sim.q.tolist(), self.sim.qd.tolist())
        try:
            intake = trajectory_intake(trajectory_fields(msg), self.setpoints, now, measured=measured)
            apply_intake(intake, self.setpoints, measured[0], now)
        except StateError as exc:
            self.get_logger().warning(f"joint_trajectory rejected: {exc}", throttle_duration_sec=1.0)

    def _setpoint(self, now: int) -> tuple[np.ndarray, np.ndarray]:
        """The PD target: each arm's trajectory where it has one, else the start pose at rest."""
        q_d, qd_d = self.q0.copy(), np.zeros(self.model.n)
        for name in self.model.arms:
            active = self.setpoints.setpoint_for(name, now)
            if active is None:
                continue
            sp = active.trajectory.sample(now)
            part = self.model.slices[name]
            pick = active.picks[name]
            q_d[part], qd_d[part] = np.asarray(sp.q)[pick], np.asarray(sp.qd)[pick]
        return q_d, qd_d

    def _tick(self) -> None:
        now = self.get_clock().now().nanoseconds
        if self._sim_ns is None or self._frozen:
            self._sim_ns = now
        # Keep simulated time on the wall clock: as many steps as time has passed (a late tick catches up).
        steps = min(max((now - self._sim_ns) // self._dt_ns, 0), 20)
        for _ in range(steps):
            self._sim_ns += self._dt_ns
            q_d, qd_d = self._setpoint(self._sim_ns)
            fresh = self._sim_ns - self._command_ns <= self._command_timeout_ns
            self.sim.step(self.feedforward if fresh else self._no_command, q_d, qd_d)
        if now - self._sim_ns > 20 * self._dt_ns:
            dropped = (now - self._sim_ns) // self._dt_ns
            self._dropped += dropped
            self._dropped_total += dropped
            self._sim_ns = now  # more than 20 steps behind: drop the rest rather than spiral
        msg = self._msg
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.position = array.array("d", self.sim.q.tolist())
        msg.velocity = array.array("d", self.sim.qd.tolist())
        msg.effort = array.array("d", self.sim.applied.tolist())
        self.pub.publish(msg)
        self._published += 1
        self._published_total += 1


def main(argv: list[str] | None = None) -> int:
    return run_node(DeviceSimNode, argv, "lagrange_device_sim")


if __name__ == "__main__":
    sys.exit(main())
