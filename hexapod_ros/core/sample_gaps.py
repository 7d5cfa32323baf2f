"""Gaps in a sampled stream, seen from its blocks' ``first_index`` (CONTRACT.md: a jump = lost samples)."""
from __future__ import annotations

__all__ = ["GapCounter"]


class GapCounter:
    """Counts the discontinuities of one stream's blocks and the samples they lost.

    :meth:`push` takes each block's ``first_index`` and length in arrival order; a block that does not start where
    the last one ended is a gap: ``first_index - expected`` samples lost (negative: the index went back, a restart
    or a duplicate, counted as a gap that lost nothing). Not thread-safe: the caller holds its own lock.
    """

    __slots__ = ("next_index", "last_first", "gaps", "lost", "blocks", "samples")

    def __init__(self) -> None:
        self.next_index: int | None = None
        self.last_first: int | None = None
        self.gaps = 0
        self.lost = 0
        self.blocks = 0
        self.samples = 0

    def push(self, first_index: int, n: int) -> int:
        """Account for a block of ``n`` samples at ``first_index``; returns the jump before it (0: contiguous)."""
        first_index, n = int(first_index), int(n)
        jump = 0 if self.next_index is None else first_index - self.next_index
        if jump:
            self.gaps += 1
            self.lost += max(jump, 0)
        self.next_index = first_index + n
        self.last_first = first_index
        self.blocks += 1
        self.samples += n
        return jump
