"""Benchmark of the offline identification (Part C): a full MIMO campaign read from its bag and identified.

6 experiments x 2 realizations x 10 periods of 20 s at 1 kHz (40 lines, 0.4-2.35 Hz), 6 inputs and 6 outputs, ramps
of 1 s: 12 x 202 s, 2.42 M setpoint and 2.42 M wrench samples. The bag is simulated once on the twin (dry cylinder,
noise, a 41.1 ms delay) and cached under ~/.cache/hexapod_ros/bench/; each timed run is a fresh process that reads the
bag with :mod:`hexapod_ros.io.bags`, segments it and runs :func:`hexapod_ros.app.identification.identify` (robust LPM,
delay estimated, two passes). Reports bag reading and estimation separately, the median of ``--runs`` runs, and the
process's peak RSS.

Last line: ``campaign_seconds=<median read + identify> peak_mb=<largest peak RSS>``.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent

CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from hexapod_ros.app.identification import experiment_data, identify
from hexapod_ros.io.bags import read_bag, segment_experiments
from hexapod_ros.io.setup import parse_setup
t_import = time.perf_counter() - t0
t0 = time.perf_counter()
rec = read_bag(sys.argv[1])
records = segment_experiments(rec)
exps = [experiment_data(r) for r in records]
setup = parse_setup(rec.setup_text)
t_read = time.perf_counter() - t0
t0 = time.perf_counter()
ident = identify(exps, setup)
t_est = time.perf_counter() - t0
import numpy as np
M = ident.total_mass.mean(axis=0)
print(json.dumps({"import_s": t_import, "read_s": t_read, "estimate_s": t_est,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "delay_s": ident.delay_s, "diag": np.diag(M).tolist(),
                  "offdiag_max": float(np.abs(M - np.diag(np.diag(M))).max()),
                  "experiments": len(exps), "samples": int(sum(e.sp.shape[0] + e.w.shape[0] for e in exps))}))
"""


def make_bag(path: Path, *, seed: int = 11, **effects) -> None:
    """Simulate the benchmark's MIMO campaign into ``path`` (once): the dry cylinder with noise, a 41.1 ms delay
    and any further twin ``effects`` (bench_diagnose.py hides a load coupling in it)."""
    from hexapod_ros.app.campaign import simulate_campaign
    from hexapod_ros.io.config import config_dir
    from hexapod_ros.core.multisine import MultisineSpec, design_multisine
    from hexapod_ros.core.twin import TwinModel
    from hexapod_ros.io.setup import load_setup
    setup = load_setup(config_dir() / "setup_dry_cylinder.yaml")
    dofs = ("x", "y", "z", "roll", "pitch", "yaw")
    spec = MultisineSpec(dofs=dofs, spectrum="flat_acceleration", realizations=2, periods=10, seed=7,
                         peak={d: (0.005 if d in "xyz" else 0.02) for d in dofs})
    design = design_multisine(spec, optimise=False)  # the phases do not matter to the identification's speed
    model = TwinModel.from_setup(setup, noise_std=np.array([0.5] * 3 + [0.05] * 3), delay_s=0.0411, **effects)
    tmp = path.with_name(path.name + ".tmp")
    if tmp.exists():
        import shutil
        shutil.rmtree(tmp)
    t0 = time.perf_counter()
    simulate_campaign(design, setup.text, model, tmp, seed=seed,
                      progress=lambda n, tot: print(f"  simulated {n}/{tot} ({time.perf_counter() - t0:.0f} s)",
                                                    file=sys.stderr, flush=True))
    tmp.rename(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--bag", help="bag to identify (default: the cached simulated campaign)")
    args = ap.parse_args(argv)
    if args.bag:
        bag = Path(args.bag)
    else:
        cache = Path(os.environ.get("HEXAPOD_CACHE", Path.home() / ".cache" / "hexapod_ros")) / "bench"
        cache.mkdir(parents=True, exist_ok=True)
        bag = cache / "mimo_campaign_v1"
        if not bag.exists():
            print(f"simulating the campaign into {bag} (once)", file=sys.stderr)
            make_bag(bag)
    size = sum(f.stat().st_size for f in bag.rglob("*") if f.is_file()) / 1e6
    print(f"bag {bag}: {size:.0f} MB")
    results = []
    for r in range(args.runs):
        out = subprocess.run([sys.executable, "-c", CHILD, str(bag)], capture_output=True, text=True, check=False)
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            return 1
        res = json.loads(out.stdout.strip().splitlines()[-1])
        results.append(res)
        print(f"run {r + 1}: read {res['read_s']:.2f} s, estimate {res['estimate_s']:.2f} s, "
              f"peak {res['peak_mb']:.0f} MB (imports {res['import_s']:.2f} s, not counted)")
    res = results[-1]
    print(f"{res['experiments']} experiments, {res['samples'] / 1e6:.2f} M samples; delay "
          f"{res['delay_s'] * 1e3:.2f} ms; diagonal total mass " + ", ".join(f"{v:.4g}" for v in res["diag"])
          + f"; largest off-diagonal {res['offdiag_max']:.3g}")
    read = float(np.median([r["read_s"] for r in results]))
    est = float(np.median([r["estimate_s"] for r in results]))
    total = float(np.median([r["read_s"] + r["estimate_s"] for r in results]))
    peak = max(r["peak_mb"] for r in results)
    print(f"median of {len(results)}: bag reading {read:.2f} s, estimation {est:.2f} s")
    print(f"campaign_seconds={total:.2f} peak_mb={peak:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
