"""`python -m rtctl.bench.screenshot RUN_DIR OUT.png [--wait S]`: the README's viewer
screenshot of a recorded run (rtctl.telemetry.screenshot does the work)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rtctl.telemetry.screenshot import screenshot


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rtctl.bench.screenshot", description=__doc__.splitlines()[0])
    p.add_argument("run_dir", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--wait", type=float, default=20.0,
                   help="seconds to let the loaded viewer stream and draw before the capture")
    a = p.parse_args(argv)
    rrd = a.run_dir / "telemetry.rrd" if a.run_dir.is_dir() else a.run_dir
    cmds = screenshot(rrd, a.out, a.wait)
    print(f"wrote {a.out}\n{cmds}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
