"""Build the node's ROS output messages (parsing of inputs: :mod:`lagrange_dynamics.feedforward.messages`)."""

from __future__ import annotations

import array

from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

__all__ = ["TorqueMessages", "effort_command", "ns_to_time"]


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds → builtin_interfaces/Time."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def effort_command(values: list[float]) -> Float64MultiArray:
    """A ForwardCommandController command (values in its ``joints`` order)."""
    msg = Float64MultiArray()
    msg.data = array.array("d", values)
    return msg


class TorqueMessages:
    """The node's two outputs, built into reused message objects (``publish`` serialises at once).

    Args:
        names: joint names of ``~/torques`` (the device order), set once.
    """

    def __init__(self, names: list[str]) -> None:
        self._torques = JointState()
        self._torques.name = list(names)
        self._command = Float64MultiArray()

    def command(self, values: list[float]) -> Float64MultiArray:
        """``~/effort_commands``: the values in the controller's joint order."""
        self._command.data = array.array("d", values)
        return self._command

    def torques(self, stamp_ns: int, q: list[float], qd: list[float], effort: list[float]) -> JointState:
        """``~/torques``: the state the model used and its torques P, stamped with the sample time."""
        msg = self._torques
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.position = array.array("d", q)
        msg.velocity = array.array("d", qd)
        msg.effort = array.array("d", effort)
        return msg
