"""The gauge-scale cross-check: does the strain gauge read the root curvature the hub's
motion implies?

A link clamped to the hub is driven by the hub angle alone: the hub-locked modes η of
the Craig–Bampton model (rtctl.rig.modal) obey, from the η rows of M p̈ + C ṗ + K p = e_θ τ
(no torque acts on them),

    M_ηη η̈ + C_ηη η̇ + K_ηη η = −M_ηθ θ̈ − C_ηθ θ̇ − K_ηθ θ,

whatever the motor, the friction, the hysteresis or an actuator fault did to get θ. So the
encoder predicts the root curvature z''(0) = c·η that the gauge must read, through the link
alone (EI, ρ, L and the link's damping; the hub's inertia and friction do not enter). With
ξ = η + Γθ, Γ = M_ηη⁻¹ M_ηθ, no θ̈ is needed:

    ξ̈ = −M_ηη⁻¹ (C_ηη ξ̇ + K_ηη ξ) + M_ηη⁻¹ (K_ηη Γ − K_ηθ) θ + M_ηη⁻¹ (C_ηη Γ − C_ηθ) θ̇,

discretised exactly for a θ linear between samples (first-order hold; a zero-order hold lags θ
by half a period, and Γθ·ω dt/2 is not small against the curvature ξ − Γθ: 27 % of a slow move's
on rotflex at 1 kHz). The θ̇ term, zero for the link's mass-proportional damping, takes the same
line's slope.

The run starts with the link possibly deflected (a held tip) and the hub at rest. By
linearity the gauge's reading is s·(free + forced), with s the gauge's true scale over its
calibration: the free response of the initial static deflection, and the forced one of the
hub's motion from zero. The free part is started from the gauge's own first reading (the
static tip-load shape scaled to it), so it carries the same s, and

    r = κ_gauge − κ_free(κ_gauge(0)) = s · κ_forced.

The check regresses r on κ_forced from the start (both through the same low-pass, below
the modes the reduced model gets wrong) and judges s = Σ r f / Σ f² on the ticks from
`gauge_scale_from_s` to `gauge_scale_until_s` once the forced response has some energy
(Σ f² dt ≥ MIN_EXCITATION): outside [gauge_scale_min, gauge_scale_max] it trips
estimator_diverged. After `gauge_scale_until_s` it stops: the reduced model's resonances
drift off the true link's over seconds (their phase error grows with time), so this is the
start-up calibration check; a gauge that dies later is the bias bound's (bias_limit_nm).

Measured on the serial preset's twin (docs/loop.md "Gauge scale", `python -m
rtctl.bench.gauge_scale`): over the robust set and the envelope-10, envelope-20 and
envelope-effects draws (EI, I, c ±20 %, a tip payload to 6 g, the gauge to 40 mm from the root,
its low-pass, friction, faults; 1608 runs) a good gauge is judged 0.63-1.65. A gauge read × 0.3 is
judged 0.27-0.34 from rest; released from a large deflection on a soft or loaded link it can
read up to 0.96 (the free ring-down's frequency error), the check's known miss.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.biquad import butterworth_lowpass
from ..core.jit import kernel
from ..rig.modal import ModalModel

MODES = 2               # the lowest hub-locked modes: what the hub's motion at these rates excites
LOWPASS_HZ = 20.0       # second-order Butterworth on both sides of the regression (above mode 2's
                        # ~20 Hz the truncated model and the gauge's own low-pass disagree)
MIN_EXCITATION = 5e-4   # Σ κ_forced² dt [(1/m)² s] before s is judged (a 2 mm tip's curvature for 0.4 s)

# the parameter block (G, from the offset G0) and the state block (S, from S0)
(P_N, P_NM, P_LO, P_HI, P_FROM, P_UNTIL, P_EMIN, P_CPV, P_OFF, P_RATE, P_B0, P_B1, P_B2, P_A1, P_A2,
 P_MAT) = range(16)
(X_INIT, X_TH0, X_PREV, X_RF, X_FF, X_S, X_R1, X_R2, X_F1, X_F2, X_MIN, X_MAX, X_VEC) = range(13)


def parameters(model: ModalModel, rate_hz: float, calibration, lo: float, hi: float,
               from_s: float, until_s: float) -> list[float]:
    """The check's parameter block for the estimator's reduced model `model` at `rate_hz`
    (the gauge's `calibration`: curvature_per_volt, offset_v; `hi` inf: no upper bound)."""
    nm = min(MODES, model.r - 1)
    e = slice(1, nm + 1)
    M, C, K = model.M, model.C, model.K
    Mi = np.linalg.inv(M[e, e])
    gamma = Mi @ M[e, 0]
    n = 2 * nm
    A = np.zeros((n, n))
    A[:nm, nm:] = np.eye(nm)
    A[nm:, :nm] = -Mi @ K[e, e]
    A[nm:, nm:] = -Mi @ C[e, e]
    dt = 1.0 / rate_hz
    # x⁺ = Φ x + P0 θ_k + P1 (θ_k+1 − θ_k) + Q0 θ̇ for θ linear over the period and θ̇ =
    # (θ_k+1 − θ_k)/dt held, in one Van Loan exponential: the inputs (θ, its ramp, θ̇) are
    # states with θ' = ramp/dt, ramp' = θ̇' = 0
    aug = np.zeros((n + 3, n + 3))
    aug[:n, :n] = A
    aug[nm:n, n] = Mi @ (K[e, e] @ gamma - K[e, 0])           # θ
    aug[nm:n, n + 2] = Mi @ (C[e, e] @ gamma - C[e, 0])       # θ̇
    aug[n, n + 1] = 1.0 / dt
    import scipy.linalg
    F = scipy.linalg.expm(aug * dt)
    Ad, Bd = F[:n, :n], F[:n, n:]
    b, a = butterworth_lowpass(LOWPASS_HZ, rate_hz)
    crow = model.zpp0_row[e]
    static = model.tip_load_shape[e] / float(crow @ model.tip_load_shape[e])   # κ(0) = 1
    head = [float(n), float(nm), lo, hi, math.ceil(from_s * rate_hz),
            math.floor(until_s * rate_hz), MIN_EXCITATION * rate_hz, calibration.curvature_per_volt,
            calibration.offset_v, rate_hz, b[0], b[1], b[2], a[1], a[2]]
    return head + [float(v) for v in (*Ad.ravel(), *Bd.ravel(), *gamma, *crow, *static)]


def state_size(model: ModalModel) -> int:
    return X_VEC + 3 * 2 * min(MODES, model.r - 1)


@kernel
def gauge_scale_step(S, G, s0, g0, theta, strain_v, dt, tick):
    """One raw sample (the encoder's θ, the gauge's volts, `dt` after the last one by the
    samples' own clock) into the check at S[s0:], G[g0:]. Returns the judged scale s when it is
    outside the bounds, else 0 (NaN in S[s0 + X_S]: not judged yet)."""
    if tick > G[g0 + P_UNTIL] or not (math.isfinite(theta) and math.isfinite(strain_v)):
        return 0.0
    n = int(G[g0 + P_N])
    nm = int(G[g0 + P_NM])
    ad = g0 + P_MAT
    bd = ad + n * n
    ga = bd + 3 * n
    cr = ga + nm
    st = cr + nm
    xf = s0 + X_VEC                # forced: from zero, driven by θ − θ0
    xo = xf + n                    # free: from the gauge's first reading, undriven
    xt = xo + n                    # scratch
    kap = (strain_v - G[g0 + P_OFF]) * G[g0 + P_CPV]
    if S[s0 + X_INIT] == 0.0:
        S[s0 + X_INIT] = 1.0
        S[s0 + X_TH0] = theta
        S[s0 + X_PREV] = theta
        S[s0 + X_S] = math.nan
        S[s0 + X_MIN] = math.inf
        S[s0 + X_MAX] = -math.inf
        for i in range(n):
            S[xf + i] = 0.0
            S[xo + i] = kap * G[st + i] if i < nm else 0.0
    else:                          # x ← Φ x (+ the last period's θ line for the forced one)
        # as many periods as the samples' clock says passed (a sample the host missed, a device
        # that skipped one), θ's line split over them
        steps = int(dt * G[g0 + P_RATE] + 0.5) if dt > 0.0 else 1
        steps = 1 if steps < 1 else steps
        dth = (theta - S[s0 + X_PREV]) / steps
        thd = dth * G[g0 + P_RATE]
        for p in range(steps):
            th1 = S[s0 + X_PREV] - S[s0 + X_TH0] + p * dth
            for j in (xf, xo):
                for i in range(n):
                    v = 0.0
                    for q in range(n):
                        v += G[ad + i * n + q] * S[j + q]
                    if j == xf:
                        v += G[bd + 3 * i] * th1 + G[bd + 3 * i + 1] * dth + G[bd + 3 * i + 2] * thd
                    S[xt + i] = v
                for i in range(n):
                    S[j + i] = S[xt + i]
    S[s0 + X_PREV] = theta
    th = theta - S[s0 + X_TH0]
    kf = 0.0                       # this tick's outputs: κ_forced, κ_free
    ko = 0.0
    for i in range(nm):
        kf += G[cr + i] * (S[xf + i] - G[ga + i] * th)
        ko += G[cr + i] * S[xo + i]
    # the same low-pass on both sides (transposed direct form II)
    b0, b1, b2, a1, a2 = G[g0 + P_B0], G[g0 + P_B1], G[g0 + P_B2], G[g0 + P_A1], G[g0 + P_A2]
    x = kap - ko
    r = b0 * x + S[s0 + X_R1]
    S[s0 + X_R1] = b1 * x - a1 * r + S[s0 + X_R2]
    S[s0 + X_R2] = b2 * x - a2 * r
    f = b0 * kf + S[s0 + X_F1]
    S[s0 + X_F1] = b1 * kf - a1 * f + S[s0 + X_F2]
    S[s0 + X_F2] = b2 * kf - a2 * f
    rf = S[s0 + X_RF] + r * f
    ff = S[s0 + X_FF] + f * f
    S[s0 + X_RF] = rf
    S[s0 + X_FF] = ff
    if tick >= G[g0 + P_FROM] and ff >= G[g0 + P_EMIN]:
        s = rf / ff
        S[s0 + X_S] = s
        if s < S[s0 + X_MIN]:
            S[s0 + X_MIN] = s
        if s > S[s0 + X_MAX]:
            S[s0 + X_MAX] = s
        if s < G[g0 + P_LO] or s > G[g0 + P_HI]:
            return s if s != 0.0 else 1e-300
    return 0.0
