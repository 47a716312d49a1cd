"""`rtctl tune`: a robust gain search with Optuna, on the study's executor.

The objective of a parameter set is its **worst normalised margin**: over
every run of the scenario set and every criterion of the study
(`rtctl.study.study.checks_for`), the minimum of 1 − value/bound (> 0: every
criterion met, with that much room; a failed run or a trip is
`study.WORST_MARGIN`). Optuna's seeded TPE (or CMA-ES) sampler proposes the
sets; each trial's runs are tasks on the executor (`rtctl.study.executor`), so
trials run in parallel on the local pool or a Dask cluster.

Trials are asked in batches of `batch` and told back in trial order when the
batch has finished, so the sampler sees the same history whatever executor ran
the runs and however fast: a study depends on its options (config, scenarios,
space, sampler, seed, batch), not on where it ran.

The Optuna storage (a journal file, `optuna.storages.JournalStorage`) holds
every finished trial; `resume=True` continues a study after Ctrl-C or a crash:
finished trials are never evaluated again (a proposal equal to a finished
trial takes that trial's result), and the trials that were in flight are
evaluated once more with the same parameters. The study in a storage file is
named after a fingerprint of the options, so a file from another study is
refused instead of mixed in.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from ..core.errors import ConfigError
from ..core.schema import from_mapping, meta
from .objective import OBJECTIVES

if TYPE_CHECKING:               # (annotations only: scenarios loads the kernels, and `rtctl tune --help` must not)
    from .scenarios import Scenario

SAMPLERS = ("tpe", "cmaes")
DEFAULT_BATCH = 4
INSTALL_HINT = "pip install 'rtctl[tune]' (Optuna)"
STUDY_PREFIX = "rtctl-tune-"


@dataclass(frozen=True)
class Dim:
    """One searched key: `key = {low = .., high = .., log = true}` in a --space file."""

    low: float = field(metadata=meta(doc="lowest value"))
    high: float = field(metadata=meta(doc="highest value"))
    log: bool = False

    def check(self, key: str) -> None:
        if not self.low < self.high:
            raise ConfigError(f"space.{key}: low = {self.low:g} must be below high = {self.high:g}")
        if self.log and self.low <= 0.0:
            raise ConfigError(f"space.{key}: log = true needs low > 0 (got {self.low:g})")


# The default space for hiftc-tuned: its law's gains and the extensions' numeric
# keys, wide ranges that contain the shipped set (presets/gains/tuned.toml) but
# are not centred on it (in the unit cube of the space the shipped set sits at
# 0.40, 0.63, 0.39, 0.41, 0.26, 0.30). docs/tune.md gives each range's reason.
DEFAULT_SPACE = {
    "beta2": Dim(40.0, 400.0, log=True),             # kp = rho z1 beta2 [N m/rad]; shipped 100.8
    "alpha": Dim(0.5, 5.0, log=True),                # kd = rho z1 alpha [N m s/rad]; shipped 2.153
    "strain_gain": Dim(150.0, 5000.0, log=True),     # G [1/s] of EI G/(s+a); shipped 593.6
    "strain_corner_rad_s": Dim(2.0, 50.0, log=True), # a [rad/s]; shipped 7.58
    "integral_rate": Dim(0.0, 20.0),                 # lambda_i [1/s]; shipped 5.18
    "reference_time_s": Dim(0.3, 1.2),               # min-jerk duration [s]; shipped 0.57
}
DEFAULT_SPACE_FOR = "hiftc-tuned"


def _optuna():
    try:
        import optuna
    except ImportError:
        raise ConfigError(f"rtctl tune needs Optuna, which is not installed: {INSTALL_HINT}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


# -- the space ------------------------------------------------------------------

def load_space(path: str | None, controller: str) -> dict[str, Dim]:
    """--space FILE (TOML of `key = {low, high, log}`), or the default space."""
    if path is None:
        if controller not in (DEFAULT_SPACE_FOR, "hiftc"):
            raise ConfigError(f"the default space is for {DEFAULT_SPACE_FOR}; the config's controller is "
                              f"{controller!r}: give --space FILE with its keys")
        return dict(DEFAULT_SPACE)
    from ..core.tomlfile import read_toml_file
    data = read_toml_file(path, "space file")
    if not data:
        raise ConfigError(f"space file {path!r} has no keys; write lines like beta2 = {{low = 40, high = 400, "
                          "log = true}")
    space = {}
    for key, spec in data.items():
        if not isinstance(spec, dict):
            raise ConfigError(f"{path}: {key} must be a table {{low = .., high = .., log = false}}")
        d = from_mapping(Dim, spec, where=f"{path}: {key}")
        d.check(key)
        space[key] = d
    return space


def check_space(space: dict[str, Dim], controller: str, config) -> None:
    """Every key a parameter of the controller, both ends accepted by its schema:
    one line naming the key now, not a failed study."""
    from ..control.factories import create_controller
    from .scenarios import load_scenarios
    from .study import CONFIG_PARAM_PREFIXES, run_config
    s = load_scenarios("paper")[0]
    for key, d in space.items():
        d.check(key)
        owner = "the run config" if key.startswith(CONFIG_PARAM_PREFIXES) else f"controller {controller}"
        for end in (d.low, d.high):
            try:
                cfg = run_config(s, controller, None, {key: end}, config)   # the config's schema
                create_controller(controller, cfg.controller.params)
            except ConfigError as e:
                if "unknown key" in str(e):
                    raise ConfigError(f"space: unknown key {key!r} for {owner} ({e})") from None
                raise ConfigError(f"space: {key} = {end:g} is not accepted by {owner}: {e}") from None


# -- scoring --------------------------------------------------------------------

OBJECTIVE_LABELS = {"worst": "worst margin", "mean-clipped": "mean clipped margin"}


def score(scenarios: list[Scenario], outcomes: dict, objective: str = "worst") -> dict:
    """The objective of a set from {scenario name: RunOutcome}: rtctl.study.study.score;
    its `value` is the objective named (`worst`: the worst margin that `rtctl compare`
    reports too; `mean-clipped`: the mean of each run's worst margin clipped to [-1, 1])."""
    from .study import score as study_score
    return study_score(scenarios, outcomes, objective)


def objective_value(sc: dict) -> float:
    """A score's objective value (a reference stored by an older study has only `margin`)."""
    return sc.get("value", sc["margin"])


# -- the study in its storage -----------------------------------------------------

def fingerprint_parts(config, controller: str, scenarios: list[Scenario], space: dict[str, Dim],
                      sampler: str, seed: int, batch: int, objective: str = "worst") -> dict:
    """What a study depends on, part by part ({"config": ..., "scenarios": ..., ...}).
    The objective is a part only when it is not the default, so a study started
    before --objective existed keeps its name (and resumes)."""
    parts = {"config": config.data, "controller": controller,
             "scenarios": [{"name": s.name, **s.params()} for s in scenarios],
             "space": {k: [d.low, d.high, d.log] for k, d in sorted(space.items())},
             "sampler": sampler, "seed": seed, "batch": batch}
    if objective != "worst":
        parts["objective"] = objective
    return parts


def _digest(what) -> str:
    return hashlib.sha256(json.dumps(what, sort_keys=True, default=str).encode()).hexdigest()[:16]


def fingerprint(config, controller: str, scenarios: list[Scenario], space: dict[str, Dim], sampler: str,
                seed: int, batch: int, objective: str = "worst") -> str:
    return _digest(fingerprint_parts(config, controller, scenarios, space, sampler, seed, batch, objective))


def part_digests(parts: dict) -> dict:
    """{part: its own digest}: stored with a study, so a mismatch can say which part changed."""
    return {k: _digest(v) for k, v in parts.items()}


def open_storage(path: Path):
    _optuna()
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
    lock = JournalFileOpenLock(str(path)) if sys.platform.startswith("win") else None  # symlinks need rights there
    try:
        return JournalStorage(JournalFileBackend(str(path), lock_obj=lock))
    except Exception as e:        # a file that is not an Optuna journal
        raise ConfigError(f"--storage {str(path)!r} is not an Optuna journal file ({type(e).__name__}: {e}); "
                          "give a new file name") from None


def _changed_parts(optuna, storage, names: list[str], digests: dict | None) -> str:
    """`config, seed` when the study in the file was started with another config and seed
    (read from its stored part digests); "" when the file's study predates them."""
    if not digests:
        return ""
    for n in names:
        try:
            theirs = optuna.load_study(study_name=n, storage=storage).user_attrs.get("part_digests") or {}
        except Exception:
            continue
        changed = [k for k in digests if k in theirs and theirs[k] != digests[k]]
        if changed:
            return ", ".join(changed)
    return ""


def open_study(storage_path: Path, name: str, resume: bool, sampler: str, seed: int,
               digests: dict | None = None):
    """The study `name` in the storage file: new (the file must hold no other
    study), or resumed (it must be there). A resumed study's sampler draws a new
    stream (seed + trials so far), so the first run's random start-up
    proposals do not come back."""
    optuna = _optuna()
    exists = storage_path.exists() and storage_path.stat().st_size > 0
    if resume and not exists:
        raise ConfigError(f"--resume: nothing to resume, {str(storage_path)!r} does not exist; run without "
                          "--resume to start the study")
    storage = open_storage(storage_path)
    try:
        names = [s.study_name for s in optuna.get_all_study_summaries(storage, include_best_trial=False)]
    except Exception as e:
        raise ConfigError(f"--storage {str(storage_path)!r} is not an Optuna journal file ({type(e).__name__}); "
                          "give a new file name") from None
    if names and name not in names:
        changed = _changed_parts(optuna, storage, names, digests)
        what = (f"its {changed} differ from these options" if changed else
                "other config, scenarios, space, sampler, seed, batch or objective")
        raise ConfigError(f"--storage {str(storage_path)!r} holds another study ({', '.join(names)}): {what}; "
                          "give a new --storage file, or the options that study was started with")
    if name in names and not resume:
        raise ConfigError(f"--storage {str(storage_path)!r} already holds this study; pass --resume to "
                          "continue it, or give a new --storage file")
    study = optuna.create_study(study_name=name, storage=storage, direction="maximize", load_if_exists=True,
                                sampler=optuna.samplers.RandomSampler(seed=seed))
    if digests and "part_digests" not in study.user_attrs:
        study.set_user_attr("part_digests", digests)
    study.sampler = make_sampler(sampler, seed + len(study.trials))
    return study


def make_sampler(kind: str, seed: int):
    optuna = _optuna()
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True)
    if kind == "cmaes":
        import importlib.util
        if importlib.util.find_spec("cmaes") is None:     # Optuna's CMA-ES sampler is built on it
            raise ConfigError("--sampler cmaes needs the cmaes package: pip install 'rtctl[tune]'") from None
        return optuna.samplers.CmaEsSampler(seed=seed)
    raise ConfigError(f"--sampler {kind!r}: use one of {', '.join(SAMPLERS)}")


# -- running it ------------------------------------------------------------------

@dataclass
class TuneResult:
    study: Any
    space: dict
    best: dict | None             # {"number", "params", "score"}
    wall_s: float
    trials_run: int               # trials evaluated by this invocation
    interrupted: bool = False
    reference: dict | None = None  # the config's own set on the scenario set
    validate: dict | None = None   # {"set", "best": score, "reference": score}
    own: dict | None = None        # trial 0, the config's own set: {"number", "params", "margin"}
    objective: str = "worst"       # what a trial's value ("margin" of best / own) is: OBJECTIVE_LABELS


def tune(*, config, controller: str, scenarios: list[Scenario], space: dict[str, Dim], trials: int,
         pool, storage_path: Path, resume: bool = False, sampler: str = "tpe", seed: int = 0,
         batch: int = DEFAULT_BATCH, faults_dir: Path | None = None,
         progress: Callable[[str], None] | None = None, objective: str = "worst",
         enqueue: list[dict] | None = None) -> TuneResult:
    """Run the study until `trials` trials are complete (counting those already in
    the storage), maximising `objective` (study.OBJECTIVES). `enqueue`: parameter
    sets evaluated right after trial 0 (a new study only). Ctrl-C stops it cleanly:
    the finished trials stay, the ones in flight are marked failed and evaluated
    again on --resume."""
    _optuna()
    from optuna.distributions import FloatDistribution
    from optuna.trial import TrialState
    from .study import run_one, seed_jobs, worst_of_seeds

    if objective not in OBJECTIVES:
        raise ConfigError(f"--objective {objective!r}: use one of {', '.join(OBJECTIVES)}")
    if not (isinstance(trials, int) and trials >= 1):
        raise ConfigError(f"--trials = {trials!r}: give at least 1 trial")
    if not (isinstance(batch, int) and batch >= 1):
        raise ConfigError(f"--batch = {batch!r}: give an integer >= 1")
    parts = fingerprint_parts(config, controller, scenarios, space, sampler, seed, batch, objective)
    name = STUDY_PREFIX + _digest(parts)
    study = open_study(storage_path, name, resume, sampler, seed, part_digests(parts))
    study.set_user_attr("rtctl", {"controller": controller, "config": config.source,
                                  "scenarios": [s.name for s in scenarios], "seed": seed, "sampler": sampler,
                                  "batch": batch, "objective": objective,
                                  "space": {k: vars(d) for k, d in space.items()}})
    _requeue_unfinished(study)
    if not study.trials:                 # trial 0: the config's own set, so no trial is judged alone
        own = own_params(space, controller, config)
        if own is not None:
            study.enqueue_trial(own, user_attrs={OWN_SET: True})
        for params in enqueue or ():
            study.enqueue_trial(params, user_attrs={"enqueued": True})
    dists = {k: FloatDistribution(d.low, d.high, log=d.log) for k, d in space.items()}
    by_params = {_key(t.params): t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))}

    def n_complete() -> int:
        return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))

    t0 = time.perf_counter()
    ran = 0
    best_seen = max([t.value for t in by_params.values()], default=-math.inf)
    interrupted = False
    in_flight: list = []
    results: list[dict] = []
    seed_runs: list[dict] = []                    # per trial: {scenario: [RunOutcome of each noise seed]}
    by_name = {s.name: s for s in scenarios}
    reuse: dict[int, Any] = {}
    tasks: dict[int, tuple[int, str]] = {}        # task id → (index in batch, scenario)

    def tell(i: int) -> bool:
        """Tell trial i of the batch if its runs are all in; False if not."""
        nonlocal ran
        trial = in_flight[i]
        if i in reuse:
            old = reuse[i]
            for k, v in old.user_attrs.items():
                trial.set_user_attr(k, v)
            trial.set_user_attr("same_as_trial", old.number)
            study.tell(trial, old.value)
            return True
        if len(results[i]) < len(scenarios):
            return False
        sc = score(scenarios, results[i], objective)
        for k in ("binding_criterion", "binding_scenario", "passes", "criteria", "scenario_margins",
                  "worst_values", "mean_clipped"):
            trial.set_user_attr(k, sc[k])
        trial.set_user_attr("worst_margin", sc["margin"])
        trial.set_user_attr("cpu_s", sum(o.wall_s for o in results[i].values()))
        study.tell(trial, sc["value"])
        by_params[_key(trial.params)] = study.trials[trial.number]
        ran += 1
        return True

    try:
        while n_complete() < trials:
            before = n_complete()
            want = min(batch, trials - before)
            with warnings.catch_warnings():   # trial 0 may lie outside the space: it is the config's set
                warnings.filterwarnings("ignore", message="Fixed parameter .* out of range", category=UserWarning)
                in_flight = [study.ask(dists) for _ in range(want)]
            tasks = {}
            results = [{} for _ in in_flight]
            seed_runs = [{} for _ in in_flight]
            reuse = {}
            for i, trial in enumerate(in_flight):
                old = by_params.get(_key(trial.params))
                if old is not None:                       # never evaluate the same set twice
                    reuse[i] = old
                    continue
                for s in scenarios:
                    for job in seed_jobs(s, controller, False, faults_dir, dict(trial.params), config):
                        tasks[pool.submit(run_one, job)] = (i, s.name)
            finished = len(reuse)
            while tasks:
                tid, outcome = pool.next_done()
                i, sname = tasks.pop(tid)
                runs = seed_runs[i].setdefault(sname, [])
                runs.append(outcome)
                if len(runs) < by_name[sname].seeds:
                    continue
                results[i][sname] = worst_of_seeds(by_name[sname], runs)
                if len(results[i]) == len(scenarios):
                    finished += 1
                    last = score(scenarios, results[i], objective)["value"]
                    best_seen = max(best_seen, last)
                    if progress is not None:
                        progress(_progress_line(before + finished, trials, best_seen, last, t0, ran + finished))
            for i in range(len(in_flight)):                # tell in trial order: the same history anywhere
                tell(i)
            in_flight = []
    except KeyboardInterrupt:
        interrupted = True
        for tid, outcome in pool.finished():    # runs done but not yet collected
            if tid in tasks:
                i, sname = tasks[tid]
                runs = seed_runs[i].setdefault(sname, [])
                runs.append(outcome)
                if len(runs) == by_name[sname].seeds:
                    results[i][sname] = worst_of_seeds(by_name[sname], runs)
        pool.close(cancel=True)
        for i, trial in enumerate(in_flight):   # keep what finished; the rest is evaluated on --resume
            if not tell(i):
                study.tell(trial, state=TrialState.FAIL)
    wall = time.perf_counter() - t0
    best = None
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if done:
        b = max(done, key=lambda t: (t.value, -t.number))
        best = {"number": b.number, "params": dict(b.params), "margin": b.value, "attrs": dict(b.user_attrs)}
    o = own_trial(study)
    own = None if o is None else {"number": o.number, "params": dict(o.params), "margin": o.value,
                                  "passes": o.user_attrs.get("passes")}
    return TuneResult(study, space, best, wall, ran, interrupted, own=own, objective=objective)


OWN_SET = "config_own_set"      # user attr of trial 0: the config's own parameter set


def own_params(space: dict[str, Dim], controller: str, config) -> dict | None:
    """The config's own value of every space key (its [controller.params], else the
    controller's defaults; estimator keys from the resolved config): trial 0. None when
    a key has no value to read (then the reference set is the only comparison)."""
    from ..control.factories import create_controller
    from .scenarios import load_scenarios
    from .study import param_path, run_config
    cfg = run_config(load_scenarios("paper")[0], controller, None, None, config)
    ctrl = create_controller(controller, cfg.controller.params)
    own = {}
    for key in space:
        path = param_path(key)
        if path.startswith("controller.params."):
            name = path[len("controller.params."):]
            v = cfg.controller.params.get(name)
            for obj in (getattr(ctrl, "gains", None), getattr(ctrl, "ext", None), ctrl):
                if v is None and obj is not None:
                    v = getattr(obj, name, None)
        else:
            v = cfg.to_dict()
            for part in path.split("."):
                v = v.get(part) if isinstance(v, dict) else None
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            return None
        d = space[key]
        if d.log and v <= 0.0:
            # trial 0 must be the config's own set (the never-worse guard compares with it); a
            # value outside a range is fine (the sampler only warns), but not 0 on a log scale
            raise ConfigError(f"the config's own {key} = {v:g} cannot be a trial of its log-scale range "
                              f"[{d.low:g}, {d.high:g}]: give {key} a linear range (log = false), "
                              f"or set it > 0 in the config")
        own[key] = float(v)
    return own


def own_trial(study):
    """Trial 0 of the study if it is the config's own set and complete, else None."""
    from optuna.trial import TrialState
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        if t.user_attrs.get(OWN_SET):
            return t
    return None


def _fewer_passes(best: int | None, own: int | None) -> str | None:
    """'passes N runs against the config's own M' when the best set passes fewer, else None."""
    if best is None or own is None or best >= own:
        return None
    return f"passes {best} runs against the config's own {own}"


def verdict(result: "TuneResult") -> dict:
    """Is the best set better than the config's own? {"better": bool, "why": one line}.
    Better = strictly above the config's own set on the objective and, when a held-out
    set was run, on it too, passing no fewer runs on either (a higher worst margin bought
    with runs lost elsewhere is not better); otherwise best.toml is the config's own set, marked."""
    b, ref, val = result.best, result.own, result.validate
    what = OBJECTIVE_LABELS[getattr(result, "objective", "worst")]
    if ref is None and result.reference is not None:    # no trial 0 (a space key without a value to read,
        ref = {"number": None, "margin": objective_value(result.reference)}   # a study from before it)
    if b is None or ref is None:
        return {"better": False, "why": "no result for the config's own set to compare with"}
    own = f"trial {ref['number']}" if ref["number"] is not None else "the reference run"
    if b["number"] == ref["number"] or not b["margin"] > ref["margin"]:
        return {"better": False, "why": f"no trial beat the config's own set ({own}: {what} "
                                        f"{ref['margin']:+.4f}) on the objective"}
    fewer = _fewer_passes(b.get("attrs", {}).get("passes"), ref.get("passes"))
    if fewer:
        return {"better": False, "why": f"the best trial {b['number']} raises the {what} ({b['margin']:+.4f} "
                                        f"against {ref['margin']:+.4f}) but {fewer} on the objective's set"}
    fewer = None if val is None else _fewer_passes(val["best"].get("passes"), val["reference"].get("passes"))
    if fewer:
        return {"better": False, "why": f"the best trial {b['number']} {fewer} on {val['set']} (held out"
                                        f"{', true plant' if val.get('true_plant') else ''})"}
    if val is not None and not objective_value(val["best"]) > objective_value(val["reference"]):
        return {"better": False, "why": f"the best trial {b['number']} ({b['margin']:+.4f} against "
                                        f"{ref['margin']:+.4f}) is no better on {val['set']} (held out"
                                        f"{', true plant' if val.get('true_plant') else ''}): "
                                        f"{objective_value(val['best']):+.4f} against the config's own "
                                        f"{objective_value(val['reference']):+.4f}"}
    return {"better": True, "why": f"trial {b['number']} beats the config's own set ({b['margin']:+.4f} against "
                                   f"{ref['margin']:+.4f}" + (f"; on {val['set']}: {objective_value(val['best']):+.4f} "
                                   f"against {objective_value(val['reference']):+.4f})" if val is not None else ")")}


def _requeue_unfinished(study) -> None:
    """Trials that never finished (a crash left them RUNNING, Ctrl-C marked them
    FAIL) are proposed again, first, with the same parameters — once each."""
    from optuna.trial import TrialState
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)
    trials = study.get_trials(deepcopy=False)
    done = {_key(t.params) for t in trials if t.state == TrialState.COMPLETE}
    queued = {t.user_attrs.get("requeued_from") for t in trials}
    for t in trials:
        if t.state == TrialState.FAIL and t.number not in queued and _key(t.params) not in done:
            study.enqueue_trial(t.params, user_attrs={"requeued_from": t.number})
            done.add(_key(t.params))


def _key(params: dict) -> tuple:
    return tuple(sorted((k, float(v)) for k, v in params.items()))


def _progress_line(done: int, total: int, best: float, last: float, t0: float, ran: int) -> str:
    el = time.perf_counter() - t0
    rate = ran / el if el > 0 else 0.0
    eta = (total - done) / rate if rate > 0 else float("nan")
    return (f"trials {done}/{total}  best margin {best:+.4f}  last {last:+.4f}  "
            f"{rate * 60:.1f} trials/min  eta {_hms(eta)}")


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def evaluate_set(scenarios: list[Scenario], controller: str, params: dict, config, pool,
                 faults_dir: Path | None, objective: str = "worst") -> dict:
    """One parameter set on a scenario set (the reference, --validate): its score."""
    from .study import run_study
    st = run_study(scenarios, (controller,), faults_dir=faults_dir, params={controller: params},
                   config=config, executor=pool)
    if not st.complete:
        raise KeyboardInterrupt
    return score(scenarios, {s.name: st.outcomes[(s.name, controller)] for s in scenarios}, objective)


# -- outputs ----------------------------------------------------------------------

def extends_path(source: str, out_dir: Path | None) -> str:
    """What best.toml's `extends` says: a preset's name, or the tuned config file's path
    relative to `out_dir` (where best.toml is written: the pair moves to the rig PC
    together); absolute only where no relative path exists (another Windows drive)."""
    if source.startswith("preset:"):
        return source[len("preset:"):]
    target = Path(source).resolve()
    if out_dir is None:
        return str(target)
    try:
        return Path(os.path.relpath(target, Path(out_dir).resolve())).as_posix()
    except ValueError:
        return str(target)


def best_toml(result: TuneResult, config, controller: str, scen_label: str, out_dir: Path | None = None,
              judged: dict | None = None) -> str:
    """A run config that extends the tuned one with the winning params (the
    estimator's in their own table); `out_dir`: where it is written (see extends_path).
    `judged` (verdict): when the best is not better than the config's own set, the file
    is the config's own set (trial 0), headed NOT BETTER."""
    from .study import param_path
    b = result.best
    base = extends_path(config.source, out_dir)
    if judged is not None and not judged["better"]:
        own = result.own or {"params": {}}
        lines = [f"# rtctl tune: NOT BETTER -- {judged['why']}.",
                 "# This file is the config's own set, unchanged: keep using your config.",
                 f"extends = {json.dumps(base)}", "", "[controller]", f"name = {json.dumps(controller)}"]
        params = own["params"]
    else:
        lines = [f"# rtctl tune: trial {b['number']}, the best of {_n_complete(result)} trials on {scen_label}:",
                 f"# {OBJECTIVE_LABELS[result.objective]} {b['margin']:+.4f} (binding: {b['attrs'].get('binding_criterion')} "
                 f"on {b['attrs'].get('binding_scenario')})"
                 + (f"; {judged['why']}." if judged is not None else "."),
                 "# Use it at once: rtctl run --config best.toml; rtctl compare --config best.toml",
                 f"extends = {json.dumps(base)}", "", "[controller]", f"name = {json.dumps(controller)}"]
        params = b["params"]
    tables: dict[str, list[str]] = {}          # "controller.params" / "estimator.kalman" -> lines
    for k, v in sorted(params.items()):
        table, _, name = param_path(k).rpartition(".")
        tables.setdefault(table, []).append(f"{name} = {float(v)!r}")
    for table, body in tables.items():
        lines += ["", f"[{table}]", *body]
    return "\n".join(lines) + "\n"


def _n_complete(result: TuneResult) -> int:
    from optuna.trial import TrialState
    return len(result.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def trials_table(result: TuneResult):
    """Every trial: parameters, objective, per-criterion margins, binding case."""
    import pyarrow as pa
    rows = []
    crits = sorted({c for t in result.study.trials for c in (t.user_attrs.get("criteria") or {})})
    scen = sorted({c for t in result.study.trials for c in (t.user_attrs.get("scenario_margins") or {})})
    for t in result.study.trials:
        a = t.user_attrs
        r = {"trial": t.number, "state": t.state.name, "margin": t.value,
             "worst_margin": a.get("worst_margin"),
             "passes": a.get("passes"), "binding_criterion": a.get("binding_criterion"),
             "binding_scenario": a.get("binding_scenario"), "same_as_trial": a.get("same_as_trial"),
             "cpu_s": a.get("cpu_s")}
        for k in result.space:
            r[f"param.{k}"] = t.params.get(k)
        for c in crits:
            r[f"margin.{c}"] = (a.get("criteria") or {}).get(c, {}).get("margin")
        for k, v in (a.get("worst_values") or {}).items():
            r[f"worst.{k}"] = v
        for n in scen:
            r[f"scenario_margin.{n}"] = (a.get("scenario_margins") or {}).get(n)
        rows.append(r)
    cols = list(dict.fromkeys(k for r in rows for k in r))
    return pa.table({c: [r.get(c) for r in rows] for c in cols})


# Units of the default space's keys for the plots' axes (other keys: from their name's suffix).
PARAM_UNITS = {"beta2": "kp/(rho0 z1), N m/rad", "alpha": "kd/(rho0 z1), N m s/rad", "strain_gain": "1/s",
               "strain_corner_rad_s": "rad/s", "integral_rate": "1/s", "reference_time_s": "s"}
UNIT_SUFFIXES = (("_rad_s", "rad/s"), ("_nm_s", "N m s"), ("_nm", "N m"), ("_hz", "Hz"), ("_s", "s"),
                 ("_m", "m"), ("_v", "V"))
MARGIN_LINEAR_BAND = 1.0     # the margin axis is linear in [-1, 1] (where sets differ), log below


def param_label(key: str) -> str:
    """`strain_corner_rad_s` -> `strain_corner_rad_s [rad/s]`: an axis label with the key's unit."""
    unit = PARAM_UNITS.get(key) or next((u for suf, u in UNIT_SUFFIXES if key.endswith(suf)), None)
    return f"{key} [{unit}]" if unit else key


def _margin_axis(ax, y: list[float]) -> None:
    """Every trial on the axis: linear in [-1, 1], logarithmic below (a failed run is
    study.WORST_MARGIN = -10), with the 0 line (every criterion met above it)."""
    import matplotlib.ticker
    from .study import WORST_MARGIN
    ax.set_yscale("symlog", linthresh=MARGIN_LINEAR_BAND, linscale=2.0)
    lo = min(y + [-0.1])
    ax.set_ylim(lo * 1.6 if lo < -MARGIN_LINEAR_BAND else lo - 0.1, 1.05)
    ticks = [v for v in (1.0, 0.5, 0.0, -0.5, -1.0, WORST_MARGIN, 10 * WORST_MARGIN) if v >= lo * 1.6]
    ax.yaxis.set_major_locator(matplotlib.ticker.FixedLocator(ticks))
    ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(
        lambda v, _: f"{v:g} (failed)" if v == WORST_MARGIN else f"{v:g}"))
    ax.axhline(0.0, color="k", lw=0.6)


def _param_axis(ax, d: Dim, key: str) -> None:
    """The parameter's range, labelled with its unit; a log axis gets 1-2-5 ticks so a
    range of less than a decade still has several labels."""
    import matplotlib.ticker
    ax.set_xscale("log" if d.log else "linear")
    if d.log:
        ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlim(d.low, d.high)
    ax.set_xlabel(param_label(key))


def write_plots(result: TuneResult, out: Path) -> list[Path]:
    """history.png (margin per trial, best so far) and slice.png (margin against each
    parameter); every finished trial is drawn, failed ones at study.WORST_MARGIN."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker
    from optuna.trial import TrialState
    done = [t for t in result.study.trials if t.state == TrialState.COMPLETE]
    x = [t.number for t in done]
    y = [t.value for t in done]
    best, acc = [], -math.inf
    for v in y:
        acc = max(acc, v)
        best.append(acc)
    paths = []
    fig, ax = plt.subplots(figsize=(8, 4.2), layout="constrained")
    ax.plot(x, y, "o", ms=4, color="0.4", label="trial")
    ax.step(x, best, where="post", color="C0", label="best so far")
    if result.reference is not None:
        ax.axhline(objective_value(result.reference), color="C1", ls="--", label="the config's own set")
    _margin_axis(ax, y + ([objective_value(result.reference)] if result.reference is not None else []))
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlim(-0.5, max(x + [0]) + 0.5)
    ax.set_xlabel("trial")
    ax.set_ylabel("worst normalised margin\nmin(1 - value/bound)")
    ax.set_title("rtctl tune: margin per trial (> 0: every criterion met; log scale below -1)")
    fig.legend(loc="outside lower center", ncols=3)
    paths.append(out / "history.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    keys = list(result.space)
    cols = min(3, len(keys))
    rows = math.ceil(len(keys) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), layout="constrained", squeeze=False)
    for ax, k in zip(axes.flat, keys):
        px = [t.params[k] for t in done]
        sc = ax.scatter(px, y, c=x, s=14, cmap="viridis")
        if result.best is not None:
            ax.plot([result.best["params"][k]], [result.best["margin"]], "r*", ms=12)
        _param_axis(ax, result.space[k], k)
        _margin_axis(ax, y)
        ax.set_ylabel("worst margin")
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    fig.colorbar(sc, ax=axes, label="trial")
    fig.suptitle("slice plot: worst margin vs each parameter (red star: best; log scale below -1)")
    paths.append(out / "slice.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def importances(result: TuneResult) -> dict:
    """Optuna's PED-ANOVA parameter importances (no extra dependency), {} if too few trials."""
    optuna = _optuna()
    import warnings
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ev = optuna.importance.PedAnovaImportanceEvaluator()
            imp = optuna.importance.get_param_importances(result.study, evaluator=ev)
        return {k: float(v) for k, v in imp.items()}
    except Exception:          # too few complete trials, a degenerate distribution
        return {}


def report(result: TuneResult, *, config, controller: str, scen_label: str, command: list[str],
           executor: str, sampler: str, seed: int, batch: int, trials: int, storage: Path) -> dict:
    from optuna.trial import TrialState
    from ..run.recorder import versions
    done = result.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    top = sorted(done, key=lambda t: (-t.value, t.number))[:10]
    return {
        "command": command, "config": config.source, "controller": controller, "scenarios": scen_label,
        "executor": executor, "sampler": sampler, "seed": seed, "batch": batch, "trials_wanted": trials,
        "objective": result.objective,
        "trials_complete": len(done), "trials_run_now": result.trials_run, "interrupted": result.interrupted,
        "wall_s": round(result.wall_s, 3),
        "trials_per_minute": round(result.trials_run / result.wall_s * 60, 3) if result.wall_s > 0 else None,
        "storage": str(storage), "study_name": result.study.study_name,
        "space": {k: vars(d) for k, d in result.space.items()},
        "best": result.best, "reference": result.reference, "validate": result.validate,
        "own_set": result.own, "verdict": verdict(result),
        "importance": importances(result) if len(done) >= 4 else {},
        "top": [{"trial": t.number, "margin": t.value, "passes": t.user_attrs.get("passes"),
                 "worst_margin": t.user_attrs.get("worst_margin"),
                 "binding": f"{t.user_attrs.get('binding_criterion')} on {t.user_attrs.get('binding_scenario')}",
                 "params": dict(t.params)} for t in top],
        "versions": versions(),
    }


def report_markdown(rep: dict) -> str:
    b = rep["best"]
    out = ["# rtctl tune", "",
           f"`{' '.join(rep['command'])}`", "",
           f"Config `{rep['config']}`, controller `{rep['controller']}`, scenarios `{rep['scenarios']}`; "
           f"{rep['trials_complete']} complete trials ({rep['trials_run_now']} evaluated by this run"
           f"{', INTERRUPTED' if rep['interrupted'] else ''}), sampler {rep['sampler']} seed {rep['seed']} batch "
           f"{rep['batch']}, on {rep['executor']}: {rep['wall_s']:.1f} s wall"
           + (f", {rep['trials_per_minute']:.2f} trials/min" if rep["trials_per_minute"] else "") + ".", "",
           ("Objective: the worst normalised margin, min over runs and criteria of (1 - value/bound); "
            "> 0 means every criterion of every run is met (a failed run counts as -10)."
            if rep.get("objective", "worst") == "worst" else
            "Objective (`--objective mean-clipped`): the mean over runs of each run's worst normalised margin "
            "min over criteria of (1 - value/bound), clipped to [-1, 1]; 'margin' below is that mean."), ""]
    if b is None:
        return "\n".join(out + ["No trial completed."]) + "\n"
    a = b["attrs"]
    v = rep.get("verdict")
    if v is not None:
        out += [("**Better than the config's own set:** " if v["better"] else
                 "**NOT BETTER than the config's own set (best.toml is that set, unchanged):** ") + v["why"] + ".", ""]
    out += ["## Best set", "", f"Trial {b['number']}: {OBJECTIVE_LABELS[rep.get('objective', 'worst')]} **{b['margin']:+.4f}**, "
            f"{a.get('passes')}/{len(a.get('scenario_margins') or {})} scenarios pass; binding: "
            f"`{a.get('binding_criterion')}` on `{a.get('binding_scenario')}`.", "",
            "| key | value | range | scale |", "|---|---|---|---|"]
    for k, v in b["params"].items():
        d = rep["space"][k]
        out.append(f"| {k} | {v:.6g} | [{d['low']:g}, {d['high']:g}] | {'log' if d['log'] else 'linear'} |")
    out += ["", "Margin per criterion (worst over the scenarios) and where it binds:", "",
            "| criterion | margin | binding scenario |", "|---|---|---|"]
    for k, v in sorted(a.get("criteria", {}).items(), key=lambda kv: kv[1]["margin"]):
        out.append(f"| {k} | {v['margin']:+.4f} | {v['scenario']} |")
    ref = rep.get("reference")
    if ref is not None:
        out += ["", "## The config's own set (reference, not a trial)", "",
                f"Worst margin {ref['margin']:+.4f}, {ref['passes']}/{ref['runs']} pass; binding "
                f"`{ref['binding_criterion']}` on `{ref['binding_scenario']}`. Best / reference = "
                + (f"{b['margin'] / ref['margin']:.3f}" if ref["margin"] > 0 else "n/a (reference margin <= 0)")
                + "."]
    val = rep.get("validate")
    if val is not None:
        vb, vr = val["best"], val.get("reference")
        out += ["", f"## Held-out set `{val['set']}` (--validate; not tuned on)", "",
                "| set | worst margin | passes | binding |", "|---|---|---|---|",
                f"| best (trial {b['number']}) | {vb['margin']:+.4f} | {vb['passes']}/{vb['runs']} | "
                f"{vb['binding_criterion']} on {vb['binding_scenario']} |"]
        if vr is not None:
            out.append(f"| the config's own set | {vr['margin']:+.4f} | {vr['passes']}/{vr['runs']} | "
                       f"{vr['binding_criterion']} on {vr['binding_scenario']} |")
        fails = [n for n, m in vb["scenario_margins"].items() if m <= 0]
        if fails:
            out.append("")
            out.append("Best set misses: " + ", ".join(f"`{n}` ({vb['scenario_margins'][n]:+.3f})" for n in fails))
    if rep.get("importance"):
        out += ["", "## Parameter importance (Optuna PED-ANOVA)", ""]
        out += [f"- {k}: {v:.3f}" for k, v in rep["importance"].items()]
    out += ["", "## Top trials", "", "| trial | margin | passes | binding | " + " | ".join(rep["space"]) + " |",
            "|" + "---|" * (4 + len(rep["space"]))]
    for t in rep["top"]:
        out.append(f"| {t['trial']} | {t['margin']:+.4f} | {t['passes']} | {t['binding']} | "
                   + " | ".join(f"{t['params'][k]:.4g}" for k in rep["space"]) + " |")
    out += ["", "Files: `best.toml` (extends the config with the best `[controller.params]`), `report.json`, "
            "`trials.parquet` (every trial), `history.png`, `slice.png`; the Optuna journal: "
            f"`{rep['storage']}` (`--resume` continues it)."]
    return "\n".join(out) + "\n"
