"""Offline check of a HIFTC gain set against the paper's stability conditions.

Lemma 4 / (45):  lambda1 = max{ beta2 (1+L) / (pi1 alpha),
                                beta2 rho L^2 pi1 / (k_theta alpha),
                                beta2 rho L^2 pi1 / (T alpha) } < 1
(58) varpi1 = c alpha - rho beta2 - c beta2 (1+L)/2                       > 0
(59) varpi2 = T beta2 - beta2 c L^2/2 - T L / (2 pi3)                      > 0
(60) varpi3 = varpi0 - k1 beta2 / (2 delta pi2 alpha^2) - T pi3 / 2        > 0,
              varpi0 = k + k1 / (4 delta alpha^2)
(61) varpi4 = k_theta beta2/alpha^2 + k1 beta2^2/(4 delta alpha^2)
              - beta2 c L^2/2 - k1 beta2 pi2 / (2 delta alpha^2)           > 0
(62) iota = h~^2/2 + ||p*||^2/2 + sigma rho^2/2 + ||mu||^2/2 + delta0 < inf,
              delta0 = delta/4 (I beta2 + T + k_theta + 1) + r_bar
(63) lambda <= min(2 varpi1/(rho alpha), 2 varpi2/(T alpha), 2 varpi3/(T alpha),
                   2 varpi4/(k_theta alpha), lambda_min(Gamma_mu), gamma_p,
                   gamma_rho, gamma_h) / lambda3,   lambda3 = 1 + lambda1

All as printed. pi1, pi2, pi3 > 0 are free: pi1 enters only lambda1 (its
optimum is closed-form), pi2 and pi3 are searched (log grid, then
Nelder–Mead in log space) to maximise the smallest relative margin of
(59)–(61). r_bar: Lemma 3 holds pointwise with r_bar = sup r(t) = r0 + r1;
the integrable-r version (needed for asymptotic convergence) fails whenever
r0 > 0, which the report notes. iota's h~ and p* are unknown: iota is
reported as a lower estimate with ||p*|| <= p_max (p* inside the projection
ball) and h~ left out; (62) passes when that estimate is finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..core.schema import meta
from .gains import PAPER_LINK, HIFTCGains


@dataclass(frozen=True)
class PlantParams:
    """The plant parameters the conditions need; defaults are the paper's (Sec. IV, rtctl/rig/rigs/paper.toml)."""

    EI: float = field(default=PAPER_LINK.EI, metadata=meta(0.0, lo_open=True))
    rho: float = field(default=PAPER_LINK.rho, metadata=meta(0.0, lo_open=True))
    T: float = field(default=PAPER_LINK.T, metadata=meta(0.0))
    c: float = field(default=PAPER_LINK.c, metadata=meta(0.0))
    L: float = field(default=PAPER_LINK.L, metadata=meta(0.0, lo_open=True))
    I: float = field(default=PAPER_LINK.I, metadata=meta(0.0, lo_open=True))


@dataclass
class Condition:
    label: str        # "Lemma 4", "(58)", ...
    name: str         # "lambda1", "varpi1", ...
    value: float
    passed: bool
    requirement: str  # "< 1", "> 0", "finite"


@dataclass
class GainReport:
    pi: tuple[float, float, float]
    conditions: list[Condition]
    lam: float                 # (63), informational
    notes: list[str]

    @property
    def all_pass(self) -> bool:
        return all(c.passed for c in self.conditions)


def _div(a: float, b: float) -> float:
    return a / b if b != 0.0 else (math.inf if a > 0 else (-math.inf if a < 0 else math.nan))


def lambda1(g: HIFTCGains, p: PlantParams, pi1: float) -> float:
    """(45)."""
    a = g.alpha
    return max(_div(g.beta2 * (1.0 + p.L), pi1 * a),
               _div(g.beta2 * p.rho * p.L ** 2 * pi1, g.k_theta * a),
               _div(g.beta2 * p.rho * p.L ** 2 * pi1, p.T * a))


def best_pi1(g: HIFTCGains, p: PlantParams) -> float:
    """argmin lambda1: A/pi1 = B pi1 with A, B the decreasing / increasing parts."""
    A = g.beta2 * (1.0 + p.L) / g.alpha
    B = max(_div(g.beta2 * p.rho * p.L ** 2, g.k_theta * g.alpha),
            _div(g.beta2 * p.rho * p.L ** 2, p.T * g.alpha))
    if not math.isfinite(B) or B <= 0.0:
        return 1.0
    return math.sqrt(A / B)


def varpi(g: HIFTCGains, p: PlantParams, pi2: float, pi3: float) -> tuple[float, float, float, float]:
    """(58)-(61)."""
    a, b2, c, L, T, d, k1 = g.alpha, g.beta2, p.c, p.L, p.T, g.delta, g.k1
    w1 = c * a - p.rho * b2 - c * b2 * (1.0 + L) / 2.0                                   # (58)
    w2 = T * b2 - b2 * c * L * L / 2.0 - T * L / (2.0 * pi3)                             # (59)
    w0 = g.k + k1 / (4.0 * d * a * a)
    w3 = w0 - k1 * b2 / (2.0 * d * pi2 * a * a) - T * pi3 / 2.0                          # (60)
    w4 = (g.k_theta * b2 / (a * a) + k1 * b2 * b2 / (4.0 * d * a * a)
          - b2 * c * L * L / 2.0 - k1 * b2 * pi2 / (2.0 * d * a * a))                    # (61)
    return w1, w2, w3, w4


def _margin(g: HIFTCGains, p: PlantParams, lp2: float, lp3: float) -> float:
    """Smallest relative margin of (59)-(61): each varpi over its positive part."""
    _, w2, w3, w4 = varpi(g, p, math.exp(lp2), math.exp(lp3))
    a = g.alpha
    pos2 = p.T * g.beta2
    pos3 = g.k + g.k1 / (4.0 * g.delta * a * a)
    pos4 = g.k_theta * g.beta2 / (a * a) + g.k1 * g.beta2 ** 2 / (4.0 * g.delta * a * a)
    return min(_div(w2, pos2), _div(w3, pos3), _div(w4, pos4))


def search_pi23(g: HIFTCGains, p: PlantParams) -> tuple[float, float]:
    grid = [math.log(10.0) * (-6.0 + 12.0 * i / 96) for i in range(97)]   # 1e-6 .. 1e6
    best = max(((_margin(g, p, a, b), a, b) for a in grid for b in grid), key=lambda r: r[0])
    _, a0, b0 = best
    if not math.isfinite(best[0]):   # e.g. T = 0: no finite margin to refine
        return math.exp(a0), math.exp(b0)
    try:
        from scipy.optimize import minimize
        res = minimize(lambda x: -_margin(g, p, x[0], x[1]), [a0, b0], method="Nelder-Mead",
                       options={"xatol": 1e-6, "fatol": 1e-12, "maxiter": 2000})
        if -res.fun >= best[0]:
            a0, b0 = res.x
    except ImportError:  # scipy is a dependency; the grid alone is still a valid answer
        pass
    return math.exp(a0), math.exp(b0)


def iota_estimate(g: HIFTCGains, p: PlantParams, mu_true: tuple[float, float] = (0.3, 0.3),
                  sigma_min: float = 0.5) -> float:
    """(62) without the unknown h~^2/2 term; ||p*|| <= p_max, sigma <= 1, rho = 1/sigma_min."""
    r_bar = g.r0 + g.r1
    delta0 = g.delta / 4.0 * (p.I * g.beta2 + p.T + g.k_theta + 1.0) + r_bar
    varrho = 1.0 / sigma_min
    return 0.5 * g.p_max ** 2 + 0.5 * varrho ** 2 + 0.5 * (mu_true[0] ** 2 + mu_true[1] ** 2) + delta0


def check_gains(g: HIFTCGains, p: PlantParams | None = None, *, mu_true: tuple[float, float] = (0.3, 0.3),
                sigma_min: float = 0.5, pi: tuple[float, float, float] | None = None) -> GainReport:
    p = p or PlantParams()
    if pi is None:
        pi1 = best_pi1(g, p)
        pi2, pi3 = search_pi23(g, p)
    else:
        pi1, pi2, pi3 = pi
    l1 = lambda1(g, p, pi1)
    w1, w2, w3, w4 = varpi(g, p, pi2, pi3)
    iota = iota_estimate(g, p, mu_true, sigma_min)
    conds = [
        Condition("Lemma 4", "lambda1", l1, 0.0 < l1 < 1.0, "< 1"),
        Condition("(58)", "varpi1", w1, w1 > 0.0, "> 0"),
        Condition("(59)", "varpi2", w2, w2 > 0.0, "> 0"),
        Condition("(60)", "varpi3", w3, w3 > 0.0, "> 0"),
        Condition("(61)", "varpi4", w4, w4 > 0.0, "> 0"),
        Condition("(62)", "iota", iota, math.isfinite(iota), "finite"),
    ]
    lam3 = 1.0 + l1
    a = g.alpha
    lam = min(_div(2 * w1, p.rho * a), _div(2 * w2, p.T * a), _div(2 * w3, p.T * a),
              _div(2 * w4, g.k_theta * a), min(g.gamma_mu), g.gamma_p, g.gamma_rho, g.gamma_h) / lam3
    notes = [f"iota shown without the unknown h~^2/2 term, with ||p*|| <= p_max = {g.p_max:g}, "
             f"true mu = ({mu_true[0]:g}, {mu_true[1]:g}), sigma_min = {sigma_min:g}"]
    if p.c > 0.0:
        tmin = (p.rho + p.c * (1.0 + p.L) / 2.0) / p.c
        notes.append(f"(58) caps beta2/alpha < c / (rho + c (1+L)/2) = {1.0 / tmin:.4g}; the law acts as a PD "
                     f"with kp/kd = beta2/alpha, so its slow hub pole is ~ -beta2/alpha: any set meeting (58) "
                     f"has a hub time constant > {tmin:.3g} s (alpha/beta2 = {a / g.beta2:.3g} s here)")
    if g.r0 > 0.0:
        notes.append(f"r(t) -> r0 = {g.r0:g} > 0 is not integrable: Lemma 3 holds only with r_bar = sup r "
                     f"= {g.r0 + g.r1:g}, so the result is ultimate boundedness (32), not convergence")
    if p.T == 0.0:
        notes.append("T = 0: the paper's V1 bounds z through T*int z'^2, so (45) and (59) cannot hold "
                     "on a tension-free link")
    if abs(a - 1.0) > 1e-12:
        notes.append("alpha != 1: (45)'s k_theta term is printed with /alpha although V2 has k_theta/2 "
                     "without it; checked as printed")
    return GainReport((pi1, pi2, pi3), conds, lam, notes)


def effective_gains(g: HIFTCGains, theta_d: float = math.pi / 12, rho_hat: float | None = None,
                    h_hat: float | None = None) -> dict:
    """The HIFTC law as a PD: tau ~ -(rho z1 alpha) theta_dot - (rho z1 beta2) theta_e.

    z1 (21) evaluated at the start of a step to theta_d (theta_e = -theta_d,
    theta_dot = 0, z = 0, t = 0) and at the goal (theta_e = theta_dot = 0,
    t -> inf), with rho_hat, h_hat given (default rho0, h0)."""
    rho = g.rho0 if rho_hat is None else rho_hat
    h = g.h0 if h_hat is None else h_hat
    out = {}
    for label, th_e, r in (("start", -theta_d, g.r0 + g.r1), ("goal", 0.0, g.r0)):
        u_a = g.beta2 * th_e
        z1 = g.k + (g.k_theta * th_e ** 2 + h * h / math.sqrt(u_a * u_a * h * h + r * r)) / (4 * g.delta)
        out[label] = {"z1": z1, "kp": rho * z1 * g.beta2, "kd": rho * z1 * g.alpha}
    return out


def format_report(rep: GainReport, title: str) -> list[str]:
    lines = [title, "free constants: pi1 = %.6g, pi2 = %.6g, pi3 = %.6g" % rep.pi]
    for c in rep.conditions:
        lines.append(f"{c.label:<8} {c.name:<8} = {c.value:< 14.6g} {c.requirement:<7} "
                     f"{'PASS' if c.passed else 'FAIL'}")
    lines.append(f"(63)     lambda   = {rep.lam:< 14.6g} (decay rate bound, info)")
    lines.extend(f"note: {n}" for n in rep.notes)
    lines.append("all conditions hold" if rep.all_pass else "some conditions FAIL")
    return lines
