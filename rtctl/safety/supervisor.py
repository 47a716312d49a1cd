"""The safety supervisor: the last stage before `plant.write`.

Every tick `limit(u, x, m, missed, dt)` returns the torque that may reach the
plant.  Limits that only shape the command (saturation, slew) clip; limits
that mean "this run must stop" *trip*: the supervisor latches a reason and
the tick, returns 0.0 from then on, and the loop stops — zero written,
`plant.safe_stop()`, close, record.  A NaN/inf never leaves `limit`.

Trip reasons (summary.json `stop_reason`; see docs/loop.md for what to do):

    nan_guard        non-finite command or state (controller/estimator blew up)
    theta_limit      hub angle outside [theta_min, theta_max]
    tip_limit        |z(L)| above tip_limit_m
    stale_sensor     sample sequence / time not advancing for stale_ticks reads
    time_backwards   a sample's time earlier than the previous sample's
    seq_backwards    a sample's sequence number below the previous one's
    theta_jump       the hub angle moved further in one step than the actuator can
                     move it (torque limit / hub inertia, with margin: a sensor spike,
                     a glitch, an encoder offset)
    plant_fault      the plant reported a stop reason (device error, lost data) or
                     refused a write
    overrun          max_consecutive_missed deadlines missed in a row
    record_failed    the record could not be written (disk full, I/O error, writer stuck)
    estimator_diverged  the model-based estimator's sensors disagree with its own
                     prediction for longer than its noise explains, or its input torque
                     bias d̂ leaves the bound the rig's disturbances allow (below), or the
                     gauge reads a scale of the root curvature the hub's motion implies
                     outside its bounds (rtctl.safety.gauge_scale)
    gauge_tip_limit  the tip bound on the strain gauge itself (its calibration, no model)
    chatter          the command reverses between the torque limits, or sits at
                     the limit, on too many ticks of a sliding window
    signal SIGINT    operator e-stop (Ctrl-C), likewise SIGTERM / SIGHUP (terminal
                     closed, SSH dropped) / SIGBREAK and the console-close event on Windows
"""

from __future__ import annotations

import math
import signal
import sys
import threading

from ..core import jit
from ..core.interfaces import StepKernel
from ..core.jit import Slot, kernel
from ..core.signals import Signal
from ..core.plant import StrainCalibration
from . import gauge_scale
from .gauge_scale import gauge_scale_step

_isfinite = math.isfinite
_INF = math.inf
_NAN = math.nan

# theta_jump: the measured second difference of θ may exceed the actuator's own
# (torque_limit / hub_inertia) dt² by this factor (the beam's root moment, sensor
# noise and estimator-free raw samples), plus an absolute floor for encoder
# quantisation (a few counts of even a coarse 1024-count encoder).
JUMP_MARGIN = 20.0
JUMP_FLOOR_RAD = 0.02

# estimator_diverged: each tick's normalised innovation counts at most this much in
# the moving mean (below); a right model exceeds it with probability e^(-NIS_CAP n_y/2)
# per tick (χ²(n_y)/n_y; 2e-9 for two sensors), and it only caps, never trips
NIS_CAP = 20.0

# Cross-checks that do not trust the estimator's model ([safety] keys, deploy/RUNBOOK.md).
#
# estimator_diverged.  A Kalman filter whose model is right has innovations
# e = y − C s⁻ that are white with covariance Σ = C P⁻ Cᵀ + R (its own design).
# The kernel returns ν_k = Σ_j e_j² / (Σ_jj + a_j²) / n_y (State.nis), with a_j the
# model error the supervisor allows: innovation_model_error × the prediction ŷ_j on
# each sensor but the encoder, innovation_theta_allowance_rad on the encoder (a
# reduced model of a real link: its error grows with the motion, not with the
# sensor's noise).  With a_j = 0 and a right model ν is χ²(n_y)/n_y, mean 1 (the
# allowances only lower it).  The supervisor keeps the exponentially weighted mean
# w_k = w + α (ν_k − w), α = 1/(innovation_window_s · rate), close to χ²(n)/n with
# n = n_y (2 − α)/α (the mean and variance of a weighted sum of independent
# χ²(n_y) terms), and trips when w exceeds innovation_bound.  Defaults (window
# 0.05 s, bound 4.5, 5 %, 0.01 rad), two sensors: n ≈ 200 at 1 kHz, ≈ 100 at 500 Hz,
# so a right model would false-alarm per tick with probability below
# scipy.stats.chi2.sf(4.5 n, n) ≈ 1e-45 at 500 Hz.  What decides the allowances is
# the shipped filters' model error, measured (docs/loop.md "Trip latencies"): the
# rotflex preset on its own simulated rig peaks at w = 0.02-0.06 (rest or 88 mm,
# 500 Hz or 1 kHz, faults on or off); EI or I 20 % off from 20 mm completes; EI 30 %
# off trips 0.25-0.40 s into the run, with the paper's faults or without (with a 10 %
# allowance EI 30 % stiff with faults took 0.69 s: the faults halve the torque, the
# link swings gently and the innovation stays within 10 % of the swing).  The
# emulated rig is further from the filter's model (the serial preset released from
# 88 mm: 4.28 at 10 %, a trip at 5 %), so serial-rotflex allows 20 % (2.75); a gauge
# read 0.3x trips it at 0.24-0.28 s on the hub angle.  EI 20 % off released from
# 88 mm, and EI 20 % soft with the paper's faults after ~5 s, do trip: each of those
# runs fails the study's criteria with the check off too (docs/loop.md).  The first
# innovation_grace_s (0.2 s) are not judged (w is kept): the steady-state Σ holds once
# the filter has forgotten its start.  A large ν_k must persist: each tick's ν counts
# at most NIS_CAP (a prediction that crosses zero has no model-error allowance, and
# one such tick on the emulated rig gives ν ≈ 250), so one tick adds at most α NIS_CAP
# (0.8 at 500 Hz) to w.
#
# gauge_tip_limit.  The tip bound on the gauge alone: z(L) ≈ (v − offset) ·
# curvature_per_volt · tip_per_curvature (the static tip-load shape, right for the
# first mode), first-order low-passed at gauge_tip_lowpass_hz (the higher modes
# bend the root far more per mm of tip), times gauge_tip_factor (how far low the
# calibration may read), against tip_limit_m.
#
# estimator_diverged on the bias (bias_limit_nm > 0).  A filter with modal process noise on
# every mode and an encoder it trusts little (docs/rig/serial-rotflex-bank-m3.toml) explains a
# wrong gauge with its own states: the innovation stays small. What it cannot hide is the torque
# it needs for that: the random-walk bias d̂ (the friction and faults the model lacks) carries the
# root moment a dead gauge no longer shows. |d̂| above bias_limit_nm (after innovation_grace_s)
# trips. Measured on that file's twin (docs/study.md "Rig effects the model leaves out"): |d̂|
# peaks at 0.006 N m on the robust set, 0.07 on envelope-20's draws, 0.11 on envelope-effects',
# and at 0.29-0.69 N m with a dead gauge (calibration x 0.01) from 88 mm.
#
# estimator_diverged on the gauge's scale (gauge_scale_min > 0; rtctl.safety.gauge_scale). The
# encoder predicts, through the link model alone, the root curvature the hub's motion bends the
# link by; the gauge regressed on it over the first second must read a scale within
# [gauge_scale_min, gauge_scale_max]. It catches the calibration the bias bound and the innovation
# miss when the filter explains the gauge away (a gauge read 0.3x: 0.27-0.34 from rest, a good
# gauge 0.63-1.65 over the serial twin's envelopes). Its state and parameters follow S_SIZE and
# G_SIZE in the buffers; sample_check steps it on every raw sample.
#
# chatter.  Two moving fractions of ticks (exponential window, chatter_window_s):
# ticks whose command is clipped at the torque limit, and of those the ones whose
# previous command had the other sign (a reversal: bang-bang between the limits).
# Updated only on ticks at the limit (the decay since the last one in one power),
# so a run that never saturates pays one compare.


# The supervisor's numeric state (S) and parameters (G): flat float64 buffers its two
# kernels work on, `sample_check` (check_sample's checks of the raw sample) and
# `limit_step` (limit's), which the methods below call and the fused tick calls
# in the same places (rtctl.loop.fused). NaN in S_SEQ / S_T: no sample yet.
(S_SEQ, S_T, S_TH1, S_TH2, S_DT1, S_STALE, S_MISSED, S_GAUGE, S_NIS_MEAN, S_NIS_PEAK, S_LAST,
 S_SAT, S_SLEW, S_LIMIT_FRAC, S_REV_FRAC, S_CHAT_K, S_REV_TICKS, S_LIMIT_PEAK, S_REV_PEAK,
 S_PRED, S_BOUND, S_BIAS_PEAK) = range(22)
S_SIZE = 22                     # (then the gauge-scale check's state, rtctl.safety.gauge_scale)
(G_LIMIT, G_THETA_MIN, G_THETA_MAX, G_TIP, G_SLEW, G_STALE, G_MISSED, G_JUMP, G_INNOV, G_NIS_A,
 G_NIS_FROM, G_GAUGE_ON, G_GAUGE_Q, G_GAUGE_B, G_GAUGE_C, G_CHAT_A, G_CHAT_Q, G_REV_BOUND,
 G_LIMIT_BOUND, G_BIAS, G_SCALE_S0, G_SCALE_G0) = range(22)
G_SIZE = 22                     # (then the gauge-scale check's parameters; G_SCALE_G0 = 0: off)

# what the kernels return: OK, OK_DONE (check_sample: a stale sample or a time that is not
# finite, nothing more checked), else the trip
OK, OK_DONE = 0.0, 1.0
# (sample_check's trips first, then limit_step's from T_NAN on: the fused tick tells them apart so)
TRIPS = ("", "", "overrun", "time_backwards", "seq_backwards", "stale_sensor", "gauge_tip_limit",
         "theta_jump", "estimator_diverged", "nan_guard", "theta_limit", "tip_limit", "estimator_diverged",
         "chatter", "chatter", "estimator_diverged")
(T_OVERRUN, T_TIME_BACK, T_SEQ_BACK, T_STALE, T_GAUGE, T_JUMP, T_SCALE, T_NAN, T_THETA, T_TIP, T_DIVERGED,
 T_REVERSAL, T_AT_LIMIT, T_BIAS) = (float(i) for i in range(2, 16))


@kernel("float64(float64[::1], float64[::1], float64, float64, float64, float64, float64, float64)")
def sample_check(S, G, seq, t, theta, strain_v, missed, tick):
    """check_sample's checks of one raw sample (after the flags it checks in Python):
    the missed deadlines in a row, sequence and time advancing, the gauge's own tip
    bound and its scale, the hub angle's jump. Returns OK, OK_DONE or the trip (S as of
    the trip)."""
    if missed != 0.0:
        r = S[S_MISSED] + missed
        S[S_MISSED] = r
        if r >= G[G_MISSED]:
            return T_OVERRUN
    else:
        S[S_MISSED] = 0.0
    seq0 = S[S_SEQ]
    t0 = S[S_T]
    # every tick but the first: sequence and time advanced (t finite); the
    # other cases (backwards, stale, a wrapped counter, t not finite) decide here
    if not (t0 == t0 and seq > seq0 and t0 < t and t < _INF):
        if t0 == t0 and t < t0:
            return T_TIME_BACK
        if seq0 == seq0 and seq < seq0 and seq0 - seq < 2147483648.0:   # (a 32-bit counter may wrap)
            return T_SEQ_BACK
        if seq == seq0 or (t0 == t0 and not t > t0):
            n = S[S_STALE] + 1.0
            S[S_STALE] = n
            if n >= G[G_STALE]:
                return T_STALE
            S[S_SEQ] = seq
            return OK_DONE
        if not math.isfinite(t):
            S[S_STALE] = 0.0
            S[S_SEQ] = seq
            return OK_DONE
    S[S_STALE] = 0.0
    S[S_SEQ] = seq
    S[S_T] = t
    dt = t - t0 if t0 == t0 else 0.0
    if G[G_GAUGE_ON] != 0.0:      # y <- (1 - a) y + a tip(v): the low-passed tip on the gauge
        y = G[G_GAUGE_Q] * S[S_GAUGE] + G[G_GAUGE_B] * strain_v - G[G_GAUGE_C]
        S[S_GAUGE] = y
        if y > G[G_TIP] or y < -G[G_TIP]:
            return T_GAUGE
    g0 = int(G[G_SCALE_G0])
    if g0 != 0 and gauge_scale_step(S, G, int(G[G_SCALE_S0]), g0, theta, strain_v, dt, tick) != 0.0:
        return T_SCALE
    if math.isfinite(theta):
        th1 = S[S_TH1]
        if th1 == th1 and dt > 0.0:
            # predicted from the last step's rate; what is left must be the
            # actuator's doing: |d2 theta| <= margin a_max dt max(dt, dt_prev) + floor
            dt1 = S[S_DT1]
            th2 = S[S_TH2]
            pred = th1 + ((th1 - th2) * dt / dt1 if th2 == th2 and dt1 > 0.0 else 0.0)
            bound = G[G_JUMP] * dt * (dt1 if dt1 > dt else dt) + JUMP_FLOOR_RAD
            if abs(theta - pred) > bound:
                S[S_PRED] = pred
                S[S_BOUND] = bound
                return T_JUMP
        S[S_TH2] = th1
        S[S_TH1] = theta
        S[S_DT1] = dt
    return OK


@kernel
def _at_limit(S, G, u, tick):
    """A tick clipped at the torque limit: the chatter fractions (decayed since the last
    such tick in one power); OK or the trip."""
    k = S[S_CHAT_K]
    decay = G[G_CHAT_Q] ** (tick - k) if tick > k else 1.0
    a = G[G_CHAT_A]
    S[S_CHAT_K] = tick
    f = S[S_LIMIT_FRAC] * decay + a
    S[S_LIMIT_FRAC] = f
    r = S[S_REV_FRAC] * decay
    if u * S[S_LAST] < 0.0:          # from the other sign: a reversal toward the other limit
        r += a
        S[S_REV_TICKS] += 1.0
    S[S_REV_FRAC] = r
    if f > S[S_LIMIT_PEAK]:
        S[S_LIMIT_PEAK] = f
    if r > S[S_REV_PEAK]:
        S[S_REV_PEAK] = r
    if r > G[G_REV_BOUND]:
        return T_REVERSAL
    if f > G[G_LIMIT_BOUND]:
        return T_AT_LIMIT
    return OK


@kernel("UniTuple(float64, 2)(float64[::1], float64[::1], float64, float64, float64, float64, float64, "
        "float64, float64, float64, float64)")
def limit_step(S, G, u, theta, theta_dot, z, zpp0, nis, bias, tick, dt):
    """limit's checks and shaping of command u in the estimate (theta, theta_dot, z(L),
    z''(0), nis, the input torque bias d̂; NaN: none): NaN guard, limits, the innovation's
    moving mean and the bias bound, saturation with the chatter fractions, slew. Returns
    (OK, the torque) or (the trip, 0)."""
    # one check for the common case (a sum of finite numbers is finite unless
    # it overflows; then the per-value checks decide)
    if not math.isfinite(u + theta + theta_dot + z + zpp0) and not (
            math.isfinite(u) and math.isfinite(theta) and math.isfinite(theta_dot) and math.isfinite(z)
            and math.isfinite(zpp0)):
        return T_NAN, 0.0
    if theta < G[G_THETA_MIN] or theta > G[G_THETA_MAX]:
        return T_THETA, 0.0
    if abs(z) > G[G_TIP]:
        return T_TIP, 0.0
    if nis >= 0.0:                  # a model-based estimate (NaN: none)
        if nis > NIS_CAP:           # one outlier tick weighs as much as NIS_CAP
            nis = NIS_CAP
        w = S[S_NIS_MEAN]
        w += G[G_NIS_A] * (nis - w)
        S[S_NIS_MEAN] = w
        if w > S[S_NIS_PEAK] and tick >= G[G_NIS_FROM]:   # (the bound: only on a new peak)
            S[S_NIS_PEAK] = w
            if w > G[G_INNOV]:
                return T_DIVERGED, 0.0
    b = abs(bias)                   # (NaN: no bias estimate, never above the bound)
    if b > S[S_BIAS_PEAK] and tick >= G[G_NIS_FROM]:   # as the innovation's: judged from the grace on
        S[S_BIAS_PEAK] = b
        if b > G[G_BIAS]:
            return T_BIAS, 0.0
    lim = G[G_LIMIT]
    if u > lim or u < -lim:
        u = lim if u > lim else -lim
        S[S_SAT] += 1.0
        c = _at_limit(S, G, u, tick)
        if c != OK:
            return c, 0.0
    if dt > 0.0:
        step = G[G_SLEW] * dt
        last = S[S_LAST]
        if u > last + step:
            u = last + step
            S[S_SLEW] += 1.0
        elif u < last - step:
            u = last - step
            S[S_SLEW] += 1.0
    S[S_LAST] = u
    return OK, u


class SafetySupervisor:
    """Saturation + slew shaping and latched trips."""

    # the record column of what limit() returns: what is commanded to the plant
    output = Signal("tau", "N m", "the command after safety limiting, written to the plant",
                    plot="/control", label="τ (after safety)")

    # the numeric state, in the kernels' buffer S
    last = Slot("_s", S_LAST)                    # last torque returned
    saturated_ticks = Slot("_s", S_SAT, int)
    slew_limited_ticks = Slot("_s", S_SLEW, int)
    nis_mean = Slot("_s", S_NIS_MEAN)            # estimator_diverged's moving mean (w)
    nis_peak = Slot("_s", S_NIS_PEAK)            # its largest value this run
    gauge_tip = Slot("_s", S_GAUGE)              # gauge_tip_limit's low-passed tip [m]
    limit_frac = Slot("_s", S_LIMIT_FRAC)        # chatter's moving fractions, as of tick S_CHAT_K
    reversal_frac = Slot("_s", S_REV_FRAC)
    reversal_ticks = Slot("_s", S_REV_TICKS, int)
    limit_frac_peak = Slot("_s", S_LIMIT_PEAK)
    reversal_frac_peak = Slot("_s", S_REV_PEAK)
    bias_peak = Slot("_s", S_BIAS_PEAK)          # the largest abs(d̂) the bias bound saw [N m]

    def __init__(self, cfg, plant_torque_limit_nm: float = math.inf, hub_inertia: float = math.nan,
                 rate_hz: float = math.nan, gauge: StrainCalibration | None = None, link_model=None):
        """Args:
            cfg: an `rtctl.run.config.SafetySection`.
            plant_torque_limit_nm: the plant's own torque limit (PlantInfo.torque_limit_nm).
            hub_inertia: [kg m²] from the plant (PlantInfo.hub_inertia; NaN: no theta_jump check).
            rate_hz: the loop rate (NaN: no estimator_diverged or chatter check).
            gauge: the strain gauge's calibration the estimator uses (None: no
                gauge_tip_limit check: the plant has no gauge, or the estimate is the
                sensors' own, not a model's).
            link_model: the estimator's reduced link model (rtctl.rig.modal.ModalModel), for
                the gauge-scale check (None: no check; it needs `gauge` too)."""
        lim = float(cfg.torque_limit_nm)
        if _isfinite(plant_torque_limit_nm) and plant_torque_limit_nm > 0.0:
            lim = min(lim, float(plant_torque_limit_nm))
        self.torque_limit = lim
        self.theta_min = float(cfg.theta_min)
        self.theta_max = float(cfg.theta_max)
        self.tip_limit = float(cfg.tip_limit_m)
        self.slew = float(cfg.slew_limit_nm_per_s)
        self.stale_ticks = int(cfg.stale_ticks)
        self.max_missed = int(cfg.max_consecutive_missed)
        # largest hub acceleration the actuator can produce [rad/s²] (inf: unknown → no check)
        self.accel_max = (lim / hub_inertia if _isfinite(hub_inertia) and hub_inertia > 0.0 and _isfinite(lim)
                          else math.inf)
        jump_gain = JUMP_MARGIN * self.accel_max      # the theta_jump bound's constant factor
        rated = _isfinite(rate_hz) and rate_hz > 0.0
        self.innovation_bound = float(cfg.innovation_bound) if rated and cfg.innovation_bound > 0.0 else _INF
        nis_a = min(1.0, 1.0 / (cfg.innovation_window_s * rate_hz)) if rated else 0.0
        self.innovation_window_s = float(cfg.innovation_window_s)
        # the steady-state Σ holds once the filter has forgotten its start (the prime's prior)
        nis_from = int(math.ceil(cfg.innovation_grace_s * rate_hz)) if rated else 0
        # gauge_tip_limit: the tip per gauge volt k and the low-pass factor a, folded into
        # y ← q y + b v − c (q = 1 − a, b = a k, c = a k offset); off without a gauge
        g = gauge
        k = (g.curvature_per_volt * g.tip_per_curvature * float(cfg.gauge_tip_factor)
             if g is not None and rated else 0.0)
        gauge_on = bool(k) and _isfinite(k)
        a = (1.0 - math.exp(-2.0 * math.pi * cfg.gauge_tip_lowpass_hz / rate_hz)) if gauge_on else 0.0
        gauge_q, gauge_b = 1.0 - a, a * k if gauge_on else 0.0
        gauge_c = a * k * g.offset_v if gauge_on else 0.0
        # chatter: per-tick weight of the moving fractions and their bounds (inf: off)
        chat_a = min(1.0, 1.0 / (cfg.chatter_window_s * rate_hz)) if rated else 0.0
        self.chatter_window_s = float(cfg.chatter_window_s)
        self.reversal_bound = (float(cfg.chatter_reversal_fraction)
                               if rated and cfg.chatter_reversal_fraction > 0.0 else _INF)
        self.limit_bound = float(cfg.chatter_limit_fraction) if rated and cfg.chatter_limit_fraction > 0.0 else _INF
        self.bias_limit = float(cfg.bias_limit_nm) if cfg.bias_limit_nm > 0.0 else _INF
        scale_on = (cfg.gauge_scale_min > 0.0 and g is not None and link_model is not None and rated
                    and link_model.r > 1)
        self.gauge_scale_bounds = (float(cfg.gauge_scale_min), float(cfg.gauge_scale_max) or _INF)
        self.gauge_scale_window_s = (float(cfg.gauge_scale_from_s), float(cfg.gauge_scale_until_s))
        self._gauge_on = gauge_on
        self._strain_in = gauge_on or scale_on        # check_sample hands the gauge's volts in
        G = [0.0] * G_SIZE
        G[G_LIMIT], G[G_THETA_MIN], G[G_THETA_MAX], G[G_TIP] = lim, self.theta_min, self.theta_max, self.tip_limit
        G[G_SLEW], G[G_STALE], G[G_MISSED], G[G_JUMP] = self.slew, self.stale_ticks, self.max_missed, jump_gain
        G[G_INNOV], G[G_NIS_A], G[G_NIS_FROM] = self.innovation_bound, nis_a, nis_from
        G[G_GAUGE_ON], G[G_GAUGE_Q], G[G_GAUGE_B], G[G_GAUGE_C] = gauge_on, gauge_q, gauge_b, gauge_c
        G[G_CHAT_A], G[G_CHAT_Q] = chat_a, 1.0 - chat_a
        G[G_REV_BOUND], G[G_LIMIT_BOUND], G[G_BIAS] = self.reversal_bound, self.limit_bound, self.bias_limit
        s_size = S_SIZE
        if scale_on:
            G[G_SCALE_S0], G[G_SCALE_G0] = S_SIZE, G_SIZE
            G += gauge_scale.parameters(link_model, rate_hz, g, *self.gauge_scale_bounds, *self.gauge_scale_window_s)
            s_size += gauge_scale.state_size(link_model)
        self._s_size = s_size
        self._g = jit.buffer(G)
        self._s = jit.buffer([0.0] * s_size)
        self.reset()

    def reset(self) -> None:
        self.tripped = False
        self.reason: str | None = None
        self.detail = ""
        self.trip_tick = -1
        S = self._s
        for i in range(self._s_size):
            S[i] = 0.0
        S[S_SEQ] = S[S_T] = S[S_TH1] = S[S_TH2] = _NAN   # no sample yet; the two previous raw hub angles
        self.estop: str | None = None   # set asynchronously (signal handler, record writer)
        self.estop_detail = "operator stop"

    def kernel(self) -> StepKernel | None:
        """`limit_step` (and, before the estimator, `sample_check`: `check`) on S and G,
        for the fused tick (rtctl.loop.fused; compiled kernels only)."""
        if not jit.ENABLED:
            return None
        return StepKernel(limit_step, self._s, self._g, self._rehome, check=sample_check)

    def _rehome(self, S, G) -> None:
        S[:] = self._s
        G[:] = self._g
        self._s, self._g = S, G

    def trip(self, reason: str, tick: int, detail: str = "") -> float:
        if not self.tripped:
            self.tripped = True
            self.reason = reason
            self.detail = detail
            self.trip_tick = tick
        self.last = 0.0
        return 0.0

    def request_stop(self, reason: str, detail: str = "operator stop") -> None:
        """Async-safe e-stop (only sets a flag; the loop acts on it next tick)."""
        if self.estop is None:
            self.estop_detail = detail
            self.estop = reason

    def check_sample(self, m, tick: int, missed: int, plant_stop: str | None) -> bool:
        """Per-tick checks of the raw sample and the pacing; True = still OK."""
        if self.tripped or self.estop is not None or plant_stop is not None:
            return self._refuse(tick, plant_stop)
        c = sample_check(self._s, self._g, m.seq, m.t, m.theta, m.strain_v if self._strain_in else _NAN,
                         missed, tick)
        if c > OK_DONE:
            self.sample_trip(c, m, tick)
            return False
        return True

    def _refuse(self, tick: int, plant_stop: str | None) -> bool:
        """check_sample after a trip, an e-stop request or a plant's stop reason."""
        if self.tripped:
            return False
        if self.estop is not None:
            self.trip(self.estop, tick, self.estop_detail)
        else:
            self.trip("plant_fault", tick, str(plant_stop))
        return False

    def sample_trip(self, c: float, m, tick: int) -> None:
        """The trip `sample_check` returned (c), latched with what it saw."""
        S = self._s
        seq, t = m.seq, m.t
        reason = TRIPS[int(c)]
        if c == T_OVERRUN:
            detail = f"{int(S[S_MISSED])} deadlines missed in a row"
        elif c == T_TIME_BACK:
            detail = f"sample time {t!r} s after {float(S[S_T])!r} s"
        elif c == T_SEQ_BACK:
            detail = f"sample sequence {seq} after {int(S[S_SEQ])}"
        elif c == T_STALE:
            detail = f"sample seq {seq} / t {t!r} not advancing for {int(S[S_STALE])} reads"
        elif c == T_GAUGE:
            y = float(S[S_GAUGE])
            detail = (f"the strain gauge reads a tip of {abs(y) * 1e3:.1f} mm (through its calibration) > "
                      f"tip_limit_m {self.tip_limit * 1e3:g} mm, whatever the estimate says")
        elif c == T_SCALE:
            lo, hi = self.gauge_scale_bounds
            detail = (f"the strain gauge reads {self.gauge_scale:.2f} x the root curvature the hub's motion "
                      f"implies through the link model (bounds {lo:g} .. {hi:g}): check the gauge's "
                      "calibration ([estimator] curvature_per_volt, `rtctl calibrate`) and its amplifier gain")
        else:
            th, th1, pred, bound = m.theta, float(S[S_TH1]), float(S[S_PRED]), float(S[S_BOUND])
            detail = (f"hub angle {th:.4f} rad, {th - pred:+.4f} rad from where the last step led "
                      f"({th1:.4f} rad); the actuator can move it {bound:.4f} rad at most")
        self.trip(reason, tick, detail)

    def limit(self, u: float, x, tick: int, dt: float, bias: float = _NAN) -> float:
        """Torque allowed to reach the plant for command `u` in state `x` (`bias`: the
        estimator's input torque bias d̂, NaN if it has none)."""
        if self.tripped:
            return 0.0
        c, tau = limit_step(self._s, self._g, u, x.theta, x.theta_dot, x.z_tip, x.zpp0, x.nis, bias, tick, dt)
        if c != OK:
            return self.limit_trip(c, u, x, tick)
        return tau

    def limit_trip(self, c: float, u: float, x, tick: int) -> float:
        """The trip `limit_step` returned (c) for command u in state x, latched: 0."""
        reason = TRIPS[int(c)]
        theta, z = x.theta, x.z_tip
        if c == T_NAN:
            detail = f"u={u!r} theta={theta!r} theta_dot={x.theta_dot!r} z_tip={z!r} zpp0={x.zpp0!r}"
        elif c == T_THETA:
            detail = f"theta={theta:.4f} rad outside [{self.theta_min:g}, {self.theta_max:g}]"
        elif c == T_TIP:
            detail = f"|z(L)|={abs(z):.4f} m > {self.tip_limit:g} m"
        elif c == T_DIVERGED:
            detail = (f"the estimator's sensors disagree with its model: normalised innovation "
                      f"{self.nis_mean:.3g} x its own covariance over {self.innovation_window_s:g} s "
                      f"(bound {self.innovation_bound:g}); estimate theta {x.theta:+.4f} rad vs encoder "
                      f"{float(self._s[S_TH1]):+.4f} rad, z''(0) {x.zpp0:+.4g} 1/m; check the rig file, the gauge "
                      "calibration (its zero: `rtctl calibrate`, or [estimator.kalman] gauge_offset_v), the delay")
        elif c == T_BIAS:
            detail = (f"the estimator needs an input torque bias of {float(self._s[S_BIAS_PEAK]):.3f} N m "
                      f"(bias_limit_nm {self.bias_limit:g}) to explain the sensors: a dead or mis-calibrated "
                      "gauge (check it: `rtctl calibrate`), a rig far off its model, or a fault larger than "
                      "the limit allows")
        elif c == T_REVERSAL:
            r = self.reversal_frac
            detail = (f"the command reversed between the {self.torque_limit:g} N m limits on "
                      f"{100.0 * r:.1f} % of ticks over {self.chatter_window_s:g} s (bound "
                      f"{100.0 * self.reversal_bound:g} %): bang-bang; gains too stiff for "
                      "the rig or a diverged estimate")
        else:
            f = self.limit_frac
            detail = (f"the command sat at the {self.torque_limit:g} N m limit on "
                      f"{100.0 * f:.1f} % of ticks over {self.chatter_window_s:g} s (bound "
                      f"{100.0 * self.limit_bound:g} %)")
        return self.trip(reason, tick, detail)

    def summary(self) -> dict:
        return {"tripped": self.tripped, "reason": self.reason, "detail": self.detail,
                "tick": self.trip_tick, "torque_limit_nm": self.torque_limit,
                "saturated_ticks": self.saturated_ticks, "slew_limited_ticks": self.slew_limited_ticks,
                "reversal_ticks": self.reversal_ticks,
                "limit_fraction_peak": self.limit_frac_peak, "reversal_fraction_peak": self.reversal_frac_peak,
                "innovation_mean_peak": self.nis_peak, "gauge_tip_last_m": self.gauge_tip,
                "bias_peak_nm": self.bias_peak, "gauge_scale": self.gauge_scale,
                "gauge_scale_range": self.gauge_scale_range}

    def _scale_at(self, slot: int) -> float:
        """The gauge-scale check's state `slot` (gauge_scale.X_*), NaN while the check is off or
        has seen no sample."""
        if not int(self._g[G_SCALE_G0]):
            return _NAN
        s0 = int(self._g[G_SCALE_S0])
        return float(self._s[s0 + slot]) if self._s[s0 + gauge_scale.X_INIT] else _NAN

    @property
    def gauge_scale(self) -> float:
        """The gauge's scale over what the hub's motion implies, as last judged (NaN: the
        check is off or has not judged yet)."""
        return self._scale_at(gauge_scale.X_S)

    @property
    def gauge_scale_range(self) -> list[float]:
        """The lowest and highest scale judged this run ([NaN, NaN]: none)."""
        lo, hi = self._scale_at(gauge_scale.X_MIN), self._scale_at(gauge_scale.X_MAX)
        return [lo, hi] if lo <= hi else [_NAN, _NAN]


STOP_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP", "SIGBREAK"))
                     if s is not None)
CONSOLE_CLOSE_GRACE_S = 4.5   # Windows ends the process ~5 s after a console-close event


class SignalStop:
    """Route SIGINT/SIGTERM/SIGHUP (and SIGBREAK + the console-close event on
    Windows) to `supervisor.request_stop` for the duration of a `with` block
    (main thread only), then restore.

    The first signal stops the loop safely (the next tick trips). `hurry()`
    becomes true on a second signal, or on any signal once `shutting_down()`
    was called: the runner then stops waiting for helpers (the telemetry
    process) and only finishes the record."""

    def __init__(self, supervisor: SafetySupervisor, enabled: bool = True):
        self.sup = supervisor
        self.enabled = enabled
        self.count = 0
        self._late = False
        self._down = False
        self._old: dict = {}
        self._console = None
        self.done = threading.Event()      # set on exit: the console-close handler may return

    def _handler(self, signum, frame) -> None:
        self.count += 1
        if self._down:
            self._late = True
        self.sup.request_stop(f"signal {signal.Signals(signum).name}")

    def shutting_down(self) -> None:
        self._down = True

    def hurry(self) -> bool:
        return self.count >= 2 or self._late

    def __enter__(self) -> "SignalStop":
        if self.enabled:
            for s in STOP_SIGNALS:
                try:
                    self._old[s] = signal.signal(s, self._handler)
                except (ValueError, OSError):   # not the main thread / not supported
                    pass
            if sys.platform == "win32":
                self._console = _install_console_close(self)
        return self

    def __exit__(self, *exc) -> None:
        self.done.set()
        for s, old in self._old.items():
            try:
                signal.signal(s, old)
            except (ValueError, OSError):
                pass
        self._old.clear()
        if self._console is not None:
            _remove_console_close(self._console)
            self._console = None


def _install_console_close(stop: SignalStop):
    """Windows: closing the console window (CTRL_CLOSE_EVENT), logoff and
    shutdown end the process ~5 s after the event, whatever Python does. The
    handler runs on its own thread: request the safe stop, then hold the
    process until the record is finished (`stop.done`) or the grace is over."""
    try:
        import ctypes
        from ctypes import wintypes

        kernel32 = ctypes.windll.kernel32
        HANDLER = ctypes.WINFUNCTYPE(wintypes.BOOL, wintypes.DWORD)
        CLOSE_EVENTS = {2: "console closed", 5: "logoff", 6: "shutdown"}

        def on_event(kind):
            if kind not in CLOSE_EVENTS:
                return False            # Ctrl-C / Ctrl-Break: Python's own SIGINT/SIGBREAK
            stop.count += 1
            stop.sup.request_stop("signal SIGHUP", f"Windows {CLOSE_EVENTS[kind]}")
            stop.done.wait(CONSOLE_CLOSE_GRACE_S)
            return True

        fn = HANDLER(on_event)
        if not kernel32.SetConsoleCtrlHandler(fn, True):
            return None
        return fn                       # keep a reference: the callback must stay alive
    except Exception:   # noqa: BLE001 - no console / no ctypes: signals still work
        return None


def _remove_console_close(fn) -> None:
    try:
        import ctypes
        ctypes.windll.kernel32.SetConsoleCtrlHandler(fn, False)
    except Exception:   # noqa: BLE001
        pass
