"""DC motor + gearbox model shared by the simulator and the drivers.

Armature inductance neglected (electrical time constant ≪ loop period), so at
the output shaft (hub), with speed ω = θ̇:

    i   = (V - K_g k_m ω) / R_m                         (armature current)
    τ   = η_g K_g η_m k_t i                             (delivered hub torque)
    V   = R_m τ / (η_g K_g η_m k_t) + K_g k_m ω         (torque → volts with
                                                         back-EMF compensation)

Constants per motor are Quanser's data-sheet values (SRV02 and QUBE-Servo 2/3
user manuals), tabulated with their sources in docs/sources.md "Motors".
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property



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
        from .schema import check_range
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
