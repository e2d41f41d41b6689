"""MCAP logs from the running node, read back by independent readers (rosbags, mcap_ros2)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.context import Context
from ros_harness import InProcess, Peer, joint_state, make_trajectory
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics.recording import TorqueRecorder, recover_mcap, ros2msg_schema
from lagrange_dynamics.codecs.canonical_cdr import canonical_cdr

TOPICS = {"/joint_states", "/feedforward/joint_trajectory", "/feedforward/torques", "/feedforward/effort_commands",
          "/diagnostics"}


def read_with_rosbags(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, log_time, raw in reader.messages():
            out.setdefault(connection.topic, []).append((log_time, reader.deserialize(raw, connection.msgtype)))
    return out


@pytest.fixture
def recorded(tmp_path):
    """Run the node with recording on, exchange messages, stop it; return what was sent and received."""
    path = tmp_path / "run.mcap"
    ros = InProcess(record_path=str(path), diagnostics_period=0.2)
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-0.5, 0.5, (3, 12))
    trajectory = make_trajectory(ros.names, [0.0], [q], [qd], [qdd])
    ros.peer.trajectory_pub.publish(trajectory)
    ros.peer.spin_for(0.3)
    sent = []
    for k in range(20):
        q_m, qd_m = rng.uniform(-0.5, 0.5, (2, 12))
        ros.peer.exchange(ros.names, q_m, qd_m)
        sent.append((q_m, qd_m))
    ros.peer.spin_for(0.5)
    received = {"commands": list(ros.peer.commands), "torques": list(ros.peer.torques)}
    ros.close()
    return path, sent, received, ros


def test_recording_has_every_topic_with_ros2_profile_schemas_and_qos(recorded):
    path, _, _, _ = recorded
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert TOPICS <= set(channels)
        for channel in channels.values():
            assert channel.message_encoding == "cdr"
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == "ros2msg"
            assert schema.data.decode() == ros2msg_schema(schema.name)
            qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
            assert qos and {"history", "depth", "reliability", "durability", "deadline", "lifespan",
                            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"} <= set(qos[0])
        assert yaml.safe_load(channels["/feedforward/torques"].metadata["offered_qos_profiles"])[0]["reliability"] == "reliable"
        assert summary.schemas[channels["/feedforward/torques"].schema_id].name == "sensor_msgs/msg/JointState"


def test_recording_reads_back_field_by_field_with_rosbags(recorded):
    path, sent, received, ros = recorded
    log = read_with_rosbags(path)
    states = [m for _, m in log["/joint_states"]]
    inputs = states[-len(sent):]  # (earlier ones: the harness's warm-up)
    for (q_m, qd_m), msg in zip(sent, inputs):
        assert list(msg.name) == ros.names
        np.testing.assert_array_equal(msg.position, q_m)
        np.testing.assert_array_equal(msg.velocity, qd_m)
    torques = [m for _, m in log["/feedforward/torques"]][-len(received["torques"]):]
    assert len(torques) == len(received["torques"])
    for live, logged in zip(received["torques"], torques):
        assert list(logged.name) == list(live.name)
        assert (logged.header.stamp.sec, logged.header.stamp.nanosec) == (live.header.stamp.sec, live.header.stamp.nanosec)
        for field in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(getattr(logged, field), getattr(live, field))
    commands = [list(m.data) for _, m in log["/feedforward/effort_commands"]][-len(received["commands"]):]
    assert commands == received["commands"]
    assert len(log["/feedforward/joint_trajectory"]) == 1
    assert log["/diagnostics"][0][1].status[0].name == "feedforward: feedforward"


def test_recording_reads_back_with_mcap_ros2_and_times_are_consistent(recorded):
    path, sent, received, _ = recorded
    decoded: dict[str, list] = {}
    with open(path, "rb") as stream:
        for _, channel, message, ros_msg in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append((message, ros_msg))
    assert TOPICS <= set(decoded)
    torques = decoded["/feedforward/torques"][-len(received["torques"]):]
    for (_, logged), live in zip(torques, received["torques"]):
        assert list(logged.name) == list(live.name)
        np.testing.assert_array_equal(logged.effort, live.effort)
        np.testing.assert_array_equal(logged.position, live.position)
    states = decoded["/joint_states"][-len(sent):]
    for (_, logged), (q_m, qd_m) in zip(states, sent):
        np.testing.assert_array_equal(logged.position, q_m)
        np.testing.assert_array_equal(logged.velocity, qd_m)
    for message, _ in decoded["/joint_states"]:
        assert 0 < message.publish_time <= message.log_time  # DDS source time, then receipt
    for message, ros_msg in decoded["/feedforward/torques"]:
        assert ros_msg.header.stamp.sec * 10**9 + ros_msg.header.stamp.nanosec <= message.log_time


def test_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / "run.mcap"
    path.write_bytes(b"keep me")
    ros = InProcess(record_path=str(path))
    ros.close()
    assert path.read_bytes() == b"keep me"
    assert ros.ff.recorder.path == tmp_path / "run_1.mcap"
    assert read_with_rosbags(tmp_path / "run_1.mcap")


def _fill(recorder: TorqueRecorder, count: int, start_ns: int = 1_000_000_000) -> None:
    recorder.add_topic("/joint_states", "sensor_msgs/msg/JointState", "")
    for k in range(count):
        data = canonical_cdr(joint_state(["a"], [float(k)]), "sensor_msgs/msg/JointState")
        recorder.write("/joint_states", data, start_ns + k * 1_000_000)


def test_recorder_splits_by_size_into_readable_files(tmp_path):
    recorder = TorqueRecorder(tmp_path / "split.mcap", split_bytes=20_000, chunk_size=4096)
    _fill(recorder, 3000)
    recorder.close()
    assert len(recorder.paths) > 1 and recorder.stats.dropped == 0
    positions = [m.position[0] for p in recorder.paths for _, m in read_with_rosbags(p)["/joint_states"]]
    assert positions == [float(k) for k in range(3000)]


def test_recorder_splits_by_duration(tmp_path):
    recorder = TorqueRecorder(tmp_path / "split.mcap", split_seconds=1.0)
    _fill(recorder, 2500)  # 2.5 s of log time
    recorder.close()
    assert [p.name for p in recorder.paths] == ["split.mcap", "split_1.mcap", "split_2.mcap"]


def test_full_queue_drops_and_counts_without_blocking(tmp_path):
    recorder = TorqueRecorder(tmp_path / "small.mcap", queue_size=5)
    _fill(recorder, 5000)
    recorder.close()
    assert recorder.stats.dropped > 0
    assert recorder.stats.written + recorder.stats.dropped == 5000
    assert len(read_with_rosbags(tmp_path / "small.mcap")["/joint_states"]) == recorder.stats.written
    recorder.close()  # idempotent


# --- the node's writer process ----------------------------------------------------------------------
def test_writer_process_writes_every_message_in_order_a_long_trajectory_included(tmp_path):
    from rclpy.serialization import serialize_message
    from lagrange_dynamics.recording.writer_process import RecorderProcess
    recorder = RecorderProcess(tmp_path / "child.mcap", split_seconds=1.0)
    names = [f"j{k}" for k in range(12)]
    zeros = np.zeros((20_000, 12))
    long = serialize_message(make_trajectory(names, np.arange(1, 20_001) * 0.001, zeros, zeros, zeros))  # 6.6 MB
    recorder.add_topic("/trajectory", "trajectory_msgs/msg/JointTrajectory", "")
    state = lambda k: canonical_cdr(joint_state(["a"], [float(k)]), "sensor_msgs/msg/JointState")  # noqa: E731
    _fill(recorder, 1000)  # 1 s of log time, then the trajectory, then another 1500 states
    assert recorder.write("/trajectory", long, 1_999_000_000)
    for k in range(1000, 2500):
        recorder.write("/joint_states", state(k), 1_000_000_000 + k * 1_000_000)
    assert not recorder.write("/unknown", b"x", 0)  # an undeclared topic is dropped and counted
    recorder.close()
    recorder.close()  # idempotent
    assert recorder.error is None and recorder.stats.written == 2501 and recorder.stats.dropped == 1
    assert [p.name for p in recorder.paths] == ["child.mcap", "child_1.mcap", "child_2.mcap"]  # split in the child
    got = []
    for path in recorder.paths:  # byte for byte (rosbags refuses rclpy's trailing bytes: doc/ecosystem_notes.md)
        with path.open("rb") as stream:
            got += [(channel.topic, message.log_time, message.data) for _, channel, message in
                    make_reader(stream).iter_messages(log_time_order=False)]
    assert [d for t, _, d in got if t == "/joint_states"] == [state(k) for k in range(2500)]
    assert [(t, d == long) for t, _, d in got if t == "/trajectory"] == [("/trajectory", True)]


def _thread_policies(pid: int) -> list[int]:
    """The scheduling policy of each thread of ``pid`` (field 41 of /proc/<pid>/task/<tid>/stat)."""
    policies = []
    for stat in Path(f"/proc/{pid}/task").glob("*/stat"):
        fields = stat.read_text().rsplit(")", 1)[1].split()
        policies.append(int(fields[41 - 3]))  # fields after "(comm)" start at field 3
    return policies


def test_writer_process_keeps_up_on_a_machine_that_is_never_idle(tmp_path):
    """Its MCAP writer thread runs under SCHED_IDLE (only spare CPU time); with every core kept busy
    by a normal-priority loop it gets next to none, and the reading thread writes instead: nothing lost."""
    from lagrange_dynamics.recording.writer_process import RecorderProcess
    recorder = RecorderProcess(tmp_path / "busy.mcap")
    assert os.SCHED_IDLE in _thread_policies(recorder._child.pid)
    state = lambda k: canonical_cdr(joint_state(["a"] * 12, [float(k)] * 12), "sensor_msgs/msg/JointState")  # noqa: E731
    messages = [state(k) for k in range(6000)]
    recorder.add_topic("/joint_states", "sensor_msgs/msg/JointState", "")
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 1)]
    try:
        for k, data in enumerate(messages):  # 2 kHz for 3 s
            assert recorder.write("/joint_states", data, 1_000_000_000 + k * 500_000)
            if k % 20 == 19:
                time.sleep(0.01)
        recorder.close()
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    print(f"catch-ups by the reading thread under load: {recorder.catch_ups}")
    assert recorder.error is None and recorder.stats.written == 6000 and recorder.stats.dropped == 0
    with recorder.paths[0].open("rb") as stream:
        got = [message.data for _, _, message in make_reader(stream).iter_messages(log_time_order=False)]
    assert got == messages


def test_recorder_drain_from_another_thread_keeps_the_order(tmp_path):
    """drain() (the catch-up) and the writer thread share the file under a lock: every message once, in order."""
    recorder = TorqueRecorder(tmp_path / "drain.mcap", idle_priority=True, batch_period=0.001)
    recorder.add_topic("/joint_states", "sensor_msgs/msg/JointState", "")
    messages = [canonical_cdr(joint_state(["a"], [float(k)]), "sensor_msgs/msg/JointState") for k in range(5000)]
    drained = 0
    for k, data in enumerate(messages):
        recorder.write("/joint_states", data, k * 1_000_000)
        if k % 50 == 0:
            drained += recorder.drain(keep=10)
    recorder.close()
    assert drained > 0 and recorder.stats.written == 5000
    with recorder.paths[0].open("rb") as stream:
        got = [message.data for _, _, message in make_reader(stream).iter_messages(log_time_order=False)]
    assert got == messages


def test_writer_process_refusal_and_death_are_reported(tmp_path):
    from lagrange_dynamics.errors import RecordingError
    from lagrange_dynamics.recording.writer_process import RecorderProcess
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(RecordingError, match="cannot create"):
        RecorderProcess(blocker / "sub" / "run.mcap")  # a directory under a file: the child's reason comes back
    recorder = RecorderProcess(tmp_path / "dies.mcap")
    _fill(recorder, 10)
    recorder._child.kill()  # the writer dies: the next poll() (the node's diagnostics call it) notices
    deadline = time.monotonic() + 5
    while recorder.error is None and time.monotonic() < deadline:
        assert recorder.write("/joint_states", b"\x00\x01\x00\x00", 0)  # into the ring: nobody knows yet
        recorder.poll()
        time.sleep(0.02)
    assert recorder.error is not None and "writer process exited" in recorder.error
    dropped = recorder.stats.dropped
    assert not recorder.write("/joint_states", b"\x00\x01\x00\x00", 0)
    assert recorder.stats.dropped == dropped + 1
    recorder.close()
    assert "writer process exited" in recorder.error


@pytest.mark.parametrize("killed", ["nothing (SIGINT)", "node", "node and writer"])
def test_sigkill_mid_recording_loses_nothing_handed_over(tmp_path, killed):
    """SIGINT (an orderly stop): the recording holds every state the node answered, and its answer.
    SIGKILL of the node alone: its writer process finishes the file with all it was given (every
    state answered a moment before the kill: the ring has it microseconds after the answer). SIGKILL
    of both (the process group): the file is cut short, and recovery keeps everything up to the last
    flush. The writer never prints a traceback (it used to: BrokenPipeError to a dead node)."""
    path = tmp_path / "killed.mcap"
    process = subprocess.Popen([str(Path(sys.executable).parent / "lagrange_feedforward_node"), "--ros-args",
                                "-p", f"record_path:={path}"], stderr=subprocess.PIPE, text=True, start_new_session=True)
    context = Context()
    rclpy.init(context=context)
    peer = Peer(context)
    try:
        peer.wait_connected(timeout=20)
        names = [f"{side}_joint_{k}" for side in ("left", "right") for k in range(1, 7)]
        start = time.monotonic()
        k = 0
        while time.monotonic() - start < 3.0:
            peer.state_pub.publish(joint_state(names, [k * 1e-3] + [0.0] * 11))  # k inside joint 1's limits
            peer.spin_for(0.005)
            k += 1
        killed_at = time.monotonic()
        if killed == "node":
            process.send_signal(signal.SIGKILL)
        elif killed == "node and writer":
            os.killpg(process.pid, signal.SIGKILL)
        else:
            process.send_signal(signal.SIGINT)
            peer.spin_for(1.0)  # the answers still on their way
        process.wait(timeout=20)
        # states the node answered (its ~/torques carry the measured q: no setpoint, gravity mode)
        answered = [(round(m.position[0] * 1e3), t) for m, t in zip(peer.torques, peer.torque_times)]
    finally:
        peer.destroy()
        rclpy.try_shutdown(context=context)
        if process.poll() is None:  # the test failed before it stopped the node: no node left answering others
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    errors = _read_to_end(process.stderr, timeout=30)  # the writer, which shares it, exits when the file is done
    assert "BrokenPipe" not in errors and "recording/" not in errors, errors[-2000:]  # no traceback from the writer
    recovered = tmp_path / "recovered.mcap"
    report = recover_mcap(path, recovered)
    recorded = read_with_rosbags(recovered)
    got = {round(m.position[0] * 1e3) for _, m in recorded["/joint_states"]}
    if killed == "nothing (SIGINT)":
        assert report.stopped_by is None
        handed_over = {k for k, _ in answered}  # every one
        assert {round(m.position[0] * 1e3) for _, m in recorded["/feedforward/torques"]} >= handed_over
        print(f"SIGINT: {len(handed_over)} states answered, {len(got)} recorded")
    elif killed == "node":
        assert report.stopped_by is None and _is_finished(path)  # a finished file
        handed_over = {k for k, t in answered if killed_at - t > 0.05}
        print(f"SIGKILL: {len(handed_over)} states answered 50 ms before the kill, all recorded; "
              f"{len({k for k, _ in answered} - got)} of the {len(answered)} answered were not")
    else:
        assert report.stopped_by is not None  # the file really was cut short
        handed_over = {k for k, t in answered if killed_at - t > 1.5}  # flushed: more than a period before the kill
    assert len(handed_over) > 50 and handed_over <= got
    assert report.per_topic["/feedforward/torques"] > 0


def _read_to_end(stream, timeout: float) -> str:
    """What a pipe carries until every writer has closed it (or ``timeout`` [s] has passed)."""
    import select
    chunks, deadline, fd = [], time.monotonic() + timeout, stream.fileno()
    while (left := deadline - time.monotonic()) > 0 and select.select([fd], [], [], left)[0]:
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks).decode(errors="replace")


def _is_finished(path: Path) -> bool:
    """Whether an MCAP file ends with its footer and magic (a finished file)."""
    try:
        with open(path, "rb") as stream:
            stream.seek(-8, os.SEEK_END)
            return stream.read(8) == b"\x89MCAP0\r\n"
    except OSError:
        return False


def test_recovering_a_complete_file_keeps_every_message(recorded, tmp_path):
    path, _, _, _ = recorded
    report = recover_mcap(path, tmp_path / "copy.mcap")
    assert report.stopped_by is None
    original = read_with_rosbags(path)
    copy = read_with_rosbags(tmp_path / "copy.mcap")
    assert {t: len(v) for t, v in copy.items()} == {t: len(v) for t, v in original.items()}


# --- rosbag2-conformant bags ----------------------------------------------------------------------
def rosbag2_record(path: Path) -> dict:
    """The BagMetadata in a file's MCAP metadata record ``rosbag2`` (as rosbag2's MCAP plugin reads it)."""
    with open(path, "rb") as stream:
        records = [m for m in make_reader(stream).iter_metadata() if m.name == "rosbag2"]
    assert len(records) == 1, records
    return yaml.safe_load(records[0].metadata["serialized_metadata"])


ROSBAG2_KEYS = ["version", "storage_identifier", "duration", "starting_time", "message_count",
                "topics_with_message_count", "compression_format", "compression_mode", "relative_file_paths",
                "files", "custom_data", "ros_distro"]  # rosbag2_storage/yaml.hpp (Jazzy), in its order


def test_record_path_naming_a_directory_records_a_bag_directory_with_splits(tmp_path):
    bag = tmp_path / "session"
    recorder = TorqueRecorder(f"{bag}/", split_bytes=20_000, chunk_size=4096)
    _fill(recorder, 3000)
    recorder.close()
    files = sorted(bag.glob("*.mcap"))
    assert len(files) > 1 and [f.name for f in files] == [f"session_{k}.mcap" for k in range(len(files))]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert list(meta) == ROSBAG2_KEYS
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == [f.name for f in files] == [f["path"] for f in meta["files"]]
    assert meta["message_count"] == 3000 == sum(f["message_count"] for f in meta["files"])
    topic = meta["topics_with_message_count"][0]
    assert topic["message_count"] == 3000 and topic["topic_metadata"]["name"] == "/joint_states"
    assert topic["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 1_000_000_000
    assert meta["duration"]["nanoseconds"] == 2999 * 1_000_000
    # rosbags opens the directory as a bag; every message is there, in order
    positions = [m.position[0] for _, m in read_with_rosbags(bag)["/joint_states"]]
    assert positions == [float(k) for k in range(3000)]
    # each file's rosbag2 record: the bag as it was when that file was finished; the last one = metadata.yaml
    records = [rosbag2_record(f) for f in files]
    assert [len(r["files"]) for r in records] == list(range(1, len(files) + 1))
    assert records[-1] == meta
    # a directory that holds something is never written into
    again = TorqueRecorder(bag)
    again.close()
    assert again.path == tmp_path / "session_1" and again.renamed


def test_a_single_mcap_file_carries_the_rosbag2_record_and_type_hashes(tmp_path):
    recorder = TorqueRecorder(tmp_path / "one.mcap")
    _fill(recorder, 10)
    recorder.close()
    assert recorder.paths == [tmp_path / "one.mcap"] and not (tmp_path / "metadata.yaml").exists()
    record = rosbag2_record(tmp_path / "one.mcap")
    assert list(record) == ROSBAG2_KEYS and record["relative_file_paths"] == ["one.mcap"]
    assert record["message_count"] == 10


def test_node_bag_directory_matches_what_rosbag2_would_write(tmp_path):
    """The node records a bag directory; its topics' type hashes are those the DDS graph gives for the
    node's publishers (what rosbag2's recorder stores); outputs are logged at their cycle's time."""
    bag = tmp_path / "live"
    ros = InProcess(record_path=f"{bag}/", diagnostics_period=0.2, state_source="measured")
    rng = np.random.default_rng(1)
    for _ in range(20):
        ros.peer.exchange(ros.names, *rng.uniform(-0.5, 0.5, (2, 12)))
    graph = {}
    for topic in ("/feedforward/torques", "/feedforward/effort_commands", "/diagnostics", "/joint_states"):
        infos = ros.peer.node.get_publishers_info_by_topic(topic)
        graph[topic] = {str(i.topic_type_hash) for i in infos}
    ros.peer.spin_for(0.3)
    ros.close()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    hashes = {t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
              for t in meta["topics_with_message_count"]}
    for topic, seen in graph.items():
        assert seen == {hashes[topic]}, (topic, seen, hashes[topic])
    with open(bag / "live_0.mcap", "rb") as stream:
        reader = make_reader(stream)
        channels = reader.get_summary().channels.values()
        assert {c.topic: c.metadata["topic_type_hash"] for c in channels} == hashes
        assert all(c.metadata["offered_qos_profiles"] for c in channels)
    assert rosbag2_record(bag / "live_0.mcap") == meta
    messages = read_with_rosbags(bag)
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == \
        {topic: len(v) for topic, v in messages.items()}
    # trigger joint_states: each answer is logged at the log time of the state that started its cycle
    # (the watchdog's zero commands, when the states pause, at the watchdog's time)
    state_times = {t for t, _ in messages["/joint_states"]}
    answers = [t for t, m in messages["/feedforward/torques"] if any(m.effort)]
    assert len(answers) >= 20 and set(answers) <= state_times


def test_both_mcap_engines_write_the_same_messages_schemas_channels_and_rosbag2_record(tmp_path):
    """engine "foxglove" (foxglove-sdk's Rust writer, replay's output) against "mcap" (the default)."""
    pytest.importorskip("foxglove")
    from lagrange_dynamics.errors import RecordingError
    from lagrange_dynamics.recording import Ros2McapFile
    from lagrange_dynamics.replay.cli import TORQUES_QOS

    rng = np.random.default_rng(12)
    payloads = [rng.bytes(int(rng.integers(8, 300))) for _ in range(3000)]
    stamps = np.cumsum(rng.integers(1, 2_000_000, 3000)).tolist()
    contents = {}
    for engine in ("mcap", "foxglove"):
        (tmp_path / engine).mkdir()
        path = tmp_path / engine / "run.mcap"  # the same name: the rosbag2 record names the file
        with Ros2McapFile(path, chunk_size=64 * 1024, engine=engine) as out:
            assert out.engine == engine
            out.add_topic("/a", "sensor_msgs/msg/JointState", TORQUES_QOS)
            out.add_topic("/b", "std_msgs/msg/Float64MultiArray")
            out.write_many("/a", payloads[:2000], stamps[:2000])
            for data, stamp in zip(payloads[2000:], stamps[2000:]):
                out.write("/b", data, stamp, stamp)
            if engine == "foxglove":
                with pytest.raises(RecordingError, match="publish"):
                    out.write("/b", b"x", 5, 6)
        with path.open("rb") as f:
            reader = make_reader(f)
            assert reader.get_header().profile == "ros2"
            messages = [(c.topic, c.message_encoding, c.metadata, s.name, s.encoding, s.data, m.log_time,
                         m.publish_time, m.data) for s, c, m in reader.iter_messages(log_time_order=True)]
            metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        contents[engine] = (messages, metadata)
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as bag:  # as rosbag2 would
            assert {c.topic: c.msgcount for c in bag.connections} == {"/a": 2000, "/b": 1000}
    assert contents["foxglove"] == contents["mcap"] and len(contents["mcap"][0]) == 3000
    assert "rosbag2" in contents["mcap"][1]


def test_the_block_writer_process_writes_what_the_file_writer_writes_and_reports_its_failures(tmp_path):
    """recording/block_writer_process.py (replay's output): the same messages as Ros2McapFile in this
    process; an existing file refused at once; a child that dies is an error naming it, never silence."""
    from lagrange_dynamics.errors import RecordingError
    from lagrange_dynamics.recording import Ros2McapFile
    from lagrange_dynamics.recording.block_writer_process import BlockWriterProcess

    rng = np.random.default_rng(13)
    blocks = [rng.integers(0, 256, (int(rng.integers(1, 500)), 40), dtype=np.uint8) for _ in range(12)]
    stamps = np.cumsum(rng.integers(1, 10**6, sum(len(b) for b in blocks)))
    paths = {}
    for kind in ("child", "here"):
        (tmp_path / kind).mkdir()
        path = paths[kind] = tmp_path / kind / "out.mcap"
        with (BlockWriterProcess(path, engine="mcap") if kind == "child" else Ros2McapFile(path)) as out:
            out.add_topic("/a", "std_msgs/msg/Float64MultiArray")
            first = 0
            for block in blocks:
                times = stamps[first:first + len(block)]
                if kind == "child":
                    out.write_block("/a", block, times)
                else:
                    out.write_many("/a", [row.tobytes() for row in block], times.tolist())
                first += len(block)
    assert out.path == paths["here"]
    read = {kind: [(m.log_time, m.publish_time, m.sequence, m.data) for _, _, m in
                   make_reader(path.open("rb")).iter_messages(log_time_order=False)] for kind, path in paths.items()}
    assert read["child"] == read["here"] and len(read["here"]) == len(stamps)

    with pytest.raises(RecordingError, match="exists|File exists"):
        BlockWriterProcess(paths["child"])
    writer = BlockWriterProcess(tmp_path / "killed.mcap", engine="mcap")
    writer.add_topic("/a", "std_msgs/msg/Float64MultiArray")
    writer.write_block("/a", blocks[0], stamps[:len(blocks[0])])
    writer._child.kill()  # the fault: the writing process dies
    with pytest.raises(RecordingError, match="ended without a word"):
        for _ in range(200):  # the next calls find it dead
            writer.write_block("/a", blocks[0], stamps[:len(blocks[0])])
        writer.finish()
