"""``lagrange-demo --scenario hand``: an operator's hand drives the device, with and without the
node's compensation, and feels a virtual wall rendered from the remote side.

Each run steps the hand scenario (:mod:`.hand`) in lock step with ``lagrange_feedforward_node``
running as its own process over DDS (mode ``compensation``): per 2 ms step the demo publishes the
plant's joint state (stamped on simulated time) and the wall's wrench, waits for the node's effort
command, and integrates the step with it. Lock step keeps the physics independent of this
machine's load (no real-time claim is made here; doc/safety.md has those). Runs:

* ``none``: no node, no torque — the hand carries the device;
* ``gravity``: the node with its default gains (gravity only);
* ``dynamic``: gravity, Coriolis and half the inertia (``compensation_inertia: 0.5``; 1.0 on a
  model this close to the plant drove the simulated device unstable: the filtered acceleration
  feedback then cancels nearly all of its inertia).

Reported per arm, over the free motion after the first second: the RMS and peak force the hand
exerts; and for the left arm, in the last second of contact, the wall force commanded against the
force felt at the hand along the wall's normal.

With ``calibrate``, the model's gravity is first identified on the simulated device from static
holds (:mod:`.calibration`), written as ``calibrated_model.yaml`` in the output folder, and that
file is the node's ``model_file`` in every run (inertias and friction stay the model's).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from lagrange_dynamics.demo.calibration import calibrate_gravity, write_holds_bag
from lagrange_dynamics.demo.hand import CONTACT_SHARE, HandScenario
from lagrange_dynamics.demo.plant import perturbed_spec
from lagrange_dynamics.demo.processes import demo_env, spawn_node
from lagrange_dynamics.demo.sim_node import HOME
from lagrange_dynamics.dynamics.device import Device
from lagrange_dynamics.model_files import read_device_file
from lagrange_dynamics.model_export import write_device_yaml

__all__ = ["HandOptions", "RUNS", "expected_failure", "hand_report", "run_hand_demo", "score_runs"]

RUNS = {
    "none": None,
    "gravity": {},
    "dynamic": {"compensation_coriolis": 1.0, "compensation_inertia": 0.5},
}
STEP_S = 0.002
TARGET_FACTOR = 5.0  # compensation cuts the hand's RMS force at least this much (issue 10)
TARGET_CONTACT_PERCENT = 5.0  # the felt wall force within this of the commanded one
ANSWER_TIMEOUT_S = 5.0
PROGRESS_STEPS = 1000  # a progress line per 2 s simulated


def _progress(name: str, simulated: float, duration: float, stepping: float, setup: float,
              runs_after: int | None) -> None:
    """A progress line whose estimate is what this machine measured so far in this run: `stepping`
    [s] the wall time since its first step, `setup` [s] the time before it (the node's start-up).
    runs_after: how many runs with the node follow, or None in the run without the node (faster than
    the others, so it gives no estimate for them)."""
    rate = stepping / simulated  # wall seconds per simulated second, here, now
    left = rate * (duration - simulated)
    if runs_after is None:
        rest = "; the runs with the node take longer: their estimate follows in the first of them"
    elif runs_after:
        rest = f", about {left + runs_after * (setup + rate * duration):.0f} s to go in the scenario"
    else:
        rest = ""
    print(f"  hand run {name}: {simulated:.0f} of {duration:g} s simulated, {setup + stepping:.0f} s so far, "
          f"about {left:.0f} s to go in this run{rest} (measured here)", flush=True)


@dataclass(frozen=True)
class HandOptions:
    """model_file, out folder, duration [s], the plant's mass error and unmodelled handle mass [kg];
    calibrate: identify the model's gravity on the plant first (module docstring)."""

    model_file: str
    out: Path
    duration: float = 8.0
    mass_error: float = 0.05
    payload_kg: float = 0.02
    calibrate: bool = True


def _one_run(options: HandOptions, model: Device, plant: Device, name: str, gains: dict | None,
             runs_after: int = 0) -> dict:
    import rclpy
    from geometry_msgs.msg import WrenchStamped
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from lagrange_dynamics.ros.ros_io import ns_to_time

    scenario = HandScenario(plant, HOME(model), options.duration)
    steps = int(round(options.duration / STEP_S))
    hand = {arm: np.zeros((steps, 3)) for arm in scenario.arms}
    wall = np.zeros((steps, 3))
    process = None
    env = demo_env()
    if gains is not None:
        params = {"model_file": options.model_file, "mode": "compensation", "check_state_stamps": "false",
                  "state_timeout": "2.0", "wrench_timeout": "1.0", "max_wrench_force": "200.0",
                  "record_path": str(options.out / f"hand_{name}.mcap"), **gains}
        process = spawn_node("lagrange_feedforward_node", params, {}, env, options.out / f"hand_{name}_node.log")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)  # the demo's own: cli/demo.py
    node = rclpy.create_node("hand_demo", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    commands: list[np.ndarray] = []
    node.create_subscription(Float64MultiArray, "/feedforward/effort_commands",
                             lambda m: commands.append(np.asarray(m.data)), qos)
    state_pub = node.create_publisher(JointState, "/joint_states", qos)
    wrench_pub = node.create_publisher(WrenchStamped, "/feedforward/left/wrench", qos)
    state = JointState(name=list(model.joint_names))
    wrench = WrenchStamped()
    wrench.header.frame_id = model.arms["left"].spec.base_frame_name
    base_axes = model.arms["left"].spec.base_frame_matrix
    t0 = node.get_clock().now().nanoseconds
    started = time.monotonic()
    try:
        if process is not None:
            deadline = time.monotonic() + 20.0
            while not (state_pub.get_subscription_count() and wrench_pub.get_subscription_count()
                       and node.count_publishers("/feedforward/effort_commands")):
                if time.monotonic() > deadline or process.poll() is not None:
                    raise RuntimeError("the feedforward node did not come up (see its log in the output folder)")
                executor.spin_once(timeout_sec=0.05)
            executor.spin_once(timeout_sec=0.3)
        stepping_started = time.monotonic()
        for k in range(steps):
            command = np.zeros(model.n)
            if process is not None:
                force = base_axes.T @ scenario.wall_force()
                wrench.wrench.force.x, wrench.wrench.force.y, wrench.wrench.force.z = (float(v) for v in force)
                stamp = ns_to_time(t0 + int(round(scenario.t * 1e9)))
                wrench.header.stamp = state.header.stamp = stamp
                wrench_pub.publish(wrench)
                state.position, state.velocity = scenario.q.tolist(), scenario.qd.tolist()
                before = len(commands)
                state_pub.publish(state)
                deadline = time.monotonic() + ANSWER_TIMEOUT_S
                while len(commands) == before:
                    if time.monotonic() > deadline:
                        raise RuntimeError(f"the feedforward node did not answer the state of step {k}")
                    executor.spin_once(timeout_sec=0.01)
                command = commands[-1]
            scenario.step(command, STEP_S)
            if (k + 1) % PROGRESS_STEPS == 0 and k + 1 < steps:
                _progress(name, (k + 1) * STEP_S, options.duration, time.monotonic() - stepping_started,
                          stepping_started - started, runs_after if process is not None else None)
            for arm, f in scenario.hand_forces().items():
                hand[arm][k] = f
            wall[k] = scenario.wall_force()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        if process is not None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
    t = (np.arange(steps) + 1) * STEP_S
    windows = scoring_windows(options.duration, scenario.contact_from, list(scenario.arms))
    free_left = (t >= windows["left"][0]) & (t < windows["left"][1])
    free = t >= 1.0
    forces_file = _record_forces(options.out / f"hand_{name}_forces.mcap", t0, t, hand, wall)
    result = {"t": t, "hand": hand, "wall": wall, "wall_from": scenario.contact_from, "seconds": time.monotonic() - started,
              "windows": windows, "files": {"forces": str(forces_file)}}
    if process is not None:
        result["files"]["node_recording"] = str(options.out / f"hand_{name}.mcap")
    result["forces"] = {}
    for arm in scenario.arms:
        magnitude = np.linalg.norm(hand[arm], axis=1)[free_left if arm == "left" else free]
        result["forces"][arm] = {"rms_n": float(np.sqrt((magnitude ** 2).mean())), "peak_n": float(magnitude.max())}
    last = (t >= windows["contact"][0]) & (t <= windows["contact"][1])
    commanded, felt = float(-wall[last, 1].mean()), float(hand["left"][last, 1].mean())
    if process is not None:  # without the node nothing renders the wall: no contact figure
        result["contact"] = {"commanded_n": commanded, "felt_n": felt,
                             "error_percent": 100.0 * abs(felt - commanded) / commanded if commanded > 0 else float("nan")}
    return result


FORCE_TOPICS = {"wall": "/hand_demo/wall_force"}  # and /hand_demo/<arm>/hand_force


MIN_WINDOW_S = 0.25  # the shortest scoring window a figure may rest on [s]


def minimum_duration(contact_share: float = CONTACT_SHARE) -> float:
    """The shortest run [s] whose every scoring window (:func:`scoring_windows`) lasts MIN_WINDOW_S:
    the left arm's free window [1, contact_from − 1] and the contact's last second inside the contact."""
    return max((2.0 + MIN_WINDOW_S) / (1.0 - contact_share), 1.0 / contact_share)


def scoring_windows(duration: float, contact_from: float, arms: list[str]) -> dict[str, list[float]]:
    """The time windows [s] each figure is scored over: the hand force per arm (free motion after
    the first second; the left arm's until a second before its contact), the contact (the last second)."""
    windows = {arm: [1.0, duration] for arm in arms}
    windows["left"] = [1.0, contact_from - 1.0]
    windows["contact"] = [duration - 1.0, duration]
    return windows


def _record_forces(path: Path, t0: int, t: np.ndarray, hand: dict, wall: np.ndarray) -> Path:
    """The hand's force per arm and the wall force the remote side commands, [N] in the base axes of
    the left arm's world, as geometry_msgs/Vector3Stamped at each step's time (t0 + t): the figures
    of the report can be recomputed from this file and the node's own recording."""
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.serialization import serialize_message

    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    from lagrange_dynamics.ros.ros_io import ns_to_time
    series = {f"/hand_demo/{arm}/hand_force": values for arm, values in hand.items()}
    series[FORCE_TOPICS["wall"]] = wall
    with Ros2McapFile(path) as out:
        for topic in series:
            out.add_topic(topic, "geometry_msgs/msg/Vector3Stamped")
        message = Vector3Stamped()
        message.header.frame_id = "world"
        for k, seconds in enumerate(t):
            stamp = t0 + int(round(seconds * 1e9))
            message.header.stamp = ns_to_time(stamp)
            for topic, values in series.items():
                message.vector.x, message.vector.y, message.vector.z = (float(v) for v in values[k])
                out.write(topic, serialize_message(message), stamp, stamp)
    return path


def run_hand_demo(options: HandOptions) -> dict:
    """All runs; returns the summary (also written as hand_summary.json) and writes hand.png."""
    spec = read_device_file(options.model_file)
    model = Device(spec)
    if "left" not in model.arms:
        raise RuntimeError("the hand scenario needs an arm named 'left' (the default device)")
    plant = Device(perturbed_spec(spec, options.mass_error, options.payload_kg, (0.0, 0.0, 0.03)))
    options.out.mkdir(parents=True, exist_ok=True)
    calibration = None
    print(f"hand scenario: {len(RUNS)} runs of {options.duration:g} s{' after a gravity calibration' if options.calibrate else ''}"
          "; an estimate of its time, measured on this machine, follows 2 s into the first run with the node", flush=True)
    if options.calibrate:
        print("calibration: holding the simulated device still at 40 poses ...", flush=True)
        calibrated, fits, holds = calibrate_gravity(plant, model, HOME(model))
        holds_bag = write_holds_bag(options.out / "calibration_holds.mcap", list(model.joint_names), holds)
        path = write_device_yaml(calibrated, options.out / "calibrated_model.yaml", comment=(
            f"{spec.name} with gravity identified from {len(holds.q)} static holds on the demo's plant "
            "(lagrange-demo --scenario hand)"))
        calibration = {"model_file": str(path), "holds_recording": str(holds_bag), "holds": int(len(holds.q)),
                       "residual_speed": holds.residual_speed,
                       "arms": {name: {"rank": fit.rank, "rank_of": 4 * len(fit.prior),
                                       "holding_rms_before": float(fit.residual_before.max()),
                                       "holding_rms_after": float(fit.residual_after.max())}
                                for name, fit in fits.items()}}
        options = replace(options, model_file=str(path))
        model = Device(calibrated)
    results = {}
    for k, (name, gains) in enumerate(RUNS.items()):
        said = "off" if gains is None else ", ".join(f"{k.removeprefix('compensation_')} {v:g}" for k, v in gains.items()) \
            or "gravity only"
        print(f"hand run {name}: {options.duration:g} s, compensation {said} ...", flush=True)
        results[name] = _one_run(options, model, plant, name, gains, len(RUNS) - 1 - k)
        print(f"hand run {name}: done in {results[name]['seconds']:.0f} s", flush=True)
    summary = {
        "duration_s": options.duration, "mass_error": options.mass_error, "payload_kg": options.payload_kg,
        "calibration": calibration,
        "scoring_windows_s": results["none"]["windows"],
        "targets": {"factor_min": TARGET_FACTOR, "contact_error_percent_max": TARGET_CONTACT_PERCENT},
        "runs": {name: {"forces": r["forces"], "wall_seconds": round(r["seconds"], 1), "files": r["files"],
                        **({"contact": r["contact"]} if "contact" in r else {})}
                 for name, r in results.items()},
    }
    summary["unexpected_failures"] = score_runs(summary["runs"], expected_failure(options, calibration is not None))
    (options.out / "hand_summary.json").write_text(json.dumps(summary, indent=2))
    summary["files"] = {"summary": str(options.out / "hand_summary.json"), "plot": str(_plot(options, results))}
    summary["files"].update({f"{name} {what.replace('_', ' ')}": path for name, r in results.items()
                             for what, path in r["files"].items()})
    return summary


def score_runs(runs: dict, excuse: str | None) -> list[str]:
    """Fill each compensated run's ``factor`` (per arm: the uncompensated run's RMS hand force over
    this run's), ``verdict`` (pass/fail per target) and, where ``excuse`` (:func:`expected_failure`)
    is given, ``expected_failures``; returns the failures that are not expected ("gravity factor_right")."""
    unexpected = []
    for name in ("gravity", "dynamic"):
        run = runs[name]
        run["factor"] = {arm: runs["none"]["forces"][arm]["rms_n"] / run["forces"][arm]["rms_n"] for arm in run["forces"]}
        run["verdict"] = {**{f"factor_{arm}": "pass" if f >= TARGET_FACTOR else "fail" for arm, f in run["factor"].items()},
                          "contact": "pass" if run["contact"]["error_percent"] <= TARGET_CONTACT_PERCENT else "fail"}
        failed = [what for what, verdict in run["verdict"].items() if verdict == "fail"]
        if excuse is not None and failed:
            run["expected_failures"] = {what: excuse for what in failed}
        else:
            unexpected += [f"{name} {what}" for what in failed]
    return unexpected


def expected_failure(options: HandOptions, calibrated: bool) -> str | None:
    """Why a missed target is expected in this run, or None (then a miss is a failure, exit 1): the
    targets are for a model whose gravity is the device's, which an uncalibrated model on a plant
    unlike it (mass error, unmodelled handle) is not; no compensation computed from it can remove
    the weight it does not know."""
    if calibrated or (options.mass_error == 0.0 and options.payload_kg == 0.0):
        return None
    return (f"expected: the model's gravity is uncalibrated, the plant's masses {options.mass_error * 100:+.0f} % "
            f"and a {options.payload_kg * 1000:.0f} g handle it does not know (this run: --no-calibrate; by default the "
            "demo identifies the gravity on the device first)")


def _verdict(run: dict, what: str, target: str) -> str:
    verdict = run.get("verdict", {}).get(what)
    if verdict is None:
        return ""
    excuse = run.get("expected_failures", {}).get(what)
    return f"  {verdict.upper()} ({target}{'; ' + excuse.split(':')[0] if excuse else ''})"


def hand_report(summary: dict) -> str:
    """The printed table: hand force per arm and run, the factor, and the rendered contact."""
    runs = summary["runs"]
    lines = [f"force the hand exerts, free motion after the first second (plant: masses "
             f"{summary['mass_error'] * 100:+.0f} %, {summary['payload_kg'] * 1000:.0f} g unmodelled handle) [N]",
             f"{'arm':8} {'run':10} {'RMS':>8} {'peak':>8} {'factor (RMS)':>13}", "-" * 51]
    windows = summary["scoring_windows_s"]
    for arm in runs["none"]["forces"]:
        for name, run in runs.items():
            factor = run.get("factor", {}).get(arm)  # two decimals: a 4.96 must not read "5.0x FAIL"
            lines.append(f"{arm:8} {name:10} {run['forces'][arm]['rms_n']:8.2f} {run['forces'][arm]['peak_n']:8.2f} "
                         f"{'' if factor is None else f'{factor:12.2f}x'}"
                         + _verdict(run, f"factor_{arm}", f">= {TARGET_FACTOR:g}x"))
    lines.append("scored over " + ", ".join(f"{arm} {w[0]:g}-{w[1]:g} s" for arm, w in windows.items()
                                            if arm != "contact") + f" of {summary['duration_s']:g} s")
    calibration = summary.get("calibration")
    if calibration:
        lines.append(f"gravity calibrated from {calibration['holds']} static holds on the plant "
                     f"({calibration['model_file']}); largest per-joint RMS holding-torque error of the model:")
        for arm, fit in calibration["arms"].items():
            lines.append(f"  {arm:8} {fit['holding_rms_before']:.4f} before, {fit['holding_rms_after']:.2e} after "
                         f"[N m | N] (regressor rank {fit['rank']} of {fit['rank_of']})")
    contact = windows["contact"]
    lines.append(f"rendered wall (left arm, {contact[0]:g}-{contact[1]:g} s, in contact): force commanded by the remote "
                 "side vs felt at the hand along the wall normal")
    for name in ("gravity", "dynamic"):
        c = runs[name]["contact"]
        lines.append(f"  {name:10} commanded {c['commanded_n']:6.2f} N, felt {c['felt_n']:6.2f} N, "
                     f"error {c['error_percent']:.2f} %" + _verdict(runs[name], "contact", f"<= {TARGET_CONTACT_PERCENT:g} %"))
    lines.append(f"targets: compensation cuts the hand's RMS force >= {TARGET_FACTOR:g}x; steady contact within "
                 f"{TARGET_CONTACT_PERCENT:g} % of the commanded force. Recordings: hand_<run>.mcap (the node's), "
                 "hand_<run>_forces.mcap (/hand_demo/<arm>/hand_force, /hand_demo/wall_force)")
    excused = sorted({why for run in runs.values() for why in run.get("expected_failures", {}).values()})
    lines += [f"FAIL {why}" for why in excused]
    if not calibration and not excused:
        lines.append("(the model's gravity is uncalibrated here, --no-calibrate: by default it is identified on the device first)")
    unexpected = summary.get("unexpected_failures", [])
    lines.append("verdict: " + ("targets missed: " + ", ".join(unexpected) + " (exit 1)" if unexpected else
                                "every target met" if not excused else "every miss expected (exit 0)"))
    return "\n".join(lines)


def _plot(options: HandOptions, results: dict) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arms = list(results["none"]["hand"])
    fig, axes = plt.subplots(len(arms) + 1, 1, figsize=(10, 2.6 * (len(arms) + 1)), sharex=True, layout="constrained")
    colours = {"none": "tab:orange", "gravity": "tab:blue", "dynamic": "tab:green"}
    for k, arm in enumerate(arms):
        for name, r in results.items():
            axes[k].plot(r["t"], np.linalg.norm(r["hand"][arm], axis=1), lw=0.8, color=colours[name],
                         label=f"{name}: {'no compensation' if name == 'none' else 'compensated (' + name + ')'}")
        window = results["none"]["windows"][arm]
        axes[k].axvspan(*window, color="0.9", zorder=0, label=f"scored {window[0]:g}-{window[1]:g} s")
        axes[k].set_ylabel(f"{arm}: |hand force| [N]", fontsize=8)
        axes[k].grid(alpha=0.3)
    for name in ("gravity", "dynamic"):
        r = results[name]
        axes[-1].plot(r["t"], -r["wall"][:, 1], lw=0.8, ls="--", color=colours[name], label=f"wall force commanded ({name})")
        axes[-1].plot(r["t"], r["hand"]["left"][:, 1], lw=0.8, color=colours[name], label=f"force felt at the hand ({name})")
    contact = results["none"]["windows"]["contact"]
    axes[-1].axvspan(*contact, color="0.9", zorder=0, label=f"contact scored {contact[0]:g}-{contact[1]:g} s")
    axes[-1].set_ylabel("left, along the wall normal [N]", fontsize=8)
    axes[-1].set_xlabel("time [s]", fontsize=8)
    axes[-1].grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].legend(fontsize=7, loc="upper left")
    fig.suptitle("hand scenario: the force the operator exerts, and a rendered wall", fontsize=10)
    path = options.out / "hand.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
