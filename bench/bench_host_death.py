"""Host death at speed: the fake DMC-4080 runs here, the host streams from a SUBPROCESS with the protection program
installed, and the subprocess is SIGKILLed (or SIGSTOPped: silent, socket open) at 0.157 m/s actuator speed.
Measured on the fake's true motion: the overrun (mm travelled after the kill) and the peak deceleration of every
stop (stop_log). Then the stops the bridge uses (client.stop() mid-stream, position error) and a short CPU-hog run
that must not trip the heartbeat. Last line: ``host_death_overrun_mm=<median> stop_decel_max=<m/s^2>``.

``python bench/bench_host_death.py --child PORT`` is the streaming host (used by the runs above).
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import QUEUE_AHEAD_S, ContourStreamer, CountScale, GalilClient, StreamAborted
from hexapod_ros.hardware.galil_protection import HEARTBEAT_TIMEOUT_S, Protection

SPEED = 0.157  # m/s, the actuator speed
DIRS = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
HB_TIMEOUT_S = HEARTBEAT_TIMEOUT_S  # the defaults the bridge uses


def cruise_lengths(scale: CountScale, speed: float = SPEED, cruise_s: float = 1.0, accel: float = 2.0,
                   segment_s: float = 0.002) -> np.ndarray:
    """(N, 6) lengths: from rest at the encoder zero, accelerate at ``accel``, cruise at ``speed``, decelerate."""
    ta = speed / accel
    total = 2 * ta + cruise_s
    t = np.arange(int(round(total / segment_s)) + 1) * segment_s
    s = np.where(t < ta, 0.5 * accel * t ** 2,
                 np.where(t < ta + cruise_s, 0.5 * accel * ta ** 2 + speed * (t - ta),
                          0.5 * accel * ta ** 2 + speed * cruise_s
                          + speed * (t - ta - cruise_s) - 0.5 * accel * (t - ta - cruise_s) ** 2))
    return scale.zero_lengths[None, :] + s[:, None] * DIRS[None, :]


def child(port: int, hb_timeout: float, queue_ahead_s: float, cruise_s: float) -> int:
    hexapod = load_hexapod()
    with GalilClient("127.0.0.1", port, hexapod=hexapod) as c:
        c.servo_on()
        c.install_protection(Protection.of(hexapod, heartbeat_timeout_s=hb_timeout))
        L = cruise_lengths(c.scale, cruise_s=cruise_s)
        print("streaming", flush=True)
        try:
            rep = ContourStreamer(c, queue_ahead_s=queue_ahead_s).run(L)
        except StreamAborted as exc:
            print(f"aborted: {exc}", flush=True)
            return 1
        print(f"done underruns={rep.underruns} max_poll_gap_ms={rep.max_poll_gap_s * 1e3:.1f}", flush=True)
    return 0


def _spawn(port: int, hb_timeout: float, queue_ahead_s: float, cruise_s: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, os.path.abspath(__file__), "--child", str(port), "--hb", str(hb_timeout),
                             "--queue", str(queue_ahead_s), "--cruise", str(cruise_s)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def host_death_once(mode: str = "kill", hb_timeout: float = HB_TIMEOUT_S, queue_ahead_s: float = QUEUE_AHEAD_S,
                    at_s: float = 0.35, hexapod=None) -> dict:
    """One run: ``mode`` 'kill' (SIGKILL) or 'stop' (SIGSTOP: the host falls silent, its socket stays open)."""
    hexapod = hexapod or load_hexapod()
    with FakeGalil(hexapod, homed=True, log_every=1, log_seconds=20.0) as fake:
        p = _spawn(fake.port, hb_timeout, queue_ahead_s, cruise_s=1.0)
        try:
            if p.stdout.readline().strip() != "streaming":
                raise RuntimeError(f"child failed: {p.stdout.read()}")
            deadline = time.monotonic() + 10.0
            t_cruise = None
            while time.monotonic() < deadline:  # wait for the cruise, then at_s more
                t, L = fake.true_length_log(since=time.monotonic() - 0.05)
                if len(t) > 10:
                    v = abs(L[-1, 0] - L[-11, 0]) / (t[-1] - t[-11])
                    if v > 0.98 * SPEED and t_cruise is None:
                        t_cruise = time.monotonic()
                if t_cruise is not None and time.monotonic() > t_cruise + at_s:
                    break
                time.sleep(0.005)
            else:
                raise RuntimeError("the stream never reached the cruise speed")
            n_stops = len(fake.stop_log)
            os.kill(p.pid, signal.SIGKILL if mode == "kill" else signal.SIGSTOP)
            t_kill = time.monotonic()
            L_kill = fake.lengths()
            time.sleep(0.05)
            while time.monotonic() < t_kill + 3.0:
                a = fake.lengths()
                time.sleep(0.05)
                if np.abs(fake.lengths() - a).max() < 1e-6:
                    break
            L_end = fake.lengths()
            stops = [dict((k, v) for k, v in e.items() if not k.startswith("_")) for e in fake.stop_log[n_stops:]]
            return {"mode": mode, "overrun_mm": float(np.abs(L_end - L_kill).max() * 1e3),
                    "stop_decel": max([e["peak_decel"] for e in stops], default=float("nan")),
                    "causes": [e["cause"] for e in stops], "fault": fake.vars.get("hxflt"),
                    "underruns": fake.underruns, "stopped_after_s": time.monotonic() - t_kill}
        finally:
            if p.poll() is None:
                os.kill(p.pid, signal.SIGKILL)
            p.wait()


def measure_host_death(runs: int = 5, hb_timeout: float = HB_TIMEOUT_S,
                       queue_ahead_s: float = QUEUE_AHEAD_S) -> dict:
    """``runs`` SIGKILLs and one SIGSTOP: median and max overrun (mm), max deceleration (m/s^2)."""
    hexapod = load_hexapod()
    res = [host_death_once("kill", hb_timeout, queue_ahead_s, at_s=0.1 + 0.5 * k / max(1, runs - 1),
                           hexapod=hexapod) for k in range(runs)]
    res.append(host_death_once("stop", hb_timeout, queue_ahead_s, hexapod=hexapod))
    ov = np.array([r["overrun_mm"] for r in res])
    return {"runs": res, "overrun_mm_median": float(np.median(ov)), "overrun_mm_max": float(ov.max()),
            "stop_decel_max": float(max(r["stop_decel"] for r in res)),
            "budget_mm": (queue_ahead_s * SPEED + Protection.of(hexapod).braking_distance(SPEED)) * 1e3}


def measure_stop_decels(hexapod=None) -> dict:
    """Peak deceleration (m/s^2) of the controlled stops: client.stop() mid-stream from a second connection,
    a position error above ER (#POSERR), ST during homing, and a limit switch in contour mode (SD, see
    galil_protection)."""
    hexapod = hexapod or load_hexapod()
    out = {}
    for case in ("stop", "position_error", "homing", "limit"):
        with FakeGalil(hexapod, homed=True, log_every=1, log_seconds=20.0) as fake:
            with GalilClient("127.0.0.1", fake.port, hexapod=hexapod) as c:
                c.servo_on()
                c.install_protection(Protection.of(hexapod))
                if case == "homing":
                    th = threading.Thread(target=lambda: _quiet(c.home, speed=0.05, timeout=5))
                    fake.L = [x - 0.05 for x in fake.L]  # far from the home switch
                    th.start()
                    time.sleep(0.5)
                    GalilClient("127.0.0.1", fake.port, hexapod=hexapod, protection=c.protection).connect().stop()
                    th.join()
                else:
                    other = GalilClient("127.0.0.1", fake.port, hexapod=hexapod, protection=c.protection).connect()
                    act = {"stop": other.stop, "position_error": lambda: other.command("ER " + ",".join(["30"] * 6)),
                           "limit": lambda: fake.trip_limit("A")}[case]
                    threading.Timer(0.5, act).start()
                    try:
                        ContourStreamer(c).run(cruise_lengths(c.scale, cruise_s=0.6))
                    except StreamAborted:
                        pass
                    time.sleep(0.5)
            n = len(fake.stop_log)
            while any(not e["done"] for e in fake.stop_log) and time.monotonic():
                time.sleep(0.05)
                if len(fake.stop_log) == n:
                    break
            out[case] = max(e["peak_decel"] for e in fake.stop_log) if fake.stop_log else float("nan")
            out[case + "_causes"] = [e["cause"] for e in fake.stop_log]
    return out


def _quiet(f, **kw):
    try:
        f(**kw)
    except Exception:  # noqa: BLE001 - the homing is stopped on purpose
        pass


def _hog(stop_at: float) -> None:
    while time.monotonic() < stop_at:
        pass


def hog_false_trips(seconds: float = 3.0, hogs: int = 2, hb_timeout: float = HB_TIMEOUT_S) -> dict:
    """A normal stream from a subprocess while ``hogs`` processes burn the CPU: no heartbeat trip, no underrun."""
    hexapod = load_hexapod()
    with FakeGalil(hexapod, homed=True) as fake:
        procs = [multiprocessing.Process(target=_hog, args=(time.monotonic() + seconds + 3,)) for _ in range(hogs)]
        for q in procs:
            q.start()
        try:
            p = _spawn(fake.port, hb_timeout, QUEUE_AHEAD_S, cruise_s=min(1.0, seconds))
            out, _ = p.communicate(timeout=60)
        finally:
            for q in procs:
                q.terminate()
                q.join()
        return {"false_trips": int(fake.vars.get("hxflt", 0) == 1), "underruns": fake.underruns,
                "child": out.strip().splitlines()[-1] if out.strip() else ""}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--hb", type=float, default=HB_TIMEOUT_S)
    ap.add_argument("--queue", type=float, default=QUEUE_AHEAD_S)
    ap.add_argument("--cruise", type=float, default=1.0)
    ap.add_argument("--runs", type=int, default=5)
    a = ap.parse_args(argv)
    if a.child is not None:
        return child(a.child, a.hb, a.queue, a.cruise)
    t0 = time.monotonic()
    hd = measure_host_death(a.runs, a.hb, a.queue)
    for r in hd["runs"]:
        print(f"{r['mode']}: overrun {r['overrun_mm']:.2f} mm, peak decel {r['stop_decel']:.2f} m/s^2, "
              f"stops {r['causes']}, fault {r['fault']}, underruns {r['underruns']}")
    print(f"host death at {SPEED} m/s: overrun median {hd['overrun_mm_median']:.2f} mm, max {hd['overrun_mm_max']:.2f}"
          f" mm (budget queue {a.queue * 1e3:.0f} ms + braking = {hd['budget_mm']:.1f} mm; goal 12 mm)")
    sd = measure_stop_decels()
    print("stop decelerations (m/s^2): " + ", ".join(f"{k} {v:.2f}" for k, v in sd.items() if not k.endswith("causes")))
    hog = hog_false_trips()
    print(f"CPU hog ({hog['child']}): false heartbeat trips {hog['false_trips']}, underruns {hog['underruns']}")
    every = [hd["stop_decel_max"], sd["stop"], sd["position_error"], sd["homing"], sd["limit"]]  # every kind run
    print(f"seconds={time.monotonic() - t0:.1f} controlled_stop_decel_max="
          f"{max(every[:4]):.2f} limit_switch_decel={sd['limit']:.2f}")
    print(f"host_death_overrun_mm={hd['overrun_mm_median']:.2f} stop_decel_max={max(every):.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
