"""The live view's bridge: the feedforward node's topics, as published, to Foxglove over WebSocket.

``lagrange-live`` runs this in a process of its own, never inside the node: the cycle stays clean,
and a viewer that connects, stalls or floods cannot touch it. The bridge subscribes (best effort,
so it never holds a reliable writer back) to what the node takes and sends — joint states, its
``~/torques`` and ``~/effort_commands``, ``/diagnostics``, the hand controller's ``~/<arm>/wrench``
and ``~/<arm>/tool_pose`` — and logs each message's CDR bytes unchanged on a Foxglove channel of
the same topic (``cdr`` encoding, its ``ros2msg`` schema from the installed ``.msg`` files), which
the Foxglove app decodes as it decodes a bag. What the 3D panel and the plots need beside them:

* ``/robot_description`` (std_msgs/String): the device's URDF, with the drawn geometry of
  :func:`lagrange_dynamics.urdf.spec_to_urdf`, sent when a client subscribes and every second;
  Foxglove's URDF layer poses it from the joint states (``jointStates`` control mode).
* ``/lagrange_live/effort_limits`` (JSON): each joint's ``effort_limit`` [N m | N], ``upper`` and
  ``lower``, at 5 Hz: the dashed lines of the layout's torque plots (:mod:`.layout`).

The server is foxglove-sdk's (``foxglove.start_server``: Foxglove's own WebSocket protocol,
``foxglove.sdk.v1``); it runs in the SDK's native threads. ``max_rate_hz`` limits each
forwarded topic (a plot needs no 1 kHz); every message the node sent is still taken, and what is
forwarded is byte for byte what it published.
"""

from __future__ import annotations

import json
import math
import time

import foxglove
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from std_msgs.msg import String

from lagrange_dynamics.recording.schemas import ros2msg_schema

__all__ = ["EFFORT_LIMITS_TOPIC", "LiveBridge", "live_topics"]

EFFORT_LIMITS_TOPIC = "/lagrange_live/effort_limits"
DESCRIPTION_TOPIC = "/robot_description"
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.BEST_EFFORT)


def live_topics(node_name: str, arms: list[str], joint_states: str = "/joint_states") -> dict[str, str]:
    """The topics the bridge forwards → their ROS type: the node ``node_name``'s (``/feedforward``)."""
    base = "/" + node_name.strip("/")
    topics = {joint_states: "sensor_msgs/msg/JointState", f"{base}/torques": "sensor_msgs/msg/JointState",
              f"{base}/effort_commands": "std_msgs/msg/Float64MultiArray",
              "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
    for arm in arms:
        topics[f"{base}/{arm}/wrench"] = "geometry_msgs/msg/WrenchStamped"
        topics[f"{base}/{arm}/tool_pose"] = "geometry_msgs/msg/PoseStamped"
    return topics


def _message_class(type_name: str):
    package, _, name = type_name.split("/")
    module = __import__(f"{package}.msg", fromlist=[name])
    return getattr(module, name)


class LiveBridge:
    """Forward ``topics`` (name → ROS type) from ``node``'s subscriptions to a Foxglove WebSocket server.

    Args:
        node: the rclpy node to subscribe with (spun by the caller).
        urdf: the device's URDF text (``/robot_description``).
        effort_limits: joint name → effort limit [N m | N] (inf: none; not drawn).
        host, port: where the server listens (port 0: any free one; :attr:`port` says which).
        max_rate_hz: at most this many messages per second per topic (0: all).
    """

    def __init__(self, node: Node, topics: dict[str, str], urdf: str, effort_limits: dict[str, float], *,
                 host: str = "127.0.0.1", port: int = 8765, max_rate_hz: float = 0.0) -> None:
        self._node = node
        self._min_gap_ns = int(1e9 / max_rate_hz) if max_rate_hz > 0 else 0
        self.forwarded: dict[str, int] = {topic: 0 for topic in topics}
        self.received: dict[str, int] = {topic: 0 for topic in topics}
        self._last_ns: dict[str, int] = {}
        self._channels: dict[str, foxglove.Channel] = {}
        for topic, type_name in {**topics, DESCRIPTION_TOPIC: "std_msgs/msg/String"}.items():
            schema = foxglove.Schema(name=type_name, encoding="ros2msg", data=ros2msg_schema(type_name).encode())
            self._channels[topic] = foxglove.Channel(topic, schema=schema, message_encoding="cdr")
        limits = {name: float(v) for name, v in effort_limits.items() if math.isfinite(v)}
        self._limits = {"upper": limits, "lower": {name: -v for name, v in limits.items()}}
        limit_schema = {"type": "object", "properties": {side: {"type": "object", "properties": {
            name: {"type": "number"} for name in limits}} for side in ("upper", "lower")}}
        self._channels[EFFORT_LIMITS_TOPIC] = foxglove.Channel(EFFORT_LIMITS_TOPIC, message_encoding="json", schema=
                                                               foxglove.Schema(name="lagrange_live/EffortLimits",
                                                                               encoding="jsonschema",
                                                                               data=json.dumps(limit_schema).encode()))
        self._description = serialize_message(String(data=urdf))
        bridge = self

        class _Listener(foxglove.ServerListener):
            def on_subscribe(self, client, channel) -> None:  # a new viewer gets the URDF at once
                if channel.topic == DESCRIPTION_TOPIC:
                    bridge._channels[DESCRIPTION_TOPIC].log(bridge._description)

        self.server = foxglove.start_server(name="lagrange-live", host=host, port=port, server_listener=_Listener())
        self.port = self.server.port
        for topic, type_name in topics.items():
            node.create_subscription(_message_class(type_name), topic, self._forwarder(topic), VIEW_QOS, raw=True)
        node.create_timer(1.0, lambda: self._channels[DESCRIPTION_TOPIC].log(self._description))
        node.create_timer(0.2, lambda: self._channels[EFFORT_LIMITS_TOPIC].log(self._limits))

    def _forwarder(self, topic: str):
        channel = self._channels[topic]

        def forward(data: bytes) -> None:
            now = time.monotonic_ns()
            self.received[topic] += 1
            if self._min_gap_ns and now - self._last_ns.get(topic, -self._min_gap_ns) < self._min_gap_ns:
                return
            self._last_ns[topic] = now
            channel.log(bytes(data))
            self.forwarded[topic] += 1
        return forward

    def close(self) -> None:
        """Stop the server (clients are disconnected)."""
        self.server.stop()
