"""Shared state touched by several threads (issue 17, point 10): the recorder's topics, the
diagnostics notes, the measured state the trajectory intake starts from. Stress tests: many threads
at once, and everything each of them did must be found afterwards."""

import threading

import numpy as np
from mcap.reader import make_reader
from ros_harness import joint_state

from lagrange_dynamics.feedforward import Level
from lagrange_dynamics.codecs.canonical_cdr import canonical_cdr


def test_writer_process_topics_declared_from_many_threads_keep_their_own_messages(tmp_path):
    from lagrange_dynamics.recording.writer_process import RecorderProcess
    recorder = RecorderProcess(tmp_path / "threads.mcap")
    threads, per_topic, start = 16, 50, threading.Barrier(16)

    def declare_and_write(k: int) -> None:
        topic = f"/topic_{k}"
        start.wait()  # every thread declares its topic at the same moment
        recorder.add_topic(topic, "sensor_msgs/msg/JointState", "")
        for i in range(per_topic):
            data = canonical_cdr(joint_state([f"t{k}"], [float(i)]), "sensor_msgs/msg/JointState")
            assert recorder.write(topic, data, 1_000_000 + i)

    workers = [threading.Thread(target=declare_and_write, args=(k,)) for k in range(threads)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    recorder.close()
    assert recorder.error is None
    by_topic: dict[str, list[bytes]] = {}
    with recorder.paths[0].open("rb") as stream:
        for _, channel, message in make_reader(stream).iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append(message.data)
    assert sorted(by_topic) == sorted(f"/topic_{k}" for k in range(threads))
    for k in range(threads):  # each topic holds exactly its own thread's messages, in order
        expected = [canonical_cdr(joint_state([f"t{k}"], [float(i)]), "sensor_msgs/msg/JointState")
                    for i in range(per_topic)]
        assert by_topic[f"/topic_{k}"] == expected


def test_no_error_note_is_lost_while_diagnostics_take_the_period(tmp_path):
    """Watchdog-like threads add ERROR notes while the diagnostics thread takes the period's notes
    over and over (and WARN notes fill the list): every ERROR shows in exactly one period."""
    from ros_harness import InProcess
    ros = InProcess()
    try:
        node = ros.ff
        writers, each = 4, 300
        periods: list[tuple[Level, str]] = []
        done = threading.Event()

        def note(k: int) -> None:
            for i in range(each):
                node._note(Level.WARN, f"warn {i % 20}")
                node._note(Level.ERROR, f"zero torques sent {k}/{i}")

        def take() -> None:
            while not done.is_set():
                periods.append(node._status(1, {"problems": []}))
            periods.append(node._status(1, {"problems": []}))

        taker = threading.Thread(target=take)
        taker.start()
        workers = [threading.Thread(target=note, args=(k,)) for k in range(writers)]
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        done.set()
        taker.join()
        said = [text for level, message in periods for text in message.split("; ") if text.startswith("zero")]
        assert sorted(said) == sorted(f"zero torques sent {k}/{i}" for k in range(writers) for i in range(each))
        assert all(level == Level.ERROR for level, message in periods if "zero torques" in message)
    finally:
        ros.close()


def test_the_intake_reads_the_measured_state_only_under_the_lock():
    """Per-arm states edit the measured vectors in place on the executor thread: the trajectory
    worker reads them (a trajectory's start state) only at activation, with the cycle's lock held,
    and validates the points (the long part) without it."""
    from ros_harness import InProcess
    ros = InProcess()
    try:
        node = ros.ff
        names = list(node.device.joint_names)
        seen: list = []
        original_start, original_check = node.controller.setpoints.start_state, node.controller.policy.check_setpoints

        def spy_start(indices, now_ns, measured):
            seen.append(("start_state", node.lock.locked(), list(measured[0])))
            return original_start(indices, now_ns, measured)

        def spy_check(*args):
            seen.append(("check_setpoints", node.lock.locked(), None))
            return original_check(*args)

        node.controller.setpoints.start_state = spy_start
        node.controller.policy.check_setpoints = spy_check
        from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory
        from rclpy.serialization import serialize_message
        from ros_harness import make_trajectory
        q = np.full(12, 0.05)
        node.controller.set_measured(q.tolist(), [0.0] * 12, node._now_ns())
        raw = serialize_message(make_trajectory(names, [0.5], [q + 0.01]))
        assert decode_trajectory(raw) is not None
        activated = node._take_trajectory(raw)
        assert seen == [("check_setpoints", False, None), ("start_state", True, q.tolist())]
        assert node.controller.setpoints.active_trajectories()["left"].trajectory.start_ns == activated
    finally:
        ros.close()
