"""``lagrange-identify``: every dynamic parameter of a model fitted to recorded motion with torques.

    lagrange-identify BAG... --model M --out identified.yaml [--validate BAG...] [--holdout 0.2]
                      [--cutoff 10] [--trim 1.0] [--max-gap S] [--topic /joint_states]
                      [--report report.json] [--plot fit.png]
                      [--effort-topic /effort_controller/commands [--effort-joints a,b,...]]
                      [--arm NAME:BASE:TIP ...] [--lock JOINT:POSITION ...]

Reads each bag's JointStates (an MCAP file, a rosbag2 directory or a ``.db3``): position,
velocity where there is one, effort (the drives' torque). Where the torques are on another topic
(a ros2_control effort controller's Float64MultiArray commands, or a second JointState),
``--effort-topic`` names it: each state takes the latest torque logged before it
(:mod:`lagrange_dynamics.identification.effort_source`); ``--effort-joints`` says the joint of
each value of a Float64MultiArray (default: the model's joints in order). A fit that does no
better than the input model on held-out data is reported and nothing is written: held out are
the ``--validate`` bags and, by default, the last ``--holdout`` share (0.2; 0 with ``--validate``)
of every training bag, which the fit never sees (``--holdout 0`` without ``--validate``: the
gate judges the training data, which the fit was made to match, and says so). Per arm, every
bag is filtered and differentiated on its own, split at gaps longer than ``--max-gap`` (each
piece on its own; :mod:`lagrange_dynamics.identification.motion`: zero-phase Butterworth at
``--cutoff``, q̈ by central differences, ``--trim`` s dropped at each end of a bag, five cut-off periods at most at a gap), the samples
are stacked and the base parameters fitted (:mod:`lagrange_dynamics.identification.dynamic`:
weighted least squares, standard errors, a physically consistent model), with a constant torque
offset per joint with ``--offsets`` (off by default): a calibration of the measured torques (a torque sensor's
or a current estimate's zero), reported with its standard error; the identified model predicts
the measured torque less it, and the report's figures compare model + offset with the
measurements; the offsets are never part of the model and never fed forward: a YAML ``--out``
carries them as its ``calibration`` (:mod:`lagrange_dynamics.model_calibration`), a URDF cannot. Writes the model as
YAML (for a model from a URDF file: a YAML that names that URDF and overrides the fitted parameters
per joint, :mod:`lagrange_dynamics.model_overrides`), or URDF where ``--out`` ends in ``.urdf``
(never over a file), a report (JSON: the base parameters by name with their standard errors,
the condition number, RMS per joint on the training bags and on ``--validate`` bags, nominal
against identified) and a plot of measured against predicted torque. Exit 0 written; 2 for
anything that stops it, named.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.cli.chain_arguments import add_chain_arguments, chain_arguments
from lagrange_dynamics.outputs import add_force_argument, claim_outputs
from lagrange_dynamics.stopping import stop_on_signals_once, stopped_before_writing

JOINT_STATE = "sensor_msgs/msg/JointState"
WORSE_TOLERANCE = 0.05  # a joint predicted worse by more than this share of its RMS torque: nothing written
UNEXPLAINED = 0.3  # a joint whose residual is above this share of its RMS torque gets a note
DEFAULT_HOLDOUT = 0.2  # without --validate, this share of each training bag's span, its tail, is held out
CONDITION_WARNING = 1e6  # above it, the output says the recordings do not excite every base parameter

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lagrange-identify", description=__doc__.splitlines()[0].split(": ", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    parser.add_argument("bags", nargs="+", type=Path, help="the training recordings")
    parser.add_argument("--model", help="the model to start from (YAML or URDF; default: the first bag's "
                                        "/robot_description, else config/master_arm.yaml)")
    parser.add_argument("--out", type=Path, required=True, help="the identified model to write: YAML, or URDF for NAME.urdf; not overwritten")
    parser.add_argument("--validate", nargs="*", type=Path, default=[], help="held-out recordings to predict")
    parser.add_argument("--holdout", type=float, help="the share of each training bag's span, its tail, held out "
                        "of the fit and predicted (default 0.2 without --validate, 0 with it)")
    parser.add_argument("--offsets", action=argparse.BooleanOptionalAction, default=False,
                        help="also fit a constant torque offset per joint (a calibration of the measured torques, "
                             "reported, never part of the model or the feedforward; the input model gets its own "
                             "offsets for the comparison; default off)")
    parser.add_argument("--max-gap", type=float, help="split a bag where samples are further apart than this [s] "
                        "(default: the longer of 3 sample periods and a tenth of the cut-off's period)")
    parser.add_argument("--topic", default="/joint_states", help="the JointState topic (default %(default)s)")
    parser.add_argument("--effort-topic", help="the torques from this topic instead of the JointStates' effort "
                                               "(std_msgs/msg/Float64MultiArray or sensor_msgs/msg/JointState)")
    parser.add_argument("--effort-joints", help="comma-separated: the joint of each value of a Float64MultiArray "
                                                "--effort-topic (default: the model's joints in order)")
    parser.add_argument("--cutoff", type=float, default=10.0, help="the filters' cut-off [Hz] (default %(default)g)")
    parser.add_argument("--coulomb-velocity", type=float, nargs="+", metavar="V",
                        help="candidate widths of a smooth Coulomb friction, coulomb * tanh(qd / V) [rad/s | m/s] "
                             "(0: sign); each joint takes the one whose fit (on the rest) predicts the last quarter "
                             "of its training torques best; the held-out data judge the result (default: the input "
                             "model's own)")
    parser.add_argument("--trim", type=float, default=1.0, help="seconds dropped at each end of a bag, where the "
                        "zero-phase filter's start-up and end spoil q̈ (default %(default)g, the identify demo's)")
    parser.add_argument("--report", type=Path, help="the report (JSON; default: beside --out, <stem>_report.json)")
    parser.add_argument("--plot", type=Path, help="measured against predicted torque (PNG; default <stem>_fit.png)")
    add_chain_arguments(parser)
    add_force_argument(parser)
    return parser


def _load(paths, topic: str, device, cutoff: float, trim: float, effort_topic: str | None = None,
          effort_joints: list[str] | None = None, max_gap: float | None = None) -> dict[str, list]:
    """Per arm and bag, the pieces of its estimated motion (split at gaps, and per stretch with
    torques with ``effort_topic``): ``{arm: [[EstimatedMotion, …] per bag]}``."""
    from tqdm import tqdm

    from lagrange_dynamics.codecs.bag import BagSource
    from lagrange_dynamics.identification.effort_source import read_efforts
    from lagrange_dynamics.identification.joint_samples import arm_samples, read_joint_states
    from lagrange_dynamics.identification.motion import estimate_motions
    out: dict[str, list] = {arm: [] for arm in device.arms}
    for path in paths:
        source = BagSource(path)
        try:
            info = source.topics.get(topic)
            if info is None or info.msgtype != JOINT_STATE:
                raise LagrangeError(f"{path}: no {JOINT_STATE} topic {topic} (topics: {sorted(source.topics)}; --topic)")
            bar = tqdm(total=info.count or None, unit="msg", desc=path.name, disable=not sys.stderr.isatty())
            decoded = read_joint_states(source, topic, lambda k: bar.update(k - bar.n))
            bar.close()
            streams = {arm: read_efforts(source, effort_topic, chain.joint_names, effort_joints or device.joint_names)
                       for arm, chain in device.arms.items()} if effort_topic else {}
        finally:
            source.close()
        for arm, chain in device.arms.items():
            samples = arm_samples(decoded, chain.joint_names, require_effort=not effort_topic)
            if samples.non_finite:
                drop = f"{samples.non_finite} messages with a non-finite value dropped (the first: {samples.first_non_finite})"
                if samples.t.size == 0:
                    raise LagrangeError(f"{path}: arm '{arm}': {drop}: nothing left")
                print(f"{path}: arm '{arm}': {drop}; the filter bridges the gaps", flush=True)
            if samples.t.size == 0:
                why = f"{samples.no_effort} messages name them but carry no efforts" if samples.no_effort \
                    else "no message names all of them"
                raise LagrangeError(f"{path}: arm '{arm}': joints {list(chain.joint_names)}: {why}")
            stretches = _with_torques(path, arm, samples, streams[arm]) if effort_topic else [samples]
            if not any(np.any(s.effort) for s in stretches):
                where = f"every torque on {effort_topic} is zero" if effort_topic else "every effort is zero"
                raise LagrangeError(f"{path}: arm '{arm}': {where}: the recording carries no torques")
            pieces = []
            for stretch in stretches:
                try:
                    split = estimate_motions(stretch.t, stretch.q, stretch.qd, stretch.effort, cutoff, trim, max_gap)
                except LagrangeError as exc:
                    raise LagrangeError(f"{path}: arm '{arm}': {exc}") from None
                if split.describe():
                    print(f"{path}: arm '{arm}': {split.describe()}", flush=True)
                pieces += split.pieces
            out[arm].append(pieces)
    return out


def _with_torques(path, arm: str, samples, stream) -> list:
    """The stretches of ``samples`` that have a torque of ``stream`` (each state the latest before it),
    one per unbroken run of such states; the rest is dropped, and said."""
    from lagrange_dynamics.identification.effort_source import held_efforts
    effort, keep, hold = held_efforts(stream, samples.log_t)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    runs = [(a, b) for a, b in zip(edges[::2], edges[1::2])]
    dropped = f"; {stream.non_finite} non-finite messages dropped" if stream.non_finite else ""
    print(f"{path}: arm '{arm}': torques from {stream.topic} ({stream.t.size} messages{dropped}), each state taking "
          f"the latest within {hold * 1e3:.0f} ms: {int(keep.sum())} of {keep.size} states in {len(runs)} stretch(es)",
          flush=True)
    if not runs:
        raise LagrangeError(f"{path}: arm '{arm}': no state has a torque of {stream.topic} logged within "
                            f"{hold * 1e3:.0f} ms before it")
    return [replace(samples, t=samples.t[a:b], log_t=samples.log_t[a:b], q=samples.q[a:b], effort=effort[a:b],
                    qd=None if samples.qd is None else samples.qd[a:b]) for a, b in runs]


def _hold_out(loaded: dict[str, list], validation: dict[str, list], share: float, bags) -> tuple[dict, dict]:
    """Per arm, (the pieces to fit, the pieces held out): each training bag's tail ``share`` (split_tail)
    held out, with every --validate bag's pieces; held out is {} when nothing is."""
    from lagrange_dynamics.identification.motion import split_tail
    training, held_out = {}, {}
    for arm, per_bag in loaded.items():
        training[arm], held_out[arm] = [], []
        for bag, pieces in zip(bags, per_bag):
            before, after = split_tail(pieces, share)
            if share and not before:
                raise LagrangeError(f"{bag}: arm '{arm}': --holdout {share:g} leaves nothing to fit")
            if share and not after:
                raise LagrangeError(f"{bag}: arm '{arm}': the held-out tail (--holdout {share:g}) keeps no samples "
                                    "after its guard of one cut-off period: a longer recording, or a larger --holdout")
            training[arm] += before
            held_out[arm] += after
        for pieces in validation.get(arm, []):
            held_out[arm] += pieces
    return training, (held_out if any(held_out.values()) else {})


def worse_than_input(nominal: np.ndarray, identified: np.ndarray, torque: np.ndarray, names: list[str]) -> str:
    """Why the identified model is no better than the input one, or "": worse summed over the
    joints, or on one joint by more than ``WORSE_TOLERANCE`` of that joint's RMS torque.

    Args: nominal, identified, torque: (n,) RMS torque errors of each model and the RMS torque [N m | N].
    """
    if not np.isfinite(identified).all():
        return "its RMS is not finite on " + ", ".join(n for n, v in zip(names, identified) if not np.isfinite(v))
    if identified.sum() > nominal.sum():
        return f"RMS {identified.sum():.4g} against {nominal.sum():.4g} N m | N summed over the joints"
    joints = [f"{name} {after:.4g} against {before:.4g}" for name, before, after, scale in
              zip(names, nominal, identified, torque) if after > before + WORSE_TOLERANCE * scale]
    if joints:
        return (f"RMS on {', '.join(joints)} N m | N, more than {WORSE_TOLERANCE:.0%} of the joint's RMS torque "
                "worse")
    return ""


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def _stack(motions) -> tuple[np.ndarray, ...]:
    return tuple(np.concatenate([getattr(m, name) for m in motions]) for name in ("q", "qd", "qdd", "tau"))


def _rms(error: np.ndarray) -> list[float]:
    return np.sqrt((error ** 2).mean(axis=0)).tolist()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return stopped_before_writing("lagrange-identify", lambda: _run(args))


def _run(args) -> int:

    def fail(message: str) -> int:
        print(f"lagrange-identify: {message}", file=sys.stderr)
        return 2

    report_path = args.report or args.out.with_name(args.out.stem + "_report.json")
    plot_path = args.plot or args.out.with_name(args.out.stem + "_fit.png")
    refusal = claim_outputs((("--out", args.out), ("--report", report_path), ("--plot", plot_path)), args.force,
                            inputs=[*args.bags, *(args.validate or []), *([Path(args.model)] if args.model else [])])
    if refusal is not None:
        return fail(refusal)
    from lagrange_dynamics.dynamics.chain import Chain
    from lagrange_dynamics.dynamics.device import Device
    from lagrange_dynamics.identification.dynamic import fit_dynamics
    from lagrange_dynamics.model_export import write_device_yaml, write_urdf_overrides_yaml
    from lagrange_dynamics.model_files import urdf_file_of
    holdout = args.holdout if args.holdout is not None else (0.0 if args.validate else DEFAULT_HOLDOUT)
    if not 0 <= holdout < 1:
        return fail(f"--holdout must be in [0, 1), got {holdout:g}")
    if args.max_gap is not None and not args.max_gap > 0:
        return fail(f"--max-gap must be > 0, got {args.max_gap:g}")
    if args.coulomb_velocity is not None and not all(math.isfinite(v) and v >= 0 for v in args.coulomb_velocity):
        return fail(f"--coulomb-velocity: each candidate must be a finite number >= 0, got {args.coulomb_velocity}")
    seen: list[Path] = []
    for bag in [*args.bags, *args.validate]:  # a bag both fitted and "held out" would judge the fit on itself
        twin = next((other for other in seen if _same_file(bag, other)), None)
        if twin is not None:
            return fail(f"{bag}: given twice (as {twin} too): a held-out bag must not be a training bag, nor a bag "
                        "fitted twice")
        seen.append(bag)
    try:
        from lagrange_dynamics.codecs.bag import BagSource
        from lagrange_dynamics.replay.model_choice import choose_model
        with BagSource(args.bags[0]) as first:
            choice = choose_model(first, args.model, None, *chain_arguments(args))
        spec = choice.device.spec
        device = Device(spec)
        print(f"model: {device!r} from {choice.source}")
        effort_joints = [name.strip() for name in args.effort_joints.split(",")] if args.effort_joints else None
        sources = (args.topic, device, args.cutoff, args.trim, args.effort_topic, effort_joints, args.max_gap)
        loaded = _load(args.bags, *sources)
        validation = _load(args.validate, *sources) if args.validate else {}
        training, held_out = _hold_out(loaded, validation, holdout, args.bags)
    except LagrangeError as exc:
        return fail(str(exc))
    if not held_out:
        print("note: nothing held out (--holdout 0 and no --validate): the figures and the gate are on the training "
              "data, which the fit was made to match: they say little of what it predicts")
    report = {"model": choice.source, "training": [str(b) for b in args.bags], "torques": args.effort_topic or
              f"{args.topic} effort",
              "validation": [str(b) for b in args.validate], "holdout_share": holdout,
              "held_out": ("the last {:g} of each training bag's span".format(holdout) if holdout else "") +
                          (" and " if holdout and args.validate else "") + ("the --validate bags" if args.validate else ""),
              "cutoff_hz": args.cutoff, "trim_s": args.trim, "max_gap_s": args.max_gap, "arms": {}}
    fitted_arms, plots = [], {}
    torque_offsets: dict[str, float] = {}  # --offsets: written as the model file's calibration (YAML)
    for arm_spec in spec.arms:
        chain = device.arms[arm_spec.name]
        q, qd, qdd, tau = _stack(training[arm_spec.name])
        print(f"arm {arm_spec.name}: {q.shape[0]} samples from {len(args.bags)} recording(s) at "
              f"{training[arm_spec.name][0].rate_hz:.0f} Hz, fitting ...", flush=True)
        from tqdm import tqdm
        rate = training[arm_spec.name][0].rate_hz
        choice = None
        if args.coulomb_velocity:  # the Coulomb term's shape per joint, by held-out error (identification/friction_choice.py)
            from lagrange_dynamics.identification.friction_choice import choice_split, choose_coulomb_velocities, \
                with_coulomb_velocities
            try:
                if len(args.coulomb_velocity) > 1:  # chosen on the training data's own last quarter: the
                    # held-out data stay unseen by every choice, so their figures and the gate stay honest
                    fit_part, choose_part = choice_split((q, qd, qdd, tau), int(np.ceil(rate / args.cutoff)))
                    choice = choose_coulomb_velocities(
                        arm_spec, args.coulomb_velocity, fit_part, choose_part,
                        lambda s, *data: fit_dynamics(s, *data, offsets=args.offsets,
                                                      correlated_samples=rate / (2.0 * args.cutoff)))
                    arm_spec = with_coulomb_velocities(arm_spec, choice.chosen)
                else:
                    arm_spec = with_coulomb_velocities(arm_spec, args.coulomb_velocity * len(arm_spec.links))
            except LagrangeError as exc:
                return fail(f"arm {arm_spec.name}: {exc}")
            if choice is not None:
                for name, v, row in zip(arm_spec.joint_names, choice.chosen, choice.held_out_rms.T):
                    print(f"  {name}: Coulomb {'sign' if v == 0 else f'tanh(qd / {v:g})'} (RMS per candidate on the "
                          f"training data's last quarter, fitted on the rest: "
                          f"{', '.join(f'{c:g}: {r:.4g}' for c, r in zip(choice.candidates, row))})")
        with tqdm(total=q.shape[0], unit="sample", desc=f"fit {arm_spec.name}", disable=not sys.stderr.isatty()) as bar:
            try:
                fit = fit_dynamics(arm_spec, q, qd, qdd, tau, progress=lambda k: bar.update(k - bar.n),
                                   offsets=args.offsets,
                                   correlated_samples=rate / (2.0 * args.cutoff))  # low-passed: fewer independent samples
            except LagrangeError as exc:
                return fail(f"arm {arm_spec.name}: {exc}")
        identified = Chain(fit.spec)
        # with offsets fitted, the input model gets its own (least squares on the training data: the
        # mean residual per joint), so that a sensor's zero counts against neither model
        nominal_offsets = (tau - chain.inverse_dynamics(q, qd, qdd)).mean(axis=0) if args.offsets else np.zeros(chain.n)
        entry = {"samples": int(q.shape[0]), "base_parameters": [
            {"name": name, "value": float(v), "standard_error": float(e), "prior": float(p)}
            for name, v, e, p in zip(fit.base.names, fit.beta, fit.standard_error, fit.beta_prior)],
            "condition_number": fit.condition, "consistency": fit.consistency, "converged": fit.converged,
            "notes": fit.notes,
            "sigma": fit.sigma.tolist(), "units": ["N m" if r else "N" for r in chain.params.revolute > 0],
            "training_rms": {"nominal": (_rms(chain.inverse_dynamics(q, qd, qdd) + nominal_offsets - tau) if args.offsets
                                         else fit.rms_before.tolist()), "identified": fit.rms_after.tolist()},
            "torque_offsets": [{"joint": name, "value": float(v), "standard_error": float(e)}
                               for name, v, e in zip(chain.joint_names, fit.offsets, fit.offset_standard_error)],
            "coulomb_velocity": {link.joint: float(link.coulomb_velocity) for link in fit.spec.links}}
        if choice is not None:
            entry["coulomb_choice"] = {"candidates": choice.candidates.tolist(),
                                       "chosen_on": "the last quarter of the training samples, each candidate fitted on the rest",
                                       "rms": {link.joint: choice.held_out_rms[:, j].tolist()
                                                        for j, link in enumerate(arm_spec.links)}}
        if held_out:
            vq, vqd, vqdd, vtau = _stack(held_out[arm_spec.name])
            entry["held_out_samples"] = int(vq.shape[0])
            entry["validation_rms"] = {"nominal": _rms(chain.inverse_dynamics(vq, vqd, vqdd) + nominal_offsets - vtau),
                                       "identified": _rms(identified.inverse_dynamics(vq, vqd, vqdd) + fit.offsets - vtau),
                                       "torque": _rms(vtau)}
        report["arms"][arm_spec.name] = entry
        first = training[arm_spec.name][0]
        plots[arm_spec.name] = (first.t - first.t[0], first.tau, chain.inverse_dynamics(first.q, first.qd, first.qdd),
                                identified.inverse_dynamics(first.q, first.qd, first.qdd) + fit.offsets, list(chain.joint_names),
                                entry["units"])
        said = entry.get("validation_rms", entry["training_rms"])
        where = "held out" if held_out else "training"
        print(f"arm {arm_spec.name}: {fit.base.count} base parameters, condition {fit.condition:.0f} (of the recorded "
              f"data's weighted base regressor), {fit.consistency}; "
              f"RMS torque error ({where}) nominal {np.array2string(np.asarray(said['nominal']), precision=4)} → "
              f"identified {np.array2string(np.asarray(said['identified']), precision=4)} [N m | N]")
        undetermined = [name for name, v, e in zip(chain.joint_names, fit.offsets, fit.offset_standard_error)
                        if args.offsets and abs(v) < 2.0 * e]
        if undetermined:
            note = (f"the torque offsets of {', '.join(undetermined)} are not determined by the data (smaller than twice "
                    "their standard error): the motion hardly varies those joints' gravity torques, so offset and "
                    "model trade against each other; record a motion that does, or fit without --offsets")
            entry["notes"] = [*entry["notes"], note]
            fit.notes.append(note)
        if args.offsets:
            print(f"  torque offsets {np.array2string(fit.offsets, precision=4)} ± "
                  f"{np.array2string(fit.offset_standard_error, precision=4)} [N m | N]: a calibration of the measured "
                  "torques (the figures compare model + offset with them), not in the model, never fed forward")
        for note in fit.notes:
            print(f"  note: {note}")
        if fit.condition > CONDITION_WARNING:
            print(f"  note: condition number {fit.condition:.3g}: the recordings hardly excite some base parameters "
                  "(their standard errors in the report say which); an excitation run (lagrange-excite) fixes that")
        torque = np.asarray(_rms(_stack(held_out[arm_spec.name] if held_out else training[arm_spec.name])[3]))
        unexplained = [f"{name} ({after / scale:.0%})" for name, after, scale in
                       zip(chain.joint_names, said["identified"], torque) if after > UNEXPLAINED * scale]
        if unexplained:
            note = (f"the identified model's residual is above {UNEXPLAINED:.0%} of the {where} RMS torque on "
                    f"{', '.join(unexplained)}: do these torques belong to these joints (--effort-joints)? does the "
                    "model miss something (a payload, a spring, a transmission)?")
            entry["notes"] = [*entry["notes"], note]
            print(f"  note: {note}")
        worse = worse_than_input(np.asarray(said["nominal"]), np.asarray(said["identified"]), torque,
                                 list(chain.joint_names))
        if worse:
            return fail(f"arm {arm_spec.name}: the identified model predicts the {where} torques worse than the input "
                        f"model ({worse}): nothing written")
        fitted_arms.append(fit.spec)
        if args.offsets:
            torque_offsets.update(zip(chain.joint_names, map(float, fit.offsets)))
    with stop_on_signals_once(raise_stopped=False) as late:  # from here the files are written whole
        try:
            identified_spec = replace(spec, arms=tuple(fitted_arms))
            comment = (f"{spec.name}: every dynamic parameter fitted by lagrange-identify to "
                       f"{', '.join(str(b) for b in args.bags)}")
            urdf_file = urdf_file_of(args.model) if args.model else None
            if args.out.suffix.lower() == ".urdf":
                from lagrange_dynamics.urdf import spec_to_urdf
                text = spec_to_urdf(identified_spec)
                args.out.write_text(text.replace("?>", f"?>\n<!-- {comment} -->", 1), encoding="utf-8")
                path = args.out
                if torque_offsets:
                    print("  note: a URDF has no place for the torque offsets: they are in the report only "
                          "(a YAML --out carries them as its calibration)")
            elif urdf_file is not None:  # the user's URDF stays theirs: the fitted numbers beside it
                path = write_urdf_overrides_yaml(identified_spec, urdf_file, args.out, comment=comment,
                                                 torque_offsets=torque_offsets)
            else:
                path = write_device_yaml(identified_spec, args.out, comment=comment, torque_offsets=torque_offsets)
        except LagrangeError as exc:
            return fail(f"--out {args.out}: {exc}; --out NAME.urdf writes the model as URDF, and with --model "
                        "naming a URDF file --out NAME.yaml writes the URDF's name and the fitted parameters")
        except OSError as exc:
            return fail(f"--out {args.out}: {exc}")
        try:
            report_path.write_text(json.dumps(report, indent=2))
            _plot(plot_path, plots)
        except OSError as exc:
            return fail(f"{exc} (the model {path} is written; the report and plot are not)")
        print(f"written: {path}, {report_path}, {plot_path}")
        return 128 + late() if late() is not None else 0


def _plot(path: Path, plots: dict) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    n = max(len(p[4]) for p in plots.values())
    fig, axes = plt.subplots(n, len(plots), figsize=(6 * len(plots), 1.8 * n), squeeze=False, sharex="col",
                             layout="constrained")
    for c, (arm, (t, measured, nominal, identified, names, units)) in enumerate(plots.items()):
        for k, name in enumerate(names):
            ax = axes[k, c]
            ax.plot(t, measured[:, k], lw=0.8, color="black", label="measured")
            ax.plot(t, nominal[:, k], lw=0.8, ls="--", color="tab:orange", label="nominal model")
            ax.plot(t, identified[:, k], lw=0.8, color="tab:blue", label="identified model")
            ax.set_ylabel(f"{name} [{units[k]}]", fontsize=7)
            ax.grid(alpha=0.3)
        axes[-1, c].set_xlabel("time [s]", fontsize=8)
        axes[0, c].set_title(f"{arm}: torque, the first training recording", fontsize=9)
    axes[0, 0].legend(fontsize=7)
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
