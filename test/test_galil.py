"""The Galil client and contour streamer against the fake controller (TCP on 127.0.0.1)."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import (CONTOUR_BUFFER, ContourStreamer, CountScale, GalilClient, GalilError,
                                        GalilLimitError, StreamAborted, TrajectoryRejected)

HEX = load_hexapod()
DIRS = np.array([1.0, -1.0, 0.5, -0.5, 0.8, -0.3])


def ramp(scale: CountScale, seconds: float, segment_s: float, amplitude: float = 0.02) -> np.ndarray:
    """Lengths (N, 6) from the encoder zero out by ``amplitude * DIRS`` and back, at rest at both ends."""
    n = int(round(seconds / segment_s)) + 1
    s = 0.5 * (1 - np.cos(2 * np.pi * np.arange(n) / (n - 1)))
    return scale.zero_lengths[None, :] + amplitude * s[:, None] * DIRS[None, :]


def out_and_stay(scale: CountScale, seconds: float, segment_s: float, amplitude: float = 0.02) -> np.ndarray:
    n = int(round(seconds / segment_s)) + 1
    s = 0.5 * (1 - np.cos(np.pi * np.arange(n) / (n - 1)))
    return scale.zero_lengths[None, :] + amplitude * s[:, None] * DIRS[None, :]


@pytest.fixture
def fake():
    f = FakeGalil(HEX).start()
    yield f
    f.close()


def client_for(f: FakeGalil, timeout: float = 2.0) -> GalilClient:
    c = GalilClient("127.0.0.1", f.port, timeout=timeout, hexapod=HEX).connect()
    c.servo_on()
    return c


def test_connect_identifies_controller(fake):
    with GalilClient("127.0.0.1", fake.port, hexapod=HEX) as c:
        assert "DMC4080" in c.identity
        assert c.serial_number.startswith(str(fake.serial))
        assert c.contour_free() == CONTOUR_BUFFER
        assert c.sample_time_us() == 1000.0
        assert list(c.positions_counts()) == [0] * 6


def test_rejections_carry_tc1_text(fake):
    with GalilClient("127.0.0.1", fake.port, hexapod=HEX) as c:
        with pytest.raises(GalilError) as e:
            c.command("KQ ABC")
        assert e.value.tc_text == "1 Unrecognized command" and e.value.code == 1 and e.value.command == "KQ ABC"
        with pytest.raises(GalilError, match="Unrecognized"):
            c.command("sh")  # lower case is not a command
        fake.reject_next("SB", 6)
        with pytest.raises(GalilError) as e:
            c.set_output(1, True)
        assert e.value.tc_text == "6 Number out of range" and e.value.command == "SB 1"
        assert not fake.outputs.get(1)
        c.set_output(1, True)  # the rejection was for the next SB only, and the link is still in step
        assert fake.outputs[1]
        with pytest.raises(GalilError, match="8 Command not valid when not running"):
            c.contour_send(np.zeros((1, 6), int))


def test_rounding_carries_forward():
    c = GalilClient("127.0.0.1", 1, hexapod=HEX)  # not connected: plan() only
    st = ContourStreamer(c)
    L = ramp(c.scale, 0.5, 0.002, amplitude=0.0123457)
    L += 0.37e-6 * np.arange(len(L))[:, None] / len(L)  # sub-count drift that naive per-step rounding would lose
    inc = st.plan(L, np.zeros(6, np.int64), segment_s=0.002)
    cum = np.cumsum(inc, axis=0)
    assert np.array_equal(cum, np.rint(c.scale.to_counts(L[1:])).astype(np.int64))


@pytest.fixture(scope="module")
def streamed():
    """One 2.5 s stream planned at 500 Hz (resampled onto 1280 true 1.953125 ms segments: more than the buffer holds)
    with a 41.1 ms trigger-to-motion delay."""
    f = FakeGalil(HEX, motion_delay=0.0411).start()
    try:
        c = client_for(f)
        L = ramp(c.scale, 2.5, 0.002)
        st = ContourStreamer(c, dt_ms=2.0, trigger_output=1)
        rep = st.run(L, sample_rate=500.0)
        time.sleep(0.2)
        yield f, c, L, rep
        c.close()
    finally:
        f.close()


def test_stream_reaches_commanded_lengths(streamed):
    f, c, L, rep = streamed
    assert rep.sent == rep.segments == 1280 and rep.segment_s == 2 * 0.0009765625
    final = np.array(f.counts())
    assert np.abs(final - np.rint(c.scale.to_counts(L[-1]))).max() <= 3
    assert np.abs(f.lengths() - L[-1]).max() <= 3 / c.scale.counts_per_metre
    # the true motion followed the trajectory: at the peak (t = 1.25 s after the first segment) within a millimetre
    t, counts = f.position_log()
    k = np.searchsorted(t, f.first_segment_time + 1.25)
    assert np.abs(c.scale.to_metres(counts[k]) - L[len(L) // 2]).max() < 1e-3


def test_buffer_never_starves(streamed):
    f, c, L, rep = streamed
    assert rep.min_queued > 0 and rep.underruns == 0
    assert f.underruns == 0
    assert 0 < rep.min_free < CONTOUR_BUFFER  # never overflowed, and the buffer was really used
    assert rep.polls > 10


def test_trigger_raised_with_first_segment(streamed):
    f, c, L, rep = streamed
    raised = f.output_raised_at[1]
    sb = [t for t, cmd in f.received if cmd == "SB 1"]
    first_cd = min(t for t, cmd in f.received if cmd.startswith("CD"))
    assert len(sb) == 1 and sb[0] > first_cd  # after the pre-load
    assert f.first_segment_time - raised == pytest.approx(f.motion_delay, abs=2 * f.T)
    assert not f.outputs[1]  # cleared at the end of the run


def test_trigger_without_delay_is_the_first_segment(fake):
    c = client_for(fake)
    ContourStreamer(c, trigger_output=3).run(ramp(c.scale, 0.3, 0.002))
    assert 0.0 <= fake.first_segment_time - fake.output_raised_at[3] <= 2 * fake.T


def test_connection_drop_stops_within_one_segment(fake):
    c = client_for(fake)
    st = ContourStreamer(c, dt_ms=32.0)
    L = ramp(c.scale, 4.0, 0.032, amplitude=0.05)
    threading.Timer(0.6, fake.drop_connection).start()
    with pytest.raises(StreamAborted, match="closed the connection|lost") as e:
        st.run(L)
    assert "aborted after sending" in str(e.value)
    assert fake.drop_time is not None and fake.stop_times and fake.stop_times[0] >= fake.drop_time
    assert fake.stop_segments[0] - fake.drop_segments <= 1
    time.sleep(0.3)
    a = fake.lengths()
    time.sleep(0.2)
    assert np.abs(fake.lengths() - a).max() < 2e-5  # halted


def test_limit_switch_stops_and_names_actuator(fake):
    c = client_for(fake)
    st = ContourStreamer(c)
    threading.Timer(0.4, fake.trip_limit, args=("C",), kwargs={"forward": True}).start()
    with pytest.raises(StreamAborted, match=r"forward limit switch active on actuator C \(actuator 3\)") as e:
        st.run(ramp(c.scale, 2.0, 0.002))
    assert isinstance(e.value.__cause__, GalilLimitError) and e.value.__cause__.axis == 2
    assert any(cmd.startswith("ST") for _, cmd in fake.received)  # the stop that the limit's end of contour needs


@pytest.mark.parametrize("kind", ["stroke_high", "stroke_low", "speed", "acceleration", "start"])
def test_out_of_limits_refused_before_anything_is_sent(fake, kind):
    """Stroke is checked first, then the start offset, then speed, then acceleration: each case violates one."""
    c = client_for(fake)
    act = HEX.actuator
    T = 0.002
    L = out_and_stay(c.scale, 1.0, T, amplitude=0.0)
    k, i = 123, 4
    vmax_step = act.max_speed * T
    if kind == "stroke_high":
        L[k:, i] = act.max_length + 1e-5
    elif kind == "stroke_low":
        L[k:, i] = act.min_length - 1e-5
    elif kind == "speed":
        L[k:, i] += 1.01 * vmax_step  # one segment 1 % too fast
    elif kind == "acceleration":
        L[k:k + 10, i] += 0.9 * vmax_step * np.arange(1, 11)  # from rest to 0.9 vmax in one segment
        L[k + 10:, i] += 9 * vmax_step
        k -= 1  # the velocity jumps at the sample before
    else:
        L += 20e-6  # 20 counts away from where the actuators are
        k, i = 0, 0
    n_before = len(fake.received)
    with pytest.raises(TrajectoryRejected) as e:
        ContourStreamer(c).run(L)
    assert (e.value.sample, e.value.axis) == (k, i)
    assert e.value.kind == kind.split("_")[0]
    assert f"sample {k}" in str(e.value) and f"actuator {'ABCDEF'[i]} (actuator {i + 1})" in str(e.value)
    assert fake.cd_received() == 0
    assert not any(cmd.startswith(("CM", "CD", "DT", "SB")) for _, cmd in fake.received[n_before:])


def test_stop_from_another_thread_halts_motion(fake):
    c = client_for(fake)
    st = ContourStreamer(c)
    threading.Timer(0.5, st.stop).start()
    t0 = time.monotonic()
    with pytest.raises(StreamAborted, match="stop"):
        st.run(ramp(c.scale, 3.0, 0.002, amplitude=0.05))
    assert time.monotonic() - t0 < 1.0
    assert fake.stop_times and fake.contour_free() == CONTOUR_BUFFER and not fake.cm_axes
    time.sleep(0.3)
    a = fake.lengths()
    time.sleep(0.2)
    assert np.abs(fake.lengths() - a).max() < 2e-5
    assert np.abs(a - c.scale.zero_lengths).max() > 1e-3  # it stopped mid-way, not at the end


def test_frozen_controller_is_reported(fake):
    c = client_for(fake, timeout=0.3)
    st = ContourStreamer(c, emergency_timeout=0.3)
    threading.Timer(0.3, fake.freeze).start()
    with pytest.raises(StreamAborted, match="no reply .*NOT confirmed stopped"):
        st.run(ramp(c.scale, 2.0, 0.002))


def test_home_defines_zero_at_the_home_switch():
    f = FakeGalil(HEX, initial_lengths=home_offsets()).start()
    try:
        c = client_for(f)
        assert np.abs(c.positions_counts()).max() == 0  # encoders read zero at power-up
        c.home(speed=0.05, timeout=10)
        assert np.abs(c.positions_counts()).max() <= 2
        assert np.abs(f.lengths() - c.scale.zero_lengths).max() < 1e-4
    finally:
        f.close()


def home_offsets() -> np.ndarray:
    return CountScale.of(HEX).zero_lengths + np.array([0.004, -0.003, 0.002, -0.004, 0.001, -0.002])
