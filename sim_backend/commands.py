"""`rtctl model ...`: inspect the discrete link model (modes, response, checks).

The parsers are in sim_backend/cli.py; each `cmd_*` here takes the parsed
options and returns the exit code.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from rtctl.cli.commands import options
from rtctl.run.config import load_run_config
from rtctl.core.errors import ConfigError

from .params import CANTILEVER_BETA_L, LinkParams, preset
from .rig_model import base_config




def number(name: str, text, kind=float, lo=None, lo_open=False):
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
    segments = number("--segments", args.segments, int, 4)
    if segments is not None:
        check_model_size(segments)
    if args.config is not None:       # the link of a run config's [plant] (e.g. what identify wrote)
        link = base_config(load_run_config(args.config).plant.factory_config()).link_params()
        return link.with_overrides(segments=segments, **over)
    name = _preset_name(args)
    if args.preset is not None:
        link = preset(name)           # (an unknown name: one line naming the presets)
        options.note_old_spelling(f"--preset {name}", f"--config {PRESET_RUN_CONFIG.get(name, name)}")
        return link.with_overrides(segments=segments, **over)
    return preset(name).with_overrides(segments=segments, **over)


# The run config whose rig is each link preset's link (`--preset NAME` is now `--config` of it).
PRESET_RUN_CONFIG = {"paper": "paper-sim", "rotflex": "rotflex"}


def _preset_name(args) -> str | None:
    """The link preset (the old --preset; paper without --config), None with --config."""
    if args.preset is not None and args.config is not None:
        raise ConfigError(f"give the link once: --config {args.config} (--preset {args.preset} is its old spelling)")
    return args.preset if args.preset is not None else ("paper" if args.config is None else None)


def _link_name(args) -> str:
    return f"config {args.config}" if args.config is not None else f"{_preset_name(args)} link"


# -- rtctl model modes ---------------------------------------------------------------
def frequency_equation_roots(r: float, count: int, mu: float = 0.0) -> list[float]:
    """Roots λ = βL of the link's frequency equation (T = 0; docs/sources.md "The
    paper"), each side scaled by cosh λ to keep it O(1):

        hub free:    r λ³ D(λ) + sin λ cosh λ − cos λ sinh λ + 2 μ λ sin λ sinh λ = 0
        hub locked:  D(λ) = 1 + cos λ cosh λ + μ λ (cos λ sinh λ − sin λ cosh λ) = 0

    with r = I/(ρL³) (math.inf: the hub locked) and μ = m_t/(ρL) the tip mass."""
    from scipy.optimize import brentq

    locked = math.isinf(r)

    def g(lam):
        c, s, th = math.cos(lam), math.sin(lam), math.tanh(lam)
        clamped = 1.0 / math.cosh(lam) + c + mu * lam * (c * th - s)
        if locked:
            return clamped
        return r * lam ** 3 * clamped + s - c * th + 2.0 * mu * lam * s * th

    roots, lo = [], 1e-3
    grid = np.linspace(lo, 4.0 * (count + 1), 400 * (count + 1))
    vals = [g(v) for v in grid]
    for i in range(len(grid) - 1):
        if vals[i] * vals[i + 1] < 0.0:
            roots.append(brentq(g, grid[i], grid[i + 1], xtol=1e-14))
            if len(roots) == count:
                break
    return roots


def cmd_modes(args) -> int:
    from .model import LinkModel

    over = {"T": number("--tension", args.tension, float, 0.0)} if args.tension is not None else {}
    count = number("--count", args.count, int, 1)
    if args.hub not in ("free", "locked"):
        raise ConfigError(f"--hub = {args.hub!r} is not allowed; use free or locked")
    p = _params(args, **over)
    model = LinkModel(p)
    f = model.natural_frequencies_hz(args.hub, count)
    out = {"frequencies_hz": [float(v) for v in f], "hub": args.hub, "segments": p.segments,
           "preset": _preset_name(args), "config": args.config, "tension_n": p.T, "EI": p.EI, "rho": p.rho, "L": p.L, "I": p.I,
           "tip_mass_kg": p.tip_mass}
    if p.T == 0.0:   # closed forms exist only without tension
        mu = p.tip_mass / (p.rho * p.L)             # a payload at y = L (0: the paper's free tip)
        if args.hub == "locked":
            lam = list(CANTILEVER_BETA_L[:count]) if not mu else frequency_equation_roots(math.inf, count, mu)
        else:
            lam = frequency_equation_roots(p.I / (p.rho * p.L ** 3), count, mu)
        ref = [(l / p.L) ** 2 * math.sqrt(p.EI / p.rho) / (2.0 * math.pi) for l in lam]
        out["closed_form_hz"] = ref
        out["rel_error"] = [(a - b) / b for a, b in zip(out["frequencies_hz"], ref)]
    if args.json:
        print(json.dumps(out))
        return 0
    rigid = " (rigid 0 Hz mode excluded)" if args.hub == "free" else ""
    print(f"# {_link_name(args)}, {p.segments} segments, hub {args.hub}, T = {p.T:g} N{rigid}")
    ref = out.get("closed_form_hz")
    print("mode  f_model [Hz]" + ("   f_closed [Hz]   rel.err" if ref else ""))
    for i, v in enumerate(out["frequencies_hz"]):
        line = f"{i + 1:4d}  {v:12.5f}"
        if ref and i < len(ref):
            line += f"   {ref[i]:13.5f}   {out['rel_error'][i]:+.2e}"
        print(line)
    return 0


# -- rtctl model response --------------------------------------------------------------
def cmd_response(args) -> int:
    from .model import LinkModel

    tau = number("--torque", args.torque, float)
    duration = number("--duration", args.duration, float, 0.0, lo_open=True)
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
           "preset": _preset_name(args), "config": args.config}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"# {_link_name(args)}, {p.segments} segments, torque {tau:g} N m held from rest")
    print("     t [s]     theta [rad]        z(L) [m]")
    for t, a, b in zip(times, th, zl):
        print(f"{t:10.4f}  {a:14.6e}  {b:14.6e}")
    return 0


# -- rtctl model check -----------------------------------------------------------------
def _check_torque(k: int) -> float:
    """1 kHz test command: a 1.3 Hz sweep plus ±0.02 N m steps every 0.1 s."""
    return 0.05 * math.sin(2 * math.pi * 1.3 * k * 1e-3) + (0.02 if k % 200 < 100 else -0.02)


def cmd_check(args) -> int:
    from .integrators import ExplicitIntegrator, ZOHPropagator
    from .model import LinkModel

    energy_s = number("--energy-duration", args.energy_duration, float, 0.0, lo_open=True)
    agree_s = number("--agree-duration", args.agree_duration, float, 0.0, lo_open=True)
    p = _params(args)
    out = {"preset": _preset_name(args), "config": args.config, "segments": p.segments, "period_s": 1e-3}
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
    print(f"# {_link_name(args)}, {p.segments} segments, 1 kHz control period")
    print(f"energy drift, c = 0, tau = 0, {energy_s:g} s: exact ZOH {out['energy_drift_zoh']:.2e}, "
          f"explicit (dt = {ex.dt:.4g} s) {out['energy_drift_explicit']:.2e}  (relative, max over the run)")
    print(f"ZOH vs explicit over {agree_s:g} s of steps + sweep: max |dtheta| = {d_th:.2e} rad "
          f"(theta reaches {out['final_theta_rad']:.3f} rad), max |dz(L)| = {d_z:.2e} m "
          f"(|z(L)| up to {z_max:.2e} m)")
    return 0
