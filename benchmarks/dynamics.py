"""Dynamics speed, side by side with Pinocchio on the same chains (the default master device).

Run: ``python benchmarks/dynamics.py [--samples 100000]``. Prints one row per case: our median and
p99 per call or per sample [µs], Pinocchio's, and the ratio (Pinocchio time / ours: > 1 means we are
faster). Fixed seed, warm-up first, ``perf_counter_ns``. Nothing here is asserted.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
from reference import pinocchio_model  # noqa: E402  (the tests' chain → Pinocchio builder)

import yaml  # noqa: E402

from lagrange_dynamics import default_model_path, load_device  # noqa: E402


def per_call_us(fn, repeats: int = 3000, warmup: int = 300) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    clock = time.perf_counter_ns
    for k in range(repeats):
        t0 = clock()
        fn()
        samples[k] = clock() - t0
    return float(np.median(samples)) / 1e3, float(np.percentile(samples, 99)) / 1e3


def batch_us(fn, count: int, repeats: int = 5) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        times.append((time.perf_counter_ns() - t0) / count / 1e3)
    return float(np.median(times)), float(np.max(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000, help="trajectory length for the batched case")
    args = parser.parse_args()
    device = load_device(default_model_path())
    raw = yaml.safe_load(default_model_path().read_text())
    left = device.arms["left"]
    models = [pinocchio_model(arm, raw["gravity"]) for arm in raw["arms"]]
    datas = [m.createData() for m in models]
    rng = np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1, 1, (3, 12))
    ql, qdl, qddl = q[:6].copy(), qd[:6].copy(), qdd[:6].copy()
    qr, qdr, qddr = q[6:].copy(), qd[6:].copy(), qdd[6:].copy()
    m0, d0 = models[0], datas[0]
    m1, d1 = models[1], datas[1]

    rows = []

    def row(case: str, ours, ref, ref_name: str) -> None:
        rows.append((case, ours[0], ours[1], ref_name, ref[0], ref[1], ref[0] / ours[0]))

    row("P, one arm (6 DOF), single state", per_call_us(lambda: left.inverse_dynamics(ql, qdl, qddl)),
        per_call_us(lambda: pin.rnea(m0, d0, ql, qdl, qddl)), "rnea")
    row("P, device (12 DOF), single state", per_call_us(lambda: device.inverse_dynamics(q, qd, qdd)),
        per_call_us(lambda: (pin.rnea(m0, d0, ql, qdl, qddl), pin.rnea(m1, d1, qr, qdr, qddr))), "2 × rnea")
    row("gravity U(q,0), device, single state", per_call_us(lambda: device.gravity_forces(q)),
        per_call_us(lambda: (pin.computeGeneralizedGravity(m0, d0, ql), pin.computeGeneralizedGravity(m1, d1, qr))),
        "2 × gravity")
    row("M, one arm, single state (seed's A/B/C)", per_call_us(lambda: left.mass_matrix(ql), repeats=1000),
        per_call_us(lambda: pin.crba(m0, d0, ql)), "crba")
    row("U, one arm, single state (seed's ∂M/∂q)", per_call_us(lambda: left.bias_forces(ql, qdl), repeats=1000),
        per_call_us(lambda: pin.nonLinearEffects(m0, d0, ql, qdl)), "nle")

    count = args.samples
    Q, QD, QDD = rng.uniform(-1, 1, (3, count, 6))

    def pin_loop():
        out = np.empty((count, 6))
        for k in range(count):
            out[k] = pin.rnea(m0, d0, Q[k], QD[k], QDD[k])
        return out

    ours_batch = batch_us(lambda: left.inverse_dynamics(Q, QD, QDD), count)
    row(f"P, one arm, batched N={count} (per sample)", ours_batch, batch_us(pin_loop, count, repeats=3),
        "Python loop of rnea")
    one_call = per_call_us(lambda: pin.rnea(m0, d0, ql, qdl, qddl))
    rows.append((f"P, one arm, batched N={count} (per sample)", ours_batch[0], ours_batch[1], "rnea, one call",
                 one_call[0], one_call[1], one_call[0] / ours_batch[0]))
    small = 2000
    ours_m = batch_us(lambda: left.mass_matrix(Q[:small]), small, repeats=3)
    row(f"M, one arm, batched N={small} (per sample)", ours_m,
        batch_us(lambda: [pin.crba(m0, d0, Q[k]) for k in range(small)], small, repeats=3), "Python loop of crba")

    print(f"# lagrange_dynamics dynamics benchmark — Python {platform.python_version()}, numpy {np.__version__}, "
          f"pinocchio {pin.__version__}, {platform.machine()}, {platform.processor() or 'cpu'}")
    header = f"| {'case':46} | ours p50 µs | ours p99 µs | reference | ref p50 µs | ref p99 µs | ref/ours |"
    print(header)
    print("|" + "---|" * 7)
    for case, o50, o99, ref, r50, r99, ratio in rows:
        print(f"| {case:46} | {o50:11.2f} | {o99:11.2f} | {ref} | {r50:10.2f} | {r99:10.2f} | {ratio:8.2f} |")
    device_row = rows[1]
    print(f"\ndevice P single state: {device_row[1]:.2f} µs = {device_row[1] / device_row[4]:.1f}× two rnea calls "
          f"(target ≤ 10×); batched P vs Python rnea loop: ratio {rows[5][6]:.2f} (target ≥ 1)")


if __name__ == "__main__":
    main()
