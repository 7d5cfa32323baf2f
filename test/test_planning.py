"""app.planning.Planner directly (no ROS): a request to a checked trajectory or a refusal naming what fails.

Clearance off (no table) to stay fast; the geometry and limits come from the loaded Hexapod, never hard-coded.
"""
import numpy as np
import pytest

from hexapod_ros.app.planning import (FILE, SEQUENCE, TARGET, TRAJECTORY, Planner, PlannerConfigError,
                                      configure_planner)
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.io.trajectory import write_csv

UP = [0.0, 0.0, 0.02, 0.0, 0.0, 0.0]


@pytest.fixture
def planner(hexapod):
    return Planner(hexapod)


def test_a_feasible_target_returns_the_checked_trajectory(planner, hexapod):
    plan = planner.plan(TARGET, poses=UP)
    assert plan.accepted, plan.message
    assert plan.message.startswith("safe: all 11 constraints pass")  # 12 minus clearance (no table)
    assert plan.report.passed and len(plan.trajectory_id) == 12
    n = plan.times.size
    assert n > 10 and plan.poses.shape == plan.lengths.shape == plan.velocities.shape == (n, 6)
    assert plan.sample_rate == 1000.0 and plan.times[0] == 0.0
    assert plan.duration_s == pytest.approx((n - 1) / 1000.0, abs=1e-9)
    np.testing.assert_allclose(np.diff(plan.times), 1e-3, atol=1e-12)
    datum = Datum.of(hexapod)
    np.testing.assert_allclose(plan.lengths, inverse_kinematics(datum, plan.poses), atol=1e-12)
    np.testing.assert_allclose(plan.poses[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(plan.poses[-1], UP, atol=1e-12)
    assert np.abs(plan.velocities[[0, -1]]).max() < 1e-3 * np.abs(plan.velocities).max()  # from rest to rest
    np.testing.assert_allclose(planner.current_pose, UP, atol=1e-15)  # committed: the next plan starts there
    assert planner.accepted == 1 and planner.refused == 0 and planner.last_report is plan.report


def test_the_next_plan_starts_where_the_last_one_ended(planner):
    assert planner.plan(TARGET, poses=UP).accepted
    back = planner.plan(TARGET, poses=np.zeros(6))
    assert back.accepted, back.message
    np.testing.assert_allclose(back.poses[0], UP, atol=1e-12)
    np.testing.assert_allclose(back.poses[-1], 0.0, atol=1e-12)


def test_a_move_beyond_the_stroke_is_refused_with_the_limit_named(planner, hexapod):
    far = [0.6, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert inverse_kinematics(Datum.of(hexapod), far).max() > hexapod.actuator.max_length + 0.01
    plan = planner.plan(TARGET, poses=far)
    assert not plan.accepted
    assert plan.message.startswith("REFUSED: stroke"), plan.message
    assert plan.report is not None and not plan.report.passed
    assert plan.report.results["stroke"].passed is False
    assert plan.trajectory_id == "" and plan.times.size == 0 and plan.lengths.shape == (0, 6)
    np.testing.assert_array_equal(planner.current_pose, np.zeros(6))  # nothing moved
    assert planner.refused == 1 and planner.accepted == 0


def test_a_jump_in_a_sampled_trajectory_is_refused_for_continuity(planner):
    t = np.arange(200) / 1000.0
    P = np.zeros((200, 6))
    P[100:, 0] = 0.05
    plan = planner.plan(TRAJECTORY, poses=P, times=t)
    assert not plan.accepted and "continuity" in plan.message
    assert not plan.report.results["continuity"].passed


def test_a_dry_run_does_not_move_the_current_pose(planner):
    plan = planner.plan(TARGET, poses=UP, commit=False)
    assert plan.accepted, plan.message
    np.testing.assert_array_equal(planner.current_pose, np.zeros(6))


def test_a_sampled_trajectory_keeps_its_own_rate(planner):
    t = np.arange(1500) / 500.0
    s = np.clip(t / t[-1], 0, 1)
    P = np.zeros((t.size, 6))
    P[:, 2] = 0.01 * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    plan = planner.plan(TRAJECTORY, poses=P, times=t)
    assert plan.accepted, plan.message
    assert plan.sample_rate == 500.0 and plan.times.size == t.size


def test_a_non_uniform_trajectory_is_refused(planner):
    t = np.concatenate([[0.0], np.cumsum(np.r_[np.full(120, 1e-3), np.full(80, 1.2e-3)])])
    plan = planner.plan(TRAJECTORY, poses=np.zeros((t.size, 6)), times=t)
    assert not plan.accepted
    assert "uniformly sampled" in plan.message or "sample_rate" in plan.message, plan.message


def test_a_sequence_and_a_trajectory_file(planner, tmp_path):
    seq = planner.plan(SEQUENCE, poses=UP + [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert seq.accepted, seq.message
    np.testing.assert_allclose(seq.poses[-1], 0.0, atol=1e-12)
    assert np.abs(seq.poses[:, 2]).max() == pytest.approx(0.02, abs=1e-9)  # it passes through UP
    path = tmp_path / "up.csv"
    write_csv(path, seq.times, seq.poses)
    again = planner.plan(FILE, file=str(path))
    assert again.accepted, again.message
    np.testing.assert_allclose(again.poses, seq.poses, atol=1e-8)


@pytest.mark.parametrize("mode, kwargs, words", [
    (TARGET, dict(poses=[0, 0, 0.01, 0, 0]), ["bad request", "multiple of 6", "got 5"]),
    (TARGET, dict(poses=UP * 2), ["exactly one pose", "got 2"]),
    (SEQUENCE, dict(poses=[]), ["no pose given"]),
    (TRAJECTORY, dict(poses=[0.0] * 12, times=[0.0, 0.001, 0.002]), ["expected 18"]),
    (7, dict(poses=UP), ["unknown mode 7"]),
    (FILE, dict(file=""), ["needs a file name"]),
    (FILE, dict(file="/nonexistent/traj.csv"), ["/nonexistent/traj.csv"]),
    (TARGET, dict(poses=UP, duration_s=-1.0), ["duration_s"]),
    (TARGET, dict(poses=[np.nan, 0, 0, 0, 0, 0]), ["non-finite x"]),
])
def test_bad_requests_are_refused_with_the_reason(planner, mode, kwargs, words):
    plan = planner.plan(mode, **kwargs)
    assert not plan.accepted and plan.report is None
    assert plan.message.startswith("bad request")
    for w in words:
        assert w in plan.message, (w, plan.message)
    np.testing.assert_array_equal(planner.current_pose, np.zeros(6))


PARAMS = {"hexapod_config": "", "setup_file": "", "sample_rate": 1000.0, "block_size": 100, "start_delay_s": 0.5,
          "use_clearance": False, "diagnostics_period_s": 1.0}


def test_configure_planner_builds_a_warm_planner_at_home():
    planner, desc = configure_planner(PARAMS, log=lambda _: None)
    assert planner.sample_rate == 1000.0 and planner.table is None
    assert desc == "datum at the platform origin, no payload"
    np.testing.assert_array_equal(planner.current_pose, np.zeros(6))


@pytest.mark.parametrize("change, words", [
    (dict(sample_rate=-5.0), ["'sample_rate'", "> 0"]),
    (dict(sample_rate=5000.0), ["'sample_rate'", "at most 2000"]),
    (dict(sample_rate=50.0), ["'sample_rate'", "minimum"]),
    (dict(block_size=0), ["'block_size'"]),
    (dict(start_delay_s=float("nan")), ["'start_delay_s'"]),
    (dict(diagnostics_period_s=0.0), ["'diagnostics_period_s'"]),
    (dict(hexapod_config="/nonexistent/hexapod.yaml"), ["'hexapod_config'", "/nonexistent/hexapod.yaml"]),
    (dict(setup_file="/nonexistent/setup.yaml"), ["'setup_file'", "/nonexistent/setup.yaml"]),
])
def test_configure_planner_names_the_bad_parameter(change, words):
    with pytest.raises(PlannerConfigError) as info:
        configure_planner({**PARAMS, **change}, log=lambda _: None)
    for w in words:
        assert w in str(info.value), (w, str(info.value))
