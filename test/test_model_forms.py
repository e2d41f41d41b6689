"""A model means one thing in every form (issue 27, item 7), by generated models.

Hypothesis draws an arm — its links' masses, inertias (physical, a thin plate, a rod, a point,
negative, against the triangle inequality), effort and velocity limits (none, > 0, 0, < 0),
position limits (none, lower < upper, lower > upper) — and a gravity vector (good, two values,
1e300, NaN). The same numbers are written as the YAML schema (``device_from_dict``) and as URDF
(``spec_to_urdf`` of the same values, unvalidated, read back by ``device_from_urdf``): both forms
refuse it, or both accept it and give the same torques, the same limits and the same plausibility
bounds. Friction too (YAML ``friction: {viscous, coulomb}``, URDF ``<dynamics damping friction>``;
good, 0, negative, NaN). What URDF cannot say is left out of the draw: acceleration limits (URDF
has none) and position limits with lower = upper (URDF's default 0 0, read as "none given").
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model import ArmSpec, DeviceSpec, LinkSpec, device_from_dict
from lagrange_dynamics.urdf import NO_LIMIT, device_from_urdf, spec_to_urdf

finite = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False)
vec3 = st.tuples(finite, finite, finite).map(list)


@st.composite
def inertias(draw) -> list[float]:
    """Six numbers [ixx, iyy, izz, ixy, ixz, iyz] kg m²: mostly physical, sometimes on or past the rule's edge."""
    kind = draw(mostly(st.sampled_from(["body", "body", "plate"]), st.sampled_from(["rod", "point", "negative",
                                                                                    "triangle"])))
    # second moments x, y, z > 0 of a body along its axes: principal moments (y+z, x+z, x+y) obey the
    # triangle inequality strictly; z = 0 is a plate (equality), y = z = 0 a rod
    x, y, z = (draw(st.floats(0.01, 1.0)) for _ in range(3))
    principal = {
        "body": [y + z, x + z, x + y],
        "plate": [y, x, x + y],  # the triangle inequality's equality: accepted
        "rod": [0.0, x, x],  # semidefinite: refused
        "point": [0.0, 0.0, 0.0],  # refused
        "negative": [-x, y + z, x + y],  # refused
        "triangle": [x, y, 1.5 * (x + y)],  # no rigid body: refused
    }[kind]
    principal = [scale * 1e-2 for scale in principal]
    if kind in ("body", "negative", "triangle") and draw(st.booleans()):  # turned: products of inertia
        angles = draw(st.tuples(*[st.floats(-math.pi, math.pi)] * 3))
        from lagrange_dynamics.model import rpy_to_matrix
        r = rpy_to_matrix(angles)
        tensor = r @ np.diag(principal) @ r.T
        return [tensor[0, 0], tensor[1, 1], tensor[2, 2], tensor[0, 1], tensor[0, 2], tensor[1, 2]]
    return [*principal, 0.0, 0.0, 0.0]


def mostly(good, bad, bad_in: int = 8):
    """``good``, or one time in ``bad_in`` ``bad``: most drawn arms are models, some are not."""
    return st.integers(0, bad_in - 1).flatmap(lambda k: bad if k == 1 else good)  # 0 (the shrink) is good


limits = mostly(st.one_of(st.none(), st.floats(0.5, 500.0)), st.sampled_from([0.0, -2.0]))


@st.composite
def links(draw, index: int) -> dict:
    link = {"joint": f"j{index + 1}", "type": draw(st.sampled_from(["revolute", "prismatic"])),
            "axis": draw(st.sampled_from(["x", "y", "z", "-x", "-z", [0.0, 0.6, 0.8]])),
            "mass": draw(mostly(st.floats(0.1, 10.0), st.sampled_from([0.0, -1.0]))),
            "inertia": draw(inertias()), "r_a": draw(vec3), "r_e": draw(vec3), "origin_rpy": draw(vec3)}
    for key in ("effort_limit", "velocity_limit"):
        value = draw(limits)
        if value is not None:
            link[key] = value
    bounds = draw(mostly(st.one_of(st.none(), st.tuples(st.floats(-3.0, -0.1), st.floats(0.1, 3.0))),
                         st.tuples(st.floats(0.1, 3.0), st.floats(-3.0, -0.1))))
    if bounds is not None:
        link["position_limits"] = list(bounds)
    friction = draw(mostly(st.one_of(st.none(), st.tuples(st.floats(0.0, 2.0), st.floats(0.0, 2.0))),
                           st.sampled_from([(-0.1, 0.0), (0.0, -0.5), (float("nan"), 0.1), (0.1, float("inf"))])))
    if friction is not None:
        link["friction"] = {"viscous": friction[0], "coulomb": friction[1]}
    return link


gravities = mostly(vec3.map(lambda g: [9.81 * v for v in g]),
                   st.sampled_from([[0.0, -9.81], [1e300, 0.0, 0.0], [0.0, float("nan"), -9.81]]))


@st.composite
def devices(draw) -> dict:
    count = draw(st.integers(1, 4))
    arm = {"name": "arm", "base": {"xyz": draw(vec3), "rpy": draw(vec3)},
           "links": [draw(links(k)) for k in range(count)]}
    return {"name": "drawn", "gravity": draw(gravities), "arms": [arm]}


def _unvalidated_spec(data: dict) -> DeviceSpec:
    """The same numbers as specs, without the YAML's checks (the URDF path checks them itself)."""
    def link(d: dict) -> LinkSpec:
        named = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1), "-x": (-1, 0, 0), "-z": (0, 0, -1)}
        axis = named.get(d["axis"], d["axis"]) if isinstance(d["axis"], str) else tuple(d["axis"])
        i = d["inertia"]
        return LinkSpec(joint=d["joint"], type=d["type"], axis=tuple(map(float, axis)), mass=d["mass"],
                        inertia=((i[0], i[3], i[4]), (i[3], i[1], i[5]), (i[4], i[5], i[2])),
                        r_a=tuple(d["r_a"]), r_e=tuple(d["r_e"]), origin_rpy=tuple(d["origin_rpy"]),
                        effort_limit=d.get("effort_limit", math.inf), velocity_limit=d.get("velocity_limit", math.inf),
                        position_limits=tuple(d.get("position_limits", (-math.inf, math.inf))),
                        viscous_friction=d.get("friction", {}).get("viscous", 0.0),
                        coulomb_friction=d.get("friction", {}).get("coulomb", 0.0))
    arm = data["arms"][0]
    return DeviceSpec(name=data["name"], gravity=(0.0, 0.0, -9.81), arms=(ArmSpec(
        name=arm["name"], links=tuple(link(d) for d in arm["links"]), base_xyz=tuple(arm["base"]["xyz"]),
        base_rpy=tuple(arm["base"]["rpy"])),))


def _as_urdf(data: dict) -> Device | ModelError:
    try:
        spec = _unvalidated_spec(data)
        tip = f"arm_link_{len(spec.arms[0].links)}"
        return Device(device_from_urdf(spec_to_urdf(spec), [("arm", "world", tip)], gravity=data["gravity"]))
    except ModelError as exc:
        return exc


def _as_yaml(data: dict) -> Device | ModelError:
    try:
        return Device(device_from_dict(data, source="drawn.yaml"))
    except ModelError as exc:
        return exc


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(devices(), st.integers(0, 2**32 - 1))
def test_yaml_and_urdf_refuse_or_accept_alike_and_give_the_same_torques(data, seed):
    yaml_form, urdf_form = _as_yaml(data), _as_urdf(data)
    refused = isinstance(yaml_form, ModelError), isinstance(urdf_form, ModelError)
    assert refused[0] == refused[1], f"YAML: {yaml_form!s}\nURDF: {urdf_form!s}"
    event("refused by both" if refused[0] else "accepted by both")
    if refused[0]:
        event(f"YAML refused: field {str(yaml_form).split('field ')[-1].split(':')[0]}")
        return
    assert yaml_form.joint_names == urdf_form.joint_names
    rng = np.random.default_rng(seed)
    q, qd, qdd = rng.uniform(-1.5, 1.5, (3, 20, yaml_form.n))
    want = yaml_form.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(urdf_form.inverse_dynamics(q, qd, qdd), want, rtol=1e-9,
                               atol=1e-9 * max(1.0, float(np.abs(want).max())))
    # limits: equal where the model has them; where it has none, URDF carries NO_LIMIT (never reached)
    for name in ("effort_limit", "velocity_limit"):
        a, b = getattr(yaml_form, name), getattr(urdf_form, name)
        np.testing.assert_array_equal(np.where(np.isinf(a), NO_LIMIT, a), b)
    a, b = yaml_form.position_limits, urdf_form.position_limits
    np.testing.assert_array_equal(np.where(np.isinf(a), np.sign(a) * NO_LIMIT, a), b)
