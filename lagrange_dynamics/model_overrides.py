"""Identified parameters beside a URDF: ``overrides`` in a YAML model that names a URDF (``urdf:``).

The URDF stays the user's own file (its frames, visuals, limits, ``ros2_control`` tags); the
numbers identification fits sit beside it, per joint, readable and diffable::

    urdf: arm.urdf                      # relative to this YAML
    arms: [{name: arm, base_link: base_link, tip_link: tool0}]
    overrides:
      joint_a1:
        mass: 3.95                      # [kg] the body the joint moves
        com: [0.0, -0.03, 0.12]         # [m] its centre of mass, in the joint's child link frame
        inertia: [0.1, 0.09, 0.02, 0.0, 0.0, 0.001]   # [kg m²] about the COM, that frame: ixx iyy izz ixy ixz iyz
        friction: {viscous: 0.2, coulomb: 0.4}        # [N m s/rad, N m | N s/m, N]; coulomb_velocity [rad/s | m/s]

"The body the joint moves" is what the URDF mapping builds (:mod:`lagrange_dynamics.urdf`): the
child link with every link rigidly attached to it and every locked subtree hanging from it. Each
key is optional and replaces that part only; the result obeys the YAML's rule for a body
(:func:`~lagrange_dynamics.model.check_body`) and friction ≥ 0. A joint not on the model's
chains, an unknown key or a non-finite number is refused, naming the field. The node, replay,
the demo and ``lagrange-urdf`` read such a file as any model (:func:`~lagrange_dynamics.model_files.read_device_file`),
and the node records it with its overrides (:mod:`lagrange_dynamics.model_record`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Mapping

import numpy as np

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import DeviceSpec, LinkSpec, _check_keys, _FRICTION_KEYS, _inertia_tensor, _number, \
    _vector, _Where, check_body

__all__ = ["OVERRIDE_KEYS", "apply_overrides", "check_overrides", "overrides_of"]

OVERRIDE_KEYS = {"mass", "com", "inertia", "friction"}


def check_overrides(data: Any, where: _Where) -> dict[str, dict]:
    """The ``overrides`` mapping checked field by field: ``{joint: {mass: float, com: (3,),
    inertia: (3, 3) array, viscous: float, coulomb: float}}`` with only the keys given (the body
    rule is checked when they are applied, on the whole body)."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise where.error("overrides", f"expected a mapping joint: {{mass, com, inertia, friction}}, got {data!r}")
    out: dict[str, dict] = {}
    for joint, entry in data.items():
        at = where.at(link=f"'{joint}' (overrides)")
        entry = _check_keys(entry, OVERRIDE_KEYS, at, "an override")
        checked: dict[str, Any] = {}
        if "mass" in entry:
            checked["mass"] = _number(entry["mass"], at, "mass")
        if "com" in entry:
            checked["com"] = _vector(entry["com"], at, "com")
        if "inertia" in entry:
            checked["inertia"] = _inertia_tensor(entry["inertia"], at)
        if "friction" in entry:
            friction = _check_keys(entry["friction"], _FRICTION_KEYS, at, "friction")
            for key in ("viscous", "coulomb", "coulomb_velocity"):  # each given one replaces that one only
                if key in friction:
                    value = _number(friction[key], at, f"friction.{key}")
                    if value < 0.0:
                        raise at.error(f"friction.{key}", f"must be ≥ 0, got {value!r}")
                    checked[key] = value
        out[str(joint)] = checked
    return out


def _override_link(link: LinkSpec, entry: Mapping[str, Any], where: str) -> LinkSpec:
    mass = entry.get("mass", link.mass)
    inertia = check_body(mass, entry.get("inertia", np.asarray(link.inertia, float)), where,
                         "overrides.mass", "overrides.inertia")
    out = replace(link, mass=float(mass), inertia=inertia)
    if "com" in entry:
        com = np.asarray(entry["com"], float)
        joint_to_joint = np.asarray(link.r_e, float) - np.asarray(link.r_a, float)  # the geometry stays
        out = replace(out, r_a=tuple((-com).tolist()), r_e=tuple((joint_to_joint - com).tolist()))
    if "viscous" in entry:
        out = replace(out, viscous_friction=entry["viscous"])
    if "coulomb" in entry:
        out = replace(out, coulomb_friction=entry["coulomb"])
    if "coulomb_velocity" in entry:
        out = replace(out, coulomb_velocity=entry["coulomb_velocity"])
    return out


def apply_overrides(spec: DeviceSpec, raw: Any, where: str) -> DeviceSpec:
    """``spec`` (from the URDF) with the ``overrides`` mapping ``raw`` (as the YAML has it) checked
    (:func:`check_overrides`) and applied; ModelError naming a bad field, a joint not on its
    chains or a body that breaks the rule. ``where``: the source, for messages."""
    overrides = check_overrides(raw, _Where(where))
    if not overrides:
        return spec
    joints = [link.joint for arm in spec.arms for link in arm.links]
    unknown = sorted(set(overrides) - set(joints))
    if unknown:
        raise ModelError(f"{where}: field 'overrides': {unknown} not a joint of the model's chains {joints}")
    arms = tuple(replace(arm, links=tuple(
        _override_link(link, overrides[link.joint], f"{where}: joint '{link.joint}'") if link.joint in overrides else link
        for link in arm.links)) for arm in spec.arms)
    return replace(spec, arms=arms)


def overrides_of(spec: DeviceSpec) -> dict[str, dict]:
    """Every joint's fitted parameters as the ``overrides`` mapping (all four keys, exact floats):
    what an identified model writes beside its URDF."""
    out = {}
    for arm in spec.arms:
        for link in arm.links:
            inertia = np.asarray(link.inertia, float)
            out[link.joint] = {
                "mass": float(link.mass), "com": [float(-v) for v in link.r_a],
                "inertia": [float(inertia[a, b]) for a, b in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))],
                "friction": {"viscous": float(link.viscous_friction), "coulomb": float(link.coulomb_friction)}}
            if link.coulomb_velocity:
                out[link.joint]["friction"]["coulomb_velocity"] = float(link.coulomb_velocity)
    return out
