"""Benchmark of the diagnosis (Part E): a full MIMO campaign with two hidden effects, diagnosed with the whole catalogue.

6 experiments x 2 realizations x 10 periods of 20 s at 1 kHz (40 lines, 0.4-2.35 Hz, the same design as
``bench_sysid.py``), dry cylinder, noise 0.5 N / 0.05 N m, recorded with a 41.1 ms delay and a load coupling of the
fx / fy gauges (k = -5e-4 1/N: -8 % at the static 163 N). The bag is simulated once and cached under
``~/.cache/hexapod_ros/bench/``. Each timed run is a fresh process running ``hexapod-sysid diagnose`` as an
operator would (bag reading, the seven effects fitted and selected, the residual analysis, the model file, the
identification before and after the corrections, the plots and the report); the split is printed.

Last line: ``diagnose_seconds=<median of the runs, whole command>``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

BAG = Path.home() / ".cache" / "hexapod_ros" / "bench" / "mimo_campaign_episode_v1"

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from hexapod_ros.cli.sysid import run_diagnose
t_import = time.perf_counter() - t0
marks = []
t0 = time.perf_counter()
doc, diag = run_diagnose(sys.argv[1], sys.argv[2], progress=lambda m: marks.append((time.perf_counter() - t0, m)))
total = time.perf_counter() - t0
ident_at = next((t for t, m in marks if m.startswith("identifying")), total)
print(json.dumps({"import_s": t_import, "total_s": total, "selection_s": ident_at,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "findings": [(f["effect"], f["parameters"]) for f in doc["findings"]],
                  "baseline": doc["baseline"]["residual_rel"], "extended": doc["extended"]["residual_rel"],
                  "n_residuals": doc["n_residuals"], "chi2": doc["extended"]["chi2"],
                  "mass_after": {d: e["total_mass_mean"] for d, e in doc["identification"]["after"]["errors"].items()},
                  "mass_before": {d: e["total_mass_mean"] for d, e in doc["identification"]["before"]["errors"].items()}}))
"""


def make_bag(path: Path) -> None:
    """bench_sysid.py's campaign with a fx / fy load coupling of -5e-4 1/N hidden in it too."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_sysid import make_bag as make_campaign
    make_campaign(path, seed=13, loadcell_coupling=(-5e-4, -5e-4))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--bag", help="bag to diagnose (default: the cached simulated campaign)")
    args = ap.parse_args(argv)
    bag = Path(args.bag) if args.bag else BAG
    if not bag.exists():
        print(f"simulating the benchmark campaign into {bag} (once)", file=sys.stderr)
        bag.parent.mkdir(parents=True, exist_ok=True)
        make_bag(bag)
    runs = []
    env = dict(os.environ)
    for k in range(args.runs):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            res = subprocess.run([sys.executable, "-c", CHILD, str(bag), out], capture_output=True, text=True,
                                 env=env)
            wall = time.perf_counter() - t0
            if res.returncode != 0:
                print(res.stderr, file=sys.stderr)
                return 1
            r = json.loads(res.stdout.strip().splitlines()[-1])
            runs.append(r)
            print(f"run {k + 1}: {r['total_s']:.1f} s (selection and fits {r['selection_s']:.1f} s, then the "
                  f"identifications, plots and report), process {wall:.1f} s, peak {r['peak_mb']:.0f} MB")
    r = runs[-1]
    print(f"findings: {r['findings']}")
    print(f"residual {r['baseline']:.4f} -> {r['extended']:.4f}; chi2 {r['chi2']:.0f} over {r['n_residuals']} residuals")
    print(f"total mass before / after the corrections: {r['mass_before']} / {r['mass_after']}")
    med = float(np.median([x["total_s"] for x in runs]))
    sel = float(np.median([x["selection_s"] for x in runs]))
    print(f"median of {len(runs)}: {med:.1f} s, of which the effect search {sel:.1f} s; peak RSS "
          f"{max(x['peak_mb'] for x in runs):.0f} MB")
    print(f"diagnose_seconds={med:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
