"""Which model a replay uses: ``--model``, else the URDF the bag carries on ``/robot_description``,
else the default device (config/master_arm.yaml); ``--gravity`` overrides the model's gravity.

A bag recorded next to robot_state_publisher holds the robot's own URDF (a latched message on
``/robot_description``), so replaying a foreign bag needs no model file. The choice is said in words,
for the report's first line.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import LagrangeError, ReplayError
from lagrange_dynamics.model import with_gravity
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.resources import default_model_path

__all__ = ["ModelChoice", "ROBOT_DESCRIPTION_TOPIC", "choose_model"]

ROBOT_DESCRIPTION_TOPIC = "/robot_description"
STRING = "std_msgs/msg/String"


@dataclass(frozen=True)
class ModelChoice:
    """The device and where it came from (one line for the report)."""

    device: Device
    source: str


def _bag_urdf(source: BagSource) -> str | None:
    info = source.topics.get(ROBOT_DESCRIPTION_TOPIC)
    if info is None or info.msgtype != STRING or info.count == 0:
        return None
    text = None
    for _, _, raw in source.messages([ROBOT_DESCRIPTION_TOPIC]):
        text = source.deserialize(raw, STRING).data  # the newest one wins, as for a late subscriber
    return text or None


def choose_model(source: BagSource, model: str | None, gravity: Sequence[float] | None = None,
                 arms: Sequence[tuple[str, str, str]] = (), locked: dict[str, float] | None = None) -> ModelChoice:
    """The replay's model (module docstring).

    Args:
        model: a YAML or URDF path (``--model``), or None. gravity: [m/s²] in the model's root frame, or None.
        arms: (name, base link, tip link) per arm, for a URDF (empty: its single chain).
        locked: ``{joint: position}`` for a URDF's movable joints off the chains (others at 0).

    Raises:
        ReplayError: the model cannot be built (the message names the file or the bag topic).
    """
    from_bag = False
    try:
        if model is not None:
            if (arms or locked) and str(model).lower().endswith(".urdf"):
                from lagrange_dynamics.urdf import device_from_urdf
                spec = device_from_urdf(Path(model), list(arms) or None, locked_joints=locked)
            else:
                spec = read_device_file(model)
            where = str(model)
        else:
            text = _bag_urdf(source)
            if text is None:
                spec = read_device_file(default_model_path())
                where = f"{default_model_path()} (the default: the bag has no {ROBOT_DESCRIPTION_TOPIC})"
            else:
                from lagrange_dynamics.urdf import device_from_urdf
                from_bag = True
                spec = device_from_urdf(text, list(arms) or None, locked_joints=locked)
                where = f"the URDF on {ROBOT_DESCRIPTION_TOPIC} in the bag (--model to use another)"
        if gravity is not None:
            spec = with_gravity(spec, gravity)
            where += f", gravity {[float(g) for g in gravity]} m/s² (--gravity)"
        return ModelChoice(Device(spec), where)
    except LagrangeError as exc:
        hint = f" (from {ROBOT_DESCRIPTION_TOPIC} in the bag: --model names another model, --arm its chains)" \
            if from_bag else ""
        raise ReplayError(f"model: {exc}{hint}") from None
