"""A device description back to the YAML schema of model.py (e.g. a model with identified parameters).

:func:`device_to_dict` is the inverse of :func:`~lagrange_dynamics.model.device_from_dict` for
every field that schema has: exact rotation matrices (from a URDF) are written as roll-pitch-yaw
(R = Rz(yaw)·Ry(pitch)·Rx(roll), to rounding), inertias as URDF's six numbers. What the YAML
schema cannot say is refused, not dropped: frame names and a base frame other than R_0 (a URDF's
fixed joints), locked joints. A model whose chains come from a URDF file is written as a YAML that
names that file and overrides its fitted parameters per joint (:func:`write_urdf_overrides_yaml`,
:mod:`lagrange_dynamics.model_overrides`): the URDF stays the user's.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import ArmSpec, DeviceSpec, LinkSpec, matrix_to_rpy

__all__ = ["device_to_dict", "write_device_yaml", "write_urdf_overrides_yaml"]


def _floats(values) -> list[float]:
    return [float(v) for v in values]


def _link_to_dict(link: LinkSpec) -> dict:
    inertia = np.asarray(link.inertia, float)
    out: dict[str, Any] = {
        "joint": link.joint, "type": link.type, "axis": _floats(link.axis), "mass": float(link.mass),
        "inertia": _floats([inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]),
        "r_a": _floats(link.r_a), "r_e": _floats(link.r_e),
        "origin_rpy": _floats(matrix_to_rpy(link.origin_matrix)) if link.origin_rotation is not None else _floats(link.origin_rpy),
    }
    if math.isfinite(link.effort_limit):
        out["effort_limit"] = float(link.effort_limit)
    if link.viscous_friction or link.coulomb_friction:
        out["friction"] = {"viscous": float(link.viscous_friction), "coulomb": float(link.coulomb_friction)}
        if link.coulomb_velocity:
            out["friction"]["coulomb_velocity"] = float(link.coulomb_velocity)
    if link.position_limits != (-math.inf, math.inf):
        out["position_limits"] = _floats(link.position_limits)
    for key in ("velocity_limit", "acceleration_limit"):
        if math.isfinite(getattr(link, key)):
            out[key] = float(getattr(link, key))
    return out


def _arm_to_dict(arm: ArmSpec) -> dict:
    unsaid = [what for what, present in (
        ("frame names", bool(arm.base_frame or arm.tool_frame)),
        ("a base frame other than R_0", arm.base_frame_rotation is not None or arm.base_frame_xyz is not None),
        ("locked joints", bool(arm.locked_joints))) if present]
    if unsaid:
        raise ModelError(f"arm '{arm.name}': the YAML schema cannot describe its {', '.join(unsaid)} (from a URDF?)")
    return {"name": arm.name,
            "base": {"xyz": _floats(arm.base_xyz), "rpy": _floats(matrix_to_rpy(arm.base_matrix))
                     if arm.base_rotation is not None else _floats(arm.base_rpy)},
            "tool": {"xyz": _floats(arm.tool_xyz), "rpy": _floats(matrix_to_rpy(arm.tool_matrix))},
            "links": [_link_to_dict(link) for link in arm.links]}


def device_to_dict(spec: DeviceSpec) -> dict:
    """The device as the YAML schema's mapping (module docstring).

    Raises:
        ModelError: a field the schema cannot describe, naming the arm.
    """
    return {"name": spec.name, "gravity": _floats(spec.gravity), "arms": [_arm_to_dict(arm) for arm in spec.arms]}


def _with_calibration(data: dict, torque_offsets: Mapping[str, float] | None) -> dict:
    """``data`` with a ``calibration`` entry for non-empty torque offsets (:mod:`~lagrange_dynamics.model_calibration`)."""
    if torque_offsets:
        data["calibration"] = {"torque_offsets": {joint: float(v) for joint, v in torque_offsets.items()}}
    return data


def write_device_yaml(spec: DeviceSpec, path: str | Path, comment: str = "",
                      torque_offsets: Mapping[str, float] | None = None) -> Path:
    """Write :func:`device_to_dict` as YAML (``comment`` lines first, as ``#`` comments), with the
    measurements' ``torque_offsets`` {joint: [N m | N]} as its calibration if given; returns the path."""
    path = Path(path)
    header = "".join(f"# {line}\n" for line in comment.splitlines())
    data = _with_calibration(device_to_dict(spec), torque_offsets)
    path.write_text(header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None), encoding="utf-8")
    return path


def write_urdf_overrides_yaml(spec: DeviceSpec, urdf_path: str | Path, path: str | Path, comment: str = "",
                              torque_offsets: Mapping[str, float] | None = None) -> Path:
    """Write ``spec`` (chains of the URDF file ``urdf_path``, with parameters of its own: an identified
    model) as a YAML that names the URDF (relative to the YAML's folder), its arms, locked joints and
    gravity, and every joint's mass, COM, inertia and friction as ``overrides`` (and
    ``torque_offsets`` as its calibration, as :func:`write_device_yaml`); returns the path.
    Read back by :func:`~lagrange_dynamics.model_files.read_device_file`, it is ``spec``."""
    import os

    from lagrange_dynamics.model_overrides import overrides_of
    path = Path(path)
    data = {"name": spec.name, "gravity": _floats(spec.gravity),
            "urdf": os.path.relpath(Path(urdf_path).resolve(), path.resolve().parent),
            "arms": [{"name": arm.name, "base_link": arm.base_frame_name, "tip_link": arm.tool_frame_name}
                     for arm in spec.arms],
            "locked_joints": {name: float(value) for arm in spec.arms for name, value in arm.locked_joints},
            "overrides": overrides_of(spec)}
    data = _with_calibration(data, torque_offsets)
    header = "".join(f"# {line}\n" for line in comment.splitlines())
    path.write_text(header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None), encoding="utf-8")
    return path
