"""A trajectory in chunks (app/trajectory_chunks.py): split by the planner, joined by the bridge, refused with a
reason when a chunk is lost, repeated, out of order, inconsistent or oversized."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hexapod_ros.app.trajectory_chunks import CHUNK_S, MAX_CHUNKS, Chunk, TrajectoryAssembler, chunk_spans
from hexapod_ros.contract import ACTUATOR_TRAJECTORY_TOPIC, QOS

ACT = tuple(f"a{i}" for i in range(1, 7))


def _chunks(tid, n, rate=1000.0, chunk_s=CHUNK_S, stamp=123):
    L = np.arange(n * 6, dtype=float)
    V = -L
    return [Chunk(tid, rate, stamp, ACT, "d", "base", a, n, L[6 * a:6 * (a + k)], V[6 * a:6 * (a + k)])
            for a, k in chunk_spans(n, rate, chunk_s)], L, V


def test_the_papers_trajectory_goes_in_21_chunks_of_at_most_a_megabyte():
    spans = chunk_spans(202_001, 1000.0)
    assert len(spans) == 21 and spans[0] == (0, 10_000) and spans[-1] == (200_000, 2001)
    assert max(k for _, k in spans) * 6 * 2 * 8 <= 1_000_000
    assert len(chunk_spans(10**7, 1000.0)) <= MAX_CHUNKS  # longer chunks rather than more
    assert chunk_spans(0, 1000.0) == [(0, 0)]


@settings(max_examples=50, deadline=None)
@given(n=st.integers(1, 5000), chunk_s=st.floats(0.001, 3.0))
def test_split_then_joined_gives_the_trajectory_back(n, chunk_s):
    chunks, L, V = _chunks("t", n, chunk_s=chunk_s)
    asm = TrajectoryAssembler(max_samples=10**6)
    outs = [asm.add(c) for c in chunks]
    assert all(w is None and not r for w, r in outs[:-1])
    whole, refusals = outs[-1]
    assert not refusals and whole.total_samples == n and whole.first_sample == 0
    np.testing.assert_array_equal(whole.lengths, L)
    np.testing.assert_array_equal(whole.velocities, V)


def test_a_whole_message_passes_as_before():
    c = Chunk("w", 1000.0, 1, ACT, "d", "base", 0, 0, np.zeros(12), np.zeros(12))
    whole, refusals = TrajectoryAssembler(100).add(c)
    assert whole is c and refusals == []


@pytest.mark.parametrize("fault, words", [
    ("lost", "where sample 3 was due"),
    ("repeated", "where sample 6 was due"),
    ("swapped", "where sample 3 was due"),
    ("stamp", "differ from the first chunk's"),
    ("ragged", "not 6 per sample"),
    ("past_end", "runs past total_samples"),
])
def test_a_broken_sequence_refuses_that_trajectory_with_the_reason(fault, words):
    chunks, _, _ = _chunks("t", 9, chunk_s=0.003)  # 3 chunks of 3 samples
    a, b, c = chunks
    seq = {"lost": [a, c], "repeated": [a, b, b], "swapped": [a, c, b],
           "stamp": [a, Chunk(**{**b.__dict__, "stamp_ns": 999})],
           "ragged": [a, Chunk(**{**b.__dict__, "lengths": b.lengths[:-1]})],
           "past_end": [a, b, Chunk(**{**c.__dict__, "total_samples": 8})]}[fault]
    asm = TrajectoryAssembler(100)
    outs = [asm.add(x) for x in seq]
    refusals = [r for _, rs in outs for r in rs]
    assert all(w is None for w, _ in outs)
    assert len(refusals) >= 1 and refusals[0][0] == "t" and words in refusals[0][1], refusals


def test_a_new_trajectory_abandons_an_incomplete_one_and_is_assembled():
    old, _, _ = _chunks("old", 9, chunk_s=0.003)
    new, L, _ = _chunks("new", 4, chunk_s=0.003)
    asm = TrajectoryAssembler(100)
    assert asm.add(old[0]) == (None, [])
    whole, refusals = asm.add(new[0])
    assert whole is None and refusals == [("old", "incomplete: 3 of 9 samples came before the next trajectory")]
    whole, refusals = asm.add(new[1])
    assert refusals == [] and whole.trajectory_id == "new"
    np.testing.assert_array_equal(whole.lengths, L)


def test_more_samples_than_the_bridge_buffers_are_refused_at_the_first_chunk():
    chunks, _, _ = _chunks("big", 300, chunk_s=0.1)
    whole, refusals = TrajectoryAssembler(max_samples=200).add(chunks[0])
    assert whole is None and refusals == [("big", "total_samples 300: expected 1 to 200")]


def test_the_topic_is_volatile_and_holds_every_chunk_of_the_longest_trajectory():
    """No late joiner gets an old plan; a burst of MAX_CHUNKS chunks fits the reliable writer's keep-last history."""
    q = QOS[ACTUATOR_TRAJECTORY_TOPIC]
    assert not q.transient_local and q.depth >= MAX_CHUNKS
