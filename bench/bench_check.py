"""Benchmark of the whole-trajectory safety check (Part A).

Checks a 202 s trajectory at 1 kHz (202,000 poses: the paper's SISO experiment length, 10 periods of 20 s plus
1 s ramps) in all six DOFs about the paper's payload datum: inverse kinematics, actuator speeds and accelerations,
U-joint angles, yoke clearance look-up, quasi-static dynamics and every limit. Reports the median of several runs,
the peak memory of the process, forward-kinematics throughput and the clearance table's build time.

Last line: ``poses_per_s=<number>``.
"""
from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time

import numpy as np

from hexapod_ros.io.clearance_file import load_or_build, table_for_hexapod
from hexapod_ros.core.dynamics import Payload
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.core.kinematics import Datum, forward_kinematics, inverse_kinematics
from hexapod_ros.core.limits import check_trajectory
from hexapod_ros.core.motion import minimum_jerk

DATUM = (0.0, 0.0, -0.375, 0.0, 0.0, 0.0)
PAYLOAD = Payload(16.67, (0.0, 0.0, -0.375), ((0.7, 0, 0), (0, 0.7, 0), (0, 0, 0.1)))


def trajectory(seconds=200.0, ramp=1.0, rate=1000.0, seed=0):
    """A 6-DOF multisine over 0.4-2.35 Hz (0.05 Hz lines) with C1 polynomial ramps, like the paper's figure 8."""
    rng = np.random.default_rng(seed)
    n_ramp = int(round(ramp * rate))
    n = int(round(seconds * rate))
    t = np.arange(n + 2 * n_ramp) / rate
    lines = np.arange(8, 48) * 0.05
    amp = np.array([0.010, 0.010, 0.010, np.radians(1.0), np.radians(1.0), np.radians(1.0)])
    tt = t - t[n_ramp]
    P = np.zeros((t.size, 6))
    for k in range(6):
        ph = rng.uniform(0, 2 * np.pi, lines.size)
        sig = (np.sin(2 * np.pi * lines[None, :] * tt[:, None] + ph) / (2 * np.pi * lines) ** 2).sum(1)
        P[:, k] = amp[k] * sig / np.abs(sig).max()
    s = np.ones(t.size)  # smooth ramps: quintic 0 -> 1 (C2)
    w = minimum_jerk(np.arange(n_ramp) / n_ramp)
    s[:n_ramp] = w
    s[-n_ramp:] = w[::-1]
    return t, P * s[:, None]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--skip-table-build", action="store_true", help="do not time a fresh 0.1 deg table build")
    args = ap.parse_args(argv)
    h = load_hexapod()
    table = table_for_hexapod(h, progress=False)
    t, P = trajectory()
    print(f"trajectory: {t.size} poses over {t[-1]:.1f} s, 6 DOFs", flush=True)
    t0 = time.perf_counter()
    check_trajectory(h, t[:100], P[:100], datum_in_platform=DATUM, payload=PAYLOAD, clearance_table=table)
    print(f"warm-up (compiles the kernels, or loads them from numba's cache): {time.perf_counter() - t0:.2f} s")
    times = []
    for _ in range(args.runs):
        t0 = time.perf_counter()
        report = check_trajectory(h, t, P, datum_in_platform=DATUM, payload=PAYLOAD, clearance_table=table)
        times.append(time.perf_counter() - t0)
    print(report.table())
    med = statistics.median(times)
    print(f"check: median {med:.3f} s over {args.runs} runs (min {min(times):.3f}, max {max(times):.3f})")

    d = Datum.of(h, DATUM)
    sub = P[::10]
    L = inverse_kinematics(d, sub)
    fk_t = []
    for _ in range(3):
        t0 = time.perf_counter()
        X = forward_kinematics(d, L)
        fk_t.append(time.perf_counter() - t0)
    fk_rate = sub.shape[0] / statistics.median(fk_t)
    print(f"forward kinematics: {fk_rate:,.0f} poses/s (median of 3, {sub.shape[0]} poses from home, "
          f"max error {np.abs(X - sub).max():.1e})")

    if not args.skip_table_build:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            load_or_build(h.yoke, step_deg=h.clearance_step_deg, cache_dir=tmp, progress=False)
            print(f"clearance table build: {time.perf_counter() - t0:.1f} s at {h.clearance_step_deg} deg "
                  f"(cached afterwards)")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"peak memory (process RSS, Python and libraries included): {peak:.0f} MB")
    print(f"poses_per_s={t.size / med:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
