"""Opening a bag, whole or cut short: :func:`open_reader`, :func:`scan_mcap`, :class:`ScannedReader`,
:func:`recover_bag`.

A bag whose MCAP has no footer or summary (a recorder killed with SIGKILL, a full disk) is read from its start with
mcap's non-seeking ``StreamReader`` up to its last complete chunk; :func:`recover_bag` rewrites it as a whole bag.
"""
from __future__ import annotations

import heapq
import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition, MessageDefinitionFormat
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.qos import contract_qos_profiles
from hexapod_ros.io.bags.typestore import typestore

__all__ = ["McapScan", "ScannedReader", "scan_mcap", "open_reader", "recover_bag"]


def _resolve(path) -> tuple[Path, list]:
    p = Path(path)
    notes = []
    if not p.exists():
        raise BagError(f"{p}: no such bag (neither a bag directory nor an .mcap file)")
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            mcaps = sorted(p.glob("*.mcap"))
            if len(mcaps) == 1:
                notes.append(f"{p}: no metadata.yaml (the recorder did not close the bag?); reading {mcaps[0].name}")
                return mcaps[0], notes
            raise BagError(f"{p}: not a rosbag2 bag: no metadata.yaml"
                           + (f" and {len(mcaps)} .mcap files" if mcaps else ""))
        if p.suffix == ".bag":
            # rosbags' AnyReader takes any path ending in .bag for a ROS 1 bag: open the storage file instead
            mcaps = sorted(p.glob("*.mcap"))
            if len(mcaps) != 1:
                raise BagError(f"{p}: a rosbag2 directory named *.bag needs exactly one .mcap file, found "
                               f"{len(mcaps)}")
            return mcaps[0], notes
        return p, notes
    if p.suffix not in (".mcap", ".db3"):
        raise BagError(f"{p}: not a bag: expected a bag directory (with metadata.yaml) or an .mcap file")
    return p, notes


_MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class McapScan:
    """What a sequential read of an MCAP file found (:func:`scan_mcap`): the schemas and channels (mcap
    records, by id), the messages per channel id as ``(log_time_ns, bytes)`` in file order, the complete chunks,
    ``good_bytes`` (end of the last complete record), ``size`` (of the file), ``footer`` (True when the file
    ends with its footer) and ``stop`` (why the scan stopped early, '' at the footer)."""
    path: Path
    schemas: dict
    channels: dict
    messages: dict
    chunks: int
    good_bytes: int
    size: int
    footer: bool
    stop: str

    def describe(self) -> str:
        n = sum(len(m) for m in self.messages.values())
        lost = self.size - self.good_bytes
        return (f"{self.chunks} complete chunk(s), {n} messages in {self.good_bytes} of {self.size} bytes"
                + (f"; the last {lost} bytes are lost ({self.stop})" if lost else
                   f"; {self.stop}" if self.stop else ""))


def scan_mcap(path) -> McapScan:
    """Read an MCAP file from its start with mcap's non-seeking ``StreamReader`` (no summary, footer or index
    needed: MCAP spec, "Chunk"), keeping every record up to the first one that is cut short or corrupt (a
    recorder killed, a full disk). A chunk is kept whole or not at all (its records are read only when the whole
    chunk record is there; its CRC is checked when it has one)."""
    p = Path(path)
    size = p.stat().st_size
    schemas, channels, messages = {}, {}, {}
    chunks, good, footer, stop = 0, 0, False, ""

    def take(rec):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            messages.setdefault(rec.channel_id, []).append((int(rec.log_time), rec.data))

    with p.open("rb") as f:
        if f.read(8) != _MCAP_MAGIC:
            raise BagError(f"{p}: not an MCAP file (its first 8 bytes are not the MCAP magic)")
        f.seek(0)
        reader = StreamReader(f, emit_chunks=True, record_size_limit=max(size, 1))
        good = 8
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    if not rec.compression and len(rec.data) != rec.uncompressed_size:
                        raise ValueError(f"a chunk of {len(rec.data)} bytes says {rec.uncompressed_size}")
                    inner = breakup_chunk(rec, validate_crc=True)
                    for r in inner:
                        take(r)
                    chunks += 1
                else:
                    take(rec)
                good = f.tell()
                if isinstance(rec, Footer):
                    footer = True
                    good = size
                    break
        except (EndOfFile, struct.error, RecordLengthLimitExceeded):
            stop = "" if good >= size else "the file ends inside a record"
        except (McapError, ValueError, EOFError, OSError, RuntimeError) as exc:
            stop = f"{type(exc).__name__}{': ' + str(exc) if str(exc) else ''}"
        except Exception as exc:  # noqa: BLE001 - a decompressor's own error on a cut chunk
            stop = f"{type(exc).__name__}: {exc}"
        if not footer and not stop:
            stop = "no footer"
    if good >= size and not footer:
        stop = stop or "no footer"
    return McapScan(p, schemas, channels, messages, chunks, min(good, size), size, footer, stop)


class ScannedReader:
    """The part of rosbags' ``AnyReader`` that the project uses (``connections``, ``typestore``, ``messages``,
    ``paths``, ``close``), over an :class:`McapScan`: for a bag whose MCAP has no footer or summary. The
    typestore is built as ``AnyReader`` builds it, from the bag's own message definitions (the project's where a
    definition is missing)."""

    def __init__(self, scan: McapScan, default_typestore=None):
        self.scan = scan
        self.paths = [scan.path]
        base = default_typestore if default_typestore is not None else typestore()
        types = dict(base.fielddefs)
        parsed = {}
        for sc in scan.schemas.values():
            if sc.encoding == "ros2msg" and sc.data:
                try:
                    parsed.update(get_types_from_msg(sc.data.decode(), sc.name))
                except Exception:  # noqa: BLE001 - then the project's definition (or none) is used
                    pass
        types.update(parsed)
        self.typestore = get_typestore(Stores.EMPTY)
        self.typestore.register(types)
        fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}
        self.connections = []
        for cid, ch in sorted(scan.channels.items()):
            sc = scan.schemas.get(ch.schema_id)
            if sc is None:
                continue
            try:
                qos = parse_qos(ch.metadata.get("offered_qos_profiles", "")) \
                    if ch.metadata.get("offered_qos_profiles") else []
            except Exception:  # noqa: BLE001
                qos = []
            msgdef = MessageDefinition(fmt.get(sc.encoding, MessageDefinitionFormat.NONE),
                                       sc.data.decode(errors="replace"))
            self.connections.append(Connection(cid, ch.topic, sc.name, msgdef, "", len(scan.messages.get(cid, [])),
                                               ConnectionExtRosbag2(ch.message_encoding, qos), self))

    def messages(self, connections=(), start=None, stop=None):
        """``(connection, log_time_ns, raw)`` of the given connections (all when empty), sorted by log time."""
        conns = list(connections) or self.connections
        lo, hi = -(2**63) if start is None else start, 2**63 if stop is None else stop
        def stream(c):
            msgs = sorted(self.scan.messages.get(c.id, []), key=lambda m: m[0])
            return ((t, c.id, k, raw, c) for k, (t, raw) in enumerate(msgs))

        for t, _, _, raw, c in heapq.merge(*[stream(c) for c in conns], key=lambda m: (m[0], m[1], m[2])):
            if lo <= t < hi:
                yield c, t, raw

    def open(self):
        return self

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _storage_file(p: Path) -> Path | None:
    """The .mcap file of a bag directory (metadata.yaml's first file, else the only .mcap) or ``p`` itself."""
    if p.is_file():
        return p
    try:
        info = YAML(typ="safe").load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        f = p / info["relative_file_paths"][0]
        if f.is_file():
            return f
    except Exception:  # noqa: BLE001 - no or unreadable metadata.yaml: look for the file
        pass
    mcaps = sorted(p.glob("*.mcap"))
    return mcaps[0] if len(mcaps) == 1 else None


def open_reader(path, default_typestore=None):
    """``(reader, warnings)`` of a bag (directory or .mcap): rosbags' ``AnyReader``, or, when its MCAP file has
    no footer or summary (a recording cut by SIGKILL or a full disk: rosbags says "File end magic is invalid"),
    a :class:`ScannedReader` of everything up to the last complete chunk, with a warning that says so. Anything
    else that cannot be opened is a :class:`BagError` naming the bag."""
    p, warnings = _resolve(path)
    ts = default_typestore if default_typestore is not None else typestore()
    try:
        reader = AnyReader([p], default_typestore=ts)
        reader.open()
        return reader, warnings
    except Exception as exc:  # noqa: BLE001 - rosbags, yaml and the storages raise many kinds
        error = " ".join(f"{type(exc).__name__}: {exc}".split())   # one line (a YAML error has several)
    f = _storage_file(p)
    if f is None or f.suffix != ".mcap":
        raise BagError(f"{p}: cannot open the bag: {error}")
    if p.is_dir():
        # the directory did not open (metadata.yaml garbage, not UTF-8, wrong structure): the MCAP file holds
        # the data and its own index; metadata.yaml only repeats it (as with no metadata.yaml, see _resolve)
        try:
            reader = AnyReader([f], default_typestore=ts)
            reader.open()
            warnings.append(f"{p / 'metadata.yaml'}: unreadable ({error}); reading {f.name} on its own")
            return reader, warnings
        except Exception as exc:  # noqa: BLE001 - then scan it as a cut recording
            error = " ".join(f"{type(exc).__name__}: {exc}".split())
    try:
        with f.open("rb") as fh:
            is_mcap = fh.read(8) == _MCAP_MAGIC
        scan = scan_mcap(f) if is_mcap else None
    except OSError as exc:
        raise BagError(f"{f}: cannot read: {exc.strerror or exc}") from None
    if scan is None or not scan.channels:
        raise BagError(f"{p}: cannot open the bag: {error}"
                       + (f" (scanned: {scan.describe()}, no channel)" if scan is not None else ""))
    # a footer found by the scan but refused by rosbags: the file is cut inside its end magic, or its summary is
    # corrupt; every chunk before it is whole, so the scan has all the data
    cut = ("its summary or end magic is damaged" if scan.footer else
           "the recording was cut short (recorder killed, full disk?)")
    warnings.append(f"{f}: the MCAP has no footer or summary rosbags can read ({error}): {cut}; index rebuilt by "
                    f"scanning: {scan.describe()}. `hexapod-bag recover {p}` rewrites it as a whole bag")
    return ScannedReader(scan, ts), warnings


def recover_bag(path, out) -> tuple[Path, McapScan]:
    """Rewrite a bag cut short (see :func:`open_reader`) as a whole new bag ``out`` (a rosbag2 directory with its
    summary, index and metadata.yaml): every message up to the last complete chunk, same topics, types, offered
    QoS (the contract's where the cut bag stored none) and log times. ``out`` must not exist; the cut bag is left as
    it is."""
    p, _ = _resolve(path)
    f = _storage_file(p)
    if f is None or f.suffix != ".mcap":
        raise BagError(f"{p}: no .mcap file to recover")
    out = Path(out)
    if out.exists():
        raise BagError(f"{out}: exists already, not overwriting")
    try:
        scan = scan_mcap(f)
    except OSError as exc:
        raise BagError(f"{f}: cannot read: {exc.strerror or exc}") from None
    if not scan.channels:
        raise BagError(f"{f}: nothing to recover ({scan.describe()}, no channel)")
    reader = ScannedReader(scan)
    w = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    try:
        w.open()
    except Exception as exc:  # noqa: BLE001 - rosbags' WriterError or an OSError
        raise BagError(f"{out}: cannot create the bag: {exc}") from None
    try:
        conns = {}
        for c in reader.connections:
            conns[c.id] = w.add_connection(c.topic, c.msgtype, typestore=reader.typestore,
                                           serialization_format=c.ext.serialization_format,
                                           offered_qos_profiles=contract_qos_profiles(
                                               c.topic, c.ext.offered_qos_profiles))
        for c, t, raw in reader.messages():
            w.write(conns[c.id], t, raw)
        w.close()
    except BaseException:
        w.abort()
        raise
    return out, scan

