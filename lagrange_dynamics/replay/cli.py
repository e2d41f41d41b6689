"""``lagrange-replay``: torques for every joint state of a recorded bag, as tables, files and plots.

    lagrange-replay BAG [--model M.yaml|M.urdf] [--arm NAME:BASE:TIP] [--gravity GX GY GZ]
                        [--state-source setpoint|measured] [--mcap OUT.mcap] [--csv OUT.csv] [--plot OUT.png]
    lagrange-replay BAG.mcap --recover FIXED.mcap      # a killed recording → a complete file

BAG is a rosbag2 directory (.mcap or .db3), a bare .mcap or a bare .db3. The model: --model,
else the one the recording carries (the node's ~/model, else a URDF on /robot_description); a bag
without one is refused unless --model is given. Exit status: 0 done;
1 the bag broke off (what was read is reported and written); 2 bad input; 128 + the signal when
stopped by SIGINT, SIGTERM or SIGHUP (what was replayed is reported and written, the files complete).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from lagrange_dynamics.errors import LagrangeError, RecordingError, ReplayError
from lagrange_dynamics.feedforward import STATE_SOURCES, FeedforwardController
from lagrange_dynamics.feedforward.compensation import CompensationGains
from lagrange_dynamics.outputs import add_force_argument, claim_outputs, existing_outputs, input_refusal
from lagrange_dynamics.recording import recover_mcap
from lagrange_dynamics.recording.block_writer_process import BlockWriterProcess
from lagrange_dynamics.codecs.bag import BagSource
from lagrange_dynamics.replay.engine import ReplayCounts, ReplaySettings, replay_chunks
from lagrange_dynamics.codecs.float64_array_cdr import EffortCommandEncoder
from lagrange_dynamics.codecs.joint_state_cdr import JointStateEncoder
from lagrange_dynamics.replay.model_choice import choose_model
from lagrange_dynamics.replay.plot import TorquePlot
from lagrange_dynamics.replay.report import TorqueStatistics
from lagrange_dynamics.stopping import stop_on_signals_once
from lagrange_dynamics.cli.chain_arguments import add_chain_arguments, chain_arguments
from lagrange_dynamics.urdf import locked_joints_line

__all__ = ["main"]

PLAIN_HELP = """Torques for every joint state of a recorded bag, as tables, files and plots.

BAG is a rosbag2 directory (.mcap or .db3), a bare .mcap or a bare .db3. The model: --model, else
the one the recording carries (the node's ~/model, else a URDF on /robot_description); a bag without
one is refused unless --model is given. Exit status: 0 done;
1 the bag broke off (what was read is reported and written); 2 bad input; 128 + the signal when
stopped (Ctrl-C, SIGTERM, SIGHUP: what was replayed is reported and written, the files complete).

  lagrange-replay BAG.mcap --recover FIXED.mcap   copies the readable part of a killed recording"""


# The node publishes ~/torques and ~/effort_commands reliable, keep-last 10 (rosbag2's spelling of that QoS).
TORQUES_QOS = """- history: keep_last
  depth: 10
  reliability: reliable
  durability: volatile
  deadline: {sec: 9223372036, nsec: 854775807}
  lifespan: {sec: 9223372036, nsec: 854775807}
  liveliness: automatic
  liveliness_lease_duration: {sec: 9223372036, nsec: 854775807}
  avoid_ros_namespace_conventions: false
"""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lagrange-replay", description=PLAIN_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="rosbag2 directory, .mcap or .db3 file")
    p.add_argument("--model", help="device model, YAML or URDF (default: the one the recording carries: the node's "
                                   "~/model, else the URDF on /robot_description; required for a bag without one)")
    add_chain_arguments(p)
    p.add_argument("--gravity", type=float, nargs=3, metavar=("GX", "GY", "GZ"),
                   help="gravity [m/s²] in the model's root frame, instead of the model's")
    p.add_argument("--state-source", choices=STATE_SOURCES, default="setpoint", help="as the node's parameter")
    p.add_argument("--setpoint-timeout", type=float, default=0.1, help="as the node's parameter [s]")
    p.add_argument("--state-timeout", type=float, default=0.05, help="as the node's parameter [s]")
    p.add_argument("--torque-scale", type=float, default=1.0, help="as the node's parameter (for the commands)")
    p.add_argument("--limit-margin", type=float, default=0.05, help="as the node's parameter")
    p.add_argument("--mode", choices=("feedforward", "compensation"), default="feedforward",
                   help="as the node's parameter: compensation replays a hand controller's recording")
    p.add_argument("--gains", type=float, nargs=4, default=[1.0, 0.0, 0.0, 0.0], metavar=("G", "F", "C", "I"),
                   help="compensation gains: gravity, friction, Coriolis, inertia (the compensation_* parameters)")
    p.add_argument("--friction-band", type=float, default=0.01, help="as the node's parameter [rad/s | m/s]")
    p.add_argument("--acceleration-cutoff-hz", type=float, default=20.0, help="as the node's parameter [Hz]")
    p.add_argument("--wrench-timeout", type=float, default=0.1, help="as the node's parameter [s]")
    p.add_argument("--force-feedback-scale", type=float, default=1.0, help="as the node's parameter")
    p.add_argument("--stamp-check", choices=("auto", "on", "off"), default="auto",
                   help="refuse joint states whose stamp is older than --state-timeout at their log time, as the "
                        "node's check_state_stamps; auto: on for the node's own recordings (the bag has its "
                        "~/torques), off for other bags (their log time is another recorder's clock)")
    p.add_argument("--joint-states-topic", default="/joint_states")
    p.add_argument("--trajectory-topic", default="/feedforward/joint_trajectory",
                   help="setpoints; a bag without it replays as gravity compensation")
    p.add_argument("--output-topic", default="/feedforward/torques", help="topic name in the --mcap output")
    p.add_argument("--mcap", type=Path, help="write the torques as sensor_msgs/JointState (the node's ~/torques) and the commands "
                        "as std_msgs/Float64MultiArray (its ~/effort_commands), the watchdog's zeros included")
    p.add_argument("--csv", type=Path, help="write time, torques, positions and velocities per joint")
    p.add_argument("--plot", type=Path, help="write a PNG of torque over time per joint, extremes marked")
    p.add_argument("--chunk", type=int, default=50_000, help="joint states per batch (memory bound)")
    p.add_argument("--stepped", action="store_true",
                   help="one recorded input at a time through the node's own controller (slower; what a "
                        "trigger: timer recording always uses)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    p.add_argument("--recover", type=Path, metavar="OUT", help="copy the readable part of a cut-short MCAP to OUT")
    add_force_argument(p)
    return p


def _new_file(path: Path, what: str):
    try:  # claimed by claim_outputs before the run: existing only if made meanwhile
        return open(path, "x", encoding="utf-8")
    except FileExistsError:
        raise ReplayError(f"--{what} {path}: exists already, not overwritten (another name, or --force)") from None
    except OSError as exc:
        raise ReplayError(f"{path}: cannot create: {exc.strerror or exc}") from None


class _Outputs:
    """The files asked for, written chunk by chunk and always closed complete."""

    def __init__(self, args, names: list[str]) -> None:
        self.names = names
        self.mcap = self.csv = None
        self.written: list[Path] = []
        if args.mcap is not None:
            try:  # on the other core: writing is the largest stage of a long replay
                self.mcap = BlockWriterProcess(args.mcap, engine="fastest")  # published at its log time
            except RecordingError as exc:
                raise ReplayError(str(exc)) from None
            self.mcap.add_topic(args.output_topic, "sensor_msgs/msg/JointState", TORQUES_QOS)
            self.topic, self.encoder = args.output_topic, JointStateEncoder(names)
            # what the robot received, as the node sends it: ~/effort_commands beside ~/torques
            self.command_topic = f"{args.output_topic.rsplit('/', 1)[0]}/effort_commands"
            self.mcap.add_topic(self.command_topic, "std_msgs/msg/Float64MultiArray", TORQUES_QOS)
            self.commands = EffortCommandEncoder(len(names))
            self.written.append(args.mcap)
        if args.csv is not None:
            self.csv = _new_file(args.csv, "csv")
            header = ["time_s"] + [f"{j}.effort" for j in names] + [f"{j}.position" for j in names] + \
                     [f"{j}.velocity" for j in names] + [f"{j}.command" for j in names]
            self.csv.write(",".join(header) + "\n")
            self.written.append(args.csv)

    def add(self, chunk, t0: int) -> None:
        """Raises: ReplayError: an output could not be written."""
        if self.mcap is not None:
            try:
                self.mcap.write_block(self.topic, self.encoder.encode_block(chunk.stamp_ns, chunk.q, chunk.qd,
                                                                            chunk.effort), chunk.stamp_ns)
                self.mcap.write_block(self.command_topic, self.commands.encode_block(chunk.command), chunk.stamp_ns)
            except RecordingError as exc:
                raise ReplayError(str(exc)) from None
        if self.csv is not None:
            table = np.column_stack([(chunk.stamp_ns - t0) * 1e-9, chunk.effort, chunk.q, chunk.qd, chunk.command])
            np.savetxt(self.csv, table, delimiter=",", fmt="%.17g")  # round-trip exact

    def close(self) -> None:
        """Close every output. Raises: ReplayError: the MCAP file could not be finished."""
        if self.csv is not None:
            self.csv.close()
        if self.mcap is not None:
            try:
                self.mcap.finish()
            except RecordingError as exc:
                raise ReplayError(str(exc)) from None


def _stamp_check(args, source: BagSource) -> bool:
    if args.stamp_check != "auto":
        return args.stamp_check == "on"
    return args.output_topic in source.topics  # the node's recording: its log time is the node's clock


def _recover(args) -> int:
    try:
        report = recover_mcap(args.bag, args.recover)
    except RecordingError as exc:
        print(f"lagrange-replay: {exc}", file=sys.stderr)
        return 2
    topics = ", ".join(f"{t}: {c}" for t, c in sorted(report.per_topic.items())) or "none"
    state = "complete" if report.stopped_by is None else f"cut short ({report.stopped_by})"
    print(f"{args.bag}: {state}; recovered {report.messages} messages into {args.recover} ({topics})")
    return 0


def main(argv: list[str] | None = None) -> int:
    with stop_on_signals_once(raise_stopped=False) as stopped:  # the loop ends after a whole chunk
        return _main(argv, stopped)


def _main(argv: list[str] | None, stopped: Callable[[], int | None]) -> int:
    args = _parser().parse_args(argv)
    asked = [("--recover", args.recover), ("--mcap", args.mcap), ("--csv", args.csv), ("--plot", args.plot)]
    inputs = [args.bag, *([Path(args.model)] if args.model else [])]
    # before any work, so that a long replay never fails at its end on a name; --force removes only
    # once everything else is validated (below), so that a refused run leaves the old outputs
    refusal = input_refusal(asked, inputs) or (None if args.force else existing_outputs(asked))
    if refusal is not None:
        print(f"lagrange-replay: {refusal}", file=sys.stderr)
        return 2
    if args.recover is not None:
        refusal = claim_outputs(asked, args.force, inputs=inputs)
        if refusal is not None:
            print(f"lagrange-replay: {refusal}", file=sys.stderr)
            return 2
        return _recover(args)
    if args.chunk < 1:
        print("lagrange-replay: --chunk must be ≥ 1", file=sys.stderr)
        return 2
    try:
        arms, locked = chain_arguments(args)
        source = BagSource(args.bag)
        choice = choose_model(source, args.model, args.gravity, arms, locked,
                              node_name=args.trajectory_topic.rsplit("/", 1)[0] or "/")
    except LagrangeError as exc:
        print(f"lagrange-replay: {exc}", file=sys.stderr)
        return 2
    device = choice.device
    print(f"model: {device!r} from {choice.source}")
    locked = locked_joints_line(device)
    if locked:
        print(locked)
    names = list(device.joint_names)
    try:
        gains = CompensationGains(*args.gains, friction_band=args.friction_band, cutoff_hz=args.acceleration_cutoff_hz)
    except ValueError as exc:
        print(f"lagrange-replay: --gains/--friction-band/--acceleration-cutoff-hz: {exc}", file=sys.stderr)
        return 2
    settings = ReplaySettings(args.state_source, args.setpoint_timeout, args.joint_states_topic,
                              args.trajectory_topic, args.chunk, torque_scale=args.torque_scale,
                              limit_margin=args.limit_margin, state_timeout=args.state_timeout,
                              check_state_stamps=_stamp_check(args, source), mode=args.mode, gains=gains,
                              wrench_topic_prefix=args.trajectory_topic.rsplit("/", 1)[0] or "/",
                              wrench_timeout=args.wrench_timeout, force_feedback_scale=args.force_feedback_scale,
                              node_name=args.trajectory_topic.rsplit("/", 1)[0] or "/", stepped=args.stepped)
    try:
        FeedforwardController.check_settings(setpoint_timeout=args.setpoint_timeout, state_timeout=args.state_timeout,
                                             torque_scale=args.torque_scale, limit_margin=args.limit_margin)
        FeedforwardController(device, wrench_timeout=args.wrench_timeout, force_feedback_scale=args.force_feedback_scale)
    except ValueError as exc:
        print(f"lagrange-replay: --{str(exc).split(':')[0].replace('_', '-')}: {exc}", file=sys.stderr)
        return 2
    counts = ReplayCounts()
    stats = TorqueStatistics(names, device.effort_limit, ["N m" if r else "N" for r in device.revolute])
    plot = TorquePlot(names, device.effort_limit, source.start_ns, source.end_ns,
                      units=device.units(-1)) if args.plot else None
    failure: ReplayError | None = None
    refusal = claim_outputs(asked, args.force, inputs=inputs)  # everything is valid: now --force removes
    if refusal is not None:
        print(f"lagrange-replay: {refusal}", file=sys.stderr)
        return 2
    try:
        outputs = _Outputs(args, names)
    except ReplayError as exc:
        print(f"lagrange-replay: {exc}", file=sys.stderr)
        return 2
    total = source.topics.get(args.joint_states_topic)
    from tqdm import tqdm
    progress = tqdm(total=total.count if total else None, unit="states", disable=args.no_progress or not sys.stderr.isatty(),
                    file=sys.stderr)
    try:
        for chunk in replay_chunks(source, device, settings, counts):
            stats.add(chunk.stamp_ns, chunk.effort)
            outputs.add(chunk, stats.first_ns or 0)
            if plot is not None:
                plot.add(chunk.stamp_ns, chunk.effort)
            progress.update(len(chunk.stamp_ns))
            if stopped() is not None:
                break
    except ReplayError as exc:
        failure = exc
    finally:
        progress.close()
        try:
            outputs.close()
        except ReplayError as exc:
            failure = failure or exc
        source.close()
    if stats.count and plot is not None:
        outputs.written.append(plot.save(args.plot, stats, f"{Path(args.bag).name}: {args.state_source} mode, "
                                                           f"model {device.name}"))
    _report(args, source, counts, stats, outputs.written)
    if stopped() is not None:
        done = (f"after {counts.states} joint states ({(stats.last_ns - stats.first_ns) * 1e-9:.3f} s); every "
                "output holds them, complete" if stats.count else "before the first joint state")
        print(f"lagrange-replay: stopped by {signal.Signals(stopped()).name} {done}", file=sys.stderr)
        return 128 + stopped()
    if failure is not None:
        print(f"lagrange-replay: {failure}", file=sys.stderr)
        if stats.count:
            print(f"lagrange-replay: replayed {counts.states} joint states before that "
                  f"({(stats.last_ns - stats.first_ns) * 1e-9:.3f} s); outputs hold them", file=sys.stderr)
            return 1
        return 2
    return 0


def _report(args, source: BagSource, counts: ReplayCounts, stats: TorqueStatistics, written: list[Path]) -> None:
    if not stats.count:
        return
    span = (stats.last_ns - stats.first_ns) * 1e-9
    rejected = ", ".join(f"{t}: {c}" for t, c in counts.rejected.items()) or "none"
    changes = f", {counts.parameter_changes} recorded parameter changes applied" if counts.parameter_changes else ""
    zeros = f", {counts.watchdog_zeros} state-watchdog zero commands" if counts.watchdog_zeros else ""
    if counts.watchdog_arm_stops:
        zeros += f", {counts.watchdog_arm_stops} state-watchdog stops of one arm"
    if counts.stop_zeros:
        zeros += f", {counts.stop_zeros} zero commands of the node's stop events (exit, failed cycle)"
    print(f"{source.path}: {counts.states} joint states over {span:.3f} s{zeros}, {counts.trajectories} "
          f"trajectories{changes}, state_source {args.state_source} at the start; rejected: {rejected}")
    for reason in counts.reasons:
        print(f"  rejected {reason}")
    print(stats.table())
    for path in written:
        print(f"wrote {path}")
