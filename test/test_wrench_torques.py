"""The cycle's force feedback J(q)ᵀ w on Python floats equals the Jacobian's (numpy, itself proven
against Pinocchio in test_kinematics.py), on random chains (every joint and axis kind, a random
tool), the shipped device and URDF arm, in every frame; generated states and wrenches too."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from reference import random_arm, random_gravity

from lagrange_dynamics import Chain, default_model_path, load_device
from lagrange_dynamics.feedforward.compensation import force_feedback

FRAMES = ("world", "base", "tool")


def _random_chain(seed: int) -> Chain:
    rng = np.random.default_rng(3000 + seed)
    arm = random_arm(rng, int(rng.integers(1, 8)))
    arm["tool"] = {"xyz": rng.uniform(-0.2, 0.2, 3).tolist(), "rpy": rng.uniform(-math.pi, math.pi, 3).tolist()}
    return Chain.from_dict(arm, random_gravity(rng))


@pytest.mark.parametrize("seed", range(20))
def test_floats_equal_the_jacobians_on_random_chains(seed):
    chain = _random_chain(seed)
    rng = np.random.default_rng(seed)
    for _ in range(10):
        q, w = rng.uniform(-2.0, 2.0, chain.n), rng.normal(size=6) * 10.0
        for frame in FRAMES:
            expected = chain.jacobian(q, frame).T @ w
            got = chain.wrench_torques_list(q.tolist(), w.tolist(), frame, 0.5)
            np.testing.assert_allclose(got, 0.5 * expected, rtol=0, atol=1e-12 * (1 + np.abs(expected).max()))


def _device_chains():
    from pathlib import Path

    chains = list(load_device(default_model_path()).arms.values())
    urdf = Path(__file__).resolve().parent.parent / "config" / "left_arm.urdf"
    chains += list(load_device(urdf).arms.values())  # a URDF arm: its tool and base frames from the file
    return chains


@settings(max_examples=25, deadline=None)
@given(data=st.data(), frame=st.sampled_from(FRAMES))
def test_floats_equal_the_jacobians_on_the_shipped_arms(data, frame):
    for chain in _device_chains():
        q = data.draw(st.lists(st.floats(-3.0, 3.0), min_size=chain.n, max_size=chain.n))
        w = data.draw(st.lists(st.floats(-1e3, 1e3), min_size=6, max_size=6))
        expected = chain.jacobian(np.asarray(q), frame).T @ np.asarray(w)
        got = chain.wrench_torques_list(q, w, frame)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-9 * (1 + np.abs(expected).max()))


def test_one_state_and_a_batch_give_the_same_force_feedback():
    """compensation.force_feedback: one state (the node's cycle) and a batch (replay) agree."""
    chain = _device_chains()[0]
    rng = np.random.default_rng(7)
    qs, w = rng.uniform(-1.0, 1.0, (25, chain.n)), rng.normal(size=6)
    for frame in ("base", "tool"):
        batch = force_feedback(chain, qs, w, frame, 2.0)
        singles = np.stack([force_feedback(chain, q, w, frame, 2.0) for q in qs])
        np.testing.assert_allclose(singles, batch, rtol=0, atol=1e-12)


def test_a_bad_frame_or_wrench_is_named():
    chain = _device_chains()[0]
    with pytest.raises(ValueError, match="frame: 'flange'"):
        chain.wrench_torques(np.zeros(chain.n), np.zeros(6), "flange")
    with pytest.raises(ValueError, match=r"wrench: expected shape \(6,\)"):
        chain.wrench_torques(np.zeros(chain.n), np.zeros(5), "tool")
