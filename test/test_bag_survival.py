"""Recordings that survive (issue 12, Part G item 5): a bag cut short by SIGKILL or a full disk reads with the
project's reader up to its last complete chunk, losing at most about a second; a full disk makes the recorder report
ERROR, count what it could not write and exit non-zero.

The two DDS tests run a real recorder process (``python -m hexapod_ros.nodes.recorder``), each on a domain of its
own; the full disk is a real 1 MiB tmpfs (``mount -t tmpfs -o size=1m``), or, where mounting is not permitted, a 1 MiB
RLIMIT_FSIZE on the recorder process (EFBIG instead of ENOSPC; the test says which it used)."""
import errno
import gc
import os
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from hexapod_msgs.msg import SampleBlock
from rclpy.executors import SingleThreadedExecutor

from hexapod_ros.cli import bag as bag_cli
from hexapod_ros.io.bags import BagError, BagWriter, read_bag, scan_mcap
from hexapod_ros.contract import (EVENT_TOPIC, SETUP_TOPIC, START, WRENCH_CHANNELS, WRENCH_FRAME, WRENCH_TOPIC,
                                  WRENCH_UNITS)
from hexapod_ros.nodes.common import make_sample_block, stamp_at, stream_qos
from helpers import wait_for

ROOT = Path(__file__).resolve().parent.parent
RATE = 2000.0
BLOCK = 100


# ------------------------------------------------------------------------------------------- ROS-free: the file
def _write_cut_candidate(path: Path, blocks=40, sync_every=10):
    """A bag with a set-up, an event and ``blocks`` wrench blocks, synced (chunk closed) every ``sync_every``
    blocks; the writer is left open (no summary, no footer), as a recorder killed right now leaves it.
    Returns (writer, {sync point: synced_bytes}, data)."""
    rng = np.random.default_rng(1)
    data = rng.normal(size=(blocks * BLOCK, 6))
    w = BagWriter(path)
    w.open()
    w.write_setup("gravity: 9.80665\n", 0)
    w.write_event(1, "exp00", START, "{}")
    w.flush()
    synced = {}
    for k in range(blocks):
        w.write_block(WRENCH_TOPIC, 10**9 + k * 50_000_000, RATE, WRENCH_CHANNELS, WRENCH_UNITS, WRENCH_FRAME,
                      k * BLOCK, data[k * BLOCK:(k + 1) * BLOCK])
        w.flush()
        if (k + 1) % sync_every == 0:
            w.sync()
            synced[k + 1] = w.synced_bytes
    return w, synced, data


def test_metadata_yaml_exists_from_the_start_and_is_rewritten_at_close(tmp_path):
    w = BagWriter(tmp_path / "b")
    w.open()
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"] == {"hexapod_ros_state": "recording"}
    assert meta["relative_file_paths"] == ["b.mcap"]
    w.write_setup("gravity: 9.80665\n", 5)
    w.close()
    meta = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert not meta.get("custom_data") and meta["message_count"] == 1


def test_a_bag_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path):
    w, synced, data = _write_cut_candidate(tmp_path / "b")
    mcap = w.mcap_path
    whole = mcap.read_bytes()
    assert len(whole) == synced[40]
    # cut exactly after a chunk, inside the next chunk, inside its message index, and inside a record header
    cuts = {synced[20]: 20, synced[20] + 3: 20, (synced[20] + synced[30]) // 2: 20, synced[30] - 10: 30,
            synced[40]: 40}
    for cut, blocks in cuts.items():
        d = tmp_path / f"cut{cut}"
        d.mkdir()
        (d / "metadata.yaml").write_bytes((tmp_path / "b" / "metadata.yaml").read_bytes())
        (d / "b.mcap").write_bytes(whole[:cut])
        rec = read_bag(d, require=(WRENCH_TOPIC,))
        s = rec.streams[WRENCH_TOPIC]
        assert s.n_samples == blocks * BLOCK, cut
        np.testing.assert_array_equal(s.data, data[:blocks * BLOCK])
        assert s.gaps == [] and rec.setup_text == "gravity: 9.80665\n" and len(rec.events) == 1
        note = [x for x in rec.warnings if "no footer or summary" in x]
        assert len(note) == 1 and "hexapod-bag recover" in note[0] and "complete chunk" in note[0], rec.warnings
    w.close()


def test_a_file_with_nothing_complete_is_one_clear_error(tmp_path):
    w, synced, _ = _write_cut_candidate(tmp_path / "b", blocks=5, sync_every=10)   # nothing synced yet
    w._writer.storage.bio.flush()                                                   # noqa: SLF001
    with pytest.raises(BagError, match=r"cannot open the bag.*no channel"):
        read_bag(tmp_path / "b", require=(WRENCH_TOPIC,))
    w.close()


def test_recover_rewrites_a_cut_bag_whole_and_refuses_bad_input(tmp_path, capsys):
    w, synced, data = _write_cut_candidate(tmp_path / "b")
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "b.mcap").write_bytes(w.mcap_path.read_bytes()[:synced[30] + 1000])
    w.close()
    assert bag_cli.main(["recover", str(cut)]) == 0
    out = tmp_path / "cut_recovered"
    from rosbags.highlevel import AnyReader        # a reader that needs the summary and the footer
    with AnyReader([out]) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
    assert counts == {SETUP_TOPIC: 1, EVENT_TOPIC: 1, WRENCH_TOPIC: 30}
    rec = read_bag(out, require=(WRENCH_TOPIC,))
    assert not [x for x in rec.warnings if "footer" in x]
    np.testing.assert_array_equal(rec.streams[WRENCH_TOPIC].data, data[:3000])
    assert "had no footer" in capsys.readouterr().out
    assert bag_cli.main(["recover", str(cut)]) == 2                  # the output exists: not overwritten
    assert bag_cli.main(["recover", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "exists already" in err[0] and "nope: no such bag" in err[1]


# --------------------------------------------------------------------------------------- DDS: a real recorder
def _recorder(bag: Path, domain: int, *params: str, preexec=None) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    args = [sys.executable, "-m", "hexapod_ros.nodes.recorder", "--ros-args", "-p", f"bag:={bag}",
            "-p", "discovery_period_s:=0.05", "-p", "diagnostics_period_s:=0.2"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=preexec)


class _Publisher:
    """A SampleBlock publisher on /loadcell/wrench and a /diagnostics listener, in this process on ``domain``."""

    def __init__(self, domain: int):
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("survival_publisher", context=self.ctx)
        self.pub = self.node.create_publisher(SampleBlock, WRENCH_TOPIC, stream_qos(1000))
        self.diags = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def _on_diag(self, m):
        for s in m.status:
            if s.name == "recorder":
                self.diags.append((s.level, s.message, {kv.key: kv.value for kv in s.values}))

    def block(self, k: int, rows: int, rate: float, data):
        self.pub.publish(make_sample_block(stamp_at(time.time_ns()), WRENCH_FRAME, rate, WRENCH_CHANNELS,
                                           WRENCH_UNITS, k * rows, data))

    def close(self):
        self.ex.shutdown()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        gc.collect()


def test_a_recorder_killed_with_sigkill_leaves_a_bag_readable_to_its_last_chunk(tmp_path, ros_domain):
    bag = tmp_path / "killed"
    proc = _recorder(bag, ros_domain.domain(0))
    pub = _Publisher(ros_domain.domain(0))
    try:
        assert wait_for(lambda: pub.pub.get_subscription_count() > 0, 30.0), "the recorder did not subscribe"
        time.sleep(0.3)
        data = np.random.default_rng(2).normal(size=(BLOCK, 6))
        period, n = BLOCK / RATE, int(2.5 * RATE / BLOCK)          # 2.5 s of 2 kS/s in blocks of 50 ms
        t_next = time.perf_counter()
        for k in range(n):
            time.sleep(max(t_next - time.perf_counter(), 0.0))
            pub.block(k, BLOCK, RATE, data)
            t_next += period
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)
        assert proc.returncode == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        pub.close()
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"] == {"hexapod_ros_state": "recording",          # it never closed
                                   "hexapod_ros_namespace": "/"}             # the recorder's, as it heard the topics
    assert [t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]] == [WRENCH_TOPIC]
    rec = read_bag(bag, require=(WRENCH_TOPIC,))
    assert [x for x in rec.warnings if "no footer or summary" in x], rec.warnings
    s = rec.streams[WRENCH_TOPIC]
    assert s.gaps == [] and s.first_index[0] == 0
    lost_s = (n * BLOCK - s.n_samples) / RATE
    print(f"SIGKILL after {n * BLOCK / RATE:.1f} s at {RATE:.0f} S/s: {lost_s:.3f} s lost")
    assert 0.0 <= lost_s <= 1.0, f"{lost_s:.3f} s of samples lost at the SIGKILL (at most ~1 s allowed)"


@pytest.fixture
def small_disk(tmp_path):
    """(directory, how): a 1 MiB tmpfs mounted on it, or a plain directory and a 1 MiB RLIMIT_FSIZE."""
    d = tmp_path / "disk"
    d.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(d)], capture_output=True)
    try:
        yield d, "tmpfs" if mounted.returncode == 0 else "rlimit"
    finally:
        if mounted.returncode == 0:
            subprocess.run(["umount", "-l", str(d)], check=False)


def test_a_full_disk_stops_the_recorder_with_error_and_a_nonzero_exit(small_disk, ros_domain):
    disk, how = small_disk
    if how == "rlimit":
        print("mount not permitted: a 1 MiB RLIMIT_FSIZE on the recorder instead (EFBIG)")
    bag = disk / "full"
    preexec = (lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))) if how == "rlimit" else None
    proc = _recorder(bag, ros_domain.domain(1), "chunk_period_s:=0.2", "error_linger_s:=0.6", preexec=preexec)
    pub = _Publisher(ros_domain.domain(1))
    rows, rate = 1000, 20000.0                   # 48 kB blocks, 20 per second: ~1 MB/s fills 1 MiB in about 1 s
    try:
        assert wait_for(lambda: pub.pub.get_subscription_count() > 0, 30.0), "the recorder did not subscribe"
        time.sleep(0.3)
        data = np.random.default_rng(3).normal(size=(rows, 6))
        k, t_end = 0, time.monotonic() + 8.0
        while proc.poll() is None and time.monotonic() < t_end:
            pub.block(k, rows, rate, data)
            k += 1
            time.sleep(rows / rate)
        out, _ = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        pub.close()
    want = errno.errorcode[errno.ENOSPC if how == "tmpfs" else errno.EFBIG]
    assert proc.returncode == 1, out
    assert f"{bag}/full.mcap: write failed" in out and want in out, out
    errors = [(m, v) for lvl, m, v in pub.diags if lvl == DiagnosticStatus.ERROR]
    assert errors, pub.diags[-3:]
    message, values = errors[-1]
    assert "full.mcap: write failed" in message and want in message
    received, not_written = int(values[f"count:{WRENCH_TOPIC}"]), int(values["not_written"])
    rec = read_bag(bag, require=(WRENCH_TOPIC,))
    s = rec.streams[WRENCH_TOPIC]
    assert s.gaps == [] and s.n_samples > 0 and s.first_index[0] == 0
    recorded = s.first_index.size
    assert not_written > 0 and recorded + not_written == received, (recorded, not_written, received)
    scan = scan_mcap(bag / "full.mcap")
    assert scan.good_bytes == scan.size          # cut back to its last complete chunk: no half record left
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["hexapod_ros_state"].startswith("failed:")
    shutil.rmtree(bag, ignore_errors=True)
