"""``lagrange-calibrate``: the device's gravity fitted to the static holds in a recording.

    lagrange-calibrate BAG [--model M] --out calibrated.yaml [--topic /joint_states]
                       [--still-speed 0.002] [--min-duration 0.5] [--settle 0.2]
                       [--arm NAME:BASE:TIP ...] [--lock JOINT:POSITION ...]

Reads the bag's JointStates (an MCAP file, a rosbag2 directory or a ``.db3``), finds per arm the
stretches where it stood still (:mod:`lagrange_dynamics.identification.holds`), takes the mean
position and the mean of the messages' ``effort`` field there (what the drives report: the
torque that held the arm), fits each link's mass and COM
(:mod:`lagrange_dynamics.identification.gravity`) and writes the model with them as YAML, for
the node's ``model_file`` (for a model from a URDF file: a YAML naming that URDF with the fitted
masses and COMs as overrides, :mod:`lagrange_dynamics.model_overrides`). Times are the header stamps (the receive times where those are zero).
Exit 0 written; 2 for anything that stops it (named: no such topic, an arm's joints never in a
message, no efforts, too few holds, a fit that makes a mass non-positive).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.cli.chain_arguments import add_chain_arguments, chain_arguments
from lagrange_dynamics.outputs import add_force_argument, claim_outputs
from lagrange_dynamics.stopping import stop_on_signals_once, stopped_before_writing
from lagrange_dynamics.identification.gravity import fit_gravity
from lagrange_dynamics.identification.holds import find_holds

JOINT_STATE = "sensor_msgs/msg/JointState"
MIN_HOLDS = 5


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lagrange-calibrate", description=__doc__.splitlines()[0].split(": ", 1)[1])
    parser.add_argument("bag", type=Path, help="an MCAP file, a rosbag2 directory or a .db3")
    parser.add_argument("--model", help="the device model (YAML) to start from (default: the bag's "
                                        "/robot_description, else config/master_arm.yaml)")
    parser.add_argument("--out", type=Path, required=True, help="the calibrated model (YAML) to write; not overwritten")
    parser.add_argument("--topic", default="/joint_states", help="the JointState topic (default %(default)s)")
    parser.add_argument("--still-speed", type=float, default=2e-3,
                        help="a hold: every joint slower than this [rad/s | m/s] (default %(default)g)")
    parser.add_argument("--min-duration", type=float, default=0.5, help="a hold lasts at least this [s] (default %(default)g)")
    parser.add_argument("--settle", type=float, default=0.2,
                        help="the first seconds of each hold not averaged (default %(default)g)")
    add_chain_arguments(parser)
    add_force_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return stopped_before_writing("lagrange-calibrate", lambda: _run(args))


def _run(args) -> int:

    def fail(message: str) -> int:
        print(f"lagrange-calibrate: {message}", file=sys.stderr)
        return 2

    refusal = claim_outputs([("--out", args.out)], args.force, inputs=[args.bag, *([Path(args.model)] if args.model else [])])
    if refusal is not None:
        return fail(refusal)
    for flag, value in (("--still-speed", args.still_speed), ("--min-duration", args.min_duration)):
        if not value > 0:
            return fail(f"{flag} must be > 0, got {value}")
    if args.settle < 0:
        return fail(f"--settle must be ≥ 0, got {args.settle}")
    from lagrange_dynamics.model_export import write_device_yaml, write_urdf_overrides_yaml
    from lagrange_dynamics.model_files import urdf_file_of
    from lagrange_dynamics.codecs.bag import BagSource
    from lagrange_dynamics.identification.joint_samples import arm_samples, read_joint_states
    from lagrange_dynamics.replay.model_choice import choose_model
    try:
        source = BagSource(args.bag)
        choice = choose_model(source, args.model, None, *chain_arguments(args))
        info = source.topics.get(args.topic)
        if info is None or info.msgtype != JOINT_STATE:
            return fail(f"{args.bag}: no {JOINT_STATE} topic {args.topic} (topics: {sorted(source.topics)}; --topic)")
        decoded = read_joint_states(source, args.topic)
        source.close()
    except LagrangeError as exc:
        return fail(str(exc))
    device = choice.device
    print(f"model: {device!r} from {choice.source}")
    fitted_arms = []
    for arm in device.spec.arms:
        samples = arm_samples(decoded, arm.joint_names)
        times, q, effort, no_effort = samples.t, samples.q, samples.effort, samples.no_effort
        if samples.non_finite:
            print(f"arm '{arm.name}': {samples.non_finite} messages with a non-finite value dropped "
                  f"(the first: {samples.first_non_finite})", flush=True)
        if times.size == 0:
            why = f"{no_effort} messages name them but carry no efforts" if no_effort else "no message names all of them"
            return fail(f"arm '{arm.name}': joints {list(arm.joint_names)}: {why}")
        if not np.any(effort):
            return fail(f"arm '{arm.name}': every effort on {args.topic} is zero: the recording carries no torques")
        holds = find_holds(times, q, effort, args.still_speed, args.min_duration, args.settle)
        if holds.count < MIN_HOLDS:
            return fail(f"arm '{arm.name}': {holds.count} holds found in {times[-1] - times[0]:.1f} s of states, "
                        f"at least {MIN_HOLDS} needed (a hold: every joint slower than --still-speed "
                        f"{args.still_speed:g} for --min-duration {args.min_duration:g} s)")
        try:
            fit = fit_gravity(arm, holds.q, holds.effort)
        except LagrangeError as exc:
            return fail(str(exc))
        print(f"arm {arm.name}: {holds.count} holds; regressor rank {fit.rank} of {4 * len(arm.links)}; "
              f"RMS holding-torque error per joint before {np.array2string(fit.residual_before, precision=4)}, "
              f"after {np.array2string(fit.residual_after, precision=4)} [N m | N]")
        fitted_arms.append(fit.spec)
    with stop_on_signals_once(raise_stopped=False) as late:  # from here the files are written whole
        from dataclasses import replace
        spec = replace(device.spec, arms=tuple(fitted_arms))
        comment = f"{device.spec.name}: gravity fitted by lagrange-calibrate to the holds in {args.bag}"
        try:
            urdf_file = urdf_file_of(args.model) if args.model else None
            if urdf_file is not None:  # the user's URDF stays theirs: the fitted masses and COMs beside it
                path = write_urdf_overrides_yaml(spec, urdf_file, args.out, comment=comment)
            else:
                path = write_device_yaml(spec, args.out, comment=comment)
        except (LagrangeError, OSError) as exc:
            return fail(f"--out {args.out}: {exc}")
        print(f"written: {path}")
        return 128 + late() if late() is not None else 0


if __name__ == "__main__":
    sys.exit(main())
