"""Builds a run's loop from a `RunConfig` and checks its wiring once.

`build(cfg)` makes every block — plant (by name, `rtctl.core.registry`), controller
(`rtctl.control.factories`), the reference (θ_d), actuator path
(`rtctl.actuation.build`), estimator, safety supervisor, pacer — wires them, and checks before anything
opens: the pace against what the plant declares (`PlantInfo.pacing`), the rate
against its range, the sensors the estimator needs against the plant's
(`Estimator.required_sensors` vs `PlantInfo.sensors`), and the record row
(`rtctl.run.record.record_layout`: one meaning per column name). Optional features
are declared on the interfaces (rtctl.core.interfaces), never probed. Nothing
here opens a device, touches the disk or starts a thread: `rtctl.run.runner.run`
runs what this builds and summarises it.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, replace

from ..actuation.build import build_actuator_path
from ..actuation.hysteresis import BoucWenParams
from .config import RunConfig
from ..control.reference import SetPoint
from ..control.factories import create_controller
from ..core.signals import RowLayout
from ..core.errors import ConfigError
from ..estimation.estimator import build_estimator
from ..loop.fused import merged_layout, tick_chain
from ..loop.tick import tail_columns
from ..loop.pacing import LockstepPacer, make_pacer
from ..core.plant import PlantInfo, pacing_mode
from .record import record_layout
from ..rig import load_rig
from ..core.registry import create_plant
from ..safety.supervisor import SafetySupervisor
from ..core.schema import from_mapping

# run.pace → the plant's pacing. "paced" is a lockstep plant on host deadlines
# (rtctl.loop.pacing.PacedPacer): simulated time that looks real time.
# a real-time run builds its estimator's steps for host stalls up to this long before the first
# tick (the longest seen on the shared VM: 110 ms; docs/study.md "Host stalls")
PREPARED_STALL_S = 0.12
PACE_TO_PLANT = {"realtime": "realtime", "paced": "lockstep", "lockstep": "lockstep", "hardware": "hardware"}


@dataclass
class BuiltLoop:
    """Every block of one run, wired and checked (what `ControlLoop` runs)."""

    plant: object
    info: PlantInfo
    mode: str                 # the plant's pacing
    pace: str                 # the pace the loop keeps (`auto` resolved)
    controller: object
    reference: SetPoint
    path: object
    estimator: object
    safety: SafetySupervisor
    pacer: object
    layout: RowLayout
    n_ticks: int
    wall_clock: bool          # host deadlines: tune the host for them
    command: object = None    # controller + actuator path: command(x, t, dt, fb) -> (v, tau_cmd)
    sense: object = None      # estimator + command in one call: sense(m, t, dt, fb) -> (x, v, tau_cmd), or None
    command_chain: str = ""   # how it runs: "fused: <kernels>" or "per block (<why>)"
    tick: object = None       # the whole tick in one call (rtctl.loop.fused.FusedTick, compiled), or None


def build(cfg: RunConfig, *, plant=None, controller=None, stalls: "StallSpec | None" = None) -> BuiltLoop:
    """Args:
        cfg: the run config.
        plant / controller: pre-built objects (tests, studies) instead of by name.
        stalls: lockstep only, seeded host stalls (StallSpec).

    Returns:
        The BuiltLoop. Raises ConfigError (one line for the operator) on a wiring
        the plant cannot serve.
    """
    rc = cfg.run
    n_ticks = int(round(rc.duration_s * rc.rate_hz)) + 1
    if plant is None:
        plant = create_plant(cfg.plant.name, cfg.plant.factory_config())
    info = plant.describe()
    mode, pace = resolve_pacing(rc.pace, tuple(pacing_mode(p) for p in info.pacing), cfg.plant.name)
    lo, hi = info.rates_hz
    if not lo <= rc.rate_hz <= hi:
        raise ConfigError(f"run.rate_hz = {rc.rate_hz:g} is outside what plant {info.name!r} supports "
                          f"({lo:g}..{hi:g} Hz)")
    ctrl = controller if controller is not None else build_controller(cfg)
    path = build_actuator(cfg)
    est_cfg = cfg.estimator
    if ctrl.model_free_estimator and est_cfg.state != "filters":
        est_cfg = replace(est_cfg, state="filters")      # (rtctl.control.base)
    est = build_estimator(est_cfg, info, rc.rate_hz)
    reference = SetPoint(rc.theta_d)
    reference.write(est.state)                           # the State every controller reads
    missing = [s for s in est.required_sensors if s not in info.sensors]
    if missing:
        raise ConfigError(f"estimator {type(est).__name__} needs the sensor(s) {', '.join(missing)}, which plant "
                          f"{info.name!r} does not have (it has {', '.join(info.sensors) or 'none'})")
    if est.model_based:
        est.allow_model_error(cfg.safety.innovation_model_error, cfg.safety.innovation_theta_allowance_rad)
    if pace != "lockstep" and hasattr(est, "prepare_stalls"):
        # a host stall's step, built now rather than on the tick it ends (on the 15-filter bank
        # that tick took 54 ms, 27 more periods at 500 Hz; docs/loop.md "Host stalls")
        est.prepare_stalls(math.ceil(PREPARED_STALL_S * rc.rate_hz))
    safety = SafetySupervisor(cfg.safety, info.torque_limit_nm, info.hub_inertia, rate_hz=rc.rate_hz,
                              gauge=est.cal if est.model_based and "strain_v" in info.sensors else None,
                              link_model=est.design.model if est.model_based else None)
    pacer = make_pacer(pace, rc.rate_hz, rc.spin_us)
    if stalls is not None:
        if pace != "lockstep":
            raise ConfigError("stall injection (stalls=) needs run.pace = lockstep")
        pacer = _StallPacer(pacer.period_ns, stalls)
        plant = _StallingPlant(plant, pacer)
    ctrl.configure_loop(rc.rate_hz, safety.torque_limit)   # a no-op unless the controller needs them
    ctrl.reset()
    path.reset()
    # one compiled call for estimator + controller + actuator stages when each declares a kernel
    # (and the whole tick, with the safety checks and the row's head, when the supervisor does too)
    # (and the plant's read and write, where it declares kernels for this pacing)
    sense, command, chain, chain_signals, tick = tick_chain(est, ctrl, path, safety, plant.kernel(mode))
    try:
        layout = record_layout(estimator=est, sensors=info.sensors, controller=ctrl, path=path)
    except ValueError as e:              # two blocks declare one column name: the operator's line
        raise ConfigError(str(e)) from None
    if chain_signals is not None:        # the fused blocks' columns read in one call (same names, order)
        layout = merged_layout(layout, chain_signals)
    if tick is not None:
        if tick.compile(layout, tail_columns(layout)):
            chain = tick.describe()
        else:
            chain += f" (safety and row per block: {tick.why})"
            tick = None
    return BuiltLoop(plant=plant, info=info, mode=mode, pace=pace, controller=ctrl, reference=reference,
                     path=path, estimator=est,
                     safety=safety, pacer=pacer, layout=layout, n_ticks=n_ticks, wall_clock=pace != "lockstep",
                     command=command, sense=sense, command_chain=chain, tick=tick)


@dataclass(frozen=True)
class StallSpec:
    """Deterministic host-stall injection for lockstep runs (`run(..., stalls=)`).

    After each tick, with `probability`, the next `min_periods..max_periods`
    periods (uniform integer) are skipped, as a real-time run does after a host
    stall: the torque last written is held while the plant advances, the next
    tick sees the jump in state and a large measured dt, and the pacer reports
    the skipped periods as `missed` (the overrun counter sees them). Seeded:
    the same spec gives the same stalls on every run. No stall starts after
    `until_s` (to check that a controller re-settles).
    """

    probability: float = 0.02
    min_periods: int = 5
    max_periods: int = 60
    seed: int = 0
    until_s: float = float("inf")     # no stall starts after this run time [s]

    def __post_init__(self) -> None:
        if not (0.0 <= self.probability <= 1.0 and 1 <= self.min_periods <= self.max_periods):
            raise ConfigError(f"stall spec {self}: need 0 <= probability <= 1 and "
                              "1 <= min_periods <= max_periods")


class _StallPacer(LockstepPacer):
    """Lockstep pacer that skips grid points after a drawn stall."""

    def __init__(self, period_ns: int, spec: StallSpec):
        super().__init__(period_ns)
        self.spec = spec
        self.rng = random.Random(spec.seed)
        self.pending = 0            # periods the plant must advance before the next sample
        self.missed_total = 0
        self.stalls = 0

    def start(self) -> None:
        super().start()
        self.rng = random.Random(self.spec.seed)
        self.pending = self.missed_total = self.stalls = 0

    def wait(self) -> int:
        s = self.spec
        skip = 0
        if (self.k >= 0 and self.rng.random() < s.probability
                and self.k * self.period_ns < s.until_s * 1e9):
            skip = self.rng.randint(s.min_periods, s.max_periods)
            self.stalls += 1
            self.missed_total += skip
        self.pending = skip
        self.k += 1 + skip
        return skip


class _StallingPlant:
    """A lockstep plant whose read() first advances the periods the pacer skipped
    (each lockstep read advances one period with the held input: the public
    Plant contract, nothing simulator-specific). The rest of the Plant interface
    is delegated explicitly, bound once (so the loop sees the inner plant's own
    methods, e.g. the base's no-op heartbeat); anything else through
    `get_wrapper_attr(name)` (gymnasium's wrapper style), never `__getattr__`."""

    _DELEGATED = ("open", "close", "write", "safe_stop", "describe", "beam_profile", "stats", "heartbeat",
                  "held_torque_nm")

    def __init__(self, plant, pacer: _StallPacer):
        self._plant = plant
        self._pacer = pacer
        self.unwrapped = plant
        for name in self._DELEGATED:
            setattr(self, name, getattr(plant, name))

    @property
    def stop_reason(self):
        return self._plant.stop_reason

    @property
    def is_open(self) -> bool:
        return self._plant.is_open

    def get_wrapper_attr(self, name: str):
        """An attribute of the wrapped plant that the Plant interface does not name."""
        return getattr(self._plant, name)

    def kernel(self, pacing: str):
        """None: this read is its own (the skipped periods first), not the inner plant's kernel."""
        return None

    def read(self):
        p = self._pacer
        read = self._plant.read
        for _ in range(p.pending):
            read()
        p.pending = 0
        return read()



def resolve_pacing(pace: str, supported: tuple, plant_name: str) -> tuple[str, str]:
    """Run-config pace → (the plant's pacing mode, the pace the loop keeps),
    checked against the plant. `auto`: the device clock if the plant has one,
    else paced if it can run lockstep (a simulator), else the host clock."""
    if pace == "auto":
        pace = ("hardware" if "hardware" in supported else
                "paced" if "lockstep" in supported else "realtime")
    mode = PACE_TO_PLANT[pace]
    if mode not in supported:
        allowed = [k for k, v in PACE_TO_PLANT.items() if v in supported]
        raise ConfigError(f"run.pace = {pace!r}: plant {plant_name!r} does not support {mode} pacing; "
                          f"use one of {', '.join(allowed + ['auto'])}")
    return mode, pace


def build_actuator(cfg: RunConfig):
    """The actuator path of `cfg` (injected hysteresis inside the faults)."""
    # The Bouc-Wen table is validated even with hysteresis off (a typo is still a typo).
    bw = from_mapping(BoucWenParams, cfg.actuator.bouc_wen, where="actuator.bouc_wen")
    return build_actuator_path(bw if cfg.actuator.hysteresis else None, cfg.actuator.faults)


def build_controller(cfg: RunConfig):
    """The controller `cfg` names, with its params and the run's rig (its nominal model)."""
    return create_controller(cfg.controller.name, dict(cfg.controller.params), rig=load_rig(cfg.rig))
