"""A hostile user of Part G (issue 12): bags cut or damaged in every way, malformed SampleBlocks, saturation flags
that do not line up, bad node parameters. Each test failed before its fix (see the review's report).

ROS-free except the last two: node parameters run the real node processes (``python -m hexapod_ros.nodes.X
--ros-args -p ...``, on the module's own domain, localhost) and the recorder test publishes on real DDS (the same).
"""
from __future__ import annotations

import json
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from hexapod_ros import contract as C
from hexapod_ros.app.campaign import simulate_campaign
from hexapod_ros.io.config import ConfigError, config_dir, read_text
from hexapod_ros.core.multisine import MultisineSpec, design_multisine
from hexapod_ros.core.twin import TwinModel
from hexapod_ros.app.identification import read_experiments
from hexapod_ros.io import bags
from hexapod_ros.io.setup import load_setup

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------- a recorded campaign
@pytest.fixture(scope="module")
def src(tmp_path_factory):
    """A dry SISO campaign of 4 periods at 200 Hz (wrench at 200 Hz), read back: (Recording, its one experiment)."""
    dry = load_setup(config_dir() / "setup_dry_cylinder.yaml")
    spec = MultisineSpec(dofs=("x",), f_min=0.4, f_max=2.3, resolution=0.2, sample_rate=200.0, periods=4,
                         realizations=1, ramp_s=1.0, spectrum="flat_acceleration", peak={"x": 0.005}, seed=3)
    path = tmp_path_factory.mktemp("hostile") / "src"
    simulate_campaign(design_multisine(spec, optimise=False), dry.text, TwinModel.from_setup(dry, noise_std=np.array([0.05, 0.05, 0.05, 0.005, 0.005, 0.005])),
                      path, seed=3)
    rec = bags.read_bag(path)
    [exp] = bags.segment_experiments(rec)
    return rec, exp


def rewrite(rec, out: Path, wrench=None, saturation=None, sat_rate=None, sat_shift=0, sat_channels=("saturated",),
            sat_keep=None) -> Path:
    """``rec`` rewritten to ``out``: ``wrench(b, args, raw) -> raw | None`` may replace the raw CDR of wrench block
    ``b`` (``args`` = encode_sample_block's); ``saturation`` (n, 1) flags are written on /loadcell/saturation with
    the wrench's blocks (``sat_rate``, ``sat_shift`` of first_index, ``sat_channels``, ``sat_keep(b)``)."""
    wr, sp = rec.streams[C.WRENCH_TOPIC], rec.streams[C.SETPOINT_TOPIC]
    with bags.BagWriter(out) as w:
        w.write_setup(rec.setup_text, int(rec.events[0][0]) - 1)
        for stamp, eid, kind, dj in rec.events:
            w.write_event(stamp, eid, kind, dj)
        jobs = [(sp, C.SETPOINT_TOPIC, sp.data, None), (wr, C.WRENCH_TOPIC, wr.data, wrench)]
        if saturation is not None:
            jobs.append((wr, C.SATURATION_TOPIC, saturation, None))
        for s, topic, data, mutate in jobs:
            starts = np.concatenate([[0], np.cumsum(s.block_lengths)])
            sat = topic == C.SATURATION_TOPIC
            conn = w._connection(topic, C.SAMPLE_BLOCK_TYPE)  # noqa: SLF001 - raw bytes, as a recorder writes
            for b in range(len(s.first_index)):
                if sat and sat_keep is not None and not sat_keep(b):
                    continue
                args = [int(s.block_stamps_ns[b]), s.frame_id, (sat_rate or s.sample_rate) if sat else s.sample_rate,
                        sat_channels if sat else s.channels, ("1",) * len(sat_channels) if sat else s.units,
                        int(s.first_index[b]) + (sat_shift if sat else 0), data[starts[b]:starts[b + 1]]]
                raw = bags.encode_sample_block(*args)
                if mutate is not None:
                    raw = mutate(b, args, raw)
                if raw is not None:
                    w._put(conn, int(s.block_stamps_ns[b]), raw)  # noqa: SLF001
    return out


def _block_in_period(rec, exp, period: int) -> int:
    """The wrench block holding the middle of excitation period ``period``."""
    wr = rec.streams[C.WRENCH_TOPIC]
    t = exp.excitation_start_ns + int((period + 0.5) * exp.period_s * 1e9)
    return int(np.searchsorted(wr.block_stamps_ns, t)) - 1


def _sysid(capsys, *argv):
    from hexapod_ros.cli.sysid import main
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err and "RuntimeWarning" not in err, err
    return code, out, err


# ------------------------------------------------------------------------------------------- cut and damaged bags
def test_a_bag_cut_inside_its_end_magic_still_reads_whole(src, tmp_path):
    """Cut 1 to 8 bytes short (inside the footer's end magic): rosbags refuses it, the scan has every chunk; before,
    the reader gave up ("File end magic is invalid") with all the data there."""
    rec, _ = src
    whole = rewrite(rec, tmp_path / "whole")
    (mcap,) = whole.glob("*.mcap")
    raw = mcap.read_bytes()
    n = rec.streams[C.WRENCH_TOPIC].n_samples
    for cut in (1, 8):
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        shutil.copy(whole / "metadata.yaml", d / "metadata.yaml")
        (d / mcap.name).write_bytes(raw[:-cut])
        got = bags.read_bag(d)
        assert got.streams[C.WRENCH_TOPIC].n_samples == n
        assert any("no footer or summary" in w and "end magic" in w for w in got.warnings), got.warnings


def test_a_cut_bag_reads_to_its_last_chunk_or_fails_in_one_line_at_any_offset(tmp_path):
    """Random cut offsets of a recorder-like bag (a chunk every 5 blocks): every sample up to the last complete chunk,
    or one BagError line; never another exception."""
    w = bags.BagWriter(tmp_path / "b")
    w.open()
    w.write_setup("gravity: 9.80665\n", 0)
    w.flush()
    synced = {}
    for k in range(20):
        w.write_block(C.WRENCH_TOPIC, 10**9 + k * 50_000_000, 2000.0, C.WRENCH_CHANNELS, C.WRENCH_UNITS,
                      C.WRENCH_FRAME, k * 100, np.full((100, 6), float(k)))
        w.flush()
        if (k + 1) % 5 == 0:
            w.sync()
            synced[k + 1] = w.synced_bytes
    w.close()
    raw = w.mcap_path.read_bytes()
    rng = random.Random(12)
    for off in sorted(rng.randrange(len(raw)) for _ in range(6)):
        d = tmp_path / f"c{off}"
        d.mkdir()
        shutil.copy(tmp_path / "b" / "metadata.yaml", d / "metadata.yaml")
        (d / "b.mcap").write_bytes(raw[:off])
        want = 100 * max([k for k, b in synced.items() if b <= off] + [0])
        try:
            got = bags.read_bag(d, require=())
        except bags.BagError as exc:
            assert want == 0 and "\n" not in str(exc), (off, exc)
            continue
        s = got.streams.get(C.WRENCH_TOPIC)
        assert (s.n_samples if s else 0) >= want, off


@pytest.mark.parametrize("meta", [b"\x00\xff garbage", b"a: [1, 2\n", b"", b"rosbag2_bagfile_information: 5\n"])
def test_a_garbage_metadata_yaml_reads_the_mcap_and_says_so_in_one_line(src, tmp_path, meta):
    """Before: the bag was refused for its metadata.yaml (a UnicodeDecodeError naming no file, a YAML error over
    several lines) although its MCAP was whole; now it is read like a bag without metadata.yaml, with a one-line
    warning naming metadata.yaml."""
    rec, _ = src
    out = rewrite(rec, tmp_path / "b")
    (out / "metadata.yaml").write_bytes(meta)
    got = bags.read_bag(out)
    assert got.streams[C.WRENCH_TOPIC].n_samples == rec.streams[C.WRENCH_TOPIC].n_samples
    [w] = [w for w in got.warnings if "metadata.yaml" in w]
    assert "unreadable" in w and "\n" not in w


# ------------------------------------------------------------------------------------------- malformed SampleBlocks
def _extra_value(b, a, raw):
    return bags.encode_sample_block(*a[:6], np.append(a[6].ravel(), 1.0))            # 6N + 1 values


def _garbage(b, a, raw):
    return b"\x00\x01\x00\x00" + b"\xff" * 50


def _other_rate(b, a, raw):
    return bags.encode_sample_block(a[0], a[1], a[2] * 0.999, *a[3:])


@pytest.mark.parametrize("mutate, needle", [(_extra_value, "not a whole number of rows"), (_garbage, "malformed"),
                                            (_other_rate, "sample_rate")])
def test_one_malformed_wrench_block_is_skipped_by_name_not_the_whole_bag(src, tmp_path, capsys, mutate, needle):
    """Before: one bad block (as the recorder records whatever arrives) made the whole bag unreadable. Now it is
    skipped with a warning naming the topic and the message, its samples are a gap, its period is left out."""
    rec, exp = src
    k = _block_in_period(rec, exp, 1)
    out = rewrite(rec, tmp_path / "b", wrench=lambda b, a, raw: mutate(b, a, raw) if b == k else raw)
    code, _, err = _sysid(capsys, "identify", out, "--out", tmp_path / "id", "--quiet", "--no-plots")
    assert code == 0, err
    assert f"/loadcell/wrench: message {k} skipped" in err and needle in err
    doc = json.loads((tmp_path / "id" / "identification.json").read_text())
    assert {"experiment": "exp00", "periods": [1], "reason": "lost samples"} in doc["excluded_periods"]


def test_nan_and_inf_wrench_samples_are_lost_samples_not_a_json_error(src, tmp_path, capsys):
    """Before: "Out of range float values are not JSON compliant: nan" and RuntimeWarnings. Now: the reader names the
    samples, the identification leaves their periods out."""
    rec, exp = src
    k1, k2 = _block_in_period(rec, exp, 1), _block_in_period(rec, exp, 2)

    def bad(b, a, raw):
        if b not in (k1, k2):
            return raw
        d = a[6].copy()
        d[3, 2] = np.nan if b == k1 else -np.inf
        return bags.encode_sample_block(*a[:6], d)
    out = rewrite(rec, tmp_path / "b", wrench=bad)
    code, _, err = _sysid(capsys, "identify", out, "--out", tmp_path / "id", "--quiet", "--no-plots")
    assert code == 2, err        # periods 1 and 2 out: only period 0 and 3, not two in a row
    assert "2 samples hold NaN or infinite values" not in err  # a refused run prints the error only
    assert err.count("\n") == 1 and "periods [1, 2] with lost samples" in err, err
    experiments, _, warnings = read_experiments(out)
    assert any("2 samples hold NaN or infinite values" in w for w in warnings)
    assert experiments[0].w_missing.sum() == 2


def test_a_first_index_jump_is_named_not_a_memory_error(src, tmp_path, capsys):
    """A counter jumping by 10^12 mid-experiment: before, "not enough memory" (a 10^12-row array); now one line
    naming the experiment, the topic and the index."""
    rec, exp = src
    k = _block_in_period(rec, exp, 2)

    def jump(b, a, raw):
        return raw if b < k else bags.encode_sample_block(*a[:5], a[5] + 10**12, a[6])
    out = rewrite(rec, tmp_path / "b", wrench=jump)
    code, _, err = _sysid(capsys, "identify", out, "--out", tmp_path / "id", "--quiet", "--no-plots")
    assert code == 2 and err.count("\n") == 1, err
    assert "exp00" in err and "/loadcell/wrench: first_index jumps by" in err


# ------------------------------------------------------------------------------------------- saturation
def _flags(rec, value=0.0):
    return np.full((rec.streams[C.WRENCH_TOPIC].n_samples, 1), value)


def test_saturation_on_every_period_says_saturated(src, tmp_path, capsys):
    """Flags all set, or one flag in every period: before, "only 0 whole period(s) without lost samples" (no word of
    saturation); now the error names the saturated periods and the topic."""
    rec, exp = src
    every = _flags(rec)
    wr = rec.streams[C.WRENCH_TOPIC]
    for p in range(4):
        every[np.searchsorted(wr.sample_stamps_ns(), exp.excitation_start_ns + int((p + 0.5) * exp.period_s * 1e9))] = 1
    for name, flags, n in (("all", _flags(rec, 1.0), None), ("every", every, 4)):
        out = rewrite(rec, tmp_path / name, saturation=flags)
        code, _, err = _sysid(capsys, "identify", out, "--out", tmp_path / f"id_{name}", "--quiet", "--no-plots")
        assert code == 2 and err.count("\n") == 1, err
        assert "periods [0, 1, 2, 3] saturated" in err and "/loadcell/saturation" in err, err
        if n:
            assert f"({n} samples flagged" in err


@pytest.mark.parametrize("kw, needle", [
    (dict(sat_shift=10**6), "without a valid saturation flag"),          # blocks that do not line up
    (dict(sat_keep=lambda b: b % 2 == 0), "without a valid saturation flag"),   # half the flag blocks lost
    (dict(value=np.nan), "without a valid saturation flag"),
    (dict(sat_rate=100.0), "runs at 100 Hz, the wrench at 200 Hz"),
    (dict(sat_channels=("sat",)), "has channels ['sat'], expected ['saturated']"),
])
def test_saturation_flags_that_do_not_line_up_are_not_taken_as_clean(src, tmp_path, capsys, kw, needle):
    """Before: a saturation stream misaligned by first_index, with lost blocks, NaN flags, another rate or another
    channel name was silently read as "nothing saturated". Now unknown flags leave their periods out (here all: one
    line naming why) and a stream that cannot be aligned is refused naming the topic."""
    rec, _ = src
    value = kw.pop("value", 0.0)
    channels = kw.get("sat_channels", ("saturated",))
    out = rewrite(rec, tmp_path / "b", saturation=np.repeat(_flags(rec, value), len(channels), axis=1), **kw)
    code, _, err = _sysid(capsys, "identify", out, "--out", tmp_path / "id", "--quiet", "--no-plots")
    assert code == 2 and err.count("\n") == 1, err
    assert needle in err, err


def test_unknown_saturation_in_one_period_is_left_out_and_said(src, tmp_path, capsys):
    rec, exp = src
    k = _block_in_period(rec, exp, 1)
    out = rewrite(rec, tmp_path / "b", saturation=_flags(rec), sat_keep=lambda b: b != k)
    code, _, err = _sysid(capsys, "identify", out, "--out", tmp_path / "id", "--quiet", "--no-plots")
    assert code == 0, err
    assert "without a valid /loadcell/saturation flag" in err
    doc = json.loads((tmp_path / "id" / "identification.json").read_text())
    assert [e["periods"] for e in doc["excluded_periods"] if e["reason"] == "saturation unknown"] == [[1]]


# ------------------------------------------------------------------------------------------- files
def test_a_device_is_refused_by_name_not_read_forever(tmp_path, monkeypatch):
    """Before: read_text('/dev/urandom') (a set-up or loadcell config given as a device) read until the memory ran
    out; /dev/null read as an empty file."""
    for dev in ("/dev/null", "/dev/urandom"):
        with pytest.raises(ConfigError, match="not a regular file"):
            read_text(dev)
    import hexapod_ros.io.config as config
    big = tmp_path / "big.yaml"
    big.write_text("a: 1\n" * 100)
    monkeypatch.setattr(config, "MAX_TEXT_BYTES", 100)
    with pytest.raises(ConfigError, match="MiB, more than"):
        read_text(big)


# ------------------------------------------------------------------------------------------- node parameters
NODE_CASES = [
    ("recorder", ["chunk_period_s:=nan"], "parameter 'chunk_period_s'"),
    ("recorder", ["diagnostics_period_s:=inf"], "parameter 'diagnostics_period_s'"),      # was a traceback
    ("planner", ["sample_rate:=1e15"], "parameter 'sample_rate'"),
    ("sysid", ["bag:=/nonexistent/bag"], "/nonexistent/bag: no such bag"),               # ran on, rc 0
    ("replay", ["rate:=nan"], "parameter 'rate'"),                                         # played at full speed
]


def test_bad_node_parameters_exit_2_with_one_line(tmp_path, ros_domain):
    """The nodes as processes, all at once: exit 2, a line naming the parameter, no traceback (before: the
    recorder took a NaN chunk period and died of an OverflowError on an infinite diagnostics period (the DAQ,
    which took a block of 10^8 samples, is checked the same way), the planner a 10^15 Hz rate, the sysid node ran on without its bag, the replay
    played a NaN rate as fast as possible)."""
    env = ros_domain.env()
    procs = []
    for k, (node, params, needle) in enumerate(NODE_CASES):
        args = [sys.executable, "-m", f"hexapod_ros.nodes.{node}", "--ros-args"]
        extra = {"recorder": [f"bag:={tmp_path / f'rec{k}'}"], "replay": [f"bag:={tmp_path}"]}.get(node, [])
        for p in extra + params:
            args += ["-p", p]
        procs.append((node, needle, subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                                     stderr=subprocess.STDOUT, text=True)))
    try:
        for node, needle, proc in procs:
            try:
                out, _ = proc.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                pytest.fail(f"{node} accepted a bad parameter and ran")
            assert proc.returncode == 2, (node, out)
            assert "Traceback" not in out and needle in out, (node, out)
    finally:
        for _, _, proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)


# ------------------------------------------------------------------------------------------- the recorder
def test_recorder_reports_a_wrong_typed_contract_topic_and_malformed_blocks(tmp_path, ros_domain):
    """/hexapod/setpoint published as std_msgs/String and a /loadcell/wrench block of 6N+1 values: before, the
    first was only logged (diagnostics OK, the runner went on recording a bag without setpoints) and the second was
    not counted. Now /diagnostics says ERROR with refused:/hexapod/setpoint and malformed:/loadcell/wrench = 1; the
    bag is read with the bad block skipped by name."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from hexapod_msgs.msg import SampleBlock
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    from hexapod_ros.nodes.common import make_sample_block, stamp_at, stream_qos
    bag = tmp_path / "bag"
    env = ros_domain.env()
    proc = subprocess.Popen([sys.executable, "-m", "hexapod_ros.nodes.recorder", "--ros-args", "-p", f"bag:={bag}",
                             "-p", "discovery_period_s:=0.05", "-p", "diagnostics_period_s:=0.2"],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=ros_domain.id)
    node = rclpy.create_node("hostile_publisher", context=ctx)
    diags = []
    node.create_subscription(DiagnosticArray, "/diagnostics",
                             lambda m: diags.extend(s for s in m.status if s.name == "recorder"), 50)
    wrong = node.create_publisher(String, C.SETPOINT_TOPIC, stream_qos(1000))
    pub = node.create_publisher(SampleBlock, C.WRENCH_TOPIC, stream_qos(1000))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    try:
        deadline = time.monotonic() + 15
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() == 1, "the recorder did not subscribe"
        for k in range(3):
            m = make_sample_block(stamp_at(10**9, k * 0.05), C.WRENCH_FRAME, 2000.0, C.WRENCH_CHANNELS,
                                  C.WRENCH_UNITS, k * 100, np.zeros((100, 6)))
            if k == 1:
                m.data = list(m.data) + [1.0]
            pub.publish(m)
        wrong.publish(String(data="not a setpoint"))

        def seen():   # the ERROR statuses (level is a one-byte bytes in rclpy)
            return [s for s in list(diags) if (s.level if isinstance(s.level, int) else s.level[0]) == 2]
        while time.monotonic() < deadline and not any(
                {v.key: v.value for v in s.values}.get(f"malformed:{C.WRENCH_TOPIC}") == "1" for s in seen()):
            time.sleep(0.05)
        assert seen(), [(d.level, d.message, [(v.key, v.value) for v in d.values]) for d in diags[-2:]]
        last = seen()[-1]
        values = {v.key: v.value for v in last.values}
        assert f"refused:{C.SETPOINT_TOPIC}" in values and "std_msgs/msg/String" in last.message, last
        assert values[f"malformed:{C.WRENCH_TOPIC}"] == "1"
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=20)
        ex.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    got = bags.read_bag(bag, require=())
    assert got.streams[C.WRENCH_TOPIC].n_samples == 200
    assert any("message 1 skipped" in w for w in got.warnings), got.warnings


# ------------------------------------------------------------------------------------------- a full disk
def test_a_full_disk_under_out_names_it_and_leaves_nothing_half_written(src, tmp_path):
    """identify with a 64 kB file-size limit (RLIMIT_FSIZE: the write fails with EFBIG, as a full disk fails with
    ENOSPC; the same path): before, "[Errno 27] File too large" naming no file, and a half-written DIR left behind;
    now one line naming DIR, exit 2, DIR removed."""
    import resource
    rec, _ = src
    bag = rewrite(rec, tmp_path / "bag")
    out = tmp_path / "id"

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (64 << 10, 64 << 10))
    proc = subprocess.run([sys.executable, "-m", "hexapod_ros.cli.sysid", "identify", str(bag), "--out", str(out),
                           "--quiet"], cwd=ROOT, capture_output=True, text=True, preexec_fn=limit, timeout=120)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "warning" not in ln]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"{out}: File too large (writing the output); {out} removed" in lines[0], lines
    assert not out.exists()


def test_design_weights_that_are_not_a_list_are_named(src, tmp_path):
    """A hand-edited design.json with ``spec.weights: 1e30`` (or NaN): before, an internal TypeError ("object of
    type 'int' has no len()"); now the file and key are named. (400 random NaN/huge/negative/wrong-type edits of
    a design's fields through ``simulate`` otherwise held up.)"""
    from hexapod_ros.io.design import DesignFileError, design_from_dict, design_to_dict
    from hexapod_ros.core.multisine import MultisineSpec
    spec = MultisineSpec(dofs=("x",), f_min=0.4, f_max=2.3, resolution=0.5, sample_rate=200.0, periods=2,
                         realizations=1, ramp_s=1.0, spectrum="flat_acceleration", peak={"x": 0.005}, seed=3)
    doc = json.loads(json.dumps(design_to_dict(design_multisine(spec, optimise=False))))
    for bad in (10**30, float("nan"), "abc"):
        doc["spec"]["weights"] = bad
        with pytest.raises(DesignFileError, match=r"design\.json: spec\.weights: expected a list"):
            design_from_dict(doc, "design.json")
