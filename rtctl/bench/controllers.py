"""Per-step cost of the controllers and actuator-path wrappers.

    python -m rtctl.bench.controllers [--steps N]

Drives each one with a synthetic closed-loop-like trajectory (theta rising to
pi/12 with a decaying 3 Hz ripple, tip deflection decaying, 1 kHz time base)
and times every call with perf_counter_ns (GC off while timing). Prints the
median, p99 and max in microseconds. Numbers are noisy on a shared machine:
quote the median.
"""

from __future__ import annotations

import argparse
import math

from ..actuation.build import build_actuator_path
from ..actuation.hysteresis import BoucWenParams
from ..control.factories import create_controller
from ..core.state import State
from .timer import row, time_calls


def _trajectory(n: int, dt: float) -> list[State]:
    out = []
    for k in range(n):
        t = k * dt
        e = math.exp(-1.5 * (t % 10.0))   # restart the transient every 10 s
        out.append(State(t=t, theta=math.pi / 12 * (1 - e) + 0.02 * e * math.sin(2 * math.pi * 3 * t),
                         theta_dot=math.pi / 12 * 1.5 * e + 0.02 * e * 6 * math.pi * math.cos(6 * math.pi * t),
                         theta_d=math.pi / 12, z_tip=0.02 * e * math.cos(2 * math.pi * 3 * t)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.controllers", description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=50_000)
    a = ap.parse_args(argv)
    n, dt = max(1000, a.steps), 1e-3
    traj = _trajectory(n, dt)
    print(f"{n} steps each, dt = {dt:g} s")
    cases = [("hiftc-paper", {}), ("hiftc-paper", {"inverse": "exact"}), ("bc", {}), ("pdc", {})]
    for name, params in cases:
        c = create_controller(name, params)
        for k in range(1000):   # warm-up
            c.step(traj[k], traj[k].t, dt if k else 0.0)
        c.reset()
        ts = time_calls(lambda k, c=c: c.step(traj[k], traj[k].t, dt if k else 0.0), n)
        label = name + (" (" + ", ".join(f"{k}={v}" for k, v in params.items()) + ")" if params else "")
        print(row(f"{label} step", ts))
    c = create_controller("hiftc-paper")
    vs = [c.step(traj[k], traj[k].t, dt if k else 0.0) for k in range(n)]
    path = build_actuator_path(BoucWenParams(), "paper")
    print(row("actuator path apply (BW + paper)", time_calls(lambda k: path.apply(vs[k], k * dt, dt), n)))
    print(row("hiftc signal_values()", time_calls(lambda k: c.signal_values(), n)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
