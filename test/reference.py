"""Independent references for the dynamics tests: random chains, a world-frame Newton–Euler
written from the design.md §1 definitions (sharing no code with the library), and the same chain
as a Pinocchio model."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

NAMED_AXES = ["x", "y", "z", "-x", "-y", "-z"]


def random_inertia(rng: np.random.Generator, full: bool) -> list[float]:
    """A physical inertia tensor (triangle inequality holds) as 3 or 6 numbers [kg m²]."""
    extents = rng.uniform(0.02, 0.3, size=3)  # a box's half-widths → principal moments
    mass_scale = rng.uniform(0.2, 3.0)
    a, b, c = extents ** 2
    principal = mass_scale / 3.0 * np.array([b + c, a + c, a + b])
    if not full:
        return principal.tolist()
    rot = pin.rpy.rpyToMatrix(*rng.uniform(-math.pi, math.pi, 3))
    tensor = rot @ np.diag(principal) @ rot.T
    return [tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2]]


def random_arm(rng: np.random.Generator, n: int, *, friction: bool = True, name: str = "arm") -> dict:
    """An arm dict of n links with mixed joint types, every axis kind and random geometry."""
    links = []
    for i in range(n):
        kind = rng.integers(3)
        axis = (NAMED_AXES[rng.integers(6)] if kind < 2
                else (rng.normal(size=3) / 1.0).tolist())
        link = {
            "joint": f"{name}_j{i}",
            "type": "prismatic" if rng.random() < 0.3 else "revolute",
            "axis": axis,
            "mass": float(rng.uniform(0.3, 8.0)),
            "inertia": random_inertia(rng, full=bool(rng.integers(2))),
            "r_a": rng.uniform(-0.3, 0.3, 3).tolist(),
            "r_e": rng.uniform(-0.3, 0.3, 3).tolist(),
        }
        if rng.random() < 0.4:
            link["origin_rpy"] = rng.uniform(-math.pi, math.pi, 3).tolist()
        if friction and rng.random() < 0.3:
            link["friction"] = {"viscous": float(rng.uniform(0, 0.5)), "coulomb": float(rng.uniform(0, 0.5))}
            if link["friction"]["coulomb"] > 0.25:  # a smooth Coulomb (tanh) on about half of them, no new draw
                link["friction"]["coulomb_velocity"] = link["friction"]["coulomb"] / 5.0
        links.append(link)
    return {
        "name": name,
        "base": {"xyz": rng.uniform(-1, 1, 3).tolist(), "rpy": rng.uniform(-math.pi, math.pi, 3).tolist()},
        "links": links,
    }


def random_gravity(rng: np.random.Generator) -> list[float]:
    return (rng.normal(size=3) * 5.0).tolist()


def random_state(rng: np.random.Generator, n: int, count: int | None = None):
    shape = (n,) if count is None else (count, n)
    return rng.uniform(-2, 2, shape), rng.uniform(-3, 3, shape), rng.uniform(-5, 5, shape)


# --- an independent Newton–Euler in the world frame, from the spec's definitions -------------------
def _axis_vector(axis) -> np.ndarray:
    if isinstance(axis, str):
        vec = np.zeros(3)
        vec["xyz".index(axis[-1])] = -1.0 if axis.startswith("-") else 1.0
        return vec
    vec = np.asarray(axis, float)
    return vec / np.linalg.norm(vec)


def _rodrigues(u: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _rpy(rpy) -> np.ndarray:
    r, p, y = rpy
    return _rodrigues(np.array([0, 0, 1.0]), y) @ _rodrigues(np.array([0, 1.0, 0]), p) @ _rodrigues(np.array([1.0, 0, 0]), r)


def _tensor(inertia) -> np.ndarray:
    ixx, iyy, izz, *rest = inertia
    ixy, ixz, iyz = rest if rest else (0.0, 0.0, 0.0)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def newton_euler(arm: dict, gravity, q, qd, qdd) -> tuple[np.ndarray, dict]:
    """P for one state, world frame, moments about the joint points; also the link velocities."""
    links = arm["links"]
    rot = _rpy(arm["base"]["rpy"])
    point = np.zeros(3)  # P_i: where joint i sits when its prismatic coordinate is 0
    w = dw = np.zeros(3)
    a_point = -np.asarray(gravity, float)  # acceleration of P_i (gravity as a base acceleration)
    v_point = np.zeros(3)
    frames = []
    for i, link in enumerate(links):
        revolute = link["type"] == "revolute"
        rot_joint = rot @ _rpy(link.get("origin_rpy", [0, 0, 0]))
        axis = rot_joint @ _axis_vector(link["axis"])
        rot = rot_joint @ _rodrigues(_axis_vector(link["axis"]), q[i]) if revolute else rot_joint
        if revolute:
            dw = dw + qdd[i] * axis + np.cross(w, qd[i] * axis)
            w = w + qd[i] * axis
            origin, v_origin, a_origin = point, v_point, a_point
        else:
            d, vd = q[i] * axis, qd[i] * axis
            origin = point + d
            v_origin = v_point + np.cross(w, d) + vd
            a_origin = a_point + np.cross(dw, d) + np.cross(w, np.cross(w, d)) + 2 * np.cross(w, vd) + qdd[i] * axis
        lever = -rot @ np.asarray(link.get("r_a", [0, 0, 0]), float)  # O_i → COM_i
        com = origin + lever
        v_com = v_origin + np.cross(w, lever)
        a_com = a_origin + np.cross(dw, lever) + np.cross(w, np.cross(w, lever))
        inertia = rot @ _tensor(link["inertia"]) @ rot.T
        frames.append(dict(axis=axis, revolute=revolute, origin=origin, com=com, w=w, v_com=v_com,
                           force=link["mass"] * a_com, moment=inertia @ dw + np.cross(w, inertia @ w),
                           inertia=inertia, mass=link["mass"]))
        to_next = rot @ np.asarray(link.get("r_e", [0, 0, 0]), float)
        point = com + to_next
        v_point = v_com + np.cross(w, to_next)
        a_point = a_com + np.cross(dw, to_next) + np.cross(w, np.cross(w, to_next))
    tau = np.zeros(len(links))
    f = np.zeros(3)
    m = np.zeros(3)  # moment about the current joint point
    child_origin = None
    for i in reversed(range(len(links))):
        fr = frames[i]
        if child_origin is not None:
            m = m + np.cross(child_origin - fr["origin"], f)  # shift the child's wrench to O_i
        f = f + fr["force"]
        m = m + fr["moment"] + np.cross(fr["com"] - fr["origin"], fr["force"])
        tau[i] = fr["axis"] @ (m if fr["revolute"] else f)
        friction = links[i].get("friction") or {}
        tau[i] += friction.get("viscous", 0.0) * qd[i] + friction.get("coulomb", 0.0) * _coulomb(qd[i], friction)
        child_origin = fr["origin"]
    return tau, {"frames": frames}


def link_kinetic_energy(arm: dict, q, qd) -> float:
    _, info = newton_euler(arm, [0, 0, 0], q, qd, np.zeros_like(q))
    return sum(0.5 * fr["mass"] * fr["v_com"] @ fr["v_com"] + 0.5 * fr["w"] @ fr["inertia"] @ fr["w"]
               for fr in info["frames"])


# --- the same chain in Pinocchio ---------------------------------------------------------------------
def pinocchio_model(arm: dict, gravity) -> pin.Model:
    model = pin.Model()
    parent = 0
    placement = pin.SE3(pin.rpy.rpyToMatrix(*arm["base"]["rpy"]), np.asarray(arm["base"]["xyz"], float))
    for link in arm["links"]:
        placement = placement * pin.SE3(pin.rpy.rpyToMatrix(*link.get("origin_rpy", [0, 0, 0])), np.zeros(3))
        axis = link["axis"]
        revolute = link["type"] == "revolute"
        if isinstance(axis, str) and not axis.startswith("-"):
            joint = {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}[axis]() if revolute \
                else {"x": pin.JointModelPX, "y": pin.JointModelPY, "z": pin.JointModelPZ}[axis]()
        else:
            u = _axis_vector(axis)
            joint = pin.JointModelRevoluteUnaligned(u) if revolute else pin.JointModelPrismaticUnaligned(u)
        jid = model.addJoint(parent, joint, placement, link["joint"])
        r_a = np.asarray(link.get("r_a", [0, 0, 0]), float)
        model.appendBodyToJoint(jid, pin.Inertia(link["mass"], -r_a, _tensor(link["inertia"])), pin.SE3.Identity())
        placement = pin.SE3(np.eye(3), -r_a + np.asarray(link.get("r_e", [0, 0, 0]), float))
        parent = jid
    model.gravity = pin.Motion(np.asarray(gravity, float), np.zeros(3))
    return model


def friction_torque(arm: dict, qd) -> np.ndarray:
    out = np.zeros(len(arm["links"]))
    for i, link in enumerate(arm["links"]):
        fr = link.get("friction") or {}
        out[i] = fr.get("viscous", 0.0) * qd[i] + fr.get("coulomb", 0.0) * _coulomb(qd[i], fr)
    return out


def _coulomb(rate: float, friction: dict) -> float:
    """sign(q̇), or tanh(q̇ / v) for a smooth Coulomb of width v = coulomb_velocity > 0."""
    width = friction.get("coulomb_velocity", 0.0)
    return np.tanh(rate / width) if width > 0 else np.sign(rate)


def pinocchio_dynamics(model: pin.Model, arm: dict, q, qd, qdd):
    """(M, U, P) from Pinocchio: crba (symmetrised), nonLinearEffects + friction, rnea + friction."""
    data = model.createData()
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    friction = friction_torque(arm, qd)
    bias = pin.nonLinearEffects(model, data, q, qd) + friction
    effort = pin.rnea(model, data, q, qd, qdd) + friction
    return mass, bias, effort


def assert_close(actual, desired, rel: float = 1e-10, what: str = "") -> None:
    """|actual − desired| ≤ rel · max(1, max|desired|), elementwise; prints both sides on failure."""
    actual, desired = np.asarray(actual), np.asarray(desired)
    scale = max(1.0, float(np.max(np.abs(desired))))
    np.testing.assert_allclose(actual, desired, rtol=0, atol=rel * scale, err_msg=what)
