"""The strain gauge's channel beyond the paper's ideal root gauge (each part off by default).

* Position y_g: the gauge reads z''(y_g), interpolated between the FD
  curvature points (rtctl.rig.modal.curvature_row); y_g = 0 is the root
  curvature z''(0) of today's plant, on the plant's own path (bit-identical).
* The amplifier's first-order low-pass, ṡ = ω_c (z''(y_g) − s), ω_c = 2π f_c:
  linear, so it is one more state of the exact ZOH.  Its input is a row of
  the link's state, so [x; s] has the augmented matrix [[A, 0], [ω_c r, −ω_c]]
  and s⁺ = φ·x + a s + γ u is the last row of that system's [Φ Γ], exact for
  the link's own motion inside the period (tests/sim/test_sim_gauge.py checks
  it against the first-order step and frequency responses).
* The ADC's range: the volts saturate at ±range (a Q2-USB analog input:
  ±10 V); the plant counts the clipped samples in its stats().
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.rig.modal import zoh


class GaugeLowpass:
    """The exact per-period update of the amplifier's low-pass on a linear plant."""

    def __init__(self, A: np.ndarray, B: np.ndarray, row: np.ndarray, cutoff_hz: float, dt: float):
        """Args:
            A, B: the plant's continuous x' = A x + B u (nx × nx, nx).
            row: the filter's input z''(y_g) = row · x (length nx).
            cutoff_hz: the cutoff f_c [Hz].
            dt: the period the input u is held over [s].
        """
        nx = A.shape[0]
        wc = 2.0 * math.pi * float(cutoff_hz)
        aug = np.zeros((nx + 1, nx + 1))
        aug[:nx, :nx] = A
        aug[nx, :nx] = wc * np.asarray(row, dtype=float)
        aug[nx, nx] = -wc
        last = zoh(aug, np.concatenate([B, [0.0]]), dt)[nx]
        self._phi = np.ascontiguousarray(last[:nx])        # φ
        self._a = float(last[nx])                          # e^{−ω_c dt}
        self._g = float(last[nx + 1])                      # γ

    def step(self, x: np.ndarray, s: float, u: float) -> float:
        """The filter's output after one period from x and s at its start, u held."""
        return float(self._phi @ x) + self._a * s + self._g * u


def clip(v: float, limit: float) -> tuple[float, bool]:
    """(v saturated at ±limit, whether it was clipped)."""
    if v > limit:
        return limit, True
    if v < -limit:
        return -limit, True
    return v, False
