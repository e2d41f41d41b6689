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
from lagrange_dynamics.ros.side_participant import SideParticipant
from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory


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


def test_child_take_equals_rclpy_take(graph):
    """The intake process delivers byte for byte and with the same message info as rclpy's raw take
    in this process, in order, up to 2 MB; its node is on the graph under the owner's name."""
    rng = np.random.default_rng(7)
    messages = [serialize_message(random_trajectory(rng, 12, count, True, True, False, "")) for count in
                (1, 3, 50, 1000, 6000, 2, 2, 2)]
    side = SideParticipant(graph, "intake")
    try:
        got, reference = publish_and_collect(graph, side, messages)
        assert side.intake is not None and side.intake.deaths == 0
        names = [name for name, _ in graph.get_node_names_and_namespaces()]
    finally:
        side.close()
    assert "intake_owner_intake_take" in names
    assert [raw for raw, _ in got] == messages == [raw for raw, _ in reference]
    for (_, info), (_, ref) in zip(got, reference):
        assert info["source_timestamp"] == ref["source_timestamp"]
        assert info["publication_sequence_number"] == ref["publication_sequence_number"]
        assert info["reception_sequence_number"] == ref["reception_sequence_number"]
        assert 0 <= info["received_timestamp"] - info["source_timestamp"] < 5e9


def test_side_participant_can_take_in_this_process(graph):
    messages = [serialize_message(random_trajectory(np.random.default_rng(k), 3, 4, True, False, False, ""))
                for k in range(3)]
    side = SideParticipant(graph, "intake", take_in_child=False)
    try:
        got, _ = publish_and_collect(graph, side, messages)
        assert side.intake is None
    finally:
        side.close()
    assert [raw for raw, _ in got] == messages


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
        if subscribe:
            assert side.intake._child.poll() == 0  # the child is gone too, by its own orderly exit


def test_a_closed_intake_process_leaves_the_graph_at_once(graph):
    """The child says goodbye when it is closed: the owner's participant drops its node within a
    second, not at the end of its lease (20 s later, at a moment nobody chose)."""
    side = SideParticipant(graph, "intake")
    side.subscribe(JointTrajectory, "~/joint_trajectory", lambda raw: None, RELIABLE, raw=True)
    on_graph = lambda: "intake_owner_intake_take" in {n for n, _ in graph.get_node_names_and_namespaces()}  # noqa: E731
    deadline = time.monotonic() + 10
    while not on_graph() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert on_graph(), "the intake child never joined the graph"
    side.close()
    closed = time.monotonic()
    while on_graph() and time.monotonic() < closed + 5:
        time.sleep(0.01)
    assert not on_graph() and time.monotonic() - closed < 1.0


def test_a_killed_intake_process_is_counted_and_restarted(graph):
    """Never a silent loss: the child killed mid-run is counted, said (last_death), started again,
    and takes the messages published after it is back."""
    import os
    import signal
    messages = [serialize_message(random_trajectory(np.random.default_rng(k), 2, 3, False, False, False, ""))
                for k in range(2)]
    side = SideParticipant(graph, "intake")
    try:
        got, _ = publish_and_collect(graph, side, messages[:1])
        first = side.intake.pid
        os.kill(first, signal.SIGKILL)
        deadline = time.monotonic() + 10
        while (side.intake.deaths == 0 or side.intake.pid == first) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert side.intake.deaths == 1 and "exit code -9" in side.intake.last_death
        pub = graph.create_publisher(JointTrajectory, "~/joint_trajectory", RELIABLE)
        executor = SingleThreadedExecutor(context=graph.context)
        executor.add_node(graph)
        deadline = time.monotonic() + 30
        while len(got) < 2 and time.monotonic() < deadline:  # until the restarted child has matched
            pub.publish(messages[1])  # (the killed one's reader lingers on the graph until its lease ends)
            for _ in range(4):
                executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
    finally:
        side.close()
    raws = [raw for raw, _ in got]  # the callback kept by the intake, fed by the restarted child
    assert raws[0] == messages[0] and len(raws) >= 2 and all(raw == messages[1] for raw in raws[1:])


def test_the_node_says_error_when_its_intake_dies_and_takes_trajectories_again():
    """The node's trajectory intake process killed: diagnostics say ERROR naming it (never a silent
    loss), the child is restarted, and a trajectory sent after that drives the arms."""
    import os
    import signal
    from ros_harness import InProcess, joint_state, make_trajectory, status_values
    ros = InProcess(diagnostics_period=0.2, setpoint_timeout=30.0, state_timeout=5.0)
    peer = ros.peer
    try:
        os.kill(ros.ff.side.intake.pid, signal.SIGKILL)
        assert peer.spin_until(lambda: any("trajectory intake process ended (exit code -9)" in d.status[0].message
                                           and d.status[0].level == b"\x02" for d in peer.diagnostics), timeout=10)
        assert status_values(peer.diagnostics[-1].status[0])["trajectory_intake_restarts"] == "1"
        q = np.full(12, 0.1)
        target = make_trajectory(ros.names, [0.0], [q + 0.2])  # a streaming setpoint
        deadline = time.monotonic() + 30
        while ros.ff.controller.setpoint_age(ros.ff._now_ns()) is None and time.monotonic() < deadline:
            peer.trajectory_pub.publish(target)  # until the restarted child has matched
            peer.state_pub.publish(joint_state(ros.names, q, np.zeros(12)))
            peer.spin_for(0.1)
        assert ros.ff.controller.setpoint_age(ros.ff._now_ns()) is not None
        _, torques = peer.exchange(ros.names, q, np.zeros(12))
        np.testing.assert_allclose(torques.position, q + 0.2, rtol=0, atol=1e-12)  # the setpoint drives it
    finally:
        ros.close()


def test_setpoints_replaced_before_any_cycle_used_them_are_counted():
    """Issue 17 point 1: a setpoint is never dropped unless a newer one replaced it before the next
    cycle; then it is counted (setpoints_superseded in diagnostics). A one-arm setpoint replaces only
    what covered that arm."""
    import numpy as np
    from rclpy.serialization import serialize_message
    from ros_harness import InProcess, make_trajectory, status_values
    ros = InProcess(diagnostics_period=0.2, setpoint_timeout=30.0, state_timeout=5.0)
    try:
        node, names = ros.ff, ros.names
        q = np.full(12, 0.05)
        take = lambda joints, value: node._take_trajectory(serialize_message(  # noqa: E731
            make_trajectory(joints, [0.0], [np.full(len(joints), value)])))
        ros.peer.exchange(names, q, np.zeros(12))
        take(names, 0.01)
        assert node.setpoints_superseded == 0
        take(names, 0.02)  # no cycle between: the first was never used
        assert node.setpoints_superseded == 1
        ros.peer.exchange(names, q, np.zeros(12))  # a cycle uses the second
        take(names[:6], 0.03)
        take(names[6:], 0.04)  # the left one stays: it covers the other arm
        assert node.setpoints_superseded == 1
        take(names, 0.05)  # replaces both one-arm setpoints, neither used
        assert node.setpoints_superseded == 3
        assert ros.peer.spin_until(lambda: ros.peer.diagnostics and status_values(
            ros.peer.latest_status()).get("setpoints_superseded") == "3", timeout=5)
    finally:
        ros.close()
