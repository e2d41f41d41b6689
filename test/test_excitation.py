"""lagrange-excite (issue 19 point 2): an optimised Fourier-series excitation inside the model's
limits, as a trajectory the node takes; its condition number against a random multi-sine's."""

import numpy as np
import yaml
from mcap.reader import make_reader

from lagrange_dynamics import default_model_path, load_device
from lagrange_dynamics.cli.excite import main as excite_main
from lagrange_dynamics.codecs.trajectory_cdr import decode_trajectory
from lagrange_dynamics.feedforward import FeedforwardController
from lagrange_dynamics.feedforward.messages import take_fields
from lagrange_dynamics.identification.excitation import FourierExcitation

DEVICE = load_device(default_model_path())


def test_excitation_is_better_conditioned_within_the_limits_and_the_node_takes_it(tmp_path, capsys):
    out = tmp_path / "excite"
    assert excite_main(["--out", str(out), "--iterations", "60", "--periods", "1", "--rate", "50"]) == 0
    print(capsys.readouterr().out)
    report = yaml.safe_load((out / "excitation.yaml").read_text())
    for arm, entry in report["arms"].items():
        assert entry["condition_number"] <= entry["random_multisine_condition_number"]
        motion = FourierExcitation(np.array(entry["a"]), np.array(entry["b"]), np.array(entry["q0"]), entry["base_hz"])
        q, qd, qdd = motion.sample(np.linspace(0.0, motion.period, 4000))
        chain = DEVICE.arms[arm]
        limits = np.array([link.position_limits for link in chain.spec.links])
        middle, half = limits.mean(axis=1), 0.25 * (limits[:, 1] - limits[:, 0])  # fraction 0.5 of the range
        assert (np.abs(q - middle) <= half + 1e-9).all()
        assert (np.abs(qd) <= 0.5 * np.array([link.velocity_limit for link in chain.spec.links]) + 1e-9).all()
        assert (np.abs(qdd) <= 0.5 * np.array([link.acceleration_limit for link in chain.spec.links]) + 1e-9).all()
    with (out / "excitation_trajectory.mcap").open("rb") as stream:
        (_, channel, message), = list(make_reader(stream).iter_messages())
    assert channel.topic == "/feedforward/joint_trajectory"
    fields = decode_trajectory(message.data)
    assert fields.joint_names == list(DEVICE.joint_names) and fields.count == 500
    controller = FeedforwardController(DEVICE)
    take_fields(fields, controller, 1_000_000_000)  # the node's own checks: joints, limits, times
    assert excite_main(["--out", str(out)]) == 2 and "exists already" in capsys.readouterr().err
