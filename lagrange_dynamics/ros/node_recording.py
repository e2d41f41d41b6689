"""The feedforward node's recording: the writer process, inputs at the time the cycle took them,
outputs at their cycle's time, accepted parameter sets on ``/parameter_events``.

Every message is serialised in the thread that records it and copied into the writer process's
shared-memory ring (recording/writer_process.py): no thread of the node's process works for the
recording. The ring is sized to hold the largest trajectory the node accepts (:func:`ring_bytes_for`).

A part of :class:`~lagrange_dynamics.ros.node.FeedforwardNode` (a mixin: the node sets the
attributes in its ``__init__``), split out of ``node.py`` along this seam.
"""

from __future__ import annotations

import importlib

from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_parameter_events
from rclpy.serialization import serialize_message
from std_msgs.msg import Header, String

from lagrange_dynamics.errors import RecordingError
from lagrange_dynamics.model_record import MODEL_TOPIC_SUFFIX, MODEL_TYPE, ROBOT_DESCRIPTION_TOPIC
from lagrange_dynamics.recording.names import CYCLE_TICKS, CYCLE_TICKS_TYPE, START_PARAMETERS, WATCHDOG_SENDS, \
    WATCHDOG_SENDS_TYPE
from lagrange_dynamics.ros.model_source import ROBOT_DESCRIPTION_QOS
from lagrange_dynamics.ros.ros_io import ns_to_time, qos_profiles_yaml
from lagrange_dynamics.ros.node_parameters import ConfigurationError

__all__ = ["DROPPED_SUFFIX", "NodeRecording", "PARAMETER_EVENTS_TOPIC", "START_PARAMETERS", "WATCHDOG_SENDS",
           "WATCHDOG_SENDS_TYPE", "cycle_tick_bytes", "parameter_event_bytes", "ring_bytes_for", "watchdog_send_bytes"]

DROPPED_SUFFIX = "/dropped"  # ~/joint_trajectory/dropped: trajectories dropped unread (queue full), recorded
PARAMETER_EVENTS_TOPIC = "/parameter_events"  # accepted parameter sets are recorded here (replay applies them)


MIN_RING_BYTES = 16 * 1024 * 1024  # ~10 s of a 1 kHz node's own messages
MAX_RING_BYTES = 256 * 1024 * 1024  # shared memory the node allocates (and locks, with lock_memory) at most


def ring_bytes_for(max_points: int, joints: int) -> int:
    """The writer process's ring [bytes]: room for the largest trajectory the node accepts
    (``max_points`` points of ``joints`` joints with all four fields: (4 (8 + 8 joints) + 8) bytes a
    point, an upper bound of its CDR size) and 8 MiB more, within [16 MiB, 256 MiB]; larger
    trajectories are not recorded (dropped and counted: ``record_dropped``)."""
    largest = max_points * (4 * (8 + 8 * joints) + 8) + 4096
    wanted = max(MIN_RING_BYTES, min(MAX_RING_BYTES, largest + 8 * 1024 * 1024))
    return -(-wanted // 4096) * 4096


def parameter_event_bytes(node_name: str, params: list[Parameter], now_ns: int) -> bytes:
    """The ParameterEvent rclpy publishes for a parameter set of ``node_name`` (its full name),
    stamped ``now_ns``, as rosbags-readable CDR (rclpy pads some messages: codecs/canonical_cdr.py)."""
    from lagrange_dynamics.codecs import canonical_cdr
    event = ParameterEvent(node=node_name, changed_parameters=[p.to_parameter_msg() for p in params])
    event.stamp = ns_to_time(now_ns)
    return canonical_cdr.canonical_cdr(event, "rcl_interfaces/msg/ParameterEvent")


def cycle_tick_bytes(now_ns: int) -> bytes:
    """One ``~/cycle_ticks`` record: a Header stamped ``now_ns``, the time of a timer cycle."""
    return serialize_message(Header(stamp=ns_to_time(now_ns), frame_id="cycle"))


def watchdog_send_bytes(now_ns: int) -> bytes:
    """One ``~/watchdog_sends`` record: a Header stamped ``now_ns``, the time a watchdog output was sent."""
    return serialize_message(Header(stamp=ns_to_time(now_ns), frame_id="watchdog"))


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
                                       split_seconds=self.settings.record_split_s,
                                       ring_bytes=ring_bytes_for(self.settings.max_trajectory_points, self.device.n))
            outputs = [(self.command_pub, "std_msgs/msg/Float64MultiArray"), (self.torque_pub, "sensor_msgs/msg/JointState"),
                       (self.diagnostics_pub, "diagnostic_msgs/msg/DiagnosticArray"),
                       (self.stop_pub, "std_msgs/msg/String")]
            outputs += [(pub, "std_msgs/msg/Float64MultiArray") for _, _, pub in self.arm_pubs]
            for pub, type_name in outputs:
                recorder.add_topic(pub.topic_name, type_name, qos_profiles_yaml([pub.qos_profile]))
            recorder.add_topic(PARAMETER_EVENTS_TOPIC, "rcl_interfaces/msg/ParameterEvent",
                               qos_profiles_yaml([qos_profile_parameter_events]))  # rclpy's own publisher's
            recorder.add_topic(self._watchdog_sends_topic(), WATCHDOG_SENDS_TYPE,  # the outputs' QoS: it is one's time
                               qos_profiles_yaml([self.command_pub.qos_profile]))
            if self.settings.trigger == "timer":
                recorder.add_topic(f"{self.get_fully_qualified_name().rstrip('/')}/{CYCLE_TICKS}", CYCLE_TICKS_TYPE,
                                   qos_profiles_yaml([self.command_pub.qos_profile]))
            self._record_model(recorder)
        except RecordingError as exc:
            raise ConfigurationError(f"record_path: {exc}") from None
        if recorder.renamed:
            self.get_logger().warning(f"{self.settings.record_path} exists: recording to {recorder.path} instead")
        else:
            self.get_logger().info(f"recording to {recorder.path}")
        return recorder

    def _record_model(self, recorder) -> None:
        """The model this run computes with, first in the recording (latched, transient local):
        ``~/model`` (the record replay rebuilds it from, :mod:`lagrange_dynamics.model_record`) and,
        for a URDF model, ``/robot_description`` as robot_state_publisher publishes it."""
        now = self._now_ns()
        latched = qos_profiles_yaml([ROBOT_DESCRIPTION_QOS])
        loaded = self.loaded_model
        topics = [(f"{self.get_fully_qualified_name().rstrip('/')}{MODEL_TOPIC_SUFFIX}", loaded.record)]
        if loaded.urdf:
            topics.append((ROBOT_DESCRIPTION_TOPIC, loaded.urdf))
        for topic, text in topics:
            if text and not recorder.has_topic(topic):
                recorder.add_topic(topic, MODEL_TYPE, latched)
                recorder.write(topic, serialize_message(String(data=text)), now, now)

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
            data = self._canonical.canonical_cdr(msg, type_name)
        else:
            data = serialize_message(msg)
        self.recorder.write(topic, data, now, info.get("source_timestamp") or now)

    def _record_outputs(self, sent, now: int) -> None:
        """Record outputs, already serialised, at the node time of the cycle that made them."""
        for pub, data in sent:
            self.recorder.write(pub.topic_name, data, now, now)

    def _watchdog_sends_topic(self) -> str:
        return f"{self.get_fully_qualified_name().rstrip('/')}/{WATCHDOG_SENDS}"

    def _record_watchdog_send(self, now: int) -> None:
        """Record that a watchdog output was sent at ``now`` (replay stamps its output so)."""
        self.recorder.write(self._watchdog_sends_topic(), watchdog_send_bytes(now), now, now)

    def _record_cycle_tick(self, now: int) -> None:
        """Record that a timer cycle ran at ``now`` (replay runs its cycle there: replay/stepped.py)."""
        self.recorder.write(f"{self.get_fully_qualified_name().rstrip('/')}/{CYCLE_TICKS}", cycle_tick_bytes(now),
                            now, now)

    def _record_parameter_set(self, params: list[Parameter], now: int) -> None:
        """Record an accepted parameter set as the ParameterEvent rclpy publishes for it, on
        /parameter_events, at the node time the controller took it."""
        self.recorder.write(PARAMETER_EVENTS_TOPIC, parameter_event_bytes(self.get_fully_qualified_name(), params, now),
                            now, now)
