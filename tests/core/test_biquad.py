"""rtctl.core.biquad writes out two of scipy.signal's designs (importing scipy.signal costs a
run's start ~1.2 s): they must be scipy's, to the round-off of a dozen operations on numbers of
order one, over the rates and corners the loop uses and beyond."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from rtctl.core import biquad

RATES = [200.0, 500.0, 1000.0, 2000.0]


@pytest.mark.parametrize("fs", RATES)
def test_the_butterworth_lowpass_is_scipys(fs):
    for fc in (1.0, 5.0, 20.0, 0.2 * fs, 0.45 * fs):
        b, a = biquad.butterworth_lowpass(fc, fs)
        bs, as_ = signal.butter(2, fc, fs=fs)
        assert np.allclose(b, bs, rtol=1e-12, atol=1e-15) and np.allclose(a, as_, rtol=1e-12, atol=1e-15), fc


@pytest.mark.parametrize("fs", RATES)
def test_the_peak_is_scipys_iirpeak(fs):
    for f0 in (3.0, 57.0, 110.0, 0.4 * fs):
        if f0 >= 0.5 * fs:
            continue
        for q in (0.5, 1.0, 5.0, 30.0):
            b, a = biquad.peak(f0, q, fs)
            bs, as_ = signal.iirpeak(f0, q, fs=fs)
            assert np.allclose(b, bs, rtol=1e-12, atol=1e-15) and np.allclose(a, as_, rtol=1e-12, atol=1e-15), (f0, q)


def test_the_peak_has_unit_gain_and_zero_phase_at_its_centre_and_its_edges_f0_over_q_apart():
    """Independent of scipy: H(e^{jω}) = 1 at f0, and |H| = 1/√2 at two frequencies f0/q apart
    (the design's bandwidth in digital frequency: tan(Δω/2) = β, Orfanidis 11.3.19)."""
    fs, f0, q = 1000.0, 110.0, 1.0
    (b0, b1, b2), (_, a1, a2) = biquad.peak(f0, q, fs)

    def h(f):
        z = np.exp(-2j * np.pi * f / fs)
        return (b0 + b1 * z + b2 * z * z) / (1.0 + a1 * z + a2 * z * z)
    assert abs(h(f0) - 1.0) < 1e-12
    f = np.linspace(1.0, 0.499 * fs, 200001)            # 2.5 mHz apart
    edges = f[np.abs(np.abs(h(f)) - 1 / np.sqrt(2)) < 2e-5]
    lo, hi = edges.min(), edges.max()
    assert lo < f0 < hi and abs((hi - lo) - f0 / q) < 0.05
