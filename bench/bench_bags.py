"""Benchmark of the bag writer and reader (hexapod_ros.io.bags).

A campaign of 12 experiments of 202 s at 1 kHz (2 x 1 s ramps + 10 periods of 20 s), setpoint and wrench streams of
6 channels (2 x 2.424 M samples), 100 samples a block (about 48,500 SampleBlocks), written into a temporary
directory with :class:`BagWriter`, then read back 3 times with :func:`read_bag` + :func:`segment_experiments`
(checked bit for bit against what was written on the first read).

Last line: ``read_seconds=<median> write_seconds=<x> mb=<bag size>``.
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hexapod_ros import contract as C
from hexapod_ros.io import bags as B


def campaign(rng, n_exp: int, seconds: float, rate: float):
    n = int(round(seconds * rate))
    for e in range(n_exp):
        design = {"experiment": e, "realization": e // 6, "sample_rate": rate, "period_samples": 20000,
                  "periods": 10, "ramp_in_s": 1.0, "ramp_out_s": 1.0, "excited_lines": list(range(8, 48)),
                  "dofs": list(C.SETPOINT_CHANNELS)}
        yield e, design, rng.standard_normal((n, 6)), rng.standard_normal((n, 6))


def write(path: Path, n_exp: int, seconds: float, rate: float, block: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = 1_700_000_000 * B._NS
    sp_i = wr_i = 0
    truth = []
    with B.BagWriter(path) as w:
        w.write_setup("gravity: 9.80665\n", t)
        for e, design, sp, wr in campaign(rng, n_exp, seconds, rate):
            eid = f"exp{e:02d}"
            w.write_event(t + B._NS, eid, C.START, json.dumps(design))
            trig = t + 2 * B._NS
            w.write_event(trig, eid, C.TRIGGER)
            sp_i = w.write_blocks(C.SETPOINT_TOPIC, trig, rate, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS,
                                  C.SETPOINT_FRAME, sp, first_index0=sp_i, block_size=block)
            wr_i = w.write_blocks(C.WRENCH_TOPIC, trig, rate, C.WRENCH_CHANNELS, C.WRENCH_UNITS, C.WRENCH_FRAME,
                                  wr, first_index0=wr_i, block_size=block)
            t = trig + int(round(sp.shape[0] * B._NS / rate))
            w.write_event(t, eid, C.END)
            w.flush()
            truth.append((sp, wr))
    return truth


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--experiments", type=int, default=12)
    ap.add_argument("--seconds", type=float, default=202.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--block", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "campaign"
        t0 = time.perf_counter()
        truth = write(path, args.experiments, args.seconds, args.rate, args.block)
        write_s = time.perf_counter() - t0
        mb = sum(f.stat().st_size for f in path.iterdir()) / 1e6
        times = []
        for r in range(args.repeats):
            t0 = time.perf_counter()
            rec = B.read_bag(path)
            exps = B.segment_experiments(rec)
            times.append(time.perf_counter() - t0)
            if r == 0:
                assert len(exps) == args.experiments, (len(exps), rec.warnings)
                for x, (sp, wr) in zip(exps, truth):
                    assert np.array_equal(x.setpoint.data, sp) and np.array_equal(x.wrench.data, wr)
                assert not rec.warnings, rec.warnings
            del rec, exps
            print(f"read {r}: {times[-1]:.3f} s")
        n = sum(sp.shape[0] for sp, _ in truth)
        print(f"{args.experiments} experiments, 2 streams x {n} samples x 6 channels, {args.block} samples a block")
        print(f"write {write_s:.3f} s, read (median of {args.repeats}) {statistics.median(times):.3f} s, "
              f"bag {mb:.1f} MB")
        print(f"read_seconds={statistics.median(times):.3f} write_seconds={write_s:.3f} mb={mb:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
