"""Which model a replay uses: ``--model``, else the model the recording carries — the node's own
(``~/model``, :mod:`lagrange_dynamics.model_record`), else a URDF on ``/robot_description`` (a
foreign bag recorded beside robot_state_publisher) — else none: refused, naming what is missing
(issue 28, item 1: a default device silently took the place of the model the run used).
``--gravity`` overrides the model's gravity. A ``--model`` whose joints are not the recorded model's
is refused, naming both. The choice is said in words, for the report's first line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import LagrangeError, ReplayError
from lagrange_dynamics.model import DeviceSpec, check_gravity, with_gravity
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.model_record import MODEL_TOPIC_SUFFIX, ROBOT_DESCRIPTION_TOPIC, device_from_record

__all__ = ["ModelChoice", "ROBOT_DESCRIPTION_TOPIC", "choose_model", "recorded_model"]

STRING = "std_msgs/msg/String"


@dataclass(frozen=True)
class ModelChoice:
    """The device and where it came from (one line for the report)."""

    device: Device
    source: str


def _bag_text(source: BagSource, topic: str) -> str | None:
    """The newest std_msgs/String on ``topic`` (as a late subscriber of a latched topic gets it), or None."""
    info = source.topics.get(topic)
    if info is None or info.msgtype != STRING or info.count == 0:
        return None
    text = None
    for _, _, raw in source.messages([topic]):
        text = source.deserialize(raw, STRING).data
    return text or None


def _model_topic(source: BagSource, node_name: str | None) -> str | None:
    """The bag's ``<node>/model`` topic: ``node_name``'s if given and there, else the only one; None
    if none. Raises ReplayError when several nodes' models are there and none is named."""
    topics = sorted(t for t, info in source.topics.items() if t.endswith(MODEL_TOPIC_SUFFIX) and info.msgtype == STRING)
    if node_name is not None:
        own = node_name.rstrip("/") + MODEL_TOPIC_SUFFIX
        if own in topics:
            return own
    if len(topics) > 1:
        raise ReplayError(f"{source.path}: models of several nodes ({', '.join(topics)}): give one with --model")
    return topics[0] if topics else None


def recorded_model(source: BagSource, node_name: str | None = None) -> tuple[DeviceSpec, str] | None:
    """The model the recording carries, and where (module docstring); None for a bag without one."""
    topic = _model_topic(source, node_name)
    if topic is not None:
        text = _bag_text(source, topic)
        if text is not None:
            return device_from_record(text, f"{source.path}: {topic}"), f"the model recorded on {topic}"
    text = _bag_text(source, ROBOT_DESCRIPTION_TOPIC)
    if text is not None:
        from lagrange_dynamics.urdf import device_from_urdf
        return device_from_urdf(text), f"the URDF on {ROBOT_DESCRIPTION_TOPIC} in the bag"
    return None


def choose_model(source: BagSource, model: str | None, gravity: Sequence[float] | None = None,
                 arms: Sequence[tuple[str, str, str]] = (), locked: dict[str, float] | None = None,
                 node_name: str | None = None) -> ModelChoice:
    """The replay's model (module docstring).

    Args:
        model: a YAML or URDF path (``--model``), or None. gravity: [m/s²] in the model's root frame, or None.
        arms: (name, base link, tip link) per arm, for a URDF (empty: its single chain; also for the
            bag's ``/robot_description``). locked: ``{joint: position}`` for a URDF's movable joints off
            the chains (others at 0). node_name: the node whose ``~/model`` to take (None: the bag's only one).

    Raises:
        ReplayError: no model (none given, none recorded), a given one whose joints are not the
            recorded one's, or a model that cannot be built (the message names the file or the bag topic).
    """
    from_bag = False
    try:
        if gravity is not None:  # checked before any model is read: the same rule as a model file's
            gravity = check_gravity(gravity, "--gravity")
        if model is not None:
            spec = read_device_file(model, list(arms), locked)
            where = str(model)
            recorded = _recorded_for_check(source, node_name)
            if recorded is not None and _joints(recorded[0]) != _joints(spec):
                raise ReplayError(f"--model {model}: its joints {list(_joints(spec))} are not those of "
                                  f"{recorded[1]} {list(_joints(recorded[0]))}: the recording ran another model")
        else:
            topic = _model_topic(source, node_name)
            if (arms or locked) and topic is None and _bag_text(source, ROBOT_DESCRIPTION_TOPIC) is not None:
                from lagrange_dynamics.urdf import device_from_urdf
                from_bag = True
                spec = device_from_urdf(_bag_text(source, ROBOT_DESCRIPTION_TOPIC), list(arms) or None,
                                        locked_joints=locked)
                where = f"the URDF on {ROBOT_DESCRIPTION_TOPIC} in the bag (--model to use another)"
            else:
                from_bag = True
                if (arms or locked) and topic is not None:
                    raise ReplayError(f"{source.path}: --arm/--lock name chains of a URDF, but the recording carries "
                                      f"the model its node ran ({topic}), chains and all: give --model with the URDF "
                                      "to choose other chains")
                recorded = recorded_model(source, node_name)
                if recorded is None:
                    raise ReplayError(f"{source.path}: the recording carries no model (no <node>{MODEL_TOPIC_SUFFIX}, "
                                      f"no {ROBOT_DESCRIPTION_TOPIC}): give the one it ran with --model (YAML or URDF)")
                spec, where = recorded[0], recorded[1] + " (--model to use another)"
        if gravity is not None:
            spec = with_gravity(spec, gravity)
            where += f", gravity {[float(g) for g in gravity]} m/s² (--gravity)"
        return ModelChoice(Device(spec), where)
    except ReplayError:
        raise
    except LagrangeError as exc:
        hint = " (from the bag: --model names another model, --arm its chains)" if from_bag else ""
        raise ReplayError(f"model: {exc}{hint}") from None


def _recorded_for_check(source: BagSource, node_name: str | None) -> tuple[DeviceSpec, str] | None:
    """The recording's own model, to check a ``--model`` against (None: none, or one that does not build:
    the given model is the user's answer to that)."""
    try:
        return recorded_model(source, node_name)
    except LagrangeError:
        return None


def _joints(spec: DeviceSpec) -> tuple[str, ...]:
    return tuple(j for arm in spec.arms for j in arm.joint_names)
