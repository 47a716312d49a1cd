"""HIFTC: the paper's adaptive NN fault-tolerant control with a hysteresis inverse.

Per tick (measured dt, time t, state x):

  1. adaptive laws (22)-(25), forward Euler over the elapsed dt with the rates
     computed at the previous tick (sample-and-hold of their inputs), then
     projection: mu_hat clipped to its box (26), p_hat to its norm ball,
     optional floors on rho_hat / h_hat;
  2. u_a = alpha theta_dot + beta2 theta_e;  z1 by (21) with
     r(t) = r0 + r1 exp(-r_decay t);
     u_fd = -rho_hat z1 u_a                              (20), stabilising sign
     (the text's beta1 = -z1 u_a, u_fd = -rho_hat beta1 is positive feedback;
     the proof (48) uses -rho_hat z1 u_a; `sign="literal"` keeps the text);
  3. the inverse: zeta_d advanced over the change in u_fd in the input domain
     (10)-(11) (equivalently u_fd_dot by backward difference, integrated
     exactly; rate-independent like Bouc–Wen), or the exact form
     d zeta_d / d u_fd = f / (mu1_hat + mu2_hat f); then
     v = u_fd / mu1_hat - (mu2_hat / mu1_hat) zeta_d      (9) — the command;
  4. RBF H(W), W = [v, zeta_d] (17), and the rates of (22)-(25) for the next
     tick, with (26) applied to the rates of mu_hat at the box faces and the
     norm projection to the rate of p_hat on its ball.

Overrun recovery and anti-windup (off in the core, switched on by
hiftc_tuned; docs/study.md "Host stalls"): after `configure_loop(rate,
limit)`, a tick whose measured dt exceeds `overrun_factor` periods (the host
stalled and the plant ran open-loop on the held torque) integrates the
adaptive laws over one period only — their rates are from before the stall,
and the interval was not observed; the tuned variant's filters get that one
period too, so they do not integrate a held value over the gap, and it
re-plans its reference from the measured state — and freezes (22)-(25) for
`overrun_freeze_s`: the transient that follows an outage is the loop's own,
not information about the plant, and ρ̂ would grow with its z1 u_a² (at
500 Hz, ρ̂ ≈ 2 is past the tuned set's sampled-loop stability margin of 1.5×
loop gain). With
`freeze_saturated`, (22)-(25) are not integrated over an interval that
followed a tick whose torque the loop had to clip (`fb.saturated`, the
loop's feedback of the last write: safety saturation/slew or the plant's own
limit): the plant never got the torque the rates were computed from, so the
laws must not learn from it (ρ̂ grows with z1 u_a², largest exactly then),
and u_fd is clipped at limit·μ̂1/μ1_min (the most torque the actuator could
give, were the true μ1 at the bottom of the box).

The arithmetic lives in `rtctl.control.hiftc_kernel.hiftc_step`, one
function on two flat float64 buffers (state S, parameters G), compiled with
numba when it is installed and run as Python otherwise (`rtctl.core.jit`). This
class builds G from the gains, owns S, and names what is in it: `c.rho`,
`c.mu1`, `c.H`, `c.p1`, ... read (and, for tests, write) S. The tuned
variant (hiftc_tuned) switches on the kernel's extension terms through G.
"""

from __future__ import annotations

import math

from ..core import jit
from ..core.jit import Slot as _Slot
from ..core.state import State
from . import hiftc_kernel as K
from ..core.interfaces import NO_FEEDBACK, Feedback, StepKernel
from ..core.signals import Signal
from .base import Controller
from .gains import HIFTCGains


class HIFTC(Controller):
    name = "hiftc"

    # the state the law carries (S) and the switches of the loop (G), by name
    u_a = _Slot("_s", K.U_A)                # (20) alpha theta_dot + beta2 theta_e
    u_fd = _Slot("_s", K.U_FD)              # (20) the desired actuator output
    zeta_d = _Slot("_s", K.ZETA_D)          # (10)-(11) the inverse's hysteresis state
    rho = _Slot("_s", K.RHO)                # (22)
    h = _Slot("_s", K.H_HAT)                # (23)
    mu1 = _Slot("_s", K.MU1)                # (24), in the box of (26)
    mu2 = _Slot("_s", K.MU2)
    p_norm = _Slot("_s", K.P_NORM)          # |p_hat| (25), on or inside its ball
    z1 = _Slot("_s", K.Z1)                  # (21)
    v = _Slot("_s", K.V)                    # (9) the command
    u_fd_prev = _Slot("_s", K.U_FD_PREV)
    rho_rate = _Slot("_s", K.RHO_RATE)      # rates for the next interval
    h_rate = _Slot("_s", K.H_RATE)
    mu1_rate = _Slot("_s", K.MU1_RATE)
    mu2_rate = _Slot("_s", K.MU2_RATE)
    _thaw_t = _Slot("_s", K.THAW_T)         # adaptation frozen until then (overrun recovery)
    overruns = _Slot("_s", K.OVERRUNS, int)          # ticks handled as an overrun
    frozen_ticks = _Slot("_s", K.FROZEN_TICKS, int)  # ticks with (22)-(25) frozen
    overrun_factor = _Slot("_g", K.OVERRUN_FACTOR)   # > 0: overrun recovery on (needs a period)
    freeze_saturated = _Slot("_g", K.FREEZE_SATURATED, bool)   # anti-windup at the torque limit
    overrun_freeze_s = _Slot("_g", K.OVERRUN_FREEZE_S)         # (22)-(25) frozen after an overrun

    # what the record keeps: the first entries of S (signal_values)
    signals = (
        Signal("u_a", "HIFTC error signal alpha*theta_dot + beta2*theta_e (not a torque)",
               "u_a = α θ̇ + β2 θ_e, the error signal (20) multiplies", plot="/law/u_a", label="u_a = α θ̇ + β2 θ_e"),
        Signal("u_fd", "N m", "desired torque u_fd (20)", plot="/control", label="u_fd (desired)"),
        Signal("zeta_d", "N m", "the hysteresis inverse's ζ_d (10)-(11)", plot="/hysteresis",
               label="ζ_d (inverse model)"),
        Signal("rho_hat", "1", "adaptive estimate ρ̂ (22)", plot="/adapt", label="ρ̂"),
        Signal("h_hat", "adaptive estimate (23)", "adaptive estimate ĥ (23)", plot="/adapt", label="ĥ"),
        Signal("mu1_hat", "adaptive estimate", "adaptive estimate μ̂1 (24)", plot="/adapt", label="μ̂1"),
        Signal("mu2_hat", "adaptive estimate", "adaptive estimate μ̂2 (24)", plot="/adapt", label="μ̂2"),
        Signal("p_norm", "adaptive estimate", "‖p̂‖ of the RBF weights (25)", plot="/adapt", label="‖p̂‖"),
    )

    def __init__(self, gains: HIFTCGains | None = None, name: str | None = None):
        self.gains = g = gains or HIFTCGains()
        if name:
            self.name = name
        n = self._n = len(g.rbf_centres)
        G = [0.0] * K.param_size(n)
        G[K.N_RBF] = float(n)
        G[K.ALPHA], G[K.BETA2], G[K.K], G[K.T_NOM], G[K.K_THETA] = g.alpha, g.beta2, g.k, g.T_nom, g.k_theta
        G[K.C4D] = 1.0 / (4.0 * g.delta)
        G[K.K_I] = g.k1 + g.I_nom * g.beta2                      # (21) (k1 + I beta2)
        G[K.R0], G[K.R1], G[K.R_DECAY] = g.r0, g.r1, g.r_decay
        G[K.SGN] = -1.0 if g.sign == "stabilising" else 1.0     # u_fd = sgn * rho z1 u_a
        G[K.G_RHO], G[K.K_RHO], G[K.G_H], G[K.K_H] = g.gamma_rho, g.kappa_rho, g.gamma_h, g.kappa_h
        G[K.RHO_TARGET] = g.rho0 if g.leak_target == "initial" else 0.0
        G[K.H_TARGET] = g.h0 if g.leak_target == "initial" else 0.0
        G[K.ABS_DRIVE] = 1.0 if g.h_drive == "abs_u_a" else 0.0
        G[K.G_MU1], G[K.G_MU2] = g.gamma_mu
        G[K.K_MU] = g.kappa_mu
        G[K.MU_TARGET1], G[K.MU_TARGET2] = g.mu0
        G[K.G_P], G[K.P_MAX] = g.gamma_p, g.p_max
        G[K.MU_LO1], G[K.MU_LO2] = g.mu_min
        G[K.MU_HI1], G[K.MU_HI2] = g.mu_max
        G[K.SIGMA1], G[K.SIGMA2], G[K.EPS] = g.sigma1, g.sigma2, g.eps
        G[K.EXACT] = 1.0 if g.inverse == "exact" else 0.0
        G[K.RHO_MIN] = -math.inf if g.rho_min is None else g.rho_min
        G[K.H_MIN] = -math.inf if g.h_min is None else g.h_min
        G[K.U_LIM] = math.inf                                      # configure_loop
        o = K.G_ARRAYS
        for i, (cv, cz) in enumerate(g.rbf_centres):
            G[o + i], G[o + n + i] = cv, cz
        for i, b in enumerate(g.widths):
            G[o + 2 * n + i] = 1.0 / (b * b)
        self._params(G)
        self._g = jit.buffer(G)
        self._s = jit.buffer([0.0] * K.state_size(n))
        self._np = not isinstance(self._s, list)
        self._n_rec = len(self.signals)
        self._head = self._s[:self._n_rec] if self._np else None   # a view: the declared signals
        self.reset()

    def _params(self, G: list) -> None:
        """Extensions' entries of G (none in the paper's law)."""

    def configure_loop(self, rate_hz: float, torque_limit_nm: float) -> None:
        self._g[K.PERIOD] = 1.0 / rate_hz if rate_hz > 0.0 else 0.0
        self._g[K.U_LIM] = torque_limit_nm if torque_limit_nm > 0.0 else math.inf

    # -- state ------------------------------------------------------------
    def reset(self) -> None:
        g = self.gains
        S = self._s
        S[:] = [0.0] * len(S)    # in place: the kernel and views keep the same buffer
        S[K.RHO] = g.rho0
        S[K.H_HAT] = g.h0
        S[K.MU1], S[K.MU2] = g.mu0
        S[K.THAW_T] = -math.inf  # adaptation frozen until then (overrun recovery)
        # p_hat(0) = 0 (N x 2: column j multiplies mu_j), zeta_d(0) = 0, rates 0

    def _array(self, k: int) -> list:
        o = K.S_ARRAYS + k * self._n
        return [float(v) for v in self._s[o:o + self._n]]

    def _set_array(self, k: int, values) -> None:
        o = K.S_ARRAYS + k * self._n
        self._s[o:o + self._n] = [float(v) for v in values]

    H = property(lambda self: self._array(0), doc="H(W) of the last tick (17)")
    p1 = property(lambda self: self._array(1), lambda self, v: self._set_array(1, v),
                  doc="p_hat's column multiplying mu1")
    p2 = property(lambda self: self._array(2), lambda self, v: self._set_array(2, v),
                  doc="p_hat's column multiplying mu2")

    # -- the law ----------------------------------------------------------
    def r_of_t(self, t: float) -> float:
        return K.r_of_t(self._g, float(t))

    def z1_of(self, u_a: float, th_dot: float, th_e: float, z_tip: float, t: float) -> float:
        """(21)."""
        return K.z1_of(self._g, self.h, float(u_a), float(th_dot), float(th_e), float(z_tip), float(t))

    def rbf(self, v: float, zd: float, out: list) -> None:
        """(17): H_i = exp(-|W - c_i|^2 / b_i^2), W = [v, zeta_d]."""
        tmp = jit.buffer([0.0] * self._n)
        K.rbf(self._g, float(v), float(zd), tmp, 0)
        out[:self._n] = [float(h) for h in tmp]

    def kernel(self) -> StepKernel | None:
        """`hiftc_step` on S and G (compiled kernels only: the Python path has lists)."""
        return StepKernel(K.hiftc_step, self._s, self._g, self._rehome, self._n_rec) if self._np else None

    def _rehome(self, S, G) -> None:
        S[:] = self._s
        G[:] = self._g
        self._s, self._g = S, G
        self._head = S[:self._n_rec]

    def step(self, x: State, t: float, dt: float, fb: Feedback = NO_FEEDBACK) -> float:
        return K.hiftc_step(self._s, self._g, x.theta, x.theta_dot, x.z_tip, x.zpp0, x.theta_d, t, dt,
                            fb.saturated)

    # p_hat's rate (25) with the norm projection, expanded: c_j H_i - k p_ji
    @property
    def p1_rate(self) -> list:
        S = self._s
        return [S[K.PC1] * hi - S[K.PK] * pi for hi, pi in zip(self.H, self.p1)]

    @property
    def p2_rate(self) -> list:
        S = self._s
        return [S[K.PC2] * hi - S[K.PK] * pi for hi, pi in zip(self.H, self.p2)]

    def signal_values(self) -> list:
        """The declared signals: the first entries of S, in order."""
        return self._head.tolist() if self._np else self._s[:self._n_rec]


assert (K.U_A, K.U_FD, K.ZETA_D, K.RHO, K.H_HAT, K.MU1, K.MU2, K.P_NORM, K.TH_R) == tuple(range(9))
