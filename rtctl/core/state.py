"""The estimated state the controllers see (output of `rtctl.estimation.estimator`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from .signals import Signal


@dataclass(slots=True)
class State:
    """Filtered, calibrated state in SI units. Reused every tick (no allocation)."""

    t: float = 0.0           # [s]
    theta: float = 0.0       # hub angle [rad]
    theta_dot: float = 0.0   # hub rate [rad/s]
    theta_d: float = 0.0     # reference [rad]
    z_tip: float = 0.0       # z(L,t) estimated tip deflection [m]
    z_tip_dot: float = 0.0   # d z(L)/dt [m/s] (filtered differentiator)
    zpp0: float = 0.0        # z''(0,t) root curvature [1/m]
    zpp0_dot: float = 0.0    # d z''(0)/dt [1/(m s)]
    # a model-based estimator's normalised innovation squared per sensor eᵀ Σ⁻¹ e / ny this tick (its
    # sensors against its own prediction; NaN: no model): the safety supervisor's check
    nis: float = math.nan


# What the record keeps of the State (read off the estimator's State each tick).
STATE_SIGNALS = (
    Signal("theta", "rad", "estimated hub angle", plot="/hub/angle", label="θ (estimated)"),
    Signal("theta_dot", "rad/s", "estimated hub rate", plot="/hub/rate", label="θ̇"),
    Signal("theta_d", "rad", "the reference the controller tracks", plot="/hub/angle", label="θ_d (reference)"),
    Signal("z_tip", "m", "estimated tip deflection z(L)", plot="/beam/tip", label="z(L) (estimated)"),
    Signal("zpp0", "1/m", "estimated root curvature z''(0)", plot="/beam/zpp0", label="z''(0)"),
)
