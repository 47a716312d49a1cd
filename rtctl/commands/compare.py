"""`rtctl compare`: HIFTC (paper gains), HIFTC (tuned), BC and PDC on the
simulator with hysteresis and faults, scenario by scenario (rtctl.study).

Exit code: 0 only if `hiftc-tuned` was among the controllers and passed every
scenario; 1 if it failed any (or was not run); 2 for a usage/config error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import ConfigError

FIGURES_AUTO_MAX = 4      # figures by default only for small scenario sets


def register(sub) -> None:
    p = sub.add_parser("compare", help="run the paper's comparison study (HIFTC paper/tuned, BC, PDC)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="paper", metavar="NAME|FILE",
                   help="a shipped set (paper, robust), one scenario name from them, or a TOML file "
                        "of [[scenario]] tables (default: paper)")
    p.add_argument("--config", default=None, metavar="FILE|PRESET",
                   help="run the study on this run config (a preset such as rotflex, or a TOML file): "
                        "its simulated plant with its rig realism, estimator, safety and controller "
                        "params, with each scenario's keys on top (default: paper-sim, the paper's study)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override every scenario's duration [s]")
    p.add_argument("--out", default="compare-out", metavar="DIR",
                   help="output directory for table.md, table.json and figures (default: compare-out)")
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help="comma-separated subset of hiftc-paper,hiftc-tuned,bc,pdc (default: all four)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="worker processes (default: 2, or fewer CPUs)")
    p.add_argument("--figures", choices=("auto", "on", "off"), default="auto",
                   help=f"PNG figures per scenario (auto: when at most {FIGURES_AUTO_MAX} scenarios)")
    p.add_argument("--param", action="append", default=[], metavar="CONTROLLER.KEY=VALUE",
                   help="override one gain/extension key of a controller for this study, e.g. "
                        "hiftc-tuned.strain_feedback=false (TOML value syntax; repeatable)")
    p.set_defaults(func=main)


def _params(items: list) -> dict:
    """--param CONTROLLER.KEY=VALUE → {controller: {key: value}}, values parsed as TOML."""
    import tomllib
    out: dict = {}
    for item in items:
        head, eq, text = item.partition("=")
        ctrl, dot, key = head.strip().partition(".")
        if not (eq and dot and ctrl and key):
            raise ConfigError(f"--param {item!r}: write CONTROLLER.KEY=VALUE, e.g. hiftc-tuned.beta2=80")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()            # a bare word: a string (e.g. reference=step)
        out.setdefault(ctrl, {})[key.strip()] = value
    return out


def _controllers(text: str | None) -> tuple:
    from ..study import CONTROLLERS
    if text is None:
        return CONTROLLERS
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names:
        raise ConfigError("--controllers is empty; give a comma-separated list like hiftc-tuned,pdc")
    return names


def main(args) -> int:
    from ..figures import write_figures
    from ..scenarios import load_scenarios
    from ..study import TUNED, default_jobs, run_study, scenario_line, study_config, write_tables

    config = study_config(args.config)
    scenarios = [s.with_duration(args.duration) for s in load_scenarios(args.scenario)]
    controllers = _controllers(args.controllers)
    params = _params(args.param)
    for c in params:
        if c not in controllers:
            raise ConfigError(f"--param for {c!r}, which is not among the controllers ({', '.join(controllers)})")
    jobs = default_jobs() if args.jobs is None else args.jobs
    figures = args.figures == "on" or (args.figures == "auto" and len(scenarios) <= FIGURES_AUTO_MAX)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {str(out)!r}: cannot create the directory ({e.strerror})") from None
    print(f"rtctl compare: {len(scenarios)} scenario(s) x {len(controllers)} controller(s) "
          f"({', '.join(controllers)}), {jobs} process(es), lockstep, config {config.source} -> {out}",
          flush=True)

    def progress(k, n, s, rows, elapsed):
        print(scenario_line(k, n, s, rows, elapsed), flush=True)

    study = run_study(scenarios, controllers, jobs=jobs, figures=figures, faults_dir=out / "faults",
                      on_scenario=progress, params=params, config=config)
    md, js = write_tables(study, out)
    pngs = []
    if figures:
        for s in scenarios:
            pngs += write_figures(s, {c: study.outcomes[(s.name, c)] for c in controllers}, out)
    rows = study.rows()
    print()
    for c in controllers:
        n = sum(1 for r in rows if r["controller"] == c and r["pass"])
        print(f"  {c:<12} passes {n}/{len(scenarios)}")
    print(f"wrote {md}, {js}" + (f" and {len(pngs)} figure(s)" if pngs else "")
          + f" in {study.wall_s:.1f} s")
    if TUNED not in controllers:
        print(f"rtctl compare: {TUNED} was not run; exit code 1 (the exit code reports {TUNED})",
              file=sys.stderr)
        return 1
    return 0 if study.tuned_all_pass() else 1
