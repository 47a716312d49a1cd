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

`stiffness_bank_fed_back` chooses the filter fed back: "softer" (the above),
"below" (the stiffest scale at or below ŝ + `stiffness_bank_tolerance`, ŝ the
vertex of the parabola through the tracked model's L and its neighbours', where
its curvature exceeds the hysteresis: `below`), or "nominal" (the scale nearest 1
while it is the likeliest, else as "softer"); docs/study.md "The bank's remaining
misses".

The State's `nis` (what the safety supervisor's estimator_diverged watches) is
the likeliest filter's own, so a right model does not trip it.

One compiled kernel (`bank_update`, the signature of `kalman_update`, so the
fused tick of rtctl.loop.fused takes it as it takes the single filter) over
two slabs: each filter's kalman_update buffers are views of them, so the
filters' own Python paths (prime, gap steps, a sensor NaN) work on the same
memory. The slabs are numpy arrays with or without numba (slices are views).

A moving window (`stiffness_bank_active = N`, odd, ≤ K; 0 = off, every filter runs): only
the N consecutive filters w0 … w0 + N − 1 run each tick, the search, the likelihoods and
the fed-back choice work inside them, and while the tracked model is off the window's centre
the window shifts by one filter a tick toward it (shifting only once it reaches the edge walks
too slowly: a link at EI × 0.95 tripped estimator_diverged at 0.29 s feeding back
0.98875; docs/study.md). The filter entering is started from the neighbour it enters beside:
its state mapped through the two designs' modal bases,

    s_new = T_new⁻¹ T_old s_old          (the same Craig–Bampton coordinates p = (θ, η))

(the delayed-sample states, the outputs, the hub-rate observer and the primed flag copied;
its prediction s⁻ is scratch, rewritten by its next step),
and its likelihood mean and nis the neighbour's, so it takes over only when its own
innovations earn it (the hysteresis). The filters outside the window keep the state
they left with. One filter a tick is too slow for a link far from the window's start (a
link 9 % stiff trips estimator_diverged at 0.2 s, when the check's grace ends, the window
2.75 % on its way), so `stiffness_bank_scouts = M` adds M filters spread evenly over the
grid (its ends included) that run every tick with their own state, as in the full bank: a
scout outside the window likelier than the tracked model by the hysteresis takes the
window there (re-centred on it, its other filters entering from the scout the same way),
and the walk does the rest. A scout inside the window is one of its filters; a window
passing over it does not restart it. Every filter is designed offline when the bank is
built (fine grids: a 0.125 % step holds filters with ~200 times less mode noise,
docs/study.md "A moving window on the fine grid"). With the window off (or N = K) the
kernel's arithmetic is the full bank's to the bit.

Loud filters (`stiffness_bank_loud = [s_1, …]`, off by default): filters with the mode noise
`stiffness_bank_loud_mode_noise` (a one-filter preset's, ~200 times the fine grid's) appended after
the grid, running every tick, never in the window. Quiet filters keep an encoder count from
kicking the torque, but each holds only ±0.1 % of EI and nothing it does not model (the hub's
inertia, the gauge's gain, a link off the grid); a loud one holds ±3 % and absorbs the rest.
The loud filters share one noise, so their likelihoods compare among themselves: their likeliest,
when it is not the loud filter nearest the window's tracked scale and beats that one by the jump
margin, takes the window to the grid filter nearest it (entering from it, as from a scout; not
when the window holds that filter already). A quiet and a loud likelihood do not compare (the
quiet ln det Σ is ~10 lower on rotflex: the quiet filter stays likelier until the supervisor has
nearly tripped on it), so what is fed back follows the supervisor's statistic: each filter's mean
normalised innovation r = (L − ln det Σ)/n_y. The loud likeliest is fed back while the tracked
quiet filter's r is over `stiffness_bank_loud_enter` and over the loud one's, until it is under
`stiffness_bank_loud_leave`; while fed back it moves one loud scale at a time by the hysteresis,
or to the loud likeliest when that one beats it by the jump margin. Before the loud likelihoods
have evidence (their likeliest beats the loud filter nearest the window by less than the jump
margin), the first one fed back is the loud scale just softer than that nearest one (a filter
tolerates a link stiffer than its model, above): their ln det Σ alone would pick the softest.
With loud filters every L starts at ln det Σ + n_y (r = 1, a right model; without them at 0, as
before), and the State's nis is the fed-back filter's.

    S = [L (K) | nis (K) | likeliest | switches | fed back | window start | window shifts |
         window jumps | the loud filter fed back (0: none) | filter 0's S | filter 1's S | … | scratch for the maps (n)]
    G = [K, λ, hysteresis, softer, search, fed back, tolerance, nominal, window size N, mapped states n,
         scouts M, where their indices start, jump margin, grid size Kq, loud enter, loud leave |
         per filter: S from, S to, G from, G to (4) | Σ⁻¹ (9, zero-padded to 3×3) | ln det Σ (1) |
         scale (1) | where its T and T⁻¹ start, scout (3) | the nearest of the other kind (1) |
         filter 0's G | … | T_0, T_0⁻¹, T_1, … (n × n each, row-major) | the scouts' indices (M)]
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
from .kalman import WHERE, KalmanEstimator, clear_state, other_outputs, regular_tick

SEARCHES = ("likeliest", "neighbour")   # stiffness_bank_search
FED_BACK = ("softer", "below", "nominal")   # stiffness_bank_fed_back
HEAD = 16                     # G: K, λ, hysteresis, softer, search (0 likeliest, 1 neighbour),
                              # fed back (0 softer, 1 below, 2 nominal), tolerance, the nominal's index,
                              # the window's size N (K when off), the states a map carries (0 when off),
                              # the number of scouts, where their indices start, a jump's margin, the
                              # grid's filters Kq (the loud ones are Kq … K − 1), the margins by which a
                              # loud filter takes the feedback and gives it back
PER = 4 + 9 + 1 + 1 + 3 + 1   # G per filter: its S and G ranges, Σ⁻¹, ln det Σ, scale, where its T and
                              # T⁻¹ start (n × n, row-major), 1 if it is a scout (or loud), and with loud
                              # filters the nearest filter of the other kind (grid ↔ loud)
SCRATCH = 7                   # S after L and nis: the likeliest model's index, the number of moves, the fed
                              # back's, the window's first filter, the number of window shifts, of jumps,
                              # the loud filter tracked while one is fed back (0 while none is)


@jit.kernel("int64(float64[::1], float64[::1], int64, int64, int64, float64)")
def below(S, G, lo, hi, j, hyst):
    """`stiffness_bank_fed_back = "below"`: the stiffest model at or below the link's
    stiffness, among the running filters lo … hi − 1 (the window; 0 … K − 1 without one).
    The scale ŝ is the minimum of the parabola through the tracked model's
    mean −2 ln-likelihood and its neighbours' (only where that curvature exceeds the
    hysteresis: at rest every model explains the samples alike and the parabola is
    noise, so ŝ is the tracked scale); fed back is the largest s_k ≤ ŝ + tolerance."""
    sj = G[HEAD + PER * j + 14]
    s_hat = sj
    if lo < j < hi - 1:
        lo_, mid, hi_ = S[j - 1], S[j], S[j + 1]
        curv = lo_ - 2.0 * mid + hi_
        if curv > hyst:
            u = 0.5 * (lo_ - hi_) / curv           # the vertex, in steps from model j
            u = min(max(u, -1.0), 1.0)
            if u < 0.0:
                s_hat = sj + u * (sj - G[HEAD + PER * (j - 1) + 14])
            else:
                s_hat = sj + u * (G[HEAD + PER * (j + 1) + 14] - sj)
    top = s_hat + G[6]
    k = j + 1 if j < hi - 1 else j
    while k > lo and G[HEAD + PER * k + 14] > top:
        k -= 1
    return k


@jit.inline
def matvec(S, G, m, src, dst, n):
    """S[dst:dst + n] = M S[src:src + n], M the n × n matrix at G[m] (row-major)."""
    for i in range(n):
        acc = 0.0
        for q in range(n):
            acc += G[m + i * n + q] * S[src + q]
        S[dst + i] = acc


@jit.kernel("void(float64[::1], float64[::1], int64, int64)")
def enter(S, G, k, nb):
    """Filter k enters the window from the running filter nb (its neighbour on a walk, the
    scout on a jump): its state s = T_k⁻¹ T_nb s_nb on the first n states (the modal
    coordinates; the delayed samples after them are sensor values, copied), its outputs,
    hub-rate state and primed flag nb's (the same physical quantities; its next step
    recomputes them), its likelihood mean and nis nb's. A scout keeps its own (it runs)."""
    K = int(G[0])
    n = int(G[9])
    o = HEAD + PER * k
    if G[o + 17] == 1.0:
        return
    on = HEAD + PER * nb
    a, b = int(G[o]), int(G[o + 1])
    c = int(G[on])
    ns = int(G[int(G[o + 2])])
    x = len(S) - n                    # scratch: the Craig–Bampton state T_nb s_nb
    matvec(S, G, int(G[on + 15]), c, x, n)
    matvec(S, G, int(G[o + 16]), x, a, n)
    for i in range(n, ns):
        S[a + i] = S[c + i]
    for i in range(2 * ns, b - a):       # outputs, the hub-rate observer, the primed flag
        S[a + i] = S[c + i]
    S[k] = S[nb]
    S[K + k] = S[K + nb]


@jit.inline
def filter_tick(S, G, k, K, lam, theta, strain_v, theta_dot, dt, u):
    """Filter k's regular_tick on its views (its output block only as far as its own next tick
    needs it: `complete` does the rest for the one fed back), its nis, and its innovation's
    −2 ln-likelihood into its moving mean; regular_tick's flag."""
    o = HEAD + PER * k
    Sk = S[int(G[o]):int(G[o + 1])]
    Gk = G[int(G[o + 2]):int(G[o + 3])]
    r = regular_tick(Sk, Gk, theta, strain_v, theta_dot, dt, u, False)
    if r[0] != 1.0:
        return r
    e0, e1, e2 = r[1], r[2], r[3]
    S[K + k] = r[4]
    w = o + 4                     # Σ⁻¹, row-major 3×3 (zero outside ny × ny)
    q = (e0 * (G[w] * e0 + G[w + 1] * e1 + G[w + 2] * e2)
         + e1 * (G[w + 3] * e0 + G[w + 4] * e1 + G[w + 5] * e2)
         + e2 * (G[w + 6] * e0 + G[w + 7] * e1 + G[w + 8] * e2) + G[w + 9])
    S[k] = lam * S[k] + (1.0 - lam) * q
    return r


@jit.inline
def complete(S, G, k):
    """The rest of filter k's output block after its filter_tick (θ, z(L), ż(L), z''(0), ż''(0)):
    what the loop reads from the filter fed back, and what a filter entering from it copies."""
    o = HEAD + PER * k
    other_outputs(S[int(G[o]):int(G[o + 1])], G[int(G[o + 2]):int(G[o + 3])])


@jit.inline
def jump(S, G, src, centre, Kq):
    """The window re-centred on grid filter `centre` (as far as the grid allows), its filters
    entering from the running filter `src` (a scout keeps its own state: `enter`), src's outputs
    completed first for them to copy; counted as a jump. Returns the window's first filter."""
    n = int(G[8])
    complete(S, G, src)
    lo = min(max(centre - n // 2, 0), Kq - n)
    for k in range(lo, lo + n):
        enter(S, G, k, src)
    isel = 2 * int(G[0])
    S[isel + 3] = lo
    S[isel + 5] += 1.0
    return lo


@jit.inline
def mean_nis(S, G, k):
    """Filter k's mean normalised innovation over the likelihood's window, e'Σ⁻¹e / n_y = (L − ln det Σ)/n_y."""
    o = HEAD + PER * k
    return (S[k] - G[o + 13]) / G[int(G[o + 2]) + 1]


@jit.kernel("UniTuple(float64, 9)(float64[::1], float64[::1], float64, float64, float64, float64, "
            "float64, float64, float64)")
def bank_update(S, G, theta, strain_v, theta_dot, z_tip, t, dt, u):
    """The bank's tick: each filter's kalman_update on its views, each one's innovation
    log-likelihood into its moving mean, the selection, and the selected filter's
    outputs (the return of kalman_update). A tick kalman_update leaves to Python
    (prime, a gap step, a NaN: the same for every filter, they see the same sample and
    step) returns filter 0's flag before any filter has moved."""
    K = int(G[0])
    Kq = int(G[13])
    lam = G[1]
    isel = 2 * K
    lo = int(S[isel + 3])             # the running window lo … hi − 1 (0 … K − 1 without one)
    hi = lo + int(G[8])
    nsc = int(G[10])
    sc0 = int(G[11])
    for n in range(hi - lo + nsc):    # the window's filters, then the scouts outside it (one call
        k = lo + n                    # site: filter_tick is compiled into it, jit.inline)
        if n >= hi - lo:
            k = int(G[sc0 + n - (hi - lo)])
            if lo <= k < hi:
                continue
        r = filter_tick(S, G, k, K, lam, theta, strain_v, theta_dot, dt, u)
        if r[0] != 1.0 and n < hi - lo:
            return r[0], r[1], r[2], r[3], 0.0, 0.0, 0.0, 0.0, 0.0
    j = int(S[isel])                  # the model tracked as the likeliest
    hyst = G[2]
    if G[4] == 0.0:                   # "likeliest": the window's best, wherever it is
        best = lo
        for k in range(lo + 1, hi):
            if S[k] < S[best]:
                best = k
        move = best if S[best] < S[j] - hyst else j
    else:                             # "neighbour": one scale at a time, down the likelihood
        move = j
        if j > lo and S[j - 1] < S[j] - hyst:
            move = j - 1
        if j < hi - 1 and S[j + 1] < S[move] - hyst:
            move = j + 1
    # a scout outside the window likelier by the hysteresis: the window jumps onto it, its
    # filters entering from the scout
    b = -1
    for i in range(nsc):
        k = int(G[sc0 + i])
        if k < Kq and (k < lo or k >= hi) and S[k] < S[move] - G[12] and (b < 0 or S[k] < S[b]):
            b = k
    jumped = b >= 0
    if jumped:
        move = b
        lo = jump(S, G, b, b, Kq)
        hi = lo + int(G[8])
    if move != j:
        j = move
        S[isel] = j
        S[isel + 1] += 1.0
    # the loud filters (one noise: their likelihoods compare among themselves). Their likeliest
    # in another region than the window's tracked scale (not the loud filter nearest it), by the
    # jump margin, takes the window to the grid's filter nearest it (unless the window holds that
    # one already: a link off the grid), its filters entering from it. It is fed back while the
    # tracked model's mean normalised innovation is over `loud enter` (and over its own), until it
    # is under `loud leave` (the safety supervisor trips on that statistic's mean over its bound).
    loud = -1
    loud_jumped = False
    if Kq < K:
        was = S[isel + 6] != 0.0      # the loud filter tracked (its index) while one is fed back
        bl = Kq
        for k in range(Kq + 1, K):
            if S[k] < S[bl]:
                bl = k
        near = int(G[HEAD + PER * j + 18])      # the loud filter nearest the tracked scale
        if was:                       # fed back already: one loud scale at a time by the hysteresis
            prev = int(S[isel + 6])   # (at rest every model explains the samples alike), a leap to
            best = bl                 # their likeliest only by the jump margin (a wrong first pick)
            bl = prev
            if prev > Kq and S[prev - 1] < S[bl] - hyst:
                bl = prev - 1
            if prev < K - 1 and S[prev + 1] < S[bl] - hyst:
                bl = prev + 1
            if S[best] < S[bl] - G[12]:
                bl = best
        elif not S[bl] < S[near] - G[12]:
            bl = near - 1 if near > Kq else near    # no evidence yet: the loud scale just softer than
                                      # the window's (the side a filter tolerates; their ln det Σ
                                      # alone would pick the softest of all)
        g = int(G[HEAD + PER * bl + 18])
        if bl != near and S[bl] < S[near] - G[12] and not jumped and (g < lo or g >= hi):
            lo = jump(S, G, bl, g, Kq)
            hi = lo + int(G[8])
            j = g
            S[isel] = j
            S[isel + 1] += 1.0
            jumped = True
            loud_jumped = True
        rj, rb = mean_nis(S, G, j), mean_nis(S, G, bl)
        if (rj > G[14] and rb < rj) if not was else not rj < G[15]:
            loud = bl
        S[isel + 6] = loud if loud >= 0 else 0.0
    if loud >= 0:                     # (its `below` fed back a softer loud one: more stops, measured)
        sel = loud
    elif G[5] == 1.0:
        sel = below(S, G, lo, hi, j, hyst)
    elif G[5] == 2.0 and j == int(G[7]):
        sel = j                       # "nominal": the nominal model while it is the likeliest
    else:
        sel = max(j - int(G[3]), lo)  # fed back: `softer` scales below it
    S[isel + 2] = sel
    if not jumped or (loud >= 0 and not loud_jumped):
        complete(S, G, sel)           # (on a jump sel is the one jumped to or entered from it: complete)
    o = HEAD + PER * sel
    Ss = S[int(G[o]):int(G[o + 1])]
    io = 2 * int(G[int(G[o + 2])])
    # the window follows the tracked model: off its centre, one filter enters on that side (the
    # one leaving, at the other end, keeps its state); the outputs below are sel's, inside the window
    mid = lo + (hi - lo) // 2
    if jumped:
        pass
    elif j < mid and lo > 0:
        enter(S, G, lo - 1, lo)
        S[isel + 3] = lo - 1
        S[isel + 4] += 1.0
    elif j > mid and hi < Kq:
        enter(S, G, hi, hi - 1)
        S[isel + 3] = lo + 1
        S[isel + 4] += 1.0
    # the supervisor's statistic: the likeliest model's (the bank explains the sensors)
    nis = S[K + sel] if loud >= 0 else S[K + j]
    return 1.0, Ss[io], Ss[io + 1], Ss[io + 2], Ss[io + 3], Ss[io + 4], Ss[io + 5], nis, Ss[io + 6]


def check_window(active: int, filters: int, scouts: int = 0) -> None:
    """`stiffness_bank_active`: 0 (every filter runs), or an odd number of filters, at least 3
    (the tracked one and a neighbour on each side) and at most the bank's; `stiffness_bank_scouts`
    only with a window, at least 2 (the grid's ends) and at most the bank's. One line if not."""
    key = f"{WHERE}.stiffness_bank_active = {active}"
    if scouts and not active:
        raise ConfigError(f"{WHERE}.stiffness_bank_scouts = {scouts} needs a moving window "
                          f"({WHERE}.stiffness_bank_active = N); or set it to 0")
    if scouts and not 2 <= scouts <= filters:
        raise ConfigError(f"{WHERE}.stiffness_bank_scouts = {scouts}: from 2 (the grid's ends) to the bank's "
                          f"{filters} filters, or 0")
    if active == 0:
        return
    if not filters:
        raise ConfigError(f"{key} needs a stiffness bank: list {WHERE}.stiffness_bank's scales or set it to 0")
    if active < 3 or active % 2 == 0:
        raise ConfigError(f"{key}: the moving window must be an odd number of filters, at least 3 (the tracked "
                          "one with a neighbour each side), e.g. 9; or 0 for every filter")
    if active > filters:
        raise ConfigError(f"{key} is more than the bank's {filters} filters; use at most {filters} (or 0)")


def ascending_scales(key: str, values, what: str) -> tuple[float, ...]:
    """`[estimator.kalman] key` as floats: positive, distinct and ascending, or one line saying so."""
    scales = tuple(float(s) for s in values)
    if any(not (s > 0.0 and math.isfinite(s)) for s in scales) or list(scales) != sorted(set(scales)):
        raise ConfigError(f"{WHERE}.{key} = {list(scales)}: {what} must be positive, distinct and ascending, "
                          "e.g. [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2]")
    return scales


def estimator(cfg, info: PlantInfo, rate_hz: float):
    """The estimator `kalman` of rtctl.core.registry: one filter, or the bank when
    `[estimator.kalman] stiffness_bank` lists scales."""
    if cfg.kalman.stiffness_bank:
        return KalmanBank(cfg, info, rate_hz)
    check_window(cfg.kalman.stiffness_bank_active, 0, cfg.kalman.stiffness_bank_scouts)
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
        scales = ascending_scales("stiffness_bank", kc.stiffness_bank, "the EI scales")
        check_window(kc.stiffness_bank_active, len(scales), kc.stiffness_bank_scouts)
        loud = ascending_scales("stiffness_bank_loud", kc.stiffness_bank_loud, "the loud filters' EI scales")
        base = kc if kc.EI is not None else kc.for_rig(load_rig())
        one = dataclasses.replace(base, stiffness_bank=(), stiffness_bank_loud=())
        loud_one = (dataclasses.replace(one, mode_noise=kc.stiffness_bank_loud_mode_noise)
                    if kc.stiffness_bank_loud_mode_noise > 0.0 else one)
        self.grid = Kq = len(scales)           # the grid's filters; the loud ones follow
        self.scales = scales + loud
        self.filters = [KalmanEstimator(dataclasses.replace(
            cfg, kalman=sec if s == 1.0 else dataclasses.replace(sec, EI=base.EI * s)), info, rate_hz)
            for s, sec in [(s, one) for s in scales] + [(s, loud_one) for s in loud]]
        nominal = min(range(Kq), key=lambda k: (abs(math.log(scales[k])), k))
        self.start = nominal
        self.active = active = kc.stiffness_bank_active or Kq
        # the window starts centred on the nominal filter (as far as the grid allows)
        self.window_start0 = min(max(nominal - active // 2, 0), Kq - active)
        self.jump_margin = kc.stiffness_bank_jump_margin or kc.stiffness_bank_hysteresis
        self.loud_enter, self.loud_leave = kc.stiffness_bank_loud_enter, kc.stiffness_bank_loud_leave
        m = kc.stiffness_bank_scouts          # spread evenly over the grid, its ends included
        self.scouts = (tuple(sorted({round(i * (Kq - 1) / (m - 1)) for i in range(m)})) if m else ()) + tuple(
            range(Kq, Kq + len(loud)))        # the loud filters run every tick too
        self.design = self.filters[nominal].design      # the rig's model (`rtctl margins`, the docs)
        self.cal = self.filters[0].cal
        self.period = 1.0 / float(rate_hz)
        lam = math.exp(-self.period / kc.stiffness_bank_window_s)
        self.softer = kc.stiffness_bank_softer
        self._build_slabs(lam, kc.stiffness_bank_hysteresis, kc.stiffness_bank_softer,
                          SEARCHES.index(kc.stiffness_bank_search), FED_BACK.index(kc.stiffness_bank_fed_back),
                          kc.stiffness_bank_tolerance)
        self.state = State()
        self.u = 0.0
        self.bias = 0.0
        d = self.design
        quiet_scouts = len(self.scouts) - len(loud)
        window = (f", a moving window of {self.active} running" + (f" and {quiet_scouts} scouts" if quiet_scouts else "")
                  if self.active < Kq else "")
        if loud:
            window += f", beside {len(loud)} loud filters (mode_noise {loud_one.mode_noise:g})"
        shown = [f"{s:g}" for s in scales]
        if len(shown) > 16:             # a fine grid: its ends (the config file has every scale)
            shown = shown[:3] + ["..."] + shown[-3:]
        self.sources = {"state": f"{len(scales)} filters on EI x {', '.join(shown)}{window}, "
                                 f"the likeliest fed back; each: {d.describe()}",
                        "input": self.filters[0].sources["input"]}

    def _build_slabs(self, lam: float, hysteresis: float, softer: int, search: int, fed_back: int = 0,
                     tolerance: float = 0.0) -> None:
        K = len(self.filters)
        s_sizes = [len(f.S) for f in self.filters]
        g_sizes = [len(f._G0) for f in self.filters]
        windowed = self.active < K
        n = self.filters[0].design.nx if windowed else 0      # the modal states a map carries
        scouts = self.scouts
        S = np.zeros(2 * K + SCRATCH + sum(s_sizes) + n)     # + the maps' scratch
        G = np.zeros(HEAD + PER * K + sum(g_sizes) + 2 * K * n * n + len(scouts))
        g0 = HEAD + PER * K
        m0 = g0 + sum(g_sizes)
        G[:HEAD] = (K, lam, hysteresis, softer, search, fed_back, tolerance, self.start, self.active, n,
                    len(scouts), m0 + 2 * K * n * n, self.jump_margin, self.grid, self.loud_enter,
                    self.loud_leave)
        G[m0 + 2 * K * n * n:] = scouts
        if windowed:     # each design's T and T⁻¹, offline: T_k⁻¹ T_j carries filter j's state into k's
            for k, f in enumerate(self.filters):
                o = HEAD + PER * k
                G[o + 15], G[o + 16], G[o + 17] = m0, m0 + n * n, float(k in scouts)
                # a loud filter: the grid's filter nearest its scale; a grid filter, with loud ones:
                # the loud filter nearest its (the first of equals, as a scan would find)
                near = range(self.grid) if k >= self.grid else range(self.grid, K)
                if near:
                    G[o + 18] = min(near, key=lambda q: abs(self.scales[q] - self.scales[k]))
                G[m0:m0 + n * n] = f.design.T.ravel()
                G[m0 + n * n:m0 + 2 * n * n] = f.design.Ti.ravel()
                m0 += 2 * n * n
        s0 = 2 * K + SCRATCH
        for k, f in enumerate(self.filters):
            o = HEAD + PER * k
            d = f.design
            Sig = d.whole_periods(1)[3]                  # the loop period's innovation covariance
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
        self.S, self.G = S, G
        self._home_selection()
        self._rehome(S, G)

    def _home_selection(self) -> None:
        """The selection's scratch (S after L and nis) at the start: tracking the nominal
        filter, no moves, fed back the nominal (below, nominal) or `softer` below it, the
        window centred on the nominal as far as the grid allows, no shifts, no jumps."""
        K = len(self.filters)
        fed = self.start if self.G[5] else max(self.start - self.softer, self.window_start0)
        self.S[2 * K:2 * K + SCRATCH] = (self.start, 0.0, fed, self.window_start0, 0.0, 0.0, 0.0)
        if self.grid < K:             # with loud filters each mean starts at a right model's value,
            for k, f in enumerate(self.filters):       # ln det Σ + n_y: the normalised innovation 1
                self.S[k] = self.G[HEAD + PER * k + 13] + f.ny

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
        """The model fed back: `softer` scales below the likeliest, or the stiffest at or
        below the interpolated stiffness (`stiffness_bank_fed_back = "below"`)."""
        return int(self.S[2 * len(self.filters) + 2])

    @property
    def switches(self) -> int:
        """How often the selection moved since reset."""
        return int(self.S[2 * len(self.filters) + 1])

    @property
    def window(self) -> range:
        """The moving window's filters (every one without `stiffness_bank_active`)."""
        lo = int(self.S[2 * len(self.filters) + 3])
        return range(lo, lo + self.active)

    @property
    def running(self) -> list[int]:
        """The filters running this tick: the window's and the scouts outside it."""
        w = self.window
        return list(w) + [k for k in self.scouts if k not in w]

    @property
    def window_shifts(self) -> int:
        """How often the moving window shifted by one since reset."""
        return int(self.S[2 * len(self.filters) + 4])

    @property
    def window_jumps(self) -> int:
        """How often the moving window jumped onto a scout since reset."""
        return int(self.S[2 * len(self.filters) + 5])

    @property
    def loud_fed_back(self) -> bool:
        """A loud filter (`stiffness_bank_loud`) is fed back this tick."""
        return self.S[2 * len(self.filters) + 6] != 0.0

    @property
    def ei_scale(self) -> float:
        return self.scales[self.selected]

    @property
    def likelihoods(self) -> np.ndarray:
        """Each filter's moving mean of −2 ln N(e; 0, Σ) per tick (lower: likelier; outside a
        moving window, the value the filter left with)."""
        return np.array(self.S[:len(self.filters)])

    @property
    def primed(self) -> bool:
        return self.filters[self.window.start].primed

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

    def prepare_stalls(self, periods: int) -> None:
        """Each filter's (KalmanEstimator.prepare_stalls): a stall runs every filter's gap step."""
        for f in self.filters:
            f.prepare_stalls(periods)

    def reset(self) -> None:
        for f in self.filters:
            f.reset()
        K = len(self.filters)
        self.S[:2 * K] = 0.0
        self._home_selection()
        self.u = 0.0
        self.bias = 0.0
        clear_state(self.state)

    def input(self, applied) -> None:
        self.u = applied.volts if self.filters[0].use_volts else applied.torque_nm
        # (the filters' own u is set where their Python path runs: update's irregular tick)

    def update(self, m: Measurement, t: float, dt: float) -> State:
        st = self.state
        st.t = t
        r = bank_update(self.S, self.G, m.theta, m.strain_v, m.theta_dot, m.z_tip, t, dt, self.u)
        if r[0] == 1.0:
            (_, st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot, st.nis, self.bias) = r
            return st
        # prime, a gap step or a NaN: each running filter's own Python path; the likelihoods wait
        for k in self.running:
            f = self.filters[k]
            f.u = self.u
            f.update(m, t, dt)
        x = self.filters[self.selected]
        y = x.state
        (st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot) = (
            y.theta, y.theta_dot, y.z_tip, y.z_tip_dot, y.zpp0, y.zpp0_dot)
        st.nis = self.filters[self.selected if self.loud_fed_back else self.likeliest].state.nis
        if r[0] == 0.0:               # a NaN leaves d̂ as it was, as one filter does
            self.bias = x.bias
        return st
