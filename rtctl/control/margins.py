"""Stability margins of the linearised loop: gain, phase and delay margin.

The loop at its operating point (θ at θ_d, the link at rest, the adaptive
estimates at their initial values) is linear and sampled at the loop rate:

* the plant: the rig's FD link (rtctl.rig.modal.fd_matrices) driven by its
  actuator, exact ZOH over a period (rtctl.rig.modal.zoh).  With a DC motor the
  plant's write turns the controller's torque w into volts
  V = (w + b_emf θ̇)/g (MotorDrive.volts_for_torque: back-EMF compensated at
  the sampled hub speed), held over the period;
* the estimator: the steady-state Kalman filter of rtctl.estimation.kalman in its
  current-estimate form (s⁻ = A s + B u_prev, s = s⁻ + K (y − C s⁻)) fed with
  the sampled θ, z''(0) (the gauge through its calibration) and θ̇ if fused
  (a period late if the filter models its sensors so), and with the volts written; or, with `estimator=None`, the plant's θ, θ̇,
  z''(0) sampled exactly (an ideal estimator);
* the controller: HIFTC's law linearised at the goal (rtctl.control.lyapunov.
  effective_gains: kp = ρ̂₀ z1 β2, kd = ρ̂₀ z1 α; z1 is even in θ_e and u_a, so
  this is the exact first order), τ = −kp (θ_e + λ_i ∫θ_e) − kd θ̇ + EI G/(s+a) z''(0)
  (hiftc-tuned's integral action and strain feedback, Tustin as its kernel
  does it).  The hysteresis inverse is taken as exact (identity) and the fault
  σ at 1: the gain margin says how far σ may fall.

The loop is broken at the plant input: L(z) = −(w → τ), the loop closed by
w = τ is 1 + L = 0.  Margins are read on L(e^{jωT}) for 0 < ω < π/T:
gain margins 1/|L| where ∠L crosses −180°: the smallest rise of the
loop gain that destabilises it (dB > 0) and, for a conditionally stable loop
(a double integrator with PI: ∠L starts at −180°), the smallest fall (dB < 0), phase margin 180° + ∠L
where |L| crosses 1 (the smallest), delay margin PM/ω_c (the extra transport
delay the loop tolerates, in seconds and loop periods).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..rig.modal import fd_matrices, zoh
from .lyapunov import effective_gains
from ..rig import Link, MotorDrive

GRID_POINTS = 4000
SOLVE_CHUNK = 256


@dataclass(frozen=True)
class LinearLaw:
    """The controller's linear part: τ = −kp (θ + λ_i ∫θ) − kd θ̇ + EI G/(s+a) z''(0)."""

    kp: float                  # [N m/rad]
    kd: float                  # [N m s/rad]
    integral_rate: float = 0.0   # λ_i [1/s]
    strain_gain: float = 0.0     # G [1/s]
    strain_corner: float = 1.0   # a [rad/s]
    EI: float = 0.0              # [N m²]

    @classmethod
    def of_controller(cls, ctrl, theta_d: float) -> "LinearLaw":
        """A HIFTC controller's law at the goal θ_d (kp = ρ̂₀ z1 β2, kd = ρ̂₀ z1 α), with
        hiftc-tuned's integral action and strain feedback when it has them."""
        eff = effective_gains(ctrl.gains, theta_d)["goal"]
        ext = getattr(ctrl, "ext", None)
        if ext is None:
            return cls(kp=eff["kp"], kd=eff["kd"])
        return cls(kp=eff["kp"], kd=eff["kd"], integral_rate=ext.integral_rate,
                   strain_gain=ext.strain_gain if ext.strain_feedback else 0.0,
                   strain_corner=ext.strain_corner_rad_s, EI=ext.EI_nom)


@dataclass(frozen=True)
class Margins:
    gain_margin_db: float        # how far the loop gain may rise [dB]; inf: no such −180° crossing
    phase_crossover_hz: float    # where (nan without one)
    gain_margin_low_db: float    # how far it may fall (negative dB; −inf: no limit)
    phase_crossover_low_hz: float
    phase_margin_deg: float      # inf: |L| never crosses 1
    gain_crossover_hz: float
    delay_margin_s: float
    period_s: float
    closed_loop_stable: bool
    max_closed_loop_pole: float  # the largest |z| of the closed loop

    @property
    def delay_margin_periods(self) -> float:
        return self.delay_margin_s / self.period_s


@dataclass(frozen=True)
class OpenLoop:
    """x⁺ = A x + B w, τ = C x: the sampled loop from the plant's input w to the controller's τ."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    dt: float

    def L(self, omega: np.ndarray) -> np.ndarray:
        """L(e^{jωT}) = −C (zI − A)⁻¹ B (a solve per frequency: A has the rigid hub's
        double pole at z = 1, a Jordan block no eigenbasis diagonalises)."""
        z = np.exp(1j * np.atleast_1d(np.asarray(omega, dtype=float)) * self.dt)
        n = self.A.shape[0]
        out = np.empty(len(z), dtype=complex)
        eye = np.eye(n)
        for lo in range(0, len(z), SOLVE_CHUNK):
            zz = z[lo:lo + SOLVE_CHUNK]
            M = zz[:, None, None] * eye[None] - self.A[None]
            x = np.linalg.solve(M, np.broadcast_to(self.B.astype(complex), (len(zz), n))[..., None])[..., 0]
            out[lo:lo + SOLVE_CHUNK] = -(x @ self.C)
        return out

    def closed_loop_poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A + np.outer(self.B, self.C))


def plant_matrices(link: Link, drive: MotorDrive, friction_nm_s: float, dt: float):
    """(Φ, Γ_w, rows) of the rig over one period with the controller's torque w as input
    (back-EMF compensated volts for a motor); rows: θ, θ̇, z''(0) on the state."""
    M, Cd, K = fd_matrices(link, drive.hub_damping(friction_nm_s))
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    Ac = np.zeros((2 * n, 2 * n))
    Ac[:n, n:] = np.eye(n)
    Ac[n:, :n] = -Minv @ K
    Ac[n:, n:] = -Minv @ Cd
    Bc = np.zeros(2 * n)
    Bc[n:] = Minv[:, 0] * drive.input_gain
    phi = zoh(Ac, Bc, dt)
    Phi, Gam = phi[:, :2 * n], phi[:, 2 * n]
    rows = np.zeros((3, 2 * n))
    rows[0, 0] = 1.0
    rows[1, n] = 1.0
    h = link.L / link.segments
    rows[2, 1] = 2.0 / (h * h)
    # V = (w + b_emf θ̇)/g: the compensation folds into the state matrix
    g, b = drive.input_gain, drive.emf_damping
    volts_row = (b / g) * rows[1]
    return Phi + np.outer(Gam, volts_row), Gam / g, rows, volts_row, 1.0 / g


def open_loop(link: Link, drive: MotorDrive, friction_nm_s: float, law: LinearLaw, rate_hz: float,
              kalman=None) -> OpenLoop:
    """The sampled open loop from the plant's input to the controller's torque.

    Args:
        link, drive, friction_nm_s: the plant (the rig's link, motor drive, viscous friction).
        law: the controller's linear part.
        rate_hz: the loop rate.
        kalman: a rtctl.estimation.kalman.KalmanDesign (its steady-state gains at the loop period),
            or None for an ideal estimator (θ, θ̇, z''(0) sampled from the plant).
    Returns:
        The OpenLoop (states: plant, filter, previous volts, integral, strain filter, previous z''(0))."""
    dt = 1.0 / rate_hz
    Phi, Gw, rows, volts_row, volts_per_w = plant_matrices(link, drive, friction_nm_s, dt)
    nx = Phi.shape[0]
    if kalman is not None:
        A_k, B_k, K_k, _ = kalman.gains(dt)
        ns = A_k.shape[0]
        pick = {"theta": rows[0], "strain_v": rows[2], "theta_dot": rows[1]}
        Cy = np.array([pick[s] for s in kalman.sensors])
        O = kalman.O
        o_th, o_thd, o_zpp = O[0], O[1], O[4]
    else:
        ns = 0
    # the sensor path one sample late (the filter's sensor_delay_samples = 1): the plant's
    # sample read at t_k is C x_{k−1}, held in ny states
    nm = len(Cy) if kalman is not None and kalman.delay else 0
    # state X = [x (nx) | s_prev (ns) | V_prev (1 if kalman) | y_late (nm) | I | F | zeta]
    nv = 1 if kalman is not None else 0
    iS, iV = nx, nx + ns
    iM = iV + nv
    iI = iM + nm
    iF, iZ = iI + 1, iI + 2
    nX = iZ + 1
    A = np.zeros((nX, nX))
    B = np.zeros(nX)
    # the estimate at this tick, as rows on X (the plant's x_k, the filter's s_{k-1}, V_{k-1})
    if kalman is not None:
        IKC = np.eye(ns) - K_k @ kalman.C
        s_row = np.zeros((ns, nX))                   # s_k = (I − KC)(A s + B V) + K C_y x
        s_row[:, iS:iS + ns] = IKC @ A_k
        s_row[:, iV] = IKC @ B_k
        if nm:
            s_row[:, iM:iM + nm] = K_k
        else:
            s_row[:, :nx] = K_k @ Cy
        th, thd, zpp = o_th @ s_row, o_thd @ s_row, o_zpp @ s_row
    else:
        th, thd, zpp = (np.concatenate([r, np.zeros(nX - nx)]) for r in rows)
    e_I = np.zeros(nX)
    e_I[iI] = 1.0
    I_row = e_I + dt * th                            # I_k = I_{k−1} + dt θ̂_k
    c = 0.5 * dt
    a = law.strain_corner
    F_row = np.zeros(nX)
    F_row[iF] = (1.0 - a * c) / (1.0 + a * c)        # Tustin of G/(s + a), as the kernel
    F_row += (law.strain_gain * c / (1.0 + a * c)) * zpp
    F_row[iZ] += law.strain_gain * c / (1.0 + a * c)
    tau = -law.kp * (th + law.integral_rate * I_row) - law.kd * thd + law.EI * F_row
    # next state
    A[:nx, :nx] = Phi
    B[:nx] = Gw
    if kalman is not None:
        A[iS:iS + ns] = s_row
        A[iV, :nx] = volts_row                       # V_k = (w + b θ̇)/g
        B[iV] = volts_per_w
        if nm:
            A[iM:iM + nm, :nx] = Cy
    A[iI] = I_row
    A[iF] = F_row
    A[iZ] = zpp
    # without integral action or strain feedback their states never move: drop them
    # (their poles at z = 1 and (1 − ac)/(1 + ac) are no part of the loop)
    drop = ([iI] if law.integral_rate == 0.0 else []) + ([iF, iZ] if law.strain_gain == 0.0 else [])
    keep = np.setdiff1d(np.arange(nX), drop)
    return OpenLoop(A=A[np.ix_(keep, keep)], B=B[keep], C=tau[keep], dt=dt)


def margins(ol: OpenLoop) -> Margins:
    """Gain, phase and delay margins of L(e^{jωT}) on 0 < ω < π/T, and the closed loop's stability."""
    nyq = math.pi / ol.dt
    w = np.geomspace(1e-3, nyq * (1 - 1e-9), GRID_POINTS)
    Lw = ol.L(w)
    mag = np.abs(Lw)
    ph = np.unwrap(np.angle(Lw))

    def one(omega: float) -> complex:
        return complex(ol.L(np.array([omega]))[0])

    pm, wc = math.inf, math.nan
    for i in np.flatnonzero(np.diff(np.sign(mag - 1.0)) != 0):
        om = brentq(lambda v: abs(one(v)) - 1.0, w[i], w[i + 1], xtol=1e-12)
        margin = math.degrees(math.pi + np.angle(one(om)))
        margin = (margin + 180.0) % 360.0 - 180.0
        if abs(margin) < abs(pm):
            pm, wc = margin, om
    gm, wp, gm_low, wp_low = math.inf, math.nan, -math.inf, math.nan
    k = np.floor((ph - math.pi) / (2 * math.pi))       # ∠L crosses 180° + 360° m where k changes
    crossings = []
    for i in np.flatnonzero(np.diff(k) != 0):
        target = math.pi + 2 * math.pi * max(k[i], k[i + 1])
        rot = complex(math.cos(target), -math.sin(target))
        crossings.append(brentq(lambda v: np.angle(one(v) * rot), w[i], w[i + 1], xtol=1e-12))
    if one(nyq).real < 0.0:        # at Nyquist (z = −1) L is real: a −180° point of the sampled loop
        crossings.append(nyq)
    for om in crossings:
        g = -20.0 * math.log10(max(abs(one(om)), 1e-300))
        if 0.0 <= g < gm:
            gm, wp = g, om
        elif gm_low < g < 0.0:
            gm_low, wp_low = g, om
    poles = np.abs(ol.closed_loop_poles())
    delay = math.radians(pm) / wc if math.isfinite(pm) and pm > 0 else (0.0 if math.isfinite(pm) else math.inf)
    return Margins(gain_margin_db=gm, phase_crossover_hz=wp / (2 * math.pi), gain_margin_low_db=gm_low,
                   phase_crossover_low_hz=wp_low / (2 * math.pi), phase_margin_deg=pm,
                   gain_crossover_hz=wc / (2 * math.pi), delay_margin_s=delay, period_s=ol.dt,
                   closed_loop_stable=bool(poles.max() < 1.0), max_closed_loop_pole=float(poles.max()))


@dataclass(frozen=True)
class Kick:
    """What one sensor sample's step does at once: the estimate's jumps and the torque commanded."""

    theta: float        # Δθ̂ [rad]
    theta_dot: float    # Δθ̂̇ [rad/s]
    zpp0: float         # Δẑ''(0) [1/m]
    tau_p: float        # −kp (1 + λ_i T) Δθ̂ [N m]: the proportional and integral terms
    tau_d: float        # −kd Δθ̂̇
    tau_strain: float   # EI G T/2 /(1 + a T/2) Δẑ''(0): the strain filter's first output

    @property
    def tau(self) -> float:
        return self.tau_p + self.tau_d + self.tau_strain


def sample_kick(kalman, law: LinearLaw, rate_hz: float, sensor: str, step: float) -> Kick:
    """The torque the linear law commands at once when one sample of `sensor` steps by
    `step` (one encoder count: a quantised hub at rest flips between two counts).

    The steady-state filter's current estimate is linear in the sample,
    s = (I − K C)(A s⁻ + B u) + K y, so the estimate jumps by O K e step (a period later
    with a one-sample sensor delay, the same jump); the law's terms as `open_loop` has them.
    A filter that reads a count as motion (a large K on the encoder) turns every count the
    hub hunts across into a torque kick (docs/study.md "Why a 1e-5 change moves the margin")."""
    dt = 1.0 / rate_hz
    _, _, K, _ = kalman.gains(dt)
    dy = K[:, list(kalman.sensors).index(sensor)] * step
    O = kalman.O
    th, thd, zpp = float(O[0] @ dy), float(O[1] @ dy), float(O[4] @ dy)
    c, a = 0.5 * dt, law.strain_corner
    return Kick(theta=th, theta_dot=thd, zpp0=zpp, tau_p=-law.kp * (1.0 + law.integral_rate * dt) * th,
                tau_d=-law.kd * thd, tau_strain=law.EI * law.strain_gain * c / (1.0 + a * c) * zpp)
