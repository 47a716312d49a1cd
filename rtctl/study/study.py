"""The comparison study behind `rtctl compare`: scenarios × controllers.

Every run goes through `rtctl.run.runner.run` — the same loop, estimator, safety
supervisor and actuator path as `rtctl run` — in lockstep on the simulator
(plant "sim", preset "paper"), at the scenario's loop rate with the torque
held between ticks. Runs are spread over worker processes.

Metrics are `rtctl.run.metrics` (the keys of summary.json); `evaluate` checks
them against the criteria of issue #3, which are written into table.json:

* initial tip deflection below 50 mm (the 0 and 20 mm cases): settling (2 %
  band) ≤ 0.7 s, SSE ≤ 3e-3 rad, overshoot ≤ 2 %, max |z(L)| after 1.5 s < 1 mm;
* 50 mm and more (the 88 mm case): settling ≤ 1.2 s, SSE ≤ 3e-3 rad,
  overshoot ≤ 5 %, max |z(L)| after 1.5 s < 2 mm and after 2.5 s < 1 mm;
* every run: peak |τ| (the torque the actuator path demanded, before safety
  limiting) ≤ the scenario's actuator limit, and the run completed.

These are the criteria set `study`, one of the named sets of CRITERIA_SETS a
scenario is judged by (its `criteria` key, or `rtctl compare --criteria NAME`
for every scenario): `completion` is completing alone (no trip), the robustness
cases a tuning set holds to "must not trip"; `wide` is issue #20 item 5's bounds
over the ±20 % envelope (completed, settling ≤ 1.5 s, max |z(L)| after 2.5 s
< 2 mm, ≤ 5 % of ticks at the torque limit). A scenario's `also_judged_by` sets
are reported beside (passes, worst margin) without deciding its pass.
"""

from __future__ import annotations

import json
import hashlib
import math
import os
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from ..run.config import apply_overrides, config_from_mapping, load_run_config
from ..control.gains import HIFTCGains
from ..control.hiftc_tuned import effective_gains
from ..control.factories import create_controller
from ..core import registry
from ..core.errors import ConfigError, RtctlError
from .executor import ExecutorSpec, TaskPool, parse_spec
from ..run.metrics import METRIC_KEYS, TORQUE_LIMIT_KEY, metrics_from_ticks, torque_limit_fraction
from ..run.runner import run
from .scenarios import CRITERIA, Scenario
from .objective import MEAN_CLIP, OBJECTIVES
from . import true_plant

CONTROLLERS = registry.CONTROLLERS.compare_defaults()   # hiftc-paper, hiftc-tuned, bc, pdc
TUNED = "hiftc-tuned"
LARGE_TIP_M = 0.05          # initial |z(L)| from here on uses the 88 mm bounds
PLOT_POINTS = 2500          # traces kept per run for the figures
PROFILE_HZ = 200.0         # beam profiles z(y) recorded for the surface figure (above mode 2)

# (metric, comparison, bound); "<=" or "<".
SMALL_TIP_BOUNDS = (("settling_time_s", "<=", 0.7), ("steady_state_error_rad", "<=", 3e-3),
                    ("overshoot_pct", "<=", 2.0), ("max_abs_tip_after_1p5s_m", "<", 1e-3))
LARGE_TIP_BOUNDS = (("settling_time_s", "<=", 1.2), ("steady_state_error_rad", "<=", 3e-3),
                    ("overshoot_pct", "<=", 5.0), ("max_abs_tip_after_1p5s_m", "<", 2e-3),
                    ("max_abs_tip_after_2p5s_m", "<", 1e-3))
# A bound given as a string is the scenario's attribute of that name.
PEAK_TORQUE_BOUND = ("peak_abs_torque_nm", "<=", "torque_limit_nm")
# #20 item 5: over the ±20 % envelope every run "settles (2 %) within 1.5 s, has |z(L)| < 2 mm
# after 2.5 s and spends <= 5 % of ticks at the torque limit" (and completes without a trip).
WIDE_BOUNDS = (("settling_time_s", "<=", 1.5), ("max_abs_tip_after_2p5s_m", "<", 2e-3),
               (TORQUE_LIMIT_KEY, "<=", 0.05))


@dataclass(frozen=True)
class CriteriaSet:
    """Bounds (metric, op, bound) a run is judged by besides completing (every set
    requires that): `bounds` on every run, then by the initial tip deflection
    `small_tip` (|z(L)(0)| < LARGE_TIP_M) or `large_tip`."""

    doc: str
    bounds: tuple = ()
    small_tip: tuple = ()
    large_tip: tuple = ()


CRITERIA_SETS = {
    "study": CriteriaSet("issue #3's step-response criteria, two tiers by the initial tip deflection",
                         bounds=(PEAK_TORQUE_BOUND,), small_tip=SMALL_TIP_BOUNDS, large_tip=LARGE_TIP_BOUNDS),
    "completion": CriteriaSet("completes without a trip (a robustness case: must not trip)"),
    "wide": CriteriaSet("issue #20 item 5, over the +-20 % envelope: completes without a trip, settles (2 %) "
                        "within 1.5 s, max |z(L)| after 2.5 s below 2 mm, <= 5 % of ticks at the torque limit",
                        bounds=WIDE_BOUNDS),
}
if tuple(CRITERIA_SETS) != CRITERIA:       # the scenario files' choices (rtctl.study.scenarios)
    raise AssertionError(f"CRITERIA_SETS {tuple(CRITERIA_SETS)} != scenarios.CRITERIA {CRITERIA}")


def tuned_name(controllers: Iterable[str]) -> str | None:
    """The one of `controllers` that is hiftc-tuned, by its name or an alias (`hiftc`); else None."""
    return next((c for c in controllers if registry.CONTROLLERS.canonical(c) == TUNED), None)


def criteria(name: str = "study") -> dict:
    """A criteria set as written into table.json (the `study` set: its tiers by
    the initial tip, then "all")."""
    def table(bounds):
        return {m: {"op": op, "bound": _bound_text(b)} for m, op, b in bounds}
    c = CRITERIA_SETS[name]
    tiers = {"initial_tip_below_0.05m": table(c.small_tip), "initial_tip_0.05m_and_above": table(c.large_tip)} \
        if c.small_tip or c.large_tip else {}
    return {
        "name": name, "doc": c.doc, "applies_to": TUNED, **tiers,
        "all": {**table(c.bounds), "stop_reason": {"op": "==", "bound": "completed"}},
        "notes": ("metrics against theta_d from t = 0 (rtctl.run.metrics); settling = 2 % band of the step, "
                  "held to the end, the band edge's last crossing on the samples' linear interpolant; SSE = mean |theta - theta_d| over the last second; peak torque is "
                  "the actuator path's output before safety limiting; torque_limit_tick_fraction = the fraction "
                  "of ticks the safety supervisor clipped at its torque limit"),
    }


def _bound_text(b):
    return f"scenario {b} (default 1.0)" if isinstance(b, str) else b


def bounds_for(s: Scenario) -> tuple:
    c = CRITERIA_SETS[s.criteria]
    return c.large_tip if abs(s.initial_tip_m) >= LARGE_TIP_M else c.small_tip


# The tip criteria "max |z(L)| after T s": their metric -> T [s] (rtctl.run.metrics)
TIP_AFTER_S = {"max_abs_tip_after_1p5s_m": 1.5, "max_abs_tip_after_2p5s_m": 2.5}


def tip_criteria(s: Scenario) -> list[tuple[float, float]]:
    """[(T [s], bound [m])] of the tip criteria `s` is judged by: |z(L)| below the bound after T."""
    return [(TIP_AFTER_S[m], b) for m, _op, b in checks_for(s) if m in TIP_AFTER_S]


def checks_for(s: Scenario) -> tuple:
    """(metric, op, bound) of every criterion a run of `s` is judged by (its criteria
    set's), besides completing; a string bound resolved on `s`."""
    return tuple((m, op, getattr(s, b) if isinstance(b, str) else b)
                 for m, op, b in bounds_for(s) + CRITERIA_SETS[s.criteria].bounds)


WORST_MARGIN = -10.0        # a failed run, a metric that never happened; margins are clipped here


def margins(metrics: dict, s: Scenario, stop_reason: str = "completed") -> dict:
    """Normalised margin 1 - value/bound of each criterion (> 0: met with room;
    `rtctl tune` maximises their minimum), clipped to [WORST_MARGIN, 1]; a metric
    that never happened, or a run that did not complete, is WORST_MARGIN."""
    out = {}
    for key, _, bound in checks_for(s):
        v = metrics.get(key)
        m = 1.0 - v / bound if v is not None and math.isfinite(v) else WORST_MARGIN
        out[key] = min(1.0, max(WORST_MARGIN, m))
    out["completed"] = 1.0 if stop_reason == "completed" else WORST_MARGIN
    return out


def evaluate(metrics: dict, s: Scenario, stop_reason: str = "completed") -> tuple[bool, list[str]]:
    """(pass, list of failed checks as 'metric value op bound')."""
    failed = []
    for key, op, bound in checks_for(s):
        v = metrics.get(key)
        ok = v is not None and math.isfinite(v) and (v <= bound if op == "<=" else v < bound)
        if not ok:
            shown = "never" if v is None else f"{v:.4g}"
            failed.append(f"{key} {shown} (need {op} {bound:g})")
    if stop_reason != "completed":
        failed.append(f"stopped: {stop_reason}")
    return not failed, failed


def score(scenarios: list[Scenario], outcomes: dict, objective: str = "worst") -> dict:
    """The objective and what it is made of, from {scenario name: RunOutcome}:
    worst margin, per criterion its worst margin and binding scenario, passes,
    and `value`, the objective named: "worst" = the worst margin (min over runs and
    criteria), "mean-clipped" = the mean over runs of each run's worst margin clipped
    to [-MEAN_CLIP, MEAN_CLIP] (docs/tune.md "The objective": it rewards passing more
    runs where one failed run holds the worst margin at WORST_MARGIN)."""
    if objective not in OBJECTIVES:
        raise ConfigError(f"objective {objective!r}: use one of {', '.join(OBJECTIVES)}")
    per_crit: dict[str, tuple[float, str]] = {}
    per_scen: dict[str, float] = {}
    passes = 0
    for s in scenarios:
        o = outcomes[s.name]
        m = margins(o.metrics, s, o.stop_reason)
        per_scen[s.name] = min(m.values())
        passes += evaluate(o.metrics, s, o.stop_reason)[0]
        for k, v in m.items():
            if k not in per_crit or v < per_crit[k][0]:
                per_crit[k] = (v, s.name)
    worst_value = {}                 # the largest value of each criterion's metric (None: never happened)
    for k in per_crit:
        vals = [outcomes[s.name].metrics.get(k) for s in scenarios if k in outcomes[s.name].metrics]
        if vals:
            worst_value[k] = None if any(v is None for v in vals) else max(vals)
    crit, (value, scen) = min(per_crit.items(), key=lambda kv: kv[1][0])
    mean_clipped = sum(min(max(m, -MEAN_CLIP), MEAN_CLIP) for m in per_scen.values()) / len(per_scen)
    return {"margin": value, "binding_criterion": crit, "binding_scenario": scen, "passes": passes,
            "objective": objective, "value": value if objective == "worst" else mean_clipped,
            "mean_clipped": mean_clipped,
            "runs": len(scenarios),
            "criteria": {k: {"margin": v, "scenario": n} for k, (v, n) in per_crit.items()},
            "scenario_margins": per_scen, "worst_values": worst_value}


# -- the run config a study starts from ---------------------------------------

DEFAULT_CONFIG = "paper-sim"


@dataclass(frozen=True)
class StudyConfig:
    """The run config every run of a study starts from (`rtctl compare --config`),
    resolved to plain data (RunConfig.to_dict) so a job carries it to any worker
    process or machine and table.json can record exactly what ran."""

    source: str
    data: dict
    given: bool = False          # False: the paper-sim study as it always was
    true_plant: dict = field(default_factory=dict)   # --true-plant as given (in data["plant"], resolved)

    def record(self) -> dict:
        out = {"source": self.source, "given": self.given, "resolved": self.data}
        if self.true_plant:
            out["true_plant"] = self.true_plant
        return out


def study_config(spec: str | None = None, overrides: dict | None = None,
                 truth: dict | None = None) -> StudyConfig:
    """A preset name or TOML path (None = paper-sim) with `overrides` ({"plant.KEY": value},
    --plant-opt), validated; its plant must be the simulator: the study's metrics are on
    the simulator's true θ and z(L). `truth` (--true-plant, rtctl.study.true_plant): the
    simulator's [plant] keys, absolute or relative to the config's, that make the true
    plant; the controller and the estimator keep the config's view, the gauge's calibration
    too (`true_plant.pin_gauge_view`)."""
    cfg = load_run_config(spec or DEFAULT_CONFIG, overrides or None)
    if cfg.plant.name != "sim":
        raise ConfigError(f"--config {spec}: its plant is {cfg.plant.name!r}, but a study runs on the "
                          "simulator (metrics on its true theta and z(L)); use a config with [plant] "
                          "name = \"sim\" (e.g. rotflex, paper-sim)")
    data = cfg.to_dict()
    data.pop("source", None)
    true_plant.pin_gauge_view(data)
    if truth:
        data["plant"] = {**data["plant"], **true_plant.resolve(truth, data["plant"], "--true-plant")}
        true_plant.check(data["plant"], "--true-plant")
    return StudyConfig(cfg.source, data, given=spec is not None, true_plant=dict(truth or {}))


# -- one run --------------------------------------------------------------------

# A parameter of a study (`--param`, a `rtctl tune` space key) is a controller
# gain, or, spelled with one of these prefixes, a run-config key of the estimator
# (its filter's noise intensities are tuned together with the gains).
CONFIG_PARAM_PREFIXES = ("estimator.",)


def param_path(key: str) -> str:
    """The run-config path of a study parameter: `beta2` -> controller.params.beta2,
    `estimator.kalman.mode_noise` -> itself."""
    return key if key.startswith(CONFIG_PARAM_PREFIXES) else f"controller.params.{key}"


def run_config(s: Scenario, controller: str, faults_dir: Path | None = None, params: dict | None = None,
               base: StudyConfig | None = None, noise_seed: int = 0):
    """The RunConfig of one (scenario, controller) run: the study's config with the
    scenario's keys on top. The config's [controller.params] apply when it names
    this controller; `params` (--param) override them key by key. `noise_seed` k:
    the simulator's sensor-noise seed is the config's + k (0: the config's own)."""
    base = base or study_config(None)
    faults = s.faults
    if not isinstance(faults, str):
        faults = _faults_spec(s, faults_dir)
    torque_limit = s.torque_limit_nm
    if base.given:                # a scenario never raises the config's own safety limit
        torque_limit = min(torque_limit, base.data["safety"]["torque_limit_nm"])
    ov = {
        "run.duration_s": s.duration_s, "run.rate_hz": s.rate_hz, "run.pace": "lockstep",
        "run.theta_d": s.theta_d, "run.rt_priority": 0, "run.lock_memory": False, "run.cpu": -1,
        "plant.initial_tip_m": s.initial_tip_m,
        "actuator.hysteresis": s.hysteresis, "actuator.faults": faults,
        "actuator.bouc_wen": {k: getattr(s.bouc_wen, k) for k in ("mu1", "mu2", "beta", "n", "chi")},
        "controller.name": controller,
        "safety.torque_limit_nm": torque_limit, "telemetry.enabled": False,
    }
    for k, v in (params or {}).items():     # dotted: merges into the config
        ov[param_path(k)] = v
    for k, v in true_plant.resolve(s.plant, base.data["plant"], f"scenario {s.name}: plant").items():
        ov[f"plant.{k}"] = v
    if noise_seed:
        ov["plant.seed"] = int(base.data["plant"].get("seed", 0)) + noise_seed
    return config_from_mapping(apply_overrides(base.data, ov), base.source)


def _faults_spec(s: Scenario, faults_dir: Path | None) -> str:
    """A window list / random table as the spec string the run config takes."""
    f = s.faults
    if isinstance(f, dict) and set(f) == {"random"}:
        return "random:" + ",".join(f"{k}={v}" for k, v in f["random"].items())
    windows = f["window"] if isinstance(f, dict) else f
    lines = []
    for w in windows:
        lines.append("[[window]]")
        lines += [f"{k} = {float(v)!r}" for k, v in w.items()]
    text = "\n".join(lines) + "\n"
    if faults_dir is not None:
        d, name = Path(faults_dir), f"{s.name}.faults.toml"
    else:          # named by its contents: any worker, on any machine, writes the same file once
        d = Path(tempfile.gettempdir())
        name = f"rtctl-faults-{hashlib.sha256(text.encode()).hexdigest()[:16]}.toml"
    d.mkdir(parents=True, exist_ok=True)
    path = d / name
    # Runs of one scenario may write it at once (one per controller): replace, never truncate.
    tmp = d / f".{name}.{os.getpid()}.tmp"
    tmp.write_text(text, "utf-8")
    os.replace(tmp, path)
    return str(path)


def _decimate(n: int) -> slice:
    return slice(None, None, max(1, n // PLOT_POINTS))


@dataclass
class RunOutcome:
    scenario: str
    controller: str
    metrics: dict
    stop_reason: str
    wall_s: float
    traces: dict = field(default_factory=dict)      # decimated t, theta, ... for figures
    profiles: tuple | None = None                   # (t[nt], y[ny], Z[nt, ny])
    error: str = ""
    seed: int = 0                                   # the noise seed of this run (config's + seed)
    # Judged over several noise seeds: [{"seed", "margin", "pass", "metrics", "stop_reason"}] of
    # every seed; this outcome is the worst seed's (worst_of_seeds).
    seed_runs: list = field(default_factory=list)


def run_one(job: tuple) -> RunOutcome:
    """Worker: (scenario, controller, want_figures, faults_dir, params, base config[, noise
    seed]) → RunOutcome."""
    s, controller, figures, faults_dir, params, base = job[:6]
    noise_seed = job[6] if len(job) > 6 else 0
    t0 = time.perf_counter()
    try:
        cfg = run_config(s, controller, faults_dir, params, base, noise_seed)
        res = run(cfg, record_dir=None, telemetry=None, realtime_tuning=False,
                  record_profile_hz=PROFILE_HZ if figures else 0.0)
    except RtctlError as e:       # a trip raised from inside the loop, a bad config...
        return RunOutcome(s.name, controller, {k: None for k in (*METRIC_KEYS, TORQUE_LIMIT_KEY)}, f"error: {e}",
                          time.perf_counter() - t0, error=str(e), seed=noise_seed)
    cols = res.columns
    metrics = dict(res.summary.get("metrics") or metrics_from_ticks(cols))   # (the summary's, from the same columns)
    # at the limit the supervisor clipped to (the config's, the scenario's and the plant's least)
    metrics[TORQUE_LIMIT_KEY] = torque_limit_fraction(cols["tau_cmd"], res.summary["safety"]["torque_limit_nm"])
    out = RunOutcome(s.name, controller, metrics, res.stop_reason, time.perf_counter() - t0, seed=noise_seed)
    if figures:
        sl = _decimate(len(cols["t"]))
        def pick(a, b):
            x = cols[a]
            return x if np.all(np.isfinite(x)) else cols[b]
        # u_fd, u_f, fault_active are declared by HIFTC, the hysteresis, the faults: NaN without them
        nan = np.full(len(cols["t"]), np.nan)
        out.traces = {"t": cols["t"][sl].copy(), "theta": pick("true_theta", "theta")[sl].copy(),
                      "z_tip": pick("true_z_tip", "z_tip")[sl].copy(),
                      **{c: cols.get(c, nan)[sl].copy() for c in ("u_fd", "u_f", "v_cmd", "tau_cmd", "fault_active")}}
        if res.profiles:
            out.profiles = res.profile_arrays()
    return out


def seed_jobs(s: Scenario, controller: str, figures: bool, faults_dir: Path | None, params: dict | None,
              config: "StudyConfig") -> list[tuple]:
    """The run_one jobs of one (scenario, controller): one per noise seed (figures: of seed 0)."""
    return [(s, controller, figures and k == 0, faults_dir, params, config, *((k,) if k else ()))
            for k in range(s.seeds)]


def run_margin(o: RunOutcome, s: Scenario) -> float:
    """A run's worst normalised margin over the criteria it is judged by."""
    return min(margins(o.metrics, s, o.stop_reason).values())


def worst_of_seeds(s: Scenario, runs: list[RunOutcome]) -> RunOutcome:
    """The outcome a scenario is judged by: its worst seed (lowest margin; a tie: the
    lowest seed), with every seed's margin and pass in `seed_runs`. One seed: itself."""
    if len(runs) == 1:
        return runs[0]
    runs = sorted(runs, key=lambda o: o.seed)
    rows = [{"seed": o.seed, "margin": run_margin(o, s), "pass": evaluate(o.metrics, s, o.stop_reason)[0],
             "metrics": o.metrics, "stop_reason": o.stop_reason} for o in runs]
    worst = min(range(len(runs)), key=lambda i: (rows[i]["margin"], i))
    drawn = runs[0]                     # the figures are seed 0's (seed_jobs records its traces only)
    out = runs[worst]
    return RunOutcome(out.scenario, out.controller, out.metrics, out.stop_reason, sum(o.wall_s for o in runs),
                      traces=drawn.traces, profiles=drawn.profiles, error=out.error, seed=out.seed,
                      seed_runs=rows)


def rejudged(s: Scenario, o: RunOutcome, name: str) -> tuple[Scenario, RunOutcome]:
    """(s, o) as criteria set `name` judges them: the scenario with that set, the outcome
    of its worst seed under it (each seed's metrics are in `o.seed_runs`)."""
    s = replace(s, criteria=name, also_judged_by=())
    if not o.seed_runs:
        return s, o
    runs = [RunOutcome(o.scenario, o.controller, r["metrics"], r["stop_reason"], 0.0, seed=r["seed"])
            for r in o.seed_runs]
    worst = worst_of_seeds(s, runs)
    worst.wall_s, worst.traces, worst.profiles = o.wall_s, o.traces, o.profiles
    return s, worst


def misses(failed_lists: Iterable[list[str]]) -> dict:
    """{criterion or 'stopped: REASON': how many runs miss it}, from `evaluate`'s failed lists."""
    out: dict[str, int] = {}
    for failed in failed_lists:
        for f in failed:
            key = f if f.startswith("stopped: ") else f.split(" ")[0]
            out[key] = out.get(key, 0) + 1
    return out


# -- the study ----------------------------------------------------------------

@dataclass
class StudyResult:
    scenarios: list
    controllers: tuple
    outcomes: dict            # (scenario name, controller) → RunOutcome
    wall_s: float
    config: StudyConfig | None = None
    complete: bool = True     # False: interrupted (Ctrl-C); outcomes holds what finished
    params: dict = field(default_factory=dict)    # --param overrides {controller: {key: value}}

    def row(self, s: Scenario, c: str) -> dict:
        o = self.outcomes[(s.name, c)]
        ok, failed = evaluate(o.metrics, s, o.stop_reason)
        row = {"scenario": s.name, "params": s.params(), "controller": c, "metrics": o.metrics,
               "pass": ok, "failed": failed, "stop_reason": o.stop_reason, "wall_s": round(o.wall_s, 4)}
        if o.seed_runs:                    # judged on the worst of several noise seeds
            ms = [r["margin"] for r in o.seed_runs]
            row["seeds"] = {"worst_seed": o.seed, "margins": ms, "spread": max(ms) - min(ms),
                            "passes": sum(r["pass"] for r in o.seed_runs),
                            TORQUE_LIMIT_KEY: [r["metrics"].get(TORQUE_LIMIT_KEY) for r in o.seed_runs]}
        if s.also_judged_by:               # the sets reported beside, each on its own worst seed
            row["also_judged_by"] = {}
            for name in s.also_judged_by:
                s2, o2 = rejudged(s, o, name)
                ok2, failed2 = evaluate(o2.metrics, s2, o2.stop_reason)
                row["also_judged_by"][name] = {"pass": ok2, "failed": failed2, "worst_seed": o2.seed}
        return row

    def rows(self) -> list[dict]:
        """One row per finished (scenario, controller), in study order."""
        return [self.row(s, c) for s in self.scenarios for c in self.controllers
                if (s.name, c) in self.outcomes]

    @property
    def tuned(self) -> str | None:
        """The controller run as hiftc-tuned (its name or an alias such as `hiftc`), else None."""
        return tuned_name(self.controllers)

    def judged_by(self) -> dict:
        """{criteria set: how many scenarios it judges} (CRITERIA_SETS order)."""
        n = {name: sum(s.criteria == name for s in self.scenarios) for name in CRITERIA_SETS}
        return {k: v for k, v in n.items() if v}

    def also_judged_by(self) -> tuple:
        """The criteria sets some scenario reports beside its own (CRITERIA_SETS order)."""
        return tuple(name for name in CRITERIA_SETS if any(name in s.also_judged_by for s in self.scenarios))

    def worst_margin(self, c: str, criteria: str | None = None) -> dict | None:
        """Controller c's worst normalised margin over the finished scenarios (`score`:
        min over runs and criteria of 1 - value/bound), where it binds, and the largest spread of
        a scenario's margin over its noise seeds; None if none finished. `criteria`: under that
        set, reported beside (also_judged_by), over the scenarios that report it."""
        done = [s for s in self.scenarios if (s.name, c) in self.outcomes
                and (criteria is None or criteria in s.also_judged_by)]
        if not done:
            return None
        pairs = [(s, self.outcomes[(s.name, c)]) for s in done]
        if criteria is not None:
            pairs = [rejudged(s, o, criteria) for s, o in pairs]
        sc = score([s for s, _ in pairs], {s.name: o for s, o in pairs})
        out = {"margin": sc["margin"], "criterion": sc["binding_criterion"], "scenario": sc["binding_scenario"],
               "passes": sc["passes"], "runs": sc["runs"], "worst_values": sc["worst_values"],
               "misses": misses([evaluate(o.metrics, s, o.stop_reason)[1] for s, o in pairs])}
        if criteria is not None:
            return {"criteria": criteria, **out}
        spread = [(max(r["margin"] for r in o.seed_runs) - min(r["margin"] for r in o.seed_runs), s.name)
                  for s in done if (o := self.outcomes[(s.name, c)]).seed_runs]
        if spread:
            out["largest_seed_spread"], out["largest_spread_scenario"] = max(spread)
            out["seeds"] = max(s.seeds for s in done)
        return out

    def tuned_all_pass(self) -> bool:
        if self.tuned is None or not self.complete:
            return False
        return all(self.row(s, self.tuned)["pass"] for s in self.scenarios)


def run_study(scenarios: list[Scenario], controllers: Iterable[str] = CONTROLLERS, *, jobs: int = 2,
              figures: bool = False, faults_dir: Path | None = None,
              on_scenario: Callable[[int, int, Scenario, dict, float], None] | None = None,
              params: dict | None = None, config: StudyConfig | None = None,
              executor: "ExecutorSpec | TaskPool | None" = None) -> StudyResult:
    """Run every (scenario, controller) on `executor` (an ExecutorSpec, an open
    TaskPool to share, or None = the local pool of `jobs` processes); call
    `on_scenario(k, n, s, rows_by_controller, elapsed)` as each scenario completes
    (all its controllers). Ctrl-C returns what finished (`complete = False`)."""
    controllers = tuple(controllers)
    if not scenarios:
        raise ConfigError("no scenarios to run")
    for c in controllers:
        if c not in registry.CONTROLLERS:
            raise ConfigError(f"--controller: unknown controller {c!r}; use any of {', '.join(CONTROLLERS)}")
    if executor is None:
        executor = parse_spec(jobs, None)
    params = params or {}
    config = config or study_config(None)
    for c in controllers:            # bad gains: one line now, not a failed run per scenario
        _check_gains(run_config(scenarios[0], c, faults_dir, params.get(c), config))
    check_plants(scenarios, config)
    job_list = [j for s in scenarios for c in controllers
                for j in seed_jobs(s, c, figures, faults_dir, params.get(c), config)]
    t0 = time.perf_counter()
    outcomes: dict = {}
    by_seed: dict = {}
    pending = {s.name: len(controllers) for s in scenarios}
    by_name = {s.name: s for s in scenarios}
    done = 0

    def collect(o: RunOutcome) -> None:
        nonlocal done
        s = by_name[o.scenario]
        runs = by_seed.setdefault((o.scenario, o.controller), [])
        runs.append(o)
        if len(runs) < s.seeds:
            return
        outcomes[(o.scenario, o.controller)] = worst_of_seeds(s, runs)
        pending[o.scenario] -= 1
        if pending[o.scenario] == 0:
            done += 1
            s = by_name[o.scenario]
            if on_scenario is not None:
                res = StudyResult(scenarios, controllers, outcomes, 0.0)
                on_scenario(done, len(scenarios), s, {c: res.row(s, c) for c in controllers},
                            time.perf_counter() - t0)

    own = not isinstance(executor, TaskPool)
    if own and isinstance(executor, ExecutorSpec) and executor.cluster is None:
        executor = ExecutorSpec(jobs=min(executor.jobs, len(job_list)))
    pool = TaskPool(executor) if own else executor
    complete = True
    try:
        for _, o in pool.map_unordered(run_one, job_list):
            collect(o)
    except KeyboardInterrupt:        # keep what finished; the caller writes it, marked incomplete
        complete = False
        pool.close(cancel=True)
    finally:
        if own and complete:
            pool.close()
    return StudyResult(list(scenarios), controllers, outcomes, time.perf_counter() - t0, config, complete,
                       params)


def _check_gains(cfg) -> None:
    create_controller(cfg.controller.name, cfg.controller.params)


def check_plants(scenarios: list[Scenario], config: StudyConfig) -> None:
    """Each distinct true plant of the scenarios through the simulator's own checks: an
    unknown key or a bad value is one line naming the scenario, not a failed run each."""
    seen = set()
    for s in scenarios:
        if not s.plant:
            continue
        base = config.data["plant"]
        plant = {**base, "initial_tip_m": s.initial_tip_m,
                 **true_plant.resolve(s.plant, base, f"scenario {s.name}: plant")}
        key = json.dumps(plant, sort_keys=True, default=str)
        if key not in seen:
            seen.add(key)
            true_plant.check(plant, f"scenario {s.name}: plant")


# -- tables -----------------------------------------------------------------------

_MD_COLS = (("overshoot_pct", "OS %", "{:.2f}"), ("settling_time_s", "t_s [s]", "{:.3f}"),
            ("steady_state_error_rad", "SSE [rad]", "{:.2e}"), ("max_abs_tip_m", "max abs z(L) [mm]", "mm"),
            ("tip_below_1mm_after_s", "abs z(L) < 1 mm after [s]", "{:.3f}"),
            ("max_abs_tip_after_1p5s_m", "max abs z(L) after 1.5 s [mm]", "mm"),
            ("max_abs_tip_after_2p5s_m", "after 2.5 s [mm]", "mm"),
            ("peak_abs_torque_nm", "peak abs tau [N m]", "{:.3f}"),
            (TORQUE_LIMIT_KEY, "ticks at tau limit [%]", "%"), ("torque_energy", "int tau^2 dt", "{:.4f}"))


def _cell(v, fmt: str) -> str:
    if v is None:
        return "never"
    if not math.isfinite(v):
        return str(v)
    if fmt == "%":
        return f"{v * 100:.2f}"
    return f"{v * 1000:.3f}" if fmt == "mm" else fmt.format(v)


def gains_note(study: StudyResult) -> list[str]:
    """Effective linear gains of the HIFTC sets the study ran — with the config's
    params and --param overrides, as the runs had them (why the paper's set does
    not track)."""
    lines = []
    for c in study.controllers:
        cfg = run_config(study.scenarios[0], c, None, study.params.get(c), study.config)
        ctrl = create_controller(c, cfg.controller.params)
        g = getattr(ctrl, "gains", None)
        if not isinstance(g, HIFTCGains):    # BC, PDC: no z1, rho_hat
            continue
        e = effective_gains(g)
        over = study.params.get(c)
        note = f"; overrides {', '.join(f'{k} = {v}' for k, v in over.items())}" if over else ""
        lines.append(f"- `{c}`: z1(0) = {e['z1']:.4f}, effective kp = rho_hat z1 beta2 = "
                     f"{e['kp_nm_per_rad']:.4g} N m/rad, kd = rho_hat z1 alpha = {e['kd_nm_s_per_rad']:.4g} "
                     f"N m s/rad (rho_hat(0) = {g.rho0:g}, alpha = {g.alpha:g}, beta2 = {g.beta2:g}{note})")
    return lines


def table_markdown(study: StudyResult) -> str:
    rows = study.rows()
    cfg = study.config or study_config(None)
    out = ["# rtctl compare", "",
           f"{len(study.scenarios)} scenario(s) x {len(study.controllers)} controller(s), lockstep through "
           f"rtctl.run.runner on config {cfg.source}, {study.wall_s:.1f} s wall. Metrics against theta_d from "
           "t = 0, on the simulator's true theta and z(L).", ""]
    if not study.complete:
        out += [f"**INCOMPLETE (interrupted): {len(rows)} of {len(study.scenarios) * len(study.controllers)} "
                "runs finished; only those are below.**", ""]
    also = study.also_judged_by()
    header = ["scenario", "controller"] + [h for _, h, _ in _MD_COLS] + ["pass"] + [f"pass ({a})" for a in also]
    out.append("| " + " | ".join(header) + " |")
    out.append("|" + "---|" * len(header))
    for r in rows:
        m = r["metrics"]
        cells = [r["scenario"], r["controller"]] + [_cell(m.get(k), f) for k, _, f in _MD_COLS]
        cells.append("PASS" if r["pass"] else "fail")
        judged = r.get("also_judged_by", {})
        cells += [("PASS" if judged[a]["pass"] else "fail") if a in judged else "" for a in also]
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "## Pass count", "", f"judged by {judged_text(study)}", ""]
    for c in study.controllers:
        n = sum(1 for r in rows if r["controller"] == c and r["pass"])
        w = study.worst_margin(c)
        out.append(f"- `{c}`: {n}/{len(study.scenarios)}" + (f"; worst values: {worst_values_text(w)}" if w else ""))
    for a in also:
        out += ["", f"Beside, criteria set `{a}` ({CRITERIA_SETS[a].doc}):", ""]
        for c in study.controllers:
            w = study.worst_margin(c, a)
            if w is not None:
                out.append(f"- `{c}`: {w['passes']}/{w['runs']}, worst margin {w['margin']:+.4f} "
                           f"({w['criterion']} on {w['scenario']}); worst values: {worst_values_text(w)}")
    out += ["", "## Worst margin", "",
            "min over the runs and criteria of 1 - value/bound (> 0: every criterion met; a failed run is "
            f"{WORST_MARGIN:g}); with several noise seeds each scenario is judged on its worst seed.", ""]
    for c in study.controllers:
        w = study.worst_margin(c)
        if w is not None:
            out.append(f"- `{c}`: {w['margin']:+.4f} ({w['criterion']} on {w['scenario']})"
                       + (f"; {w['seeds']} noise seeds, largest spread of a scenario's margin over its seeds "
                          f"{w['largest_seed_spread']:.4f} ({w['largest_spread_scenario']})" if "seeds" in w else ""))
    out += ["", "## Criteria (for hiftc-tuned; the others are judged by the same bounds)", ""]
    for name in [*study.judged_by(), *also]:
        c = CRITERIA_SETS[name]
        out.append(f"- `{name}`: {c.doc}")
        if c.small_tip or c.large_tip:
            out.append("  - initial tip < 50 mm: " + _bounds_text(c.small_tip))
            out.append("  - initial tip >= 50 mm: " + _bounds_text(c.large_tip))
        out.append("  - all: " + ", ".join([_bounds_text(c.bounds)] * bool(c.bounds) + ["run completed"]))
    note = gains_note(study)
    if note:
        out += ["", "## Effective gains of the HIFTC sets (at u_a = 0, t = 0)", ""] + note
    fails = [r for r in rows if not r["pass"] and r["controller"] == study.tuned]
    if fails:
        out += ["", "## hiftc-tuned misses", ""]
        out += [f"- {r['scenario']}: " + "; ".join(r["failed"]) for r in fails]
    return "\n".join(out) + "\n"


def _bounds_text(bounds) -> str:
    def b_(b):
        return f"the scenario's {b} (1.0 N m by default)" if isinstance(b, str) else f"{b:g}"
    return ", ".join(f"{k} {op} {b_(b)}" for k, op, b in bounds)


def judged_text(study: StudyResult) -> str:
    """Which criteria sets judged the study: `study` (36), or `study` (30), `completion` (6)."""
    return ", ".join(f"`{k}` ({n})" for k, n in study.judged_by().items())


def worst_values_text(w: dict) -> str:
    """The worst value of each criterion's metric and the misses (StudyResult.worst_margin
    under a set reported beside)."""
    def one(k, v):
        if v is None:
            return f"{k} never"
        return f"{k} {v * 100:.2f} %" if k == TORQUE_LIMIT_KEY else f"{k} {v:.4g}"
    text = ", ".join(one(k, v) for k, v in w.get("worst_values", {}).items())
    miss = w.get("misses")
    return text + ("; misses: " + ", ".join(f"{k} {n}" for k, n in miss.items()) if miss else "")


def table_json(study: StudyResult, provenance: dict | None = None) -> dict:
    """Everything to rerun the study: the resolved config, the --param overrides,
    each scenario's settings (and, in `provenance`, the command, the scenario
    file's contents and hash, the versions). `criteria` is the set that judged the
    most scenarios; `judged_by` counts the scenarios each set judged, and
    `criteria_sets` has every set that judged or was reported beside."""
    rows = study.rows()
    judged = study.judged_by()
    also = study.also_judged_by()
    extra = {}
    if also:
        extra["also_judged_by"] = {a: {c: study.worst_margin(c, a) for c in study.controllers} for a in also}
    return {"criteria": criteria(max(judged, key=judged.get)), "judged_by": judged,
            "criteria_sets": {name: criteria(name) for name in dict.fromkeys([*judged, *also])},
            **extra,
            "controllers": list(study.controllers),
            "complete": study.complete, "runs_finished": len(rows),
            "runs_total": len(study.scenarios) * len(study.controllers),
            "config": (study.config or study_config(None)).record(),
            "overrides": study.params,
            **(provenance or {}),
            "tuned_all_pass": study.tuned_all_pass(),
            "worst_margin": {c: study.worst_margin(c) for c in study.controllers},
            "wall_s": round(study.wall_s, 3),
            "results": rows}


def write_tables(study: StudyResult, out_dir: Path, provenance: dict | None = None) -> tuple[Path, Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = out_dir / "table.md"
    js = out_dir / "table.json"
    md.write_text(table_markdown(study), "utf-8")
    js.write_text(json.dumps(table_json(study, provenance), indent=1, default=_json_default) + "\n", "utf-8")
    return md, js


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def scenario_line(k: int, n: int, s: Scenario, rows: dict, elapsed: float) -> str:
    """One pass/fail line per scenario (with progress)."""
    parts = []
    for c, r in rows.items():
        parts.append(f"{c} {'PASS' if r['pass'] else 'fail'}")
    eta = elapsed / k * (n - k) if k else 0.0
    tuned = rows.get(tuned_name(rows))
    why = ""
    if tuned is not None and not tuned["pass"]:
        why = "  [" + "; ".join(tuned["failed"]) + "]"
    return (f"[{k:>{len(str(n))}}/{n}] {s.name:<28} " + " | ".join(parts)
            + f"   ({elapsed:.1f} s, eta {eta:.0f} s){why}")
