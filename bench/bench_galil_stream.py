"""Stream 60 s of a multisine-like 6-axis trajectory to the fake Galil through contour mode; print buffer statistics.

The trajectory is planned at 1 kHz (the planner's rate) and resampled onto the controller's contour segments (TM 1000,
DT 1: two servo samples of the DMC-40x0's true 976.5625 us, 1.953125 ms; Part H). Then ``--drops`` times, a stream is
cut at a random moment by the fake closing the link (a cable glitch): the time from the drop to the ST that arrives on
a fresh connection, and the segments the controller completed in between. Last line:
``galil_min_free=<n> underruns=<n> drop_stop_ms_median=<ms> drop_segments_max=<n> seconds=<wall>``.
"""
from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import CONTOUR_BUFFER, ContourStreamer, GalilClient, StreamAborted


def multisine_lengths(zero_lengths, seconds: float, rate: float, hexapod, seed: int = 1) -> np.ndarray:
    """Six independent sums of sines (0.1-2 Hz, random phases), tapered to rest over 2 s at both ends, scaled to
    half the speed and acceleration limits and to stay well inside the stroke."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * rate)) + 1
    t = np.arange(n) / rate
    f = np.arange(0.1, 2.0001, 0.1)
    x = np.zeros((n, 6))
    for i in range(6):
        ph = rng.uniform(0, 2 * np.pi, len(f))
        x[:, i] = np.sin(2 * np.pi * f[None, :] * t[:, None] + ph[None, :]).sum(axis=1)
    taper = np.clip(np.minimum(t, t[-1] - t) / 2.0, 0, 1)
    taper = 0.5 * (1 - np.cos(np.pi * taper))
    x *= taper[:, None]
    act = hexapod.actuator
    v = np.abs(np.diff(x, axis=0)).max() * rate
    a = np.abs(np.diff(x, 2, axis=0)).max() * rate * rate
    amp = min(0.5 * act.max_speed / v, 0.5 * act.max_acceleration / a, 0.1 / np.abs(x).max())
    return zero_lengths[None, :] + amp * x


def drop_latencies(hexapod, n: int, dt_ms: float, seed: int = 7) -> np.ndarray:
    """(n, 2): ms from the link drop to ST at the controller, and segments completed in between."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        with FakeGalil(hexapod, log_every=10) as fake:
            with GalilClient("127.0.0.1", fake.port, hexapod=hexapod) as c:
                c.servo_on()
                L = multisine_lengths(c.scale.zero_lengths, 6.0, 1000.0, hexapod)
                threading.Timer(1.0 + rng.uniform(0, 2), fake.drop_connection).start()
                try:
                    ContourStreamer(c, dt_ms=dt_ms).run(L, sample_rate=1000.0)
                    raise RuntimeError("the stream ended before the drop")
                except StreamAborted:
                    pass
                out.append(((fake.stop_times[0] - fake.drop_time) * 1e3, fake.stop_segments[0] - fake.drop_segments))
    return np.array(out)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--dt-ms", type=float, default=2.0)
    p.add_argument("--drops", type=int, default=20, help="link drops to time (0: none)")
    a = p.parse_args(argv)
    hexapod = load_hexapod()
    with FakeGalil(hexapod, motion_delay=0.0411, log_every=10) as fake:
        with GalilClient("127.0.0.1", fake.port, hexapod=hexapod) as c:
            c.servo_on()
            L1k = multisine_lengths(c.scale.zero_lengths, a.seconds, 1000.0, hexapod)
            L = L1k[-1:]
            st = ContourStreamer(c, dt_ms=a.dt_ms)
            t0 = time.monotonic()
            rep = st.run(L1k, sample_rate=1000.0)
            wall = time.monotonic() - t0
            free = np.array([f for _, f in rep.free_history])
            queued = CONTOUR_BUFFER - free
            err = np.array(fake.counts()) - np.rint(c.scale.to_counts(L[-1]))
            print(f"controller: {c.identity}")
            print(f"segments={rep.segments} segment_ms={a.dt_ms:g} motion_s={rep.segments * rep.segment_s:.1f} "
                  f"polls={rep.polls} commands={c.commands_sent}")
            print(f"buffer: min_free={rep.min_free} max_free={free.max()} queued min/mean/max="
                  f"{rep.min_queued}/{queued.mean():.0f}/{queued.max()} (of {CONTOUR_BUFFER})")
            print(f"starvation margin (min queued while streaming) = {rep.min_queued} segments = "
                  f"{rep.min_queued * rep.segment_s * 1000:.0f} ms")
            print(f"trigger->first segment = {(fake.first_segment_time - fake.output_raised_at[1]) * 1000:.1f} ms; "
                  f"final position error (counts) = {err.astype(int).tolist()}")
            underruns = max(rep.underruns, fake.underruns)
    d = drop_latencies(hexapod, a.drops, a.dt_ms) if a.drops else np.full((1, 2), np.nan)
    if a.drops:
        print(f"link drop -> ST over {a.drops} drops: median {np.median(d[:, 0]):.2f} ms, max {d[:, 0].max():.2f} ms; "
              f"segments completed in between: median {np.median(d[:, 1]):g}, max {d[:, 1].max():g}")
    print(f"galil_min_free={rep.min_free} underruns={underruns} drop_stop_ms_median={np.median(d[:, 0]):.2f} "
          f"drop_segments_max={np.nanmax(d[:, 1]):g} seconds={wall:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
