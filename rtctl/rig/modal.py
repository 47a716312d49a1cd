"""Reduced modal model of the link for model-based estimation (rtctl.estimation.kalman).

The simulator's model (sim_backend/model.py, docs/simulator.md) is the
ghost-point finite-difference discretisation of (1)–(4) built from the
discrete energy: generalised coordinates q = (θ, z_1 … z_N) on N segments
(h = L/N), mass M from ½ I θ̇² + ½ Σ w_i ρ (y_i θ̇ + ż_i)² (w_i = h, the tip a
half cell), stiffness K from ½ EI Σ v_j κ_j² + ½ T Σ h s_k² (curvatures κ_j
with the clamped-root ghost z_{−1} = z_1, so κ_0 = z''(0) = 2 z_1/h²; v_0 =
h/2), damping C = c Σ w_i q̇_i² (+ the hub's b θ̇² from back-EMF and
friction), input B τ on θ.  `rtctl/` may not import the simulator, so the
matrices are assembled here (`fd_matrices`) from the physical parameters alone
— on a rig from the identified EI, ρ, L, I, T, c — and the simulator's
LinkModel calls the same function: one assembly for both.

The reduction keeps the hub angle and the first `modes` hub-locked modes Ψ
of the link (Craig–Bampton: z = Ψ η, Ψᵀ M_zz Ψ = 1):

    M_r p̈ + C_r ṗ + K_r p = e_θ τ,   p = (θ, η),  M_r = Tᵀ M T, … T = diag(1, Ψ)

with z(L) = Ψ[N] η and z''(0) = (2/h²) Ψ[1] η.

`zoh` is the one exact zero-order-hold discretisation both use: the
simulator's propagator and the filter's prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from . import Link


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> np.ndarray:
    """[Φ Γ] (nx × (nx + m)) with x⁺ = Φ x + Γ u for inputs u held over dt, exact:
    expm of the augmented matrix [[A, B], [0, 0]] dt (Van Loan)."""
    nx = A.shape[0]
    B = B.reshape(nx, -1)
    aug = np.zeros((nx + B.shape[1], nx + B.shape[1]))
    aug[:nx, :nx] = A
    aug[:nx, nx:] = B
    return scipy.linalg.expm(aug * dt)[:nx, :]


def fd_matrices(p: Link, hub_damping: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, C, K) of the energy-consistent FD model, coordinates (θ, z_1..z_N).

    Args:
        p: the rig's link (sim_backend.model.LinkModel assembles its matrices
            here too, so the filter's model and the simulated link are one piece
            of arithmetic).
        hub_damping: the hub's viscous damping b (back-EMF + friction) [N m s/rad].
    Returns:
        The mass, damping and stiffness matrices, (N + 1) × (N + 1)."""
    N = int(p.segments)
    h = p.L / N
    y = np.arange(N + 1) * h
    yz = y[1:]                                        # nodes y_1..y_N
    w = np.full(N, h)
    w[-1] = 0.5 * h                                   # the tip half cell
    # kinetic energy ½ I θ̇² + ½ Σ w ρ (y θ̇ + ż)²
    M = np.zeros((N + 1, N + 1))
    M[0, 0] = p.I + p.rho * np.dot(w, yz * yz)
    M[0, 1:] = M[1:, 0] = p.rho * w * yz
    M[1:, 1:] = np.diag(p.rho * w)
    # dissipation ½ c Σ w (y θ̇ + ż)²: c acts on the total velocity (the hub's own I
    # is not damped by c), + ½ b θ̇² at the hub
    C = (p.c / p.rho) * (M - np.diag([p.I] + [0.0] * N))
    C[0, 0] += hub_damping
    if p.tip_mass > 0.0:
        # a payload m at y = L: ½ m (L θ̇ + ż_N)² more kinetic energy, so (2) becomes
        # m (L θ̈ + z̈(L)) = EI z'''(L) − T z'(L); c does not damp it (C is set above)
        m, L = p.tip_mass, p.L
        M[0, 0] += m * L * L
        M[0, N] += m * L
        M[N, 0] += m * L
        M[N, N] += m
    # curvature κ_0..κ_{N-1} from z_1..z_N, the clamped-root ghost folded in (κ_0 = 2 z_1/h²)
    D2 = np.zeros((N, N))
    D2[0, 0] = 2.0
    for j in range(1, N):                             # κ_j = (z_{j+1} − 2z_j + z_{j−1})/h²
        D2[j, j] = 1.0                                # z_{j+1} (column k−1 holds z_k)
        D2[j, j - 1] = -2.0                           # z_j
        if j >= 2:
            D2[j, j - 2] = 1.0                        # z_{j−1} (z_0 = 0)
    D2 /= h * h
    v = np.full(N, h)
    v[0] = 0.5 * h
    D1 = (np.eye(N) - np.eye(N, k=-1)) / h            # slopes s_1..s_N (z_0 = 0)
    K = np.zeros((N + 1, N + 1))
    K[1:, 1:] = p.EI * D2.T @ (v[:, None] * D2) + p.T * h * (D1.T @ D1)
    return M, C, K


@dataclass(frozen=True)
class ModalModel:
    """Reduced coordinates p = (θ, η_1..η_m); M p̈ + C ṗ + K p = e_θ τ."""

    M: np.ndarray            # [r, r] reduced mass
    C: np.ndarray            # [r, r] reduced damping (c and the hub's b)
    K: np.ndarray            # [r, r] reduced stiffness (diag(0, ω_c²) for unit modal masses)
    theta_row: np.ndarray    # [r] θ = theta_row · p
    tip_row: np.ndarray      # [r] z(L)
    zpp0_row: np.ndarray     # [r] z''(0)
    cantilever_hz: np.ndarray  # [m] the hub-locked modes kept
    tip_load_shape: np.ndarray  # [r] p of the static deflection under a tip force, z(L) = 1

    @property
    def r(self) -> int:
        return self.M.shape[0]

    def frequencies_hz(self, count: int | None = None) -> np.ndarray:
        """Hub-free natural frequencies of the reduced model [Hz] (rigid mode dropped)."""
        w2 = scipy.linalg.eigh(self.K, self.M, eigvals_only=True)
        return np.sqrt(np.clip(np.sort(w2)[1:count], 0.0, None)) / (2.0 * math.pi)


def modal_model(p: Link, modes: int, hub_damping: float = 0.0) -> ModalModel:
    """Craig–Bampton reduction with the hub angle as the interface: the rigid
    rotation (z = 0) plus the first `modes` hub-locked (clamped-free) modes of
    the FD link, q = T p with T = diag(1, Ψ).  The hub's damping (back-EMF,
    friction) and its coupling to the link stay exact; only link shapes above
    mode `modes` are dropped (the statics of the kept shapes are exact)."""
    M, C, K = fd_matrices(p, hub_damping)
    N = int(p.segments)
    if not 1 <= modes <= N:
        raise ValueError(f"modes = {modes} must be 1..{N} (the model's segments)")
    w2, Psi = scipy.linalg.eigh(K[1:, 1:], M[1:, 1:])     # ascending; Ψᵀ M_zz Ψ = 1
    Psi = Psi[:, :modes]
    Psi = Psi * np.where(Psi[-1] < 0.0, -1.0, 1.0)        # sign: each mode's tip positive
    nm = Psi.shape[1]
    T = np.zeros((N + 1, nm + 1))
    T[0, 0] = 1.0
    T[1:, 1:] = Psi
    h = p.L / N
    e = np.zeros(nm + 1)
    theta_row = e.copy()
    theta_row[0] = 1.0
    tip_row = e.copy()
    tip_row[1:] = Psi[-1]
    zpp0_row = e.copy()
    zpp0_row[1:] = (2.0 / (h * h)) * Psi[0]
    # the static tip-load deflection K_zz z = e_N f, scaled to z(L) = 1, in these coordinates
    z_static = np.linalg.solve(K[1:, 1:], np.eye(N)[-1])
    z_static /= z_static[-1]
    static = np.zeros(nm + 1)
    static[1:] = Psi.T @ (M[1:, 1:] @ z_static)
    return ModalModel(M=T.T @ M @ T, C=T.T @ C @ T, K=T.T @ K @ T, theta_row=theta_row,
                      tip_row=tip_row, zpp0_row=zpp0_row, tip_load_shape=static,
                      cantilever_hz=np.sqrt(np.clip(w2[:modes], 0.0, None)) / (2.0 * math.pi))


def curvature_row(p: Link, y: float) -> np.ndarray:
    """Row r over q = (θ, z_1..z_N) with z''(y) ≈ r · q, for 0 <= y < L.

    Linear interpolation between the FD curvature points of `fd_matrices`:
    κ_0 = 2 z_1/h² at y = 0 (the clamped-root ghost), κ_j = (z_{j+1} − 2 z_j +
    z_{j−1})/h² at y_j, and κ_N = 0 at the free tip (z''(L) = 0, (2)).  At y = 0
    the row is exactly the root curvature's: only q_1, with 2/h².

    Args:
        p: the link.
        y: the distance from the root [m].
    Returns:
        The row (length N + 1).
    """
    N = int(p.segments)
    h = p.L / N
    rows = np.zeros((N + 1, N + 1))                   # rows[j] = κ_j over q; rows[N] = 0
    rows[0, 1] = 2.0
    for j in range(1, N):
        rows[j, j + 1] = 1.0
        rows[j, j] = -2.0
        rows[j, j - 1] = 1.0 if j >= 2 else 0.0       # z_0 = 0 is not a coordinate (q_0 is θ)
    rows /= h * h
    s = float(y) / h
    j = min(int(math.floor(s)), N - 1)
    f = s - j
    if f == 0.0:
        return rows[j].copy()
    return (1.0 - f) * rows[j] + f * rows[j + 1]
