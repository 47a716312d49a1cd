"""HIFTC tuned: the paper's law (9)–(26) plus switchable, documented extensions.

The core is the paper's law of `rtctl.control.hiftc.HIFTC` unchanged
(stabilising sign, adaptive laws (22)–(25), projection (26), inverse (9)–(11)
or the exact one); the extensions are the kernel's switchable terms
(`rtctl.control.hiftc_kernel`, G[TUNED] = 1), in two places:

* the errors — θ_e and the velocity in u_a and (21) are taken against a
  smooth reference θ_r(t) (rtctl.control.reference) instead of the step
  θ_d: θ_e = θ − θ_r, velocity = θ̇ − θ̇_r. Metrics stay against θ_d.
  Optional integral action inside u_a: θ_e ← θ_e + λ_i ∫θ_e dt (clamped).
* terms added to u_fd *before* the hysteresis inverse, so the inverse
  compensates them too:
    - feedforward J θ̈_r, J = I + ρL³/3 the nominal rigid inertia (a switch;
      off in the shipped set, where it makes no difference);
    - filtered root-strain feedback (the beam damping the paper's law lacks):
          τ_s = EI · G/(s + a) · (z''(0) − z''_r(0)),
          z''_r(0) = −ρ L³ θ̈_r / (3 EI)   (the quasi-static root curvature the
                                            reference's own acceleration causes)
      G/(s + a) acts like an integrator at the first mode (a ≪ ω1): the hub is
      commanded to move with a velocity in phase with the root moment, which
      is what takes energy out of the link; above a the gain rolls off at
      −20 dB/decade, which keeps modes 3–5 (68–213 Hz) from going unstable
      through the sampled strain channel. Its DC gain G/a is finite, so a
      static strain never shifts the steady state.
    - the mode damper (off unless mode_damping_gain ≠ 0): EI k_m BP(z''(0) −
      z''_r(0)), a broad band-pass (scipy.signal.iirpeak's peak at the loop rate: rtctl.core.biquad)
      around one high mode, in phase with the root moment there — where the
      strain filter above is in quadrature (G/(jω)) and damps nothing.
* the plan's duration, from a deflected start (`deflection_plan`, off in the
  shipped set): a step released from a link whose tip is far off the hub's line
  relative to the step (ρ = |z(L)| / (L |θ_d − θ0|) > deflection_ratio) gets
  reference_time_s + deflection_stretch_s · ln(ρ / deflection_ratio), so it
  arrives after the hub swing of the release has decayed (rtctl.control.reference).
* after a host stall (overrun): the reference is bridged from the measured
  θ, θ̇ back onto the plan, the integral and the strain filter see one
  period, and the strain channel is softened for a while.

Every extension is a key of `[extensions]` in `presets/gains/tuned.toml` and
can be switched off (docs/study.md lists them with why). The gain keys of
HIFTCGains sit at the top level of the same file.

    create()                         # the shipped tuned set
    create({"beta2": 30.0})          # HIFTCGains keys override, validated
    create({"strain_gain": 0.0})     # TunedExtensions keys override, validated
    create({"extensions": {...}})    # or as a table
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from ..core.biquad import peak
from ..core.signals import Signal
from ..core.errors import ConfigError
from ..core.schema import from_mapping, meta
from . import hiftc_kernel as K
from .gains import GAINS_DIR, PAPER_LINK, HIFTCGains, load_gains_file
from .hiftc import HIFTC, _Slot
from .reference import KINDS, R_SIZE, R_T, reference_block

TUNED_PATH = GAINS_DIR / "tuned.toml"
WHERE = "controller.params"
MODE_DAMPING_RATE_HZ = 1000.0      # the loop rate at which the mode damper's gain is mode_damping_gain


@dataclass(frozen=True)
class TunedExtensions:
    """The extensions to the paper's law; each documented in docs/study.md."""

    reference: str = field(default="minjerk", metadata=meta(choices=KINDS,
                           doc="step = the paper's θ_d at t = 0; minjerk = quintic path"))
    reference_time_s: float = field(default=0.5, metadata=meta(0.0, 60.0))
    deflection_plan: bool = field(default=False, metadata=meta(
        doc="a start with the link deflected: the plan lasts reference_time_s + deflection_stretch_s "
            "ln(rho / deflection_ratio), rho = |z(L)| / (L |theta_d - theta|) at the first tick"))
    deflection_ratio: float = field(default=0.25, metadata=meta(0.0, 1e6, lo_open=True,
                                    doc="rho up to which the plan keeps reference_time_s"))
    deflection_stretch_s: float = field(default=0.125, metadata=meta(0.0, 60.0,
                                        doc="[s] added to the plan per e-fold of rho beyond deflection_ratio"))
    feedforward: bool = True                      # add J θ̈_r
    strain_feedback: bool = True                  # add EI G/(s+a) (z''(0) - z''_r(0))
    strain_gain: float = field(default=300.0, metadata=meta(0.0, 1e5, doc="G [1/s]"))
    strain_corner_rad_s: float = field(default=10.0, metadata=meta(0.0, 1e4, lo_open=True,
                                       doc="a [rad/s], the filter's corner"))
    strain_reference: bool = True                 # subtract z''_r(0) = -rho L^3 θ̈_r / (3 EI)
    mode_damping_gain: float = field(default=0.0, metadata=meta(-1e3, 1e3,
        doc="k_m: adds EI k_m BP(z''(0) - z''_r(0)), a band-pass on the root strain at mode_damping_hz "
            "(0 = off)"))
    mode_damping_hz: float = field(default=57.0, metadata=meta(0.0, 1e4, lo_open=True,
                                   doc="[Hz] the band-pass's centre (the model's mode to damp)"))
    mode_damping_q: float = field(default=1.0, metadata=meta(0.0, 100.0, lo_open=True,
                                  doc="the band-pass's Q (low: broad, tolerates a frequency error)"))
    mode_damping_hold_lead_rate_hz: float = field(default=0.0, metadata=meta(0.0, 1e6,
        doc="[Hz] at loop rates from this on, drop the band-pass's zero at Nyquist, (1 + 1/z)/2, whose "
            "phase is the sample-and-hold's half-period lag: the damper leads by it (0 = never; at slow "
            "loops the gain it adds near Nyquist feeds the high modes)"))
    mode_damping_rate_exponent: float = field(default=0.0, metadata=meta(-4.0, 4.0,
        doc="p: at loop rate f the damper's gain is k_m (f / 1 kHz)^p (p > 0: less at slower loops, whose "
            "sampling lag bounds it; 0 = k_m at every rate)"))
    integral_rate: float = field(default=0.0, metadata=meta(0.0, 1e3,
                                 doc="λ_i [1/s]: θ_e in u_a becomes e + λ_i ∫e dt (0 = off, the paper)"))
    integral_limit_rad: float = field(default=0.01, metadata=meta(0.0, 1.0, lo_open=True,
                                      doc="anti-windup: abs(λ_i ∫e) is clamped here [rad]"))
    overrun_recovery: bool = field(default=True, metadata=meta(
        doc="after a host stall (dt > overrun_factor periods): re-plan the reference from the "
            "measured θ, θ̇; laws over one period; no integral over the gap"))
    overrun_factor: float = field(default=2.5, metadata=meta(1.0, 1e6, lo_open=True,
                                  doc="dt above this many loop periods is an overrun"))
    overrun_bridge_s: float = field(default=0.3, metadata=meta(0.0, 60.0,
                                    doc="the reference returns from the measured state to the plan in this time"))
    overrun_strain_factor: float = field(default=0.25, metadata=meta(0.0, 1.0,
        doc="the strain channel's gain is scaled by this until overrun_hold_s after the last overrun"))
    overrun_hold_s: float = field(default=1.0, metadata=meta(0.0, 1e6))
    saturation_freeze: bool = field(default=True, metadata=meta(
        doc="anti-windup: (22)-(25) and the integral frozen while u_fd exceeds the torque limit"))
    # The link the controller assumes (default the paper's; a run gives its rig's, rtctl.run.config).
    EI_nom: float = field(default=PAPER_LINK.EI, metadata=meta(0.0, lo_open=True, doc="[N m^2]"))
    rho_nom: float = field(default=PAPER_LINK.rho, metadata=meta(0.0, lo_open=True, doc="[kg/m]"))
    L_nom: float = field(default=PAPER_LINK.L, metadata=meta(0.0, lo_open=True, doc="[m]"))


_EXT_KEYS = {f.name for f in fields(TunedExtensions)}
_GAIN_KEYS = {f.name for f in fields(HIFTCGains)}


class TunedHIFTC(HIFTC):
    """HIFTC with a smooth reference, feedforward and filtered root-strain feedback."""

    name = "hiftc-tuned"
    # θ_d is the set-point; what this controller tracks is its own plan θ_r (min-jerk
    # from the first sample's θ to θ_d, bridged after a host stall): recorded as theta_ref
    signals = HIFTC.signals + (
        Signal("theta_ref", "rad", "the planned reference θ_r(t) the tuned controller tracks (min-jerk to θ_d)",
               plot="/hub/angle", label="θ_r (planned reference)"),)
    strain_state = _Slot("_s", K.STRAIN_STATE)   # G/(s+a) filter output [1/m]
    tau_strain = _Slot("_s", K.TAU_STRAIN)
    tau_ff = _Slot("_s", K.TAU_FF)
    tau_mode = _Slot("_s", K.TAU_MODE)           # the mode damper's torque (mode_damping_gain)
    _ie = _Slot("_s", K.IE)                      # ∫(θ − θ_r) dt
    replans = _Slot("_s", K.REPLANS, int)        # reference bridges after overruns
    plan_time_s = _Slot("_s", K.REF + R_T)        # the plan's duration (set at the first tick)

    def __init__(self, gains: HIFTCGains, ext: TunedExtensions | None = None):
        self.ext = e = ext or TunedExtensions()
        self._ref_block = reference_block(e.reference, e.reference_time_s)
        self.J = gains.I_nom + e.rho_nom * e.L_nom ** 3 / 3.0       # rigid-link inertia
        super().__init__(gains, name="hiftc-tuned")
        self.overrun_factor = e.overrun_factor if e.overrun_recovery else 0.0
        self.freeze_saturated = e.saturation_freeze
        self.overrun_freeze_s = e.overrun_bridge_s     # no adaptation while bridging back

    def _params(self, G: list) -> None:
        e = self.ext
        G[K.TUNED] = 1.0
        G[K.FF] = 1.0 if e.feedforward else 0.0
        G[K.J] = self.J
        G[K.SREF] = 1.0 if e.strain_reference else 0.0
        G[K.ZR_PER_ACC] = -e.rho_nom * e.L_nom ** 3 / (3.0 * e.EI_nom)
        G[K.G_STRAIN] = e.strain_gain if e.strain_feedback else 0.0
        G[K.A_STRAIN] = e.strain_corner_rad_s
        G[K.EI] = e.EI_nom
        G[K.G_MODE] = e.mode_damping_gain      # its biquad is designed in configure_loop
        G[K.L_I] = e.integral_rate
        G[K.I_LIM] = e.integral_limit_rad / e.integral_rate if e.integral_rate > 0.0 else 0.0
        # The plant ran open-loop on the held torque: measured θ, θ̇ are far from
        # the plan, and kp = 103 N m/rad would answer a 10 mrad gap with the full
        # torque limit (held through the next stall, that trips the run). Bridge
        # the reference from where the hub is, moving as it moves (e = ė = 0
        # now), back onto the plan over overrun_bridge_s.
        G[K.BRIDGE_S] = e.overrun_bridge_s
        G[K.STRAIN_AFTER_OVERRUN] = e.overrun_strain_factor
        G[K.HOLD_S] = e.overrun_hold_s
        # The release of a deflected link swings the hub by an amount set by the
        # deflection: a small step planned as usual arrives while the swing lasts.
        G[K.DEFL_RATIO] = e.deflection_ratio if e.deflection_plan else 0.0
        G[K.DEFL_STRETCH_S] = e.deflection_stretch_s
        G[K.L_LINK] = e.L_nom

    def configure_loop(self, rate_hz: float, torque_limit_nm: float) -> None:
        super().configure_loop(rate_hz, torque_limit_nm)
        e = self.ext
        if e.mode_damping_gain != 0.0:
            G = self._g
            if not 0.0 < e.mode_damping_hz < 0.5 * rate_hz:
                raise ConfigError(f"{WHERE}.mode_damping_hz = {e.mode_damping_hz} must lie below the loop's "
                                  f"Nyquist frequency {0.5 * rate_hz:g} Hz; lower it or set mode_damping_gain = 0")
            b, a = peak(e.mode_damping_hz, e.mode_damping_q, rate_hz)     # unit gain, zero phase at the centre
            if 0.0 < e.mode_damping_hold_lead_rate_hz <= rate_hz:
                # b0 (1 - 1/z)(1 + 1/z) -> 2 b0 (1 - 1/z): (1 + 1/z)/2 = cos(w h/2) e^(-j w h/2) is the
                # hold's half-period lag (without it, at 500 Hz, the damper grew mode 4, ~110 Hz: docs/study.md)
                b = (2.0 * b[0], -2.0 * b[0], 0.0)
            G[K.MODE_B0], G[K.MODE_B1], G[K.MODE_B2] = (float(v / a[0]) for v in b)
            G[K.MODE_A1], G[K.MODE_A2] = float(a[1] / a[0]), float(a[2] / a[0])
            if e.mode_damping_rate_exponent != 0.0:
                G[K.G_MODE] = e.mode_damping_gain * (rate_hz / MODE_DAMPING_RATE_HZ) ** e.mode_damping_rate_exponent

    def reset(self) -> None:
        super().reset()
        S = self._s
        S[K.REF:K.REF + R_SIZE] = self._ref_block
        S[K.DEGRADED_UNTIL] = -math.inf


def load_tuned_file(path: str | Path = TUNED_PATH) -> dict:
    return load_gains_file(str(path))


def split_params(data: Mapping[str, Any], where: str = WHERE) -> tuple[dict, dict]:
    """(HIFTCGains keys, TunedExtensions keys) from one flat mapping, which may
    also carry an `extensions` table. Unknown keys → one-line ConfigError."""
    gains, ext = {}, {}
    for k, v in data.items():
        if k == "extensions":
            if not isinstance(v, Mapping):
                raise ConfigError(f"{where}.extensions must be a table")
            ext.update(v)
        elif k in _GAIN_KEYS:
            gains[k] = v
        elif k in _EXT_KEYS:
            ext[k] = v
        else:
            raise ConfigError(f"unknown key {where}.{k}; allowed keys: the HIFTC gains "
                              f"({', '.join(sorted(_GAIN_KEYS))}) or the extensions "
                              f"({', '.join(sorted(_EXT_KEYS))})")
    return gains, ext


def tuned_config(params: Mapping[str, Any] | None = None,
                 path: str | Path = TUNED_PATH) -> tuple[HIFTCGains, TunedExtensions]:
    base_g, base_e = split_params(load_tuned_file(path), where=str(Path(path).name))
    over_g, over_e = split_params(params or {})
    gains = from_mapping(HIFTCGains, {**base_g, **over_g}, where=WHERE)
    ext = from_mapping(TunedExtensions, {**base_e, **over_e}, where=f"{WHERE}.extensions")
    return gains, ext


def effective_gains(gains: HIFTCGains, rho: float | None = None) -> dict:
    """The linear gains the law acts with near zero error: z1 at u_a = 0 (with
    h_hat(0), r(0)), kp = rho_hat z1 beta2 and kd = rho_hat z1 alpha."""
    rho = gains.rho0 if rho is None else rho
    r = gains.r0 + gains.r1
    h = gains.h0
    z1 = gains.k + (h * h / r if r > 0 else 0.0) / (4.0 * gains.delta)
    return {"z1": z1, "kp_nm_per_rad": rho * z1 * gains.beta2, "kd_nm_s_per_rad": rho * z1 * gains.alpha}


def create(params: dict | None = None) -> TunedHIFTC:
    """Registry entry (`hiftc-tuned`, `hiftc`): the shipped tuned set + overrides."""
    gains, ext = tuned_config(params)
    return TunedHIFTC(gains, ext)
