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
from lagrange_dynamics.model import arm_from_dict, read_device_file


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
