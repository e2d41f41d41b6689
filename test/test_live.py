"""lagrange-live (issue 18 point 1): the node's topics served to Foxglove over its WebSocket protocol.

The node and lagrange-live run as processes, over real DDS; a real WebSocket client speaks
Foxglove's protocol (``foxglove.sdk.v1``: serverInfo and advertise as JSON, subscribe,
binary message data) and decodes what it receives: it must equal what the node published. The
URDF's drawn geometry (issue 18 point 2) must join the joints it hangs between.
"""

import json
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from ros_harness import joint_state
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_safety_process import running_node

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.model import rpy_to_matrix
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.urdf import spec_to_urdf

websockets = pytest.importorskip("websockets.sync.client")
LIVE = Path(sys.executable).parent / "lagrange-live"
DEVICE = load_device(default_model_path())
NAMES = list(DEVICE.joint_names)


def start_live(tmp_path) -> tuple[subprocess.Popen, int]:
    process = subprocess.Popen([str(LIVE), "--port", "0", "--layout", str(tmp_path / "layout.json"), "--report", "0"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    found = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
    assert found, line + process.stderr.read()
    return process, int(found.group(1))


def test_a_foxglove_client_receives_what_the_node_published(tmp_path, peer):
    live, port = start_live(tmp_path)
    try:
        with running_node(tmp_path, peer, "state_timeout: 1.0"), \
                websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"]) as ws:
            channels, info = {}, None
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and not {"/feedforward/torques", "/robot_description"} <= set(channels):
                frame = json.loads(ws.recv(timeout=5))
                if frame["op"] == "serverInfo":
                    info = frame
                elif frame["op"] == "advertise":
                    channels.update({c["topic"]: c for c in frame["channels"]})
            assert info is not None and info["name"] == "lagrange-live"
            # view only: no client publish, services, parameters or assets; nothing a browser sends
            # reaches the node (the bridge has no DDS publisher at all)
            assert info["capabilities"] == []
            torques = channels["/feedforward/torques"]
            assert (torques["encoding"], torques["schemaName"], torques["schemaEncoding"]) == \
                ("cdr", "sensor_msgs/msg/JointState", "ros2msg")
            assert "float64[] effort" in torques["schema"]
            wanted = ["/feedforward/torques", "/robot_description", "/lagrange_live/effort_limits",
                      "/feedforward/effort_commands", "/diagnostics"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": k, "channelId": channels[topic]["id"]} for k, topic in enumerate(wanted)]}))
            got: dict[str, list[bytes]] = {topic: [] for topic in wanted}
            rng = np.random.default_rng(5)
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and not (len(got["/feedforward/torques"]) >= 20 and all(got.values())):
                peer.state_pub.publish(joint_state(NAMES, rng.uniform(-0.3, 0.3, 12), np.zeros(12)))
                peer.spin_for(0.01)
                try:
                    while True:
                        frame = ws.recv(timeout=0.01)
                        if isinstance(frame, bytes):
                            assert frame[0] == 0x01  # message data: subscription id, log time, payload
                            subscription, _log_time = struct.unpack_from("<IQ", frame, 1)
                            got[wanted[subscription]].append(frame[13:])
                except TimeoutError:
                    pass
            peer.spin_for(0.3)
    finally:
        live.terminate()
        out, err = live.communicate(timeout=10)
    assert live.returncode == 0, err
    assert "Traceback" not in err and "forwarded" in out
    assert all(got.values()), {topic: len(v) for topic, v in got.items()}
    # byte for byte what the node published: each decodes to a message the peer received from the node
    published = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in peer.torques}
    served = [deserialize_message(raw, JointState) for raw in got["/feedforward/torques"]]
    matched = [m for m in served if (m.header.stamp.sec, m.header.stamp.nanosec) in published]
    assert len(matched) >= 0.9 * len(served) >= 18
    for m in matched:
        node_msg = published[(m.header.stamp.sec, m.header.stamp.nanosec)]
        assert list(m.effort) == list(node_msg.effort) and list(m.position) == list(node_msg.position)
        assert list(m.name) == NAMES
    urdf = deserialize_message(got["/robot_description"][0], String).data
    assert urdf == spec_to_urdf(read_device_file(default_model_path())) and "<visual>" in urdf
    limits = json.loads(got["/lagrange_live/effort_limits"][0])
    assert limits["upper"]["left_joint_1"] == DEVICE.effort_limit[0] == -limits["lower"]["left_joint_1"]
    layout = json.loads((tmp_path / "layout.json").read_text())
    text = json.dumps(layout)
    for topic in ("/feedforward/torques.effort[0]", "/lagrange_live/effort_limits.upper.right_joint_6",
                  "/robot_description", "/joint_states", "/feedforward/left/tool_pose"):
        assert topic in text, topic  # the layout names what the bridge serves


def test_the_drawn_links_join_their_joints():
    """Issue 18 point 2: each link's cylinder runs from its joint to the next joint (the child
    joint's origin in the link frame); each joint has a sphere; each tool frame its handle."""
    from urdf_parser_py.urdf import URDF
    robot = URDF.from_xml_string(spec_to_urdf(read_device_file(default_model_path())))
    child_joint = {j.parent: j for j in robot.joints}
    cylinders = 0
    for link in robot.links:
        shapes = [type(v.geometry).__name__ for v in link.visuals]
        if link.name.endswith("_tool"):
            assert shapes == ["Sphere"], link.name
            continue
        if "_link_" not in link.name:
            continue
        assert shapes[0] == "Sphere" and link.visuals[0].origin.xyz == [0.0, 0.0, 0.0]
        end = np.asarray(child_joint[link.name].origin.xyz)
        if len(shapes) == 1:
            assert np.linalg.norm(end) < 1e-6, link.name  # the next joint is here: nothing to draw between
            continue
        cylinder = link.visuals[1]
        axis = rpy_to_matrix(cylinder.origin.rpy) @ np.array([0.0, 0.0, 1.0])
        centre, half = np.asarray(cylinder.origin.xyz), cylinder.geometry.length / 2
        np.testing.assert_allclose(centre - half * axis, 0.0, atol=1e-12)
        np.testing.assert_allclose(centre + half * axis, end, atol=1e-12)
        cylinders += 1
    assert cylinders >= 6
