"""Output-error least squares of the rig model against recorded runs.

The unknowns are the fitted `[plant]` keys (dynamic ones in log space —
positive, scale-free — and the strain gain in log space, the strain offset
as is) plus per-record nuisances: the θ zero (an encoder's zero and its
quantisation bias), the strain offset of that session, and the initial tip
deflection (the link may have been released from a push at t = 0).  The
residual is measurement minus model prediction, per channel, divided by a
per-record, per-channel scale σ; the Jacobian is analytic for everything
linear in the outputs (gain, offsets, the initial deflection — the response
is linear in the initial state) and a forward difference of the simulation
for the dynamic keys (one simulation of the record each).

`scipy.optimize.least_squares` (trust-region reflective: bounds, x_scale,
a robust loss) does the minimising.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .recording import Recording
from .keys import GAIN_KEY, OFFSET_KEY
from .rig_model import DYNAMIC_KEYS, SIMULATED_KEYS, RigModel

FD_STEP = 1e-6                 # forward-difference step in log(parameter)
DELAY_FD_STEP = 1e-4           # ... and in the input delay [periods]
MAX_DELAY = 3.0                # longest input delay fitted [periods]
# Search box around the start, in log units (a factor 5 / 1000 either way).
LOG_BOUND = {"EI": math.log(5.0), "I": math.log(5.0), GAIN_KEY: math.log(5.0),
             "motor_k_t": math.log(5.0), "motor_R_m": math.log(5.0), "T": math.log(1e3),
             "c": math.log(1e3), "hub_friction_nm_s": math.log(1e3),
             # the rig effects: from none (the bottom of the box) to far more than a link carries
             "tip_mass_kg": math.log(1e3), "coulomb_friction_nm": math.log(1e3),
             "gauge_position_m": math.log(1e3), "gauge_lowpass_hz": math.log(1e2), "backlash_rad": math.log(1e3)}
# Reference value for a key whose base value is 0 (log space needs a scale).
ZERO_REF = {"c": 1e-3, "hub_friction_nm_s": 1e-3, "T": 1e-2}
# Where a freed rig effect starts when BASE has none (the low-pass: at the record's rate, i.e. nearly
# transparent below the Nyquist frequency).
EFFECT_START = {"tip_mass_kg": 2e-3, "coulomb_friction_nm": 2e-3, "gauge_position_m": 5e-3,
                "gauge_lowpass_hz": None, "backlash_rad": 5e-4}
GN_STEPS = 3                   # Gauss-Newton steps of a held-out record's tip0 (Coulomb friction on)
TIP0_FD_STEP = 1e-4            # forward-difference step in the initial tip [m] (Coulomb friction on)


@dataclass
class Nuisance:
    """Per-record values fitted alongside the parameters."""
    theta_offset: float = 0.0     # measured θ − model θ [rad]
    strain_offset: float = 0.0    # [V]
    tip0: float = 0.0             # initial z(L) [m]


class Problem:
    """One output-error problem: a model, records, which keys, the weights."""

    def __init__(self, model: RigModel, recs: list[Recording], keys: list[str], start: dict,
                 delay: float = 0.0, sigmas: list[tuple[float, float]] | None = None,
                 nuisance: list[Nuisance] | None = None, progress=None, fit_delay: bool = False,
                 zero_band: float | None = None):
        self.model, self.recs, self.delay = model, recs, float(delay)
        # the θ offset within ±zero_band of each record's first reading (the model starts at rest at 0);
        # None: free (a real hub held by stiction drifts from its model: the offset absorbs it)
        self.zero_band = zero_band
        self.fit_delay = bool(fit_delay)
        self.keys = list(keys)
        self.start = dict(start)                        # every key's value (fitted or held)
        for k in self.keys:                             # a freed effect starts on, not at its "none"
            if k in EFFECT_START and not self.start[k] > 0:
                self.start[k] = effect_start(k, recs[0].rate_hz)
        self.log_keys = [k for k in self.keys if k in SIMULATED_KEYS or k == GAIN_KEY]
        self.dyn = [k for k in self.keys if k in DYNAMIC_KEYS]
        # the gauge must stay on the link: its position's box ends at 0.9 L
        self.cap = {"gauge_position_m": 0.9 * model.base.link_params().L}
        self.fit_offset = OFFSET_KEY in self.keys
        self.has_strain = [r.strain is not None for r in recs]
        self.ref = {k: (self.start[k] if self.start[k] > 0 else ZERO_REF.get(k, 1.0)) for k in self.log_keys}
        self.sigmas = sigmas or [channel_scales(r) for r in recs]
        self.row_weight = row_weights(recs)             # 0 on excluded samples (clipped), None: all count
        self.per_rec = 3 if self.fit_offset else 2     # θ offset, tip0, (strain offset)
        self.n_global = len(self.log_keys) + (1 if self.fit_delay else 0)   # (+ the input delay)
        self.n = self.n_global + self.per_rec * len(recs)
        self._nuis0 = nuisance or [Nuisance(theta_offset=float(r.theta[0]),
                                            strain_offset=self.start.get(OFFSET_KEY, 0.0))
                                   for r in recs]
        self._cache_x = None
        self._cache = None
        self.evaluations = 0
        self.progress = progress

    # -- the vector -------------------------------------------------------------
    def x0(self) -> np.ndarray:
        x = np.zeros(self.n)
        for i, k in enumerate(self.log_keys):
            x[i] = math.log(max(self.start[k], 1e-300) / self.ref[k]) if self.start[k] > 0 else \
                -LOG_BOUND[k] * 0.5
        if self.fit_delay:
            x[len(self.log_keys)] = self.delay
        j = self.n_global
        for nu in self._nuis0:
            x[j], x[j + 1] = nu.theta_offset, nu.tip0
            if self.fit_offset:
                x[j + 2] = nu.strain_offset
            j += self.per_rec
        return x

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        x0 = self.x0()
        for i, k in enumerate(self.log_keys):
            lo[i], hi[i] = x0[i] - LOG_BOUND[k], x0[i] + LOG_BOUND[k]
            if k in self.cap:
                hi[i] = min(hi[i], math.log(self.cap[k] / self.ref[k]))
        if self.fit_delay:
            lo[len(self.log_keys)], hi[len(self.log_keys)] = 0.0, MAX_DELAY
        j = self.n_global
        for r in self.recs:
            lo[j + 1], hi[j + 1] = -0.2, 0.2              # initial tip within ±0.2 m
            if self.zero_band is not None:
                lo[j], hi[j] = float(r.theta[0]) - self.zero_band, float(r.theta[0]) + self.zero_band
            j += self.per_rec
        return lo, hi

    def x_scale(self) -> np.ndarray:
        """Typical size of a step in each unknown: 10 % in log space, σ for offsets."""
        s = np.full(self.n, 0.1)          # (and 0.1 period for the delay)
        j = self.n_global
        for sg in self.sigmas:
            s[j] = sg[0]
            s[j + 1] = 1e-3
            if self.fit_offset:
                s[j + 2] = sg[1]
            j += self.per_rec
        return s

    def values(self, x: np.ndarray) -> dict:
        """{[plant] key: value} at x (held keys at their start values)."""
        v = dict(self.start)
        for i, k in enumerate(self.log_keys):
            v[k] = self.ref[k] * math.exp(x[i])
        return v

    def delay_at(self, x: np.ndarray) -> float:
        return float(x[len(self.log_keys)]) if self.fit_delay else self.delay

    def nuisances(self, x: np.ndarray) -> list[Nuisance]:
        out, j = [], self.n_global
        for _ in self.recs:
            so = x[j + 2] if self.fit_offset else self.start.get(OFFSET_KEY, 0.0)
            out.append(Nuisance(theta_offset=float(x[j]), tip0=float(x[j + 1]), strain_offset=float(so)))
            j += self.per_rec
        return out

    # -- model predictions ----------------------------------------------------------
    def _simulate(self, values: dict, nus: list[Nuisance], delay: float):
        self.evaluations += 1
        if self.progress is not None:
            self.progress.tick()
        return [self.model.simulate(values, r, delay, nu.tip0) for r, nu in zip(self.recs, nus)]

    def predictions(self, x: np.ndarray) -> list[tuple[np.ndarray, np.ndarray | None]]:
        """Per record (θ, strain_v) the model predicts (strain None without a gauge)."""
        values, nus = self.values(x), self.nuisances(x)
        sims = self._sims(x, values, nus)
        g = values.get(GAIN_KEY, 1.0)
        return [(th + nu.theta_offset, None if not hs else g * k + nu.strain_offset)
                for (th, k), nu, hs in zip(sims, nus, self.has_strain)]

    def _sims(self, x, values, nus):
        key = x.tobytes()
        if self._cache_x != key:
            self._cache = self._simulate(values, nus, self.delay_at(x))
            self._cache_x = key
        return self._cache

    def residuals(self, x: np.ndarray) -> np.ndarray:
        parts = []
        for r, (pt, ps), (st, ss) in zip(self.recs, self.predictions(x), self.sigmas):
            parts.append((r.theta - pt) / st)
            if ps is not None:
                parts.append((r.strain - ps) / ss)
        res = np.concatenate(parts)
        return res if self.row_weight is None else res * self.row_weight

    @property
    def rows_used(self) -> int:
        """Residual rows that count (the excluded samples' are zero)."""
        return int(np.count_nonzero(self.row_weight)) if self.row_weight is not None else \
            sum(len(r.theta) * (2 if hs else 1) for r, hs in zip(self.recs, self.has_strain))

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        values, nus = self.values(x), self.nuisances(x)
        base = self._sims(x, values, nus)
        g = values.get(GAIN_KEY, 1.0)
        nrows = sum(len(r.theta) * (2 if hs else 1) for r, hs in zip(self.recs, self.has_strain))
        J = np.zeros((nrows, self.n))
        # dynamic keys (and the delay): forward differences of the whole simulation
        cols = [i for i, k in enumerate(self.log_keys) if k != GAIN_KEY]
        if self.fit_delay:
            cols.append(len(self.log_keys))
        for i in cols:
            xp = x.copy()
            step = FD_STEP if i < len(self.log_keys) else DELAY_FD_STEP
            xp[i] += step
            pert = self._simulate(self.values(xp), nus, self.delay_at(xp))
            row = 0
            for (th0, k0), (th1, k1), (st, ss), hs in zip(base, pert, self.sigmas, self.has_strain):
                n = len(th0)
                J[row:row + n, i] = -(th1 - th0) / step / st
                row += n
                if hs:
                    J[row:row + n, i] = -g * (k1 - k0) / step / ss
                    row += n
        # linear in the outputs: analytic (the initial tip too, unless Coulomb friction is on)
        row, j = 0, self.n_global
        gi = self.log_keys.index(GAIN_KEY) if GAIN_KEY in self.log_keys else -1
        nonlinear = self.model.nonlinear(values)
        delay = self.delay_at(x)
        for r, (th0, k0), (st, ss), hs, nu in zip(self.recs, base, self.sigmas, self.has_strain, nus):
            n = len(th0)
            if nonlinear:
                self.evaluations += 1
                th1, k1 = self.model.simulate(values, r, delay, nu.tip0 + TIP0_FD_STEP)
                fth, fk = (th1 - th0) / TIP0_FD_STEP, (k1 - k0) / TIP0_FD_STEP
            else:
                fth, fk = self.model.free_release(values, r)
            J[row:row + n, j] = -1.0 / st                           # θ offset
            J[row:row + n, j + 1] = -fth / st                       # initial tip
            row += n
            if hs:
                if gi >= 0:
                    J[row:row + n, gi] = -g * k0 / ss               # d/dlog(gain)
                J[row:row + n, j + 1] = -g * fk / ss
                if self.fit_offset:
                    J[row:row + n, j + 2] = -1.0 / ss
                row += n
            j += self.per_rec
        return J if self.row_weight is None else J * self.row_weight[:, None]

    # -- solving ------------------------------------------------------------------
    def solve(self, x0: np.ndarray | None = None, loss: str = "linear", max_nfev: int = 60,
              f_scale: float = 3.0, tol: float = 1e-10):
        from scipy.optimize import least_squares

        x0 = self.x0() if x0 is None else x0
        lo, hi = self.bounds()
        x0 = np.clip(x0, lo + 1e-12, hi - 1e-12)
        return least_squares(self.residuals, x0, jac=self.jacobian, bounds=(lo, hi), x_scale=self.x_scale(),
                             loss=loss, f_scale=f_scale, method="trf", max_nfev=max_nfev,
                             xtol=tol, ftol=tol, gtol=tol)


def effect_start(key: str, rate_hz: float) -> float:
    """The start of a freed effect whose BASE value is 0 (none)."""
    v = EFFECT_START[key]
    return float(rate_hz) if v is None else v


def row_weights(recs: list[Recording]) -> np.ndarray | None:
    """Per residual row (each record's θ rows, then its strain rows): 0 where the
    record excludes the sample (clipped at the ADC range), else 1; None when no
    record excludes any."""
    if all(r.theta_excluded is None and r.strain_excluded is None for r in recs):
        return None
    parts = []
    for r in recs:
        n = len(r.theta)
        for channel, excluded in (("theta", r.theta_excluded), ("strain", r.strain_excluded)):
            if channel == "strain" and r.strain is None:
                continue
            parts.append(np.ones(n) if excluded is None else (~excluded).astype(float))
    return np.concatenate(parts)


def channel_scales(rec: Recording) -> tuple[float, float]:
    """(σ_θ, σ_strain) to start with: each channel's own spread, so both count
    alike whatever their units (the cost is then Σ NRMSE²)."""
    st = float(np.std(rec.theta)) or 1e-6
    ss = float(np.std(rec.strain)) if rec.strain is not None else 1.0
    return max(st, 1e-9), max(ss or 1e-6, 1e-12)


def nrmse(meas: np.ndarray, pred: np.ndarray) -> float:
    """rms(measured − model) / rms(measured − its mean)."""
    d = float(np.std(meas))
    return float(np.sqrt(np.mean((meas - pred) ** 2)) / d) if d > 0 else math.inf


def fit_nuisance(model: RigModel, values: dict, rec: Recording, delay: float,
                 sigma: tuple[float, float] | None = None,
                 mask: np.ndarray | None = None) -> tuple[Nuisance, np.ndarray, np.ndarray | None]:
    """With the dynamics and the gain fixed, the per-record nuisances (θ zero,
    strain offset, initial tip) solve a small linear least-squares problem:
    used for a held-out run and `rtctl replay`; `mask` selects the samples
    they are fitted on (a held-out span of a record driven from its start).
    Returns them and the predictions at every sample."""
    g = values.get(GAIN_KEY, 1.0)
    st, ss = sigma or channel_scales(rec)
    hs = rec.strain is not None
    # with Coulomb friction the response is not linear in tip0: Gauss-Newton from 0 (a few steps)
    tip, steps = 0.0, (GN_STEPS if model.nonlinear(values) else 1)
    for _ in range(steps):
        th, k = model.simulate(values, rec, delay, tip)
        if steps == 1:
            fth, fk = model.free_release(values, rec)
        else:
            th1, k1 = model.simulate(values, rec, delay, tip + TIP0_FD_STEP)
            fth, fk = (th1 - th) / TIP0_FD_STEP, (k1 - k) / TIP0_FD_STEP
        n = len(th)
        # unknowns: θ offset, tip0 (its step from `tip`), strain offset
        A = np.zeros((n * (2 if hs else 1), 3 if hs else 2))
        b = np.zeros(A.shape[0])
        A[:n, 0], A[:n, 1], b[:n] = 1.0 / st, fth / st, (rec.theta - th) / st
        if hs:
            A[n:, 1], A[n:, 2], b[n:] = g * fk / ss, 1.0 / ss, (rec.strain - g * k) / ss
        rows = np.ones(A.shape[0], bool) if mask is None else np.tile(mask, 2 if hs else 1)
        sol = np.linalg.lstsq(A[rows], b[rows], rcond=None)[0]
        tip += float(sol[1])
    nu = Nuisance(theta_offset=float(sol[0]), tip0=tip, strain_offset=float(sol[2]) if hs else 0.0)
    pt = th + float(sol[1]) * fth + nu.theta_offset
    ps = g * (k + float(sol[1]) * fk) + nu.strain_offset if hs else None
    if steps > 1:                            # the predictions at the final tip0, not its linearisation
        th, k = model.simulate(values, rec, delay, tip)
        pt = th + nu.theta_offset
        ps = g * k + nu.strain_offset if hs else None
    return nu, pt, ps


class Progress:
    """A one-line progress display on stderr (rewritten in place on a TTY)."""

    def __init__(self, stream=None, every_s: float = 0.25):
        from rtctl.core.console import LiveLine
        self.line = LiveLine(stream)
        self.t0 = time.perf_counter()
        self.every = every_s if self.line.tty else 5.0
        self.last = -1e9
        self.stage = ""
        self.evals = 0

    def set_stage(self, text: str) -> None:
        self.stage = text
        self._show(force=True)

    def tick(self) -> None:
        """One more simulation of the records."""
        self.evals += 1
        self._show()

    def _show(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self.last < self.every:
            return
        self.last = now
        self.line.show(f"identify: {self.stage}  simulations {self.evals}  {now - self.t0:5.1f} s")

    def end(self) -> None:
        self.line.end()
