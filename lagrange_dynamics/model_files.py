"""Model files: a device model from a YAML file (the seed's form, or ``urdf:`` + arms) or a URDF.

The one place that reads model files, above both forms: :mod:`lagrange_dynamics.model` (the
specs and the YAML/dict form) and :mod:`lagrange_dynamics.urdf` (URDF text) do not import each
other's loading; this module chooses between them by the file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import yaml

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model_calibration import CALIBRATION_KEY, check_calibration
from lagrange_dynamics.model import DeviceSpec, _URDF_ARM_KEYS, _URDF_DEVICE_KEYS, _Where, _check_keys, _number, \
    check_gravity, device_from_dict
from lagrange_dynamics.model_overrides import apply_overrides, check_overrides
from lagrange_dynamics.model_text import read_text_file
from lagrange_dynamics.urdf import device_from_urdf

__all__ = ["read_device_file", "urdf_file_of", "urdf_yaml_arguments"]


def read_device_file(path: str | Path, arms: list[tuple[str, str, str]] | None = None,
                     locked_joints: Mapping[str, float] | None = None) -> DeviceSpec:
    """Read and validate a device model: a YAML file (the seed's form, or ``urdf:`` + arms) or a ``.urdf``.

    A YAML with ``urdf: file.urdf`` (relative to the YAML) takes its chains from the URDF:
    ``arms: [{name, base_link, tip_link}, …]`` (without arms: the URDF's single chain), and
    ``locked_joints: {joint: position}`` for movable joints off the chains (others are locked at 0).

    Args:
        arms: for a ``.urdf``: (name, base link, tip link) per arm (the tools' ``--arm``); None or
            empty: its single chain. locked_joints: for a ``.urdf``, as in the YAML (``--lock``).

    Raises:
        ModelError: the file is missing, not YAML/URDF, or invalid (the message names the file);
            arms or locked joints given for a YAML model (it names its own).
    """
    path = Path(path)
    if path.suffix.lower() == ".urdf":
        return device_from_urdf(path, list(arms) if arms else None, locked_joints=dict(locked_joints or {}))
    if arms or locked_joints:
        raise ModelError(f"{path}: --arm and --lock are for a URDF model; a YAML model names its own arms "
                         "(arms:, locked_joints:)")
    text = read_text_file(path, "model file")  # a regular file of bounded size: never a device or a FIFO
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ModelError(f"{path}: not valid YAML: {exc}") from None
    if isinstance(data, Mapping) and "urdf" in data:
        spec = _device_from_urdf_yaml(data, path)
    else:
        spec = device_from_dict(data, source=str(path))
    # torque offsets of the measurements (identification's): checked here, never part of the model
    check_calibration(data.get(CALIBRATION_KEY), [j for arm in spec.arms for j in arm.joint_names], str(path))
    return spec


def _device_from_urdf_yaml(data: Mapping[str, Any], path: Path) -> DeviceSpec:
    urdf_path, arms, gravity, name, locked, overrides = urdf_yaml_arguments(data, path)
    return apply_overrides(device_from_urdf(urdf_path, arms, gravity, name=name, locked_joints=locked), overrides,
                           str(path))


def urdf_file_of(path: str | Path) -> Path | None:
    """The URDF file a model file takes its chains from (a ``.urdf`` itself, or a YAML's ``urdf:``), or None."""
    path = Path(path)
    if path.suffix.lower() == ".urdf":
        return path.resolve()
    try:
        data = yaml.safe_load(read_text_file(path, "model file"))
    except (ModelError, yaml.YAMLError):
        return None
    if isinstance(data, Mapping) and "urdf" in data:
        return urdf_yaml_arguments(data, path)[0]
    return None


def urdf_yaml_arguments(data: Mapping[str, Any], path: Path) -> tuple[Path, list | None, tuple, str | None, dict, dict]:
    """A YAML model that names a URDF (``urdf:``), checked: (the URDF's path, its arms or None, gravity,
    name, locked joints), as :func:`~lagrange_dynamics.urdf.device_from_urdf` takes them, and its
    ``overrides`` as written (checked by :func:`~lagrange_dynamics.model_overrides.check_overrides`;
    :func:`~lagrange_dynamics.model_overrides.apply_overrides` applies them)."""
    where = _Where(str(path))
    _check_keys(data, _URDF_DEVICE_KEYS, where, "device")
    urdf = data["urdf"]
    if not isinstance(urdf, str) or not urdf:
        raise where.error("urdf", f"expected a URDF file name, got {urdf!r}")
    gravity = check_gravity(data.get("gravity", [0.0, 0.0, -9.81]), where.prefix("gravity"))
    arms = []
    for k, arm in enumerate(data.get("arms") or []):
        label = arm.get("name", f"#{k + 1}") if isinstance(arm, Mapping) else f"#{k + 1}"
        arm_where = where.at(arm=str(label))
        _check_keys(arm, _URDF_ARM_KEYS, arm_where, "arm")
        for key in ("base_link", "tip_link"):
            if not isinstance(arm.get(key), str):
                raise arm_where.error(key, "missing (the URDF link where the chain starts / ends)")
        arms.append((str(arm.get("name", arm["tip_link"])), arm["base_link"], arm["tip_link"]))
    locked = data.get("locked_joints") or {}
    if not isinstance(locked, Mapping):
        raise where.error("locked_joints", f"expected a mapping joint: position, got {locked!r}")
    locked = {str(k): _number(v, where.at(link=str(k)), "locked_joints") for k, v in locked.items()}
    return ((path.parent / urdf).resolve(), arms or None, gravity,
            data.get("name") if isinstance(data.get("name"), str) else None, locked,
            _checked_overrides(data.get("overrides"), where))


def _checked_overrides(raw: Any, where: _Where) -> dict:
    check_overrides(raw, where)  # every field named now, before any URDF is read
    return dict(raw or {})
