"""Driver overhead per tick through the fake card (a test double):

    python -m drivers.quanser.bench [--rig fake-qube3] [--ticks 20000]

Times read() + write() + heartbeat() in lock-step (the fake's virtual clock,
no sleeping) twice: with a physics stub that does nothing (the driver plus the
fake's API bookkeeping) and with the sim_backend link inside (what `rtctl run
--rig fake-*` pays).  On a rig the SDK's USB round trip replaces the fake's part.
"""

from __future__ import annotations

import time

import numpy as np

from . import fake_hil
from .plant import QuanserPlant
from .profiles import ROTFLEX, load_profile


class _Still:
    """Physics stub: the hub never moves (measures everything but the model)."""

    L = ROTFLEX.L

    def __init__(self, motor):
        self.motor, self.dt = motor, 1e-3

    def set_dt(self, dt):
        self.dt = dt

    def step(self, volts, enabled):
        pass

    def outputs(self):
        return 0.0, 0.0, 0.0, 0.0

    def turn(self, rad):
        pass


def time_ticks(rig: str, ticks: int, physics: str, rate_hz: float = 1000.0) -> np.ndarray:
    profile = load_profile(rig)
    phys = _Still(profile.motor.params()) if physics == "none" else None
    module = fake_hil.module_for_profile(profile, virtual_clock=True, physics=phys)
    plant = QuanserPlant(profile, hil_module=module)
    out = np.empty(ticks)
    plant.open(rate_hz, "lockstep")
    with plant:
        clock = time.perf_counter_ns
        for k in range(ticks):
            t0 = clock()
            plant.read()
            plant.write(0.001)
            plant.heartbeat()
            out[k] = (clock() - t0) / 1e3
    return out


def report(rig: str, ticks: int) -> int:
    """Print the per-tick cost with each physics (stub, sim_backend)."""
    for physics in ("none", "sim_backend"):
        us = time_ticks(rig, ticks, physics)
        p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
        print(f"{rig} physics={physics:<11} {ticks} ticks: read+write+heartbeat "
              f"p50 {p50:.1f} us  p99 {p99:.1f} us  p99.9 {p999:.1f} us  max {us.max():.0f} us")
    return 0


if __name__ == "__main__":   # its options are in cli.py, the package's only argparse
    from .cli import bench_main
    raise SystemExit(bench_main())
