"""URDF models: real arms against Pinocchio's URDF reader, fixed-joint merging, the seed arm as
URDF, multi-arm URDFs and every refused construct."""

import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from conftest import need_shared_bags
from reference import assert_close
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics import Chain, Device, ModelError, default_model_path, load_device
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.urdf import arm_from_urdf, device_from_urdf, spec_to_urdf

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def iiwa_urdf() -> str:
    """KUKA LBR iiwa 14 R820: the complete URDF with inertials that the robot published on
    /robot_description in ../shared/data/bags/iiwa14_sim_effort_jointspace (origin: see that README)."""
    bags = need_shared_bags()
    with AnyReader([bags / "iiwa14_sim_effort_jointspace"], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        connections = [c for c in r.connections if c.topic == "/robot_description"]
        return next(r.deserialize(raw, c.msgtype).data for c, _, raw in r.messages(connections=connections))


def _pinocchio_agrees(chain: Chain, urdf_text: str, seed: int = 0, states: int = 40) -> None:
    model = pin.buildModelFromXML(urdf_text)
    data = model.createData()
    names = [model.names[i] for i in range(1, model.njoints)]
    idx = [names.index(j) for j in chain.joint_names]
    rng = np.random.default_rng(seed)
    for _ in range(states):
        q_full, v_full, a_full = rng.uniform(-2, 2, (3, model.nq))
        q, v, a = q_full[idx], v_full[idx], a_full[idx]
        mass = pin.crba(model, data, q_full)
        mass = (np.triu(mass) + np.triu(mass, 1).T)[np.ix_(idx, idx)]
        assert_close(chain.mass_matrix(q), mass, what="M")
        if model.nq == chain.n:
            assert_close(chain.bias_forces(q, v), pin.nonLinearEffects(model, data, q_full, v_full), what="U")
            assert_close(chain.inverse_dynamics(q, v, a), pin.rnea(model, data, q_full, v_full, a_full), what="P")


def test_iiwa14_matches_pinocchio_urdf_reader(iiwa_urdf):
    chain = Chain.from_urdf(iiwa_urdf, "world", "tool0")
    assert chain.joint_names == tuple(f"joint_a{k}" for k in range(1, 8))
    np.testing.assert_array_equal(chain.effort_limit, [320, 320, 176, 176, 110, 40, 40])
    _pinocchio_agrees(chain, iiwa_urdf)


def test_ur5e_matches_pinocchio_urdf_reader():
    text = (DATA / "ur5e.urdf").read_text()
    chain = Chain.from_urdf(DATA / "ur5e.urdf", "base_link", "tool0")
    assert chain.n == 6 and chain.joint_names[0] == "shoulder_pan_joint"
    _pinocchio_agrees(chain, text, seed=1)


def _with_fixed_masses(text: str) -> str:
    """UR5e plus a 1.5 kg tool fixed (rotated, offset) below tool0, a 0.4 kg camera fixed on the
    forearm (a side branch) and a 0.7 kg fixed link between wrist_1 and wrist_2."""
    extra = """
  <link name="tool_mass"><inertial><origin xyz="0.01 -0.02 0.08" rpy="0.3 -0.2 0.5"/><mass value="1.5"/>
    <inertia ixx="0.004" ixy="0.0001" ixz="0" iyy="0.005" iyz="0.0002" izz="0.003"/></inertial></link>
  <joint name="tool0-tool_mass" type="fixed"><parent link="tool0"/><child link="tool_mass"/><origin xyz="0 0.01 0.05" rpy="0.1 0.2 -0.3"/></joint>
  <link name="camera"><inertial><origin xyz="0.02 0 0.01" rpy="0 0 0"/><mass value="0.4"/>
    <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0002"/></inertial></link>
  <joint name="forearm-camera" type="fixed"><parent link="forearm_link"/><child link="camera"/><origin xyz="-0.2 0.05 0.03" rpy="1.0 0 0.4"/></joint>
</robot>"""
    text = text.replace("</robot>", extra)
    # a massive fixed link spliced between wrist_1_link and wrist_2_joint
    text = text.replace('<joint name="wrist_2_joint" type="revolute"><parent link="wrist_1_link"/>',
                        '<joint name="wrist_2_joint" type="revolute"><parent link="spacer"/>')
    spacer = """  <link name="spacer"><inertial><origin xyz="0 -0.01 0.02" rpy="0 0.4 0"/><mass value="0.7"/>
    <inertia ixx="0.0006" ixy="0" ixz="0.0001" iyy="0.0007" iyz="0" izz="0.0005"/></inertial></link>
  <joint name="wrist_1-spacer" type="fixed"><parent link="wrist_1_link"/><child link="spacer"/><origin xyz="0 0.005 0.01" rpy="0.2 0 0.1"/></joint>
"""
    return text.replace('  <link name="flange"/>', spacer + '  <link name="flange"/>')


def test_fixed_joints_merge_exactly_like_pinocchio():
    text = _with_fixed_masses((DATA / "ur5e.urdf").read_text())
    chain = Chain.from_urdf(text, "base_link", "tool0")
    assert chain.n == 6
    plain = Chain.from_urdf(DATA / "ur5e.urdf", "base_link", "tool0")
    assert chain.spec.links[-1].mass == pytest.approx(plain.spec.links[-1].mass + 1.5)
    assert chain.spec.links[2].mass == pytest.approx(plain.spec.links[2].mass + 0.4)
    assert chain.spec.links[3].mass == pytest.approx(plain.spec.links[3].mass + 0.7)
    _pinocchio_agrees(chain, text, seed=2)


def test_seed_master_arm_as_urdf_gives_the_same_torques_as_its_yaml():
    spec = read_device_file(default_model_path())
    text = spec_to_urdf(spec)
    from_urdf = Device(device_from_urdf(text, [("left", "world", "left_link_6"), ("right", "world", "right_link_6")],
                                        gravity=spec.gravity))
    from_yaml = Device(spec)
    assert from_urdf.joint_names == from_yaml.joint_names
    np.testing.assert_array_equal(from_urdf.effort_limit, from_yaml.effort_limit)
    rng = np.random.default_rng(3)
    q, qd, qdd = rng.uniform(-1.5, 1.5, (3, 50, 12))
    assert_close(from_urdf.inverse_dynamics(q, qd, qdd), from_yaml.inverse_dynamics(q, qd, qdd), rel=1e-12)
    for name in ("left", "right"):
        assert_close(from_urdf.arms[name].mass_matrix(q[:, :6]), from_yaml.arms[name].mass_matrix(q[:, :6]), rel=1e-12)
    # and Pinocchio reads our URDF the same way (a prismatic joint included)
    _pinocchio_agrees(from_urdf.arms["left"], text, seed=4)


def test_model_file_may_name_a_urdf_and_its_arms(tmp_path, iiwa_urdf):
    (tmp_path / "iiwa.urdf").write_text(iiwa_urdf)
    (tmp_path / "iiwa.yaml").write_text("urdf: iiwa.urdf\ngravity: [0.0, 0.0, 0.0]\n"
                                        "arms:\n  - {name: iiwa, base_link: link_0, tip_link: tool0}\n")
    device = load_device(tmp_path / "iiwa.yaml")
    assert list(device.arms) == ["iiwa"] and device.n == 7
    assert load_device(tmp_path / "iiwa.urdf").n == 7  # a bare URDF: its single chain
    q = np.zeros(7)
    np.testing.assert_allclose(device.gravity_forces(q), 0.0, atol=1e-12)  # gravity from the YAML


def test_replay_takes_a_urdf_model(tmp_path, iiwa_urdf, capsys):
    from lagrange_dynamics.replay.cli import main as replay_main
    (tmp_path / "iiwa.urdf").write_text(iiwa_urdf)
    bag = need_shared_bags() / "iiwa14_sim_effort_jointspace"
    assert replay_main([str(bag), "--model", str(tmp_path / "iiwa.urdf"), "--state-source", "measured",
                        "--no-progress", "--csv", str(tmp_path / "out.csv")]) == 0
    out = capsys.readouterr().out
    assert "1945 joint states" in out and "joint_a7" in out
    table = np.loadtxt(tmp_path / "out.csv", delimiter=",", skiprows=1)
    chain = Chain.from_urdf(iiwa_urdf, "world", "tool0")
    np.testing.assert_allclose(table[:, 1:8], chain.gravity_forces(table[:, 8:15]), rtol=0, atol=1e-9)


# --- refused constructs ----------------------------------------------------------------------------------
def _ur(replace_from: str, replace_to: str) -> str:
    text = (DATA / "ur5e.urdf").read_text()
    assert replace_from in text
    return text.replace(replace_from, replace_to)


@pytest.mark.parametrize("kind", ["floating", "planar"])
def test_floating_and_planar_joints_are_refused(kind):
    text = _ur('<joint name="elbow_joint" type="revolute">', f'<joint name="elbow_joint" type="{kind}">')
    with pytest.raises(ModelError, match=f"joint 'elbow_joint': type {kind} is not supported"):
        arm_from_urdf(text, "base_link", "tool0")


def _inertial(mass: float, xyz: str, i: float) -> str:
    return (f'<inertial><origin xyz="{xyz}" rpy="0.3 0 0.2"/><mass value="{mass}"/>'
            f'<inertia ixx="{i}" ixy="{i / 10}" ixz="0" iyy="{1.5 * i}" iyz="0" izz="{2 * i}"/></inertial>')


def gripper_ur5e() -> str:
    """The UR5e with a two-finger gripper on tool0 and a camera on a revolute mount on the forearm:
    the arm to its left finger tip has the right finger (branching at the gripper) and the camera
    (branching between base and tip) hanging off the chain, and a sensor joint below its tip."""
    extra = (
        f'<link name="gripper">{_inertial(0.8, "0 0 0.04", 1e-3)}</link>'
        '<joint name="tool0-gripper" type="fixed"><parent link="tool0"/><child link="gripper"/>'
        '<origin xyz="0 0 0.01" rpy="0 0 0.4"/></joint>'
        f'<link name="left_finger">{_inertial(0.1, "0 0.01 0.02", 2e-5)}</link>'
        '<joint name="left_finger_joint" type="prismatic"><parent link="gripper"/><child link="left_finger"/>'
        '<origin xyz="0 0.02 0.08" rpy="0 0 0"/><axis xyz="0 1 0"/>'
        '<limit effort="50" lower="0" upper="0.04" velocity="0.1"/></joint>'
        '<link name="left_finger_tip"/>'
        '<joint name="left_finger-tip" type="fixed"><parent link="left_finger"/><child link="left_finger_tip"/>'
        '<origin xyz="0 0 0.04" rpy="0 0 0"/></joint>'
        f'<link name="right_finger">{_inertial(0.12, "0 -0.01 0.02", 3e-5)}</link>'
        '<joint name="right_finger_joint" type="prismatic"><parent link="gripper"/><child link="right_finger"/>'
        '<origin xyz="0 -0.02 0.08" rpy="0 0 0"/><axis xyz="0 -1 0"/>'
        '<limit effort="50" lower="0" upper="0.04" velocity="0.1"/></joint>'
        f'<link name="tip_sensor">{_inertial(0.05, "0.01 0 0", 1e-5)}</link>'
        '<joint name="tip_sensor_joint" type="revolute"><parent link="left_finger_tip"/><child link="tip_sensor"/>'
        '<origin xyz="0 0 0.01" rpy="0 0 0"/><axis xyz="1 0 0"/>'
        '<limit effort="1" lower="-1" upper="1" velocity="1"/></joint>'
        f'<link name="camera">{_inertial(0.6, "0.05 0 0.03", 8e-4)}</link>'
        '<joint name="camera_joint" type="revolute"><parent link="forearm_link"/><child link="camera"/>'
        '<origin xyz="-0.2 0.05 0.1" rpy="0.1 0 0"/><axis xyz="0 0 1"/>'
        '<limit effort="5" lower="-2" upper="2" velocity="1"/></joint>')
    return _ur("</robot>", extra + "</robot>")


def test_joints_off_the_chain_are_locked_as_pinocchio_buildReducedModel_locks_them():
    text = gripper_ur5e()
    locked = {"right_finger_joint": 0.015, "camera_joint": 0.7}  # tip_sensor_joint: at 0
    spec = device_from_urdf(text, [("arm", "base_link", "left_finger_tip")], locked_joints=locked)
    arm = spec.arms[0]
    assert arm.joint_names[-1] == "left_finger_joint" and len(arm.joint_names) == 7
    assert dict(arm.locked_joints) == {"camera_joint": 0.7, "right_finger_joint": 0.015, "tip_sensor_joint": 0.0}
    chain = Chain(arm)
    full = pin.buildModelFromXML(text)
    reference = pin.neutral(full)
    for name, value in {**locked, "tip_sensor_joint": 0.0}.items():
        reference[full.joints[full.getJointId(name)].idx_q] = value
    lock_ids = [full.getJointId(n) for n in ("right_finger_joint", "camera_joint", "tip_sensor_joint")]
    model = pin.buildReducedModel(full, lock_ids, reference)
    data = model.createData()
    assert [model.names[i] for i in range(1, model.njoints)] == list(chain.joint_names)
    rng = np.random.default_rng(11)
    for _ in range(30):
        q, v, a = rng.uniform(-1.5, 1.5, (3, 7))
        q[6] = rng.uniform(0.0, 0.04)
        mass = pin.crba(model, data, q)
        assert_close(chain.mass_matrix(q), np.triu(mass) + np.triu(mass, 1).T, what="M")
        assert_close(chain.inverse_dynamics(q, v, a), pin.rnea(model, data, q, v, a), what="P")
    # the locked mass matters: unlocked at 0 the torques differ
    at_zero = Chain(device_from_urdf(text, [("arm", "base_link", "left_finger_tip")]).arms[0])
    q = np.full(7, 0.3)
    assert not np.allclose(at_zero.gravity_forces(q), chain.gravity_forces(q))


def test_locked_joints_that_are_not_off_the_chain_are_named():
    text = gripper_ur5e()
    with pytest.raises(ModelError, match=r"locked_joints: 'elbow_joint' is on the chain"):
        device_from_urdf(text, [("arm", "base_link", "left_finger_tip")], locked_joints={"elbow_joint": 0.1})
    with pytest.raises(ModelError, match=r"locked_joints: \['thumb_joint'\] hang off none of the chains"):
        device_from_urdf(text, [("arm", "base_link", "left_finger_tip")], locked_joints={"thumb_joint": 0.1})


def test_movable_joint_below_the_tip_is_not_part_of_the_chain():
    text = _ur("</robot>", '<link name="finger"/><joint name="finger_joint" type="prismatic"><parent link="tool0"/>'
                           '<child link="finger"/><axis xyz="1 0 0"/><limit effort="1" lower="0" upper="1" velocity="1"/>'
                           '</joint></robot>')
    assert arm_from_urdf(text, "base_link", "tool0").joint_names[-1] == "wrist_3_joint"


@pytest.mark.parametrize("base, tip, message", [
    ("base_link", "nowhere", "tip_link 'nowhere': no such link"),
    ("nowhere", "tool0", "base_link 'nowhere': no such link"),
    ("forearm_link", "shoulder_link", "tip_link 'shoulder_link' is not below base_link 'forearm_link'"),
    ("upper_arm_link", "tool0", "base_link is not fixed to the root: joint 'shoulder_lift_joint'"),
    ("flange", "tool0", "no movable joint between 'flange' and 'tool0'"),
])
def test_bad_chain_ends_are_named(base, tip, message):
    with pytest.raises(ModelError, match=message):
        arm_from_urdf(DATA / "ur5e.urdf", base, tip)


def test_unphysical_inertia_and_bad_files_are_named(tmp_path):
    text = _ur('ixx="0.01505885"', 'ixx="0.9"')
    with pytest.raises(ModelError, match="link 'upper_arm_link': field 'inertial/inertia': violates the triangle"):
        arm_from_urdf(text, "base_link", "tool0")
    with pytest.raises(ModelError, match="cannot read URDF"):
        arm_from_urdf(tmp_path / "missing.urdf", "a", "b")
    with pytest.raises(ModelError, match="not a valid URDF"):
        arm_from_urdf("<robot name='x'><joint name='j' type='wheel'/></robot>", "a", "b")


def test_urdf_with_several_chains_needs_named_arms():
    text = spec_to_urdf(read_device_file(default_model_path()))
    with pytest.raises(ModelError, match="chain ends .*name the arms"):
        device_from_urdf(text)


def test_urdf_limits_become_the_plausibility_limits():
    """<limit lower upper velocity> → position and velocity limits; without lower < upper, the
    <safety_controller> soft limits; continuous joints have no position limits (issue 9, point 3)."""
    text = _ur('<joint name="elbow_joint" type="revolute">', '<joint name="elbow_joint" type="continuous">')
    text = text.replace('<limit effort="28.0" lower="-6.283" upper="6.283" velocity="3.14"/></joint>',
                        '<limit effort="28.0" lower="0" upper="0" velocity="2.5"/><safety_controller '
                        'soft_lower_limit="-1.5" soft_upper_limit="2.0" k_position="10" k_velocity="1"/></joint>', 1)
    device = Device(device_from_urdf(text, [("ur", "base_link", "tool0")]))
    names = list(device.joint_names)
    limits = dict(zip(names, device.position_limits.tolist()))
    velocity = dict(zip(names, device.velocity_limit.tolist()))
    assert limits["shoulder_pan_joint"] == [-6.283, 6.283] and velocity["shoulder_pan_joint"] == 3.14
    assert limits["elbow_joint"] == [-np.inf, np.inf]  # continuous
    assert limits["wrist_1_joint"] == [-1.5, 2.0] and velocity["wrist_1_joint"] == 2.5  # soft limits
    assert np.isinf(device.acceleration_limit).all()  # URDF has none


def test_master_arm_limits_survive_the_urdf_round_trip():
    spec = read_device_file(default_model_path())
    back = Device(device_from_urdf(spec_to_urdf(spec), [("left", "world", "left_link_6"), ("right", "world", "right_link_6")]))
    device = load_device(default_model_path())
    np.testing.assert_array_equal(back.position_limits, device.position_limits)
    np.testing.assert_array_equal(back.velocity_limit, device.velocity_limit)


def test_feedforward_node_locks_joints_off_the_chain_and_says_so(tmp_path, peer):
    """The node (its own process) from a robot_description with a gripper: the locked joints are
    named at start-up and its answers are those of the locked model."""
    import os
    import signal
    import subprocess
    import sys

    import yaml

    text = gripper_ur5e()
    params = {"robot_description": text, "arm_names": ["arm"], "arm_base_links": ["base_link"],
              "arm_tip_links": ["left_finger_tip"], "locked_joints": ["right_finger_joint:0.015", "camera_joint:0.7"],
              "state_source": "measured"}
    config = tmp_path / "params.yaml"
    config.write_text(yaml.safe_dump({"feedforward": {"ros__parameters": params}}))
    process = subprocess.Popen([str(Path(sys.executable).parent / "lagrange_feedforward_node"), "--ros-args",
                                "--params-file", str(config)], stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    expected = Device(device_from_urdf(text, [("arm", "base_link", "left_finger_tip")],
                                       locked_joints={"right_finger_joint": 0.015, "camera_joint": 0.7}))
    names = list(expected.joint_names)
    q = np.r_[np.full(6, 0.3), 0.02]
    try:
        peer.wait_connected(timeout=20)
        answer = peer.first_answer(names, q, np.zeros(7))
        np.testing.assert_allclose(answer.effort, expected.gravity_forces(q), rtol=0, atol=1e-9)
    finally:
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=15)
    assert process.returncode == 0, err
    assert "locked (movable joints off the arms' chains" in err
    assert "right_finger_joint at 0.015" in err and "camera_joint at 0.7" in err and "tip_sensor_joint at 0" in err


def test_iiwa_tool_frame_and_jacobian_match_pinocchio(iiwa_urdf):
    chain = Chain.from_urdf(iiwa_urdf, "world", "tool0")
    model = pin.buildModelFromXML(iiwa_urdf)
    data = model.createData()
    frame = model.getFrameId("tool0")
    for q in np.random.default_rng(8).uniform(-2, 2, (10, chain.n)):
        pin.framesForwardKinematics(model, data, q)
        assert_close(chain.tool_pose(q)[:3, 3], data.oMf[frame].translation, what="p")
        assert_close(chain.tool_pose(q)[:3, :3], data.oMf[frame].rotation, what="R")
        pin.computeJointJacobians(model, data, q)
        assert_close(chain.jacobian(q, "tool"), pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL))


# --- one meaning in every form: the rules of model.py, applied to URDF as to YAML (issue 27, item 7) ---
WRIST_LIMIT = '<limit effort="28.0" lower="-6.283" upper="6.283" velocity="3.14"/>'  # wrist_1, 2 and 3


def _ur_joint(joint: str, old: str, new: str) -> str:
    """The UR5e with ``old`` replaced by ``new`` on the line of joint ``joint`` only."""
    text = (DATA / "ur5e.urdf").read_text()
    lines = text.splitlines(keepends=True)
    k = next(i for i, line in enumerate(lines) if f'<joint name="{joint}"' in line)
    assert old in lines[k]
    lines[k] = lines[k].replace(old, new)
    return "".join(lines)


@pytest.mark.parametrize("limit, field, value", [
    (WRIST_LIMIT.replace('effort="28.0"', 'effort="0"'), "limit/effort", "0.0"),
    (WRIST_LIMIT.replace('velocity="3.14"', 'velocity="0"'), "limit/velocity", "0.0"),
])
def test_a_zero_effort_or_velocity_limit_is_refused_as_yaml_refuses_it(limit, field, value):
    """URDF effort="0" / velocity="0" used to mean "unlimited"; YAML refuses 0. Both refuse it now."""
    with pytest.raises(ModelError, match=re.escape(f"joint 'wrist_1_joint': field '{field}': must be > 0 and finite, "
                                                   f"got {value} (0 is not 'unlimited'")):
        arm_from_urdf(_ur(WRIST_LIMIT, limit), "base_link", "tool0")


def test_a_revolute_joint_needs_its_limit_a_continuous_one_does_not():
    limit = '<limit effort="150.0" lower="-6.283" upper="6.283" velocity="3.14"/>'
    with pytest.raises(ModelError, match=r"joint 'elbow_joint': field 'limit': missing: a revolute joint needs"):
        arm_from_urdf(_ur_joint("elbow_joint", limit, ""), "base_link", "tool0")
    text = _ur_joint("elbow_joint", limit, "").replace('name="elbow_joint" type="revolute"',
                                                        'name="elbow_joint" type="continuous"')
    elbow = arm_from_urdf(text, "base_link", "tool0").links[2]
    assert (elbow.effort_limit, elbow.velocity_limit, elbow.position_limits) == (np.inf, np.inf, (-np.inf, np.inf))


def test_position_limits_lower_above_upper_are_refused():
    text = _ur_joint("elbow_joint", 'lower="-6.283" upper="6.283"', 'lower="1.0" upper="-1.0"')
    with pytest.raises(ModelError, match=r"joint 'elbow_joint': fields 'limit/lower', 'limit/upper': lower 1.0 > "
                                         r"upper -1.0"):
        arm_from_urdf(text, "base_link", "tool0")


WRIST_3_INERTIA = 'ixx="0.00018694" ixy="6e-08" ixz="-1.7e-07" iyy="0.00018908" iyz="-9.2e-07" izz="0.00025756"'


@pytest.mark.parametrize("inertia, mass, message", [
    ('ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"', "0.365", "field 'inertial/inertia': not positive definite"),
    ('ixx="0" ixy="0" ixz="0" iyy="2e-4" iyz="0" izz="2e-4"', "0.365", "field 'inertial/inertia': not positive definite"),
    (WRIST_3_INERTIA, "0", "field 'inertial/mass': must be > 0 kg, got 0.0"),
])
def test_the_body_a_joint_moves_obeys_the_yaml_rule(inertia, mass, message):
    """A point mass, a rod or a massless link as the whole body a joint moves: YAML refuses them,
    and so does URDF now, naming the joint and the links of its body."""
    text = _ur(WRIST_3_INERTIA, inertia).replace('<mass value="0.365"/>', f'<mass value="{mass}"/>')
    with pytest.raises(ModelError, match=re.escape("joint 'wrist_3_joint': the body it moves (links 'wrist_3_link', "
                                                   f"'flange', 'tool0'): {message}")):
        arm_from_urdf(text, "base_link", "tool0")


def test_a_point_mass_part_and_a_thin_plate_are_bodies():
    """A point mass fixed to a link is a possible part of a body (merged, the body is positive
    definite); a thin plate (Izz = Ixx + Iyy) is the triangle inequality's limit: both accepted, in
    URDF as in YAML."""
    extra = ('<link name="weight"><inertial><origin xyz="0 0 0.03"/><mass value="0.2"/>'
             '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>'
             '<joint name="tool0-weight" type="fixed"><parent link="tool0"/><child link="weight"/></joint></robot>')
    plate = 'ixx="0.0002" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0003"'
    arm = arm_from_urdf(_ur(WRIST_3_INERTIA, plate).replace("</robot>", extra), "base_link", "tool0")
    assert arm.links[-1].mass == pytest.approx(0.365 + 0.2)


@pytest.mark.parametrize("gravity, message", [
    ([0.0, -9.81], "field 'gravity': expected 3 numbers [m/s²], got 2"),
    ([1e300, 0.0, 0.0], "field 'gravity': |g| = 1e+300 m/s²"),
    ([0.0, 0.0, float("nan")], "field 'gravity': expected 3 finite numbers"),
])
def test_urdf_gravity_obeys_the_model_file_rule(gravity, message):
    with pytest.raises(ModelError, match=re.escape(message)):
        device_from_urdf(DATA / "ur5e.urdf", gravity=gravity)
    with pytest.raises(ModelError, match=re.escape(message)):
        arm_from_urdf(DATA / "ur5e.urdf", "base_link", "tool0", gravity=gravity)


def test_a_model_without_limits_is_written_with_a_limit_never_reached():
    """URDF requires effort and velocity limits and refuses 0: spec_to_urdf writes NO_LIMIT (1e9)."""
    import dataclasses
    from lagrange_dynamics.urdf import NO_LIMIT
    spec = read_device_file(default_model_path())
    free = dataclasses.replace(spec, arms=tuple(dataclasses.replace(arm, links=tuple(
        dataclasses.replace(link, effort_limit=np.inf, velocity_limit=np.inf) for link in arm.links))
        for arm in spec.arms))
    back = Device(device_from_urdf(spec_to_urdf(free), [("left", "world", "left_link_6"),
                                                       ("right", "world", "right_link_6")]))
    np.testing.assert_array_equal(back.effort_limit, NO_LIMIT)
    np.testing.assert_array_equal(back.velocity_limit, NO_LIMIT)


def test_the_node_model_source_checks_gravity_and_gives_it_to_a_bare_urdf(capfd):
    """load_model (both nodes): the gravity parameter is checked first, whatever the model, and a
    bare .urdf model_file takes it (it used to get -9.81 whatever the parameter said); with a YAML
    model, which gives its own gravity, a gravity parameter set is said to be unused."""
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from lagrange_dynamics.ros.model_source import ModelSourceError, declare_model_parameters, load_model

    context = Context()
    rclpy.init(context=context)
    try:
        for k, (gravity, expected) in enumerate((([0.0, 0.0, 0.0], None), ([0.0, 0.0], "expected 3 numbers"),
                                                 ([1e300, 0.0, 0.0], "|g| = 1e+300"))):
            node = rclpy.create_node(f"model_source_{k}", context=context, parameter_overrides=[
                Parameter("model_file", value=str(DATA / "ur5e.urdf")), Parameter("gravity", value=gravity)])
            try:
                declare_model_parameters(node)
                if expected is None:
                    device = load_model(node).device
                    np.testing.assert_allclose(device.gravity_forces(np.full(6, 0.4)), 0.0, atol=1e-12)
                else:
                    with pytest.raises(ModelSourceError, match=re.escape(f"parameter 'gravity': {expected}")):
                        load_model(node)
            finally:
                node.destroy_node()
        node = rclpy.create_node("model_source_yaml", context=context, parameter_overrides=[
            Parameter("model_file", value=str(default_model_path())), Parameter("gravity", value=[0.0, 0.0, -1.0])])
        said: list[str] = []
        logger = node.get_logger()

        class Recording:  # what the node says, whatever rcutils does with its stderr in a long session
            def __getattr__(self, name):
                return getattr(logger, name)

            def warning(self, text, **kwargs):
                said.append(text)
                return logger.warning(text, **kwargs)

        node.get_logger = Recording
        try:
            declare_model_parameters(node)
            assert load_model(node).device.spec.gravity == (0.0, 0.0, -9.81)
            # read-only: a value set at run time is refused, whatever it is
            result = node.set_parameters([Parameter("gravity", value=[0.0, 0.0, 1e300])])[0]
            assert not result.successful and "read-only" in result.reason
        finally:
            node.destroy_node()
        assert any("parameter 'gravity' [0.0, 0.0, -1.0] is not used" in text for text in said), said
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("entries, message", [
    (["finger_joint"], "is not 'joint:position'"),  # a position must be given (it silently meant 0)
    (["finger_joint:"], "is not 'joint:position'"),
    ([":0.1"], "is not 'joint:position'"),
    (["finger_joint:0.01", "finger_joint:0.02"], "joint 'finger_joint' named twice (0.01 and 0.02)"),
    (["finger_joint:inf"], "is not 'joint:position'"),
    (["finger_joint:0.01", " finger_joint :0.02"], "joint 'finger_joint' named twice"),  # spaces do not hide it
])
def test_locked_joint_entries_are_whole_and_named_once(entries, message):
    """Issue 29 review: ``--lock J`` meant J at 0 and a repeated ``--lock`` took the last value, both
    silently; each is refused, naming the entry (the node's locked_joints parameter too)."""
    from lagrange_dynamics.urdf import parse_locked_joints
    with pytest.raises(ModelError, match=re.escape(message)):
        parse_locked_joints(entries, "--lock")
    assert parse_locked_joints(["finger_joint:0.01", "camera_joint:-0.5"]) == {"finger_joint": 0.01, "camera_joint": -0.5}



def test_a_smooth_coulomb_is_refused_as_a_urdf_model_but_drawn_for_a_view():
    """A URDF's <dynamics> has no place for the Coulomb width: writing the model is refused, naming
    the joint; the live view's drawing (display=True) leaves it out (review of issue 29: lagrange-live
    refused every model with one)."""
    from dataclasses import replace
    spec = read_device_file(default_model_path())
    arm = spec.arms[0]
    smooth = replace(spec, arms=(replace(arm, links=(replace(arm.links[0], coulomb_friction=0.2,
                                                             coulomb_velocity=0.05),) + arm.links[1:]),) + spec.arms[1:])
    with pytest.raises(ModelError, match=r"joint 'left_joint_1': a smooth Coulomb friction \(coulomb_velocity 0.05\)"):
        spec_to_urdf(smooth)
    drawn = spec_to_urdf(smooth, display=True)
    assert 'friction="0.2"' in drawn and "coulomb_velocity" not in drawn
