"""core/motion.py: the minimum-jerk time law, the shortest duration the actuator limits allow, and a planned sequence
of point-to-point moves that starts at home, stops at every waypoint and passes the whole-trajectory check.

References by hand: the minimum-jerk law's derivatives by finite differences; the actuator's rated speed and
acceleration from the loaded Hexapod (config/hexapod.yaml is being retuned: nothing is hard-coded)."""
import numpy as np
import pytest

from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.core.motion import PEAK_ACCEL, PEAK_SPEED, minimum_jerk, plan_sequence, shortest_duration

RATE = 500.0


def test_minimum_jerk_law_rests_at_both_ends_and_peaks_as_stated():
    tau = np.linspace(0.0, 1.0, 20001)
    s = minimum_jerk(tau)
    assert s[0] == 0.0 and s[-1] == 1.0 and minimum_jerk(0.5) == pytest.approx(0.5)
    np.testing.assert_allclose(s + s[::-1], 1.0, atol=1e-15)                 # point-symmetric about (1/2, 1/2)
    assert minimum_jerk(-0.3) == 0.0 and minimum_jerk(1.7) == 1.0             # clipped outside [0, 1]
    d = tau[1] - tau[0]
    v, a = np.gradient(s, d), np.gradient(np.gradient(s, d), d)
    assert abs(v[0]) < 1e-6 and abs(v[-1]) < 1e-6 and abs(a[1]) < 1e-2 and abs(a[-2]) < 1e-2
    assert v.max() == pytest.approx(PEAK_SPEED, rel=1e-6) and tau[v.argmax()] == pytest.approx(0.5, abs=1e-4)
    assert a.max() == pytest.approx(PEAK_ACCEL, rel=1e-4)
    assert tau[a.argmax()] == pytest.approx(0.5 - np.sqrt(3) / 6, abs=1e-3)


def test_the_shortest_duration_meets_the_tighter_actuator_limit(hexapod):
    datum = Datum.of(hexapod)
    act = hexapod.actuator
    v_max = min(act.max_speed, act.max_motor_rpm * act.screw_lead / 60.0)
    for b in ([0.05, 0, 0, 0, 0, 0], [0, 0, 0.002, 0, 0, 0], [0, 0, 0, 0, 0, 0.1]):
        a, b = np.zeros(6), np.array(b, float)
        T = shortest_duration(hexapod, datum, a, b, margin=1.0)
        d = float(np.abs(np.diff(inverse_kinematics(datum, np.stack([a, b])), axis=0)).max())
        use = max(PEAK_SPEED * d / T / v_max, PEAK_ACCEL * d / T ** 2 / act.max_acceleration)
        assert use == pytest.approx(1.0, rel=1e-9), (b, T)                      # at the limit, not beyond
        assert shortest_duration(hexapod, datum, a, b) == pytest.approx(1.05 * T)


def test_a_planned_sequence_starts_at_home_stops_at_each_waypoint_and_passes(hexapod):
    W = np.array([[0.02, 0, 0, 0, 0, 0], [0.02, 0, 0, 0, 0, 0.03]])
    t, P, report = plan_sequence(hexapod, W, sample_rate=RATE)
    assert report.passed, [r.name for r in report.failed]
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / RATE) and P.shape == (t.size, 6)
    np.testing.assert_array_equal(P[0], 0.0)
    np.testing.assert_allclose(P[-1], W[-1], atol=1e-15)
    i = np.flatnonzero(P[:, 5] == 0.0)[-1]                                      # the last sample before the yaw
    np.testing.assert_allclose(P[i], W[0], atol=1e-15)                          # reached exactly, then at rest
    mean_step = np.abs(W[1] - W[0]).max() / ((t[-1] - t[i]) * RATE)
    assert np.abs(P[i + 1] - P[i]).max() < 0.01 * mean_step                    # it leaves at rest, too


def test_a_fixed_duration_too_short_is_reported_not_stretched(hexapod):
    t, _, report = plan_sequence(hexapod, [[0.05, 0, 0, 0, 0, 0]], duration=0.05, sample_rate=RATE)
    assert t[-1] == pytest.approx(0.05) and not report.passed
    assert {"speed", "acceleration"} <= {r.name for r in report.failed}


def test_already_there_holds_for_a_sample_and_a_bad_rate_is_refused(hexapod):
    t, P, report = plan_sequence(hexapod, [[0, 0, 0, 0, 0, 0]], sample_rate=RATE)
    np.testing.assert_allclose(t, [0.0, 1 / RATE])
    assert not P.any() and report.passed
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="sample_rate"):
            plan_sequence(hexapod, [[0.01, 0, 0, 0, 0, 0]], sample_rate=bad)
