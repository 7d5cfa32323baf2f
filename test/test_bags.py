"""hexapod_ros.io.bags: the contract's bags written with BagWriter and with rosbags' plain Writer, read back."""
import json

import numpy as np
import pytest

from hexapod_ros import contract as C
from hexapod_ros.io import bags as B
from hexapod_ros.io.bags.recording import _TOPIC_TYPES

T0 = 1_700_000_000 * B._NS
SP_RATE, WR_RATE = 1000.0, 500.0


def design(e, P=2, N=200, ramp=0.1, rate=SP_RATE):
    return {"experiment": e, "realization": 0, "sample_rate": rate, "period_samples": N, "periods": P,
            "ramp_in_s": ramp, "ramp_out_s": ramp, "excited_lines": [1, 2, 3], "dofs": ["x", "yaw"]}


def write_campaign(path, rng, *, n_exp=2, drop_wrench_block=None, designs=None, skip=(), abort=()):
    """2 experiments of 600 setpoint samples at 1 kHz, wrench at 500 Hz running continuously (odd blocks)."""
    truth = []
    sp_i = wr_i = 0
    t = T0
    with B.BagWriter(path) as w:
        if "setup" not in skip:
            w.write_setup("gravity: 9.80665\n", t)
        for e in range(n_exp):
            d = design(e) if designs is None else designs[e]
            eid = f"exp{e}"
            w.write_event(t + 10_000_000, eid, C.START, d if isinstance(d, (dict, str)) else json.dumps(d))
            trig = t + 50_000_000
            w.write_event(trig, eid, C.TRIGGER)
            n_sp = 600
            sp = rng.standard_normal((n_sp, 6))
            sp_i = w.write_blocks(C.SETPOINT_TOPIC, trig, SP_RATE, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS,
                                  C.SETPOINT_FRAME, sp, first_index0=sp_i, block_size=64)
            end = trig + round((n_sp - 1) * B._NS / SP_RATE) + 1_000_000
            # wrench from 40 ms before the trigger to 40 ms after the end, 37 samples a block
            w0 = trig - 40_000_000
            n_wr = int((end + 40_000_000 - w0) * WR_RATE / B._NS)
            wr = rng.standard_normal((n_wr, 6))
            if drop_wrench_block is None or "wrench" in skip:
                if "wrench" not in skip:
                    wr_i = w.write_blocks(C.WRENCH_TOPIC, w0, WR_RATE, C.WRENCH_CHANNELS, C.WRENCH_UNITS,
                                          C.WRENCH_FRAME, wr, first_index0=wr_i, block_size=37)
            else:
                for k, a in enumerate(range(0, n_wr, 37)):
                    if (e, k) != drop_wrench_block:
                        w.write_block(C.WRENCH_TOPIC, w0 + round(a * B._NS / WR_RATE), WR_RATE, C.WRENCH_CHANNELS,
                                      C.WRENCH_UNITS, C.WRENCH_FRAME, wr_i + a, wr[a:a + 37])
                wr_i += n_wr
            w.write_event(end, eid, C.ABORT if e in abort else C.END)
            truth.append({"sp": sp, "wr": wr, "w0": w0, "trig": trig, "end": end})
            t = end + 200_000_000
    return truth


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "campaign"
    truth = write_campaign(path, np.random.default_rng(1))
    return path, truth


def test_codec_matches_rosbags_on_random_messages():
    ts = B.typestore()
    T = ts.types
    rng = np.random.default_rng(0)
    for _ in range(200):
        c, n = int(rng.integers(1, 8)), int(rng.integers(0, 40))
        ch = tuple("c" * int(rng.integers(0, 7)) + str(j) for j in range(c))
        un = tuple("u" * int(rng.integers(0, 5)) for _ in range(c))
        fr = "f" * int(rng.integers(0, 9))
        rate, fi = float(rng.uniform(1, 5000)), int(rng.integers(0, 2**62))
        stamp = int(rng.integers(-2**60, 2**60))
        d = rng.standard_normal((n, c))
        sec, ns = divmod(stamp, B._NS)
        m = T[C.SAMPLE_BLOCK_TYPE](header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id=fr), sample_rate=rate,
            channels=list(ch), units=list(un), first_index=fi, data=d.ravel())
        ref = bytes(ts.serialize_cdr(m, C.SAMPLE_BLOCK_TYPE))
        assert B.encode_sample_block(stamp, fr, rate, ch, un, fi, d) == ref
        got = B.decode_sample_block(ref)
        back = ts.deserialize_cdr(ref, C.SAMPLE_BLOCK_TYPE)
        assert got["stamp_ns"] == back.header.stamp.sec * B._NS + back.header.stamp.nanosec == stamp
        assert got["frame_id"] == back.header.frame_id and got["sample_rate"] == back.sample_rate
        assert got["channels"] == tuple(back.channels) and got["units"] == tuple(back.units)
        assert got["first_index"] == back.first_index
        assert np.array_equal(got["data"].ravel(), back.data)
    with pytest.raises(B.BagError, match="malformed"):
        B.decode_sample_block(ref[:-3])


def check_campaign(rec, exps, truth):
    assert rec.setup_text == "gravity: 9.80665\n"
    assert not rec.warnings, rec.warnings
    sp, wr = rec.streams[C.SETPOINT_TOPIC], rec.streams[C.WRENCH_TOPIC]
    assert sp.channels == C.SETPOINT_CHANNELS and sp.units == C.SETPOINT_UNITS and sp.frame_id == "base"
    assert wr.channels == C.WRENCH_CHANNELS and wr.units == C.WRENCH_UNITS and wr.frame_id == "load_cell"
    assert sp.sample_rate == SP_RATE and wr.sample_rate == WR_RATE
    assert np.array_equal(sp.data, np.concatenate([x["sp"] for x in truth]))
    assert np.array_equal(wr.data, np.concatenate([x["wr"] for x in truth]))
    assert np.array_equal(sp.index, np.arange(sp.data.shape[0])) and sp.first_index[1] == 64
    assert sp.gaps == [] and wr.gaps == [] and len(sp.pauses) == 1
    assert [e[2] for e in rec.events] == [C.START, C.TRIGGER, C.END] * 2
    assert len(exps) == 2
    for e, (x, tr) in enumerate(zip(exps, truth)):
        assert x.experiment_id == f"exp{e}" and x.design == design(e)
        assert (x.trigger_ns, x.end_ns) == (tr["trig"], tr["end"])
        assert x.periods == 2 and x.period_samples == 200 and x.period_s == 0.2
        assert x.excitation_start_s == 0.1 and x.excitation_start_ns == tr["trig"] + 100_000_000
        assert np.array_equal(x.setpoint.data, tr["sp"])
        np.testing.assert_allclose(x.setpoint.t, np.arange(600) / SP_RATE, atol=1e-9)
        assert x.setpoint.index[0] == 600 * e
        # wrench: the samples due from TRIGGER to END, times from the block stamps
        i0 = 20                                                  # 40 ms before the trigger at 500 Hz
        m = x.wrench.data.shape[0]
        assert np.array_equal(x.wrench.data, tr["wr"][i0:i0 + m])
        np.testing.assert_allclose(x.wrench.t, (np.arange(i0, i0 + m) / WR_RATE) - 0.04, atol=1e-9)
        assert x.wrench.t[0] >= -1e-3 and x.wrench.t[-1] <= (tr["end"] - tr["trig"]) * 1e-9 + 1e-3
        assert m == 301                                          # 0 .. 600 ms at 500 Hz


def test_round_trip_directory_and_mcap(campaign):
    path, truth = campaign
    rec = B.read_bag(path)
    check_campaign(rec, B.segment_experiments(rec), truth)
    (mcap,) = path.glob("*.mcap")
    rec2 = B.read_bag(mcap)
    check_campaign(rec2, B.segment_experiments(rec2), truth)


def test_messages_are_in_log_time_order_and_mcap_ros2_decodes_them(campaign):
    from mcap.reader import make_reader
    from mcap_ros2.reader import read_ros2_messages

    path, truth = campaign
    (mcap,) = path.glob("*.mcap")
    with open(mcap, "rb") as f:          # file order (not sorted by the reader): log times never go back
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)
    topics = [m.channel.topic for m in read_ros2_messages(str(mcap))][:8]
    assert C.WRENCH_TOPIC in topics and C.SETPOINT_TOPIC in topics      # the streams are interleaved
    rec = B.read_bag(path)
    sp = rec.streams[C.SETPOINT_TOPIC]
    seen = 0
    for m in read_ros2_messages(str(mcap), topics=[C.SETPOINT_TOPIC, C.EVENT_TOPIC]):
        msg = m.ros_msg
        if m.channel.topic == C.EVENT_TOPIC:
            if msg.kind == C.START:
                assert json.loads(msg.design_json)["experiment"] in (0, 1)
            continue
        k = int(np.searchsorted(sp.first_index, msg.first_index))
        assert sp.first_index[k] == msg.first_index
        assert sp.block_stamps_ns[k] == msg.header.stamp.sec * B._NS + msg.header.stamp.nanosec
        assert tuple(msg.channels) == C.SETPOINT_CHANNELS and msg.header.frame_id == "base"
        a = msg.first_index
        assert np.array_equal(np.asarray(msg.data).reshape(-1, 6), sp.data[a:a + len(msg.data) // 6])
        seen += 1
    assert seen == sp.first_index.size


def test_gap_is_reported_not_filled(tmp_path):
    truth = write_campaign(tmp_path / "gap", np.random.default_rng(2), drop_wrench_block=(1, 3))
    rec = B.read_bag(tmp_path / "gap")
    wr = rec.streams[C.WRENCH_TOPIC]
    n0 = truth[0]["wr"].shape[0]
    assert wr.gaps == [(n0 + 3 * 37, 37)]
    assert wr.data.shape[0] == sum(x["wr"].shape[0] for x in truth) - 37
    assert not np.isin(np.arange(n0 + 111, n0 + 148), wr.index).any()
    assert any("gap of 37 samples" in w and str(n0 + 111) in w for w in rec.warnings)
    exps = B.segment_experiments(rec)
    assert exps[0].wrench.gaps == [] and exps[1].wrench.gaps == [(n0 + 111, 37)]
    gap_t = exps[1].wrench.gap_t[0]
    assert gap_t == pytest.approx(111 / WR_RATE - 0.04)
    assert exps[1].wrench.t.size == 301 - 37        # the samples around the gap keep their times
    assert np.all(np.diff(exps[1].wrench.t) > 0)


def test_missing_topic_and_missing_setup(tmp_path):
    write_campaign(tmp_path / "nowrench", np.random.default_rng(3), skip=("wrench",))
    with pytest.raises(B.BagError, match="missing contract topic.*/loadcell/wrench"):
        B.read_bag(tmp_path / "nowrench")
    write_campaign(tmp_path / "nosetup", np.random.default_rng(3), skip=("setup",))
    rec = B.read_bag(tmp_path / "nosetup")
    assert rec.setup_text is None and any("/hexapod/setup" in w for w in rec.warnings)


def test_bad_paths_and_truncated_file(tmp_path, campaign):
    with pytest.raises(B.BagError, match="no such bag"):
        B.read_bag(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(B.BagError, match="no metadata.yaml"):
        B.read_bag(tmp_path / "empty")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(B.BagError, match="not a bag"):
        B.read_bag(tmp_path / "x.txt")
    path, _ = campaign
    (mcap,) = path.glob("*.mcap")
    raw = mcap.read_bytes()
    bad = tmp_path / "trunc.mcap"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(B.BagError, match=r"trunc\.mcap: cannot open the bag"):
        B.read_bag(bad)
    # a bad magic, and a SampleBlock whose CDR is broken (a string length running past the message)
    bad2 = tmp_path / "magic.mcap"
    bad2.write_bytes(b"\x00" + raw[1:])
    with pytest.raises(B.BagError, match=r"magic\.mcap: cannot open the bag.*magic"):
        B.read_bag(bad2)
    roll = b"\x05\x00\x00\x00roll\x00"
    i = raw.index(roll, raw.index(roll) + 1)                 # in the second setpoint block
    bad3 = tmp_path / "cdr.mcap"
    bad3.write_bytes(raw[:i] + b"\xff\xff\xff\x00" + raw[i + 4:])
    rec = B.read_bag(bad3)   # the broken block is skipped by name (its samples a gap), not the whole bag
    assert any("cdr.mcap: /hexapod/setpoint: message 1 skipped (malformed" in w for w in rec.warnings)


def test_bad_design_json_and_aborted_experiment(tmp_path):
    d = design(1)
    del d["period_samples"]
    write_campaign(tmp_path / "bad", np.random.default_rng(4), designs=[design(0), d])
    rec = B.read_bag(tmp_path / "bad")
    with pytest.raises(B.BagError, match="'exp1'.*'period_samples'"):
        B.segment_experiments(rec)
    write_campaign(tmp_path / "nojson", np.random.default_rng(4), designs=["{not json", design(1)])
    with pytest.raises(B.BagError, match="'exp0'.*not valid JSON"):
        B.segment_experiments(B.read_bag(tmp_path / "nojson"))
    write_campaign(tmp_path / "abort", np.random.default_rng(4), abort=(0,))
    rec = B.read_bag(tmp_path / "abort")
    exps = B.segment_experiments(rec)
    assert [x.experiment_id for x in exps] == ["exp1"]
    assert any("'exp0' was aborted" in w for w in rec.warnings)


def block(w, topic, stamp, fi, data, channels=C.WRENCH_CHANNELS, units=C.WRENCH_UNITS, rate=WR_RATE):
    w.write_block(topic, stamp, rate, channels, units, C.WRENCH_FRAME, fi, data)


def minimal(path, blocks):
    with B.BagWriter(path) as w:
        w.write_event(T0, "e", C.START, design(0))
        w.write_block(C.SETPOINT_TOPIC, T0, SP_RATE, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, "base", 0,
                      np.zeros((10, 6)))
        for args in blocks:
            block(w, C.WRENCH_TOPIC, *args)


def test_stream_inconsistencies(tmp_path):
    z = np.zeros((10, 6))
    dt = 10 * B._NS // 500
    minimal(tmp_path / "units", [(T0, 0, z), (T0 + dt, 10, z, C.WRENCH_CHANNELS, ("N",) * 6)])
    rec = B.read_bag(tmp_path / "units")   # the changed block is skipped by name, the rest read
    assert rec.streams[C.WRENCH_TOPIC].n_samples == 10
    assert any("message 1 skipped (differs from the topic's first block: units" in w for w in rec.warnings)
    minimal(tmp_path / "rate", [(T0, 0, z), (T0 + dt, 10, z, C.WRENCH_CHANNELS, C.WRENCH_UNITS, 250.0)])
    rec = B.read_bag(tmp_path / "rate")
    assert any("skipped (differs from the topic's first block: sample_rate" in w for w in rec.warnings)
    minimal(tmp_path / "overlap", [(T0, 0, z), (T0 + dt // 2, 5, z + 1)])
    with pytest.raises(B.BagError, match="overlap"):
        B.read_bag(tmp_path / "overlap")
    minimal(tmp_path / "dup", [(T0, 0, z), (T0, 0, z), (T0 + dt, 10, z)])
    rec = B.read_bag(tmp_path / "dup")
    assert rec.streams[C.WRENCH_TOPIC].data.shape == (20, 6) and any("twice" in w for w in rec.warnings)
    minimal(tmp_path / "back", [(T0, 0, z), (T0 + dt // 3, 10, z)])
    rec = B.read_bag(tmp_path / "back")
    assert any("stamps disagree" in w and "first_index 10" in w for w in rec.warnings)
    drift = [(T0 + k * dt + k * 300_000, 10 * k, z) for k in range(20)]     # 0.3 ms a block: 5.7 ms in all
    minimal(tmp_path / "drift", drift)
    rec = B.read_bag(tmp_path / "drift")
    assert any("drifts" in w for w in rec.warnings)


def test_bag_of_rosbags_plain_writer(tmp_path):
    """A bag written without BagWriter: custom types from the .msg text, out-of-order writes, a short last block,
    odd log times, setpoint blocks of varying length."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    for name in ("SampleBlock", "ExperimentEvent"):
        ts.register(get_types_from_msg((B.msg_dir() / f"{name}.msg").read_text(), f"hexapod_msgs/msg/{name}"))
    T = ts.types

    def header(ns, frame=""):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // B._NS,
                                                                               nanosec=ns % B._NS), frame_id=frame)

    rng = np.random.default_rng(5)
    sp, wr = rng.standard_normal((1000, 6)), rng.standard_normal((503, 6))
    out = []
    trig = T0 + B._NS
    with Writer(tmp_path / "plain", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = {t: w.add_connection(t, ty, typestore=ts) for t, ty in _TOPIC_TYPES.items()}
        w.write(c[C.SETUP_TOPIC], T0, ts.serialize_cdr(T["std_msgs/msg/String"](data="a: 1"), C.STRING_TYPE))
        for k, ns in ((C.START, T0 + 1), (C.TRIGGER, trig), (C.END, trig + B._NS)):
            m = T[C.EVENT_TYPE](header=header(ns), experiment_id="only", kind=k,
                                design_json=json.dumps(design(0, P=4, N=200, ramp=0.1)) if k == C.START else "")
            w.write(c[C.EVENT_TOPIC], ns, ts.serialize_cdr(m, C.EVENT_TYPE))
        a = 0
        for n in [7, 100, 93] * 5:                                   # 1000 samples in blocks of varying size
            stamp = trig + a * 1_000_000
            out.append((c[C.SETPOINT_TOPIC], stamp, T[C.SAMPLE_BLOCK_TYPE](
                header=header(stamp, "base"), sample_rate=1000.0, channels=list(C.SETPOINT_CHANNELS),
                units=list(C.SETPOINT_UNITS), first_index=a, data=sp[a:a + n].ravel())))
            a += n
        for a in range(0, 503, 50):
            stamp = trig + a * 2_000_000
            out.append((c[C.WRENCH_TOPIC], stamp + 7, T[C.SAMPLE_BLOCK_TYPE](
                header=header(stamp, "load_cell"), sample_rate=500.0, channels=list(C.WRENCH_CHANNELS),
                units=list(C.WRENCH_UNITS), first_index=a, data=wr[a:a + 50].ravel())))
        rng.shuffle(out)
        for conn, t, m in out:
            w.write(conn, t, ts.serialize_cdr(m, C.SAMPLE_BLOCK_TYPE))
    rec = B.read_bag(tmp_path / "plain")
    assert rec.setup_text == "a: 1" and not rec.warnings, rec.warnings
    assert np.array_equal(rec.streams[C.SETPOINT_TOPIC].data, sp)
    assert np.array_equal(rec.streams[C.WRENCH_TOPIC].data, wr)
    (x,) = B.segment_experiments(rec)
    assert np.array_equal(x.setpoint.data, sp) and x.wrench.data.shape[0] == 501    # 0 .. 1 s at 500 Hz
    np.testing.assert_allclose(x.wrench.t, np.arange(501) / 500.0, atol=1e-9)
    assert not rec.warnings, rec.warnings
