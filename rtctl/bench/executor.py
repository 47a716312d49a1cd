"""Per-task overhead of an executor: M 10 s lockstep runs (the paper scenario,
hiftc-tuned) through it, one worker, against the same runs in this process.

    python -m rtctl.bench.executor [--cluster local:1] [--tasks 20]
"""

from __future__ import annotations

import argparse
import sys
import time

from ..study.executor import TaskPool, parse_spec
from ..study.scenarios import load_scenarios
from ..study.study import TUNED, run_one, study_config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.executor", description=__doc__.splitlines()[0])
    ap.add_argument("--cluster", default="local:1")
    ap.add_argument("--tasks", type=int, default=20)
    a = ap.parse_args(argv)
    (s,) = load_scenarios("paper")
    job = (s, TUNED, False, None, None, study_config(None))
    run_one(job)                                          # warm-up (kernels)
    t0 = time.perf_counter()
    for _ in range(a.tasks):
        run_one(job)
    t_inproc = time.perf_counter() - t0
    with TaskPool(parse_spec(None, a.cluster)) as pool:
        n = pool.workers
        list(pool.map_unordered(run_one, [job] * n))      # warm-up each worker
        t0 = time.perf_counter()
        via = [o.wall_s for _, o in pool.map_unordered(run_one, [job] * a.tasks)]
        t_via = time.perf_counter() - t0
        label = pool.describe()
    per_run = t_inproc / a.tasks
    in_task = sum(via) / a.tasks
    over = t_via * n / a.tasks - in_task                 # wall per task beyond the run itself
    print(f"{a.tasks} x 10 s lockstep runs: in this process {per_run * 1e3:.1f} ms per run; through "
          f"{label}: {t_via / a.tasks * 1e3:.1f} ms per task wall ({n} worker(s)), run inside the task "
          f"{sum(via) / a.tasks * 1e3:.1f} ms")
    print(f"overhead per task: {over * 1e3:.2f} ms = {over / in_task * 100:.1f} % of the run inside the task, "
          f"{over / per_run * 100:.1f} % of the run in this process")
    return 0


if __name__ == "__main__":
    sys.exit(main())
