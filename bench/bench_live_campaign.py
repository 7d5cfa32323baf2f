"""Benchmark of the live graph's timing: the paper's dry SISO campaign (2 x 202 s) on fake hardware, one process
per node, with a CPU hog beside it.

    source scripts/env.sh && .venv/bin/python bench/bench_live_campaign.py [--runs 1] [--hog 1] [--out DIR]

Each run designs (once) the campaign of ``config/multisine_siso_surge.yaml`` for the dry cylinder, starts ``--hog``
busy processes, and runs ``hexapod-run --fake`` (fake DMC-4080, fake NI 9239 with its NI 9402 edge counter, every
node its own process) into a fresh bag, while an observer in this process records what only the fakes know: every
rising edge of the controller's trigger output on the fake rig's clock (``/fake/trigger_line``) and the DAQ stream's
start on the same clock. Then the bag is identified twice, with the commanded and the measured input.

Reported per run, and on the LAST line (median over runs for the masses, the worst over runs for the skew):
``live_mass_rmse_kg=<commanded> live_trigger_skew_ms=<s> measured_mass_rmse_kg=<measured>``:

- the RMSE of the total mass over the 40 excited lines against the dry cylinder's 16.67 kg, with the commanded input
  (it carries the fake PID's lag: 40 Hz, need not reach 0.05 kg) and with the measured input (goal <= 0.05 kg;
  the offline figure is 0.035 kg);
- the largest misalignment between an experiment's ``/hexapod/trigger_edge`` (the DAQ sample the bag aligns the
  wrench by) and the true edge, in ms (goal <= 1 ms; one DAQ sample is 0.5 ms). An experiment without a
  TriggerEdge in the bag counts as infinitely misaligned.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = "81"  # its own domain, whatever scripts/env.sh exported (42)

import numpy as np  # noqa: E402

from hexapod_ros.io.config import config_dir  # noqa: E402
from hexapod_ros.io.bags import open_reader, typestore  # noqa: E402
from hexapod_ros.contract import TRIGGER_EDGE_TOPIC, TRIGGER_EDGE_TYPE, WRENCH_TOPIC  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))
from helpers import CpuHog, FakeRigTruth  # noqa: E402

MASS_KG = 16.67


def bag_edges(bag: Path) -> dict:
    """{experiment_id: (sample_index, fraction)} of the bag's TriggerEdges on the wrench stream."""
    reader, _ = open_reader(bag)
    ts = typestore()
    out = {}
    try:
        conns = [c for c in reader.connections if c.topic == TRIGGER_EDGE_TOPIC]
        for _c, _t, raw in reader.messages(connections=conns):
            m = ts.deserialize_cdr(raw, TRIGGER_EDGE_TYPE)
            if m.stream == WRENCH_TOPIC:
                out[m.experiment_id] = (int(m.sample_index), float(m.fraction))
    finally:
        reader.close()
    return out


def mass_rmse(ident_dir: Path) -> tuple[float, float, str]:
    doc = json.loads((ident_dir / "identification.json").read_text())
    m = np.array([row[0][0] for row in doc["total_mass"]], dtype=float)
    return float(np.sqrt(np.mean((m - MASS_KG) ** 2))), float(m.mean()), str(doc.get("input", "?"))


def one_run(design: Path, out: Path, hog: int, k: int) -> dict:
    bag = out / f"live{k}"
    truth = FakeRigTruth()
    t0 = time.monotonic()
    try:
        with CpuHog(hog):
            r = subprocess.run([sys.executable, "-m", "hexapod_ros.cli.run", str(design), "--bag", str(bag),
                                "--fake", "--quiet"], capture_output=True, text=True)
        time.sleep(1.0)
    finally:
        truth.close()
    if r.returncode != 0:
        raise SystemExit(f"hexapod-run failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
    wall = time.monotonic() - t0
    edges = bag_edges(bag)
    if truth.daq_start_ns is None:
        raise SystemExit("the fake DAQ never reported timeline_start_ns in its diagnostics")
    skews, mism = [], 0
    n_exp = 2
    for eid, (idx, frac) in sorted(edges.items()):
        t_bag = truth.daq_start_ns + (idx - frac) / truth.daq_rate * 1e9
        near = min(truth.edges_ns, key=lambda e: abs(e - t_bag)) if truth.edges_ns else None
        if near is None or abs(near - t_bag) > 0.5e9:
            skews.append(float("inf"))
            continue
        skews.append(abs(t_bag - near) * 1e-6)
        mism += int(idx != truth.true_index(near))
    skews += [float("inf")] * max(0, n_exp - len(edges))
    res = {"bag": str(bag), "wall_s": round(wall, 1), "edges": len(edges), "true_edges": len(truth.edges_ns),
           "index_mismatches": mism, "skew_ms": max(skews) if skews else float("inf")}
    for inp in ("commanded", "measured"):
        d = out / f"live{k}_{inp}"
        r = subprocess.run([sys.executable, "-m", "hexapod_ros.cli.sysid", "identify", str(bag), "--out", str(d),
                            "--input", inp, "--quiet"], capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"identify --input {inp} failed ({r.returncode}): {r.stderr.strip()[-2000:]}")
        rmse, mean, used = mass_rmse(d)
        res[f"{inp}_rmse_kg"], res[f"{inp}_mean_kg"], res[f"{inp}_used"] = rmse, mean, used
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--hog", type=int, default=1, help="busy processes beside the graph")
    ap.add_argument("--out", help="keep the bags here (default: a temporary directory)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        design_dir = out / "design"
        if not (design_dir / "design.json").exists():
            subprocess.run([sys.executable, "-m", "hexapod_ros.cli.multisine", "design",
                            str(config_dir() / "multisine_siso_surge.yaml"), "--out", str(design_dir), "--setup",
                            str(config_dir() / "setup_dry_cylinder.yaml"), "--quiet"], check=True,
                           stdout=subprocess.DEVNULL)
        runs = []
        for k in range(args.runs):
            res = one_run(design_dir / "design.json", out, args.hog, k)
            runs.append(res)
            print(json.dumps(res), flush=True)
        cmd = statistics.median(r["commanded_rmse_kg"] for r in runs)
        meas = statistics.median(r["measured_rmse_kg"] for r in runs)
        skew = max(r["skew_ms"] for r in runs)
        print(f"live_mass_rmse_kg={cmd:.4f} live_trigger_skew_ms={skew:.3f} measured_mass_rmse_kg={meas:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
