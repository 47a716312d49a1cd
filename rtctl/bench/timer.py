"""Per-call timing of a benchmark: every call timed with perf_counter_ns, GC off."""

from __future__ import annotations

import gc
import time


def time_calls(fn, n: int) -> list[float]:
    """Time `fn(k)` for k = 0..n-1.

    Args:
        fn: the call to time, given the step index.
        n: number of calls.
    Returns:
        the n call times in microseconds, sorted.
    """
    ts = [0.0] * n
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for k in range(n):
            t0 = clock()
            fn(k)
            ts[k] = (clock() - t0) * 1e-3
    finally:
        gc.enable()
    return sorted(ts)


def row(name: str, ts: list[float]) -> str:
    """One line: median, p99 and max of sorted call times `ts` [us]."""
    n = len(ts)
    return (f"{name:<34} median {ts[n // 2]:7.2f} us   p99 {ts[int(0.99 * (n - 1))]:7.2f} us   "
            f"max {ts[-1]:8.1f} us")
