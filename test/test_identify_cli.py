"""lagrange-identify on recordings (issue 19 points 3-4): the demo's plant driven along periodic
motions and recorded as JointState (position, velocity, effort = the plant's torque) at 250 Hz;
from the bags alone (q̈ estimated by the zero-phase filter), the identified model predicts a
held-out motion's torques within 1 % RMS of the truth, where the nominal model is off."""

import json

import numpy as np
import recorded_motion
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from lagrange_dynamics import default_model_path
from lagrange_dynamics.cli.identify import main as identify_main
from lagrange_dynamics.demo.plant import perturbed_spec
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.recording.mcap_file import Ros2McapFile
from lagrange_dynamics.ros.ros_io import ns_to_time

SPEC = read_device_file(default_model_path())
PLANT = Device(perturbed_spec(SPEC, 0.1, 0.05, (0.0, 0.0, 0.03)))


def fourier(seed: int, t: np.ndarray):
    return recorded_motion.fourier(seed, t, PLANT.revolute)


def record(path, seed: int, seconds: float = 20.0, rate: float = 250.0, corrupt=lambda q, qd, tau: None):
    return recorded_motion.record(path, PLANT, seed, seconds, rate, corrupt=corrupt)


def test_identify_from_bags_predicts_a_held_out_motion_within_one_percent(tmp_path, capsys):
    train = [record(tmp_path / "excite_a.mcap", 0), record(tmp_path / "excite_b.mcap", 1)]
    held_out = record(tmp_path / "other.mcap", 2)
    out = tmp_path / "identified.yaml"
    assert identify_main([*map(str, train), "--model", str(default_model_path()), "--out", str(out),
                          "--validate", str(held_out), "--cutoff", "5"]) == 0
    print(capsys.readouterr().out)
    report = json.loads((tmp_path / "identified_report.json").read_text())
    for arm, entry in report["arms"].items():
        rms = entry["validation_rms"]
        identified, nominal, torque = (np.asarray(rms[k]) for k in ("identified", "nominal", "torque"))
        assert (identified <= 0.01 * torque).all(), (arm, identified / torque)
        assert (nominal[:3] > 0.03 * torque[:3]).all()  # the plant's mismatch, removed
        assert entry["base_parameters"][0]["standard_error"] >= 0 and entry["condition_number"] > 1
        assert entry["units"][2] == "N"  # the prismatic joint
    identified_model = Device(read_device_file(out))  # a model file of the same schema
    assert identified_model.joint_names == PLANT.joint_names
    assert (tmp_path / "identified_fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert identify_main([str(train[0]), "--model", str(default_model_path()), "--out", str(out)]) == 2
    assert "exists already" in capsys.readouterr().err


def test_identify_refuses_bags_without_torques_and_names_why(tmp_path, capsys):
    path = tmp_path / "no_effort.mcap"
    message = JointState(name=list(PLANT.joint_names), position=[0.0] * 12)
    with Ros2McapFile(path) as out:
        out.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for k in range(100):
            message.header.stamp = ns_to_time(1_000_000_000 + k * 4_000_000)
            out.write("/joint_states", serialize_message(message), 1_000_000_000 + k * 4_000_000, 0)
    assert identify_main([str(path), "--model", str(default_model_path()), "--out", str(tmp_path / "x.yaml")]) == 2
    assert "carry no efforts" in capsys.readouterr().err


def test_identify_drops_non_finite_messages_naming_the_first_and_refuses_a_bag_of_nothing_else(tmp_path, capsys):
    def glitches(q, qd, tau):
        qd[1000:1003, 2] = np.nan  # three messages with a NaN velocity of left_joint_3
        tau[3000, 7] = np.inf
    train = record(tmp_path / "glitches.mcap", 0, corrupt=glitches)
    out = tmp_path / "identified.yaml"
    assert identify_main([str(train), "--model", str(default_model_path()), "--out", str(out), "--cutoff", "5"]) == 0
    said = capsys.readouterr().out
    assert ("arm 'left': 3 messages with a non-finite value dropped (the first: velocity of left_joint_3 = nan "
            "at stamp 1700000004.000000 s); the filter bridges the gaps") in said
    assert "arm 'right': 1 messages with a non-finite value dropped (the first: effort of right_joint_2 = inf" in said
    report = json.loads((tmp_path / "identified_report.json").read_text())
    for entry in report["arms"].values():
        assert np.isfinite(entry["training_rms"]["identified"]).all() and entry["condition_number"] > 1

    def every_row(q, qd, tau):
        q[:, 0] = np.nan
    bad = record(tmp_path / "nan.mcap", 1, seconds=1.0, corrupt=every_row)
    assert identify_main([str(bad), "--model", str(default_model_path()), "--out", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err
    assert "nan.mcap: arm 'left': 250 messages with a non-finite value dropped (the first: position of left_joint_1 = nan " \
           "at stamp 1700000000.000000 s): nothing left" in err
    assert not (tmp_path / "x.yaml").exists()


def test_the_shared_iiwa_bags_cannot_identify_and_nothing_is_written(tmp_path, capsys):
    """Issue 19 point 5: the public bags record effort as all zeros: refused, named, no model."""
    from conftest import need_shared_bags
    bag = need_shared_bags() / "iiwa14_sim_effort_jointspace"
    out = tmp_path / "iiwa.yaml"
    assert identify_main([str(bag), "--out", str(out)]) == 2
    err = capsys.readouterr()
    assert "every effort is zero" in err.err and "/robot_description" in err.out  # its own URDF, said
    assert not out.exists()
    # their torques as commanded (gravity-free Gazebo, a PD residual, 4.5 s of motion): a fit no better
    # than the URDF on the held-out bag is refused, saying where, and nothing is written
    out = tmp_path / "iiwa.urdf"
    assert identify_main([str(bag), "--effort-topic", "/effort_controller/commands", "--out", str(out), "--trim", "0.5",
                          "--validate", str(bag.parent / "iiwa14_sim_effort_opspace")]) == 2  # 1.9 s held out: 0.5 s trims
    said = capsys.readouterr()
    assert "torques from /effort_controller/commands (810 messages)" in said.out
    assert "note: condition number" in said.out
    assert "the identified model predicts the held out torques worse than the input model (RMS on joint_a" in said.err
    assert "nothing written" in said.err
    assert not out.exists() and not (tmp_path / "iiwa_report.json").exists()


def record_commanded(path, seed: int, seconds: float = 20.0, rate: float = 250.0, order=None, silent_s: float = 2.0,
                     counts=None):
    """The torques as an effort controller's commands (std_msgs/Float64MultiArray, values in ``order``),
    each logged 1 ms before the state it produced; the JointStates carry no effort. The first
    ``silent_s`` have no commands (the controller not yet running)."""
    from std_msgs.msg import Float64MultiArray
    order = order or list(PLANT.joint_names)
    t = np.arange(0.0, seconds, 1.0 / rate)
    q, qd, qdd = fourier(seed, t)
    tau = PLANT.inverse_dynamics(q, qd, qdd)
    columns = [list(PLANT.joint_names).index(name) for name in order]
    start = 1_700_000_000_000_000_000
    state = JointState(name=list(PLANT.joint_names))
    with Ros2McapFile(path) as out:
        out.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        out.add_topic("/effort_controller/commands", "std_msgs/msg/Float64MultiArray")
        for k, seconds_k in enumerate(t):
            stamp = start + int(round(seconds_k * 1e9))
            if seconds_k >= silent_s:
                values = tau[k, columns].tolist()
                command = Float64MultiArray(data=values if counts is None else values[:counts(k)])
                out.write("/effort_controller/commands", serialize_message(command), stamp - 1_000_000, stamp - 1_000_000)
            state.header.stamp = ns_to_time(stamp)
            state.position, state.velocity = q[k].tolist(), qd[k].tolist()
            out.write("/joint_states", serialize_message(state), stamp, stamp)
    return path


def test_torques_from_an_effort_controllers_commands_identify_like_measured_ones(tmp_path, capsys):
    """Issue 19 point 5's --effort-topic: each state takes the latest command logged before it, in the
    order --effort-joints gives; states before the controller ran are dropped and counted."""
    order = list(PLANT.joint_names)[::-1]  # the controller's joints parameter, not the model's order
    train = [record_commanded(tmp_path / f"commanded_{k}.mcap", k, order=order) for k in (0, 1)]
    held_out = record_commanded(tmp_path / "other.mcap", 2, order=order)
    out = tmp_path / "identified.yaml"
    args = ["--model", str(default_model_path()), "--effort-topic", "/effort_controller/commands",
            "--effort-joints", ",".join(order), "--cutoff", "5"]
    assert identify_main([*map(str, train), *args, "--out", str(out), "--validate", str(held_out)]) == 0
    said = capsys.readouterr().out
    print(said)
    assert ("commanded_0.mcap: arm 'left': torques from /effort_controller/commands (4500 messages), each state "
            "taking the latest within 12 ms: 4500 of 5000 states in 1 stretch(es)") in said
    report = json.loads((tmp_path / "identified_report.json").read_text())
    assert report["torques"] == "/effort_controller/commands"
    for arm, entry in report["arms"].items():
        rms = entry["validation_rms"]
        identified, torque = np.asarray(rms["identified"]), np.asarray(rms["torque"])
        assert (identified <= 0.01 * torque).all(), (arm, identified / torque)
    # read in the model's order, each value is taken for another joint (a left torque for a right joint):
    # the joints whose torques no parameter can explain are named with the --effort-joints hint, and
    # the fit, worse than the input model on the held-out motion, is refused: nothing written
    other = tmp_path / "other_order.yaml"
    assert identify_main([*map(str, train), *args[:4], "--cutoff", "5", "--out", str(other),
                          "--validate", str(held_out)]) == 2
    said = capsys.readouterr()
    assert "the identified model's residual is above 30% of the held out RMS torque on left_joint_1 (" in said.out
    assert "(--effort-joints)?" in said.out, said.out
    assert "predicts the held out torques worse than the input model" in said.err and "nothing written" in said.err
    assert not other.exists() and not (tmp_path / "other_order_report.json").exists()


def test_an_effort_topic_that_cannot_serve_is_named(tmp_path, capsys):
    short = record_commanded(tmp_path / "short.mcap", 0, seconds=4.0, counts=lambda k: 11 if k == 700 else 12)
    base = [str(short), "--model", str(default_model_path()), "--out", str(tmp_path / "x.yaml")]
    cases = [(["--effort-topic", "/effort_controller/commands"],
              "/effort_controller/commands message 200 (log time 1700000002.799000 s): 11 values for the 12 joints"),
             (["--effort-topic", "/nothing"], "--effort-topic /nothing: no such topic (the bag has: "),
             (["--effort-topic", "/effort_controller/commands", "--effort-joints", "a,b"],
              "--effort-joints: ['left_joint_1', 'left_joint_2', 'left_joint_3', 'left_joint_4', 'left_joint_5', "
              "'left_joint_6'] not among ['a', 'b']")]
    for extra, message in cases:
        assert identify_main([*base, *extra]) == 2
        assert message in capsys.readouterr().err, extra
    assert not (tmp_path / "x.yaml").exists()


def test_a_model_from_a_urdf_is_written_beside_it_or_as_urdf_and_reads_back(tmp_path, capsys):
    """Issue 29 point 2: from a URDF file, --out NAME.yaml writes a YAML that names the user's URDF
    and overrides the fitted parameters per joint (the URDF untouched); --out NAME.urdf writes the
    model as URDF. Both read back as the same model. A URDF taken from a bag's /robot_description
    has no file to name: its YAML form is refused, naming the ways out."""
    from dataclasses import replace

    import yaml

    from lagrange_dynamics.urdf import spec_to_urdf
    (tmp_path / "robot").mkdir()
    model = tmp_path / "robot" / "arm.urdf"
    model.write_text(spec_to_urdf(replace(SPEC, arms=SPEC.arms[:1])))  # the left arm, as a URDF
    before = model.read_bytes()
    train = record(tmp_path / "excite.mcap", 0)
    args = [str(train), "--model", str(model), "--cutoff", "5"]
    beside = tmp_path / "x.yaml"
    assert identify_main([*args, "--out", str(beside)]) == 0
    written = yaml.safe_load(beside.read_text())
    assert written["urdf"] == "robot/arm.urdf" and set(written["overrides"]) == set(PLANT.joint_names[:6])
    assert set(written["overrides"]["left_joint_1"]) == {"mass", "com", "inertia", "friction"}
    assert model.read_bytes() == before  # the user's file is theirs
    out = tmp_path / "identified.urdf"
    assert identify_main([*args, "--out", str(out)]) == 0
    capsys.readouterr()
    identified = Device(read_device_file(out))
    assert identified.joint_names == PLANT.joint_names[:6]
    rng = np.random.default_rng(3)
    q, qd, qdd = rng.uniform(-1, 1, (3, 50, 6))
    # the file holds the plant's left arm: it predicts the plant's torques, the nominal model does not
    truth = PLANT.inverse_dynamics(*(np.concatenate([x, np.zeros((50, 6))], axis=1) for x in (q, qd, qdd)))[:, :6]
    error = np.sqrt(((identified.inverse_dynamics(q, qd, qdd) - truth) ** 2).mean(axis=0))
    assert (error <= 0.01 * np.sqrt((truth ** 2).mean(axis=0))).all(), error
    np.testing.assert_allclose(Device(read_device_file(beside)).inverse_dynamics(q, qd, qdd),
                               identified.inverse_dynamics(q, qd, qdd), rtol=1e-9, atol=1e-9)
    # a bag whose model is its /robot_description: no URDF file to name
    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    from std_msgs.msg import String
    bag = tmp_path / "with_description.mcap"
    with Ros2McapFile(bag) as out_bag:
        out_bag.add_topic("/robot_description", "std_msgs/msg/String")
        out_bag.write("/robot_description", serialize_message(String(data=model.read_text())), 1, 1)
        out_bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        from mcap.reader import make_reader
        with open(train, "rb") as stream:
            for _, channel, message in make_reader(stream).iter_messages():
                out_bag.write("/joint_states", message.data, message.log_time, message.publish_time)
    assert identify_main([str(bag), "--cutoff", "5", "--out", str(tmp_path / "y.yaml")]) == 2
    err = capsys.readouterr().err
    assert "the YAML schema cannot describe its frame names" in err and "--out NAME.urdf writes the model as URDF" in err
    assert "with --model naming a URDF file" in err and not (tmp_path / "y.yaml").exists()


def test_a_urdf_with_several_tips_takes_its_arms_from_the_command_line(tmp_path, capsys):
    """Issue 29 point 6: a URDF with two chain ends is refused until --arm names each chain, on
    lagrange-identify, -excite and -calibrate alike; a malformed --arm, or one for a YAML model, is named."""
    from lagrange_dynamics.cli.calibrate import main as calibrate_main
    from lagrange_dynamics.cli.excite import main as excite_main
    from lagrange_dynamics.urdf import spec_to_urdf
    model = tmp_path / "device.urdf"
    model.write_text(spec_to_urdf(SPEC))  # both arms under one root: two tips
    arms = [f"--arm={a.name}:{a.base_frame_name}:{a.tool_frame_name}" for a in SPEC.arms]
    train = record(tmp_path / "excite.mcap", 0)
    identify = [str(train), "--model", str(model), "--cutoff", "5"]
    assert identify_main([*identify, "--out", str(tmp_path / "a.urdf")]) == 2
    assert "name the arms" in capsys.readouterr().err and not (tmp_path / "a.urdf").exists()
    assert identify_main([*identify, "--arm", "left:left_base", "--out", str(tmp_path / "a.urdf")]) == 2
    assert "--arm 'left:left_base': expected NAME:BASE_LINK:TIP_LINK" in capsys.readouterr().err
    out = tmp_path / "identified.urdf"
    assert identify_main([*identify, *arms, "--out", str(out)]) == 0
    capsys.readouterr()
    identified = Device(read_device_file(out, [(a.name, a.base_frame_name, a.tool_frame_name) for a in SPEC.arms]))
    assert identified.joint_names == PLANT.joint_names
    rng = np.random.default_rng(4)
    q, qd, qdd = rng.uniform(-1, 1, (3, 50, 12)) * np.where(PLANT.revolute, 1.0, 0.2)
    truth = PLANT.inverse_dynamics(q, qd, qdd)
    error = np.sqrt(((identified.inverse_dynamics(q, qd, qdd) - truth) ** 2).mean(axis=0))
    assert (error <= 0.01 * np.sqrt((truth ** 2).mean(axis=0))).all(), error

    excite = ["--model", str(model), "--iterations", "2", "--periods", "1"]
    assert excite_main([*excite, "--out", str(tmp_path / "e1")]) == 2
    assert "name the arms" in capsys.readouterr().err
    assert excite_main([*excite, *arms, "--out", str(tmp_path / "e2")]) == 0
    assert "arm right: condition number" in capsys.readouterr().out
    assert excite_main(["--model", str(default_model_path()), *arms, "--out", str(tmp_path / "e3")]) == 2
    assert "--arm and --lock are for a URDF model" in capsys.readouterr().err

    assert calibrate_main([str(train), "--model", str(model), "--out", str(tmp_path / "c.yaml")]) == 2
    assert "name the arms" in capsys.readouterr().err
    calibrate_main([str(train), "--model", str(model), *arms, "--out", str(tmp_path / "c.yaml")])
    assert "name the arms" not in capsys.readouterr().err  # the chains were taken (what follows is the holds')


def test_a_fit_whose_figures_are_not_finite_is_never_taken_for_better():
    """NaN compares false with everything: a diverged fit must not pass the gate by that."""
    from lagrange_dynamics.cli.identify import worse_than_input
    nan = float("nan")
    said = worse_than_input(np.array([1.0, 1.0]), np.array([0.1, nan]), np.array([2.0, 2.0]), ["a", "b"])
    assert said == "its RMS is not finite on b"
    assert worse_than_input(np.array([1.0, 1.0]), np.array([0.1, 0.1]), np.array([2.0, 2.0]), ["a", "b"]) == ""


def test_a_held_out_bag_that_is_a_training_bag_is_refused(tmp_path, capsys):
    train = record(tmp_path / "a.mcap", 0, seconds=5.0)
    args = ["--model", str(default_model_path()), "--out", str(tmp_path / "x.yaml")]
    assert identify_main([str(train), "--validate", str(tmp_path / "." / "a.mcap"), *args]) == 2
    assert "given twice" in capsys.readouterr().err and not (tmp_path / "x.yaml").exists()
    assert identify_main([str(train), str(train), *args]) == 2


def test_a_report_that_cannot_be_written_is_named_not_a_traceback(tmp_path, capsys):
    train = record(tmp_path / "a.mcap", 0)
    assert identify_main([str(train), "--model", str(default_model_path()), "--out", str(tmp_path / "x.yaml"),
                          "--cutoff", "5", "--report", str(tmp_path / "missing" / "r.json")]) == 2
    assert "the report and plot are not" in capsys.readouterr().err
