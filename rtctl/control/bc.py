"""BC (44), the paper's boundary-control baseline [43]:

    tau = -k u_a - (k1 + T) z_L - I beta2 theta_dot - k_theta theta_e,
    u_a = alpha theta_dot + beta2 theta_e.

Gains k = 0.09, k1 = 0.1, beta2 = 0.05, k_theta = 5 (Sec. IV); T and I are
the nominal plant's; alpha (not given for BC) is HIFTC's 1. It commands
torque, which goes through the same hysteresis and fault path as HIFTC.
"""

from __future__ import annotations

import math

from ..core.signals import Signal
from ..core.state import State
from ..core.interfaces import NO_FEEDBACK, Feedback
from .base import Controller
from .gains import BCGains


class BC(Controller):
    name = "bc"
    signals = (Signal("u_a", "error signal alpha*theta_dot + beta2*theta_e (not a torque)",
                      "u_a = α θ̇ + β2 θ_e of (44)", plot="/law/u_a", label="u_a = α θ̇ + β2 θ_e"),)

    def __init__(self, gains: BCGains | None = None):
        self.gains = g = gains or BCGains()
        self._kz = g.k1 + g.T_nom
        self._kv = g.I_nom * g.beta2
        self.u_a = 0.0

    def reset(self) -> None:
        self.u_a = 0.0

    def step(self, x: State, t: float, dt: float, fb: Feedback = NO_FEEDBACK) -> float:
        g = self.gains
        th_e = x.theta - x.theta_d
        self.u_a = u_a = g.alpha * x.theta_dot + g.beta2 * th_e
        return -g.k * u_a - self._kz * x.z_tip - self._kv * x.theta_dot - g.k_theta * th_e   # (44)

