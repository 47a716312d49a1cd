"""`rtctl tune`: search a controller's parameters for the largest worst-case
margin on a scenario set (Optuna, seeded TPE or CMA-ES), on the local process
pool or a Dask cluster (rtctl.study.tune, rtctl.study.executor; docs/tune.md).

    rtctl tune --config paper-sim --scenario robust --trials 150 --seed 1 --validate stress
    rtctl tune --config rotflex --scenario robust --trials 150 --cluster local:2
    rtctl tune ... --resume            # continue after Ctrl-C or a crash (same options)

Writes DIR/best.toml (a run config extending --config with the winning
[controller.params]), report.md, report.json, trials.parquet, history.png,
slice.png, and the Optuna journal (DIR/study.journal unless --storage).
Trial 0 is the config's own set. best.toml is the best trial only if it beats
trial 0 on the objective and (with --validate or --true-plant) on the held-out
set; otherwise it is the config's own set, headed NOT BETTER, and the last line
says so. Exit code: 0 when the best set is better and meets every criterion of
every run (margin > 0), 1 when it is not better or does not meet them, 2 for a
usage/config error, 130 after Ctrl-C.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ...core.console import LiveLine
from ...core.paths import writable_dir
from ...core.errors import ConfigError
from ...core.registry import CONTROLLERS
from . import options
from .executor_options import add_arguments as add_executor_arguments

# The library is imported inside the functions below: `rtctl` imports every command module
# to build its parser, and `rtctl --help` must not load the kernels (numba: seconds when cold).


def register(sub) -> None:
    from ...study.objective import OBJECTIVES
    from ...study.tune import DEFAULT_BATCH, SAMPLERS
    p = sub.add_parser("tune", help="robust gain search with Optuna (local pool or Dask cluster)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    options.add_config(p, default="paper-sim",
                       help="the run config to tune (its plant, estimator, safety; its controller's params are "
                            "the starting point the search overrides)")
    options.add_controller(p, help="the controller to tune (default: the config's; another one starts from "
                                   "its own defaults, not the config's params)")
    options.add_plant_opt(p)
    options.add_true_plant(p, help="the plant the held-out validation runs on, apart from the config (which "
                                   "the search tunes on: the controller's and estimator's view): simulator "
                                   "[plant] keys, absolute (EI=0.15) or relative (EI*=0.9), or a TOML file; "
                                   "without --validate the validation set is --scenario's")
    p.add_argument("--scenario", default="robust", metavar="SET|FILE",
                   help="the scenario set the objective is taken over (default: robust)")
    p.add_argument("--validate", default=None, metavar="SET|FILE",
                   help="a held-out scenario set: the best set's result on it goes into the report")
    p.add_argument("--trials", type=int, default=100, metavar="N",
                   help="complete trials wanted, counting those already in a resumed study (default: 100)")
    p.add_argument("--space", default=None, metavar="FILE",
                   help="TOML of key = {low = .., high = .., log = true|false} (default: the tuned HIFTC's "
                        "gains and extension keys, docs/tune.md)")
    p.add_argument("--objective", choices=OBJECTIVES, default="worst",
                   help="worst: the worst margin over every run and criterion (default); mean-clipped: the "
                        "mean over runs of each run's worst margin clipped to [-1, 1] (docs/tune.md)")
    p.add_argument("--enqueue", action="append", default=[], metavar="CONFIG",
                   help="a run config (preset or TOML) whose value of each space key is evaluated right after "
                        "trial 0 (repeatable; a new study only)")
    p.add_argument("--sampler", choices=SAMPLERS, default="tpe", help="Optuna sampler (default: tpe)")
    p.add_argument("--seed", type=int, default=0, help="the sampler's seed (default: 0)")
    p.add_argument("--batch", type=int, default=DEFAULT_BATCH, metavar="K",
                   help="trials proposed at once and run in parallel; the study depends on it, not on the "
                        f"executor (default: {DEFAULT_BATCH})")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override every scenario's duration [s]")
    options.add_seeds(p)
    options.add_criteria(p)
    p.add_argument("--storage", default=None, metavar="FILE",
                   help="Optuna journal file of the study (default: DIR/study.journal)")
    p.add_argument("--resume", action="store_true",
                   help="continue the study in the storage file (same options); finished trials are kept")
    options.add_out(p, default="tune-out", help="output directory (default: tune-out)")
    add_executor_arguments(p)
    options.add_quiet(p, help="no live progress line")
    p.set_defaults(func=main)


def main(args) -> int:
    from ...study import tune as T
    from ...study.executor import TaskPool, parse_spec
    from ...study.study import study_config

    T._optuna()                                   # installed? one line if not
    if args.trials < 1:
        raise ConfigError(f"--trials = {args.trials}: give at least 1 trial")
    overrides = options.plant_overrides(args.plant_opt)
    if args.controller:
        if args.controller not in CONTROLLERS:
            raise CONTROLLERS.unknown(args.controller)
        own = study_config(args.config).data["controller"]["name"]
        overrides["controller.name"] = args.controller
        if CONTROLLERS.canonical(own) != CONTROLLERS.canonical(args.controller):
            overrides["controller.params"] = {}           # the config's params are another controller's
    config = study_config(args.config, overrides)
    controller = config.data["controller"]["name"]
    truth = options.true_plant(args.true_plant)
    scenarios = options.scenarios(args.scenario, args)
    validate = args.validate or (args.scenario if truth else None)
    held_out = options.scenarios(validate, args) if validate else None
    # the validation's plant: the true plant when one is given, else the config's
    val_config = study_config(args.config, overrides, truth) if truth else config
    space = T.load_space(args.space, controller)
    T.check_space(space, controller, config)
    enqueue = []
    for spec_ in args.enqueue:
        params = T.own_params(space, controller, study_config(spec_, overrides))
        if params is None:
            raise ConfigError(f"--enqueue {spec_}: a space key has no value in that config; give a config "
                              "with every key of --space")
        enqueue.append(params)
    spec = parse_spec(args.jobs, args.cluster)
    out = writable_dir(Path(args.out))
    storage = Path(args.storage) if args.storage else out / "study.journal"
    faults = out / "faults" if spec.same_host else None     # else: each worker's temp dir
    live = LiveLine(sys.stdout)

    def progress(line: str) -> None:
        if not args.quiet:
            live.show("rtctl tune: " + line)

    with TaskPool(spec) as pool:
        label = pool.describe()
        print(f"rtctl tune: {controller} on config {config.source}, {len(scenarios)} scenario(s) "
              f"({args.scenario}), {len(space)} keys, {args.trials} trials, {args.sampler} seed {args.seed}, "
              f"{label} -> {out}", flush=True)
        result = T.tune(config=config, controller=controller, scenarios=scenarios, space=space,
                        trials=args.trials, pool=pool, storage_path=storage, resume=args.resume,
                        sampler=args.sampler, seed=args.seed, batch=args.batch, faults_dir=faults,
                        progress=progress, objective=args.objective, enqueue=enqueue)
        live.end()
        if not result.interrupted and result.best is not None:
            try:
                own = dict(config.data["controller"]["params"])
                result.reference = _cached(result.study, "reference", lambda: T.evaluate_set(
                    scenarios, controller, {}, config, pool, faults, args.objective))
                if held_out is not None:
                    result.validate = {"set": validate, "true_plant": truth,
                                       "best": T.evaluate_set(held_out, controller, result.best["params"],
                                                              val_config, pool, faults, args.objective),
                                       "reference": T.evaluate_set(held_out, controller, {}, val_config, pool,
                                                                   faults, args.objective),
                                       "reference_params": own}
            except KeyboardInterrupt:
                result.interrupted = True
    return _write(result, args, config, controller, label, storage, out)


def _cached(study, key: str, compute):
    """A study-level result kept in the storage (the reference set is not re-run on --resume)."""
    if key in study.user_attrs:
        return study.user_attrs[key]
    value = compute()
    study.set_user_attr(key, value)
    return value


def _write(result, args, config, controller, label, storage, out) -> int:
    from ...study import tune as T
    from .compare import rerun_command
    import pyarrow.parquet as pq
    if result.best is None:
        print("rtctl tune: no trial completed; nothing written", file=sys.stderr)
        return 130 if result.interrupted else 1
    rep = T.report(result, config=config, controller=controller, scen_label=args.scenario,
                   command=rerun_command("tune", args), executor=label, sampler=args.sampler, seed=args.seed,
                   batch=args.batch, trials=args.trials, storage=storage)
    judged = T.verdict(result)
    (out / "best.toml").write_text(T.best_toml(result, config, controller, args.scenario, out, judged), "utf-8")
    (out / "report.json").write_text(json.dumps(rep, indent=1, default=str) + "\n", "utf-8")
    (out / "report.md").write_text(T.report_markdown(rep), "utf-8")
    pq.write_table(T.trials_table(result), out / "trials.parquet")
    T.write_plots(result, out)
    b = result.best
    what = T.OBJECTIVE_LABELS[result.objective]
    print(f"rtctl tune: best trial {b['number']}: {what} {b['margin']:+.4f} "
          f"({b['attrs'].get('binding_criterion')} on {b['attrs'].get('binding_scenario')}), "
          f"{b['attrs'].get('passes')}/{len(b['attrs'].get('scenario_margins') or {})} pass"
          + (f"; the config's own set: {T.objective_value(result.reference):+.4f}" if result.reference else ""))
    if result.validate:
        v, r = result.validate["best"], result.validate["reference"]
        print(f"rtctl tune: on {result.validate['set']} (held out"
              f"{', true plant' if result.validate.get('true_plant') else ''}): {what} "
              f"{T.objective_value(v):+.4f}, {v['passes']}/{v['runs']} pass; the config's own set: "
              f"{T.objective_value(r):+.4f}")
    print(f"wrote {out / 'best.toml'}, report.md, report.json, trials.parquet, history.png, slice.png")
    if result.interrupted:
        print(f"rtctl tune: interrupted; `--resume` with the same options continues the study in {storage}",
              file=sys.stderr)
        return 130
    if not judged["better"]:
        print(f"rtctl tune: NOT BETTER: {judged['why']}; best.toml is the config's own set, marked so -- keep "
              "your config")
        return 1
    return 0 if b["attrs"].get("worst_margin", b["margin"]) > 0 else 1
