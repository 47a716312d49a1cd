"""Study scenarios as data: TOML files of `[[scenario]]` tables (and matrices).

A scenario says what the simulated *true* plant and actuator are — things the
controller does not know — and how the run goes:

    [[scenario]]
    name = "paper"                 # letters, digits, . _ - (used in file names)
    theta_d = 0.2617993877991494   # [rad]  (default pi/12)
    duration_s = 10.0
    rate_hz = 1000.0               # loop rate; the torque is held between ticks
    initial_tip_m = 0.088          # static tip-load shape z = z_tip (3ξ² − ξ³)/2
    hysteresis = true              # Bouc–Wen on the actuator path (false = off)
    bouc_wen = { mu1 = 0.3, mu2 = 0.3, beta = 1.0, n = 1.2, chi = 0.8 }
    faults = "paper"               # "paper" (42) | "none" | [window tables] | {random = {...}}
    plant = { EI = { scale = 0.9 }, hub_friction_nm_s = 0.003 }   # the true plant: any simulator
                                   # [plant] key, absolute or relative (rtctl.study.true_plant)
    torque_limit_nm = 1.0          # actuator limit the criteria check against
    criteria = "study"             # the criteria set (rtctl.study.study): study | completion | wide
    also_judged_by = ["wide"]      # sets reported beside (passes, worst margin), not deciding the pass
    seeds = 3                      # judged over sensor-noise seeds 0, 1, 2: on the worst (default 1)

A `[defaults]` table gives keys every scenario of the file starts from, and a
`[[matrix]]` table expands a product of lists into scenarios (the `robust`
set is one matrix of 2 × 3 × 3 × 2 = 36):

    [[matrix]]
    name = "{fault_tag}-mu{mu}-tip{tip_mm}-{rate_hz}hz"
    faults = ["paper", "none"]
    mu = [0.2, 0.3, 0.4]           # shorthand: bouc_wen.mu1 = bouc_wen.mu2 = mu
    initial_tip_m = [0.0, 0.02, 0.088]
    rate_hz = [1000.0, 500.0]

Name templates see every axis (numbers formatted with :g) plus `tip_mm`
(initial_tip_m in mm) and `fault_tag` ("nofault" for faults = "none", "fault"
otherwise). An `[[envelope]]` table draws N scenarios from ranges with a
quasi-random sequence (rtctl.study.envelope; the shipped `envelope-10` and
`envelope-20`). Any problem is one `ConfigError` line naming the key.
"""

from __future__ import annotations

import functools
import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping

from ..actuation.build import fault_schedule_from
from ..core.tomlfile import looks_like_path, read_toml_file
from ..actuation.hysteresis import BoucWenParams
from ..run.config import RunSection
from ..core.errors import ConfigError
from ..core.schema import from_mapping, meta, to_mapping
from . import envelope, true_plant

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "presets" / "scenarios"
_RUN_FIELDS = {f.name: f for f in fields(RunSection)}
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_FILE_KEYS = ("defaults", "scenario", "matrix", "envelope")
CRITERIA = ("study", "completion", "wide")   # rtctl.study.study.CRITERIA_SETS


@dataclass(frozen=True)
class Scenario:
    name: str = field(metadata=meta(doc="letters, digits, . _ -"))
    theta_d: float = field(default=math.pi / 12, metadata=meta(-math.pi, math.pi, doc="[rad]"))
    duration_s: float = field(default=10.0, metadata=meta(0.0, 3600.0, lo_open=True))
    # The run config's own range (one range, checked when the file loads, not mid-study).
    rate_hz: float = field(default=1000.0, metadata=_RUN_FIELDS["rate_hz"].metadata)
    initial_tip_m: float = field(default=0.0, metadata=meta(-0.2, 0.2))
    hysteresis: bool = True
    bouc_wen: BoucWenParams = field(default_factory=BoucWenParams)
    faults: Any = "paper"
    # The true plant's [plant] keys on top of the study's (rtctl.study.true_plant): absolute or
    # relative ({scale = F}, {add = D}) to the config / --true-plant.
    plant: dict = field(default_factory=dict)
    torque_limit_nm: float = field(default=1.0, metadata=meta(0.0, 100.0, lo_open=True))
    # The criteria set a run is judged by (rtctl.study.study.CRITERIA_SETS): "study" = the study's
    # criteria, "completion" = only that it completes without a trip (a robustness case, e.g. a
    # mismatched plant, that a tuning set holds to "must not trip" rather than to the
    # step-response bounds), "wide" = #20 item 5's bounds over the +-20 % envelope.
    criteria: str = field(default="study", metadata=meta(choices=CRITERIA, doc=" | ".join(CRITERIA)))
    # Criteria sets reported beside it (passes, worst margin) without deciding the pass.
    also_judged_by: tuple[str, ...] = ()
    # Sensor-noise seeds a run of the scenario is judged over (the simulator's plant.seed = the
    # config's + 0 .. seeds - 1): the criteria on the worst, the spread reported (--seeds K).
    seeds: int = field(default=1, metadata=meta(1, 1000, doc="noise seeds judged over"))
    description: str = ""

    def validate(self) -> None:
        if not _NAME_RE.match(self.name):
            raise ConfigError(f"scenario name {self.name!r} is not allowed; use letters, digits, '.', '_' "
                              "and '-' (it names files)")
        fault_schedule_from(self.faults, where="faults")
        for c in self.also_judged_by:
            if c not in CRITERIA:
                raise ConfigError(f"also_judged_by: unknown criteria set {c!r}; use any of {', '.join(CRITERIA)}")
        true_plant.check_table(self.plant, "plant")

    # -- what the study and the tables need --------------------------------
    @property
    def faults_label(self) -> str:
        f = self.faults
        if isinstance(f, str):
            return f.strip().lower() or "none"
        if isinstance(f, Mapping) and "random" in f:
            return "random"
        return "windows"

    def params(self) -> dict:
        """The settings table.json repeats for each result."""
        bw = self.bouc_wen
        return {
            "theta_d": self.theta_d, "duration_s": self.duration_s, "rate_hz": self.rate_hz,
            "initial_tip_m": self.initial_tip_m, "hysteresis": self.hysteresis,
            "mu1": bw.mu1 if self.hysteresis else None, "mu2": bw.mu2 if self.hysteresis else None,
            "bouc_wen": to_mapping(bw) if self.hysteresis else None,
            "faults": self.faults_label, "fault_spec": to_mapping(self.faults),
            "plant": dict(self.plant), "torque_limit_nm": self.torque_limit_nm,
            "criteria": self.criteria,
            **({"also_judged_by": list(self.also_judged_by)} if self.also_judged_by else {}),
            **({"seeds": self.seeds} if self.seeds != 1 else {}),
        }

    def with_seeds(self, seeds: int | None) -> "Scenario":
        if seeds is None:
            return self
        if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= 1000:
            raise ConfigError(f"--seeds = {seeds!r} is out of range; allowed: an integer in [1, 1000]")
        return replace(self, seeds=seeds)

    def with_criteria(self, name: str | None) -> "Scenario":
        """Judged by criteria set `name` (--criteria; None: its own); its own set, if
        another, is then reported beside (also_judged_by)."""
        if name is None or name == self.criteria:
            return self
        if name not in CRITERIA:
            raise ConfigError(f"--criteria: unknown criteria set {name!r}; use one of {', '.join(CRITERIA)}")
        also = tuple(dict.fromkeys(c for c in (self.criteria, *self.also_judged_by) if c != name))
        return replace(self, criteria=name, also_judged_by=also)

    def with_duration(self, duration_s: float | None) -> "Scenario":
        if duration_s is None:
            return self
        if not (isinstance(duration_s, (int, float)) and 0.0 < duration_s <= 3600.0):
            raise ConfigError(f"--duration = {duration_s!r} is out of range; allowed: > 0 and <= 3600 s")
        return replace(self, duration_s=float(duration_s))


def _scenario(data: Mapping, where: str) -> Scenario:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be a table")
    data = dict(data)
    if "mu" in data:                       # shorthand for mu1 = mu2
        mu = data.pop("mu")
        bw = dict(data.get("bouc_wen") or {})
        bw.setdefault("mu1", mu)
        bw.setdefault("mu2", mu)
        data["bouc_wen"] = bw
    if "name" not in data:
        raise ConfigError(f"missing key {where}.name (letters, digits, . _ -)")
    label = f"{where} {data['name']!r}" if isinstance(data["name"], str) else where
    try:
        return from_mapping(Scenario, data)
    except ConfigError as e:   # name the file and the scenario first, then the key path
        raise ConfigError(f"{label}: {e}") from None


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def _expand_matrix(m: Mapping, defaults: Mapping, where: str) -> list[Scenario]:
    if not isinstance(m, Mapping):
        raise ConfigError(f"{where} must be a table")
    m = dict(m)
    template = m.pop("name", None)
    if not isinstance(template, str) or not template:
        raise ConfigError(f"missing key {where}.name: a name template like "
                          "\"{fault_tag}-mu{mu}-tip{tip_mm}-{rate_hz}hz\"")
    axes = {k: v for k, v in m.items() if isinstance(v, list)}
    fixed = {k: v for k, v in m.items() if not isinstance(v, list)}
    for k, v in axes.items():
        if not v:
            raise ConfigError(f"{where}.{k} is an empty list; give at least one value")
    out = []
    keys = list(axes)
    for combo in itertools.product(*(axes[k] for k in keys)):
        data = {**defaults, **fixed, **dict(zip(keys, combo))}
        fields_ = {k: _fmt(v) for k, v in data.items() if isinstance(v, (int, float, str))}
        tip = data.get("initial_tip_m", 0.0)
        fields_["tip_mm"] = _fmt(round(float(tip) * 1000.0, 6)) if isinstance(tip, (int, float)) else "?"
        f = data.get("faults", "paper")
        fields_["fault_tag"] = "nofault" if isinstance(f, str) and f.strip().lower() in ("none", "", "off") \
            else "fault"
        try:
            data["name"] = template.format_map(fields_)
        except (KeyError, ValueError, IndexError) as e:
            raise ConfigError(f"{where}.name template {template!r} uses an unknown field {e}; use the axis "
                              "keys, tip_mm or fault_tag") from None
        out.append(_scenario(data, f"{where}"))
    return out


def parse_scenarios(data: Mapping, source: str) -> list[Scenario]:
    """Scenarios of one parsed TOML document, in file order (scenarios, matrices, envelopes)."""
    unknown = [k for k in data if k not in _FILE_KEYS]
    if unknown:
        raise ConfigError(f"{source}: unknown key {unknown[0]}; allowed: [defaults], [[scenario]], [[matrix]], "
                          "[[envelope]]")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, Mapping):
        raise ConfigError(f"{source}: defaults must be a table")
    out: list[Scenario] = []
    scen = data.get("scenario", [])
    if not isinstance(scen, list):
        raise ConfigError(f"{source}: write scenarios as [[scenario]] tables")
    for i, s in enumerate(scen):
        if not isinstance(s, Mapping):
            raise ConfigError(f"{source}: scenario[{i}] must be a table")
        out.append(_scenario({**defaults, **s}, f"{source}: scenario[{i}]"))
    mats = data.get("matrix", [])
    if not isinstance(mats, list):
        raise ConfigError(f"{source}: write matrices as [[matrix]] tables")
    for i, m in enumerate(mats):
        out.extend(_expand_matrix(m, defaults, f"{source}: matrix[{i}]"))
    envs = data.get("envelope", [])
    if not isinstance(envs, list):
        raise ConfigError(f"{source}: write envelopes as [[envelope]] tables")
    for i, e in enumerate(envs):
        where = f"{source}: envelope[{i}]"
        out.extend(_scenario(d, where) for d in envelope.expand(e, defaults, where))
    if not out:
        raise ConfigError(f"{source}: no scenarios; add [[scenario]], [[matrix]] or [[envelope]] tables")
    seen = set()
    for s in out:
        if s.name in seen:
            raise ConfigError(f"{source}: scenario name {s.name!r} appears twice; names must be unique")
        seen.add(s.name)
    return out


def set_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


@functools.lru_cache(maxsize=None)
def _shipped_set(set_name: str) -> tuple[Scenario, ...]:
    """A shipped set, parsed once per process (an envelope's draws cost ~0.1 s; the
    scenarios are frozen, a study never changes them)."""
    return tuple(parse_scenarios(tomllib.loads((SCENARIO_DIR / f"{set_name}.toml").read_text("utf-8")),
                                 f"scenarios:{set_name}"))


def load_scenarios(name_or_file: str) -> list[Scenario]:
    """A shipped set (`paper`, `robust`), a file path, or `SET:NAME` / a
    scenario name from a shipped set (e.g. `fault-mu0.3-tip88-1000hz`)."""
    spec = str(name_or_file).strip()
    if looks_like_path(spec):
        data = read_toml_file(spec, "scenario file", f"a set ({', '.join(set_names())})")
        return parse_scenarios(data, spec)
    set_name, _, one = spec.partition(":")
    if set_name in set_names():
        scen = list(_shipped_set(set_name))
        if not one:
            return scen
        pick = [s for s in scen if s.name == one]
        if not pick:
            raise ConfigError(f"scenario {one!r} is not in set {set_name!r}")
        return pick
    for sname in set_names():   # a single scenario by name from any shipped set
        for s in load_scenarios(sname):
            if s.name == spec:
                return [s]
    raise ConfigError(f"unknown scenario {spec!r}; sets: {', '.join(set_names())}, a scenario name from "
                      "them, or a path to a .toml file")


def source_record(name_or_file: str) -> dict:
    """Where `load_scenarios(name_or_file)` read its scenarios: the spec, the
    file, its SHA-256 and its text (table.json carries it, so a study can be
    rerun without this checkout's preset files)."""
    import hashlib
    spec = str(name_or_file).strip()
    if spec.endswith(".toml") or "/" in spec or "\\" in spec:
        path = Path(spec)
    else:
        set_name = spec.partition(":")[0]
        if set_name not in set_names():          # a scenario name: the shipped set that has it
            set_name = next(n for n in set_names() if any(s.name == spec for s in load_scenarios(n)))
        path = SCENARIO_DIR / f"{set_name}.toml"
    data = path.read_bytes()
    return {"spec": spec, "file": str(path.resolve()), "sha256": hashlib.sha256(data).hexdigest(),
            "text": data.decode("utf-8")}
