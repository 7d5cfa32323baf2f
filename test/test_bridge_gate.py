"""The bridge's own check (hexapod_ros.app.bridge.gate), without ROS: every field, the limits digest, and the planner's
whole constraint set on the forward kinematics of the received lengths; fuzzed with hypothesis against the
independent truth of check_trajectory on the poses the lengths were made from."""
import math
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hexapod_ros.app.bridge.gate import ACTUATORS, Gate, Refused, Request
from hexapod_ros.core.kinematics import Datum, inverse_kinematics
from hexapod_ros.core.limits import check_trajectory
from hexapod_ros.core.limits.motions import _block
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import ContourStreamer, GalilClient

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def gate(hexapod, table):
    g = Gate(hexapod, clearance_table=table)
    g.warm_up()
    return g


def lengths_of(hexapod, poses):
    return inverse_kinematics(Datum.of(hexapod), poses)


def request(gate, L, rate=1000.0, **kw):
    fields = dict(trajectory_id="t", actuators=ACTUATORS, lengths=np.asarray(L, float).ravel(), sample_rate=rate,
                  due_ns=0, limits_digest=gate.digest)
    fields.update(kw)
    return Request(**fields)


def bump_poses(amplitude, duration, rate):
    """Home -> amplitude -> home, a minimum-jerk time law each way (at rest at both ends)."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    tau = 1.0 - np.abs(2.0 * t / duration - 1.0)
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    return t, s[:, None] * np.asarray(amplitude, float)[None]


def roll_past_ujoint_limit(hexapod, past_deg):
    """A roll (rad) at which the worst platform U-joint angle is ``past_deg`` beyond its limit (bisection)."""
    d = Datum.of(hexapod)

    def excess(roll):
        m = _block(d, np.array([[0, 0, 0, roll, 0, 0]]), None, None, forces=False)
        return float((np.abs(m["cd"][0]) - hexapod.cd_max_angle).max()) / DEG

    lo, hi = 0.0, 0.8
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if excess(mid) < past_deg else (lo, mid)
    return hi


def test_ujoint_violation_inside_the_stroke_is_refused_though_the_streamers_check_passes(hexapod, gate):
    """The issue's rogue trajectory: inside the stroke, slow, but 1.25 deg past a platform U-joint limit. The
    streamer's stroke/speed/acceleration check (all the old bridge ran) passes it; the gate refuses it."""
    roll = roll_past_ujoint_limit(hexapod, 1.25)
    t, P = bump_poses([0, 0, 0, roll, 0, 0], 6.0, 500.0)
    L = lengths_of(hexapod, P)
    assert (L >= hexapod.actuator.min_length).all() and (L <= hexapod.actuator.max_length).all()
    with FakeGalil(hexapod, homed=True) as fake:  # the old check, for the record: it lets this through
        c = GalilClient("127.0.0.1", fake.port, hexapod=hexapod).connect()
        try:
            ContourStreamer(c).plan(L, c.positions_counts())
        finally:
            c.close()
    with pytest.raises(Refused) as exc:
        gate.check(request(gate, L, 500.0), L[0])
    assert exc.value.kind == "ujoint_platform", exc.value
    assert "ujoint_platform" in str(exc.value) and "CD" in str(exc.value)


def test_a_plan_checked_against_other_limits_is_refused(hexapod, gate):
    L = lengths_of(hexapod, np.zeros((3, 6)))
    for digest in ("", "0" * 64, gate.digest[:-1] + "x"):
        with pytest.raises(Refused) as exc:
            gate.validate(request(gate, L, limits_digest=digest))
        assert exc.value.kind == "digest" and "limits_digest" in str(exc.value)


@pytest.mark.parametrize("change, words", [
    (dict(lengths=np.zeros(6 * 3 + 1)), "N x 6"),
    (dict(sample_rate=float("nan")), "finite"),
    (dict(sample_rate=float("inf")), "finite"),
    (dict(sample_rate=-1000.0), "> 0"),
    (dict(sample_rate=1e15), "maximum"),
    (dict(sample_rate=50.0), "below the minimum"),  # any rate at or above it is resampled onto the segments
    (dict(actuators=["a1", "a2"]), "actuators"),
    (dict(trajectory_id=""), "trajectory_id"),
    (dict(frame_id="map"), "frame_id"),
    (dict(velocities=[0.0] * 5), "velocities"),
    (dict(lengths=np.zeros(6)), "2 to"),
])
def test_malformed_fields_are_refused_with_one_line(gate, hexapod, change, words):
    L = lengths_of(hexapod, np.zeros((3, 6)))
    t0 = time.perf_counter()
    with pytest.raises(Refused) as exc:
        gate.check(request(gate, L, **change), L[0])
    assert time.perf_counter() - t0 < 0.5  # nothing huge was allocated or computed
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_a_message_too_long_for_its_rate_is_refused_before_conversion(hexapod):
    g = Gate(hexapod, max_duration_s=1.0)

    class Huge:  # a length that would take 87 TiB: only len() may be asked
        def __len__(self):
            return 6 * 10 ** 13

        def __iter__(self):
            raise AssertionError("converted")
    with pytest.raises(Refused, match="samples; expected 2 to 1001"):
        g.validate(Request("t", ACTUATORS, Huge(), 1000.0, 0, g.digest))


def test_non_finite_lengths_and_a_wrong_start_are_refused(hexapod, gate):
    L = lengths_of(hexapod, np.zeros((4, 6)))
    bad = L.copy()
    bad[2, 3] = np.nan
    with pytest.raises(Refused, match="sample 2, actuator a4 is not finite"):
        gate.check(request(gate, bad), L[0])
    with pytest.raises(Refused, match="start: sample 0 of actuator a1"):
        gate.check(request(gate, L), L[0] + np.array([1e-4, 0, 0, 0, 0, 0]))


def test_lengths_of_no_pose_are_refused(hexapod, gate):
    L = lengths_of(hexapod, np.zeros((4, 6)))
    L[1:3, 0] += 0.5  # one actuator half a metre longer than its five neighbours allow with the others fixed
    L[1:3, 1] -= 0.5
    with pytest.raises(Refused):
        gate.check(request(gate, L), L[0])


def test_the_whole_check_of_the_papers_202_s_trajectory_fits_in_the_start_delay(hexapod, gate):
    """202 s at 1 kHz (202,000 samples): forward kinematics of every sample, the consistency check and the whole
    constraint set, all at the full rate. Measured on the dev machine: ~1.5 s; the runner's start delay is 5 s."""
    rate = 1000.0
    t = np.arange(202_001) / rate
    w = np.clip(t / 1.0, 0, 1) * np.clip((t[-1] - t) / 1.0, 0, 1)
    w = w * w * (3 - 2 * w)
    P = np.zeros((t.size, 6))
    for k, (a, f) in enumerate(zip([0.01, 0.01, 0.01, 0.017, 0.017, 0.017], [0.4, 0.55, 0.7, 0.85, 1.0, 1.15])):
        P[:, k] = a * w * np.sin(2 * np.pi * f * t)
    L = lengths_of(hexapod, P)
    got = gate.check(request(gate, L, rate), L[0])
    assert got.segments.shape == (103_425, 6)  # 202 s on the true 1.953125 ms segments (TM 1000, DT 1)
    assert got.segment_s == 0.001953125
    print(f"check of 202 s at 1 kHz: {got.check_s:.2f} s")
    assert got.check_s < 4.0


# ------------------------------------------------------------------------------------------------------ fuzzing
@st.composite
def trajectories(draw):
    """A bump in a random direction and size at 500 or 1000 Hz, about half beyond some limit, sometimes corrupted."""
    rate = draw(st.sampled_from([500.0, 1000.0]))
    duration = draw(st.floats(0.05, 1.5))
    direction = np.array(draw(st.lists(st.floats(-1, 1), min_size=6, max_size=6)))
    if not np.abs(direction).max() > 1e-3:
        direction = np.array([1.0, 0, 0, 0, 0, 0])
    size = draw(st.floats(0.0, 1.0)) ** 2
    amp = direction / np.abs(direction).max() * size * np.array([0.3, 0.3, 0.25, 0.8, 0.8, 0.9])
    corrupt = draw(st.sampled_from(["none"] * 6 + ["nan", "jump", "extra", "offset"]))
    return rate, duration, amp, corrupt


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(trajectories())
def test_fuzz_no_unsafe_trajectory_passes_the_gate(hexapod, gate, table, case):
    rate, duration, amp, corrupt = case
    t, P = bump_poses(amp, duration, rate)
    if t.size < 3:
        return
    L = lengths_of(hexapod, P)
    report = check_trajectory(hexapod, t, P, clearance_table=table, advise=False)
    truth = report.passed
    borderline = min(r.margin / max(abs(r.limit), 1e-9) for r in report.results.values()) < 1e-6
    values = L.ravel().copy()
    if corrupt == "nan":
        values[values.size // 2] = np.nan
    elif corrupt == "jump":
        values[6 * (t.size // 2)] += 0.02  # one sample 20 mm off: continuity, speed, acceleration
    elif corrupt == "extra":
        values = np.append(values, 1.0)
    elif corrupt == "offset":
        values[:6] += 1e-4  # does not start where the actuators are
    safe = truth and corrupt == "none"
    try:
        got = gate.check(request(gate, values, rate), L[0])
    except Refused as exc:
        assert str(exc) and "\n" not in str(exc)
        assert not safe or borderline, f"a safe trajectory refused: {exc}"
        return
    assert safe, f"an unsafe trajectory passed (corrupt={corrupt}, amp={amp})"
    np.testing.assert_allclose(got.poses, P, atol=1e-9)
