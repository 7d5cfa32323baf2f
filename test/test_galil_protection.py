"""Client hardening and the controller-side protection, over TCP against the fake DMC-4080 (no DDS)."""
from __future__ import annotations

import importlib.util
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hexapod_ros.io.hexapod_file import load_hexapod
from hexapod_ros.hardware.fake_galil import FakeGalil
from hexapod_ros.hardware.galil import ContourStreamer, CountScale, GalilClient, GalilError, StreamAborted
from hexapod_ros.hardware.galil_protection import Protection

HEX = load_hexapod()
LIMIT = HEX.actuator.max_acceleration
_spec = importlib.util.spec_from_file_location("bench_host_death",
                                               Path(__file__).resolve().parents[1] / "bench" / "bench_host_death.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


@pytest.fixture
def fake():
    f = FakeGalil(HEX, homed=True).start()
    yield f
    f.close()


def connect(f, **kw) -> GalilClient:
    c = GalilClient("127.0.0.1", f.port, hexapod=HEX, **kw).connect()
    c.servo_on()
    return c


def test_shared_client_keeps_replies_paired(fake):
    """The bridge's stop at rest and its poller on one client: 300 stops, a concurrent poll, no mis-paired reply
    (without the lock this produced thousands of false 'limit switch active')."""
    c = connect(fake)
    errors, polls = [], [0]
    done = threading.Event()

    def poll():
        while not done.is_set():
            try:
                f, r = c.limit_switches()
                c.positions_counts()
                if f.any() or r.any():
                    errors.append("false limit switch")
                polls[0] += 1
            except Exception as exc:  # noqa: BLE001
                errors.append(repr(exc))

    th = threading.Thread(target=poll)
    th.start()
    try:
        for _ in range(300):
            c.stop()
    finally:
        done.set()
        th.join()
    assert not errors, errors[:3]
    assert polls[0] > 20


def test_unsolicited_high_bit_bytes_are_stripped(fake):
    c = connect(fake)
    assert fake.cw == 1  # the client asked for CW 1 at connect
    fake.unsolicited("thread 1 says 123")
    time.sleep(0.05)
    assert c.command("MG _TM").strip() == "1000.0000"
    assert list(c.positions_counts()) == [0] * 6
    assert c.unsolicited == ["thread 1 says 123"]


def test_tc_codes_are_the_manufacturers(fake):
    c = connect(fake)
    with pytest.raises(GalilError) as e:
        c.command("MG nosuchv")
    assert e.value.tc_text == "9 Variable error"
    with pytest.raises(GalilError) as e:
        c.command("XQ #NOWHERE,1")
    assert e.value.code == 10 and "undefined label" in e.value.tc_text


def test_homed_flag_lives_on_the_controller():
    f = FakeGalil(HEX, initial_lengths=CountScale.of(HEX).zero_lengths + 0.002).start()
    try:
        c = connect(f)
        assert not c.homed()  # a fresh controller
        c.home(speed=0.05, timeout=10)
        assert c.homed()
        c.reconnect()
        assert c.homed()
        assert GalilClient("127.0.0.1", f.port, hexapod=HEX).connect().homed()  # a restarted bridge knows
    finally:
        f.close()
    with FakeGalil(HEX, homed=True) as f2:
        assert connect(f2).homed()


def test_wrong_limit_switch_polarity_is_refused():
    with FakeGalil(HEX, cn=1) as f:
        c = connect(f)
        with pytest.raises(GalilError, match=r"CN 1 on the controller.*active-low \(CN -1\)"):
            c.install_protection(Protection.of(HEX))
        assert not f.program_running()


def test_install_sets_limits_and_starts_the_program(fake):
    c = connect(fake)
    p = Protection.of(HEX)
    info = c.install_protection(p)
    assert fake.program_running() and "#HXPROT" in fake.program_text
    assert fake.dc == [pytest.approx(p.decel * c.scale.counts_per_metre, abs=1)] * 6
    assert fake.fl[0] == int(np.floor(c.scale.to_counts(np.full(6, HEX.actuator.max_length)))[0])
    assert fake.bl[0] == int(np.ceil(c.scale.to_counts(np.full(6, HEX.actuator.min_length)))[0])
    assert fake.er == [5000] * 6 and fake.oe == [0] * 6
    assert info["heartbeat_timeout_s"] == p.heartbeat_timeout_s


def test_stop_mid_stream_decelerates_within_the_limit(fake):
    c = connect(fake)
    c.install_protection(Protection.of(HEX))
    other = GalilClient("127.0.0.1", fake.port, hexapod=HEX, protection=c.protection).connect()
    threading.Timer(0.5, other.stop).start()
    with pytest.raises(StreamAborted, match="stop"):
        ContourStreamer(c).run(bench.cruise_lengths(c.scale, cruise_s=0.8))
    time.sleep(0.3)
    e = [x for x in fake.stop_log if x["cause"] == "request"]
    assert e and e[0]["peak_decel"] <= LIMIT, [(x["cause"], x["t"]) for x in fake.stop_log]
    a = fake.lengths()
    time.sleep(0.1)
    assert np.abs(fake.lengths() - a).max() < 2e-5
    assert c.protection_fault() is None  # an operator stop does not latch a fault on the controller


def test_position_error_brakes_and_latches(fake):
    c = connect(fake)
    c.install_protection(Protection.of(HEX))
    other = GalilClient("127.0.0.1", fake.port, hexapod=HEX).connect()
    threading.Timer(0.4, other.command, args=("ER " + ",".join(["30"] * 6),)).start()
    with pytest.raises(StreamAborted, match="position error"):
        ContourStreamer(c).run(bench.cruise_lengths(c.scale, cruise_s=0.8))
    assert [x["cause"] for x in fake.stop_log][:1] == ["position_error"]
    assert max(x["peak_decel"] for x in fake.stop_log) <= LIMIT
    assert c.protection_fault() == "position error above ER"
    with pytest.raises(GalilError, match="latched"):
        ContourStreamer(c).run(bench.cruise_lengths(c.scale, cruise_s=0.1))
    time.sleep(0.3)
    c.rearm_protection()
    assert c.protection_fault() is None


@pytest.mark.parametrize("mode", ["kill", "stop"])
def test_host_death_stops_within_budget(mode):
    """SIGKILL (link closed) and SIGSTOP (silent host, socket open) of the streaming process at 0.157 m/s: the
    controller program stops the axes within queue + braking (<= 12 mm), never above the deceleration limit: the
    queue runs low (fault 4) before the heartbeat's timeout (fault 1), whichever comes first brakes."""
    r = bench.host_death_once(mode)
    assert (r["causes"][:1], r["fault"]) in ((["queue_low"], 4.0), (["heartbeat"], 1.0)), r
    assert r["overrun_mm"] <= 12.0
    assert r["stop_decel"] <= LIMIT
    assert r["underruns"] == 0


def test_stop_at_rest_rearms_every_time(fake):
    """The stop request is acknowledged by the program (hxreq back to 0, fault 2 written) before the client reads
    the fault: after every stop the program is armed and unlatched, so the next stream is not refused."""
    c = connect(fake)
    c.install_protection(Protection.of(HEX))
    for _ in range(40):
        assert c.stop() == "protection"
        assert fake.vars["hxflt"] == 0 and fake.vars["hxarm"] == 1, fake.vars
    L = bench.cruise_lengths(c.scale, speed=0.02, cruise_s=0.05)
    assert ContourStreamer(c).run(L).sent > 0


def test_a_stop_during_homing_leaves_the_controller_not_homed():
    """Homing clears the homed flag first and sets it only when every axis stopped on its switch edge (SC 9):
    an ST mid-homing leaves it cleared, so a restarted bridge does not trust the positions."""
    f = FakeGalil(HEX, initial_lengths=CountScale.of(HEX).zero_lengths + 0.02, homed=True).start()
    try:
        c = connect(f)
        stopper = GalilClient("127.0.0.1", f.port, hexapod=HEX).connect()
        threading.Timer(0.2, stopper.stop).start()
        with pytest.raises(GalilError, match=r"homing interrupted on A \(actuator 1\) \(stopped by ST\)"):
            c.home(speed=0.02, timeout=10)
        assert not c.homed()
        assert not GalilClient("127.0.0.1", f.port, hexapod=HEX).connect().homed()  # a restarted bridge
        c.home(speed=0.05, timeout=10)
        assert c.homed()
    finally:
        f.close()


def test_streamer_stop_event_is_never_cleared_by_run(fake):
    """ContourStreamer(stop_event=...): the owner's flag; a stop set before run() is not lost."""
    c = connect(fake)
    ev = threading.Event()
    s = ContourStreamer(c, stop_event=ev)
    ev.set()
    L = bench.cruise_lengths(c.scale, speed=0.02, cruise_s=0.05)
    with pytest.raises(StreamAborted, match="stop requested before the stream began"):
        s.run(L)
    assert ev.is_set() and fake.cd_received() == 0
    ev.clear()
    assert s.run(L).sent == len(L) - 1


def test_truth_log_costs_only_the_new_samples():
    """true_length_log / position_log(since=...) walk back from the newest entry: with a full log a call for the
    last 50 ms costs far less than copying the log, and returns the same samples as the full copy."""
    f = FakeGalil(HEX, log_seconds=30.0)
    f._epoch_ns = time.monotonic_ns() - 31_000_000_000  # a full 30 s log, simulated at once
    f._epoch_s = f._epoch_ns * 1e-9
    f._advance()
    f._running.set()
    t_all, L_all = f.true_length_log()
    assert len(t_all) == 30720  # 30 s of true 976.5625 us servo samples
    since = float(t_all[-51])
    t0 = time.perf_counter()
    for _ in range(20):
        t, L = f.true_length_log(since=since)
    per_call = (time.perf_counter() - t0) / 20
    assert (t > since).all()  # the log moves on with the clock: the old tail first, then what came since
    np.testing.assert_array_equal(t[:50], t_all[-50:])
    np.testing.assert_array_equal(L[:50], L_all[-50:])
    tp, cp = f.position_log(since=since)
    assert tp[0] == since and (np.diff(tp) > 0).all() and cp.shape == (len(tp), 6)
    t0 = time.perf_counter()
    f.true_length_log()
    full = time.perf_counter() - t0
    assert per_call < full / 20, (per_call, full)
    # by servo sample: the same rows, O(new samples), consecutive from the sample after since_sample
    first_all, T_all = f.truth_log()
    newest = first_all + len(T_all) - 1
    assert T_all.shape == (30720, 6)
    t0 = time.perf_counter()
    first, T = f.truth_log(since_sample=newest - 50)
    assert time.perf_counter() - t0 < full / 20
    assert first == newest - 49
    np.testing.assert_array_equal(T[:50], T_all[-50:])
    first_old, T_old = f.truth_log(since_sample=5)  # the log dropped samples 6..: the first index jumps, no re-base
    assert first_old > 6 and first_old + len(T_old) - 1 >= newest


class StallingFake(FakeGalil):
    """Its connection thread stalls (as a loaded host deschedules it) for 0.3 s while executing ``MG 0``."""

    def _line(self, line):
        if line == "MG 0":
            time.sleep(0.3)
        return super()._line(line)


def test_heartbeats_received_while_the_fake_is_stalled_are_not_missed():
    """A host that keeps its heartbeat up every 10 ms (0.1 s timeout) while the fake's connection thread is stalled
    for 0.3 s: the heartbeats wait in the socket, received by the kernel in time. The fake's servo loop must not run
    the heartbeat check past them (it did: the 50 ms deferral cap, then the coalesced chunk stamped with its newest
    arrival), so no 'heartbeat lost'. A release (SB and DT in one write) that waited in that pile still raises the
    output on the sample the motion begins."""
    import socket

    from hexapod_ros.hardware.galil_protection import V_FAULT
    f = StallingFake(HEX, homed=True).start()
    try:
        c = connect(f)
        c.install_protection(Protection.of(HEX, heartbeat_timeout_s=0.1))
        c.commands(["CM ABCDEF", "DT -1", "CD 10,0,0,0,0,0", "CD 0,0,0,0,0,0=0"])  # a pre-loaded contour
        c.commands(["hxlow=511", "hxhb=TIME", "hxcm=1"])  # the program watches the heartbeat, as while streaming
        with socket.create_connection(("127.0.0.1", f.port)) as s:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            for k in range(60):  # 0.6 s of heartbeats every 10 ms, the stall after 0.1 s; replies read at the end
                s.sendall({10: b"MG 0\r", 20: b"SB 2\rDT 1\r"}.get(k, b"hxhb=TIME\r"))
                time.sleep(0.01)
            c.command("hxcm=0")
        assert c._var(V_FAULT) == 0, f.stop_log
        assert [n for b, n in f.output_edges if b == 2] == [f.first_segment_sample]
    finally:
        f.close()
