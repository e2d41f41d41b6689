"""``lagrange-demo``: the closed-loop demo of the dual-arm master device, no robot needed.

Runs the simulated device, a setpoint source and the feedforward node over DDS for ``--duration``
seconds, then the same with feedforward off, and reports the tracking error of both
(:mod:`lagrange_dynamics.demo.run`). ``--print-torques`` only loads the model and prints its
torques for a sample state.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from lagrange_dynamics import LagrangeError, default_model_path, load_device
from lagrange_dynamics.outputs import add_force_argument, claim_outputs
from lagrange_dynamics.stopping import Stopped, stop_on_signals_once

PLAIN_HELP = ("The closed-loop demo of the dual-arm master device, no robot needed: a simulated device, a "
              "setpoint source and the feedforward node over DDS, then the same motion without feedforward; "
              "prints the tracking error of both and writes a JSON summary, a PNG and the node's MCAP.")


def sample_state(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reproducible, moderate state: q [rad | m], q̇ [rad/s | m/s], q̈ [rad/s² | m/s²], each (n,)."""
    k = np.arange(n)
    return 0.4 * np.sin(k + 1.0), 0.5 * np.cos(k + 0.5), 1.0 * np.sin(2.0 * k + 0.3)


def print_torques(device, model: str) -> None:
    q, qd, qdd = sample_state(device.n)
    gravity = device.gravity_forces(q)
    effort = device.inverse_dynamics(q, qd, qdd)
    print(f"device '{device.name}' from {model}: arms {', '.join(device.arms)}, {device.n} joints")
    print(f"{'joint':16} {'q':>9} {'qd':>9} {'qdd':>9} {'U(q,0)':>11} {'P':>11} {'limit':>8}")
    for k, name in enumerate(device.joint_names):
        print(f"{name:16} {q[k]:9.4f} {qd[k]:9.4f} {qdd[k]:9.4f} {gravity[k]:11.5f} {effort[k]:11.5f} "
              f"{device.effort_limit[k]:8.1f}")
    print("units: rad, rad/s, rad/s² and N m (m, m/s, m/s² and N for prismatic joints); P = M(q) q̈ + U(q, q̇)")


def _start_live(model: str, out: Path):
    """lagrange-live beside the demo, on the demo's ROS domain; its start line (the URL) is printed."""
    import subprocess

    from lagrange_dynamics.demo.processes import demo_env, find_executable, track
    out.mkdir(parents=True, exist_ok=True)
    live = track(subprocess.Popen([find_executable("lagrange-live"), "--model", model, "--layout",
                                   str(out / "foxglove_layout.json"), "--report", "0"], env=demo_env(),
                                  stdout=subprocess.PIPE, text=True))
    print(live.stdout.readline().rstrip(), flush=True)
    return live


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lagrange-demo", description=PLAIN_HELP)
    parser.add_argument("--model", default=str(default_model_path()), help="device model YAML (default: %(default)s)")
    parser.add_argument("--duration", type=float, help="seconds of motion per run (default 10; hand scenario 8)")
    parser.add_argument("--out", type=Path, help="output folder (default: ./lagrange_demo_<date-time>, and "
                        "./lagrange_demo_latest links to it); an existing one that holds anything is refused "
                        "(--force: emptied first)")
    add_force_argument(parser)
    parser.add_argument("--no-feedforward", action="store_true", help="only the PD-only run")
    parser.add_argument("--mass-error", type=float, help="plant masses = model × (1 + this) "
                        "(default 0.1; hand scenario 0.05)")
    parser.add_argument("--payload", type=float, help="unmodelled point mass on each end link [kg] "
                        "(default 0.05; hand scenario 0.02)")
    parser.add_argument("--state-source", choices=("setpoint", "measured"), default="setpoint")
    parser.add_argument("--device-rate", type=float, default=1000.0,
                        help="the simulated device's rate [Hz] (default %(default)g, a haptic device's; closed-loop "
                             "scenario: a machine that cannot hold it gets a degraded run; the test suite runs it at 500)")
    parser.add_argument("--print-torques", action="store_true", help="print the model's torques for a sample state")
    parser.add_argument("--scenario", choices=("closed-loop", "hand"), default="closed-loop",
                        help="closed-loop: setpoints, PD and feedforward (default); hand: an operator's hand drives "
                             "the device with and without compensation, and feels a rendered wall (doc/demo.md)")
    parser.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=None,
                        help="hand scenario: identify the model's gravity on the simulated device first, from "
                             "static holds, as a haptic device's maker does (default; --no-calibrate: the model as "
                             "given, its missed targets marked expected; doc/demo.md)")
    parser.add_argument("--identify", action="store_true",
                        help="identify the simulated device's dynamic parameters first (an excitation run, "
                             "lagrange-identify), then compare tracking with the nominal and the identified model; "
                             "every run in lock step on simulated time (default duration 6; doc/demo.md)")
    parser.add_argument("--live", action="store_true",
                        help="serve the run live to the Foxglove app (lagrange-live beside the demo; "
                             "ws://127.0.0.1:8765, its layout in the output folder)")
    args = parser.parse_args(argv)
    try:
        device = load_device(args.model)
    except LagrangeError as exc:
        print(f"lagrange-demo: {exc}", file=sys.stderr)
        return 2
    if args.print_torques:
        print_torques(device, args.model)
        return 0
    if args.identify and args.scenario != "closed-loop":
        print("lagrange-demo: --identify is for the closed-loop scenario", file=sys.stderr)
        return 2
    if args.duration is None:
        args.duration = 8.0 if args.scenario == "hand" else 6.0 if args.identify else 10.0
    if args.duration <= 1.0:
        print("lagrange-demo: --duration must be more than 1 s", file=sys.stderr)
        return 2
    if not 10.0 <= args.device_rate <= 20000.0:
        print("lagrange-demo: --device-rate must be in [10, 20000] Hz", file=sys.stderr)
        return 2
    if args.scenario == "hand":
        from lagrange_dynamics.demo.hand_run import MIN_WINDOW_S, minimum_duration
        if args.duration < minimum_duration():
            print(f"lagrange-demo: --duration {args.duration:g} is too short for the hand scenario: its scoring "
                  f"windows (free motion, then contact) need at least {minimum_duration():.2f} s "
                  f"({MIN_WINDOW_S:g} s each)", file=sys.stderr)
            return 2
    if args.calibrate is not None and args.scenario != "hand":
        print("lagrange-demo: --calibrate and --no-calibrate are for --scenario hand", file=sys.stderr)
        return 2
    out = (args.out or Path(f"lagrange_demo_{time.strftime('%Y%m%d-%H%M%S')}")).resolve()
    held = out if out.is_dir() and any(out.iterdir()) else None  # an empty folder is a fine place to write
    refusal = claim_outputs([("--out", held)], args.force, inputs=[Path(args.model)], folders=True)
    if refusal is not None:
        print(f"lagrange-demo: {refusal}", file=sys.stderr)
        return 2
    if args.out is None:
        _point_latest_at(out)
    model = str(Path(args.model).resolve())
    hand = args.scenario == "hand"
    mass_error = args.mass_error if args.mass_error is not None else (0.05 if hand else 0.1)
    payload = args.payload if args.payload is not None else (0.02 if hand else 0.05)
    if hand:
        from lagrange_dynamics.demo.hand_run import HandOptions, hand_report, run_hand_demo
        run = lambda: run_hand_demo(HandOptions(model, out, args.duration, mass_error, payload,  # noqa: E731
                                                args.calibrate is not False))
        describe = hand_report
    elif args.identify:
        from lagrange_dynamics.demo.identify_run import identify_report, run_identify_demo
        run = lambda: run_identify_demo(model, out, args.duration, mass_error, payload)  # noqa: E731
        describe = identify_report
    else:
        from lagrange_dynamics.demo.run import DemoOptions, report, run_demo
        options = DemoOptions(model, out, args.duration, not args.no_feedforward, mass_error, payload,
                              args.state_source, args.device_rate)
        run = lambda: run_demo(options, device)  # noqa: E731
        describe = report
    from lagrange_dynamics.demo.processes import stop_started
    with stop_on_signals_once():  # the demo's rclpy contexts install no handlers of their own
        try:
            live = _start_live(model, out) if args.live else None
            summary = run()
        except RuntimeError as exc:
            stop_started()
            print(f"lagrange-demo: {exc}", file=sys.stderr)
            return 1
        except Stopped as stopped:
            stop_started()
            print(f"lagrange-demo: stopped by {stopped}; the processes it started are stopped (their logs and "
                  f"what was recorded are in {out})", file=sys.stderr)
            return 128 + stopped.signum
        except BaseException:
            stop_started()
            raise
        if live is None:
            stop_started()
        print(describe(summary))
        for what, path in summary["files"].items():
            print(f"{what}: {path}")
        verdict = 1 if (summary.get("degraded") or summary.get("factor", math.inf) < summary.get("target", 0.0)
                        or summary.get("unexpected_failures")) else 0
        if args.live:  # the view stays until Ctrl-C: a viewer connects after the demo, not within its 30 s
            try:
                _hold_at_rest(model, out)
            except Stopped as stopped:
                print(f"lagrange-demo: stopped by {stopped}: the live view and the device at rest are stopped",
                      flush=True)
            finally:
                stop_started()
    return verdict


def _hold_at_rest(model: str, out: Path) -> None:
    """After the demo's runs, with ``--live``: the simulated device at rest under the node in
    compensation mode (its weight carried), for the live view, until a signal (Stopped)."""
    from lagrange_dynamics.demo.processes import demo_env, spawn_node
    env = demo_env()
    spawn_node("lagrange_device_sim", {"model_file": model, "diagnostics_period": 0.5},
               {"effort_commands": "/feedforward/effort_commands"}, env, out / "live_hold_device_sim.log")
    spawn_node("lagrange_feedforward_node", {"model_file": model, "mode": "compensation"}, {}, env,
               out / "live_hold_feedforward.log")
    print("lagrange-demo: the live view stays on, the device at rest under compensation (the node in mode "
          "compensation); Ctrl-C to stop", flush=True)
    while True:
        time.sleep(0.5)


LATEST = "lagrange_demo_latest"
"""A symbolic link beside the default output folders, to the newest (as ``ros2 launch``'s log ``latest``):
the docs' next steps name it, so they run as written however many demos ran before."""


def _point_latest_at(out: Path) -> None:
    """``./lagrange_demo_latest`` → ``out`` (a relative link); never replaces anything but such a link."""
    out.mkdir(parents=True, exist_ok=True)
    link = out.parent / LATEST
    try:
        if link.is_symlink():
            link.unlink()
        elif link.exists():
            print(f"lagrange-demo: {link} is not a link: left alone (the docs' next steps use it)", file=sys.stderr)
            return
        link.symlink_to(out.name, target_is_directory=True)
    except OSError as exc:
        print(f"lagrange-demo: cannot point {link} at {out.name}: {exc}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
