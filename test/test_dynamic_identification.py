"""Identification of the full dynamic parameters (issue 19 points 1, 3, 4 in part), on known
truth: the demo's plant (the model 10 % heavier, a 50 g payload) driven along a periodic motion,
its torques computed exactly; the model is identified from them and must recover the plant."""

import numpy as np
import pytest

from lagrange_dynamics import default_model_path
from lagrange_dynamics.demo.plant import perturbed_spec
from lagrange_dynamics.dynamics.chain import Chain
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.dynamics.regressor import parameters
from lagrange_dynamics.identification.base_parameters import base_parameters
from lagrange_dynamics.identification.dynamic import fit_dynamics, physically_consistent
from lagrange_dynamics.model_files import read_device_file

SPEC = read_device_file(default_model_path())
MODEL = Device(SPEC).arms["left"]
PLANT = Device(perturbed_spec(SPEC, 0.1, 0.05, (0.0, 0.0, 0.03))).arms["left"]


def fourier_motion(seed: int, seconds: float = 20.0, rate: float = 100.0, harmonics: int = 5, base_hz: float = 0.1):
    """q, q̇, q̈ (N, 6) of a finite Fourier series (the classical excitation), exact derivatives."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / rate)
    w = 2 * np.pi * base_hz * np.arange(1, harmonics + 1)
    a, b = rng.uniform(-0.3, 0.3, (2, harmonics, 6))
    size = np.where(MODEL.params.revolute > 0, 1.0, 0.2)
    s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
    q = (s @ (a / w[:, None]) - c @ (b / w[:, None])) * size
    qd = (c @ a + s @ b) * size
    qdd = (-s @ (a * w[:, None]) + c @ (b * w[:, None])) * size
    return q, qd, qdd


def test_exact_accelerations_recover_the_plants_base_parameters():
    q, qd, qdd = fourier_motion(0)
    fit = fit_dynamics(MODEL.spec, q, qd, qdd, PLANT.inverse_dynamics(q, qd, qdd))
    truth = fit.base.of(parameters(PLANT.spec))
    big = np.abs(truth) > 1e-6 * np.abs(truth).max()
    np.testing.assert_allclose(fit.beta_ls[big], truth[big], rtol=1e-6)
    np.testing.assert_allclose(fit.beta[big], truth[big], rtol=1e-6)  # the written model too
    assert physically_consistent(fit.pi, 6) == [] and fit.base.count < 72
    assert (fit.rms_before > 100 * fit.rms_after).all()
    q2, qd2, qdd2 = fourier_motion(1)  # a held-out motion
    truth_tau = PLANT.inverse_dynamics(q2, qd2, qdd2)
    identified = Chain(fit.spec).inverse_dynamics(q2, qd2, qdd2)
    rms = lambda e: np.sqrt((e ** 2).mean(axis=0))  # noqa: E731
    nominal_error = rms(MODEL.inverse_dynamics(q2, qd2, qdd2) - truth_tau)
    assert (rms(identified - truth_tau) <= 1e-6 * rms(truth_tau) + 1e-9).all()
    assert (nominal_error[:3] > 0.03 * rms(truth_tau)[:3]).all()  # the plant's mismatch, which the fit removed


def test_with_measurement_noise_the_errors_are_what_the_standard_errors_say():
    q, qd, qdd = fourier_motion(2, seconds=20.0)
    rng = np.random.default_rng(7)
    noise = np.array([0.05, 0.05, 0.1, 0.005, 0.005, 0.002])  # [N m | N] per joint
    tau = PLANT.inverse_dynamics(q, qd, qdd) + rng.normal(size=q.shape) * noise
    fit = fit_dynamics(MODEL.spec, q, qd, qdd, tau)
    truth = fit.base.of(parameters(PLANT.spec))
    z = (fit.beta_ls - truth) / fit.standard_error
    print(f"base parameters {fit.base.count}, condition {fit.condition:.0f}, |z| max {np.abs(z).max():.2f}, "
          f"RMS {np.sqrt((z ** 2).mean()):.2f}; sigma {np.round(fit.sigma, 4)}")
    assert 0.5 < np.sqrt((z ** 2).mean()) < 1.5 and np.abs(z).max() < 5.0
    np.testing.assert_allclose(fit.sigma, noise, rtol=0.1)  # the weights found the noise per joint


def test_base_parameters_are_named_and_span_the_torque():
    base = base_parameters(MODEL.spec)
    assert len(base.names) == base.count and base.names[0].startswith("left_joint_")
    assert any(" + " in name for name in base.names)  # combinations are written out
    q, qd, qdd = fourier_motion(3, seconds=2.0)
    y = MODEL.regressor(q, qd, qdd)
    np.testing.assert_allclose(base.regressor(y) @ base.of(parameters(MODEL.spec)),
                               MODEL.inverse_dynamics(q, qd, qdd), rtol=0, atol=1e-10)


def test_an_inconsistent_least_squares_solution_is_replaced_by_a_consistent_one():
    """Few, poor samples: the plain solution is not a rigid body; the written one is."""
    q, qd, qdd = fourier_motion(4, seconds=1.0, rate=20.0, harmonics=1)
    rng = np.random.default_rng(9)
    tau = PLANT.inverse_dynamics(q, qd, qdd) + rng.normal(size=q.shape) * 0.5
    fit = fit_dynamics(MODEL.spec, q, qd, qdd, tau)
    assert physically_consistent(fit.pi, 6) == []
    Chain(fit.spec)  # a model the library computes with
    assert fit.consistency == "constrained" and "log-Cholesky" in fit.notes[0], fit.notes
    # its budget ran out with the cost still creeping down (0.6 % over the last 60 evaluations; 3,000
    # took it 5 % lower): not converged, and the note gives the figure (issue 29 review: the flag was
    # false on every fit that used its budget, settled or not)
    assert not fit.converged and "the cost still falling 0.61 % over the last fifth" in fit.notes[-1], fit.notes


def test_motion_estimate_fills_lost_states_and_drops_repeated_ones():
    """Recordings lose states on the way and repeat some: the estimate is the same as from the
    whole, even stream (the zero-phase filter needs even steps)."""
    from lagrange_dynamics.identification.motion import estimate_motion
    t = np.arange(0.0, 20.0, 1.0 / 250.0)
    q, qd, qdd = fourier_motion(5, seconds=20.0, rate=250.0)
    tau = PLANT.inverse_dynamics(q, qd, qdd)
    whole = estimate_motion(t, q, qd, tau, cutoff_hz=5.0)
    keep = np.ones(t.size, bool)
    keep[1000:1012] = keep[3000:3005] = False  # 48 and 20 ms lost
    again = np.insert(np.arange(t.size)[keep], 200, 199)  # a state sent twice
    patchy = estimate_motion(t[again], q[again], qd[again], tau[again], cutoff_hz=5.0)
    assert patchy.t.size == whole.t.size
    scale = np.abs(whole.qdd).max(axis=0)
    assert (np.abs(patchy.qdd - whole.qdd).max(axis=0) < 1e-2 * scale).all()  # 0.1-0.6 % near the gaps
    assert (np.abs(whole.qdd - qdd[(t >= whole.t[0]) & (t <= whole.t[-1])]).max(axis=0) < 0.01 * scale).all()


def test_the_fit_in_blocks_is_the_weighted_least_squares_of_the_whole_stacked_system(monkeypatch):
    """The regressor is folded in CHUNK samples at a time (never held whole): the result equals
    plain weighted least squares over the full stacked matrix, computed here directly."""
    import lagrange_dynamics.identification.dynamic as dynamic
    q, qd, qdd = fourier_motion(3, seconds=10.0)
    noise = np.array([0.05, 0.05, 0.1, 0.005, 0.005, 0.002])
    tau = PLANT.inverse_dynamics(q, qd, qdd) + np.random.default_rng(5).normal(size=q.shape) * noise
    base = base_parameters(MODEL.spec)
    y = base.regressor(MODEL.regressor(q, qd, qdd))  # (N, 6, r), whole
    beta_ols = np.linalg.lstsq(y.reshape(-1, base.count), tau.reshape(-1), rcond=None)[0]
    sigma = np.sqrt(((tau - y @ beta_ols) ** 2).sum(axis=0) / (q.shape[0] - base.count / 6))
    weighted = (y / sigma[None, :, None]).reshape(-1, base.count)
    beta = np.linalg.lstsq(weighted, (tau / sigma).reshape(-1), rcond=None)[0]
    singular = np.linalg.svd(weighted, compute_uv=False)
    seen = []
    monkeypatch.setattr(dynamic, "CHUNK", 13)  # blocks smaller than r + 1 too
    fit = fit_dynamics(MODEL.spec, q, qd, qdd, tau, base=base, progress=seen.append)
    assert seen[-1] == q.shape[0] and len(seen) == -(-q.shape[0] // 13)
    np.testing.assert_allclose(fit.sigma, sigma, rtol=1e-9)
    np.testing.assert_allclose(fit.beta_ls, beta, rtol=1e-8, atol=1e-10 * np.abs(beta).max())
    assert abs(fit.condition / (singular[0] / singular[-1]) - 1) < 1e-9
    np.testing.assert_allclose(fit.rms_before, np.sqrt(((tau - y @ base.of(parameters(MODEL.spec))) ** 2).mean(axis=0)),
                               rtol=1e-9)


def test_the_consistent_fits_jacobian_is_the_derivative_of_its_parametrisation():
    """The analytic dπ/dx handed to least_squares against central differences."""
    from lagrange_dynamics.identification.dynamic import _unpack, _unpack_jacobian
    rng = np.random.default_rng(21)
    n = 3
    x = rng.normal(size=12 * n) * 0.5
    analytic = _unpack_jacobian(x, n)
    step = 1e-6
    numeric = np.column_stack([(_unpack(x + step * e, n) - _unpack(x - step * e, n)) / (2 * step)
                               for e in np.eye(x.size)])
    np.testing.assert_allclose(analytic, numeric, rtol=0, atol=1e-7 * max(1.0, np.abs(numeric).max()))


def test_a_pause_is_split_not_bridged_and_short_gaps_are_bridged():
    """Issue 29 point 4: a 0.5 s pause in the samples (the arm moved on meanwhile) bridged by
    interpolation invents motion and torque; split there, each piece is estimated on its own and
    agrees with the true q̈ as an even recording does. Gaps up to max_bridged_gap stay bridged."""
    from lagrange_dynamics.identification.motion import estimate_motion, estimate_motions, max_bridged_gap
    rate, cutoff = 250.0, 5.0
    t = np.arange(0.0, 20.0, 1.0 / rate)
    q, qd, qdd = fourier_motion(5, seconds=20.0, rate=rate)
    tau = PLANT.inverse_dynamics(q, qd, qdd)
    keep = np.ones(t.size, bool)
    keep[2000:2003] = False  # 16 ms between samples: bridged (the limit: 20 ms at 5 Hz)
    keep[3000:3125] = False  # a 0.5 s pause
    assert max_bridged_gap(rate, cutoff) == 0.1 / cutoff
    split = estimate_motions(t[keep], q[keep], qd[keep], tau[keep], cutoff_hz=cutoff, trim_s=1.0)
    assert len(split.pieces) == 2 and split.dropped == [] and len(split.gaps_s) == 1
    np.testing.assert_allclose(split.gaps_s[0], 126 / rate)
    assert "1 gap(s)" in split.describe() and "split into 2 pieces" in split.describe()
    scale = np.abs(qdd).max(axis=0)
    for piece in split.pieces:
        assert not ((piece.t > 12.0) & (piece.t < 12.5)).any()  # nothing inside the pause
        truth = qdd[np.isin(np.round(t * rate), np.round(piece.t * rate))]
        assert (np.abs(piece.qdd - truth).max(axis=0) < 0.01 * scale).all()
    bridged = estimate_motion(t[keep], q[keep], qd[keep], tau[keep], cutoff_hz=cutoff, trim_s=1.0)  # the old way
    inside = (bridged.t > 12.0) & (bridged.t < 12.5)
    assert inside.any()  # invented samples
    # (the truth there exists only because this test knows it: the recording did not)
    assert (np.abs(bridged.qdd[inside] - qdd[np.isin(np.round(t * rate), np.round(bridged.t[inside] * rate))])
            .max(axis=0) > 0.05 * scale).any()


def test_an_end_made_by_a_gap_loses_only_what_the_filter_needs_to_settle():
    """Issue 29 review: with ``trim_s`` at both ends of every piece, a 1 kHz log with a 15 ms gap
    every 2.5 s kept 20 % of its samples at 10 Hz. The recording's own ends keep ``trim_s`` (the
    motion starts and stops there); an end made by a gap loses SETTLE_PERIODS cut-off periods, and
    q̈ there is as good as inside (the truth known here)."""
    from lagrange_dynamics.identification.motion import SETTLE_PERIODS, estimate_motions
    rate, cutoff = 1000.0, 10.0
    t = np.arange(0.0, 20.0, 1.0 / rate)
    q, qd, qdd = fourier_motion(8, seconds=20.0, rate=rate)
    tau = PLANT.inverse_dynamics(q, qd, qdd)
    keep = np.ones(t.size, bool)
    for k in range(1, 8):
        keep[k * 2500:k * 2500 + 15] = False
    split = estimate_motions(t[keep], q[keep], qd[keep], tau[keep], cutoff_hz=cutoff, trim_s=1.0)
    kept = sum(piece.t.size for piece in split.pieces) / t.size
    print(f"kept {kept * 100:.1f} % of the samples in {len(split.pieces)} pieces")
    assert len(split.pieces) == 8 and split.dropped == [] and kept > 0.54  # (9 s of 20 trimmed; 16 s before)
    assert split.pieces[0].t[0] >= 1.0 and split.pieces[-1].t[-1] <= t[-1] - 1.0  # the recording's ends: trim_s
    assert split.pieces[1].t[0] - 2.515 == pytest.approx(SETTLE_PERIODS / cutoff, abs=2e-3)  # a gap's: settled
    scale = np.abs(qdd).max(axis=0)
    for piece in split.pieces:
        truth = qdd[np.isin(np.round(t * rate), np.round(piece.t * rate))]
        assert (np.abs(piece.qdd - truth).max(axis=0) < 0.005 * scale).all()


def test_pieces_too_short_after_trimming_are_dropped_and_said_and_nothing_left_is_refused():
    import pytest

    from lagrange_dynamics.errors import LagrangeError
    from lagrange_dynamics.identification.motion import estimate_motions
    rate = 250.0
    t = np.arange(0.0, 10.0, 1.0 / rate)
    q, qd, qdd = fourier_motion(6, seconds=10.0, rate=rate)
    tau = PLANT.inverse_dynamics(q, qd, qdd)
    keep = (t < 1.5) | (t > 2.0)  # 1.5 s, then 8 s: the first is too short for 1 s trims
    split = estimate_motions(t[keep], q[keep], qd[keep], tau[keep], cutoff_hz=5.0, trim_s=1.0)
    assert len(split.pieces) == 1 and split.dropped[0][0] == 0.0 and "1 too short" in split.describe()
    with pytest.raises(LagrangeError, match="none is long enough"):
        estimate_motions(t[keep], q[keep], qd[keep], tau[keep], cutoff_hz=5.0, trim_s=7.5)  # + 1 s at the gap
    with pytest.raises(LagrangeError, match="max gap"):
        estimate_motions(t, q, qd, tau, cutoff_hz=5.0, max_gap_s=float("nan"))


def test_the_held_out_tail_is_apart_from_the_fit_by_a_guard_on_each_side():
    from lagrange_dynamics.identification.motion import estimate_motions, split_tail
    rate = 250.0
    t = np.arange(0.0, 20.0, 1.0 / rate)
    q, qd, qdd = fourier_motion(7, seconds=20.0, rate=rate)
    tau = PLANT.inverse_dynamics(q, qd, qdd)
    pieces = estimate_motions(t, q, qd, tau, cutoff_hz=5.0, trim_s=1.0).pieces
    before, after = split_tail(pieces, 0.2)
    span = pieces[-1].t[-1] - pieces[0].t[0]
    at = pieces[-1].t[-1] - 0.2 * span
    assert before[-1].t[-1] < at - 0.2 and after[0].t[0] > at + 0.2  # guard: one cut-off period, 0.2 s
    assert sum(p.t.size for p in before) + sum(p.t.size for p in after) < pieces[0].t.size
    assert split_tail(pieces, 0.0) == (pieces, [])


def test_a_real_looking_recording_identifies_offsets_and_predicts_another_motion_within_two_percent():
    """Issue 29 points 3 and 7: a plant with a torque offset per joint (a sensor's), viscous and smooth
    Coulomb friction (coulomb · tanh(q̇ / 0.05)) and a 0.3 kg gripper the model lacks, recorded at
    1 kHz with noisy torques, 2 % of the samples dropped one by one and three bursts of 6 ms lost;
    through the same motion estimate as the tool (filtered, split at gaps). The Coulomb shape chosen
    per joint by held-out error (the last fifth), then fitted with offsets, the model predicts a
    different motion's torques within 2 % of their RMS on every joint, and the offsets come back
    within 3 standard errors."""
    from dataclasses import replace

    from lagrange_dynamics.identification.motion import estimate_motions
    rate = 1000.0
    spec = perturbed_spec(SPEC, 0.1, 0.3, (0.0, 0.0, 0.04)).arms[0]  # the gripper: 0.3 kg on the end link
    spec = replace(spec, links=tuple(replace(link, viscous_friction=0.05 + 0.02 * k, coulomb_friction=0.1 + 0.02 * k,
                                             coulomb_velocity=0.05) for k, link in enumerate(spec.links)))
    plant = Chain(spec)
    offsets = np.array([0.3, -0.2, 0.5, 0.05, -0.03, 0.02])
    noise = np.array([0.03, 0.03, 0.1, 0.003, 0.003, 0.002])
    t = np.arange(0.0, 20.0, 1.0 / rate)
    q, qd, qdd = fourier_motion(11, seconds=20.0, rate=rate)
    rng = np.random.default_rng(12)
    measured = plant.inverse_dynamics(q, qd, qdd) + offsets + rng.normal(size=q.shape) * noise
    keep = rng.random(t.size) > 0.02
    for start in (3000, 9000, 15000):
        keep[start:start + 6] = False
    split = estimate_motions(t[keep], q[keep], qd[keep], measured[keep], cutoff_hz=10.0, trim_s=0.5)
    assert len(split.pieces) == 1  # 7 ms gaps at 10 Hz: bridged (limit 10 ms)
    motion = split.pieces[0]
    from lagrange_dynamics.identification.friction_choice import choose_coulomb_velocities, with_coulomb_velocities
    from lagrange_dynamics.identification.motion import split_tail
    head, tail = split_tail([motion], 0.2)
    data = lambda pieces: (pieces[0].q, pieces[0].qd, pieces[0].qdd, pieces[0].tau)  # noqa: E731
    choice = choose_coulomb_velocities(MODEL.spec, [0.0, 0.02, 0.05, 0.2], data(head), data(tail),
                                       lambda s, *d: fit_dynamics(s, *d, offsets=True, correlated_samples=50.0))
    print("Coulomb width chosen per joint", choice.chosen, "held-out RMS per candidate", choice.held_out_rms.round(4))
    assert (choice.chosen == 0.05).sum() >= 4, choice.chosen
    fit = fit_dynamics(with_coulomb_velocities(MODEL.spec, choice.chosen), motion.q, motion.qd, motion.qdd, motion.tau,
                       offsets=True, correlated_samples=rate / (2 * 10.0))  # low-passed at 10 Hz: 50 per independent one
    z = (fit.offsets - offsets) / fit.offset_standard_error
    print("offsets", fit.offsets.round(4), "±", fit.offset_standard_error.round(4), "z", z.round(2))
    assert (np.abs(z) < 3).all(), z
    q2, qd2, qdd2 = fourier_motion(13, seconds=10.0, rate=rate)  # another motion, exact
    truth = plant.inverse_dynamics(q2, qd2, qdd2)
    error = np.sqrt(((Chain(fit.spec).inverse_dynamics(q2, qd2, qdd2) - truth) ** 2).mean(axis=0))
    relative = error / np.sqrt((truth ** 2).mean(axis=0))
    print("held-out relative RMS per joint", relative.round(4))
    assert (relative < 0.02).all(), relative
    without = fit_dynamics(with_coulomb_velocities(MODEL.spec, choice.chosen), motion.q, motion.qd, motion.qdd,
                           motion.tau)  # offsets taken as model
    worse = np.sqrt(((Chain(without.spec).inverse_dynamics(q2, qd2, qdd2) - truth) ** 2).mean(axis=0))
    assert worse.sum() > 2 * error.sum(), (worse, error)


def test_a_urdf_arm_with_a_hand_identifies_offsets_and_predicts_another_motion_within_two_percent():
    """Issue 29 point 7 on a URDF arm: the UR5e with a two-finger gripper (its fingers and a camera
    locked off the chain and merged into the bodies they hang from, as a real arm's URDF has them),
    its masses 10 % off, 0.3 kg more in the hand, viscous friction, a torque offset per joint, noisy
    torques (0.5 % of each joint's RMS) at 1 kHz with 2 % of the samples dropped and bursts of
    6 ms lost. Fitted with offsets through the tool's motion estimate, the model predicts a
    different motion within 2 % on every joint and the offsets come back within 3 standard errors."""
    from dataclasses import replace

    import test_urdf
    from lagrange_dynamics.identification.motion import estimate_motions
    from lagrange_dynamics.urdf import device_from_urdf
    locked = {"right_finger_joint": 0.015, "left_finger_joint": 0.02, "camera_joint": 0.7}
    model_spec = device_from_urdf(test_urdf.gripper_ur5e(), [("arm", "base_link", "tool0")], locked_joints=locked)
    assert {name for name, _ in model_spec.arms[0].locked_joints} >= set(locked)  # the hand is on the model
    arm = perturbed_spec(model_spec, 0.1, 0.3, (0.0, 0.0, 0.04)).arms[0]
    arm = replace(arm, links=tuple(replace(link, viscous_friction=0.2 + 0.1 * k) for k, link in enumerate(arm.links)))
    plant, model = Chain(arm), Chain(model_spec.arms[0])
    rate = 1000.0

    def motion(seed: int, seconds: float):
        rng = np.random.default_rng(seed)
        t = np.arange(0.0, seconds, 1.0 / rate)
        w = 2 * np.pi * 0.1 * np.arange(1, 6)
        a, b = rng.uniform(-0.3, 0.3, (2, 5, 6))
        s, c = np.sin(np.outer(t, w)), np.cos(np.outer(t, w))
        return t, s @ (a / w[:, None]) - c @ (b / w[:, None]), c @ a + s @ b, -s @ (a * w[:, None]) + c @ (b * w[:, None])

    t, q, qd, qdd = motion(21, 20.0)
    exact = plant.inverse_dynamics(q, qd, qdd)
    offsets = np.array([0.8, -0.6, 0.4, 0.1, -0.05, 0.03])
    rng = np.random.default_rng(22)
    noise = 0.005 * np.sqrt((exact ** 2).mean(axis=0))
    measured = exact + offsets + rng.normal(size=q.shape) * noise
    keep = rng.random(t.size) > 0.02
    for start in (3000, 9000, 15000):
        keep[start:start + 6] = False
    split = estimate_motions(t[keep], q[keep], qd[keep], measured[keep], cutoff_hz=10.0, trim_s=0.5)
    estimate = split.pieces[0]
    assert len(split.pieces) == 1
    fit = fit_dynamics(model.spec, estimate.q, estimate.qd, estimate.qdd, estimate.tau, offsets=True,
                       correlated_samples=rate / (2 * 10.0))
    z = (fit.offsets - offsets) / fit.offset_standard_error
    print("offsets", fit.offsets.round(4), "±", fit.offset_standard_error.round(4), "z", z.round(2))
    assert (np.abs(z) < 3).all(), z
    _, q2, qd2, qdd2 = motion(23, 10.0)
    truth = plant.inverse_dynamics(q2, qd2, qdd2)
    relative = (np.sqrt(((Chain(fit.spec).inverse_dynamics(q2, qd2, qdd2) - truth) ** 2).mean(axis=0))
                / np.sqrt((truth ** 2).mean(axis=0)))
    nominal = (np.sqrt(((model.inverse_dynamics(q2, qd2, qdd2) - truth) ** 2).mean(axis=0))
               / np.sqrt((truth ** 2).mean(axis=0)))
    print("another motion, relative RMS per joint: identified", relative.round(4), "nominal", nominal.round(4))
    assert (relative < 0.02).all(), relative
