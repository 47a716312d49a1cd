"""DC motor + gearbox model shared by the simulator and the drivers.

Armature inductance neglected (electrical time constant ≪ loop period), so at
the output shaft (hub), with speed ω = θ̇:

    i   = (V - K_g k_m ω) / R_m                         (armature current)
    τ   = η_g K_g η_m k_t i                             (delivered hub torque)
    V   = R_m τ / (η_g K_g η_m k_t) + K_g k_m ω         (torque → volts with
                                                         back-EMF compensation)

`MotorDrive` is the one torque <-> volts model every plant and the Kalman
filter use: the hub torque a voltage delivers is τ = g V − b θ̇ with
g = η_g K_g η_m k_t / R_m (hub torque per volt at standstill) and
b = g K_g k_m (back-EMF damping), which is linear in θ̇ and so part of the
link model's damping.

Constants per motor are Quanser's data-sheet values (SRV02 and QUBE-Servo 2/3
user manuals), tabulated with their sources in docs/sources.md "Motors".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

from rtctl.core.schema import check_range

@dataclass(frozen=True)
class MotorParams:
    R_m: float = 2.6                                   # armature resistance [ohm]
    k_t: float = 0.00768                               # torque constant [N m/A]
    k_m: float = 0.00768                               # back-EMF constant [V s/rad]
    K_g: float = 70.0                                  # total gear ratio
    eta_g: float = 0.9                                 # gearbox efficiency
    eta_m: float = 0.69                                # motor efficiency
    volt_limit: float = 10.0                           # amplifier output limit [V]
    current_limit: float = 0.0                         # 0 = no current limit [A]

    def __post_init__(self) -> None:
        for name in ("R_m", "k_t", "k_m", "K_g", "volt_limit"):
            check_range(f"motor.{name}", getattr(self, name), 0.0, lo_open=True)
        for name in ("eta_g", "eta_m"):
            check_range(f"motor.{name}", getattr(self, name), 0.0, 1.0, lo_open=True)
        check_range("motor.current_limit", self.current_limit, 0.0)

    @cached_property             # the hot path's constants: computed once (same float)
    def torque_per_amp(self) -> float:
        """Hub torque per armature amp [N m/A]."""
        return self.eta_g * self.K_g * self.eta_m * self.k_t

    @cached_property
    def emf_per_rad_s(self) -> float:
        """Back-EMF per hub rad/s [V s/rad]."""
        return self.K_g * self.k_m

    def volts_for_torque(self, torque_nm: float, omega: float) -> float:
        """Unclipped voltage that delivers `torque_nm` at hub speed `omega`."""
        return self.R_m * torque_nm / self.torque_per_amp + self.emf_per_rad_s * omega

    def torque_for_volts(self, volts: float, omega: float) -> float:
        """Hub torque delivered by `volts` at hub speed `omega` (current-limited)."""
        i = (volts - self.emf_per_rad_s * omega) / self.R_m
        if self.current_limit > 0.0:
            i = min(max(i, -self.current_limit), self.current_limit)
        return self.torque_per_amp * i

    def stall_torque(self) -> float:
        return self.torque_for_volts(self.volt_limit, 0.0)


# Data-sheet presets (docs/sources.md "Motors and amplifiers").
MOTORS = {
    "srv02": MotorParams(),  # SRV02 high gear, VoltPAQ gain 1, ±10 V
    "qube-servo2": MotorParams(R_m=8.4, k_t=0.042, k_m=0.042, K_g=1.0, eta_g=1.0, eta_m=1.0,
                               volt_limit=10.0),
    "qube-servo3": MotorParams(R_m=7.5, k_t=0.0422, k_m=0.0422, K_g=1.0, eta_g=1.0, eta_m=1.0,
                               volt_limit=10.0),
}


def motor_with(model: str, **overrides) -> MotorParams:
    """A data-sheet motor with some constants replaced (None values are ignored).

    Args:
        model: a key of MOTORS.
        **overrides: MotorParams fields (R_m, k_t, ...).
    Returns:
        The motor (MOTORS[model] itself when nothing is overridden: the same object).
    """
    over = {k: v for k, v in overrides.items() if v is not None}
    return dataclasses.replace(MOTORS[model], **over) if over else MOTORS[model]


@dataclass(frozen=True)
class MotorDrive:
    """What drives the hub: an ideal torque source (`motor` None) or a DC motor
    commanded in volts.  The link model's input gain and hub damping come from here."""

    motor: MotorParams | None = None

    @property
    def is_torque_source(self) -> bool:
        return self.motor is None

    @cached_property
    def input_gain(self) -> float:
        """g: hub torque per unit of the command (1 for torque, [N m/V] for volts)."""
        m = self.motor
        return 1.0 if m is None else m.torque_per_amp / m.R_m

    @cached_property
    def emf_damping(self) -> float:
        """b = g K_g k_m: the back-EMF's viscous torque per hub rad/s [N m s/rad]."""
        m = self.motor
        return 0.0 if m is None else self.input_gain * m.emf_per_rad_s

    def hub_damping(self, friction_nm_s: float) -> float:
        """The hub's total viscous damping: back-EMF plus viscous friction.

        Args:
            friction_nm_s: viscous hub friction [N m s/rad].
        Returns:
            b + friction (the friction alone for a torque source).
        """
        return friction_nm_s if self.motor is None else self.emf_damping + friction_nm_s

    def volts_for_torque(self, torque_nm: float, omega: float) -> float:
        """Unclipped volts that deliver `torque_nm` at hub speed `omega` (back-EMF compensated)."""
        return self.motor.volts_for_torque(torque_nm, omega)

    def torque_for_volts(self, volts: float, omega: float) -> float:
        """Hub torque `volts` deliver at hub speed `omega` (current-limited)."""
        return self.motor.torque_for_volts(volts, omega)

    def current_a(self, volts: float, omega: float) -> float:
        """Armature current (V − K_g k_m ω) / R_m [A]."""
        m = self.motor
        return (volts - m.emf_per_rad_s * omega) / m.R_m
