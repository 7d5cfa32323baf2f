#!/usr/bin/env python3
"""Benchmark of the yoke clearance table (paper, Joint Kinematics / figure 3): hexapod_ros/core/clearance/.

Builds the table at the paper's 0.1 degree step (901 x 901 nodes) with the progress bar, then reports:
- the build time and FCL calls per node;
- direct FCL queries per second (clearance_direct, whole-mesh BVH), and the table's interpolation error against them;
- vectorised look-ups per second, median of several runs on 2.4 million angle pairs (200,000 poses x 12 joints),
  for uniformly random angles (the cache-unfriendly worst case, the figure on the last line) and for smooth
  trajectory-like angles;
- the clearance landscape of the default yokes.

The last line is ``table_build_s=<n> lookups_per_s=<n>``.

    python bench/bench_clearance_table.py [--step 0.1] [--save]
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

try:
    from hexapod_ros.core import clearance as C
    from hexapod_ros.io import clearance_file as CF
except ImportError:  # run from a source tree without the package installed
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from hexapod_ros.core import clearance as C
    from hexapod_ros.io import clearance_file as CF

DEG = math.pi / 180.0


def _median_rate(fn, count: int, runs: int) -> float:
    fn()  # warm up (page faults, caches)
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return count / statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--step", type=float, default=0.1, help="grid step, degrees (default 0.1, the paper's)")
    ap.add_argument("--direct", type=int, default=400, help="direct FCL queries to time (default 400)")
    ap.add_argument("--poses", type=int, default=200_000, help="poses for the look-up timing (x 12 joints)")
    ap.add_argument("--runs", type=int, default=7, help="look-up timing runs (median)")
    ap.add_argument("--save", action="store_true", help="also store the table where load_or_build looks for it")
    args = ap.parse_args(argv)

    geom = C.YokeGeometry.from_mapping(C.DEFAULT_YOKE)
    verts, tris = C.yoke_mesh(geom)
    print(f"yoke: {geom.as_dict()}")
    print(f"mesh: {len(verts)} vertices, {len(tris)} triangles per yoke; key {geom.key(args.step)}")

    t0 = time.perf_counter()
    table = C.build_table(geom, step_deg=args.step, progress=True)
    build_s = time.perf_counter() - t0
    n = table.values.shape[0]
    half = n * (n + 1) // 2
    print(f"build: {n} x {n} nodes ({half} asked, the rest mirrored) in {build_s:.1f} s, "
          f"{table.fcl_calls / half:.2f} FCL calls per node, {half / build_s:.0f} nodes/s")

    rng = np.random.default_rng(1)
    ang = rng.uniform(0.0, 90.0, size=(args.direct, 2)) * DEG
    t0 = time.perf_counter()
    direct = C.clearance_direct(geom, ang[:, 0], ang[:, 1])
    direct_s = time.perf_counter() - t0
    err = np.abs(table.lookup(ang[:, 0], ang[:, 1]) - direct)
    print(f"direct: {args.direct / direct_s:.0f} FCL queries/s ({direct_s / args.direct * 1e6:.0f} us each); "
          f"table vs direct at {args.direct} random poses: max error {err.max() * 1e6:.2f} um, mean "
          f"{err.mean() * 1e6:.3f} um (proved bound {table.error_bound() * 1e6:.0f} um)")

    shape = (args.poses, 12)
    count = shape[0] * shape[1]
    a_rand = rng.uniform(-90.0, 90.0, size=shape) * DEG
    b_rand = rng.uniform(-90.0, 90.0, size=shape) * DEG
    lps = _median_rate(lambda: table.lookup(a_rand, b_rand), count, args.runs)
    t = np.linspace(0.0, 400.0, shape[0])[:, None]  # a 400 s trajectory at 500 Hz
    phase = np.arange(12)[None, :]
    a_smooth = 0.5 * np.sin(0.9 * t + phase) + 0.1 * np.sin(3.7 * t)
    b_smooth = 0.4 * np.sin(1.3 * t + 2 * phase) + 0.1 * np.cos(2.9 * t)
    lps_smooth = _median_rate(lambda: table.lookup(a_smooth, b_smooth), count, args.runs)
    print(f"lookup: {lps / 1e6:.1f} M/s on {count} random angle pairs, {lps_smooth / 1e6:.1f} M/s on a smooth "
          f"trajectory (median of {args.runs} runs, one core)")

    v = table.values
    step = table.step_deg
    idx = lambda deg: int(round(deg / step))  # noqa: E731
    pts = [(0, 0), (20, 20), (30, 30), (40, 0), (40, 40), (45, 45), (50, 50), (55, 55), (60, 0), (70, 0), (90, 0),
           (30, 80), (60, 60), (90, 90)]
    print("clearance (mm): " + ", ".join(f"({a},{b}) {v[idx(a), idx(b)] * 1e3:.2f}" for a, b in pts))
    grid = np.arange(n) * step
    mx = np.maximum.outer(grid, grid)
    print(f"clearance: min {v[mx <= 40 + 1e-9].min() * 1e3:.2f} mm while max(|alpha|,|beta|) <= 40 deg; "
          f"min {v[:, 0].min() * 1e3:.2f} mm about one axis alone")
    contact = v <= 0.0
    if contact.any():
        first = mx[contact].min()
        where = np.argwhere(contact & (mx == first))
        ia, ib = where[0]
        bend = math.degrees(math.acos(math.cos(grid[ia] * DEG) * math.cos(grid[ib] * DEG)))
        print(f"contact: first at max(|alpha|,|beta|) = {first:.1f} deg (alpha {grid[ia]:.1f}, beta {grid[ib]:.1f}, "
              f"bend {bend:.1f} deg); {contact.mean() * 100:.1f} % of the table is contact")
    else:
        print("contact: none in the table")

    if args.save:
        folder = CF.default_cache_dir()
        path = CF.save_table(table, folder / f"yoke_clearance_{table.key}.npz")
        print(f"saved {path}")
    print(f"table_build_s={build_s:.1f} lookups_per_s={lps:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
