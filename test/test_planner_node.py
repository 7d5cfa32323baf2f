"""The planner node on real DDS, in one process: PlannerNode plus a client node spun in a background thread.

Each test gets its own rclpy Context, planner and client (so no state leaks between tests), with
``pace_setpoints=False`` (all blocks at once) and ``use_clearance=False`` to stay fast.
"""
import gc
import json
import math
import os
import threading
import time

# DDS stays on this machine even when this file is run without scripts/env.sh.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from hexapod_msgs.msg import ActuatorTrajectory, SampleBlock  # noqa: E402
from hexapod_msgs.srv import PlanMotion  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from hexapod_ros.io.hexapod_file import load_hexapod  # noqa: E402
from hexapod_ros.core.kinematics import Datum, inverse_kinematics  # noqa: E402
from hexapod_ros.core.motion import minimum_jerk  # noqa: E402
from hexapod_ros.contract import ACTUATOR_TRAJECTORY_TOPIC  # noqa: E402
from hexapod_ros.nodes.common import (ParameterError, make_sample_block, qos, stamp_at,  # noqa: E402
                                      stream_qos)
from hexapod_ros.nodes.planner import PlannerNode  # noqa: E402
from helpers import wait_for  # noqa: E402
from dds_domain import domain_id  # noqa: E402

pytestmark = pytest.mark.usefixtures("ros_domain")  # every test here: DDS on this module's own domain

CHANNELS = ["x", "y", "z", "roll", "pitch", "yaw"]
UNITS = ["m", "m", "m", "rad", "rad", "rad"]
Req = PlanMotion.Request
# config/hexapod.yaml may be retuned: geometry and limits always come from the node's own Hexapod


def datum_of(rig) -> Datum:
    return Datum.of(rig.planner.planner.hexapod)


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec




class Rig:
    """A planner and a client in one private context, spun by a MultiThreadedExecutor in a thread."""

    def __init__(self, **params):
        base = {"pace_setpoints": False, "use_clearance": False, "start_delay_s": 0.05,
                "diagnostics_period_s": 0.1}
        base.update(params)
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id())
        self.planner = PlannerNode(context=self.ctx,
                                   parameter_overrides=[Parameter(k, value=v) for k, v in base.items()])
        self.client = rclpy.create_node("planner_test_client", context=self.ctx)
        c = self.client
        self.trajectories, self.setpoints, self.reports, self.diagnostics = [], [], [], []
        self.subs = [
            c.create_subscription(ActuatorTrajectory, "/hexapod/actuator_trajectory", self.trajectories.append,
                                  qos(ACTUATOR_TRAJECTORY_TOPIC)),
            c.create_subscription(SampleBlock, "/hexapod/setpoint", self.setpoints.append, stream_qos(1000)),
            c.create_subscription(String, "/planner/report", lambda m: self.reports.append(json.loads(m.data)),
                                  stream_qos(100)),
            c.create_subscription(DiagnosticArray, "/diagnostics",
                                  lambda m: self.diagnostics.append((time.monotonic(), m)), 10),
        ]
        self.cli = c.create_client(PlanMotion, "/planner/plan")
        self.traj_pub = c.create_publisher(SampleBlock, "/planner/trajectory", stream_qos(10))
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.ctx)
        self.executor.add_node(self.planner)
        self.executor.add_node(c)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        p = self.planner
        assert self.cli.wait_for_service(timeout_sec=5.0), "service /planner/plan not found"
        # Wait until both ends of every topic have matched: a reliable message sent to a reader that has not yet
        # matched its writer arrives only with the next heartbeat, seconds later.
        assert wait_for(lambda: p._setpoint_pub.get_subscription_count() >= 1
                        and p._traj_pub.get_subscription_count() >= 1
                        and p._report_pub.get_subscription_count() >= 1
                        and p._diag_pub.get_subscription_count() >= 1
                        and self.traj_pub.get_subscription_count() >= 1
                        and p._trajectory_sub.get_publisher_count() >= 1
                        and all(sub.get_publisher_count() >= 1 for sub in self.subs)), "discovery did not match"
        # The first service call of a new client can take about a second (the server's reply waits for discovery
        # of the client's reply reader): make it a harmless dry run, so that the tests' own calls are prompt.
        self.call(Req.TARGET, [0.0] * 6, dry_run=True)
        self.reports.clear()

    def call(self, mode, poses=(), times=(), file="", duration_s=0.0, dry_run=False, timeout=30.0):
        req = Req(mode=mode, poses=[float(v) for v in np.ravel(poses)], times=[float(v) for v in np.ravel(times)],
                  file=file, duration_s=float(duration_s), dry_run=dry_run)
        n_reports = len(self.reports)
        fut = self.cli.call_async(req)
        assert wait_for(fut.done, timeout), "no response from /planner/plan"
        res = fut.result()
        # every request is reported on ~/report too
        assert wait_for(lambda: len(self.reports) > n_reports, 10.0), "no ~/report message"
        return res

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        self._stop.set()
        self.thread.join(timeout=5)
        self.executor.shutdown()
        self.planner.destroy_node()
        self.client.destroy_node()
        rclpy.shutdown(context=self.ctx)
        # rclpy prints "exception was never retrieved" when it collects a task that was still waiting on a node at
        # shutdown; collect now, inside the test, rather than after pytest's summary line
        gc.collect()


@pytest.fixture
def rig_factory():
    rigs = []

    def make(**params):
        r = Rig(**params)
        rigs.append(r)
        return r

    yield make
    for r in rigs:
        r.close()


@pytest.fixture
def rig(rig_factory):
    return rig_factory()


def failed_constraints(report_json: str) -> set:
    doc = json.loads(report_json)
    return {name for name, r in doc["results"].items() if not r["passed"]}


def check_blocks(blocks, first_index, n, t0_ns, rate=1000.0, block_size=100):
    """Contract checks of the setpoint blocks of one plan; returns the (n, 6) samples."""
    assert sum(len(b.data) // 6 for b in blocks) == n
    idx = first_index
    for b in blocks:
        assert list(b.channels) == CHANNELS
        assert list(b.units) == UNITS
        assert b.header.frame_id == "base"
        assert b.sample_rate == rate
        assert b.first_index == idx, "first_index must be contiguous"
        assert len(b.data) % 6 == 0 and 0 < len(b.data) // 6 <= block_size
        # stamp: the time the block's first sample is due
        assert abs(ns(b.header.stamp) - (t0_ns + (idx - first_index) / rate * 1e9)) < 2000
        idx += len(b.data) // 6
    return np.concatenate([np.asarray(b.data).reshape(-1, 6) for b in blocks])


# --------------------------------------------------------------------------------------------------- (1) accepted
def test_safe_target_is_accepted_and_published(rig_factory):
    rig = rig_factory(start_delay_s=0.3)
    target = [0.0, 0.0, 0.02, 0.0, 0.0, 0.0]
    before_ns = rig.planner.get_clock().now().nanoseconds
    res = rig.call(Req.TARGET, target)
    after_ns = rig.planner.get_clock().now().nanoseconds
    assert res.accepted, res.message
    assert res.message.startswith("safe: all 11 constraints pass")  # 12 minus clearance (off)
    n = res.n_samples
    assert n > 10 and len(res.trajectory_id) == 12
    assert res.duration_s == pytest.approx((n - 1) / 1000.0, abs=1e-9)
    assert json.loads(res.report_json)["passed"] is True

    assert wait_for(lambda: rig.trajectories and sum(len(b.data) for b in rig.setpoints) == 6 * n)
    assert len(rig.trajectories) == 1
    tr = rig.trajectories[0]
    assert tr.trajectory_id == res.trajectory_id
    assert tr.header.frame_id == "base"
    assert tr.sample_rate == 1000.0, tr.sample_rate
    assert list(tr.actuators) == ["a1", "a2", "a3", "a4", "a5", "a6"]
    assert tr.limits_digest == rig.planner.planner.hexapod.digest() and len(tr.limits_digest) == 64
    L = np.asarray(tr.lengths).reshape(-1, 6)
    V = np.asarray(tr.velocities).reshape(-1, 6)
    assert L.shape == (n, 6) and V.shape == (n, 6)
    home = inverse_kinematics(datum_of(rig), np.zeros(6))[0]
    np.testing.assert_allclose(L[0], home, atol=1e-12)
    np.testing.assert_allclose(L[-1], inverse_kinematics(datum_of(rig), target)[0], atol=1e-12)
    # starts and ends at rest (finite-difference velocities: tiny, not exactly 0, at the ends)
    assert np.abs(V[[0, -1]]).max() < 1e-3 * np.abs(V).max()
    assert np.abs(V).max() > 0.05  # it does move
    t0 = ns(tr.header.stamp)
    assert before_ns + 0.3e9 <= t0 <= after_ns + 0.3e9  # sample 0 due start_delay_s after acceptance

    P = check_blocks(rig.setpoints, 0, n, t0)
    assert [len(b.data) // 6 for b in rig.setpoints][0] == 100
    np.testing.assert_allclose(P[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(P[-1], target, atol=1e-12)

    rep = rig.reports[-1]
    assert rep["source"] == "service" and rep["mode"] == "TARGET" and rep["accepted"] is True
    assert rep["trajectory_id"] == res.trajectory_id and rep["first_index"] == 0 and rep["n_samples"] == n
    assert rep["start_time_s"] == pytest.approx(t0 * 1e-9, abs=1e-6)
    assert rep["report"]["passed"] is True and rep["dry_run"] is False

    # after it: back home, the setpoint index continues where the first plan ended
    end_ns = t0 + (n - 1) * 1_000_000
    assert wait_for(lambda: rig.planner.get_clock().now().nanoseconds > end_ns, 3.0)
    res3 = rig.call(Req.TARGET, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert res3.accepted, res3.message
    assert wait_for(lambda: len(rig.trajectories) == 2
                    and sum(len(b.data) for b in rig.setpoints) == 6 * (n + res3.n_samples))
    tr3 = rig.trajectories[1]
    np.testing.assert_allclose(np.asarray(tr3.lengths)[:6], L[-1], atol=1e-12)
    second = [b for b in rig.setpoints if b.first_index >= n]
    P3 = check_blocks(second, n, res3.n_samples, ns(tr3.header.stamp))
    np.testing.assert_allclose(P3[0], target, atol=1e-12)
    np.testing.assert_allclose(P3[-1], 0.0, atol=1e-12)
    assert rig.reports[-1]["first_index"] == n


def test_busy_until_the_last_sample_is_due(rig):
    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0], duration_s=6.0)  # a slow move: busy for 6 s
    assert res.accepted, res.message
    assert res.duration_s == pytest.approx(6.0, abs=1e-3)
    res2 = rig.call(Req.TARGET, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not res2.accepted and res2.message.startswith("busy:") and res.trajectory_id in res2.message
    assert rig.reports[-1]["accepted"] is False and rig.reports[-1]["report"] is None
    topic = make_sample_block(stamp_at(0), "base", 1000.0, CHANNELS, UNITS, 0, np.tile([0, 0, 0.02, 0, 0, 0], (50, 1)))
    n = len(rig.reports)
    rig.traj_pub.publish(topic)  # the topic path is refused too
    assert wait_for(lambda: len(rig.reports) > n)
    assert rig.reports[-1]["source"] == "topic" and rig.reports[-1]["message"].startswith("busy:")
    # a dry run is checked from where the running plan ends
    dry = rig.call(Req.TARGET, [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], dry_run=True)
    assert dry.accepted, dry.message
    assert wait_for(lambda: sum(len(b.data) for b in rig.setpoints) >= 6 * res.n_samples, 10.0)
    time.sleep(0.2)
    assert len(rig.trajectories) == 1
    assert sum(len(b.data) for b in rig.setpoints) == 6 * res.n_samples
    np.testing.assert_allclose(rig.planner.planner.current_pose, [0, 0, 0.02, 0, 0, 0], atol=1e-15)


# --------------------------------------------------------------------------------------------------- (2) unsafe
def test_unsafe_requests_are_refused_and_nothing_published(rig):
    h = rig.planner.planner.hexapod
    far = [0.6, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert inverse_kinematics(datum_of(rig), far).max() > h.actuator.max_length + 0.01  # beyond the stroke
    res = rig.call(Req.TARGET, far)
    assert not res.accepted
    assert res.message.startswith("REFUSED: stroke")
    assert res.trajectory_id == "" and res.n_samples == 0
    failed = failed_constraints(res.report_json)
    assert "stroke" in failed
    assert not failed & {"speed", "acceleration", "thrust", "continuity", "time", "start"}
    rep = rig.reports[-1]
    assert rep["accepted"] is False and rep["report"]["results"]["stroke"]["passed"] is False
    assert rep["start_time_s"] is None and rep["first_index"] is None

    # a sampled trajectory with a 50 mm jump in x between two samples
    t = np.arange(200) / 1000.0
    P = np.zeros((200, 6))
    P[100:, 0] = 0.05
    res = rig.call(Req.TRAJECTORY, P, t)
    assert not res.accepted
    assert "continuity" in res.message
    failed = failed_constraints(res.report_json)
    assert "continuity" in failed and "speed" in failed
    assert not failed & {"stroke", "time", "start", "sample_rate"}

    time.sleep(0.3)
    assert rig.trajectories == [] and rig.setpoints == []
    np.testing.assert_array_equal(rig.planner.planner.current_pose, np.zeros(6))


# ---------------------------------------------------------------------------------------------- (3) bad requests
@pytest.mark.parametrize("kwargs, words", [
    (dict(mode=Req.TARGET, poses=[float("nan"), 0, 0, 0, 0, 0]), ["bad request", "non-finite x"]),
    (dict(mode=Req.TARGET, poses=[0, 0, 0.01, 0, 0]), ["bad request", "multiple of 6", "got 5"]),
    (dict(mode=Req.TARGET, poses=[0, 0, 0.01, 0, 0, 0] * 2), ["bad request", "exactly one pose", "got 2"]),
    (dict(mode=Req.SEQUENCE, poses=[]), ["bad request", "no pose given"]),
    (dict(mode=Req.TRAJECTORY, poses=[0.0] * 12, times=[0.0, 0.001, 0.002]), ["bad request", "expected 18"]),
    (dict(mode=7, poses=[0, 0, 0.01, 0, 0, 0]), ["bad request", "unknown mode 7"]),
    (dict(mode=Req.FILE, file="/nonexistent/traj.csv"), ["bad request", "/nonexistent/traj.csv"]),
    (dict(mode=Req.FILE, file=""), ["bad request", "needs a file name"]),
    (dict(mode=Req.TARGET, poses=[0, 0, 0.01, 0, 0, 0], duration_s=float("nan")), ["bad request", "duration_s"]),
    (dict(mode=Req.TARGET, poses=[0, 0, 0.01, 0, 0, 0], duration_s=-1.0), ["bad request", "duration_s"]),
], ids=["nan", "five-values", "two-targets", "no-pose", "shape", "mode", "missing-file", "no-file",
        "nan-duration", "negative-duration"])
def test_bad_requests_are_refused(rig, kwargs, words):
    res = rig.call(**kwargs)
    assert not res.accepted
    for w in words:
        assert w in res.message, (w, res.message)
    assert res.report_json == "" and res.trajectory_id == "" and res.n_samples == 0
    rep = rig.reports[-1]
    assert rep["accepted"] is False and rep["report"] is None and rep["message"] == res.message
    time.sleep(0.1)
    assert rig.trajectories == [] and rig.setpoints == []


def test_an_exception_in_the_planner_refuses_and_the_node_lives_on(rig, monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(rig.planner.planner, "plan", boom)
    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    assert not res.accepted and res.message == "internal error: RuntimeError: simulated bug"
    monkeypatch.undo()
    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    assert res.accepted, res.message


# ------------------------------------------------------------------------------------------------- (4) dry run
def test_dry_run_publishes_nothing_and_keeps_the_pose(rig):
    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0], dry_run=True)
    assert res.accepted, res.message
    assert res.n_samples > 10 and res.trajectory_id
    rep = rig.reports[-1]
    assert rep["dry_run"] is True and rep["accepted"] is True and rep["start_time_s"] is None
    time.sleep(0.3)
    assert rig.trajectories == [] and rig.setpoints == []
    np.testing.assert_array_equal(rig.planner.planner.current_pose, np.zeros(6))
    # the next real plan still starts from home: a trajectory beginning at home is accepted
    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    assert res.accepted, res.message
    assert wait_for(lambda: len(rig.trajectories) == 1)
    np.testing.assert_allclose(np.asarray(rig.trajectories[0].lengths)[:6],
                               inverse_kinematics(datum_of(rig), np.zeros(6))[0], atol=1e-12)
    np.testing.assert_allclose(rig.planner.planner.current_pose, [0, 0, 0.02, 0, 0, 0], atol=1e-15)


# ------------------------------------------------------------------------------------------------ (5) ~/trajectory
def _topic_request(rig, msg):
    n = len(rig.reports)
    rig.traj_pub.publish(msg)
    assert wait_for(lambda: len(rig.reports) > n, 3.0), "no ~/report for the ~/trajectory message"
    return rig.reports[-1]


def _smooth_z(n=400, dz=0.01):
    P = np.zeros((n, 6))
    P[:, 2] = dz * minimum_jerk(np.linspace(0.0, 1.0, n))
    return P


@pytest.mark.parametrize("change, words", [
    (dict(channels=["x", "y", "z", "roll", "pitch", "psi"]), ["bad trajectory message", "channels", "psi"]),
    (dict(channels=["x", "y", "z", "roll", "pitch"], units=UNITS[:5]), ["channels", "missing ['yaw']"]),
    (dict(units=["mm", "m", "m", "rad", "rad", "rad"]), ["units", "x in 'mm'"]),
    (dict(frame_id="platform"), ["frame_id", "platform"]),
    (dict(sample_rate=0.0), ["sample_rate"]),
    (dict(extra=1), ["data", "whole number of samples"]),
], ids=["channel-name", "five-channels", "unit", "frame", "rate", "ragged"])
def test_trajectory_topic_malformed_is_refused(rig, change, words):
    P = _smooth_z(50)
    msg = make_sample_block(stamp_at(0), "base", 1000.0, CHANNELS, UNITS, 0, P)
    if "channels" in change:
        msg.channels = change["channels"]
    if "units" in change:
        msg.units = change["units"]
    if "frame_id" in change:
        msg.header.frame_id = change["frame_id"]
    if "sample_rate" in change:
        msg.sample_rate = change["sample_rate"]
    if "extra" in change:
        msg.data.append(0.0)
    rep = _topic_request(rig, msg)
    assert rep["source"] == "topic" and rep["mode"] == "TRAJECTORY" and rep["accepted"] is False
    for w in words:
        assert w in rep["message"], (w, rep["message"])
    time.sleep(0.1)
    assert rig.trajectories == [] and rig.setpoints == []


def test_trajectory_topic_accepted(rig):
    P = _smooth_z(400)
    # channels in another order are accepted (reordered by name)
    order = [2, 0, 1, 5, 4, 3]
    msg = make_sample_block(stamp_at(0), "base", 1000.0, [CHANNELS[i] for i in order], [UNITS[i] for i in order],
                            0, P[:, order])
    rep = _topic_request(rig, msg)
    assert rep["accepted"] is True, rep["message"]
    assert rep["n_samples"] == 400 and rep["duration_s"] == pytest.approx(0.399)
    assert wait_for(lambda: rig.trajectories and sum(len(b.data) for b in rig.setpoints) == 6 * 400)
    tr = rig.trajectories[0]
    assert tr.trajectory_id == rep["trajectory_id"] and len(tr.lengths) == 400 * 6
    got = check_blocks(rig.setpoints, 0, 400, ns(tr.header.stamp))
    np.testing.assert_allclose(got, P, atol=1e-15)
    np.testing.assert_allclose(rig.planner.planner.current_pose, P[-1], atol=1e-15)


# ------------------------------------------------------------------------------------------------ (6) diagnostics
def _status_after(rig, t, timeout=2.0) -> DiagnosticStatus:
    assert wait_for(lambda: any(tm > t for tm, _ in rig.diagnostics), timeout), "no /diagnostics"
    msg = [m for tm, m in rig.diagnostics if tm > t][0]
    [st] = [s for s in msg.status if s.name == "planner"]
    return st


def test_diagnostics_ok_then_warn_after_refusal(rig):
    st = _status_after(rig, time.monotonic())
    kv = {v.key: v.value for v in st.values}
    assert st.level == DiagnosticStatus.OK and st.hardware_id == "hexapod" and st.message == "idle"
    assert {"plans_accepted", "plans_refused", "busy", "current_pose", "last_message", "limits_digest"} <= set(kv)
    assert kv["plans_accepted"] == "0" and kv["plans_refused"] == "0" and kv["busy"] == "false"
    assert json.loads(kv["current_pose"]) == [0.0] * 6 and kv["limits_digest"] == rig.planner.planner.hexapod.digest()

    res = rig.call(Req.TARGET, [0.6, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert not res.accepted
    st = _status_after(rig, time.monotonic())
    kv = {v.key: v.value for v in st.values}
    assert st.level == DiagnosticStatus.WARN and "refused" in st.message
    assert kv["plans_refused"] == "1" and kv["last_message"] == res.message

    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    assert res.accepted
    st = _status_after(rig, time.monotonic())
    kv = {v.key: v.value for v in st.values}
    assert st.level == DiagnosticStatus.OK
    assert kv["plans_accepted"] == "1" and kv["plans_refused"] == "1"
    assert json.loads(kv["current_pose"]) == pytest.approx([0, 0, 0.02, 0, 0, 0], abs=1e-15)
    assert kv["last_trajectory_id"] == res.trajectory_id


# ------------------------------------------------------------------------------------------------ paced setpoints
def test_paced_setpoints_are_published_when_due(rig_factory):
    rig = rig_factory(pace_setpoints=True, start_delay_s=0.2, block_size=40)
    got = []  # (receive time on the node clock, block)
    sub = rig.client.create_subscription(
        SampleBlock, "/hexapod/setpoint",
        lambda m: got.append((rig.planner.get_clock().now().nanoseconds, m)), stream_qos(1000))
    assert wait_for(lambda: rig.planner._setpoint_pub.get_subscription_count() >= 2
                    and sub.get_publisher_count() >= 1)
    res = rig.call(Req.TARGET, [0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    assert res.accepted, res.message
    assert rig.trajectories or wait_for(lambda: rig.trajectories)
    n = res.n_samples
    assert wait_for(lambda: sum(len(m.data) for _, m in got) == 6 * n, 3.0)
    t0 = ns(rig.trajectories[0].header.stamp)
    check_blocks([m for _, m in got], 0, n, t0, block_size=40)
    assert len(got) == math.ceil(n / 40)
    for recv, m in got:  # each block goes out when its first sample is due (timer period 10 ms), not before
        # never early (unpaced, all would come start_delay_s = 200 ms early); late only by scheduling delays
        assert recv >= ns(m.header.stamp) - 2e6, (recv - ns(m.header.stamp)) / 1e6


# ---------------------------------------------------------------------------------------------- construction errors
@pytest.mark.parametrize("params, words", [
    (dict(sample_rate=-5.0), ["'sample_rate'", "more than 0"]),
    (dict(sample_rate=50.0), ["'sample_rate'", "minimum"]),
    (dict(sample_rate=1000), ["'sample_rate'", "double"]),
    (dict(block_size=0), ["'block_size'"]),
    (dict(start_delay_s=float("nan")), ["'start_delay_s'"]),
    (dict(diagnostics_period_s=0.0), ["'diagnostics_period_s'"]),
    (dict(hexapod_config="/nonexistent/hexapod.yaml"), ["'hexapod_config'", "/nonexistent/hexapod.yaml"]),
    (dict(setup_file="/nonexistent/setup.yaml"), ["'setup_file'", "/nonexistent/setup.yaml"]),
], ids=["negative-rate", "slow-rate", "int-rate", "block", "delay", "diag", "config", "setup"])
def test_invalid_parameters_raise_at_construction(params, words):
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        with pytest.raises(ParameterError) as info:
            PlannerNode(context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        for w in words:
            assert w in str(info.value), (w, str(info.value))
    finally:
        rclpy.shutdown(context=ctx)


def test_setup_file_sets_datum_and_payload(tmp_path):
    from hexapod_ros.io.setup import default_setup_text

    path = tmp_path / "setup.yaml"
    path.write_text(default_setup_text(load_hexapod().platform_home_z))
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        node = PlannerNode(context=ctx, parameter_overrides=[Parameter("setup_file", value=str(path)),
                                                             Parameter("use_clearance", value=False)])
        assert node.planner.datum_in_platform == (0.0, 0.0, -0.375, 0.0, 0.0, 0.0)
        assert node.planner.payload.mass == pytest.approx(16.67)
        assert math.isclose(node.planner.sample_rate, 1000.0)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_main_returns_2_on_a_bad_parameter():
    from hexapod_ros.nodes.planner import main

    assert main(["--ros-args", "-p", "block_size:=0", "-p", "use_clearance:=false"]) == 2


def test_main_spins_until_shutdown():
    from hexapod_ros.nodes.planner import main

    status = []
    th = threading.Thread(target=lambda: status.append(
        main(["--ros-args", "-p", "use_clearance:=false", "-r", "__node:=planner_main_test"])), daemon=True)
    th.start()
    ctx = rclpy.context.Context()  # a private client sees the node come up over DDS
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        probe = rclpy.create_node("planner_main_probe", context=ctx)
        assert probe.create_client(PlanMotion, "/planner_main_test/plan").wait_for_service(timeout_sec=30.0)
        probe.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert th.is_alive()
    rclpy.shutdown()  # what a launch system or Ctrl-C does: the executor ends, main() cleans up and returns
    th.join(timeout=5.0)
    assert not th.is_alive() and status == [0]


def test_setup_file_with_another_platform_home_is_refused(tmp_path):
    from hexapod_ros.io.setup import default_setup_text

    path = tmp_path / "setup_wrong_home.yaml"
    path.write_text(default_setup_text(load_hexapod().platform_home_z - 0.1))
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    try:
        with pytest.raises(ParameterError, match=r"parameter 'setup_file': .*platform_home_in_base"):
            PlannerNode(context=ctx, parameter_overrides=[Parameter("setup_file", value=str(path)),
                                                          Parameter("use_clearance", value=False)])
    finally:
        rclpy.shutdown(context=ctx)


def test_the_planner_beats_its_heartbeat(rig):
    """The Galil bridge's planner watchdog listens to this heartbeat only: a planner without it would never be
    watched (the watchdog starts once it has heard the planner)."""
    from std_msgs.msg import Header
    from hexapod_ros.contract import PLANNER_HEARTBEAT_PERIOD_S, PLANNER_HEARTBEAT_TOPIC
    from hexapod_ros.nodes.common import qos
    beats = []
    rig.client.create_subscription(Header, PLANNER_HEARTBEAT_TOPIC, beats.append, qos(PLANNER_HEARTBEAT_TOPIC))
    assert wait_for(lambda: len(beats) >= 5, 20 * PLANNER_HEARTBEAT_PERIOD_S), len(beats)
    stamps = [ns(b.stamp) for b in beats[:5]]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))  # stamped when sent
