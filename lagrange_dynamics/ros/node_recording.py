"""The feedforward node's recording: the writer process, inputs at the time the cycle took them,
outputs at their cycle's time, accepted parameter sets on ``/parameter_events``.

A part of :class:`~lagrange_dynamics.ros.node.FeedforwardNode` (a mixin: the node sets the
attributes in its ``__init__``), split out of ``node.py`` along this seam.
"""

from __future__ import annotations

import importlib

from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_parameter_events
from rclpy.serialization import serialize_message

from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.ros.ros_io import ns_to_time, qos_profiles_yaml
from lagrange_dynamics.ros.node_parameters import ConfigurationError

__all__ = ["DROPPED_SUFFIX", "NodeRecording", "PARAMETER_EVENTS_TOPIC"]

DROPPED_SUFFIX = "/dropped"  # ~/joint_trajectory/dropped: trajectories dropped unread (queue full), recorded
PARAMETER_EVENTS_TOPIC = "/parameter_events"  # accepted parameter sets are recorded here (replay applies them)


class NodeRecording:
    """The node's recording (mixin of FeedforwardNode)."""

    def _start_recorder(self):
        """The recorder (a writer process: recording/writer_process.py), or None with recording off (then
        mcap and rosbags are never imported)."""
        if not self.settings.record_path:
            return None
        try:
            importlib.import_module("mcap")  # the writer process needs it: say so now, at start-up
            from lagrange_dynamics.recording.writer_process import RecorderProcess
            from lagrange_dynamics.codecs import canonical_cdr
        except ImportError as exc:
            raise ConfigurationError(
                f"record_path is set but recording needs the Python package '{exc.name}' ({exc}): "
                "pip install mcap rosbags") from None
        self._canonical = canonical_cdr
        try:
            recorder = RecorderProcess(self.settings.record_path, split_bytes=int(self.settings.record_split_mb * 1e6),
                                       split_seconds=self.settings.record_split_s)
            outputs = [(self.command_pub, "std_msgs/msg/Float64MultiArray"), (self.torque_pub, "sensor_msgs/msg/JointState"),
                       (self.diagnostics_pub, "diagnostic_msgs/msg/DiagnosticArray")]
            outputs += [(pub, "std_msgs/msg/Float64MultiArray") for _, _, pub in self.arm_pubs]
            for pub, type_name in outputs:
                recorder.add_topic(pub.topic_name, type_name, qos_profiles_yaml([pub.qos_profile]))
            recorder.add_topic(PARAMETER_EVENTS_TOPIC, "rcl_interfaces/msg/ParameterEvent",
                               qos_profiles_yaml([qos_profile_parameter_events]))  # rclpy's own publisher's
        except RecordingError as exc:
            raise ConfigurationError(f"record_path: {exc}") from None
        if recorder.renamed:
            self.get_logger().warning(f"{self.settings.record_path} exists: recording to {recorder.path} instead")
        else:
            self.get_logger().info(f"recording to {recorder.path}")
        return recorder

    def _record_input(self, subscription, type_name: str, msg, info: dict, now: int, suffix: str = "") -> None:
        """Record an input: a message, or its serialised bytes as received (trajectories), on the
        subscription's topic (+ ``suffix``: trajectories dropped unread)."""
        topic = subscription.topic_name + suffix
        if not self.recorder.has_topic(topic):  # the publishers' offered QoS, as rosbag2 records it
            offered = [endpoint.qos_profile for endpoint in self.get_publishers_info_by_topic(topic)]
            self.recorder.add_topic(topic, type_name, qos_profiles_yaml(offered))
        if isinstance(msg, (bytes, memoryview)):
            data = msg
        elif self._canonical.needs_canonical_cdr(msg, type_name):
            data = lambda: self._canonical.canonical_cdr(msg, type_name)  # noqa: E731 - in the writer thread
        else:
            data = lambda: serialize_message(msg)  # noqa: E731 - in the writer thread (rclpy gave us this object)
        self.recorder.write(topic, data, now, info.get("source_timestamp") or now)

    def _record_outputs(self, sent, now: int) -> None:
        """Record outputs, already serialised, at the node time of the cycle that made them."""
        for pub, data in sent:
            self.recorder.write(pub.topic_name, data, now, now)

    def _record_parameter_set(self, params: list[Parameter], now: int) -> None:
        """Record an accepted parameter set as the ParameterEvent rclpy publishes for it, on
        /parameter_events, at the node time the controller took it."""
        event = ParameterEvent(node=self.get_fully_qualified_name(),
                               changed_parameters=[p.to_parameter_msg() for p in params])
        event.stamp = ns_to_time(now)
        self.recorder.write(PARAMETER_EVENTS_TOPIC, self._canonical.canonical_cdr(event, "rcl_interfaces/msg/ParameterEvent"),
                            now, now)  # rosbags-readable bytes (rclpy pads some messages: codecs/canonical_cdr.py)
