"""The options every command spells the same way (#23), declared once.

    --config, -c FILE|PRESET         the run config
    --out, -o DIR|FILE               where a command writes (run: --record before)
    --controller NAME[,NAME...]      the controller(s) (compare: --controllers before)
    --param [CONTROLLER.]KEY=VALUE   a controller parameter (TOML value syntax)
    --plant-opt KEY=VALUE            any [plant] key of the config
    --true-plant FILE|KEY=V,...      a study's true plant apart from the config (compare, tune)
    --seeds K                        sensor-noise seeds each scenario is judged over (compare, tune)
    --criteria NAME                  the criteria set every scenario is judged by (compare, tune)
    --quiet, -q                      no progress/status display

An old spelling keeps working for a release (`--record`, `--controllers`, the
positional config of check-gains): using it prints one note naming the new
one. The parsers of sim_backend/ and drivers/ use `add_config`/`add_out`
too (they may import rtctl.cli.commands: it is the CLI layer).

Nothing here imports the library: `rtctl --help` builds every parser.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from ...core.errors import ConfigError

# `rtctl --help` lists the commands in the order of the workflow (docs/identify.md, docs/tune.md),
# then the tools; a command not named here comes after these, in registration order.
WORKFLOW_ORDER = ("run", "identify", "replay", "tune", "compare", "import", "check-gains", "margins", "model",
                  "config", "view", "calibrate", "emulate", "doctor", "soak", "bench-loop", "bench-sim")

# The shipped scenario sets (rtctl/presets/scenarios/*.toml), read here rather than from
# rtctl.study.scenarios, which loads the actuator models (0.4 s) that `--help` does not need.
SCENARIO_DIR = Path(__file__).resolve().parent.parent.parent / "presets" / "scenarios"


def scenario_sets() -> str:
    """`paper, robust, stress`: the shipped scenario sets, for a --help."""
    return ", ".join(sorted(p.stem for p in SCENARIO_DIR.glob("*.toml")))


def note_old_spelling(old: str, new: str) -> None:
    """The one-line note an old option spelling prints (it still works for this release)."""
    print(f"rtctl: note: {old} is now {new} (the old spelling works for this release)", file=sys.stderr)


class _OldSpelling(argparse.Action):
    """Stores like the new option, after a note that the spelling is old."""

    def __init__(self, option_strings, dest, new: str = "", append: bool = False, **kw):
        self.new, self.append = new, append
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        note_old_spelling(option_string, self.new)
        if self.append:
            setattr(namespace, self.dest, [*(getattr(namespace, self.dest) or []), values])
        else:
            setattr(namespace, self.dest, values)


def add_old_spelling(p, old: str, new: str, dest: str, *, append: bool = False) -> None:
    """`old` as a hidden alias of the option `new` (same dest), with the note when used."""
    p.add_argument(old, dest=dest, action=_OldSpelling, new=new, append=append, help=argparse.SUPPRESS,
                   default=argparse.SUPPRESS)


def add_config(p, *, default: str | None = None, required: bool = False, help: str = "") -> None:
    """--config/-c FILE|PRESET."""
    shown = f" (default: {default})" if default else ""
    p.add_argument("--config", "-c", default=default, required=required, metavar="FILE|PRESET",
                   help=(help or "a TOML run config or a shipped preset (paper-sim, rotflex, ...)") + shown)


def add_out(p, *, default: str | None = None, required: bool = False, metavar: str = "DIR", help: str = "",
            old: tuple[str, ...] = ()) -> None:
    """--out/-o, with `old` spellings (e.g. run's --record) kept as aliases."""
    p.add_argument("--out", "-o", dest="out", default=default, required=required, metavar=metavar, help=help)
    for o in old:
        add_old_spelling(p, o, "--out", "out")


def take_old_config(args, command: str) -> None:
    """`rtctl COMMAND CONFIG` (the old positional spelling, dest old_config) into
    args.config, with the note; both given: one line asking for one."""
    if args.old_config is None:
        return
    if args.config is not None:
        raise ConfigError(f"give the config once: --config {args.config} or {args.old_config}")
    note_old_spelling(f"`{command} {args.old_config}`", f"`{command} --config {args.old_config}`")
    args.config = args.old_config


def add_controller(p, *, help: str, metavar: str = "NAME", default: str | None = None,
                   old: tuple[str, ...] = ()) -> None:
    """--controller NAME (compare: a comma-separated list), with `old` spellings as aliases."""
    p.add_argument("--controller", dest="controller", default=default, metavar=metavar, help=help)
    for o in old:
        add_old_spelling(p, o, "--controller", "controller")


def add_param(p, *, help: str = "") -> None:
    """--param [CONTROLLER.]KEY=VALUE, repeatable."""
    p.add_argument("--param", action="append", default=[], metavar="[CONTROLLER.]KEY=VALUE",
                   help=help or "a controller parameter, e.g. beta2=80 or hiftc-tuned.beta2=80 "
                                "(TOML value syntax; repeatable)")


def add_plant_opt(p) -> None:
    """--plant-opt KEY=VALUE, repeatable."""
    p.add_argument("--plant-opt", metavar="KEY=VALUE", action="append", default=[],
                   help="any [plant] key of the config, repeatable (e.g. initial_tip_m=0.01)")


def add_true_plant(p, help: str = "") -> None:
    """--true-plant FILE|KEY=V,... (rtctl.study.true_plant)."""
    p.add_argument("--true-plant", default=None, metavar="FILE|KEY=V,...",
                   help=help or "the plant the simulator runs, apart from the config (the controller's and "
                                "estimator's view): any simulator [plant] key, absolute (EI=0.15) or relative "
                                "(EI*=0.9, EI={scale=0.9}), comma-separated, or a TOML file of them")


def add_seeds(p) -> None:
    """--seeds K: each scenario judged over K sensor-noise seeds (rtctl.study.scenarios)."""
    p.add_argument("--seeds", type=int, default=None, metavar="K",
                   help="judge each scenario over K sensor-noise seeds (the simulator's seed + 0 .. K-1): the "
                        "criteria on the worst, the spread reported (default: the scenario's `seeds`, 1)")


def add_criteria(p) -> None:
    """--criteria NAME: the criteria set every scenario is judged by (rtctl.study.study.CRITERIA_SETS)."""
    p.add_argument("--criteria", default=None, metavar="NAME",
                   help="judge every scenario by this criteria set: study (#3's step-response bounds), "
                        "completion (no trip), wide (#20 item 5: settling <= 1.5 s, |z(L)| < 2 mm after 2.5 s, "
                        "<= 5 %% of ticks at the torque limit); the scenario's own set is then reported beside "
                        "(default: each scenario's `criteria`, study)")


def scenarios(spec: str, args) -> list:
    """The scenario set `spec` (a file or a shipped set) with the command's --duration,
    --seeds and --criteria applied to every scenario (compare, tune)."""
    from ...study.scenarios import load_scenarios
    return [s.with_duration(args.duration).with_seeds(args.seeds).with_criteria(args.criteria)
            for s in load_scenarios(spec)]


def add_quiet(p, help: str = "no progress display") -> None:
    """--quiet/-q."""
    p.add_argument("--quiet", "-q", action="store_true", help=help)


def key_value(text: str, option: str = "--param") -> tuple[str, object]:
    """`key=value` with the value read as a TOML value (number, bool, string; a bare word
    is a string: --plant-opt preset=rotflex)."""
    if "=" not in text:
        raise ConfigError(f"{option} {text!r} is not KEY=VALUE")
    key, raw = (s.strip() for s in text.split("=", 1))
    if not key:
        raise ConfigError(f"{option} {text!r} has an empty key")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key, value


def true_plant(spec: str | None) -> dict | None:
    """--true-plant: a TOML file (its [plant] table, or top-level keys) or `KEY=V,KEY=V`
    (TOML values: `EI={scale=0.9}`, or the shorthand `EI*=0.9` for a scale), checked
    (rtctl.study.true_plant); None when not given."""
    if spec is None:
        return None
    from ...core.tomlfile import looks_like_path, read_toml_file
    from ...study.true_plant import check_table
    text = str(spec).strip()
    if looks_like_path(text):
        data = read_toml_file(text, "true-plant file", "KEY=VALUE,... (e.g. EI*=0.9)")
        return check_table(data.get("plant", data), f"--true-plant {text}")
    out: dict = {}
    for item in _split_top_level(text):
        key, value = key_value(item, "--true-plant")
        if key.endswith("*"):
            key, value = key[:-1].strip(), {"scale": value}
        out[key] = value
    if not out:
        raise ConfigError("--true-plant is empty; give a TOML file or KEY=VALUE,... (e.g. EI*=0.9,c=0.05)")
    return check_table(out, "--true-plant")


def _split_top_level(text: str) -> list[str]:
    """Split at the commas outside braces and brackets (`EI={scale=0.9},c=0.05`)."""
    parts, depth, cur = [], 0, ""
    for ch in text:
        depth += (ch in "{[") - (ch in "}]")
        if ch == "," and depth == 0:
            parts.append(cur)
            cur = ""
        else:
            cur += ch
    parts.append(cur)
    return [p.strip() for p in parts if p.strip()]


def controller_params(items: list[str], controllers: tuple[str, ...], known: "object") -> dict:
    """--param items -> {controller: {key: value}}.

    Args:
        items: `CONTROLLER.KEY=VALUE` or `KEY=VALUE` (the latter only with one controller).
        controllers: the controllers of the command (run: its one controller).
        known: the registered controller names (a prefix that is one of them names a controller).
    Returns:
        {controller: {key: value}}, values parsed as TOML.
    """
    out: dict = {}
    for item in items:
        head, value = key_value(item)
        ctrl, dot, key = head.partition(".")
        if not (dot and ctrl in known):
            if len(controllers) != 1:
                what = (f"{ctrl!r} is not among the controllers ({', '.join(controllers)})" if dot else
                        "with several controllers write CONTROLLER.KEY=VALUE, e.g. hiftc-tuned.beta2=80")
                raise ConfigError(f"--param {item!r}: {what}")
            ctrl, key = controllers[0], head
        elif ctrl not in controllers:
            raise ConfigError(f"--param for {ctrl!r}, which is not among the controllers ({', '.join(controllers)})")
        out.setdefault(ctrl, {})[key.strip()] = value
    return out


def plant_overrides(items: list[str]) -> dict:
    """--plant-opt items -> {"plant.KEY": value}."""
    return {f"plant.{k}": v for k, v in (key_value(t, "--plant-opt") for t in items)}


def order_by_workflow(sub: argparse._SubParsersAction) -> None:
    """List the sub-commands in `rtctl --help` in WORKFLOW_ORDER."""
    rank = {n: i for i, n in enumerate(WORKFLOW_ORDER)}
    sub._choices_actions.sort(key=lambda a: rank.get(a.dest, len(rank)))
