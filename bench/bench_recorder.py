"""Benchmark of the recorder node: SampleBlocks of 100 samples x 6 channels from this process to a recorder process.

    source scripts/env.sh && .venv/bin/python bench/bench_recorder.py [--duration 60] [--rates 10000 1000]

For each sample rate (default 10 kHz = 100 blocks/s, then 1 kHz = 10 blocks/s, 60 s each) a fresh recorder process
(``python -m hexapod_ros.nodes.recorder``) records ``/loadcell/wrench`` while this process publishes paced blocks
stamped with the time of publication; then SIGINT closes the bag and it is read back with ``read_bag``.
Reported per rate: lost blocks (published minus recorded, plus first_index gaps: must be 0), the recorder's CPU
(utime + stime from /proc/<pid>/stat over the publishing window, % of one core), the latency from the publish stamp
to the write (the recorder's ``write_age_ms`` diagnostics: median, p99, max) and from the publish stamp to the
reception (the bag's log times).

Crash runs (``--crash-trials``, default 5, ``--crash-seconds`` 4 each): a rig's load, /loadcell/wrench and
/loadcell/raw at 2 kS/s, /hexapod/setpoint at 1 kS/s (blocks of 100 samples x 6 channels) and
/hexapod/actuator_feedback at 50 Hz (1 sample x 6), recorded by a fresh recorder process killed with SIGKILL at a
random instant; the bag is read back with ``read_bag`` (no footer: the index rebuilt from the chunks). Reported: the
recorded bytes per second and, per stream, the seconds of samples published before the kill that are not in the bag.

The LAST line is ``recorder_lost=<n> p99_latency_ms=<x> bytes_per_s=<b> sigkill_worst_loss_s=<s>`` (over all rates:
the sum of the lost blocks and the worst write p99; over the crash runs: the mean recorded rate and the worst loss).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ["ROS_DOMAIN_ID"] = "66"  # its own domain, whatever scripts/env.sh exported (42)

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from hexapod_msgs.msg import SampleBlock  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

from hexapod_ros.io.bags import read_bag  # noqa: E402
from hexapod_ros.contract import SETPOINT_TOPIC, WRENCH_CHANNELS, WRENCH_FRAME, WRENCH_TOPIC, WRENCH_UNITS  # noqa: E402
from hexapod_ros.nodes.common import make_sample_block, stamp_at, stream_qos  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BLOCK = 100


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")     # utime, stime


def wait_for(pred, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return bool(pred())


def run(rate: float, duration: float, workdir: Path) -> dict:
    bag = workdir / f"bench_{int(rate)}hz"
    proc = subprocess.Popen([sys.executable, "-m", "hexapod_ros.nodes.recorder", "--ros-args", "-p", f"bag:={bag}",
                             "-p", "diagnostics_period_s:=0.5", "-p", "discovery_period_s:=0.1"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_recorder_publisher", context=ctx)
    pub = node.create_publisher(SampleBlock, WRENCH_TOPIC, stream_qos(1000))
    diags = []

    def on_diag(m):
        for s in m.status:
            if s.name == "recorder":
                v = {kv.key: kv.value for kv in s.values}
                if v.get("bag") == str(bag):
                    diags.append(v)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        if not wait_for(lambda: pub.get_subscription_count() > 0, 30.0):
            raise RuntimeError("the recorder did not subscribe")
        time.sleep(0.5)
        data = np.random.default_rng(0).normal(size=(BLOCK, 6))
        period = BLOCK / rate
        n_blocks = int(round(duration / period))
        cpu0, wall0 = cpu_seconds(proc.pid), time.monotonic()
        t_next = time.perf_counter()
        late = 0.0
        for k in range(n_blocks):
            now = time.perf_counter()
            if t_next > now:
                time.sleep(t_next - now)
            else:
                late = max(late, now - t_next)
            pub.publish(make_sample_block(stamp_at(time.time_ns()), WRENCH_FRAME, rate, WRENCH_CHANNELS,
                                          WRENCH_UNITS, k * BLOCK, data))
            t_next += period
        wait_for(lambda: diags and int(diags[-1]["messages_written"]) >= n_blocks, 10.0)
        cpu1, wall1 = cpu_seconds(proc.pid), time.monotonic()
        n0 = len(diags)
        wait_for(lambda: len(diags) > n0, 2.0)
        d = diags[-1] if diags else {}
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        if proc.returncode != 0:
            raise RuntimeError(f"recorder exited {proc.returncode}: {out}")
        if os.environ.get("BENCH_DEBUG"):
            print(out[-3000:], file=sys.stderr)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        ex.shutdown()
        th.join(timeout=5)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    rec = read_bag(bag, require=(WRENCH_TOPIC,))
    s = rec.streams[WRENCH_TOPIC]
    recorded = int(s.first_index.size)
    lost_samples = sum(g[1] for g in s.gaps)
    lost = (n_blocks - recorded) + lost_samples // BLOCK
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        log_times = np.array([t for _, t, _ in r.messages()], dtype=np.int64)
    recv_ms = (np.sort(log_times) - np.sort(s.block_stamps_ns)) * 1e-6      # both ascending, one per block
    return {"rate": rate, "blocks": n_blocks, "recorded": recorded, "lost": lost,
            "dropped": int(d.get("dropped", -1)), "cpu_pct": 100.0 * (cpu1 - cpu0) / (wall1 - wall0),
            "write_p50": float(d.get("write_age_ms_p50", "nan")), "write_p99": float(d.get("write_age_ms_p99", "nan")),
            "write_max": float(d.get("write_age_ms_max", "nan")),
            "recv_p50": float(np.median(recv_ms)), "recv_p99": float(np.percentile(recv_ms, 99)),
            "late_ms": late * 1e3, "bag_mb": sum(f.stat().st_size for f in bag.iterdir()) / 1e6}


STREAMS = ((WRENCH_TOPIC, 2000.0, 100), ("/loadcell/raw", 2000.0, 100), (SETPOINT_TOPIC, 1000.0, 100),
           ("/hexapod/actuator_feedback", 50.0, 1))


def crash(seconds: float, workdir: Path, trial: int) -> dict:
    """One SIGKILL run: publish the rig's streams for ``seconds`` (+ a random 0..1 s), SIGKILL the recorder right
    after the last publish, read the bag back."""
    bag = workdir / f"crash_{trial}"
    proc = subprocess.Popen([sys.executable, "-m", "hexapod_ros.nodes.recorder", "--ros-args", "-p", f"bag:={bag}",
                             "-p", "discovery_period_s:=0.1", "-p",
                             "topics:=[/loadcell/raw, /hexapod/actuator_feedback]"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_recorder_crash", context=ctx)
    pubs = {t: node.create_publisher(SampleBlock, t, stream_qos(1000)) for t, _, _ in STREAMS}
    published = {t: 0 for t, _, _ in STREAMS}
    rng = np.random.default_rng(trial)
    try:
        if not wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30.0):
            raise RuntimeError("the recorder did not subscribe to every stream")
        time.sleep(0.3)
        data = {t: rng.normal(size=(n, 6)) for t, _, n in STREAMS}
        due = {t: 0.0 for t, _, _ in STREAMS}
        t0 = time.perf_counter()
        t_kill = seconds + float(rng.uniform(0.0, 1.0))
        while True:
            t, _, _ = min(STREAMS, key=lambda s: due[s[0]])
            if due[t] > t_kill:
                break
            wait = t0 + due[t] - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            rate, n = next((r, b) for s, r, b in STREAMS if s == t)
            pubs[t].publish(make_sample_block(stamp_at(time.time_ns()), "base", rate, [f"c{i}" for i in range(6)],
                                              ["V"] * 6, published[t], data[t]))
            published[t] += n
            due[t] += n / rate
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
        elapsed = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    rec = read_bag(bag, require=())
    loss = {}
    for t, rate, _ in STREAMS:
        s = rec.streams.get(t)
        got = int(s.index[-1]) + 1 if s is not None and s.n_samples else 0
        loss[t] = (published[t] - got) / rate
    size = sum(f.stat().st_size for f in bag.iterdir())
    return {"bytes_per_s": size / elapsed, "loss": loss, "worst": max(loss.values()),
            "cut": [w for w in rec.warnings if "no footer" in w]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="s of publishing per rate")
    ap.add_argument("--rates", type=float, nargs="+", default=[10000.0, 1000.0], help="sample rates, Hz")
    ap.add_argument("--crash-trials", type=int, default=5, help="SIGKILL runs (0: none)")
    ap.add_argument("--crash-seconds", type=float, default=4.0, help="s of publishing before each SIGKILL (+0..1 s)")
    a = ap.parse_args(argv)
    crashes = []
    results = []
    with tempfile.TemporaryDirectory(prefix="bench_recorder_") as tmp:
        for rate in a.rates:
            r = run(rate, a.duration, Path(tmp))
            results.append(r)
            print(f"{r['rate']:.0f} Hz ({r['rate'] / BLOCK:.0f} blocks/s, {a.duration:.0f} s): published "
                  f"{r['blocks']}, recorded {r['recorded']}, lost {r['lost']}, dropped {r['dropped']}; recorder CPU "
                  f"{r['cpu_pct']:.1f} % of one core; publish->write median {r['write_p50']:.2f} ms, p99 "
                  f"{r['write_p99']:.2f} ms, max {r['write_max']:.2f} ms; publish->receive median "
                  f"{r['recv_p50']:.2f} ms, p99 {r['recv_p99']:.2f} ms; publisher late by at most "
                  f"{r['late_ms']:.1f} ms; bag {r['bag_mb']:.1f} MB", flush=True)
        for k in range(a.crash_trials):
            c = crash(a.crash_seconds, Path(tmp), k)
            crashes.append(c)
            print(f"SIGKILL run {k}: {c['bytes_per_s'] / 1e3:.1f} kB/s recorded; lost before the kill "
                  + ", ".join(f"{t} {v:.3f} s" for t, v in c["loss"].items())
                  + ("" if c["cut"] else " (no 'no footer' warning?)"), flush=True)
    lost = sum(r["lost"] for r in results)
    p99 = max(r["write_p99"] for r in results)
    bps = float(np.mean([c["bytes_per_s"] for c in crashes])) if crashes else float("nan")
    worst = max((c["worst"] for c in crashes), default=float("nan"))
    print(f"recorder_lost={lost} p99_latency_ms={p99:.3f} bytes_per_s={bps:.0f} sigkill_worst_loss_s={worst:.3f}")
    return 0 if lost == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
