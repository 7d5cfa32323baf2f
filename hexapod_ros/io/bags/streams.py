"""The streams of a recording: :class:`Stream` (a SampleBlock topic), :class:`ImuStream`, :class:`TriggerEdge`,
and the timing checks of a stream (gaps in ``first_index``, stamps against ``first_index / sample_rate``, pauses).

Lost samples are never filled: they are listed in ``Stream.gaps`` and in the recording's warnings (time and size).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.contract import IMU_FRAME, IMU_TOPIC
from hexapod_ros.io.bags.codec import _NS

__all__ = ["Stream", "ImuStream", "TriggerEdge", "IMU_IRREGULAR_SHARE", "MAX_WARNINGS_PER_KIND"]


@dataclass
class Stream:
    """One SampleBlock topic, its blocks in ``first_index`` order.

    ``first_index``, ``block_stamps_ns``, ``block_lengths`` (b,) int64 per block; ``data`` (n, c) float64 and
    ``index`` (n,) int64 per sample; ``gaps`` ``(first_missing_index, n_missing)`` with ``gap_stamps_ns`` the
    time the first missing sample was due; ``pauses`` ``(first_index, seconds)`` where the stamps jump ahead of
    the sample count (the stream paused without losing samples: the contract lets the streams pause between
    experiments, so a pause is not a warning; the sample times use each block's own stamp)."""
    topic: str
    sample_rate: float
    channels: tuple
    units: tuple
    frame_id: str
    first_index: np.ndarray
    block_stamps_ns: np.ndarray
    block_lengths: np.ndarray
    data: np.ndarray
    index: np.ndarray
    gaps: list = field(default_factory=list)
    gap_stamps_ns: list = field(default_factory=list)
    pauses: list = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return int(self.index.size)

    def sample_stamps_ns(self) -> np.ndarray:
        """(n,) int64 time of each sample: its block's stamp plus its offset in the block / sample_rate."""
        return _sample_stamps(self, 0, self.block_lengths.size)

    def times(self, origin_ns: int = 0) -> np.ndarray:
        """(n,) float64 seconds of each sample relative to ``origin_ns``."""
        return _sample_times(self, origin_ns, 0, self.block_lengths.size)


def _block_starts(s: Stream) -> np.ndarray:
    starts = np.zeros(s.block_lengths.size + 1, dtype=np.int64)
    np.cumsum(s.block_lengths, out=starts[1:])
    return starts


def _sample_times(s: Stream, origin_ns: int, b0: int, b1: int) -> np.ndarray:
    lengths = s.block_lengths[b0:b1]
    rel = (s.block_stamps_ns[b0:b1] - np.int64(origin_ns)).astype(np.float64) * 1e-9
    within = s.index[_block_starts(s)[b0]:_block_starts(s)[b1]] - np.repeat(s.first_index[b0:b1], lengths)
    return np.repeat(rel, lengths) + within / s.sample_rate


def _sample_stamps(s: Stream, b0: int, b1: int) -> np.ndarray:
    lengths = s.block_lengths[b0:b1]
    starts = _block_starts(s)
    within = s.index[starts[b0]:starts[b1]] - np.repeat(s.first_index[b0:b1], lengths)
    return np.repeat(s.block_stamps_ns[b0:b1], lengths) + np.rint(within * (_NS / s.sample_rate)).astype(np.int64)


@dataclass(frozen=True)
class TriggerEdge:
    """One ``/hexapod/trigger_edge`` message: the edge of ``experiment_id`` lies in (t(sample_index - 1),
    t(sample_index)] of ``stream``, ``fraction`` samples before ``sample_index`` (0 when unknown);
    ``stamp_ns`` the edge's time on the bag's clock."""
    stamp_ns: int
    experiment_id: str
    stream: str
    sample_index: int
    fraction: float


@dataclass
class ImuStream:
    """The accepted ``/imu/data`` samples (frame ``imu``, regular stamps), in stamp order: ``stamps_ns`` (n,),
    ``linear_acceleration`` (n, 3) specific force m/s^2, ``angular_velocity`` (n, 3) rad/s, both in ``imu`` axes;
    ``sample_rate`` from the median stamp interval; ``gaps`` ``(after_sample, n_missing)``."""
    stamps_ns: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray
    sample_rate: float
    gaps: list = field(default_factory=list)


#: an IMU stream is refused when more than this share of its stamp intervals is off a whole number of median
#: intervals by more than a quarter of one (a driver that stamps on arrival, not at the sample time)
IMU_IRREGULAR_SHARE = 0.01


def _imu_stream(where: str, samples: list, warnings: list) -> ImuStream | None:
    """The accepted IMU samples ``(stamp_ns, frame_id, acc (3,), gyro (3,))``: messages in another frame than
    ``imu`` are refused, and the whole stream when its stamps are not at a regular rate (warnings say why)."""
    if not samples:
        return None
    wrong = [sm for sm in samples if sm[1] != IMU_FRAME]
    if wrong:
        frames = sorted({sm[1] for sm in wrong})
        warnings.append(f"{where}: {IMU_TOPIC}: {len(wrong)} of {len(samples)} messages refused: frame_id "
                        f"{frames}, the contract says {IMU_FRAME!r}")
    ok = sorted((sm for sm in samples if sm[1] == IMU_FRAME), key=lambda sm: sm[0])
    if len(ok) < 3:
        if ok:
            warnings.append(f"{where}: {IMU_TOPIC}: refused: only {len(ok)} message(s) in frame {IMU_FRAME!r}, no rate")
        return None
    st = np.array([sm[0] for sm in ok], dtype=np.int64)
    dt = np.diff(st).astype(np.float64)
    med = float(np.median(dt))
    if not med > 0:
        warnings.append(f"{where}: {IMU_TOPIC}: refused: its stamps do not advance (median interval {med:g} ns)")
        return None
    k = np.rint(dt / med)
    off = np.abs(dt - k * med) > 0.25 * med
    bad = off | (k < 1)
    if bad.mean() > IMU_IRREGULAR_SHARE:
        i = int(np.argmax(bad))
        warnings.append(f"{where}: {IMU_TOPIC}: refused: not at a regular rate ({int(bad.sum())} of {dt.size} "
                        f"stamp intervals off a whole number of the median {med * 1e-6:.4g} ms by more than a "
                        f"quarter, the first {dt[i] * 1e-6:.4g} ms after message {i}); its samples are not used")
        return None
    keep = np.concatenate(([True], ~bad))
    gaps = [(int(i), int(k[i] - 1)) for i in np.flatnonzero((k > 1) & ~bad)]
    if gaps:
        warnings.append(f"{where}: {IMU_TOPIC}: {len(gaps)} gap(s), {sum(g[1] for g in gaps)} samples lost")
    acc = np.array([sm[2] for sm in ok], dtype=np.float64)[keep]
    gyro = np.array([sm[3] for sm in ok], dtype=np.float64)[keep]
    return ImuStream(st[keep], acc, gyro, _NS / med, gaps)


def _fmt_t(ns: int, t0: int | None) -> str:
    return f"t={(ns - t0) * 1e-9:.6f} s" if t0 is not None else f"stamp {ns} ns"

#: Warnings of one kind (gaps, stamps going back) given one by one per stream; the rest are summed up in one line.
MAX_WARNINGS_PER_KIND = 5


def _check_timing(s: Stream, warnings: list, t0: int | None) -> None:
    """Gaps in first_index, stamps that disagree with first_index / sample_rate, pauses."""
    fi, st, n = s.first_index, s.block_stamps_ns, s.block_lengths
    if fi.size < 2:
        return
    period = _NS / s.sample_rate
    missing = fi[1:] - (fi[:-1] + n[:-1])                       # >= 0 (overlaps were rejected)
    dt = (st[1:] - st[:-1]).astype(np.float64)
    expect = (fi[1:] - fi[:-1]) * period
    off = dt - expect                                           # > 0: stamps ahead of the count
    gaps = np.flatnonzero(missing > 0)
    for k in gaps:
        first = int(fi[k] + n[k])
        due = int(st[k] + round(n[k] * period))
        s.gaps.append((first, int(missing[k])))
        s.gap_stamps_ns.append(due)
        if len(s.gaps) <= MAX_WARNINGS_PER_KIND:
            warnings.append(f"{s.topic}: gap of {int(missing[k])} samples ({missing[k] / s.sample_rate:.6g} s) "
                            f"from index {first} at {_fmt_t(due, t0)}: lost samples, not filled")
    if gaps.size > MAX_WARNINGS_PER_KIND:
        rest = gaps[MAX_WARNINGS_PER_KIND:]
        warnings.append(f"{s.topic}: and {rest.size} more gaps ({int(missing[rest].sum())} samples lost in all, "
                        f"the last from index {int(fi[rest[-1]] + n[rest[-1]])}): lost samples, not filled")
    # stamps going back against the count by more than a sample
    back = np.flatnonzero(off < -period)
    for k in back[:MAX_WARNINGS_PER_KIND]:
        warnings.append(f"{s.topic}: stamps disagree with first_index / sample_rate: block at first_index "
                        f"{fi[k + 1]} ({_fmt_t(st[k + 1], t0)}) is stamped {-off[k] * 1e-9:.6g} s "
                        f"({-off[k] / period:.3g} samples) earlier than the previous block and the count give")
    if back.size > MAX_WARNINGS_PER_KIND:
        warnings.append(f"{s.topic}: and {back.size - MAX_WARNINGS_PER_KIND} more blocks stamped earlier than the "
                        "previous block and the count give (a wrong sample_rate?)")
    for k in np.flatnonzero(off > period):
        s.pauses.append((int(fi[k + 1]), float(off[k] * 1e-9)))
    # slow drift within runs without gaps or pauses: stamps vs the run's first stamp + count / rate
    breaks = np.flatnonzero((missing > 0) | (off > period) | (off < -period)) + 1
    worst, where = 0.0, None
    for a, b in zip(np.concatenate(([0], breaks)), np.concatenate((breaks, [fi.size]))):
        if b - a < 2:
            continue
        dev = (st[a:b] - st[a]).astype(np.float64) - (fi[a:b] - fi[a]) * period
        k = int(np.argmax(np.abs(dev)))
        if abs(dev[k]) > worst:
            worst, where = abs(dev[k]), a + k
    if worst > period:
        warnings.append(f"{s.topic}: stamps disagree with first_index / sample_rate by up to {worst * 1e-9:.6g} s "
                        f"({worst / period:.3g} samples) at first_index {fi[where]} ({_fmt_t(st[where], t0)}): "
                        "the sample clock drifts from the stamps' clock")

