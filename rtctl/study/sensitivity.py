"""How much the worst margin moves under a tiny change of the true plant (#20).

A pass/fail that flips when EI changes by 1e-5 is judging noise, not the
controller. `rtctl compare ... --sensitivity H` reruns the scenario set once per
plant parameter with the true plant's value times (1 + H) and reports, for each
controller, the worst margin (rtctl.study.study.StudyResult.worst_margin), its
change from the unperturbed study and the scenarios whose pass/fail flipped.
Every other input is the same, noise seeds included, so the change is the
parameter's alone.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from ..core.errors import ConfigError
from . import true_plant
from .study import StudyResult, run_study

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
    rows = []
    for key, value, new in perturbed_values(config, h):
        cfg = dataclasses.replace(config, data={**config.data, "plant": {**config.data["plant"], key: new}})
        st = run_study(base.scenarios, base.controllers, faults_dir=faults_dir, params=base.params, config=cfg,
                       executor=executor)
        if not st.complete:
            raise KeyboardInterrupt
        per = {}
        for c in base.controllers:
            w = st.worst_margin(c)
            flipped = [r["scenario"] for r in st.rows() if r["controller"] == c
                       and r["pass"] != passed[(r["scenario"], c)]]
            per[c] = {"margin": w["margin"], "delta": w["margin"] - nominal[c]["margin"], "passes": w["passes"],
                      "criterion": w["criterion"], "scenario": w["scenario"], "flipped": flipped}
        rows.append({"key": key, "value": value, "perturbed": new, "controllers": per})
        if on_key is not None:
            on_key(rows[-1])
    worst = {}
    for c in base.controllers:
        if rows:
            r = max(rows, key=lambda r: abs(r["controllers"][c]["delta"]))
            worst[c] = {"max_abs_delta": abs(r["controllers"][c]["delta"]), "key": r["key"],
                        "flips": sum(len(r["controllers"][c]["flipped"]) for r in rows)}
    return {"h": h, "nominal": nominal, "keys": rows, "worst": worst}


def key_line(row: dict) -> str:
    parts = [f"{c} {v['margin']:+.4f} ({v['delta']:+.4f}"
             + (f", flips {', '.join(v['flipped'])}" if v["flipped"] else "") + ")"
             for c, v in row["controllers"].items()]
    return f"  {row['key']:<28} {row['value']:.6g} -> {row['perturbed']:.10g}: " + "; ".join(parts)


def markdown(table: dict, label: str) -> str:
    cs = list(table["nominal"])
    out = ["# rtctl compare --sensitivity", "",
           f"The worst margin on {label} with one true-plant parameter times (1 + {table['h']:g}), all else "
           "equal (noise seeds included).", "",
           "| parameter | value | " + " | ".join(f"{c} margin | change | flips" for c in cs) + " |",
           "|---|---|" + "---|---|---|" * len(cs),
           "| (none) | | " + " | ".join(f"{table['nominal'][c]['margin']:+.4f} | | " for c in cs) + " |"]
    for r in table["keys"]:
        cells = []
        for c in cs:
            v = r["controllers"][c]
            cells += [f"{v['margin']:+.4f}", f"{v['delta']:+.4f}", ", ".join(v["flipped"]) or "-"]
        out.append(f"| {r['key']} | {r['value']:.6g} | " + " | ".join(cells) + " |")
    out.append("")
    for c, w in table["worst"].items():
        out.append(f"- `{c}`: largest change {w['max_abs_delta']:.4f} ({w['key']}); {w['flips']} pass/fail flip(s)")
    return "\n".join(out) + "\n"


def write(table: dict, out_dir: Path, label: str) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    md, js = out_dir / "sensitivity.md", out_dir / "sensitivity.json"
    md.write_text(markdown(table, label), "utf-8")
    js.write_text(json.dumps(table, indent=1) + "\n", "utf-8")
    return md, js
