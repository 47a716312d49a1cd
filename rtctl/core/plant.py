"""The `Plant` interface: what the loop drives, real rig or simulator.

Modelled on LeRobot's `Robot`: a small abstract class with a clear lifecycle
(open → read/write … → safe_stop → close, or a `with` block), and `write`
returns what was actually applied.

Units at this boundary are SI and the paper's: the controller side speaks hub
torque [N m]; each plant converts torque into its native actuator signal
(volts for a DC motor through `rtctl.rig.motor`) and reports back what it applied.

Hot-path rule: `read()` and `write()` fill and return objects the plant owns
and reuses (no per-tick allocation). The caller must copy what it keeps; the
next call overwrites them.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from .signals import Signal

NAN = math.nan

# Pacing modes a plant may support (see rtctl.loop.pacing):
#   "lockstep" — simulated time; each read() advances exactly one period
#   "realtime" — the host clock paces (absolute ns deadlines); read() samples now
#   "hardware" — read() blocks on the device's own sample clock
# One vocabulary for the run config's `pace`, the plant's pacing and the pacer's
# mode ("paced" is the loop's own: a lockstep plant ticked on host deadlines).
PACING_MODES = ("lockstep", "realtime", "hardware")
# The plant-side name of "realtime" before the vocabulary was one: still accepted.
OLD_PACING = {"software": "realtime"}


def pacing_mode(name: str) -> str:
    """A plant pacing mode in today's words ("software" -> "realtime")."""
    return OLD_PACING.get(name, name)


@dataclass(slots=True)
class Measurement:
    """One raw sample. NaN means "this plant has no such sensor"."""

    t: float = 0.0             # plant/device time of the sample [s]
    seq: int = 0               # sample sequence number (gaps = lost samples)
    theta: float = 0.0         # hub angle [rad] (encoder or potentiometer, per profile)
    strain_v: float = NAN      # strain-gauge output [V], raw (estimator calibrates)
    theta_dot: float = NAN     # tachometer [rad/s], if the plant has one
    current_a: float = NAN     # motor current [A], if measured
    theta_aux: float = NAN     # second hub-angle sensor (e.g. pot beside encoder) [rad]
    z_tip: float = NAN         # direct tip-deflection sensor z(L) [m], if the plant has one
                               # (the paper assumes z(L) measured; rigs derive it from strain)
    # Ground truth, simulators only (NaN on hardware); never used by control,
    # used by metrics and telemetry when present.
    true_theta: float = NAN
    true_z_tip: float = NAN    # z(L,t) [m]
    true_zpp0: float = NAN     # z''(0,t) [1/m]


@dataclass(slots=True)
class Applied:
    """What `write()` actually put on the actuator."""

    torque_nm: float = 0.0     # torque the actuator model says it delivers [N m]
    volts: float = NAN         # motor voltage written (NaN for an ideal torque source)
    saturated: bool = False    # the request was clipped (voltage/current/torque limit)
    enabled: bool = False      # amplifier/output enabled


# What the record keeps of a Measurement. These four are in every record (NaN
# where the plant has no such sensor); the optional ones when the plant lists the
# field in `PlantInfo.sensors`. Raw readings are `_meas`/`_tach`, truth `true_`.
MEASUREMENT_SIGNALS = (
    Signal("true_theta", "rad", "hub angle, simulator truth (NaN on hardware)",
           plot="/hub/angle", label="θ (sim truth)"),
    Signal("true_z_tip", "m", "tip deflection z(L), simulator truth", plot="/beam/tip", label="z(L) (sim truth)"),
    Signal("strain_v", "V", "raw strain-gauge volts", plot="/aux", label="strain gauge [V]"),
    Signal("theta_meas", "rad", "raw hub-angle sensor (encoder/potentiometer); `theta` is the estimate",
           attr="theta", plot="/hub/angle", label="θ (sensor reading)"),
)
OPTIONAL_MEASUREMENT_SIGNALS = (
    Signal("theta_dot_tach", "rad/s", "tachometer hub rate", attr="theta_dot", plot="/hub/rate", label="θ̇ (tachometer)"),
    Signal("current_a", "A", "measured motor current", plot="/motor/current", label="motor current [A]"),
    Signal("theta_aux", "rad", "second hub-angle sensor", plot="/hub/angle", label="θ (aux sensor)"),
    Signal("z_tip_meas", "m", "direct tip-deflection sensor z(L)", attr="z_tip", plot="/beam/tip",
           label="z(L) (sensor)"),
    Signal("true_zpp0", "1/m", "root curvature z''(0), simulator truth", plot="/beam/zpp0", label="z''(0) (sim truth)"),
)
# What the record keeps of an Applied (plant.write's report).
APPLIED_SIGNALS = (
    Signal("tau_applied", "N m", "what the plant reports it delivered", attr="torque_nm",
           plot="/control", label="τ (applied)"),
    Signal("volts", "V", "motor volts written (NaN for an ideal torque source)", plot="/motor/volts",
           label="motor volts"),
    Signal("saturated", "1 (flag)", "1.0 if the plant clipped", plot="/aux", label="saturated"),
)


def optional_measurement_signals(sensors) -> tuple[Signal, ...]:
    """The optional Measurement fields a plant with these `PlantInfo.sensors` records."""
    have = set(sensors)
    return tuple(s for s in OPTIONAL_MEASUREMENT_SIGNALS if s.source_attr in have)


@dataclass(frozen=True)
class StrainCalibration:
    """Strain gauge → root curvature → tip deflection.

    z''(0) = (strain_v - offset_v) * curvature_per_volt
    z(L)   = z''(0) * tip_per_curvature      (mode-shape ratio; L²/3 for the
                                              static tip-load shape)
    """

    curvature_per_volt: float = 1.0    # [1/m per V]
    offset_v: float = 0.0              # [V]
    tip_per_curvature: float = 0.0     # [m per 1/m] = [m²]


@dataclass(frozen=True)
class PlantInfo:
    """Static description of a plant (`Plant.describe()`)."""

    name: str
    kind: str                              # "simulator", "quanser", "serial", ...
    sensors: tuple[str, ...]               # Measurement field names that are real
    torque_limit_nm: float                 # what the actuator can deliver
    volt_limit_v: float = NAN              # NaN for an ideal torque source
    rates_hz: tuple[float, float] = (1.0, 10_000.0)  # supported loop rate range
    pacing: tuple[str, ...] = ("realtime",)          # subset of PACING_MODES
    strain: StrainCalibration = field(default_factory=StrainCalibration)
    link_length_m: float = NAN             # [m], the plant's link (its rig's Link.L)
    hub_inertia: float = NAN               # [kg m²], for controllers/metrics that need it
    notes: str = ""


class Plant(ABC):
    """A rotary flexible link the loop can drive.

    Lifecycle: `open(rate_hz, pacing)` → per tick `read()` then `write(tau)` →
    `safe_stop()` → `close()`.  After `open`, `with plant:` guarantees
    safe_stop + close on every exit (docs/writing-a-plant.md).
    """

    name: str = "plant"

    def __init__(self) -> None:
        self._is_open = False
        self._stop_reason: str | None = None

    # -- lifecycle -----------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._is_open

    def open(self, rate_hz: float, pacing: str = "realtime") -> None:
        """Connect and prepare to run at `rate_hz` with `pacing` (one of
        `describe().pacing`).  Output starts at zero; the actuator is enabled
        only after a successful open."""
        self._open(rate_hz, pacing_mode(pacing))
        self._is_open = True

    def close(self) -> None:
        """Zero the output, disable, release the device. Idempotent, never raises."""
        try:
            self.safe_stop()
        finally:
            try:
                self._close()
            finally:
                self._is_open = False

    def __enter__(self) -> "Plant":
        if not self._is_open:
            raise RuntimeError("open(rate_hz, pacing) the plant before entering `with`")
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- to implement --------------------------------------------------------
    @abstractmethod
    def _open(self, rate_hz: float, pacing: str) -> None: ...

    @abstractmethod
    def _close(self) -> None: ...

    @abstractmethod
    def read(self) -> Measurement:
        """Sample the sensors. With "hardware" pacing this blocks until the
        device's next sample; with "lockstep" it advances the simulation one
        period first (except the very first read, at t = 0)."""

    @abstractmethod
    def write(self, torque_nm: float) -> Applied:
        """Command hub torque [N m] (already limited by the safety supervisor);
        return what was applied. Never called with NaN."""

    @abstractmethod
    def safe_stop(self) -> None:
        """Command zero, disable the amplifier. Idempotent, must not raise,
        callable at any time (including from a signal handler's aftermath)."""

    @abstractmethod
    def describe(self) -> PlantInfo: ...

    # -- optional ------------------------------------------------------------
    def beam_profile(self):
        """Deflection z(y) at the last read as (y, z) numpy arrays, or None if
        the plant cannot observe it (hardware). Called off the hot path."""
        return None

    def stats(self) -> dict:
        """Counters for the run summary (link errors, lost samples, watchdog
        expiries ...), JSON-serialisable. Called once, after the run."""
        return {}

    def heartbeat(self) -> None:
        """Called once per tick after write (e.g. reload a watchdog)."""

    def kernel(self, pacing: str):
        """read() and write() as compiled kernels over the plant's own state for this
        pacing (`rtctl.core.interfaces.PlantKernel`: the fused tick then runs them in its
        one call, rtctl.loop.fused), or None (the default: the loop calls read and write)."""
        return None

    def held_torque_nm(self) -> float:
        """What the device holds after a write it refused (PlantError): the
        driver's own report [N m], NaN if it cannot tell (the default)."""
        return NAN

    @property
    def stop_reason(self) -> str | None:
        """A plant-detected fault that should stop the run (stale data, device
        error), or None. Polled by the safety supervisor every tick."""
        return self._stop_reason

    def _latch_stop(self, reason: str) -> None:
        """Record a fault for `stop_reason`; the first cause is kept."""
        if self._stop_reason is None:
            self._stop_reason = reason
