"""Replay speed on a generated hour of 12-joint JointState at 1 kHz (3.6 M messages).

Run: ``python benchmarks/replay.py [--hours 1.0] [--keep DIR]``. Writes the bag (MCAP: the
JointStates plus one streaming setpoint), replays it with ``lagrange-replay --state-source measured
--mcap`` in a child process (read, compute, write), and prints wall time, samples/s and the child's
peak memory; then, in this process, a Pinocchio Python loop (rnea per arm per sample) over the
same decoded samples; then where the time goes: each stage of a replay alone, one after another in
this process, on the first ``--stage-samples`` states (reading in-process and through the reading
process, decoding, computing, encoding, writing with either MCAP engine), per hour of states.
Nothing is asserted.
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
from lagrange_dynamics.codecs.float64_array_cdr import EffortCommandEncoder  # noqa: E402

BLOCK = 100_000


def generate(path: Path, samples: int, names: list[str], position_limits: np.ndarray) -> float:
    """States inside the model's limits (every one is computed, none rejected)."""
    start = time.perf_counter()
    amplitude = np.minimum(0.6, 0.8 * 0.5 * (position_limits[:, 1] - position_limits[:, 0]))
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
            q = amplitude * np.sin(0.5 * t[:, None] + k)
            qd = 0.5 * amplitude * np.cos(0.5 * t[:, None] + k)
            stamps = t0 + idx * 1_000_000
            for stamp, data in zip(stamps.tolist(), encoder.encode(stamps, q, qd, np.zeros_like(q))):
                bag.write("/joint_states", data, stamp, stamp)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--stage-samples", type=int, default=360_000, help="states timed stage by stage")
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
    gen_s = generate(bag, samples, names, device.position_limits)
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
    print(f"\nreplay output {out.stat().st_size / 1e6:.0f} MB; target: one hour in < 20 s, memory < 1 GiB")
    _stages(bag, folder, device, min(samples, args.stage_samples))
    return 0


def _stages(bag: Path, folder: Path, device, samples: int) -> None:
    """Each stage alone, in seconds per hour of 1 kHz states (3.6 M)."""
    per_hour = 3.6e6 / samples
    rows = []

    def timed(name, run):
        start = time.perf_counter()
        result = run()
        rows.append((name, (time.perf_counter() - start) * per_hour))
        return result

    def read(prefetch):
        raws = []
        with BagSource(bag) as source:
            for _, _, data in source.messages(["/joint_states"], prefetch=prefetch):
                raws.append(data)
                if len(raws) == samples:
                    break
        return raws

    raws = timed("read, in this process (rosbags)", lambda: read(False))
    timed("read, through the reading process (what this process waits)", lambda: read(True))
    decoded = timed("decode JointStates (codecs/joint_state_cdr.py)",
                    lambda: [decode_joint_states(raws[k:k + 20_000]) for k in range(0, samples, 20_000)])
    q = np.vstack([g.position for d in decoded for g in d.groups])
    qd = np.vstack([g.velocity for d in decoded for g in d.groups])
    qdd = np.broadcast_to(0.3 * np.cos(np.arange(device.n)), q.shape)
    effort = timed(f"inverse dynamics, batched ({device.backend})", lambda: device.inverse_dynamics(q, qd, qdd))
    stamps = 1_700_000_000_000_000_000 + np.arange(samples, dtype=np.int64) * 1_000_000
    states, commands = JointStateEncoder(list(device.joint_names)), EffortCommandEncoder(device.n)
    encoded = timed("encode ~/torques and ~/effort_commands", lambda: [
        (states.encode(stamps[k:k + 20_000], q[k:k + 20_000], qd[k:k + 20_000], effort[k:k + 20_000]),
         commands.encode(effort[k:k + 20_000])) for k in range(0, samples, 20_000)])
    for engine in ("mcap", "foxglove"):
        path = folder / f"stage_{engine}.mcap"
        path.unlink(missing_ok=True)

        def write():
            with Ros2McapFile(path, engine=engine) as out:
                out.add_topic("/t", "sensor_msgs/msg/JointState")
                out.add_topic("/c", "std_msgs/msg/Float64MultiArray")
                for k, (torques, efforts) in zip(range(0, samples, 20_000), encoded):
                    times = stamps[k:k + 20_000].tolist()
                    out.write_many("/t", torques, times)
                    out.write_many("/c", efforts, times)
        timed(f"write both topics, engine {engine}", write)
    print(f"\nwhere the time goes (each stage alone, {samples:,} states, s per hour of 1 kHz states):")
    print("| stage | s per hour |")
    print("|---|---|")
    for name, seconds in rows:
        print(f"| {name} | {seconds:.1f} |")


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
