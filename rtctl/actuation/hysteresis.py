"""Bouc–Wen actuator hysteresis (5)–(7), integrated in the input domain.

    u_f = mu1 v + mu2 zeta                                        (5)
    zeta_dot = v_dot f(zeta, v_dot)                               (6)
    f = 1 - sgn(v_dot) beta |zeta|^(n-1) zeta - chi |zeta|^n      (7, corrected)

(7) as printed lacks the zeta factor on the beta term; the form above is the
one (11) uses and the one Lemma 2's bound |zeta| < (1/(beta+chi))^(1/n) needs.

Bouc–Wen is rate-independent: zeta depends on the path of v, not on time. So
each input step v_prev -> v is integrated exactly in v (d zeta / d v = f with
the sign of the step), RK4 with sub-steps no longer than `H_MAX` in v. No dt
enters, so the result is the same at 500 Hz, 1 kHz or in one big step.

`advance_input_domain` is shared with the controller's inverse (10)–(11),
which has the same structure with (sigma1, sigma2, eps) for (beta, chi, n).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..core.signals import Signal
from ..core.errors import ConfigError
from ..core import jit
from ..core.interfaces import StepKernel
from ..core.jit import Slot, kernel
from ..core.schema import meta
from .base import ActuatorPath, ActuatorWrapper

_isfinite = math.isfinite

# Longest RK4 sub-step in the input variable. Per-tick input changes at
# 0.5–1 kHz are far smaller, so a tick is usually one sub-step; an input step
# up to MAX_SUBSTEPS * H_MAX is cut into ceil(|dv| / H_MAX) equal sub-steps.
# Error vs a 1000x finer solution is < 3e-7 on the paper's parameters (the
# |zeta|^(n-1) kink at 0 limits RK4 to ~h^2.2).
H_MAX = 0.02
# A longer step never costs more than MAX_SUBSTEPS sub-steps: along one input
# direction zeta moves monotonically toward the attracting bound
# z* = sgn(dv) (1/(beta+chi))^(1/n) (f = 0 there) and converges to it
# exponentially in v. The first _UNIFORM sub-steps are H_MAX as above (they
# cover 0.64 in v, enough to cross the |zeta|^(n-1) kink at 0 from the far
# side, where f >= 1 and |zeta| < |z*| <= 0.61 on the paper's parameters); the
# rest is integrated in u = ln w, w = |z* - zeta| the distance to the bound:
# du/d|v| = -f / ((a + b f) w) -> -lambda* as w -> 0, smooth and nearly
# constant, so _LOG_STEPS RK4 steps cover any remaining length accurately.
MAX_SUBSTEPS = 48
_UNIFORM = 32
_LOG_STEPS = 16
_LOG_H = 0.1          # first log-domain step: 0.1 |z*| / lambda*, then growing like 1/w
# Once a sub-step changes zeta by less than this, zeta is at the bound: stop.
_TINY = 1e-16


@kernel
def shape(zeta: float, s: float, beta: float, chi: float, n: float) -> float:
    """f(zeta, v_dot) of (7)/(11) for an input moving with sign `s` (+1/-1)."""
    a = abs(zeta)
    an1 = a ** (n - 1.0) if n != 1.0 else 1.0
    return 1.0 - s * beta * an1 * zeta - chi * an1 * a


@kernel
def _rk4(z: float, h: float, m: int, s: float, beta: float, chi: float, n: float,
         a: float, b: float) -> float:
    """m RK4 sub-steps of h of d zeta/dx = f/(a + b f); stops at the bound."""
    hh = 0.5 * h
    if b == 0.0:
        ia = 1.0 / a
        for _ in range(m):
            k1 = shape(z, s, beta, chi, n) * ia
            k2 = shape(z + hh * k1, s, beta, chi, n) * ia
            k3 = shape(z + hh * k2, s, beta, chi, n) * ia
            k4 = shape(z + h * k3, s, beta, chi, n) * ia
            dz = h * (k1 + 2.0 * (k2 + k3) + k4) / 6.0
            z += dz
            if -_TINY <= dz <= _TINY:   # at the attracting bound: nothing more changes
                break
        return z
    for _ in range(m):
        f1 = shape(z, s, beta, chi, n)
        k1 = f1 / (a + b * f1)
        f2 = shape(z + hh * k1, s, beta, chi, n)
        k2 = f2 / (a + b * f2)
        f3 = shape(z + hh * k2, s, beta, chi, n)
        k3 = f3 / (a + b * f3)
        f4 = shape(z + h * k3, s, beta, chi, n)
        k4 = f4 / (a + b * f4)
        dz = h * (k1 + 2.0 * (k2 + k3) + k4) / 6.0
        z += dz
        if -_TINY <= dz <= _TINY:
            break
    return z


@kernel
def _du_log(uu: float, w_lin: float, lam: float, zs: float, s: float, beta: float, chi: float,
            n: float, a: float, b: float) -> float:
    """du/d|v| in u = ln w, w = |z* - zeta| (the long-step tail of advance_input_domain)."""
    ww = math.exp(uu) if uu < 0.0 else 1.0
    if ww < w_lin:
        return -lam
    f = shape(zs - s * ww, s, beta, chi, n)
    return -f / ((a + b * f) * ww)


@kernel("float64(float64, float64, float64, float64, float64, float64, float64)")
def advance_input_domain(zeta: float, dx: float, beta: float, chi: float, n: float,
                         a: float, b: float) -> float:
    """Integrate d zeta / d x = f(zeta, sgn dx) / (a + b f) over the input change dx.

    a = 1, b = 0 is Bouc–Wen (6); a = mu1_hat, b = mu2_hat is the exact
    inverse's zeta_d (d zeta_d / d u_fd = f / (mu1 + mu2 f)). RK4 in x, at most
    MAX_SUBSTEPS sub-steps whatever dx.
    """
    if dx == 0.0:
        return zeta
    s = 1.0 if dx > 0.0 else -1.0
    adx = dx if dx > 0.0 else -dx
    if adx < MAX_SUBSTEPS * H_MAX:
        m = int(adx / H_MAX) + 1
        return _rk4(zeta, dx / m, m, s, beta, chi, n, a, b)
    # A long step: _UNIFORM sub-steps of H_MAX, then the rest in log-distance.
    h = s * H_MAX
    z = _rk4(zeta, h, _UNIFORM, s, beta, chi, n, a, b)
    rem = adx - _UNIFORM * H_MAX
    zs = s * (1.0 / (beta + chi)) ** (1.0 / n)
    if s * z <= 0.0:      # not across 0 yet (a bound above 0.64): more plain sub-steps
        k = min(MAX_SUBSTEPS - _UNIFORM - _LOG_STEPS, int(rem / H_MAX) + 1)
        z = _rk4(z, h, k, s, beta, chi, n, a, b)
        rem -= k * H_MAX
        if rem <= 0.0 or s * z <= 0.0:
            return z
    w = s * (zs - z)
    if not w > 0.0:       # at the bound to rounding
        return z
    zb = s * zs
    lam = n * (beta + chi) * (zb ** (n - 1.0) if n != 1.0 else 1.0) / a   # -du/d|v| at w -> 0
    u = math.log(w)
    if u - lam * rem < -745.0:   # e^u underflows long before the end: zeta is the bound
        return zs
    exp = math.exp
    w_lin = 1e-6 * zb     # below this f = lam w (1 + O(w)) loses digits to cancellation

    # du/d|v| = -lam + O(w): steps may grow like 1/w and stay equally accurate
    h0 = _LOG_H * zb / lam
    for _ in range(_LOG_STEPS):
        hu = h0 / exp(u) if u > -700.0 else rem
        if hu > rem:
            hu = rem
        hh = 0.5 * hu
        k1 = _du_log(u, w_lin, lam, zs, s, beta, chi, n, a, b)
        k2 = _du_log(u + hh * k1, w_lin, lam, zs, s, beta, chi, n, a, b)
        k3 = _du_log(u + hh * k2, w_lin, lam, zs, s, beta, chi, n, a, b)
        k4 = _du_log(u + hu * k3, w_lin, lam, zs, s, beta, chi, n, a, b)
        u += hu * (k1 + 2.0 * (k2 + k3) + k4) / 6.0
        rem -= hu
        if rem <= 0.0:
            break
    else:
        u -= lam * rem            # w is tiny by now: the exact decay of the linearisation
    return zs - s * exp(u) if u > -745.0 else zs


def zeta_bound(beta: float, chi: float, n: float) -> float:
    """Lemma 2 (with the n-th root, not the printed cube root): |zeta| < this."""
    return (1.0 / (beta + chi)) ** (1.0 / n)


@dataclass(frozen=True)
class BoucWenParams:
    """Injected hysteresis; defaults are the paper's (Sec. IV)."""

    mu1: float = field(default=0.3, metadata=meta(doc="(5) mu1 = o*kappa; nonzero, same sign as mu2"))
    mu2: float = field(default=0.3, metadata=meta(doc="(5) mu2 = (1-o)*kappa"))
    beta: float = field(default=1.0, metadata=meta(0.0, lo_open=True, doc="(6) beta > |chi|"))
    n: float = field(default=1.2, metadata=meta(1.0, 20.0, doc="(6) n >= 1"))
    chi: float = field(default=0.8, metadata=meta(doc="(6) |chi| < beta"))

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if not all(math.isfinite(x) for x in (self.mu1, self.mu2, self.beta, self.n, self.chi)):
            raise ConfigError("actuator.bouc_wen: every parameter must be a finite number")
        if self.mu1 == 0.0 or self.mu2 == 0.0 or (self.mu1 > 0.0) != (self.mu2 > 0.0):
            raise ConfigError(f"actuator.bouc_wen.mu1 = {self.mu1:g} and mu2 = {self.mu2:g} must be "
                              "nonzero and of the same sign (5)")
        if not self.beta > abs(self.chi):
            raise ConfigError(f"actuator.bouc_wen.beta = {self.beta:g} must exceed |chi| = "
                              f"{abs(self.chi):g} (6)")
        if self.n < 1.0:
            raise ConfigError(f"actuator.bouc_wen.n = {self.n:g} is out of range; allowed: >= 1 (6)")

    @property
    def zeta_bound(self) -> float:
        return zeta_bound(self.beta, self.chi, self.n)


# The stage's state S and parameters G (bouc_wen_stage): the recorded signals first.
ZETA, U_F, V_PREV = range(3)
MU1, MU2, BETA, CHI, N_EXP = range(5)


@kernel("float64(float64[::1], float64[::1], float64, float64, float64)")
def bouc_wen_stage(S, G, v: float, t: float, dt: float) -> float:
    """The injected hysteresis stage: u_f = μ1 v + μ2 ζ (5), ζ advanced over the
    input's change by (6)-(7). A non-finite v passes as NaN with ζ kept (safety
    stops on it)."""
    if not math.isfinite(v):
        S[U_F] = math.nan
        return math.nan
    zeta = advance_input_domain(S[ZETA], v - S[V_PREV], G[BETA], G[CHI], G[N_EXP], 1.0, 0.0)
    S[ZETA] = zeta
    S[V_PREV] = v
    u_f = G[MU1] * v + G[MU2] * zeta     # (5)
    S[U_F] = u_f
    return u_f


class HysteresisWrapper(ActuatorWrapper):
    """u_f = H(inner(v)): Bouc–Wen (5)–(7) on whatever the inner path produces."""

    signals = (
        Signal("zeta", "N m", "the injected Bouc-Wen state ζ (6)-(7)", plot="/hysteresis", label="ζ (injected)"),
        Signal("u_f", "N m", "u_f = μ1 v + μ2 ζ (5), after the hysteresis", plot="/control",
               label="u_f (after hysteresis)"),
    )
    zeta = Slot("_s", ZETA)
    u_f = Slot("_s", U_F)
    v_prev = Slot("_s", V_PREV)        # the input of the last apply

    def __init__(self, inner: ActuatorPath, params: BoucWenParams | None = None):
        super().__init__(inner)
        self.params = p = params or BoucWenParams()
        self._g = jit.buffer([p.mu1, p.mu2, p.beta, p.chi, p.n])
        self._s = jit.buffer([0.0, 0.0, 0.0])
        self._np = not isinstance(self._s, list)
        self._head = self._s[:len(self.signals)] if self._np else None
        self.reset_own()

    def reset_own(self) -> None:
        self._s[:] = [0.0, 0.0, 0.0]     # zeta(0) = 0, the input at rest, u_f = 0 (in place: views stay)

    def apply(self, u: float, t: float, dt: float) -> float:
        return bouc_wen_stage(self._s, self._g, self.inner.apply(u, t, dt), t, dt)

    def signal_values(self) -> list:
        """zeta, u_f: the first entries of S."""
        return self._head.tolist() if self._np else self._s[:2]

    def kernel(self) -> StepKernel | None:
        return StepKernel(bouc_wen_stage, self._s, self._g, self._rehome, len(self.signals)) if self._np else None

    def _rehome(self, S, G) -> None:
        S[:] = self._s
        G[:] = self._g
        self._s, self._g = S, G
        self._head = S[:len(self.signals)]

    def describe(self) -> str:
        p = self.params
        return (f"BoucWen(mu1={p.mu1:g}, mu2={p.mu2:g}, beta={p.beta:g}, n={p.n:g}, chi={p.chi:g})"
                f"({self.inner.describe()})")
