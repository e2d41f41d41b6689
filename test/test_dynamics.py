"""The dynamics library against independent references: Pinocchio, a world-frame Newton–Euler,
finite differences and energy identities (design.md §1)."""

import numpy as np
import pytest
from reference import (assert_close, link_kinetic_energy, newton_euler, pinocchio_dynamics,
                       pinocchio_model, random_arm, random_gravity, random_state)

from lagrange_dynamics import Chain, StateError

N_CHAINS = 120


def _random_chain(seed: int, friction: bool = True):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    arm = random_arm(rng, n, friction=friction)
    gravity = random_gravity(rng)
    return rng, arm, gravity, Chain.from_dict(arm, gravity)


def test_random_chains_cover_every_joint_and_axis_kind():
    kinds = set()
    for seed in range(N_CHAINS):
        _, arm, _, _ = _random_chain(seed)
        for link in arm["links"]:
            axis = link["axis"] if isinstance(link["axis"], str) else "vector"
            kinds.add((link["type"], axis if axis == "vector" else axis.startswith("-")))
            kinds.add(len(arm["links"]))
    assert {("revolute", False), ("revolute", True), ("revolute", "vector"),
            ("prismatic", False), ("prismatic", True), ("prismatic", "vector")} <= kinds
    assert set(range(1, 9)) <= kinds


@pytest.mark.parametrize("seed", range(N_CHAINS))
def test_mass_matrix_bias_and_inverse_dynamics_match_pinocchio(seed):
    rng, arm, gravity, chain = _random_chain(seed)
    model = pinocchio_model(arm, gravity)
    for _ in range(3):
        q, qd, qdd = random_state(rng, chain.n)
        mass, bias, effort = pinocchio_dynamics(model, arm, q, qd, qdd)
        assert_close(chain.mass_matrix(q), mass, what="M")
        assert_close(chain.bias_forces(q, qd), bias, what="U")
        assert_close(chain.inverse_dynamics(q, qd, qdd), effort, what="P (generated recursion)")
        assert_close(chain.mass_matrix(q) @ qdd + chain.bias_forces(q, qd), effort, what="P = M q̈ + U")


@pytest.mark.parametrize("seed", range(N_CHAINS))
def test_inverse_dynamics_matches_independent_newton_euler(seed):
    rng, arm, gravity, chain = _random_chain(seed)
    q, qd, qdd = random_state(rng, chain.n)
    expected, _ = newton_euler(arm, gravity, q, qd, qdd)
    assert_close(chain.inverse_dynamics(q, qd, qdd), expected, what="P vs Newton–Euler")
    assert_close(chain.mass_matrix(q) @ qdd + chain.bias_forces(q, qd), expected, what="M q̈ + U vs Newton–Euler")


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 4))
def test_mass_matrix_is_symmetric_positive_definite(seed):
    rng, _, _, chain = _random_chain(seed)
    q, _, _ = random_state(rng, chain.n, count=20)
    mass = chain.mass_matrix(q)
    np.testing.assert_array_equal(mass, mass.transpose(0, 2, 1))
    assert (np.linalg.eigvalsh(mass) > 0).all()


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 4))
def test_mass_matrix_derivatives_match_finite_difference(seed):
    rng, _, _, chain = _random_chain(seed)
    q, _, _ = random_state(rng, chain.n)
    step = 1e-6
    numeric = np.stack([(chain.mass_matrix(q + step * e) - chain.mass_matrix(q - step * e)) / (2 * step)
                        for e in np.eye(chain.n)], axis=-1)
    assert_close(chain.mass_matrix_derivatives(q), numeric, rel=1e-7, what="∂M/∂q")


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 4))
def test_coriolis_is_skew_against_mass_matrix_rate(seed):
    """q̇ᵀ (Ṁ − 2 C) q̇ = 0 with Ṁ from finite differences of M along q̇ and C q̇ = U(q, q̇) − U(q, 0)."""
    rng, _, _, chain = _random_chain(seed, friction=False)
    q, qd, _ = random_state(rng, chain.n)
    step = 1e-6
    mass_rate = (chain.mass_matrix(q + step * qd) - chain.mass_matrix(q - step * qd)) / (2 * step)
    coriolis_qd = chain.bias_forces(q, qd) - chain.gravity_forces(q)
    power = qd @ mass_rate @ qd
    assert abs(power - 2 * qd @ coriolis_qd) <= 1e-6 * max(1.0, abs(power))


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 4))
def test_kinetic_energy_equals_sum_of_link_energies(seed):
    rng, arm, _, chain = _random_chain(seed)
    q, qd, _ = random_state(rng, chain.n)
    from_mass = 0.5 * qd @ chain.mass_matrix(q) @ qd
    assert_close(from_mass, link_kinetic_energy(arm, q, qd), what="½ q̇ᵀ M q̇ vs Σ link energies")
    assert_close(chain.kinetic_energy(q, qd), from_mass)


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 4))
def test_forward_dynamics_inverts_inverse_dynamics(seed):
    rng, _, _, chain = _random_chain(seed)
    q, qd, qdd = random_state(rng, chain.n, count=10)
    effort = chain.inverse_dynamics(q, qd, qdd)
    np.testing.assert_allclose(chain.forward_dynamics(q, qd, effort), qdd, rtol=1e-8, atol=1e-8)


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 4))
def test_single_and_batched_calls_agree(seed):
    rng, _, _, chain = _random_chain(seed)
    q, qd, qdd = random_state(rng, chain.n, count=7)
    batched = {
        "M": chain.mass_matrix(q), "U": chain.bias_forces(q, qd), "G": chain.gravity_forces(q),
        "P": chain.inverse_dynamics(q, qd, qdd), "F": chain.forward_dynamics(q, qd, qdd),
    }
    for k in range(len(q)):
        single = {
            "M": chain.mass_matrix(q[k]), "U": chain.bias_forces(q[k], qd[k]), "G": chain.gravity_forces(q[k]),
            "P": chain.inverse_dynamics(q[k], qd[k], qdd[k]), "F": chain.forward_dynamics(q[k], qd[k], qdd[k]),
        }
        for key, value in single.items():
            assert value.shape == batched[key].shape[1:], key
            assert_close(value, batched[key][k], rel=1e-12, what=key)


def test_batched_inverse_dynamics_over_chunk_boundaries():
    rng, _, _, chain = _random_chain(3)
    q, qd, qdd = random_state(rng, chain.n, count=20000)  # > one block of the generated recursion
    expected = chain.mass_matrix(q) @ qdd[..., None]
    expected = expected[..., 0] + chain.bias_forces(q, qd)
    assert_close(chain.inverse_dynamics(q, qd, qdd), expected)


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 6))
def test_gravity_torque_holds_arm_still(seed):
    rng, _, _, chain = _random_chain(seed)
    q, _, _ = random_state(rng, chain.n)
    zero = np.zeros(chain.n)
    np.testing.assert_allclose(chain.forward_dynamics(q, zero, chain.gravity_forces(q)), zero, atol=1e-9)
    assert_close(chain.gravity_forces(q), chain.bias_forces(q, zero))


def test_friction_adds_viscous_and_coulomb_terms_to_U():
    arm = {"name": "a", "links": [{"joint": "j", "type": "revolute", "axis": "z", "mass": 1.0,
                                   "inertia": [0.1, 0.1, 0.1], "friction": {"viscous": 0.5, "coulomb": 0.2}}]}
    chain = Chain.from_dict(arm, [0.0, 0.0, -9.81])
    # axis ∥ gravity and COM on the axis: the only non-inertial torque is friction
    np.testing.assert_allclose(chain.bias_forces([0.3], [2.0]), [0.5 * 2.0 + 0.2])
    np.testing.assert_allclose(chain.inverse_dynamics([0.3], [-2.0], [1.0]), [0.1 - 1.0 - 0.2])


@pytest.mark.parametrize("backend", ["compiled", "python"])
def test_a_smooth_coulomb_is_tanh_of_the_velocity_over_its_width_in_every_form(backend, monkeypatch):
    """Issue 29 point 3: friction.coulomb_velocity v > 0 makes the Coulomb term coulomb · tanh(q̇ / v)
    (real drives turn over smoothly through zero velocity); 0 keeps sign(q̇). The C kernel, the
    generated code, the Lagrangian form and the regressor agree, near zero velocity too."""
    from lagrange_dynamics.dynamics.compiled import BACKEND_VARIABLE
    from lagrange_dynamics.dynamics.regressor import parameters, regressor
    monkeypatch.setenv(BACKEND_VARIABLE, backend)
    arm = {"name": "a", "links": [{"joint": "j", "type": "revolute", "axis": "z", "mass": 1.0,
                                   "inertia": [0.1, 0.1, 0.1],
                                   "friction": {"viscous": 0.5, "coulomb": 0.2, "coulomb_velocity": 0.05}}]}
    chain = Chain.from_dict(arm, [0.0, 0.0, -9.81])
    for rate in (2.0, 0.05, 0.01, 0.0, -0.03):
        expected = 0.5 * rate + 0.2 * np.tanh(rate / 0.05)
        np.testing.assert_allclose(chain.bias_forces([0.3], [rate]), [expected], rtol=0, atol=1e-14)
        np.testing.assert_allclose(chain.inverse_dynamics([0.3], [rate], [1.0]), [0.1 + expected], rtol=0, atol=1e-14)
        lagrangian = chain.mass_matrix([0.3]) @ [1.0] + chain.bias_forces([0.3], [rate])  # P = M q̈ + U, eqs. (3), (5)
        np.testing.assert_allclose(lagrangian, [0.1 + expected], rtol=0, atol=1e-14)
        np.testing.assert_allclose(regressor(chain.spec, [0.3], [rate], [1.0]) @ parameters(chain.spec),
                                   [0.1 + expected], rtol=0, atol=1e-14)
    np.testing.assert_allclose(chain.inverse_dynamics([[0.3]] * 3, [[0.01], [0.0], [-0.01]], [[0.0]] * 3)[:, 0],
                               0.5 * np.array([0.01, 0.0, -0.01]) + 0.2 * np.tanh(np.array([0.2, 0.0, -0.2])),
                               rtol=0, atol=1e-14)


@pytest.mark.parametrize("bad, message", [
    (np.zeros(5), r"q: expected shape \(6,\) or \(N, 6\)"),
    (np.zeros((2, 3)), r"q: expected shape"),
    (np.array([0, 0, np.nan, 0, 0, 0.0]), r"q: non-finite"),
    ("abc", r"q: expected numbers"),
])
def test_bad_states_raise_state_error_naming_the_argument(bad, message):
    _, _, _, chain = _random_chain(0)
    chain = Chain.from_dict(random_arm(np.random.default_rng(1), 6), [0, 0, -9.81])
    with pytest.raises(StateError, match=message):
        chain.inverse_dynamics(bad, np.zeros(6), np.zeros(6))
    with pytest.raises(StateError, match=message):
        chain.mass_matrix(bad)


def test_mismatched_sample_counts_are_refused():
    chain = Chain.from_dict(random_arm(np.random.default_rng(1), 3), [0, 0, -9.81])
    with pytest.raises(StateError, match="different numbers of samples"):
        chain.inverse_dynamics(np.zeros((4, 3)), np.zeros((5, 3)), np.zeros((4, 3)))


def test_empty_trajectory_gives_empty_results():
    _, _, _, chain = _random_chain(2)
    empty = np.zeros((0, chain.n))
    assert chain.inverse_dynamics(empty, empty, empty).shape == (0, chain.n)
    assert chain.gravity_forces(empty).shape == (0, chain.n)
    assert chain.mass_matrix(empty).shape == (0, chain.n, chain.n)
    assert chain.bias_forces(empty, empty).shape == (0, chain.n)


@pytest.mark.parametrize("seed", range(0, N_CHAINS, 5))
def test_generated_mass_matrix_equals_the_seed_construction(seed):
    rng, _, _, chain = _random_chain(seed)
    q, qd, effort = random_state(rng, chain.n)
    assert_close(np.array(chain.generated.mass_matrix_list(q.tolist())), chain.mass_matrix(q))
    # single-state forward dynamics (generated M) equals the batched one (A/B/C M)
    assert_close(chain.forward_dynamics(q, qd, effort), chain.forward_dynamics(q[None], qd[None], effort[None])[0],
                 rel=1e-9)


def test_a_kernel_built_from_an_older_source_is_never_used(monkeypatch, capsys):
    """Review of issue 29: the kernel's layout grew (the Coulomb width: 58 → 59 numbers per joint); an
    extension left from an older build read the new entries as gravity (zero gravity, NaN forward
    dynamics) without a word. It is refused, said once, and the generated Python takes over."""
    from lagrange_dynamics.dynamics import _rnea, compiled
    monkeypatch.setattr(compiled, "_KERNELS", None)
    monkeypatch.setattr(compiled, "_NOTICE", [])
    monkeypatch.setattr(_rnea, "PER_JOINT", compiled.PER_JOINT - 1)
    assert compiled.compiled_backend() is None
    assert "built from an older source" in compiled.backend_notice() and "older source" in capsys.readouterr().err


@pytest.mark.parametrize("width", [1e-310, 5e-324, 1e300])
def test_extreme_coulomb_widths_give_the_same_torque_on_both_backends(width, monkeypatch):
    """Review of issue 29: a subnormal width made the generated code's 1/v an 'inf' it could not name
    (every friction cycle raised on the Python backend, the C kernel computed)."""
    from lagrange_dynamics.dynamics import compiled
    arm = {"name": "a", "links": [{"joint": "j", "type": "revolute", "axis": "z", "mass": 1.0,
                                   "inertia": [0.1, 0.1, 0.1],
                                   "friction": {"viscous": 0.5, "coulomb": 0.2, "coulomb_velocity": width}}]}
    out = {}
    for backend in ("compiled", "python"):
        monkeypatch.setenv(compiled.BACKEND_VARIABLE, backend)
        monkeypatch.setattr(compiled, "_KERNELS", None)
        monkeypatch.setattr(compiled, "_NOTICE", [])
        chain = Chain.from_dict(arm, [0.0, 0.0, -9.81])
        out[backend] = [chain.dynamics.inverse_dynamics_list([0.3], [rate], [1.0])[0] for rate in (0.01, 0.0, -1e-3)]
    np.testing.assert_allclose(out["python"], out["compiled"], rtol=0, atol=1e-14)
    assert np.isfinite(out["python"]).all()
