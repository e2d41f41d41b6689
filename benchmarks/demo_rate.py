"""The closed-loop demo's own rates: does the simulated device hold its rate beside the node?

Run: ``python benchmarks/demo_rate.py [--runs 3] [--duration 3] [--device-rate 1000 500]``.
Each run is ``lagrange-demo --duration D --device-rate R`` (the installed package); from its
summary.json: seconds from spawning the processes to "everyone has the setpoint source" (the
motion starts 1 s later), the states/s the simulated device published around each run's motion
(its own diagnostics), the node's compute p99 as its diagnostics said, whether the run was healthy,
and the feedforward factor. Issue 20's target: the device at 1 kHz holds >= 95 % beside the node and
the recorder on this machine. Nothing is asserted; say the machine and its load beside the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path


def one_run(folder: Path, rate: float, duration: float) -> dict:
    out = folder / f"demo_{rate:g}_{len(list(folder.iterdir()))}"
    done = subprocess.run([str(Path(sys.executable).parent / "lagrange-demo"), "--duration", f"{duration:g}",
                           "--device-rate", f"{rate:g}", "--out", str(out)], capture_output=True, text=True,
                          timeout=600)
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    p99 = [float(m) for m in re.findall(r"(?:compute time \(CPU\)|answer time) p99 (\d+) us", " ".join(summary.get("notes", [])))]
    return {"exit": done.returncode, "summary": summary, "p99_max_us": max(p99) if p99 else None,
            "stderr": done.stderr[-500:]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--device-rate", type=float, nargs="+", default=[1000.0, 500.0])
    args = parser.parse_args()
    print(f"{platform.node()}: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start")
    print(f"{'rate Hz':>8} {'run':>4} {'ready s (ff, pd)':>18} {'device states/s (ff, pd)':>26} {'held':>11} "
          f"{'node p99 WARN us':>17} {'healthy':>8} {'factor':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in args.device_rate:
            for k in range(args.runs):
                result = one_run(Path(tmp), rate, args.duration)
                s = result["summary"]
                if not s:
                    print(f"{rate:8g} {k + 1:4d} the demo wrote no summary (exit {result['exit']}): "
                          f"{result['stderr']}")
                    continue
                ready = s.get("ready_s", {})
                achieved = s.get("device_rate_achieved_hz", {})
                held = [v / rate for v in achieved.values() if v is not None]
                p99 = "-" if result["p99_max_us"] is None else f"{result['p99_max_us']:.0f}"
                factor = f"{s['overall_factor']:.1f}x" if "overall_factor" in s and not s["degraded"] else "-"
                print(f"{rate:8g} {k + 1:4d} {str(list(ready.values())):>18} {str(list(achieved.values())):>26} "
                      f"{(f'{100 * min(held):.1f} %' if held else '-'):>11} {p99:>17} "
                      f"{('yes' if not s['degraded'] else 'no'):>8} {factor:>7}")
                for reason in s["degraded"][:2]:
                    print(f"{'':14}degraded: {reason[:200]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
