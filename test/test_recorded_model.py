"""Every recording carries the model it ran, and replay computes with it (issue 28, item 1).

The case the issue names: a user's URDF whose joints share the default device's left-arm names
(the shipped left_arm.urdf with its masses doubled). The node's recording holds ``~/model`` and the
URDF on ``/robot_description`` (transient local, as robot_state_publisher latches it); replay
without ``--model`` gives every torque the node published (it took the 12-joint default before:
up to 9 N m off, exit 0); a ``--model`` with other joints is refused naming both.
"""

import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_harness import InProcess
from test_safety_process import recorded

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.errors import ModelError
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.model_record import device_from_record, record_of_file, urdf_record, yaml_record
from lagrange_dynamics.replay.cli import main as replay_main

ROOT = Path(__file__).resolve().parent.parent
SHIPPED_URDF = ROOT / "config" / "left_arm.urdf"


def _heavier_urdf(tmp_path: Path) -> Path:
    text = re.sub(r'<mass value="([0-9.]+)"/>', lambda m: f'<mass value="{2 * float(m.group(1))}"/>',
                  SHIPPED_URDF.read_text())
    path = tmp_path / "my_arm.urdf"
    path.write_text(text)
    return path


def _torques(path: Path) -> dict[int, list[float]]:
    return {t: list(m.effort) for t, m in recorded(path, "/feedforward/torques")}


def test_a_recording_replays_with_the_model_it_ran_without_model(tmp_path, capsys):
    urdf = _heavier_urdf(tmp_path)
    record = tmp_path / "run.mcap"
    ros = InProcess(record_path=str(record), model_file=str(urdf), state_source="measured")
    try:
        names, n = ros.names, len(ros.names)
        assert set(names) <= set(load_device(default_model_path()).joint_names)  # the default's names
        rng = np.random.default_rng(2)
        for _ in range(15):
            ros.peer.exchange(names, rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n))
    finally:
        ros.close()
    described = recorded(record, "/robot_description")
    assert [m.data for _, m in described] == [urdf.read_text()]
    (_, model), = recorded(record, "/feedforward/model")
    assert device_from_record(model.data, "test").arms[0].links == read_device_file(urdf).arms[0].links
    live = _torques(record)
    out = tmp_path / "replayed.mcap"
    assert replay_main([str(record), "--state-source", "measured", "--mcap", str(out), "--no-progress"]) == 0
    assert "from the model recorded on /feedforward/model" in capsys.readouterr().out
    replayed = _torques(out)
    assert sorted(replayed) == sorted(live) and len(live) >= 15
    for t, effort in live.items():
        np.testing.assert_allclose(replayed[t], effort, rtol=0, atol=1e-9)
    # the default device instead (what replay took before): refused, both models' joints named
    assert replay_main([str(record), "--model", str(default_model_path()), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "its joints ['left_joint_1'" in err and "'right_joint_1'" in err and \
        "are not those of the model recorded on /feedforward/model" in err, err


def test_every_model_form_round_trips_through_its_record(tmp_path):
    urdf_yaml = tmp_path / "device.yaml"
    urdf_yaml.write_text(yaml.safe_dump({"urdf": str(SHIPPED_URDF), "gravity": [0.0, 0.0, -9.7]}))
    for path in (default_model_path(), SHIPPED_URDF, urdf_yaml):
        spec = read_device_file(path)
        again = device_from_record(record_of_file(path), str(path))
        assert again.arms == spec.arms and again.gravity == spec.gravity, path
    text = SHIPPED_URDF.read_text()  # the robot_description form, with the node's arms and gravity
    spec = device_from_record(urdf_record(text, [("left", "left_base", "left_tool")], (0.0, 0.0, -9.81)), "t")
    assert [arm.name for arm in spec.arms] == ["left"]


@pytest.mark.parametrize("record, field", [
    (yaml_record(default_model_path().read_text().replace("mass: 10.0", "mass: .nan", 1)), "mass"),
    (urdf_record(SHIPPED_URDF.read_text(), None, (0.0, float("nan"), -9.81)), "gravity"),
    (urdf_record(SHIPPED_URDF.read_text(), None, (0.0, 0.0, -9.81), {"x": float("nan")}), "locked_joints"),
    ('{"form": "pickle"}', "form"),
    ("not json", "not JSON"),
])
def test_a_recorded_model_obeys_the_model_files_rules(record, field):
    """A recorded model is an input: NaN refused as in a file, the field named."""
    with pytest.raises(ModelError, match=field):
        device_from_record(record, "bag: /feedforward/model")
