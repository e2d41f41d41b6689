"""Trajectory intake below the node: the numpy CDR reader against rclpy's decoder, and the take
through rcl with the GIL released against rclpy's own take, over real DDS (issue 9 rule 4)."""

import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message, serialize_message
from ros_harness import RELIABLE, make_trajectory
from trajectory_msgs.msg import JointTrajectory

from lagrange_dynamics.errors import StateError
from lagrange_dynamics.feedforward.messages import trajectory_fields
from lagrange_dynamics.ros.serialized_take import load_error
from lagrange_dynamics.ros.side_participant import SideParticipant
from lagrange_dynamics.ros.trajectory_cdr import decode_trajectory


def random_trajectory(rng, m: int, count: int, velocities: bool, accelerations: bool, effort: bool, frame: str):
    def block():
        return rng.normal(size=(count, m))
    msg = make_trajectory([f"joint_{k}" * rng.integers(1, 4) for k in range(m)], np.cumsum(rng.uniform(0.01, 0.1, count)),
                          block(), block() if velocities else None, block() if accelerations else None,
                          start_ns=int(rng.integers(0, 2**62)))
    msg.header.frame_id = frame
    for point in msg.points if effort else ():
        point.effort = rng.normal(size=m).tolist()
    return msg


def assert_same_fields(fast, slow):
    assert fast.stamp_ns == slow.stamp_ns and fast.joint_names == slow.joint_names
    for name in ("times", "positions", "velocities", "accelerations", "effort"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)


@pytest.mark.parametrize("seed", range(24))
def test_numpy_reader_equals_rclpy_decoder(seed):
    """Every field combination, joint count and name/frame length (so every alignment of the points),
    read from bytes and from a numpy buffer's memoryview (what the rcl take hands on)."""
    rng = np.random.default_rng(seed)
    vel, acc, eff = bool(rng.integers(2)), bool(rng.integers(2)), bool(rng.integers(2))
    msg = random_trajectory(rng, int(rng.integers(1, 13)), int(rng.integers(1, 40)), vel, vel and acc, eff,
                            "x" * int(rng.integers(0, 9)))
    raw = serialize_message(msg)
    slow = trajectory_fields(deserialize_message(raw, JointTrajectory))
    assert_same_fields(decode_trajectory(raw), slow)
    assert_same_fields(decode_trajectory(memoryview(np.frombuffer(raw, np.uint8).copy())), slow)


def test_numpy_reader_names_the_point_that_breaks_the_layout():
    msg = random_trajectory(np.random.default_rng(1), 6, 10, True, False, False, "base")
    msg.points[7].velocities = [0.0] * 5
    raw = serialize_message(msg)
    with pytest.raises(StateError) as slow:
        trajectory_fields(deserialize_message(raw, JointTrajectory))
    with pytest.raises(StateError) as fast:
        decode_trajectory(raw)
    assert str(fast.value) == str(slow.value) and "points[7].velocities" in str(fast.value)


@pytest.fixture
def graph():
    """An owner node and a publisher node in private contexts (the side participant makes its own)."""
    context = Context()
    rclpy.init(context=context)
    owner = rclpy.create_node("intake_owner", context=context)
    yield owner
    owner.destroy_node()
    rclpy.try_shutdown(context=context)


def publish_and_collect(owner, side, messages, topic="~/joint_trajectory", fail_first=False):
    """Publish serialised ``messages`` from the owner's participant; what the side participant's
    subscription delivered (bytes, info) and what a plain rclpy raw subscription took meanwhile."""
    got, failures = [], []

    def on_message(raw, info):
        if fail_first and not failures:
            failures.append(1)
            raise ValueError("a callback that fails once")
        got.append((bytes(raw), info))
    side.subscribe(JointTrajectory, topic, on_message, RELIABLE, raw=True)
    reference = []
    owner.create_subscription(JointTrajectory, topic, lambda raw, info: reference.append((raw, info)), RELIABLE,
                              raw=True)
    pub = owner.create_publisher(JointTrajectory, topic, RELIABLE)
    executor = SingleThreadedExecutor(context=owner.context)
    executor.add_node(owner)
    deadline = time.monotonic() + 10
    while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    for raw in messages:
        pub.publish(raw)
    deadline = time.monotonic() + 10
    while (len(got) + len(failures) < len(messages) or len(reference) < len(messages)) and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()
    return got, reference


@pytest.mark.skipif(load_error() is not None, reason=f"rcl not callable through ctypes here: {load_error()}")
def test_rcl_take_equals_rclpy_take(graph):
    """Byte for byte and with the same message info as rclpy's raw take, in order, up to 2 MB; rclpy's
    executor (which spins the side node) never takes the subscription itself."""
    rng = np.random.default_rng(7)
    messages = [serialize_message(random_trajectory(rng, 12, count, True, True, False, "")) for count in
                (1, 3, 50, 1000, 6000, 2, 2, 2)]
    side = SideParticipant(graph, "intake")
    try:
        assert side.take_fallback is None
        got, reference = publish_and_collect(graph, side, messages)
        names = [name for name, _ in graph.get_node_names_and_namespaces()]
    finally:
        side.close()
    assert "intake_owner_intake" in names
    assert [raw for raw, _ in got] == messages == [raw for raw, _ in reference]
    for (_, info), (_, ref) in zip(got, reference):
        assert info["source_timestamp"] == ref["source_timestamp"]
        assert info["publication_sequence_number"] == ref["publication_sequence_number"]
        assert info["reception_sequence_number"] == ref["reception_sequence_number"]
        assert 0 <= info["received_timestamp"] - info["source_timestamp"] < 5e9


def test_side_participant_falls_back_to_rclpy(graph):
    messages = [serialize_message(random_trajectory(np.random.default_rng(k), 3, 4, True, False, False, ""))
                for k in range(3)]
    side = SideParticipant(graph, "intake", take_through_rcl=False)
    try:
        assert side.take_fallback == "not asked for"
        got, _ = publish_and_collect(graph, side, messages)
    finally:
        side.close()
    assert [raw for raw, _ in got] == messages


@pytest.mark.skipif(load_error() is not None, reason=f"rcl not callable through ctypes here: {load_error()}")
def test_a_failing_callback_does_not_end_the_intake(graph):
    messages = [serialize_message(random_trajectory(np.random.default_rng(k), 2, 2, False, False, False, ""))
                for k in range(3)]
    side = SideParticipant(graph, "intake")
    try:
        got, _ = publish_and_collect(graph, side, messages, fail_first=True)
    finally:
        side.close()
    assert [raw for raw, _ in got] == messages[1:]


def test_close_is_prompt_with_or_without_a_subscription(graph):
    for subscribe in (False, True):
        side = SideParticipant(graph, f"intake_{int(subscribe)}")
        if subscribe:
            side.subscribe(JointTrajectory, "~/joint_trajectory", lambda raw: None, RELIABLE, raw=True)
        started = time.monotonic()
        side.close()
        side.close()
        assert time.monotonic() - started < 2.0
        assert not any(t.name.startswith(f"intake_{int(subscribe)}") and t.is_alive() for t in threading.enumerate())
