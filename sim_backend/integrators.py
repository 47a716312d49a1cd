"""Time integrators of the semi-discrete model over one control period.

Both hold the input u constant over the period (zero-order hold, like a DAC)
and share one stateful interface used by the plant, the batch runner and the
CLI:

    integ.reset(x0)      physical state x = [q, q̇] (see sim_backend.model)
    integ.advance(u)     one control period with u held
    integ.x              current physical state (a view/buffer owned by integ)
    integ.t              simulated time [s]

* `ZOHPropagator` — exact: x⁺ = Φ x + Γ u with [Φ Γ] = expm([[A, B],[0, 0]] dt)
  computed once per period length (cached on the model).  One small
  matrix–vector product per period.
* `ExplicitIntegrator` — the paper's explicit stepping (dt = 3.75e-5 s):
  central differences on the second-order form, written as leapfrog on
  (q_k, v_{k−½}), with the damping averaged over the step,

      (M + dt/2 C) v_{k+½} = (M − dt/2 C) v_{k−½} + dt (B u − K q_k)
      q_{k+1} = q_k + dt v_{k+½},

  stable for dt < 2/ω_max (ω_max the highest natural frequency of the grid).
  The per-step update is linear, so it is pre-assembled into one matrix; the
  arithmetic is still one explicit central-difference step per dt.

Neither ever hands back NaN/inf: after each period the outputs are checked
and `SimulationDiverged` is raised with the time and a state summary.  (The
period maps are dense, so a non-finite entry anywhere reaches θ within a step.)
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.core.errors import ConfigError, SimulationDiverged
from rtctl.core.jit import kernel
from rtctl.core.schema import check_range

from .model import LinkModel

PAPER_DT = 3.75e-5   # the paper's explicit time step [s]
_isfinite = math.isfinite


def state_summary(model: LinkModel, x) -> str:
    th, thd, zl, zpp = model.outputs(x)
    big = float(np.max(np.abs(x))) if np.all(np.isfinite(x)) else math.nan
    return (f"theta = {th:.6g} rad, theta_dot = {thd:.6g} rad/s, z(L) = {zl:.6g} m, "
            f"z''(0) = {zpp:.6g} 1/m, max|x| = {big:.6g}")


def _check_finite(model: LinkModel, x, t: float, u: float) -> None:
    if not np.all(np.isfinite(x)):
        raise SimulationDiverged(
            f"simulation diverged at t = {t:.6f} s ({state_summary(model, x)}; held input {u!r}); "
            "check the parameters, the time step and the commanded torque")


@kernel("UniTuple(float64, 4)(float64[:, ::1], float64[::1], float64[::1], float64, float64)")
def zoh_period(Phi_aug, a, tmp, u: float, zpp_scale: float):
    """One period in place on the augmented buffer a = [x; u]: x ← Φ x + Γ u
    (np.dot, the same BLAS product compiled or not); returns the outputs the
    plant samples, (θ, θ̇, z(L), z''(0) = q_1 · zpp_scale) as `LinkModel.outputs`
    (x = [q; q̇], q = [θ, z_1..z_N]: the sizes follow from Φ's, as in
    zoh_trajectory, and each argument costs the dispatcher ~0.04-0.1 µs)."""
    nx = Phi_aug.shape[0]
    n = nx // 2
    N = n - 1
    a[nx] = u
    np.dot(Phi_aug, a, tmp[:nx])
    a[:nx] = tmp[:nx]
    # float(): Python floats on the Python path (numpy scalars would slow every
    # later operation of the tick ~5x); a no-op when compiled
    return float(a[0]), float(a[n]), float(a[N]), float(a[1]) * zpp_scale


@kernel("void(float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], float64[:, ::1])")
def zoh_trajectory(Phi_aug, U, a, tmp, out):
    """A whole input sequence at once (identification, replay): from the state
    in a[:nx], x ← Φ x + Γ U[k] for every period k, where [Φ Γ] = Phi_aug is
    nx × (nx + m) and U[k] the m inputs held over period k (m = 1: the plain
    ZOH; m = 2: a command that changes inside the period, see
    `delayed_zoh_matrix`).  out[k] = (θ, q_1, z(L)) of the state at the start
    of period k — what a sample taken at that tick reads (z''(0) = q_1 · 2/h²).
    The same product as `zoh_period`, so the same bits as the plant for m = 1."""
    nx = Phi_aug.shape[0]
    m = U.shape[1]
    tip = nx // 2 - 1
    for k in range(U.shape[0]):
        out[k, 0] = a[0]
        out[k, 1] = a[1]
        out[k, 2] = a[tip]
        for j in range(m):
            a[nx + j] = U[k, j]
        np.dot(Phi_aug, a, tmp[:nx])
        a[:nx] = tmp[:nx]


def delayed_zoh_matrix(model: LinkModel, dt: float, frac: float) -> np.ndarray:
    """[Φ Γ_a Γ_b] for a command that reaches the plant `frac` of a period late:
    over a period the previous command acts for frac·dt, then the new one, so
    x⁺ = Φ x + Γ_a u_prev + Γ_b u, exactly (Γ_a = Φ((1−f)dt) Γ(f dt),
    Γ_b = Γ((1−f)dt)).  frac = 0 is the plain ZOH (Γ_a = 0)."""
    nx = model.nx
    early = model.zoh_matrix(frac * dt) if frac > 0.0 else None
    late = model.zoh_matrix((1.0 - frac) * dt)
    out = np.zeros((nx, nx + 2))
    if early is None:
        out[:, :nx + 1] = late
        return out
    out[:, :nx] = late[:, :nx] @ early[:, :nx]
    out[:, nx] = late[:, :nx] @ early[:, nx]
    out[:, nx + 1] = late[:, nx]
    return out


class ZOHPropagator:
    """Exact zero-order-hold propagation over a period `dt`."""

    def __init__(self, model: LinkModel, dt: float):
        check_range("integrator.dt", float(dt), 0.0, 1.0, lo_open=True)
        self.model = model
        self.dt = float(dt)
        self.nx = nx = model.nx
        self.Phi_aug = np.ascontiguousarray(model.zoh_matrix(self.dt))   # [Φ Γ], nx × (nx+1)
        self.Phi = self.Phi_aug[:, :nx]
        self.Gamma = self.Phi_aug[:, nx]
        self.w = np.zeros(self.buffer_size(nx))   # [x; u | scratch]: one buffer (sim_sample takes it whole)
        self._a = self.w[:nx + 1]             # [x; u], advanced in place
        self._tmp = self.w[nx + 1:]
        self._zpp_scale = model._zpp_scale
        self.k = 0

    @staticmethod
    def buffer_size(nx: int) -> int:
        """The length of w for a state of nx."""
        return 2 * (nx + 1)

    def rehome(self, w: np.ndarray) -> None:
        """Use w (a view of a fused call's slab, rtctl.loop.fused) as the buffer from now on."""
        w[:] = self.w
        self.w = w
        self._a = w[:self.nx + 1]
        self._tmp = w[self.nx + 1:]

    # -- functional API -----------------------------------------------------
    def step(self, x: np.ndarray, u: float) -> np.ndarray:
        """x ← Φ x + Γ u in place (one matvec, no allocation); returns x."""
        tmp = self._tmp
        tmp[:self.nx] = x
        tmp[self.nx] = u
        np.dot(self.Phi_aug, tmp, out=x)
        if not (math.isfinite(x[0]) and math.isfinite(x[self.model.n])):
            _check_finite(self.model, x, math.nan, u)
        return x

    # -- stateful API ---------------------------------------------------------
    def reset(self, x0) -> None:
        self._a[:self.nx] = x0
        self._a[self.nx] = 0.0
        self.k = 0
        _check_finite(self.model, self._a, 0.0, 0.0)

    @property
    def x(self) -> np.ndarray:
        return self._a[:self.nx]

    @property
    def buf(self) -> np.ndarray:
        """The augmented buffer [x; u] (physical state in [:nx])."""
        return self._a

    @property
    def t(self) -> float:
        return self.k * self.dt

    def advance(self, u: float):
        """One period with u held; returns (θ, θ̇, z(L), z''(0)) after it, as
        `LinkModel.outputs` gives them."""
        out = zoh_period(self.Phi_aug, self._a, self._tmp, u, self._zpp_scale)
        self.k += 1
        # Φ is dense: a non-finite entry anywhere reaches θ and θ̇ at once.
        if not (_isfinite(out[0]) and _isfinite(out[1])):
            self.check_finite(u)
        return out

    def check_finite(self, u: float) -> None:
        """SimulationDiverged if the state after this period is not finite."""
        _check_finite(self.model, self._a, self.k * self.dt, u)


class ExplicitIntegrator:
    """The paper's explicit central-difference stepping, `substeps` per period.

    `dt` is the largest step allowed (default the paper's 3.75e-5 s); the
    control `period` (default: dt itself) is split into
    n = ceil(period/dt) equal steps (dt_eff = period/n ≤ dt) so that the
    explicit state lands exactly on the control grid.
    """

    def __init__(self, model: LinkModel, period: float | None = None, dt: float = PAPER_DT):
        check_range("integrator.dt", float(dt), 0.0, lo_open=True)
        if period is None:               # one explicit step per advance()
            period = dt
        check_range("integrator.period", float(period), 0.0, 1.0, lo_open=True)
        self.model = model
        w_max = model.max_omega()
        limit = 2.0 / w_max
        if dt >= limit:
            raise ConfigError(
                f"integrator.dt = {dt:g} s exceeds the explicit stability limit 2/omega_max = "
                f"{limit:.4g} s for {model.params.segments} segments (omega_max = {w_max:.5g} rad/s); "
                "use a smaller dt, fewer segments or integrator = 'zoh'")
        self.period = float(period)
        self.substeps = max(1, math.ceil(self.period / dt - 1e-9))
        h = self.dt = self.period / self.substeps
        self.stability_limit = limit
        n = self.n = model.n
        M, C, K, Bq = model.M, model.C, model.K, model.Bq
        Lhs = M + 0.5 * h * C
        P = np.linalg.solve(Lhs, M - 0.5 * h * C)
        Q = h * np.linalg.solve(Lhs, K)
        R = h * np.linalg.solve(Lhs, Bq)
        # Stacked leapfrog step on s = [q; v_half; u]:
        #   v⁺ = P v − Q q + R u ;  q⁺ = q + h v⁺
        G = np.zeros((2 * n + 1, 2 * n + 1))
        G[:n, :n] = np.eye(n) - h * Q
        G[:n, n:2 * n] = h * P
        G[:n, 2 * n] = h * R
        G[n:2 * n, :n] = -Q
        G[n:2 * n, n:2 * n] = P
        G[n:2 * n, 2 * n] = R
        G[2 * n, 2 * n] = 1.0
        self.G = G
        # v_k ↔ v_{k−½}: (M + h/2 C) v_k = M v_{k−½} + h/2 (B u − K q_k)
        self._to_full = (np.linalg.solve(Lhs, M), 0.5 * h * np.linalg.solve(Lhs, Bq),
                         0.5 * h * np.linalg.solve(Lhs, K))
        self._to_half = (np.linalg.solve(M, Lhs), 0.5 * h * np.linalg.solve(M, Bq),
                         0.5 * h * np.linalg.solve(M, K))
        self._a = np.zeros(2 * n + 1)
        self._b = np.zeros(2 * n + 1)
        self._x = np.zeros(2 * n)
        self._u_prev = 0.0
        self.k = 0

    def reset(self, x0, u0: float = 0.0) -> None:
        """Start from the physical state x0 (held input u0 before t = 0)."""
        n = self.n
        x0 = np.asarray(x0, dtype=float)
        S, b, k = self._to_half
        self._a[:n] = x0[:n]
        self._a[n:2 * n] = S @ x0[n:] - b * u0 + k @ x0[:n]
        self._a[2 * n] = u0
        self._u_prev = float(u0)
        self.k = 0
        _check_finite(self.model, self.x, 0.0, u0)

    @property
    def t(self) -> float:
        return self.k * self.period

    @property
    def x(self) -> np.ndarray:
        """Physical state at the current grid time (velocity at the full step,
        with the input held over the last period)."""
        n = self.n
        S, b, k = self._to_full
        x = self._x
        x[:n] = self._a[:n]
        x[n:] = S @ self._a[n:2 * n] + b * self._u_prev - k @ self._a[:n]
        return x

    def advance(self, u: float) -> None:
        a, b, G = self._a, self._b, self.G
        # The first half-step window straddles the input switch: its exact
        # impulse is h (u_prev + u)/2.
        a[2 * self.n] = 0.5 * (self._u_prev + u)
        np.dot(G, a, out=b)
        b[2 * self.n] = u
        a, b = b, a
        for _ in range(self.substeps - 1):
            np.dot(G, a, out=b)
            a, b = b, a
        self._a, self._b = a, b
        self._u_prev = float(u)
        self.k += 1
        if not (math.isfinite(a[0]) and math.isfinite(a[self.n])):
            _check_finite(self.model, self.x, self.t, u)
