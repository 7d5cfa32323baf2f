"""The measured motion from the data record: poses by forward kinematics of the fake's encoders, the trigger edge in
the controller's clock, stamps that follow the sample count (with and without a CPU hog beside the test)."""
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from hexapod_ros.app.bridge.measured_motion import MeasuredMotion
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import ContourStreamer, GalilClient
from hexapod_ros.hardware.galil_record import RecordStream

DATUM = (0.0, 0.0, -0.375, 0.0, 0.0, 0.0)  # the paper's cylinder datum


def motion(hexapod, rate=1000.0, seconds=0.8):
    """A smooth heave + roll from rest to rest: lengths (N, 6) at ``rate``."""
    t = np.arange(int(seconds * rate) + 1) / rate
    w = (1 - np.cos(2 * np.pi * t / seconds)) / 2
    poses = np.zeros((t.size, 6))
    poses[:, 2], poses[:, 3] = 0.003 * w, 0.01 * w
    return inverse_kinematics(Datum.of(hexapod, DATUM), poses)


def run_release(hexapod, n=2):
    """One trajectory through the fake with the data record on; what the measured motion made of it."""
    blocks, edges = [], []
    lock = threading.Lock()
    with FakeGalil(hexapod, homed=True, motion_delay=0.005) as fake:
        client = GalilClient("127.0.0.1", fake.port, hexapod=hexapod).connect()
        try:
            client.servo_on()
            T = client.servo_period_s()
            mm = MeasuredMotion(hexapod, DATUM, client.scale, n, T, trigger_output=1)

            def take(out):
                with lock:
                    blocks.extend(out[0])
                    edges.extend(out[1])

            rs = RecordStream("127.0.0.1", fake.data_record.udp_port, client, n,
                              lambda s, c, o: take(mm.add(s, c, o)), servo_period=T).start()
            time.sleep(0.2)
            due_ns = time.time_ns() + 300_000_000
            streamer = ContourStreamer(client, dt_ms=2.0, trigger_output=1)
            streamer.run(motion(hexapod), sample_rate=1000.0,
                         on_release=lambda t: take(mm.release(due_ns)))
            time.sleep(0.3)
            rs.stop()
            time.sleep(0.05)
            truth_first, truth = fake.truth_log()
            raised = [k for bit, k in fake.output_edges if bit == 1]
            start_step = fake.data_record.start_step
        finally:
            client.close()
    return dict(blocks=blocks, edges=edges, mm=mm, rs=rs, T=T, n=n, due_ns=due_ns, raised=raised,
                start_step=start_step, truth_first=truth_first, truth=truth)


def check(r, hexapod):
    blocks, edges, mm, n, T = r["blocks"], r["edges"], r["mm"], r["n"], r["T"]
    assert len(edges) == 1 and len(r["raised"]) == 1
    k = r["raised"][0]  # the fake's own record: the servo sample at which output 1 rose
    expected = k + (-(k - r["start_step"])) % n  # the first record at or after it
    e = edges[0]
    assert e.servo_sample == expected and not e.after_gap
    assert e.sample_index == (expected - mm.first_sample) // n and e.stamp_ns == e.due_ns == r["due_ns"]
    idx = np.concatenate([b.first_index + np.arange(len(b.poses)) for b in blocks])
    s = np.concatenate([b.servo_samples for b in blocks])
    assert (np.diff(idx) == 1).all() and r["rs"].unwrap.lost == 0 == mm.lost  # no record lost, no index jump
    assert (idx == (s - mm.first_sample) // n).all()
    for b in blocks:  # stamps follow the sample count from the edge at the release's due time
        assert b.sample_rate == pytest.approx(1 / (n * T), rel=1e-12)
        if b.servo_samples[0] >= e.servo_sample:
            assert b.stamp_ns == r["due_ns"] + round((int(b.servo_samples[0]) - e.servo_sample) * T * 1e9)
    # poses: lengths back by IK agree with the fake's true lengths at the same servo samples within a count
    poses = np.concatenate([b.poses for b in blocks])
    at = s - r["truth_first"]
    keep = (at >= 0) & (at < len(r["truth"]))
    L_meas = inverse_kinematics(Datum.of(hexapod, DATUM), poses[keep])
    cpm = hexapod.actuator.encoder_counts_per_rev / hexapod.actuator.screw_lead
    assert keep.sum() > 0.5 * len(s)
    assert np.abs(L_meas - r["truth"][at[keep]]).max() <= 0.5 / cpm + 1e-9
    assert np.ptp(poses[:, 2]) == pytest.approx(0.003, abs=3e-4)  # the heave was measured


@pytest.mark.parametrize("hog", [False, True], ids=["quiet", "cpu_hog"])
def test_measured_motion_from_the_fake_record(hog):
    hexapod = load_hexapod()
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)] if hog else []
    try:
        r = run_release(hexapod)
    finally:
        for p in procs:
            p.kill()
            p.wait()
    check(r, hexapod)


def test_edge_and_release_in_either_order_and_a_stray_release():
    hexapod = load_hexapod()
    from hexapod_ros.hardware.galil import CountScale
    scale = CountScale.of(hexapod)
    counts = np.zeros((10, 6), np.int64)
    T = 1e-3
    for release_first in (True, False):
        mm = MeasuredMotion(hexapod, (0, 0, 0, 0, 0, 0), scale, 2, T, trigger_output=1, clock_ns=lambda: 10**12)
        s = 1000 + 2 * np.arange(10)
        out = np.array([0] * 4 + [1] * 6)
        if release_first:
            mm.release(10**12 + 5 * 10**9)  # a stray release, 5 s away: not this edge's
            mm.release(10**12 + 7_000_000)
        blocks, edges = mm.add(s, counts, out)
        if not release_first:
            assert edges == [] and len(blocks) == 1 and len(blocks[0].poses) == 4  # rows after the edge wait
            blocks2, edges = mm.release(10**12 + 7_000_000)
            blocks += blocks2
        assert [(e.servo_sample, e.sample_index, e.stamp_ns) for e in edges] == [(1008, 4, 10**12 + 7_000_000)]
        # before the edge: the batch's last record (servo sample 1018) arrived at the clock's 10**12
        assert [(b.first_index, b.stamp_ns) for b in blocks] == [(0, 10**12 - 18_000_000), (4, 10**12 + 7_000_000)]
        # a gap before the next rising edge is flagged; with no release at all the edge is let go after hold_s
        blocks, edges = mm.add(np.array([1030, 1032]), counts[:2], np.array([0, 0]))
        assert blocks[0].first_index == 15 and mm.lost == 5  # 1020..1028
        blocks, edges = mm.add(np.array([1040]), counts[:1], np.array([1]))
        assert edges == [] and blocks == []
        blocks, edges = mm.add(1042 + 2 * np.arange(mm.hold), np.zeros((mm.hold, 6), np.int64), np.ones(mm.hold))
        assert len(edges) == 1 and edges[0].after_gap and edges[0].due_ns is None and mm.lost == 8
        assert edges[0].stamp_ns == 10**12 + 7_000_000 + round(32 * T * 1e9)
