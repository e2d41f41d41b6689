"""The joint-torque regressor (issue 19 point 1): P = Y π on random chains, with a second set of
dynamic parameters on the same geometry, against Pinocchio's computeJointTorqueRegressor, and the
gravity regressor as its q̇ = q̈ = 0 case."""

import numpy as np
import pinocchio as pin
import pytest
from reference import pinocchio_model, random_arm, random_gravity, random_inertia

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.dynamics.chain import Chain
from lagrange_dynamics.dynamics.regressor import (inertial_parameters, parameter_names, parameters, regressor,
                                                  with_inertial_parameters)
from lagrange_dynamics.identification.gravity import first_moments, gravity_regressor


def other_parameters(rng, spec) -> np.ndarray:
    """A physical π of other masses, COMs and inertias for the same geometry, (n, 10)."""
    rows = []
    for _ in spec.links:
        m, c = rng.uniform(0.2, 6.0), rng.uniform(-0.2, 0.2, 3)
        xx, yy, zz, xy, xz, yz = random_inertia(rng, full=True)
        about_com = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        about_joint = about_com + m * (float(c @ c) * np.eye(3) - np.outer(c, c))
        rows.append([m, *(m * c), *(about_joint[a, b] for a, b in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)))])
    return np.array(rows)


@pytest.mark.parametrize("seed", range(6))
def test_torque_is_linear_in_the_parameters_for_two_parameter_sets_on_one_geometry(seed):
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(2, 8))
    chain = Chain.from_dict(random_arm(rng, n), random_gravity(rng))
    q, qd, qdd = rng.uniform(-1.5, 1.5, (3, 40, n))
    y = chain.regressor(q, qd, qdd)
    assert y.shape == (40, n, 12 * n) and len(parameter_names(chain.spec)) == 12 * n
    p = chain.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(y @ parameters(chain.spec), p, rtol=0, atol=1e-9 * max(1.0, np.abs(p).max()))
    other = Chain(with_inertial_parameters(chain.spec, other_parameters(rng, chain.spec)))
    p2 = other.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(y @ parameters(other.spec), p2, rtol=0, atol=1e-9 * max(1.0, np.abs(p2).max()))
    np.testing.assert_allclose(chain.regressor(q[3], qd[3], qdd[3]), y[3], rtol=0, atol=1e-9)  # one state, batched


@pytest.mark.parametrize("seed", range(4))
def test_inertial_columns_equal_pinocchios_joint_torque_regressor(seed):
    rng = np.random.default_rng(200 + seed)
    n = int(rng.integers(2, 8))
    arm, gravity = random_arm(rng, n), random_gravity(rng)
    chain = Chain.from_dict(arm, gravity)
    model = pinocchio_model(arm, gravity)
    data = model.createData()
    np.testing.assert_allclose(np.concatenate([model.inertias[j].toDynamicParameters() for j in range(1, n + 1)]),
                               inertial_parameters(chain.spec).ravel(), rtol=0, atol=1e-12)  # the same π
    for q, qd, qdd in rng.uniform(-1.5, 1.5, (5, 3, n)):
        reference = pin.computeJointTorqueRegressor(model, data, q, qd, qdd)
        np.testing.assert_allclose(chain.regressor(q, qd, qdd)[:, :10 * n], reference, rtol=0,
                                   atol=1e-9 * max(1.0, np.abs(reference).max()))


def test_the_mapping_back_round_trips_and_refuses_a_non_positive_mass():
    chain = load_device(default_model_path()).arms["left"]
    pi = inertial_parameters(chain.spec)
    back = with_inertial_parameters(chain.spec, pi)
    for a, b in zip(chain.spec.links, back.links):
        np.testing.assert_allclose(np.asarray(b.inertia, float), np.asarray(a.inertia, float), rtol=0, atol=1e-15)
        np.testing.assert_allclose([b.mass, *b.r_a, *b.r_e], [a.mass, *a.r_a, *a.r_e], rtol=0, atol=1e-15)
    pi[2, 0] = -0.1
    with pytest.raises(Exception, match=r"link 'left_joint_3': mass -0.1 kg is not positive"):
        with_inertial_parameters(chain.spec, pi)


def test_the_gravity_regressor_is_the_case_at_rest():
    chain = load_device(default_model_path()).arms["right"]
    q = np.random.default_rng(3).uniform(-1.0, 1.0, (20, 6))
    zeros = np.zeros_like(q)
    full = regressor(chain.spec, q, zeros, zeros)
    first = [10 * i + k for i in range(6) for k in range(4)]
    np.testing.assert_allclose(gravity_regressor(chain.spec, q), full[..., first], rtol=0, atol=0)
    np.testing.assert_allclose(gravity_regressor(chain.spec, q) @ first_moments(chain.spec).ravel(),
                               chain.gravity_forces(q), rtol=0, atol=1e-10)
    others = [c for c in range(60) if c not in first]
    assert not np.any(full[..., others])  # inertias and friction do not enter G


@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_regressor_equals_the_python_one(seed):
    """Issue 20: the kernel's one-pass regressor against the Python path's P(π + e_k) − P(π), on random
    chains with prismatic joints, full inertias and arbitrary axes, and on the device's arm."""
    from lagrange_dynamics.dynamics.compiled import compiled_backend
    from lagrange_dynamics.dynamics.regressor import _compiled_chain, stepped_regressor
    if compiled_backend() is None:
        pytest.skip("the compiled kernel is not built here")
    rng = np.random.default_rng(300 + seed)
    n = int(rng.integers(1, 9))
    spec = (load_device(default_model_path()).arms["left"].spec if seed == 0
            else Chain.from_dict(random_arm(rng, n), random_gravity(rng)).spec)
    n = len(spec.links)
    assert _compiled_chain(spec) is not None
    q, qd, qdd = rng.uniform(-1.5, 1.5, (3, 30, n))
    qd[0, 0] = 0.0  # sign(0) = 0 in the Coulomb column
    compiled, python = regressor(spec, q, qd, qdd), stepped_regressor(spec, q, qd, qdd)
    scale = max(1.0, np.abs(python).max())
    np.testing.assert_allclose(compiled, python, rtol=0, atol=1e-9 * scale)
    columns = [3, 10 * n - 1, 12 * n - 1, 0]
    np.testing.assert_allclose(regressor(spec, q[4], qd[4], qdd[4], columns=columns),
                               stepped_regressor(spec, q[4], qd[4], qdd[4], columns=columns), rtol=0, atol=1e-9 * scale)
