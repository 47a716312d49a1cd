"""How much the worst margin moves under a tiny change of the true plant (#20).

A pass/fail that flips when EI changes by 1e-5 is judging noise, not the
controller. `rtctl compare ... --sensitivity H` reruns the scenario set once per
plant parameter with the true plant's value times (1 + H) and reports, for each
controller, the worst margin (rtctl.study.study.StudyResult.worst_margin), its
change from the unperturbed study and the scenarios whose pass/fail flipped.
Every other input is the same, noise seeds included, so the change is the
parameter's alone.

The worst margin is a minimum over the scenarios, so it can hide a scenario that
moved far; each parameter's row also gives the largest change of any one
scenario's margin and how many moved by more than TARGET. `divergence` says where
two runs part (the first tick their encoder readings differ, and how the tip's
difference grows before and after it): on the rig presets the first count that
differs decides the rest (docs/study.md "Why a 1e-5 change moves the margin").
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from . import true_plant
from .study import StudyResult, run_margin, run_study

TARGET = 0.02          # #20: the worst margin must move by less than this under a 1e-5 change

# The true plant's parameters perturbed (those with a base value on the rig, true_plant.RIG_FIELDS);
# a parameter that is 0 on the rig (no tip mass, no Coulomb friction) or absent (no motor) is skipped.
KEYS = ("EI", "rho", "L", "I", "T", "c", "tip_mass_kg", "hub_friction_nm_s", "coulomb_friction_nm",
        "strain_gain_v_per_curvature", "motor_k_t", "motor_R_m", "backlash_rad")


def perturbed_values(config, h: float) -> list[tuple[str, float, float]]:
    """(key, value, value x (1 + h)) of every KEYS parameter the true plant has, nonzero."""
    out = []
    for k in KEYS:
        try:
            v = true_plant.base_value(config.data["plant"], k, "plant")
        except ConfigError:             # no motor: nothing to perturb
            continue
        if v:
            out.append((k, v, v * (1.0 + h)))
    return out


def run(base: StudyResult, h: float, *, executor, faults_dir: Path | None = None,
        on_key=None) -> dict:
    """The sensitivity table of the study `base` (already run) to a relative change h of each
    plant parameter: {"h", "keys": [{key, value, perturbed, controllers: {c: {margin, delta,
    passes, flipped}}}], "nominal": {c: worst margin}, "max_abs_delta": {c: (value, key)}}."""
    if not (isinstance(h, float) and 0.0 < abs(h) < 1.0):
        raise ConfigError(f"--sensitivity = {h!r}: give a relative change with 0 < |H| < 1, e.g. 1e-5")
    config = base.config
    nominal = {c: base.worst_margin(c) for c in base.controllers}
    passed = {(r["scenario"], r["controller"]): r["pass"] for r in base.rows()}
    nominal_scen = scenario_margins(base)
    rows = []
    for key, value, new in perturbed_values(config, h):
        cfg = dataclasses.replace(config, data={**config.data, "plant": {**config.data["plant"], key: new}})
        st = run_study(base.scenarios, base.controllers, faults_dir=faults_dir, params=base.params, config=cfg,
                       executor=executor)
        if not st.complete:
            raise KeyboardInterrupt
        per = {}
        scen = scenario_margins(st)
        for c in base.controllers:
            w = st.worst_margin(c)
            flipped = [r["scenario"] for r in st.rows() if r["controller"] == c
                       and r["pass"] != passed[(r["scenario"], c)]]
            moved = {n: scen[(n, cc)] - m for (n, cc), m in nominal_scen.items() if cc == c}
            far = max(moved, key=lambda n: abs(moved[n]))
            per[c] = {"margin": w["margin"], "delta": w["margin"] - nominal[c]["margin"], "passes": w["passes"],
                      "criterion": w["criterion"], "scenario": w["scenario"], "flipped": flipped,
                      "largest_scenario_delta": moved[far], "largest_scenario": far,
                      "scenarios_moved": sum(abs(d) > TARGET for d in moved.values())}
        rows.append({"key": key, "value": value, "perturbed": new, "controllers": per})
        if on_key is not None:
            on_key(rows[-1])
    worst = {}
    for c in base.controllers:
        if rows:
            r = max(rows, key=lambda r: abs(r["controllers"][c]["delta"]))
            far = max(rows, key=lambda r: abs(r["controllers"][c]["largest_scenario_delta"]))
            worst[c] = {"max_abs_delta": abs(r["controllers"][c]["delta"]), "key": r["key"],
                        "flips": sum(len(r["controllers"][c]["flipped"]) for r in rows),
                        "max_abs_scenario_delta": abs(far["controllers"][c]["largest_scenario_delta"]),
                        "scenario_key": far["key"], "scenario": far["controllers"][c]["largest_scenario"]}
    return {"h": h, "nominal": nominal, "keys": rows, "worst": worst}


def scenario_margins(study: StudyResult) -> dict:
    """{(scenario, controller): that run's worst margin (its worst seed's)} of every finished run."""
    return {(s.name, c): run_margin(study.outcomes[(s.name, c)], s)
            for s in study.scenarios for c in study.controllers if (s.name, c) in study.outcomes}


def key_line(row: dict) -> str:
    parts = [f"{c} {v['margin']:+.4f} ({v['delta']:+.4f}"
             + (f", flips {', '.join(v['flipped'])}" if v["flipped"] else "")
             + f"; a scenario up to {v['largest_scenario_delta']:+.4f}, {v['scenarios_moved']} by > {TARGET:g})"
             for c, v in row["controllers"].items()]
    return f"  {row['key']:<28} {row['value']:.6g} -> {row['perturbed']:.10g}: " + "; ".join(parts)


def markdown(table: dict, label: str) -> str:
    cs = list(table["nominal"])
    out = ["# rtctl compare --sensitivity", "",
           f"The worst margin on {label} with one true-plant parameter times (1 + {table['h']:g}), all else "
           "equal (noise seeds included).", "",
           "| parameter | value | " + " | ".join(f"{c} margin | change | flips | largest scenario change | "
                                                  f"scenarios moved > {TARGET:g}" for c in cs) + " |",
           "|---|---|" + "---|---|---|---|---|" * len(cs),
           "| (none) | | " + " | ".join(f"{table['nominal'][c]['margin']:+.4f} | | | | " for c in cs) + " |"]
    for r in table["keys"]:
        cells = []
        for c in cs:
            v = r["controllers"][c]
            cells += [f"{v['margin']:+.4f}", f"{v['delta']:+.4f}", ", ".join(v["flipped"]) or "-",
                      f"{v['largest_scenario_delta']:+.4f} ({v['largest_scenario']})", str(v["scenarios_moved"])]
        out.append(f"| {r['key']} | {r['value']:.6g} | " + " | ".join(cells) + " |")
    out.append("")
    for c, w in table["worst"].items():
        out.append(f"- `{c}`: largest change {w['max_abs_delta']:.4f} ({w['key']}); {w['flips']} pass/fail flip(s); "
                   f"one scenario's margin moved by up to {w['max_abs_scenario_delta']:.4f} ({w['scenario']}, "
                   f"{w['scenario_key']})")
        n = table["nominal"][c]
        if n and "largest_seed_spread" in n:
            out.append(f"  (over its {n['seeds']} noise seeds a scenario's margin spreads by up to "
                       f"{n['largest_seed_spread']:.4f}: {n['largest_spread_scenario']})")
    return "\n".join(out) + "\n"


def write(table: dict, out_dir: Path, label: str) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    md, js = out_dir / "sensitivity.md", out_dir / "sensitivity.json"
    md.write_text(markdown(table, label), "utf-8")
    js.write_text(json.dumps(table, indent=1) + "\n", "utf-8")
    return md, js


# -- where two runs part ------------------------------------------------------------

GROWTH_S = (0.1, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0)    # ends of the windows growth reports


def encoder_count_rad(plant: dict) -> float | None:
    """One encoder count [rad] of the true plant (its own key, else its rig's); None: no encoder."""
    from ..rig import load_rig
    cpr = plant.get("encoder_counts_per_rev")
    if cpr is None:
        cpr = load_rig(plant.get("rig")).sensors.encoder_counts_per_rev
    return 2.0 * math.pi / cpr if cpr else None


def divergence(a: dict, b: dict, count_rad: float | None) -> dict:
    """How two runs' tick columns (name -> array, equal clocks) part: the first tick at which
    their hub readings (`theta_meas`) differ by half an encoder count or more (None: never,
    or no encoder), the largest |Δz(L)| of the true tip before it, and the growth of
    max |Δz(L)| and |Δθ| over the windows ending at GROWTH_S (a bounded jump levels off,
    a chaotic divergence keeps growing)."""
    t = np.asarray(a["t"])
    n = min(len(t), len(b["t"]))
    t = t[:n]
    dz = np.abs(np.asarray(a["true_z_tip"][:n]) - np.asarray(b["true_z_tip"][:n]))
    dth = np.abs(np.asarray(a["true_theta"][:n]) - np.asarray(b["true_theta"][:n]))
    first = None
    if count_rad:
        jumps = np.flatnonzero(np.abs(np.asarray(a["theta_meas"][:n]) - np.asarray(b["theta_meas"][:n]))
                               >= 0.5 * count_rad)
        first = int(jumps[0]) if jumps.size else None
    growth, lo = [], float(t[0]) - 1.0
    for hi in GROWTH_S:
        sel = (t > lo) & (t <= hi)
        if sel.any():
            growth.append({"to_s": hi, "max_dz_m": float(dz[sel].max()), "max_dtheta_rad": float(dth[sel].max())})
        lo = hi
    return {"first_count_s": None if first is None else float(t[first]),
            "max_dz_before_m": float(dz[:first].max()) if first else float(dz.max()),
            "growth": growth}


def run_pair(config, scenario, key: str, h: float, controller: str = "hiftc-tuned", noise_seed: int = 0,
             params: dict | None = None) -> tuple[dict, dict]:
    """The tick columns of one scenario's run on the study config's true plant and on the same
    plant with `key` x (1 + h), everything else equal (the runs `run` compares)."""
    from ..run.runner import run as run_loop
    from .study import run_config
    plant = config.data["plant"]
    changed = dataclasses.replace(config, data={**config.data, "plant": {
        **plant, key: true_plant.base_value(plant, key, "plant") * (1.0 + h)}})
    out = []
    for cfg in (config, changed):
        res = run_loop(run_config(scenario, controller, None, params, cfg, noise_seed), record_dir=None,
                       telemetry=None, realtime_tuning=False)
        out.append(res.columns)
    return out[0], out[1]


def divergence_report(config_spec: str, scenario: str, key: str = "EI", h: float = 1e-5,
                      noise_seed: int = 0) -> str:
    """`divergence` of one scenario's pair of runs as lines of text (docs/study.md: the
    command that diagnoses a sensitive margin)."""
    from .scenarios import load_scenarios
    from .study import study_config
    config = study_config(config_spec)
    (s,) = load_scenarios(scenario)
    a, b = run_pair(config, s, key, h, noise_seed=noise_seed)
    d = divergence(a, b, encoder_count_rad(config.data["plant"]))
    if encoder_count_rad(config.data["plant"]) is None:
        first = "no encoder"
    elif d["first_count_s"] is None:
        first = "the encoder readings never differ by a count"
    else:
        first = f"the encoder readings first differ by a count at {d['first_count_s']:.3f} s"
    lines = [f"{config_spec}, {s.name}, {key} x (1 + {h:g}), noise seed {noise_seed}: {first}; "
             f"max |dz(L)| before it {d['max_dz_before_m']:.3g} m"]
    lines += [f"  up to {g['to_s']:>4g} s: max |dz(L)| {g['max_dz_m']:.3g} m, max |dtheta| {g['max_dtheta_rad']:.3g} rad"
              for g in d["growth"]]
    return "\n".join(lines)


def count_kick(config_spec: str, overrides: dict | None = None):
    """`rtctl.control.margins.sample_kick` of one encoder count on a run config's filter and
    gains (its rig's encoder; `overrides`: run-config keys, e.g. {"estimator.kalman.mode_noise": 0}).
    None when the config runs no Kalman filter or has no encoder."""
    from ..control.factories import create_controller
    from ..control.margins import LinearLaw, sample_kick
    from ..core.registry import create_plant
    from ..estimation.estimator import build_estimator
    from ..run.config import load_run_config
    cfg = load_run_config(config_spec, overrides or None)
    count = encoder_count_rad({"rig": cfg.rig, **(cfg.plant.factory_config() if cfg.plant.name == "sim" else {})})
    if cfg.estimator.state != "kalman" or count is None:
        return None
    ctrl = create_controller(cfg.controller.name, dict(cfg.controller.params))
    spec = cfg.plant.factory_config() if cfg.plant.name == "sim" else {"name": "sim", "rig": cfg.rig}
    info = create_plant("sim", {k: v for k, v in spec.items() if k != "name"}).describe()
    kalman = build_estimator(cfg.estimator, info, cfg.run.rate_hz).design
    return sample_kick(kalman, LinearLaw.of_controller(ctrl, cfg.run.theta_d), cfg.run.rate_hz, "theta", count)
