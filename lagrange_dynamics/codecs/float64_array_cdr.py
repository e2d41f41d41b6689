"""Canonical CDR of std_msgs/Float64MultiArray effort commands, many at a time.

The node's ``~/effort_commands`` carry an empty layout and one float64 per joint: every message of
a run has the same length, the doubles at its end. Replay writes one per cycle; through rosbags'
objects that took 10 µs a message (12 % of a replay, doc/recording_replay.md). This writes the
doubles of N messages into copies of one template that rosbags serialised, as
:class:`~lagrange_dynamics.codecs.joint_state_cdr.JointStateEncoder` does for JointStates: equal
byte for byte to rosbags and to rclpy (tested). numpy and rosbags only.
"""

from __future__ import annotations

import numpy as np
from rosbags.typesys import Stores, get_typestore

__all__ = ["EffortCommandEncoder"]

TYPE = "std_msgs/msg/Float64MultiArray"
_STORE = get_typestore(Stores.ROS2_JAZZY)


class EffortCommandEncoder:
    """Float64MultiArray messages of ``n`` values with an empty layout (the node's effort commands)."""

    def __init__(self, n: int) -> None:
        message = _STORE.types[TYPE](layout=_STORE.types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                                     data=np.zeros(n))
        self._template = np.frombuffer(bytes(_STORE.serialize_cdr(message, TYPE)), dtype=np.uint8)
        self.n = n
        self._offset = self._template.size - 8 * n  # the doubles close the message

    def encode(self, rows: np.ndarray) -> list[bytes]:
        """Messages for ``rows`` (N, n) [N m | N], as bytes each."""
        block = self.encode_block(rows)
        width = block.shape[1]
        flat = block.tobytes()
        return [flat[k * width:(k + 1) * width] for k in range(block.shape[0])]

    def encode_block(self, rows: np.ndarray) -> np.ndarray:
        """The messages of :meth:`encode` as the rows of one (N, message bytes) uint8 array."""
        rows = np.ascontiguousarray(rows, dtype="<f8")
        count = rows.shape[0]
        block = np.tile(self._template, (count, 1))
        block[:, self._offset:] = rows.view(np.uint8).reshape(count, 8 * self.n)
        return block
