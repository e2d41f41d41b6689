"""The compiled backend (issue 20): equal to the generated Python (the reference backend) to 1e-12 on
random general chains (full inertias, arbitrary axes, prismatic joints, friction), the default
device and real URDF arms; and, with the extension not built or ``LAGRANGE_DYNAMICS_BACKEND=python``,
one notice (where it was not asked for) and the Python path."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from reference import random_arm, random_gravity, random_state

from lagrange_dynamics import Chain, default_model_path, load_device
from lagrange_dynamics.dynamics import lagrange
from lagrange_dynamics.dynamics.compiled import CompiledDynamics, compiled_backend

DATA = Path(__file__).resolve().parent / "data"
KERNELS = compiled_backend()
needs_kernel = pytest.mark.skipif(KERNELS is None, reason="the compiled kernel is not built (no C compiler?): "
                                                           "the Python path only")


def _both(chain: Chain):
    """The compiled backend and the Python reference of one chain."""
    return CompiledDynamics(chain.params, KERNELS), chain.generated


def _scale(*arrays) -> float:
    return max(1.0, *(float(np.abs(a).max()) for a in arrays))


def _agree(chain: Chain, rng: np.random.Generator, count: int = 200) -> None:
    fast, reference = _both(chain)
    q, qd, qdd = random_state(rng, chain.n, count)
    expected = reference.inverse_dynamics_batch(q, qd, qdd)
    got = fast.inverse_dynamics_batch(q, qd, qdd)
    tol = 1e-12 * _scale(expected)
    np.testing.assert_allclose(got, expected, rtol=0, atol=tol)
    np.testing.assert_allclose(fast.gravity_batch(q), reference.gravity_batch(q), rtol=0, atol=tol)
    for k in range(5):  # one state: the lists the node's cycle passes
        one = fast.inverse_dynamics_list(q[k].tolist(), qd[k].tolist(), qdd[k].tolist())
        assert isinstance(one, list) and isinstance(one[0], float)
        np.testing.assert_allclose(one, expected[k], rtol=0, atol=tol)
        np.testing.assert_allclose(fast.gravity_list(q[k].tolist()), reference.gravity_list(q[k].tolist()),
                                   rtol=0, atol=tol)
        mass = np.array(reference.mass_matrix_list(q[k].tolist()))
        np.testing.assert_allclose(fast.mass_matrix_list(q[k].tolist()), mass, rtol=0, atol=1e-12 * _scale(mass))
    mass = lagrange.mass_matrix(chain.params, lagrange.jacobians(chain.params, q))  # the seed's A/B/C
    np.testing.assert_allclose(fast.mass_matrix_batch(q), mass, rtol=0, atol=1e-12 * _scale(mass))
    effort = rng.uniform(-20, 20, q.shape)
    bias = reference.inverse_dynamics_batch(q, qd, np.zeros_like(q))
    expected_qdd = lagrange.forward_dynamics(mass, bias, effort)
    got_qdd = fast.forward_dynamics_batch(q, qd, effort)
    # q̈ = M⁻¹ (P − U): conditioned by M; compared through M, where 1e-12 of P holds
    np.testing.assert_allclose(np.einsum("nij,nj->ni", mass, got_qdd - expected_qdd), 0.0, rtol=0,
                               atol=1e-12 * _scale(effort, bias))


@needs_kernel
@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("n", [1, 6, 7])
def test_compiled_equals_the_generated_python_on_random_general_chains(seed, n):
    rng = np.random.default_rng(100 * n + seed)
    _agree(Chain.from_dict(random_arm(rng, n), random_gravity(rng)), rng)


@needs_kernel
def test_compiled_equals_the_generated_python_on_the_device_and_a_real_urdf_arm():
    rng = np.random.default_rng(1)
    for chain in load_device(default_model_path()).arms.values():
        _agree(chain, rng)
    _agree(Chain.from_urdf(DATA / "ur5e.urdf", "base_link", "tool0"), rng)


@needs_kernel
def test_chains_use_the_compiled_backend_and_say_so():
    chain = load_device(default_model_path()).arms["left"]
    assert chain.backend == "compiled" and isinstance(chain.dynamics, CompiledDynamics)
    q = np.full(6, 0.3)
    np.testing.assert_allclose(chain.inverse_dynamics(q, q, q), chain.generated.inverse_dynamics_list(
        q.tolist(), q.tolist(), q.tolist()), rtol=0, atol=1e-12 * 100)


@pytest.mark.parametrize("how", ["variable", "missing"])
def test_without_the_compiled_backend_one_notice_and_the_same_torques(how, tmp_path):
    """A process where the extension cannot be imported (as where it was not built), or the
    variable set: one line on stderr (not when asked for), the Python backend, the same P."""
    env = dict(os.environ)
    hide = ""
    if how == "variable":
        env["LAGRANGE_DYNAMICS_BACKEND"] = "python"
    else:
        hide = "import sys\nsys.modules['lagrange_dynamics.dynamics._rnea'] = None  # import fails: not built\n"
    script = (hide + "import numpy as np\nfrom lagrange_dynamics import load_device, default_model_path\n"
              "d = load_device(default_model_path()); d2 = load_device(default_model_path())\n"
              "print(d.arms['left'].backend, *d.inverse_dynamics(np.full(12, 0.3), np.full(12, 0.2), np.full(12, 0.1)))\n")
    run = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    words = run.stdout.split()
    assert words[0] == "python"
    reference = load_device(default_model_path()).inverse_dynamics(np.full(12, 0.3), np.full(12, 0.2), np.full(12, 0.1))
    np.testing.assert_allclose(np.array(words[1:], float), reference, rtol=0, atol=1e-12 * 100)
    if how == "missing":
        notices = [line for line in run.stderr.splitlines() if line.startswith("lagrange_dynamics:")]
        assert notices == [notices[0]] and "kernel is not built" in notices[0] and "same results" in notices[0]
    else:
        assert "lagrange_dynamics:" not in run.stderr  # asked for: nothing to warn about


@needs_kernel
def test_a_device_of_unequal_arms_through_the_compiled_device_kernels():
    """Device.inverse_dynamics / gravity_forces of one state run every arm in one compiled call:
    arms of 3 and 7 joints, each against its own Python recursion; bad input is still named."""
    from lagrange_dynamics import StateError
    from lagrange_dynamics.dynamics.device import Device
    from lagrange_dynamics.model import device_from_dict
    rng = np.random.default_rng(11)
    data = {"name": "two", "gravity": random_gravity(rng),
            "arms": [random_arm(rng, 3, name="a"), random_arm(rng, 7, name="b")]}
    device = Device(device_from_dict(data))
    assert device._packed is not None  # the compiled device path is the one under test
    for _ in range(20):
        q, qd, qdd = random_state(rng, 10)
        expected = np.concatenate([chain.generated.inverse_dynamics_list(q[s].tolist(), qd[s].tolist(), qdd[s].tolist())
                                   for s, chain in zip(device.slices.values(), device.arms.values())])
        np.testing.assert_allclose(device.inverse_dynamics(q, qd, qdd), expected, rtol=0, atol=1e-12 * _scale(expected))
        gravity = np.concatenate([chain.generated.gravity_list(q[s].tolist())
                                  for s, chain in zip(device.slices.values(), device.arms.values())])
        np.testing.assert_allclose(device.gravity_forces(q), gravity, rtol=0, atol=1e-12 * _scale(gravity))
        effort = rng.uniform(-20, 20, 10)
        expected_qdd = np.concatenate([Chain(chain.spec, backend="python").forward_dynamics(q[s], qd[s], effort[s])
                                       for s, chain in zip(device.slices.values(), device.arms.values())])
        got = device.forward_dynamics(q, qd, effort)
        mass = [chain.mass_matrix(q[s]) for s, chain in zip(device.slices.values(), device.arms.values())]
        for m, s in zip(mass, device.slices.values()):  # compared through M, as above
            np.testing.assert_allclose(m @ (got[s] - expected_qdd[s]), 0.0, rtol=0, atol=1e-12 * _scale(effort))
    q[4] = np.nan
    with pytest.raises(StateError, match="q"):
        device.inverse_dynamics(q, qd, qdd)
    with pytest.raises(StateError):
        device.gravity_forces(q[:9])
    np.testing.assert_allclose(device.inverse_dynamics(np.nan_to_num(q).tolist(),
                                                       qd.tolist(), qdd.tolist()),
                               device.inverse_dynamics(np.nan_to_num(q), qd, qdd), rtol=0, atol=0)  # lists too


@needs_kernel
def test_the_kernel_takes_only_the_shapes_of_the_api():
    """The kernel reads flat buffers: every shape is checked (a (2, 3) for 6 joints is refused, a
    (1, n) trajectory stays one), so the fast path never answers a question the API did not ask."""
    from lagrange_dynamics import StateError
    chain = load_device(default_model_path()).arms["left"]
    q = np.full(6, 0.2)
    for method, args in ((chain.inverse_dynamics, (q, q, q)), (chain.forward_dynamics, (q, q, q)),
                         (chain.gravity_forces, (q,))):
        assert method(*args).shape == (6,)
        assert method(*(a[None] for a in args)).shape == (1, 6)
        with pytest.raises(StateError, match="expected shape"):
            method(*(a.reshape(2, 3) for a in args))
    out = np.empty(6)
    assert KERNELS.inverse_dynamics(q, q, q[:5].copy(), chain.dynamics.packed, out) == 1  # nothing written
    assert KERNELS.inverse_dynamics(q[None], q[None], q[None], chain.dynamics.packed, out) == 1  # out's shape
    with pytest.raises(TypeError, match="float64"):
        KERNELS.inverse_dynamics(q.astype(np.float32), q, q, chain.dynamics.packed, out)
    with pytest.raises(TypeError, match="C-contiguous"):
        KERNELS.inverse_dynamics(np.full(12, 0.2)[::2], q, q, chain.dynamics.packed, out)
