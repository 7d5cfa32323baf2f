"""Benchmark: the paper's 202 s trajectory (202,001 samples at 1 kHz, 19.4 MB of lengths and speeds) from a
publisher process to a subscriber process over loopback DDS, as one message (the old delivery) and as the chunks
the planner now sends (app/trajectory_chunks.py, 21 chunks of about 1 MB), joined by the bridge's
TrajectoryAssembler.

Each round: the publisher (a child process, its own rclpy context) sends the trajectory once the subscriber has
matched; the subscriber (this process) times from the publisher's send stamp to the whole trajectory assembled.
Both on one host: the times are the host's serialisation, fragmentation and copies, not a network's.

Last line: ``single_s=<median> chunked_s=<median> ratio=<single/chunked> largest_message_mb_single=<x>
largest_message_mb_chunked=<y>``.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import rclpy
from hexapod_msgs.msg import ActuatorTrajectory
from rclpy.executors import SingleThreadedExecutor

from hexapod_ros.app.trajectory_chunks import Chunk, TrajectoryAssembler, chunk_spans
from hexapod_ros.contract import ACTUATOR_TRAJECTORY_TOPIC, relative
from hexapod_ros.nodes.common import qos

N, RATE = 202_001, 1000.0
TOPIC = "bench_delivery/" + relative(ACTUATOR_TRAJECTORY_TOPIC)

PUBLISHER = r"""
import sys, time
import numpy as np, rclpy
from hexapod_msgs.msg import ActuatorTrajectory
from hexapod_ros.app.trajectory_chunks import chunk_spans
from hexapod_ros.nodes.common import qos, stamp_at
from hexapod_ros.contract import ACTUATOR_TRAJECTORY_TOPIC
mode, rounds, topic, n, rate = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4]), float(sys.argv[5])
rclpy.init()
node = rclpy.create_node("bench_delivery_pub")
pub = node.create_publisher(ActuatorTrajectory, topic, qos(ACTUATOR_TRAJECTORY_TOPIC))
L = np.linspace(1.0, 1.1, n * 6); V = np.full(n * 6, 0.01)
spans = [(0, n)] if mode == "single" else chunk_spans(n, rate)
while pub.get_subscription_count() == 0:
    time.sleep(0.05)
time.sleep(0.5)
for r in range(rounds):
    t0 = time.time_ns()
    for a, k in spans:
        m = ActuatorTrajectory(trajectory_id=f"{mode}{r}", sample_rate=rate, actuators=[f"a{i}" for i in range(1, 7)],
                               limits_digest="bench")
        m.header.stamp = stamp_at(t0)
        m.lengths, m.velocities = L[6 * a:6 * (a + k)], V[6 * a:6 * (a + k)]
        if mode != "single":
            m.first_sample, m.total_samples = a, n
        pub.publish(m)
    time.sleep(float(sys.argv[6]))
time.sleep(2.0)
node.destroy_node(); rclpy.shutdown()
"""


def run(mode: str, rounds: int, gap_s: float) -> list[float]:
    """Seconds from each round's send stamp to its whole trajectory joined here."""
    node = rclpy.create_node(f"bench_delivery_sub_{mode}")
    asm, times, wholes = TrajectoryAssembler(max_samples=10 * N), [], []

    def on(msg):
        c = Chunk(msg.trajectory_id, float(msg.sample_rate), msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                  tuple(msg.actuators), msg.limits_digest, msg.header.frame_id, int(msg.first_sample),
                  int(msg.total_samples), msg.lengths, msg.velocities)
        whole, refusals = asm.add(c)
        if refusals:
            raise SystemExit(f"bench: refused {refusals}")
        if whole is not None:
            times.append((time.time_ns() - whole.stamp_ns) * 1e-9)
            wholes.append(len(whole.lengths) // 6)

    node.create_subscription(ActuatorTrajectory, TOPIC, on, qos(ACTUATOR_TRAJECTORY_TOPIC))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, mode, str(rounds), TOPIC, str(N), str(RATE),
                            str(gap_s)], env=os.environ)
    deadline = time.monotonic() + 60 + rounds * (gap_s + 30)
    while len(times) < rounds and time.monotonic() < deadline and pub.poll() in (None, 0):
        ex.spin_once(timeout_sec=0.1)
    pub.wait(timeout=30)
    node.destroy_node()
    if len(times) < rounds or any(w != N for w in wholes):
        raise SystemExit(f"bench: {mode}: {len(times)} of {rounds} trajectories arrived whole ({wholes})")
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--gap", type=float, default=2.0, help="s between rounds")
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    os.environ.setdefault("ROS_DOMAIN_ID", "88")
    rclpy.init()
    try:
        single = run("single", args.rounds, args.gap)
        chunked = run("chunked", args.rounds, args.gap)
    finally:
        rclpy.shutdown()
    biggest = max(k for _, k in chunk_spans(N, RATE)) * 6 * 2 * 8 / 1e6
    print(f"single: {' '.join(f'{t:.3f}' for t in single)} s")
    print(f"chunked: {' '.join(f'{t:.3f}' for t in chunked)} s")
    ms, mc = statistics.median(single), statistics.median(chunked)
    print(f"single_s={ms:.3f} chunked_s={mc:.3f} ratio={ms / mc:.2f} largest_message_mb_single={N * 96 / 1e6:.1f} "
          f"largest_message_mb_chunked={biggest:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
