"""Advance M independent scenarios of the link at once (robustness studies, tuning).

States are the columns of X (nx × M, the layout of `sim_backend.model`); each
period every scenario gets its own held input u_m (torque, or volts for a
motor-built model) and

    X ← Φ X + Γ uᵀ                (one matrix–matrix product, exact ZOH)

With one model for all scenarios this is one GEMM per block of 128 columns.  With one
model per scenario (different parameters, same number of segments) the
per-scenario [Φ_m Γ_m] are stacked and advanced with one batched matmul
(≈ 7× the cost of the shared-model GEMM on this machine; see docs/simulator.md).

The input row lives inside the augmented state [X; uᵀ], so a period is a few
BLAS calls and allocates nothing.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rtctl.core.errors import ConfigError, SimulationDiverged
from rtctl.core.schema import check_range

from .integrators import state_summary
from .model import LinkModel

BLOCK = 128   # columns per GEMM (see BatchSim.__init__)


class BatchSim:
    """M scenarios, exact ZOH over period `dt`.

    `models`: one `LinkModel` shared by all `count` scenarios, or a sequence of
    models (one per scenario, equal `segments`).
    """

    def __init__(self, models: LinkModel | Sequence[LinkModel], dt: float, count: int | None = None):
        check_range("batch.dt", float(dt), 0.0, 1.0, lo_open=True)
        self.dt = float(dt)
        if isinstance(models, LinkModel):
            if count is None or isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise ConfigError(f"batch.count = {count!r} must be an integer >= 1 with one shared model")
            self.shared = True
            self.models = [models]
            self.M = count
        else:
            models = list(models)
            if not models:
                raise ConfigError("batch: give at least one model")
            if count is not None and count != len(models):
                raise ConfigError(f"batch.count = {count} does not match {len(models)} models")
            nxs = {m.nx for m in models}
            if len(nxs) != 1:
                raise ConfigError("batch: per-scenario models must have the same number of segments")
            self.shared = False
            self.models = models
            self.M = len(models)
        m0 = self.model = self.models[0]
        self.nx = nx = m0.nx
        self.n, self.N = m0.n, m0.N
        M = self.M
        # States live in blocks buf[k] = [X_k; u_kᵀ] of `ch` columns, (K, nx+1, ch).
        if self.shared:
            # Blocks of ≤ BLOCK columns: OpenBLAS runs such GEMMs single-threaded;
            # one 1000-column GEMM goes multi-threaded and stalls badly on a busy
            # 2-core host (measured 4 s vs 0.09 s per 1000 periods).
            self._ch = ch = min(M, BLOCK)
            self._K = K = -(-M // ch)
            self._P = m0.zoh_matrix(self.dt)                             # nx × (nx+1)
        else:
            self._ch, self._K = ch, K = 1, M
            self._P = np.stack([m.zoh_matrix(self.dt) for m in self.models])  # M × nx × (nx+1)
        self._a = np.zeros((K, nx + 1, ch))
        self._b = np.zeros((K, nx + 1, ch))
        self._u = np.zeros(K * ch)                                       # padded inputs
        self._pairs = {id(buf): [(buf[k], other[k, :nx]) for k in range(K)]
                       for buf, other in ((self._a, self._b), (self._b, self._a))}
        self._out = {id(self._a): self._a[:, :nx, :], id(self._b): self._b[:, :nx, :]}
        self._zpp_scale = np.array([2.0 / (m.h * m.h) for m in self.models])
        self.k = 0

    # -- state ---------------------------------------------------------------
    @property
    def X(self) -> np.ndarray:
        """Current states, nx × M (a copy)."""
        return self._a[:, :self.nx, :].transpose(1, 0, 2).reshape(self.nx, -1)[:, :self.M]

    def _row(self, i: int) -> np.ndarray:
        return self._a[:, i, :].reshape(-1)[:self.M]

    @property
    def t(self) -> float:
        return self.k * self.dt

    def reset(self, X0=None, *, tips=None, thetas=None) -> None:
        """Set the states: X0 (nx × M or nx, broadcast), or from rest with
        per-scenario initial tip deflections / hub angles (model.initial_state)."""
        M = self.M
        if X0 is None:
            tips = np.broadcast_to(np.asarray(0.0 if tips is None else tips, float), (M,))
            thetas = np.broadcast_to(np.asarray(0.0 if thetas is None else thetas, float), (M,))
            X0 = np.stack([self.models[0 if self.shared else j].initial_state(tips[j], thetas[j])
                           for j in range(M)], axis=1)
        X0 = np.asarray(X0, dtype=float)
        if X0.ndim == 1:
            X0 = np.repeat(X0[:, None], M, axis=1)
        if X0.shape != (self.nx, M):
            raise ConfigError(f"batch.reset: X0 has shape {X0.shape}, expected ({self.nx}, {M})")
        if not np.all(np.isfinite(X0)):
            raise ConfigError("batch.reset: X0 contains NaN/inf")
        pad = np.zeros((self.nx, self._K * self._ch))
        pad[:, :M] = X0
        self._a[:, :self.nx, :] = pad.reshape(self.nx, self._K, self._ch).transpose(1, 0, 2)
        self._a[:, self.nx, :] = 0.0
        self.k = 0

    # -- stepping --------------------------------------------------------------
    def advance(self, u) -> None:
        """One period with per-scenario inputs `u` (length M, or a scalar) held."""
        a, b = self._a, self._b
        self._u[:self.M] = u
        a[:, self.nx, :] = self._u.reshape(self._K, self._ch)
        if self.shared:
            P = self._P
            for src, dst in self._pairs[id(a)]:
                np.dot(P, src, out=dst)
        else:
            np.matmul(self._P, a, out=self._out[id(b)])
        self._a, self._b = b, a
        self.k += 1
        # Each Φ is dense: any non-finite entry of a scenario reaches its θ row.
        if not math.isfinite(float(self._a[:, 0, :].sum())):
            self._diverged(u)

    def _diverged(self, u) -> None:
        X = self.X
        bad = np.flatnonzero(~np.all(np.isfinite(X), axis=0))
        j = int(bad[0]) if bad.size else 0
        uj = float(np.broadcast_to(np.asarray(u, float), (self.M,))[j])
        raise SimulationDiverged(
            f"batch scenario {j} diverged at t = {self.t:.6f} s "
            f"({state_summary(self.models[0 if self.shared else j], X[:, j])}; held input {uj!r}); "
            f"{bad.size} of {self.M} scenarios non-finite")

    # -- outputs (fresh arrays) -----------------------------------------------------
    @property
    def theta(self) -> np.ndarray:
        return self._row(0)

    @property
    def theta_dot(self) -> np.ndarray:
        return self._row(self.n)

    @property
    def z_tip(self) -> np.ndarray:
        return self._row(self.N)

    def zpp0(self, out: np.ndarray | None = None) -> np.ndarray:
        """Root curvatures z''(0) = 2 z_1/h² per scenario."""
        return np.multiply(self._row(1), self._zpp_scale, out=out)

    def energies(self) -> np.ndarray:
        return np.array([self.models[0 if self.shared else j].energy(self.X[:, j])
                         for j in range(self.M)])
