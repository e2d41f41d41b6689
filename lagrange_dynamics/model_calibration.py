"""A model file's ``calibration``: torque offsets of the measurements, kept beside the model, never in it.

Torque sensors and current-based torque estimates read a constant offset per joint. Identification
can fit it (``lagrange-identify --offsets``); it is a calibration of the *measured* torques, not a
term of the model: the dynamics never see it and the nodes never feed it forward (a
feedforward torque is what the model says the joint needs, whatever a sensor reads). A YAML model
(the seed's schema, or ``urdf:`` + ``overrides``) may carry it so that the file reproduces the
identification report (measured ≈ model + offset)::

    calibration:
      torque_offsets: {joint_a1: 0.12, joint_a2: -0.4}   # [N m | N] what the sensor reads at zero torque

Every joint named must be one of the model's, every value finite, no other key (each refused,
naming the field). A URDF has no place for it: ``--out NAME.urdf`` leaves it in the report.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

from lagrange_dynamics.errors import ModelError

__all__ = ["CALIBRATION_KEY", "check_calibration", "read_calibration"]

CALIBRATION_KEY = "calibration"
_KEYS = {"torque_offsets"}


def check_calibration(data: Any, joints: list[str] | tuple[str, ...], where: str) -> dict[str, float]:
    """The ``calibration`` mapping's torque offsets, checked: ``{joint: offset}`` [N m | N] ({} for
    None); ModelError naming the file (``where``) and the field otherwise."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ModelError(f"{where}: field 'calibration': expected a mapping {{torque_offsets: {{joint: value}}}}, "
                         f"got {data!r}")
    unknown = sorted(set(map(str, data)) - _KEYS)
    if unknown:
        raise ModelError(f"{where}: field 'calibration': unknown key(s) {unknown} (known: {sorted(_KEYS)})")
    offsets = data.get("torque_offsets") or {}
    if not isinstance(offsets, Mapping):
        raise ModelError(f"{where}: field 'calibration.torque_offsets': expected a mapping joint: value, got {offsets!r}")
    out: dict[str, float] = {}
    for joint, value in offsets.items():
        field = f"calibration.torque_offsets.{joint}"
        if joint not in joints:
            raise ModelError(f"{where}: field '{field}': not a joint of the model {list(joints)}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ModelError(f"{where}: field '{field}': expected a number [N m | N], got {value!r}")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise ModelError(f"{where}: field '{field}': expected a finite number [N m | N], got {value!r}")
        out[str(joint)] = number
    return out


def read_calibration(path: str | Path) -> dict[str, float]:
    """The torque offsets a model file carries (``{}`` for a URDF or a YAML without them), checked
    against the model's joints.

    Raises:
        ModelError: the file is not a valid model, or its calibration is invalid (named).
    """
    import yaml

    from lagrange_dynamics.model_files import read_device_file
    from lagrange_dynamics.model_text import read_text_file
    path = Path(path)
    spec = read_device_file(path)  # the model first: its joints, and every other field checked
    if path.suffix.lower() == ".urdf":
        return {}
    data = yaml.safe_load(read_text_file(path, "model file"))
    return check_calibration(data.get(CALIBRATION_KEY) if isinstance(data, Mapping) else None,
                             [j for arm in spec.arms for j in arm.joint_names], str(path))
