"""`RowBuffer`: the loop's preallocated record rows, a ring the record writer empties.

The loop owns it (it is the only writer of the rows and of `n`); the record
writer thread (rtctl.run.recorder.RecordWriter) reads what is published and
advances `flushed`.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np


class RowBuffer:
    """Record rows, row i at `rows[i % capacity]`.

    Unbounded (`bounded=False`, capacity = the whole run: programmatic runs
    without a record directory keep every row in memory for the caller) or
    a ring of a few seconds that a `RecordWriter` empties. The loop is the
    only writer of `n` (rows published) and of the slots; the writer thread
    the only writer of `flushed` (rows on disk). The loop never writes a slot
    whose row is not yet on disk (`room`)."""

    def __init__(self, n_columns: int, capacity: int, bounded: bool):
        self.capacity = int(capacity)
        self.bounded = bool(bounded)
        self.rows = np.full((self.capacity, n_columns), math.nan)
        self.n = 0
        self.flushed = 0
        self.kick = threading.Event()      # wake the writer early
        self.moved = threading.Event()     # the writer advanced `flushed`
        self.writer_failed = False

    @classmethod
    def for_run(cls, n_columns: int, n_ticks: int, rate_hz: float, streamed: bool) -> "RowBuffer":
        if not streamed:
            return cls(n_columns, max(1, n_ticks), bounded=False)
        return cls(n_columns, min(_pow2_at_least(max(16384, int(4 * rate_hz))),
                                  _pow2_at_least(max(1, n_ticks))), bounded=True)

    def room(self, i: int, wait_s: float) -> tuple[int, int]:
        """Called by the loop when row `i` reaches the soft mark: wake the
        writer; if the ring is full, wait up to `wait_s` for it. Returns
        (next soft mark, first row index without room); no room → (-1, -1)."""
        cap = self.capacity
        self.kick.set()
        if i >= self.flushed + cap and wait_s > 0.0:
            deadline = time.monotonic() + wait_s
            while i >= self.flushed + cap and not self.writer_failed and time.monotonic() < deadline:
                self.moved.wait(0.05)
                self.moved.clear()
                self.kick.set()
        end = self.flushed + cap
        if i >= end:
            return -1, -1
        # Lockstep (it may wait): see the writer every half ring, fewer and larger parts
        # (a part and a summary.json fsync per flush: ~13 % of a 60 s lockstep run's cost
        # at an eighth). Against deadlines: every eighth, so it never has to wait.
        return min(i + (cap // 2 if wait_s > 0.0 else cap // 8), end), end

    def copy(self, a: int, b: int) -> np.ndarray:
        """Rows [a, b) in order (a copy)."""
        cap = self.capacity
        m = b - a
        if m <= 0:
            return self.rows[:0].copy()
        ia = a % cap
        if ia + m <= cap:
            return self.rows[ia:ia + m].copy()
        return np.concatenate([self.rows[ia:], self.rows[:ia + m - cap]])

    def last(self) -> np.ndarray | None:
        return self.rows[(self.n - 1) % self.capacity] if self.n else None



def _pow2_at_least(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())
