"""Model-based state estimation: a steady-state Kalman filter on the link's modal model.

`[estimator] state = "kalman"` replaces the filtered differentiator and the
strain calibration (rtctl.estimation.estimator) with one filter on the reduced model of
rtctl.rig.modal — the hub angle plus the first `modes` hub-locked modes of the
simulator's FD link (Craig–Bampton coordinates p = (θ, η)) — with the motor:

    state  s = [p (r), ṗ (r), d]          r = 1 + modes;  d = input torque bias
    M_r p̈ + (C_r + b e_θ e_θᵀ) ṗ + K_r p = e_θ (g u + d + w)

u is what the loop wrote to the plant: hub torque for a torque source, or
volts for a DC motor (`motor = "srv02"`), whose hub torque is g V − b_emf θ̇
(g = η_g K_g η_m k_t / R_m, b_emf = g K_g k_m; rtctl.rig.motor.MotorDrive) — the back-EMF
damping and the viscous friction are in b.  d is a random walk (intensity
`bias_drift`): the friction the model lacks, a torque fault on a real
actuator, model mismatch; with it in the state a steady torque the model does
not know shifts d̂, not θ̇.  w is white torque noise (ZOH over the period,
PSD `torque_noise²`).  `mode_noise` adds a white force on each link mode η_i
of PSD (mode_noise·ω_i²)²: what a stiffness error ε of the model does to mode
i is a force ε ω_i² η_i, so the filter follows the modes from the gauge rather
than extrapolating modes its model mis-places (the high ones, aliased at the
loop rate, move most); it makes the filter complete with the link's EI ±20 %
off (docs/loop.md).  `mode_noise_modes = k` puts it on the lowest k modes only.

The filter runs in the damped modes of this model (`_modal_basis`): there
every step's A is 2×2 blocks plus the bias column, and the per-tick prediction
multiplies only those nonzeros.

A sensor path one sample late (`sensor_delay_samples = 1`) is modelled: the
sample read at t_k is C s(t_k − h), carried as extra states.

Measurements (`sensors`): the encoder θ with quantisation noise Δ²/12
(Δ = 2π/counts; half a count added back, a floor quantiser reads Δ/2 low on
average), the strain gauge's root curvature z''(0) = (v − offset)·curvature_per_volt
with the gauge's noise × curvature_per_volt, the tachometer θ̇.

Discretisation: exact ZOH of the continuous model over the measured step
(expm of the augmented matrix), process noise Q = S_w/Δ B_τ B_τᵀ + q_d² Δ e_d e_dᵀ.
Gains: the steady-state prior covariance P from the discrete algebraic
Riccati equation (scipy.linalg.solve_discrete_are), K = P Cᵀ (C P Cᵀ + R)⁻¹,
applied in the current-estimate form

    s⁻ = A s + B u_prev                 (predict over the measured step)
    s  = s⁻ + K (y − C s⁻)              (correct with this tick's sample)

so θ, θ̇ for this tick's control use this tick's sample.  The loop period's
matrices are computed at construction (offline, from the config); a measured
step that differs gets its own: a host stall or lost samples, n whole periods,
are n predictions of the one-period model and then the correction
(`KalmanDesign.whole_periods`; a real-time run builds them before its first
tick, `prepare_stalls`), a device whose step jitters (to 1/64 of a period) its
own exact prediction and the gain of that one step from the steady-state
covariance (`KalmanDesign.gap_gains`); each computed once and cached.  The steady-state
filtered covariance (`KalmanDesign.filtered_covariance`, `output_covariance`)
is what tests/loop check against Monte-Carlo errors on the simulator.

The per-tick update is one compiled kernel (rtctl.core.jit) on flat buffers, its helpers
compiled into it (`jit.inline`: a bank calls them for 15 filters a tick, and the calls with their
array arguments cost more than the arithmetic). A, C and O are kept sparse (`sparse_block`):
the exact zeros add ±0 to each sum, so leaving them out is the dense sum to the bit.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np

from ..core import jit
from ..core.interfaces import StepKernel
from ..core.signals import Signal
from ..core.errors import ConfigError
from ..rig.modal import ModalModel, modal_model, zoh
from ..rig import MOTORS, Link, MotorDrive, load_rig, motor_with
from ..core.plant import Measurement, PlantInfo, StrainCalibration
from ..core.state import STATE_SIGNALS, State
from . import riccati

WHERE = "estimator.kalman"
SENSOR_NAMES = ("theta", "strain_v", "theta_dot")
# outputs, in the order of the kernel's output block
OUT_NAMES = ("theta", "theta_dot", "z_tip", "z_tip_dot", "zpp0", "zpp0_dot", "bias")
N_OUT = len(OUT_NAMES)
STEP_RESOLUTION = 64          # measured steps are matched to 1/64 of the loop period
MAX_CACHED_STEPS = 64

_isfinite = math.isfinite


def _floats(seq) -> list:
    """Plain Python floats from a buffer slice (an array when compiled, a list when not)."""
    return seq.tolist() if isinstance(seq, np.ndarray) else seq


@jit.inline
def layout(G):
    """Where kalman_step's G keeps each part (kalman_step's docstring draws it): ns, ny, and the
    starts of A (sparse), B, K, −C (sparse), O (sparse) and the nis slots."""
    return int(G[0]), int(G[1]), int(G[2]), int(G[3]), int(G[4]), int(G[5]), int(G[6]), int(G[7])


@jit.inline
def sparse_row(G, m, rows, i, S, off, acc):
    """acc + Σ_q M_iq S[off + q] over row i's nonzeros, q in order, M the rows-row sparse matrix
    at G[m]: [row starts (rows + 1) | column per nonzero | the nonzeros] (sparse_block). The
    exact zeros left out add ±0 to a sum, so for finite S this is the dense row's sum to the bit."""
    jc = m + rows + 1
    jv = jc + int(G[m + rows])
    for q in range(int(G[m + i]), int(G[m + i + 1])):
        acc += G[jv + q] * S[off + int(G[jc + q])]
    return acc


@jit.inline
def innovations(S, G, y0, y1, y2):
    """The innovations y − C s⁻ of kalman_step's buffers (s⁻ in S after s; −C in G), each
    sensor's sum over its row's nonzeros in column order."""
    ns, ny, _, _, _, iC, _, _ = layout(G)
    e0 = sparse_row(G, iC, ny, 0, S, ns, y0)
    e1 = sparse_row(G, iC, ny, 1, S, ns, y1) if ny > 1 else y1
    e2 = sparse_row(G, iC, ny, 2, S, ns, y2) if ny > 2 else y2
    return e0, e1, e2


@jit.inline
def measurements(G, theta, strain_v, theta_dot):
    """kalman_update's measurement vector from the raw sample (its G's TAIL: θ + offset, the
    gauge through its calibration, θ̇; in the design's sensor order)."""
    h = len(G) - TAIL
    v0 = theta + G[h]
    v1 = (strain_v - G[h + 1]) * G[h + 2]
    y = (v0, v1, theta_dot, 0.0)
    return y[int(G[h + 3])], y[int(G[h + 4])], y[int(G[h + 5])]


@jit.inline
def predict_correct(S, G, y0, y1, y2, u):
    """kalman_step's filter: s⁻ = A s + B u (A's nonzeros only), e = y − C s⁻, s = s⁻ + K e;
    returns e (the bank's likelihoods read it too)."""
    ns, ny, iA, iB, iK, _, _, _ = layout(G)
    jc = iA + ns + 1                       # s⁻ = A s + B u over A's nonzeros: sparse_row's sums, in
    jv = jc + int(G[iA + ns])              # one pass over the rows
    q = 0
    for i in range(ns):
        acc = G[iB + i] * u
        end = int(G[iA + i + 1])
        while q < end:
            acc += G[jv + q] * S[int(G[jc + q])]
            q += 1
        S[ns + i] = acc
    e0, e1, e2 = innovations(S, G, y0, y1, y2)
    for i in range(ns):                    # s = s⁻ + K e
        r = iK + i * ny
        v = S[ns + i] + G[r] * e0
        if ny > 1:
            v += G[r + 1] * e1
        if ny > 2:
            v += G[r + 2] * e2
        S[i] = v
    return e0, e1, e2


@jit.inline
def outputs(S, G, lo, hi):
    """The output block's entries lo … hi − 1 from s: out_o = Σ_j O_oj s_j over row o's nonzeros,
    j in order (so a subset is the whole block's arithmetic to the bit, and reads only its rows)."""
    ns, _, _, _, _, _, iO, _ = layout(G)
    io = 2 * ns
    for o in range(lo, hi):
        S[io + o] = sparse_row(G, iO, N_OUT, o, S, 0, 0.0)


@jit.inline
def own_outputs(S, G):
    """The outputs a filter's next tick reads itself: θ̇ (the hub-rate observer's input) and d̂."""
    outputs(S, G, 1, 2)
    outputs(S, G, N_OUT - 1, N_OUT)


@jit.inline
def other_outputs(S, G):
    """The rest of the block after own_outputs: θ, z(L), ż(L), z''(0), ż''(0)."""
    outputs(S, G, 0, 1)
    outputs(S, G, 2, N_OUT - 1)


@jit.inline
def step_nis(G, y0, y1, y2, e0, e1, e2):
    """e_j² / (Σ_jj + ε_j² ŷ_j²) per sensor, ŷ = y − e the prediction (stored × ny)."""
    _, ny, _, _, _, _, _, iW = layout(G)
    nis = e0 * e0 / (G[iW] + G[iW + 3] * (y0 - e0) * (y0 - e0))
    if ny > 1:
        nis += e1 * e1 / (G[iW + 1] + G[iW + 4] * (y1 - e1) * (y1 - e1))
    if ny > 2:
        nis += e2 * e2 / (G[iW + 2] + G[iW + 5] * (y2 - e2) * (y2 - e2))
    return nis


@jit.kernel("UniTuple(float64, 8)(float64[::1], float64[::1], float64, float64, float64, float64)")
def kalman_step(S, G, y0, y1, y2, u):
    """One predict-correct step on flat buffers: the measurements y0..y(ny-1),
    the input u held over the step; returns the six outputs (θ, θ̇, z(L),
    ż(L), z''(0), ż''(0)).  A, C and O are stored sparse, row by row (sparse_block:
    in the design's modal basis A is 2×2 blocks plus the bias column and the
    delayed-sample rows; C of a delayed sensor path reads only the delayed
    states; O's rows read the hub and the modes the controller is given, d̂ one
    state); their indices are floats in G so the call passes two buffers (each
    argument costs the dispatcher ~0.1 µs).  The seventh value is the normalised
    innovation squared per sensor of this step, Σ_j e_j² / (Σ_jj + ε_j² ŷ_j²) / ny
    (Σ = C P⁻ Cᵀ + R, the filter's own innovation covariance; ŷ = C s⁻ the
    prediction; ε_j the relative model error allowed, 0 on the encoder; mean ≤ 1
    when the model is right): what the safety supervisor watches (rtctl.safety.supervisor,
    estimator_diverged). The eighth is the bias d̂ (the seventh output), returned so the
    record reads a float, not a buffer element, each tick.

    S = [s (ns) | s⁻ (ns) | out (N_OUT)]                           state, scratch, outputs
    G = [ns, ny, where A, B, K, −C, O and the nis slots start (6) | A (sparse, ns rows) | B (ns) |
         K (ns × ny) | −C (sparse, ny rows) | O (sparse, N_OUT rows) | ny Σ_jj (3) | ny ε_j² (3) | 0 (3)]
    sparse: [row starts (rows + 1) | column per nonzero (nnz) | the nonzeros (nnz)]
    """
    e0, e1, e2 = predict_correct(S, G, y0, y1, y2, u)
    outputs(S, G, 0, N_OUT)
    io = 2 * int(G[0])
    nis = step_nis(G, y0, y1, y2, e0, e1, e2)
    return S[io], S[io + 1], S[io + 2], S[io + 3], S[io + 4], S[io + 5], nis, S[io + 6]


# kalman_update's parameters at the end of G, after kalman_step's (which reads only its own head):
# θ offset, gauge offset [V], curvature per volt, the three sensor picks, steps per second (÷ 1/64 period),
# then the hub-rate observer's (HUB_RATE: on (1/0), ω_c h, h g/I, h/I, h b/I, h EI/(2I)), the gauge-offset state's index
HUB = 7
GAUGE = HUB + 6               # then the gauge-offset state's index in S (−1: none)
TAIL = GAUGE + 1
PRIMED = -1                   # S's last entry: 1.0 once the first sample primed the filter
HUB_STATE = 2                 # S after the outputs: the hub-rate observer's θ̇ and last root curvature


@jit.kernel("float64(float64[::1], float64[::1], int64, float64)")
def root_curvature(S, G, h, strain_v):
    """The gauge's root curvature through its calibration, less the filter's estimate of its
    zero error where it has one (`gauge_offset_v`). Declared: the Python path (a filter's first
    sample, a gap step) calls it too, and a lazy kernel would compile on that tick."""
    kap = (strain_v - G[h + 1]) * G[h + 2]
    ig = int(G[h + GAUGE])
    if ig >= 0:
        kap -= S[ig]
    return kap


@jit.inline
def hub_rate(S, G, h, strain_v, u, theta_dot, bias):
    """`hub_rate_corner_rad_s` > 0: the θ̇ given to the controller from the hub's own equation
    I θ̈ = g u + d − b θ̇ + EI z''(0) (exact for the FD link: the beam acts on the hub through its
    root moment alone), integrated with the gauge's measured root curvature (trapezoidal over the
    step) and pulled toward the filter's θ̇ below the corner ω_c:

        q⁺ = q + h (g u + d̂ − b q + EI (κ + κ_prev)/2)/I − ω_c h (q − θ̂̇)

    Above ω_c this is the hub's velocity from the torque written and the moment measured: it needs
    I and EI but none of the link's modal frequencies, so the damping kd θ̇ puts on a high mode keeps
    its sign when the model mis-places that mode (docs/study.md "Robust high modes")."""
    o = len(S) - 1 - HUB_STATE
    kap = root_curvature(S, G, h, strain_v)
    q = S[o]
    q += (G[h + HUB + 1] * (theta_dot - q) + G[h + HUB + 2] * u + G[h + HUB + 3] * bias
          - G[h + HUB + 4] * q + G[h + HUB + 5] * (kap + S[o + 1]))
    S[o] = q
    S[o + 1] = kap
    return q


@jit.inline
def regular_tick(S, G, theta, strain_v, theta_dot, dt, u, full):
    """kalman_update's work: the measurement vector from the raw sample (θ + offset, the
    gauge through its calibration, θ̇; in the design's sensor order), then, on a regular
    tick — primed, every sensor finite, a measured step that matches the loop period to
    1/64 — the filter's step with the loop period's G and the hub-rate observer.

    Returns (1, e0, e1, e2, nis) on such a tick, the output block in S: all of it when
    `full`, else only what the filter's own next tick needs (own_outputs; the stiffness bank
    completes the one it feeds back with other_outputs); else S untouched and (0 = finite but
    irregular: prime or a gap step; −1 = a sensor NaN, y0, y1, y2, 0)."""
    y0, y1, y2 = measurements(G, theta, strain_v, theta_dot)
    h = len(G) - TAIL
    if not (math.isfinite(y0) and math.isfinite(y1) and math.isfinite(y2)):
        return -1.0, y0, y1, y2, 0.0
    x = dt * G[h + 6]                  # round(x) == STEP_RESOLUTION (half to even) exactly when
    if S[len(S) - 1] == 1.0 and dt > 0.0 and x >= STEP_RESOLUTION - 0.5 and x <= STEP_RESOLUTION + 0.5:
        e0, e1, e2 = predict_correct(S, G, y0, y1, y2, u)
        if full:
            outputs(S, G, 0, N_OUT)
        else:
            own_outputs(S, G)
        nis = step_nis(G, y0, y1, y2, e0, e1, e2)
        if G[h + HUB] != 0.0:
            io = 2 * int(G[0])
            S[io + 1] = hub_rate(S, G, h, strain_v, u, S[io + 1], S[io + N_OUT - 1])
        return 1.0, e0, e1, e2, nis
    return 0.0, y0, y1, y2, 0.0


@jit.kernel("UniTuple(float64, 9)(float64[::1], float64[::1], float64, float64, float64, float64, "
            "float64, float64, float64)")
def kalman_update(S, G, theta, strain_v, theta_dot, z_tip, t, dt, u):
    """The estimator's tick (`KalmanEstimator.update` calls it first; the fused chain of
    rtctl.loop.fused calls it in the same place): `regular_tick` with every output.

    Returns (1, θ, θ̇, z(L), ż(L), z''(0), ż''(0), nis, d̂) on a regular tick; else S untouched
    and (0 = finite but irregular: prime or a gap step; −1 = a sensor NaN, y0, y1, y2, 0 ...)
    for the Python path (KalmanEstimator.update)."""
    r = regular_tick(S, G, theta, strain_v, theta_dot, dt, u, True)
    if r[0] == 1.0:
        io = 2 * int(G[0])
        return 1.0, S[io], S[io + 1], S[io + 2], S[io + 3], S[io + 4], S[io + 5], r[4], S[io + 6]
    return r[0], r[1], r[2], r[3], 0.0, 0.0, 0.0, 0.0, 0.0


def sparse_block(M: np.ndarray) -> np.ndarray:
    """sparse_row's form of M, its exact zeros left out: [row starts | columns | nonzeros]."""
    keep = M != 0.0
    starts = np.concatenate([[0], np.cumsum(keep.sum(axis=1))])
    return np.concatenate([starts, np.nonzero(keep)[1], M[keep]]).astype(float)


def step_buffer(A, B, K, C, O, Sig, rel2=None, CO=None) -> "np.ndarray | list":
    """The G buffer of kalman_step for one step's matrices (A's, C's and O's exact zeros left
    out); `Sig` the step's innovation covariance C P⁻ Cᵀ + R, `rel2` the squared relative
    model error allowed per sensor (None: 0); `CO` = (sparse_block(−C), sparse_block(O)) if the
    caller has them (every step of a design shares C and O)."""
    ns, ny = A.shape[0], C.shape[0]
    W = np.zeros(9)                        # the kernel's fixed slots, 3 sensors at most
    W[:3] = 1.0
    W[:ny] = np.diag(Sig) * ny
    if rel2 is not None:
        W[3:3 + ny] = np.asarray(rel2) * ny
    Cb, Ob = CO if CO is not None else (sparse_block(-C), sparse_block(O))
    parts = [sparse_block(A), np.asarray(B, float), np.asarray(K, float).ravel(), Cb, Ob, W]
    starts = 8 + np.cumsum([0] + [p.size for p in parts[:-1]])
    return jit.buffer(np.concatenate([[ns, ny], starts, *parts]))


class KalmanDesign:
    """The continuous model, its noise, and the discrete filter for a step."""

    def __init__(self, cfg, info: PlantInfo, cal: StrainCalibration, rate_hz: float):
        """`cfg` is an `rtctl.run.config.KalmanSection` (what it leaves to the rig filled
        in by its `for_rig`; a section not yet filled takes the paper's rig); `rate_hz` the loop rate."""
        if cfg.EI is None or cfg.motor is None or cfg.strain_noise_v is None or cfg.sensor_delay_samples is None:
            cfg = cfg.for_rig(load_rig())
        self.cfg = cfg
        have = set(info.sensors)
        chosen = tuple(cfg.sensors) or tuple(s for s in SENSOR_NAMES if s in have)
        for s in chosen:
            if s not in SENSOR_NAMES:
                raise ConfigError(f"{WHERE}.sensors: {s!r} is not a sensor the filter fuses; use "
                                  f"some of {', '.join(SENSOR_NAMES)}")
            if s not in have:
                raise ConfigError(f"{WHERE}.sensors lists {s!r} but plant {info.name!r} has no such "
                                  f"sensor (it has {', '.join(sorted(have))}); drop it")
        if len(set(chosen)) != len(chosen):
            raise ConfigError(f"{WHERE}.sensors lists a sensor twice: {list(chosen)}")
        self.sensors = chosen
        if cfg.motor == "none":
            self.motor = None
        else:
            if cfg.motor not in MOTORS:
                raise ConfigError(f"{WHERE}.motor = {cfg.motor!r} is not known; use 'none' or one of "
                                  f"{', '.join(MOTORS)}")
            if not _isfinite(info.volt_limit_v):
                raise ConfigError(f"{WHERE}.motor = {cfg.motor!r} but plant {info.name!r} is a torque "
                                  "source (it reports no volts); use motor = 'none'")
            self.motor = motor_with(cfg.motor, k_t=cfg.motor_k_t, R_m=cfg.motor_R_m)
        drive = MotorDrive(self.motor)
        self.input_gain = g = drive.input_gain
        if cfg.feedback_modes > cfg.modes:
            raise ConfigError(f"{WHERE}.feedback_modes = {cfg.feedback_modes} is more than the "
                              f"model's {WHERE}.modes = {cfg.modes}")
        if cfg.modes > cfg.segments:
            raise ConfigError(f"{WHERE}.modes = {cfg.modes} is more than {WHERE}.segments = {cfg.segments}")
        # the rig's payload too: (2) with the tip's inertia, the simulator's modes (rtctl.rig.modal)
        link = Link(EI=cfg.EI, rho=cfg.rho, L=cfg.L, I=cfg.I, T=cfg.T, c=cfg.c, segments=cfg.segments,
                    tip_mass=cfg.tip_mass or 0.0)
        self.hub_damping = drive.hub_damping(cfg.hub_friction_nm_s)
        self.model: ModalModel = modal_model(link, cfg.modes, hub_damping=self.hub_damping)
        mm = self.model
        r = mm.r
        nd = 1 if cfg.disturbance else 0
        ng = 1 if cfg.gauge_offset_v > 0.0 else 0
        if ng and "strain_v" not in chosen:
            raise ConfigError(f"{WHERE}.gauge_offset_v = {cfg.gauge_offset_v:g} estimates the gauge's zero, but "
                              f"strain_v is not among {WHERE}.sensors; add it or set gauge_offset_v = 0")
        self.nx = ns = 2 * r + nd + ng            # the model's states
        self.i_bias = 2 * r if nd else -1
        self.i_gauge = 2 * r + nd if ng else -1   # the gauge's zero error [1/m], a random walk
        self.curvature_per_volt = cal.curvature_per_volt
        Minv = np.linalg.inv(mm.M)
        Ac = np.zeros((ns, ns))
        Ac[:r, r:2 * r] = np.eye(r)
        Ac[r:2 * r, :r] = -Minv @ mm.K
        Ac[r:2 * r, r:2 * r] = -Minv @ mm.C
        b_tau = np.zeros(ns)                      # a hub torque's column
        b_tau[r:2 * r] = Minv[:, 0]
        if nd:
            Ac[:, 2 * r] = b_tau
        self.Ac, self.b_tau = Ac, b_tau
        # a white force on each link mode η_i, scaled by its stiffness ω_i² (mode_noise)
        b_modes = np.zeros((ns, r - 1))
        b_modes[r:2 * r] = Minv[:, 1:] * np.diag(mm.K)[1:]
        if cfg.mode_noise_modes:
            # on the lowest modes only: the force on the high ones lets one encoder count
            # read as hub motion, a torque kick (docs/study.md "Mode noise on the low modes")
            if cfg.mode_noise_modes > cfg.modes:
                raise ConfigError(f"{WHERE}.mode_noise_modes = {cfg.mode_noise_modes} is more than "
                                  f"the model's {WHERE}.modes = {cfg.modes}")
            b_modes = b_modes[:, :cfg.mode_noise_modes]
        self.Bc = g * b_tau
        # outputs; z''(0) for the controller from the first feedback_modes modes
        fb = cfg.feedback_modes or cfg.modes
        keep = np.zeros(r)
        keep[1:1 + fb] = 1.0         # p = (θ, η_1..η_m)
        O = np.zeros((N_OUT, ns))
        O[0, :r] = mm.theta_row
        O[1, r:2 * r] = mm.theta_row
        O[2, :r] = mm.tip_row
        O[3, r:2 * r] = mm.tip_row
        O[4, :r] = mm.zpp0_row * keep
        O[5, r:2 * r] = mm.zpp0_row * keep
        if nd:
            O[6, self.i_bias] = 1.0
        self.O = O
        # measurements
        rows, var = [], []
        delta = 2.0 * math.pi / cfg.encoder_counts_per_rev if cfg.encoder_counts_per_rev else 0.0
        self.theta_offset = 0.5 * delta if cfg.encoder_midpoint else 0.0
        for s in chosen:
            row = np.zeros(ns)
            if s == "theta":
                row[:r] = mm.theta_row
                v = delta * delta / 12.0 + cfg.theta_noise_rad ** 2
                key = "encoder_counts_per_rev / theta_noise_rad"
            elif s == "strain_v":
                row[:r] = mm.zpp0_row
                if ng:
                    row[self.i_gauge] = 1.0           # the gauge reads z''(0) + its zero error
                v = (cfg.strain_noise_v * cal.curvature_per_volt) ** 2
                key = "strain_noise_v"
            else:
                row[r:2 * r] = mm.theta_row
                v = cfg.tach_noise_rad_s ** 2
                key = "tach_noise_rad_s"
            if not v > 0.0:
                raise ConfigError(f"{WHERE}.{key}: the {s} measurement has zero noise; a Kalman filter "
                                  "needs every fused sensor's noise > 0")
            rows.append(row)
            var.append(v)
        if not rows:
            raise ConfigError(f"{WHERE}.sensors: no sensor to fuse; plant {info.name!r} has none of "
                              f"{', '.join(SENSOR_NAMES)}")
        self.Cm = np.array(rows)                  # the sensors, on the model's states
        if cfg.hub_rate_corner_rad_s and "strain_v" not in chosen:
            raise ConfigError(f"{WHERE}.hub_rate_corner_rad_s needs the strain gauge (the root moment) among "
                              f"{WHERE}.sensors; add strain_v or set it to 0")
        # everything from here on in the damped modes of the model (modal_basis)
        self.T, self.Ti, self.Ac = self._modal_basis(Ac, r, nd)
        T, Ti = self.T, self.Ti
        self.b_tau = b_tau = Ti @ b_tau
        self.b_modes = Ti @ b_modes
        self.Bc = g * b_tau
        self.Cm = self.Cm @ T
        self.O = O = O @ T
        if cfg.control_modes:
            O[:6, self._columns_above(cfg.control_modes, r)] = 0.0
        self.R = np.diag(var)
        self.ny = ny = len(rows)
        # A sensor path one sample late (`sensor_delay_samples = 1`): the sample read at
        # t_k is C s(t_k − h); the model carries it as ny more states m_k (y = m + v)
        self.delay = cfg.sensor_delay_samples
        self.ns = ns + (ny if self.delay else 0)
        if self.delay:
            self.C = np.hstack([np.zeros((ny, ns)), np.eye(ny)])
            self.O = np.hstack([O, np.zeros((N_OUT, ny))])
        else:
            self.C = self.Cm
        self.period = 1.0 / rate_hz
        self._filtered: dict[float, np.ndarray] = {}
        self._gains: dict[float, tuple] = {}
        self._whole_one: tuple = ()                 # whole_periods(1): (A, B, K, Σ)
        self._whole_next: tuple = ()                # its recursion: one period's A, B, Q, then n's A, B, P
        self._whole_n = 0                           # the n of _whole_next
        self._check_observable()

    def hub_rate_params(self, h: float) -> tuple[float, ...]:
        """kalman_update's hub-rate observer parameters for a period h (hub_rate): (on, ω_c h,
        h g/I, h/I, h b/I, h EI/(2I)) with the filter's hub inertia, EI, input gain and hub damping;
        all 0 when off."""
        cfg = self.cfg
        wc = cfg.hub_rate_corner_rad_s
        if not wc:
            return (0.0,) * 6
        I = cfg.I
        return (1.0, wc * h, h * self.input_gain / I, h / I, h * self.hub_damping / I, h * cfg.EI / (2.0 * I))

    # -- discretisation and gains -------------------------------------------------
    def _zoh(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, b_τ, B_modes) of the model over dt with a hub torque (and the modal
        forces of mode_noise) held (exact: expm)."""
        import scipy.linalg
        nx = self.nx
        nm = self.b_modes.shape[1]
        if dt <= 0.0:
            return np.eye(nx), np.zeros(nx), np.zeros((nx, nm))
        E = zoh(self.Ac, np.column_stack([self.b_tau, self.b_modes]), dt)
        # A on its own: expm of the block-pattern Ac keeps the exact zeros that
        # the augmented matrix's Padé solve would fill in
        A = scipy.linalg.expm(self.Ac * dt) if nm else E[:, :nx]
        return A, E[:, nx], E[:, nx + 1:]

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, Q) for a step of dt with the input held (exact ZOH)."""
        nx = self.nx
        A, b_tau, b_modes = self._zoh(dt)
        cfg = self.cfg
        Q = (cfg.torque_noise_nm_sqrt_s ** 2 / dt) * np.outer(b_tau, b_tau)
        if cfg.mode_noise:
            Q += (cfg.mode_noise ** 2 / dt) * (b_modes @ b_modes.T)
        if cfg.disturbance:
            Q[self.i_bias, self.i_bias] += cfg.bias_drift_nm_per_sqrt_s ** 2 * dt
        if self.i_gauge >= 0:
            Q[self.i_gauge, self.i_gauge] += (cfg.gauge_offset_drift_v_per_sqrt_s * self.curvature_per_volt) ** 2 * dt
        if not self.delay:
            return A, self.input_gain * b_tau, Q
        # m⁺ = C s(t + dt − h): exact for a one-period step (m⁺ = C s); over a longer
        # step the noise that falls before t + dt − h is left out of m's covariance
        A0, b0, _ = self._zoh(dt - self.period)
        ns = self.ns
        Aa = np.zeros((ns, ns))
        Aa[:nx, :nx] = A
        Aa[nx:, :nx] = self.Cm @ A0
        Ba = np.concatenate([b_tau, self.Cm @ b0])
        Qa = np.zeros((ns, ns))
        Qa[:nx, :nx] = Q
        return Aa, self.input_gain * Ba, Qa

    def gains(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, K, P): the steady-state gain for steps of dt and its prior covariance P
        (computed once per dt; the arrays are shared, not to be written)."""
        got = self._gains.get(dt)
        if got is None:
            got = self._gains[dt] = self._solve_gains(dt)
        return got

    def _solve_gains(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        import scipy.linalg
        A, B, Q = self.discrete(dt)
        C, R = self.C, self.R
        try:
            with np.errstate(all="ignore"):
                P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
        except (np.linalg.LinAlgError, ValueError) as e:
            # scipy's reordering fails on round-off where the pencil's eigenvalues crowd the unit
            # circle (little process noise); the doubling iteration, checked by its residual
            P = riccati.doubling(A, C, Q, R)
            if P is None:
                raise ConfigError(f"{WHERE}: the Riccati equation has no stabilising solution at a "
                                  f"{dt * 1e3:.3g} ms step ({str(e).splitlines()[0][:80]}); raise "
                                  f"{WHERE}.torque_noise_nm_sqrt_s or bias_drift_nm_per_sqrt_s") from None
        if not np.all(np.isfinite(P)):
            raise ConfigError(f"{WHERE}: the Riccati solution is not finite at a {dt * 1e3:.3g} ms step; "
                              f"raise {WHERE}.torque_noise_nm_sqrt_s or the sensors' noise")
        P = 0.5 * (P + P.T)
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        if max(abs(np.linalg.eigvals((np.eye(self.ns) - K @ C) @ A))) >= 1.0:
            raise ConfigError(f"{WHERE}: the filter is not stable at a {dt * 1e3:.3g} ms step; "
                              f"raise {WHERE}.torque_noise_nm_sqrt_s")
        return A, B, K, P

    def gap_gains(self, dt: float, period: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, K, Σ) for one step of dt between steady-state steps of `period`
        (a host stall, lost samples): the exact prediction over dt, and the
        Kalman gain of that one step from the steady-state filtered covariance,
        P⁻ = A P_f Aᵀ + Q(dt), K = P⁻Cᵀ(C P⁻ Cᵀ + R)⁻¹, and the innovation's
        covariance Σ = C P⁻ Cᵀ + R — what the time-varying filter does at an
        irregular step (a DARE at dt would be the gain for a loop running at dt,
        and fails where dt aliases the model's modes)."""
        A, B, Q = self.discrete(dt)
        Pf = self._filtered.get(period)
        if Pf is None:
            Pf = self._filtered[period] = self.filtered_covariance(period)
        Pm = A @ Pf @ A.T + Q
        C = self.C
        Sig = C @ Pm @ C.T + self.R
        return A, B, Pm @ C.T @ np.linalg.inv(Sig), Sig

    def whole_periods(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, K, Σ) for one step of n whole loop periods (n = 1: the steady-state step; n ≥ 2:
        a host stall, samples lost): the one-period model predicted n times without a sample, then
        corrected, which is what the time-varying filter does over samples it did not get,

            Aₙ = A Aₙ₋₁,  Bₙ = A Bₙ₋₁ + B,  Pₙ = A Pₙ₋₁ Aᵀ + Q   (P₁ the steady-state prior P⁻)
            K = Pₙ Cᵀ (C Pₙ Cᵀ + R)⁻¹,  Σ = C Pₙ Cᵀ + R

        Aₙ and Bₙ are the exact ZOH over n periods (to round-off). Each n is a few matrix products
        from n − 1's: a stall of a new length costs the tick it ends ~0.1 ms a filter, where the matrix
        exponentials of gap_gains cost ~3.5 ms (a 15-filter bank: 54 ms, 27 more periods missed at
        500 Hz, and the next stall a new length again; docs/loop.md "Host stalls"). Only n = 1 and
        the recursion's last step are kept (the caller keeps the buffer it builds from them: a 41-state
        filter's dense Aₙ is 13 kB an n, 120 periods of 182 filters ~0.3 GB); an n below the
        last one asked restarts the recursion at one period, the same products in the same order."""
        C, R = self.C, self.R
        if not self._whole_one:
            A, B, K, P = self.gains(self.period)
            self._whole_one = (A, B, K, C @ P @ C.T + R)
        if n == 1:
            return self._whole_one
        if not self._whole_next or self._whole_n >= n:
            A, B, _, P = self.gains(self.period)
            self._whole_next, self._whole_n = (*self.discrete(self.period), A, B, P), 1
        A1, B1, Q1, A, B, P = self._whole_next
        while self._whole_n < n:
            A, B, P = A1 @ A, A1 @ B + B1, A1 @ P @ A1.T + Q1
            P = 0.5 * (P + P.T)
            self._whole_n += 1
        self._whole_next = (A1, B1, Q1, A, B, P)
        Sig = C @ P @ C.T + R
        return A, B, P @ C.T @ np.linalg.inv(Sig), Sig

    def filtered_covariance(self, dt: float) -> np.ndarray:
        """Steady-state covariance of s − ŝ after the correction (what the loop uses)."""
        _, _, K, P = self.gains(dt)
        IKC = np.eye(self.ns) - K @ self.C
        return IKC @ P @ IKC.T + K @ self.R @ K.T         # Joseph form: symmetric, PSD

    def output_covariance(self, dt: float) -> np.ndarray:
        """Steady-state error covariance of the outputs OUT_NAMES."""
        return self.O @ self.filtered_covariance(dt) @ self.O.T

    def _check_observable(self) -> None:
        """Each mode must show in some sensor (the PBH test, mode by mode: the modal
        blocks are decoupled apart from damping, which does not change the rank).
        The rigid angle shows only in the encoder: θ̇ and z''(0) see it not at all."""
        if "theta" not in self.sensors:
            raise ConfigError(f"{WHERE}.sensors = {list(self.sensors)}: the hub angle is not observable "
                              "from these sensors; add theta (the encoder)")
        # the hub angle couples every link mode through M_r; the PBH test on the
        # eigenvectors of the (small) continuous model confirms it for the modes kept
        ev, V = np.linalg.eig(self.Ac)
        Cn = self.Cm / np.linalg.norm(self.Cm, axis=1, keepdims=True)
        for lam, v in zip(ev, V.T):
            if abs(lam) < 1e-9:
                continue              # the rigid angle and the bias: seen by the encoder
            if np.linalg.norm(Cn @ v) <= 1e-9 * np.linalg.norm(v):
                raise ConfigError(f"{WHERE}.sensors = {list(self.sensors)}: the mode at "
                                  f"{abs(lam) / (2 * math.pi):.3g} Hz is not observable from these "
                                  f"sensors; fewer {WHERE}.modes or another sensor")

    def _columns_above(self, keep: int, r: int) -> list[int]:
        """The state columns of the damped flexible modes past the lowest `keep` (control_modes):
        in the modal basis each is a 2×2 block of Ac (the real columns are the hub's)."""
        A = self.Ac
        n1 = 2 * r
        if self.T is self.Ti or not all(A[i, j] == 0.0 for i in range(n1) for j in range(n1) if abs(i - j) > 1):
            raise ConfigError(f"{WHERE}.control_modes = {keep}: this model has no modal basis "
                              "(an undamped or defective hub); use control_modes = 0")
        cols, pairs, i = [], 0, 0
        while i < n1:
            if i + 1 < n1 and A[i, i + 1] != 0.0:
                pairs += 1
                if pairs > keep:
                    cols += [i, i + 1]
                i += 2
            else:
                i += 1
        if keep > pairs:
            raise ConfigError(f"{WHERE}.control_modes = {keep} is more than the model's {pairs} flexible modes")
        return cols

    @staticmethod
    def _modal_basis(Ac: np.ndarray, r: int, nd: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(T, T⁻¹, T⁻¹ Ac T): the filter's coordinates, s_cb = T s, in the damped modes.

        In the Craig–Bampton coordinates p = (θ, η) the hub couples every mode
        and each step's A is dense (ns² multiplies a tick).  In the real
        eigenbasis of the mechanical part — a column pair (Re v, Im v) per damped
        mode, one column per real eigenvalue — Ac is 2×2 blocks plus the bias
        column, and so is every exp(Ac Δ): the prediction costs ~5·ns.  The
        entries outside that pattern are the eigenvectors' round-off and are
        set to zero (the model changes by that round-off); a basis that is
        ill-conditioned (a defective model: an undamped rigid mode) or leaves
        more than round-off there keeps the Craig–Bampton coordinates."""
        nx = Ac.shape[0]
        n1 = 2 * r
        lam, V = np.linalg.eig(Ac[:n1, :n1])
        cols, blocks = [], np.zeros(n1, dtype=int)
        for k in np.argsort(np.abs(lam), kind="stable"):
            if lam[k].imag > 0.0:                 # one column pair per conjugate pair
                blocks[len(cols):len(cols) + 2] = len(cols)
                cols += [V[:, k].real, V[:, k].imag]
            elif lam[k].imag == 0.0:
                blocks[len(cols)] = len(cols)
                cols.append(V[:, k].real)
        eye = np.eye(nx)
        if len(cols) != n1:
            return eye, eye, Ac
        Tm = np.array(cols).T
        Tm /= np.linalg.norm(Tm, axis=0)
        if not np.linalg.cond(Tm) < 1e8:
            return eye, eye, Ac
        T = eye.copy()
        T[:n1, :n1] = Tm
        Ti = np.linalg.inv(T)
        Am = Ti @ Ac @ T
        pattern = np.zeros((nx, nx), dtype=bool)
        pattern[:n1, :n1] = blocks[:, None] == blocks[None, :]
        if nd:
            pattern[:n1, n1] = True
        off = np.abs(Am[~pattern]).max(initial=0.0)
        if off > 1e-9 * np.abs(Am).max():
            return eye, eye, Ac
        Am[~pattern] = 0.0
        return T, Ti, Am

    def describe(self) -> str:
        f = ", ".join(f"{x:.3g}" for x in self.model.cantilever_hz)
        return (f"steady-state Kalman filter: rigid hub + {self.cfg.modes} hub-locked modes ({f} Hz)"
                + (", input bias" if self.cfg.disturbance else "")
                + (", gauge offset" if self.i_gauge >= 0 else "")
                + (f", motor {self.cfg.motor}" if self.motor is not None else "")
                + (", sensors one sample late" if self.delay else "")
                + f"; fuses {', '.join(self.sensors)}")


_DESIGNS: "OrderedDict" = OrderedDict()
# a stiffness bank holds one design per scale and rate: room for a 169-filter bank at two rates
# (the robust set's 500 and 1000 Hz) and then some; ~0.1 MB each
MAX_CACHED_DESIGNS = 512


def design_key(cfg, info: PlantInfo, cal: StrainCalibration, rate_hz: float) -> tuple:
    """What KalmanDesign reads of its inputs: the section, the plant's sensors, whether it
    reports volts, the gauge's curvature per volt (the gauge noise in curvature) and the
    rate. The rest of PlantInfo (the true link's length and inertia a study perturbs, its
    torque limit, notes) is not the filter's: scenarios that differ only there share a design."""
    return (cfg, tuple(info.sensors), _isfinite(info.volt_limit_v), cal.curvature_per_volt, rate_hz)


def design_for(cfg, info: PlantInfo, cal: StrainCalibration, rate_hz: float) -> KalmanDesign:
    """The design for these (frozen) inputs, built once per process and kept while it is
    among the MAX_CACHED_DESIGNS last used: a study or a tuning trial builds the same
    filters for every scenario, and a Riccati solution (~6 ms on 41 states) is a function
    of the config alone."""
    key = design_key(cfg, info, cal, rate_hz)
    d = _DESIGNS.get(key)
    if d is None:
        d = KalmanDesign(cfg, info, cal, rate_hz)
        if len(_DESIGNS) >= MAX_CACHED_DESIGNS:
            _DESIGNS.popitem(last=False)
        _DESIGNS[key] = d
    else:
        _DESIGNS.move_to_end(key)
    return d


def clear_state(st: State) -> None:
    """The State of a filter reset: zero, no innovation statistic yet."""
    st.t = st.theta = st.theta_dot = st.z_tip = st.z_tip_dot = st.zpp0 = st.zpp0_dot = 0.0
    st.nis = math.nan


class KalmanEstimator:
    """The `Estimator` interface (reset, update, input, state, sources) with the filter."""

    wants_input = True        # the loop calls input(applied) after each write
    model_based = True        # the state is the model's: the supervisor checks it against the sensors
    required_sensors = ("theta",)   # PlantInfo.sensors it cannot run without (checked by the builder)
    state_signals = STATE_SIGNALS
    signals = (Signal("bias_hat", "N m", "the filter's estimate d̂ of the input torque bias (0 without it)",
                      attr="bias", plot="/fault", label="d̂ (Kalman bias)"),)

    def __init__(self, cfg, info: PlantInfo, rate_hz: float):
        """`cfg` is an `rtctl.run.config.EstimatorSection` with state = "kalman"."""
        cal = info.strain
        self.cal = StrainCalibration(
            curvature_per_volt=cal.curvature_per_volt if cfg.curvature_per_volt is None else cfg.curvature_per_volt,
            offset_v=cal.offset_v if cfg.offset_v is None else cfg.offset_v,
            tip_per_curvature=cal.tip_per_curvature if cfg.tip_per_curvature is None else cfg.tip_per_curvature)
        self.design = d = design_for(cfg.kalman, info, self.cal, float(rate_hz))
        self.period = 1.0 / float(rate_hz)
        self.ns, self.ny = d.ns, d.ny
        self.use_volts = d.motor is not None
        sensors = d.sensors
        order = [SENSOR_NAMES.index(x) for x in sensors]
        self._pick = tuple(order + [len(SENSOR_NAMES)] * (3 - len(order)))   # 3: the 0.0 slot
        self._theta_offset = d.theta_offset
        self.io = 2 * self.ns
        self._steps: dict[int, object] = {}
        self._CO = None                                      # the design's C and O, sparse (step_buffer)
        self._kept = {STEP_RESOLUTION}                       # keys the cache keeps (prepare_stalls)
        self._rel2 = [0.0] * self.ny                        # allow_model_error
        self._abs2 = [0.0] * self.ny
        self._per_period = STEP_RESOLUTION / self.period
        self._G0 = self._period_buffer()                     # the loop period, offline
        self.S = jit.buffer([0.0] * (self.io + N_OUT + HUB_STATE + 1))     # + the primed flag (PRIMED)
        self.state = State()          # theta_d: written by the reference (rtctl.control.reference)
        self.u = 0.0
        self.bias = 0.0               # the estimated input torque bias d̂ [N m] (the record's bias_hat)
        self.sources = {"state": d.describe(),
                        "input": "volts written (motor model " + d.cfg.motor + ")" if self.use_volts
                        else "hub torque written"}

    def _matrices(self, key: int):
        """The flat G buffer for a step of key/STEP_RESOLUTION periods (cached; the prepared
        stalls' are kept when the cache is full)."""
        G = self._steps.get(key)
        if G is None:
            if len(self._steps) >= MAX_CACHED_STEPS + len(self._kept):
                self._steps = {k: self._steps[k] for k in self._kept}
            if key % STEP_RESOLUTION == 0:     # whole periods: the loop's, or a stall's
                A, B, K, Sig = self.design.whole_periods(key // STEP_RESOLUTION)
            else:                              # a step that jitters: its own exact ZOH
                dt = key * self.period / STEP_RESOLUTION
                A, B, K, Sig = self.design.gap_gains(dt, self.period)
            if self._CO is None:
                self._CO = (sparse_block(-self.design.C), sparse_block(self.design.O))
            G = step_buffer(A, B, K, self.design.C, self.design.O, Sig + np.diag(self._abs2), self._rel2, self._CO)
            self._steps[key] = G
        return G

    def allow_model_error(self, relative: float, theta_rad: float = 0.0) -> None:
        """The innovation statistic (State.nis) allows the model an error: each sensor
        but the encoder gets (relative · ŷ)² added to its innovation variance (a model
        a few % off moves a large swing's innovation by a few % of the swing, not by
        the sensor's noise), the encoder theta_rad² (its value is the absolute angle;
        a link released from far moves the hub by more than a model of the rig
        predicts to the encoder's count). The safety supervisor's
        `innovation_model_error` and `innovation_theta_allowance_rad`.

        Args:
            relative: the relative error, e.g. 0.1 for 10 %.
            theta_rad: the hub angle's absolute allowance [rad]."""
        self._rel2 = [0.0 if s == "theta" else float(relative) ** 2 for s in self.design.sensors]
        self._abs2 = [float(theta_rad) ** 2 if s == "theta" else 0.0 for s in self.design.sensors]
        self._steps = {}
        G0 = self._period_buffer()
        self._G0[:] = G0              # in place: a fused call's view of it sees the new one
        self._steps[STEP_RESOLUTION] = self._G0
        for key in sorted(self._kept - {STEP_RESOLUTION}):
            self._matrices(key)

    def prepare_stalls(self, periods: int) -> None:
        """Build the steps of 2 … `periods` whole periods now (KalmanDesign.whole_periods), and
        keep them: a real-time run does this before its first tick, so the tick a host stall
        ends on does no design work."""
        self._kept |= {n * STEP_RESOLUTION for n in range(1, periods + 1)}    # first: none is evicted
        for n in range(2, periods + 1):
            self._matrices(n * STEP_RESOLUTION)

    def _period_buffer(self):
        """kalman_update's G: the loop period's kalman_step buffer, then its TAIL."""
        cal = self.cal
        tail = [self._theta_offset, cal.offset_v, cal.curvature_per_volt, *self._pick, self._per_period,
                *self.design.hub_rate_params(self.period), float(self.design.i_gauge)]
        G = jit.buffer(list(self._matrices(STEP_RESOLUTION)) + tail)
        self._steps[STEP_RESOLUTION] = G
        return G

    @property
    def primed(self) -> bool:
        return self.S[PRIMED] == 1.0

    def kernel(self) -> StepKernel | None:
        """`kalman_update` on S and G (compiled kernels only: the Python path has lists);
        its 9 outputs go to the State and d̂ (OUTPUTS)."""
        return StepKernel(kalman_update, self.S, self._G0, self._rehome) if jit.ENABLED else None

    # where a regular tick's kalman_update outputs go (after its flag); "" = the State's t
    OUTPUTS = ("x.theta", "x.theta_dot", "x.z_tip", "x.z_tip_dot", "x.zpp0", "x.zpp0_dot", "x.nis", "est.bias")

    def _rehome(self, S, G) -> None:
        S[:] = self.S
        G[:] = self._G0
        self.S, self._G0 = S, G
        self._steps[STEP_RESOLUTION] = G

    def reset(self) -> None:
        S = self.S
        for i in range(len(S)):
            S[i] = 0.0
        self.u = 0.0
        self.bias = 0.0
        clear_state(self.state)

    def input(self, applied) -> None:
        """What the plant applied over the coming step (called after write)."""
        self.u = applied.volts if self.use_volts else applied.torque_nm

    @property
    def input_field(self) -> str:
        """The Applied field input() keeps as u (the fused tick with the plant in it does the same)."""
        return "volts" if self.use_volts else "torque_nm"

    def _prime(self, y: list[float]) -> None:
        """The first sample: the link at rest, deflected as by a static tip force.

        A Gaussian prior with zero mean: the hub angle free, the link's shape the
        static tip-load deflection times a free amplitude (how a link is held
        before it is let go; the study's initial condition is that shape) plus a
        little of every mode, velocities and bias zero; the estimate is that
        prior's conditional mean given this sample (θ, z''(0), θ̇)."""
        d = self.design
        mm = d.model
        r = mm.r
        Pi = np.zeros((d.nx, d.nx))
        Pi[0, 0] = 1e4                                    # [rad²]
        a = mm.tip_load_shape
        Pi[:r, :r] += 1.0 * np.outer(a, a)                # tip amplitude ~ 1 m
        w2 = np.diag(mm.K)[1:] / np.diag(mm.M)[1:]        # ω_i² of the link shapes
        for i in range(1, r):
            Pi[i, i] += 1e-6 * (w2[0] / w2[i - 1]) ** 2 / max(mm.tip_row[1] ** 2, 1e-30)
        if d.i_gauge >= 0:                                # the gauge's zero error [1/m]
            Pi[d.i_gauge, d.i_gauge] = (d.cfg.gauge_offset_v * d.curvature_per_volt) ** 2
        Pi = d.Ti @ Pi @ d.Ti.T                           # to the model's modal basis
        C = d.Cm
        s0 = Pi @ C.T @ np.linalg.solve(C @ Pi @ C.T + d.R, np.asarray(y))
        if d.delay:            # the first sample has nothing older: it is this one
            s0 = np.concatenate([s0, np.asarray(y)])
        S = self.S
        for i in range(d.ns):
            S[i] = float(s0[i])
        out = d.O @ s0
        for o in range(N_OUT):
            S[self.io + o] = float(out[o])

    def _restart_hub_rate(self, strain_v: float, theta_dot: float) -> None:
        """The hub-rate observer (hub_rate_corner_rad_s) after a tick it did not integrate (the
        first sample, a gap step): from the filter's θ̇ and this sample's root curvature."""
        G = self._G0
        h = len(G) - TAIL
        if G[h + HUB] != 0.0:
            o = len(self.S) - 1 - HUB_STATE
            self.S[o] = theta_dot
            self.S[o + 1] = root_curvature(self.S, G, h, strain_v)

    def update(self, m: Measurement, t: float, dt: float) -> State:
        st = self.state
        st.t = t
        r = kalman_update(self.S, self._G0, m.theta, m.strain_v, m.theta_dot, m.z_tip, t, dt, self.u)
        if r[0] == 1.0:           # a regular tick: the step is done
            (_, st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot, st.nis, self.bias) = r
            return st
        return self._irregular(st, m, dt, r)

    def _irregular(self, st: State, m: Measurement, dt: float, r) -> State:
        """update() on a tick kalman_update left to Python: the first sample (prime), a
        measured step other than the period (its own matrices), a sensor NaN."""
        flag, y0, y1, y2 = r[0], r[1], r[2], r[3]   # the measurements in the design's sensor order
        if flag == 0.0:
            if self.primed and dt > 0.0:
                key = round(dt * self._per_period)
                G = self._G0 if key == STEP_RESOLUTION else self._matrices(max(key, 1))
                (st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0,
                 st.zpp0_dot, st.nis, self.bias) = kalman_step(self.S, G, y0, y1, y2, self.u)
                self._restart_hub_rate(m.strain_v, st.theta_dot)
                return st
            if not self.primed:
                self._prime([y0, y1, y2][:self.ny])
                self.S[PRIMED] = 1.0
            st.nis = math.nan
            io = self.io
            (st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0,
             st.zpp0_dot, self.bias) = _floats(self.S[io:io + 7])
            self._restart_hub_rate(m.strain_v, st.theta_dot)
        else:       # a sensor that should be there returned NaN: let the safety supervisor see it
            st.nis = math.nan
            st.theta = m.theta
            st.theta_dot = st.z_tip = st.z_tip_dot = st.zpp0 = st.zpp0_dot = math.nan
        return st
