"""core/sample_gaps.py: the one first_index gap counter (a jump in first_index = lost samples, CONTRACT.md)."""
import numpy as np

from hexapod_ros.core.sample_gaps import GapCounter


def test_contiguous_blocks_have_no_gap():
    g = GapCounter()
    assert (g.next_index, g.last_first) == (None, None)
    assert [g.push(k * 100, 100) for k in range(5)] == [0] * 5
    assert (g.gaps, g.lost, g.blocks, g.samples, g.next_index, g.last_first) == (0, 0, 5, 500, 500, 400)


def test_the_first_block_may_start_anywhere():
    g = GapCounter()
    assert g.push(12345, 50) == 0 and g.gaps == 0 and g.next_index == 12395


def test_a_jump_forward_loses_its_samples_and_a_jump_back_loses_none():
    g = GapCounter()
    g.push(0, 100)
    assert g.push(150, 100) == 50                   # 100..149 lost
    assert (g.gaps, g.lost, g.next_index) == (1, 50, 250)
    assert g.push(250, 10) == 0
    assert g.push(200, 10) == -60                    # a restart or a duplicate: a gap, nothing lost
    assert (g.gaps, g.lost, g.next_index, g.last_first) == (2, 50, 210, 200)
    assert (g.blocks, g.samples) == (4, 220)


def test_blocks_of_any_length_and_numpy_integers():
    g = GapCounter()
    for first, n in ((np.int64(0), np.int32(3)), (3, 7), (10, 1), (12, 4)):
        g.push(first, n)
    assert (g.gaps, g.lost, g.samples, g.next_index) == (1, 1, 15, 16)
    assert isinstance(g.next_index, int)
