"""Serial chains from URDF (``robot_description``): the same Lagrangian model, from ROS's own format.

Parsing uses ``urdf_parser_py``, ROS's Python URDF parser (what ``urdfdom_py`` ships in a ROS
install): it checks joint types and element structure and names the element of an error; its
warnings about tags it does not model (``ros2_control``, ``gazebo``) are collected, not printed.

Mapping, for a chain from ``base_link`` to ``tip_link`` (URDF frames: a child link's frame is its
joint's frame after the motion; ``<inertial>`` gives the COM and inertia in the link frame):

* each movable joint i (``revolute``, ``continuous`` → revolute; ``prismatic``) is one of our links;
  its body is the child link plus every link rigidly attached to it by ``fixed`` joints (merged
  exactly: total mass, combined COM, inertia by the parallel-axis theorem);
* ``axis`` = the URDF joint axis; the fixed rotation from our link i−1 frame to joint i's frame
  (the joint ``<origin rpy>`` composed with any fixed joints between) = ``origin_rotation``;
* ``r_a`` = −(COM of body i) and ``r_e`` = (position of joint i+1) − (COM of body i), both in the
  child link frame of joint i; ``inertia`` = the body's inertia about its COM in that frame;
* the base pose (root → joint 1's frame, through fixed joints only) = the arm's base; gravity is
  in the URDF root frame; ``<limit effort>`` → ``effort_limit`` and ``<limit velocity>`` →
  ``velocity_limit``, by :func:`~lagrange_dynamics.model.check_limit` as in YAML: > 0 (0 is
  refused, never "unlimited"); a revolute or prismatic joint needs its ``<limit>`` (as urdfdom,
  robot_state_publisher's and ros2_control's parser, requires); a continuous joint without one
  has none; ``<limit lower upper>`` of a revolute or prismatic joint → ``position_limits`` (lower >
  upper is refused; lower = upper, URDF's default 0 0: the ``<safety_controller>`` soft limits
  where it has them, else none; continuous joints have none). URDF has no acceleration limit;
  ``<dynamics damping friction>`` → the joint's viscous [N m s/rad | N s/m] and Coulomb [N m | N]
  friction (as Pinocchio's ``model.damping`` and ``model.friction``; finite, ≥ 0, as in YAML;
  absent: 0), part of the non-drive forces Y.
* the body each movable joint moves (merged as above) obeys :func:`~lagrange_dynamics.model.check_body`,
  the YAML's rule: mass > 0, inertia positive definite, triangle inequality. Each ``<inertial>``
  merged into it must be a possible part of a body: mass ≥ 0, inertia positive semi-definite
  within the triangle inequality (a point mass is one).

Movable joints off the chain — a gripper's other finger branching off between base and tip, a
sensor or tool joint below the tip — are locked, as Pinocchio's ``buildReducedModel`` locks them:
at 0, or at the value ``locked_joints`` gives (rad | m); the subtree each carries is merged into the
body it hangs from, at that configuration. The arm spec lists them (``ArmSpec.locked_joints``), and
the nodes log them at start-up.

Refused, with the joint or link named: ``floating`` and ``planar`` joints on the chain or hanging
off it, a base not rigidly fixed to the root, a tip not below the base, unknown links, a
``locked_joints`` name that is not a movable joint off the chain.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model_text import read_text_file, urdf_text
from lagrange_dynamics.model import ArmSpec, DeviceSpec, LinkSpec, check_body, check_gravity, check_limit, \
    matrix_to_rpy, rpy_to_matrix

__all__ = ["arm_from_urdf", "check_urdf_numbers", "device_from_urdf", "locked_joints_line", "parse_locked_joints",
           "read_urdf", "spec_to_urdf"]

MOVABLE = {"revolute": "revolute", "continuous": "revolute", "prismatic": "prismatic"}
NO_LIMIT = 1e9  # what spec_to_urdf writes where the model has no limit (URDF requires them; 0 is refused)


def read_urdf(source: str | Path):
    """Parse URDF text (a ``str``) or a file (a ``Path``); returns (robot, where-text).

    A ``str`` is always URDF text (``robot_description``), never a file name: a ``str`` that is not
    XML is refused, so a topic or parameter can never make the process open a file. Every number the
    dynamics use is checked finite and in range, naming the element (:func:`check_urdf_numbers`).

    Raises:
        ModelError: unreadable file or invalid URDF (naming the element).
    """
    import urdf_parser_py.xml_reflection.core as core
    from urdf_parser_py.urdf import URDF

    text, where = _text(source)
    warnings: list[str] = []
    previous = core.on_error
    core.on_error = warnings.append
    try:
        robot = URDF.from_xml_string(text)
    except Exception as exc:  # noqa: BLE001 - the parser raises ParseError, AssertionError, lxml errors
        raise ModelError(f"{where}: not a valid URDF: {exc}") from None
    finally:
        core.on_error = previous
    check_urdf_numbers(robot, where)
    return robot, where


def _text(source: str | Path) -> tuple[str, str]:
    if isinstance(source, Path):
        return read_text_file(source, "URDF"), str(source)
    return urdf_text(source), "robot_description"


def _finite(values, what: str, where: str, *, low: float = -math.inf, rule: str = "") -> None:
    for value in values if isinstance(values, (list, tuple)) else [values]:
        if value is None:
            continue
        number = float(value)
        if not math.isfinite(number) or number < low:
            raise ModelError(f"{where}: {what}: expected a finite number{rule}, got {value!r}")


def check_urdf_numbers(robot, where: str) -> None:
    """Every number of ``robot`` the model is built from is finite (and limits, masses ≥ 0), else
    ModelError naming the joint or link and the element: ``<origin>``, ``<axis>``, ``<limit>``,
    ``<safety_controller>``, ``<dynamics>``, ``<inertial>`` (origin, mass, inertia)."""
    for joint in robot.joints:
        at = f"joint '{joint.name}'"
        if joint.origin is not None:
            _finite(list(joint.origin.xyz or []), f"{at}: field 'origin/xyz'", where)
            _finite(list(joint.origin.rpy or []), f"{at}: field 'origin/rpy'", where)
        if joint.axis is not None:
            _finite(list(joint.axis), f"{at}: field 'axis/xyz'", where)
        if joint.limit is not None:
            for key in ("lower", "upper"):
                _finite(getattr(joint.limit, key, None), f"{at}: field 'limit/{key}'", where)
            for key in ("effort", "velocity"):
                _finite(getattr(joint.limit, key, None), f"{at}: field 'limit/{key}'", where, low=0.0, rule=" ≥ 0")
        if getattr(joint, "dynamics", None) is not None:
            for key in ("damping", "friction"):
                _finite(getattr(joint.dynamics, key, None), f"{at}: field 'dynamics/{key}'", where, low=0.0, rule=" ≥ 0")
        safety = getattr(joint, "safety_controller", None)
        if safety is not None:
            for key in ("soft_lower_limit", "soft_upper_limit", "k_position", "k_velocity"):
                _finite(getattr(safety, key, None), f"{at}: field 'safety_controller/{key}'", where)
    for link in robot.links:
        inertial = link.inertial
        if inertial is None:
            continue
        at = f"link '{link.name}'"
        if inertial.origin is not None:
            _finite(list(inertial.origin.xyz or []), f"{at}: field 'inertial/origin/xyz'", where)
            _finite(list(inertial.origin.rpy or []), f"{at}: field 'inertial/origin/rpy'", where)
        _finite(inertial.mass, f"{at}: field 'inertial/mass'", where, low=0.0, rule=" ≥ 0")
        if inertial.inertia is not None:
            for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                _finite(getattr(inertial.inertia, key, None), f"{at}: field 'inertial/inertia/{key}'", where)


def _transform(origin) -> np.ndarray:
    T = np.eye(4)
    if origin is not None:
        T[:3, :3] = rpy_to_matrix(origin.rpy or (0.0, 0.0, 0.0))
        T[:3, 3] = origin.xyz or (0.0, 0.0, 0.0)
    return T


def _inertial(link, where: str) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, COM (3,), inertia about the COM (3, 3)) of one link, in its own frame."""
    inertial = link.inertial
    if inertial is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    mass = float(inertial.mass or 0.0)
    if mass < 0 or not math.isfinite(mass):
        raise ModelError(f"{where}: link '{link.name}': field 'inertial/mass': must be ≥ 0, got {mass}")
    frame = _transform(inertial.origin)
    i = inertial.inertia
    tensor = np.zeros((3, 3)) if i is None else np.array([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz],
                                                          [i.ixz, i.iyz, i.izz]], float)
    return mass, frame[:3, 3], frame[:3, :3] @ tensor @ frame[:3, :3].T


def _check_inertia(tensor: np.ndarray, where: str, link: str) -> None:
    principal = np.linalg.eigvalsh(tensor)
    scale = max(float(np.abs(principal).max()), 1e-300)
    if principal[0] < -1e-9 * scale:
        raise ModelError(f"{where}: link '{link}': field 'inertial/inertia': not positive semi-definite "
                         f"(principal moments {principal.tolist()})")
    if principal[2] > principal[0] + principal[1] + 1e-9 * scale:
        raise ModelError(f"{where}: link '{link}': field 'inertial/inertia': violates the triangle inequality "
                         f"(principal moments {principal.tolist()})")


class _Tree:
    def __init__(self, robot, where: str) -> None:
        self.robot, self.where = robot, where
        self.links = {link.name: link for link in robot.links}
        self.parent_joint = {j.child: j for j in robot.joints}
        self.children: dict[str, list] = {}
        for j in robot.joints:
            self.children.setdefault(j.parent, []).append(j)

    def need(self, link: str, role: str) -> None:
        if link not in self.links:
            raise ModelError(f"{self.where}: {role} '{link}': no such link (links: {sorted(self.links)})")

    def path(self, base: str, tip: str) -> list:
        """Joints from base to tip, in order."""
        joints, link = [], tip
        while link != base:
            joint = self.parent_joint.get(link)
            if joint is None:
                raise ModelError(f"{self.where}: tip_link '{tip}' is not below base_link '{base}'")
            joints.append(joint)
            link = joint.parent
        return joints[::-1]

    def root_to(self, link: str) -> np.ndarray:
        """Pose of ``link`` in the root frame, through fixed joints only."""
        T = np.eye(4)
        while link in self.parent_joint:
            joint = self.parent_joint[link]
            if joint.type != "fixed":
                raise ModelError(f"{self.where}: base_link is not fixed to the root: joint '{joint.name}' "
                                 f"({joint.type}) lies between them")
            T = _transform(joint.origin) @ T
            link = joint.parent
        return T

    def rigid_body(self, link: str, frame: np.ndarray, skip: set[str], locked: Mapping[str, float],
                   mass_points: list, locked_seen: list) -> None:
        """Collect (mass, COM, inertia) of ``link`` and everything fixed or locked to it, in the body
        frame; movable joints off the chain are locked at ``locked`` (default 0) and listed in ``locked_seen``."""
        m, c, J = _inertial(self.links[link], self.where)
        if m > 0:
            _check_inertia(J, self.where, link)
            R = frame[:3, :3]
            mass_points.append((m, frame[:3, :3] @ c + frame[:3, 3], R @ J @ R.T))
        for joint in self.children.get(link, []):
            if joint.child in skip:
                continue
            if joint.type == "fixed":
                self.rigid_body(joint.child, frame @ _transform(joint.origin), skip, locked, mass_points, locked_seen)
            elif joint.type in MOVABLE:
                value = float(locked.get(joint.name, 0.0))
                locked_seen.append((joint.name, value))
                motion = _joint_motion(joint, value, self.where)
                self.rigid_body(joint.child, frame @ _transform(joint.origin) @ motion, skip, locked, mass_points,
                                locked_seen)
            else:
                raise ModelError(f"{self.where}: link '{link}': {joint.type} joint '{joint.name}' hangs off the "
                                 "chain and cannot be locked (revolute, continuous and prismatic joints can)")


def _joint_motion(joint, value: float, where: str) -> np.ndarray:
    """The child-frame motion of a revolute/continuous (rotation by ``value`` rad about the axis) or
    prismatic (translation by ``value`` m along it) joint, (4, 4)."""
    axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), float)
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        raise ModelError(f"{where}: joint '{joint.name}': field 'axis' is zero")
    u = axis / norm
    T = np.eye(4)
    if MOVABLE[joint.type] == "prismatic":
        T[:3, 3] = value * u
    else:
        K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
        T[:3, :3] = np.eye(3) + math.sin(value) * K + (1.0 - math.cos(value)) * (K @ K)
    return T


def _combine(points: list) -> tuple[float, np.ndarray, np.ndarray]:
    mass = sum(m for m, _, _ in points)
    if mass == 0.0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    com = sum(m * c for m, c, _ in points) / mass
    inertia = np.zeros((3, 3))
    for m, c, J in points:
        d = c - com
        inertia += J + m * (d @ d * np.eye(3) - np.outer(d, d))
    return mass, com, 0.5 * (inertia + inertia.T)


def _mat(matrix: np.ndarray):
    return tuple(tuple(float(v) for v in row) for row in matrix)


def arm_from_urdf(source, base_link: str, tip_link: str, name: str | None = None,
                  gravity: Sequence[float] = (0.0, 0.0, -9.81), robot=None,
                  locked_joints: Mapping[str, float] | None = None) -> ArmSpec:
    """The serial chain from ``base_link`` to ``tip_link`` as an :class:`ArmSpec` (see the module docstring).

    Args:
        locked_joints: ``{joint: position}`` [rad | m] for movable joints off the chain (others: 0).

    Raises:
        ModelError: naming the joint, link or field that cannot be modelled.
    """
    locked = dict(locked_joints or {})
    if robot is None:
        robot, where = read_urdf(source)
    else:
        where = source if isinstance(source, str) and not source.lstrip().startswith("<") else "robot_description"
    gravity = check_gravity(gravity, f"{where}: field 'gravity'")
    tree = _Tree(robot, where)
    tree.need(base_link, "base_link")
    tree.need(tip_link, "tip_link")
    path = tree.path(base_link, tip_link)
    for joint in path:
        if joint.type not in MOVABLE and joint.type != "fixed":
            raise ModelError(f"{where}: joint '{joint.name}': type {joint.type} is not supported "
                             "(serial chains of revolute, continuous, prismatic and fixed joints)")
    movable = [k for k, j in enumerate(path) if j.type in MOVABLE]
    if not movable:
        raise ModelError(f"{where}: no movable joint between '{base_link}' and '{tip_link}'")
    on_path = {j.child for j in path} | {base_link}
    # Base: root → base_link → fixed joints → joint 1's frame (its origin, before the motion).
    base = tree.root_to(base_link)
    for joint in path[:movable[0] + 1]:
        base = base @ _transform(joint.origin)
    links: list[LinkSpec] = []
    locked_seen: list[tuple[str, float]] = []
    rotation_into = np.eye(3)  # from our previous link's frame into this joint's frame (joint 1: in the base)
    for n_index, k in enumerate(movable):
        joint = path[k]
        last = n_index == len(movable) - 1
        stop = movable[n_index + 1] if not last else len(path)
        # frames of the path links rigidly attached to this joint's child, relative to the child frame
        frames = {joint.child: np.eye(4)}
        for fixed in path[k + 1:stop]:
            frames[fixed.child] = frames[fixed.parent] @ _transform(fixed.origin)
        points: list = []
        for link_name, frame in frames.items():
            skip = on_path - {link_name}
            tree.rigid_body(link_name, frame, skip, locked, points, locked_seen)
        mass, com, inertia = _combine(points)
        if last:  # the tip link's frame: r̄_e of the last link reaches it, the tool rotation turns into it
            to_tip = frames[tip_link] if tip_link in frames else np.eye(4)
            next_point, next_rotation = to_tip[:3, 3], to_tip[:3, :3]
            tool_rotation = _mat(to_tip[:3, :3])
        else:
            nxt = path[stop]
            to_next = frames[nxt.parent] @ _transform(nxt.origin)
            next_point, next_rotation = to_next[:3, 3], to_next[:3, :3]
        axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), float)
        if np.linalg.norm(axis) < 1e-12:
            raise ModelError(f"{where}: joint '{joint.name}': field 'axis' is zero")
        at = f"{where}: joint '{joint.name}'"
        if joint.limit is None and joint.type in ("revolute", "prismatic"):
            raise ModelError(f"{at}: field 'limit': missing: a {joint.type} joint needs <limit effort=… velocity=…> "
                             "(URDF requires it; urdfdom refuses the file without it)")
        effort = check_limit(None if joint.limit is None else joint.limit.effort, f"{at}: field 'limit/effort'")
        velocity = check_limit(None if joint.limit is None else joint.limit.velocity, f"{at}: field 'limit/velocity'")
        viscous, coulomb = (float(getattr(getattr(joint, "dynamics", None), key, None) or 0.0) for key in ("damping", "friction"))
        body = f"{at}: the body it moves (link{'s' if len(frames) > 1 else ''} {', '.join(map(repr, frames))})"
        check_body(mass, inertia, body, "inertial/mass", "inertial/inertia")
        links.append(LinkSpec(
            joint=joint.name, type=MOVABLE[joint.type], axis=tuple((axis / np.linalg.norm(axis)).tolist()),
            mass=mass, inertia=_mat(inertia), r_a=tuple((-com).tolist()),
            r_e=tuple((next_point - com).tolist()),
            effort_limit=effort, origin_rotation=_mat(rotation_into),
            position_limits=_position_limits(joint, at), velocity_limit=velocity,
            viscous_friction=viscous, coulomb_friction=coulomb,
        ))
        rotation_into = next_rotation
    chain = {j.name for j in path}
    for joint_name in locked:
        if joint_name in chain:
            raise ModelError(f"{where}: locked_joints: '{joint_name}' is on the chain {base_link} → {tip_link} "
                             "(only joints hanging off it are locked)")
    return ArmSpec(name=name or tip_link, links=tuple(links), base_xyz=tuple(base[:3, 3].tolist()),
                   base_rotation=_mat(base[:3, :3]), gravity=gravity,
                   locked_joints=tuple(locked_seen), tool_rotation=tool_rotation, base_frame=base_link,
                   tool_frame=tip_link, base_frame_rotation=_mat(tree.root_to(base_link)[:3, :3]),
                   base_frame_xyz=tuple(tree.root_to(base_link)[:3, 3].tolist()))


def _position_limits(joint, at: str) -> tuple[float, float]:
    """``<limit lower upper>`` of a revolute/prismatic joint (lower > upper: ModelError naming ``at``),
    else (lower = upper) its ``<safety_controller>`` soft limits, else none."""
    if joint.type in ("revolute", "prismatic"):
        limit, safety = joint.limit, getattr(joint, "safety_controller", None)
        lower, upper = getattr(limit, "lower", None), getattr(limit, "upper", None)
        if lower is not None and upper is not None and float(lower) > float(upper):
            raise ModelError(f"{at}: fields 'limit/lower', 'limit/upper': lower {float(lower)!r} > upper "
                             f"{float(upper)!r} (the YAML's position_limits need lower < upper)")
        for lower, upper in ((getattr(limit, "lower", None), getattr(limit, "upper", None)),
                             (getattr(safety, "soft_lower_limit", None), getattr(safety, "soft_upper_limit", None))):
            if lower is not None and upper is not None and float(lower) < float(upper):
                return float(lower), float(upper)
    return -math.inf, math.inf


def device_from_urdf(source, arms: Sequence[tuple[str, str, str]] | None = None,
                     gravity: Sequence[float] = (0.0, 0.0, -9.81), name: str | None = None,
                     locked_joints: Mapping[str, float] | None = None) -> DeviceSpec:
    """A device of one or more chains of one URDF; ``arms``: (name, base_link, tip_link) each.

    Without ``arms``: one chain from the root to the single leaf that movable joints lead to.
    ``locked_joints``: ``{joint: position}`` [rad | m] for movable joints off the chains (others at 0).
    """
    robot, where = read_urdf(source)
    gravity = check_gravity(gravity, f"{where}: field 'gravity'")
    if not arms:
        arms = [(robot.name or "arm", robot.get_root(), _single_tip(robot, where))]
    locked = dict(locked_joints or {})
    specs = tuple(arm_from_urdf(where if where != "robot_description" else source, base, tip, arm_name, gravity,
                                robot=robot, locked_joints=locked) for arm_name, base, tip in arms)
    joints = [j for s in specs for j in s.joint_names]
    if len(set(joints)) != len(joints):
        raise ModelError(f"{where}: arms share joints ({joints}): give each arm its own chain")
    used = {j for s in specs for j, _ in s.locked_joints}
    unknown = sorted(set(locked) - used - set(joints))
    if unknown:
        movable = sorted(j.name for j in robot.joints if j.type in MOVABLE and j.name not in joints)
        raise ModelError(f"{where}: locked_joints: {unknown} hang off none of the chains (movable joints off "
                         f"them: {movable})")
    return DeviceSpec(name=name or robot.name or "robot", arms=specs, gravity=gravity, source=where)


def _single_tip(robot, where: str) -> str:
    tree = _Tree(robot, where)
    leaves = [link for link in tree.links if not tree.children.get(link)]
    tips = {leaf for leaf in leaves if any(j.type in MOVABLE for j in tree.path(robot.get_root(), leaf))}
    if len(tips) != 1:
        raise ModelError(f"{where}: the URDF has {len(tips)} chain ends {sorted(tips)}: name the arms "
                         "(base_link and tip_link of each: --arm NAME:BASE:TIP on a tool's command line, the "
                         "node's arm_* parameters, or arms: in a YAML that names the URDF)")
    return tips.pop()


LINK_RADIUS = 0.012  # [m] the drawn links' radius (spec_to_urdf visuals); joints 1.5x, the handle 2x


def _link_visuals(end: np.ndarray) -> list[str]:
    """``<visual>`` of one link, in its frame (the joint's, after the motion): a sphere at the joint
    and a cylinder from it to ``end`` (3,) [m], the next joint (none when they coincide)."""
    out = ['    <visual>', '      <origin xyz="0 0 0" rpy="0 0 0"/>',
           f'      <geometry><sphere radius="{1.5 * LINK_RADIUS!r}"/></geometry>',
           '      <material name="lagrange_joint"/>', '    </visual>']
    length = float(np.linalg.norm(end))
    if length < 1e-6:
        return out
    axis = end / length  # URDF cylinders lie along their z axis, centred on their origin
    z = np.array([0.0, 0.0, 1.0])
    turn = np.cross(z, axis)
    sin, cos = float(np.linalg.norm(turn)), float(axis @ z)
    if sin < 1e-12:  # along ±z
        rotation = np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = turn / sin
        cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        rotation = np.eye(3) + sin * cross + (1.0 - cos) * cross @ cross  # Rodrigues
    rpy = " ".join(repr(float(v)) for v in matrix_to_rpy(rotation))
    centre = " ".join(repr(float(v)) for v in end / 2.0)
    return out + ['    <visual>', f'      <origin xyz="{centre}" rpy="{rpy}"/>',
                  f'      <geometry><cylinder radius="{LINK_RADIUS!r}" length="{length!r}"/></geometry>',
                  '      <material name="lagrange_link"/>', '    </visual>']


def _handle_visual() -> list[str]:
    """The handle the operator holds, at the tool frame: a sphere."""
    return ['    <visual>', '      <origin xyz="0 0 0" rpy="0 0 0"/>',
            f'      <geometry><sphere radius="{2.0 * LINK_RADIUS!r}"/></geometry>',
            '      <material name="lagrange_handle"/>', '    </visual>']


def spec_to_urdf(spec: DeviceSpec, *, display: bool = False) -> str:
    """The device as URDF text: every arm under one root link ``world``, through its base frame
    (``<arm>_base``) to its tool frame (``<arm>_tool``); for robot_state_publisher, RViz, Foxglove and tests.
    Each link is drawn as a cylinder from its joint to the next (a sphere at each joint), the tool
    as a sphere: the geometry comes from the model, so a 3D view shows the arm as it computes it.
    URDF requires effort, velocity and position limits on these joints: where the model has none,
    it writes ±NO_LIMIT (1e9), which reads back as that finite limit, never reached. Friction is
    written as ``<dynamics damping friction>`` (viscous, Coulomb), which the reader takes back; a
    smooth Coulomb (``coulomb_velocity``) has no place there: refused (ModelError naming the joint),
    unless ``display`` (a drawing for a 3D view, never read back as the model: the width is left out)."""
    out = ['<?xml version="1.0"?>', f'<robot name="{spec.name}">', '  <link name="world"/>']

    def fmt(values) -> str:
        return " ".join(repr(float(v)) for v in values)

    out += ['  <material name="lagrange_link"><color rgba="0.62 0.64 0.70 1"/></material>',
            '  <material name="lagrange_joint"><color rgba="0.25 0.45 0.80 1"/></material>',
            '  <material name="lagrange_handle"><color rgba="0.95 0.55 0.15 1"/></material>']
    for arm in spec.arms:
        parent, origin_xyz, origin_rot = "world", np.asarray(arm.base_xyz), arm.base_matrix
        if arm.base_frame_name != "world":  # the arm's base frame, where base-frame wrenches are expressed
            out += [f'  <link name="{arm.base_frame_name}"/>',
                    f'  <joint name="{arm.base_frame_name}_joint" type="fixed">',
                    f'    <origin xyz="{fmt(origin_xyz)}" rpy="{fmt(matrix_to_rpy(origin_rot))}"/>',
                    '    <parent link="world"/>', f'    <child link="{arm.base_frame_name}"/>', '  </joint>']
            parent, origin_xyz, origin_rot = arm.base_frame_name, np.zeros(3), np.eye(3)
        for k, link in enumerate(arm.links):
            child = f"{arm.name}_link_{k + 1}"
            rotation = origin_rot @ link.origin_matrix
            kind = link.type
            inertia = np.asarray(link.inertia)
            out += [f'  <link name="{child}">', '    <inertial>',
                    f'      <origin xyz="{fmt(-np.asarray(link.r_a))}" rpy="0 0 0"/>',
                    f'      <mass value="{float(link.mass)!r}"/>',
                    '      <inertia ' + " ".join(f'{key}="{float(inertia[a, b])!r}"' for key, a, b in (
                        ("ixx", 0, 0), ("ixy", 0, 1), ("ixz", 0, 2), ("iyy", 1, 1), ("iyz", 1, 2), ("izz", 2, 2))) + '/>',
                    '    </inertial>', *_link_visuals(-np.asarray(link.r_a, float) + np.asarray(link.r_e, float)),
                    '  </link>',
                    f'  <joint name="{link.joint}" type="{kind}">',
                    f'    <origin xyz="{fmt(origin_xyz)}" rpy="{fmt(matrix_to_rpy(rotation))}"/>',
                    f'    <parent link="{parent}"/>', f'    <child link="{child}"/>',
                    f'    <axis xyz="{fmt(link.axis)}"/>']
            lower, upper = link.position_limits
            if not (math.isfinite(lower) and math.isfinite(upper)):
                lower, upper = -NO_LIMIT, NO_LIMIT  # URDF needs limits on revolute/prismatic joints: none in effect
            effort = float(link.effort_limit) if math.isfinite(link.effort_limit) else NO_LIMIT
            velocity = float(link.velocity_limit) if math.isfinite(link.velocity_limit) else NO_LIMIT
            out.append(f'    <limit effort="{effort!r}" lower="{lower!r}" upper="{upper!r}" velocity="{velocity!r}"/>')
            if link.coulomb_velocity and not display:
                raise ModelError(f"joint {link.joint!r}: a smooth Coulomb friction (coulomb_velocity "
                                 f"{link.coulomb_velocity:g}) has no place in URDF's <dynamics>: write the model as "
                                 "YAML (beside a URDF: its overrides)")
            if link.viscous_friction or link.coulomb_friction:
                out.append(f'    <dynamics damping="{float(link.viscous_friction)!r}" '
                           f'friction="{float(link.coulomb_friction)!r}"/>')
            out.append('  </joint>')
            parent = child
            origin_xyz = -np.asarray(link.r_a) + np.asarray(link.r_e)  # joint i+1 in link i's frame
            origin_rot = np.eye(3)
        tool = origin_xyz + np.asarray(arm.tool_xyz, float)  # the tool frame after the last link's end point
        out += [f'  <link name="{arm.tool_frame_name}">', *_handle_visual(), '  </link>',
                f'  <joint name="{arm.tool_frame_name}_joint" type="fixed">',
                f'    <origin xyz="{fmt(tool)}" rpy="{fmt(matrix_to_rpy(arm.tool_matrix))}"/>',
                f'    <parent link="{parent}"/>', f'    <child link="{arm.tool_frame_name}"/>', '  </joint>']
    out.append("</robot>")
    return "\n".join(out) + "\n"


def parse_locked_joints(entries: list[str], what: str = "locked_joints") -> dict[str, float]:
    """``['joint:position', …]`` → ``{joint: position}``; raises ModelError naming a bad entry (no
    position, not a finite number) or a joint named twice (which one would win is not for a parser
    to guess)."""
    locked: dict[str, float] = {}
    for entry in entries:
        name, _, value = entry.partition(":")
        try:
            position = float(value)
        except ValueError:
            position = float("nan")
        name = name.strip()
        if not name or not math.isfinite(position):
            raise ModelError(f"{what}: {entry!r} is not 'joint:position' (a finite number, rad | m)")
        if name in locked:
            raise ModelError(f"{what}: joint {name!r} named twice ({locked[name]:g} and {position:g})")
        locked[name] = position
    return locked


def locked_joints_line(device) -> str | None:  # device: a dynamics Device (not imported here: no cycle)
    """The start-up INFO line naming the joints locked off the chains, or None when there are none."""
    entries = [f"{joint} at {value:g}" for arm in device.spec.arms for joint, value in arm.locked_joints]
    if not entries:
        return None
    return ("locked (movable joints off the arms' chains, merged into the body they hang from; set with "
            f"locked_joints): {', '.join(entries)}")
