"""What lagrange-identify writes reproduces what it reports (issue 29 points 1 and 5).

The plant: the master device's model with masses +10 %, a 50 g payload and friction on every
joint (viscous and Coulomb), driven along Fourier-series motions and recorded as JointState at
250 Hz (effort = the plant's torque). The model file written (YAML from a YAML model; URDF, or a
YAML naming the URDF with the fitted parameters as overrides, from a URDF arm) is read back, its torques recomputed on the same estimated motion (filtered and split
as the report says), and the report's RMS figures, training and held out, must come back to 1e-9
(with the torque offsets the report gives: a calibration of the measurements, not in the model).
By default the tail of each bag is held out and the gate judges it.
"""

import json
import re
from dataclasses import replace

import numpy as np
import pytest

from recorded_motion import record

from lagrange_dynamics import default_model_path
from lagrange_dynamics.cli.identify import main as identify_main
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.demo.plant import perturbed_spec
from lagrange_dynamics.dynamics.chain import Chain
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.identification.joint_samples import arm_samples, read_joint_states
from lagrange_dynamics.identification.motion import estimate_motions, split_tail
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.urdf import spec_to_urdf

SPEC = read_device_file(default_model_path())


def with_friction(spec, viscous=0.05, coulomb=0.08):
    return replace(spec, arms=tuple(replace(arm, links=tuple(
        replace(link, viscous_friction=viscous * (1 + 0.1 * k), coulomb_friction=coulomb * (1 + 0.05 * k))
        for k, link in enumerate(arm.links))) for arm in spec.arms))


def pieces_of(bag, chain_joints, cutoff, trim):
    with BagSource(bag) as source:
        decoded = read_joint_states(source, "/joint_states")
    samples = arm_samples(decoded, chain_joints)
    return estimate_motions(samples.t, samples.q, samples.qd, samples.effort, cutoff, trim).pieces


def rms_of(chain: Chain, pieces, offsets) -> np.ndarray:
    """RMS of (model + the report's torque offsets, a calibration of the measurements) − measured."""
    q, qd, qdd, tau = (np.concatenate([getattr(p, k) for p in pieces]) for k in ("q", "qd", "qdd", "tau"))
    return np.sqrt(((chain.inverse_dynamics(q, qd, qdd) + offsets - tau) ** 2).mean(axis=0))


@pytest.mark.parametrize("form", ["yaml", "urdf", "yaml beside the urdf"])
def test_the_written_model_reproduces_the_reports_figures(tmp_path, capsys, form):
    if form == "yaml":
        model, plant_spec = str(default_model_path()), with_friction(perturbed_spec(SPEC, 0.1, 0.05, (0.0, 0.0, 0.03)))
        out = tmp_path / "identified.yaml"
    else:  # a URDF arm: the left arm as a URDF (its frames have no YAML form), friction in <dynamics>
        left = replace(SPEC, arms=SPEC.arms[:1])
        (tmp_path / "arm.urdf").write_text(spec_to_urdf(with_friction(left, 0.01, 0.01)))
        model, plant_spec = str(tmp_path / "arm.urdf"), with_friction(perturbed_spec(left, 0.1, 0.05, (0.0, 0.0, 0.03)))
        out = tmp_path / ("identified.urdf" if form == "urdf" else "identified.yaml")
    plant = Device(plant_spec)
    bags = [record(tmp_path / "a.mcap", plant, 0), record(tmp_path / "b.mcap", plant, 1)]
    assert identify_main([*map(str, bags), "--model", model, "--out", str(out), "--cutoff", "5"]) == 0
    printed = capsys.readouterr().out
    assert "RMS torque error (held out)" in printed
    report = json.loads(out.with_name(out.stem + "_report.json").read_text())
    assert report["holdout_share"] == 0.2 and "last 0.2" in report["held_out"]
    written = Device(read_device_file(out))
    for link_written, link_plant in zip(written.spec.arms[0].links, plant_spec.arms[0].links):
        # kept in every form (how close each is to the plant's depends on how the motion excites it:
        # what the test asks of the file is that it predicts, below)
        assert link_written.viscous_friction > 0 and link_written.coulomb_friction > 0
    for arm, entry in report["arms"].items():
        chain = written.arms[arm]
        training, held = [], []
        for bag in bags:
            before, after = split_tail(pieces_of(bag, chain.joint_names, report["cutoff_hz"], report["trim_s"]),
                                       report["holdout_share"])
            training += before
            held += after
        assert entry["samples"] == sum(p.t.size for p in training)
        assert entry["held_out_samples"] == sum(p.t.size for p in held)
        offsets = np.array([o["value"] for o in entry["torque_offsets"]])
        assert [o["joint"] for o in entry["torque_offsets"]] == list(chain.joint_names)
        np.testing.assert_allclose(rms_of(chain, training, offsets), entry["training_rms"]["identified"], rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(rms_of(chain, held, offsets), entry["validation_rms"]["identified"], rtol=1e-9,
                                   atol=1e-12)
        # held out, the identified model is far better than the nominal one (which lacks the friction
        # and the weight); what is left is mostly the filter's rounding of the Coulomb steps of τ
        identified, nominal = (np.asarray(entry["validation_rms"][k]) for k in ("identified", "nominal"))
        print(form, arm, "held-out RMS identified", identified.round(4), "nominal", nominal.round(4))
        assert (identified <= 0.3 * nominal).all(), (identified, nominal)


def test_the_gate_judges_held_out_data_and_says_when_there_is_none(tmp_path, capsys):
    """A recording whose tail the model cannot explain from its head: the tail's torques are the
    nominal model's, its head the plant's. Fitted on the head, the identified model predicts the
    held-out tail worse than the nominal model: refused, nothing written. With --holdout 0 the gate
    can only judge the training data, and the tool says the figures are not held out."""
    plant = Device(perturbed_spec(SPEC, 0.1, 0.05, (0.0, 0.0, 0.03)))
    nominal = Device(SPEC)

    def torques(t, q, qd, qdd):
        tau = plant.inverse_dynamics(q, qd, qdd)
        tail = t >= 16.0
        tau[tail] = nominal.inverse_dynamics(q[tail], qd[tail], qdd[tail])
        return tau

    bag = record(tmp_path / "a.mcap", plant, 0, torques=torques)
    out = tmp_path / "x.yaml"
    args = [str(bag), "--model", str(default_model_path()), "--cutoff", "5"]
    assert identify_main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "predicts the held out torques worse than the input model" in err and not out.exists()
    # --holdout 0: the figures and the gate are the training data's, and the tool says so (here the
    # compromise fit still loses on the wrist's tiny torque, and the refusal names the training data)
    assert identify_main([*args, "--out", str(out), "--holdout", "0"]) == 2
    captured = capsys.readouterr()
    assert "nothing held out (--holdout 0 and no --validate)" in captured.out
    assert "RMS torque error (training)" in captured.out and "predicts the training torques worse" in captured.err
    for bad in ("1", "-0.1", "nan"):
        assert identify_main([*args, "--out", str(tmp_path / "y.yaml"), "--holdout", bad]) == 2
        assert "--holdout must be in [0, 1)" in capsys.readouterr().err


def test_with_offsets_the_input_model_gets_its_own_and_an_exact_model_is_not_beaten(tmp_path, capsys):
    """Review of issue 29: the gate scored the input model without offsets and the identified one
    with them, so a sensor's zero alone made a fit "better" than an exact model. The plant here is
    the input model itself plus an offset per joint and noise: with --offsets the input model gets
    its own offsets for the comparison, and the fit (which can only match it) must not pass as better."""
    nominal = Device(SPEC)
    offsets = np.array([0.3, -0.2, 0.5, 0.1, -0.05, 0.02] * 2)
    rng = np.random.default_rng(5)

    def torques(t, q, qd, qdd):
        return nominal.inverse_dynamics(q, qd, qdd) + offsets + rng.normal(size=q.shape) * 0.05

    bag = record(tmp_path / "a.mcap", nominal, 0, torques=torques)
    out = tmp_path / "x.yaml"
    code = identify_main([str(bag), "--model", str(default_model_path()), "--out", str(out), "--cutoff", "5",
                          "--offsets"])
    captured = capsys.readouterr()
    assert "torque offsets" in captured.out
    if code == 0:  # written: then only because it is as good, never by an offset the input model lacked
        report = json.loads((tmp_path / "x_report.json").read_text())
        for entry in report["arms"].values():
            nominal_rms, identified_rms = (np.asarray(entry["validation_rms"][k]) for k in ("nominal", "identified"))
            assert (nominal_rms < 0.1).all()  # the input model with its own offsets: noise-level residuals
            assert identified_rms.sum() <= nominal_rms.sum()
    else:
        assert "worse than the input model" in captured.err and not out.exists()


@pytest.mark.parametrize("form", ["yaml", "yaml beside the urdf", "urdf"])
def test_the_torque_offsets_are_the_written_files_calibration(tmp_path, capsys, form):
    """Issue 29 points 2 and 3: the torque offsets fitted with --offsets are written into a YAML model
    file as its calibration (not the model: read_device_file's model does not see them), so that
    the file alone reproduces the report: RMS of (model + the file's offsets) − measured to 1e-9.
    A URDF has no place for them: the tool says they are in the report only."""
    from lagrange_dynamics.model_calibration import read_calibration
    if form == "yaml":
        model, plant_spec = str(default_model_path()), perturbed_spec(SPEC, 0.1, 0.05, (0.0, 0.0, 0.03))
    else:
        left = replace(SPEC, arms=SPEC.arms[:1])
        (tmp_path / "arm.urdf").write_text(spec_to_urdf(left))
        model, plant_spec = str(tmp_path / "arm.urdf"), perturbed_spec(left, 0.1, 0.05, (0.0, 0.0, 0.03))
    plant = Device(plant_spec)
    bias = np.array([0.3, -0.2, 0.5, 0.1, -0.05, 0.02] * len(plant_spec.arms))
    bag = record(tmp_path / "a.mcap", plant, 0, torques=lambda t, q, qd, qdd: plant.inverse_dynamics(q, qd, qdd) + bias)
    out = tmp_path / ("identified.urdf" if form == "urdf" else "identified.yaml")
    assert identify_main([str(bag), "--model", model, "--out", str(out), "--cutoff", "5", "--offsets"]) == 0
    printed = capsys.readouterr().out
    report = json.loads(out.with_name(out.stem + "_report.json").read_text())
    reported = {o["joint"]: o["value"] for entry in report["arms"].values() for o in entry["torque_offsets"]}
    calibration = read_calibration(out)
    if form == "urdf":
        assert calibration == {} and "a URDF has no place for the torque offsets" in printed
        return
    assert calibration == pytest.approx(reported, rel=0, abs=1e-12) and len(calibration) == 6 * len(plant_spec.arms)
    np.testing.assert_allclose([calibration[j] for j in plant.joint_names], bias, atol=0.05)  # near the truth
    written = Device(read_device_file(out))
    for arm, entry in report["arms"].items():
        chain = written.arms[arm]
        offsets = np.array([calibration[j] for j in chain.joint_names])
        held = []
        for piece in pieces_of(bag, chain.joint_names, report["cutoff_hz"], report["trim_s"]):
            held += split_tail([piece], report["holdout_share"])[1]
        np.testing.assert_allclose(rms_of(chain, held, offsets), entry["validation_rms"]["identified"], rtol=1e-9,
                                   atol=1e-12)


@pytest.mark.parametrize("calibration, message", [
    ({"torque_offsets": {"left_joint_1": float("nan")}}, "calibration.torque_offsets.left_joint_1': expected a finite"),
    ({"torque_offsets": {"no_such_joint": 0.1}}, "calibration.torque_offsets.no_such_joint': not a joint"),
    ({"torque_offsets": {"left_joint_1": "0.1"}}, "expected a number"),
    ({"offsets": {}}, "unknown key(s) ['offsets']"),
    ([0.1], "expected a mapping"),
])
def test_a_bad_calibration_is_refused_naming_the_field(tmp_path, calibration, message):
    import yaml

    from lagrange_dynamics.errors import ModelError
    data = yaml.safe_load(default_model_path().read_text())
    data["calibration"] = calibration
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ModelError, match=re.escape(message)):
        read_device_file(path)


def test_a_smooth_coulomb_is_chosen_per_joint_on_unseen_data_and_the_file_reproduces_the_report(tmp_path, capsys):
    """Issue 29 point 3: a plant whose Coulomb friction turns over smoothly (coulomb · tanh(q̇ / 0.05),
    as real drives do). --coulomb-velocity 0 0.05 0.2 fits each candidate, each joint takes the one
    that predicts the last quarter of its training torques best (fitted on the rest: the held-out tail
    never takes part; reported per joint, with every candidate's figure),
    the identified YAML carries the widths, and recomputed from it the held-out RMS is the report's
    to 1e-9. The choice beats sign-only friction where the Coulomb term matters."""
    left = replace(SPEC, arms=SPEC.arms[:1])
    plant_spec = perturbed_spec(left, 0.1, 0.05, (0.0, 0.0, 0.03))
    plant_spec = replace(plant_spec, arms=(replace(plant_spec.arms[0], links=tuple(
        replace(link, viscous_friction=0.05, coulomb_friction=0.3, coulomb_velocity=0.05)
        for link in plant_spec.arms[0].links)),))
    from lagrange_dynamics.model_export import write_device_yaml
    model = write_device_yaml(left, tmp_path / "left.yaml")
    plant = Device(plant_spec)
    bag = record(tmp_path / "a.mcap", plant, 0)
    out = tmp_path / "identified.yaml"
    assert identify_main([str(bag), "--model", str(model), "--out", str(out), "--cutoff", "5",
                          "--coulomb-velocity", "0", "0.05", "0.2"]) == 0
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "identified_report.json").read_text())
    entry = report["arms"]["left"]
    chosen = entry["coulomb_velocity"]
    table = entry["coulomb_choice"]["rms"]
    with capsys.disabled():
        print({j: (chosen[j], np.round(table[j], 4).tolist()) for j in chosen})
    assert entry["coulomb_choice"]["candidates"] == [0.0, 0.05, 0.2]
    for joint, rms in table.items():
        assert chosen[joint] == [0.0, 0.05, 0.2][int(np.argmin(rms))] and f"{joint}: Coulomb" in printed
    assert sum(v == 0.05 for v in chosen.values()) >= 4  # the truth, where the data tell the shapes apart
    assert sum(min(rms) for rms in table.values()) < 0.8 * sum(rms[0] for rms in table.values())  # beats sign
    written = Device(read_device_file(out))
    assert [link.coulomb_velocity for link in written.spec.arms[0].links] == list(chosen.values())
    chain = written.arms["left"]
    held = []
    for piece in pieces_of(bag, chain.joint_names, report["cutoff_hz"], report["trim_s"]):
        held += split_tail([piece], report["holdout_share"])[1]
    np.testing.assert_allclose(rms_of(chain, held, np.zeros(chain.n)), entry["validation_rms"]["identified"],
                               rtol=1e-9, atol=1e-12)
    # a URDF cannot hold the widths: refused, naming why and what to write instead
    assert identify_main([str(bag), "--model", str(model), "--out", str(tmp_path / "x.urdf"), "--cutoff", "5",
                          "--coulomb-velocity", "0.05"]) == 2
    assert "has no place in URDF's <dynamics>" in capsys.readouterr().err
