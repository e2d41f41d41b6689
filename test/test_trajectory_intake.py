"""Trajectory intake below the node: the numpy CDR reader against rclpy's decoder, and the take
through rcl with the GIL released against rclpy's own take, over real DDS (issue 9 rule 4)."""

import struct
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
from lagrange_dynamics.ros.intake_process import FRAME_DEADLINE_S
from lagrange_dynamics.ros.side_participant import SideParticipant
from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory
from test_safety_process import stop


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
        # the node's name comes with the graph's own topic, which can follow the data by a discovery
        # announcement (~3 s, doc/safety.md rule 14): seen once within 10 s
        deadline = time.monotonic() + 10
        while "intake_owner_intake_take" not in (names := [n for n, _ in graph.get_node_names_and_namespaces()]) \
                and time.monotonic() < deadline:
            time.sleep(0.02)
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


@pytest.mark.parametrize("sig, named", [("SIGKILL", "exit code -9"),
                                        ("SIGSTOP", f"nothing received for {FRAME_DEADLINE_S:g} s: the child is hung; killed")])
def test_the_node_says_error_when_its_intake_dies_and_takes_trajectories_again(sig, named):
    """The node's trajectory intake process killed, or hung (stopped): diagnostics say ERROR naming
    what happened (never a silent loss), the child is restarted, and a trajectory sent after that
    drives the arms."""
    import os
    import signal
    from ros_harness import InProcess, joint_state, make_trajectory, status_values
    ros = InProcess(diagnostics_period=0.2, setpoint_timeout=30.0, state_timeout=5.0)
    peer = ros.peer
    try:
        os.kill(ros.ff.trajectory_sub.pid, getattr(signal, sig))
        assert peer.spin_until(lambda: any(f"trajectory intake process ended ({named})" in d.status[0].message
                                           and d.status[0].level == b"\x02" for d in peer.diagnostics), timeout=15)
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


def _node_process(tmp_path, params: str, **env):
    """The installed node as a process with these parameters and extra environment variables; its
    standard output (and its intake child's) goes to ``tmp_path / "stdout.txt"``."""
    import os
    import subprocess
    import sys
    from pathlib import Path
    config = tmp_path / "params.yaml"
    config.write_text("feedforward:\n  ros__parameters:\n" + "".join(f"    {line}\n" for line in params.splitlines()))
    with open(tmp_path / "stdout.txt", "w") as out:
        return subprocess.Popen([str(Path(sys.executable).parent / "lagrange_feedforward_node"), "--ros-args",
                                 "--params-file", str(config)], stdout=out, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, **env})


def test_middleware_output_on_stdout_does_not_deafen_the_intake(tmp_path, peer):
    """Issue 27 point 5: with FASTRTPS_DEFAULT_PROFILES_FILE naming a missing file, Fast DDS prints
    an error on the standard output of every process it starts in, the intake child's included.
    The trajectory is still applied (its acceleration moves the torque), or the diagnostics say
    ERROR naming the intake; never OK with trajectories ignored."""
    from ros_harness import joint_state, make_trajectory
    from lagrange_dynamics import default_model_path, load_device
    process = _node_process(tmp_path, f"model_file: {default_model_path()}\nstate_source: measured\n"
                                      "trigger: joint_states\nsetpoint_timeout: 30.0\nstate_timeout: 5.0\ndiagnostics_period: 0.2",
                            FASTRTPS_DEFAULT_PROFILES_FILE=str(tmp_path / "no_such_profiles.xml"))
    try:
        peer.wait_connected(timeout=30)
        device = load_device(default_model_path())
        names = list(device.joint_names)
        q = np.full(12, 0.1)
        qdd = np.full(12, 3.0)
        setpoint = make_trajectory(names, [0.0], [q], [np.zeros(12)], [qdd])
        expected = device.inverse_dynamics(q, np.zeros(12), qdd)
        applied = False
        deadline = time.monotonic() + 20
        while not applied and time.monotonic() < deadline:  # streamed: the first ones may beat discovery
            peer.trajectory_pub.publish(setpoint)
            peer.state_pub.publish(joint_state(names, q, np.zeros(12)))
            applied = peer.spin_until(lambda: peer.torques and np.allclose(peer.torques[-1].effort, expected, 0, 1e-9),
                                      timeout=0.1)
        statuses = [d.status[0] for d in peer.diagnostics]
    finally:
        stop(process)  # and it exits cleanly
    out = (tmp_path / "stdout.txt").read_text()
    assert "XMLPARSER" in out  # the middleware's message went where the node's output goes
    assert applied or any(s.level == b"\x02" and "intake" in s.message for s in statuses), \
        f"trajectories ignored, diagnostics {[(s.level, s.message) for s in statuses[-3:]]}; stdout {out[-500:]!r}"
    errors = [s.message for s in statuses if s.level == b"\x02"]
    assert applied, f"the intake child could not run: {errors[-1:]}"


def _wait(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.02)
    return condition()


def _frame_pipe_of_child(intake) -> str:
    """/proc path of the intake child's end of its frame pipe (the pipe the reading thread reads)."""
    import os
    inode = os.fstat(intake._frames).st_ino
    fds = f"/proc/{intake.pid}/fd"
    for name in os.listdir(fds):
        try:
            if name not in ("0", "1", "2") and os.stat(f"{fds}/{name}").st_ino == inode:
                return f"{fds}/{name}"
        except OSError:
            continue
    raise AssertionError("the child holds no end of the frame pipe")


def _publish_until(graph, raw: bytes, done, timeout: float = 30.0) -> bool:
    """Publish ``raw`` on the owner's ~/joint_trajectory until ``done()`` (a new child matches late)."""
    pub = graph.create_publisher(JointTrajectory, "~/joint_trajectory", RELIABLE)
    executor = SingleThreadedExecutor(context=graph.context)
    executor.add_node(graph)
    deadline = time.monotonic() + timeout
    try:
        while not done() and time.monotonic() < deadline:
            pub.publish(raw)
            for _ in range(4):
                executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown()
        graph.destroy_publisher(pub)
    return done()


@pytest.mark.parametrize("fault, named", [
    (b"[XMLPARSER Error] realpath failed No such file or directory -> Function loadDefaultXMLFile\n",
     "bad frame magic b'[XMLPARSER Error': its frame stream is corrupt; killed"),
    (struct.pack("<4sI5q", b"LDF\x01", 0, 1001, 0, 0, 0, 0), "frame of 1001 bytes, more than the 1000 bytes allowed; killed"),
    (struct.pack("<4sI5q", b"LDF\x07", 1, 0, 0, 0, 0, 0), "frame protocol version 7, expected 1; killed"),
], ids=["garbage", "oversize", "version"])
def test_a_corrupt_frame_stream_is_the_childs_death(graph, fault, named):
    """Issue 27 point 5: bytes in the frame pipe that are not a valid frame (written into the child's
    end of it through /proc, as a stray writer would) kill the child, are counted and named, and the
    next child takes messages again; a message over the bound is refused by the child, not sent."""
    small = serialize_message(random_trajectory(np.random.default_rng(1), 2, 2, False, False, False, ""))
    large = serialize_message(random_trajectory(np.random.default_rng(2), 6, 20, True, False, False, ""))
    assert len(small) < 1000 < len(large)
    got, refusals = [], []
    side = SideParticipant(graph, "intake")
    try:
        side.subscribe(JointTrajectory, "~/joint_trajectory", lambda raw: got.append(bytes(raw)), RELIABLE, raw=True)
        side.intake.limit_messages(1000, lambda length, bound: refusals.append((length, bound)))
        assert _publish_until(graph, large, lambda: refusals)  # the child applies the bound, and says so
        assert refusals[0] == (len(large), 1000) and got == [] and side.intake.deaths == 0
        first = side.intake.pid
        with open(_frame_pipe_of_child(side.intake), "wb", buffering=0) as pipe:
            pipe.write(fault)
        assert _wait(lambda: side.intake.deaths == 1, timeout=10), side.intake.last_death
        assert side.intake.last_death == named
        assert _wait(lambda: side.intake.pid not in (None, first), timeout=10)
        with pytest.raises(ProcessLookupError):
            import os
            os.kill(first, 0)  # killed, and reaped
        assert _publish_until(graph, small, lambda: got)  # the next child
        assert got[0] == small and side.intake.deaths == 1
    finally:
        side.close()


def test_a_hung_intake_child_is_killed_and_replaced(graph):
    """Issue 27 point 5: a child that stops (SIGSTOP: no heartbeat, no message) is detected after
    FRAME_DEADLINE_S, killed, named and replaced; the next one takes messages."""
    import os
    import signal
    message = serialize_message(random_trajectory(np.random.default_rng(3), 2, 2, False, False, False, ""))
    got = []
    side = SideParticipant(graph, "intake")
    try:
        side.subscribe(JointTrajectory, "~/joint_trajectory", lambda raw: got.append(bytes(raw)), RELIABLE, raw=True)
        assert _publish_until(graph, message, lambda: got)
        first = side.intake.pid
        stopped = time.monotonic()
        os.kill(first, signal.SIGSTOP)
        assert _wait(lambda: side.intake.deaths == 1, timeout=FRAME_DEADLINE_S + 10)
        detected = time.monotonic() - stopped
        assert side.intake.last_death == f"nothing received for {FRAME_DEADLINE_S:g} s: the child is hung; killed"
        print(f"hung child detected after {detected:.2f} s (deadline {FRAME_DEADLINE_S} s)")
        assert detected >= FRAME_DEADLINE_S - 0.15  # not before the deadline (a heartbeat may have been on the way)
        got.clear()
        assert _publish_until(graph, message, lambda: got)
        assert side.intake.pid != first and side.intake.deaths == 1
    finally:
        side.close()


def test_the_node_refuses_a_trajectory_longer_than_max_trajectory_points_allow_naming_its_size():
    """The node bounds its intake child by trajectory_bytes(max_trajectory_points, joints): a longer
    trajectory is never sent to the node, and is a named rejection (not a death of the intake)."""
    from lagrange_dynamics.codecs.trajectory_cdr import trajectory_bytes
    from ros_harness import InProcess, make_trajectory, status_values
    ros = InProcess(diagnostics_period=0.2, setpoint_timeout=30.0, state_timeout=5.0, max_trajectory_points=10)
    try:
        bound = trajectory_bytes(10, 12)
        count = 40
        long = make_trajectory(ros.names, 0.01 * np.arange(1, count + 1), np.zeros((count, 12)), np.zeros((count, 12)),
                               np.zeros((count, 12)))
        size = len(serialize_message(long))
        assert size > bound
        deadline = time.monotonic() + 30
        while ros.ff.rejected["joint_trajectory"] == 0 and time.monotonic() < deadline:
            ros.peer.trajectory_pub.publish(long)  # until the child has matched
            ros.peer.spin_for(0.2)
        assert ros.ff.rejected["joint_trajectory"] >= 1
        import re
        taken = re.fullmatch(rf"joint_trajectory: (\d+) bytes, more than the {bound} bytes that "
                             rf"max_trajectory_points \(10\) points of 12 joints can take: not taken", ros.ff._last_rejection)
        assert taken and bound < int(taken[1]) <= size, ros.ff._last_rejection  # as received (rclpy's buffer pads)
        assert ros.peer.spin_until(lambda: ros.peer.diagnostics and status_values(ros.peer.latest_status())[
            "rejected_trajectories"] != "0", timeout=5)
        assert ros.ff.trajectory_sub.deaths == 0 and ros.ff.trajectory_sub.delivered == 0
    finally:
        ros.close()


def _children(pid: int) -> list[int]:
    from pathlib import Path
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return found


def _intake_child(pid: int, other_than: int | None = None, timeout: float = 30.0) -> int:
    from pathlib import Path
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for child in _children(pid):
            try:
                if child != other_than and b"intake_process" in Path(f"/proc/{child}/cmdline").read_bytes():
                    return child
            except OSError:
                continue
        time.sleep(0.05)
    raise AssertionError("no intake child")


def _scheduling(pid: int) -> set[tuple[int, tuple[int, ...]]]:
    """(policy, affinity) of every thread of process ``pid``."""
    import os
    seen = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            seen.add((os.sched_getscheduler(int(tid)), tuple(sorted(os.sched_getaffinity(int(tid))))))
        except OSError:
            continue
    return seen


def test_the_intake_child_runs_at_normal_priority_on_the_default_cores_under_thread_priority(tmp_path, peer):
    """Issue 27 point 5: the node at thread_priority 10 pinned to one core (cpu_affinity) starts
    its intake child after the real-time options were applied: the child, and the one started
    after it is killed, run at SCHED_OTHER on the cores the node started with, every thread."""
    import os
    import signal
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("needs two cores to tell the default affinity from the pinned one")
    process = _node_process(tmp_path, f"thread_priority: 10\ncpu_affinity: [{cores[0]}]\nstate_timeout: 5.0")
    try:
        peer.wait_connected(timeout=30)
        child = _intake_child(process.pid)
        assert _wait(lambda: len(_scheduling(child)) and len(os.listdir(f"/proc/{child}/task")) > 3, timeout=20)
        first = _scheduling(child)
        node_main = (os.sched_getscheduler(process.pid), tuple(sorted(os.sched_getaffinity(process.pid))))
        os.kill(child, signal.SIGKILL)
        restarted = _intake_child(process.pid, other_than=child)
        assert _wait(lambda: len(os.listdir(f"/proc/{restarted}/task")) > 3, timeout=20)
        second = _scheduling(restarted)
    finally:
        err = stop(process)
    if "real-time options refused" in err:
        pytest.skip(f"this machine refuses SCHED_FIFO: {err[-300:]}")
    assert node_main == (os.SCHED_FIFO, (cores[0],)), node_main  # the options were applied
    print(f"node's main thread {node_main}; intake child {first}; restarted {second}")
    assert first == second == {(os.SCHED_OTHER, tuple(cores))}
