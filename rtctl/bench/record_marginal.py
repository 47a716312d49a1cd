"""The recorded lockstep command's speed without its start-up (`python -m rtctl.bench.record_marginal`).

Runs the operator's command `rtctl run --pace lockstep --no-telemetry --record DIR -q`
for a short and a long duration, alternately, and reports the marginal speed:

    marginal = (long - short simulated seconds) / (min wall of the long runs - min wall of the short runs)

in "x real time": what one more simulated second costs once the process has started,
the kernels are loaded and the record directory exists. Through the CLI, so the
same script measures any version of rtctl (run it with that version's interpreter);
the process start-up (~0.8 s) varies by ±0.1 s on a shared host, so `--in-process`
times `rtctl.run.runner.run(cfg, record_dir=DIR)` instead (the same loop, recorder and
files, without the interpreter's start-up: steadier).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

from rtctl.run.config import load_run_config
from rtctl.run.runner import run


def _wall(duration_s: float, config: str, work: str) -> float:
    cmd = [sys.executable, "-m", "rtctl", "run", "--config", config, "--pace", "lockstep", "--no-telemetry",
           "--duration", f"{duration_s:g}", "--out", work, "-q"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _wall_in_process(duration_s: float, config: str, work: str) -> float:
    cfg = load_run_config(config, {"run.pace": "lockstep", "run.duration_s": duration_s, "telemetry.enabled": False})
    t0 = time.perf_counter()
    run(cfg, record_dir=work)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.record_marginal", description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", type=float, default=5.0, help="short run [simulated s] (default 5)")
    ap.add_argument("--long", type=float, default=60.0, help="long run [simulated s] (default 60)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, alternately (default 3)")
    ap.add_argument("--config", default="paper-sim")
    ap.add_argument("--in-process", action="store_true", help="time runner.run in this process, not the CLI")
    a = ap.parse_args(argv)
    wall = _wall_in_process if a.in_process else _wall
    short, long_ = [], []
    with tempfile.TemporaryDirectory() as work:
        wall(1.0, a.config, work)                        # warm the kernel cache and the disk
        for _ in range(a.repeat):
            short.append(wall(a.short, a.config, work))
            long_.append(wall(a.long, a.config, work))
    ds, dl = min(short), min(long_)
    per_s = (dl - ds) / (a.long - a.short)
    print(f"record_marginal ({a.config}{', in process' if a.in_process else ''}): {a.short:g} s runs min {ds:.3f} s wall, {a.long:g} s runs min {dl:.3f} s "
          f"wall -> {per_s * 1e3:.2f} ms per simulated second = {1.0 / per_s:.0f}x real time "
          f"(whole {a.long:g} s command: {a.long / dl:.0f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
