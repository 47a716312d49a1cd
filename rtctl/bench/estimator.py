"""Per-tick cost of the estimators (`[estimator] state = "filters" | "kalman"`).

    python -m rtctl.bench.estimator [--config rotflex] [--steps N]

Records N samples of the config's plant (the rig-faithful simulator for
`rotflex`: encoder, strain gauge, SRV02 motor) driven by a smooth torque, then
times every `update()` (+ `input()` for the Kalman filter, as the loop calls
it) of each estimator on those samples with perf_counter_ns, GC off. Quote the
median: the machine is shared.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

from ..core import jit
from ..core.errors import RtctlError
from ..run.config import load_run_config
from ..estimation.estimator import build_estimator
from ..core.plant import Applied, Measurement
from ..core.registry import create_plant
from .timer import row, time_calls


def _samples(cfg, n: int) -> tuple[list[Measurement], list[Applied], object]:
    plant = create_plant(cfg.plant.name, cfg.plant.factory_config())
    info = plant.describe()
    plant.open(cfg.run.rate_hz, "lockstep")
    ms, aps = [], []
    try:
        for k in range(n):
            ms.append(dataclasses.replace(plant.read()))
            t = k / cfg.run.rate_hz
            aps.append(dataclasses.replace(plant.write(0.05 * math.sin(2 * math.pi * 1.5 * t))))
    finally:
        plant.close()
    return ms, aps, info


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.estimator", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="rotflex", help="run config or preset (default rotflex)")
    ap.add_argument("--steps", type=int, default=20_000)
    a = ap.parse_args(argv)
    try:
        cfg = load_run_config(a.config)
        if cfg.plant.name != "sim":
            raise RtctlError(f"{a.config}: plant {cfg.plant.name!r} is a device, and the bench records its samples "
                             "in lockstep: give the config's simulated twin ([plant] name = \"sim\", e.g. "
                             "docs/rig/serial-rotflex-twin.toml)")
        ms, aps, info = _samples(cfg, a.steps)
    except RtctlError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    h = 1.0 / cfg.run.rate_hz
    print(f"{a.steps} samples of {info.name} ({info.notes}); {jit.describe()}")
    for state in ("filters", "kalman"):
        ecfg = dataclasses.replace(cfg.estimator, state=state)
        est = build_estimator(ecfg, info, cfg.run.rate_hz)
        est.reset()
        update = est.update
        feed = est.input if getattr(est, "wants_input", False) else None

        def step(k, update=update, feed=feed):
            update(ms[k], k * h, h if k else 0.0)
            if feed is not None:
                feed(aps[k])
        print(row(f"estimator {state}", time_calls(step, a.steps)))
        if state == "kalman":
            print(f"  ({est.sources['state']}; {est.ns} states)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
