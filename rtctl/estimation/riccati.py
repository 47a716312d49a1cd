"""The filter's discrete algebraic Riccati equation when scipy's solver gives up.

    P = A P Aᵀ − A P Cᵀ (C P Cᵀ + R)⁻¹ C P Aᵀ + Q                     (the steady-state prior)

rtctl.estimation.kalman solves it with scipy.linalg.solve_discrete_are (a QZ of the
symplectic pencil, reordered). With very little process noise (a fine stiffness
bank's filters, mode_noise 1.27e-10) the pencil's eigenvalues crowd the unit circle
and the reordering can fail on round-off ("Reordering of (A, B) failed ... too far
from generalized Schur form"; docs/study.md "A moving window on the fine grid": the
same inputs failing in one process and solving in another), although the equation
has its stabilising solution. Then the kalman design asks `doubling` here.

The structure-preserving doubling algorithm (Chu, Fan, Lin & Wang, Int. J. Control 77,
2004; convergence: Lin & Xu, SIAM J. Matrix Anal. Appl. 28, 2006) iterates the Riccati
difference equation from P = 0 in steps that double: after k iterations H_k is the
difference equation's P after 2^k steps, so it converges quadratically, like the
closed loop's ρ^(2^k) (ρ = 0.9987 on the case above: 15 iterations, ~1.5 ms on 41
states). For X = Âᵀ X (I + Ĝ X)⁻¹ Â + Ĥ with Â = Aᵀ, Ĝ = Cᵀ R⁻¹ C, Ĥ = Q (the equation
above, by the matrix inversion lemma):

    W = I + G_k H_k
    A_k+1 = A_k W⁻¹ A_k,   G_k+1 = G_k + A_k W⁻¹ G_k A_kᵀ,   H_k+1 = H_k + A_kᵀ H_k W⁻¹ A_k

The answer is checked, not trusted: it is returned only if the iteration settled and the
equation's relative residual is below RESIDUAL (its own round-off is ~1e-13 here, scipy's
answer's 5e-12); the caller then checks the filter's stability as for scipy's.
"""

from __future__ import annotations

import numpy as np

MAX_DOUBLINGS = 60            # 2^60 difference-equation steps: a closed loop this slow has no filter
SETTLED = 1e-13               # relative change of H_k that ends the iteration
RESIDUAL = 1e-9               # relative residual ‖P − Ric(P)‖_F / ‖P‖_F an answer must meet


def residual(P: np.ndarray, A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> float:
    """‖Ric(P) − P‖_F / ‖P‖_F of the filter's DARE (module doc)."""
    F = A @ P @ C.T
    ric = A @ P @ A.T - F @ np.linalg.solve(C @ P @ C.T + R, F.T) + Q
    return float(np.linalg.norm(ric - P) / max(np.linalg.norm(P), np.finfo(float).tiny))


def doubling(A: np.ndarray, C: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray | None:
    """The stabilising solution P of the filter's DARE by doubling, or None when the
    iteration does not settle or its answer fails the residual check."""
    n = A.shape[0]
    eye = np.eye(n)
    Ak = np.array(A.T, dtype=float)
    Gk = C.T @ np.linalg.solve(R, C)
    Hk = np.array(Q, dtype=float)
    with np.errstate(all="ignore"):
        for _ in range(MAX_DOUBLINGS):
            W = eye + Gk @ Hk
            try:
                WA = np.linalg.solve(W, Ak)
                WG = np.linalg.solve(W, Gk)
            except np.linalg.LinAlgError:
                return None
            Hn = Hk + Ak.T @ Hk @ WA
            Gk = Gk + Ak @ WG @ Ak.T
            Ak = Ak @ WA
            Hn = 0.5 * (Hn + Hn.T)
            Gk = 0.5 * (Gk + Gk.T)
            if not np.all(np.isfinite(Hn)):
                return None
            step = np.linalg.norm(Hn - Hk)
            Hk = Hn
            if step <= SETTLED * np.linalg.norm(Hk):
                break
        else:
            return None
        if not residual(Hk, A, C, Q, R) < RESIDUAL:
            return None
    return Hk
