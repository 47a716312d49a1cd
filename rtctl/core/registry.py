"""One registry for every block found by name: controllers, estimators, actuator
stages and fault schedules, plants.

A block is registered lazily, by a `"module:attribute"` string naming its
factory (the module is imported when the block is first created, not when it is
registered), or by the factory itself:

    CONTROLLERS.register("my-ctrl", "my_pkg.ctrl:create", help="my controller")
    PLANTS.register("my-rig", my_factory)

The built-in blocks are registered at the end of this module; this is the one
place that names them. The `--help` texts (`run --controller`, `run --plant`,
`compare --controller`), the controllers `rtctl compare` runs by default and
the figure colours are read from here. rtctl never imports drivers/ or
sim_backend/ at module level: their plants are strings here, imported (through
importlib) only when a run creates one.

Plants and controllers of third-party packages register under the entry-point
groups `rtctl.plants` and `rtctl.controllers` (`name = "package.module:factory"`
in their pyproject); those are read too. CLI sub-commands of other packages come from the group
`rtctl.commands`.

Factory signatures, per kind:

    controller  factory(params: Mapping | None, rig=None) -> Controller
    estimator   factory(cfg: EstimatorSection, info: PlantInfo, rate_hz: float)   (θ_d: the reference block's)
    stage       class(inner: ActuatorPath, params) -> ActuatorPath (a wrapper)
    fault       factory() -> FaultSchedule (a named schedule of `[actuator] faults`)
    plant       create_plant(config: dict) -> Plant  (the `[plant]` table)
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from importlib import metadata
from typing import Any, Callable, Iterator

from .errors import ConfigError, PlantError


@dataclass(frozen=True)
class Entry:
    """One registered block.

    Attributes:
        name: what a config or the command line calls it.
        target: `"module:attribute"` (imported on first use) or the factory itself.
        help: one line for `--help` and the docs.
        alias_of: the name this one stands for (`hiftc` = `hiftc-tuned`), else None.
        compare: a controller `rtctl compare` runs when no --controller is given.
        color: the controller's colour in the compare figures (a matplotlib colour).
    """
    name: str
    target: str | Callable
    help: str = ""
    alias_of: str | None = None
    compare: bool = False
    color: str | None = None

    @property
    def module(self) -> str | None:
        """The module `target` names (None for a factory given directly)."""
        return self.target.partition(":")[0] if isinstance(self.target, str) else None


class Registry:
    """Blocks of one kind by name, in registration order.

    Args:
        kind: what the blocks are ("controller", "plant", ...), for messages.
        entry_point_group: also find third-party blocks in this entry-point group.
    """

    def __init__(self, kind: str, entry_point_group: str | None = None):
        self.kind = kind
        self.entry_point_group = entry_point_group
        self.entries: dict[str, Entry] = {}

    def register(self, name: str, target: str | Callable, *, help: str = "", alias_of: str | None = None,
                 compare: bool = False, color: str | None = None) -> Entry:
        """Register (or replace) `name`. Nothing is imported.

        Args:
            name: the block's name.
            target: `"module:attribute"` or the factory; for an alias, the alias's target
                may be given as None and is then the aliased entry's.
            help, alias_of, compare, color: see `Entry`.
        Returns:
            the new entry.
        """
        if alias_of is not None and target is None:
            target = self.entries[alias_of].target
        if isinstance(target, str) and ":" not in target:
            raise ValueError(f"{self.kind} {name!r}: target {target!r} must be 'module:attribute'")
        entry = Entry(name, target, help, alias_of, compare, color)
        self.entries[name] = entry
        return entry

    def __contains__(self, name: object) -> bool:
        return name in self.entries or (isinstance(name, str) and name in self._third_party())

    def __iter__(self) -> Iterator[Entry]:
        return iter(self.entries.values())

    def names(self) -> list[str]:
        """Every name (aliases too): the registered ones in order, then third-party ones sorted."""
        return list(self.entries) + sorted(set(self._third_party()) - set(self.entries))

    def help_text(self) -> str:
        """`hiftc-paper, hiftc-tuned, hiftc (= hiftc-tuned), ...`: the names for a `--help`."""
        return ", ".join(f"{n} (= {self.entries[n].alias_of})" if n in self.entries and self.entries[n].alias_of
                         else n for n in self.names())

    def canonical(self, name: str) -> str:
        """The name `name` stands for: an alias's target (`hiftc` -> `hiftc-tuned`), else itself."""
        entry = self.entries.get(name)
        while entry is not None and entry.alias_of is not None:
            name = entry.alias_of
            entry = self.entries.get(name)
        return name

    def compare_defaults(self) -> tuple[str, ...]:
        """The names registered with compare=True, in registration order."""
        return tuple(e.name for e in self if e.compare)

    def colors(self) -> dict[str, str]:
        """{name: figure colour} of the entries that have one."""
        return {e.name: e.color for e in self if e.color}

    def unknown(self, name: Any) -> ConfigError:
        """The one-line error for a name that is not registered."""
        return ConfigError(f"unknown {self.kind} {name!r}; use one of {', '.join(self.names())}")

    def resolve(self, name: str) -> Callable:
        """The factory of `name`, importing its module now if it is a string.

        Raises:
            ConfigError: `name` is unknown.
            ImportError: its module (or one of the module's imports) cannot be imported.
        """
        entry = self.entries.get(name) if isinstance(name, str) else None
        if entry is None:
            ep = self._third_party().get(name) if isinstance(name, str) else None
            if ep is None:
                raise self.unknown(name)
            return ep.load()
        if not isinstance(entry.target, str):
            return entry.target
        module, _, attr = entry.target.partition(":")
        return functools.reduce(getattr, attr.split("."), importlib.import_module(module))

    def load(self, name: str) -> Callable:
        """`resolve(name)`, with a block whose module is missing from this build told in one line.

        Raises:
            ConfigError: `name` is unknown, or its module is missing.
            ImportError: the module exists but one of its own imports failed.
        """
        try:
            return self.resolve(name)
        except ModuleNotFoundError as e:
            module = self.entries[name].module if name in self.entries else None
            if module is None or not (e.name == module or module.startswith(f"{e.name}.")):
                raise                               # the module is there; one of its imports failed
            raise ConfigError(f"the {self.kind} {name} is not available in this build ({module} is missing); "
                              f"use one of {', '.join(n for n in self.names() if n != name)}") from None

    def _third_party(self) -> dict:
        return installed_entry_points(self.entry_point_group) if self.entry_point_group else {}


@functools.lru_cache(maxsize=None)
def installed_entry_points(group: str) -> dict:
    """{name: EntryPoint} of the installed distributions' group `group`.

    Reading the metadata costs ~3 ms; what is installed does not change while a
    process runs (studies create plants 100s of times), hence the cache.
    """
    return {ep.name: ep for ep in metadata.entry_points(group=group)}


def command_entry_points() -> dict:
    """Sub-commands contributed by other packages (group `rtctl.commands`)."""
    return dict(installed_entry_points("rtctl.commands"))


CONTROLLERS = Registry("controller", entry_point_group="rtctl.controllers")
ESTIMATORS = Registry("estimator")
STAGES = Registry("actuator stage")
FAULTS = Registry("fault schedule")
PLANTS = Registry("plant", entry_point_group="rtctl.plants")


# -- plants ---------------------------------------------------------------------------------

def register_plant(name: str, factory: str | Callable, help: str = "") -> None:
    """Register a plant factory `create_plant(config: dict) -> Plant` (tests, third parties)."""
    PLANTS.register(name, factory, help=help)


def plant_names() -> list[str]:
    return PLANTS.names()


def plant_factory(name: str) -> Callable:
    """The factory of plant `name`.

    Raises:
        ConfigError: no such plant.
        PlantError: the plant's module or one of its optional dependencies cannot be imported.
    """
    if name not in PLANTS:
        raise ConfigError(f"unknown plant {name!r}; available: {', '.join(plant_names()) or 'none'} "
                          "(is the rtctl distribution installed? `pip install -e .`)")
    try:
        return PLANTS.resolve(name)
    except ImportError as e:  # a plant's optional dependency is missing
        raise PlantError(f"plant {name!r} cannot be loaded: {e}") from None


def create_plant(name: str, config: dict | None = None):
    """A new plant `name` from its `[plant]` table."""
    return plant_factory(name)(dict(config or {}))


# -- the built-in blocks --------------------------------------------------------------------
# Order matters: it is the order of the --help lists and of `rtctl compare`'s runs (its table).

CONTROLLERS.register("hiftc-paper", "rtctl.control.factories:hiftc_paper", compare=True, color="tab:orange",
                     help="HIFTC (20) with the paper's gains (preset `paper`)")
CONTROLLERS.register("hiftc-tuned", "rtctl.control.factories:hiftc_tuned", compare=True, color="tab:blue",
                     help="HIFTC with the tuned gains and mechanisms (rtctl.control.hiftc_tuned)")
CONTROLLERS.register("hiftc", None, alias_of="hiftc-tuned", help="the tuned HIFTC")
CONTROLLERS.register("bc", "rtctl.control.factories:bc", compare=True, color="tab:green",
                     help="boundary control (44)")
# pdc dark grey: tab:red beside hiftc-paper's tab:orange was hard to tell apart (#23)
CONTROLLERS.register("pdc", "rtctl.control.factories:pdc", compare=True, color="0.25",
                     help="PD control (43)")
CONTROLLERS.register("excite", "rtctl.control.factories:excite",
                     help="an identification experiment (chirp, multisine, PRBS; rtctl.control.excite)")

ESTIMATORS.register("filters", "rtctl.estimation.estimator:filters",
                    help="encoder differentiation and strain-gauge filters (docs/loop.md)")
ESTIMATORS.register("kalman", "rtctl.estimation.bank:estimator",
                    help="steady-state Kalman filter on the modal model of the link (rtctl.estimation.kalman; "
                         "a bank of them with [estimator.kalman] stiffness_bank, rtctl.estimation.bank)")

STAGES.register("hysteresis", "rtctl.actuation.hysteresis:HysteresisWrapper",
                help="Bouc-Wen hysteresis H(v) (5)")
STAGES.register("faults", "rtctl.actuation.faults:FaultWrapper",
                help="actuator faults sigma(t) H(v) + bias(t) (14)")

FAULTS.register("paper", "rtctl.actuation.faults:paper_schedule", help="the paper's fault schedule (42)")

PLANTS.register("sim", "sim_backend.plant:create_plant", help="the FD-PDE simulator (sim_backend)")
PLANTS.register("quanser", "drivers.quanser.plant:create_plant", help="a Quanser rig through the HIL SDK")
PLANTS.register("serial", "drivers.serial.plant:create_plant", help="a serial-attached rig (PROTOCOL.md)")
