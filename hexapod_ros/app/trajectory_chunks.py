"""A planned trajectory delivered in chunks (``/hexapod/actuator_trajectory``), so that no message is large.

The paper's 202 s trajectory at 1 kHz is 202,001 samples of six lengths and six speeds: 19 MB in one message,
which rmw_fastrtps fragments into some 300 UDP datagrams and which a transient-local topic would keep for every
late joiner. The planner sends it as consecutive messages of at most ``CHUNK_S`` seconds of samples (about 1 MB),
each carrying the whole trajectory's id, rate, stamp (sample 0 due) and limits digest, plus ``first_sample`` (the
chunk's first sample in the trajectory) and ``total_samples`` (N of the whole); ``total_samples`` 0 is a trajectory
in one message, as before. The topic is volatile: a bridge that starts later never gets an old trajectory.

:class:`TrajectoryAssembler` (the bridge's side) joins the chunks of one trajectory in order and hands the whole on
(the bridge then checks it as any other); a chunk out of order, a chunk whose header differs from its first's, or
sizes that do not add up refuse that trajectory with the reason. ROS-free: the node passes the message's fields.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["CHUNK_S", "MAX_CHUNKS", "chunk_spans", "Chunk", "TrajectoryAssembler"]

#: seconds of samples in one chunk (at 1 kHz: 10,000 samples, 0.96 MB of lengths and speeds)
CHUNK_S = 10.0
#: the most chunks a trajectory is split into (longer chunks beyond it); the topic's depth holds them all
MAX_CHUNKS = 200


def chunk_spans(n_samples: int, sample_rate: float, chunk_s: float = CHUNK_S) -> list[tuple[int, int]]:
    """``[(first, count), ...]`` covering ``n_samples`` in order: ``chunk_s`` of samples each (at most
    :data:`MAX_CHUNKS` chunks), the last one shorter."""
    n = int(n_samples)
    if n <= 0:
        return [(0, 0)]
    size = max(1, int(round(chunk_s * sample_rate)), math.ceil(n / MAX_CHUNKS))
    return [(a, min(size, n - a)) for a in range(0, n, size)]


@dataclass
class Chunk:
    """The fields of one ``ActuatorTrajectory`` message the assembler needs (``lengths``/``velocities`` flat)."""
    trajectory_id: str
    sample_rate: float
    stamp_ns: int
    actuators: tuple
    limits_digest: str
    frame_id: str
    first_sample: int
    total_samples: int
    lengths: np.ndarray
    velocities: np.ndarray


@dataclass
class _Pending:
    head: Chunk
    lengths: list = field(default_factory=list)
    velocities: list = field(default_factory=list)
    have: int = 0


class TrajectoryAssembler:
    """Joins chunks into whole trajectories. :meth:`add` returns ``(whole, refusals)``: the whole :class:`Chunk`
    (``first_sample`` 0, ``total_samples`` N) once its last chunk came (else None), and the ``(trajectory_id,
    reason)`` of the trajectories refused by this chunk (a bad chunk; one left incomplete by the next trajectory's
    start). ``max_samples`` bounds what is buffered."""

    def __init__(self, max_samples: int):
        self.max_samples = int(max_samples)
        self._pending: _Pending | None = None

    def add(self, c: Chunk):
        refusals = []
        p = self._pending
        if p is not None and p.head.trajectory_id != c.trajectory_id:  # the next trajectory: this one is lost
            refusals.append((p.head.trajectory_id, f"incomplete: {p.have} of {p.head.total_samples} samples came "
                                                   "before the next trajectory"))
            p = self._pending = None
        if c.total_samples == 0 and c.first_sample == 0:  # a trajectory in one message
            return c, refusals
        why = self._check(c, p)
        if why is not None:
            self._pending = None
            return None, refusals + [(c.trajectory_id, why)]
        if p is None:
            p = self._pending = _Pending(c)
        p.lengths.append(np.asarray(c.lengths, dtype=float))
        p.velocities.append(np.asarray(c.velocities, dtype=float))
        p.have += len(c.lengths) // 6
        if p.have < c.total_samples:
            return None, refusals
        self._pending = None
        h = p.head
        return Chunk(h.trajectory_id, h.sample_rate, h.stamp_ns, h.actuators, h.limits_digest, h.frame_id, 0,
                     h.total_samples, np.concatenate(p.lengths), np.concatenate(p.velocities)), refusals

    def _check(self, c: Chunk, p: _Pending | None) -> str | None:
        n = len(c.lengths)
        if n % 6 or len(c.velocities) != n or n == 0:
            return f"chunk at sample {c.first_sample}: {n} lengths and {len(c.velocities)} speeds, not 6 per sample"
        if not 0 < c.total_samples <= self.max_samples:
            return f"total_samples {c.total_samples}: expected 1 to {self.max_samples}"
        expect = 0 if p is None else p.have
        if c.first_sample != expect:
            return f"chunk at sample {c.first_sample} where sample {expect} was due (a chunk lost or out of order)"
        if c.first_sample + n // 6 > c.total_samples:
            return f"chunk at sample {c.first_sample} of {n // 6} samples runs past total_samples {c.total_samples}"
        if p is not None and (c.sample_rate, c.stamp_ns, tuple(c.actuators), c.limits_digest, c.frame_id) != (
                p.head.sample_rate, p.head.stamp_ns, tuple(p.head.actuators), p.head.limits_digest,
                p.head.frame_id):
            return (f"chunk at sample {c.first_sample}: its rate, stamp, actuators, digest or frame differ from "
                    "the first chunk's")
        return None
