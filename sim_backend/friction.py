"""Hub Coulomb friction with a stiction band, smoothed (off unless the rig has it).

    τ_f(ω) = −F(ω) tanh(ω / ω_s),   F(ω) = F_c + (F_s − F_c) exp(−(ω / ω_st)²)

F_c the Coulomb level, F_s the breakaway (stiction) level at rest, ω_st the
width of the stiction band (Stribeck speed) and ω_s the sign's smoothing
(rtctl.rig.Friction).  Nonlinear, so not part of the ZOH matrix: the plant
evaluates τ_f at each period's start (the hub speed there) and holds it over
the period with the command.  Under the exact ZOH that makes the discrete
energy balance exact, ΔE = Σ_k τ_f,k (θ_{k+1} − θ_k) (+ the command's work −
the dampers'), and the integration error that of a torque one period late:
a coasting hub stops within one period of the continuous stop time
(tests/sim/test_sim_friction.py).  Held explicitly, the smoothed sign is a
damper of slope F_s/ω_s near rest: stable when dt F_s / (I ω_s) < 1 (I the
hub's own inertia, 1/M⁻¹[θ, θ]); `check_step` refuses a period beyond that.
"""

from __future__ import annotations

import math

from rtctl.core.errors import ConfigError
from rtctl.core.jit import inline
from rtctl.rig import Friction


def coulomb_torque(omega: float, coulomb: float, extra: float, band: float, smooth: float) -> float:
    """τ_f(ω) [N m] of the module's formula: F_c = `coulomb`, F_s − F_c = `extra`,
    ω_st = `band`, ω_s = `smooth` (the one formula; `CoulombFriction.torque` and the
    compiled trajectory of `sim_backend.rig_model` both evaluate it)."""
    level = coulomb
    if extra != 0.0:
        r = omega / band
        level += extra * math.exp(-r * r)
    return -level * math.tanh(omega / smooth)


compiled_coulomb_torque = inline(coulomb_torque)     # the same function, for kernels to call


class CoulombFriction:
    """τ_f(ω) of one rig's hub (rtctl.rig.Friction with coulomb_nm > 0)."""

    def __init__(self, f: Friction):
        self.coulomb = float(f.coulomb_nm)
        self.extra = float(f.breakaway_nm) - self.coulomb     # F_s − F_c ≥ 0
        self.band = float(f.stiction_speed_rad_s)
        self.smooth = float(f.smoothing_rad_s)

    def torque(self, omega: float) -> float:
        """The friction torque [N m] on the hub at hub speed `omega` [rad/s]."""
        return coulomb_torque(omega, self.coulomb, self.extra, self.band, self.smooth)

    def check_step(self, dt: float, hub_inertia: float) -> None:
        """Refuse a period over which the held friction torque would overshoot rest.

        Args:
            dt: the control period [s].
            hub_inertia: the hub's own inertia I [kg m²].
        """
        need = dt * (self.coulomb + self.extra) / hub_inertia
        if need >= self.smooth:
            raise ConfigError(f"friction.smoothing_rad_s = {self.smooth:g} is too small for a friction "
                              f"torque held over {dt * 1e3:g} ms on a hub of {hub_inertia:g} kg m^2: use "
                              f"> {need:.3g} rad/s (or a higher rate)")
