"""One SampleBlock topic's messages into one :class:`Stream`: batched numpy decoding of the CDR bytes."""
from __future__ import annotations

import math
import struct

import numpy as np

from hexapod_ros.io.bags.codec import _NS, _CdrError, _parse_block
from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.streams import MAX_WARNINGS_PER_KIND, Stream, _check_timing, _fmt_t

__all__ = []


class _StreamBuilder:
    """Collects the SampleBlocks of one topic into one preallocated (n, c) array.

    Fast path (the bag's SampleBlock is the contract's): raw messages are batched, messages of one length are
    stacked into a (k, length) byte array and the stamps, first_index and data are taken out of fixed columns with
    numpy; a message whose frame_id/sample_rate/channels/units bytes differ from the batch's first, or that is not
    little-endian, goes through the scalar CDR parser (which reports a change mid-stream). Otherwise rosbags
    deserializes each message with the bag's own definitions.

    A message that cannot be used (malformed CDR, a value count that is not whole rows, a frame, rate, channels or
    units that differ from the topic's first block) is skipped, never the whole bag: :meth:`build` warns naming
    the topic and the message, and its samples become a gap in first_index (lost samples, left out downstream)."""

    BATCH = 2048

    def __init__(self, where: str, topic: str, capacity_blocks: int, fast: bool, deserialize):
        self.where, self.topic = where, topic
        self.fast, self.deserialize = fast, deserialize
        self.capacity_blocks = max(int(capacity_blocks), 1)
        self.meta = None            # (frame_id, rate, channels, units)
        self.c = 0
        self.buf = None
        self.pos = 0
        self.count = 0              # messages seen
        self.raws: list = []
        self.parts: list = []       # (first_index, stamp_ns, n, at) arrays of decoded batches
        self.fi, self.stamp, self.n, self.at = [], [], [], []   # blocks decoded one by one
        self.skipped: list = []     # (message number, why) of the messages skipped

    def _error(self, msg: str) -> BagError:
        return BagError(f"{self.where}: {self.topic}: {msg}")

    def _set_meta(self, meta, k: int) -> bool:
        """Take the topic's frame, rate, channels and units from its first usable block; False (the message
        skipped) for a block that has none usable or that differs from them."""
        if self.meta is None:
            frame_id, rate, ch, un = meta
            why = ("no channels" if not ch else
                   f"{len(ch)} channels {list(ch)} but {len(un)} units {list(un)}" if len(un) != len(ch) else
                   f"sample_rate {rate!r} is not a positive number" if not (rate > 0 and math.isfinite(rate))
                   else "")
            if why:
                self.skipped.append((k, why))
                return False
            self.meta, self.c = meta, len(ch)
            return True
        if meta != self.meta:
            names = ("frame_id", "sample_rate", "channels", "units")
            what = "; ".join(f"{nm} {a!r} -> {b!r}" for nm, a, b in zip(names, self.meta, meta) if a != b)
            self.skipped.append((k, f"differs from the topic's first block: {what}"))
            return False
        return True

    def _room(self, n: int, per_block: int) -> int:
        """Position of n more rows in the buffer (allocated for the topic's message count times ``per_block``
        rows, grown when needed)."""
        if self.buf is None:
            self.buf = np.empty((max(self.capacity_blocks * per_block, n), self.c), dtype=np.float64)
        elif self.pos + n > self.buf.shape[0]:
            grown = np.empty((max(2 * self.buf.shape[0], self.pos + n), self.c), dtype=np.float64)
            grown[:self.pos] = self.buf[:self.pos]
            self.buf = grown
        at = self.pos
        self.pos += n
        return at

    def _store(self, stamp: int, fi: int, flat: np.ndarray, k: int) -> None:
        c = self.c
        n = flat.size // c
        if flat.size == 0:          # an empty block carries nothing
            return
        if flat.size != n * c:
            self.skipped.append((k, f"block at first_index {fi} holds {flat.size} values, not a whole number of "
                                    f"rows of {c} channels"))
            return
        if fi >= 2**62:
            self.skipped.append((k, f"first_index {fi} is beyond 2**62"))
            return
        at = self._room(n, n)
        self.buf[at:at + n] = flat.reshape(n, c)
        self.fi.append(fi)
        self.stamp.append(stamp)
        self.n.append(n)
        self.at.append(at)

    def add(self, raw) -> None:
        self.count += 1
        if self.fast:
            self.raws.append(raw)
            if len(self.raws) >= self.BATCH:
                self._flush()
            return
        k = self.count - 1
        try:
            m = self.deserialize(raw)
            h = m.header
            meta = (h.frame_id, float(m.sample_rate), tuple(m.channels), tuple(m.units))
            stamp, fi, flat = int(h.stamp.sec) * _NS + int(h.stamp.nanosec), int(m.first_index), m.data
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
            self.skipped.append((k, f"cannot be deserialized: {' '.join(str(exc).split())}"))
            return
        if self._set_meta(meta, k):
            self._store(stamp, fi, np.asarray(flat, dtype=np.float64), k)

    def _add_scalar(self, raw, k: int) -> None:
        try:
            stamp, frame_id, rate, ch, un, fi, nv, doff, _, e = _parse_block(raw)
        except (_CdrError, struct.error, UnicodeDecodeError) as exc:
            self.skipped.append((k, f"malformed: {exc}"))
            return
        if self._set_meta((frame_id, rate, ch, un), k) and nv:
            self._store(stamp, fi, np.frombuffer(raw, e + "f8", nv, doff), k)

    def _flush(self) -> None:
        raws, self.raws = self.raws, []
        if not raws:
            return
        k0 = self.count - len(raws)
        lengths = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
        for L in np.unique(lengths):
            sel = np.flatnonzero(lengths == L)
            self._batch([raws[i] for i in sel] if sel.size < len(raws) else raws, int(L), k0 + sel)

    def _batch(self, rows: list, L: int, ks: np.ndarray) -> None:
        """Decode messages of one length L with numpy (see the class docstring)."""
        try:
            _, frame_id, rate, ch, un, _, nv, doff, meta_end, e = _parse_block(rows[0])
            usable = (self.meta is not None and (frame_id, rate, ch, un) == self.meta) or (
                self.meta is None and bool(ch) and len(un) == len(ch) and rate > 0 and math.isfinite(rate))
        except (_CdrError, struct.error, UnicodeDecodeError):
            usable = False
        if not usable:              # one by one: each skipped or kept on its own
            for raw, k in zip(rows, ks):
                self._add_scalar(raw, int(k))
            return
        self._set_meta((frame_id, rate, ch, un), int(ks[0]))
        c = self.c
        if e != "<" or nv == 0 or doff + 8 * nv != L or nv % c:
            for raw, k in zip(rows, ks):
                self._add_scalar(raw, int(k))
            return
        a = np.frombuffer(b"".join(rows), dtype=np.uint8).reshape(len(rows), L)
        ok = (a[:, 0] == 0) & (a[:, 1] == 1)
        ok &= (a[:, 12:meta_end] == a[0, 12:meta_end]).all(axis=1)
        ok &= np.ascontiguousarray(a[:, meta_end + 8:meta_end + 12]).view("<u4")[:, 0] == nv
        if not ok.all():
            for i in np.flatnonzero(~ok):
                self._add_scalar(rows[i], int(ks[i]))
            a, ks = a[ok], ks[ok]
        fi = np.ascontiguousarray(a[:, meta_end:meta_end + 8]).view("<u8")[:, 0]
        if (fi >= 2**62).any():
            for i in np.flatnonzero(fi >= 2**62):
                self.skipped.append((int(ks[i]), f"first_index {int(fi[i])} is beyond 2**62"))
            keep = fi < 2**62
            a, fi, ks = a[keep], fi[keep], ks[keep]
        m = a.shape[0]
        if m == 0:
            return
        sec = np.ascontiguousarray(a[:, 4:8]).view("<i4")[:, 0].astype(np.int64)
        nsec = np.ascontiguousarray(a[:, 8:12]).view("<u4")[:, 0].astype(np.int64)
        ns = nv // c
        at = self._room(m * ns, ns)
        self.buf[at:at + m * ns].reshape(m, nv)[...] = a[:, doff:L].view("<f8")
        self.parts.append((fi.astype(np.int64), sec * _NS + nsec, np.full(m, ns, dtype=np.int64),
                           at + ns * np.arange(m, dtype=np.int64)))

    def build(self, warnings: list, t0: int | None) -> Stream | None:
        self._flush()
        for k, why in self.skipped[:MAX_WARNINGS_PER_KIND]:
            warnings.append(f"{self.where}: {self.topic}: message {k} skipped ({why}): its samples are lost")
        if len(self.skipped) > MAX_WARNINGS_PER_KIND:
            warnings.append(f"{self.where}: {self.topic}: and {len(self.skipped) - MAX_WARNINGS_PER_KIND} more "
                            f"messages skipped (the last: message {self.skipped[-1][0]}, {self.skipped[-1][1]})")
        if self.meta is None:
            return None
        frame_id, rate, ch, un = self.meta
        parts = self.parts + [tuple(np.asarray(x, dtype=np.int64) for x in (self.fi, self.stamp, self.n, self.at))]
        fi, stamp, n, at = (np.concatenate([p[j] for p in parts]) for j in range(4))
        if fi.size == 0:
            return None
        buf = self.buf[:self.pos]
        order = np.argsort(fi, kind="stable")
        if not np.array_equal(order, np.arange(order.size)):
            fi, stamp, n, at = fi[order], stamp[order], n[order], at[order]
        # duplicates (a block written twice) are dropped with a warning; any other overlap is an error
        keep = np.ones(fi.size, dtype=bool)
        for k in np.flatnonzero(fi[1:] < (fi[:-1] + n[:-1])) + 1:
            j = k - 1
            while not keep[j]:
                j -= 1
            if fi[k] == fi[j] and n[k] == n[j] and stamp[k] == stamp[j] and np.array_equal(
                    buf[at[k]:at[k] + n[k]], buf[at[j]:at[j] + n[j]]):
                keep[k] = False
                warnings.append(f"{self.topic}: block at first_index {fi[k]} ({_fmt_t(stamp[k], t0)}) is recorded "
                                "twice; the copy is ignored")
                continue
            end_prev = fi[j] + n[j]
            raise self._error(f"blocks overlap: first_index {fi[j]}..{end_prev - 1} ({_fmt_t(stamp[j], t0)}) and "
                              f"{fi[k]}..{fi[k] + n[k] - 1} ({_fmt_t(stamp[k], t0)}) hold different samples")
        if not keep.all():
            fi, stamp, n, at = fi[keep], stamp[keep], n[keep], at[keep]
        if np.array_equal(at, np.concatenate(([0], np.cumsum(n)[:-1]))) and self.pos == int(n.sum()):
            data = buf if self.pos >= 0.9 * self.buf.shape[0] else buf.copy()   # in order: no copy
        else:
            data = np.concatenate([buf[a:a + m] for a, m in zip(at, n)])
        idx = np.repeat(fi - np.concatenate(([0], np.cumsum(n)[:-1])), n) + np.arange(int(n.sum()), dtype=np.int64)
        s = Stream(self.topic, rate, ch, un, frame_id, fi, stamp, n, data, idx)
        bad = ~np.isfinite(data).all(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            warnings.append(f"{self.where}: {self.topic}: {int(bad.sum())} samples hold NaN or infinite values "
                            f"(the first at index {int(idx[k])}): read as lost samples")
        _check_timing(s, warnings, t0)
        return s

