"""Frequency response of a rig: the model's, analytic, and the record's, estimated.

The model's: the driven FD model of a run config's `[plant]`
(sim_backend.linear_model) at the record's rate, as the record sees it —
the exact ZOH with the command reaching the plant `delay` periods late,

    y(z)/u(z) = C (zI − Φ)⁻¹ (Γ_b + Γ_a z⁻¹) z⁻ᵈ        (d = ⌊delay⌋, Γ_a, Γ_b: its fraction)

for command → θ and command → strain volts.  The record's: the H1 estimate
Ĥ = P_uy / P_uu from Welch's averaged periodograms (scipy.signal.csd, welch;
Hann segments, half overlapping) with the coherence γ² = |P_uy|² / (P_uu P_yy).
Its random error (Bendat & Piersol, Random Data, §9.2.4) is, relative to |H|,

    ε(f) = √(1 − γ²) / (|γ| √(2 n_d))

for both the magnitude and the phase [rad], n_d the number of independent
averages (counted here as the non-overlapping segments: the half overlap's
extra segments are not independent, so this errs on the large side).

The hub-free modes are the poles of both responses; the hub-locked
(cantilever) modes are the zeros of command → θ — the frequencies at which
the link's root moment cancels the motor's torque and the hub stands still.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .integrators import delayed_zoh_matrix
from .linear_model import link_model, state_space
from .plant import SimConfig
from .recording import Recording

CHANNELS = ("theta", "strain_v")
SEGMENT_S = 4.0            # Welch segment [s]: 0.25 Hz resolution, the first mode's peak resolved


@dataclass
class Empirical:
    """The record's response: f [Hz], H1 estimate and coherence per channel, averages."""

    f: np.ndarray
    H: dict               # channel -> complex array
    coherence: dict       # channel -> γ²
    averages: int         # n_d: non-overlapping segments

    def relative_error(self, channel: str) -> np.ndarray:
        """ε(f): the estimate's random error relative to |H| (magnitude; phase in rad)."""
        g2 = np.clip(self.coherence[channel], 1e-12, 1.0)
        return np.sqrt(1.0 - g2) / (np.sqrt(g2) * math.sqrt(2.0 * self.averages))


def segment_length(n: int, rate_hz: float) -> int:
    """Welch segment: SEGMENT_S long, shorter on a short record (at least 8 averages)."""
    return int(min(round(SEGMENT_S * rate_hz), max(64, n // 8)))


def empirical(rec: Recording, nperseg: int | None = None) -> Empirical:
    """The H1 estimate and coherence of command → θ and → strain volts from a record.

    Args:
        rec: a record (the command the plant applied, θ, the strain volts).
        nperseg: Welch segment length in samples (default `segment_length`).
    Returns:
        An `Empirical`; strain is missing on a rig without a gauge."""
    from scipy import signal          # here: scipy.signal costs every `rtctl` start ~0.6 s
    n = len(rec.t)
    seg = nperseg or segment_length(n, rec.rate_hz)
    u = rec.command - np.mean(rec.command)
    kw = {"fs": rec.rate_hz, "nperseg": seg, "window": "hann", "detrend": "linear"}
    f, puu = signal.welch(u, **kw)
    H, coh = {}, {}
    for ch, y in (("theta", rec.theta), ("strain_v", rec.strain)):
        if y is None:
            continue
        _, puy = signal.csd(u, y, **kw)
        _, coh[ch] = signal.coherence(u, y, **kw)
        H[ch] = puy / np.where(puu > 0, puu, np.inf)
    return Empirical(f=f, H=H, coherence=coh, averages=max(1, n // seg))


def analytic(base: SimConfig, rate_hz: float, delay: float, f_hz: np.ndarray) -> dict:
    """The model's response at f_hz as the record sees it: channel -> complex H(e^{j2πf/rate}).

    Args:
        base: the model (a run config's [plant]).
        rate_hz: the record's sample rate.
        delay: the command's lateness in periods (any real >= 0; what replay uses).
        f_hz: frequencies [Hz] (below rate_hz / 2).
    Returns:
        {"theta": ..., "strain_v": ...} [rad / unit command, V / unit command]."""
    ss = state_space(base)
    d = int(math.floor(delay + 1e-12))
    frac = max(0.0, float(delay) - d)
    nx = ss.A.shape[0]
    dt = 1.0 / rate_hz
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * dt)
    if frac < 1e-9:
        disc = ss.discretised(rate_hz)
        H = disc.frequency_response(f_hz)
    else:                               # Γ_b now, Γ_a one period later
        phi = delayed_zoh_matrix(link_model(base), dt, frac)
        Ha = dataclasses.replace(ss, A=phi[:, :nx], B=phi[:, nx:nx + 1], dt=dt).frequency_response(f_hz)
        Hb = dataclasses.replace(ss, A=phi[:, :nx], B=phi[:, nx + 1:], dt=dt).frequency_response(f_hz)
        H = Hb + Ha / z
    H = H * z ** (-d)
    return {ch: H[ss.output(ch)] for ch in CHANNELS}


def modes_hz(base: SimConfig, count: int = 3) -> dict:
    """Undamped hub-free (poles) and hub-locked (zeros of command → θ) frequencies [Hz]."""
    m = link_model(base)
    return {"free": [float(v) for v in m.natural_frequencies_hz("free", count)],
            "locked": [float(v) for v in m.natural_frequencies_hz("locked", count)]}
