"""The linear model of a run config's rig, as a state-space system.

The simulator (`sim_backend.plant.driven_model`) runs the FD link of the
config's `[plant]` driven by its actuator: input the command (motor volts,
or hub torque for an ideal source), hub torque τ = g V − b θ̇ (rtctl.rig.motor),
viscous hub friction.  Written as

    ẋ = A x + B u,    y = C x + D u,    x = (θ, z_1..z_N, θ̇, ż_1..ż_N)

with the outputs the rig measures or the study scores: θ [rad], z(L) [m],
z''(0) [1/m] and the strain gauge's volts without their offset
(gain · z''(0)).  `discretised(rate)` is the exact ZOH at a loop rate through
rtctl.rig.modal.zoh — the propagator the simulator steps and the Kalman filter
predicts with.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from rtctl.rig.modal import zoh

from .model import LinkModel
from .plant import SimConfig, driven_model

OUTPUTS = (("theta", "rad"), ("z_tip", "m"), ("zpp0", "1/m"), ("strain_v", "V"))


@dataclass(frozen=True)
class StateSpace:
    """ẋ = A x + B u, y = C x + D u (dt = 0), or x⁺ = A x + B u at period dt."""

    A: np.ndarray
    B: np.ndarray          # [nx, 1]
    C: np.ndarray          # [ny, nx]
    D: np.ndarray          # [ny, 1]
    dt: float              # 0 = continuous
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    output_names: tuple[str, ...]
    output_units: tuple[str, ...]

    def output(self, name: str) -> int:
        return self.output_names.index(name)

    def discretised(self, rate_hz: float) -> "StateSpace":
        """The exact ZOH of the continuous model at `rate_hz` (u held over each period)."""
        if self.dt:
            raise ValueError("already discrete")
        nx = self.A.shape[0]
        phi = zoh(self.A, self.B, 1.0 / rate_hz)
        return dataclasses.replace(self, A=phi[:, :nx], B=phi[:, nx:], dt=1.0 / rate_hz)

    def poles(self) -> np.ndarray:
        """Eigenvalues of A (continuous: s; discrete: z)."""
        return np.linalg.eigvals(self.A)

    def frequency_response(self, f_hz: np.ndarray) -> np.ndarray:
        """H(f) [ny, len(f)]: C (sI − A)⁻¹ B + D at s = j2πf, or z = e^{j2πf dt}."""
        s = 2j * np.pi * np.asarray(f_hz, dtype=float)
        pts = np.exp(s * self.dt) if self.dt else s
        # in A's eigenbasis the resolvent is diagonal: one eig instead of a solve per frequency
        lam, V = np.linalg.eig(self.A)
        cv = self.C @ V
        vb = np.linalg.solve(V, self.B[:, 0])
        return cv @ (vb[:, None] / (pts[None, :] - lam[:, None])) + self.D[:, :1]


def link_model(base: SimConfig) -> LinkModel:
    """The simulator's driven FD model of a `[plant]` (the same object SimPlant steps)."""
    return driven_model(base.link_params(), base.motor_params(), float(base.resolved("hub_friction_nm_s")))


def state_space(base: SimConfig) -> StateSpace:
    """The continuous linear model of the simulator's `[plant]` (outputs OUTPUTS).

    Args:
        base: the run config's `[plant]` as a SimConfig (sim_backend.rig_model.base_config).
    Returns:
        The StateSpace with dt = 0; its input is the command the plant takes."""
    model = link_model(base)
    n, N = model.n, model.N
    gain = float(base.resolved("strain_gain_v_per_curvature"))
    C = np.zeros((len(OUTPUTS), model.nx))
    C[0, 0] = 1.0
    C[1, N] = 1.0
    C[2, 1] = model._zpp_scale
    C[3, 1] = gain * model._zpp_scale
    volts = base.motor_params() is not None
    names = ("theta",) + tuple(f"z_{i}" for i in range(1, n)) + ("theta_dot",) \
        + tuple(f"z_{i}_dot" for i in range(1, n))
    units = ("rad",) + ("m",) * N + ("rad/s",) + ("m/s",) * N
    return StateSpace(A=model.A.copy(), B=model.B.reshape(-1, 1).copy(), C=C,
                      D=np.zeros((len(OUTPUTS), 1)), dt=0.0, state_names=names, state_units=units,
                      input_names=("volts" if volts else "torque",), input_units=("V" if volts else "N m",),
                      output_names=tuple(o for o, _ in OUTPUTS), output_units=tuple(u for _, u in OUTPUTS))
