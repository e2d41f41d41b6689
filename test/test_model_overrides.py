"""A YAML that names a URDF and overrides its fitted parameters per joint (issue 29 point 2):
every field checked and named, the overridden body built as the YAML schema would build it, the
same model for the node's record (what replay computes with) and for lagrange-urdf."""

from __future__ import annotations

import io
from contextlib import redirect_stdout

import numpy as np
import pytest
import yaml

from lagrange_dynamics import default_model_path
from lagrange_dynamics.cli.urdf import main as urdf_main
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.model_overrides import overrides_of
from lagrange_dynamics.model_record import device_from_record, record_of_file
from lagrange_dynamics.urdf import spec_to_urdf

SPEC = read_device_file(default_model_path())
ARMS = [{"name": a.name, "base_link": a.base_frame_name, "tip_link": a.tool_frame_name} for a in SPEC.arms]


@pytest.fixture
def urdf(tmp_path):
    (tmp_path / "device.urdf").write_text(spec_to_urdf(SPEC))
    return tmp_path / "device.urdf"


def write(tmp_path, overrides) -> str:
    path = tmp_path / "model.yaml"
    path.write_text(yaml.safe_dump({"urdf": "device.urdf", "arms": ARMS, "overrides": overrides}))
    return str(path)


def states(n: int = 12, seed: int = 0):
    return np.random.default_rng(seed).uniform(-0.5, 0.5, (3, 40, n))


def test_overrides_replace_what_they_name_and_keep_the_joint_geometry(tmp_path, urdf):
    base = read_device_file(urdf, [(a["name"], a["base_link"], a["tip_link"]) for a in ARMS])
    link = base.arms[0].links[1]
    overrides = {"left_joint_2": {"mass": link.mass * 1.2, "com": [0.01, -0.02, 0.03],
                                  "inertia": [0.02, 0.03, 0.04, 0.001, 0.0, -0.002],
                                  "friction": {"viscous": 0.1, "coulomb": 0.2}},
                 "right_joint_5": {"mass": 0.7}}
    model = read_device_file(write(tmp_path, overrides))
    new = model.arms[0].links[1]
    assert new.mass == pytest.approx(link.mass * 1.2) and new.r_a == pytest.approx((-0.01, 0.02, -0.03))
    np.testing.assert_allclose(np.subtract(new.r_e, new.r_a), np.subtract(link.r_e, link.r_a), atol=1e-15)
    np.testing.assert_allclose(new.inertia, [[0.02, 0.001, 0.0], [0.001, 0.03, -0.002], [0.0, -0.002, 0.04]])
    assert (new.viscous_friction, new.coulomb_friction) == (0.1, 0.2)
    assert model.arms[1].links[4].mass == 0.7 and model.arms[1].links[4].inertia == base.arms[1].links[4].inertia
    assert model.arms[0].links[0] == base.arms[0].links[0]  # not named: the URDF's
    # every parameter overridden with the URDF's own values is the URDF's model
    same = read_device_file(write(tmp_path, overrides_of(base)))
    np.testing.assert_allclose(Device(same).inverse_dynamics(*states()), Device(base).inverse_dynamics(*states()),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("overrides, named", [
    ({"left_joint_9": {"mass": 1.0}}, "['left_joint_9'] not a joint of the model's chains"),
    ({"left_joint_1": {"mass": float("nan")}}, "field 'mass': expected a finite number"),
    ({"left_joint_1": {"mas": 1.0}}, "field 'mas': unknown key"),
    ({"left_joint_1": {"mass": -1.0}}, "joint 'left_joint_1': field 'overrides.mass': must be > 0 kg"),
    ({"left_joint_1": {"inertia": [1.0, 1.0, 5.0]}}, "field 'overrides.inertia': violates the triangle inequality"),
    ({"left_joint_1": {"com": [0.0, 1.0]}}, "field 'com'"),
    ({"left_joint_1": {"friction": {"viscous": -0.1}}}, "must be ≥ 0"),
    ({"left_joint_1": {"friction": {"coulomb": float("inf")}}}, "friction.coulomb"),
    ([1, 2], "field 'overrides': expected a mapping"),
])
def test_a_bad_override_is_refused_naming_its_field(tmp_path, urdf, overrides, named):
    with pytest.raises(ModelError, match=None) as caught:
        read_device_file(write(tmp_path, overrides))
    assert named in str(caught.value) and "model.yaml" in str(caught.value)


def test_the_record_carries_the_overrides_and_lagrange_urdf_writes_them(tmp_path, urdf):
    """What the node records (and replay computes with) is the overridden model, not the bare URDF."""
    path = write(tmp_path, {"left_joint_1": {"mass": 9.0}, "right_joint_3": {"friction": {"viscous": 0.3}}})
    model = read_device_file(path)
    recorded = device_from_record(record_of_file(path), "the bag's /feedforward/model")
    np.testing.assert_allclose(Device(recorded).inverse_dynamics(*states()), Device(model).inverse_dynamics(*states()),
                               rtol=1e-12, atol=1e-12)
    assert recorded.arms[0].links[0].mass == 9.0
    text = io.StringIO()
    with redirect_stdout(text):
        assert urdf_main([path]) == 0
    assert '<mass value="9.0"/>' in text.getvalue() and 'damping="0.3"' in text.getvalue()


def test_one_friction_coefficient_overridden_keeps_the_other_and_huge_integers_are_named(tmp_path):
    from dataclasses import replace
    left = replace(SPEC, arms=(replace(SPEC.arms[0], links=tuple(
        replace(link, viscous_friction=0.5, coulomb_friction=0.7) for link in SPEC.arms[0].links)),))
    (tmp_path / "device.urdf").write_text(spec_to_urdf(left))
    path = tmp_path / "model.yaml"
    arms = [{"name": "left", "base_link": "left_base", "tip_link": "left_tool"}]
    path.write_text(yaml.safe_dump({"urdf": "device.urdf", "arms": arms,
                                    "overrides": {"left_joint_1": {"friction": {"viscous": 0.4}}}}))
    link = read_device_file(path).arms[0].links[0]
    assert (link.viscous_friction, link.coulomb_friction) == (0.4, 0.7)
    path.write_text(f"urdf: device.urdf\narms: [{{name: left, base_link: left_base, tip_link: left_tool}}]\n"
                    f"overrides: {{left_joint_1: {{mass: 1{'0' * 400}}}}}\n")
    with pytest.raises(ModelError, match="field 'mass': expected a finite number, got an integer of 401 digits"):
        read_device_file(path)


def test_arms_named_for_a_recording_that_carries_its_model_are_refused(tmp_path, urdf):
    """--arm/--lock choose chains of a URDF; a recording's ~/model names its own: taking it silently
    would compute with other chains than the user asked for."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from lagrange_dynamics.codecs.bag import BagSource
    from lagrange_dynamics.errors import ReplayError
    from lagrange_dynamics.model_record import urdf_record
    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    from lagrange_dynamics.replay.model_choice import choose_model
    bag = tmp_path / "with_model.mcap"
    with Ros2McapFile(bag) as out:
        out.add_topic("/feedforward/model", "std_msgs/msg/String")
        record = urdf_record(urdf.read_text(), [("left", "left_base", "left_tool")], (0.0, 0.0, -9.81))
        out.write("/feedforward/model", serialize_message(String(data=record)), 1, 1)
    with BagSource(bag) as source:
        assert choose_model(source, None).device.joint_names[0] == "left_joint_1"
        with pytest.raises(ReplayError, match="--arm/--lock name chains of a URDF, but the recording carries"):
            choose_model(source, None, None, [("right", "right_base", "right_tool")], {})
