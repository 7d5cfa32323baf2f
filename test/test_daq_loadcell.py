"""The load-cell chain: ATI .cal parsing, the calibration, the DAQ backends, and the daq + loadcell nodes on DDS.

The nodes run in one process on real DDS, with a private Context per test (as in test_planner_node.py).
"""
import gc
import os
import re
import threading
import time

# DDS stays on this machine even when this file is run without scripts/env.sh.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from hexapod_msgs.msg import SampleBlock  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from hexapod_ros.io.config import ConfigError, config_dir  # noqa: E402
from hexapod_ros.core.calibration import (Calibration, CalibrationError, frame_transform_matrix,  # noqa: E402
                                          WRENCH_CHANNELS, WRENCH_UNITS)
from hexapod_ros.core.loadcell import wrench_transform_matrix  # noqa: E402
from hexapod_ros.hardware.daq import (DaqConfigError, DaqUnavailableError, FakeDaqBackend,  # noqa: E402
                                      NidaqmxBackend, allowed_sample_rates, check_sample_rate)
from hexapod_ros.io.ati_cal import AtiCalError, load_loadcell_config, parse_ati_cal, read_ati_cal  # noqa: E402
from hexapod_ros.nodes.common import (POSE_CHANNELS, POSE_UNITS, ParameterError, make_sample_block,  # noqa: E402
                                      parse_sample_block, stamp_at, stream_qos)
from helpers import wait_for  # noqa: E402
from dds_domain import domain_id  # noqa: E402

SAMPLE = config_dir() / "ati_sample.cal"
SAMPLE_TEXT = SAMPLE.read_text()
W_REST = np.array([3.0, -2.0, 163.5, 0.4, -0.3, 0.05])  # a hanging payload: +m g on fz (contract sign)
W_KNOWN = np.array([35.0, -12.0, 180.0, 2.5, 8.3, -1.2])


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec




@pytest.fixture(scope="module")
def cal():
    return load_loadcell_config().calibration


# ------------------------------------------------------------------------------------------------ .cal files
def test_sample_cal_file_parses():
    f = read_ati_cal(SAMPLE)
    assert f.serial == "HEXAPOD-SAMPLE-0001" and f.body_style == "Omega160" and f.source == "UserAxis"
    assert f.force_units == "N" and f.torque_units == "N-m"
    assert f.matrix.shape == (6, 6)
    assert f.matrix[2, 0] == pytest.approx(150.21) and f.matrix[3, 2] == pytest.approx(-8.1044)
    np.testing.assert_allclose(f.max_load, [1000, 1000, 2500, 120, 120, 120])
    assert f.output_range_v == 10.0
    assert "NOT A REAL SENSOR" in SAMPLE_TEXT
    # the Axis rows with BasicTransform (the fallback for files without UserAxis) give the same matrix
    g = parse_ati_cal(re.sub(r"\s*<UserAxis[^>]*/>", "", SAMPLE_TEXT))
    assert g.source == "Axis+BasicTransform"
    np.testing.assert_allclose(g.matrix, f.matrix, rtol=1e-8, atol=1e-8)


def _imperial(text: str) -> str:
    """The sample in lbf and lbf-in: every force row / lbf, torque row / lbf-in."""
    lbf, lbfin = 4.4482216152605, 4.4482216152605 * 0.0254

    def row(m):
        k = lbf if m.group(1).startswith("F") else lbfin
        vals = " ".join(f"{float(v) / k:.15g}" for v in m.group(2).split())
        return f'<UserAxis Name="{m.group(1)}" values="{vals}" max="{float(m.group(3)) / k:.15g}"/>'

    text = re.sub(r'<UserAxis Name="(\w+)" values="([^"]*)" max="([^"]*)"/>', row, text)
    return text.replace('ForceUnits="N"', 'ForceUnits="lbf"').replace('TorqueUnits="N-m"', 'TorqueUnits="lbf-in"')


def test_cal_units_are_converted_to_si():
    f = read_ati_cal(SAMPLE)
    g = parse_ati_cal(_imperial(SAMPLE_TEXT))
    assert g.force_units == "lbf"
    np.testing.assert_allclose(g.matrix, f.matrix, rtol=1e-12)
    np.testing.assert_allclose(g.max_load, f.max_load, rtol=1e-12)


@pytest.mark.parametrize("edit, words", [
    (lambda t: t.replace("</FTSensor>", ""), ["not well-formed XML", "line"]),
    (lambda t: t.replace("<FTSensor ", "<Sensor ").replace("</FTSensor>", "</Sensor>"), ["root element", "<Sensor>"]),
    (lambda t: t.replace('Serial="HEXAPOD-SAMPLE-0001" ', ""), ["<FTSensor>", "'Serial'"]),
    (lambda t: t.replace('NumGages="6"', 'NumGages="7"'), ["'NumGages'", "7"]),
    (lambda t: t.replace('ForceUnits="N"', 'ForceUnits="furlong"'), ["<Calibration>", "'ForceUnits'", "furlong"]),
    (lambda t: t.replace(' TorqueUnits="N-m"', ""), ["<Calibration>", "'TorqueUnits'"]),
    (lambda t: re.sub(r'\s*<UserAxis Name="Tz"[^>]*/>', "", t), ["<UserAxis>", "Tz"]),
    (lambda t: t.replace('values="  0.0219  -5.6013   0.0417   -5.5032   0.0306   -5.6127"',
                         'values="0.0219 -5.6013 0.0417 -5.5032 0.0306"'), ['<UserAxis Name="Tz">', "'values'", "6"]),
    (lambda t: t.replace("-5.6013", "-5.6O13"), ['<UserAxis Name="Tz">', "'values'", "-5.6O13"]),
    (lambda t: t.replace('<UserAxis Name="Tz"', '<UserAxis Name="Ty"'), ['<UserAxis Name="Ty">', "duplicated"]),
    (lambda t: t.replace('<UserAxis Name="Tz"', '<UserAxis Name="Mz"'), ['<UserAxis Name="Mz">', "'Name'"]),
    (lambda t: t.replace('max="2500"/>', 'max="-1"/>'), ['<UserAxis Name="Fz">', "'max'"]),
    (lambda t: re.sub(r'(<UserAxis Name="Tz" values=")[^"]*', r"\g<1>0.0507 0.0213 -8.1044 0.0612 8.2017 -0.0518",
                      t), ["<Calibration>", "singular"]),
    (lambda t: re.sub(r"\s*<(User)?Axis [^>]*/>", "", t), ["<Calibration>", "no <UserAxis> or <Axis>"]),
    (lambda t: re.sub(r"\s*<UserAxis[^>]*/>", "", t).replace(' scale="8"', "", 1),
     ['<Axis Name="Tx">', "'scale'"]),
], ids=["xml", "root", "serial", "gages", "force-units", "torque-units", "missing-axis", "five-values",
        "not-a-number", "duplicate", "axis-name", "max", "singular", "no-axes", "scale"])
def test_malformed_cal_files_name_what_is_wrong(edit, words):
    with pytest.raises(AtiCalError) as info:
        parse_ati_cal(edit(SAMPLE_TEXT), "bad.cal")
    msg = str(info.value)
    assert msg.startswith("bad.cal: ")
    for w in words:
        assert w in msg, (w, msg)


def test_loadcell_yaml_is_validated(tmp_path):
    cfg = load_loadcell_config()
    assert cfg.cal_file.serial == "HEXAPOD-SAMPLE-0001" and cfg.viewer_decimation >= 1
    base = (config_dir() / "loadcell.yaml").read_text().replace("ati_sample.cal", str(SAMPLE))
    for old, new, words in [
        ("viewer_decimation: 100", "viewer_decimation: 0", ["loadcell.viewer_decimation", ">= 1"]),
        ("tool_transform: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]", "tool_transform: [0.0, 0.0]", ["loadcell.tool_transform"]),
        ("saturation_margin_v: 0.1", "saturation_margin_v: 12.0", ["loadcell.saturation_margin_v"]),
        ("reaction: true", "reaction: yes please", ["loadcell.reaction"]),
        ("viewer_decimation: 100", "viewer_decimaton: 100", ["unknown key", "viewer_decimaton"]),
        (str(SAMPLE), "/nonexistent/x.cal", ["loadcell.calibration_file", "/nonexistent/x.cal"]),
    ]:
        p = tmp_path / "loadcell.yaml"
        p.write_text(base.replace(old, new))
        with pytest.raises(ConfigError) as info:
            load_loadcell_config(p)
        for w in words:
            assert w in str(info.value), (w, str(info.value))


# ---------------------------------------------------------------------------------------------- calibration
def test_round_trip_is_exact_with_tool_transform_and_bias():
    C = read_ati_cal(SAMPLE).matrix
    rng = np.random.default_rng(1)
    W = rng.normal(size=(50, 6)) * [300, 300, 800, 30, 30, 30]
    for reaction in (True, False):
        c = Calibration(C, tool_transform=[0.01, -0.02, 0.15, 0.1, -0.2, 0.3], reaction=reaction,
                        bias=rng.normal(size=6) * 0.1)
        np.testing.assert_allclose(c.wrench(c.volts(W)), W, rtol=1e-12, atol=1e-9)
        V = rng.normal(size=(20, 6))
        np.testing.assert_allclose(c.volts(c.wrench(V)), V, rtol=1e-12, atol=1e-12)
    # the sign: what ATI reports (load on the sensor) is the opposite of the wrench on the payload
    V = rng.normal(size=(5, 6))
    np.testing.assert_allclose(Calibration(C).wrench(V), -V @ C.T)
    np.testing.assert_allclose(Calibration(C, reaction=False).wrench(V), V @ C.T)


def test_tool_transform_is_the_contracts_frame_change():
    pose = [0.01, -0.02, 0.15, 0.1, -0.2, 0.3]
    np.testing.assert_allclose(frame_transform_matrix(pose), wrench_transform_matrix(np.zeros(6), pose), atol=1e-15)
    # a pure force along x, moved 0.1 m along z: torque about the new origin is -d x f = (0, -0.1 * fx, 0)
    X = frame_transform_matrix([0, 0, 0.1, 0, 0, 0])
    np.testing.assert_allclose(X @ [10, 0, 0, 0, 0, 0], [10, 0, 0, 0, -1.0, 0], atol=1e-15)


def test_tare_zeroes_the_wrench_at_rest(cal):
    fake = FakeDaqBackend(cal, noise_v=1e-4, gauge_offset_v=[0.02, -0.01, 0.05, 0.0, 0.03, -0.04], seed=3)
    V_rest = fake.voltages(np.tile(W_REST, (2000, 1)))
    untared = cal.wrench(V_rest).mean(axis=0)
    assert np.abs(untared - W_REST).max() > 1.0  # the gauge offsets read as a wrench
    tared = cal.tared(V_rest)
    np.testing.assert_allclose(tared.wrench(V_rest).mean(axis=0), 0.0, atol=1e-9)
    V = fake.voltages(np.tile(W_KNOWN, (2000, 1)))
    np.testing.assert_allclose(tared.wrench(V).mean(axis=0), W_KNOWN - W_REST, atol=0.05)
    with pytest.raises(CalibrationError, match="tare"):
        cal.tared(np.zeros((0, 6)))


def test_saturation_is_flagged_per_gauge(cal):
    V = np.zeros((4, 6))
    V[1, 2] = 9.95
    V[2, 4] = -10.3
    V[3, 0] = np.nan
    sat = cal.saturated(V)
    assert sat.tolist() == [[False] * 6, [False, False, True, False, False, False],
                            [False, False, False, False, True, False], [True] + [False] * 5]
    assert not cal.saturated([[9.85] * 6]).any()  # range 10 V, margin 0.1 V
    # the fake clips like the module: a wrench far beyond the range saturates the gauges that carry it
    fake = FakeDaqBackend(cal)
    big = fake.voltages([[0.0, 0.0, 6000.0, 0.0, 0.0, 0.0]])
    assert cal.saturated(big)[0, [0, 2, 4]].all()
    assert cal.over_range(big)[0, 2]


# ------------------------------------------------------------------------------------------------- the DAQ
def test_a_gauge_fault_covers_exactly_the_samples_it_names(cal):
    fake = FakeDaqBackend(cal)
    fake.add_gauge_fault(2, 20.0, 150, 450)
    W = np.tile(W_REST, (100, 1))
    flagged = sum(int(cal.saturated(fake.voltages(W, first))[:, 2].sum()) for first in range(0, 600, 100))
    assert flagged == 300
    assert not cal.saturated(fake.voltages(np.tile(W_REST, (600, 1)))).any()  # no index, no fault
    with pytest.raises(DaqConfigError, match="gauge fault"):
        fake.add_gauge_fault(6, 1.0, 0, 1)


def test_sample_rates_are_the_ni9239s():
    assert check_sample_rate(50000.0) == 50000.0
    assert check_sample_rate(2000.0) == 2000.0
    assert check_sample_rate(50000 / 3) == 50000 / 3
    assert len(allowed_sample_rates()) == 31 and min(allowed_sample_rates()) == pytest.approx(1612.903, abs=1e-3)
    with pytest.raises(DaqConfigError) as info:
        check_sample_rate(3000.0)
    assert "3125 S/s (50000/16)" in str(info.value) and "2941.18 S/s (50000/17)" in str(info.value)
    with pytest.raises(DaqConfigError) as info:
        check_sample_rate(1000.0)
    assert "1612.9 S/s (50000/31)" in str(info.value)
    with pytest.raises(DaqConfigError, match="> 0"):
        check_sample_rate(-5.0)
    with pytest.raises(DaqConfigError, match="nearest"):
        FakeDaqBackend(load_loadcell_config().calibration).configure([f"g{i}" for i in range(6)], 1234.0, 10)


def test_nidaqmx_backend_says_why_it_cannot_run():
    try:
        backend = NidaqmxBackend()
    except DaqUnavailableError as exc:
        assert "nidaqmx" in str(exc) and "fake" in str(exc)
    else:  # pragma: no cover - a machine with NI's driver
        backend.close()


class Collector:
    def __init__(self):
        self.blocks = []
        self.lock = threading.Lock()

    def __call__(self, first, block, t0):
        with self.lock:
            self.blocks.append((first, block.copy(), t0))


def test_fake_waits_for_the_trigger_then_streams(cal):
    t_seen = []
    fake = FakeDaqBackend(cal, source=lambda t: (t_seen.append(t.copy()), np.tile(W_KNOWN, (t.size, 1)))[1])
    fake.configure([f"g{i}" for i in range(6)], 5000.0, 100, start_trigger="/cDAQ1Mod3/PFI0")
    got = Collector()
    fake.start(got)
    try:
        time.sleep(0.25)
        assert got.blocks == [] and t_seen == []  # armed: nothing sampled before the trigger
        t_trig = time.time_ns()
        fake.trigger()
        assert wait_for(lambda: len(got.blocks) >= 5, 20.0)
    finally:
        fake.stop()
    firsts = [b[0] for b in got.blocks]
    assert firsts[:5] == [0, 100, 200, 300, 400]
    assert got.blocks[0][2] >= t_trig and got.blocks[0][2] - t_trig < 50e6
    for first, block, t0 in got.blocks:
        assert block.shape == (100, 6)
        assert t0 == got.blocks[0][2] + round(first / 5000.0 * 1e9)
        np.testing.assert_allclose(cal.wrench(block), np.tile(W_KNOWN, (100, 1)), atol=1e-9)
    np.testing.assert_allclose(t_seen[1], (100 + np.arange(100)) / 5000.0)
    # blocks come at the wall-clock rate: 5 blocks of 20 ms take about 100 ms
    n = len(got.blocks)
    assert n <= 5 + (time.time_ns() - t_trig) / 20e6 + 2


def test_fake_overrun_drops_blocks_leaving_a_gap(cal):
    fake = FakeDaqBackend(cal, drop_blocks=[2])
    fake.configure([f"g{i}" for i in range(6)], 10000.0, 100)
    got = Collector()
    fake.start(got)
    try:
        assert wait_for(lambda: len(got.blocks) >= 4, 20.0)
        fake.drop_next(2)
        n = len(got.blocks)
        assert wait_for(lambda: len(got.blocks) >= n + 3, 20.0)
    finally:
        fake.stop()
    firsts = [b[0] for b in got.blocks]
    assert firsts[:3] == [0, 100, 300]  # block 2 (samples 200..299) lost
    gaps = [b - a for a, b in zip(firsts, firsts[1:]) if b - a != 100]
    assert gaps == [200, 300]  # one block, then two
    assert fake.blocks_dropped == 3


# ----------------------------------------------------------------------------------------- nodes on DDS
class Rig:
    """daq (with an injected fake) + loadcell + a client node, one private context, spun in a thread."""

    def __init__(self, cal):
        from hexapod_ros.nodes.daq import DaqNode
        from hexapod_ros.nodes.loadcell import LoadcellNode

        self.wrench = W_REST.copy()
        self.fake = FakeDaqBackend(cal, source=lambda t: np.tile(self.wrench, (t.size, 1)), noise_v=0.0,
                                   gauge_offset_v=[0.02, -0.01, 0.05, 0.0, 0.03, -0.04])
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id())
        params = [Parameter("sample_rate", value=2000.0), Parameter("block_size", value=50),
                  Parameter("diagnostics_period_s", value=0.1)]
        self.daq = DaqNode(backend=self.fake, context=self.ctx, parameter_overrides=params)
        self.loadcell = LoadcellNode(context=self.ctx,
                                     parameter_overrides=[Parameter("diagnostics_period_s", value=0.1)])
        c = self.client = rclpy.create_node("loadcell_test_client", context=self.ctx)
        self.raw, self.wrenches, self.viewer, self.diag, self.saturation = [], [], [], [], []
        self.subs = [
            c.create_subscription(SampleBlock, "/loadcell/raw", self.raw.append, stream_qos(1000)),
            c.create_subscription(SampleBlock, "/loadcell/wrench", self.wrenches.append, stream_qos(1000)),
            c.create_subscription(WrenchStamped, "/loadcell/wrench_viewer", self.viewer.append, 10),
            c.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 100),
            c.create_subscription(SampleBlock, "/loadcell/saturation", self.saturation.append, stream_qos(1000)),
        ]
        self.setpoint_pub = c.create_publisher(SampleBlock, "/hexapod/setpoint", stream_qos(100))
        self.tare_cli = c.create_client(Trigger, "/loadcell/tare")
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.ctx)
        for n in (self.daq, self.loadcell, c):
            self.executor.add_node(n)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        assert self.tare_cli.wait_for_service(timeout_sec=10.0)
        assert wait_for(lambda: all(s.get_publisher_count() >= 1 for s in self.subs)
                        and self.setpoint_pub.get_subscription_count() >= 1
                        and self.loadcell._raw_sub.get_publisher_count() >= 1), "discovery did not match"

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def tare(self):
        fut = self.tare_cli.call_async(Trigger.Request())
        assert wait_for(fut.done, 10.0), "no response from /loadcell/tare"
        return fut.result()

    def status(self, name, after=0):
        for arr in reversed(self.diag[after:]):
            for s in arr.status:
                if s.name == name:
                    return s, {kv.key: kv.value for kv in s.values}
        return None, {}

    def close(self):
        self.fake.stop()  # no more blocks, then stop spinning and take the nodes down
        time.sleep(0.1)
        self._stop.set()
        self.thread.join(timeout=5.0)
        self.executor.shutdown()
        for n in (self.daq, self.loadcell, self.client):
            n.destroy_node()
        rclpy.shutdown(context=self.ctx)
        gc.collect()  # rclpy's "exception was never retrieved" for tasks pending at shutdown: inside the test


@pytest.fixture
def rig(cal, ros_domain):
    r = Rig(cal)
    yield r
    r.close()


def _latest(blocks, k):
    return list(blocks[-k:])


def test_nodes_publish_the_contracts_wrench_and_tare(rig, cal):
    # untared, with gauge offsets: the wrench is off; the tare at rest zeroes it
    assert wait_for(lambda: len(rig.wrenches) >= 20, 10.0)
    s, kv = rig.status("loadcell")
    assert s is not None and kv["tared"] == "false"
    res = rig.tare()
    assert res.success, res.message
    assert res.message.startswith("tared:")
    assert wait_for(lambda: np.allclose(parse_sample_block(rig.wrenches[-1], WRENCH_CHANNELS), 0.0, atol=1e-6), 20.0)

    # a known wrench from the fake's source comes out, tared, with the contract's channels, units and frame
    rig.wrench = W_KNOWN.copy()
    expected = np.tile(W_KNOWN - W_REST, (50, 1))
    n = len(rig.wrenches)

    def arrived():
        got = _latest(rig.wrenches, 4)
        return len(got) == 4 and len(rig.wrenches) > n + 4 and all(
            np.allclose(parse_sample_block(m, WRENCH_CHANNELS), expected, atol=1e-6) for m in got)

    assert wait_for(arrived, 20.0), "the known wrench did not come out"
    blocks = _latest(rig.wrenches, 4)
    for m in blocks:
        assert list(m.channels) == list(WRENCH_CHANNELS) and list(m.units) == list(WRENCH_UNITS)
        assert m.header.frame_id == "load_cell" and m.sample_rate == 2000.0
        d = parse_sample_block(m, WRENCH_CHANNELS, WRENCH_UNITS, ["load_cell"])
        assert d.shape == (50, 6)
        np.testing.assert_allclose(d, expected, atol=1e-6)

    # same first_index and stamps as the raw blocks; first_index continuous
    raw = {m.first_index: m for m in list(rig.raw)}
    wr = list(rig.wrenches)
    for m in wr:
        r = raw.get(m.first_index)
        if r is not None:
            assert ns(r.header.stamp) == ns(m.header.stamp)
            assert list(r.channels) == ["g0", "g1", "g2", "g3", "g4", "g5"] and list(r.units) == ["V"] * 6
    firsts = [m.first_index for m in wr]  # (blocks sent before discovery matched are not seen: no firsts[0] == 0)
    assert len(firsts) > 20 and firsts[0] % 50 == 0 and all(b - a == 50 for a, b in zip(firsts, firsts[1:]))
    stamps = [ns(m.header.stamp) for m in wr]
    assert all(abs((b - a) - 25_000_000) <= 1 for a, b in zip(stamps, stamps[1:]))  # 50 samples at 2 kS/s

    # the viewer: decimated means (100 samples each, 20 Hz), same values
    def viewer_value():
        v = rig.viewer[-1] if rig.viewer else None
        return v is not None and np.allclose([v.wrench.force.x, v.wrench.force.y, v.wrench.force.z, v.wrench.torque.x,
                                              v.wrench.torque.y, v.wrench.torque.z], W_KNOWN - W_REST, atol=1e-6)

    assert wait_for(viewer_value, 20.0)
    v = rig.viewer[-1]
    assert v.header.frame_id == "load_cell"
    vs = [ns(m.header.stamp) for m in list(rig.viewer)[-3:]]
    assert all(abs((b - a) - 50_000_000) <= 1 for a, b in zip(vs, vs[1:]))  # 100 samples each at 2 kS/s

    s, kv = rig.status("loadcell")
    assert kv["tared"] == "true" and kv["serial"] == "HEXAPOD-SAMPLE-0001"


def _setpoints(rig, poses, start_in_s=0.0):
    t0 = rig.client.get_clock().now().nanoseconds + int(start_in_s * 1e9)
    rig.setpoint_pub.publish(make_sample_block(stamp_at(t0), "base", 1000.0, POSE_CHANNELS, POSE_UNITS, 0, poses))


def test_tare_refused_while_moving_then_accepted_at_rest(rig):
    assert wait_for(lambda: len(rig.raw) >= 30, 10.0)
    # a 1.5 s move away from home and back, starting now
    P = np.zeros((1500, 6))
    P[:, 0] = 0.02 * np.sin(np.linspace(0.0, np.pi, 1500))
    _setpoints(rig, P)
    assert wait_for(lambda: rig.loadcell._away_until_ns > 0, 20.0)
    res = rig.tare()
    assert not res.success and "moving" in res.message, res.message
    # away from home at the end of the commands
    P2 = np.zeros((10, 6))
    P2[:, 2] = 0.01
    _setpoints(rig, P2, start_in_s=-5.0)  # due in the past, last pose away from home
    assert wait_for(lambda: not rig.loadcell._last_pose_home, 20.0)
    rig.loadcell._away_until_ns = rig.client.get_clock().now().nanoseconds - int(5e9)  # the move is long over
    res = rig.tare()
    assert not res.success and "not at home" in res.message, res.message
    # back home, moved until just now: settling
    _setpoints(rig, np.zeros((10, 6)))
    assert wait_for(lambda: rig.loadcell._last_pose_home, 20.0)
    rig.loadcell._away_until_ns = rig.client.get_clock().now().nanoseconds - int(0.2e9)
    res = rig.tare()
    assert not res.success and "settling" in res.message, res.message
    # long enough at rest: accepted
    rig.loadcell._away_until_ns = rig.client.get_clock().now().nanoseconds - int(5e9)
    res = rig.tare()
    assert res.success, res.message


def test_overrun_gap_is_flagged_and_saturation_diagnosed(rig):
    assert wait_for(lambda: len(rig.raw) >= 10, 10.0)
    rig.fake.drop_next(3)
    n = len(rig.diag)
    def flagged():  # some status since the drop says WARN, one gap, 150 lost samples (it clears a period later)
        for arr in list(rig.diag[n:]):
            for st in arr.status:
                kv = {x.key: x.value for x in st.values}
                if (st.name == "daq" and st.level == DiagnosticStatus.WARN and kv.get("gaps") == "1"
                        and kv.get("lost_samples") == "150" and "lost samples" in st.message):
                    return True
        return False
    assert wait_for(flagged, 15.0)
    def steps():
        firsts = [m.first_index for m in list(rig.raw)]
        return [b - a for a, b in zip(firsts, firsts[1:])]
    assert wait_for(lambda: 200 in steps(), 15.0)  # the diagnostics may see the gap before this subscriber does
    steps = steps()
    assert steps.count(200) == 1 and all(d in (50, 200) for d in steps)  # three blocks of 50 lost
    assert wait_for(lambda: rig.status("loadcell", n)[1].get("raw_gaps") == "1", 15.0)

    rig.wrench = np.array([0.0, 0.0, 6000.0, 0.0, 0.0, 0.0])  # beyond Fz's range: gauges g0, g2, g4 clip
    n = len(rig.diag)

    def saturated():
        for arr in list(rig.diag[n:]):
            for st in arr.status:
                kv = {x.key: x.value for x in st.values}
                if st.name == "loadcell" and st.level == DiagnosticStatus.ERROR and "g2" in kv.get("saturated_gauges", ""):
                    return True
        return False

    def last_loadcell():
        sts = [(st.level, st.message, {x.key: x.value for x in st.values}) for arr in list(rig.diag[n:])
               for st in arr.status if st.name == "loadcell"]
        return sts[-3:]
    assert wait_for(saturated, 30.0), last_loadcell()  # 30 s: the fake DAQ can fall behind on a loaded machine
    res = rig.tare()
    assert not res.success and "saturated" in res.message, res.message
    # and in the data: /loadcell/saturation flags every sample of the blocks, aligned with the wrench by first_index
    assert wait_for(lambda: any(sum(m.data) == 50 for m in list(rig.saturation)), 10.0)
    flagged = {m.first_index for m in list(rig.saturation) if sum(m.data) == 50}
    clean = {m.first_index for m in list(rig.saturation) if sum(m.data) == 0}
    assert clean and min(flagged) > max(i for i in clean if i < min(flagged))  # clean before, saturated after
    m = next(m for m in list(rig.saturation) if m.first_index in flagged)
    assert list(m.channels) == ["saturated"] and list(m.units) == ["1"] and m.header.frame_id == "load_cell"
    wr = {w.first_index: w for w in list(rig.wrenches)}
    assert m.first_index in wr and ns(wr[m.first_index].header.stamp) == ns(m.header.stamp)
    assert len(m.data) == len(wr[m.first_index].data) // 6


@pytest.mark.usefixtures("ros_domain")
def test_nodes_refuse_bad_parameters(tmp_path):
    from hexapod_ros.nodes.daq import DaqNode
    from hexapod_ros.nodes.loadcell import LoadcellNode

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        with pytest.raises(ParameterError, match=r"'sample_rate'.*nearest"):
            DaqNode(context=ctx, parameter_overrides=[Parameter("sample_rate", value=1000.0)])
        with pytest.raises(ParameterError, match=r"'backend'"):
            DaqNode(context=ctx, parameter_overrides=[Parameter("backend", value="labview")])
        with pytest.raises(ParameterError, match=r"'backend'.*(nidaqmx|NI-DAQmx)"):
            DaqNode(context=ctx, parameter_overrides=[Parameter("backend", value="nidaqmx")])
        bad = tmp_path / "loadcell.yaml"
        bad.write_text("loadcell:\n  calibration_file: /nonexistent/x.cal\n")
        with pytest.raises(ParameterError, match=r"'config_file'.*calibration_file"):
            LoadcellNode(context=ctx, parameter_overrides=[Parameter("config_file", value=str(bad))])
    finally:
        rclpy.shutdown(context=ctx)
