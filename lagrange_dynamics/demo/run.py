"""The closed-loop demo: simulated device + setpoint source (+ feedforward node), twice, over DDS.

Run A: ``lagrange_device_sim``, ``lagrange_setpoint_source`` and ``lagrange_feedforward_node`` (recording an MCAP) as
processes; run B: the same without the feedforward node (the device's PD loop alone). A monitor
in this process records the device's joint states; the tracking error is q − q_d(t) against the
analytic motion. The motion starts only once every process is ready: the setpoint source holds
q0 (``start_ns: -1``) until the device and the node report its windows (their diagnostics'
``setpoint_age_s``) and the device has held its rate for SETTLED_S; then the monitor sets the start
LEAD_S ahead (a parameter call), so a slow start-up or a late DDS match delays the run instead of
spoiling it (READY_TIMEOUT_S at most). Then a report per joint (RMS and max error, both runs, the factor), a JSON
summary and a PNG (tracking error and torque per joint).

Every printed figure can be recomputed from the files alone (issue 28 point 5): each run's
monitor writes ``<run>_monitor.mcap`` (the device's /joint_states as the monitor got them, logged at
their stamps, and every /diagnostics message at its receipt, the device's rate among them);
``summary.json`` holds each run's motion start and scored window [ns], the window its device rate
is averaged over, and the motion's parameters (q_d(t) by the formula in ``demo/setpoints.py``).

A factor is only a measurement when both runs were healthy: :func:`run_health` checks each run
for missing device states, a simulated device that fell behind its rate (its own diagnostics),
gaps longer than the device's command watchdog, commands the device dropped or never got, the
node's zero commands and its WARN/ERROR diagnostics during the motion.
A degraded run is reported as such, with its reasons, and no factor is printed (exit 1).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lagrange_dynamics.demo.processes import demo_env, spawn_node
from lagrange_dynamics.demo.setpoints import SumOfSines
from lagrange_dynamics.demo.sim_node import HOME, RATE_HELD
from lagrange_dynamics.dynamics.device import Device

__all__ = ["DemoOptions", "RunRecord", "run_demo"]

READY_TIMEOUT_S = 60.0  # processes started and matched over DDS (2-3 s idle; a busy machine: 10 s and more)
LEAD_S = 2.0  # from "ready" to the motion's start: the PD loop rests at q0 (health is judged from 1 s before it)
SETTLED_S = 1.0  # ready also needs the device's windows healthy for this long (start-up transients are over)
# A start-up transient seen here (2026-12-18): about 3 s after the node starts, the device's reliable
# joint_states publish waited 333 ms inside Fast DDS in 12 of 40 runs (cause not isolated:
# doc/ecosystem_notes.md), and the device then dropped ~150 steps.
SETTLE_S = 0.5  # the first half second of motion is not scored (fade-in)
NO_SETPOINT = "no fresh setpoint"  # the node's diagnostics (feedforward/controller.py): it lacked the motion
# The simulated device runs at 1 kHz, the rate haptic devices run at, as a real device's loop does:
# SCHED_FIFO (DEVICE_PRIORITY; where the OS refuses, it says so in its log and runs at normal
# priority). Measured beside the node and the recorder on the 2-core machine (2026-12-17, the compiled
# kernel): 977-989 states/s at priority 30, 938-954 without. Before the compiled kernel the Python RK4
# took 88-99 % of a core at 1 kHz and the demo ran it at 250 Hz.
DEVICE_RATE_HZ = 1000.0
DEVICE_PRIORITY = 30
START_RETRY_S = 0.6  # the start's SetParameters asked again after this long without an answer (LEAD_S ahead)
COMMAND_TIMEOUT_S = 0.05  # lagrange_device_sim's default command_timeout: older feedforward is dropped
# No thread_priority for the node here: measured on the 2-core machine, a SCHED_FIFO node starved the
# simulated device beside it (870 instead of ~2000 device states in 2.5 s): the demo's load is its own.


@dataclass
class DemoOptions:
    """What the demo runs (see ``lagrange-demo --help``)."""

    model_file: str
    out: Path
    duration: float = 10.0
    feedforward: bool = True
    mass_error: float = 0.1
    payload_kg: float = 0.05
    state_source: str = "setpoint"
    device_rate_hz: float = DEVICE_RATE_HZ


@dataclass
class RunRecord:
    """What the monitor saw in one run: stamps (N,) [ns], q (N, n), applied torque (N, n)."""

    name: str
    stamp_ns: list[int] = field(default_factory=list)
    q: list[list[float]] = field(default_factory=list)
    applied: list[list[float]] = field(default_factory=list)
    commands: list[tuple[int, list[float]]] = field(default_factory=list)
    device_rates: list[tuple[int, float, float, int]] = field(default_factory=list)
    """The simulator's diagnostics: (receipt time [ns], window [s], states/s published, steps dropped)."""
    ready: dict[str, bool] = field(default_factory=dict)
    """Who has reported the setpoint source's windows: "device" (its PD target), "node" (states and setpoints)."""
    ready_s: float = math.nan
    """Seconds from spawning the processes until every one of them was ready."""
    device_healthy_since: int | None = None
    """Receipt time [ns] of the first of the device's latest run of healthy windows (None: the last was not)."""
    diagnostics_raw: list[tuple[int, bytes]] = field(default_factory=list)
    """Every /diagnostics message the monitor got: (receipt time [ns], CDR bytes), for its recording."""


def _one_run(options: DemoOptions, name: str, with_feedforward: bool, env: dict) -> tuple[RunRecord, int, Path | None]:
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from rclpy.experimental import EventsExecutor
    from rclpy.parameter import Parameter
    from rcl_interfaces.srv import SetParameters
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)  # the demo's own: cli/demo.py
    node = rclpy.create_node(f"demo_monitor_{name}", context=context)
    record = RunRecord(name, ready={"device": False, **({"node": False} if with_feedforward else {})})

    raws: list[bytes] = []  # the bytes only: the monitor must keep up with the device (decoded in bulk later)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(JointState, "/joint_states", raws.append, qos, raw=True)
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda msg: _on_diagnostics(node, record, msg), 50)
    set_start = node.create_client(SetParameters, "/setpoint_source/set_parameters")
    common = {"model_file": options.model_file}
    trajectory_topic = "/feedforward/joint_trajectory"
    spawned = time.monotonic()
    processes = [
        spawn_node("lagrange_device_sim", {**common, "mass_error": options.mass_error, "payload_kg": options.payload_kg,
                              "rate_hz": options.device_rate_hz, "thread_priority": DEVICE_PRIORITY,
                              "diagnostics_period": 0.5},
               {"effort_commands": "/feedforward/effort_commands", "joint_trajectory": trajectory_topic}, env,
               options.out / f"{name}_device_sim.log"),
        spawn_node("lagrange_setpoint_source", {**common, "start_ns": -1}, {"joint_trajectory": trajectory_topic}, env,
               options.out / f"{name}_setpoint_source.log"),
    ]
    recording = None
    if with_feedforward:
        recording = options.out / "recording.mcap"
        processes.append(spawn_node("lagrange_feedforward_node", {**common, "record_path": str(recording),
                                                     "state_source": options.state_source},
                                {}, env, options.out / f"{name}_feedforward.log"))
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    start_ns = end_ns = pending_start = None
    started = None  # the SetParameters call that starts the motion
    try:
        next_check = 0.0
        while True:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            if now < next_check:  # the monitor takes 500–1000 states a second: check the rest rarely
                continue
            next_check = now + 0.1
            if any(p.poll() is not None for p in processes):
                break
            if start_ns is None:
                settled = (record.device_healthy_since is not None
                           and node.get_clock().now().nanoseconds - record.device_healthy_since >= SETTLED_S * 1e9)
                if started is None and all(record.ready.values()) and settled and raws and set_start.service_is_ready():
                    # Everyone follows the source's (resting) windows: the motion starts LEAD_S from now.
                    record.ready_s = now - spawned
                    who = "the device and the node follow" if with_feedforward else "the device follows"
                    print(f"  ready after {record.ready_s:.1f} s ({who} the setpoint source, the device holds its "
                          f"rate): the motion starts in {LEAD_S:g} s", flush=True)
                    pending_start = node.get_clock().now().nanoseconds + int(LEAD_S * 1e9)
                    start_request = SetParameters.Request(parameters=[
                        Parameter("start_ns", Parameter.Type.INTEGER, pending_start).to_parameter_msg()])
                    started, asked_at = set_start.call_async(start_request), now
                elif started is not None and not started.done() and now - asked_at > START_RETRY_S \
                        and node.get_clock().now().nanoseconds < pending_start - int(START_RETRY_S * 1e9):
                    # a service response lost under load (Fast DDS: "failed to send response (timeout)"):
                    # the same start again (the same value: the source starts once), while it is still ahead
                    started, asked_at = set_start.call_async(start_request), now
                elif started is not None and started.done():
                    result = started.result().results[0]
                    if not result.successful:
                        raise RuntimeError(f"the setpoint source refused its start: {result.reason}")
                    start_ns, end_ns = pending_start, pending_start + int(options.duration * 1e9)
                elif now - spawned > READY_TIMEOUT_S:
                    waiting = [f"the {who} to report the setpoint source's windows"
                               for who, ready in record.ready.items() if not ready]
                    if not settled:
                        waiting.append(f"the simulated device to hold {options.device_rate_hz:g} Hz for "
                                       f"{SETTLED_S:g} s (this machine is too busy: try --device-rate 500)")
                    raise RuntimeError(f"run {name}: after {READY_TIMEOUT_S:g} s, still waiting for "
                                       f"{' and '.join(waiting) or 'the setpoint source parameter service'} (see "
                                       f"{options.out}/{name}_*.log)")
            elif node.get_clock().now().nanoseconds >= end_ns:
                break
    finally:
        failed = [p for p in processes if p.poll() is not None]
        for p in processes:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in processes:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    if failed:
        raise RuntimeError(f"{len(failed)} demo process(es) stopped early (exit {[p.returncode for p in failed]}); "
                           f"see {options.out}/{name}_*.log")
    from lagrange_dynamics.codecs.joint_state_cdr import decode_joint_states
    decoded = decode_joint_states(raws)
    rows = sorted((int(k), g, j) for g in decoded.groups for j, k in enumerate(g.rows))
    record.stamp_ns = [int(g.stamp_ns[j]) for _, g, j in rows]
    record.q = [g.position[j].tolist() for _, g, j in rows]
    record.applied = [g.effort[j].tolist() for _, g, j in rows]
    _record_monitor(options.out / f"{name}_monitor.mcap", [(int(g.stamp_ns[j]), raws[k]) for k, g, j in rows],
                    record.diagnostics_raw)
    return record, start_ns, recording


def _record_monitor(path: Path, states: list[tuple[int, bytes]], diagnostics: list[tuple[int, bytes]]) -> Path:
    """The monitor's side of a run as MCAP: /joint_states (CDR as received, logged at their stamps)
    and /diagnostics (logged at receipt): what the report's RMS errors and device rates come from."""
    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    with Ros2McapFile(path) as out:
        out.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        out.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
        for stamp, data in states:
            out.write("/joint_states", data, stamp, stamp)
        for t, data in diagnostics:
            out.write("/diagnostics", data, t, t)
    return path


def _on_diagnostics(node, record: RunRecord, msg) -> None:
    """Keep the simulated device's own account of its rate (sim_node.py's ``device_sim`` status), and
    note who has the setpoint source's windows (the device's and the node's ``setpoint_age_s``)."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.serialization import serialize_message
    record.diagnostics_raw.append((node.get_clock().now().nanoseconds, serialize_message(msg)))
    for status in msg.status:
        values = {kv.key: kv.value for kv in status.values}
        if status.name == "device_sim":
            try:
                entry = (node.get_clock().now().nanoseconds, float(values["window_s"]),
                         float(values["publish_rate_hz"]), int(values["steps_dropped"]))
            except (KeyError, ValueError):
                continue  # not our simulator's status (a foreign or malformed one): no crash, not counted
            if all(math.isfinite(v) for v in entry[1:3]):
                record.device_rates.append(entry)
                if status.level != DiagnosticStatus.OK:  # the simulator's own rule: fell behind or dropped steps
                    record.device_healthy_since = None
                elif record.device_healthy_since is None:
                    record.device_healthy_since = entry[0] - int(entry[1] * 1e9)
            record.ready["device"] = record.ready["device"] or values.get("setpoint_age_s", "never") != "never"
        elif status.name.endswith(": feedforward") and "node" in record.ready:
            record.ready["node"] = record.ready["node"] or (values.get("state_age_s", "never") != "never"
                                                            and values.get("setpoint_age_s", "never") != "never")


def _recorded_commands(path: Path) -> tuple[list[tuple[int, list[float]]], list[tuple[int, int, str]]]:
    """(log time, command) of every ~/effort_commands message in the node's recording, and
    (log time, level, message) of its diagnostics."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    commands, diagnostics = [], []
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        connections = [c for c in reader.connections if c.topic in ("/feedforward/effort_commands", "/diagnostics")]
        for c, t, raw in reader.messages(connections):
            msg = reader.deserialize(raw, c.msgtype)
            if c.topic == "/diagnostics":
                status = msg.status[0]
                diagnostics.append((t, int(status.level), status.message))
            else:
                commands.append((t, msg.data.tolist()))
    return commands, diagnostics


RUNS_COMPARABLE = 0.6  # the fewer device states one run saw, as a fraction of the other's: below, not comparable


def run_health(record: RunRecord, start_ns: int, duration: float, diagnostics=(),
               rate_hz: float = DEVICE_RATE_HZ) -> tuple[list[str], list[str]]:
    """(why the run is not a measurement, what else went wrong) over the scored window.

    ``rate_hz``: the simulated device's nominal rate [Hz].

    Degraded: fewer than 30 % of the device's nominal states seen, the simulated device below 90 %
    of its rate or dropping steps from a second before the motion to its end (its own diagnostics: a late timer integrates
    several steps under one held command, and the feedforward then lags the motion), no such
    diagnostics at all, a device stall longer than its command watchdog, or the device without a fresh
    feedforward command (its ``command_timeout`` dropped it: gaps, the node's zero commands) for
    more than 5 % of the window, or the node without a fresh setpoint during the motion (its
    diagnostics say so: it then sent gravity compensation, and a factor would credit feedforward
    for a run it did not feed). Noted only: the node's other WARN/ERROR diagnostics during the motion.
    """
    first, last = start_ns + int(SETTLE_S * 1e9), start_ns + int(duration * 1e9)
    window_s = (last - first) * 1e-9
    stamp = np.asarray(record.stamp_ns, dtype=np.int64)
    inside = stamp[(stamp >= first) & (stamp <= last)]
    problems, notes = [], []
    expected = window_s * rate_hz
    # The monitor may miss states (a Python subscriber on a loaded machine: half of them in some runs
    # here, while the node got ~90 %); fewer samples do not bias the RMS, a stalled device does.
    if inside.size < 0.3 * expected:
        problems.append(f"{record.name}: {inside.size} device states in the scored window, expected about "
                        f"{expected:.0f}")
    problems += _device_rate_problems(record, first, last, rate_hz)
    if inside.size > 1 and float(np.diff(inside).max()) * 1e-9 > COMMAND_TIMEOUT_S:
        problems.append(f"{record.name}: the device published nothing for {float(np.diff(inside).max()) * 1e-6:.0f} ms "
                        "(the simulation stalled)")
    if record.commands:
        times = np.asarray([t for t, c in record.commands if any(c)], dtype=np.int64)  # zeros give no torque
        sent = np.concatenate([[first], times[(times >= first) & (times <= last)], [last]])
        uncovered = np.clip(np.diff(sent) * 1e-9 - COMMAND_TIMEOUT_S, 0.0, None).sum()
        if uncovered > 0.05 * window_s:
            problems.append(f"{record.name}: the device had no fresh feedforward for {uncovered * 1e3:.0f} ms of "
                            f"{window_s:.1f} s (its {COMMAND_TIMEOUT_S * 1e3:.0f} ms command watchdog dropped it)")
        elif uncovered > 0:
            notes.append(f"{record.name}: the device had no fresh feedforward for {uncovered * 1e3:.0f} ms")
    for t, level, message in diagnostics:
        if first + int(1e9) <= t <= last and level > 0:  # a period that lies within the motion
            notes.append(f"{record.name}: node diagnostics {('OK', 'WARN', 'ERROR')[min(level, 2)]}: {message}")
            if NO_SETPOINT in message and NO_SETPOINT not in " ".join(problems):
                problems.append(f"{record.name}: the node had {NO_SETPOINT} during the motion (its diagnostics: "
                                f"{message[:200]}): it computed gravity compensation, not the motion's feedforward "
                                "(the setpoints did not reach it in time: a late DDS match with the setpoint "
                                "source, or a stalled source)")
    return problems, notes


def device_rate_during(record: RunRecord, first: int, last: int) -> tuple[float, int] | None:
    """(states/s published, steps dropped) by the simulated device over its diagnostics windows that
    overlap [first − 1 s − SETTLE_S, last] [ns]; None when it reported none there."""
    lo = first - int((SETTLE_S + 1.0) * 1e9)
    within = [(w, rate, dropped) for t, w, rate, dropped in record.device_rates
              if t >= lo and t - int(w * 1e9) <= last]
    if not within:
        return None
    span = sum(w for w, _, _ in within)
    return sum(w * r for w, r, _ in within) / span, sum(d for _, _, d in within)


def _device_rate_problems(record: RunRecord, first: int, last: int, rate_hz: float) -> list[str]:
    """The simulator's windows that overlap the motion, from a second before it starts (a stall
    leaves a transient the PD loop needs about that long to settle) to the end of the scored
    window: below RATE_HELD of its rate, or its simulated time jumped (dropped steps) by more than 5 %
    of the scored window in all (the budget the feedforward's gaps get too)."""
    during = device_rate_during(record, first, last)
    if during is None:
        return [f"{record.name}: the simulated device reported no rate during the motion (its diagnostics did not "
                "arrive): the run cannot be checked"]
    rate, dropped = during
    jump_s = dropped / rate_hz
    if rate < RATE_HELD * rate_hz or jump_s > 0.05 * (last - first) * 1e-9:
        lost = f" and dropped {dropped} steps ({jump_s * 1e3:.0f} ms of simulated time skipped)" if dropped else ""
        return [f"{record.name}: the simulated device published {rate:.0f} states/s of {rate_hz:g} Hz during "
                f"the motion{lost} (it fell behind: this machine was busy; a late step integrates under a command "
                "older than the model assumes)"]
    return []


def _errors(record: RunRecord, start_ns: int, motion: SumOfSines, duration: float) -> tuple[np.ndarray, np.ndarray]:
    stamp = np.asarray(record.stamp_ns, dtype=np.int64)
    t = (stamp - start_ns) * 1e-9
    keep = (stamp >= start_ns + int(SETTLE_S * 1e9)) & (stamp <= start_ns + int(duration * 1e9))  # _windows' "scored_ns"
    if keep.sum() < 10:
        raise RuntimeError(f"run {record.name}: only {int(keep.sum())} joint states in the scored window")
    q = np.asarray(record.q)[keep]
    q_d, _, _ = motion(t[keep])
    return t[keep], q - q_d


def run_demo(options: DemoOptions, device: Device) -> dict:
    """Run the demo, write the outputs into ``options.out``, return the summary (also as JSON)."""
    options.out.mkdir(parents=True, exist_ok=True)
    if (options.out / "recording.mcap").exists():
        raise RuntimeError(f"{options.out} holds an earlier demo's recording.mcap: choose another --out")
    env = demo_env()
    motion = SumOfSines(device, HOME(device))
    runs = [("feedforward", True), ("pd_only", False)] if options.feedforward else [("pd_only", False)]
    results = {}
    for name, with_ff in runs:
        print(f"run {name}: {options.duration:g} s of motion"
              f"{' (device PD + feedforward node)' if with_ff else ' (device PD alone)'} ...", flush=True)
        record, start_ns, recording = _one_run(options, name, with_ff, env)
        diagnostics = []
        if recording is not None:
            record.commands, diagnostics = _recorded_commands(recording)
        t, error = _errors(record, start_ns, motion, options.duration)
        results[name] = {"record": record, "start_ns": start_ns, "t": t, "error": error, "recording": recording,
                         "health": run_health(record, start_ns, options.duration, diagnostics,
                                              options.device_rate_hz)}
    summary = _summary(options, device, results, motion)
    (options.out / "summary.json").write_text(json.dumps(summary, indent=2))
    png = _plot(options, device, results, motion)
    summary["files"] = {"summary": str(options.out / "summary.json"), "plot": str(png)}
    for name, result in results.items():
        if result["recording"] is not None:
            summary["files"]["recording"] = str(result["recording"])
        summary["files"][f"{name} monitor"] = str(options.out / f"{name}_monitor.mcap")
    (options.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _achieved(result: dict, options: DemoOptions) -> float | None:
    """The device's published states/s around the motion (:func:`device_rate_during`), None if unknown."""
    first = result["start_ns"] + int(SETTLE_S * 1e9)
    during = device_rate_during(result["record"], first, result["start_ns"] + int(options.duration * 1e9))
    return None if during is None else round(during[0], 1)


def _windows(result: dict, options: DemoOptions) -> dict:
    """A run's times [ns] (its recordings' clock): motion start, the scored window (the RMS errors:
    states stamped within it, inclusive) and the start of the device-rate window (its diagnostics
    received from then, whose window overlaps the scored one: :func:`device_rate_during`)."""
    start = result["start_ns"]
    first, last = start + int(SETTLE_S * 1e9), start + int(options.duration * 1e9)
    return {"motion_start_ns": start, "scored_ns": [first, last],
            "device_rate_from_ns": first - int((SETTLE_S + 1.0) * 1e9)}


def _summary(options: DemoOptions, device: Device, results: dict, motion: SumOfSines) -> dict:
    joints = {}
    for k, joint in enumerate(device.joint_names):
        entry = {}
        for name, result in results.items():
            e = result["error"][:, k]
            entry[name] = {"rms": float(np.sqrt((e ** 2).mean())), "max": float(np.abs(e).max())}
        if "feedforward" in entry:
            entry["factor"] = entry["pd_only"]["rms"] / max(entry["feedforward"]["rms"], 1e-300)
        joints[joint] = entry
    overall = {name: float(np.sqrt((r["error"] ** 2).mean())) for name, r in results.items()}
    summary = {"duration_s": options.duration, "mass_error": options.mass_error, "payload_kg": options.payload_kg,
               "state_source": options.state_source, "device_rate_hz": options.device_rate_hz,
               "ready_s": {n: round(r["record"].ready_s, 2) for n, r in results.items() if "record" in r},
               "device_rate_achieved_hz": {n: _achieved(r, options) for n, r in results.items() if "record" in r},
               "samples": {n: int(len(r["t"])) for n, r in results.items()},
               "joints": joints, "overall_rms": overall,
               "runs": {n: _windows(r, options) for n, r in results.items()},
               "motion": {"formula": "lagrange_dynamics/demo/setpoints.py (SumOfSines)", "q0": motion.q0.tolist(),
                          "omega": motion.omega.tolist(), "phase": motion.phase.tolist(), "amp": motion.amp.tolist(),
                          "ramp_s": motion.ramp}}
    if "feedforward" in overall:
        summary["overall_factor"] = overall["pd_only"] / overall["feedforward"]
    summary["degraded"] = [problem for r in results.values() for problem in r["health"][0]]
    summary["notes"] = [note for r in results.values() for note in r["health"][1]]
    counts = {name: len(r["t"]) for name, r in results.items()}
    if len(counts) == 2 and min(counts.values()) < RUNS_COMPARABLE * max(counts.values()):
        summary["degraded"].append(f"the runs saw different numbers of device states ({counts}): not comparable "
                                   "(the monitor or the device lost states in one of them: a busy machine)")
    return summary


def report(summary: dict) -> str:
    """The printed table."""
    both = "overall_factor" in summary
    lines = [f"tracking error over {summary['duration_s']:g} s (plant: masses +{100 * summary['mass_error']:.0f} %, "
             f"{1000 * summary['payload_kg']:.0f} g payload per end link) [rad | m]"]
    width = max([16] + [len(joint) for joint in summary["joints"]])
    head = f"{'joint':{width}} {'PD only RMS':>12} {'max':>10}"
    if both:
        head += f" {'PD+FF RMS':>12} {'max':>10} {'factor':>8}"
    lines += [head, "-" * len(head)]
    for joint, entry in summary["joints"].items():
        line = f"{joint:{width}} {entry['pd_only']['rms']:12.5f} {entry['pd_only']['max']:10.5f}"
        if both:
            line += f" {entry['feedforward']['rms']:12.5f} {entry['feedforward']['max']:10.5f} {entry['factor']:7.1f}x"
        lines.append(line)
    achieved = {name: rate for name, rate in (summary.get("device_rate_achieved_hz") or {}).items() if rate is not None}
    if achieved:
        lines.append("simulated device: " + ", ".join(f"{rate:.0f} states/s ({name})" for name, rate in achieved.items())
                     + f" of {summary['device_rate_hz']:g} Hz around the motion")
    degraded = summary.get("degraded") or []
    notes = summary.get("notes") or []
    if notes:
        lines.append(f"notes ({len(notes)}):")
        lines += [f"  - {note[:300]}" for note in notes[:5]]
        if len(notes) > 5:
            lines.append(f"  - … and {len(notes) - 5} more: every note is in summary.json")
    if degraded:
        lines.append("DEGRADED RUN: the numbers above do not measure feedforward, and no factor is given, because:")
        lines += [f"  - {problem}" for problem in degraded[:10]]
        if len(degraded) > 10:
            lines.append(f"  - … and {len(degraded) - 10} more: every reason is in summary.json")
    elif both:
        lines.append(f"all joints: RMS {summary['overall_rms']['pd_only']:.5f} → {summary['overall_rms']['feedforward']:.5f}"
                     f", feedforward reduces tracking error {summary['overall_factor']:.1f}×")
    return "\n".join(lines)


def _plot(options: DemoOptions, device: Device, results: dict, motion: SumOfSines) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = device.n
    fig, axes = plt.subplots(n, 2, figsize=(13, 1.5 * n + 1.6), sharex=True, squeeze=False, layout="constrained")
    colours = {"feedforward": "tab:blue", "pd_only": "tab:orange"}
    meaning = {"feedforward": "run A: PD + the node's model feedforward", "pd_only": "run B: PD only"}
    for name, result in results.items():
        record, start_ns = result["record"], result["start_ns"]
        t_all = (np.asarray(record.stamp_ns) - start_ns) * 1e-9
        applied = np.asarray(record.applied)
        for k in range(n):
            axes[k][0].plot(result["t"], result["error"][:, k], lw=0.7, color=colours[name], label=meaning[name])
            axes[k][1].plot(t_all, applied[:, k], lw=0.6, color=colours[name],
                            label=f"torque applied by the device, {meaning[name]}")
        if record.commands:
            tc = (np.asarray([c[0] for c in record.commands]) - start_ns) * 1e-9
            cmd = np.asarray([c[1] for c in record.commands])
            for k in range(n):
                axes[k][1].plot(tc, cmd[:, k], lw=0.6, color="tab:green", ls="--",
                                label="feedforward command the node sent (run A)")
    position_units, effort_units = device.units(0), device.units(-1)
    for k, joint in enumerate(device.joint_names):
        axes[k][0].set_ylabel(f"{joint}\nerror [{position_units[k]}]", fontsize=7)
        axes[k][1].set_ylabel(f"torque [{effort_units[k]}]", fontsize=7)
        for ax in axes[k]:
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
            ax.set_xlim(0, options.duration)
    axes[-1][0].set_xlabel("time [s]", fontsize=8)
    axes[-1][1].set_xlabel("time [s]", fontsize=8)
    handles = {}
    for ax in axes[0]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    fig.suptitle("lagrange_dynamics demo: tracking error = measured − setpoint position (left), "
                 "torque (right), per joint", fontsize=10)
    fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=2, fontsize=7,
               frameon=False)
    path = options.out / "demo.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
