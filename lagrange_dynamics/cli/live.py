"""lagrange-live: watch the feedforward node live in the Foxglove app (no ROS install needed).

    lagrange-live                      # the master device, node /feedforward, ws://127.0.0.1:8765
    lagrange-live --model my_arm.urdf --node arm_ff --port 8766

Open Foxglove (app or browser), "Open connection" → Foxglove WebSocket → the URL printed at the
start, and import the layout it wrote (Layouts → Import from file) once: a torque plot per arm with
the effort limits, the device in 3D, the diagnostics. It runs beside the node, in its own process
(:mod:`lagrange_dynamics.live.bridge`), and prints what it forwarded every ``--report`` seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lagrange_dynamics.errors import LagrangeError
from lagrange_dynamics.outputs import add_force_argument, claim_outputs
from lagrange_dynamics.resources import default_model_path

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lagrange-live", description=__doc__.split("\n\n")[0].split(": ", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter,
                                     epilog="\n\n".join(__doc__.split("\n\n")[1:]))
    parser.add_argument("--model", default=str(default_model_path()),
                        help="the node's model (YAML or URDF; default: the installed master device)")
    parser.add_argument("--node", default="feedforward", help="the feedforward node's name (default feedforward)")
    parser.add_argument("--joint-states", default="/joint_states", help="the node's joint state topic")
    parser.add_argument("--host", default="127.0.0.1", help="listen address (0.0.0.0: every interface)")
    parser.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765, Foxglove's; 0: any free)")
    parser.add_argument("--max-rate", type=float, default=200.0,
                        help="forward at most this many messages per second per topic (0: all; default 200)")
    parser.add_argument("--layout", type=Path, default=Path("lagrange_live_layout.json"),
                        help="where to write the Foxglove layout (default ./lagrange_live_layout.json)")
    parser.add_argument("--report", type=float, default=10.0, help="seconds between progress lines (0: none)")
    add_force_argument(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from rclpy.utilities import remove_ros_args

    from lagrange_dynamics.model_files import read_device_file
    from lagrange_dynamics.ros.process import init_ros, make_executor, stop_on_signals

    argv = sys.argv if argv is None else [sys.argv[0], *argv]
    args = _parser().parse_args(remove_ros_args(argv)[1:])
    try:
        spec = read_device_file(args.model)
        from lagrange_dynamics.dynamics.device import Device
        from lagrange_dynamics.urdf import spec_to_urdf
        device = Device(spec)
        urdf = spec_to_urdf(spec, display=True)  # a drawing: a smooth Coulomb's width is no matter there
    except LagrangeError as exc:
        print(f"lagrange-live: {exc}", file=sys.stderr)
        return 2
    lichtblick = args.layout.with_name(f"{args.layout.stem}.lichtblick.json")
    refusal = claim_outputs([("--layout", args.layout), ("--layout (Lichtblick's)", lichtblick)], args.force,
                            inputs=[Path(args.model)])
    if refusal is not None:
        print(f"lagrange-live: {refusal}", file=sys.stderr)
        return 2
    from lagrange_dynamics.live.bridge import LiveBridge, live_topics
    from lagrange_dynamics.live.layout import device_layout, device_points, write_layout

    arms = {arm: list(chain.joint_names) for arm, chain in device.arms.items()}
    limits = dict(zip(device.joint_names, (float(v) for v in device.effort_limit)))
    layout = write_layout(args.layout, device_layout(arms, limits, args.node, args.joint_states,
                                                       points=device_points(device)))
    if not init_ros(argv, "lagrange-live"):
        return 2
    stop = stop_on_signals()
    node = rclpy.create_node("lagrange_live")
    topics = live_topics(args.node, list(arms), args.joint_states)
    try:
        bridge = LiveBridge(node, topics, urdf, limits, host=args.host, port=args.port, max_rate_hz=args.max_rate)
    except Exception as exc:  # noqa: BLE001 - the server's own error (a port in use) names the cause
        print(f"lagrange-live: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        node.destroy_node()
        rclpy.try_shutdown()
        return 2
    lichtblick = Path(layout).with_name(f"{Path(layout).stem}.lichtblick.json")
    print(f"lagrange-live: serving {len(topics)} topics of /{args.node.strip('/')} (model {spec.name}) on "
          f"ws://{args.host}:{bridge.port} — in Foxglove or Lichtblick: Open connection → Foxglove WebSocket → that "
          f"URL; then Layouts → Import from file: {layout} (Foxglove) or {lichtblick} (Lichtblick)", flush=True)
    executor = make_executor("events")
    executor.add_node(node)
    last = time.monotonic()
    try:
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
            if args.report > 0 and time.monotonic() - last >= args.report:
                last = time.monotonic()
                seen = {t: n for t, n in bridge.received.items() if n}
                print(f"lagrange-live: received so far {seen or 'nothing (is the node running?)'}", flush=True)
    finally:
        bridge.close()
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    print(f"lagrange-live: stopped; forwarded {sum(bridge.forwarded.values())} of "
          f"{sum(bridge.received.values())} messages received", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
