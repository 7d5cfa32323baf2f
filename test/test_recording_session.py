"""hexapod_ros.io.recording_session: the recorder's bookkeeping without ROS (topics, counters, first_index gaps, a
failing disk, diagnostics), plus the QoS rules of nodes/bag_qos.py (rclpy profiles, no DDS)."""
import errno
import time
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

from hexapod_ros.contract import (CONTRACT_TOPICS, EVENT_TOPIC, IMU_TOPIC, SAMPLE_BLOCK_TYPE, SETUP_TOPIC,
                                  STRING_TYPE, TRIGGER_EDGE_TOPIC, WRENCH_CHANNELS, WRENCH_FRAME, WRENCH_TOPIC,
                                  WRENCH_UNITS)
from hexapod_ros.io.bags import encode_sample_block, read_bag, sample_block_info, typestore
from hexapod_ros.io.recording_session import (EXIT_WRITE_FAILED, OPTIONAL_TOPICS, RecordingSession, TopicRecord,
                                              offered_qos, oserror_text, recorded_topics)
from hexapod_ros.nodes.bag_qos import import_message_type, publisher_qos, subscription_qos

RATE = 1000.0
T0 = 1_700_000_000 * 10**9


class _Log:
    def __init__(self):
        self.lines = []

    def __getattr__(self, level):
        return lambda text: self.lines.append((level, text))


def _block(first_index, n=10, stamp=None):
    data = np.arange(n * 6, dtype=float).reshape(n, 6) + first_index
    stamp = T0 + round(first_index * 1e9 / RATE) if stamp is None else stamp
    return encode_sample_block(stamp, WRENCH_FRAME, RATE, WRENCH_CHANNELS, WRENCH_UNITS, first_index, data), data


def _string(text):
    ts = typestore()
    return ts.serialize_cdr(ts.types[STRING_TYPE](data=text), STRING_TYPE)


@pytest.fixture
def session(tmp_path):
    s = RecordingSession(tmp_path / "bag", ["extra/topic"], chunk_period_s=0.05, fsync=False, logger=_Log())
    yield s
    s.close()


def test_recorded_topics_are_the_contract_the_optional_and_the_extra_ones_once():
    names = recorded_topics(["/a", "b", "/a", WRENCH_TOPIC])
    assert names == list(CONTRACT_TOPICS) + list(OPTIONAL_TOPICS) + ["/a", "/b"]


def test_sample_block_info_and_the_per_topic_gap_count():
    raw, _ = _block(200, n=10, stamp=T0 + 5)
    assert sample_block_info(raw) == (200, 10, T0 + 5)
    assert sample_block_info(b"\x00\x01\x00\x00garbage") is None
    rec = TopicRecord(WRENCH_TOPIC, SAMPLE_BLOCK_TYPE)
    stamps = [rec.take(_block(fi)[0]) for fi in (0, 10, 30, 40, 35)]     # 20..29 lost, then back to 35
    assert stamps[0] == T0 and all(s > 0 for s in stamps)
    assert (rec.count, rec.gaps, rec.blocks.lost, rec.malformed) == (5, 2, 10, 0)
    assert rec.take(b"\x00\x01\x00\x00\x00") == 0 and rec.malformed == 1 and rec.count == 6
    other = TopicRecord(SETUP_TOPIC, STRING_TYPE)
    assert other.take(_string("a: 1")) == 0 and other.gaps == 0 and other.blocks is None


def test_a_session_writes_what_it_received_and_reads_back(session, tmp_path):
    s = session
    s.start()
    wr = s.add_topic(WRENCH_TOPIC, SAMPLE_BLOCK_TYPE)
    extra = s.add_topic("/extra/topic", STRING_TYPE)
    assert wr is not None and extra is not None
    assert s.pending() == [t for t in s.wanted if t not in (WRENCH_TOPIC, "/extra/topic")]
    blocks = [_block(fi) for fi in (0, 10, 20, 40)]            # one gap of 10 samples on the wire
    for k, (raw, _) in enumerate(blocks):
        s.receive(wr, raw, T0 + k)
    s.receive(extra, _string("hello"), T0 + 9)
    level, message, values = s.diagnostics()
    assert level == "WARN" and values[f"gaps:{WRENCH_TOPIC}"] == 1 and values[f"count:{WRENCH_TOPIC}"] == 4
    assert SETUP_TOPIC in values["waiting_for"] and IMU_TOPIC not in values["waiting_for"]
    assert s.close() == {WRENCH_TOPIC: 4, "/extra/topic": 1}
    assert s.state == "stopped" and s.exit_status == 0 and not s.error
    level, message, values = s.diagnostics()
    assert values["messages_written"] == 5 and values["not_written"] == 0 and message.startswith("stopped")
    assert values["bytes_written"] == sum(len(r) for r, _ in blocks) + len(_string("hello"))
    assert {"write_age_ms_p50", "write_age_ms_p99", "write_age_ms_max"} <= set(values)
    rec = read_bag(tmp_path / "bag", require=(WRENCH_TOPIC,))
    st = rec.streams[WRENCH_TOPIC]
    np.testing.assert_array_equal(st.data, np.concatenate([d for _, d in blocks]))
    assert st.gaps == [(30, 10)] and rec.topics["/extra/topic"] == (STRING_TYPE, 1)
    s.receive(wr, blocks[0][0], T0)                             # after close: dropped, an ERROR
    level, _, values = s.diagnostics()
    assert level == "ERROR" and values["dropped"] == 1 and values["not_written"] == 1


def test_chunks_are_closed_on_time_while_recording(session):
    s = session
    s.start()
    wr = s.add_topic(WRENCH_TOPIC, SAMPLE_BLOCK_TYPE)
    before = s.writer.synced_bytes
    s.receive(wr, _block(0)[0], T0)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and not (s.messages_written == 1 and s.writer.unsynced_messages == 0):
        time.sleep(0.01)
    assert s.messages_written == 1 and s.writer.unsynced_messages == 0 and s.writer.synced_bytes > before


def test_a_contract_topic_of_another_type_is_refused(session):
    s = session
    graph = {WRENCH_TOPIC: [STRING_TYPE], TRIGGER_EDGE_TOPIC: [STRING_TYPE], EVENT_TOPIC: [], "/extra/topic":
             [STRING_TYPE, SAMPLE_BLOCK_TYPE]}
    found = list(s.discovered(s.pending(), graph))
    assert found == [("/extra/topic", STRING_TYPE)]
    assert WRENCH_TOPIC not in s.wanted and TRIGGER_EDGE_TOPIC not in s.wanted and EVENT_TOPIC in s.wanted
    assert ("warning", f"/extra/topic has several types {[STRING_TYPE, SAMPLE_BLOCK_TYPE]}: recording "
            f"{STRING_TYPE}") in s.log.lines
    level, message, values = s.diagnostics()
    assert level == "ERROR" and "the contract says" in values[f"refused:{WRENCH_TOPIC}"]
    assert message.startswith(f"{WRENCH_TOPIC} carries {STRING_TYPE}")
    s.refused.pop(WRENCH_TOPIC)                                  # an optional one only: WARN
    assert s.diagnostics()[0] == "WARN"
    assert s.add_topic("/extra/topic", "no_pkg/msg/Nothing") is None and "/extra/topic" not in s.wanted


def test_a_failing_disk_stops_the_recording_and_counts_what_is_lost(session, tmp_path):
    s = session
    wr = s.add_topic(WRENCH_TOPIC, SAMPLE_BLOCK_TYPE)

    def full(*_):
        raise OSError(errno.ENOSPC, "No space left on device")
    s.writer.write_raw = full
    for fi in (0, 10, 20):
        s.receive(wr, _block(fi)[0], T0 + fi)
    s.start()
    s.close()
    assert s.exit_status == EXIT_WRITE_FAILED and s.state == "failed"
    assert s.error.endswith("write failed: No space left on device (ENOSPC)")
    level, message, values = s.diagnostics()
    assert level == "ERROR" and values["not_written"] == 3 and values["lost_in_failed_chunk"] == 1
    assert values["messages_written"] == 0 and message.startswith(s.error)
    meta = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())
    assert meta["rosbag2_bagfile_information"]["custom_data"]["hexapod_ros_state"].startswith("failed: No space")
    assert any(level == "error" and "recording stopped" in text for level, text in s.log.lines)


def test_oserror_text_and_the_offered_qos_of_a_profile():
    assert oserror_text(OSError(errno.EIO, "Input/output error")) == "Input/output error (EIO)"
    assert oserror_text(RuntimeError("boom")) == "RuntimeError: boom"
    name = lambda n: SimpleNamespace(name=n)                     # noqa: E731
    dur = lambda ns: SimpleNamespace(nanoseconds=ns)             # noqa: E731
    p = SimpleNamespace(history=name("KEEP_LAST"), depth=7, reliability=name("BEST_EFFORT"),
                        durability=name("TRANSIENT_LOCAL"), liveliness=name("NOT_A_POLICY"),
                        deadline=dur(0), lifespan=dur(1_500_000_000), liveliness_lease_duration=dur(2**63 - 1),
                        avoid_ros_namespace_conventions=False)
    inf = QosTime(9223372036, 854775807)               # RMW_DURATION_INFINITE, as rosbag2 (Jazzy) stores it
    assert offered_qos(p) == Qos(QosHistory.KEEP_LAST, 7, QosReliability.BEST_EFFORT, QosDurability.TRANSIENT_LOCAL,
                                 inf, QosTime(1, 500_000_000), QosLiveliness.UNKNOWN, inf, False)


def test_the_bag_qos_of_recording_and_replay():
    pub = lambda **kw: SimpleNamespace(qos_profile=QoSProfile(depth=kw.pop("depth", 10), **kw))   # noqa: E731
    assert subscription_qos([], 1000) == (None, [])
    q, offered = subscription_qos([pub(durability=DurabilityPolicy.TRANSIENT_LOCAL, depth=5000),
                                   pub(durability=DurabilityPolicy.TRANSIENT_LOCAL)], 1000)
    assert (q.depth, q.reliability, q.durability, len(offered)) == (5000, ReliabilityPolicy.RELIABLE,
                                                                    DurabilityPolicy.TRANSIENT_LOCAL, 2)
    q, _ = subscription_qos([pub(reliability=ReliabilityPolicy.BEST_EFFORT), pub()], 1000)
    assert (q.depth, q.reliability, q.durability) == (1000, ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.VOLATILE)
    rec = lambda rel, dur, depth=1: Qos(QosHistory.KEEP_LAST, depth, rel, dur, *[QosTime(0, 0)] * 2,   # noqa: E731
                                        QosLiveliness.AUTOMATIC, QosTime(0, 0), False)
    q = publisher_qos(WRENCH_TOPIC, [rec(QosReliability.RELIABLE, QosDurability.VOLATILE, 2000)], 1000)
    assert (q.depth, q.reliability, q.durability) == (2000, ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)
    q = publisher_qos(SETUP_TOPIC, [], 10)
    assert (q.depth, q.durability) == (10, DurabilityPolicy.TRANSIENT_LOCAL)
    q = publisher_qos("/x", [rec(QosReliability.BEST_EFFORT, QosDurability.TRANSIENT_LOCAL)], 10)
    assert (q.reliability, q.durability) == (ReliabilityPolicy.BEST_EFFORT, DurabilityPolicy.TRANSIENT_LOCAL)
    assert import_message_type("std_msgs/msg/String").__name__ == "String"
    for bad in ("std_msgs/String", "no_pkg/msg/Nothing"):
        with pytest.raises(ValueError):
            import_message_type(bad)
