"""The recorded lockstep command's speed without its start-up (`python -m rtctl.bench.record_marginal`).

Runs the operator's command `rtctl run --pace lockstep --no-telemetry --record DIR -q`
for a short and a long duration, alternately, and reports the marginal speed:

    marginal = (long - short simulated seconds) / (min wall of the long runs - min wall of the short runs)

in "x real time": what one more simulated second costs once the process has started,
the kernels are loaded and the record directory exists. Through the CLI only, so the
same script measures any version of rtctl (run it with that version's interpreter).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time


def _wall(duration_s: float, config: str, work: str) -> float:
    cmd = [sys.executable, "-m", "rtctl", "run", "--config", config, "--pace", "lockstep", "--no-telemetry",
           "--duration", f"{duration_s:g}", "--record", work, "-q"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.record_marginal", description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", type=float, default=5.0, help="short run [simulated s] (default 5)")
    ap.add_argument("--long", type=float, default=60.0, help="long run [simulated s] (default 60)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each, alternately (default 3)")
    ap.add_argument("--config", default="paper-sim")
    a = ap.parse_args(argv)
    short, long_ = [], []
    with tempfile.TemporaryDirectory() as work:
        _wall(1.0, a.config, work)                       # warm the kernel cache and the disk
        for _ in range(a.repeat):
            short.append(_wall(a.short, a.config, work))
            long_.append(_wall(a.long, a.config, work))
    ds, dl = min(short), min(long_)
    per_s = (dl - ds) / (a.long - a.short)
    print(f"record_marginal ({a.config}): {a.short:g} s runs min {ds:.3f} s wall, {a.long:g} s runs min {dl:.3f} s "
          f"wall -> {per_s * 1e3:.2f} ms per simulated second = {1.0 / per_s:.0f}x real time "
          f"(whole {a.long:g} s command: {a.long / dl:.0f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
