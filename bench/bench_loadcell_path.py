"""Benchmark of the live load-cell path (Part D): fake DAQ -> loadcell node -> recorder, one process each.

For each rate (default: the NI 9239's 1666.7 S/s, the allowed rate nearest 1 kHz, then 10 kS/s; blocks of 100
samples) the three nodes run for ``--seconds`` (default 600) on loopback DDS; then the bag is read back:
- lost samples: gaps in ``/loadcell/wrench``'s first_index, and samples the DAQ published but the bag lacks;
- CPU per node (utime + stime from /proc over the run, % of one core);
- latency from sample to bag: the recorder's log time (the DDS receive time) of each block minus the time of the
  block's last sample (its stamp plus (n - 1) / rate): median and 99th percentile.
Then the Galil stream: ``bench_galil_stream`` (60 s of a 6-axis trajectory in 2 ms contour segments to the fake
controller): the buffer's fewest queued segments and underruns.

Last line: ``loadcell_10khz_lost=<n> p99_latency_ms=<p99 at 10 kS/s>``.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_rate(rate: float, seconds: float, work: Path) -> dict:
    env = dict(os.environ)
    bag = work / f"path_{int(rate)}"
    py = sys.executable
    nodes = {
        "daq": [py, "-m", "hexapod_ros.nodes.daq", "--ros-args", "-p", f"sample_rate:={rate}", "-p",
                "block_size:=100", "-p", "fake_noise_v:=0.0002", "-p", "fake_wrench:=[0.0,0.0,163.5,0.0,0.0,0.0]"],
        "loadcell": [py, "-m", "hexapod_ros.nodes.loadcell"],
        "recorder": [py, "-m", "hexapod_ros.nodes.recorder", "--ros-args", "-p", f"bag:={bag}", "-p",
                     "topics:=['/loadcell/raw']"],
    }
    procs = {}
    for name in ("recorder", "loadcell", "daq"):  # the consumers first
        procs[name] = subprocess.Popen(nodes[name], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(2.0)
    time.sleep(3.0)  # imports and discovery
    c0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    t0 = time.monotonic()
    time.sleep(seconds)
    c1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
    wall = time.monotonic() - t0
    for name in ("daq", "loadcell"):
        procs[name].send_signal(signal.SIGINT)
        procs[name].wait(timeout=20)
    time.sleep(1.0)
    procs["recorder"].send_signal(signal.SIGINT)
    procs["recorder"].wait(timeout=60)
    from hexapod_ros.io.bags import read_bag
    rec = read_bag(bag, require=())
    out = {"cpu": {n: 100.0 * (c1[n] - c0[n]) / wall for n in procs}}
    for topic in ("/loadcell/raw", "/loadcell/wrench"):
        s = rec.streams[topic]
        expected = int(s.index[-1] - s.index[0] + 1)
        out[topic] = {"samples": int(s.index.size), "lost": expected - int(s.index.size), "gaps": len(s.gaps)}
    # latency: log time (receive) minus the time of each block's last sample
    from rosbags.highlevel import AnyReader
    from hexapod_ros.io.bags import decode_sample_block
    lat = []
    mcap = next(Path(bag).glob("*.mcap"))
    with AnyReader([mcap]) as r:
        conns = [c for c in r.connections if c.topic == "/loadcell/wrench"]
        for c, t_log, raw in r.messages(connections=conns):
            b = decode_sample_block(raw)
            n = b["data"].shape[0]
            last = b["stamp_ns"] + (n - 1) / b["sample_rate"] * 1e9
            lat.append((t_log - last) * 1e-6)
    lat = np.array(lat)
    out["latency_ms"] = (float(np.median(lat)), float(np.percentile(lat, 99)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--rates", default="1666.6666666666667,10000")
    args = ap.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = "67"  # its own domain, whatever scripts/env.sh exported (42)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rate in (float(r) for r in args.rates.split(",")):
            res = run_rate(rate, args.seconds, Path(tmp))
            results[rate] = res
            w = res["/loadcell/wrench"]
            print(f"{rate:8.1f} S/s for {args.seconds:g} s: wrench {w['samples']} samples, lost {w['lost']} "
                  f"(gaps {w['gaps']}), raw lost {res['/loadcell/raw']['lost']}; CPU "
                  + ", ".join(f"{n} {v:.1f} %" for n, v in res["cpu"].items())
                  + f"; sample -> bag latency median {res['latency_ms'][0]:.1f} ms, p99 {res['latency_ms'][1]:.1f} ms",
                  flush=True)
    sys.path.insert(0, str(HERE))
    import bench_galil_stream
    print("Galil stream (bench_galil_stream):", flush=True)
    bench_galil_stream.main([])
    top = max(results)
    print(f"loadcell_10khz_lost={results[top]['/loadcell/wrench']['lost']} "
          f"p99_latency_ms={results[top]['latency_ms'][1]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
