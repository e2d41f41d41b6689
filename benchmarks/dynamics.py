"""Dynamics speed, both backends side by side with Pinocchio on the same chains, in one process.

Run: ``python benchmarks/dynamics.py [--samples 100000] [--startup]``. Chains: the default master
device (two arms), random general 6- and 7-DOF chains (full inertias, arbitrary axes, no friction:
Pinocchio's rnea has none), the UR5e of ``test/data``, the iiwa14 of ``../shared`` (when it is
there) and, with ``pip install example-robot-data``, its UR10, Z1, xArm 7 and Panda.

Per chain: one state of P through ``Chain.inverse_dynamics`` (the device: ``Device``) against one
``pin.rnea`` call per arm; a trajectory of P per sample against a Python loop of ``pin.rnea``; one
state of forward dynamics against ``pin.aba``. Columns: the compiled backend, the generated Python,
Pinocchio [µs, median], and the ratios Pinocchio / ours (> 1: we are faster). ``--startup`` also
times a fresh process importing the package and building the default device, with each backend.
Fixed seeds, warm-up first, ``perf_counter_ns``. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))
from reference import pinocchio_model, random_arm, random_gravity  # noqa: E402  (the tests' builders)

import yaml  # noqa: E402

from lagrange_dynamics import Chain, default_model_path  # noqa: E402
from lagrange_dynamics.dynamics.device import Device  # noqa: E402
from lagrange_dynamics.model_files import read_device_file  # noqa: E402


def per_call_us(fn, repeats: int = 3000, warmup: int = 300) -> float:
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    clock = time.perf_counter_ns
    for k in range(repeats):
        t0 = clock()
        fn()
        samples[k] = clock() - t0
    return float(np.median(samples)) / 1e3


def batch_us(fn, count: int, repeats: int = 3) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        times.append((time.perf_counter_ns() - t0) / count / 1e3)
    return float(np.median(times))


def _urdf_case(name: str, path: Path, base: str, tip: str):
    """(name, our chains per backend, Pinocchio models of the same joints) of one URDF arm."""
    chains = {b: Chain.from_urdf(path, base, tip) if b == "compiled" else Chain(Chain.from_urdf(path, base, tip).spec,
                                                                                  backend="python")
              for b in ("compiled", "python")}
    full = pin.buildModelFromUrdf(str(path))
    keep = set(chains["compiled"].joint_names)
    lock = [full.getJointId(j) for j in full.names[1:] if j not in keep]
    model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
    return name, chains, [model]


def cases(include_shared: bool) -> list:
    out = []
    spec = read_device_file(default_model_path())
    raw = yaml.safe_load(default_model_path().read_text())
    devices = {"compiled": Device(spec), "python": Device(spec, backend="python")}
    out.append(("master device (2 × 6 DOF)", devices, [pinocchio_model(arm, raw["gravity"]) for arm in raw["arms"]]))
    for n, seed in ((6, 1), (7, 2)):
        rng = np.random.default_rng(seed)
        arm, gravity = random_arm(rng, n, friction=False), random_gravity(rng)
        chains = {"compiled": Chain.from_dict(arm, gravity), "python": Chain(Chain.from_dict(arm, gravity).spec,
                                                                              backend="python")}
        out.append((f"random general {n}-DOF", chains, [pinocchio_model(arm, gravity)]))
    out.append(_urdf_case("UR5e (test/data)", ROOT / "test" / "data" / "ur5e.urdf", "base_link", "tool0"))
    if include_shared:
        iiwa = _shared_iiwa()
        if iiwa is not None:
            out.append(_urdf_case("iiwa14 (../shared bag)", iiwa, "world", "tool0"))
    robots = _example_robot_data()
    if robots is not None:
        for name, rel, base, tip in (("UR10 (example-robot-data)", "ur_description/urdf/ur10_robot.urdf", "base_link", "tool0"),
                                     ("Z1 (example-robot-data)", "z1_description/urdf/z1.urdf", "link00", "link06"),
                                     ("xArm 7 (example-robot-data)", "xarm_description/urdf/xarm7.urdf", "link_base", "link7"),
                                     ("Panda (example-robot-data)", "panda_description/urdf/panda.urdf", "panda_link0",
                                      "panda_link7")):
            out.append(_urdf_case(name, robots / rel, base, tip))
    return out


def _shared_iiwa() -> Path | None:
    bag = ROOT.parent / "shared" / "data" / "bags" / "iiwa14_sim_effort_jointspace"
    if not bag.exists():
        return None
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        connections = [c for c in r.connections if c.topic == "/robot_description"]
        text = next(r.deserialize(raw, c.msgtype).data for c, _, raw in r.messages(connections=connections))
    path = Path(tempfile.mkdtemp()) / "iiwa14.urdf"  # read from ../shared, written only to a temporary file
    path.write_text(text)
    return path


def _example_robot_data() -> Path | None:
    import site
    for base in site.getsitepackages():
        robots = Path(base) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if robots.exists():
            return robots
    return None


def measure(name: str, ours: dict, models: list, count: int) -> list:
    """The rows of one chain (or device)."""
    rng = np.random.default_rng(0)
    datas = [m.createData() for m in models]
    sizes = [m.nq for m in models]
    n = sum(sizes)
    q, qd, qdd = rng.uniform(-1, 1, (3, n))
    parts = np.cumsum([0] + sizes)
    pieces = [(m, d, q[a:b].copy(), qd[a:b].copy(), qdd[a:b].copy()) for m, d, a, b in zip(models, datas, parts, parts[1:])]

    def pin_one():
        for m, d, qa, qda, qdda in pieces:
            pin.rnea(m, d, qa, qda, qdda)

    def pin_aba():
        for m, d, qa, qda, qdda in pieces:
            pin.aba(m, d, qa, qda, qdda)

    calls = f"{len(models)} × " if len(models) > 1 else ""
    rows = [(f"{name}: P, one state", {b: per_call_us(lambda c=c: c.inverse_dynamics(q, qd, qdd)) for b, c in ours.items()},
             f"{calls}rnea", per_call_us(pin_one))]
    rows.append((f"{name}: forward dynamics, one state",
                 {b: per_call_us(lambda c=c: c.forward_dynamics(q, qd, qdd), repeats=1000) for b, c in ours.items()},
                 f"{calls}aba", per_call_us(pin_aba, repeats=1000)))
    Q, QD, QDD = rng.uniform(-1, 1, (3, count, n))
    m0, d0 = models[0], datas[0]
    k0 = sizes[0]

    def pin_loop():
        out = np.empty((count, k0))
        for k in range(count):
            out[k] = pin.rnea(m0, d0, Q[k, :k0], QD[k, :k0], QDD[k, :k0])
        return out

    first = next(iter(ours.values()))
    arm = (lambda c: next(iter(c.arms.values()))) if hasattr(first, "arms") else (lambda c: c)
    rows.append((f"{name}: P, trajectory of {count} (per sample, one arm)",
                 {b: batch_us(lambda c=c: arm(c).inverse_dynamics(Q[:, :k0], QD[:, :k0], QDD[:, :k0]), count)
                  for b, c in ours.items()}, "Python loop of rnea", batch_us(pin_loop, count, repeats=1)))
    few = min(count, 10_000)  # Y is (n, 12 n) a sample: 10,000 of them are 35 MB for 6 joints

    def pin_regressor_loop():
        for k in range(few):
            pin.computeJointTorqueRegressor(m0, d0, Q[k, :k0], QD[k, :k0], QDD[k, :k0])

    rows.append((f"{name}: regressor Y, trajectory of {few} (per sample, one arm)",
                 {b: batch_us(lambda c=c: arm(c).regressor(Q[:few, :k0], QD[:few, :k0], QDD[:few, :k0]), few)
                  for b, c in ours.items()}, "Python loop of computeJointTorqueRegressor",
                 batch_us(pin_regressor_loop, few, repeats=1)))
    return rows


def startup() -> list[str]:
    """A fresh process: importing the package and building the default device, with each backend
    (the compiled one is built at install time: nothing compiles at start-up), median of five."""
    code = ("import time; t = time.perf_counter(); from lagrange_dynamics import load_device, default_model_path; "
            "d = load_device(default_model_path()); print(f'{time.perf_counter() - t:.3f}', d.backend)")
    lines = []
    for backend in ("compiled", "python"):
        env = dict(os.environ, LAGRANGE_DYNAMICS_BACKEND=backend)
        runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd="/")
                for _ in range(5)]
        seconds = sorted(float(r.stdout.split()[0]) for r in runs if r.returncode == 0)
        lines.append(f"import + default device, {backend} backend: {seconds[len(seconds) // 2]:.3f} s (median of 5)")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000, help="trajectory length for the batched case")
    parser.add_argument("--startup", action="store_true", help="also time the kernels' cold and cached start")
    parser.add_argument("--no-shared", action="store_true", help="leave out the ../shared iiwa14")
    args = parser.parse_args()
    rows = []
    for name, ours, models in cases(not args.no_shared):
        rows += measure(name, ours, models, args.samples)
    print(f"# lagrange_dynamics dynamics benchmark: Python {platform.python_version()}, numpy {np.__version__}, "
          f"pinocchio {pin.__version__}, {platform.machine()}, {os.cpu_count()} cores")
    print("| case | compiled µs | python µs | reference | ref µs | ref/compiled | ref/python |")
    print("|---|---:|---:|---|---:|---:|---:|")
    for case, ours, ref, ref_us in rows:
        print(f"| {case} | {ours['compiled']:.2f} | {ours['python']:.2f} | {ref} | {ref_us:.2f} | "
              f"{ref_us / ours['compiled']:.2f} | {ref_us / ours['python']:.2f} |")
    if args.startup:
        print()
        for line in startup():
            print(line)


if __name__ == "__main__":
    main()
