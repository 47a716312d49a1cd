"""`Rig`: one physical rig as one typed, frozen, validated object.

A rig is the link (rtctl.rig.link.Link), what drives its hub (a DC motor from
rtctl.rig.motor.MOTORS with per-rig overrides, or an ideal torque source), its
sensors (encoder, root strain gauge, tachometer, tip sensor), the hub's
friction and the gear's play (backlash, off by default).  The simulator, the fake HIL card, the serial emulator, the
Kalman filter and the controller's nominal model are all built from one Rig;
its numbers live once, in a rig file (rtctl/rig/rigs/NAME.toml, rtctl.rig.files).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

from rtctl.core.errors import ConfigError
from rtctl.core.schema import meta

from .link import Link
from .motor import MOTORS, MotorDrive, MotorParams, motor_with

TORQUE_SOURCE = "torque"
MOTOR_MODELS = (TORQUE_SOURCE,) + tuple(MOTORS)


@dataclass(frozen=True)
class Gauge:
    """The strain gauge at the link's root: v = v_per_curvature z''(0) + offset_v + noise."""

    v_per_curvature: float = field(default=1.0, metadata=meta(0.0, lo_open=True,
                                   doc="gain [V per 1/m of root curvature z''(0)]"))
    offset_v: float = field(default=0.0, metadata=meta(-100.0, 100.0, doc="offset [V]"))
    noise_v: float = field(default=0.0, metadata=meta(0.0, 100.0, doc="white noise, std [V]"))
    position_m: float = field(default=0.0, metadata=meta(0.0, 100.0,
                              doc="distance from the root [m] (< the link's L); 0 = z''(0), the paper's"))
    lowpass_hz: float = field(default=0.0, metadata=meta(0.0, 1e6,
                              doc="the amplifier's first-order low-pass cutoff [Hz]; 0 = none"))
    adc_range_v: float = field(default=0.0, metadata=meta(0.0, 1000.0,
                               doc="the ADC clips the volts at +-this [V] (Q2-USB: 10); 0 = no clipping"))


@dataclass(frozen=True)
class Sensors:
    encoder_counts_per_rev: int = field(default=0, metadata=meta(0, 10_000_000,
                                        doc="hub encoder; 0 = an exact hub angle"))
    tachometer: bool = field(default=True, metadata=meta(doc="the hub speed is measured"))
    tip_sensor: bool = field(default=False, metadata=meta(doc="z(L) is measured (a camera, the paper)"))
    # What `rtctl identify` fits as the rig's delay: every plant's estimator reads it here
    # (the Kalman filter's sensor_delay_samples default), the simulator simulates it.
    delay_samples: int = field(default=0, metadata=meta(0, 1,
                               doc="the sensors report the sample of this many periods before (0 or 1)"))
    gauge: Gauge = field(default_factory=Gauge)


@dataclass(frozen=True)
class Friction:
    hub_viscous_nm_s: float = field(default=0.0, metadata=meta(0.0, 10.0,
                                    doc="viscous friction at the hub [N m s/rad]"))
    coulomb_nm: float = field(default=0.0, metadata=meta(0.0, 10.0,
                              doc="Coulomb (dry) friction at the hub [N m]; 0 = none, the paper's"))
    stiction_nm: float = field(default=0.0, metadata=meta(0.0, 10.0,
                               doc="breakaway friction at rest [N m] (>= coulomb_nm); 0 = coulomb_nm"))
    stiction_speed_rad_s: float = field(default=0.05, metadata=meta(0.0, 100.0, lo_open=True,
                                        doc="width of the stiction band (Stribeck speed) [rad/s]"))
    smoothing_rad_s: float = field(default=0.01, metadata=meta(0.0, 100.0, lo_open=True,
                                   doc="the sign's smoothing: tanh(omega / this) [rad/s]"))

    def validate(self) -> None:
        if self.stiction_nm and self.stiction_nm < self.coulomb_nm:
            raise ConfigError(f"friction.stiction_nm = {self.stiction_nm!r} is below coulomb_nm = "
                              f"{self.coulomb_nm!r}; give a breakaway >= the Coulomb level (or 0)")

    @property
    def breakaway_nm(self) -> float:
        """The friction at rest: stiction_nm, or coulomb_nm when none is given."""
        return self.stiction_nm or self.coulomb_nm


@dataclass(frozen=True)
class Gear:
    """Play (backlash) between the motor's gear train and the hub the link is clamped to.

    Off (backlash_rad = 0) by default.  With it the hub inertia `link.I` splits in two
    at the play: the motor side (rotor, gears: `motor_side_fraction` of I) and the hub
    side (the rest, with the link), coupled only when the play is taken up, |φ − θ| >= b,
    through a contact of stiffness k and damping (the dead-zone model, docs/simulator.md
    "Rig effects", sim_backend/backlash.py)."""

    backlash_rad: float = field(default=0.0, metadata=meta(0.0, 1.0,
                                doc="half the play b [rad]: the gear turns 2 b between the flanks; 0 = none"))
    motor_side_fraction: float = field(default=0.9, metadata=meta(0.0, 1.0, lo_open=True, hi_open=True,
                                       doc="the share of link.I on the motor's side of the play (SRV02 "
                                           "high gear: the rotor's 2.03e-3 of 2.1e-3 kg m^2, 0.97)"))
    contact_stiffness_nm_rad: float = field(default=100.0, metadata=meta(0.0, 1e7, lo_open=True,
                                            doc="the flanks' contact stiffness k [N m/rad]"))
    contact_damping_ratio: float = field(default=0.1, metadata=meta(0.0, 0.99,
                                         doc="the contact's damping ratio on the two rigid sides"))


@dataclass(frozen=True)
class MotorSpec:
    """A rig file's [motor]: a data-sheet model and the constants this rig overrides."""

    model: str = field(default=TORQUE_SOURCE, metadata=meta(
        choices=MOTOR_MODELS, doc="torque = an ideal torque source; else rtctl.rig.motor.MOTORS"))
    R_m: float | None = None
    k_t: float | None = None
    k_m: float | None = None
    K_g: float | None = None
    eta_g: float | None = None
    eta_m: float | None = None
    volt_limit: float | None = None
    current_limit: float | None = None

    def overrides(self) -> dict:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name != "model" and getattr(self, f.name) is not None}

    def params(self) -> MotorParams | None:
        """The motor's constants (None for a torque source)."""
        if self.model == TORQUE_SOURCE:
            return None
        return motor_with(self.model, **self.overrides())


@dataclass(frozen=True)
class Rig:
    """One physical rig.  `name` is the rig file's name (or path); `description` says what it is."""

    link: Link
    motor: MotorSpec = field(default_factory=MotorSpec)
    sensors: Sensors = field(default_factory=Sensors)
    friction: Friction = field(default_factory=Friction)
    gear: Gear = field(default_factory=Gear)
    description: str = ""
    name: str = field(default="", compare=False)

    def validate(self) -> None:
        if self.motor.model == TORQUE_SOURCE and self.motor.overrides():
            raise ConfigError(f"motor.{next(iter(self.motor.overrides()))} needs a motor model "
                              f"({', '.join(MOTORS)}), not model = 'torque'")
        self.motor.params()               # the motor's own checks (R_m > 0, ...), at load time
        g = self.sensors.gauge
        if g.position_m >= self.link.L:
            raise ConfigError(f"sensors.gauge.position_m = {g.position_m!r} must be below the link's "
                              f"length L = {self.link.L!r} m")

    @cached_property
    def motor_params(self) -> MotorParams | None:
        """The DC motor (None: an ideal torque source)."""
        return self.motor.params()

    @cached_property
    def drive(self) -> MotorDrive:
        """torque <-> volts, input gain and back-EMF damping of this rig's hub drive."""
        return MotorDrive(self.motor_params)

    @property
    def actuator(self) -> str:
        """"torque" or the motor model's name."""
        return self.motor.model
