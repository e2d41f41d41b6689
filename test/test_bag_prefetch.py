"""Reading a bag in a child process (codecs/bag_prefetch.py) gives what reading in-process gives.

The same messages in the same order from rosbag2 MCAP and SQLite bags, across many blocks; a bag
corrupt in the middle gives the same messages and then the same ReplayError; replay's output is
the same with the reading process as without.
"""

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin
from test_replay import _foreign_bag

from lagrange_dynamics import default_model_path
from lagrange_dynamics.codecs import bag as bag_module
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.codecs.bag_prefetch import prefetched_messages
from lagrange_dynamics.errors import ReplayError
from lagrange_dynamics.recording import Ros2McapFile
from lagrange_dynamics.replay.cli import main as replay_main

TOPICS = ["/joint_states", "/feedforward/joint_trajectory"]


@pytest.mark.parametrize("storage", [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_the_reading_process_gives_the_same_messages_in_the_same_order(tmp_path, storage):
    path, _, _ = _foreign_bag(tmp_path, storage, np.random.default_rng(8))
    with BagSource(path) as source:
        direct = list(source.messages(TOPICS, prefetch=False))
        counter = [0]
        ahead = list(prefetched_messages(path, TOPICS, counter, block_bytes=700))  # a block per few messages
        assert list(source.messages(TOPICS, prefetch=True)) == direct
        assert source.messages_read == 2 * len(direct)
    assert len(direct) == 41 and {t for t, _, _ in direct} == set(TOPICS)
    assert ahead == direct and counter == [41]


def _corrupt_in_the_middle(tmp_path):
    path = tmp_path / "corrupt.mcap"
    with Ros2McapFile(path, chunk_size=2000) as out:
        out.add_topic("/joint_states", "std_msgs/msg/Float64MultiArray")
        for k in range(400):
            out.write("/joint_states", bytes(range(k % 200, k % 200 + 56)), 1_000 + k, 1_000 + k)
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + 64] = bytes(64)  # inside a chunk's compressed records; the index is intact
    path.write_bytes(bytes(data))
    return path


def _read_until_error(source, prefetch):
    got = []
    with pytest.raises(ReplayError) as error:
        for message in source.messages(["/joint_states"], prefetch=prefetch):
            got.append(message)
    return got, str(error.value)


def test_a_bag_corrupt_in_the_middle_gives_the_same_messages_then_the_same_error(tmp_path):
    path = _corrupt_in_the_middle(tmp_path)
    with BagSource(path) as source:
        direct, direct_error = _read_until_error(source, False)
    with BagSource(path) as source:
        ahead, ahead_error = _read_until_error(source, True)
    assert 0 < len(direct) < 400 and ahead == direct
    assert ahead_error == direct_error and "truncated or corrupt" in direct_error and str(path) in direct_error


def test_replay_is_the_same_with_the_reading_process(tmp_path, monkeypatch):
    path, _, _ = _foreign_bag(tmp_path, StoragePlugin.MCAP, np.random.default_rng(9))
    tables = []
    for threshold in (10**9, 0):  # never, always
        monkeypatch.setattr(bag_module, "PREFETCH_MESSAGES", threshold)
        csv = tmp_path / f"out_{threshold}.csv"
        assert replay_main([str(path), "--model", str(default_model_path()), "--state-source", "measured", "--csv", str(csv),
                            "--no-progress"]) == 0
        tables.append(np.loadtxt(csv, delimiter=",", skiprows=1))
    assert tables[0].shape == (40, 49)
    np.testing.assert_array_equal(tables[0], tables[1])
