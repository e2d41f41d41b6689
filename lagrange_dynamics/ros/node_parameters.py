"""Parameters, settings and the model of the feedforward node.

Declared with descriptors (doc/nodes.md is generated from them), read once at start-up into
:class:`NodeSettings`, and run-time parameter sets validated whole, then applied whole by the
controller (``FeedforwardController.set_parameters``) and recorded for replay.

A part of :class:`~lagrange_dynamics.ros.node.FeedforwardNode` (a mixin: the node sets the
attributes in its ``__init__``), split out of ``node.py`` along this seam.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.parameter import Parameter

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.feedforward import STATE_SOURCES
from lagrange_dynamics.ros.model_source import ModelSourceError, array_parameter, declare_model_parameters, \
    load_model
from lagrange_dynamics.feedforward.controller import RUNTIME_PARAMETERS
from lagrange_dynamics.ros.hand_controller import declare_hand_parameters
from lagrange_dynamics.ros.ros_io import setting_range

__all__ = ["ConfigurationError", "NodeParameters", "NodeSettings", "TRIGGERS"]

TRIGGERS = ("joint_states", "timer")
# Parameters every rclpy node may be given that this node does not declare itself.
FOREIGN_PARAMETERS = ("use_sim_time", "start_type_description_service", "qos_overrides.")


class ConfigurationError(LagrangeError):
    """A parameter or the model file is invalid at start-up (the node exits with this message)."""


def _range(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=low, to_value=high, step=0.0)]


@dataclass(frozen=True)
class NodeSettings:
    """The start-up parameters, validated."""

    model_file: str
    trigger: str
    rate_hz: float
    command_joints: list[str]
    per_arm_commands: bool
    diagnostics_period: float
    record_path: str
    record_split_mb: float
    record_split_s: float
    max_trajectory_points: int
    thread_priority: int
    cpu_affinity: list[int]
    lock_memory: bool


class NodeParameters:
    """Parameters, settings and the model (mixin of FeedforwardNode)."""

    def _undeclared_parameters(self) -> list[tuple[str, str | None]]:
        """Parameters given to the node (params file, command line) that it does not declare, with the
        closest declared name."""
        declared = list(self._parameters)
        given = getattr(self, "_parameter_overrides", {}) or {}
        unknown = []
        for name in given:
            if name in declared or name.startswith(FOREIGN_PARAMETERS):
                continue
            close = difflib.get_close_matches(name, declared, n=1, cutoff=0.6)
            unknown.append((name, close[0] if close else None))
        return unknown

    def _declare_parameters(self) -> None:
        d = ParameterDescriptor
        declare_model_parameters(self)
        declare_hand_parameters(self)
        self.declare_parameter("trigger", "joint_states", d(
            description="what starts a cycle: each joint_states message (lowest latency) or a timer at rate_hz",
            additional_constraints="one of: " + ", ".join(TRIGGERS), read_only=True))
        self.declare_parameter("rate_hz", 1000.0, d(
            description="cycle rate with trigger=timer [Hz]", floating_point_range=_range(1.0, 10000.0),
            read_only=True))
        self.declare_parameter("state_source", "setpoint", d(
            description="setpoint: P = M(q_d) qdd_d + U(q_d, qd_d); measured: P = M(q) qdd_d + U(q, qd)",
            additional_constraints="one of: " + ", ".join(STATE_SOURCES)))
        self.declare_parameter("setpoint_timeout", 0.1, d(
            description="max age of a streaming setpoint before gravity compensation [s]",
            floating_point_range=setting_range("setpoint_timeout")))
        self.declare_parameter("state_timeout", 0.05, d(
            description="max age of the measured joint state before zero torques [s]",
            floating_point_range=setting_range("state_timeout")))
        self.declare_parameter("torque_scale", 1.0, d(
            description="factor on every command before clamping", floating_point_range=setting_range("torque_scale")))
        self.declare_parameter("limit_margin", 0.05, d(
            description="states and setpoints outside the model's position/velocity/acceleration limits, widened "
                        "by this fraction (of the position range, of the bound), are rejected",
            floating_point_range=setting_range("limit_margin")))
        self.declare_parameter("check_state_stamps", True, d(
            description="refuse joint_states whose header.stamp is on the node's clock (non-zero, not in the "
                        "future) and older than state_timeout; false for drivers whose clock is not the node's"))
        self.declare_parameter("max_trajectory_points", 50000, d(
            description="trajectories with more points are refused", read_only=True,
            integer_range=[IntegerRange(from_value=1, to_value=10_000_000, step=1)]))
        self.declare_parameter("thread_priority", 0, d(
            description="0: normal scheduling; 1-99: SCHED_FIFO at this priority for every thread of the node, "
                        "the middleware's included (as ros2_control's controller_manager)", read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=99, step=1)]))
        self.declare_parameter("cpu_affinity", Parameter.Type.INTEGER_ARRAY, d(
            description="cores every thread of the node may run on; unset or empty = any", read_only=True))
        self.declare_parameter("lock_memory", False, d(
            description="mlockall: keep every page of the process in RAM (no page faults in the cycle)",
            read_only=True))
        self.declare_parameter("command_joints", Parameter.Type.STRING_ARRAY, d(
            description="joint order of ~/effort_commands (the controller's 'joints'); unset = model order",
            read_only=True))
        self.declare_parameter("per_arm_commands", False, d(
            description="also publish ~/<arm>/effort_commands, one per arm", read_only=True))
        self.declare_parameter("diagnostics_period", 1.0, d(
            description="period of /diagnostics [s]", floating_point_range=_range(0.05, 60.0), read_only=True))
        self.declare_parameter("record_path", "", d(
            description="record inputs, outputs and diagnostics; empty = off. A .mcap path: one MCAP file; any "
                        "other path (a directory, or ending in /): a rosbag2 bag directory as ros2 bag record -o "
                        "writes it (metadata.yaml + <name>_<k>.mcap). Nothing existing is ever overwritten (a "
                        "free name <stem>_<k> is used)", read_only=True))
        self.declare_parameter("record_split_mb", 0.0, d(
            description="start a new MCAP file after this many MB (0 = never)",
            floating_point_range=_range(0.0, 1e6), read_only=True))
        self.declare_parameter("record_split_s", 0.0, d(
            description="start a new MCAP file after this many seconds (0 = never)",
            floating_point_range=_range(0.0, 1e7), read_only=True))

    def _param(self, name: str):
        return self.get_parameter(name).value

    def _load_model(self) -> Device:
        try:
            loaded = load_model(self)
        except ModelSourceError as exc:
            raise ConfigurationError(str(exc)) from None
        self.model_source = loaded.source
        self.loaded_model = loaded  #: the model as a recording carries it (``record``, ``urdf``)
        return loaded.device

    def _read_settings(self) -> NodeSettings:
        trigger = self._param("trigger")
        if trigger not in TRIGGERS:
            raise ConfigurationError(f"trigger: {trigger!r} is not one of {', '.join(TRIGGERS)}")
        command_joints = array_parameter(self, "command_joints")
        cores = [int(c) for c in array_parameter(self, "cpu_affinity")]
        return NodeSettings(self._param("model_file"), trigger, float(self._param("rate_hz")), command_joints,
                            bool(self._param("per_arm_commands")), float(self._param("diagnostics_period")),
                            str(self._param("record_path")), float(self._param("record_split_mb")),
                            float(self._param("record_split_s")), int(self._param("max_trajectory_points")),
                            int(self._param("thread_priority")), cores, bool(self._param("lock_memory")))

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """One parameter set (``set_parameters_atomically``, or one of ``set_parameters``): validated
        whole, then applied whole by the controller, or refused with nothing changed."""
        for p in params:  # the clock every deadline runs on is chosen once (node.py's docstring)
            if p.name == "use_sim_time" and p.value != self._sim_time:
                return SetParametersResult(successful=False, reason=(
                    f"use_sim_time: fixed at start ({str(self._sim_time).lower()}); restart the node to change it"))
        changes = {p.name: p.value for p in params if p.name in RUNTIME_PARAMETERS}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            with self.lock:
                now = self._now_ns()
                while self._send_watchdog_due_locked(now):  # due under the old deadlines: sent first, as replay
                    now = self._now_ns()
                self.controller.set_parameters(changes)
                if self.recorder is not None:  # at the time the cycle changed: replay applies it there
                    self._record_parameter_set(params, now)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)
