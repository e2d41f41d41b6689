"""The bulk JointState codec agrees with rosbags and rclpy message by message."""

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from lagrange_dynamics.codecs.joint_state_cdr import JointStateEncoder, decode_joint_states
from lagrange_dynamics.codecs.canonical_cdr import canonical_cdr, rosbags_cdr

STORE = get_typestore(Stores.ROS2_JAZZY)


def _messages(rng, count, names, velocity=True, effort=True):
    for k in range(count):
        msg = JointState(name=names, position=rng.normal(size=len(names)).tolist())
        msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k, 1000 * k
        msg.header.frame_id = "base" if k % 7 == 0 else ""
        if velocity:
            msg.velocity = rng.normal(size=len(names)).tolist()
        if effort:
            msg.effort = rng.normal(size=len(names)).tolist()
        yield msg


@pytest.mark.parametrize("encoding", ["canonical", "fastcdr"])
@pytest.mark.parametrize("velocity, effort", [(True, True), (True, False), (False, False)])
def test_bulk_decode_equals_per_message_decode(encoding, velocity, effort):
    rng = np.random.default_rng(0)
    names = [f"j{i}" for i in range(7)]
    msgs = list(_messages(rng, 300, names, velocity, effort))
    msgs += list(_messages(rng, 20, ["a", "bb"], velocity, effort))  # a second layout, interleaved
    rng.shuffle(msgs)
    if encoding == "canonical":
        raws = [canonical_cdr(m, "sensor_msgs/msg/JointState") for m in msgs]
    else:
        raws = [serialize_message(m) for m in msgs]
    decoded = decode_joint_states(raws)
    assert decoded.errors == {}
    assert sum(len(g.rows) for g in decoded.groups) == len(msgs)
    assert len(decoded.groups) <= 6  # the bulk path took (almost) everything
    for k, msg in enumerate(msgs):
        names, stamp, position, velocity, effort = decoded.row(k)
        assert names == tuple(msg.name)
        assert stamp == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        np.testing.assert_array_equal(position, msg.position)
        np.testing.assert_array_equal(velocity, msg.velocity)
        np.testing.assert_array_equal(effort, msg.effort)


def test_undecodable_message_is_reported_not_raised():
    good = canonical_cdr(JointState(name=["a"], position=[1.0]), "sensor_msgs/msg/JointState")
    decoded = decode_joint_states([good, b"\x00\x01\x00\x00\xff\xff"])
    assert list(decoded.errors) == [1] and "cannot decode JointState" in decoded.errors[1]
    assert decoded.row(0)[2].tolist() == [1.0]


def test_bulk_encode_is_byte_identical_to_rosbags():
    rng = np.random.default_rng(1)
    names = [f"left_joint_{i}" for i in range(1, 7)]
    encoder = JointStateEncoder(names)
    stamps = rng.integers(0, 2**40, 50)
    q, qd, p = rng.normal(size=(3, 50, 6))
    for k, raw in enumerate(encoder.encode(stamps, q, qd, p)):
        msg = JointState(name=names, position=q[k].tolist(), velocity=qd[k].tolist(), effort=p[k].tolist())
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamps[k]), 10**9)
        assert raw == rosbags_cdr(msg, "sensor_msgs/msg/JointState")
        back = STORE.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        np.testing.assert_array_equal(back.effort, p[k])


def test_fast_canonical_joint_state_equals_rosbags_byte_for_byte():
    """The recorder's per-message fast path (templates by layout) against rosbags' serialiser:
    any joint count, names of any length, empty arrays, frame ids, and a layout seen again."""
    rng = np.random.default_rng(7)
    for trial in range(300):
        n = int(rng.integers(0, 14))
        msg = JointState(name=[f"j{k}" * int(rng.integers(1, 4)) for k in range(n)])
        msg.header.frame_id = ("", "base_link", "ü")[trial % 3]
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
        for field in ("position", "velocity", "effort"):
            if rng.random() < 0.7:
                setattr(msg, field, rng.normal(size=n).tolist())
        for _ in range(2):  # a new layout, then the cached template
            assert canonical_cdr(msg, "sensor_msgs/msg/JointState") == rosbags_cdr(msg, "sensor_msgs/msg/JointState")


@pytest.mark.parametrize("n", [1, 6, 7, 12])
def test_effort_commands_in_bulk_equal_rosbags_byte_for_byte_and_rclpy_reads_them(n):
    """(Fast CDR leaves the four padding bytes before the doubles as it found them: rclpy's own bytes
    differ there from message to message, so rclpy is asked to read ours instead.)"""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    from lagrange_dynamics.codecs.float64_array_cdr import EffortCommandEncoder
    store = get_typestore(Stores.ROS2_JAZZY)
    rows = np.random.default_rng(n).normal(size=(5, n)) * 50
    rows[0, 0] = -0.0
    encoded = EffortCommandEncoder(n).encode(rows)
    for row, data in zip(rows, encoded):
        message = store.types["std_msgs/msg/Float64MultiArray"](
            layout=store.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=row)
        assert data == bytes(store.serialize_cdr(message, "std_msgs/msg/Float64MultiArray"))
        back = deserialize_message(data, Float64MultiArray)
        assert list(back.data) == row.tolist() and not back.layout.dim and back.layout.data_offset == 0
