"""Replay speed on a generated hour of 12-joint JointState at 1 kHz (3.6 M messages).

Run: ``python benchmarks/replay.py [--hours 1.0] [--keep DIR]``. Writes the bag (MCAP: the
JointStates plus one streaming setpoint), replays it with ``lagrange-replay --state-source measured
--mcap`` in a child process (read, compute, write), and prints wall time, samples/s and the child's
peak memory; then, in this process, a Pinocchio Python loop (rnea per arm per sample) over the
same decoded samples. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
from reference import pinocchio_model  # noqa: E402

from lagrange_dynamics import default_model_path, load_device  # noqa: E402
from lagrange_dynamics.recording import Ros2McapFile  # noqa: E402
from lagrange_dynamics.codecs.bag import BagSource  # noqa: E402
from lagrange_dynamics.codecs.joint_state_cdr import JointStateEncoder, decode_joint_states  # noqa: E402
from lagrange_dynamics.codecs.canonical_cdr import canonical_cdr  # noqa: E402

BLOCK = 100_000


def generate(path: Path, samples: int, names: list[str]) -> float:
    start = time.perf_counter()
    encoder = JointStateEncoder(names)
    t0 = 1_700_000_000_000_000_000
    k = np.arange(12)
    with Ros2McapFile(path) as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        bag.add_topic("/feedforward/joint_trajectory", "trajectory_msgs/msg/JointTrajectory")
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
        setpoint = JointTrajectory(joint_names=names, points=[JointTrajectoryPoint(
            positions=[0.0] * 12, velocities=[0.0] * 12, accelerations=(0.3 * np.cos(k)).tolist())])
        bag.write("/feedforward/joint_trajectory", canonical_cdr(setpoint, "trajectory_msgs/msg/JointTrajectory"),
                  t0 - 1, t0 - 1)
        for first in range(0, samples, BLOCK):
            idx = np.arange(first, min(first + BLOCK, samples))
            t = idx * 1e-3
            q = 0.6 * np.sin(0.5 * t[:, None] + k)
            qd = 0.3 * np.cos(0.5 * t[:, None] + k)
            stamps = t0 + idx * 1_000_000
            for stamp, data in zip(stamps.tolist(), encoder.encode(stamps, q, qd, np.zeros_like(q))):
                bag.write("/joint_states", data, stamp, stamp)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--keep", type=Path, help="folder to keep the files in (default: a temporary one)")
    args = parser.parse_args()
    samples = int(args.hours * 3600 * 1000)
    device = load_device(default_model_path())
    names = list(device.joint_names)
    folder = args.keep or Path(tempfile.mkdtemp(prefix="lagrange_replay_bench_"))
    folder.mkdir(parents=True, exist_ok=True)
    bag = folder / "hour.mcap"
    out = folder / "torques.mcap"
    for p in (bag, out):
        p.unlink(missing_ok=True)
    gen_s = generate(bag, samples, names)
    replay = [str(Path(sys.executable).parent / "lagrange-replay"), str(bag), "--state-source", "measured",
              "--setpoint-timeout", "1e9", "--mcap", str(out), "--no-progress"]
    start = time.perf_counter()
    done = subprocess.run(replay, capture_output=True, text=True)
    wall = time.perf_counter() - start
    peak_mib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    if done.returncode != 0:
        print(done.stdout[-2000:], done.stderr[-2000:])
        return 1
    print(f"# replay benchmark — Python {platform.python_version()}, numpy {np.__version__}, pinocchio "
          f"{pin.__version__}, {platform.machine()}")
    print(f"generated {samples:,} JointState messages ({samples / 3.6e6:.2f} h at 1 kHz, {bag.stat().st_size / 1e6:.0f} MB) "
          f"in {gen_s:.1f} s")
    print("| step | wall s | samples/s | peak memory MiB |")
    print("|---|---|---|---|")
    print(f"| lagrange-replay (read, compute both arms, write MCAP) | {wall:.1f} | {samples / wall:,.0f} | {peak_mib:.0f} |",
          flush=True)
    # Pinocchio over the same decoded samples, in a Python loop (decoding not counted).
    raw = yaml.safe_load(default_model_path().read_text())
    models = [pinocchio_model(arm, raw["gravity"]) for arm in raw["arms"]]
    datas = [m.createData() for m in models]
    qdd = 0.3 * np.cos(np.arange(12))
    pin_s = 0.0
    with BagSource(bag) as source:
        raws = []
        for topic, _, data in source.messages(["/joint_states"]):
            raws.append(data)
            if len(raws) == BLOCK:
                pin_s += _pinocchio_block(raws, models, datas, qdd)
                raws = []
        if raws:
            pin_s += _pinocchio_block(raws, models, datas, qdd)
    print(f"| Pinocchio rnea loop, 2 arms, same samples (compute only) | {pin_s:.1f} | {samples / pin_s:,.0f} | - |")
    print(f"\nreplay output {out.stat().st_size / 1e6:.0f} MB; target: replay < 60 s, memory < 1 GiB")
    return 0


def _pinocchio_block(raws, models, datas, qdd) -> float:
    decoded = decode_joint_states(raws)
    q = np.vstack([g.position for g in decoded.groups])
    qd = np.vstack([g.velocity for g in decoded.groups])
    left, right = (np.ascontiguousarray(a) for a in (q[:, :6], q[:, 6:]))
    vl, vr = np.ascontiguousarray(qd[:, :6]), np.ascontiguousarray(qd[:, 6:])
    al, ar = qdd[:6].copy(), qdd[6:].copy()
    m0, m1 = models
    d0, d1 = datas
    start = time.perf_counter()
    for k in range(q.shape[0]):
        pin.rnea(m0, d0, left[k], vl[k], al)
        pin.rnea(m1, d1, right[k], vr[k], ar)
    return time.perf_counter() - start


if __name__ == "__main__":
    sys.exit(main())
