"""A runner that aborts (Part G item 6): an ERROR from the DAQ mid-experiment, a saturated load cell, Ctrl-C on
hexapod-run; the free-space check before a campaign. Real nodes on real DDS (the module's own domains), the fake
DMC-4080 over TCP, real MCAP bags."""
import contextlib
import gc
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from hexapod_ros.io.config import config_dir  # noqa: E402
from hexapod_ros.hardware.daq import DaqError  # noqa: E402
from hexapod_ros.io.bags import read_bag  # noqa: E402
from hexapod_ros.contract import ABORT, END, SATURATION_TOPIC, START, TRIGGER  # noqa: E402
from hexapod_ros.io.disk_space import (DiskSpaceError, check_free_space, expected_bag_bytes,  # noqa: E402
                                       expected_streams)
from helpers import surge_design, wait_for  # noqa: E402
from spin import spin  # noqa: E402
from dds_domain import domain_id  # noqa: E402

SETUP = str(config_dir() / "setup_dry_cylinder.yaml")


def P(**kw):
    return [Parameter(k, value=v) for k, v in kw.items()]


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    """The dry SISO surge at 0.5 Hz resolution: 4 lines, 3 periods of 2 s, one realization: one 8 s experiment."""
    return surge_design(tmp_path_factory.mktemp("abort") / "design", 0.5)


@contextmanager
def graph(bag, **runner_kw):
    """The fake rig in one process (as test_runner_faults.py): bridge, planner, DAQ fed by the twin, load cell,
    a recorder told to record /loadcell/saturation, the runner; the fake rig homed through /galil_bridge/home. The
    bag is finalised once the executor has stopped (as hexapod-run does with its own recorder: destroying
    subscriptions from a service callback races rclpy's MultiThreadedExecutor building its wait set)."""
    from hexapod_ros.nodes.daq import DaqNode
    from hexapod_ros.nodes.galil_bridge import GalilBridgeNode
    from hexapod_ros.nodes.loadcell import LoadcellNode
    from hexapod_ros.nodes.planner import PlannerNode
    from hexapod_ros.nodes.recorder import RecorderNode
    from hexapod_ros.nodes.campaign_graph import CampaignRunner
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    nodes = []
    ex = th = None
    try:
        # no data record here: 512 records a second decoded in this one interpreter starved the fake DAQ's truth
        # (one process per node, as hexapod-run --fake runs them, keeps up; test_live_campaign.py)
        g = {"bridge": GalilBridgeNode(context=ctx, parameter_overrides=P(fake=True, fake_motion_delay_s=0.0,
                                                                          measured_pose=False)),
             "planner": PlannerNode(context=ctx, parameter_overrides=P(setup_file=SETUP, pace_setpoints=True,
                                                                       use_clearance=False, start_delay_s=1.0)),
             "daq": DaqNode(context=ctx, parameter_overrides=P(fake_source="twin", setup_file=SETUP,
                                                               sample_rate=2000.0, block_size=100,
                                                               diagnostics_period_s=0.2)),
             "loadcell": LoadcellNode(context=ctx),
             "recorder": RecorderNode(context=ctx, parameter_overrides=P(bag=str(bag), topics=[SATURATION_TOPIC])),
             "runner": CampaignRunner(context=ctx, **runner_kw)}
        nodes += list(g.values())
        ex, th = spin(nodes, ctx)
        time.sleep(1.0)
        g["runner"].publish_setup(open(SETUP).read())
        g["runner"].prepare_bridge(fake=True, progress=lambda m: None)
        yield g
    finally:
        if ex is not None:
            ex.shutdown()
            th.join(timeout=5)
        for n in nodes:  # the recorder's destroy_node finalises the bag
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
        gc.collect()


def _run_in_thread(runner, path, dj):
    result = {}
    worker = threading.Thread(target=lambda: result.update(out=runner.run_experiment("exp00", path, dj,
                                                                                     progress=lambda m: None)))
    worker.start()
    return worker, result


def _triggered(runner):
    return any(s.get("event") == "triggered" for s in runner._status)


@pytest.mark.usefixtures("ros_domain")
def test_a_daq_error_mid_experiment_aborts_it(design, tmp_path):
    """The fake NI 9239's acquisition fails mid-excitation (DAQmx stops the task and reports it, as on a buffer
    overflow): the DAQ reports ERROR, the runner stops the bridge, writes ABORT naming the DAQ, the bag holds it."""
    _, path, dj = design
    bag = tmp_path / "daq_error.bag"
    with graph(bag) as g:
        runner, bridge, daq = g["runner"], g["bridge"], g["daq"]
        worker, result = _run_in_thread(runner, path, dj)
        assert wait_for(lambda: _triggered(runner), 60.0)
        time.sleep(1.0)  # in the excitation

        def broken(t):
            raise DaqError("DAQmx error -200279: the application is not able to keep up with the acquisition")
        daq.backend.source = broken
        worker.join(timeout=30)
        out = result["out"]
        assert not out.ok and out.aborted_by == "daq", out.message
        assert "daq: ERROR: acquisition stopped" in out.message and "-200279" in out.message, out.message
        still = bridge.fake.lengths()
        time.sleep(0.3)
        np.testing.assert_allclose(bridge.fake.lengths(), still, atol=2e-5)  # nothing moves
        assert "bridge stopped" in out.message, out.message
        assert any(s.get("event") in ("aborted", "stopped") for s in runner._status), runner._status
    rec = read_bag(bag, require=())
    assert [e[2] for e in rec.events] == [START, TRIGGER, ABORT]


@pytest.mark.usefixtures("ros_domain")
def test_a_saturated_load_cell_aborts_or_is_recorded_and_left_out(design, tmp_path):
    """Gauge g2 driven past the NI 9239's range for 0.3 s in period 0. By default the runner aborts on the first
    saturated sample; with abort_on_saturation False the experiment runs to its END, the flags are in the bag
    (/loadcell/saturation) and the identification leaves period 0 out, saying so."""
    from hexapod_ros.app.identification import identification_json
    from hexapod_ros.app.sysid_job import identify_bag
    _, path, dj = design
    bag = tmp_path / "saturated.bag"
    with graph(bag, abort_on_saturation=False) as g:
        runner, daq = g["runner"], g["daq"]
        worker, result = _run_in_thread(runner, path, dj)
        assert wait_for(lambda: _triggered(runner), 60.0)
        # 0.2 s to 0.5 s into period 0 (after the 1 s ramp-in) by the DAQ's own sample indices, counted from the
        # trigger edge its counter located: set and cleared by wall clock, the window's length was the host's load's
        # (200 samples on a loaded CI host)
        assert wait_for(lambda: daq.monitor.matcher.last_edge_index is not None, 30.0)
        edge = daq.monitor.matcher.last_edge_index
        emitted = (daq.backend.blocks_emitted + daq.backend.blocks_dropped) * daq.backend.samples_per_callback
        assert emitted < edge + int(1.2 * daq.sample_rate), (emitted, edge)  # the window not yet emitted
        daq.backend.add_gauge_fault(2, 20.0, edge + int(1.2 * daq.sample_rate), edge + int(1.5 * daq.sample_rate))
        # the default runner would have aborted on it
        assert runner._abort_on_saturation is False and runner.fault() is None
        worker.join(timeout=60)
        assert result["out"].ok, result["out"].message
        assert wait_for(lambda: runner._last_wrench_ns > result["out"].end_ns, 30.0)
    rec = read_bag(bag)
    assert [e[2] for e in rec.events] == [START, TRIGGER, END]
    sat = rec.streams[SATURATION_TOPIC]
    assert sat.channels == ("saturated",) and sat.data.sum() == 600, sat.data.sum()  # 0.3 s at 2 kS/s
    ident, _ = identify_bag(bag)
    doc = identification_json(ident)
    reasons = {e["reason"]: e["periods"] for e in doc["excluded_periods"]}
    assert reasons["saturated"] == [0], doc["excluded_periods"]
    assert doc["periods_used"] == {"exp00": 2}
    assert any("saturated" in w for w in doc["warnings"])
    np.testing.assert_allclose(ident.total_mass[:, 0, 0], 16.67, rtol=0.1)


@pytest.mark.usefixtures("ros_domain")
def test_the_runner_aborts_on_the_first_saturated_sample():
    """The default runner: a /loadcell/saturation block with a flagged sample after START trips the abort, naming
    the load cell; one before START (or outside an experiment) does not."""
    from hexapod_msgs.msg import SampleBlock
    from hexapod_ros.nodes.campaign_graph import CampaignRunner
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        r = CampaignRunner(context=ctx)
        msg = SampleBlock(sample_rate=2000.0, channels=["saturated"], units=["1"], first_index=400,
                          data=[0.0] * 99 + [1.0])
        msg.header.stamp.sec = 100
        r._on_saturation(msg)
        assert r.fault() is None  # no experiment runs
        r._armed_ns = 101 * 10**9
        r._on_saturation(msg)
        assert r.fault() is None  # before START
        msg.header.stamp.sec = 102
        r._on_saturation(msg)
        who, what = r.fault()
        assert who == "loadcell" and "saturation: 1 saturated sample(s)" in what and "index 400" in what
        r.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_sigint_on_hexapod_run_aborts_stops_the_bridge_and_closes_the_bag(design, tmp_path, ros_domain):
    """Ctrl-C (SIGINT) to a `hexapod-run --fake` mid-experiment: the bridge is stopped, ABORT is written, the bag
    is closed and readable, the exit status is 130."""
    design_json, _, _ = design
    bag = tmp_path / "sigint.bag"
    env = ros_domain.env(1, PYTHONUNBUFFERED=1)  # a domain of its own: not the in-process graphs' one
    proc = subprocess.Popen([sys.executable, "-m", "hexapod_ros.cli.run", str(design_json), "--bag", str(bag),
                             "--fake", "--fake-in-process"], env=env, stderr=subprocess.PIPE, text=True)
    lines = []
    try:
        for line in proc.stderr:
            lines.append(line)
            if "trigger raised" in line:
                break
        time.sleep(1.5)
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=60)
        lines.append(rest)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines)
    assert proc.returncode == 130, text
    assert "SIGINT: aborting" in text and "aborted: SIGINT" in text and "bridge stopped" in text, text
    assert "Traceback" not in text, text
    rec = read_bag(bag)
    assert [e[2] for e in rec.events] == [START, TRIGGER, ABORT]
    # the bridge stopped the platform: the feedback holds still after the ABORT
    fb = rec.streams["/hexapod/actuator_feedback"]
    t_abort = rec.events[-1][0]
    after = fb.data[fb.sample_stamps_ns() > t_abort + int(0.3e9)]
    assert after.shape[0] >= 2 and np.ptp(after, axis=0).max() < 2e-5, after


def test_a_bag_that_would_not_fit_is_refused_before_anything_starts(design, tmp_path, capsys):
    """The expected size of the paper's campaign (2 x 202 s, with the measured pose and the IMU) is about 150 MB;
    on a 1 MB filesystem hexapod-run refuses
    with one line and exit 2, and nothing is written."""
    from hexapod_ros.cli.run import main as run
    paper = dict(sample_rate=1000.0, ramp_in_s=1.0, ramp_out_s=1.0, periods=10, period_samples=20000)
    size = expected_bag_bytes([paper, paper], expected_streams(1000.0))
    assert 90e6 < size < 200e6, size
    with pytest.raises(DiskSpaceError, match="free"):
        check_free_space(tmp_path / "b.bag", size, free_bytes=lambda d: 50_000_000)
    assert check_free_space(tmp_path / "b.bag", size, free_bytes=lambda d: 10**11)["needed"] > size
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (not root)")
    try:
        assert run([str(design[0]), "--bag", str(mnt / "b.bag"), "--quiet"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not enough disk space" in err[0] and str(mnt) in err[0], err
        assert list(mnt.iterdir()) == []
    finally:
        subprocess.run(["umount", str(mnt)])


def test_a_node_that_dies_at_start_is_named_at_once(design, tmp_path, ros_domain):
    """A fake-hardware node that exits at start (here the planner and the bridge, refusing a set-up whose platform
    home is not the hexapod's) ends `hexapod-run` within seconds, naming the process and its log, instead of
    waiting 180 s for the services."""
    design_json, _, _ = design
    bad = tmp_path / "setup_bad_home.yaml"
    bad.write_text(open(SETUP).read().replace("[0.0, 0.0, -1.0092,", "[0.0, 0.0, -0.9,"))
    env = ros_domain.env(1, PYTHONUNBUFFERED=1)  # a domain of its own: not the in-process graphs' one
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "hexapod_ros.cli.run", str(design_json), "--bag",
                           str(tmp_path / "dead.bag"), "--fake", "--setup", str(bad)], env=env,
                          capture_output=True, text=True, timeout=170)
    assert proc.returncode == 1, proc.stderr
    assert time.monotonic() - t0 < 60, proc.stderr
    assert "process exited with status 2 at start" in proc.stderr and "nodes.log" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("args, key", [(["--fake-delay", "nan"], "--fake-delay"), (["--noise-v", "-1"], "--noise-v"),
                                       (["--experiments", "7"], "--experiments"),
                                       (["--experiments", "a"], "--experiments")])
def test_bad_run_options_are_one_line(design, tmp_path, args, key):
    from hexapod_ros.cli.run import main as run
    design_json, _, _ = design
    with pytest.raises(SystemExit) if key in ("--fake-delay", "--noise-v") else contextlib.nullcontext():
        status = run([str(design_json), "--bag", str(tmp_path / "b.bag"), "--fake"] + args)
        assert status == 2
    assert not (tmp_path / "b.bag").exists()
