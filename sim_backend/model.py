"""Semi-discretised flexible link (1)–(4): M q̈ + C q̇ + K q = B τ.

Grid: N segments, h = L/N, nodes y_i = i h.  Generalised coordinates

    q = (θ, z_1, …, z_N)          (z_0 = 0 is clamped, BC (3))

and the first-order state is ``x = [q, q̇]`` (length 2n, n = N + 1):

    x[0] = θ, x[i] = z(y_i) (i = 1..N), x[n] = θ̇, x[n+i] = ż(y_i).

The matrices come from the discrete energy (trapezoidal quadrature), so the
semi-discrete system is exactly energy-consistent:

    E = ½ I θ̇² + ½ Σ w_i ρ q̇_i² + ½ EI Σ v_j κ_j² + ½ T Σ h s_k²

with q̇_i = y_i θ̇ + ż_i (the total velocity), w_i = h (w_N = h/2),
curvatures κ_j at nodes j = 0..N-1 with weights v_0 = h/2, v_j = h, slopes
s_k = (z_k − z_{k−1})/h.  Then dE/dt = τ θ̇ − q̇ᵀ C q̇ = τ θ̇ − c Σ w_i q̇_i²
(the discrete ∫ c q̇²), exactly, for the discrete system.

This is the ghost-point finite-difference scheme for (1)–(3):
  * z'(0) = 0  →  ghost z_{−1} = z_1, so κ_0 = z''(0) = 2 z_1 / h²;
  * z''(L) = 0 →  ghost z_{N+1} = 2 z_N − z_{N−1}, so κ_N = 0;
  * (2) EI z'''(L) = T z'(L) says the tip shear flux vanishes: the tip node is
    a half cell (mass ρ h/2) whose only forces are the interior fluxes.
Interior rows are ρ q̈ + c q̇ = −EI z'''' + T z'' (1) with the 5-point and
3-point stencils.  The θ row of M q̈ + … eliminates to the hub equation (4):

    I θ̈ = EI κ_0 + T z_N + τ          (4), κ_0 = 2 z_1/h²

(discrete summation by parts; tests/sim check it against the assembled
system).  Damping acts on q̇ = yθ̇ + ż, so the
rigid rotation is damped as well.

Optional hub terms (plant realism): the input is u with hub torque
τ = g u − b θ̇ (g = `input_gain`; b = `hub_damping`: a motor's back-EMF
damping and/or viscous hub friction); b is added to C[0, 0] and g scales B.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from rtctl.rig.modal import fd_matrices, zoh
from rtctl.core.schema import check_range

from .params import LinkParams


class LinkModel:
    """Matrices and outputs of the semi-discrete model for one parameter set."""

    def __init__(self, params: LinkParams, *, input_gain: float = 1.0, hub_damping: float = 0.0):
        check_range("model.input_gain", float(input_gain), 0.0, lo_open=True)
        check_range("model.hub_damping", float(hub_damping), 0.0)
        self.params = p = params
        self.input_gain = float(input_gain)
        self.hub_damping = float(hub_damping)
        N = self.N = p.segments
        n = self.n = N + 1
        h = self.h = p.h
        self.y = np.arange(N + 1) * h                   # nodes y_0..y_N
        w = np.full(N, h)
        w[-1] = 0.5 * h                                  # tip half cell
        self.w = w

        # Mass, dissipation (c on y θ̇ + ż, + b θ̇² at the hub) and stiffness from the
        # discrete energy: one assembly for the simulator and the Kalman filter's model.
        self.M, self.C, self.K = M, C, K = fd_matrices(p, self.hub_damping)
        self.Bq = np.zeros(n)
        self.Bq[0] = self.input_gain

        Minv = np.linalg.inv(M)
        A = np.zeros((2 * n, 2 * n))
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -Minv @ K
        A[n:, n:] = -Minv @ C
        self.A = A
        self.B = np.concatenate([np.zeros(n), Minv @ self.Bq])
        self._zoh_cache: dict[float, np.ndarray] = {}
        self._zpp_scale = 2.0 / (h * h)

    # -- sizes / layout -----------------------------------------------------
    @property
    def nx(self) -> int:
        return 2 * self.n

    @property
    def i_tip(self) -> int:
        return self.N

    @property
    def i_theta_dot(self) -> int:
        return self.n

    # -- states -------------------------------------------------------------
    def initial_state(self, tip: float = 0.0, theta: float = 0.0) -> np.ndarray:
        """From rest: θ(0) = theta and z(y, 0) = tip (3ξ² − ξ³)/2, ξ = y/L.

        The static tip-load shape (the link just released from a tip push).
        It satisfies z(0) = z'(0) = z''(L) = 0 (3); as any tip-loaded shape it
        carries a tip shear, i.e. it does not satisfy (2) — it is an initial
        condition, not an equilibrium.  The paper's "z(y,0) = 0.5 s² m" is
        garbled (docs/sources.md, "The paper"); this is our documented replacement.
        """
        x = np.zeros(self.nx)
        xi = self.y[1:] / self.params.L
        x[0] = theta
        x[1:self.n] = tip * (3.0 * xi ** 2 - xi ** 3) / 2.0
        return x

    # -- outputs ------------------------------------------------------------
    def zpp0(self, x) -> float:
        """Root curvature z''(0) = 2 z_1/h² (ghost point z_{−1} = z_1)."""
        return float(x[1]) * self._zpp_scale

    def outputs(self, x) -> tuple[float, float, float, float]:
        """(θ, θ̇, z(L), z''(0)) as Python floats."""
        return float(x[0]), float(x[self.n]), float(x[self.N]), float(x[1]) * self._zpp_scale

    def profile(self, x, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(y, z(y)) including the clamped root z_0 = 0."""
        z = np.empty(self.N + 1) if out is None else out
        z[0] = 0.0
        z[1:] = x[1:self.n]
        return self.y, z

    # -- energy -------------------------------------------------------------
    def energy(self, x) -> float:
        """E = ½ q̇ᵀ M q̇ + ½ qᵀ K q (the discrete form of the paper's energy)."""
        q, qd = x[:self.n], x[self.n:]
        return 0.5 * float(qd @ self.M @ qd) + 0.5 * float(q @ self.K @ q)

    def power(self, x, u: float) -> float:
        """dE/dt = τ θ̇ − c ∫ q̇² (− b θ̇² with a motor), for input u."""
        qd = x[self.n:]
        return self.input_gain * u * float(qd[0]) - float(qd @ self.C @ qd)

    # -- modes --------------------------------------------------------------
    def natural_frequencies_hz(self, hub: str = "free", count: int = 5) -> np.ndarray:
        """Undamped natural frequencies [Hz] of the discrete model.

        hub = "free": the rigid 0 Hz rotation is excluded; "locked": θ ≡ 0.
        """
        if hub == "free":
            w2 = scipy.linalg.eigh(self.K, self.M, eigvals_only=True)
            w2 = np.sort(w2)[1:]                         # drop the rigid mode
        elif hub == "locked":
            w2 = scipy.linalg.eigh(self.K[1:, 1:], self.M[1:, 1:], eigvals_only=True)
            w2 = np.sort(w2)
        else:
            from rtctl.core.errors import ConfigError
            raise ConfigError(f"hub = {hub!r} is not allowed; use 'free' or 'locked'")
        return np.sqrt(np.clip(w2[:count], 0.0, None)) / (2.0 * math.pi)

    def max_omega(self) -> float:
        """Highest undamped natural angular frequency [rad/s] (hub free)."""
        w2 = scipy.linalg.eigh(self.K, self.M, eigvals_only=True)
        return math.sqrt(max(float(w2.max()), 0.0))

    # -- exact ZOH ----------------------------------------------------------
    def zoh_matrix(self, dt: float) -> np.ndarray:
        """[Φ Γ] (nx × (nx+1)) with x⁺ = Φ x + Γ u for u held over dt, exact:
        expm of the augmented matrix [[A, B], [0, 0]] dt.  Cached by dt."""
        key = float(dt)
        m = self._zoh_cache.get(key)
        if m is None:
            m = np.ascontiguousarray(zoh(self.A, self.B, key))
            self._zoh_cache[key] = m
        return m
