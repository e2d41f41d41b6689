"""Gravity identification from static holds (lagrange_dynamics.identification) against Pinocchio's
joint-torque regressor and against a plant whose moments differ from the model's."""

import numpy as np
import pinocchio as pin
import pytest
from reference import pinocchio_model, random_arm, random_gravity

from lagrange_dynamics import default_model_path
from lagrange_dynamics.dynamics.chain import Chain
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.identification import (first_moments, fit_device_gravity, fit_gravity, gravity_regressor,
                                              with_first_moments)
from lagrange_dynamics.model import arm_from_dict
from lagrange_dynamics.model_files import read_device_file


@pytest.mark.parametrize("seed", range(6))
def test_regressor_equals_pinocchio_static_regressor(seed):
    """Pinocchio's joint-torque regressor at q̇ = q̈ = 0 has, per body, (m, m c, inertia…) columns in the
    joint frame: its first four per body are ours."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 8))
    arm, gravity = random_arm(rng, n, friction=False), random_gravity(rng)
    spec = arm_from_dict(arm, gravity)
    model = pinocchio_model(arm, gravity)
    data = model.createData()
    for q in rng.uniform(-2, 2, (3, n)):
        ours = gravity_regressor(spec, q)
        theirs = pin.computeJointTorqueRegressor(model, data, q, np.zeros(n), np.zeros(n))
        static = np.concatenate([theirs[:, 10 * i:10 * i + 4] for i in range(n)], axis=1)
        np.testing.assert_allclose(ours, static, rtol=1e-9, atol=1e-9 * np.abs(static).max())
        np.testing.assert_allclose(ours @ first_moments(spec).reshape(-1), Chain(spec).gravity_forces(q),
                                   rtol=1e-9, atol=1e-9)


def _moved_moments(spec, rng):
    """A plant: every mass ±10 %, every COM moved up to 2 cm."""
    theta = first_moments(spec)
    masses = theta[:, 0] * rng.uniform(0.9, 1.1, len(theta))
    com = theta[:, 1:] / theta[:, :1] + rng.uniform(-0.02, 0.02, (len(theta), 3))
    return with_first_moments(spec, np.column_stack([masses, masses[:, None] * com]))


@pytest.mark.parametrize("seed", range(4))
def test_fit_recovers_the_plant_gravity_everywhere(seed):
    """From 40 holds, the fitted arm's G equals the plant's at 200 fresh poses (what the holds
    cannot see does not change G anywhere: those directions lie in every pose's null space)."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(3, 7))
    spec = arm_from_dict(random_arm(rng, n, friction=False), random_gravity(rng))
    plant = _moved_moments(spec, rng)
    holds = rng.uniform(-2, 2, (40, n))
    fit = fit_gravity(spec, holds, Chain(plant).gravity_forces(holds))
    fresh = rng.uniform(-2, 2, (200, n))
    scale = np.abs(Chain(plant).gravity_forces(fresh)).max()
    np.testing.assert_allclose(Chain(fit.spec).gravity_forces(fresh), Chain(plant).gravity_forces(fresh),
                               atol=1e-8 * scale)
    assert fit.rank < 4 * n and (fit.residual_after < 1e-8 * scale).all() and (fit.residual_before > 1e-4 * scale).any()
    for before, after in zip(spec.links, fit.spec.links):  # only mass and COM change
        assert after.inertia == before.inertia and after.axis == before.axis
        np.testing.assert_allclose(np.subtract(after.r_e, after.r_a), np.subtract(before.r_e, before.r_a), atol=1e-12)


def test_fit_of_the_master_device_from_its_holds():
    """Both arms of the default device, each fitted from its own columns of the device's joint vector."""
    spec = read_device_file(default_model_path())
    rng = np.random.default_rng(5)
    plant_arms = [_moved_moments(arm, rng) for arm in spec.arms]
    n = sum(len(arm.links) for arm in spec.arms)
    holds = rng.uniform(-1, 1, (30, n)) * np.where(np.arange(n) % 6 == 2, 0.4, 1.0)
    effort = np.concatenate([Chain(arm).gravity_forces(holds[:, 6 * k:6 * k + 6]) for k, arm in enumerate(plant_arms)],
                            axis=1)
    fitted, fits = fit_device_gravity(spec, holds, effort)
    assert list(fits) == [arm.name for arm in spec.arms]
    for k, (arm, plant) in enumerate(zip(fitted.arms, plant_arms)):
        fresh = rng.uniform(-1, 1, (50, 6))
        np.testing.assert_allclose(Chain(arm).gravity_forces(fresh), Chain(plant).gravity_forces(fresh), atol=1e-8)


def test_bad_holds_are_named():
    spec = read_device_file(default_model_path()).arms[0]
    q = np.zeros((5, 6))
    with pytest.raises(ModelError, match=r"effort has shape \(5, 5\), q has \(5, 6\)"):
        fit_gravity(spec, q, np.zeros((5, 5)))
    bad = np.zeros((5, 6))
    bad[2, 3] = np.nan
    with pytest.raises(ModelError, match="non-finite"):
        fit_gravity(spec, q, bad)
    theta = first_moments(spec)
    theta[1, 0] = -1.0
    with pytest.raises(ModelError, match=f"link '{spec.links[1].joint}': identified mass -1 kg is not positive"):
        with_first_moments(spec, theta)


def test_demo_calibration_holds_measure_the_plant_and_fix_the_model():
    """The demo's holds: a PD on the (wrong) model holds the plant still, and the torque at rest is the
    plant's gravity there; the fitted model's gravity is then the plant's at fresh poses."""
    from lagrange_dynamics.demo.calibration import calibrate_gravity
    from lagrange_dynamics.demo.plant import perturbed_spec
    from lagrange_dynamics.demo.sim_node import HOME
    from lagrange_dynamics.dynamics.device import Device
    spec = read_device_file(default_model_path())
    model = Device(spec)
    plant = Device(perturbed_spec(spec, 0.05, 0.02, (0.0, 0.0, 0.03)))
    calibrated, fits, holds = calibrate_gravity(plant, model, HOME(model), count=24)
    assert holds.residual_speed < 1e-9 and holds.q.shape == (24, 12)
    np.testing.assert_allclose(holds.effort, plant.gravity_forces(holds.q), atol=1e-8)
    assert not np.allclose(holds.effort, model.gravity_forces(holds.q), atol=0.1)  # the model is really off
    rng = np.random.default_rng(3)
    fresh = HOME(model) + rng.uniform(-0.6, 0.6, (100, 12)) * np.where(model.revolute, 1.0, 0.2)
    np.testing.assert_allclose(Device(calibrated).gravity_forces(fresh), plant.gravity_forces(fresh), atol=1e-8)
    assert {name: fit.rank for name, fit in fits.items()} == {"left": 11, "right": 11}


# --- lagrange-calibrate: holds found in a recording -------------------------------------------------
def _recorded_holds(path, plant, model, poses, noise: float, rng, with_effort: bool = True, rate: float = 200.0):
    """An MCAP of JointStates (both arms per message): 0.5 s moving to each pose, 1 s held there with
    the plant's gravity (+ noise) as the drives' effort."""
    from ros_harness import joint_state
    from lagrange_dynamics.recording import TorqueRecorder
    from lagrange_dynamics.codecs.canonical_cdr import canonical_cdr
    recorder = TorqueRecorder(path)
    recorder.add_topic("/joint_states", "sensor_msgs/msg/JointState", "")
    t, previous = 1.0, poses[0] + 0.2  # it arrives at the first pose moving, as at the others
    for pose in poses:
        samples = []
        for k in range(int(0.5 * rate)):  # moving: efforts of no interest
            samples.append((previous + (pose - previous) * (k + 1) / (0.5 * rate), model.gravity_forces(pose)))
        held = plant.gravity_forces(pose)
        samples += [(pose, held + rng.normal(0.0, noise, held.shape)) for _ in range(int(1.0 * rate))]
        for q, effort in samples:
            msg = joint_state(model.joint_names, q)
            if with_effort:
                msg.effort = [float(v) for v in effort]
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t * 1e9), 1_000_000_000)
            recorder.write("/joint_states", canonical_cdr(msg, "sensor_msgs/msg/JointState"), int(t * 1e9))
            t += 1.0 / rate
        previous = pose
    recorder.close()
    return path


def test_lagrange_calibrate_fits_the_plant_from_a_recording(tmp_path, capsys):
    from lagrange_dynamics.cli.calibrate import main
    from lagrange_dynamics.demo.calibration import hold_poses
    from lagrange_dynamics.demo.plant import perturbed_spec
    from lagrange_dynamics.demo.sim_node import HOME
    from lagrange_dynamics.dynamics.device import Device
    spec = read_device_file(default_model_path())
    model = Device(spec)
    plant = Device(perturbed_spec(spec, 0.05, 0.02, (0.0, 0.0, 0.03)))
    rng = np.random.default_rng(11)
    bag = _recorded_holds(tmp_path / "holds.mcap", plant, model, hold_poses(model, HOME(model), 20, seed=4), 0.005, rng)
    out = tmp_path / "calibrated.yaml"
    assert main([str(bag), "--model", str(default_model_path()), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "arm left: 20 holds; regressor rank 11 of 24" in printed and f"written: {out}" in printed
    calibrated = Device(read_device_file(out))
    fresh = HOME(model) + rng.uniform(-0.6, 0.6, (100, 12)) * np.where(model.revolute, 1.0, 0.2)
    before = np.abs(model.gravity_forces(fresh) - plant.gravity_forces(fresh)).max()
    after = np.abs(calibrated.gravity_forces(fresh) - plant.gravity_forces(fresh)).max()
    print(f"largest gravity error at 100 fresh poses: {before:.3f} before, {after:.4f} after [N m | N]")
    assert before > 0.5 and after < 0.005  # noise 5 mN m per sample, averaged over each hold
    assert main([str(bag), "--model", str(default_model_path()), "--out", str(out)]) == 2  # never overwritten
    assert "exists already" in capsys.readouterr().err


def test_lagrange_calibrate_names_what_stops_it(tmp_path, capsys):
    from lagrange_dynamics.cli.calibrate import main
    from lagrange_dynamics.dynamics.device import Device
    spec = read_device_file(default_model_path())
    model = Device(spec)
    rng = np.random.default_rng(2)
    few = [np.zeros(12), np.full(12, 0.1)]
    cases = {
        "no efforts": (_recorded_holds(tmp_path / "bare.mcap", model, model, few, 0.0, rng, with_effort=False),
                       [], "carry no efforts"),
        "too few holds": (_recorded_holds(tmp_path / "few.mcap", model, model, few, 0.0, rng), [],
                          "2 holds found"),
        "wrong topic": (tmp_path / "few.mcap", ["--topic", "/states"], "no sensor_msgs/msg/JointState topic /states"),
        "bad speed": (tmp_path / "few.mcap", ["--still-speed", "0"], "--still-speed must be > 0"),
    }
    for name, (bag, extra, message) in cases.items():
        assert main([str(bag), "--model", str(default_model_path()), "--out", str(tmp_path / f"{name}.yaml"),
                     *extra]) == 2, name
        assert message in capsys.readouterr().err, name


def test_lagrange_calibrate_on_a_public_bag_without_torques(tmp_path, capsys):
    """The shared velocity-controlled iiwa bag stands still before and after its motion, but its efforts
    are all zero (bags README): refused, saying so. Its URDF comes from the effort-controlled bag."""
    from conftest import need_shared_bags
    from lagrange_dynamics.cli.calibrate import main
    from lagrange_dynamics.codecs.bag import BagSource
    bags = need_shared_bags()
    source = BagSource(bags / "iiwa14_sim_effort_jointspace")
    urdf = [source.deserialize(raw, "std_msgs/msg/String").data for _, _, raw in source.messages(["/robot_description"])]
    source.close()
    (tmp_path / "iiwa14.urdf").write_text(urdf[-1])
    code = main([str(bags / "iiwa14_sim_velctrl_rl2025hw02"), "--model", str(tmp_path / "iiwa14.urdf"),
                 "--out", str(tmp_path / "x.yaml")])
    assert code == 2 and "every effort on /joint_states is zero: the recording carries no torques" in capsys.readouterr().err


def test_find_holds_on_irregular_samples():
    """Still stretches at least min_duration long, irregular sample times, the settling part not averaged."""
    from lagrange_dynamics.identification.holds import find_holds
    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.002, 0.008, 2000))  # 2–8 ms steps, ~10 s
    q = np.zeros((times.size, 2))
    q[:, 0] = np.interp(times, [0, 2, 3, 3.3, 4, 6, 7], [0, 0, 1, 1, 2, 2, 3])  # still: 0–2 s, 3–3.3 s, 4–6 s, 7 s–
    effort = np.column_stack([times, -times])
    holds = find_holds(times, q, effort, still_speed=1e-3, min_duration=0.5, settle=0.2)
    assert holds.count == 3  # the 0.3 s stretch is too short
    np.testing.assert_allclose(holds.q[:, 0], [0.0, 2.0, 3.0])
    assert (holds.spans[:, 0] >= np.array([0.2, 4.2, 7.2]) - 0.01).all() and (holds.spans[:, 0] < [0.25, 4.25, 7.25]).all()
    np.testing.assert_allclose(holds.effort[:, 0], holds.spans.mean(axis=1), atol=0.02)  # mean over the averaged span
    assert find_holds(times[:2], q[:2], effort[:2]).count == 0
