"""Smooth reference trajectories θ_r(t) from the starting angle to θ_d.

The paper steps θ_d = π/12 at t = 0. A step asks the hub for infinite
acceleration: any loop stiff enough to hold θ_d against the faults then
overshoots and throws the link into vibration. The tuned HIFTC tracks a
minimum-jerk (quintic) path instead, which reaches θ_d with zero velocity
and acceleration after `duration_s`:

    s = t / T,   θ_r = θ0 + (θ_d − θ0) (10 s³ − 15 s⁴ + 6 s⁵)        (0 ≤ s ≤ 1)

After a host stall the hub is off the plan (the plant ran open-loop on the
held torque). `bridge(t0, d0, v0, T_b)` adds an offset that starts at the
measured gap (d0 = θ − θ_plan, v0 = θ̇ − θ̇_plan) and returns to zero along a
quintic over T_b (zero offset, velocity and acceleration at the end):

    δ = d0 (1 − p(s)) + v0 T_b (s − 6 s³ + 8 s⁴ − 3 s⁵),   s = (t − t0)/T_b

so θ_r = θ_plan + δ equals the measured θ, θ̇ at t0 and rejoins the plan.

A step released from a deflected link (tip z(L) off the hub's line at t = 0):
the release swings the hub by an amount set by the deflection, not by the
step, and the swing decays with the link's first mode. A plan that arrives
while it lasts overshoots by a share of θ_d that grows as |z(L)| / |θ_d|.
`deflection_time` lengthens the plan for such a start (off unless asked):

    ρ = |z(L)(0)| / (L |θ_d − θ0|),   T = T0 + τ_s ln(ρ / ρ1)   (ρ > ρ1; else T0)

— each e-fold of ρ beyond ρ1 buys τ_s more seconds of decay before arrival.

with θ̇_r and θ̈_r its exact derivatives (θ̈_r feeds the feedforward
J θ̈_r and the expected quasi-static root strain). For t ≥ T the reference is
θ_d itself. Metrics are always taken against θ_d from t = 0, not against
θ_r (rtctl.run.metrics).
"""

from __future__ import annotations

import math

from ..core.jit import buffer, kernel

KINDS = ("step", "minjerk")

# The reference's state block [T, 1/T, 1/T², θ0, θ_d − θ0, bridge t0, T_b, d0, v0]
# — a buffer of its own in SmoothReference, a slice of the controller's state
# in the HIFTC kernel (rtctl.control.hiftc_kernel), at offset `o`.
R_T, R_IT, R_IT2, R_THETA0, R_SPAN, R_B_T0, R_B_T, R_B_D0, R_B_V0 = range(9)
R_SIZE = 9


@kernel
def reference_plan(R, o: int, t: float):
    """(θ_r, θ̇_r, θ̈_r) of the plan (no bridge) at time t."""
    T = R[o + R_T]
    if T <= 0.0 or t >= T:
        return R[o + R_THETA0] + R[o + R_SPAN], 0.0, 0.0
    if t <= 0.0:
        return R[o + R_THETA0], 0.0, 0.0
    iT = R[o + R_IT]
    s = t * iT
    s2 = s * s
    s3 = s2 * s
    p = s3 * (10.0 - 15.0 * s + 6.0 * s2)
    pd = 30.0 * s2 * (1.0 - 2.0 * s + s2) * iT
    pdd = 60.0 * s * (1.0 - 3.0 * s + 2.0 * s2) * R[o + R_IT2]
    a = R[o + R_SPAN]
    return R[o + R_THETA0] + a * p, a * pd, a * pdd


@kernel
def reference_at(R, o: int, t: float):
    """(θ_r, θ̇_r, θ̈_r) at time t since the start: plan + bridge (ends the
    bridge once it has run its course)."""
    th, thd, thdd = reference_plan(R, o, t)
    T = R[o + R_B_T]
    if T > 0.0:
        tb = t - R[o + R_B_T0]
        if tb >= T:
            R[o + R_B_T] = 0.0
            return th, thd, thdd
        if tb < 0.0:
            tb = 0.0
        s = tb / T
        s2 = s * s
        d0, v0 = R[o + R_B_D0], R[o + R_B_V0]
        p = s * s2 * (10.0 - 15.0 * s + 6.0 * s2)
        pd = 30.0 * s2 * (1.0 - 2.0 * s + s2)
        pdd = 60.0 * s * (1.0 - 3.0 * s + 2.0 * s2)
        # d0 (1 - p) + v0 T (s - 6 s^3 + 8 s^4 - 3 s^5), and its derivatives
        th += d0 * (1.0 - p) + v0 * T * s * (1.0 - s2 * (6.0 - 8.0 * s + 3.0 * s2))
        thd += -d0 * pd / T + v0 * (1.0 - s2 * (18.0 - 32.0 * s + 15.0 * s2))
        thdd += (-d0 * pdd / T + v0 * s * (-36.0 + 96.0 * s - 60.0 * s2)) / T
    return th, thd, thdd


@kernel
def reference_start(R, o: int, theta0: float, theta_d: float) -> None:
    R[o + R_THETA0] = theta0
    R[o + R_SPAN] = theta_d - theta0
    R[o + R_B_T] = 0.0


@kernel
def reference_bridge(R, o: int, t0: float, theta: float, theta_dot: float, duration_s: float) -> None:
    """From t0, θ_r starts at (theta, theta_dot) and rejoins the plan over
    duration_s (replaces any bridge still running)."""
    th, thd, _ = reference_plan(R, o, t0)
    R[o + R_B_T0] = t0
    R[o + R_B_D0] = theta - th
    R[o + R_B_V0] = theta_dot - thd
    R[o + R_B_T] = duration_s if duration_s > 0.0 else 0.0


@kernel
def deflection_time(T: float, z_tip: float, L: float, span: float, ratio: float, stretch_s: float) -> float:
    """The plan's duration for a start with tip deflection z_tip [m] on a link of length L
    and a step of `span` [rad]: T while ρ = |z_tip| / (L |span|) <= ratio, else
    T + stretch_s ln(ρ / ratio). A step (T = 0), no step or a non-finite tip keep T."""
    if T <= 0.0 or ratio <= 0.0 or span == 0.0 or L <= 0.0 or not math.isfinite(z_tip):
        return T
    rho = abs(z_tip) / (L * abs(span))
    if rho <= ratio:
        return T
    return T + stretch_s * math.log(rho / ratio)


@kernel
def reference_retime(R, o: int, duration_s: float) -> None:
    """The plan runs over duration_s from now on (a step stays a step)."""
    if R[o + R_T] > 0.0 and duration_s > 0.0 and math.isfinite(duration_s):
        iT = 1.0 / duration_s
        R[o + R_T] = duration_s
        R[o + R_IT] = iT
        R[o + R_IT2] = iT * iT


def reference_block(kind: str, duration_s: float) -> list:
    """The initial state block of a reference of `kind` over `duration_s`."""
    if kind not in KINDS:
        raise ValueError(f"reference kind {kind!r}; use one of {KINDS}")
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError("reference duration must be a finite number >= 0")
    T = float(duration_s) if kind != "step" else 0.0
    iT = 1.0 / T if T > 0.0 else 0.0
    return [T, iT, iT * iT, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]


class SmoothReference:
    """θ_r(t), θ̇_r(t), θ̈_r(t) from θ0 to θ_d (reset with `start`)."""

    __slots__ = ("kind", "T", "_R")

    def __init__(self, kind: str = "minjerk", duration_s: float = 0.5):
        block = reference_block(kind, duration_s)
        self.kind = kind
        self.T = block[R_T]
        self._R = buffer(block)

    @property
    def theta0(self) -> float:
        return float(self._R[R_THETA0])

    @property
    def span(self) -> float:
        return float(self._R[R_SPAN])

    def start(self, theta0: float, theta_d: float) -> None:
        reference_start(self._R, 0, float(theta0), float(theta_d))

    def retime(self, duration_s: float) -> None:
        """Run the plan over duration_s instead (e.g. `deflection_time`'s)."""
        reference_retime(self._R, 0, float(duration_s))
        self.T = float(self._R[R_T])

    def bridge(self, t0: float, theta: float, theta_dot: float, duration_s: float) -> None:
        """From t0, θ_r starts at (theta, theta_dot) and rejoins the plan over
        duration_s (replaces any bridge still running)."""
        reference_bridge(self._R, 0, float(t0), float(theta), float(theta_dot), float(duration_s))

    def at(self, t: float) -> tuple[float, float, float]:
        """(θ_r, θ̇_r, θ̈_r) at time t since the start (plan + bridge)."""
        return reference_at(self._R, 0, float(t))

    def peak_acceleration(self) -> float:
        """max |θ̈_r| = 10/√3 |θ_d − θ0| / T² (at s = (3 ∓ √3)/6)."""
        R = self._R
        return 10.0 / math.sqrt(3.0) * abs(self.span) * float(R[R_IT2]) if self.T > 0.0 else math.inf


class SetPoint:
    """The run's reference block (`[run] theta_d`): a constant set-point θ_d.

    Owns θ_d (the estimator estimates; it does not know the goal): the builder
    writes it once into the State every controller reads (`x.theta_d`, recorded
    as the `theta_d` column with the State's signals). A controller may plan its
    own path to it (hiftc-tuned's θ_r, recorded as `theta_ref`).
    """

    signals: tuple = ()          # theta_d is recorded from the State it writes

    def __init__(self, theta_d: float):
        self.theta_d = float(theta_d)

    def write(self, x) -> None:
        """Args: x, the reused State the estimator fills (its theta_d is this block's)."""
        x.theta_d = self.theta_d
