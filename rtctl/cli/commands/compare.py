"""`rtctl compare`: HIFTC (paper gains), HIFTC (tuned), BC and PDC on the
simulator with hysteresis and faults, scenario by scenario (rtctl.study.study).

Exit code: 0 only if `hiftc-tuned` was among the controllers and passed every
scenario; 1 if it failed any (or was not run); 2 for a usage/config error;
130 after Ctrl-C (what finished is written, table.json marked incomplete).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ...core.registry import CONTROLLERS
from ...core.paths import writable_dir
from ...core.errors import ConfigError
from . import options
from .executor_options import add_arguments as add_executor_arguments

# The library is imported inside the functions below: `rtctl` imports every command module
# to build its parser, and `rtctl --help` must not load the kernels (numba: seconds when cold).

FIGURES_AUTO_MAX = 4      # figures by default only for small scenario sets


def register(sub) -> None:
    p = sub.add_parser("compare", help="run the paper's comparison study (HIFTC paper/tuned, BC, PDC)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper", metavar="NAME|FILE",
                   help=f"a shipped set ({options.scenario_sets()}), one scenario name from them, or a TOML "
                        "file of [[scenario]] tables (default: paper)")
    options.add_config(p, help="run the study on this run config (a preset such as rotflex, or a TOML file): "
                               "its simulated plant with its rig realism, estimator, safety and controller "
                               "params, with each scenario's keys on top (default: paper-sim, the paper's study)")
    options.add_plant_opt(p)
    options.add_true_plant(p)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override every scenario's duration [s]")
    options.add_seeds(p)
    options.add_criteria(p)
    p.add_argument("--sensitivity", type=float, default=None, metavar="H",
                   help="after the study, rerun it once per true-plant parameter (EI, rho, L, I, T, c, friction, "
                        "gauge gain, motor) times (1 + H), e.g. 1e-5: the worst margin's change and the pass/fail "
                        "flips, in sensitivity.md/json (rtctl.study.sensitivity)")
    options.add_out(p, default="compare-out",
                    help="output directory for table.md, table.json and figures (default: compare-out)")
    options.add_controller(p, metavar="NAME[,NAME...]", old=("--controllers",),
                           help=f"comma-separated controllers (default: "
                                f"{','.join(CONTROLLERS.compare_defaults())}; any of {CONTROLLERS.help_text()})")
    add_executor_arguments(p)
    p.add_argument("--figures", choices=("auto", "on", "off"), default="auto",
                   help=f"PNG figures per scenario (auto: when at most {FIGURES_AUTO_MAX} scenarios)")
    options.add_param(p, help="override one gain/extension key of a controller for this study, e.g. "
                              "hiftc-tuned.strain_feedback=false (KEY=VALUE alone with one --controller; "
                              "TOML value syntax; repeatable)")
    options.add_quiet(p, help="no line per scenario (the pass counts and the files are still printed)")
    p.set_defaults(func=main)


def _controllers(text: str | None) -> tuple:
    from ...study.study import CONTROLLERS
    if text is None:
        return CONTROLLERS
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names:
        raise ConfigError("--controller is empty; give a comma-separated list like hiftc-tuned,pdc")
    return names


def rerun_command(name: str, args) -> list[str]:
    """The command line that reruns this study: every option, defaults included."""
    cmd = ["rtctl", name]
    for key, value in vars(args).items():
        if key in ("func", "command") or value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        if value is True:
            cmd.append(flag)
        elif isinstance(value, list):
            for v in value:
                cmd += [flag, str(v)]
        else:
            cmd += [flag, str(value)]
    return cmd


def provenance(args) -> dict:
    """What table.json needs beyond the results to rerun the study."""
    from ...run.recorder import versions
    from ...study.scenarios import source_record
    return {"command": rerun_command("compare", args), "scenario_source": source_record(args.scenario),
            "versions": versions()}


def main(args) -> int:
    from ...study.executor import TaskPool, parse_spec
    from ...study.figures import write_figures
    from ...study.study import TUNED, judged_text, run_study, scenario_line, study_config, worst_values_text, \
        write_tables

    config = study_config(args.config, options.plant_overrides(args.plant_opt), options.true_plant(args.true_plant))
    scenarios = options.scenarios(args.scenario, args)
    controllers = _controllers(args.controller)
    params = options.controller_params(args.param, controllers, CONTROLLERS)
    spec = parse_spec(args.jobs, args.cluster)
    figures = args.figures == "on" or (args.figures == "auto" and len(scenarios) <= FIGURES_AUTO_MAX)
    out = writable_dir(Path(args.out))
    prov = provenance(args)

    def progress(k, n, s, rows, elapsed):
        if not args.quiet:
            print(scenario_line(k, n, s, rows, elapsed), flush=True)

    if spec.cluster is None:
        spec = type(spec)(jobs=min(spec.jobs, len(scenarios) * len(controllers)))
    with TaskPool(spec) as pool:
        print(f"rtctl compare: {len(scenarios)} scenario(s) x {len(controllers)} controller(s) "
              f"({', '.join(controllers)}), {pool.describe()}, lockstep, config {config.source} -> {out}",
              flush=True)
        # fault-window files: under --out, or (workers elsewhere) in each worker's temp dir
        faults = out / "faults" if spec.same_host else None
        study = run_study(scenarios, controllers, figures=figures, faults_dir=faults,
                          on_scenario=progress, params=params, config=config, executor=pool)
        sens = None
        if args.sensitivity is not None and study.complete:
            from ...study import sensitivity
            print(f"rtctl compare: sensitivity of the worst margin to each true-plant parameter x "
                  f"(1 + {args.sensitivity:g})", flush=True)
            try:
                sens = sensitivity.run(study, args.sensitivity, executor=pool, faults_dir=faults,
                                       on_key=lambda r: print(sensitivity.key_line(r), flush=True))
            except KeyboardInterrupt:
                study.complete = False
    md, js = write_tables(study, out, prov)
    if not study.complete:
        n = len(study.outcomes)
        print(f"\nrtctl compare: interrupted; wrote the {n} of {len(scenarios) * len(controllers)} runs that "
              f"finished to {md} and {js} (marked incomplete)", file=sys.stderr)
        return 130
    pngs = []
    if figures:
        for s in scenarios:
            pngs += write_figures(s, {c: study.outcomes[(s.name, c)] for c in controllers}, out)
    rows = study.rows()
    print()
    for a in study.also_judged_by():          # reported beside; the judging set's counts come last
        print(f"  beside, criteria set {a}:")
        for c in controllers:
            w = study.worst_margin(c, a)
            print(f"  {c:<12} passes {w['passes']}/{w['runs']} under {a}, worst margin {w['margin']:+.4f} "
                  f"({w['criterion']} on {w['scenario']}); worst {worst_values_text(w)}")
    print(f"  judged by {judged_text(study).replace('`', '')}:")
    for c in controllers:
        n = sum(1 for r in rows if r["controller"] == c and r["pass"])
        w = study.worst_margin(c)
        print(f"  {c:<12} passes {n}/{len(scenarios)}, worst margin {w['margin']:+.4f} ({w['criterion']} on "
              f"{w['scenario']})" + (f"; {w['seeds']} noise seeds, largest spread {w['largest_seed_spread']:.4f}"
                                     if "seeds" in w else ""))
        print(f"  {'':<12} worst {worst_values_text(w)}")
    print(f"wrote {md}, {js}" + (f" and {len(pngs)} figure(s)" if pngs else "")
          + f" in {study.wall_s:.1f} s")
    if sens is not None:
        from ...study import sensitivity
        smd, _ = sensitivity.write(sens, out, args.scenario)
        for c, w in sens["worst"].items():
            print(f"  {c:<12} worst margin moves by up to {w['max_abs_delta']:.4f} ({w['key']}) under a "
                  f"{args.sensitivity:g} change; {w['flips']} pass/fail flip(s) -> {smd}")
    if study.tuned is None:
        print(f"rtctl compare: {TUNED} was not run; exit code 1 (the exit code reports {TUNED})",
              file=sys.stderr)
        return 1
    return 0 if study.tuned_all_pass() else 1
