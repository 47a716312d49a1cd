"""Time 10 s lockstep runs through rtctl.run.runner (the loop `rtctl run` uses):
wall and CPU seconds per run, after one warm-up run.

    python -m rtctl.bench.lockstep [--repeat N] [--controller NAME] [--scenario NAME]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

from ..run.runner import run
from ..study.scenarios import load_scenarios
from ..study.study import TUNED, run_config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.lockstep", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--controller", default=TUNED)
    ap.add_argument("--scenario", default="paper")
    a = ap.parse_args(argv)
    (s,) = load_scenarios(a.scenario)[:1]
    cfg = run_config(s, a.controller)
    run(cfg, record_dir=None, telemetry=None, realtime_tuning=False)          # warm-up
    wall, cpu = [], []
    for _ in range(max(1, a.repeat)):
        w0, c0 = time.perf_counter(), time.process_time()
        res = run(cfg, record_dir=None, telemetry=None, realtime_tuning=False)
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    n = len(res.ticks)
    print(f"{a.controller} on {s.name}: {s.duration_s:g} s at {s.rate_hz:g} Hz lockstep, {n} ticks, "
          f"{len(wall)} runs")
    print(f"  wall per run: min {min(wall) * 1e3:.0f} ms, median {statistics.median(wall) * 1e3:.0f} ms")
    print(f"  CPU  per run: min {min(cpu) * 1e3:.0f} ms, median {statistics.median(cpu) * 1e3:.0f} ms "
          f"({min(cpu) / n * 1e6:.1f} us/tick, {s.duration_s / statistics.median(wall):.0f}x real time)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
