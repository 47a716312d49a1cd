"""A bank of Kalman filters on the link's stiffness: `[estimator.kalman] stiffness_bank`.

The steady-state filter (rtctl.estimation.kalman) tolerates a link error on one
side only: a filter whose third mode sits ≥ 1.5 % above the link's (its EI ≥ 3 %
stiffer) destabilises that mode through the controller, one a few % below does
not (docs/study.md "Robust presets"). With `stiffness_bank = [s_1, …, s_K]`
(ascending) K such filters run side by side on the same samples and input, the
k-th designed offline for the link's EI × s_k (the same KalmanDesign, nothing
else changed), and the controller is fed by one of them (multiple-model
estimation):

    q_k = e_kᵀ Σ_k⁻¹ e_k + ln det Σ_k       −2 ln N(e_k; 0, Σ_k) + const, this tick
    L_k ← λ L_k + (1 − λ) q_k               λ = exp(−h/τ), τ = stiffness_bank_window_s

(e_k the k-th filter's innovation y − C s⁻, Σ_k = C P⁻ Cᵀ + R its own steady-state
innovation covariance). The likeliest model is b = argmin L; the selection moves
to b − softer (`stiffness_bank_softer` scales softer, the tolerated side)
only when L_b is below the selected model's L by `stiffness_bank_hysteresis`,
so noise at rest, where every model explains the samples alike, does not make
it chatter. It starts on the scale nearest 1 (minus `softer`). Every filter runs
every tick, so a model selected later has its own converged state: nothing is
re-initialised when the selection moves.

The State's `nis` (what the safety supervisor's estimator_diverged watches) is
the selected filter's own, so a right model does not trip it.

One compiled kernel (`bank_update`, the signature of `kalman_update`, so the
fused tick of rtctl.loop.fused takes it as it takes the single filter) over
two slabs: each filter's kalman_update buffers are views of them, so the
filters' own Python paths (prime, gap steps, a sensor NaN) work on the same
memory. The slabs are numpy arrays with or without numba (slices are views).

    S = [L (K) | nis (K) | selected | switches | filter 0's S | filter 1's S | …]
    G = [K, λ, hysteresis, softer | per filter: S from, S to, G from, G to (4) |
         Σ⁻¹ (9, zero-padded to 3×3) | ln det Σ (1) | scale (1) | filter 0's G | …]
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..core import jit
from ..core.errors import ConfigError
from ..core.interfaces import StepKernel
from ..core.signals import Signal
from ..core.state import STATE_SIGNALS, State
from ..core.plant import Measurement, PlantInfo
from ..rig import load_rig
from .kalman import WHERE, KalmanEstimator, clear_state, innovations, kalman_update, measurements

SEARCHES = ("likeliest", "neighbour")   # stiffness_bank_search
HEAD = 5                      # G: K, λ, hysteresis, softer, search (0 likeliest, 1 neighbour)
PER = 4 + 9 + 1 + 1           # G per filter: its S and G ranges, Σ⁻¹, ln det Σ, scale
SCRATCH = 2                   # S after L and nis: the likeliest model's index, the number of moves


@jit.kernel("UniTuple(float64, 9)(float64[::1], float64[::1], float64, float64, float64, float64, "
            "float64, float64, float64)")
def bank_update(S, G, theta, strain_v, theta_dot, z_tip, t, dt, u):
    """The bank's tick: each filter's kalman_update on its views, each one's innovation
    log-likelihood into its moving mean, the selection, and the selected filter's
    outputs (the return of kalman_update). A tick kalman_update leaves to Python
    (prime, a gap step, a NaN: the same for every filter, they see the same sample and
    step) returns filter 0's flag before any filter has moved."""
    K = int(G[0])
    lam = G[1]
    for k in range(K):
        o = HEAD + PER * k
        Sk = S[int(G[o]):int(G[o + 1])]
        Gk = G[int(G[o + 2]):int(G[o + 3])]
        r = kalman_update(Sk, Gk, theta, strain_v, theta_dot, z_tip, t, dt, u)
        if r[0] != 1.0:
            return r
        S[K + k] = r[7]
        # this filter's innovation e = y − C s⁻
        e0, e1, e2 = innovations(Sk, Gk, *measurements(Gk, theta, strain_v, theta_dot))
        w = o + 4                     # Σ⁻¹, row-major 3×3 (zero outside ny × ny)
        q = (e0 * (G[w] * e0 + G[w + 1] * e1 + G[w + 2] * e2)
             + e1 * (G[w + 3] * e0 + G[w + 4] * e1 + G[w + 5] * e2)
             + e2 * (G[w + 6] * e0 + G[w + 7] * e1 + G[w + 8] * e2) + G[w + 9])
        S[k] = lam * S[k] + (1.0 - lam) * q
    isel = 2 * K
    j = int(S[isel])                  # the model tracked as the likeliest
    hyst = G[2]
    if G[4] == 0.0:                   # "likeliest": the bank's best, wherever it is
        best = 0
        for k in range(1, K):
            if S[k] < S[best]:
                best = k
        move = best if S[best] < S[j] - hyst else j
    else:                             # "neighbour": one scale at a time, down the likelihood
        move = j
        if j > 0 and S[j - 1] < S[j] - hyst:
            move = j - 1
        if j < K - 1 and S[j + 1] < S[move] - hyst:
            move = j + 1
    if move != j:
        j = move
        S[isel] = j
        S[isel + 1] += 1.0
    sel = max(j - int(G[3]), 0)       # fed back: `softer` scales below it
    o = HEAD + PER * sel
    Ss = S[int(G[o]):int(G[o + 1])]
    io = 2 * int(G[int(G[o + 2])])
    # the supervisor's statistic: the likeliest model's (the bank explains the sensors)
    return 1.0, Ss[io], Ss[io + 1], Ss[io + 2], Ss[io + 3], Ss[io + 4], Ss[io + 5], S[K + j], Ss[io + 6]


def estimator(cfg, info: PlantInfo, rate_hz: float):
    """The estimator `kalman` of rtctl.core.registry: one filter, or the bank when
    `[estimator.kalman] stiffness_bank` lists scales."""
    if cfg.kalman.stiffness_bank:
        return KalmanBank(cfg, info, rate_hz)
    return KalmanEstimator(cfg, info, rate_hz)


class KalmanBank:
    """The `Estimator` interface over K KalmanEstimators on EI × s_k (module doc)."""

    wants_input = True
    model_based = True
    required_sensors = KalmanEstimator.required_sensors
    state_signals = STATE_SIGNALS
    signals = KalmanEstimator.signals + (
        Signal("ei_scale_hat", "1", "the stiffness bank's selected EI scale (its filter feeds the controller)",
               attr="ei_scale", plot="/estimator/bank", label="EI scale (bank)"),)
    OUTPUTS = KalmanEstimator.OUTPUTS

    def __init__(self, cfg, info: PlantInfo, rate_hz: float):
        kc = cfg.kalman
        scales = tuple(float(s) for s in kc.stiffness_bank)
        if any(not (s > 0.0 and math.isfinite(s)) for s in scales) or list(scales) != sorted(set(scales)):
            raise ConfigError(f"{WHERE}.stiffness_bank = {list(scales)}: the EI scales must be positive, "
                              "distinct and ascending, e.g. [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2]")
        base = kc if kc.EI is not None else kc.for_rig(load_rig())
        one = dataclasses.replace(base, stiffness_bank=())
        self.scales = scales
        self.filters = [KalmanEstimator(dataclasses.replace(
            cfg, kalman=one if s == 1.0 else dataclasses.replace(one, EI=base.EI * s)), info, rate_hz)
            for s in scales]
        nominal = min(range(len(scales)), key=lambda k: (abs(math.log(scales[k])), k))
        self.start = nominal
        self.design = self.filters[nominal].design      # the rig's model (`rtctl margins`, the docs)
        self.cal = self.filters[0].cal
        self.period = 1.0 / float(rate_hz)
        lam = math.exp(-self.period / kc.stiffness_bank_window_s)
        self.softer = kc.stiffness_bank_softer
        self._build_slabs(lam, kc.stiffness_bank_hysteresis, kc.stiffness_bank_softer,
                          SEARCHES.index(kc.stiffness_bank_search))
        self.state = State()
        self.u = 0.0
        self.bias = 0.0
        d = self.design
        self.sources = {"state": f"{len(scales)} filters on EI x {', '.join(f'{s:g}' for s in scales)}, "
                                 f"the likeliest fed back; each: {d.describe()}",
                        "input": self.filters[0].sources["input"]}

    def _build_slabs(self, lam: float, hysteresis: float, softer: int, search: int) -> None:
        K = len(self.filters)
        s_sizes = [len(f.S) for f in self.filters]
        g_sizes = [len(f._G0) for f in self.filters]
        S = np.zeros(2 * K + SCRATCH + sum(s_sizes))
        G = np.zeros(HEAD + PER * K + sum(g_sizes))
        G[:HEAD] = (K, lam, hysteresis, softer, search)
        s0, g0 = 2 * K + SCRATCH, HEAD + PER * K
        for k, f in enumerate(self.filters):
            o = HEAD + PER * k
            d = f.design
            Sig = d.innovation_covariance(self.period, self.period)
            Si = np.zeros((3, 3))
            Si[:d.ny, :d.ny] = np.linalg.inv(Sig)
            G[o:o + 4] = (s0, s0 + s_sizes[k], g0, g0 + g_sizes[k])
            G[o + 4:o + 13] = Si.ravel()
            G[o + 13] = np.linalg.slogdet(Sig)[1]
            G[o + 14] = self.scales[k]
            S[s0:s0 + s_sizes[k]] = f.S
            G[g0:g0 + g_sizes[k]] = f._G0
            s0 += s_sizes[k]
            g0 += g_sizes[k]
        S[2 * K] = self.start
        self.S, self.G = S, G
        self._rehome(S, G)

    def _rehome(self, S, G) -> None:
        """Onto the given slabs (the fused call's views, or this bank's own): every filter
        onto its views of them."""
        if S is not self.S:
            S[:] = self.S
            G[:] = self.G
        self.S, self.G = S, G
        for k, f in enumerate(self.filters):
            o = HEAD + PER * k
            f._rehome(S[int(G[o]):int(G[o + 1])], G[int(G[o + 2]):int(G[o + 3])])

    def kernel(self) -> StepKernel | None:
        return StepKernel(bank_update, self.S, self.G, self._rehome) if jit.ENABLED else None

    # -- what the loop and the record read ------------------------------------------
    @property
    def likeliest(self) -> int:
        """The model tracked as the likeliest (its nis is the State's)."""
        return int(self.S[2 * len(self.filters)])

    @property
    def selected(self) -> int:
        """The model fed back: `softer` scales below the likeliest."""
        return max(self.likeliest - self.softer, 0)

    @property
    def switches(self) -> int:
        """How often the selection moved since reset."""
        return int(self.S[2 * len(self.filters) + 1])

    @property
    def ei_scale(self) -> float:
        return self.scales[self.selected]

    @property
    def likelihoods(self) -> np.ndarray:
        """Each filter's moving mean of −2 ln N(e; 0, Σ) per tick (lower: likelier)."""
        return np.array(self.S[:len(self.filters)])

    @property
    def primed(self) -> bool:
        return self.filters[0].primed

    @property
    def ns(self) -> int:
        return self.filters[0].ns

    @property
    def ny(self) -> int:
        return self.filters[0].ny

    def allow_model_error(self, relative: float, theta_rad: float = 0.0) -> None:
        """Each filter's (KalmanEstimator.allow_model_error): the supervisor's statistic
        is the selected filter's nis, with the same allowance as one filter's."""
        for f in self.filters:
            f.allow_model_error(relative, theta_rad)

    def reset(self) -> None:
        for f in self.filters:
            f.reset()
        K = len(self.filters)
        self.S[:2 * K] = 0.0
        self.S[2 * K] = self.start
        self.S[2 * K + 1] = 0.0
        self.u = 0.0
        self.bias = 0.0
        clear_state(self.state)

    def input(self, applied) -> None:
        self.u = applied.volts if self.filters[0].use_volts else applied.torque_nm
        for f in self.filters:
            f.u = self.u

    def update(self, m: Measurement, t: float, dt: float) -> State:
        st = self.state
        st.t = t
        r = bank_update(self.S, self.G, m.theta, m.strain_v, m.theta_dot, m.z_tip, t, dt, self.u)
        if r[0] == 1.0:
            (_, st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot, st.nis, self.bias) = r
            return st
        # prime, a gap step or a NaN: each filter's own Python path; the likelihoods wait
        for f in self.filters:
            f.u = self.u
            f.update(m, t, dt)
        x = self.filters[self.selected]
        y = x.state
        (st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot) = (
            y.theta, y.theta_dot, y.z_tip, y.z_tip_dot, y.zpp0, y.zpp0_dot)
        st.nis = self.filters[self.likeliest].state.nis
        if r[0] == 0.0:               # a NaN leaves d̂ as it was, as one filter does
            self.bias = x.bias
        return st
