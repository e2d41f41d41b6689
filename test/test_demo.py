"""The closed-loop demo: simulator physics, the model error, and the whole demo over DDS."""

import json
import re
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.context import Context
from ros_harness import Peer
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from lagrange_dynamics import Device, default_model_path, load_device
from lagrange_dynamics.demo.plant import perturbed_spec, with_point_mass
from lagrange_dynamics.demo.setpoints import SumOfSines
from lagrange_dynamics.demo.sim_node import HOME
from lagrange_dynamics.demo.simulator import DeviceSimulator
from lagrange_dynamics.model import device_from_dict
from lagrange_dynamics.model_files import read_device_file

BIN = Path(sys.executable).parent


def test_simulator_conserves_energy_with_zero_torque_and_no_gravity():
    data = yaml.safe_load(default_model_path().read_text())
    data["gravity"] = [0.0, 0.0, 0.0]
    device = Device(device_from_dict(data))
    rng = np.random.default_rng(0)
    sim = DeviceSimulator(device, rng.uniform(-0.5, 0.5, 12), np.zeros(12), np.zeros(12), dt=1e-3)
    sim.qd = rng.uniform(-1.0, 1.0, 12) * np.where(np.arange(12) % 6 == 2, 0.1, 1.0)
    energy0 = sim.kinetic_energy()
    worst = 0.0
    for _ in range(10_000):  # 10 s
        sim.step(np.zeros(12))
        worst = max(worst, abs(sim.kinetic_energy() - energy0) / energy0)
    print(f"relative energy drift over 10 s (RK4, 1 kHz): {worst:.2e}")
    assert worst < 1e-6


def test_point_mass_is_combined_exactly():
    link = read_device_file(default_model_path()).arms[0].links[5]
    r = np.array([0.01, -0.02, 0.03])
    heavy = with_point_mass(link, 0.2, r)
    shift = np.asarray(link.r_a) - np.asarray(heavy.r_a)  # old COM → new COM
    np.testing.assert_allclose(shift, 0.2 * r / (link.mass + 0.2))
    np.testing.assert_allclose(np.asarray(link.r_e) - np.asarray(heavy.r_e), shift)
    about = lambda m, d: m * (d @ d * np.eye(3) - np.outer(d, d))  # noqa: E731
    # inertia about the old COM, computed both ways
    np.testing.assert_allclose(np.asarray(heavy.inertia) + about(heavy.mass, shift),
                               np.asarray(link.inertia) + about(0.2, r), atol=1e-15)


def test_plant_differs_from_the_model_as_configured():
    spec = read_device_file(default_model_path())
    plant = perturbed_spec(spec, 0.1, 0.05)
    for arm, perturbed in zip(spec.arms, plant.arms):
        for a, b in zip(arm.links[:-1], perturbed.links[:-1]):
            assert b.mass == pytest.approx(1.1 * a.mass)
        assert perturbed.links[-1].mass == pytest.approx(1.1 * arm.links[-1].mass + 0.05)


def test_setpoint_motion_derivatives_are_exact():
    device = load_device(default_model_path())
    motion = SumOfSines(device, HOME(device))
    t = np.linspace(0.0, 8.0, 801)
    q, qd, qdd = motion(t)
    h = 1e-6
    np.testing.assert_allclose((motion(t + h)[0] - motion(t - h)[0]) / (2 * h), qd, atol=1e-6)
    np.testing.assert_allclose((motion(t + h)[1] - motion(t - h)[1]) / (2 * h), qdd, atol=1e-5)
    np.testing.assert_allclose(q[0], HOME(device))
    np.testing.assert_allclose(qd[0], 0.0)


def test_gravity_only_feedforward_holds_the_simulated_device_still():
    """Exact plant, no PD, no setpoint: the node's gravity compensation alone must hold the arms."""
    env = dict(os.environ)
    sim = subprocess.Popen([str(BIN / "lagrange_device_sim"), "--ros-args", "-p", "mass_error:=0.0", "-p", "payload_kg:=0.0",
                            "-p", "bandwidth_hz:=0.0", "-p", "wait_for_command:=true", "-p", "command_timeout:=3600.0",
                            "-p", "rate_hz:=500.0",  # 1 kHz is more than this 2-core machine holds beside the suite
                            "-p", "thread_priority:=30",  # as the demo runs it: a busy loop per core starved it
                            "-r", "effort_commands:=/feedforward/effort_commands"], env=env, stderr=subprocess.PIPE)
    # state_timeout 1 s: a stall of the 1 kHz simulator on a loaded machine must not bring the
    # watchdog's zero (the arms would drop for a moment), which is not what this test measures.
    node = subprocess.Popen([str(BIN / "lagrange_feedforward_node"), "--ros-args", "-p", "state_timeout:=1.0",
                             "-p", "thread_priority:=50"], env=env, stderr=subprocess.PIPE)
    context = Context()
    rclpy.init(context=context)
    peer = Peer(context)
    states: list[np.ndarray] = []
    stamps: list[float] = []
    from sensor_msgs.msg import JointState
    from ros_harness import RELIABLE

    def take(m) -> None:
        states.append(np.asarray(m.position))
        stamps.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)

    peer.node.create_subscription(JointState, "/joint_states", take, RELIABLE)
    try:
        assert peer.spin_until(lambda: len(peer.commands) > 10 and len(states) > 10, timeout=30), \
            "no feedforward reached the device, or its states did not reach the test"
        q0 = HOME(load_device(default_model_path()))
        start = len(states)
        peer.spin_for(2.0)
        moved = np.abs(np.asarray(states[start:]) - q0).max()
    finally:
        for p in (sim, node):
            p.send_signal(signal.SIGINT)
            p.wait(timeout=15)
        peer.destroy()
        rclpy.try_shutdown(context=context)
    print(f"largest drift from the start pose in 2 s under gravity compensation: {moved:.2e} rad|m")
    # the device ran through the window: its own stamps say so (this process, at normal priority
    # beside a busy loop per core, may take fewer of its states than it sent: not the node's doing)
    span = stamps[-1] - stamps[start]
    print(f"{len(states) - start} states taken over {span:.2f} s of the device's stamps")
    assert span > 1.5 and len(states) - start > 100
    assert moved < 1e-3
    gravity = load_device(default_model_path()).gravity_forces(q0)
    assert np.abs(gravity).max() > 5.0  # holding the pose takes real torque (9.6 N m on joint 1)…
    np.testing.assert_allclose(peer.commands[-1], gravity, rtol=0, atol=1e-9)  # …and the node sent it


def held_rates(start: int, duration: float, rate: float = 0.998, dropped: int = 0) -> list:
    """The simulator's half-second diagnostics over a run (receipt time, window, states/s, dropped)."""
    """``rate``: the fraction of the demo's device rate published."""
    from lagrange_dynamics.demo.run import DEVICE_RATE_HZ
    return [(start + int(k * 0.5e9), 0.5, rate * DEVICE_RATE_HZ, dropped) for k in range(1, int(duration * 2) + 1)]


def test_a_run_whose_device_fell_behind_is_degraded_not_a_factor():
    """The simulator said it published 80 % of its rate (or dropped steps) during the motion, or
    stalled as it started: the feedforward was held over late steps, or simulated time jumped and
    left a transient, so the run measures the machine (issue 18 point 6; a CI run printed 1.3x)."""
    from lagrange_dynamics.demo.run import RunRecord, run_health
    start, duration = 10_000_000_000, 3.0
    stamps = list(range(start, start + int(duration * 1e9) + 1, 2_000_000))
    record = RunRecord("feedforward", stamps, [[0.0]] * len(stamps), [[0.0]] * len(stamps),
                       [(t, [1.0]) for t in stamps], device_rates=held_rates(start, duration))
    assert run_health(record, start, duration) == ([], [])
    from lagrange_dynamics.demo.run import DEVICE_RATE_HZ
    record.device_rates = held_rates(start, duration, rate=0.8)
    problems, _ = run_health(record, start, duration)
    assert len(problems) == 1 and f"published {0.8 * DEVICE_RATE_HZ:.0f} states/s of {DEVICE_RATE_HZ:g} Hz" in \
        problems[0] and "fell behind" in problems[0]
    # skipped simulated time: within 5 % of the 2.5 s scored window it is only noise, beyond it degraded
    few = int(0.04 * 2.5 * DEVICE_RATE_HZ / 6)
    record.device_rates = held_rates(start, duration, dropped=few)
    assert run_health(record, start, duration) == ([], [])
    record.device_rates = held_rates(start, duration, dropped=3 * few)
    assert f"dropped {18 * few} steps" in run_health(record, start, duration)[0][0]
    record.device_rates = [(start - 200_000_000, 0.5, 0.998 * DEVICE_RATE_HZ, 147)] + held_rates(start, duration)
    assert "dropped 147 steps" in run_health(record, start, duration)[0][0]  # a stall as the motion starts
    record.device_rates = [(start - 2_000_000_000, 0.5, 100.0, 500)] + held_rates(start, duration)
    assert run_health(record, start, duration) == ([], [])  # start-up, long before the motion
    record.device_rates = []
    assert "reported no rate" in run_health(record, start, duration)[0][0]


def test_the_simulated_device_says_when_it_falls_behind():
    """As a process: at 100 Hz the simulator holds its rate and says OK; at 50 kHz (far more than an
    rclpy timer with RK4 steps holds, compiled dynamics or not: 4.8 kHz held of 5 kHz measured with the
    compiled kernel) its diagnostics say WARN with the rate it achieved."""
    from diagnostic_msgs.msg import DiagnosticArray
    context = Context()
    rclpy.init(context=context)
    peer = Peer(context)
    seen: list = []
    peer.node.create_subscription(DiagnosticArray, "/diagnostics",
                                  lambda m: seen.extend(s for s in m.status if s.name == "device_sim"), 50)
    try:
        for rate, level in ((100.0, b"\x00"), (20000.0, b"\x01")):
            seen.clear()
            sim = subprocess.Popen([str(BIN / "lagrange_device_sim"), "--ros-args", "-p", f"rate_hz:={rate}",
                                    "-p", "diagnostics_period:=0.5"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True)
            try:
                assert peer.spin_until(lambda: len(seen) >= 3, timeout=30), "no device_sim diagnostics"
            finally:
                sim.send_signal(signal.SIGINT)
                out, _ = sim.communicate(timeout=15)
            last = seen[-1]
            values = {kv.key: kv.value for kv in last.values}
            print(f"rate_hz {rate:g}: {last.message}")
            assert last.level == level, last.message
            achieved = float(values["publish_rate_hz"])
            if level == b"\x00":
                assert achieved >= 0.9 * rate
            else:
                assert "fell behind" in last.message and achieved < 0.9 * rate
            assert f"simulating 12 joints at {rate:g} Hz" in out and "states/s of" in out  # start and end lines
    finally:
        peer.destroy()
        rclpy.try_shutdown(context=context)


def test_a_run_whose_node_lacked_setpoints_is_degraded_not_a_factor():
    """The node's "no fresh setpoint" WARN inside the motion (a late-matched trajectory subscription:
    it sent gravity compensation) makes the run degraded; before the motion it is only start-up."""
    from lagrange_dynamics.demo.run import RunRecord, run_health
    start, duration = 10_000_000_000, 3.0
    stamps = list(range(start, start + int(duration * 1e9) + 1, 2_000_000))  # the device at 500 Hz
    record = RunRecord("feedforward", stamps, [[0.0]] * len(stamps), [[0.0]] * len(stamps),
                       [(t, [1.0]) for t in stamps], device_rates=held_rates(start, duration))
    warn = "left: no fresh setpoint, gravity compensation; right: no fresh setpoint, gravity compensation"
    assert run_health(record, start, duration, [(start - 500_000_000, 1, warn)]) == ([], [])
    problems, notes = run_health(record, start, duration, [(start + 2_000_000_000, 1, warn)])
    assert len(problems) == 1 and "no fresh setpoint during the motion" in problems[0] and len(notes) == 1
    assert run_health(record, start, duration, [(start + 2_000_000_000, 1, "compute time p99 above half")])[0] == []


SUITE_DEVICE_RATE_HZ = 500.0
"""The demo's simulated device inside the suite. At its default 1 kHz it held 977-989 states/s on an
idle machine here, and that is measured by ``benchmarks/demo_rate.py``, not asserted; in one CI run
of the suite, on a machine busier than this one, every attempt fell behind at 1 kHz (496-842 states/s
with SCHED_FIFO), so the suite checks the loop end to end at half the rate, with the headroom a test
needs (2026-12-18)."""


def run_demo_healthy(tmp_path, *args, attempts: int = 3):
    """Run lagrange-demo (its device at SUITE_DEVICE_RATE_HZ) until a run is healthy; a degraded run
    must say so (exit 1, reasons, no factor).

    Returns (completed process, out dir); fails, quoting the demo's own reasons, when no run in
    ``attempts`` was healthy: a change that degrades every run is a regression, not a skip (issue 17
    point 13). Every degraded attempt is printed.
    """
    reasons = []
    for attempt in range(attempts):
        out = tmp_path / f"demo_{attempt}"
        done = subprocess.run([str(BIN / "lagrange-demo"), *args, "--device-rate", f"{SUITE_DEVICE_RATE_HZ:g}",
                               "--out", str(out)], capture_output=True, text=True, timeout=300)
        summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else None
        if done.returncode == 0:
            assert summary is not None and not summary["degraded"], done.stdout
            assert summary["device_rate_hz"] == SUITE_DEVICE_RATE_HZ
            print(f"ready after {summary['ready_s']} s; device {summary['device_rate_achieved_hz']} states/s")
            return done, out
        assert done.returncode == 1 and summary is not None and summary["degraded"], done.stdout + done.stderr
        assert "DEGRADED RUN" in done.stdout and "feedforward reduces tracking error" not in done.stdout
        reasons.append("; ".join(summary["degraded"][:3]))
        print(f"attempt {attempt + 1} degraded: {reasons[-1]}")
    pytest.fail(f"no healthy demo run in {attempts} attempts (the demo said why): {reasons}")


def figures_from_files(out: Path) -> dict:
    """The closed-loop report's figures recomputed from what the demo wrote, as a user would: each
    run's ``<run>_monitor.mcap`` and the windows and motion in summary.json (q_d by the formula of
    demo/setpoints.py, written out here); no state of the demo's process."""
    summary = json.loads((out / "summary.json").read_text())
    motion = {k: np.asarray(v, float) for k, v in summary["motion"].items() if k not in ("formula", "ramp_s")}
    ramp = summary["motion"]["ramp_s"]

    def q_d(t):
        x = np.clip(t / ramp, 0.0, 1.0)[:, None]
        fade = x ** 3 * (10 - 15 * x + 6 * x ** 2)
        waves = (motion["amp"] * np.sin(motion["omega"] * t[:, None, None] + motion["phase"])).sum(-2)
        return motion["q0"] + fade * waves

    rms, squares, rates = {}, {}, {}
    for run, windows in summary["runs"].items():
        first, last = windows["scored_ns"]
        stamps, q, published = [], [], []
        with AnyReader([out / f"{run}_monitor.mcap"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            for c, t, raw in reader.messages():
                msg = reader.deserialize(raw, c.msgtype)
                if c.topic == "/joint_states":
                    stamp = msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec
                    if first <= stamp <= last:
                        stamps.append(stamp), q.append(msg.position)
                    continue
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    if status.name == "device_sim" and t >= windows["device_rate_from_ns"]:
                        window = float(values["window_s"])
                        if t - int(window * 1e9) <= last:
                            published.append((window, float(values["publish_rate_hz"])))
        t = (np.asarray(stamps, dtype=np.int64) - windows["motion_start_ns"]) * 1e-9
        error = np.asarray(q) - q_d(t)
        squares[run] = error ** 2
        rms[run] = dict(zip(summary["joints"], np.sqrt((error ** 2).mean(axis=0)).tolist()))
        rates[run] = sum(w * r for w, r in published) / sum(w for w, _ in published)
    overall = {run: float(np.sqrt(sq.mean())) for run, sq in squares.items()}
    return {"rms": rms, "factor": overall["pd_only"] / overall["feedforward"], "device_rate_hz": rates}


def test_demo_runs_end_to_end_and_feedforward_cuts_tracking_error(tmp_path):
    done, out = run_demo_healthy(tmp_path, "--duration", "3")
    print(done.stdout)
    summary = json.loads((out / "summary.json").read_text())
    print(f"measured: feedforward reduces RMS tracking error {summary['overall_factor']:.1f}x")
    # the plant is 10 % heavier than the model: feedforward leaves ~10 % of the torque to the PD loop
    assert summary["overall_factor"] >= 3.0
    assert "feedforward reduces tracking error" in done.stdout
    # every printed figure from the files alone (issue 28 point 5): both runs' states and device rates
    figures = figures_from_files(out)
    np.testing.assert_allclose(figures["factor"], summary["overall_factor"], rtol=1e-9)
    assert f"feedforward reduces tracking error {figures['factor']:.1f}×" in done.stdout
    for run, rate in figures["device_rate_hz"].items():
        assert f"{round(rate, 1):.0f} states/s ({run})" in done.stdout  # the summary's rounding, then the print's
        assert abs(rate - summary["device_rate_achieved_hz"][run]) <= 0.05 + 1e-9
    for joint, entry in summary["joints"].items():
        for run in ("feedforward", "pd_only"):
            np.testing.assert_allclose(figures["rms"][run][joint], entry[run]["rms"], rtol=1e-9)
    assert (out / "demo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with AnyReader([out / "recording.mcap"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        topics = {c.topic for c in reader.connections}
    assert {"/joint_states", "/feedforward/torques", "/feedforward/effort_commands"} <= topics


@pytest.fixture(scope="module")
def hand_run(tmp_path_factory):
    """One short hand scenario with --calibrate (lock step with the node as its own process; about
    75 s here), shared by the two tests below: the three runs are the same with or without the
    calibration before them, on another model file."""
    from lagrange_dynamics.demo.hand_run import HandOptions, hand_report, run_hand_demo

    folder = tmp_path_factory.mktemp("hand")
    summary = run_hand_demo(HandOptions(str(default_model_path()), folder, duration=4.0, calibrate=True))
    print(hand_report(summary))
    return summary, folder


@pytest.mark.slow
def test_hand_scenario_over_dds_compensation_relieves_the_hand_and_renders_the_wall(hand_run):
    """A short hand run: compensation must cut the hand's force clearly and the wall must be felt
    close to what was commanded. The 5x target is a benchmark figure of the full-length run
    (doc/demo.md), not asserted here."""
    summary, tmp_path = hand_run
    runs = summary["runs"]
    for arm in ("left", "right"):
        assert runs["none"]["forces"][arm]["rms_n"] > 10.0  # holding the device up takes real force
        assert runs["gravity"]["factor"][arm] > 2.5, runs["gravity"]["factor"]
    for name in ("gravity", "dynamic"):
        contact = runs[name]["contact"]
        assert contact["commanded_n"] > 5.0 and contact["error_percent"] < 20.0, contact
    assert (tmp_path / "hand.png").stat().st_size > 10_000 and (tmp_path / "hand_summary.json").exists()
    assert "contact" not in runs["none"]  # nothing renders a wall without the node
    # every headline figure from the files the demo wrote (issue 18 point 7): the factor from the forces
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message
    from geometry_msgs.msg import Vector3Stamped
    window = summary["scoring_windows_s"]["left"]

    def rms_left(run: str) -> float:
        with (tmp_path / f"hand_{run}_forces.mcap").open("rb") as stream:
            rows = [(m.log_time, deserialize_message(m.data, Vector3Stamped).vector)
                    for _, _, m in make_reader(stream).iter_messages(topics=["/hand_demo/left/hand_force"])]
        t0 = rows[0][0] - int(round(0.002 * 1e9))  # the first step is at 2 ms
        f = np.array([np.linalg.norm([v.x, v.y, v.z]) for t, v in rows
                      if window[0] <= (t - t0) * 1e-9 < window[1]])
        return float(np.sqrt((f ** 2).mean()))

    np.testing.assert_allclose(rms_left("none") / rms_left("gravity"), runs["gravity"]["factor"]["left"], rtol=1e-9)
    assert runs["gravity"]["verdict"]["factor_left"] in ("pass", "fail")
    with AnyReader([tmp_path / "hand_gravity.mcap"], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert {"/joint_states", "/feedforward/left/wrench", "/feedforward/effort_commands"} <= \
            {c.topic for c in reader.connections}


@pytest.mark.slow
def test_hand_scenario_with_gravity_calibration_renders_the_wall_within_five_percent(hand_run, tmp_path):
    """--calibrate: the model's gravity identified on the plant from static holds; the node runs on the
    written calibrated_model.yaml and the wall is felt within the issue's 5 % (uncalibrated: ~8 %)."""
    from lagrange_dynamics.model_files import read_device_file

    summary, folder = hand_run
    calibration = summary["calibration"]
    assert calibration["model_file"] == str(folder / "calibrated_model.yaml")
    read_device_file(calibration["model_file"])  # a valid model file
    for fit in calibration["arms"].values():
        assert fit["holding_rms_before"] > 0.5 and fit["holding_rms_after"] < 1e-9
    for name in ("gravity", "dynamic"):
        contact = summary["runs"][name]["contact"]
        assert contact["commanded_n"] > 5.0 and contact["error_percent"] < 5.0, contact
    command = (folder / "hand_gravity_node.log").read_text().splitlines()[0]
    assert f"model_file:={calibration['model_file']}" in command  # the node ran on the calibrated model
    # the holds as a recording (issue 18 point 4): lagrange-calibrate on it gives the demo's calibration
    from lagrange_dynamics.cli.calibrate import main as calibrate_main
    out = tmp_path / "from_the_bag.yaml"
    assert calibrate_main([calibration["holds_recording"], "--model", str(default_model_path()), "--out", str(out)]) == 0
    demo_fit, bag_fit = load_device(calibration["model_file"]), load_device(out)
    q = np.random.default_rng(8).uniform(-0.5, 0.5, (50, 12)) * np.where(demo_fit.revolute, 1.0, 0.2)
    np.testing.assert_allclose(bag_fit.gravity_forces(q), demo_fit.gravity_forces(q), rtol=0, atol=1e-9)


def test_the_monitor_ignores_a_malformed_device_status_and_waits_for_everyone_to_have_setpoints():
    """A device_sim status missing a key, with a non-number or a NaN rate is ignored, not a crash.
    The motion starts only once the device and the node have reported the source's windows (their
    ``setpoint_age_s`` and, for the node, a state): a fixed lead lost the motion's start on a busy machine."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from lagrange_dynamics.demo.run import RunRecord, _on_diagnostics
    context = Context()
    rclpy.init(context=context)
    node = rclpy.create_node("monitor_probe", context=context)

    def send(name, values, level=DiagnosticStatus.OK):  # the simulator says WARN when it fell behind or dropped steps
        status = DiagnosticStatus(name=name, level=level, values=[KeyValue(key=k, value=v) for k, v in values.items()])
        _on_diagnostics(node, record, DiagnosticArray(status=[status]))

    try:
        record = RunRecord("probe", ready={"device": False, "node": False})
        good = {"window_s": "0.5", "publish_rate_hz": "250.0", "steps_dropped": "0", "setpoint_age_s": "never",
                "rate_hz": "250"}
        for values in ({"window_s": "0.5"}, {**good, "publish_rate_hz": "fast"}, {**good, "publish_rate_hz": "nan"},
                       good):
            send("device_sim", values)
        assert [r[1:] for r in record.device_rates] == [(0.5, 250.0, 0)]
        assert record.ready == {"device": False, "node": False}
        healthy_since = record.device_healthy_since
        assert healthy_since is not None  # a held rate: the device is settled from that window's start
        send("device_sim", {**good, "steps_dropped": "3"}, DiagnosticStatus.WARN)
        assert record.device_healthy_since is None  # a start-up stall: settled again only after it
        send("device_sim", good)
        assert record.device_healthy_since > healthy_since
        send("device_sim", {**good, "setpoint_age_s": "0.0213"})
        send("feedforward: feedforward", {"state_age_s": "never", "setpoint_age_s": "0.01"})
        assert record.ready == {"device": True, "node": False}
        send("feedforward: feedforward", {"state_age_s": "0.001", "setpoint_age_s": "never"})
        assert record.ready == {"device": True, "node": False}
        send("feedforward: feedforward", {"state_age_s": "0.001", "setpoint_age_s": "0.02"})
        send("device_sim", good)  # once ready, a later status does not undo it
        assert record.ready == {"device": True, "node": True}
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def test_the_report_names_every_note_and_degrades_runs_that_cannot_be_compared():
    """Issue 18 point 6: a factor from runs with very different sample counts is not given, the
    degraded header names no cause of its own (each reason does), and no counted note goes unshown."""
    from lagrange_dynamics.demo.run import DemoOptions, _summary, report
    from lagrange_dynamics.demo.setpoints import SumOfSines
    device = load_device(default_model_path())
    motion = SumOfSines(device, np.zeros(12))
    results = {name: {"error": np.full((count, 12), 0.01), "t": np.arange(count) * 0.004, "start_ns": 10**9,
                      "health": ([], [f"{name}: note {k}" for k in range(5)])}
               for name, count in (("feedforward", 1907), ("pd_only", 4571))}
    summary = _summary(DemoOptions("m", Path("out")), device, results, motion)
    assert summary["runs"]["pd_only"]["motion_start_ns"] == 10**9 and summary["motion"]["ramp_s"] == motion.ramp
    assert any("not comparable" in reason and "1907" in reason for reason in summary["degraded"])
    text = report(summary)
    assert "notes (10):" in text and "… and 5 more: every note is in summary.json" in text
    assert "DEGRADED RUN" in text and "did not keep up" not in text
    results["pd_only"]["t"] = np.arange(2100) * 0.004  # within 60 %: comparable
    assert _summary(DemoOptions("m", Path("out")), device, results, motion)["degraded"] == []


@pytest.mark.slow
def test_identify_demo_learns_the_plant_and_tracks_better_and_its_runs_replay_exactly(tmp_path):
    """Issue 19 point 4: excitation on the simulated device, lagrange-identify on its recording, the
    closed loop with the nominal and the identified model, all in lock step with the node on
    simulated time (use_sim_time, /clock). The identified model must track at least 3x better
    (measured: 69x), and the node's recordings on simulated time must replay to its commands."""
    from lagrange_dynamics.replay.cli import main as replay_main
    out = tmp_path / "identify"
    done = subprocess.run([str(BIN / "lagrange-demo"), "--identify", "--duration", "3", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    print(done.stdout[-3000:])
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads((out / "identify_summary.json").read_text())
    assert summary["factor"] >= 3.0 and "PASS" in done.stdout
    plant = Device(perturbed_spec(read_device_file(default_model_path()), 0.1, 0.05, (0.0, 0.0, 0.03)))
    identified = Device(read_device_file(out / "identified_model.yaml"))
    rng = np.random.default_rng(5)
    q, qd, qdd = rng.uniform(-1, 1, (3, 200, 12))
    truth = plant.inverse_dynamics(q, qd, qdd)
    error = np.sqrt(((identified.inverse_dynamics(q, qd, qdd) - truth) ** 2).mean(axis=0))
    assert (error <= 0.01 * np.sqrt((truth ** 2).mean(axis=0))).all(), error  # the plant, within 1 % per joint
    recording = Path(summary["runs"]["identified"]["node_recording"])
    replayed = tmp_path / "replayed.mcap"
    assert replay_main([str(recording), "--model", str(out / "identified_model.yaml"), "--mcap", str(replayed),
                        "--no-progress"]) == 0
    store = get_typestore(Stores.ROS2_JAZZY)

    def commands(path):
        with AnyReader([path], default_typestore=store) as reader:
            chosen = [c for c in reader.connections if c.topic == "/feedforward/effort_commands"]
            return [(t, reader.deserialize(raw, c.msgtype).data) for c, t, raw in reader.messages(chosen)]
    sent, again = commands(recording), commands(replayed)
    assert len(sent) == len(again) >= 1500  # 3.5 s at 500 Hz
    for (t, node_command), (t_again, replay_command) in zip(sent, again):
        assert t == t_again
        np.testing.assert_allclose(replay_command, node_command, rtol=0, atol=1e-9)


def test_the_setpoint_source_holds_until_its_start_is_set_and_refuses_a_bad_one():
    """``start_ns: -1`` holds q0 (every window at rest) until the demo sets the start at run time; a
    bad start, or any new start once the motion runs (the setpoint would jump), is refused with a
    reason that names the field, and the start in force stays."""
    from rclpy.parameter import Parameter
    from trajectory_msgs.msg import JointTrajectory
    from lagrange_dynamics.demo.setpoint_node import SetpointSourceNode
    context = Context()
    rclpy.init(context=context)
    source = SetpointSourceNode(context=context, parameter_overrides=[Parameter("start_ns", value=-1)])
    sent = []
    try:
        assert source.start_ns == -1
        sent.append(source.window(source.get_clock().now()))
        device = load_device(default_model_path())
        q0 = HOME(device)
        assert all(np.allclose(point.positions, q0) and not any(point.velocities) for point in sent[-1].points)
        result = source.set_parameters([Parameter("start_ns", value=-5)])[0]
        assert not result.successful and "start_ns" in result.reason
        for bad in (1.5, "soon"):  # refused by rclpy's type check of the declared integer
            assert not source.set_parameters([Parameter("start_ns", value=bad)])[0].successful, bad
        assert source.start_ns == -1
        start = source.get_clock().now().nanoseconds - int(2e9)  # the motion began 2 s ago
        assert source.set_parameters([Parameter("start_ns", value=start)])[0].successful
        sent.append(source.window(source.get_clock().now()))
        assert isinstance(sent[-1], JointTrajectory) and not np.allclose(sent[-1].points[0].positions, q0)
        result = source.set_parameters([Parameter("start_ns", value=-1)])[0]  # mid-motion: no jump back to q0
        assert not result.successful and "start_ns" in result.reason and "jump" in result.reason
        assert source.start_ns == start
        q, _, _ = source.motion(2.0)
        np.testing.assert_allclose(sent[-1].points[0].positions, q, atol=0.02)  # 2 s in (and the call's own time)
    finally:
        source.destroy_node()
        rclpy.try_shutdown(context=context)


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc/<pid>/task/*/children)."""
    found, todo = set(), [pid]
    while todo:
        for children in Path(f"/proc/{todo.pop()}/task").glob("*/children"):
            try:
                new = {int(c) for c in children.read_text().split()} - found
            except OSError:
                continue
            found |= new
            todo += list(new)
    return found


def running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


@pytest.mark.parametrize("signum, extra", [(signal.SIGTERM, ["--live"]), (signal.SIGINT, []),
                                           (signal.SIGKILL, ["--live"])],
                         ids=["SIGTERM-with-live-view", "SIGINT", "SIGKILL-with-live-view"])
def test_a_signal_to_the_demo_alone_stops_every_process_it_started(tmp_path, signum, extra):
    """A SIGTERM (systemd, kill) or SIGINT sent to the demo process alone, not its group, ends it
    with a line saying so and exit 128 + the signal, and nothing it started runs on. Before, SIGTERM
    ended the demo at once (rclpy's handler, then the default action) and left the simulated device
    (SCHED_FIFO), the setpoint source, the node and the live view running under init; SIGINT ended
    it with a KeyboardInterrupt traceback (exit -2). A SIGKILL the demo cannot act on: its processes
    see their parent gone and stop themselves (LAGRANGE_PARENT_PID)."""
    import threading
    import time

    errors = (tmp_path / "stderr").open("w+")  # not a pipe: a process left behind would hold it open
    demo = subprocess.Popen([str(BIN / "lagrange-demo"), "--duration", "60", "--device-rate",
                             f"{SUITE_DEVICE_RATE_HZ:g}", "--out", str(tmp_path / "demo"), *extra],
                            stdout=subprocess.PIPE, stderr=errors, text=True)
    threading.Thread(target=lambda: [None for _ in demo.stdout], daemon=True).start()  # keep the pipe flowing
    expected = {"lagrange_device_sim", "lagrange_setpoint_source", "lagrange_feedforward_node"}
    expected |= {"lagrange-live"} if extra else set()
    started: set[int] = set()

    def program(pid: int) -> str:
        try:
            return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[1].decode().rsplit("/", 1)[-1]
        except (OSError, IndexError):
            return ""
    try:
        # every process up (not the run's readiness, which a busy machine may not reach), then settled
        deadline = time.monotonic() + 60
        while not expected <= {program(pid) for pid in descendants(demo.pid)}:
            assert time.monotonic() < deadline and demo.poll() is None, (tmp_path / "stderr").read_text()
            time.sleep(0.1)
        time.sleep(3.0)
        started = {pid for pid in descendants(demo.pid) if running(pid)}
        assert demo.poll() is None and expected <= {program(pid) for pid in started}
        demo.send_signal(signum)
        code = demo.wait(timeout=60)
        # the node finishes its recording first; after a SIGKILL each process notices its parent
        # gone (it polls) and stops: on a loaded machine (a busy loop per core) that took over 15 s
        signalled = time.monotonic()
        deadline = signalled + 40
        while any(running(pid) for pid in started) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [f"{pid} ({program(pid)})" for pid in started if running(pid)]
        print(f"every process gone {time.monotonic() - signalled:.1f} s after {signal.Signals(signum).name}")
    finally:
        if demo.poll() is None:
            demo.kill()
        for pid in started:  # nothing of this test outlives it, whatever failed
            if running(pid):
                os.kill(pid, signal.SIGKILL)
    errors.seek(0)
    stderr = errors.read()
    if signum == signal.SIGKILL:
        assert code == -signal.SIGKILL
    else:
        assert code == 128 + signum, stderr
        assert f"stopped by {signal.Signals(signum).name}" in stderr
    assert not left, f"still running after the demo ended: {left}"


@pytest.mark.slow
def test_the_live_view_stays_until_ctrl_c_with_the_device_at_rest_under_compensation(tmp_path):
    """Issue 28, item 3: ``--live`` ended with the demo (~33 s), before a viewer could connect. Now,
    after the report, the view stays with the simulated device at rest under the node in
    compensation mode until Ctrl-C (exit with the demo's verdict, nothing left running); the view's
    start line names the URL, the import step and both layout files."""
    import time

    errors = (tmp_path / "stderr").open("w+")
    demo = subprocess.Popen([str(BIN / "lagrange-demo"), "--live", "--no-feedforward", "--duration", "2",
                             "--device-rate", f"{SUITE_DEVICE_RATE_HZ:g}", "--out", str(tmp_path / "demo")],
                            stdout=subprocess.PIPE, stderr=errors, text=True)
    lines: list[str] = []
    try:
        for line in demo.stdout:
            lines.append(line)
            if "the live view stays on" in line:
                break
        assert lines and "the live view stays on" in lines[-1], "".join(lines)[-3000:]
        time.sleep(3.0)
        left = {program for pid in descendants(demo.pid) if running(pid)
                for program in [Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[1].decode().rsplit("/", 1)[-1]]}
        assert {"lagrange_device_sim", "lagrange_feedforward_node", "lagrange-live"} <= left, left
        started = {pid for pid in descendants(demo.pid) if running(pid)}
        demo.send_signal(signal.SIGINT)
        rest = demo.communicate(timeout=60)[0]
    finally:
        if demo.poll() is None:
            demo.kill()
    assert demo.returncode == 0, "".join(lines)[-2000:] + rest
    assert "stopped by SIGINT: the live view and the device at rest are stopped" in rest
    deadline = time.monotonic() + 15
    while any(running(pid) for pid in started) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in started if running(pid)]
    start_line = next(line for line in lines if line.startswith("lagrange-live: serving"))
    assert "Import from file" in start_line and "foxglove_layout.json" in start_line \
        and "foxglove_layout.lichtblick.json" in start_line, start_line
    hold_log = (tmp_path / "demo" / "live_hold_feedforward.log").read_text()
    assert "mode compensation" in hold_log and re.search(r"stopped: [1-9][0-9]* cycles", hold_log), hold_log[-1500:]
