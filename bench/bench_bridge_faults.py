"""Fault benchmark of the Galil bridge: a few hundred fuzzed trajectories and stops at random phases through the
ROS-free bridge (hexapod_ros.app.bridge.GalilBridge) with a real fake DMC-4080 over TCP and the controller protection
installed, then the host-death runs of bench/bench_host_death.py.

Counted: ``unsafe_reached`` (an unsafe or malformed trajectory that got a CD segment to the controller or was not
refused), ``stops_lost`` (anything moved or a CD went out after a stop returned and before the re-arm),
``worker_deaths`` (the worker thread not alive after a trajectory), ``stop_decel_max`` (the largest peak deceleration
of the fake's true motion over every stop, m/s^2: these stops, the host-death ones and one of each other kind, a
position error, ST while homing and a limit switch in contour mode). Also the whole check's time for
the paper's 202 s trajectory at 1 kHz. Last line:
``unsafe_reached=... stops_lost=... worker_deaths=... host_death_overrun_mm=... stop_decel_max=...``.
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time

import numpy as np

from hexapod_ros.app.bridge import GalilBridge, Gate, Request
from hexapod_ros.app.bridge.gate import ACTUATORS
from hexapod_ros.io.clearance_file import table_for_hexapod
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import GalilClient

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_check import trajectory as paper_trajectory  # noqa: E402
from bench_host_death import measure_host_death, measure_stop_decels  # noqa: E402

UNSAFE = ("values_6n_plus_1", "rate_nan", "rate_inf", "rate_1e15", "actuators", "digest", "nan_length", "stroke",
          "speed", "jump", "start", "ujoint", "late", "empty", "too_long")


SETTLE_M = 1e-5  # motion after a stop that counts as settling, m (10 encoder counts of 1 um)


def make(kind: str, L0, rng, gate: Gate, datum) -> Request:
    """One fuzzed request from the encoders' lengths ``L0``: ``safe`` (a small bump of random actuators) or one of
    :data:`UNSAFE`."""
    seconds = rng.uniform(0.05, 0.3)
    n = int(seconds * 1000) + 1
    s = 0.5 * (1 - np.cos(2 * np.pi * np.arange(n) / (n - 1)))
    L = L0[None] + (0.002 * (seconds / 0.3) ** 2 * rng.uniform(-1, 1, 6))[None] * s[:, None]
    rate, delay, acts, digest, values = 1000.0, rng.uniform(0.05, 0.3), list(ACTUATORS), gate.digest, L.ravel()
    axis = int(rng.integers(6))
    if kind == "values_6n_plus_1":
        values = np.append(values, 1.0)
    elif kind.startswith("rate_"):
        rate = {"rate_nan": float("nan"), "rate_inf": float("inf"), "rate_1e15": 1e15}[kind]
    elif kind == "actuators":
        acts = acts[::-1]
    elif kind == "digest":
        digest = "f" * 64
    elif kind == "nan_length":
        values = values.copy()
        values[int(rng.integers(values.size))] = np.nan
    elif kind == "stroke":
        values = (L + np.linspace(0, 0.6, n)[:, None] * (np.arange(6) == axis)).ravel()
    elif kind == "speed":
        values = (L + 0.5 * seconds * s[:, None] * (np.arange(6) == axis)).ravel()
    elif kind == "jump":
        values = L.copy()
        values[n // 2, axis] += 0.02
        values = values.ravel()
    elif kind == "start":
        values = (L + rng.choice([-1, 1]) * 1e-4).ravel()
    elif kind == "ujoint":
        roll = np.zeros((n, 6))
        roll[:, 3 + axis % 2] = np.linspace(0, rng.uniform(0.45, 0.6), n)
        P0 = np.zeros((1, 6))
        values = (inverse_kinematics(datum, roll) - inverse_kinematics(datum, P0) + L0[None]).ravel()
    elif kind == "late":
        delay = -rng.uniform(0.1, 2.0)
    elif kind == "empty":
        values = np.zeros(0)
    elif kind == "too_long":
        rate = 2000.0

        class Huge:
            def __len__(self):
                return 6 * 10 ** 12
        values = Huge()
    return Request(f"{kind}-{int(rng.integers(1 << 40)):x}", acts, values, rate,
                   time.time_ns() + int(delay * 1e9), digest)


def final(docs, tid):
    return next((d for d in docs if d["trajectory_id"] == tid and d["event"] in ("refused", "done", "aborted")), None)


def wait(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.005)
    return pred()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trajectories", type=int, default=300)
    ap.add_argument("--stop-fraction", type=float, default=0.3, help="of the safe trajectories, stopped at random")
    ap.add_argument("--host-death-runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-clearance", action="store_true", help="check without the yoke clearance table")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    h = load_hexapod()
    gate = Gate(h, clearance_table=None if args.no_clearance else table_for_hexapod(h, progress=False))
    gate.warm_up()
    t, P = paper_trajectory()
    L = inverse_kinematics(Datum.of(h), P)
    check_s = gate.check(Request("paper", ACTUATORS, L.ravel(), 1000.0, 0, gate.digest), L[0]).check_s
    print(f"whole check of the paper's 202 s trajectory at 1 kHz (202,000 samples, FK + every constraint, clearance "
          f"{'off' if args.no_clearance else 'on'}): "
          f"{check_s:.2f} s", flush=True)
    datum = Datum.of(h)
    counts = dict(unsafe_reached=0, stops_lost=0, worker_deaths=0, stops=0, safe_done=0, refused=0, faults=0)
    phases: dict = {}
    with FakeGalil(h, homed=True) as fake:
        client = GalilClient("127.0.0.1", fake.port, hexapod=h).connect()
        poller = GalilClient("127.0.0.1", fake.port, hexapod=h).connect()
        client.servo_on()
        docs: list = []
        bridge = GalilBridge(client, poller, gate, emit=docs.append).start()
        running = threading.Event()
        running.set()

        def poll():
            while running.is_set():
                bridge.poll()
                time.sleep(0.02)
        threading.Thread(target=poll, daemon=True).start()
        t0 = time.monotonic()
        for k in range(args.trajectories):
            kind = "safe" if rng.random() < 0.5 else UNSAFE[int(rng.integers(len(UNSAFE)))]
            L0 = client.scale.to_metres(fake.counts())
            req = make(kind, L0, rng, gate, datum)
            cds = fake.cd_received()
            stop_at = rng.uniform(0.0, 0.6) if kind == "safe" and rng.random() < args.stop_fraction else None
            t_sub = time.monotonic()
            bridge.submit(req)
            if stop_at is not None:
                time.sleep(max(0.0, t_sub + stop_at - time.monotonic()))
                phases[bridge.state.phase] = phases.get(bridge.state.phase, 0) + 1
                ok, text = bridge.stop()
                counts["stops"] += 1
                after_L, after_cd = fake.lengths(), fake.cd_received()
                bridge.submit(make("safe", client.scale.to_metres(fake.counts()), rng, gate, datum))
                time.sleep(0.3)
                # lost: a CD after the stop returned, or motion beyond the servo's settling after a finished move
                # (a few counts of 1 um) -- a trajectory let through would move millimetres in 0.3 s
                moved, cds_after = np.abs(fake.lengths() - after_L).max(), fake.cd_received() - after_cd
                if not ok or moved > SETTLE_M or cds_after:
                    counts["stops_lost"] += 1
                    print(f"LOST STOP: {req.trajectory_id}: {text} (moved {moved * 1e6:.1f} um, {cds_after} CD "
                          f"after it)", flush=True)
            wait(lambda: final(docs, req.trajectory_id) is not None, 10.0)
            out = final(docs, req.trajectory_id)
            if kind != "safe" and (out is None or out["event"] != "refused" or fake.cd_received() != cds):
                counts["unsafe_reached"] += 1
                print(f"UNSAFE REACHED: {req.trajectory_id}: {out}", flush=True)
            if kind != "safe" and out is not None and out["event"] == "refused":
                counts["refused"] += 1
            if kind == "safe" and out is not None and out["event"] == "done":
                counts["safe_done"] += 1
            if not bridge.worker.alive:
                counts["worker_deaths"] += 1
            if bridge.state.latch:
                if bridge.state.latch == "error":
                    counts["faults"] += 1
                    print(f"fault: {bridge.state.latch_reason}", flush=True)
                wait(lambda: bridge.rearm()[0], 5.0)
        wall = time.monotonic() - t0
        running.clear()
        decels = [e["peak_decel"] for e in fake.stop_log]
        bridge.close()
        client.close()
        poller.close()
    print(f"{args.trajectories} trajectories in {wall:.1f} s: {counts}; stops by phase {phases}; "
          f"bridge stop decel max {max(decels, default=0.0):.2f} m/s^2 (limit {h.actuator.max_acceleration:g})",
          flush=True)
    hd = measure_host_death(runs=args.host_death_runs)
    print(f"host death: overrun median {hd['overrun_mm_median']:.1f} mm, max {hd['overrun_mm_max']:.1f} mm "
          f"(budget {hd['budget_mm']:.1f} mm), stop decel max {hd['stop_decel_max']:.2f} m/s^2", flush=True)
    sd = measure_stop_decels(h)  # ~/stop mid-stream, #POSERR, ST while homing, a limit switch in contour mode
    kinds = {k: v for k, v in sd.items() if not k.endswith("_causes")}
    print("stop decelerations by kind (m/s^2): " + ", ".join(f"{k} {v:.2f}" for k, v in kinds.items()), flush=True)
    print(f"unsafe_reached={counts['unsafe_reached']} stops_lost={counts['stops_lost']} "
          f"worker_deaths={counts['worker_deaths']} host_death_overrun_mm={hd['overrun_mm_max']:.1f} "
          f"stop_decel_max={max(decels + [hd['stop_decel_max']] + list(kinds.values())):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
