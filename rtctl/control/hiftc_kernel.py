"""The HIFTC step as one kernel on two flat buffers: state S and parameters G.

`rtctl.control.hiftc.HIFTC` (the paper's law) and
`rtctl.control.hiftc_tuned.TunedHIFTC` (its extensions, switched on by
G[TUNED]) both call `hiftc_step`; the module docstrings of those two files
say what each step does and why. This file is the arithmetic, written once
for both the compiled and the Python path (`rtctl.core.jit`): plain floats,
index constants, no objects.

Per tick (measured dt, time t):

  0. overrun: dt > overrun_factor periods → laws over one period only,
     (22)-(25) frozen for overrun_freeze_s, [tuned] reference bridged from
     the measured state, strain channel softened for hold_s;
  1. errors: θ_e = θ − θ_d, θ̇  [tuned: against the smooth reference θ_r,
     planned at the first tick (longer from a deflected link, if asked),
     plus λ_i ∫e];
  2. (22)-(25) forward Euler over dt with last tick's rates, then the box
     (26), the floors on ρ̂ and ĥ (p̂'s step and its ball are in `_rates`);
     (24) optionally with a leak toward μ̂(0) (kappa_mu > 0; 0 = the paper);
  3. u_a, z1 (21), u_fd = sgn ρ̂ z1 u_a (20)  [tuned: + J θ̈_r + EI G/(s+a) z''
     + EI k_m BP(z''), the band-pass mode damper, off unless k_m ≠ 0];
  4. the inverse (9)-(11) over the change in u_fd → v;
  5. H(W) (17) and the rates of (22)-(25) for the next interval.
"""

from __future__ import annotations

import math

from ..actuation.hysteresis import advance_input_domain
from ..core.jit import kernel
from .reference import R_SIZE, R_T, deflection_time, reference_at, reference_bridge, reference_retime, reference_start

# -- state S ------------------------------------------------------------------
# The first eight are HIFTC.signals in order, the ninth the tuned controller's
# θ_r (TunedHIFTC.signals): the loop records them as one slice.
(U_A, U_FD, ZETA_D, RHO, H_HAT, MU1, MU2, P_NORM, TH_R,
 Z1, V, U_FD_PREV,
 RHO_RATE, H_RATE, MU1_RATE, MU2_RATE, PC1, PC2, PK,   # rates for the next interval
 SATURATED,            # the last torque was clipped (1.0 / 0.0), from hiftc_step's argument
 OVERRUNS, THAW_T, FROZEN_TICKS,
 # tuned extensions
 STARTED, IE, T_PREV, ACC_R, STRAIN_STATE, S_PREV, TAU_STRAIN, TAU_FF, REPLANS,
 DEGRADED_UNTIL,
 TAU_MODE, MODE_Z1, MODE_Z2) = range(36)   # the mode damper's torque and biquad states
REF = 36                       # the reference block (rtctl.control.reference)
S_ARRAYS = REF + R_SIZE        # then H[n], p1[n], p2[n]

# -- parameters G --------------------------------------------------------------
(N_RBF, ALPHA, BETA2, K, T_NOM, K_THETA, C4D, K_I, R0, R1, R_DECAY, SGN,
 G_RHO, K_RHO, RHO_TARGET, G_H, K_H, H_TARGET, ABS_DRIVE,
 G_MU1, G_MU2, G_P, P_MAX, MU_LO1, MU_LO2, MU_HI1, MU_HI2,
 SIGMA1, SIGMA2, EPS, EXACT, RHO_MIN, H_MIN,
 OVERRUN_FACTOR, FREEZE_SATURATED, OVERRUN_FREEZE_S, PERIOD, U_LIM,
 # tuned extensions
 TUNED, FF, J, SREF, ZR_PER_ACC, G_STRAIN, A_STRAIN, EI, L_I, I_LIM,
 BRIDGE_S, STRAIN_AFTER_OVERRUN, HOLD_S,
 DEFL_RATIO, DEFL_STRETCH_S, L_LINK,
 # (24)'s leak toward mu_hat(0) (0 = the paper's (24))
 K_MU, MU_TARGET1, MU_TARGET2,
 # [tuned] the band-pass mode damper (0 = off): gain, biquad b0 b1 b2 a1 a2 at the loop period
 G_MODE, MODE_B0, MODE_B1, MODE_B2, MODE_A1, MODE_A2) = range(63)
G_ARRAYS = 63                  # then centres c_v[n], c_zeta[n], 1/b²[n]


def state_size(n: int) -> int:
    return S_ARRAYS + 3 * n


def param_size(n: int) -> int:
    return G_ARRAYS + 3 * n


@kernel
def r_of_t(G, t: float) -> float:
    """The boundary layer r(t) = r0 + r1 exp(-r_decay t) of (21)."""
    r1 = G[R1]
    return G[R0] + r1 * math.exp(-G[R_DECAY] * t) if r1 != 0.0 else G[R0]


@kernel
def z1_of(G, h: float, u_a: float, th_dot: float, th_e: float, z_tip: float, t: float) -> float:
    """(21)."""
    hh = h * h
    r = r_of_t(G, t)
    return G[K] + G[C4D] * (G[T_NOM] * z_tip * z_tip + G[K_I] * th_dot * th_dot
                            + G[K_THETA] * th_e * th_e + hh / math.sqrt(u_a * u_a * hh + r * r))


@kernel
def rbf(G, v: float, zd: float, out, o: int) -> None:
    """(17): H_i = exp(-|W - c_i|^2 / b_i^2), W = [v, zeta_d], into out[o:o+n]."""
    n = int(G[N_RBF])
    for i in range(n):
        a = v - G[G_ARRAYS + i]
        b = zd - G[G_ARRAYS + n + i]
        out[o + i] = math.exp(-(a * a + b * b) * G[G_ARRAYS + 2 * n + i])


@kernel
def _freeze_rates(S) -> None:
    """Anti-windup: no adaptation over the next interval (H kept from before)."""
    S[RHO_RATE] = 0.0
    S[H_RATE] = 0.0
    S[MU1_RATE] = 0.0
    S[MU2_RATE] = 0.0
    S[PC1] = 0.0
    S[PC2] = 0.0
    S[PK] = 0.0


@kernel
def _integrate(S, G, dt: float) -> None:
    """Forward Euler of (22)-(24) over dt, then the box (26) / floors (p_hat's
    step is in `_rates`)."""
    rho = S[RHO] + dt * S[RHO_RATE]
    S[RHO] = rho if rho > G[RHO_MIN] else G[RHO_MIN]
    h = S[H_HAT] + dt * S[H_RATE]
    S[H_HAT] = h if h > G[H_MIN] else G[H_MIN]
    m = S[MU1] + dt * S[MU1_RATE]
    lo, hi = G[MU_LO1], G[MU_HI1]
    S[MU1] = lo if m < lo else (hi if m > hi else m)
    m = S[MU2] + dt * S[MU2_RATE]
    lo, hi = G[MU_LO2], G[MU_HI2]
    S[MU2] = lo if m < lo else (hi if m > hi else m)


@kernel
def _rates(S, G, u_a: float, z1: float, v: float, zd: float, dt: float) -> None:
    """(17) and the rates of (22)-(25) for the next interval. p_hat is not
    needed by the law (20)-(21), so its Euler step over `dt` (the last
    interval, with the last rate) is done here, before the new H(W).

    p_hat's rate (25) with the norm projection is c_j H_i - k p_ji (c_j =
    -gamma_p u_a mu_j, k > 0 only on the ball's surface): it is kept as the
    three scalars PC1, PC2, PK and the H of the last tick."""
    n = int(G[N_RBF])
    oh, o1, o2 = S_ARRAYS, S_ARRAYS + n, S_ARRAYS + 2 * n
    ss = 0.0
    if dt > 0.0:
        # p += dt (c_j H_i - k p_ji) with the previous H, c, k (k = 0 off the
        # ball's surface, where this is exactly p + dt c_j H_i)
        c1, c2, k = S[PC1], S[PC2], S[PK]
        for i in range(n):
            hi = S[oh + i]
            a = S[o1 + i] + dt * (c1 * hi - k * S[o1 + i])
            b = S[o2 + i] + dt * (c2 * hi - k * S[o2 + i])
            S[o1 + i] = a
            S[o2 + i] = b
            ss += a * a + b * b
    rbf(G, v, zd, S, oh)
    s1 = 0.0
    s2 = 0.0
    for i in range(n):           # (24)'s sums p_j^T H with the new H (and the stepped p)
        hi = S[oh + i]
        s1 += S[o1 + i] * hi
        s2 += S[o2 + i] * hi
    if dt > 0.0:
        pn = math.sqrt(ss)
        pmax = G[P_MAX]
        if pn > pmax:            # back onto the ball (then the sums again)
            k = pmax / pn
            s1 = 0.0
            s2 = 0.0
            for i in range(n):
                a = S[o1 + i] * k
                b = S[o2 + i] * k
                S[o1 + i] = a
                S[o2 + i] = b
                s1 += a * S[oh + i]
                s2 += b * S[oh + i]
            pn = pmax
        S[P_NORM] = pn
    # (22) rho_dot = gamma_rho z1 u_a^2 - gamma_rho kappa (rho - target)
    S[RHO_RATE] = G[G_RHO] * (z1 * u_a * u_a - G[K_RHO] * (S[RHO] - G[RHO_TARGET]))
    # (23) h_dot = gamma_h u_a - gamma_h kappa (h - target)
    drive = abs(u_a) if G[ABS_DRIVE] != 0.0 else u_a
    S[H_RATE] = G[G_H] * (drive - G[K_H] * (S[H_HAT] - G[H_TARGET]))
    # (24) mu_dot = Proj{Gamma_mu u_a p_hat^T H}
    r1 = G[G_MU1] * u_a * s1
    r2 = G[G_MU2] * u_a * s2
    mu1, mu2 = S[MU1], S[MU2]
    kmu = G[K_MU]
    if kmu != 0.0:
        # with a leak, as (22)-(23) have: Proj{Gamma_mu (u_a p_hat^T H - kappa_mu (mu_hat - mu_hat(0)))}
        r1 = G[G_MU1] * (u_a * s1 - kmu * (mu1 - G[MU_TARGET1]))
        r2 = G[G_MU2] * (u_a * s2 - kmu * (mu2 - G[MU_TARGET2]))
    # (26) on the box with Psi = Gamma_mu (diagonal): at a face with the rate
    # pointing out, the formula removes exactly that component.
    if (mu1 >= G[MU_HI1] and r1 > 0.0) or (mu1 <= G[MU_LO1] and r1 < 0.0):
        r1 = 0.0
    if (mu2 >= G[MU_HI2] and r2 > 0.0) or (mu2 <= G[MU_LO2] and r2 < 0.0):
        r2 = 0.0
    S[MU1_RATE] = r1
    S[MU2_RATE] = r2
    # (25) p_dot = -Proj{Gamma_p u_a H mu_hat^T}
    c = -G[G_P] * u_a
    c1 = c * mu1
    c2 = c * mu2
    S[PC1] = c1
    S[PC2] = c2
    k = 0.0
    pn = S[P_NORM]
    if pn >= G[P_MAX]:
        # on the ball's surface: remove the outward component of the rate
        dot = 0.0
        for i in range(n):
            hi = S[oh + i]
            dot += S[o1 + i] * (c1 * hi) + S[o2 + i] * (c2 * hi)
        if dot > 0.0:
            k = dot / (pn * pn)
    S[PK] = k


@kernel
def _on_overrun(S, G, theta: float, theta_dot: float, t: float) -> None:
    """[tuned] The plant ran open-loop on the held torque: bridge the reference
    from where the hub is, moving as it moves, back onto the plan."""
    if G[BRIDGE_S] > 0.0 and S[STARTED] != 0.0 and math.isfinite(theta) and math.isfinite(theta_dot):
        reference_bridge(S, REF, t, theta, theta_dot, G[BRIDGE_S])
        S[REPLANS] += 1.0
    S[T_PREV] = t - G[PERIOD]            # the integral sees one period, not the gap
    S[DEGRADED_UNTIL] = t + G[HOLD_S]


@kernel
def _tuned_errors(S, G, theta: float, theta_dot: float, theta_d: float, z_tip: float, t: float):
    """[tuned] (θ − θ_r + λ_i ∫(θ − θ_r), θ̇ − θ̇_r); stores θ̈_r for `_tuned_terms`."""
    if S[STARTED] == 0.0:
        reference_start(S, REF, theta, theta_d)
        if G[DEFL_RATIO] > 0.0:         # released from a deflected link: a longer plan
            reference_retime(S, REF, deflection_time(S[REF + R_T], z_tip, G[L_LINK], theta_d - theta,
                                                     G[DEFL_RATIO], G[DEFL_STRETCH_S]))
        S[STARTED] = 1.0
        S[T_PREV] = t
    th_r, thd_r, acc_r = reference_at(S, REF, t)
    S[TH_R] = th_r
    S[ACC_R] = acc_r
    e = theta - th_r
    li = G[L_I]
    if li > 0.0:
        # conditional integration: not after a tick whose torque was clipped
        sat = G[FREEZE_SATURATED] != 0.0 and S[SATURATED] != 0.0
        ie = S[IE] + (0.0 if sat else e * (t - S[T_PREV]))
        lim = G[I_LIM]                  # clamp: a saturated actuator must not wind it up
        S[IE] = lim if ie > lim else (-lim if ie < -lim else ie)
        S[T_PREV] = t
        e += li * S[IE]
    return e, theta_dot - thd_r


@kernel
def _softened(S, G, tau: float, t: float) -> float:
    """A strain channel's torque, softer while host stalls are recent (STRAIN_AFTER_OVERRUN)."""
    if t < S[DEGRADED_UNTIL]:
        tau *= G[STRAIN_AFTER_OVERRUN]
    return tau


@kernel
def _tuned_terms(S, G, zpp0: float, t: float, dt: float) -> bool:
    """[tuned] TAU_FF = J θ̈_r and TAU_STRAIN = EI G/(s+a) (z''(0) − z''_r(0)),
    Tustin at the measured dt; False if the strain input is not finite."""
    acc_r = S[ACC_R]
    S[TAU_FF] = G[FF] * G[J] * acc_r
    s_in = zpp0 - G[SREF] * G[ZR_PER_ACC] * acc_r
    if not math.isfinite(s_in):
        return False
    gs = G[G_STRAIN]
    if gs > 0.0:
        if dt > 0.0:
            c = 0.5 * dt
            a = G[A_STRAIN]
            S[STRAIN_STATE] = ((1.0 - a * c) * S[STRAIN_STATE]
                               + gs * c * (s_in + S[S_PREV])) / (1.0 + a * c)
        S[TAU_STRAIN] = _softened(S, G, G[EI] * S[STRAIN_STATE], t)
    S[S_PREV] = s_in
    gm = G[G_MODE]
    if gm != 0.0:
        # the mode damper: TAU_MODE = EI k_m BP(z''(0) − z''_r(0)), a biquad designed at the loop
        # period (direct form II transposed); zero phase at its centre, so the hub's velocity
        # (≈ τ/kd there) is in phase with the root moment: energy out of the mode
        y = G[MODE_B0] * s_in + S[MODE_Z1]
        S[MODE_Z1] = G[MODE_B1] * s_in - G[MODE_A1] * y + S[MODE_Z2]
        S[MODE_Z2] = G[MODE_B2] * s_in - G[MODE_A2] * y
        S[TAU_MODE] = _softened(S, G, G[EI] * gm * y, t)
    return True


@kernel("float64(float64[::1], float64[::1], float64, float64, float64, float64, float64, float64, "
        "float64, boolean)")
def hiftc_step(S, G, theta: float, theta_dot: float, z_tip: float, zpp0: float,
               theta_d: float, t: float, dt: float, saturated: bool) -> float:
    """One HIFTC tick → v, the command of (9) (NaN on non-finite input).
    `saturated`: the torque of the last tick was clipped (anti-windup)."""
    S[SATURATED] = 1.0 if saturated else 0.0
    tuned = G[TUNED] != 0.0
    dt_laws = dt
    of = G[OVERRUN_FACTOR]
    period = G[PERIOD]
    if of > 0.0 and dt > of * period and of * period > 0.0:
        S[OVERRUNS] += 1.0
        S[THAW_T] = t + G[OVERRUN_FREEZE_S]
        if tuned:
            _on_overrun(S, G, theta, theta_dot, t)
        dt_laws = period     # stale rates, unobserved interval: one period only
    if tuned:
        th_e, th_dot = _tuned_errors(S, G, theta, theta_dot, theta_d, z_tip, t)
    else:
        th_e, th_dot = theta - theta_d, theta_dot
    if not (math.isfinite(th_e) and math.isfinite(th_dot) and math.isfinite(z_tip)):
        return math.nan      # the safety supervisor trips; adaptive state is kept clean
    if dt_laws > 0.0:
        if (S[SATURATED] != 0.0 and G[FREEZE_SATURATED] != 0.0) or t < S[THAW_T]:
            # the torque of the last tick was clipped: the rates computed from
            # it describe a torque the plant never got — do not apply them
            S[FROZEN_TICKS] += 1.0
            _freeze_rates(S)
        _integrate(S, G, dt_laws)

    # (20)-(21)
    u_a = G[ALPHA] * th_dot + G[BETA2] * th_e
    z1 = z1_of(G, S[H_HAT], u_a, th_dot, th_e, z_tip, t)
    u_fd = G[SGN] * S[RHO] * z1 * u_a
    if tuned:
        if not _tuned_terms(S, G, zpp0, t, dt_laws):
            return math.nan
        u_fd = u_fd + S[TAU_FF] + S[TAU_STRAIN]
        if G[G_MODE] != 0.0:
            u_fd = u_fd + S[TAU_MODE]
    if not math.isfinite(u_fd):
        return math.nan
    mu1 = S[MU1]
    if G[FREEZE_SATURATED] != 0.0:
        # never demand more than the actuator can turn into torque even if
        # the true mu sat at the bottom of the projection box: beyond that the
        # inverse only winds zeta_d and v up behind the torque limit
        lim = G[U_LIM] * mu1 / G[MU_LO1]
        if u_fd > lim:
            u_fd = lim
        elif u_fd < -lim:
            u_fd = -lim

    # inverse (9)-(11)
    mu2 = S[MU2]
    du = u_fd - S[U_FD_PREV]
    if G[EXACT] != 0.0:
        zd = advance_input_domain(S[ZETA_D], du, G[SIGMA1], G[SIGMA2], G[EPS], mu1, mu2)
    else:
        zd = advance_input_domain(S[ZETA_D], du, G[SIGMA1], G[SIGMA2], G[EPS], 1.0, 0.0)
    v = (u_fd - mu2 * zd) / mu1
    S[ZETA_D] = zd
    S[U_FD_PREV] = u_fd
    S[U_A] = u_a
    S[Z1] = z1
    S[U_FD] = u_fd
    S[V] = v

    _rates(S, G, u_a, z1, v, zd, dt_laws)
    return v
