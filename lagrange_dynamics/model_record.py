"""The model a run used, as a recording carries it: self-contained text that rebuilds the same device.

Why (issue 28, item 1): a recording replayed with a model other than the one it ran gives other
torques and says nothing (a 12-joint default for a URDF arm: every other joint 0.0; a user's URDF
with the default's joint names: 9 N m off). Every recording the node writes therefore carries its
model on ``~/model`` (``std_msgs/String``, one message at the start, transient local as a latched
topic), and a URDF model also on ``/robot_description`` as robot_state_publisher publishes it
(what rosbag2 and Foxglove users expect). Replay builds its device from that text by the same
loaders and rules a model file goes through (:mod:`~lagrange_dynamics.model`,
:mod:`~lagrange_dynamics.urdf`): a recorded NaN is refused like a NaN in a file.

The record is JSON, one of two forms:

* ``{"form": "yaml", "text": …}``: a model in the YAML schema (doc/model.md), its text as read;
* ``{"form": "urdf", "urdf": …, "arms": [[name, base_link, tip_link], …] | null, "gravity": [3],
  "locked_joints": {joint: position}, "name": str | null}``: chains of a URDF (a ``.urdf`` file, a
  YAML that names one with ``urdf:``, the ``robot_description`` parameter or topic), the URDF's
  text in it (a YAML's relative file name resolved when the run started).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import DeviceSpec, device_from_dict
from lagrange_dynamics.model_text import MAX_MODEL_BYTES, read_text_file, urdf_text

__all__ = ["MODEL_TOPIC_SUFFIX", "MODEL_TYPE", "ROBOT_DESCRIPTION_TOPIC", "device_from_record", "record_of_file", "urdf_record",
           "yaml_record"]

MODEL_TOPIC_SUFFIX = "/model"  # the node's ~/model
MODEL_TYPE = "std_msgs/msg/String"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"  # robot_state_publisher's (URDF text, transient local)


def yaml_record(text: str) -> str:
    """The record of a model in the YAML schema (its text)."""
    return json.dumps({"form": "yaml", "text": text})


def urdf_record(urdf: str, arms: Sequence[tuple[str, str, str]] | None, gravity: Sequence[float],
                locked_joints: Mapping[str, float] | None = None, name: str | None = None,
                overrides: Mapping[str, Mapping] | None = None) -> str:
    """The record of chains of a URDF (``device_from_urdf``'s arguments, the URDF as text) and the
    overrides of a YAML beside it (:mod:`lagrange_dynamics.model_overrides`, as the YAML has them)."""
    return json.dumps({"form": "urdf", "urdf": urdf, "arms": [list(a) for a in arms] if arms else None,
                       "gravity": [float(g) for g in gravity], "locked_joints": dict(locked_joints or {}),
                       "name": name, "overrides": dict(overrides or {})})


def record_of_file(path: str | Path) -> str:
    """The record of a model file as :func:`~lagrange_dynamics.model_files.read_device_file` reads it
    (the same forms; a YAML's ``urdf:`` file taken in). Raises ModelError as reading it would."""
    from lagrange_dynamics.model_files import urdf_yaml_arguments

    path = Path(path)
    if path.suffix.lower() == ".urdf":
        return urdf_record(read_text_file(path, "URDF file"), None, (0.0, 0.0, -9.81))
    text = read_text_file(path, "model file")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ModelError(f"{path}: not valid YAML: {exc}") from None
    if isinstance(data, Mapping) and "urdf" in data:
        urdf_path, arms, gravity, name, locked, overrides = urdf_yaml_arguments(data, path)
        return urdf_record(read_text_file(urdf_path, "URDF file"), arms, gravity, locked, name, overrides)
    return yaml_record(text)


def device_from_record(record: str, where: str) -> DeviceSpec:
    """The device a record describes, validated as a model file is. Raises ModelError naming
    ``where`` (e.g. the bag's topic) when the record is not one or its model is invalid."""
    if not isinstance(record, str) or len(record) > 2 * MAX_MODEL_BYTES:
        raise ModelError(f"{where}: not a model record")
    try:
        data: Any = json.loads(record)
    except ValueError as exc:
        raise ModelError(f"{where}: not a model record (not JSON: {exc})") from None
    form = data.get("form") if isinstance(data, dict) else None
    if form == "yaml" and isinstance(data.get("text"), str):
        try:
            model = yaml.safe_load(data["text"])
        except yaml.YAMLError as exc:
            raise ModelError(f"{where}: its YAML model is not valid YAML: {exc}") from None
        return device_from_dict(model, source=where)
    if form == "urdf" and isinstance(data.get("urdf"), str):
        from lagrange_dynamics.urdf import device_from_urdf

        arms = data.get("arms")
        if arms is not None and not (isinstance(arms, list) and all(
                isinstance(a, list) and len(a) == 3 and all(isinstance(s, str) for s in a) for a in arms)):
            raise ModelError(f"{where}: field 'arms': expected [[name, base_link, tip_link], …], got {arms!r}")
        locked = data.get("locked_joints") or {}
        if not isinstance(locked, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in locked.values()):
            raise ModelError(f"{where}: field 'locked_joints': expected a mapping joint: finite position, got {locked!r}")
        name = data.get("name") if isinstance(data.get("name"), str) else None
        try:
            spec = device_from_urdf(urdf_text(data["urdf"], where), [tuple(a) for a in arms] if arms else None,
                                    data.get("gravity", (0.0, 0.0, -9.81)), name=name, locked_joints=locked)
        except ModelError as exc:
            raise ModelError(f"{where}: its URDF: {exc}") from None
        from lagrange_dynamics.model_overrides import apply_overrides
        return apply_overrides(spec, data.get("overrides"), where)
    raise ModelError(f"{where}: not a model record (form {form!r}; expected 'yaml' or 'urdf')")
