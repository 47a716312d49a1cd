"""Two second-order IIR designs the loop builds at start-up, written out: importing
scipy.signal costs a run's start ~1.2–1.4 s (it parses its docstrings on import), and the
mode damper and the gauge-scale check each needed one function of it. Both are the textbook
closed forms scipy.signal uses (tests/core/test_biquad.py holds them to its results).

    b, a = butterworth_lowpass(fc, fs)      # scipy.signal.butter(2, fc, fs=fs)
    b, a = peak(f0, q, fs)                  # scipy.signal.iirpeak(f0, q, fs=fs)

Each returns (b0, b1, b2), (1, a1, a2) of H(z) = (b0 + b1 z⁻¹ + b2 z⁻²) / (1 + a1 z⁻¹ + a2 z⁻²).
"""

from __future__ import annotations

import math


def butterworth_lowpass(fc: float, fs: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The second-order Butterworth low-pass: the bilinear transform of 1 / (s² + √2 s + 1)
    with the corner prewarped, K = tan(π fc / fs)."""
    k = math.tan(math.pi * fc / fs)
    d = 1.0 + math.sqrt(2.0) * k + k * k
    b0 = k * k / d
    return (b0, 2.0 * b0, b0), (1.0, 2.0 * (k * k - 1.0) / d, (1.0 - math.sqrt(2.0) * k + k * k) / d)


def peak(f0: float, q: float, fs: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The second-order peak (resonator) at f0 with quality q: unit gain and zero phase at f0,
    −3 dB at f0 ± f0/(2q) (Orfanidis, Introduction to Signal Processing, eqs. 11.3.19–21)."""
    w0 = 2.0 * float(f0) / fs
    bw = w0 / float(q) * math.pi
    w0 = w0 * math.pi
    gain = 1.0 / (1.0 + math.tan(bw / 2.0))
    return ((1.0 - gain), 0.0, -(1.0 - gain)), (1.0, -2.0 * gain * math.cos(w0), 2.0 * gain - 1.0)
