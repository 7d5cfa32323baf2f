"""Splitting a recording into its experiments: :func:`segment_experiments` gives :class:`ExperimentRecord` s.

Each has the two streams sliced from TRIGGER to END (times in seconds relative to TRIGGER, from the block stamps and
the sample rate; nothing is resampled or transformed), its edges by stream, the measured-pose slice and the IMU
slice. A stream with an edge for the experiment (the wrench, the measured pose) is sliced and timed by its sample
index, t = (index - sample_index + fraction) / sample_rate (the edge lies ``fraction`` samples before
``sample_index``, at the experiment's TRIGGER); an edge more than one sample away from where the stamps put the
TRIGGER is a warning naming the experiment and both indices.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from hexapod_ros.contract import (ABORT, END, KIND_NAMES, MEASURED_POSE_TOPIC, REQUIRED_DESIGN_KEYS, SETPOINT_TOPIC,
                                  START, TRIGGER, TRIGGER_EDGE_TOPIC, WRENCH_TOPIC)
from hexapod_ros.io.bags.codec import _NS
from hexapod_ros.io.bags.errors import BagError
from hexapod_ros.io.bags.recording import Recording
from hexapod_ros.io.bags.streams import ImuStream, Stream, TriggerEdge, _block_starts, _sample_stamps, _sample_times

__all__ = ["StreamSlice", "ImuSlice", "ExperimentRecord", "segment_experiments"]


@dataclass
class StreamSlice:
    """One stream within one experiment: ``t`` (m,) s relative to TRIGGER, ``data`` (m, c), ``index`` (m,),
    ``gaps`` ``(first_missing_index, n_missing)`` due inside the experiment, ``gap_t`` their times (s, rel.
    TRIGGER)."""
    topic: str
    sample_rate: float
    channels: tuple
    units: tuple
    frame_id: str
    t: np.ndarray
    data: np.ndarray
    index: np.ndarray
    gaps: list = field(default_factory=list)
    gap_t: list = field(default_factory=list)
    alignment: str = "stamps"   # how ``t`` was found: "stamps" or "trigger_edge:<stream>" (from the sample index)


@dataclass
class ImuSlice:
    """The IMU samples of one experiment: ``t`` (m,) s relative to TRIGGER (from their stamps), specific force
    ``linear_acceleration`` and ``angular_velocity`` (m, 3) in ``imu`` axes, ``sample_rate`` of the stream."""
    t: np.ndarray
    linear_acceleration: np.ndarray
    angular_velocity: np.ndarray
    sample_rate: float


@dataclass
class ExperimentRecord:
    """One finished experiment: the design, its event times (ns) and the two streams from TRIGGER to END."""
    experiment_id: str
    design: dict
    start_ns: int
    trigger_ns: int
    end_ns: int
    setpoint: StreamSlice
    wrench: StreamSlice
    sample_rate: float          # the design's (setpoint) sample rate
    ramp_in_s: float
    ramp_out_s: float
    periods: int                # P
    period_samples: int         # N
    period_s: float             # N / sample_rate
    excitation_start_ns: int    # trigger + ramp_in_s: sample 0 of period 0
    edges: dict = field(default_factory=dict)   # stream -> the TriggerEdge of this experiment (contract v2)
    measured: StreamSlice | None = None         # /hexapod/measured_pose from TRIGGER to END, if the bag has it
    imu: ImuSlice | None = None                 # /imu/data from TRIGGER to END, if the bag has it

    @property
    def excitation_start_s(self) -> float:
        """Start of period 0 in seconds relative to TRIGGER (= ramp_in_s)."""
        return self.ramp_in_s

    @property
    def streams(self) -> dict:
        return {self.setpoint.topic: self.setpoint, self.wrench.topic: self.wrench}


def _design(text: str, eid: str, where: str) -> dict:
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BagError(f"{where}: experiment {eid!r}: design_json on START is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise BagError(f"{where}: experiment {eid!r}: design_json is not a JSON object")
    for k in REQUIRED_DESIGN_KEYS:
        if k not in d:
            raise BagError(f"{where}: experiment {eid!r}: design_json misses the required key {k!r}")

    def num(k, positive):
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
                (v <= 0 if positive else v < 0):
            raise BagError(f"{where}: experiment {eid!r}: design_json key {k!r} must be a "
                           f"{'positive' if positive else 'non-negative'} number, got {v!r}")
        return v

    num("sample_rate", True)
    num("ramp_in_s", False)
    num("ramp_out_s", False)
    for k in ("period_samples", "periods"):
        if isinstance(d[k], bool) or not isinstance(d[k], int) or d[k] < 1:
            raise BagError(f"{where}: experiment {eid!r}: design_json key {k!r} must be a positive whole number, "
                           f"got {d[k]!r}")
    for k in ("excited_lines", "dofs"):
        if not isinstance(d[k], list):
            raise BagError(f"{where}: experiment {eid!r}: design_json key {k!r} must be a list, got {d[k]!r}")
    return d


def _slice(s: Stream, t0_ns: int, t1_ns: int, trigger_ns: int) -> StreamSlice:
    """The samples due in [t0 - half a sample, t1 + half a sample]."""
    half = 0.5 * _NS / s.sample_rate
    starts = _block_starts(s)
    last_stamp = s.block_stamps_ns + np.rint((s.block_lengths - 1) * (_NS / s.sample_rate)).astype(np.int64)
    b0 = int(np.searchsorted(last_stamp, t0_ns - half, side="left"))
    b1 = int(np.searchsorted(s.block_stamps_ns, t1_ns + half, side="right"))
    if b1 <= b0:
        e = np.empty(0)
        return StreamSlice(s.topic, s.sample_rate, s.channels, s.units, s.frame_id, e, s.data[:0],
                           s.index[:0], [], [])
    stamps = _sample_stamps(s, b0, b1)
    a = int(np.searchsorted(stamps, t0_ns - half, side="left"))
    b = int(np.searchsorted(stamps, t1_ns + half, side="right"))
    t = _sample_times(s, trigger_ns, b0, b1)[a:b]
    lo, hi = starts[b0] + a, starts[b0] + b
    gaps, gap_t = [], []
    for g, gs in zip(s.gaps, s.gap_stamps_ns):
        if t0_ns - half <= gs <= t1_ns + half:
            gaps.append(g)
            gap_t.append((gs - trigger_ns) * 1e-9)
    return StreamSlice(s.topic, s.sample_rate, s.channels, s.units, s.frame_id, t, s.data[lo:hi], s.index[lo:hi],
                       gaps, gap_t)


def _slice_by_edge(s: Stream, edge: TriggerEdge, duration_ns: int) -> StreamSlice:
    """The samples of ``s`` in [-half a sample, duration + half a sample] relative to the edge, their times from
    the sample index: t = (index - sample_index + fraction) / sample_rate (the edge is ``fraction`` samples before
    ``sample_index``, CONTRACT.md "Optional topics")."""
    fs = s.sample_rate
    t_all = (s.index - np.int64(edge.sample_index)).astype(np.float64) / fs + edge.fraction / fs
    lo = int(np.searchsorted(t_all, -0.5 / fs, side="left"))
    hi = int(np.searchsorted(t_all, duration_ns * 1e-9 + 0.5 / fs, side="right"))
    i_lo = edge.sample_index - 1
    i_hi = edge.sample_index + int(math.ceil(duration_ns * 1e-9 * fs)) + 1
    gaps, gap_t = [], []
    for g in s.gaps:
        if i_lo <= g[0] <= i_hi:
            gaps.append(g)
            gap_t.append((g[0] - edge.sample_index + edge.fraction) / fs)
    return StreamSlice(s.topic, fs, s.channels, s.units, s.frame_id, t_all[lo:hi], s.data[lo:hi], s.index[lo:hi],
                       gaps, gap_t, f"trigger_edge:{s.topic}")


def _index_at(s: Stream, when_ns: int) -> float | None:
    """The (fractional) sample index the stamps of ``s`` give for the time ``when_ns`` (nearest sample's stamp
    plus the offset times the rate), None for an empty stream."""
    if s.index.size == 0:
        return None
    st = s.sample_stamps_ns()
    k = int(np.clip(np.searchsorted(st, when_ns), 0, st.size - 1))
    if k > 0 and abs(st[k - 1] - when_ns) < abs(st[k] - when_ns):
        k -= 1
    return float(s.index[k]) + (when_ns - int(st[k])) * 1e-9 * s.sample_rate


def _aligned_slice(s: Stream, edge, trigger_ns: int, end_ns: int, eid: str, where: str, warn: list) -> StreamSlice:
    """By the experiment's trigger edge on this stream when there is one (checked against the stamps: more than
    one sample apart is a warning with both values), else by stamps."""
    if edge is None:
        return _slice(s, trigger_ns, end_ns, trigger_ns)
    by_stamps = _index_at(s, trigger_ns)
    by_edge = edge.sample_index - edge.fraction
    if by_stamps is not None and abs(by_edge - by_stamps) > 1.0:
        warn.append(f"{where}: experiment {eid!r}: {TRIGGER_EDGE_TOPIC} puts its TRIGGER at {s.topic} sample "
                    f"{by_edge:.3f} (index from the edge), its stamps at sample {by_stamps:.3f} (index from the "
                    f"stamps): {by_edge - by_stamps:+.3f} samples ({(by_edge - by_stamps) / s.sample_rate * 1e3:+.3f}"
                    " ms) apart; aligned by the edge")
    return _slice_by_edge(s, edge, end_ns - trigger_ns)


def _imu_slice(imu: ImuStream | None, trigger_ns: int, end_ns: int) -> ImuSlice | None:
    if imu is None:
        return None
    half = 0.5 * _NS / imu.sample_rate
    a = int(np.searchsorted(imu.stamps_ns, trigger_ns - half, side="left"))
    b = int(np.searchsorted(imu.stamps_ns, end_ns + half, side="right"))
    if b <= a:
        return None
    return ImuSlice((imu.stamps_ns[a:b] - np.int64(trigger_ns)).astype(np.float64) * 1e-9,
                    imu.linear_acceleration[a:b], imu.angular_velocity[a:b], imu.sample_rate)


def segment_experiments(recording: Recording, warnings: list | None = None) -> list[ExperimentRecord]:
    """The finished experiments of a recording, in TRIGGER order. Aborted, unfinished or out-of-order experiments
    are skipped with a warning (appended to ``warnings``, default ``recording.warnings``). A design_json that is
    not JSON or misses a required key is a :class:`BagError` naming the experiment and the key."""
    where = str(recording.path)
    warn = recording.warnings if warnings is None else warnings
    for t in (SETPOINT_TOPIC, WRENCH_TOPIC):
        if t not in recording.streams:
            raise BagError(f"{where}: missing contract topic {t}: cannot segment the experiments")
    sp, wr = recording.streams[SETPOINT_TOPIC], recording.streams[WRENCH_TOPIC]
    per_id: dict[str, list] = {}
    for ev in recording.events:
        if ev[2] in KIND_NAMES:
            per_id.setdefault(ev[1], []).append(ev)
    out = []
    for eid, evs in per_id.items():
        kinds = [e[2] for e in evs]
        names = " ".join(KIND_NAMES[k] for k in kinds)
        if ABORT in kinds:
            warn.append(f"{where}: experiment {eid!r} was aborted ({names}): skipped")
            continue
        if kinds != [START, TRIGGER, END]:
            if kinds[:2] == [START, TRIGGER] and END not in kinds:
                warn.append(f"{where}: experiment {eid!r} is unfinished (no END): skipped")
            else:
                warn.append(f"{where}: experiment {eid!r} has events {names}, expected START TRIGGER END: skipped")
            continue
        (start_ns, _, _, dj), (trigger_ns, *_), (end_ns, *_) = evs
        d = _design(dj, eid, where)
        rate = float(d["sample_rate"])
        ramp_in, ramp_out = float(d["ramp_in_s"]), float(d["ramp_out_s"])
        P, N = int(d["periods"]), int(d["period_samples"])
        if abs(rate - sp.sample_rate) > 1e-9 * rate:
            warn.append(f"{where}: experiment {eid!r}: design sample_rate {rate} Hz but {SETPOINT_TOPIC} is "
                        f"sampled at {sp.sample_rate} Hz")
        edges = {}
        for e in recording.trigger_edges:
            if e.experiment_id == eid:
                if e.stream in edges:
                    warn.append(f"{where}: experiment {eid!r}: more than one {TRIGGER_EDGE_TOPIC} edge on "
                                f"{e.stream}: using the first (sample {edges[e.stream].sample_index})")
                    continue
                edges[e.stream] = e
        for stream in edges:
            if stream not in (WRENCH_TOPIC, MEASURED_POSE_TOPIC):
                warn.append(f"{where}: experiment {eid!r}: a {TRIGGER_EDGE_TOPIC} edge on {stream!r}, which is "
                            f"not {WRENCH_TOPIC} or {MEASURED_POSE_TOPIC}: not used")
        ssp = _slice(sp, trigger_ns, end_ns, trigger_ns)
        swr = _aligned_slice(wr, edges.get(WRENCH_TOPIC), trigger_ns, end_ns, eid, where, warn)
        mp = recording.streams.get(MEASURED_POSE_TOPIC)
        smp = None if mp is None else _aligned_slice(mp, edges.get(MEASURED_POSE_TOPIC), trigger_ns, end_ns, eid,
                                                     where, warn)
        expected = round(ramp_in * rate) + P * N + round(ramp_out * rate)
        lost = sum(g[1] for g in ssp.gaps)
        if ssp.index.size + lost != expected:
            warn.append(f"{where}: experiment {eid!r}: {SETPOINT_TOPIC} has {ssp.index.size} samples"
                        f"{f' (+{lost} lost)' if lost else ''} between TRIGGER and END, the design plays "
                        f"{expected} (ramps {ramp_in} + {ramp_out} s, {P} x {N})")
        if swr.index.size == 0:
            warn.append(f"{where}: experiment {eid!r}: no {WRENCH_TOPIC} samples between TRIGGER and END")
        out.append(ExperimentRecord(eid, d, start_ns, trigger_ns, end_ns, ssp, swr, rate, ramp_in, ramp_out, P, N,
                                    N / rate, trigger_ns + round(ramp_in * _NS), edges,
                                    smp if smp is not None and smp.index.size else None,
                                    _imu_slice(recording.imu, trigger_ns, end_ns)))
    out.sort(key=lambda r: r.trigger_ns)
    return out
