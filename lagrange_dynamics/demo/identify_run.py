"""``lagrange-demo --identify``: know the simulated device, then feed it forward with what was learnt.

Every run steps the plant (the model 10 % heavier with a 50 g payload: :mod:`.plant`) under its PD
loop at 500 Hz in lock step with ``lagrange_feedforward_node`` on simulated time (:mod:`.lockstep`),
so the figures are the models', not this machine's load. Three steps:

1. **Excitation.** Per arm an optimised Fourier-series motion around the home pose
   (:mod:`lagrange_dynamics.identification.excitation`: 4 s period, two periods, 30 % of the
   model's limits) is the PD loop's target and the node's trajectory (nominal model). The plant's
   joint states are written as a drive reports them (``excitation_states.mcap``; the node's own
   recording beside it), ``effort`` the torque at the state's instant: the plant's torque is held
   over each step, so it jumps there, and the value that belongs with the instant is the mean of
   the torques of the steps before and after it (what the central-difference q̈ sees; measured,
   one step's torque instead left errors of 46–356 % on the wrist joints' torques of random states,
   the mean under 0.3 %).
2. **Identification** from that recording alone, by ``lagrange-identify`` itself (q̈ estimated by
   the zero-phase filter): ``identified_model.yaml`` and its report and plot.
3. **Closed loop twice** on the default demo's motion (sum of sines): feedforward from the nominal
   model, then from the identified one. Reported: the RMS tracking error of each after the first
   second and their ratio (target: identified ≥ 3× better).
"""

from __future__ import annotations

import json
import shlex
import time
from pathlib import Path

import numpy as np

from lagrange_dynamics.demo.lockstep import LockStepNode
from lagrange_dynamics.demo.plant import perturbed_spec
from lagrange_dynamics.demo.setpoints import SumOfSines
from lagrange_dynamics.demo.sim_node import HOME
from lagrange_dynamics.demo.simulator import DeviceSimulator, default_gains
from lagrange_dynamics.dynamics.device import Device

__all__ = ["identify_report", "run_identify_demo"]

BASE_HZ, PERIODS, FRACTION = 0.25, 2, 0.3
STEP_S = 0.002
LEAD_S = 0.5  # simulated seconds at the home pose before a motion starts
SETTLE_S = 1.0  # tracking is scored after this much of the motion
POINTS_HZ = 100.0  # trajectory points per second sent to the node
TARGET = 3.0
#: wall seconds per simulated second in lock step, measured on the 2-core development machine (0.7-0.95)
SECONDS_PER_SIMULATED_SECOND = 1.0


def _trajectory(names: list[str], sample, seconds: float, start_ns: int):
    """``sample(t) -> (q, q̇, q̈)`` (N, n) over ``seconds`` as one JointTrajectory starting at ``start_ns``."""
    from builtin_interfaces.msg import Duration
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from lagrange_dynamics.ros.ros_io import ns_to_time
    t = np.arange(0.0, seconds + 0.5 / POINTS_HZ, 1.0 / POINTS_HZ)
    q, qd, qdd = sample(t)
    message = JointTrajectory(joint_names=names)
    message.header.stamp = ns_to_time(start_ns)
    for k, seconds_k in enumerate(t):
        ns = int(round(seconds_k * 1e9))
        message.points.append(JointTrajectoryPoint(positions=q[k].tolist(), velocities=qd[k].tolist(),
                                                   accelerations=qdd[k].tolist(),
                                                   time_from_start=Duration(sec=ns // 10**9, nanosec=ns % 10**9)))
    return message


def _run(name: str, out: Path, model_file: str, plant: Device, gains: tuple, home: np.ndarray, sample,
         seconds: float) -> dict:
    """One lock-step run: the PD loop (``gains`` (kp, kd), as the simulated device's) tracks ``sample``
    from LEAD_S on, with the node's feedforward. Returns t (N,) [s since the motion's start], q, qd,
    q_d, applied (N, n), the wall time and the node's recording."""
    sim = DeviceSimulator(plant, home, *gains, STEP_S)
    names = list(plant.joint_names)
    params = {"model_file": model_file, "state_source": "setpoint", "state_timeout": "0.5",
              "record_path": str(out / f"{name}_node.mcap")}
    node = LockStepNode(params, names, out / f"{name}_node.log")
    motion_ns = node.start_ns + int(LEAD_S * 1e9)
    node.send_trajectory(_trajectory(names, sample, seconds, motion_ns))
    steps = int(round((LEAD_S + seconds) / STEP_S))
    rows = {key: np.zeros((steps, plant.n)) for key in ("q", "qd", "q_d", "applied")}
    started = time.monotonic()
    try:
        for k in range(steps):
            stamp = node.start_ns + int(round(k * STEP_S * 1e9))
            t = k * STEP_S - LEAD_S
            q_d, qd_d, _ = sample(np.array([max(t, 0.0)]))
            q_d, qd_d = (home, np.zeros(plant.n)) if t < 0 else (q_d[0], qd_d[0])
            rows["q"][k], rows["qd"][k], rows["q_d"][k] = sim.q, sim.qd, q_d
            command = node.answer(stamp, sim.q, sim.qd)
            sim.step(command, q_d, qd_d)
            rows["applied"][k] = sim.applied
            if (k + 1) % 1000 == 0:
                elapsed = time.monotonic() - started
                print(f"  {name}: {(k + 1) * STEP_S:.0f} of {steps * STEP_S:.1f} s simulated, {elapsed:.0f} s so far",
                      flush=True)
    finally:
        node.close()
    return {"t": np.arange(steps) * STEP_S - LEAD_S, "start_ns": node.start_ns, **rows,
            "seconds": time.monotonic() - started, "recording": str(out / f"{name}_node.mcap")}


def _write_states(path: Path, names: list[str], run: dict) -> Path:
    """The plant's joint states as a drive reports them: effort = the torque at the state's instant,
    the mean of the held torques of the steps before and after it (module docstring)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from lagrange_dynamics.recording.mcap_file import Ros2McapFile
    from lagrange_dynamics.ros.ros_io import ns_to_time
    applied = run["applied"]
    effort = 0.5 * (np.vstack([applied[:1], applied[:-1]]) + applied)
    message = JointState(name=names)
    with Ros2McapFile(path) as out:
        out.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for k in range(run["t"].size):
            stamp = run["start_ns"] + int(round(k * STEP_S * 1e9))
            message.header.stamp = ns_to_time(stamp)
            message.position, message.velocity = run["q"][k].tolist(), run["qd"][k].tolist()
            message.effort = effort[k].tolist()
            out.write("/joint_states", serialize_message(message), stamp, stamp)
    return path


def _tracking(run: dict) -> float:
    keep = run["t"] >= SETTLE_S
    return float(np.sqrt(((run["q"][keep] - run["q_d"][keep]) ** 2).mean()))


def run_identify_demo(model_file: str, out: Path, duration: float, mass_error: float, payload_kg: float) -> dict:
    """The three steps (module docstring); returns the summary (also ``identify_summary.json``).

    Raises RuntimeError when identification refuses the recording (its own message)."""
    from lagrange_dynamics.cli.identify import main as identify_main
    from lagrange_dynamics.identification.excitation import optimise_excitation
    from lagrange_dynamics.model_files import read_device_file

    out.mkdir(parents=True, exist_ok=True)
    spec = read_device_file(model_file)
    device = Device(spec)
    plant = Device(perturbed_spec(spec, mass_error, payload_kg, (0.0, 0.0, 0.03)))
    home = HOME(device)
    gains = default_gains(device, home)  # as lagrange_device_sim sets them: from the nominal model
    excitation_s = PERIODS / BASE_HZ
    expected = (3 * LEAD_S + excitation_s + 2 * duration) * SECONDS_PER_SIMULATED_SECOND + 20
    print(f"identify: excitation ({excitation_s:g} s), identification, two closed-loop runs of {duration:g} s; about "
          f"{expected:.0f} s on an idle 2-core machine", flush=True)
    print("excitation: optimising a Fourier-series motion per arm ...", flush=True)
    motions, conditions = [], {}
    for arm in spec.arms:
        part = device.slices[arm.name]
        motion, condition, _ = optimise_excitation(arm, base_hz=BASE_HZ, fraction=FRACTION, iterations=80,
                                                   q0=home[part])
        motions.append(motion)
        conditions[arm.name] = condition

    def excitation(t):
        samples = [m.sample(t) for m in motions]
        return tuple(np.concatenate([s[k] for s in samples], axis=1) for k in range(3))

    print(f"excitation run: {excitation_s:g} s simulated, the node feeding forward the nominal model ...", flush=True)
    excited = _run("excitation", out, model_file, plant, gains, home, excitation, excitation_s)
    states = _write_states(out / "excitation_states.mcap", list(device.joint_names), excited)
    identified = out / "identified_model.yaml"
    arguments = [str(states), "--model", model_file, "--out", str(identified), "--cutoff", "10", "--trim", "1.0"]
    print(f"identification from {states}: lagrange-identify {shlex.join(arguments)}", flush=True)  # the tool as run
    if identify_main(arguments) != 0:
        raise RuntimeError("lagrange-identify refused the excitation recording (its message above)")
    report = json.loads((out / "identified_model_report.json").read_text())
    motion = SumOfSines(device, home)
    runs = {}
    for name, node_model in (("nominal", model_file), ("identified", str(identified))):
        print(f"closed loop, feedforward from the {name} model: {duration:g} s simulated ...", flush=True)
        run = _run(name, out, node_model, plant, gains, home, motion, duration)
        runs[name] = {"rms": _tracking(run), "wall_seconds": round(run["seconds"], 1), "node_recording": run["recording"]}
    factor = runs["nominal"]["rms"] / runs["identified"]["rms"]
    summary = {"plant": {"mass_error": mass_error, "payload_kg": payload_kg},
               "excitation": {"base_hz": BASE_HZ, "periods": PERIODS, "fraction": FRACTION,
                              "condition_numbers": conditions, "states": str(states),
                              "node_recording": excited["recording"]},
               "identification": {arm: {k: entry[k] for k in ("samples", "condition_number", "training_rms")}
                                  for arm, entry in report["arms"].items()},
               "identified_model": str(identified), "runs": runs, "factor": factor, "target": TARGET,
               "scored_after_s": SETTLE_S, "step_s": STEP_S}
    (out / "identify_summary.json").write_text(json.dumps(summary, indent=2))
    summary["files"] = {"summary": str(out / "identify_summary.json"), "excitation states": str(states),
                        "identified model": str(identified),
                        "identification report": str(out / "identified_model_report.json")}
    return summary


def identify_report(summary: dict) -> str:
    """The printed summary: the fit per arm, the two closed-loop runs and their ratio."""
    plant = summary["plant"]
    lines = [f"identification of the simulated device (plant: masses {plant['mass_error'] * 100:+.0f} %, a "
             f"{plant['payload_kg'] * 1000:.0f} g payload on each end link)"]
    for arm, entry in summary["identification"].items():
        rms = entry["training_rms"]
        lines.append(f"  {arm}: {entry['samples']} samples, condition {entry['condition_number']:.0f}; RMS torque error "
                     f"nominal {np.array2string(np.asarray(rms['nominal']), precision=4)} → identified "
                     f"{np.array2string(np.asarray(rms['identified']), precision=4)} [N m | N]")
    runs = summary["runs"]
    verdict = "PASS" if summary["factor"] >= summary["target"] else "FAIL"
    lines.append(f"closed-loop tracking RMS after {summary['scored_after_s']:g} s: nominal model "
                 f"{runs['nominal']['rms']:.6f}, identified {runs['identified']['rms']:.6f} [rad | m]: "
                 f"{summary['factor']:.1f}x better  {verdict} (>= {summary['target']:g}x)")
    return "\n".join(lines)
