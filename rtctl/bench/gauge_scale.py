"""The gauge-scale check over scenario sets (`python -m rtctl.bench.gauge_scale`).

Runs the first `--seconds` of every scenario of the sets (the check judges only up to
`[safety] gauge_scale_until_s`, so the rest of a run cannot change it) over `--seeds` noise
seeds, once with the config's gauge calibration and once per `--gauge` factor (the config's
`curvature_per_volt` times it: a calibration entered wrong), and prints per set the range of
the scale the check judged, the runs it stopped, and the runs a bound would catch:

    python -m rtctl.bench.gauge_scale --config docs/rig/serial-rotflex-twin.toml \\
        --scenario robust,envelope-10,envelope-20,envelope-effects --gauge 0.3

With `--open` the config's bounds are widened to 0.01 .. 100 so every run shows its full
judged range (what the bounds were chosen from); without it the runs are the config's own.

`--record DIR` judges a recorded run instead (its `theta_meas` and `strain_v` columns from
the record's first sample, through the config's model and gauge calibration: a real rig's
record, e.g. one `rtctl import` made, against the config `rtctl identify` fitted to it):

    python -m rtctl.bench.gauge_scale --config FITTED.toml --record runs/gleylaz
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

from ..run.builder import build
from ..study import study as st
from ..study.scenarios import load_scenarios


def _runs(config: str, sets: list[str], seeds: int, seconds: float, gauge: float, open_bounds: bool) -> list[dict]:
    from ..run.runner import run
    base = st.study_config(config)
    params = {}
    if gauge != 1.0:
        cal = build(st.run_config(load_scenarios(sets[0])[0], "hiftc-tuned", base=base)).estimator.cal
        params["estimator.curvature_per_volt"] = gauge * cal.curvature_per_volt
    rows = []
    for name in sets:
        for s in load_scenarios(name):
            for k in range(seeds):
                cfg = st.run_config(s, "hiftc-tuned", base=base, noise_seed=k, params=params)
                safety = cfg.safety
                if open_bounds:
                    safety = dataclasses.replace(safety, gauge_scale_min=0.01, gauge_scale_max=100.0)
                cfg = dataclasses.replace(cfg, safety=safety,
                                          run=dataclasses.replace(cfg.run, duration_s=min(seconds, cfg.run.duration_s)))
                sm = run(cfg, record_dir=None, telemetry=None).summary
                rows.append({"set": name, "scenario": s.name, "seed": k, "gauge": gauge,
                             "initial_tip_m": s.initial_tip_m, "stop_reason": sm["stop_reason"],
                             "stop_s": sm["stop_tick"] / s.rate_hz if sm["stop_tick"] >= 0 else None,
                             "stop_detail": sm.get("stop_detail", ""),
                             "range": sm["safety"]["gauge_scale_range"]})
    return rows


def judge_record(config: str, record: str, gauge: float = 1.0) -> dict:
    """The check's judged scale over a record's start, on the config's judging window (bounds
    opened): the range, the last value, the excitation Σ f² dt, and the record's rate."""
    import numpy as np

    from ..core import jit
    from ..run.config import load_run_config
    from ..run.recorder import read_ticks
    from ..safety import gauge_scale as gs
    c = read_ticks(record, ["t", "theta_meas", "strain_v"])
    rate = float(round(1.0 / float(np.median(np.diff(c["t"])))))
    cfg = load_run_config(config, {"run.rate_hz": rate})
    est = build(cfg).estimator
    if not est.model_based:
        raise ValueError(f"{config}: the estimator is not model-based (the check needs its link model)")
    window = (cfg.safety.gauge_scale_from_s, cfg.safety.gauge_scale_until_s)
    G = jit.buffer([float(x) for x in gs.parameters(est.design.model, rate, est.cal, 0.01, 100.0, *window)])
    S = jit.buffer([0.0] * gs.state_size(est.design.model))
    th, v = c["theta_meas"], c["strain_v"]
    for k in range(min(len(th), int(G[gs.P_UNTIL]) + 1)):
        gs.gauge_scale_step(S, G, 0, 0, float(th[k]), gauge * float(v[k]), 1.0 / rate, float(k))
    lo, hi = float(S[gs.X_MIN]), float(S[gs.X_MAX])
    return {"rate_hz": rate, "range": [lo, hi] if lo <= hi else [math.nan, math.nan], "last": float(S[gs.X_S]),
            "excitation": float(S[gs.X_FF]) / rate, "window_s": list(window)}


def _table(rows: list[dict], lo: float, hi: float) -> list[str]:
    out = [f"{'set':18s} {'gauge':>5s} {'runs':>5s} {'judged scale':>15s} {'stopped':>8s} {'by the scale':>12s} "
           f"{'outside [%g, %g]' % (lo, hi):>18s}"]
    for (name, g) in dict.fromkeys((r["set"], r["gauge"]) for r in rows):
        rr = [r for r in rows if r["set"] == name and r["gauge"] == g]
        judged = [r["range"] for r in rr if r["range"][0] == r["range"][0]]
        span = f"{min(a for a, _ in judged):.3f}..{max(b for _, b in judged):.3f}" if judged else "never judged"
        stopped = sum(r["stop_reason"] != "completed" for r in rr)
        by_scale = sum(r["stop_detail"].startswith("the strain gauge reads") for r in rr)
        outside = sum(1 for a, b in judged if a < lo or b > hi)
        out.append(f"{name:18s} {g:5.2f} {len(rr):5d} {span:>15s} {stopped:8d} {by_scale:12d} {outside:18d}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.gauge_scale", description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True, help="the run config (a study config: a preset or a file)")
    ap.add_argument("--scenario", default="robust", help="comma-separated scenario sets or files")
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds per scenario (default 3)")
    ap.add_argument("--seconds", type=float, default=1.2, help="run length (default 1.2 s)")
    ap.add_argument("--gauge", default="", help="comma-separated calibration factors to run besides 1")
    ap.add_argument("--open", action="store_true", help="widen the bounds to 0.01 .. 100 (see every range)")
    ap.add_argument("--json", default="", help="write every run's row to this file")
    ap.add_argument("--record", default="", help="judge this recorded run (its first second) instead")
    a = ap.parse_args(argv)
    if a.record:
        try:
            for g in [1.0] + [float(x) for x in a.gauge.split(",") if x.strip()]:
                r = judge_record(a.config, a.record, g)
                print(f"{a.record} through {a.config}, gauge x {g:g}: judged {r['range'][0]:.3f}..{r['range'][1]:.3f} "
                      f"over {r['window_s'][0]:g}-{r['window_s'][1]:g} s (last {r['last']:.3f}; excitation {r['excitation']:.3g} (1/m)^2 s, "
                      f"{r['rate_hz']:g} Hz)")
        except FileNotFoundError:
            print(f"rtctl.bench.gauge_scale: {a.record}: no record there; give a run directory with "
                  "ticks.parquet (`rtctl run --record`, `rtctl import`)", file=sys.stderr)
            return 2
        except (OSError, KeyError, ValueError) as e:
            print(f"rtctl.bench.gauge_scale: {a.record}: {type(e).__name__}: {e} (the record needs t, "
                  "theta_meas and strain_v columns)", file=sys.stderr)
            return 2
        return 0
    try:
        factors = [1.0] + [float(x) for x in a.gauge.split(",") if x.strip()]
    except ValueError:
        print(f"rtctl.bench.gauge_scale: --gauge {a.gauge!r} must be numbers, e.g. 0.3,3", file=sys.stderr)
        return 2
    sets = [s for s in a.scenario.split(",") if s]
    safety = st.run_config(load_scenarios(sets[0])[0], "hiftc-tuned", base=st.study_config(a.config)).safety
    lo, hi = safety.gauge_scale_min, safety.gauge_scale_max or math.inf
    if not lo:
        print(f"rtctl.bench.gauge_scale: {a.config} has the check off ([safety] gauge_scale_min = 0): "
              "the table's last column uses 0.45 .. 4", file=sys.stderr)
        lo, hi = 0.45, 4.0
    rows = [r for g in factors for r in _runs(a.config, sets, a.seeds, a.seconds, g, a.open)]
    print("\n".join(_table(rows, lo, hi)))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
