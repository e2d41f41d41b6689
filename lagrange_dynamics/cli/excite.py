"""``lagrange-excite``: a periodic excitation motion for identifying a model, as a trajectory to play.

    lagrange-excite --model M --out excite/ [--harmonics 5] [--base-hz 0.1] [--fraction 0.5]
                    [--periods 3] [--rate 100] [--lead 3] [--arm NAME:BASE:TIP ...] [--lock JOINT:POSITION ...]

Per arm, a finite Fourier series optimised for the condition number of the stacked base
regressor inside the model's position, velocity and acceleration limits × ``--fraction``
(:mod:`lagrange_dynamics.identification.excitation`). Writes into ``--out`` (a new folder):
``excitation.yaml`` (each arm's coefficients and the condition numbers: optimised, and a plain
random multi-sine's) and ``excitation_trajectory.mcap``: one trajectory_msgs/JointTrajectory on
``/feedforward/joint_trajectory`` for every joint of the model, ``--periods`` periods sampled at
``--rate`` (positions, velocities, accelerations), its first point ``--lead`` s after the start
so that the node or joint_trajectory_controller moves there first. Play it (ROS install):
``ros2 bag play excite/excitation_trajectory.mcap``; record the run (the node's ``record_path`` or
``ros2 bag record /joint_states``) and give that to ``lagrange-identify``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.cli.chain_arguments import add_chain_arguments, chain_arguments
from lagrange_dynamics.outputs import add_force_argument, claim_outputs
from lagrange_dynamics.stopping import stop_on_signals_once, stopped_before_writing
from lagrange_dynamics.resources import default_model_path

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lagrange-excite", description=__doc__.splitlines()[0].split(": ", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    parser.add_argument("--model", default=str(default_model_path()), help="the model (YAML or URDF)")
    parser.add_argument("--out", type=Path, required=True, help="a new folder for the outputs")
    parser.add_argument("--harmonics", type=int, default=5, help="harmonics per joint (default %(default)s)")
    parser.add_argument("--base-hz", type=float, default=0.1, help="the fundamental [Hz] (default %(default)g: 10 s)")
    parser.add_argument("--fraction", type=float, default=0.5,
                        help="of each position range, velocity and acceleration limit (default %(default)g)")
    parser.add_argument("--periods", type=int, default=3, help="periods in the trajectory (default %(default)s)")
    parser.add_argument("--rate", type=float, default=100.0, help="trajectory points per second (default %(default)g)")
    parser.add_argument("--lead", type=float, default=3.0, help="seconds to the first point (default %(default)g)")
    parser.add_argument("--iterations", type=int, default=300, help="optimiser evaluations per arm (default %(default)s)")
    add_chain_arguments(parser)
    add_force_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return stopped_before_writing("lagrange-excite", lambda: _run(args))


def _run(args) -> int:

    def fail(message: str) -> int:
        print(f"lagrange-excite: {message}", file=sys.stderr)
        return 2

    refusal = claim_outputs([("--out", args.out)], args.force, inputs=[Path(args.model)], folders=True)
    if refusal is not None:
        return fail(refusal)
    for flag, value in (("--harmonics", args.harmonics), ("--base-hz", args.base_hz), ("--periods", args.periods),
                        ("--rate", args.rate)):
        if not value > 0:
            return fail(f"{flag} must be > 0, got {value}")
    if not 0 < args.fraction <= 1:
        return fail(f"--fraction must be in (0, 1], got {args.fraction}")
    from lagrange_dynamics.model_files import read_device_file
    try:
        spec = read_device_file(args.model, *chain_arguments(args))
    except LagrangeError as exc:
        return fail(str(exc))
    from lagrange_dynamics.identification.excitation import optimise_excitation
    report, motions = {"model": str(args.model), "fraction": args.fraction, "arms": {}}, []
    for arm in spec.arms:
        motion, condition, random_condition = optimise_excitation(
            arm, args.harmonics, args.base_hz, args.fraction, iterations=args.iterations)
        print(f"arm {arm.name}: condition number {condition:.1f} (a random multi-sine in the same limits: "
              f"{random_condition:.1f}), period {motion.period:g} s", flush=True)
        report["arms"][arm.name] = {"joints": list(arm.joint_names), "condition_number": condition,
                                    "random_multisine_condition_number": random_condition, **motion.to_dict()}
        motions.append(motion)
    with stop_on_signals_once(raise_stopped=False) as late:  # the files are written whole
        args.out.mkdir(parents=True)
        (args.out / "excitation.yaml").write_text(yaml.safe_dump(report, sort_keys=False))
        path = _write_trajectory(args.out / "excitation_trajectory.mcap", spec, motions, args)
        print(f"written: {args.out / 'excitation.yaml'}, {path}")
    return 128 + late() if late() is not None else 0


def excitation_message(spec, motions, periods: int, rate: float, lead: float):
    """The excitation of every arm (``motions``, in ``spec.arms`` order) as one JointTrajectory:
    ``periods`` periods at ``rate`` points per second, the first ``lead`` s from its start."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    t = np.arange(0.0, periods * motions[0].period, 1.0 / rate)
    samples = [m.sample(t) for m in motions]
    q, qd, qdd = (np.concatenate([s[k] for s in samples], axis=1) for k in range(3))
    message = JointTrajectory(joint_names=[j for arm in spec.arms for j in arm.joint_names])
    for k, seconds in enumerate(t):
        ns = int(round((seconds + lead) * 1e9))
        message.points.append(JointTrajectoryPoint(positions=q[k].tolist(), velocities=qd[k].tolist(),
                                                   accelerations=qdd[k].tolist(),
                                                   time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9)))
    return message


def _write_trajectory(path: Path, spec, motions, args) -> Path:
    from rclpy.serialization import serialize_message

    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    message = excitation_message(spec, motions, args.periods, args.rate, args.lead)
    with Ros2McapFile(path) as out:
        out.add_topic("/feedforward/joint_trajectory", "trajectory_msgs/msg/JointTrajectory")
        out.write("/feedforward/joint_trajectory", serialize_message(message), 1, 1)
    return path


if __name__ == "__main__":
    sys.exit(main())
