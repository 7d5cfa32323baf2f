"""``hexapod_msgs/SampleBlock`` on the rclpy side: build one from an (N, channels) array, and check and read one
(CONTRACT.md, "SampleBlock"); :func:`as_float64_array` is the fast path of a float64[] field."""
from __future__ import annotations

import array
import math
from typing import Sequence

import numpy as np
from hexapod_msgs.msg import SampleBlock

__all__ = ["SampleBlockError", "make_sample_block", "parse_sample_block", "as_float64_array"]


class SampleBlockError(ValueError):
    """A SampleBlock that does not hold what it should: channels, units, frame, rate or data shape."""


def as_float64_array(values) -> array.array:
    """``array('d')`` of ``values`` (any shape, flattened row-major): the fast path of a float64[] message field."""
    return array.array("d", np.ascontiguousarray(values, dtype=np.float64).ravel().tobytes())


# -------------------------------------------------------------------------------------------------- SampleBlock
def make_sample_block(stamp, frame_id: str, sample_rate: float, channels: Sequence[str], units: Sequence[str],
                      first_index: int, data):
    """A ``hexapod_msgs/SampleBlock``: ``data`` (N, len(channels)) row-major; ``stamp`` of its first sample."""
    d = np.asarray(data, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != len(channels) or len(units) != len(channels):
        raise SampleBlockError(f"data of shape {d.shape} does not fit {len(channels)} channels / {len(units)} units")
    m = SampleBlock()
    m.header.stamp = stamp
    m.header.frame_id = frame_id
    m.sample_rate = float(sample_rate)
    m.channels = list(channels)
    m.units = list(units)
    m.first_index = int(first_index)
    m.data = as_float64_array(d)
    return m


def parse_sample_block(msg, channels: Sequence[str], units: Sequence[str] | None = None,
                       frame_ids: Sequence[str] | None = None) -> np.ndarray:
    """The samples of a SampleBlock as an (N, len(channels)) array, columns in the order of ``channels``.

    The block's channels may come in any order but must be exactly ``channels`` (no duplicates, none missing or
    extra); each must carry the unit given in ``units``; ``frame_ids``, when given, lists the accepted frames;
    the sample rate must be a finite number > 0 and the data a whole number of samples. Anything else raises
    :class:`SampleBlockError` saying what is wrong.
    """
    got = list(msg.channels)
    if sorted(got) != sorted(channels) or len(set(got)) != len(got):
        missing = [c for c in channels if c not in got]
        extra = [c for c in got if c not in channels]
        dup = sorted({c for c in got if got.count(c) > 1})
        what = "; ".join(filter(None, [missing and f"missing {missing}", extra and f"unexpected {extra}",
                                       dup and f"duplicated {dup}"]))
        raise SampleBlockError(f"channels: expected {list(channels)}, got {got} ({what})")
    got_units = list(msg.units)
    if units is not None:
        if len(got_units) != len(got):
            raise SampleBlockError(f"units: expected one per channel ({len(got)}), got {len(got_units)}: {got_units}")
        want = dict(zip(channels, units))
        bad = [f"{c} in {u!r} (expected {want[c]!r})" for c, u in zip(got, got_units) if u != want[c]]
        if bad:
            raise SampleBlockError("units: " + ", ".join(bad))
    if frame_ids is not None and msg.header.frame_id not in frame_ids:
        raise SampleBlockError(f"header.frame_id: expected one of {list(frame_ids)}, got {msg.header.frame_id!r}")
    rate = float(msg.sample_rate)
    if not (math.isfinite(rate) and rate > 0):
        raise SampleBlockError(f"sample_rate: expected a finite number > 0, got {rate!r}")
    try:
        flat = np.frombuffer(msg.data, dtype=np.float64)
    except (TypeError, ValueError):
        flat = np.asarray(msg.data, dtype=np.float64).ravel()
    k = len(got)
    if flat.size % k:
        raise SampleBlockError(f"data: {flat.size} values are not a whole number of samples of {k} channels")
    d = flat.reshape(-1, k)
    return d[:, [got.index(c) for c in channels]].copy()
