"""Run configuration: TOML → typed, validated dataclasses.

One `RunConfig` describes a whole `rtctl run`: sections [run], [plant],
[controller], [actuator], [estimator], [safety], [telemetry].  Every problem —
unknown key, wrong type, out-of-range value — is one `ConfigError` line naming
the dotted key and what is allowed (via `rtctl.core.schema.from_mapping`).

A file may start from a shipped preset with a top-level `extends = "NAME"`;
CLI flags arrive as dotted overrides (`{"run.duration_s": 5}`) applied to the
merged mapping *before* validation, so they are checked exactly like the file.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..control.gains import nominal_params
from ..core.registry import ESTIMATORS
from ..core.errors import ConfigError
from ..core.tomlfile import looks_like_path, parse_toml, read_toml_file
from ..rig import DEFAULT_RIG, LINK_EFFECT_KEYS, LINK_KEYS, TORQUE_SOURCE, Rig, load_rig
from ..core.schema import from_mapping, meta, to_mapping

DEFAULT_PRESET = "paper-sim"
PACE_MODES = ("realtime", "paced", "lockstep", "hardware", "auto")


@dataclass(frozen=True)
class RunSection:
    duration_s: float = field(default=10.0, metadata=meta(0.0, 86_400.0, lo_open=True))
    rate_hz: float = field(default=1000.0, metadata=meta(1.0, 10_000.0))
    pace: str = field(default="auto", metadata=meta(
        choices=PACE_MODES, doc="auto: the device clock for a rig, paced for a simulator (rtctl.run.runner)"))
    theta_d: float = field(default=math.pi / 12, metadata=meta(-math.pi, math.pi,
                           doc="hub angle reference [rad]; the paper's pi/12"))
    record_dir: str = "runs"
    status_hz: float = field(default=4.0, metadata=meta(0.0, 50.0))
    # Real-time host tuning (rtctl.loop.rt); each is tried and reported, never fatal.
    rt_priority: int = field(default=80, metadata=meta(0, 99, doc="SCHED_FIFO priority, 0 = don't"))
    cpu: int = field(default=-1, metadata=meta(-1, 1023, doc="pin the loop to this CPU, -1 = don't"))
    lock_memory: bool = True
    spin_us: float = field(default=150.0, metadata=meta(0.0, 2000.0,
                           doc="busy-wait this long before each deadline"))
    # Rig profiles this preset is the default for: `rtctl run --rig R` without
    # --config starts from the preset that lists R (gains and limits sized for
    # that motor), instead of the paper simulation's.
    rigs: tuple[str, ...] = ()


@dataclass(frozen=True)
class PlantSection:
    """`name` picks the plant (rtctl.core.registry.PLANTS); every other key of
    [plant] goes to the plant's factory, which validates it."""

    name: str = "sim"
    options: dict = field(default_factory=dict)

    def factory_config(self) -> dict:
        return {"name": self.name, **self.options}


@dataclass(frozen=True)
class ControllerSection:
    name: str = "hiftc-tuned"
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ActuatorSection:
    hysteresis: bool = True          # inject Bouc–Wen hysteresis (5)–(6)
    bouc_wen: dict = field(default_factory=dict)   # BoucWenParams fields; {} = defaults
    faults: str = "none"             # fault spec, see rtctl.actuation.build.parse_fault_spec


# The gauge noise the filter assumes for a rig whose gauge is ideal (noise_v = 0): a
# filter needs a nonzero measurement noise on every channel it fuses.
IDEAL_GAUGE_NOISE_V = 0.002


@dataclass(frozen=True)
class KalmanSection:
    """`[estimator.kalman]`: the model-based estimator (rtctl.estimation.kalman) -- the link's
    reduced modal model, the motor, the sensors' noise and the process noise.

    The link, motor, friction, encoder and gauge noise are the run's rig's
    (top-level `rig`); a key given here is an explicit override of the filter's
    model only (None = the rig's, filled in by `for_rig`)."""

    modes: int = field(default=2, metadata=meta(1, 200, doc="flexible modes in the model"))
    feedback_modes: int = field(default=0, metadata=meta(0, 200,
                                doc="modes the z''(0) given to the controller is built from; 0 = all"))
    control_modes: int = field(default=0, metadata=meta(0, 200,
                               doc="flexible modes of the free-hub link (the filter's damped modes, lowest "
                                   "first) the controller's theta, theta_dot, z(L), z''(0) are built from: "
                                   "the modes above are estimated but not fed back; 0 = all"))
    sensors: tuple[str, ...] = field(default=(), metadata=meta(
        doc="fused Measurement fields (theta, strain_v, theta_dot); empty = all the plant has"))
    EI: float | None = field(default=None, metadata=meta(0.0, lo_open=True, doc="[N m^2]; None = the rig's"))
    rho: float | None = field(default=None, metadata=meta(0.0, lo_open=True, doc="[kg/m]"))
    L: float | None = field(default=None, metadata=meta(0.0, lo_open=True, doc="[m]"))
    I: float | None = field(default=None, metadata=meta(0.0, lo_open=True, doc="hub inertia [kg m^2]"))
    T: float | None = field(default=None, metadata=meta(0.0, doc="tension [N]"))
    c: float | None = field(default=None, metadata=meta(0.0, doc="damping [N s/m^2]"))
    segments: int | None = field(default=None, metadata=meta(4, 200))
    tip_mass: float | None = field(default=None, metadata=meta(0.0, 100.0,
                                   doc="payload at y = L [kg] in the filter's link ((2) with its inertia)"))
    motor: str | None = field(default=None, metadata=meta(doc="none (the command is hub torque) or an "
                                                                "rtctl.rig.motor name: the command is volts; "
                                                                "None = the rig's"))
    # The motor's constants that differ from its data sheet (what `rtctl identify` fits); None = the rig's.
    motor_k_t: float | None = field(default=None, metadata=meta(0.0, lo_open=True, doc="[N m/A]"))
    motor_R_m: float | None = field(default=None, metadata=meta(0.0, lo_open=True, doc="[ohm]"))
    hub_friction_nm_s: float | None = field(default=None, metadata=meta(0.0, 10.0))
    encoder_counts_per_rev: int | None = field(default=None, metadata=meta(0, 10_000_000,
                                               doc="quantisation noise (2 pi/counts)^2/12; 0 = none"))
    encoder_midpoint: bool = field(default=True, metadata=meta(
        doc="add half a count: a floor-quantised encoder reads Δ/2 low on average"))
    theta_noise_rad: float = field(default=0.0, metadata=meta(0.0, 1.0))
    strain_noise_v: float | None = field(default=None, metadata=meta(0.0, 100.0,
        doc=f"None = the rig's gauge noise ({IDEAL_GAUGE_NOISE_V:g} V for an ideal gauge)"))
    tach_noise_rad_s: float = field(default=0.01, metadata=meta(0.0, 100.0))
    torque_noise_nm_sqrt_s: float = field(default=1e-3, metadata=meta(0.0, 100.0,
        doc="process noise: white hub torque, sqrt of its PSD [N m sqrt(s)]"))
    mode_noise: float = field(default=0.0, metadata=meta(0.0, 100.0,
        doc="process noise on each link mode i: a white modal force of PSD (mode_noise·ω_i²)², "
            "the force a stiffness error of the model puts on mode i (robustness to EI); 0 = none"))
    mode_noise_modes: int = field(default=0, metadata=meta(0, 1000,
        doc="mode_noise on the lowest this many link modes only (on the high ones it reads an "
            "encoder count as hub motion: a torque kick); 0 = on every mode"))
    hub_rate_corner_rad_s: float = field(default=0.0, metadata=meta(0.0, 1e4,
        doc="the controller's theta_dot from the hub's equation I theta'' = tau + EI z''(0) (the torque "
            "written, the gauge's root moment) above this corner [rad/s], the filter's below; 0 = the "
            "filter's theta_dot (docs/study.md \"Robust high modes\")"))
    sensor_delay_samples: int | None = field(default=None, metadata=meta(0, 1,
        doc="1: the sensors report the previous period's sample (the filter models it); "
            "None = the rig's sensors.delay_samples"))
    disturbance: bool = field(default=True, metadata=meta(doc="estimate an input torque bias"))
    bias_drift_nm_per_sqrt_s: float = field(default=0.1, metadata=meta(0.0, 100.0,
        doc="the bias is a random walk of this intensity [N m/sqrt(s)]"))
    # The gauge's zero as a filter state (docs/loop.md "The gauge's zero"): off by default.
    gauge_offset_v: float = field(default=0.0, metadata=meta(0.0, 10.0,
        doc="estimate the strain gauge's zero error: the prior std [V] of a gauge-offset state (what the "
            "calibration's zero may be off by: a bridge's drift, a link zeroed while bent); 0 = no such state"))
    gauge_offset_drift_v_per_sqrt_s: float = field(default=1e-3, metadata=meta(0.0, 100.0, lo_open=True,
        doc="the gauge offset is a random walk of this intensity [V/sqrt(s)]: how fast the filter "
            "follows a zero error (gauge_offset_v > 0; 1e-3 learns 21 mV in ~1 s on rotflex)"))
    # A bank of filters on the link's EI x each scale, the controller fed by the likeliest
    # (rtctl.estimation.bank, docs/loop.md "Stiffness bank"); () = one filter on EI (off).
    stiffness_bank: tuple[float, ...] = field(default=(), metadata=meta(
        doc="EI scales of a bank of filters run side by side (e.g. [0.8, 0.85, ..., 1.2]); the "
            "controller gets the model whose innovations are likeliest; empty = one filter"))
    stiffness_bank_window_s: float = field(default=0.2, metadata=meta(0.0, 100.0, lo_open=True,
        doc="time constant of each model's moving mean innovation log-likelihood [s]"))
    stiffness_bank_hysteresis: float = field(default=0.3, metadata=meta(0.0, 1e9,
        doc="a model is selected when its mean -2 log-likelihood per tick is this much below the selected's"))
    stiffness_bank_search: str = field(default="likeliest", metadata=meta(choices=("likeliest", "neighbour"),
        doc="likeliest = move to the bank's likeliest model; neighbour = one scale at a time toward a likelier "
            "neighbour (the likelihood over the bank is not unimodal: aliased high modes)"))
    stiffness_bank_softer: int = field(default=1, metadata=meta(0, 100,
        doc="select this many bank scales softer than the likeliest (a filter stiffer than the link "
            "destabilises its high modes, a softer one does not)"))
    stiffness_bank_fed_back: str = field(default="softer", metadata=meta(choices=("softer", "below", "nominal"),
        doc="softer = feed back stiffness_bank_softer scales below the likeliest; below = the stiffest "
            "model at or below the stiffness interpolated between the likeliest and its neighbours "
            "(+ stiffness_bank_tolerance); nominal = the scale nearest 1 while it is the likeliest, "
            "else as softer"))
    stiffness_bank_tolerance: float = field(default=0.005, metadata=meta(0.0, 1.0,
        doc="below: how far [EI scale] the fed-back model may sit above the interpolated stiffness"))
    stiffness_bank_active: int = field(default=0, metadata=meta(0, 100_000,
        doc="a moving window: only this many consecutive filters of the bank run each tick (odd, at "
            "least 3), the window shifting by one a tick while the tracked model is off its centre, the "
            "filter entering started from its neighbour's state; 0 = every filter runs"))
    stiffness_bank_scouts: int = field(default=0, metadata=meta(0, 100_000,
        doc="with a moving window: this many filters spread evenly over the bank (its ends included) run "
            "every tick too; one likelier than the tracked model by the hysteresis moves the window onto "
            "it (the window walks one filter a tick; a link far from its start needs the jump); 0 = none"))
    stiffness_bank_jump_margin: float = field(default=0.0, metadata=meta(0.0, 1e9,
        doc="a scout takes the window when its mean -2 log-likelihood per tick is this much below the "
            "tracked model's; 0 = stiffness_bank_hysteresis"))

    # Loud filters beside a quiet grid (rtctl.estimation.bank "Loud filters"): off by default.
    stiffness_bank_loud: tuple[float, ...] = field(default=(), metadata=meta(
        doc="EI scales of loud filters that run every tick beside the bank's grid, with "
            "stiffness_bank_loud_mode_noise: their likeliest takes the moving window to its region (by "
            "stiffness_bank_jump_margin over the loud filter nearest the window) and is fed back while "
            "the grid's filter does not explain the sensors (stiffness_bank_loud_enter): a link off the "
            "grid, or an error the quiet filters do not model; empty = none"))
    stiffness_bank_loud_mode_noise: float = field(default=0.0, metadata=meta(0.0, 100.0,
        doc="the loud filters' mode_noise (the grid's filters keep mode_noise); 0 = mode_noise"))
    stiffness_bank_loud_enter: float = field(default=2.5, metadata=meta(0.0, 1e9,
        doc="a loud filter is fed back while the grid's tracked filter's mean normalised innovation "
            "(e' S^-1 e / n_y over stiffness_bank_window_s) is over this and over the loud one's; the "
            "safety supervisor trips estimator_diverged on the fed-back filter's mean over its bound"))
    stiffness_bank_loud_leave: float = field(default=1.5, metadata=meta(0.0, 1e9,
        doc="the grid's tracked filter is fed back again once its mean normalised innovation is under this"))

    def for_rig(self, rig: Rig) -> "KalmanSection":
        """This section with every None taken from the rig.

        Args:
            rig: the run's rig.
        Returns:
            A section whose link, motor, friction, encoder and gauge noise are all set.
        """
        link, gauge = rig.link, rig.sensors.gauge
        fill = {k: getattr(link, k) for k in LINK_KEYS + LINK_EFFECT_KEYS}
        fill.update(motor="none" if rig.actuator == TORQUE_SOURCE else rig.actuator,
                    hub_friction_nm_s=rig.friction.hub_viscous_nm_s,
                    encoder_counts_per_rev=rig.sensors.encoder_counts_per_rev,
                    sensor_delay_samples=rig.sensors.delay_samples,
                    strain_noise_v=gauge.noise_v if gauge.noise_v > 0.0 else IDEAL_GAUGE_NOISE_V)
        motor = self.motor if self.motor is not None else fill["motor"]
        if motor == rig.actuator:                 # the rig's motor: its constants too
            fill.update(motor_k_t=rig.motor_params.k_t, motor_R_m=rig.motor_params.R_m)
        return dataclasses.replace(self, **{k: v for k, v in fill.items() if getattr(self, k) is None})


@dataclass(frozen=True)
class EstimatorSection:
    state: str = field(default="filters", metadata=meta(choices=tuple(ESTIMATORS.names()), doc=(
        "filters = differentiator + strain calibration; kalman = steady-state Kalman filter on "
        "the link's modal model ([estimator.kalman])")))
    kalman: KalmanSection = field(default_factory=KalmanSection)
    velocity: str = field(default="auto", metadata=meta(choices=("auto", "differentiator", "tachometer"),
                          doc="auto = tachometer if the plant has one"))
    velocity_cutoff_rad_s: float = field(default=150.0, metadata=meta(1.0, 5000.0, doc="A of A s/(s+A)"))
    deflection: str = field(default="auto", metadata=meta(choices=("auto", "tip_sensor", "strain")))
    deflection_cutoff_rad_s: float = field(default=150.0, metadata=meta(1.0, 5000.0))
    # Low-pass on the strain channel (rtctl.estimation.estimator.LowPass2), 0 = off.
    strain_lowpass_hz: float = field(default=0.0, metadata=meta(0.0, 5000.0,
                                     doc="2nd-order Butterworth corner [Hz] on the strain gauge; 0 = off"))
    strain_lowpass_scope: str = field(default="tip", metadata=meta(
        choices=("tip", "all"), doc="tip = only the z(L) estimate; all = z''(0) too"))
    # Strain-gauge calibration overrides (None = the plant's PlantInfo.strain).
    curvature_per_volt: float | None = None
    offset_v: float | None = None
    tip_per_curvature: float | None = None


# [safety] cross-check defaults (their reasoning: rtctl.safety.supervisor, deploy/RUNBOOK.md)
INNOVATION_BOUND = 4.5
INNOVATION_MODEL_ERROR = 0.05
INNOVATION_THETA_ALLOWANCE_RAD = 0.01
GAUGE_TIP_LOWPASS_HZ = 10.0
CHATTER_LIMIT_FRACTION = 0.9


@dataclass(frozen=True)
class SafetySection:
    torque_limit_nm: float = field(default=1.0, metadata=meta(0.0, 100.0, lo_open=True))
    theta_min: float = field(default=-math.pi / 2, metadata=meta(-100.0, 100.0))
    theta_max: float = field(default=math.pi / 2, metadata=meta(-100.0, 100.0))
    tip_limit_m: float = field(default=0.15, metadata=meta(0.0, 1.0, lo_open=True))
    slew_limit_nm_per_s: float = field(default=1000.0, metadata=meta(0.0, 1e9, lo_open=True))
    stale_ticks: int = field(default=10, metadata=meta(1, 100_000,
                             doc="trip after this many reads without a new sample"))
    max_consecutive_missed: int = field(default=100, metadata=meta(1, 10_000_000,
                                        doc="trip after this many deadlines missed in a row"))
    # Cross-checks that do not trust the estimator's model (rtctl.safety.supervisor, deploy/RUNBOOK.md).
    innovation_window_s: float = field(default=0.05, metadata=meta(0.0, 100.0, lo_open=True,
        doc="estimator_diverged: time constant of the moving mean of the filter's normalised innovation"))
    innovation_bound: float = field(default=INNOVATION_BOUND, metadata=meta(0.0, 1e12,
        doc="estimator_diverged: trip when that mean (1 when the model is right) exceeds this; 0 = off"))
    innovation_grace_s: float = field(default=0.2, metadata=meta(0.0, 100.0,
        doc="estimator_diverged: not judged this long after the start (the filter's start-up)"))
    innovation_model_error: float = field(default=INNOVATION_MODEL_ERROR, metadata=meta(0.0, 10.0,
        doc="estimator_diverged: the relative model error allowed on each sensor but the encoder "
            "(adds (this x the prediction)^2 to its innovation variance)"))
    innovation_theta_allowance_rad: float = field(default=INNOVATION_THETA_ALLOWANCE_RAD, metadata=meta(0.0, 10.0,
        doc="estimator_diverged: the hub angle's model error allowed [rad] (added in quadrature to the "
            "encoder's innovation)"))
    bias_limit_nm: float = field(default=0.0, metadata=meta(0.0, 1e3,
        doc="estimator_diverged: trip when the filter's input torque bias abs(d_hat) exceeds this [N m] "
            "(a filter that explains a dead gauge with its own states needs the root moment there); 0 = off"))
    gauge_scale_min: float = field(default=0.0, metadata=meta(0.0, 1e3,
        doc="estimator_diverged: trip when the gauge reads below this fraction of the root curvature the "
            "encoder's hub motion implies through the link model, judged over gauge_scale_from_s .. "
            "gauge_scale_until_s (a mis-entered calibration, a wrong amplifier gain); 0 = off"))
    gauge_scale_max: float = field(default=0.0, metadata=meta(0.0, 1e3,
        doc="estimator_diverged: ... or above this fraction; 0 = no upper bound"))
    gauge_scale_from_s: float = field(default=0.35, metadata=meta(0.0, 100.0,
        doc="the gauge scale is judged from this time on (its early ticks weigh the start-up's errors)"))
    gauge_scale_until_s: float = field(default=1.0, metadata=meta(0.0, 100.0,
        doc="... until this time (the reduced model's phase error grows with time: a start-up check)"))
    gauge_tip_factor: float = field(default=1.0, metadata=meta(0.0, 100.0,
        doc="tip_limit on the gauge: the gauge's tip through its calibration times this (the "
            "calibration's uncertainty: how far low it may read); 0 = the estimate only"))
    gauge_tip_lowpass_hz: float = field(default=GAUGE_TIP_LOWPASS_HZ, metadata=meta(0.0, 1e5, lo_open=True,
        doc="first-order low-pass on the gauge's tip (the static mapping holds for the first mode)"))
    chatter_window_s: float = field(default=1.0, metadata=meta(0.0, 100.0, lo_open=True,
        doc="chatter: time constant of the moving fractions of ticks below"))
    chatter_reversal_fraction: float = field(default=0.05, metadata=meta(0.0, 1.0,
        doc="chatter: trip when this fraction of ticks reverse the command from one limit toward the other "
            "(limit to opposite sign); 0 = off"))
    chatter_limit_fraction: float = field(default=CHATTER_LIMIT_FRACTION, metadata=meta(0.0, 1.0,
        doc="chatter: trip when this fraction of ticks are at the torque limit; 0 = off"))

    def validate(self) -> None:
        if self.gauge_scale_min > 0.0 and not self.gauge_scale_from_s < self.gauge_scale_until_s:
            raise ConfigError(f"safety.gauge_scale_from_s ({self.gauge_scale_from_s:g}) must be below "
                              f"safety.gauge_scale_until_s ({self.gauge_scale_until_s:g})")
        if self.gauge_scale_max > 0.0 and not self.gauge_scale_min < self.gauge_scale_max:
            raise ConfigError(f"safety.gauge_scale_max ({self.gauge_scale_max:g}) must be above "
                              f"safety.gauge_scale_min ({self.gauge_scale_min:g}), or 0 for no upper bound")
        if not self.theta_min < self.theta_max:
            raise ConfigError(f"safety.theta_min ({self.theta_min:g}) must be below "
                              f"safety.theta_max ({self.theta_max:g})")


@dataclass(frozen=True)
class TelemetrySection:
    enabled: bool = True
    viewer: str = field(default="none", metadata=meta(
        doc="none | serve[:PORT] | spawn[:PORT] | rerun+http://host:port/proxy"))
    bind: str = "127.0.0.1"

    def validate(self) -> None:
        from ..telemetry import parse_viewer   # the telemetry's own parser: one definition
        try:
            parse_viewer(self.viewer)
        except ConfigError as e:
            raise ConfigError(f"telemetry.viewer: {e}") from None


@dataclass(frozen=True)
class RunConfig:
    # The rig (rtctl/rig/rigs/NAME.toml, or a rig file's path): the link, motor, sensors
    # and friction the simulator simulates and the estimator and controller model.
    rig: str = field(default=DEFAULT_RIG, metadata=meta(doc="a rig name or a rig file (docs/rig.md)"))
    run: RunSection = field(default_factory=RunSection)
    plant: PlantSection = field(default_factory=PlantSection)
    controller: ControllerSection = field(default_factory=ControllerSection)
    actuator: ActuatorSection = field(default_factory=ActuatorSection)
    estimator: EstimatorSection = field(default_factory=EstimatorSection)
    safety: SafetySection = field(default_factory=SafetySection)
    telemetry: TelemetrySection = field(default_factory=TelemetrySection)
    source: str = ""                 # where it came from (preset name or path), for the record
    # One line per deprecated key the files used, saying where it moved (also on stderr).
    deprecations: tuple[str, ...] = field(default=(), init=False, compare=False)

    def rig_model(self) -> Rig:
        """The run's rig, loaded (rig files are cached)."""
        return load_rig(self.rig)

    def validate(self) -> None:
        lo, hi, ref = self.safety.theta_min, self.safety.theta_max, self.run.theta_d
        if not lo < ref < hi:     # the hub would trip theta_limit on its way to the reference
            raise ConfigError(f"run.theta_d = {ref:g} rad is outside the safety limits "
                              f"({lo:g}, {hi:g}) rad: choose --theta-d inside them, or widen "
                              "safety.theta_min/theta_max if the rig allows it")
        nyquist = math.pi * self.run.rate_hz
        for key in ("velocity_cutoff_rad_s", "deflection_cutoff_rad_s"):
            a = getattr(self.estimator, key)
            if a >= nyquist:
                raise ConfigError(f"estimator.{key} = {a:g} must be below the Nyquist rate "
                                  f"pi*run.rate_hz = {nyquist:g} rad/s")
        fc = self.estimator.strain_lowpass_hz
        if fc >= 0.5 * self.run.rate_hz:
            raise ConfigError(f"estimator.strain_lowpass_hz = {fc:g} must be below the Nyquist "
                              f"frequency run.rate_hz/2 = {0.5 * self.run.rate_hz:g} Hz (0 = off)")

    def to_dict(self) -> dict:
        d = to_mapping(self)
        d["plant"] = self.plant.factory_config()
        d.pop("deprecations", None)
        return d


# -- loading ------------------------------------------------------------------

PRESET_DIR = Path(__file__).resolve().parent.parent / "presets" / "configs"


def preset_names() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))


def _load_mapping(path_or_preset: str, _seen: tuple = (), trace: list | None = None) -> tuple[dict, str]:
    """Raw mapping of a file or preset, with `extends` resolved; `trace` (if given)
    receives (source, the layer's own mapping) per layer, the base first."""
    if looks_like_path(path_or_preset):
        data = read_toml_file(path_or_preset, "config", f"a preset ({', '.join(preset_names())})")
        source = path_or_preset
    else:
        if path_or_preset not in preset_names():
            raise ConfigError(f"unknown preset {path_or_preset!r}; presets: {', '.join(preset_names())} "
                              "(or give a path to a .toml file)")
        source = f"preset:{path_or_preset}"
        data = parse_toml((PRESET_DIR / f"{path_or_preset}.toml").read_text("utf-8"), source)
    refuse_marked(data, source)
    _upgrade_layer(data, source)
    rig = data.get("rig")
    if isinstance(rig, str) and looks_like_path(rig) and not os.path.isabs(rig) and looks_like_path(path_or_preset):
        data["rig"] = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(path_or_preset)), rig))
    base = data.pop("extends", None)
    if base is not None:
        if not isinstance(base, str):
            raise ConfigError(f"{source}: extends = {base!r} must be a preset name or path (a string)")
        if looks_like_path(base):
            if not os.path.isabs(base) and looks_like_path(path_or_preset):
                base = os.path.join(os.path.dirname(path_or_preset), base)   # relative to this file
            base = os.path.normpath(os.path.abspath(base))
        here = os.path.normpath(os.path.abspath(path_or_preset)) if looks_like_path(path_or_preset) \
            else path_or_preset
        if base in _seen or base == here:
            raise ConfigError(f"{source}: extends = {base!r} makes a cycle")
        parent, _ = _load_mapping(base, _seen + (here,), trace)
        if trace is not None:
            trace.append((source, copy.deepcopy(data)))
        data = _merge(parent, data)
    elif trace is not None:
        trace.append((source, copy.deepcopy(data)))
    return data, source


# A top-level key `rtctl identify` writes into a fit that broke its quality gate.
REFUSED_KEY = "refused_by_identify"


def refuse_marked(data: dict, source: str) -> None:
    """A file `rtctl identify` marked as not to be used is refused (one line);
    deleting its `refused_by_identify` line is the explicit override."""
    why = data.get(REFUSED_KEY)
    if why is not None:
        raise ConfigError(f"{source}: rtctl identify refused this fit ({why}); re-identify, or delete its "
                          f"{REFUSED_KEY} line to use it anyway")


def config_layers(path_or_preset: str) -> list[tuple[str, dict]]:
    """(source, mapping) of each file or preset a config is made of, the base first
    (`extends` resolved): which layer set which key (`rtctl config show`)."""
    trace: list = []
    _load_mapping(path_or_preset, trace=trace)
    return trace


def _upgrade_layer(data: dict, source: str) -> None:
    """Move one file's deprecated keys to where they live now, with a note.

    `[plant] preset = "rotflex"` (the simulator's link preset) is the run's
    top-level `rig = "rotflex"`: the rig the simulator, the estimator and the
    controller all read."""
    plant = data.get("plant")
    if isinstance(plant, dict) and "preset" in plant and plant.get("name", PlantSection.name) == "sim":
        preset = plant.pop("preset")
        if "rig" not in data:
            data["rig"] = preset
        data.setdefault("__deprecations__", []).append(
            f"{source}: [plant] preset is deprecated: the rig moved to the top-level rig = {preset!r} "
            "(docs/rig.md)")


_NOTED: set = set()


def _note_deprecations(lines: tuple[str, ...]) -> None:
    """Each deprecation once per process, one line on stderr."""
    for line in lines:
        if line not in _NOTED:
            _NOTED.add(line)
            print(f"rtctl: note: {line}", file=sys.stderr)


def _same_plant(base: Mapping, top: Mapping) -> bool:
    b, t = base.get("plant"), top.get("plant")
    if not isinstance(b, Mapping) or not isinstance(t, Mapping) or "name" not in t:
        return True
    return b.get("name", PlantSection.name) == t["name"]


def _merge(base: Mapping, top: Mapping) -> dict:
    """Deep merge; a [plant] naming another plant replaces the base's [plant]
    (plant keys belong to one plant), and a [controller] naming another
    controller drops the base's params (gain keys belong to one controller);
    for the same controller, params merge key by key like `--param`."""
    out = copy.deepcopy(dict(base))
    if not _same_plant(out, top):
        out.pop("plant", None)
    _drop_params_of_other_controller(out, (top.get("controller") or {}).get("name")
                                     if isinstance(top.get("controller"), Mapping) else None)
    for k, v in top.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(out[k], v)
        elif k == "__deprecations__":
            out[k] = list(out.get(k, ())) + list(v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _drop_params_of_other_controller(data: dict, name: Any) -> None:
    """Gain keys belong to one controller: naming another drops the base's params
    (`--config rotflex --controller pdc` must not hand HIFTC gains to PDC)."""
    same = {"hiftc": "hiftc-tuned"}          # the registry's alias
    ctrl = data.get("controller")
    if (isinstance(name, str) and isinstance(ctrl, dict)
            and same.get(c := ctrl.get("name", ControllerSection.name), c) != same.get(name, name)):
        ctrl.pop("params", None)


def apply_overrides(data: dict, overrides: Mapping[str, Any] | None) -> dict:
    """Set dotted keys (`"plant.rig": "rotflex"`) in the raw mapping.

    A `plant.name` naming a different plant first drops the file's other
    [plant] keys (they were meant for the other plant)."""
    data = copy.deepcopy(data)
    overrides = dict(overrides or {})
    if "plant.name" in overrides:
        plant = data.get("plant")
        if isinstance(plant, dict) and plant.get("name", PlantSection.name) != overrides["plant.name"]:
            data["plant"] = {}
    _drop_params_of_other_controller(data, overrides.get("controller.name"))
    for dotted, value in overrides.items():
        parts = dotted.split(".")
        node = data
        for i, p in enumerate(parts[:-1]):
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"cannot set {dotted}: {'.'.join(parts[:i + 1])} is not a table")
            node = nxt
        node[parts[-1]] = value
    return data


def config_from_mapping(data: Mapping, source: str = "", *, written: bool = False,
                        layers: Sequence[tuple[str, Mapping]] = ()) -> RunConfig:
    """Validate a raw mapping (already merged with overrides) into a RunConfig.

    `written`: the mapping is what config files say (load_run_config), so keys
    that only repeat the rig's values get a deprecation note; a resolved config
    (RunConfig.to_dict, e.g. a study's jobs) holds the rig's values by design.
    `layers`: the `extends` chain, base first (_load_mapping's trace): a key that
    overrides a base's other value is needed, not a repeat."""
    if not isinstance(data, Mapping):
        raise ConfigError("a run config must be a table")
    data = dict(data)
    notes = tuple(data.pop("__deprecations__", ()))
    plant = data.get("plant")
    if plant is not None:
        if not isinstance(plant, Mapping):
            raise ConfigError(f"plant must be a table, got {type(plant).__name__}")
        plant = dict(plant)
        name = plant.pop("name", PlantSection.name)
        if "options" in plant:
            raise ConfigError("plant.options is reserved; put plant keys directly in [plant]")
        data["plant"] = {"name": name, "options": plant}
    if "source" in data:
        raise ConfigError("unknown key source; allowed keys: " + ", ".join(
            ("actuator", "controller", "estimator", "extends", "plant", "rig", "run", "safety", "telemetry")))
    cfg = from_mapping(RunConfig, data)
    if written:
        notes += _repeats_of_the_rig(cfg, source, layers)
    cfg = with_rig(cfg)
    if source:
        object.__setattr__(cfg, "source", source)
    if notes:
        object.__setattr__(cfg, "deprecations", notes)
        _note_deprecations(notes)
    return cfg


def _repeats_of_the_rig(cfg: RunConfig, source: str, layers: Sequence[tuple[str, Mapping]] = ()
                        ) -> tuple[str, ...]:
    """One note per section whose explicit keys only repeat the rig's values
    (what older files did before the rig supplied them): they can go. A key that
    overrides another value of a base it extends (identify's fitted config over
    rotflex's explicit EI_nom) is needed and gets no note."""
    try:
        rig = load_rig(cfg.rig)
    except ConfigError:
        return ()                         # with_rig reports it
    k = cfg.estimator.kalman
    filled = KalmanSection().for_rig(rig)
    kalman = [f for f in (*LINK_KEYS, "motor", "hub_friction_nm_s", "encoder_counts_per_rev")
              if getattr(k, f) is not None and getattr(k, f) == getattr(filled, f)]
    nominal = nominal_params(cfg.controller.name, rig.link)
    ctrl = [p for p, v in nominal.items() if p in cfg.controller.params and cfg.controller.params[p] == v]
    kalman = [f for f in kalman if not _overrides_a_base(layers, ("estimator", "kalman", f))]
    ctrl = [p for p in ctrl if not _overrides_a_base(layers, ("controller", "params", p))]
    where = f"{source}: " if source else ""
    return tuple(f"{where}[{table}] {', '.join(keys)} repeat{'s' if len(keys) == 1 else ''} the rig's "
                 f"value{'s' if len(keys) > 1 else ''} (rig = {cfg.rig!r} supplies "
                 f"{'it' if len(keys) == 1 else 'them'} now): delete {'it' if len(keys) == 1 else 'them'} "
                 "(docs/rig.md)"
                 for table, keys in (("estimator.kalman", kalman), ("controller.params", ctrl)) if keys)


def _overrides_a_base(layers: Sequence[tuple[str, Mapping]], path: tuple[str, ...]) -> bool:
    """The top layer sets `path` and a base under it sets it to another value."""
    def value(layer):
        for part in path:
            if not isinstance(layer, Mapping) or part not in layer:
                return _MISSING
            layer = layer[part]
        return layer
    if len(layers) < 2:
        return False
    top = value(layers[-1][1])
    return top is not _MISSING and any(value(m) not in (_MISSING, top) for _, m in layers[:-1])


_MISSING = object()


def with_rig(cfg: RunConfig) -> RunConfig:
    """The config with its rig's values where the sections leave them to the rig.

    The simulator gets `plant.rig` (the rig it simulates, unless [plant] names
    one); [estimator.kalman] gets the rig's link, motor, friction, encoder and
    gauge noise for each key it does not set; [controller.params] gets the
    rig's link as the controller's nominal model (EI_nom, rho_nom, L_nom,
    I_nom, T_nom, for the keys the controller has) unless it sets them.

    Args:
        cfg: a validated RunConfig.
    Returns:
        The same config with those values filled in (a bad rig is one ConfigError line).
    """
    try:
        rig = load_rig(cfg.rig)
    except ConfigError as e:
        raise ConfigError(f"rig: {e}") from None
    plant = cfg.plant
    if plant.name == "sim" and "rig" not in plant.options and "preset" not in plant.options:
        plant = dataclasses.replace(plant, options={"rig": cfg.rig, **plant.options})
    est = dataclasses.replace(cfg.estimator, kalman=cfg.estimator.kalman.for_rig(rig))
    ctrl = cfg.controller
    ctrl = dataclasses.replace(ctrl, params={**nominal_params(ctrl.name, rig.link), **ctrl.params})
    return dataclasses.replace(cfg, plant=plant, estimator=est, controller=ctrl)


def preset_for_rig(rig: str | None, plant: str | None = None) -> str | None:
    """The shipped preset whose `[run] rigs` lists the rig, if any.

    Entries are Quanser profile names (`fake-qube3`), `PLANT:RIG` for another
    plant's rig (`serial:rotflex`), or a bare plant name (`serial`: that plant
    with its default rig)."""
    wanted = ([f"{plant}:{rig}"] if plant and rig else []) + ([rig] if rig else []) \
        + ([plant] if plant and not rig else [])
    for key in wanted:
        for name in preset_names():
            data, _ = _load_mapping(name)
            if key in data.get("run", {}).get("rigs", ()):
                return name
    return None


def load_run_config(path_or_preset: str | None = None,
                    overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """A preset name or a TOML path (None = the default preset), then overrides."""
    layers: list = []
    data, source = _load_mapping(path_or_preset or DEFAULT_PRESET, trace=layers)
    return config_from_mapping(apply_overrides(data, overrides), source, written=True, layers=layers)
