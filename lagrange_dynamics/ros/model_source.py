"""Where a node's device model comes from: ``model_file``, the ``robot_description`` parameter, or
the ``robot_description`` topic, as robot_state_publisher publishes it (transient local).

Shared by ``lagrange_feedforward_node`` and ``lagrange_trajectory_feedforward``: the same
parameters, the same errors, the same start-up log line naming the real source. Order: the
``robot_description`` parameter when set; else the topic named by ``robot_description_topic``
when set (the node waits up to ``robot_description_timeout`` for it, saying so); else ``model_file``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path

import rclpy
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from lagrange_dynamics.dynamics.device import Device, load_device
from lagrange_dynamics.errors import LagrangeError, ModelError
from lagrange_dynamics.model import check_gravity
from lagrange_dynamics.model_record import record_of_file, urdf_record
from lagrange_dynamics.model_text import read_text_file
from lagrange_dynamics.resources import default_model_path
from lagrange_dynamics.model_calibration import read_calibration
from lagrange_dynamics.urdf import locked_joints_line, parse_locked_joints

__all__ = ["LoadedModel", "ModelSourceError", "ROBOT_DESCRIPTION_QOS", "array_parameter", "declare_model_parameters", "load_model"]

# robot_state_publisher's latched URDF: what a late joiner still receives.
ROBOT_DESCRIPTION_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
DEFAULT_GRAVITY = (0.0, 0.0, -9.81)  # [m/s²] the gravity parameter's default



class ModelSourceError(LagrangeError):
    """The model cannot be loaded; the message names the parameter and the reason."""


@dataclass(frozen=True)
class LoadedModel:
    """The device and where it came from, in words for the start-up log."""

    device: Device
    source: str
    record: str = ""  #: the model as a recording carries it (:mod:`lagrange_dynamics.model_record`)
    urdf: str = ""  #: its URDF text, if it is one (recorded on /robot_description)


def declare_model_parameters(node: Node) -> None:
    """Declare the model parameters (all read-only) on ``node``."""
    d = ParameterDescriptor
    node.declare_parameter("model_file", str(default_model_path()), d(
        description="device model: YAML (see doc/model.md) or .urdf; used when no robot_description is given",
        read_only=True))
    node.declare_parameter("robot_description", "", d(
        description="URDF text, as robot_state_publisher publishes it; used instead of model_file when set",
        read_only=True))
    node.declare_parameter("robot_description_topic", "", d(
        description="with robot_description empty: wait for the URDF on this topic (std_msgs/String, transient "
                    "local, as robot_state_publisher publishes /robot_description); empty = use model_file",
        read_only=True))
    node.declare_parameter("robot_description_timeout", 10.0, d(
        description="how long to wait for the URDF on robot_description_topic at start-up [s]",
        floating_point_range=[FloatingPointRange(from_value=0.1, to_value=3600.0, step=0.0)], read_only=True))
    for key, what in (("arm_names", "names"), ("arm_base_links", "base links"), ("arm_tip_links", "tip links")):
        node.declare_parameter(key, Parameter.Type.STRING_ARRAY, d(
            description=f"with a URDF: the arms' {what}, one per arm (unset: the URDF's single chain)",
            read_only=True))
    node.declare_parameter("gravity", list(DEFAULT_GRAVITY), d(
        description="with a URDF: gravity in the URDF root frame [m/s²], 3 finite numbers, |g| <= 100 "
                    "(checked at start whatever the model)", read_only=True))
    node.declare_parameter("locked_joints", Parameter.Type.STRING_ARRAY, d(
        description="with a URDF: 'joint:position' [rad | m] for movable joints off the arms' chains (a gripper's "
                    "other finger, a tool joint), locked there and merged into the body they hang from; the "
                    "others are locked at 0", read_only=True))


def array_parameter(node: Node, name: str) -> list:
    """An array parameter's values; [] when it is declared without a default and not set."""
    try:
        return list(node.get_parameter(name).value)
    except rclpy.exceptions.ParameterUninitializedException:
        return []


def wait_for_description(node: Node, topic: str, timeout_s: float) -> str:
    """The URDF text on ``topic`` (transient local), spinning ``node`` on a scratch executor for at
    most ``timeout_s`` [s]. Raises ModelSourceError naming the topic when none comes."""
    received: list[str] = []
    subscription = node.create_subscription(String, topic, lambda msg: received.append(msg.data),
                                            ROBOT_DESCRIPTION_QOS)
    node.get_logger().info(f"waiting up to {timeout_s:g} s for the URDF on {subscription.topic_name} "
                           "(robot_description_topic)")
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    deadline = time.monotonic() + timeout_s
    try:
        while not received and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=min(0.1, max(deadline - time.monotonic(), 0.0)))
    finally:
        executor.remove_node(node)
        executor.shutdown()
        name = subscription.topic_name
        node.destroy_subscription(subscription)
    if not received:
        raise ModelSourceError(f"robot_description_topic: no URDF on {name} within {timeout_s:g} s "
                               "(robot_description_timeout); is robot_state_publisher running on this domain?")
    return received[-1]


def load_model(node: Node) -> LoadedModel:
    """The device named by ``node``'s model parameters (see the module docstring for the order);
    logs one INFO line naming the joints locked off the chains, if any.

    Raises:
        ModelSourceError: naming the parameter (model_file, robot_description, …) and the problem.
    """
    param = lambda name: node.get_parameter(name).value  # noqa: E731
    try:  # checked first, whatever the model: a bad value is a configuration error either way
        gravity = check_gravity(list(param("gravity")), "parameter 'gravity'")
    except ModelError as exc:
        raise ModelSourceError(str(exc)) from None
    description, source = param("robot_description"), "the robot_description parameter"
    topic = param("robot_description_topic")
    if not description and topic:
        description = wait_for_description(node, topic, float(param("robot_description_timeout")))
        source = f"the URDF on {node.resolve_topic_name(topic)}"
        if not description:
            raise ModelSourceError(f"robot_description_topic: {topic} carried an empty URDF")
    names, bases, tips = (array_parameter(node, k) for k in ("arm_names", "arm_base_links", "arm_tip_links"))
    if not (len(names) == len(bases) == len(tips)):
        raise ModelSourceError(f"arm_names, arm_base_links, arm_tip_links: {len(names)}, {len(bases)} and "
                               f"{len(tips)} entries; give one of each per arm")
    try:
        locked = parse_locked_joints(array_parameter(node, "locked_joints"))
    except ModelError as exc:
        raise ModelSourceError(str(exc)) from None
    path = param("model_file")
    urdf_file = not description and str(path).lower().endswith(".urdf")  # gravity from the parameter
    if not description and not urdf_file:
        try:
            loaded = LoadedModel(load_device(path), path, record_of_file(path))
        except LagrangeError as exc:
            raise ModelSourceError(f"model_file: {exc}") from None
        recorded = json.loads(loaded.record)
        if recorded["form"] == "urdf":  # a YAML naming a URDF
            loaded = replace(loaded, urdf=recorded["urdf"])
        offsets = read_calibration(path)
        if offsets:
            node.get_logger().info(f"the model file {path} carries torque offsets for {sorted(offsets)} (a calibration "
                                   "of measured torques, identification's): not part of the model, never fed forward")
        if tuple(gravity) != DEFAULT_GRAVITY and tuple(gravity) != tuple(loaded.device.spec.gravity):
            node.get_logger().warning(f"parameter 'gravity' {list(gravity)} is not used: the model file {path} "
                                      f"gives its own, {list(loaded.device.spec.gravity)} m/s² (the parameter is "
                                      "for a URDF)")
        return loaded
    from lagrange_dynamics.urdf import device_from_urdf
    arms = list(zip(names, bases, tips)) or None
    try:
        device = Device(device_from_urdf(Path(path) if urdf_file else description, arms, gravity=gravity,
                                         locked_joints=locked))
        text = read_text_file(Path(path), "URDF file") if urdf_file else description
    except LagrangeError as exc:
        key = "model_file" if urdf_file else \
            "robot_description" if source.startswith("the robot_description") else "robot_description_topic"
        raise ModelSourceError(f"{key}: {exc}") from None
    line = locked_joints_line(device)
    if line:
        node.get_logger().info(line)
    return LoadedModel(device, path if urdf_file else source, urdf_record(text, arms, gravity, locked), text)
