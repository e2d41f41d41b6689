"""Device, arm and link descriptions: the seed's Tables 1–2 as validated, frozen data.

Conventions (design.md §1). A chain of n rigid links; link i is moved by joint i.

* ``type``: ``revolute`` (the seed's S_i = 1) or ``prismatic`` (S_i = 0).
* ``axis``: joint axis in the frame of link i−1 (the seed's t_i = 1/2/3 for x/y/z); ``x``, ``-y``…
  or a 3-vector, normalised here.
* ``mass`` m_i [kg]; ``inertia`` J̃_i [kg m²] about the link COM in the link frame, either
  ``[Jxx, Jyy, Jzz]`` or URDF's ``[ixx, iyy, izz, ixy, ixz, iyz]``.
* ``r_a`` r̄_a,i [m]: link frame, from the link COM to joint i;
  ``r_e`` r̄_e,i [m]: link frame, from the link COM to joint i+1.
* ``origin_rpy`` [rad] (optional, default 0): a fixed rotation of joint i's frame relative to link
  i−1, applied before the joint motion (URDF ``<origin rpy>``); zero gives the seed's model.
* ``effort_limit`` [N m | N] (optional, default unlimited; > 0: :func:`check_limit`); ``friction`` (optional):
  ``{viscous: [N m s/rad], coulomb: [N m], coulomb_velocity: [rad/s]}``, part of the non-drive
  forces Y: viscous q̇ + coulomb · s(q̇), with s = sign, or, for ``coulomb_velocity`` v > 0, the
  smooth tanh(q̇ / v) real drives show (identification chooses v by held-out error).
* plausibility limits (optional, default none): ``position_limits: [lower, upper]`` [rad | m],
  ``velocity_limit`` [rad/s | m/s], ``acceleration_limit`` [rad/s² | m/s²]. The node and replay
  reject measured states and setpoints outside them (widened by a margin) as bad input.

Per arm: ``name``, ``base`` pose (``xyz`` [m], ``rpy`` [rad], R_0 = Rz(yaw)·Ry(pitch)·Rx(roll)),
``links``. Per device: ``gravity`` [m/s²] in the device frame (:func:`check_gravity`) and a list of ``arms``.
The rules a link's body, a limit and gravity obey are written once here (:func:`check_body`,
:func:`check_limit`, :func:`check_gravity`) and called by every form: YAML, URDF, node parameters, replay.
Reading a model file (YAML or URDF): :mod:`lagrange_dynamics.model_files`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from lagrange_dynamics.errors import ModelError

__all__ = [
    "MAX_GRAVITY",
    "ArmSpec",
    "DeviceSpec",
    "LinkSpec",
    "arm_from_dict",
    "check_body",
    "check_gravity",
    "check_limit",
    "device_from_dict",
    "matrix_to_rpy",
    "rpy_to_matrix",
    "with_gravity",
]

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

_NAMED_AXES: dict[str, Vec3] = {
    "x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0),
    "-x": (-1.0, 0.0, 0.0), "-y": (0.0, -1.0, 0.0), "-z": (0.0, 0.0, -1.0),
}
_JOINT_TYPES = ("revolute", "prismatic")
_LINK_KEYS = {"joint", "type", "axis", "mass", "inertia", "r_a", "r_e", "origin_rpy",
              "effort_limit", "friction", "position_limits", "velocity_limit", "acceleration_limit"}
_LINK_REQUIRED = ("joint", "type", "axis", "mass", "inertia")
_ARM_KEYS = {"name", "base", "links", "tool"}
_BASE_KEYS = {"xyz", "rpy"}
_DEVICE_KEYS = {"name", "gravity", "arms", "calibration"}  # calibration: model_calibration.py
_FRICTION_KEYS = {"viscous", "coulomb", "coulomb_velocity"}
_ZERO3: Vec3 = (0.0, 0.0, 0.0)
MAX_GRAVITY = 100.0  # [m/s²] the largest |g| a model may have (about 10 g): beyond it, a unit or typing error


def rpy_to_matrix(rpy: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3, 3) of URDF roll-pitch-yaw [rad]: Rz(yaw) · Ry(pitch) · Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_to_rpy(rotation: Any) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] of a rotation matrix (3, 3): the inverse of :func:`rpy_to_matrix`
    (at pitch ±π/2, where only roll − yaw or roll + yaw is defined, yaw is taken as 0)."""
    r = np.asarray(rotation, float)
    cos_pitch = math.hypot(r[2, 1], r[2, 2])
    pitch = math.atan2(-r[2, 0], cos_pitch)
    if cos_pitch < 1e-12:
        return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


@dataclass(frozen=True)
class LinkSpec:
    """One joint and the link it moves (the seed's Table 1 + Table 2 row), validated."""

    joint: str
    type: str
    axis: Vec3
    mass: float
    inertia: Mat3
    r_a: Vec3 = _ZERO3
    r_e: Vec3 = _ZERO3
    origin_rpy: Vec3 = _ZERO3
    effort_limit: float = math.inf
    viscous_friction: float = 0.0
    coulomb_friction: float = 0.0
    coulomb_velocity: float = 0.0  # [rad/s | m/s] the Coulomb term's tanh width; 0: sign (module docstring)
    origin_rotation: Mat3 | None = None  # exact matrix (from URDF), used instead of origin_rpy when set
    position_limits: tuple[float, float] = (-math.inf, math.inf)  # [rad | m], lower < upper
    velocity_limit: float = math.inf  # [rad/s | m/s], |q̇| bound
    acceleration_limit: float = math.inf  # [rad/s² | m/s²], |q̈| bound

    @property
    def origin_matrix(self) -> np.ndarray:
        """The fixed rotation of joint i's frame relative to link i−1, (3, 3)."""
        return np.asarray(self.origin_rotation) if self.origin_rotation is not None else rpy_to_matrix(self.origin_rpy)

    @property
    def is_revolute(self) -> bool:
        """True for a revolute joint (the seed's S_i = 1)."""
        return self.type == "revolute"


@dataclass(frozen=True)
class ArmSpec:
    """One serial arm: base pose, links in chain order, gravity [m/s²] in the device frame."""

    name: str
    links: tuple[LinkSpec, ...]
    base_xyz: Vec3 = _ZERO3
    base_rpy: Vec3 = _ZERO3
    gravity: Vec3 = (0.0, 0.0, -9.81)
    base_rotation: Mat3 | None = None  # exact matrix (from URDF), used instead of base_rpy when set
    # (joint, position [rad | m]) of the URDF's movable joints off this chain, locked and merged
    locked_joints: tuple[tuple[str, float], ...] = field(default=(), compare=False)
    # The tool point: offset [m] from the last link's end point (COM_n + R_n r̄_e,n), in the last
    # link's frame, and the tool frame's rotation relative to that frame (None: identity).
    tool_xyz: Vec3 = _ZERO3
    tool_rotation: Mat3 | None = None
    # Frame names (a wrench's header.frame_id, a pose's frame): "" = "<arm>_base" / "<arm>_tool".
    base_frame: str = ""
    tool_frame: str = ""
    # The base frame's rotation in the device frame when it is not R_0 (a URDF base link before
    # fixed joints); None: R_0.
    base_frame_rotation: Mat3 | None = None
    base_frame_xyz: Vec3 | None = None  # the base frame's origin [m] in the device frame; None: base_xyz

    @property
    def base_frame_name(self) -> str:
        """The arm's base frame: the URDF base link, else ``<arm>_base``."""
        return self.base_frame or f"{self.name}_base"

    @property
    def tool_frame_name(self) -> str:
        """The arm's tool frame: the URDF tip link, else ``<arm>_tool``."""
        return self.tool_frame or f"{self.name}_tool"

    @property
    def base_frame_matrix(self) -> np.ndarray:
        """The base frame's rotation in the device frame, (3, 3)."""
        return self.base_matrix if self.base_frame_rotation is None else np.asarray(self.base_frame_rotation)

    @property
    def base_frame_pose(self) -> np.ndarray:
        """The base frame in the device frame, (4, 4)."""
        pose = np.eye(4)
        pose[:3, :3] = self.base_frame_matrix
        pose[:3, 3] = self.base_xyz if self.base_frame_xyz is None else self.base_frame_xyz
        return pose

    @property
    def tool_matrix(self) -> np.ndarray:
        """The tool frame's rotation relative to the last link's frame, (3, 3)."""
        return np.eye(3) if self.tool_rotation is None else np.asarray(self.tool_rotation)

    @property
    def base_matrix(self) -> np.ndarray:
        """R_0, the arm base orientation in the device frame, (3, 3)."""
        return np.asarray(self.base_rotation) if self.base_rotation is not None else rpy_to_matrix(self.base_rpy)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names in chain order."""
        return tuple(link.joint for link in self.links)


@dataclass(frozen=True)
class DeviceSpec:
    """A device: one or more arms sharing a gravity vector."""

    name: str
    arms: tuple[ArmSpec, ...]
    gravity: Vec3 = (0.0, 0.0, -9.81)
    source: str = field(default="<dict>", compare=False)


def with_gravity(spec: DeviceSpec, gravity: Sequence[float]) -> DeviceSpec:
    """The same device with another gravity vector [m/s²] (device frame), on every arm.

    Raises:
        ModelError: ``gravity`` breaks :func:`check_gravity`.
    """
    g = check_gravity(gravity, _Where(spec.source).prefix("gravity"))
    return replace(spec, gravity=g, arms=tuple(replace(arm, gravity=g) for arm in spec.arms))


class _Where:
    """Builds error messages that name file, arm, link and field."""

    def __init__(self, source: str, arm: str | None = None, link: str | None = None) -> None:
        self.source, self.arm, self.link = source, arm, link

    def at(self, arm: str | None = None, link: str | None = None) -> "_Where":
        return _Where(self.source, arm if arm is not None else self.arm, link)

    def prefix(self, fieldname: str | None) -> str:
        """``source: arm 'a': link #k (j): field 'f'`` — the start of an error message."""
        parts = [self.source]
        if self.arm is not None:
            parts.append(f"arm '{self.arm}'")
        if self.link is not None:
            parts.append(f"link {self.link}")
        if fieldname is not None:
            parts.append(f"field '{fieldname}'")
        return ": ".join(parts)

    def error(self, fieldname: str | None, problem: str) -> ModelError:
        return ModelError(f"{self.prefix(fieldname)}: {problem}")


# --- the rules a model obeys in every form (YAML, URDF file, robot_description parameter or topic,
# node and replay parameters): each written once, here; doc/model.md "One meaning in every form".
def check_gravity(value: Any, where: str) -> Vec3:
    """The gravity rule: three finite numbers [m/s²] with |g| ≤ MAX_GRAVITY (0 is allowed: no gravity).

    Args:
        value: a sequence of 3 numbers. where: the start of an error message, naming the source
            and field (``config/x.yaml: field 'gravity'``, ``parameter 'gravity'``, ``--gravity``).

    Raises:
        ModelError: ``where``, the value and what is wrong.
    """
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ModelError(f"{where}: expected 3 numbers [m/s²], got {value!r}")
    if len(value) != 3:
        raise ModelError(f"{where}: expected 3 numbers [m/s²], got {len(value)}: {list(value)!r}")
    numbers = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise ModelError(f"{where}: expected 3 finite numbers [m/s²], got {list(value)!r}")
        numbers.append(float(v))
    norm = math.hypot(*numbers)
    if norm > MAX_GRAVITY:
        raise ModelError(f"{where}: |g| = {norm:.6g} m/s² in {numbers!r}, more than the {MAX_GRAVITY:g} m/s² "
                         "(about 10 g) a model may have: gravity is in m/s² (Earth: 9.81)")
    return (numbers[0], numbers[1], numbers[2])


def check_limit(value: Any, where: str) -> float:
    """The rule for an effort [N m | N], velocity [rad/s | m/s] or acceleration limit [rad/s² | m/s²]:
    None (absent) is no limit (+inf); a number must be finite and > 0. Zero is refused, never read
    as "unlimited" (URDF) nor as "no motion" (a clamp to 0 would silence the joint).

    Raises:
        ModelError: ``where`` (source, element, field), the value and the rule.
    """
    if value is None:
        return math.inf
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ModelError(f"{where}: expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number <= 0.0:
        hint = " (0 is not 'unlimited': in YAML leave the limit out for none; URDF requires one)" if number == 0 else ""
        raise ModelError(f"{where}: must be > 0 and finite, got {value!r}{hint}")
    return number


def check_body(mass: float, inertia: Any, where: str, mass_field: str = "mass",
               inertia_field: str = "inertia") -> Mat3:
    """The rule for the rigid body a joint moves: mass > 0 [kg]; inertia about the COM [kg m²]
    (3, 3) symmetric positive definite (smallest principal moment > 1e-12 × largest) with principal
    moments obeying the triangle inequality (largest ≤ sum of the other two, to 1e-9 × largest:
    a thin plate is the limit and passes). Positive definite inertias and masses make the mass
    matrix M(q) positive definite at every q; a point mass, a rod or a massless link as the whole
    body a joint moves are refused (merge it into a body, or give it its real inertia).

    Args:
        where: the start of an error message (source, arm, link or joint); the fields are named after it.

    Returns:
        The inertia as a tuple of 3 rows.

    Raises:
        ModelError: naming ``where``, the field and the value.
    """
    if not (math.isfinite(mass) and mass > 0.0):
        raise ModelError(f"{where}: field '{mass_field}': must be > 0 kg, got {mass!r}")
    tensor = np.asarray(inertia, float)
    if tensor.shape != (3, 3) or not np.isfinite(tensor).all():
        raise ModelError(f"{where}: field '{inertia_field}': expected a finite (3, 3) tensor, got {tensor.tolist()}")
    if not np.allclose(tensor, tensor.T, rtol=1e-12, atol=0.0):
        raise ModelError(f"{where}: field '{inertia_field}': not symmetric: {tensor.tolist()}")
    principal = np.linalg.eigvalsh(tensor)
    scale = max(float(np.max(np.abs(principal))), 1e-300)
    if principal[0] <= 1e-12 * scale:
        raise ModelError(f"{where}: field '{inertia_field}': not positive definite (principal moments "
                         f"{principal.tolist()} kg m²): a point mass, a rod or nothing; no body a joint moves")
    if principal[2] > principal[0] + principal[1] + 1e-9 * scale:
        raise ModelError(
            f"{where}: field '{inertia_field}': violates the triangle inequality: principal moments "
            f"{principal.tolist()} ({principal[2]:.6g} > {principal[0]:.6g} + {principal[1]:.6g}), no rigid body has them")
    return tuple(tuple(row) for row in tensor.tolist())  # type: ignore[return-value]


def _number(value: Any, where: _Where, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise where.error(name, f"expected a number, got {value!r}")
    try:
        number = float(value)
    except OverflowError:  # an integer too large for a float
        raise where.error(name, f"expected a finite number, got an integer of {len(str(value))} digits") from None
    if not math.isfinite(number):
        raise where.error(name, f"expected a finite number, got {value!r}")
    return number


def _vector(value: Any, where: _Where, name: str, lengths: tuple[int, ...] = (3,)) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)):
        raise where.error(name, f"expected a list of {' or '.join(map(str, lengths))} numbers, got {value!r}")
    if len(value) not in lengths:
        raise where.error(name, f"expected {' or '.join(map(str, lengths))} numbers, got {len(value)}")
    return tuple(_number(v, where, name) for v in value)


def _check_keys(data: Any, allowed: set[str], where: _Where, what: str) -> Mapping[str, Any]:
    if not isinstance(data, Mapping):
        raise where.error(None, f"{what} must be a mapping, got {type(data).__name__}")
    unknown = sorted(set(map(str, data)) - allowed)
    if unknown:
        raise where.error(unknown[0], f"unknown key in {what} (allowed: {', '.join(sorted(allowed))})")
    return data


def _axis(value: Any, where: _Where) -> Vec3:
    if isinstance(value, str):
        if value not in _NAMED_AXES:
            raise where.error("axis", f"unknown axis {value!r} (use x, y, z, -x, -y, -z or a 3-vector)")
        return _NAMED_AXES[value]
    vec = np.array(_vector(value, where, "axis"))
    norm = float(np.linalg.norm(vec))
    if norm < 1e-12:
        raise where.error("axis", "axis vector is zero")
    return tuple((vec / norm).tolist())  # type: ignore[return-value]


def _inertia_tensor(value: Any, where: _Where) -> np.ndarray:
    numbers = _vector(value, where, "inertia", (3, 6))
    ixx, iyy, izz = numbers[:3]
    ixy, ixz, iyz = numbers[3:] if len(numbers) == 6 else (0.0, 0.0, 0.0)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _link(data: Any, where: _Where, index: int) -> LinkSpec:
    label = f"#{index + 1}"
    if isinstance(data, Mapping) and isinstance(data.get("joint"), str):
        label = f"#{index + 1} ({data['joint']})"
    where = where.at(link=label)
    data = _check_keys(data, _LINK_KEYS, where, "link")
    for key in _LINK_REQUIRED:
        if key not in data:
            raise where.error(key, "missing")
    joint = data["joint"]
    if not isinstance(joint, str) or not joint:
        raise where.error("joint", f"expected a non-empty name, got {joint!r}")
    jtype = data["type"]
    if jtype not in _JOINT_TYPES:
        raise where.error("type", f"unknown joint type {jtype!r} (use revolute or prismatic)")
    mass = _number(data["mass"], where, "mass")
    inertia = check_body(mass, _inertia_tensor(data["inertia"], where), where.prefix(None))
    limit = _positive_limit(data, "effort_limit", where)
    velocity_limit = _positive_limit(data, "velocity_limit", where)
    acceleration_limit = _positive_limit(data, "acceleration_limit", where)
    position_limits = (-math.inf, math.inf)
    if data.get("position_limits") is not None:
        lower, upper = _vector(data["position_limits"], where, "position_limits", (2,))
        if not lower < upper:
            raise where.error("position_limits", f"expected [lower, upper] with lower < upper, got {[lower, upper]}")
        position_limits = (lower, upper)
    viscous = coulomb = coulomb_velocity = 0.0
    if data.get("friction") is not None:
        friction = _check_keys(data["friction"], _FRICTION_KEYS, where, "friction")
        viscous = _number(friction.get("viscous", 0.0), where, "friction.viscous")
        coulomb = _number(friction.get("coulomb", 0.0), where, "friction.coulomb")
        coulomb_velocity = _number(friction.get("coulomb_velocity", 0.0), where, "friction.coulomb_velocity")
        if viscous < 0.0 or coulomb < 0.0 or coulomb_velocity < 0.0:
            raise where.error("friction", "viscous, coulomb and coulomb_velocity must be ≥ 0")
    return LinkSpec(
        joint=joint,
        type=jtype,
        axis=_axis(data["axis"], where),
        mass=mass,
        inertia=inertia,
        r_a=_vector(data.get("r_a", _ZERO3), where, "r_a"),  # type: ignore[arg-type]
        r_e=_vector(data.get("r_e", _ZERO3), where, "r_e"),  # type: ignore[arg-type]
        origin_rpy=_vector(data.get("origin_rpy", _ZERO3), where, "origin_rpy"),  # type: ignore[arg-type]
        effort_limit=limit,
        viscous_friction=viscous,
        coulomb_friction=coulomb,
        coulomb_velocity=coulomb_velocity,
        position_limits=position_limits,
        velocity_limit=velocity_limit,
        acceleration_limit=acceleration_limit,
    )


def _positive_limit(data: Mapping[str, Any], key: str, where: _Where) -> float:
    """An optional limit (absent or null: none, +inf): :func:`check_limit`."""
    return check_limit(data.get(key), where.prefix(key))


def arm_from_dict(data: Mapping[str, Any], gravity: Sequence[float] = (0.0, 0.0, -9.81),
                  source: str = "<dict>", index: int = 0) -> ArmSpec:
    """Validate one arm mapping (the schema of one entry of ``arms`` in the YAML).

    Raises:
        ModelError: naming the source, arm, link and field of the first problem found.
    """
    where = _Where(source)
    name = data.get("name") if isinstance(data, Mapping) else None
    where = where.at(arm=name if isinstance(name, str) else f"#{index + 1}")
    data = _check_keys(data, _ARM_KEYS, where, "arm")
    if not isinstance(name, str) or not name:
        raise where.error("name", f"expected a non-empty arm name, got {name!r}")
    base = _check_keys(data.get("base", {}) or {}, _BASE_KEYS, where, "base")
    links_data = data.get("links")
    if not isinstance(links_data, list) or not links_data:
        raise where.error("links", "expected a non-empty list of links")
    links = tuple(_link(item, where, i) for i, item in enumerate(links_data))
    _check_unique([link.joint for link in links], where)
    tool = _check_keys(data.get("tool", {}) or {}, _BASE_KEYS, where, "tool")
    tool_rpy = _vector(tool.get("rpy", _ZERO3), where, "tool.rpy")
    return ArmSpec(
        name=name,
        links=links,
        base_xyz=_vector(base.get("xyz", _ZERO3), where, "base.xyz"),  # type: ignore[arg-type]
        base_rpy=_vector(base.get("rpy", _ZERO3), where, "base.rpy"),  # type: ignore[arg-type]
        gravity=check_gravity(gravity, where.prefix("gravity")),
        tool_xyz=_vector(tool.get("xyz", _ZERO3), where, "tool.xyz"),  # type: ignore[arg-type]
        tool_rotation=tuple(tuple(float(v) for v in row) for row in rpy_to_matrix(tool_rpy)),  # type: ignore[arg-type]
    )


def _check_unique(joints: Sequence[str], where: _Where) -> None:
    seen: set[str] = set()
    for joint in joints:
        if joint in seen:
            raise where.at(link=joint).error("joint", f"duplicate joint name {joint!r}")
        seen.add(joint)


def device_from_dict(data: Any, source: str = "<dict>") -> DeviceSpec:
    """Validate a whole device mapping (the top level of ``config/master_arm.yaml``)."""
    where = _Where(source)
    data = _check_keys(data, _DEVICE_KEYS, where, "device")
    gravity = check_gravity(data.get("gravity", [0.0, 0.0, -9.81]), where.prefix("gravity"))
    arms_data = data.get("arms")
    if not isinstance(arms_data, list) or not arms_data:
        raise where.error("arms", "expected a non-empty list of arms")
    arms = tuple(arm_from_dict(a, gravity, source, i) for i, a in enumerate(arms_data))
    names = [arm.name for arm in arms]
    if len(set(names)) != len(names):
        raise where.error("arms", f"duplicate arm names in {names}")
    _check_unique([j for arm in arms for j in arm.joint_names], where)
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise where.error("name", f"expected a string, got {name!r}")
    return DeviceSpec(name=name, arms=arms, gravity=gravity, source=source)  # type: ignore[arg-type]


_URDF_DEVICE_KEYS = {"name", "gravity", "urdf", "arms", "locked_joints", "overrides", "calibration"}
_URDF_ARM_KEYS = {"name", "base_link", "tip_link"}
