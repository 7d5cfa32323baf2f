"""Bags that ROS 2 tools open (Part J item 6): every bag the project writes (``hexapod-sysid simulate``, a
:class:`BagWriter` of every topic kind, the sysid node's live buffer, ``hexapod-bag recover``, the recorder node on a
short stream) opens with ``rosbags.highlevel.AnyReader`` (every message deserialised, the types from the bag alone)
and with ``mcap_ros2`` (every message decoded), stores each topic's offered QoS profiles in rosbag2 (Jazzy)'s
format, and is named without the ``.bag`` suffix that AnyReader takes for a ROS 1 bag; a ``*.bag`` directory of the
old names still reads; a replay offers the recorded QoS, so a subscriber that joins after the set-up gets it."""
from __future__ import annotations

import gc
import re
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from hexapod_msgs.msg import ExperimentEvent, SampleBlock, TriggerEdge
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import String

from dds_domain import domain_id
from helpers import wait_for
from hexapod_ros import contract as C
from hexapod_ros.app.campaign import CLOCK_ORIGIN_NS, simulate_campaign
from hexapod_ros.app.imu_playback import ImuPlayback
from hexapod_ros.app.servo_playback import ServoPlayback
from hexapod_ros.app.sysid_job import LiveBuffer
from hexapod_ros.cli.bag import main as bag_main
from hexapod_ros.core.multisine import MultisineSpec, design_multisine
from hexapod_ros.core.twin import TwinModel
from hexapod_ros.io.bags import BagWriter, encode_sample_block, msg_dir, read_bag, recover_bag, typestore
from hexapod_ros.io.config import config_dir
from hexapod_ros.io.setup import load_setup
from hexapod_ros.nodes.common import latched_qos, make_sample_block, stamp_at, stream_qos
from hexapod_ros.nodes.recorder import RecorderNode
from hexapod_ros.nodes.replay import ReplayNode

ROOT = Path(__file__).resolve().parent.parent
T0 = 1_700_000_000_000_000_000
SETUP_TEXT = "gravity: 9.80665\npayload: {mass: 16.67}\nfluid: null\nhydrodynamics: null\n"
#: the keys of one offered QoS profile in rosbag2's metadata.yaml (version 9, Jazzy: rosbag2_storage/qos.cpp)
QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
#: the enum names rmw's qos_string_conversions gives (what rosbag2 Jazzy writes and parses), and "unknown": what a
#: recorder learns of a remote publisher's history (discovery does not carry it: rosbag2 writes unknown, depth 0)
QOS_NAMES = {"history": {"system_default", "keep_last", "keep_all", "unknown"},
             "reliability": {"system_default", "reliable", "best_effort", "best_available"},
             "durability": {"system_default", "transient_local", "volatile", "best_available"},
             "liveliness": {"system_default", "automatic", "manual_by_topic", "best_available"}}


# --------------------------------------------------------------------------------------------------- the bags
def _write_every_kind(path: Path) -> Path:
    """A BagWriter bag with a message of every kind BagWriter writes (set-up, events, trigger edge, IMU, blocks)."""
    with BagWriter(path) as w:
        w.write_setup(SETUP_TEXT, T0)
        w.write_event(T0 + 1, "exp00", C.START, {"experiment": 0})
        w.write_event(T0 + 2, "exp00", C.TRIGGER)
        w.write_trigger_edge(T0 + 2, "exp00", C.WRENCH_TOPIC, 3, 0.25)
        w.write_blocks(C.SETPOINT_TOPIC, T0 + 2, 1000.0, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, C.SETPOINT_FRAME,
                       np.arange(300 * 6, dtype=float).reshape(300, 6) * 1e-4)
        w.write_blocks(C.WRENCH_TOPIC, T0, 1000.0, C.WRENCH_CHANNELS, C.WRENCH_UNITS, C.WRENCH_FRAME,
                       np.ones((400, 6)))
        w.write_blocks(C.SATURATION_TOPIC, T0, 1000.0, C.SATURATION_CHANNELS, C.SATURATION_UNITS, C.WRENCH_FRAME,
                       np.zeros((400, 1)))
        for k in range(3):
            w.write_imu(T0 + k * 2_500_000, [0.0, 0.0, 9.8], [0.0, 0.01 * k, 0.0])
        w.write_event(T0 + 400_000_000, "exp00", C.END)
    return path


def _legacy_bag(path: Path) -> Path:
    """A bag as the project wrote them before Part J: named ``*.bag`` and without offered QoS profiles."""
    ts = typestore()
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    w.open()
    setup = w.add_connection(C.SETUP_TOPIC, C.STRING_TYPE, typestore=ts)
    edge = w.add_connection(C.TRIGGER_EDGE_TOPIC, C.TRIGGER_EDGE_TYPE, typestore=ts)
    events = w.add_connection(C.EVENT_TOPIC, C.EVENT_TYPE, typestore=ts)
    sp = w.add_connection(C.SETPOINT_TOPIC, C.SAMPLE_BLOCK_TYPE, typestore=ts)
    wr = w.add_connection(C.WRENCH_TOPIC, C.SAMPLE_BLOCK_TYPE, typestore=ts)
    T = ts.types

    def hdr(ns):
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                        frame_id="")
    w.write(setup, T0, ts.serialize_cdr(T[C.STRING_TYPE](data=SETUP_TEXT), C.STRING_TYPE))
    for k, kind in enumerate((C.START, C.TRIGGER)):
        msg = T[C.EVENT_TYPE](header=hdr(T0 + k), experiment_id="exp00", kind=kind,
                              design_json='{"experiment": 0}' if kind == C.START else "")
        w.write(events, T0 + k, ts.serialize_cdr(msg, C.EVENT_TYPE))
    msg = T[C.TRIGGER_EDGE_TYPE](header=hdr(T0 + 1), experiment_id="exp00", stream=C.WRENCH_TOPIC, sample_index=1,
                                 fraction=0.0)
    w.write(edge, T0 + 1, ts.serialize_cdr(msg, C.TRIGGER_EDGE_TYPE))
    for conn, ch, un, fr in ((sp, C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, C.SETPOINT_FRAME),
                             (wr, C.WRENCH_CHANNELS, C.WRENCH_UNITS, C.WRENCH_FRAME)):
        for a in range(0, 200, 100):
            w.write(conn, T0 + 1 + a * 10**6,
                    encode_sample_block(T0 + 1 + a * 10**6, fr, 1000.0, ch, un, a, np.zeros((100, 6))))
    msg = T[C.EVENT_TYPE](header=hdr(T0 + 300_000_000), experiment_id="exp00", kind=C.END, design_json="")
    w.write(events, T0 + 300_000_000, ts.serialize_cdr(msg, C.EVENT_TYPE))
    w.close()
    return path


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory):
    """``hexapod-sysid simulate --measured --imu`` of a one-experiment surge design (every topic simulate writes)."""
    dry = load_setup(config_dir() / "setup_dry_cylinder.yaml")
    spec = MultisineSpec(dofs=("x",), f_min=0.5, f_max=1.0, resolution=0.5, sample_rate=1000.0, periods=1,
                         realizations=1, ramp_s=0.5, spectrum="flat_acceleration", peak={"x": 0.005}, seed=3)
    design = design_multisine(spec, maxiter=5)
    model = TwinModel.from_setup(dry, noise_std=np.array([0.02] * 3 + [0.002] * 3))
    return simulate_campaign(design, dry.text, model, tmp_path_factory.mktemp("sim") / "siso_dry", seed=1,
                             lead_s=0.2, pause_s=0.2, motion=ServoPlayback(dry, origin_ns=CLOCK_ORIGIN_NS),
                             imu=ImuPlayback(dry, origin_ns=CLOCK_ORIGIN_NS, rate=400.0, seed=2))


@pytest.fixture(scope="module")
def writer_bag(tmp_path_factory):
    return _write_every_kind(tmp_path_factory.mktemp("writer") / "every_kind")


@pytest.fixture(scope="module")
def live_bag(writer_bag, tmp_path_factory):
    """The sysid node's live buffer (RawBagWriter, no QoS known) of the wire bytes of ``writer_bag``."""
    live = LiveBuffer()
    with AnyReader([writer_bag]) as r:
        for conn, t, raw in r.messages():
            if conn.topic in C.CONTRACT_TOPICS:
                live.add(conn.topic, conn.msgtype, raw, t)
    return live.write(tmp_path_factory.mktemp("live"))


@pytest.fixture(scope="module")
def recovered_bag(tmp_path_factory):
    """``hexapod-bag recover`` of an old-style bag (named ``*.bag``, no QoS profiles)."""
    d = tmp_path_factory.mktemp("recover")
    src = _legacy_bag(d / "old.bag")
    out, _ = recover_bag(src, d / "old_recovered")
    return out


@pytest.fixture(scope="module")
def recorded_bag(tmp_path_factory, ros_domain):
    """The recorder node in this process on a short stream (the set-up latched before the recorder exists)."""
    bag = tmp_path_factory.mktemp("rec") / "run_017"
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    pub = rclpy.create_node("bag_tools_publisher", context=ctx)
    pubs = {C.SETUP_TOPIC: pub.create_publisher(String, C.SETUP_TOPIC, latched_qos()),
            C.EVENT_TOPIC: pub.create_publisher(ExperimentEvent, C.EVENT_TOPIC, stream_qos(100)),
            C.SETPOINT_TOPIC: pub.create_publisher(SampleBlock, C.SETPOINT_TOPIC, stream_qos(1000)),
            C.WRENCH_TOPIC: pub.create_publisher(SampleBlock, C.WRENCH_TOPIC, stream_qos(1000)),
            C.TRIGGER_EDGE_TOPIC: pub.create_publisher(TriggerEdge, C.TRIGGER_EDGE_TOPIC,
                                                       stream_qos(100, transient_local=True))}
    pubs[C.SETUP_TOPIC].publish(String(data=SETUP_TEXT))
    recorder = RecorderNode(context=ctx, parameter_overrides=[Parameter("bag", value=str(bag)),
                                                              Parameter("discovery_period_s", value=0.05)])
    ex = SingleThreadedExecutor(context=ctx)
    for n in (recorder, pub):
        ex.add_node(n)
    thread = threading.Thread(target=ex.spin, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 20.0, 0.02)
        t0 = time.time_ns()
        ev = ExperimentEvent(experiment_id="exp00", kind=C.START, design_json='{"experiment": 0}')
        ev.header.stamp = stamp_at(t0)
        pubs[C.EVENT_TOPIC].publish(ev)
        edge = TriggerEdge(experiment_id="exp00", stream=C.WRENCH_TOPIC, sample_index=1, fraction=0.5)
        edge.header.stamp = stamp_at(t0, 0.001)
        pubs[C.TRIGGER_EDGE_TOPIC].publish(edge)
        for a in range(0, 300, 100):
            pubs[C.SETPOINT_TOPIC].publish(make_sample_block(stamp_at(t0, a / 1000), C.SETPOINT_FRAME, 1000.0,
                                                             C.SETPOINT_CHANNELS, C.SETPOINT_UNITS, a,
                                                             np.full((100, 6), 1e-3)))
            pubs[C.WRENCH_TOPIC].publish(make_sample_block(stamp_at(t0, a / 1000), C.WRENCH_FRAME, 1000.0,
                                                           C.WRENCH_CHANNELS, C.WRENCH_UNITS, a, np.ones((100, 6))))
        want = {C.SETUP_TOPIC: 1, C.EVENT_TOPIC: 1, C.TRIGGER_EDGE_TOPIC: 1, C.SETPOINT_TOPIC: 3, C.WRENCH_TOPIC: 3}
        assert wait_for(lambda: recorder.counts() == want, 20.0, 0.02), recorder.counts()
        recorder.finalise()
    finally:
        ex.shutdown()
        thread.join(timeout=5)
        for n in (recorder, pub):
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
        gc.collect()
    return bag


WRITERS = ["sim_bag", "writer_bag", "live_bag", "recovered_bag", "recorded_bag"]


def _meta(bag: Path) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


# ------------------------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("which", WRITERS)
@pytest.mark.usefixtures("ros_domain")              # recorded_bag talks DDS
def test_every_topic_stores_its_offered_qos_as_rosbag2_jazzy_does(which, request):
    bag = request.getfixturevalue(which)
    assert not bag.name.endswith(".bag")
    meta = _meta(bag)
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta["topics_with_message_count"]}
    assert C.SETUP_TOPIC in topics and C.WRENCH_TOPIC in topics
    for name, tm in topics.items():
        profiles = tm["offered_qos_profiles"]
        assert isinstance(profiles, list) and profiles, name        # a YAML list, never [] nor a string
        for p in profiles:
            assert set(p) == QOS_KEYS, name
            for key, names in QOS_NAMES.items():
                assert p[key] in names, (name, key, p[key])
            for key in ("deadline", "lifespan", "liveliness_lease_duration"):
                assert set(p[key]) == {"sec", "nsec"} and all(isinstance(v, int) for v in p[key].values())
            assert isinstance(p["depth"], int) and p["avoid_ros_namespace_conventions"] is False
            assert p["depth"] >= 1 if p["history"] == "keep_last" else p["depth"] >= 0
    setup = topics[C.SETUP_TOPIC]["offered_qos_profiles"]
    assert all(p["durability"] == "transient_local" and p["reliability"] == "reliable" for p in setup)
    assert all(p["durability"] == "volatile" for p in topics[C.WRENCH_TOPIC]["offered_qos_profiles"])
    if C.TRIGGER_EDGE_TOPIC in topics:
        assert all(p["durability"] == "transient_local" for p in topics[C.TRIGGER_EDGE_TOPIC]["offered_qos_profiles"])
    # the MCAP channels carry the same profiles (what rosbag2's mcap storage and mcap-based tools read)
    with open(bag / meta["relative_file_paths"][0], "rb") as f:
        channels = make_reader(f).get_summary().channels
    for ch in channels.values():
        stored = parse_qos(topics[ch.topic]["offered_qos_profiles"])
        assert parse_qos(ch.metadata["offered_qos_profiles"]) == stored, ch.topic


@pytest.mark.parametrize("which", WRITERS)
@pytest.mark.usefixtures("ros_domain")
def test_anyreader_and_mcap_ros2_read_every_message_of_every_bag(which, request):
    bag = request.getfixturevalue(which)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in _meta(bag)["topics_with_message_count"]}
    # rosbags' AnyReader on the directory, no typestore given: hexapod_msgs come from the bag's own definitions
    seen = {}
    with AnyReader([bag]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == counts
        for conn, _, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            seen[conn.topic] = seen.get(conn.topic, 0) + 1
            if conn.msgtype == C.SAMPLE_BLOCK_TYPE:
                assert len(msg.data) % len(msg.channels) == 0 and len(msg.data)
            elif conn.topic == C.SETUP_TOPIC:
                assert "gravity" in msg.data
    assert seen == counts
    # mcap_ros2 on the storage file: every message decoded from the schemas in the file
    decoded = {}
    with open(bag / _meta(bag)["relative_file_paths"][0], "rb") as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            decoded[channel.topic] = decoded.get(channel.topic, 0) + 1
            if channel.topic == C.EVENT_TOPIC:
                assert msg.kind in C.KIND_NAMES and msg.experiment_id
    assert decoded == counts


def test_a_user_typestore_from_msg_defs_reads_the_bag_too(writer_bag):
    """As a user would: the Jazzy store plus hexapod_msgs registered from msg_defs/msg/*.msg."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    for p in sorted(msg_dir().glob("*.msg")):
        ts.register(get_types_from_msg(p.read_text(), f"hexapod_msgs/msg/{p.stem}"))
    with AnyReader([writer_bag], default_typestore=ts) as r:
        n = 0
        for conn, _, raw in r.messages():
            ts.deserialize_cdr(raw, conn.msgtype)
            n += 1
    assert n == sum(t["message_count"] for t in _meta(writer_bag)["topics_with_message_count"])


def test_suffixless_and_dot_bag_directories_both_read(writer_bag, tmp_path):
    old = tmp_path / "every_kind.bag"
    shutil.copytree(writer_bag, old)
    with pytest.raises((AnyReaderError, OSError)):  # taken for a ROS 1 bag: why the project's bags lost the suffix
        with AnyReader([old]):
            pass
    a, b = read_bag(writer_bag), read_bag(old)
    assert a.setup_text == b.setup_text == SETUP_TEXT and a.topics == b.topics and a.events == b.events
    np.testing.assert_array_equal(a.streams[C.WRENCH_TOPIC].data, b.streams[C.WRENCH_TOPIC].data)
    assert [e.sample_index for e in a.trigger_edges] == [e.sample_index for e in b.trigger_edges] == [3]
    # hexapod-bag on an old name: the default output is BAG_recovered beside it
    assert bag_main(["recover", str(old)]) == 0
    rec = read_bag(tmp_path / "every_kind.bag_recovered")
    assert rec.topics == a.topics


def test_the_bags_the_project_names_have_no_bag_suffix(tmp_path, writer_bag):
    """scripts/run.sh, the README, the docs, the code's examples and the benchmarks name bag directories without
    ``.bag``; the sysid node's live buffer too (before Part J: ``out/siso_dry.bag``, ``live_01.bag``, which
    AnyReader refused)."""
    paths = re.compile(r"[\w$/{}.~-]*/[\w.-]+\.bag\b")
    files = [ROOT / "scripts" / "run.sh", ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")),
             *sorted((ROOT / "hexapod_ros").rglob("*.py")), *sorted((ROOT / "bench").glob("*.py"))]
    for f in files:
        found = paths.findall(f.read_text())
        assert not found, f"{f.relative_to(ROOT)}: {found}"
    live = LiveBuffer()
    with AnyReader([writer_bag]) as r:
        for conn, t, raw in r.messages():
            live.add(conn.topic, conn.msgtype, raw, t)
    bag = live.write(tmp_path / "out")
    with AnyReader([bag]) as r:                    # "Is a directory" when it was live_01.bag
        assert {c.topic for c in r.connections} == {t for t, _ in read_bag(bag).topics.items()}


def _late_subscriber(ctx, topic, msg_type, depth):
    node = rclpy.create_node(f"late_joiner_{topic.strip('/').replace('/', '_')}", context=ctx)
    got = []
    node.create_subscription(msg_type, topic, got.append,
                             QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    return node, got


@pytest.mark.parametrize("which", ["sim_bag", "legacy"])
@pytest.mark.usefixtures("ros_domain")
def test_a_replayed_bag_latches_its_setup_to_a_late_joiner(which, request, tmp_path):
    bag = _legacy_bag(tmp_path / "old.bag") if which == "legacy" else request.getfixturevalue(which)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    node = ReplayNode(context=ctx, parameter_overrides=[Parameter("bag", value=str(bag)),
                                                        Parameter("rate", value=0.0)])
    late = rclpy.context.Context()              # the late joiner: another DDS participant, as another process
    rclpy.init(context=late, domain_id=domain_id())
    sub_nodes = []
    ex = SingleThreadedExecutor(context=late)
    try:
        pubs = node.publishers_by_topic
        assert pubs[C.SETUP_TOPIC].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert pubs[C.TRIGGER_EDGE_TOPIC].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        assert pubs[C.WRENCH_TOPIC].qos_profile.durability == DurabilityPolicy.VOLATILE
        st = node.play()
        assert st.loops == 1 and st.published == st.total
        # joins after everything was published; the replay node is still alive
        setup_node, setups = _late_subscriber(late, C.SETUP_TOPIC, String, 1)
        edge_node, edges = _late_subscriber(late, C.TRIGGER_EDGE_TOPIC, TriggerEdge, 100)
        sub_nodes = [setup_node, edge_node]
        for n in sub_nodes:
            ex.add_node(n)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (setups and edges):
            ex.spin_once(timeout_sec=0.05)
        assert setups and edges, "the replay did not latch /hexapod/setup and /hexapod/trigger_edge"
        assert "gravity" in setups[-1].data
        assert edges[0].experiment_id == "exp00"
    finally:
        ex.shutdown()
        for n in sub_nodes:
            n.destroy_node()
        node.destroy_node()
        rclpy.try_shutdown(context=late)
        rclpy.try_shutdown(context=ctx)
        gc.collect()
