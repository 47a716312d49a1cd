"""cyclictest-like timing statistics of a run.

Wake latency = actual wake-up time minus the deadline (host-clock pacing: realtime, paced);
compute = estimation + control + actuator path + safety (from the end of
plant.read() to the start of plant.write()).  Missed deadlines are periods the
pacer skipped (or device samples lost); the cycle deficit compares executed
ticks with the ideal count, ticks + missed, over the same span.
"""

from __future__ import annotations

import numpy as np

from ..core.distribution import distribution


def timing_stats(*, rate_hz: float, pace: str, grid_index: np.ndarray, missed: np.ndarray,
                 wake_latency_us: np.ndarray, compute_us: np.ndarray, gc_runs: int,
                 notes: list[str] | None = None) -> dict:
    """The `timing` block of summary.json."""
    n = int(len(grid_index))
    # Every period is either a tick or a missed deadline (a skipped grid point with
    # realtime pacing, a lost device sample with hardware pacing).
    ideal = n + int(np.sum(missed)) if n else 0
    deficit = 100.0 * (ideal - n) / ideal if ideal else 0.0
    lat = wake_latency_us if pace in ("realtime", "paced", "software") else np.empty(0)
    return {
        "rate_hz": float(rate_hz),
        "pace": pace,
        "ticks": n,
        "ideal_ticks": ideal,
        "cycle_deficit_pct": float(deficit),
        "missed_deadlines": int(np.sum(missed)) if n else 0,
        "overrun_events": int(np.count_nonzero(missed)) if n else 0,
        "max_consecutive_missed": int(np.max(missed)) if n else 0,
        "wake_latency_us": distribution(lat),
        "compute_us": distribution(compute_us),
        "gc_runs": int(gc_runs),
        "host": list(notes or []),
    }


def format_timing(t: dict) -> str:
    """A few lines for the final summary table."""
    def d(x):
        if x.get("p50") is None:
            return "n/a"
        return f"p50 {x['p50']:.1f}  p99 {x['p99']:.1f}  p99.9 {x['p999']:.1f}  max {x['max']:.1f} us"
    return "\n".join([
        f"  ticks          {t['ticks']} of {t['ideal_ticks']} at {t['rate_hz']:g} Hz ({t['pace']}); "
        f"cycle deficit {t['cycle_deficit_pct']:.3f} %, missed deadlines {t['missed_deadlines']}",
        f"  wake latency   {d(t['wake_latency_us'])}",
        f"  compute        {d(t['compute_us'])}",
        f"  gc runs        {t['gc_runs']};  host: {', '.join(t['host']) or '-'}",
    ])
