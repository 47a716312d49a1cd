"""`rtctl bench-sim`: the simulator's cost (one exact-ZOH tick, explicit stepping, batch).

The parser is in sim_backend/cli.py.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np

from .batch import BatchSim
from .commands import number
from .integrators import ExplicitIntegrator, ZOHPropagator
from .model import LinkModel
from .params import PAPER
from .plant import create_plant


def _median_ns(fn, n: int) -> tuple[float, float]:
    pc = time.perf_counter_ns
    ts = [0] * n
    for i in range(n):
        t0 = pc()
        fn()
        ts[i] = pc() - t0
    ts.sort()
    return ts[n // 2] / 1e3, ts[int(0.99 * n)] / 1e3
def run_bench(ticks: int = 50_000, explicit_s: float = 5.0, scenarios: int = 1000,
              batch_s: float = 10.0, rate_hz: float = 1000.0) -> dict:
    res: dict = {"rate_hz": rate_hz}
    # 1) one exact-ZOH tick of the paper model through the public API.
    plant = create_plant({"preset": "paper", "initial_tip_m": 0.01})
    plant.open(rate_hz, "lockstep")
    plant.read()
    read, write = plant.read, plant.write
    tau = [0.01]

    def tick():
        read()
        write(tau[0])
    res["plant_read_write_us"] = _median_ns(tick, ticks)
    # the same tick with rig realism (SRV02 motor, encoder, noisy gauge)
    rig = create_plant({"preset": "rotflex", "initial_tip_m": 0.01})
    rig.open(rate_hz, "lockstep")
    rig.read()
    rread, rwrite = rig.read, rig.write

    def rig_tick():
        rread()
        rwrite(tau[0])
    res["rotflex_plant_read_write_us"] = _median_ns(rig_tick, ticks)
    rig.close()
    model = LinkModel(PAPER)
    zoh = ZOHPropagator(model, 1.0 / rate_hz)
    x = model.initial_state(0.01)
    res["zoh_step_us"] = _median_ns(lambda: zoh.step(x, 0.01), ticks)
    zoh.reset(x)
    res["zoh_advance_us"] = _median_ns(lambda: zoh.advance(0.01), ticks)
    plant.close()
    # 2) explicit stepping at the paper's dt: real-time factor.
    ex = ExplicitIntegrator(model, 1.0 / rate_hz)
    ex.reset(model.initial_state(0.01))
    n = round(explicit_s * rate_hz)
    t0 = time.perf_counter()
    for k in range(n):
        ex.advance(0.02 * math.sin(k * 0.01))
    wall = time.perf_counter() - t0
    res["explicit"] = {"sim_s": explicit_s, "wall_s": wall, "realtime_factor": explicit_s / wall,
                       "dt_s": ex.dt, "substeps_per_period": ex.substeps}
    # 3) batch: `scenarios` × `batch_s` at rate_hz, a new torque per scenario per tick.
    rng = np.random.default_rng(0)
    u = np.empty(scenarios)
    for label, models in (("shared", model),
                          ("per_scenario", [LinkModel(PAPER.with_overrides(EI=PAPER.EI * (0.8 + 0.4 * j / scenarios)))
                                            for j in range(scenarios)])):
        sim = BatchSim(models, 1.0 / rate_hz, scenarios if label == "shared" else None)
        sim.reset(tips=0.01)
        nt = round(batch_s * rate_hz)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(nt):
            rng.standard_normal(out=u)
            u *= 0.05
            sim.advance(u)
        res[f"batch_{label}"] = {"scenarios": scenarios, "sim_s": batch_s,
                                 "wall_s": time.perf_counter() - t0,
                                 "cpu_s": time.process_time() - c0}
    return res
def cmd_bench(args) -> int:
    quick = args.quick
    res = run_bench(ticks=5_000 if quick else 50_000, explicit_s=1.0 if quick else 5.0,
                    scenarios=number("--scenarios", args.scenarios, int, 1),
                    batch_s=1.0 if quick else 10.0)
    if args.json:
        print(json.dumps(res))
        return 0
    rw, st, adv = res["plant_read_write_us"], res["zoh_step_us"], res["zoh_advance_us"]
    ex = res["explicit"]
    print(f"exact-ZOH tick, paper model (19 segments), {res['rate_hz']:g} Hz lockstep:")
    print(f"  SimPlant.read()+write()     median {rw[0]:6.2f} us   p99 {rw[1]:6.2f} us   (target <= 5 us)")
    rr = res["rotflex_plant_read_write_us"]
    print(f"  same, rotflex rig realism   median {rr[0]:6.2f} us   p99 {rr[1]:6.2f} us   (SRV02 motor, encoder, gauge noise)")
    print(f"  ZOHPropagator.step(x, tau)  median {st[0]:6.2f} us   p99 {st[1]:6.2f} us")
    print(f"  ZOHPropagator.advance(tau)  median {adv[0]:6.2f} us   p99 {adv[1]:6.2f} us")
    print(f"explicit stepping (dt = {ex['dt_s']:.4g} s, {ex['substeps_per_period']} steps/period): "
          f"{ex['sim_s']:g} s simulated in {ex['wall_s']:.3f} s = {ex['realtime_factor']:.1f}x real time "
          "(target >= 10x)")
    for label in ("shared", "per_scenario"):
        b = res[f"batch_{label}"]
        print(f"batch ({label.replace('_', '-')} model): {b['scenarios']} scenarios x {b['sim_s']:g} s at "
              f"{res['rate_hz']:g} Hz, new torque each tick: {b['wall_s']:.2f} s wall, {b['cpu_s']:.2f} s CPU "
              "(target <= 10 s wall for 1000 x 10 s)")
    return 0
