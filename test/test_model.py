"""Model files: the default device loads and is mirrored; every bad file names what is wrong."""

import copy
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from lagrange_dynamics import ModelError, default_model_path, load_device

GOOD_ARM = {
    "name": "left",
    "base": {"xyz": [0.0, 0.0, 0.0], "rpy": [0.0, 0.0, 0.0]},
    "links": [
        {"joint": "j1", "type": "revolute", "axis": "z", "mass": 1.0, "inertia": [0.01, 0.01, 0.01],
         "r_a": [0.0, 0.0, 0.1], "r_e": [0.0, 0.0, -0.1]},
        {"joint": "j2", "type": "prismatic", "axis": [0.0, 1.0, 1.0], "mass": 2.0,
         "inertia": [0.02, 0.03, 0.04, 0.001, 0.0, 0.0]},
    ],
}


def _write(tmp_path: Path, device: dict) -> Path:
    path = tmp_path / "device.yaml"
    path.write_text(yaml.safe_dump(device))
    return path


def _device(**link_changes) -> dict:
    arm = copy.deepcopy(GOOD_ARM)
    arm["links"][1].update(link_changes)
    return {"gravity": [0.0, 0.0, -9.81], "arms": [arm]}


def test_default_device_loads_with_two_six_joint_arms():
    device = load_device(default_model_path())
    assert list(device.arms) == ["left", "right"]
    assert device.joint_names == tuple(f"{side}_joint_{k}" for side in ("left", "right") for k in range(1, 7))
    assert [link.type for link in device.spec.arms[0].links] == ["revolute", "revolute", "prismatic",
                                                                "revolute", "revolute", "revolute"]
    assert np.isfinite(device.effort_limit).all()


def test_default_device_arms_give_mirrored_torques_for_mirrored_states():
    device = load_device(default_model_path())
    rng = np.random.default_rng(0)
    left, right = device.arms["left"], device.arms["right"]
    for _ in range(20):
        q, qd, qdd = rng.uniform(-2, 2, (3, 6))
        # equal joint values are mirror-image states (see config/master_arm.yaml)
        np.testing.assert_allclose(left.inverse_dynamics(q, qd, qdd), right.inverse_dynamics(q, qd, qdd),
                                   rtol=1e-12, atol=1e-12)
        both = device.inverse_dynamics(np.r_[q, q], np.r_[qd, qd], np.r_[qdd, qdd])
        np.testing.assert_allclose(both[:6], both[6:], rtol=1e-12, atol=1e-12)


def test_default_device_mirror_is_geometric():
    """The right arm's COMs are the left arm's reflected in the x-z plane (not just equal torques)."""
    from lagrange_dynamics.dynamics.kinematics import forward_kinematics
    device = load_device(default_model_path())
    q = np.random.default_rng(1).uniform(-2, 2, (5, 6))
    coms = {}
    for side, chain in device.arms.items():
        base = np.asarray(chain.spec.base_xyz)
        coms[side] = forward_kinematics(chain.params, q).com + base
    np.testing.assert_allclose(coms["right"], coms["left"] * [1, -1, 1], atol=1e-12)


def test_good_file_loads(tmp_path):
    device = load_device(_write(tmp_path, _device()))
    assert device.joint_names == ("j1", "j2")
    np.testing.assert_allclose(device.spec.arms[0].links[1].axis, [0, 2 ** -0.5, 2 ** -0.5])


@pytest.mark.parametrize("change, field, message", [
    ({"colour": "red"}, "colour", "unknown key"),
    ({"r_a": [0.0, 0.1]}, "r_a", "expected 3 numbers, got 2"),
    ({"inertia": [0.1, 0.1]}, "inertia", "expected 3 or 6 numbers, got 2"),
    ({"mass": "heavy"}, "mass", "expected a number"),
    ({"r_e": [0.0, "a", 0.0]}, "r_e", "expected a number"),
    ({"mass": 0.0}, "mass", "must be > 0"),
    ({"mass": -1.0}, "mass", "must be > 0"),
    ({"inertia": [0.1, -0.1, 0.1]}, "inertia", "not positive definite"),
    ({"inertia": [0.05, 0.07, 0.01]}, "inertia", "triangle inequality"),
    ({"axis": "w"}, "axis", "unknown axis"),
    ({"axis": [0.0, 0.0, 0.0]}, "axis", "axis vector is zero"),
    ({"type": "spherical"}, "type", "unknown joint type"),
    ({"joint": "j1"}, "joint", "duplicate joint name"),
    ({"effort_limit": -3.0}, "effort_limit", "must be > 0"),
    ({"effort_limit": 0.0}, "effort_limit", "must be > 0 and finite, got 0.0 (0 is not 'unlimited'"),
    ({"velocity_limit": 0}, "velocity_limit", "must be > 0 and finite, got 0"),
    ({"inertia": [0.0, 0.01, 0.01]}, "inertia", "not positive definite"),  # a rod: semidefinite
    ({"inertia": [0.0, 0.0, 0.0]}, "inertia", "not positive definite"),  # a point mass
    ({"friction": {"viscous": 0.1, "static": 1.0}}, "static", "unknown key"),
    ({"mass": float("nan")}, "mass", "finite"),
])
def test_bad_link_field_is_named_with_file_arm_and_link(tmp_path, change, field, message):
    path = _write(tmp_path, _device(**change))
    with pytest.raises(ModelError) as info:
        load_device(path)
    text = str(info.value)
    assert str(path) in text
    assert "arm 'left'" in text
    assert f"field '{field}'" in text
    assert message in text
    if field != "joint":
        assert "link #2" in text


def test_missing_required_field_is_named(tmp_path):
    device = _device()
    del device["arms"][0]["links"][0]["mass"]
    with pytest.raises(ModelError, match=r"arm 'left': link #1 \(j1\): field 'mass': missing"):
        load_device(_write(tmp_path, device))


def test_duplicate_joint_across_arms_is_refused(tmp_path):
    device = _device()
    other = copy.deepcopy(device["arms"][0])
    other["name"] = "right"
    device["arms"].append(other)
    with pytest.raises(ModelError, match="duplicate joint name 'j1'"):
        load_device(_write(tmp_path, device))


@pytest.mark.parametrize("change, message", [
    ({"gravity": [0.0, 9.81]}, "field 'gravity': expected 3 numbers"),
    ({"gravity": [1e300, 0.0, 0.0]}, "field 'gravity': |g| = 1e+300 m/s²"),
    ({"gravity": [0.0, 0.0, -981.0]}, "more than the 100 m/s²"),  # cm/s², a unit error
    ({"gravity": [0.0, float("nan"), 0.0]}, "field 'gravity': expected 3 finite numbers"),
    ({"gravity": "down"}, "field 'gravity': expected 3 numbers"),
    ({"arms": []}, "field 'arms': expected a non-empty list"),
    ({"robot": 1}, "field 'robot': unknown key"),
])
def test_bad_device_fields_are_named(tmp_path, change, message):
    device = _device()
    device.update(change)
    with pytest.raises(ModelError, match=re.escape(message)):
        load_device(_write(tmp_path, device))


def test_a_thin_plate_is_a_body_and_no_gravity_is_gravity(tmp_path):
    """The triangle inequality's equality (a thin plate, a disc: Izz = Ixx + Iyy) is the limit of real
    bodies and is accepted; zero gravity (a test in orbit, a balanced device) too."""
    device = _device(inertia=[0.01, 0.02, 0.03])
    device["gravity"] = [0.0, 0.0, 0.0]
    loaded = load_device(_write(tmp_path, device))
    np.testing.assert_array_equal(loaded.spec.gravity, [0.0, 0.0, 0.0])


def test_the_gravity_rule_is_the_same_for_with_gravity_and_replay(capsys):
    """``with_gravity`` and replay's ``--gravity`` refuse what a model file refuses, naming it."""
    from conftest import need_shared_bags
    from lagrange_dynamics.model import with_gravity
    from lagrange_dynamics.replay.cli import main as replay_main
    spec = load_device(default_model_path()).spec
    assert with_gravity(spec, [0.0, 9.81, 0.0]).arms[1].gravity == (0.0, 9.81, 0.0)
    for bad, message in (([0.0, 9.81], "expected 3 numbers"), ([1e300, 0.0, 0.0], "|g| = 1e+300"),
                         ([float("inf"), 0.0, 0.0], "expected 3 finite numbers")):
        with pytest.raises(ModelError, match=re.escape(message)):
            with_gravity(spec, bad)
    bag = need_shared_bags() / "iiwa14_sim_effort_jointspace"
    for values, message in ((["1e300", "0", "0"], "--gravity: |g| = 1e+300"),
                            (["nan", "0", "-9.81"], "--gravity: expected 3 finite numbers")):
        assert replay_main([str(bag), "--gravity", *values, "--no-progress"]) == 2
        assert message in capsys.readouterr().err


def test_bad_base_is_named(tmp_path):
    device = _device()
    device["arms"][0]["base"] = {"xyz": [0.0, 0.0], "rpy": [0.0, 0.0, 0.0]}
    with pytest.raises(ModelError, match=r"arm 'left': field 'base.xyz': expected 3 numbers"):
        load_device(_write(tmp_path, device))


def test_missing_and_unparsable_files_are_named(tmp_path):
    with pytest.raises(ModelError, match="cannot read model file"):
        load_device(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("arms: [unclosed")
    with pytest.raises(ModelError, match=f"{bad}: not valid YAML"):
        load_device(bad)


@pytest.mark.parametrize("limits, message", [
    ("position_limits: [0.5, -0.5]", "field 'position_limits': expected [lower, upper] with lower < upper"),
    ("position_limits: [0.5]", "field 'position_limits': expected 2 numbers, got 1"),
    ("velocity_limit: -1.0", "field 'velocity_limit': must be > 0"),
    ("acceleration_limit: 0.0", "field 'acceleration_limit': must be > 0"),
])
def test_bad_plausibility_limits_are_named(tmp_path, limits, message):
    text = default_model_path().read_text().replace("position_limits: [-0.5, 0.5], velocity_limit: 2.0, "
                                                    "acceleration_limit: 50.0", limits, 1)
    path = tmp_path / "device.yaml"
    path.write_text(text)
    with pytest.raises(ModelError, match=re.escape(message)):
        load_device(path)


# --- back to YAML (model_export) -------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(5))
def test_device_to_yaml_and_back_gives_the_same_device(tmp_path, seed):
    """Random arms (every axis kind, origin rotations, friction, limits, a tool) and the default
    device: written as YAML and read again, the same dynamics and tool poses."""
    from reference import random_arm
    from lagrange_dynamics.dynamics.device import Device
    from lagrange_dynamics.model import device_from_dict
    from lagrange_dynamics.model_files import read_device_file
    from lagrange_dynamics.model_export import write_device_yaml
    rng = np.random.default_rng(seed)
    if seed == 0:
        spec = read_device_file(default_model_path())
    else:
        arms = [random_arm(rng, int(rng.integers(1, 7)), name=f"arm{k}") for k in range(2)]
        for arm in arms:
            arm["tool"] = {"xyz": rng.uniform(-0.1, 0.1, 3).tolist(), "rpy": rng.uniform(-3, 3, 3).tolist()}
            arm["links"][0].update(effort_limit=50.0, position_limits=[-1.0, 2.0], velocity_limit=3.0,
                                   acceleration_limit=30.0)
        spec = device_from_dict({"name": "random", "gravity": rng.normal(size=3).tolist(), "arms": arms})
    again = read_device_file(write_device_yaml(spec, tmp_path / "again.yaml", comment="written by a test"))
    assert (tmp_path / "again.yaml").read_text().startswith("# written by a test\n")
    a, b = Device(spec), Device(again)
    assert a.joint_names == b.joint_names
    q, qd, qdd = (rng.uniform(-1, 1, (20, a.n)) for _ in range(3))
    np.testing.assert_allclose(b.inverse_dynamics(q, qd, qdd), a.inverse_dynamics(q, qd, qdd), rtol=1e-12, atol=1e-12)
    for name in a.arms:
        part = q[:, a.slices[name]]
        np.testing.assert_allclose(b.arms[name].tool_pose(part), a.arms[name].tool_pose(part), atol=1e-12)
    np.testing.assert_array_equal(b.position_limits, a.position_limits)
    np.testing.assert_array_equal(b.effort_limit, a.effort_limit)


def test_device_to_yaml_refuses_what_yaml_cannot_say():
    from lagrange_dynamics.model_files import read_device_file
    from lagrange_dynamics.model_export import device_to_dict
    urdf = read_device_file(Path(__file__).parent / "data" / "ur5e.urdf")
    with pytest.raises(ModelError, match="cannot describe its frame names"):
        device_to_dict(urdf)


def test_matrix_to_rpy_inverts_rpy_to_matrix_at_gimbal_lock_too():
    from lagrange_dynamics.model import matrix_to_rpy, rpy_to_matrix
    rng = np.random.default_rng(8)
    cases = [rng.uniform(-3, 3, 3) for _ in range(50)] + [[0.4, np.pi / 2, -1.1], [1.3, -np.pi / 2, 0.2]]
    for rpy in cases:
        rotation = rpy_to_matrix(rpy)
        np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(rotation)), rotation, atol=1e-12)
