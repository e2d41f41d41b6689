"""The tool pose and Jacobians against Pinocchio's frame placements and frame Jacobians, on random
chains (every joint and axis kind, a random tool offset) and on real URDF arms."""

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from reference import assert_close, pinocchio_model, random_arm, random_gravity

from lagrange_dynamics import Chain, default_model_path, load_device
from lagrange_dynamics.model import rpy_to_matrix
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.urdf import spec_to_urdf

DATA = Path(__file__).resolve().parent / "data"
PIN_FRAMES = {"world": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED, "tool": pin.ReferenceFrame.LOCAL}


def with_tool_frame(model: pin.Model, arm: dict) -> int:
    """Add the arm's tool frame to a reference.pinocchio_model model (its last joint frame sits at
    O_n with axes R_n; the COM at −r̄_a, the end point at −r̄_a + r̄_e)."""
    last = arm["links"][-1]
    point = -np.asarray(last.get("r_a", [0, 0, 0]), float) + np.asarray(last.get("r_e", [0, 0, 0]), float)
    tool = arm.get("tool", {})
    placement = pin.SE3(rpy_to_matrix(tool.get("rpy", [0, 0, 0])), point + np.asarray(tool.get("xyz", [0, 0, 0])))
    joint = model.njoints - 1
    return model.addFrame(pin.Frame("tool", joint, model.getFrameId(model.names[joint]), placement,
                                    pin.FrameType.OP_FRAME))


@pytest.mark.parametrize("seed", range(30))
def test_tool_pose_and_jacobians_match_pinocchio_on_random_chains(seed):
    rng = np.random.default_rng(1000 + seed)
    arm = random_arm(rng, int(rng.integers(1, 8)))
    arm["tool"] = {"xyz": rng.uniform(-0.2, 0.2, 3).tolist(), "rpy": rng.uniform(-math.pi, math.pi, 3).tolist()}
    gravity = random_gravity(rng)
    chain = Chain.from_dict(arm, gravity)
    model = pinocchio_model(arm, gravity)
    frame = with_tool_frame(model, arm)
    data = model.createData()
    qs = rng.uniform(-2, 2, (8, chain.n))
    poses, jacobians = chain.tool_pose(qs), {f: chain.jacobian(qs, f) for f in ("world", "tool", "base")}
    base = rpy_to_matrix(arm["base"]["rpy"])
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, q)
        placement = data.oMf[frame]
        assert_close(poses[k][:3, :3], placement.rotation, what="tool rotation")
        assert_close(poses[k][:3, 3], placement.translation, what="tool position")
        assert_close(chain.tool_pose(q), poses[k], rel=1e-14, what="single = batched")
        pin.computeJointJacobians(model, data, q)
        for name, reference in PIN_FRAMES.items():
            expected = np.reshape(pin.getFrameJacobian(model, data, frame, reference), (6, chain.n))
            assert_close(jacobians[name][k], expected, what=f"J {name}")
        world = jacobians["world"][k]
        assert_close(jacobians["base"][k], np.vstack([base.T @ world[:3], base.T @ world[3:]]), what="J base")


def test_jacobian_is_the_derivative_of_the_tool_pose():
    """Independent of Pinocchio: J q̇ equals the finite-difference velocity of the pose."""
    chain = load_device(default_model_path()).arms["right"]
    rng = np.random.default_rng(5)
    q, qd, h = rng.uniform(-0.4, 0.4, 6), rng.uniform(-1, 1, 6), 1e-6
    ahead, behind = chain.tool_pose(q + h * qd), chain.tool_pose(q - h * qd)
    linear = (ahead[:3, 3] - behind[:3, 3]) / (2 * h)
    rate = (ahead[:3, :3] - behind[:3, :3]) / (2 * h) @ chain.tool_pose(q)[:3, :3].T  # [ω]×
    angular = np.array([rate[2, 1], rate[0, 2], rate[1, 0]])
    np.testing.assert_allclose(chain.jacobian(q) @ qd, np.r_[linear, angular], atol=1e-8)


@pytest.mark.parametrize("urdf, base, tip", [("ur5e.urdf", "base_link", "tool0")])
def test_urdf_tool_frame_is_the_tip_link_as_pinocchio_places_it(urdf, base, tip):
    text = (DATA / urdf).read_text()
    chain = Chain.from_urdf(text, base, tip)
    assert chain.spec.tool_frame_name == tip and chain.spec.base_frame_name == base
    model = pin.buildModelFromXML(text)
    data = model.createData()
    frame = model.getFrameId(tip)
    rng = np.random.default_rng(2)
    for q in rng.uniform(-2, 2, (10, chain.n)):
        pin.framesForwardKinematics(model, data, q)
        assert_close(chain.tool_pose(q)[:3, :3], data.oMf[frame].rotation, what="R")
        assert_close(chain.tool_pose(q)[:3, 3], data.oMf[frame].translation, what="p")
        pin.computeJointJacobians(model, data, q)
        for name, reference in PIN_FRAMES.items():
            assert_close(chain.jacobian(q, name), pin.getFrameJacobian(model, data, frame, reference), what=name)


def test_lagrange_urdf_exports_the_master_arm_with_its_base_and_tool_frames():
    import subprocess
    import sys
    done = subprocess.run([str(Path(sys.executable).parent / "lagrange-urdf"), str(default_model_path())],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert text == spec_to_urdf(read_device_file(default_model_path()))
    model = pin.buildModelFromXML(text)
    data = model.createData()
    device = load_device(default_model_path())
    rng = np.random.default_rng(3)
    q = rng.uniform(-0.3, 0.3, model.nq)
    pin.framesForwardKinematics(model, data, q)
    names = [model.names[i] for i in range(1, model.njoints)]
    for arm, chain in device.arms.items():
        q_arm = q[[names.index(j) for j in chain.joint_names]]
        placement = data.oMf[model.getFrameId(f"{arm}_tool")]
        assert_close(chain.tool_pose(q_arm)[:3, 3], placement.translation, what=f"{arm} tool")
        assert_close(chain.tool_pose(q_arm)[:3, :3], placement.rotation, what=f"{arm} tool R")
        base = data.oMf[model.getFrameId(f"{arm}_base")]
        assert_close(chain.spec.base_frame_pose, base.homogeneous, what=f"{arm} base")


def test_tool_pose_in_the_base_frame_is_the_pose_relative_to_the_base_link():
    text = (DATA / "ur5e.urdf").read_text()
    chain = Chain.from_urdf(text, "base_link", "tool0")
    model = pin.buildModelFromXML(text)
    data = model.createData()
    q = np.random.default_rng(4).uniform(-2, 2, chain.n)
    pin.framesForwardKinematics(model, data, q)
    relative = data.oMf[model.getFrameId("base_link")].inverse() * data.oMf[model.getFrameId("tool0")]
    assert_close(chain.tool_pose(q, "base")[:3, 3], relative.translation)
    assert_close(chain.tool_pose(q, "base")[:3, :3], relative.rotation)
