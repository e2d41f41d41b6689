"""``lagrange-identify``: every dynamic parameter of a model fitted to recorded motion with torques.

    lagrange-identify BAG... --model M --out identified.yaml [--validate BAG...] [--cutoff 10]
                      [--trim 0.5] [--topic /joint_states] [--report report.json] [--plot fit.png]

Reads each bag's JointStates (an MCAP file, a rosbag2 directory or a ``.db3``): position,
velocity where there is one, effort (the drives' torque). Per arm, every bag is filtered and
differentiated on its own (:mod:`lagrange_dynamics.identification.motion`: zero-phase Butterworth
at ``--cutoff``, q̈ by central differences, ``--trim`` s dropped at each end), the samples are
stacked and the base parameters fitted (:mod:`lagrange_dynamics.identification.dynamic`:
weighted least squares, standard errors, a physically consistent model). Writes the model as
YAML (never over a file), a report (JSON: the base parameters by name with their standard errors,
the condition number, RMS per joint on the training bags and on ``--validate`` bags, nominal
against identified) and a plot of measured against predicted torque. Exit 0 written; 2 for
anything that stops it, named.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from lagrange_dynamics.errors import LagrangeError

JOINT_STATE = "sensor_msgs/msg/JointState"

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lagrange-identify", description=__doc__.splitlines()[0].split(": ", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[2:]))
    parser.add_argument("bags", nargs="+", type=Path, help="the training recordings")
    parser.add_argument("--model", help="the model to start from (YAML or URDF; default: the first bag's "
                                        "/robot_description, else config/master_arm.yaml)")
    parser.add_argument("--out", type=Path, required=True, help="the identified model (YAML) to write; not overwritten")
    parser.add_argument("--validate", nargs="*", type=Path, default=[], help="held-out recordings to predict")
    parser.add_argument("--topic", default="/joint_states", help="the JointState topic (default %(default)s)")
    parser.add_argument("--cutoff", type=float, default=10.0, help="the filters' cut-off [Hz] (default %(default)g)")
    parser.add_argument("--trim", type=float, default=0.5, help="seconds dropped at each end of a bag (default %(default)g)")
    parser.add_argument("--report", type=Path, help="the report (JSON; default: beside --out, <stem>_report.json)")
    parser.add_argument("--plot", type=Path, help="measured against predicted torque (PNG; default <stem>_fit.png)")
    return parser


def _load(paths, topic: str, device, cutoff: float, trim: float) -> dict[str, list]:
    """Per arm, the estimated motion of each bag."""
    from tqdm import tqdm

    from lagrange_dynamics.codecs.bag import BagSource
    from lagrange_dynamics.identification.joint_samples import arm_samples, read_joint_states
    from lagrange_dynamics.identification.motion import estimate_motion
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
        finally:
            source.close()
        for arm, chain in device.arms.items():
            samples = arm_samples(decoded, chain.joint_names)
            if samples.non_finite:
                drop = f"{samples.non_finite} messages with a non-finite value dropped (the first: {samples.first_non_finite})"
                if samples.t.size == 0:
                    raise LagrangeError(f"{path}: arm '{arm}': {drop}: nothing left")
                print(f"{path}: arm '{arm}': {drop}; the filter bridges the gaps", flush=True)
            if samples.t.size == 0:
                why = f"{samples.no_effort} messages name them but carry no efforts" if samples.no_effort \
                    else "no message names all of them"
                raise LagrangeError(f"{path}: arm '{arm}': joints {list(chain.joint_names)}: {why}")
            if not np.any(samples.effort):
                raise LagrangeError(f"{path}: arm '{arm}': every effort is zero: the recording carries no torques")
            try:
                out[arm].append(estimate_motion(samples.t, samples.q, samples.qd, samples.effort, cutoff, trim))
            except LagrangeError as exc:
                raise LagrangeError(f"{path}: arm '{arm}': {exc}") from None
    return out


def _stack(motions) -> tuple[np.ndarray, ...]:
    return tuple(np.concatenate([getattr(m, name) for m in motions]) for name in ("q", "qd", "qdd", "tau"))


def _rms(error: np.ndarray) -> list[float]:
    return np.sqrt((error ** 2).mean(axis=0)).tolist()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    def fail(message: str) -> int:
        print(f"lagrange-identify: {message}", file=sys.stderr)
        return 2

    report_path = args.report or args.out.with_name(args.out.stem + "_report.json")
    plot_path = args.plot or args.out.with_name(args.out.stem + "_fit.png")
    for flag, path in (("--out", args.out), ("--report", report_path), ("--plot", plot_path)):
        if path.exists():
            return fail(f"{flag} {path}: exists already (not overwritten)")
    from lagrange_dynamics.dynamics.chain import Chain
    from lagrange_dynamics.dynamics.device import Device
    from lagrange_dynamics.identification.dynamic import fit_dynamics
    from lagrange_dynamics.model_export import write_device_yaml
    try:
        from lagrange_dynamics.codecs.bag import BagSource
        from lagrange_dynamics.replay.model_choice import choose_model
        with BagSource(args.bags[0]) as first:
            choice = choose_model(first, args.model)
        spec = choice.device.spec
        device = Device(spec)
        print(f"model: {device!r} from {choice.source}")
        training = _load(args.bags, args.topic, device, args.cutoff, args.trim)
        held_out = _load(args.validate, args.topic, device, args.cutoff, args.trim) if args.validate else {}
    except LagrangeError as exc:
        return fail(str(exc))
    report = {"model": choice.source, "training": [str(b) for b in args.bags],
              "validation": [str(b) for b in args.validate], "cutoff_hz": args.cutoff, "trim_s": args.trim, "arms": {}}
    fitted_arms, plots = [], {}
    for arm_spec in spec.arms:
        chain = device.arms[arm_spec.name]
        q, qd, qdd, tau = _stack(training[arm_spec.name])
        print(f"arm {arm_spec.name}: {q.shape[0]} samples from {len(args.bags)} recording(s) at "
              f"{training[arm_spec.name][0].rate_hz:.0f} Hz, fitting ...", flush=True)
        from tqdm import tqdm
        with tqdm(total=q.shape[0], unit="sample", desc=f"fit {arm_spec.name}", disable=not sys.stderr.isatty()) as bar:
            fit = fit_dynamics(arm_spec, q, qd, qdd, tau, progress=lambda k: bar.update(k - bar.n))
        identified = Chain(fit.spec)
        entry = {"samples": int(q.shape[0]), "base_parameters": [
            {"name": name, "value": float(v), "standard_error": float(e), "prior": float(p)}
            for name, v, e, p in zip(fit.base.names, fit.beta, fit.standard_error, fit.beta_prior)],
            "condition_number": fit.condition, "consistency": fit.consistency, "notes": fit.notes,
            "sigma": fit.sigma.tolist(), "units": ["N m" if r else "N" for r in chain.params.revolute > 0],
            "training_rms": {"nominal": fit.rms_before.tolist(), "identified": fit.rms_after.tolist()}}
        if held_out:
            vq, vqd, vqdd, vtau = _stack(held_out[arm_spec.name])
            entry["validation_rms"] = {"nominal": _rms(chain.inverse_dynamics(vq, vqd, vqdd) - vtau),
                                       "identified": _rms(identified.inverse_dynamics(vq, vqd, vqdd) - vtau),
                                       "torque": _rms(vtau)}
        report["arms"][arm_spec.name] = entry
        first = training[arm_spec.name][0]
        plots[arm_spec.name] = (first.t - first.t[0], first.tau, chain.inverse_dynamics(first.q, first.qd, first.qdd),
                                identified.inverse_dynamics(first.q, first.qd, first.qdd), list(chain.joint_names),
                                entry["units"])
        said = entry.get("validation_rms", entry["training_rms"])
        where = "held out" if held_out else "training"
        print(f"arm {arm_spec.name}: {fit.base.count} base parameters, condition {fit.condition:.0f}, {fit.consistency}; "
              f"RMS torque error ({where}) nominal {np.array2string(np.asarray(said['nominal']), precision=4)} → "
              f"identified {np.array2string(np.asarray(said['identified']), precision=4)} [N m | N]")
        for note in fit.notes:
            print(f"  note: {note}")
        if fit.rms_after.sum() > fit.rms_before.sum():
            return fail(f"arm {arm_spec.name}: the identified model fits the recordings worse than the input model "
                        f"(RMS {fit.rms_after.sum():.4g} against {fit.rms_before.sum():.4g} N m | N over the joints): "
                        "nothing written")
        fitted_arms.append(fit.spec)
    try:
        path = write_device_yaml(replace(spec, arms=tuple(fitted_arms)), args.out,
                                 comment=f"{spec.name}: every dynamic parameter fitted by lagrange-identify to "
                                         f"{', '.join(str(b) for b in args.bags)}")
    except (LagrangeError, OSError) as exc:
        return fail(f"--out {args.out}: {exc}")
    report_path.write_text(json.dumps(report, indent=2))
    _plot(plot_path, plots)
    print(f"written: {path}, {report_path}, {plot_path}")
    return 0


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
