"""Build the node's ROS output messages (parsing of inputs: :mod:`lagrange_dynamics.feedforward.messages`),
and the descriptor ranges of its run-time settings (the library's, :data:`~lagrange_dynamics.feedforward.checks.SETTING_RANGES`)."""

from __future__ import annotations

import array

import yaml

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from lagrange_dynamics.feedforward.checks import SETTING_RANGES

__all__ = ["TorqueMessages", "ns_to_time", "qos_profiles_yaml", "setting_range"]

_INFINITE = {"sec": 9223372036, "nsec": 854775807}  # rosbag2's spelling of "no limit" (2**63 - 1 ns)


def _duration(value) -> dict[str, int]:
    ns = value.nanoseconds
    if ns <= 0 or ns >= 2 ** 63 - 1:
        return dict(_INFINITE)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_profiles_yaml(profiles) -> str:
    """rosbag2's ``offered_qos_profiles`` text (Jazzy form: policy names in lower case) of rclpy QoS profiles."""
    return yaml.safe_dump([{
        "history": p.history.name.lower(), "depth": int(p.depth),
        "reliability": p.reliability.name.lower(), "durability": p.durability.name.lower(),
        "deadline": _duration(p.deadline), "lifespan": _duration(p.lifespan),
        "liveliness": p.liveliness.name.lower(), "liveliness_lease_duration": _duration(p.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(p.avoid_ros_namespace_conventions),
    } for p in profiles], sort_keys=False)


def setting_range(name: str) -> list[FloatingPointRange]:
    """A run-time setting's ``floating_point_range``: the range the library checks it by (one home)."""
    low, high, _ = SETTING_RANGES[name]
    return [FloatingPointRange(from_value=low, to_value=high, step=0.0)]


def ns_to_time(ns: int) -> Time:
    """Integer nanoseconds → builtin_interfaces/Time."""
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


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
