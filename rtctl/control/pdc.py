"""PDC (43), the paper's PD baseline [26]: tau = -kd theta_dot - kp theta_e,
kd = 2, kp = 8. Commands torque through the same hysteresis and faults."""

from __future__ import annotations

from ..core.state import State
from ..core.interfaces import NO_FEEDBACK, Feedback
from .base import Controller
from .gains import PDCGains


class PDC(Controller):
    name = "pdc"

    def __init__(self, gains: PDCGains | None = None):
        self.gains = gains or PDCGains()

    def reset(self) -> None:
        pass

    def step(self, x: State, t: float, dt: float, fb: Feedback = NO_FEEDBACK) -> float:
        g = self.gains
        return -g.kd * x.theta_dot - g.kp * (x.theta - x.theta_d)   # (43)
