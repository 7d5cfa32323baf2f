"""The controller's real time base (DMC-40x0 Command Reference TM: "TM1000 actually specifies a servo update rate of
976 us"; TIME: "off by 2.4 % of the actual time"): the fake emulates it, the client computes segment time from it.
Real TCP to the fake DMC-4080; no DDS."""
from __future__ import annotations

import time

import numpy as np
import pytest

from hexapod_ros.app.bridge.gate import ACTUATORS, Gate, Request
from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import ContourStreamer, CountScale, GalilClient, GalilError, resample
from hexapod_ros.hardware.galil_protection import Protection

HEX = load_hexapod()
T_TRUE = 1e-6 * 1000 * 1000 / 1024  # TM 1000: 976.5625 us
DIRS = np.array([1.0, -1.0, 0.5, -0.5, 0.8, -0.3])


@pytest.fixture
def fake():
    f = FakeGalil(HEX).start()
    yield f
    f.close()


def mg_time(c: GalilClient) -> tuple[float, float, float]:
    """(TIME, host monotonic time before and after the exchange)."""
    a = time.monotonic()
    v = float(c.command("MG TIME"))
    return v, a, time.monotonic()


def time_rate_bracket(c: GalilClient, wait: float) -> tuple[float, float, float]:
    """TIME samples counted over ``wait`` s and the range a servo rate could give for them: (count, least, most),
    from the exchanges' host times (their latency widens the range, never biases it). Retried while a loaded host
    makes the range too wide to tell 1024/s from 1000/s."""
    for _ in range(10):
        n0, a0, b0 = mg_time(c)
        time.sleep(wait)
        n1, a1, b1 = mg_time(c)
        lo, hi = a1 - b0, b1 - a0
        if (hi - lo) < 0.25 * 0.024 * wait:
            return n1 - n0, lo, hi
    pytest.skip("host too loaded: every exchange took too long to time the controller's clock")


def test_time_counts_true_servo_samples_and_tm_is_checked(fake):
    with GalilClient("127.0.0.1", fake.port, hexapod=HEX) as c:
        assert c.command("MG _TM") == "1000.0000"
        assert c.servo_period_s() == fake.servo_period_s == pytest.approx(T_TRUE, rel=1e-12)
        assert fake.servo_sample_time_ns(1024) - fake.servo_sample_time_ns(0) == 1_000_000_000  # exact
        n, lo, hi = time_rate_bracket(c, 0.6)
        assert 1024.0 * lo - 1 <= n <= 1024.0 * hi + 1, (n, lo, hi)  # 1000/s would be 2.4 % off
        assert not 1000.0 * lo - 1 <= n <= 1000.0 * hi + 1
        for bad in ("100", "187.4", "1000.5", "20031.25", "0", "-1000"):  # below 187.5 us, off the 31.25 us grid, ...
            with pytest.raises(GalilError) as e:
                c.command(f"TM {bad}")
            assert e.value.code == 6 and "Number out of range" in e.value.tc_text
        assert c.command("MG _TM") == "1000.0000"
        c.command("TM 500")  # accepted while running; the epoch is re-based, sample times stay continuous
        assert c.command("MG _TM") == "500.0000" and c.servo_period_s() == pytest.approx(T_TRUE / 2, rel=1e-12)
        k = fake.sample_count
        assert fake.servo_sample_time_ns(k + 2048) - fake.servo_sample_time_ns(k) == 1_000_000_000
        n, lo, hi = time_rate_bracket(c, 0.6)
        assert 2048.0 * lo - 1 <= n <= 2048.0 * hi + 1, (n, lo, hi)
        c.command("TM 1000")


def trajectory(scale: CountScale, duration: float, rate: float, ramp_s: float = 0.3, amplitude: float = 0.01):
    """Lengths at ``rate`` Hz, ``duration`` s: rest, a smooth rise over ``ramp_s``, a hold, the mirrored fall ending
    at rest exactly at ``duration``; and the planned times of the half-way crossings of the rise and the fall."""
    t = np.arange(int(round(duration * rate)) + 1) / rate
    up = np.clip((t - 0.1) / ramp_s, 0, 1)
    down = np.clip((duration - t) / ramp_s, 0, 1)
    s = 0.5 * (1 - np.cos(np.pi * np.minimum(up, down)))
    return scale.zero_lengths[None] + amplitude * s[:, None] * DIRS[None], 0.1 + ramp_s / 2, duration - ramp_s / 2


def crossing(first: int, x: np.ndarray, level: float, rising: bool, start: int = 0) -> float:
    """Servo sample (fractional, linear between samples) at which ``x`` first crosses ``level`` after row
    ``start``."""
    above = x >= level if rising else x <= level
    j = start + int(np.argmax(above[start:]))
    assert above[j] and j > 0
    return first + j - 1 + (level - x[j - 1]) / (x[j] - x[j - 1])


def test_a_trajectory_plays_in_real_time_on_the_controller_clock(fake):
    """A 2 s trajectory planned at 1 kHz, streamed through ContourStreamer at TM 1000: from the trigger edge (its
    servo sample) to the end of the motion, in true servo samples, equals the planned 2 s within one segment --
    measured on the fake's truth (half-way crossings of a rise and its mirrored fall, so that the servo's lag
    cancels) and on the fake's own segment count. A client assuming 1 ms per sample plays it 2.4 % fast (48 ms
    short on 2 s: the check fails)."""
    c = GalilClient("127.0.0.1", fake.port, hexapod=HEX).connect()
    c.servo_on()
    D = 2.0
    L, p_a, p_b = trajectory(c.scale, D, 1000.0)
    st = ContourStreamer(c)
    since = fake.sample_count
    rep = st.run(L, sample_rate=1000.0)
    assert rep.servo_period_s == pytest.approx(T_TRUE, rel=1e-12) and rep.dt == 1
    assert rep.segment_s == pytest.approx(2 * T_TRUE, rel=1e-12)
    assert rep.segments == 1024  # 2 s / 1.953125 ms
    (bit, edge), = [e for e in fake.output_edges if e[1] > since]
    assert bit == 1 and fake.first_segment_sample == edge  # the output rose on the sample the motion began
    played_s = (fake.segment_end_sample - edge) * fake.servo_period_s
    assert abs(played_s - D) <= rep.segment_s, played_s
    first, truth = fake.truth_log(since)
    x = (truth - c.scale.zero_lengths) @ DIRS / (DIRS @ DIRS)  # the motion's shape, 0 at rest, 0.01 m on the hold
    k_a = crossing(first, x, 0.005, rising=True)
    k_b = crossing(first, x, 0.005, rising=False, start=int(np.argmax(x)))
    lag_s = (k_a - edge) * T_TRUE - p_a  # the servo's lag (and the first segment's offset), cancels below
    motion_s = (k_b - edge) * T_TRUE - lag_s + (D - p_b)  # release to the end of the motion
    assert abs(lag_s) < 0.02  # the 40 Hz PID: within a few ms either way
    print(f"planned {D:.6f} s, played {motion_s:.6f} s (truth), {played_s:.6f} s (segments), lag {lag_s * 1e3:.3f} ms")
    assert abs(motion_s - D) <= rep.segment_s, (motion_s, lag_s)
    c.close()


def test_the_gate_resamples_onto_the_true_segment_grid():
    gate = Gate(HEX)
    assert gate.segment_s == pytest.approx(2 * T_TRUE, rel=1e-12)
    L, _, _ = trajectory(CountScale.of(HEX), 1.0, 1000.0)
    got = gate.check(Request("t", ACTUATORS, L.ravel(), 1000.0, 0, gate.digest), L[0])
    assert got.segment_s == gate.segment_s and got.segments.shape == (513, 6)  # ceil(1 s / 1.953125 ms) + 1
    np.testing.assert_array_equal(got.segments[-1], L[-1])
    k = np.arange(513)
    np.testing.assert_allclose(got.segments[:-1], resample(L, 1000.0, 2 * T_TRUE)[:-1])
    t = np.minimum(k * 2 * T_TRUE, 1.0)  # the grid point k is the trajectory at k * segment_s
    np.testing.assert_allclose(got.segments[:, 0], np.interp(t, np.arange(1001) / 1000.0, L[:, 0]), atol=1e-12)
    assert gate.set_timebase(500.0) == pytest.approx(2 * T_TRUE)  # "2 ms" at TM 500 is DT 2: 4 x 488.28125 us


def test_protection_counts_true_samples():
    cmds = Protection.of(HEX, heartbeat_timeout_s=1.0).setup_commands(CountScale.of(HEX), 1000.0)
    assert "hxto=1024" in cmds  # 1 s of TIME at TM 1000 (1000 would be 23 ms short)
    p = Protection.of(HEX)
    assert p.true_segment_s(1000.0) == pytest.approx(2 * T_TRUE, rel=1e-12)


def test_the_fake_node_publishes_truth_and_trigger_edges_on_the_servo_clock(ros_domain):
    """nodes/fake_galil.py in this process (its own rclpy context, DDS on localhost): /fake/actuator_truth indexed
    by servo sample (consecutive first_index, rate 1024 Hz, stamps = the samples' CLOCK_MONOTONIC times) and each
    rising edge of output 1 on /fake/trigger_line with the servo sample the fake recorded, never a host time."""
    import rclpy
    from hexapod_msgs.msg import SampleBlock, TriggerEdge
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from hexapod_ros.contract import SERVO_STREAM, TRIGGER_LINE_TOPIC, TRUTH_TOPIC
    from hexapod_ros.nodes.common import stream_qos
    from hexapod_ros.nodes.fake_galil import FakeGalilNode

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain.id)
    node = FakeGalilNode(context=ctx, parameter_overrides=[Parameter("realtime_priority", value=0),
                                                           Parameter("truth_period_s", value=0.02)])
    sub = rclpy.create_node("timebase_listener", context=ctx)
    blocks, edges = [], []
    sub.create_subscription(SampleBlock, TRUTH_TOPIC, blocks.append, stream_qos(1000))
    sub.create_subscription(TriggerEdge, TRIGGER_LINE_TOPIC, edges.append, stream_qos(100))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(sub)
    try:
        with GalilClient("127.0.0.1", node.fake.port, hexapod=HEX) as c:
            deadline = time.monotonic() + 10.0
            while not blocks and time.monotonic() < deadline:  # discovery
                ex.spin_once(timeout_sec=0.05)
            c.commands(["SB 3", "SB 1"])  # bit 3 is not the trigger output
            c.command("CB 1")
            c.command("OP 1")  # a second rising edge of bit 1, by OP
            while len(edges) < 2 and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
            for _ in range(10):
                ex.spin_once(timeout_sec=0.03)
        fake = node.fake
        ours = [k for bit, k in fake.output_edges if bit == 1]
        assert [e.sample_index for e in edges] == ours and len(ours) == 2
        for e in edges:
            assert e.stream == SERVO_STREAM and e.experiment_id == "" and e.fraction == 0.0
            assert e.header.stamp.sec * 1_000_000_000 + e.header.stamp.nanosec == fake.servo_sample_time_ns(
                e.sample_index)
        assert len(blocks) >= 3
        for a, b in zip(blocks, blocks[1:]):
            assert b.first_index == a.first_index + len(a.data) // 6  # every servo sample, no gap
        for b in blocks:
            assert b.sample_rate == 1024.0 and b.header.frame_id == "base"
            assert b.header.stamp.sec * 1_000_000_000 + b.header.stamp.nanosec == fake.servo_sample_time_ns(
                b.first_index)
    finally:
        ex.shutdown()
        sub.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
