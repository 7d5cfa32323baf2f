"""Reading a bag of the contract: :func:`read_bag` returns a :class:`Recording`.

The set-up text, the experiment events and one :class:`Stream` per SampleBlock topic, its blocks concatenated in
``first_index`` order. The SampleBlocks are decoded with numpy straight from their CDR bytes whenever the bag's
SampleBlock definition is the contract's; otherwise rosbags deserializes them with the types of the bag's own
message definitions. Optional topics (contract v2): ``/hexapod/trigger_edge`` becomes ``Recording.trigger_edges``
(a fraction outside [0, 1) is a warning, the edge ignored); ``/hexapod/measured_pose`` a :class:`Stream` like the
setpoint's (other channels, units or frame: a warning, ignored); ``/imu/data`` ``Recording.imu``.

Namespaces: the project's recorder writes the contract's names whatever namespace it ran in (the namespace is in
metadata.yaml, ``custom_data: hexapod_ros_namespace``). A bag recorded with the graph's own names (``ros2 bag
record`` beside a rig in ``/rig2``: ``/rig2/hexapod/experiment``) reads too: when ``/hexapod/experiment`` is absent
and exactly one prefix ``P`` has ``P/hexapod/experiment``, the topics under ``P`` are read as the contract's
(``Recording.namespace`` = ``P``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from hexapod_ros.contract import (CONTRACT_TOPICS, EVENT_TOPIC, EVENT_TYPE, IMU_TOPIC, IMU_TYPE, KIND_NAMES,
                                  MEASURED_POSE_TOPIC, SAMPLE_BLOCK_TYPE, SETPOINT_CHANNELS, SETPOINT_FRAME,
                                  SETPOINT_TOPIC, SETPOINT_UNITS, SETUP_TOPIC, STRING_TYPE, TOPIC_TYPES,
                                  TRIGGER_EDGE_TOPIC, TRIGGER_EDGE_TYPE, WRENCH_CHANNELS, WRENCH_FRAME, WRENCH_TOPIC,
                                  WRENCH_UNITS)
from hexapod_ros.io.bags.builder import _StreamBuilder
from hexapod_ros.io.bags.codec import _NS
from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.scan import open_reader
from hexapod_ros.io.bags.streams import ImuStream, TriggerEdge, _imu_stream
from hexapod_ros.io.bags.typestore import typestore

__all__ = ["Recording", "read_bag"]

#: the types of the four contract topics (another type on one of them is an error)
_TOPIC_TYPES = {t: TOPIC_TYPES[t] for t in CONTRACT_TOPICS}


@dataclass
class Recording:
    """What :func:`read_bag` found. ``events``: ``(stamp_ns, experiment_id, kind, design_json)`` in time order;
    ``trigger_edges``: the :class:`TriggerEdge` s of the bag (contract v2, empty for a v1 bag); ``imu``: the
    accepted ``/imu/data`` (:class:`ImuStream`) or None."""
    path: Path
    setup_text: str | None
    events: list
    streams: dict
    warnings: list = field(default_factory=list)
    topics: dict = field(default_factory=dict)     # every topic of the bag -> (msgtype, message count)
    trigger_edges: list = field(default_factory=list)
    imu: ImuStream | None = None
    namespace: str = ""                            # the prefix stripped from a graph-named bag's topics, or ""


def read_bag(path, *, require=(EVENT_TOPIC, SETPOINT_TOPIC, WRENCH_TOPIC)) -> Recording:
    """Read a bag of the contract (directory or .mcap): see the module docstring and :class:`Recording`.

    Every SampleBlock topic becomes a :class:`Stream`. ``require``: the topics whose absence is an error (a
    missing ``/hexapod/setup`` is a warning: ``setup_text`` is None). A bag cut short (no MCAP footer or summary:
    a recorder killed or out of disk) is read up to its last complete chunk, with a warning (:func:`open_reader`)."""
    project = typestore()
    reader, warnings = open_reader(path, project)
    where = str(reader.paths[0])
    try:
        return _read(reader, where, project, warnings, require)
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001
            pass


def _fields(ts, msgtype: str):
    """The field list of a type, message types expanded (to compare a bag's definition with the contract's)."""
    out = []
    for name, desc in ts.fielddefs[msgtype][1]:
        out.append((name, repr(desc)))
    return out


def _namespace(names) -> str:
    """The one prefix P under which a graph-named bag has ``P/hexapod/experiment`` (see the module), or ""."""
    names = set(names)
    if EVENT_TOPIC in names:
        return ""
    found = {t[:-len(EVENT_TOPIC)] for t in names if t.endswith(EVENT_TOPIC) and len(t) > len(EVENT_TOPIC)}
    return found.pop() if len(found) == 1 and next(iter(found)).startswith("/") else ""


def _read(reader, where: str, project, warnings: list, require) -> Recording:
    ts = reader.typestore
    ns = _namespace(c.topic for c in reader.connections)
    name = {c.topic: c.topic[len(ns):] if ns and c.topic.startswith(ns + "/") else c.topic
            for c in reader.connections}  # the bag's name -> the contract's
    by_topic: dict[str, list] = {}
    for c in reader.connections:
        by_topic.setdefault(name[c.topic], []).append(c)
    topics = {t: (cs[0].msgtype, sum(c.msgcount for c in cs)) for t, cs in by_topic.items()}
    for t, want in _TOPIC_TYPES.items():
        if t in topics and any(c.msgtype != want for c in by_topic[t]):
            raise BagError(f"{where}: topic {t} carries {sorted({c.msgtype for c in by_topic[t]})}, the contract "
                           f"says {want}")
    missing = [t for t in require if t not in topics]
    if missing:
        raise BagError(f"{where}: missing contract topic(s) {', '.join(missing)} (the bag has "
                       f"{', '.join(sorted(topics)) or 'no topics'})")
    if SETUP_TOPIC not in topics:
        warnings.append(f"{where}: no {SETUP_TOPIC} topic: no set-up in the bag")

    block_topics = [t for t, (mt, _) in topics.items() if mt == SAMPLE_BLOCK_TYPE]
    fast = False
    if block_topics:
        try:
            fast = _fields(ts, SAMPLE_BLOCK_TYPE) == _fields(project, SAMPLE_BLOCK_TYPE) and \
                _fields(ts, "std_msgs/msg/Header") == _fields(project, "std_msgs/msg/Header")
        except KeyError:
            fast = False
        if not fast:
            warnings.append(f"{where}: the bag's SampleBlock definition differs from the contract's; decoding "
                            "with its own definition (slower)")
    builders = {t: _StreamBuilder(where, t, topics[t][1], fast,
                                  lambda raw: ts.deserialize_cdr(raw, SAMPLE_BLOCK_TYPE)) for t in block_topics}
    setups, events, edges, imu = [], [], [], []
    optional = []
    for t, want in ((TRIGGER_EDGE_TOPIC, TRIGGER_EDGE_TYPE), (IMU_TOPIC, IMU_TYPE)):
        if t in topics:
            if any(c.msgtype != want for c in by_topic[t]):
                warnings.append(f"{where}: topic {t} carries {sorted({c.msgtype for c in by_topic[t]})}, the "
                                f"contract says {want}: ignored")
            else:
                optional.append(t)
    wanted = [c for t in [SETUP_TOPIC, EVENT_TOPIC, *block_topics, *optional] for c in by_topic.get(t, [])]
    try:
        for conn, _, raw in reader.messages(connections=wanted):
            topic = name[conn.topic]
            b = builders.get(topic)
            if b is not None:
                b.add(raw)
            elif topic == EVENT_TOPIC:
                m = ts.deserialize_cdr(raw, EVENT_TYPE)
                events.append((int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec), str(m.experiment_id),
                               int(m.kind), str(m.design_json)))
            elif topic == TRIGGER_EDGE_TOPIC:
                m = ts.deserialize_cdr(raw, TRIGGER_EDGE_TYPE)
                edges.append(TriggerEdge(int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec),
                                         str(m.experiment_id), str(m.stream), int(m.sample_index),
                                         float(m.fraction)))
            elif topic == IMU_TOPIC:
                m = ts.deserialize_cdr(raw, IMU_TYPE)
                la, av = m.linear_acceleration, m.angular_velocity
                imu.append((int(m.header.stamp.sec) * _NS + int(m.header.stamp.nanosec), str(m.header.frame_id),
                            (la.x, la.y, la.z), (av.x, av.y, av.z)))
            else:
                setups.append(ts.deserialize_cdr(raw, STRING_TYPE).data)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise BagError(f"{where}: cannot read the messages (truncated or corrupt bag?): "
                       f"{type(exc).__name__}: {exc}") from None
    if len(setups) > 1:
        same = all(s == setups[0] for s in setups)
        warnings.append(f"{where}: {SETUP_TOPIC} has {len(setups)} messages ({'identical' if same else 'different'})"
                        "; using the first")
    events.sort(key=lambda e: e[0])
    for e in events:
        if e[2] not in KIND_NAMES:
            warnings.append(f"{where}: event of experiment {e[1]!r} has unknown kind {e[2]} (ignored)")
    t0 = events[0][0] if events else None
    streams = {}
    for t, b in builders.items():
        s = b.build(warnings, t0)
        if s is None:
            if t in require:
                raise BagError(f"{where}: contract topic {t} has no messages")
            continue
        streams[t] = s
    for t, chans, units, frame in ((SETPOINT_TOPIC, SETPOINT_CHANNELS, SETPOINT_UNITS, SETPOINT_FRAME),
                                   (WRENCH_TOPIC, WRENCH_CHANNELS, WRENCH_UNITS, WRENCH_FRAME)):
        s = streams.get(t)
        if s is not None and (s.channels != chans or s.units != units or s.frame_id != frame):
            warnings.append(f"{where}: {t} has channels {list(s.channels)}, units {list(s.units)}, frame "
                            f"{s.frame_id!r}; the contract says {list(chans)}, {list(units)}, {frame!r}")
    mp = streams.get(MEASURED_POSE_TOPIC)
    if mp is not None and (mp.channels != SETPOINT_CHANNELS or mp.units != SETPOINT_UNITS
                           or mp.frame_id != SETPOINT_FRAME):
        warnings.append(f"{where}: {MEASURED_POSE_TOPIC} has channels {list(mp.channels)}, units {list(mp.units)}, "
                        f"frame {mp.frame_id!r}; the contract says those of {SETPOINT_TOPIC} "
                        f"({list(SETPOINT_CHANNELS)}, {list(SETPOINT_UNITS)}, {SETPOINT_FRAME!r}): ignored")
        del streams[MEASURED_POSE_TOPIC]
    good_edges = []
    for e in edges:
        if not (math.isfinite(e.fraction) and 0.0 <= e.fraction < 1.0):
            warnings.append(f"{where}: {TRIGGER_EDGE_TOPIC}: edge of experiment {e.experiment_id!r} on {e.stream} "
                            f"has fraction {e.fraction!r}, the contract says [0, 1): ignored")
        else:
            good_edges.append(e)
    return Recording(Path(where), setups[0] if setups else None, events, streams, warnings, topics,
                     sorted(good_edges, key=lambda e: e.stamp_ns), _imu_stream(where, imu, warnings), ns)

