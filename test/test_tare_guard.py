"""The load cell's and the DAQ's ROS-free pieces: the tare guard and rest detector (app/tare_guard.py), the viewer's
block means (core/block_mean.py), the health monitors (app/loadcell_monitor.py, app/daq_monitor.py), the backends'
shared lifecycle (hardware/backend.py) and the DAQ backend from parameters. No DDS."""
from __future__ import annotations

import numpy as np
import pytest

from hexapod_ros.app.daq_monitor import EDGE_GRACE_NS, DaqMonitor
from hexapod_ros.app.loadcell_monitor import LoadcellMonitor
from hexapod_ros.app.tare_guard import RestDetector, TareGuard, TareRefused
from hexapod_ros.core.block_mean import BlockMean
from hexapod_ros.hardware.backend import Lifecycle, OwnsBackend
from hexapod_ros.hardware.daq import DaqError, FakeDaqBackend
from hexapod_ros.hardware.daq_from_parameters import backend_from_parameters
from hexapod_ros.hardware.imu import ImuBackend, ImuError
from hexapod_ros.io.config import ConfigError

S = 1_000_000_000
RATE = 1000.0


def no_saturation(V):
    return np.zeros(V.shape, dtype=bool)


def g3_saturated_last(V):
    s = np.zeros(V.shape, dtype=bool)
    s[-1, 3] = True
    return s


# ------------------------------------------------------------------------------------------------ rest detector
def test_rest_detector_moving_away_settling_at_rest():
    r = RestDetector(home_tolerance=1e-4, settle_s=0.5)
    assert r.state(0) == (True, "")  # before any setpoint: at rest at home
    P = np.zeros((1000, 6))
    P[100:600, 2] = 0.01  # away from sample 100 to 599: until t0 + 0.599 s
    r.push(10 * S, RATE, P)
    assert r.away_until_ns == 10 * S + 599_000_000 and r.last_pose_home
    ok, why = r.state(10 * S + 500_000_000)
    assert not ok and why.startswith("platform moving") and "0.099 s from now" in why
    ok, why = r.state(10 * S + 800_000_000)
    assert not ok and "settling" in why and "0.299 s left" in why
    assert r.state(10 * S + 1_099_000_000) == (True, "")
    assert not r.settled_at(10 * S + 1_098_999_999) and r.settled_at(10 * S + 1_099_000_000)
    r.push(20 * S, RATE, np.full((3, 6), 0.001))  # the last pose away from home
    ok, why = r.state(30 * S)
    assert not ok and "not at home" in why
    before = r.away_until_ns
    r.push(5 * S, RATE, np.full((3, 6), 0.001))  # an older block does not move the end of the motion back
    assert r.away_until_ns == before
    r.push(31 * S, RATE, np.zeros((0, 6)))  # an empty block changes nothing
    assert not r.last_pose_home


# ---------------------------------------------------------------------------------------------------- tare guard
def _fill(g, t0_ns, seconds, volts=0.5, block=100):
    for k in range(int(seconds * RATE / block)):
        g.push_raw(t0_ns + k * int(block / RATE * S), RATE, np.full((block, 6), volts) + np.arange(6) * 0.01)


def test_tare_window_is_the_last_window_s_of_samples():
    g = TareGuard(window_s=1.0, settle_s=0.5, home_tolerance=1e-4)
    _fill(g, 100 * S, 3.0, volts=0.2)
    _fill(g, 103 * S, 1.0, volts=0.7)  # the last second, other voltages
    snap = g.snapshot()
    assert len(snap[0]) == 21  # window_s + 1 s kept (and the block at the edge)
    w = g.decide(snap, 104 * S, True, no_saturation)
    assert w.volts.shape == (1000, 6) and w.rate == RATE and w.t_end_ns == 104 * S
    np.testing.assert_allclose(w.volts.mean(axis=0), 0.7 + np.arange(6) * 0.01)


@pytest.mark.parametrize("case, match", [
    ("stale", "no recent /loadcell/raw data"), ("empty", "no recent /loadcell/raw data"),
    ("saturated", r"gauge\(s\) \['g3'\] saturated in the tare window"), ("short", "too few samples"),
    ("overlap", "the tare window overlaps the last motion"), ("moving", "platform moving"),
    ("away", "platform not at home"), ("settling", r"platform settling \("),
])
def test_tare_refusals(case, match):
    g = TareGuard(window_s=1.0, settle_s=0.5, home_tolerance=1e-4)
    now = 200 * S
    if case != "empty":
        _fill(g, now - (int(0.5 * S) if case == "short" else 3 * S), 0.5 if case == "short" else 3.0)
    saturated = g3_saturated_last if case == "saturated" else no_saturation
    if case == "overlap":
        g.rest.away_until_ns = now - int(1.2 * S)  # settled now, but not the window's first sample
    if case == "moving":
        g.push_setpoint(now - S, RATE, np.full((2000, 6), 0.01))
    if case == "away":
        g.push_setpoint(now - 5 * S, RATE, np.full((10, 6), 0.01))
    if case == "settling":
        g.rest.away_until_ns = now - int(0.2 * S)
    with pytest.raises(TareRefused, match=match):
        g.decide(g.snapshot(), now, case != "stale", saturated)


def test_tare_snapshot_is_a_copy():
    g = TareGuard(window_s=1.0, settle_s=0.5, home_tolerance=1e-4)
    _fill(g, 0, 2.0)
    snap = g.snapshot()
    g.push_setpoint(S, RATE, np.full((10, 6), 0.01))
    assert snap[1].away_until_ns == -1 and snap[1].last_pose_home
    g.decide(snap, 2 * S, True, no_saturation)  # the snapshot still says at rest


# ---------------------------------------------------------------------------------------------------- block mean
def test_block_mean_across_blocks_and_its_stamps():
    m = BlockMean(4)
    x = np.arange(30, dtype=float).reshape(10, 3)
    m3 = BlockMean(4, channels=3)
    got = (m3.push(x[:3], 1000, 100.0) + m3.push(x[3:7], 1000 + 30_000_000, 100.0)
           + m3.push(x[7:], 1000 + 70_000_000, 100.0))
    assert len(got) == 2
    np.testing.assert_allclose(got[0][1], x[:4].mean(axis=0))
    np.testing.assert_allclose(got[1][1], x[4:8].mean(axis=0))
    assert got[0][0] == 1000 + 15_000_000            # the middle of samples 0..3: 1.5 samples after the first
    assert got[1][0] == 1000 + 30_000_000 + 10_000_000 + 15_000_000
    assert m.push(np.zeros((3, 6)), 0, 1.0) == []
    with pytest.raises(ValueError):
        BlockMean(0)


# -------------------------------------------------------------------------------------------------- monitors
def test_loadcell_monitor_levels_and_period():
    m = LoadcellMonitor()
    ok = np.zeros((50, 6), dtype=bool)
    assert m.report(0.0, tared=False)[:2] == ("WARN", "not tared yet (call ~/tare at home, at rest)")
    assert m.report(0.0, tared=True)[:2] == ("WARN", "waiting for /loadcell/raw")
    m.push(0, ok, ok, 10.0)
    assert m.report(10.5, tared=True)[:3] == ("OK", "measuring", "")
    assert m.fresh(11.0) and not m.fresh(11.01)
    assert m.report(11.5, tared=True)[:3] == ("ERROR", "no /loadcell/raw block for over 1 s", "stale")
    m.push(100, ok, ok, 12.0)  # samples 50..99 lost
    level, message, *_ = m.report(12.0, tared=True)
    assert (level, message) == ("WARN", "gap(s) in /loadcell/raw (1 so far)") and m.gaps.gaps == 1
    assert m.report(12.0, tared=True)[0] == "OK"  # the gap was in the last period
    sat, over = ok.copy(), ok.copy()
    sat[3:5, 2] = True
    over[0, 5] = True
    assert m.push(150, sat, over, 12.1) == 2 and m.saturated_samples == 2
    level, _, cause, gauges, axes = m.report(12.1, tared=True)
    assert (level, cause, gauges, axes) == ("ERROR", "saturation", ["g2"], ["tz"])
    m.push(200, ok, over, 12.2)
    assert m.report(12.2, tared=True)[:2] == ("WARN", "beyond the rated range on ['tz']")
    assert (m.gaps.blocks, m.gaps.samples, m.gaps.last_first) == (4, 200, 200)


def test_daq_monitor_gaps_state_and_edges():
    m = DaqMonitor("FakeDaqBackend", 2000.0, 100, "/cDAQ1Mod3/PFI0")
    level, message, values, expired = m.report(0.0, 0)
    assert level == "WARN" and "armed" in message and values["state"] == "armed" and expired == []
    assert values["last_first_index"] == -1 and values["last_edge_index"] == -1
    assert m.block(0, 100, 1.0) == 0 and m.block(300, 100, 1.05) == 200 and m.block(100, 100, 1.1) == -300
    level, message, values, _ = m.report(1.2, 0)
    assert (level, message) == ("WARN", "lost samples: 200 in 2 gap(s) so far")
    assert (values["gaps"], values["lost_samples"], values["blocks_published"], values["samples_published"],
            values["last_first_index"], values["state"]) == (2, 200, 3, 300, 100, "running")
    assert m.report(1.2, 0)[:2] == ("OK", "acquiring 2000 S/s")
    assert m.report(2.2, 0)[:2] == ("ERROR", "no block for 1.1 s")
    # trigger edges: paired at once; an experiment without an edge is given up after window + grace
    assert m.trigger("exp00", 10 * S) == []
    (match,) = m.edge(4000, 10 * S + 3_000_000)
    assert (match.experiment_id, match.sample_index) == ("exp00", 4000)
    m.trigger("exp01", 20 * S)
    m.block(400, 100, 30.0)
    assert m.report(30.0, 20 * S + EDGE_GRACE_NS)[3] == []
    level, message, values, expired = m.report(30.0, 20 * S + EDGE_GRACE_NS + 500_000_001)
    assert expired == ["exp01"] and (level, message) == ("WARN", "1 experiment(s) without a trigger edge")
    assert (values["edges_located"], values["experiments_without_edge"], values["last_edge_index"]) == (1, 1, 4000)
    m.error("DaqError: boom")
    assert m.report(30.0, 0)[:2] == ("ERROR", "acquisition stopped: DaqError: boom")


# ------------------------------------------------------------------------------------------------- lifecycle
class _Backend(Lifecycle):
    error = DaqError

    def __init__(self):
        super().__init__(lambda: 0)
        self.calls = []

    def _stop(self):
        self.calls.append("stop")

    def _close(self):
        self.calls.append("close")


def test_lifecycle_checks_stop_and_close_once():
    b = _Backend()
    with pytest.raises(DaqError, match="start: configure"):
        b._check_start()
    b._configured = b._running = True
    with pytest.raises(DaqError, match="configure: stop the acquisition first"):
        b._check_configure()
    with pytest.raises(DaqError, match="already running"):
        b._check_start()
    b.close()
    b.close()
    assert b.calls == ["stop", "close"] and not b.running
    with pytest.raises(DaqError, match="configure: the backend is closed"):
        b._check_configure()


def test_backends_share_the_lifecycle():
    assert issubclass(FakeDaqBackend, Lifecycle) and issubclass(ImuBackend, Lifecycle)
    assert ImuBackend.error is ImuError and ImuBackend.what_runs == "IMU"

    class Node:
        def destroy_node(self):
            return "destroyed"

    class Owner(OwnsBackend, Node):
        pass

    o = Owner()
    assert o.destroy_node() == "destroyed"  # no backend yet: nothing to close
    o.backend = _Backend()
    o.backend._running = True
    assert o.destroy_node() == "destroyed" and o.backend.calls == ["stop", "close"]


# ------------------------------------------------------------------------------------- DAQ backend from parameters
def _params(**kw):
    p = {"backend": "fake", "counter_channel": "", "counter_terminal": "", "loadcell_config": "",
         "fake_wrench": [0.0, 0.0, 10.0, 0.0, 0.0, 0.0], "fake_source": "constant", "setup_file": "",
         "hexapod_config": "", "fake_smooth_hz": 0.0, "fake_noise_v": 0.0, "fake_gauge_gain": [1.0] * 6,
         "fake_gauge_offset_v": [0.0] * 6}
    p.update(kw)
    return p


def test_backend_from_parameters():
    backend, twin = backend_from_parameters(_params(), lambda: None)
    assert isinstance(backend, FakeDaqBackend) and twin is None
    np.testing.assert_allclose(backend.source(np.zeros(3)), [[0, 0, 10.0, 0, 0, 0]] * 3)
    with pytest.raises(ConfigError, match="parameter 'backend': expected 'fake' or 'nidaqmx'"):
        backend_from_parameters(_params(backend="labview"), lambda: None)
    with pytest.raises(ConfigError, match="parameter 'fake_source'"):
        backend_from_parameters(_params(fake_source="sine"), lambda: None)
    with pytest.raises(ConfigError, match="parameter 'setup_file': fake_source 'twin' needs"):
        backend_from_parameters(_params(fake_source="twin"), lambda: None)
