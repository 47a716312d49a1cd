"""The controller of docs/writing-a-controller.md, written by following it: a PD
on the hub with integral action and a saturation-aware anti-windup.

    e   = θ − θ_d
    ∫e += e dt             only while the last tick's torque was not clipped (fb.saturated)
    τ   = −kp e − kd θ̇ − ki ∫e,   |ki ∫e| ≤ i_limit_nm

Its two internal signals (`pid_e_int`, `pid_u_i`) are declared once, below; the
record, the viewer and the status machinery take them from there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rtctl.control.base import Controller
from rtctl.core.interfaces import NO_FEEDBACK, Feedback
from rtctl.core.signals import Signal
from rtctl.core.schema import from_mapping, meta
from rtctl.core.state import State


@dataclass(frozen=True)
class PIDGains:
    """`[controller.params]` of `pid-aw` (one-line errors from rtctl.core.schema)."""

    kp: float = field(default=8.0, metadata=meta(0.0, doc="proportional gain [N m/rad]"))
    kd: float = field(default=2.0, metadata=meta(0.0, doc="rate gain [N m s/rad]"))
    ki: float = field(default=4.0, metadata=meta(0.0, doc="integral gain [N m/(rad s)]"))
    i_limit_nm: float = field(default=0.2, metadata=meta(0.0, lo_open=True,
                              doc="the integral torque is clamped to +-this [N m]"))


class PIDAntiWindup(Controller):
    name = "pid-aw"
    signals = (
        Signal("pid_e_int", "rad s", "∫(θ − θ_d) dt, held while the torque is clipped",
               attr="e_int", plot="/pid", label="∫e dt"),
        Signal("pid_u_i", "N m", "the integral torque −ki ∫e", attr="u_i", plot="/pid", label="u_i"),
    )

    def __init__(self, gains: PIDGains | None = None):
        self.gains = gains or PIDGains()
        self.e_int = 0.0
        self.u_i = 0.0

    def reset(self) -> None:
        self.e_int = 0.0
        self.u_i = 0.0

    def step(self, x: State, t: float, dt: float, fb: Feedback = NO_FEEDBACK) -> float:
        g = self.gains
        e = x.theta - x.theta_d
        if not fb.saturated:                  # anti-windup: no integration into a clipped torque
            self.e_int += e * dt
        u_i = -g.ki * self.e_int
        if u_i > g.i_limit_nm or u_i < -g.i_limit_nm:   # clamp, and keep ∫e consistent with it
            u_i = g.i_limit_nm if u_i > 0.0 else -g.i_limit_nm
            self.e_int = -u_i / g.ki
        self.u_i = u_i
        return -g.kp * e - g.kd * x.theta_dot + u_i


def create(params, rig=None) -> PIDAntiWindup:
    """The registry's factory: `[controller.params]` → the controller."""
    return PIDAntiWindup(from_mapping(PIDGains, params, where="controller.params"))
