"""The SampleBlock's CDR bytes (``hexapod_msgs/SampleBlock``, CONTRACT.md), encoded and decoded with numpy.

:func:`encode_sample_block` writes byte for byte what rosbags' ``serialize_cdr`` writes; :func:`decode_sample_block`
and :func:`sample_block_info` read it back (checked against rosbags' deserializer in the tests).
"""
from __future__ import annotations

import struct
from functools import lru_cache

import numpy as np

from hexapod_ros.io.bags.errors import BagError

__all__ = ["encode_sample_block", "decode_sample_block", "sample_block_info"]

_NS = 1_000_000_000


def _align(off: int, n: int) -> int:
    return off + (-off) % n


def _cdr_string(buf: bytearray, s: str) -> None:
    """Append a CDR string (aligned uint32 length including the NUL, bytes, NUL); offsets are relative to the
    byte after the 4-byte encapsulation header, which ``buf`` starts with."""
    b = s.encode()
    buf += b"\0" * ((-(len(buf) - 4)) % 4)
    buf += struct.pack("<I", len(b) + 1) + b + b"\0"


@lru_cache(maxsize=64)
def _block_template(frame_id: str, sample_rate: float, channels: tuple, units: tuple):
    """Bytes of a SampleBlock from frame_id to first_index (exclusive), for stamps at bytes 4..12."""
    buf = bytearray(b"\x00\x01\x00\x00") + bytearray(8)     # CDR little endian, then sec, nanosec
    _cdr_string(buf, frame_id)
    buf += b"\0" * ((-(len(buf) - 4)) % 8)
    buf += struct.pack("<d", sample_rate)
    for seq in (channels, units):
        buf += b"\0" * ((-(len(buf) - 4)) % 4)
        buf += struct.pack("<I", len(seq))
        for s in seq:
            _cdr_string(buf, s)
    buf += b"\0" * ((-(len(buf) - 4)) % 8)                  # uint64 first_index
    # first_index (8) then the uint32 length: the float64s start 8-aligned only after 4 bytes of padding
    return bytes(buf[12:]), len(buf)


_STAMP = struct.Struct("<iI")
_FI_LEN = struct.Struct("<QI")


def encode_sample_block(stamp_ns: int, frame_id: str, sample_rate: float, channels, units, first_index: int,
                        data: np.ndarray) -> bytes:
    """CDR bytes of one SampleBlock (little endian), byte for byte what rosbags' ``serialize_cdr`` writes."""
    meta, end = _block_template(frame_id, float(sample_rate), tuple(channels), tuple(units))
    flat = np.ascontiguousarray(data, dtype="<f8").reshape(-1)
    sec, nsec = divmod(int(stamp_ns), _NS)
    if not -2**31 <= sec < 2**31:
        raise BagError(f"stamp {stamp_ns} ns is out of the range of builtin_interfaces/Time (int32 seconds)")
    # after first_index (8) and the length (4), the float64s are 8-aligned (no padding for an empty sequence)
    pad = b"\0" * ((-(end + 12 - 4)) % 8) if flat.size else b""
    return b"".join((b"\x00\x01\x00\x00", _STAMP.pack(sec, nsec), meta, _FI_LEN.pack(int(first_index), flat.size),
                     pad, flat.tobytes()))


class _CdrError(Exception):
    pass


def _parse_block(raw) -> tuple:
    """Parse a SampleBlock CDR message: (stamp_ns, frame_id, sample_rate, channels, units, first_index, n_values,
    data_offset, meta_end, endian) where ``raw[12:meta_end]`` are the bytes from frame_id to first_index."""
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise _CdrError("not a plain CDR message (encapsulation header)")
    e = "<" if raw[1] == 1 else ">"
    size = len(raw)

    def need(off, n):
        if off + n > size:
            raise _CdrError(f"message ends at byte {size}, field needs bytes {off}..{off + n}")

    def string(off):
        off = 4 + _align(off - 4, 4)
        need(off, 4)
        (n,) = struct.unpack_from(e + "I", raw, off)
        need(off + 4, n)
        if n == 0 or raw[off + 3 + n] != 0:
            raise _CdrError("string without its terminating NUL")
        return bytes(raw[off + 4: off + 3 + n]).decode(), off + 4 + n

    need(4, 8)
    sec, nsec = struct.unpack_from(e + "iI", raw, 4)
    frame_id, off = string(12)
    off = 4 + _align(off - 4, 8)
    need(off, 8)
    (rate,) = struct.unpack_from(e + "d", raw, off)
    off += 8
    seqs = []
    for _ in range(2):
        off = 4 + _align(off - 4, 4)
        need(off, 4)
        (count,) = struct.unpack_from(e + "I", raw, off)
        off += 4
        if count > size:
            raise _CdrError("string sequence longer than the message")
        items = []
        for _ in range(count):
            s, off = string(off)
            items.append(s)
        seqs.append(tuple(items))
    meta_end = 4 + _align(off - 4, 8)
    need(meta_end, 12)
    fi, n = struct.unpack_from(e + "QI", raw, meta_end)
    doff = 4 + _align(meta_end + 12 - 4, 8)
    if n and doff + 8 * n > size:
        raise _CdrError(f"data of {n} float64 runs past the end of the message ({size} bytes)")
    return sec * _NS + nsec, frame_id, rate, seqs[0], seqs[1], fi, n, doff, meta_end, e


def decode_sample_block(raw) -> dict:
    """Decode one SampleBlock from its CDR bytes with numpy: a dict of the fields, ``stamp_ns`` for the header
    stamp and ``data`` as a float64 array (n, len(channels)) (a copy)."""
    try:
        stamp, frame_id, rate, ch, un, fi, n, doff, _, e = _parse_block(raw)
    except (_CdrError, struct.error, UnicodeDecodeError) as exc:
        raise BagError(f"malformed SampleBlock: {exc}") from None
    flat = np.frombuffer(raw, dtype=e + "f8", count=n, offset=doff).astype(np.float64) if n else np.empty(0)
    c = len(ch)
    if c == 0 or n % c:
        raise BagError(f"malformed SampleBlock: {n} values is not a whole number of rows of {c} channels")
    return {"stamp_ns": stamp, "frame_id": frame_id, "sample_rate": rate, "channels": ch, "units": un,
            "first_index": fi, "data": flat.reshape(-1, c)}


def sample_block_info(raw) -> tuple[int, int, int] | None:
    """``(first_index, samples, stamp_ns)`` of a SampleBlock's CDR bytes; None when it does not parse or does not
    hold a whole number of rows (the reader skips such a block, naming it)."""
    try:
        parsed = _parse_block(raw)
    except Exception:  # noqa: BLE001 - malformed bytes of any kind
        return None
    channels, values = len(parsed[3]), int(parsed[6])
    if not channels or values % channels:
        return None
    return int(parsed[5]), values // channels, int(parsed[0])
