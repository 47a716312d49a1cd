"""`rtctl model ...` (inspect the discrete link model) and `rtctl bench-sim`.

Registered through the `rtctl.commands` entry points (pyproject.toml); each
`register_*` adds its parser and sets `func(args) -> exit code`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

from rtctl.errors import ConfigError

from .params import CANTILEVER_BETA_L, LinkParams, preset, presets


# -- shared argument handling ---------------------------------------------------
def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper", help=f"link preset ({', '.join(presets)}; default paper)")
    p.add_argument("--segments", default=None, help="finite-difference segments (>= 4; default 19)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _number(name: str, text, kind=float, lo=None, lo_open=False):
    if text is None:
        return None
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {text!r} is not {'an integer' if kind is int else 'a number'}") from None
    if kind is float and not math.isfinite(v):
        raise ConfigError(f"{name} = {text!r} must be finite")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(f"{name} = {text!r} is out of range; allowed: {'>' if lo_open else '>='} {lo:g}")
    return v


# The model is dense: M, C, K, D1, D2, M^-1, A and eigh's copies peak at ~13 (N+1)^2
# float64 (measured with tracemalloc at N = 500 and 1000); 16 leaves room for LAPACK's
# workspace. Time grows as N^3 too (N = 1000: ~3 s for the modes on one core).
DENSE_DOUBLES_PER_NODE_SQUARED = 16


def _physical_memory_bytes() -> int:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):   # Windows has no sysconf: assume a small PC
        return 8 << 30


def check_model_size(segments: int, memory_bytes: int | None = None) -> None:
    """Refuse, in one line, a grid whose dense matrices would not fit in half the RAM."""
    budget = 0.5 * (memory_bytes or _physical_memory_bytes())
    need = DENSE_DOUBLES_PER_NODE_SQUARED * 8 * (segments + 1) ** 2
    if need > budget:
        most = int(math.sqrt(budget / (DENSE_DOUBLES_PER_NODE_SQUARED * 8))) - 1
        raise ConfigError(f"--segments {segments} needs ~{need / 1e9:.3g} GB for the dense model matrices, "
                          f"more than half of this machine's {2 * budget / 1e9:.3g} GB; use at most {most} "
                          "(the error falls 4x per doubling: 76 segments are within 0.02 %)")


def _params(args, **over) -> LinkParams:
    segments = _number("--segments", args.segments, int, 4)
    if segments is not None:
        check_model_size(segments)
    return preset(args.preset).with_overrides(segments=segments, **over)


# -- rtctl model modes ---------------------------------------------------------------
def _freq_equation_free(r: float, count: int) -> list[float]:
    """Roots λ = βL of r λ³ (1 + cos λ cosh λ) + sin λ cosh λ − cos λ sinh λ = 0
    (hub free, T = 0; docs/sources.md "The paper"), scaled by cosh to keep it O(1)."""
    from scipy.optimize import brentq

    def g(lam):
        return (r * lam ** 3 * (1.0 / math.cosh(lam) + math.cos(lam)) + math.sin(lam)
                - math.cos(lam) * math.tanh(lam))

    roots, lo = [], 1e-3
    grid = np.linspace(lo, 4.0 * (count + 1), 400 * (count + 1))
    vals = [g(v) for v in grid]
    for i in range(len(grid) - 1):
        if vals[i] * vals[i + 1] < 0.0:
            roots.append(brentq(g, grid[i], grid[i + 1], xtol=1e-14))
            if len(roots) == count:
                break
    return roots


def _cmd_modes(args) -> int:
    from .model import LinkModel

    over = {"T": _number("--tension", args.tension, float, 0.0)} if args.tension is not None else {}
    count = _number("--count", args.count, int, 1)
    if args.hub not in ("free", "locked"):
        raise ConfigError(f"--hub = {args.hub!r} is not allowed; use free or locked")
    p = _params(args, **over)
    model = LinkModel(p)
    f = model.natural_frequencies_hz(args.hub, count)
    out = {"frequencies_hz": [float(v) for v in f], "hub": args.hub, "segments": p.segments,
           "preset": args.preset, "tension_n": p.T, "EI": p.EI, "rho": p.rho, "L": p.L, "I": p.I}
    if p.T == 0.0:   # closed forms exist only without tension
        if args.hub == "locked":
            lam = list(CANTILEVER_BETA_L[:count])
        else:
            lam = _freq_equation_free(p.I / (p.rho * p.L ** 3), count)
        ref = [(l / p.L) ** 2 * math.sqrt(p.EI / p.rho) / (2.0 * math.pi) for l in lam]
        out["closed_form_hz"] = ref
        out["rel_error"] = [(a - b) / b for a, b in zip(out["frequencies_hz"], ref)]
    if args.json:
        print(json.dumps(out))
        return 0
    rigid = " (rigid 0 Hz mode excluded)" if args.hub == "free" else ""
    print(f"# {args.preset} link, {p.segments} segments, hub {args.hub}, T = {p.T:g} N{rigid}")
    ref = out.get("closed_form_hz")
    print("mode  f_model [Hz]" + ("   f_closed [Hz]   rel.err" if ref else ""))
    for i, v in enumerate(out["frequencies_hz"]):
        line = f"{i + 1:4d}  {v:12.5f}"
        if ref and i < len(ref):
            line += f"   {ref[i]:13.5f}   {out['rel_error'][i]:+.2e}"
        print(line)
    return 0


# -- rtctl model response --------------------------------------------------------------
def _cmd_response(args) -> int:
    from .model import LinkModel

    tau = _number("--torque", args.torque, float)
    duration = _number("--duration", args.duration, float, 0.0, lo_open=True)
    try:
        times = [float(s) for s in args.times.split(",") if s.strip()]
    except ValueError:
        raise ConfigError(f"--times = {args.times!r} must be comma-separated seconds, e.g. 0.5,1,2") from None
    if not times:
        raise ConfigError("--times is empty; give comma-separated seconds, e.g. 0.5,1,2")
    bad = [t for t in times if not (0.0 <= t <= duration)]
    if bad:
        raise ConfigError(f"--times value {bad[0]:g} is outside [0, --duration = {duration:g}] s")
    p = _params(args)
    model = LinkModel(p)
    x0 = model.initial_state()
    th, zl = [], []
    for t in times:
        # Exact: from rest with tau held, x(t) = Φ(t) x0 + Γ(t) tau (expm per time).
        x = model.zoh_matrix(t) @ np.append(x0, tau) if t > 0 else x0
        th.append(float(x[0]))
        zl.append(float(x[model.N]))
    out = {"t_s": times, "theta_rad": th, "zL_m": zl, "torque_nm": tau, "segments": p.segments,
           "preset": args.preset}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"# {args.preset} link, {p.segments} segments, torque {tau:g} N m held from rest")
    print("     t [s]     theta [rad]        z(L) [m]")
    for t, a, b in zip(times, th, zl):
        print(f"{t:10.4f}  {a:14.6e}  {b:14.6e}")
    return 0


# -- rtctl model check -----------------------------------------------------------------
def _check_torque(k: int) -> float:
    """1 kHz test command: a 1.3 Hz sweep plus ±0.02 N m steps every 0.1 s."""
    return 0.05 * math.sin(2 * math.pi * 1.3 * k * 1e-3) + (0.02 if k % 200 < 100 else -0.02)


def _cmd_check(args) -> int:
    from .integrators import ExplicitIntegrator, ZOHPropagator
    from .model import LinkModel

    energy_s = _number("--energy-duration", args.energy_duration, float, 0.0, lo_open=True)
    agree_s = _number("--agree-duration", args.agree_duration, float, 0.0, lo_open=True)
    p = _params(args)
    out = {"preset": args.preset, "segments": p.segments, "period_s": 1e-3}
    # c = 0, tau = 0 from the static tip shape (1 cm): energy must stay constant.
    m0 = LinkModel(p.with_overrides(c=0.0))
    x0 = m0.initial_state(0.01)
    e0 = m0.energy(x0)
    for name, integ in (("zoh", ZOHPropagator(m0, 1e-3)), ("explicit", ExplicitIntegrator(m0, 1e-3))):
        integ.reset(x0)
        drift = 0.0
        for _ in range(round(energy_s * 1000)):
            integ.advance(0.0)
            drift = max(drift, abs(m0.energy(integ.x) - e0) / e0)
        out[f"energy_drift_{name}"] = drift
    # The two integrators on the full model (damping on) under a torque sequence.
    m = LinkModel(p)
    x0 = m.initial_state(0.01)
    zoh, ex = ZOHPropagator(m, 1e-3), ExplicitIntegrator(m, 1e-3)
    zoh.reset(x0)
    ex.reset(x0)
    d_th = d_z = z_max = 0.0
    for k in range(round(agree_s * 1000)):
        zoh.advance(_check_torque(k))
        ex.advance(_check_torque(k))
        d_th = max(d_th, abs(float(zoh.x[0] - ex.x[0])))
        d_z = max(d_z, abs(float(zoh.x[m.N] - ex.x[m.N])))
        z_max = max(z_max, abs(float(zoh.x[m.N])))
    out.update(energy_duration_s=energy_s, agree_duration_s=agree_s, explicit_dt_s=ex.dt,
               max_abs_dtheta_rad=d_th, max_abs_dzL_m=d_z, max_abs_zL_m=z_max,
               final_theta_rad=float(zoh.x[0]))
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"# {args.preset} link, {p.segments} segments, 1 kHz control period")
    print(f"energy drift, c = 0, tau = 0, {energy_s:g} s: exact ZOH {out['energy_drift_zoh']:.2e}, "
          f"explicit (dt = {ex.dt:.4g} s) {out['energy_drift_explicit']:.2e}  (relative, max over the run)")
    print(f"ZOH vs explicit over {agree_s:g} s of steps + sweep: max |dtheta| = {d_th:.2e} rad "
          f"(theta reaches {out['final_theta_rad']:.3f} rad), max |dz(L)| = {d_z:.2e} m "
          f"(|z(L)| up to {z_max:.2e} m)")
    return 0


def register_model(subparsers) -> None:
    p = subparsers.add_parser("model", help="inspect the simulator's discrete link model")
    sub = p.add_subparsers(dest="model_command", metavar="WHAT", required=True, parser_class=type(p))
    m = sub.add_parser("modes", help="natural frequencies of the discrete model [Hz]")
    _model_args(m)
    m.add_argument("--hub", default="free", help="free (rigid mode excluded) or locked")
    m.add_argument("--tension", default=None, help="axial tension T [N] (default: the preset's)")
    m.add_argument("--count", default="5", help="how many frequencies (default 5)")
    m.set_defaults(func=_cmd_modes)
    r = sub.add_parser("response", help="theta and z(L) for a torque held from rest")
    _model_args(r)
    r.add_argument("--torque", required=True, help="hub torque [N m]")
    r.add_argument("--duration", required=True, help="simulated duration [s]")
    r.add_argument("--times", required=True, help="comma-separated sample times [s] within the duration")
    r.set_defaults(func=_cmd_response)
    c = sub.add_parser("check", help="energy conservation and ZOH-vs-explicit agreement")
    _model_args(c)
    c.add_argument("--energy-duration", default="10", help="seconds for the energy check (default 10)")
    c.add_argument("--agree-duration", default="2", help="seconds for the agreement check (default 2)")
    c.set_defaults(func=_cmd_check)


# -- rtctl bench-sim ---------------------------------------------------------------------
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
    from .batch import BatchSim
    from .integrators import ExplicitIntegrator, ZOHPropagator
    from .model import LinkModel
    from .params import PAPER
    from .plant import create_plant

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


def _cmd_bench(args) -> int:
    quick = args.quick
    res = run_bench(ticks=5_000 if quick else 50_000, explicit_s=1.0 if quick else 5.0,
                    scenarios=_number("--scenarios", args.scenarios, int, 1),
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


def register_bench(subparsers) -> None:
    p = subparsers.add_parser("bench-sim", help="benchmark the simulator (ZOH tick, explicit, batch)")
    p.add_argument("--quick", action="store_true", help="short run (1 s batch, 1 s explicit)")
    p.add_argument("--scenarios", default="1000", help="batch size (default 1000)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_cmd_bench)
