"""The rig's effects beyond the paper's model, as the simulator's plant applies them.

Built only when the rig (or a [plant] override) turns one on: hub Coulomb
friction (sim_backend.friction), the gauge's position along the link, its
amplifier's low-pass and the ADC's range (sim_backend.gauge), the gear's
backlash (sim_backend.backlash: it replaces the plant's integrators).  The tip mass
is linear and lives in the link's matrices (rtctl.rig.modal.fd_matrices), so it
needs nothing here.  With every effect off `SimPlant` never builds this and
runs the paper's model on its usual path.
"""

from __future__ import annotations

import numpy as np

from rtctl.rig.modal import curvature_row
from rtctl.rig import Friction, Gauge, Gear

from .backlash import BacklashIntegrator
from .friction import CoulombFriction
from .gauge import GaugeLowpass, clip
from .model import LinkModel


def effects_on(friction: Friction, gauge: Gauge, gear: Gear = Gear()) -> bool:
    """Whether any effect the plant applies (not the tip mass) is on."""
    return (friction.coulomb_nm > 0.0 or friction.stiction_nm > 0.0 or gauge.position_m > 0.0
            or gauge.lowpass_hz > 0.0 or gauge.adc_range_v > 0.0 or gear.backlash_rad > 0.0)


class PlantEffects:
    """Friction held over each period, the gauge's curvature, low-pass and ADC; with
    backlash, the integrators of the link behind the gear's play."""

    def __init__(self, friction: Friction, gauge: Gauge, models: tuple[LinkModel, ...], dt: float,
                 gear: Gear = Gear()):
        """Args:
            friction, gauge, gear: the rig's (with the plant's overrides).
            models: the link models the plant may integrate (the driven one first,
                then the disabled-amplifier one if a motor drives the hub).
            dt: the control period [s].
        """
        m = models[0]
        self.n = m.n
        y = float(gauge.position_m)
        self.row = None
        if y > 0.0 or gauge.lowpass_hz > 0.0:
            self.row = np.concatenate([curvature_row(m.params, y), np.zeros(m.n)])
        # backlash: one integrator per model, the gauge's low-pass one of its states
        self.backlash = ({id(k): BacklashIntegrator(k, gear, dt, row=self.row, lowpass_hz=gauge.lowpass_hz)
                          for k in models} if gear.backlash_rad > 0.0 else None)
        self.friction = CoulombFriction(friction) if friction.breakaway_nm > 0.0 else None
        if self.friction is not None:
            # held on the gearbox's side of the play with backlash: the motor side's inertia
            self.friction.check_step(dt, m.params.I if self.backlash is None
                                     else self.backlash[id(m)].jm)
        self.lowpass = ({id(k): GaugeLowpass(k.A, k.B, self.row, gauge.lowpass_hz, dt) for k in models}
                        if gauge.lowpass_hz > 0.0 and self.backlash is None else None)
        self.adc_range = float(gauge.adc_range_v)
        self.s = 0.0
        self.clipped = 0

    def reset(self, x: np.ndarray) -> None:
        """At open: the filter settled on the initial state's curvature."""
        self.s = float(self.row @ x) if self.row is not None else 0.0
        self.clipped = 0

    def integrators(self, model: LinkModel, model_off: LinkModel | None, x0: np.ndarray):
        """With backlash: (the driven integrator reset to x0, the disabled-amplifier one
        or None) to use instead of the plant's ZOH propagators; None without backlash."""
        if self.backlash is None:
            return None
        on = self.backlash[id(model)]
        on.reset(x0, s=self.s)
        return on, (self.backlash[id(model_off)] if model_off is not None else None)

    def advance(self, integ, u: float):
        """One period of `integ` with the command u and the friction torque at the
        period's start held (input units: τ_f / the model's input gain)."""
        x = integ.x
        model = integ.model
        if self.friction is not None:
            w = float(x[self.n]) if self.backlash is None else integ.motor_speed
            u = u + self.friction.torque(w) / model.input_gain
        if self.lowpass is not None:
            self.s = self.lowpass[id(model)].step(x, self.s, u)
        return integ.advance(u)

    def curvature(self, integ, zpp0: float) -> float:
        """What the gauge's amplifier puts out, in curvature [1/m]: z''(y_g), filtered."""
        x = integ.x
        if self.lowpass is not None:
            return self.s
        if self.backlash is not None and integ.filtered:
            return integ.s
        if self.row is not None:
            return float(self.row @ x)
        return zpp0

    def adc(self, v: float) -> float:
        """The volts as the ADC reads them (saturated at ±range; counted)."""
        if self.adc_range > 0.0:
            v, hit = clip(v, self.adc_range)
            self.clipped += hit
        return v
