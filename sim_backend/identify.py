"""`rtctl identify`: fit the simulator's model of the link to recorded runs.

    rtctl identify RUN_DIR [RUN_DIR ...] --config BASE --out FILE.toml
                   [--holdout RUN_DIR ...] [--json FILE] [--fit KEY,KEY,...]
                   [--fit-effects coulomb,tip_mass,gauge,backlash|auto]

Output error on the project's own model (`sim_backend.rig_model`: the FD
link, the motor, the hub friction, the exact ZOH at the record's rate),
driven by the command each record says the plant applied, compared with
only what the rig measures: θ and the strain-gauge volts.  Steps:

1. Load and check the records (`sim_backend.recording`) and that they come
   from the rig BASE describes (actuator kind, torque limit, encoder quantum).
2. Starts: BASE, the peaks of the measured command → strain spectrum
   matched by the model's first two oscillatory poles (moving EI and I;
   on a closed-loop or band-limited record those peaks are the loop's, so
   this is one start, never the only one), and BASE with EI and I moved
   (START_FACTORS); the sensor constants of each by linear least squares.
3. Can the records identify each parameter?  The Jacobian at the first
   estimate with the sensors' noise floor gives each one's attainable
   relative error; above 100 % the parameter is held at BASE (warned,
   naming the keys it trades off with); no dynamic one left, a constant
   gauge, a still hub: an error naming the reason.
4. From every start `scipy.optimize.least_squares` (`sim_backend.output_error`)
   on growing windows of the records (2 s, 4 s, ... the whole: the basin
   around a sharp resonance narrows with the cycles fitted), each channel
   scaled by its spread; the lowest cost wins.
5. The input delay of the rig (a command that takes effect late; a serial
   device latches it at its next tick) by a profile over PROFILE_DELAYS
   (the rest refitted at each integer), then freed as a real number
   (`integrators.delayed_zoh_matrix`, exact); then each channel scaled by
   its residual (maximum likelihood for white sensor noise) with a robust
   soft-L1 loss.
6. Standard errors from the Jacobian, warnings for huge errors and flat
   directions, the fitted modes next to the measured peaks, NRMSE on the
   fitting records and on held-out ones (their θ zero, strain offset and
   initial deflection re-fitted, nothing else).
6b. The rig effects (`--fit-effects`: hub Coulomb friction, the tip mass, the
   gauge's position and low-pass; `auto`: those the score test finds after the
   plain fit): fitted from the plain fit, BASE and a screen of the effects'
   levels (`screen_effects`), the starts competing on the first window; a fitted
   tip mass or backlash profiled (`profile_effect`; backlash also screened in the
   play at each integer delay, `screen_play`), the fit restarted from a lower
   cost; then a score test (`missed_effects`) of every effect left out — one the
   records show is warned, a large one refuses the fit.
7. The quality gate (`quality_gate`): held-out NRMSE above GATE_NRMSE, a
   standard error above GATE_STDERR, a key at its box's edge → the report's
   last line says REFUSED, both files carry `refused_by_identify` (the
   loaders refuse them) and `main` returns 1.

Writes FILE.toml (a run config that `extends` BASE with the fitted [plant]
keys, the estimator's strain calibration and the Kalman filter's link
model [estimator.kalman]) and, with --json, the numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtctl.core import paths
from rtctl.control.gains import NOMINAL_PARAMS
from rtctl.core.errors import ConfigError
from rtctl.core.tomlfile import looks_like_path
from rtctl.rig import MotorSpec, Rig, rig_toml

from .output_error import (GAIN_KEY, LOG_BOUND, OFFSET_KEY, Nuisance, Problem, Progress,
                           channel_scales, fit_nuisance, nrmse)
from .recording import RecordError, Recording, load_recording
from .plant import SimConfig
from .rig_model import (DYNAMIC_KEYS, EFFECT_KEYS, EFFECTS, FIT_KEYS, HELD_KEYS, MOTOR_KEYS, RigModel,
                        base_config, stable_friction)

UNITS = {"EI": "N m^2", "c": "N s/m^2", "I": "kg m^2", "T": "N", "hub_friction_nm_s": "N m s/rad",
         "motor_k_t": "N m/A", "motor_R_m": "ohm", GAIN_KEY: "V per 1/m", OFFSET_KEY: "V",
         "tip_mass_kg": "kg", "coulomb_friction_nm": "N m", "gauge_position_m": "m", "gauge_lowpass_hz": "Hz",
         "backlash_rad": "rad"}
UNIDENTIFIABLE = 1.0          # attainable relative error above this: held at BASE
HUGE_ERROR = 0.25             # fitted relative standard error above this: warned
FLAT_CORRELATION = 0.995      # |correlation| of two estimates above this: a flat direction
DAQ_RANGE_V = 10.0            # a DAQ's analog range +-[V] (a Q2-USB's) where the rig states no adc_range_v
AT_RANGE = 0.999              # |sample| at or above this fraction of the range: clipped
SHOWN_CORRELATION = 0.9       # |correlation| of two estimates above this: printed in the report
WELCH_SEGMENT = 4096           # longest Welch segment (0.24 Hz at 1 kHz)
COHERENT = 0.9                # coherence of command and strain for a bin to count
STILL_SPAN = 3.0              # θ within this many encoder counts (or noise spans): the hub did not move
FIRST_WINDOW_S = 2.0          # the first fit's window [s] (then doubled up to the whole record)
# The multi-start's time-domain screen: (EI, I) factors on BASE's, each scored by one simulation.
SCREEN_FACTORS = tuple(float(f) for f in np.exp(np.linspace(math.log(0.4), math.log(2.5), 17)))
# A refused fit is repeated with the θ offset held near each record's first reading (the model starts at
# rest at 0) in every fit but the last: free, a wrong start can trade a hub zero a tenth of a radian off
# against the motor constant and the gauge gain (closed-loop tip-mass draw 3: θ offset -0.071 rad, k_t
# +36 %, gauge gain -24 %, refused).  Not the first pass: a real hub that stiction holds drifts from its
# model and the free offset absorbs it (the gleylaz record: -0.078 rad).  The lower cost wins.
HUB_ZERO_COUNTS = 2.0
HUB_ZERO_BAND_RAD = 2e-3
PRUNE_SAMPLES = 4000          # the effects' starts compete on the first window only on records longer than this
SCREEN_STARTS = 3             # the best screened points that become starts (besides BASE, the peaks)
PROFILE_DELAYS = (0, 1, 2, 3)   # integer input delays [periods] profiled (the rest refitted at each)
# The quality gate (docs/identify.md "What good numbers look like"): past these the fit is refused.
GATE_NRMSE = {"theta": 0.10, "strain_v": 0.20}
GATE_STDERR = HUGE_ERROR      # relative standard error of any fitted key
# A held-out channel without motion has no NRMSE worth the name (noise over noise): it is judged
# on the sensor's own scale instead, its RMS residual against this many × its noise floor.
GATE_STILL_RMS = 3.0
# An effect left out of the fit that would explain this fraction of the residual (first order, a score
# test) is named in a warning; from MISSED_REFUSE on the fit is refused (its small errors would lie).
MISSED_WARN = 0.05
MISSED_REFUSE = 0.25
MISSED_LM = 25.0              # ... and only where its score statistic (chi^2, 1 dof) is beyond noise
# The profile over a fitted tip mass or backlash (`profile_effect`): the factors on its fitted value tried; the
# 95 % profile interval (Δχ² of one parameter) must lie within EFFECT_TOLERANCE of the value, else refused.
PROFILED_EFFECTS = ("tip_mass_kg", "backlash_rad")
# Backlash also further out and nearer in: less play and more damping (c) was a minimum 20-30 % off on
# draw 3, the truth's basin only ±5-10 % wide; every lower point restarts the fit, up to PROFILE_RESTARTS times.
PROFILE_FACTORS = {"tip_mass_kg": (0.85, 1.15), "backlash_rad": (0.6, 0.8, 0.95, 1.05, 1.25, 1.6)}
# Backlash more: on 1 kHz draw 2 (no delay) each restart lowered the cost a little (the play -60 % ... -41 %)
# until the profile's 1.6 x point jumped to the truth's basin at the 7th; with 5 the fit ended refused at -45 %.
PROFILE_RESTARTS = {"tip_mass_kg": 5, "backlash_rad": 10}
# Backlash's cost is rugged in the play: refitted from a wrong fit's other keys (1 kHz draw 3, the fit 1 period
# late at the play -9 %) with the play within ±2 % of the truth and the delay 0 the fit reaches the truth, from
# ±3.5 % it stops in the next minimum, while the cost in the play alone, the rest held, is lowest near the truth
# at the right delay.  So at the profile's end the play is screened on this grid of factors on its fit (2 %
# steps) at each integer delay, the best refined (`minimize_scalar`) and refitted (`screen_play`).
PLAY_GRID = tuple(float(f) for f in np.exp(np.arange(math.log(0.4), math.log(2.5) + 1e-9, 0.02)))
PROFILE_CHI2 = 3.84
EFFECT_TOLERANCE = {"tip_mass_kg": 0.05, "backlash_rad": 0.05}
# Each effect's probe for the score test: a small amount of it (the low-pass: far above the rate).
EFFECT_PROBE = {"coulomb_friction_nm": 2e-4, "tip_mass_kg": 2e-4, "gauge_position_m": 1e-3,
                "gauge_lowpass_hz": None, "backlash_rad": 1e-4}


def default_keys(model: RigModel) -> list[str]:
    keys = ["EI", "c", "I", "hub_friction_nm_s", GAIN_KEY, OFFSET_KEY]
    if model.has_motor:
        keys.insert(4, "motor_k_t")
    return keys


def parse_fit_keys(text: str | None, model: RigModel) -> list[str]:
    if not text:
        return default_keys(model)
    keys = [k.strip() for k in text.split(",") if k.strip()]
    for k in keys:
        if k in HELD_KEYS:
            raise ConfigError(f"--fit {k}: {k} is measured (scale and ruler), not fitted; set it in the "
                              "base config's [plant]")
        if k not in FIT_KEYS:
            raise ConfigError(f"--fit {k}: not a fittable [plant] key; use some of {', '.join(FIT_KEYS)}")
        if k in MOTOR_KEYS and not model.has_motor:
            raise ConfigError(f"--fit {k}: the base config's actuator is an ideal torque source (no motor)")
    if len(set(keys)) != len(keys):
        raise ConfigError(f"--fit {text!r} names a key twice")
    if not keys:
        raise ConfigError("--fit needs at least one key")
    return keys


def parse_effects(text: str | None, keys: list[str]) -> tuple[list[str], bool]:
    """`--fit-effects`: the effect keys to free (besides `keys`) and whether it is `auto`."""
    if not text or text.strip() == "none":
        return [], False
    if text.strip() == "auto":
        return [], True
    out = []
    for name in (n.strip() for n in text.split(",") if n.strip()):
        if name not in EFFECTS:
            raise ConfigError(f"--fit-effects {name}: not an effect; use some of {', '.join(EFFECTS)}, or auto")
        out += [k for k in EFFECTS[name] if k not in keys and k not in out]
    return out, False


def effect_name(key: str) -> str:
    return next(n for n, ks in EFFECTS.items() if key in ks)


# -- checks ------------------------------------------------------------------------
MOTOR_SIGNATURE_FACTOR = 4.0     # a recorded stall torque this far from BASE's: another motor
def check_same_rig(rec: Recording, model: RigModel, base_name: str) -> None:
    """One line if `rec` cannot come from the rig `model` describes."""
    why = []
    kind = "volts" if model.has_motor else "torque"
    if rec.input_kind != kind:
        why.append(f"its plant applied {'motor volts' if rec.input_kind == 'volts' else 'torque (no motor)'}, "
                   f"the config has {'a motor' if model.has_motor else 'an ideal torque source'}")
    # Only what identify does not fit: a motor's stall torque moves with the fitted k_t and
    # R_m (by tens of %, even halved, on a rig with friction the model lacks: identify's own
    # output must replay), so for a motor it only tells another motor (a factor of 4: a QUBE's
    # 0.056 N m against an SRV02's 1.3 N m); its amplifier's volt limit is not fitted and must match.
    plant = rec.summary.get("plant") or {}
    lim_rec, lim = plant.get("torque_limit_nm"), model.torque_limit_nm()
    if _finite_pair(lim_rec, lim) and (abs(math.log(lim_rec / lim)) > math.log(MOTOR_SIGNATURE_FACTOR) if model.has_motor
                                       else abs(lim_rec - lim) > 0.05 * lim):
        why.append(f"its actuator delivers at most {lim_rec:.4g} N m, the config's {lim:.4g} N m")
    v_rec, v_lim = plant.get("volt_limit_v"), model.volt_limit_v()
    if model.has_motor and _finite_pair(v_rec, v_lim) and abs(v_rec - v_lim) > 0.05 * v_lim:
        why.append(f"its amplifier gives at most {v_rec:.4g} V, the config's {v_lim:.4g} V")
    q = model.encoder_quantum()
    qr = encoder_quantum(rec.theta)
    if q > 0.0 and qr > 0.0 and abs(qr - q) > 0.01 * q:
        why.append(f"its hub angle comes in steps of {qr * 1e3:.4g} mrad, the config's encoder in "
                   f"{q * 1e3:.4g} mrad ({round(2 * math.pi / q)} counts/rev)")
    if why:
        raise RecordError(f"{rec.path} was recorded on a different rig than the config {base_name!r} "
                          "describes: " + "; ".join(why) + ". Give --config the simulator config of the rig it "
                          "was recorded on (a QUBE-Servo has none: docs/quanser.md \"QUBE-Servo 2/3\")")


def _finite_pair(recorded, expected: float) -> bool:
    """A recorded limit (a number in summary.json) and BASE's, both finite and > 0."""
    return (isinstance(recorded, (int, float)) and math.isfinite(recorded) and recorded > 0.0
            and math.isfinite(expected) and expected > 0.0)


def encoder_quantum(theta: np.ndarray) -> float:
    """The step of a quantised angle signal (0 if it is not quantised)."""
    d = np.abs(np.diff(theta))
    d = d[d > 1e-12]
    if len(d) < 20:
        return 0.0
    q = float(np.min(d))
    k = (theta - theta[0]) / q
    return q if np.max(np.abs(k - np.rint(k))) < 1e-6 else 0.0


# -- first estimate ------------------------------------------------------------------
def strain_peaks(rec: Recording, delay: int = 0, count: int = 2) -> list[float]:
    """Frequencies [Hz] of the first `count` resonance peaks of command → strain."""
    from scipy import signal

    if rec.strain is None:
        return []
    # on the period grid (a lost sample is a gap in time: skipping it would
    # compress time and shift every peak up by the fraction lost)
    u = rec.input_on_grid(delay)
    y = np.interp(np.arange(rec.periods), rec.grid, rec.strain)
    n = len(u)
    # the longest power-of-two segment with >= 2 half-overlapping segments in the
    # record: resolution first (a short record's peaks otherwise shift by a bin)
    seg = min(WELCH_SEGMENT, 2 ** int(math.floor(math.log2(max(0.6 * n, 16)))))
    f, puy = signal.csd(u, y, fs=rec.rate_hz, nperseg=seg)
    _, puu = signal.welch(u, fs=rec.rate_hz, nperseg=seg)
    _, pyy = signal.welch(y, fs=rec.rate_hz, nperseg=seg)
    # only bins where the strain is explained by the command (coherence; between a
    # multisine's lines the ratio is noise over noise and makes false peaks)
    with np.errstate(divide="ignore", invalid="ignore"):
        coh = np.abs(puy) ** 2 / (puu * pyy)
    ok = (coh > COHERENT) & (puu > 0)
    ok[0] = False
    if ok.sum() < 5:
        return []
    idx = np.flatnonzero(ok)
    logh = np.log(np.abs(puy[idx]) / puu[idx])
    # on the band between the first and last coherent bin, gaps bridged linearly
    band = np.arange(idx[0], idx[-1] + 1)
    logh = np.interp(band, idx, logh)
    idx = band
    logh_full = np.full(len(f), -np.inf)
    logh_full[idx] = logh
    logh = logh_full
    pk, _ = signal.find_peaks(logh[idx], prominence=0.5)
    out = []
    for i in idx[pk][:count]:
        a, b, c = logh[i - 1], logh[i], logh[i + 1]
        den = a - 2.0 * b + c
        d = 0.5 * (a - c) / den if np.isfinite(den) and den < 0 else 0.0
        out.append(float(f[i] + max(-0.5, min(0.5, d)) * (f[1] - f[0])))
    return out


def model_poles_hz(model: RigModel, values: dict, rate_hz: float, count: int = 2) -> list[float]:
    """Damped frequencies [Hz] of the model's first oscillatory poles (hub
    damping of the motor and friction included: what the spectrum shows)."""
    m, _ = model.propagator(values, rate_hz)
    lam = np.linalg.eigvals(m.A)
    im = np.sort(lam.imag[lam.imag > 1e-6])
    return [float(v) / (2.0 * math.pi) for v in im[:count]]


def match_peaks(model: RigModel, values: dict, peaks: list[float], rate_hz: float) -> dict:
    """EI (and I, with two peaks) so the model's poles sit on the peaks."""
    from scipy.optimize import least_squares

    if not peaks:
        return dict(values)
    keys = ["EI", "I"][:len(peaks)]
    target = np.log(np.array(peaks))

    def res(z):
        v = dict(values)
        for k, zi in zip(keys, z):
            v[k] = values[k] * math.exp(zi)
        p = model_poles_hz(model, v, rate_hz, len(peaks))
        if len(p) < len(peaks):
            return np.full(len(peaks), 10.0)
        return np.log(np.array(p)) - target

    sol = least_squares(res, np.zeros(len(keys)), bounds=(-1.6, 1.6), xtol=1e-10)
    out = dict(values)
    for k, zi in zip(keys, sol.x):
        out[k] = values[k] * math.exp(zi)
    return out


def linear_start(model: RigModel, values: dict, recs: list[Recording], keys: list[str]) -> tuple[dict, list]:
    """At fixed dynamics the sensor constants are linear: strain gain and offset
    by least squares on strain ≈ G z''(0) + o, the θ zero by the mean residual.
    Returns the updated values, the per-record nuisances and the cost
    (Σ NRMSE² over records and channels) they leave."""
    out = dict(values)
    nus, cost = [], 0.0
    for r in recs:
        th, k = model.simulate(out, r)
        so = out[OFFSET_KEY]
        if r.strain is not None and GAIN_KEY in keys:
            A = np.column_stack([k, np.ones_like(k)]) if OFFSET_KEY in keys else k[:, None]
            sol = np.linalg.lstsq(A, r.strain - (0.0 if OFFSET_KEY in keys else so), rcond=None)[0]
            if sol[0] > 0.0 and r is recs[0]:
                out[GAIN_KEY] = float(sol[0])
            so = float(sol[1]) if OFFSET_KEY in keys else so
        off = float(np.mean(r.theta - th))
        nus.append(Nuisance(theta_offset=off, strain_offset=so))
        cost += float(np.var(r.theta - th - off) / max(np.var(r.theta), 1e-300))
        if r.strain is not None:
            cost += float(np.mean((r.strain - out[GAIN_KEY] * k - so) ** 2) / max(np.var(r.strain), 1e-300))
    return out, nus, cost


def noise_floor(rec: Recording, quantum: float) -> tuple[float, float]:
    """(σ_θ, σ_strain) of the sensors alone: the encoder's quantisation q/√12, and
    the strain gauge's sample-to-sample scatter (an upper bound: it includes
    the signal's own change per period)."""
    st = quantum / math.sqrt(12.0) if quantum > 0 else 1e-5
    ss = float(np.std(np.diff(rec.strain)) / math.sqrt(2.0)) if rec.strain is not None else 1.0
    return st, max(ss, 1e-9)


def hub_still(rec: Recording, quantum: float) -> bool:
    """The hub never left its sensor's noise: θ spans at most STILL_SPAN
    encoder counts (a loop holding the hub toggles one count, whatever its
    command does), or, unquantised, STILL_SPAN × the peak-to-peak of the
    sensor's white noise (≈ 7 σ over a few thousand samples).  No hub motion
    means no excitation for the hub's parameters — and the link's, which the
    model reaches only through the hub's torque."""
    span = float(np.ptp(rec.theta))
    unit = quantum if quantum > 0 else 7.0 * float(np.std(np.diff(rec.theta))) / math.sqrt(2.0)
    return span <= STILL_SPAN * unit


# Which key of a flat direction to hold first: the least trusted to fit.
HOLD_ORDER = ("backlash_rad", "gauge_lowpass_hz", "gauge_position_m", "tip_mass_kg", "coulomb_friction_nm", "motor_R_m", "motor_k_t", "T", "hub_friction_nm_s", "c", "I", "EI", GAIN_KEY)


def unidentifiable(pb: Problem, J: np.ndarray) -> tuple[list[str], list[list[str]]]:
    """Keys to hold because the records cannot determine them: while some
    fitted key's attainable relative error (J at the noise floor) exceeds
    UNIDENTIFIABLE, hold the first of those in HOLD_ORDER and look again
    (dropping a column of J: no new simulation).  Returns the held keys and,
    for each, the keys that traded off with it when it was held."""
    n_log = len(pb.log_keys)
    keep = list(range(J.shape[1]))
    held, groups = [], []
    while True:
        cov = _covariance(J[:, keep])
        bad = [pb.log_keys[c] for i, c in enumerate(keep) if c < n_log and not cov[i, i] <= UNIDENTIFIABLE ** 2]
        if not bad:
            return held, groups
        k = next((h for h in HOLD_ORDER if h in bad), bad[0])
        held.append(k)
        groups.append(bad)
        keep.remove(pb.log_keys.index(k))


def _covariance(J: np.ndarray) -> np.ndarray:
    """(JᵀJ)⁻¹ through the SVD, inf along directions the data do not see."""
    scale = np.sqrt(np.sum(J * J, axis=0))
    scale[scale == 0] = 1.0
    Js = J / scale
    _, s, vt = np.linalg.svd(Js, full_matrices=False)
    tiny = s <= s[0] * 1e-12 if len(s) and s[0] > 0 else np.ones_like(s, bool)
    inv = np.where(tiny, 0.0, 1.0 / np.where(tiny, 1.0, s) ** 2)
    cov = (vt.T * inv) @ vt / np.outer(scale, scale)
    if tiny.any():
        for v in vt[tiny]:
            big = np.abs(v) > 1e-3
            cov[np.ix_(big, big)] = np.inf
    return cov


# -- the result ------------------------------------------------------------------------
@dataclass
class Identification:
    base_name: str
    keys: list[str]
    values: dict                      # every key: fitted or held value
    base: dict
    stderr: dict                      # fitted keys: absolute standard error
    held: list[str]
    delay: float                      # input delay [periods]
    delay_stderr: float
    rate_hz: float
    modes_hz: dict
    poles_hz: list[float]             # model poles with the hub damping (what the spectrum shows)
    peaks_hz: list[float]             # measured command → strain peaks
    nrmse: dict
    holdout_nrmse: dict
    warnings: list[str]
    runs: list[str]
    holdout_runs: list[str]
    nuisance: list[Nuisance]
    seconds: float
    samples: int
    input_kind: str
    holdout_nuisance: list[Nuisance] = field(default_factory=list)
    measured: dict = field(default_factory=dict)  # BASE's held link keys (rho, L: scale and ruler)
    refused: list[str] = field(default_factory=list)   # the quality gate's reasons (empty: accepted)
    starts: list[tuple[str, float]] = field(default_factory=list)   # (start, cost) of the multi-start
    strain_unit: str = "V"        # the record's gauge channel: volts, or rad (a deflection angle)
    unjudged: list[str] = field(default_factory=list)   # held-out channels without motion (judged by `still`)
    still: dict = field(default_factory=dict)   # such a channel: (RMS residual, its limit) on the sensor's scale
    correlation: dict = field(default_factory=dict)    # {"names": [...], "matrix": [[...]]} of the estimates
    # a profiled effect key: (lo, hi) factors of its 95 % profile interval, [(factor, Δχ²)] profiled
    profiles: dict = field(default_factory=dict)
    delay_sensor_periods: int = 0      # of `delay`, the whole periods that are the sensors' (a late reading)
    hub_zero_moved: bool = False       # a fitted record's θ offset sits beyond `zero_band` of its first reading

    def fitted(self) -> dict:
        return {k: self.values[k] for k in self.keys}

    def to_json(self) -> dict:
        out = {"params": self.fitted(), "stderr": {k: self.stderr[k] for k in self.keys},
               "base": {k: self.base[k] for k in self.keys},
               "modes_hz": self.modes_hz, "nrmse": self.nrmse, "holdout_nrmse": self.holdout_nrmse,
               "warnings": self.warnings, "refused": self.refused, "delay_periods": self.delay,
               "delay_sensor_periods": self.delay_sensor_periods,
               "strain_unit": self.strain_unit, "correlation": self.correlation}
        if self.profiles:            # a profiled effect was fitted (tip mass, backlash)
            out["profiles"] = {k: {"interval": [lo, hi], "points": pts} for k, (lo, hi, pts) in self.profiles.items()}
        return out


def _pooled_nrmse(recs: list[Recording], preds: list) -> dict:
    """Per channel: rms of the residual over all records / rms of the signal
    about each record's mean (the samples a record excludes left out)."""
    num, den, _ = _residual_sums(recs, preds)
    return {c: math.sqrt(num[c] / den[c]) for c in num if den[c] > 0}


def _pooled_rms(recs: list[Recording], preds: list) -> dict:
    """Per channel: rms of the residual over all records (the excluded samples left out)."""
    num, _, count = _residual_sums(recs, preds)
    return {c: math.sqrt(num[c] / count[c]) for c in num if count[c] > 0}


def _residual_sums(recs: list[Recording], preds: list) -> tuple[dict, dict, dict]:
    """Per channel: Σ residual², Σ (signal − its record's mean)², the samples counted."""
    num = {"theta": 0.0, "strain_v": 0.0}
    den = {"theta": 0.0, "strain_v": 0.0}
    count = {"theta": 0, "strain_v": 0}
    for r, (pt, ps) in zip(recs, preds):
        for c, meas, pred, excluded in (("theta", r.theta, pt, r.theta_excluded),
                                        ("strain_v", r.strain, ps, r.strain_excluded)):
            if pred is None:
                continue
            if excluded is not None:
                meas, pred = meas[~excluded], pred[~excluded]
            num[c] += float(np.sum((meas - pred) ** 2))
            den[c] += float(np.sum((meas - meas.mean()) ** 2))
            count[c] += len(meas)
    return num, den, count


def exclude_clipped(rec: Recording, strain_range: float, command_range: float | None,
                    warnings: list[str]) -> Recording:
    """Mark the samples at the ADC range: a clipped strain sample is kept out of
    the strain residuals, a clipped command's sample out of both (the model saw
    another input than the rig); a warning counts them and says the fix.

    Args:
        rec: a fitted record.
        strain_range: the gauge ADC's range +-[V] (0: none, a gauge in rad).
        command_range: the command DAC's range +-[V], None for a torque command.
        warnings: appended to.
    Returns:
        `rec`, or a copy with theta_excluded / strain_excluded set."""
    n = len(rec.t)
    cmd = np.abs(rec.command) >= AT_RANGE * command_range if command_range else np.zeros(n, bool)
    gauge = np.abs(rec.strain) >= AT_RANGE * strain_range if rec.strain is not None and strain_range > 0 \
        else np.zeros(n, bool)
    if not (cmd.any() or gauge.any()):
        return rec
    said = [f"{int(gauge.sum())} strain sample(s) at the gauge ADC's +-{strain_range:g} V"] if gauge.any() else []
    said += [f"{int(cmd.sum())} command sample(s) at +-{command_range:g} V"] if cmd.any() else []
    warnings.append(f"{rec.name}: {' and '.join(said)} (clipped, of {n}): kept out of the fit; lower the "
                    "excitation amplitude (e.g. --param amplitude=...) and record again")
    return dataclasses.replace(rec, theta_excluded=cmd if cmd.any() else None,
                               strain_excluded=(gauge | cmd) if rec.strain is not None else None)


def parse_span(text: str | None, what: str) -> tuple[float, float] | None:
    """`START:END` [s] (either side may be empty: the record's start / end)."""
    if not text:
        return None
    try:
        a, b = text.split(":")
        span = (float(a) if a.strip() else 0.0, float(b) if b.strip() else math.inf)
    except ValueError:
        raise ConfigError(f"{what} {text!r}: expected START:END in seconds, e.g. 0:3") from None
    if not (span[0] >= 0 and span[1] > span[0]):
        raise ConfigError(f"{what} {text!r}: needs 0 <= START < END")
    return span


def _strain_is_angle(recs: list[Recording]) -> bool:
    """The records' gauge channel is a deflection angle [rad] (rtctl import), not volts."""
    return any((r.summary.get("import") or {}).get("strain_is_angle") for r in recs)


def gauge_still(rec: Recording) -> bool:
    """The strain channel never moved (a gauge unplugged, or a link never bent)."""
    return rec.strain is not None and float(np.ptp(rec.strain)) <= 1e-12 * max(1.0, float(np.abs(rec.strain).max()))


def held_still(rec: Recording, channel: str, quantum: float) -> bool:
    """A held-out record's channel never left its sensor's resolution: θ as
    `hub_still`; the gauge constant, or spanning at most STILL_SPAN × the
    peak-to-peak of its white noise (7 σ), as an unquantised θ."""
    if channel == "theta":
        return hub_still(rec, quantum)
    if rec.strain is None:
        return False
    return gauge_still(rec) or float(np.ptp(rec.strain)) <= STILL_SPAN * 7.0 * noise_floor(rec, quantum)[1]


def identify(runs: list[str], base_spec: str, *, fit: str | None = None, holdout: list[str] = (),
             progress: Progress | None = None, span: tuple[float, float] | None = None,
             holdout_span: tuple[float, float] | None = None, fit_effects: str | None = None) -> Identification:
    """Fit BASE's model to `runs` (see the module doc); a refused fit whose hub zero moved from a
    record's first reading is repeated with it held (`zero_band`), and the pass whose fitted
    records' Σ NRMSE² is lower is returned.
    The arguments are `identify_pass`'s."""
    args = dict(fit=fit, holdout=holdout, progress=progress, span=span, holdout_span=holdout_span,
                fit_effects=fit_effects)
    free = identify_pass(runs, base_spec, **args)
    if not (free.refused and free.hub_zero_moved):
        return free
    held = identify_pass(runs, base_spec, hub_zero_pinned=True, **args)
    c_free, c_held = (sum(v * v for v in i.nrmse.values()) for i in (free, held))
    won, how, c_won, c_lost = (held, "held", c_held, c_free) if c_held < c_free else (free, "free", c_free, c_held)
    won.warnings.append(
        f"the fit was repeated with the hub's zero held within {HUB_ZERO_COUNTS:g} encoder counts of each "
        "record's first reading in the starts' fits (the first, with it free, was refused: "
        + "; ".join(free.refused) + f"); kept the one with it {how}, whose fit NRMSE is lower "
        f"(sum of squares {c_won:.4g} against {c_lost:.4g})")
    return won


def identify_pass(runs: list[str], base_spec: str, *, fit: str | None = None, holdout: list[str] = (),
                  progress: Progress | None = None, span: tuple[float, float] | None = None,
                  holdout_span: tuple[float, float] | None = None, fit_effects: str | None = None,
                  hub_zero_pinned: bool = False) -> Identification:
    """One pass of the fit of BASE's model to `runs` (see the module doc).

    Args:
        runs: run directories to fit.
        base_spec: the base run config (preset or path).
        fit: comma-separated keys to fit (None: the defaults).
        holdout: run directories only predicted; with `holdout_span` and no
            holdout, the fitted runs themselves over that span.
        progress: a progress display, or None.
        span: (start, end) [s] of each fitted record to fit; start must be 0
            (the model starts at rest where the record starts).
        holdout_span: (start, end) [s] of each held-out record compared; the model
            is driven from the record's start.
        fit_effects: rig effects to fit besides (EFFECTS' names, comma-separated), "auto"
            (those the score test finds in the records after the plain fit) or None.
        hub_zero_pinned: hold each record's θ offset within `zero_band` of its first reading in
            every fit but the last (`model.hub_zero_band`).
    Returns:
        The Identification (its `refused` says whether the quality gate passed)."""
    from rtctl.run.config import load_run_config

    t_start = time.perf_counter()
    cfg = load_run_config(base_spec)
    model = RigModel(base_config(cfg.plant.factory_config()))
    keys = parse_fit_keys(fit, model)
    effect_keys, auto = parse_effects(fit_effects, keys)
    asked = list(effect_keys)
    keys = [k for k in keys if k not in EFFECT_KEYS] + [k for k in keys if k in EFFECT_KEYS and k not in asked]
    if span is not None and span[0] > 0:
        raise ConfigError(f"--span {span[0]:g}:{span[1]:g}: a fitted span starts at the record's start (the "
                          "model starts at rest there); hold the rest out with --holdout-span")
    full = [load_recording(r) for r in runs]
    recs = [r.slice(span[1]) if span is not None else r for r in full]
    held_out = [load_recording(r) for r in holdout] if holdout else (list(full) if holdout_span else [])
    for r in recs + held_out:
        check_same_rig(r, model, base_spec)
    band = zero_band(model, recs)
    model.hub_zero_band = band if hub_zero_pinned else None
    warnings: list[str] = []
    adc = model.base.resolved("adc_range_v") or 0.0
    strain_range = adc if adc > 0 else (DAQ_RANGE_V if not _strain_is_angle(recs) else 0.0)
    recs = [exclude_clipped(r, strain_range, DAQ_RANGE_V if r.input_kind == "volts" else None, warnings)
            for r in recs]
    for r in recs:
        if gauge_still(r) and GAIN_KEY in keys:
            raise RecordError(f"{r.name}: no gauge excitation — strain_v is constant ({float(r.strain[0]):.6g}) "
                              f"over the record, so {GAIN_KEY} (and the link's bending) cannot be identified "
                              "from it; check the gauge's wiring and record an excite run (docs/identify.md)")
    if all(r.strain is None for r in recs):
        dropped = [k for k in keys if k in (GAIN_KEY, OFFSET_KEY)]
        keys = [k for k in keys if k not in (GAIN_KEY, OFFSET_KEY)]
        if dropped:
            warnings.append(f"no strain-gauge samples in the records: {', '.join(dropped)} held at BASE")
    base = model.base_values()
    stage = progress.set_stage if progress is not None else (lambda s: None)

    start, nuis0, peaks = first_estimate(model, recs, keys, base, stage)
    stage("identifiability check")
    keys, held = hold_unidentifiable(model, recs, keys, start, nuis0, base, warnings, progress)
    start.update({k: base[k] for k in held})
    pb, x, starts = fit_records(model, recs, keys, candidate_starts(model, recs, base, start, keys), progress, stage)
    if auto:
        stage("effects the records show (score test)")
        found = [(k, f, lm) for k, f, lm in missed_effects(pb, x, [k for k in EFFECT_KEYS if k not in keys])
                 if f >= MISSED_WARN and lm >= MISSED_LM]
        effect_keys = [k for k, _, _ in found]
        warnings.append("--fit-effects auto: " + (", ".join(f"{k} (explains {_pct(f)} of the plain fit's residual)"
                                                          for k, f, _ in found) or "no effect in the records"))
    refused_effects: list[str] = []
    refused: list[str] = []
    intervals: dict = {}
    if effect_keys:
        plain = within_box(pb.values(x), base, keys)
        stage("identifiability check (effects)")
        lin_nus = pb.nuisances(x)
        with_fx, held_fx = hold_unidentifiable(model, recs, keys + effect_keys,
                                               Problem(model, recs, keys + effect_keys, plain).start, lin_nus,
                                               base, warnings, progress)
        held += held_fx
        plain.update({k: base[k] for k in held_fx})        # held at BASE, as the warning says
        refused_effects = [f"{k} cannot be identified from these records (held)" for k in held_fx if k in asked]
        fx_starts = [("plain fit + effects", plain), ("BASE + effects", base)]
        screened = screen_effects(model, recs, with_fx, plain, base)
        if screened is not None:
            fx_starts.append(screened)
        # the delay profile around the plain fit's (the effects move it by a fraction of a period),
        # the sensors' or the command's chosen again (the plain fit may miss the record too far to tell)
        d0 = pb.delay_at(x) + model.sensor_periods
        near = tuple(sorted({int(math.floor(d0)), min(int(math.ceil(d0)), int(PROFILE_DELAYS[-1]))}))
        # one lower too: an effect the plain fit misses is read as delay (the gauge's low-pass lags the gauge
        # behind the link, a 263 Hz corner at 1 kHz by 0.6 period; closed-loop draw 1 of the gauge and of the
        # tip mass: 2 periods for 1, and the profile above the plain fit's never came back)
        near = tuple(sorted(set(near) | {max(0, near[0] - 1)}))
        if "backlash_rad" in with_fx:
            # the play lags the hub behind the motor, and a plain fit that misses it misreads the delay
            # either way (1.33 periods for 0; 1 for 2 on draw 3): every integer again
            near = PROFILE_DELAYS
        long = sum(len(r.t) for r in recs) > PRUNE_SAMPLES
        pb, x, more = fit_records(model, recs, with_fx, fx_starts, progress, stage, delays=near, prune=long)
        starts += more
        keys = with_fx
        stage("profile over the fitted tip mass / backlash")
        better, profile = profile_effect(model, recs, keys, pb, x, progress, stage)
        label, d = "profile", pb.delay_at(x) + model.sensor_periods
        for _ in range(max((n for k, n in PROFILE_RESTARTS.items() if k in keys), default=0)):
            if better is None and "backlash_rad" in keys:
                # the profile finds no lower cost: the play's screen at each integer delay (a minimum a
                # period off, or further than the profile's steps, 1 kHz draw 3)
                better, d = screen_play(model, recs, keys, pb, x, progress, stage)
                label = "play screen"
            if better is None:
                break
            # a lower cost than every start: the fit was in a local minimum; the restart grows from that
            # point at the delay it was found at
            pb, x, more = fit_records(model, recs, keys, [(label, better)], progress, stage, start_delay=d,
                                      delays=tuple(sorted({int(math.floor(d)), min(int(math.ceil(d)), PROFILE_DELAYS[-1])})))
            starts += more
            better, profile = profile_effect(model, recs, keys, pb, x, progress, stage)
            label, d = "profile", pb.delay_at(x) + model.sensor_periods
        if better is not None:
            # the restarts ran out with a lower cost still found: the fit is known not to be the minimum
            refused.append(f"the fit is not at the minimum: its profile still finds a lower cost after "
                           f"{len([s for s in starts if s[0] in ('profile', 'play screen')])} restart(s) "
                           "(docs/identify.md \"Rig effects\")")
        for k, pts in profile.items():
            lo, hi = profile_interval(pts)
            intervals[k] = (lo, hi, pts)
            tol = EFFECT_TOLERANCE.get(k)
            if tol is not None and not (1.0 - lo <= tol and hi - 1.0 <= tol):
                refused.append(f"{k} not pinned by these records: its 95 % profile interval "
                               f"{_pct(lo - 1.0)} .. +{_pct(hi - 1.0)} of its value exceeds ±{_pct(tol)} "
                               "(docs/identify.md \"Rig effects\")")
    stage("standard errors")
    values, stderr, delay_se, correlation = statistics(pb, x, keys, warnings)
    delay = pb.delay_at(x)               # the command's; the model's sensor_periods besides

    nrmse = _pooled_nrmse(recs, pb.predictions(x))
    hold_preds, hold_nus, hold_cmp = [], [], []
    for hr in held_out:
        mask = None
        if holdout_span is not None:
            mask = (hr.t - hr.t[0] >= holdout_span[0]) & (hr.t - hr.t[0] <= holdout_span[1])
            if mask.sum() < 10:
                raise ConfigError(f"--holdout-span {holdout_span[0]:g}:{holdout_span[1]:g}: {hr.name} has "
                                  f"{int(mask.sum())} samples in it ({hr.duration_s:.3f} s long)")
        nu, pt, ps = fit_nuisance(model, values, hr, delay, mask=mask)
        hold_nus.append(nu)
        if mask is not None:
            hr, pt, ps = hr.masked(mask), pt[mask], None if ps is None else ps[mask]
        hold_cmp.append(hr)
        hold_preds.append((pt, ps))
    holdout_nrmse = _pooled_nrmse(hold_cmp, hold_preds) if held_out else {}
    q = model.encoder_quantum() or encoder_quantum(recs[0].theta)
    # a held-out channel that never left its sensor's resolution has no NRMSE to judge (noise over noise):
    # its RMS residual is judged against GATE_STILL_RMS × the sensor's noise floor instead
    rms = _pooled_rms(hold_cmp, hold_preds) if hold_cmp else {}   # every channel held out (a constant one too)
    still = {c for c in rms if all(held_still(h, c, q) for h in hold_cmp)}
    floor = {c: max(noise_floor(h, q)[0 if c == "theta" else 1] for h in hold_cmp) for c in still}
    still_rms = {c: (rms[c], GATE_STILL_RMS * floor[c]) for c in sorted(still)}
    for c, (v, lim) in still_rms.items():
        warnings.append(f"held-out {c} never left its sensor's resolution (NRMSE {_pct(holdout_nrmse.get(c, math.inf))} is "
                        f"noise over noise): judged on the sensor's scale instead, RMS residual {v:.3g} against "
                        f"{lim:.3g} ({GATE_STILL_RMS:g} × its noise floor); hold out a span with motion to check "
                        "the dynamics")
    if not held_out:
        warnings.append("no held-out run: pass --holdout RUN_DIR (a second excite run) to check that the "
                        "fit predicts a record it has not seen")
    total = delay + model.sensor_periods
    twin_delay = int(round(total))
    if twin_delay >= 2 or abs(total - twin_delay) > 0.25:
        warnings.append(f"the rig's command takes effect {total:.2f} periods late; the simulator's twin "
                        f"can only be 0 or 1 period late: the rig file written has sensors.delay_samples = "
                        f"{min(twin_delay, 1)}; pass `rtctl replay --delay {total:.2f}` to replay with it")
    strain_unit = "rad" if _strain_is_angle(recs) else "V"
    refused = refused + quality_gate(nrmse, {c: v for c, v in holdout_nrmse.items() if c not in still}, stderr, values,
                           keys, warnings, still_rms) + refused_effects
    stage("effects left out (score test)")
    for k, f, lm in missed_effects(pb, x, [k for k in EFFECT_KEYS if k not in keys]):
        if f >= MISSED_WARN and lm >= MISSED_LM:
            said = (f"the records show {effect_name(k)} ({k}) the fit leaves out: fitting it would explain "
                    f"{_pct(f)} of the residual (score test)")
            warnings.append(said + f"; fit it (--fit-effects {effect_name(k)} or auto)")
            if f >= MISSED_REFUSE:
                refused.append(said)
    if progress is not None:
        progress.end()
    return Identification(
        base_name=base_spec, keys=keys, values=values, base=base, stderr=stderr, held=held, delay=total,
        delay_stderr=delay_se, delay_sensor_periods=model.sensor_periods, rate_hz=recs[0].rate_hz, modes_hz=model.modes_hz(values, 2),
        poles_hz=model_poles_hz(model, values, recs[0].rate_hz, 2), peaks_hz=peaks,
        nrmse=nrmse, holdout_nrmse=holdout_nrmse, warnings=warnings, runs=[str(r.path) for r in recs],
        holdout_runs=[str(r.path) for r in held_out], nuisance=pb.nuisances(x), holdout_nuisance=hold_nus,
        seconds=time.perf_counter() - t_start, samples=sum(len(r.t) for r in recs),
        input_kind=recs[0].input_kind,
        measured={"rho": model.base.link_params().rho, "L": model.base.link_params().L},
        refused=refused, starts=starts, strain_unit=strain_unit, unjudged=sorted(still), still=still_rms,
        correlation=correlation, profiles=intervals,
        hub_zero_moved=any(abs(nu.theta_offset - float(r.theta[0])) > band for r, nu in zip(recs, pb.nuisances(x))))


def quality_gate(nrmse: dict, holdout_nrmse: dict, stderr: dict, values: dict, keys: list[str],
                 warnings: list[str], still: dict | None = None) -> list[str]:
    """Why the fit must not be used (empty: it may): an NRMSE (held out, else
    fitted; a fitted one above it with the held-out within is warned) above GATE_NRMSE, a fitted key's standard error above GATE_STDERR
    of its value, a key at the edge of its search box; a held-out channel
    without motion (`still`: channel → (RMS residual, limit)) whose RMS
    residual is above its limit on the sensor's scale."""
    out = []
    still = still or {}
    label, table = (("held-out", holdout_nrmse) if holdout_nrmse else
                    ("fit (held-out run without motion)" if still else "fit (no held-out run)", nrmse))
    for c, v in table.items():
        if not v <= GATE_NRMSE[c]:
            out.append(f"{label} NRMSE {c} {_pct(v)} > {_pct(GATE_NRMSE[c])}")
    for c, (v, lim) in still.items():
        if not v <= lim:
            out.append(f"held-out {c} without motion: RMS residual {v:.3g} > {lim:.3g} ({GATE_STILL_RMS:g} × "
                       "the sensor's noise floor; the model predicts motion the rig did not make)")
    if holdout_nrmse:
        for c, v in nrmse.items():
            if not v <= GATE_NRMSE[c] and holdout_nrmse.get(c, math.inf) <= GATE_NRMSE[c]:
                warnings.append(f"fit NRMSE {c} {_pct(v)} > {_pct(GATE_NRMSE[c])} while the held-out run's is "
                                "within: the model misses part of the fitted record (at rest, stiction or "
                                "Coulomb friction holds the hub; the held-out θ zero absorbs the drift)")
    for k in keys:
        if k == OFFSET_KEY:
            continue
        se = stderr.get(k, math.inf)
        if not se <= GATE_STDERR * abs(values[k]):
            out.append(f"{k} standard error {_pct(se / abs(values[k]) if values[k] else math.inf)} > "
                       f"{_pct(GATE_STDERR)}")
    out += [w.split(" (")[0] for w in warnings if "edge of its search box" in w]
    return out


def missed_effects(pb: Problem, x: np.ndarray, candidates: list[str]) -> list[tuple[str, float, float]]:
    """For each rig effect left out of the fit (BASE has none of it): the score
    (Lagrange multiplier) test at the fit.  d = how the predictions move with a
    little of the effect (EFFECT_PROBE), the fitted parameters' directions
    projected out; fitting it would lower the residual's sum of squares by
    (dᵀr)²/dᵀd to first order.  Returns (key, that over rᵀr, that over the
    residual variance: χ² with one degree of freedom when the effect is absent)."""
    cand = [k for k in candidates if not pb.values(x).get(k, 0.0) > 0]
    if not cand:
        return []
    r = pb.residuals(x)
    Q, _ = np.linalg.qr(pb.jacobian(x))
    rr = float(r @ r)
    s2 = rr / max(1, pb.rows_used - pb.n)
    values, nus, delay = pb.values(x), pb.nuisances(x), pb.delay_at(x)
    g = values.get(GAIN_KEY, 1.0)
    base = pb.predictions(x)
    out = []
    for k in cand:
        v = dict(values)
        v[k] = EFFECT_PROBE[k] or 20.0 * pb.recs[0].rate_hz
        parts = []
        for rec, nu, (pt, ps), (st, ss) in zip(pb.recs, nus, base, pb.sigmas):
            th, kk = pb.model.simulate(v, rec, delay, nu.tip0)
            parts.append((th + nu.theta_offset - pt) / st)
            if ps is not None:
                parts.append((g * kk + nu.strain_offset - ps) / ss)
        d = np.concatenate(parts)
        if pb.row_weight is not None:
            d = d * pb.row_weight
        d -= Q @ (Q.T @ d)
        dd, dr = float(d @ d), float(d @ r)
        gain = dr * dr / dd if dd > 0 and dr > 0 else 0.0      # dr > 0: more of the effect, not less
        out.append((k, gain / rr if rr > 0 else 0.0, gain / s2 if s2 > 0 else 0.0))
    return out


def first_estimate(model: RigModel, recs: list[Recording], keys: list[str], base: dict, stage):
    """Spectrum peaks → EI, I (pole match), then the sensor constants
    by least squares.  Returns the start values, per-record nuisances, the peaks."""
    stage("first estimate (spectrum peaks)")
    first = next((r for r in recs if r.strain is not None), None)
    peaks = strain_peaks(first) if first is not None else []
    start = dict(base)
    if {"EI", "I"} & set(keys) and peaks:
        matched = match_peaks(model, base, peaks if "I" in keys else peaks[:1], first.rate_hz)
        start.update({k: matched[k] for k in ("EI", "I") if k in keys})
    start, nuis0, _ = linear_start(model, start, recs, keys)
    return start, nuis0, peaks


def hold_unidentifiable(model, recs, keys, start, nuis0, base, warnings, progress):
    """The noise-floor Jacobian at the start: keys the records cannot determine
    are held at BASE (warned); none left among the dynamic keys → no excitation."""
    q = model.encoder_quantum() or encoder_quantum(recs[0].theta)
    dyn_fitted = [k for k in keys if k in DYNAMIC_KEYS]
    if dyn_fitted and all(hub_still(r, q) for r in recs):
        quiet = all(float(np.std(r.command)) < 1e-9 for r in recs)
        span = max(float(np.ptp(r.theta)) for r in recs)
        raise RecordError(
            f"{', '.join(r.name for r in recs)}: no excitation — "
            + ("the applied command is constant" if quiet else
               f"the hub never moved beyond its sensor's resolution (θ peak to peak {span * 1e3:.3g} mrad"
               + (f", {span / q:.0f} encoder count(s)" if q > 0 else "") + ")")
            + f", so {', '.join(dyn_fitted)} cannot be identified from it; record a run with "
            "`rtctl run --controller excite ...` (docs/identify.md)")
    probe = Problem(model, recs, keys, start, sigmas=[noise_floor(r, q) for r in recs], nuisance=nuis0,
                    progress=progress)
    held, flat = unidentifiable(probe, probe.jacobian(probe.x0()))
    if dyn_fitted and all(k in held for k in dyn_fitted):
        quiet = all(float(np.std(r.command)) < 1e-9 for r in recs)
        raise RecordError(
            f"{', '.join(r.name for r in recs)}: no excitation — "
            + ("the applied command is constant" if quiet else "the command barely moves the link")
            + f", so {', '.join(held)} cannot be identified from it; record a run with "
            "`rtctl run --controller excite ...` (docs/identify.md)")
    for k, group in zip(held, flat):
        if len(group) > 1:
            warnings.append(f"flat direction: {', '.join(group)} are not separately identifiable from these "
                            f"records (only a combination is): held {k} at BASE {base[k]:.6g}")
        else:
            warnings.append(f"{k} is not identifiable from these records: held at BASE {base[k]:.6g}")
    return [k for k in keys if k not in held], held


def screen_cost(model: RigModel, values: dict, recs: list[Recording], keys: list[str]) -> float:
    """Σ NRMSE² over records and channels at `values`, the sensor constants and
    per-record zeros (θ zero, strain offset, initial tip) solved linearly: one
    simulation, no iteration."""
    v, _, _ = linear_start(model, values, recs, keys)
    cost = 0.0
    for r in recs:
        _, pt, ps = fit_nuisance(model, v, r, 0.0)
        cost += nrmse(r.theta, pt) ** 2 + (nrmse(r.strain, ps) ** 2 if ps is not None else 0.0)
    return cost if math.isfinite(cost) else math.inf


def candidate_starts(model: RigModel, recs: list[Recording], base: dict, first: dict,
                     keys: list[str]) -> list[tuple[str, dict]]:
    """The multi-start's starts: BASE itself, the first estimate (spectrum
    peaks: wrong on a closed-loop or band-limited record, so never the only
    start), and the SCREEN_STARTS best points of a time-domain screen of EI
    and I (SCREEN_FACTORS on BASE's, each scored on the first FIRST_WINDOW_S of
    the records by `screen_cost`)."""
    starts = [("BASE", dict(base))]
    if any(first[k] != base[k] for k in ("EI", "I") if k in keys):
        starts.append(("spectrum peaks", dict(first)))
    return starts + [(label, v) for label, v in screened_starts(model, [r.slice(FIRST_WINDOW_S) for r in recs],
                                                               base, keys) if v != base]


def screened_starts(model: RigModel, short: list[Recording], base: dict, keys: list[str]) -> list[tuple[str, dict]]:
    """The SCREEN_STARTS best points of the EI x I screen around `base` (SCREEN_FACTORS),
    each scored by `screen_cost` on the records `short`."""
    moved = [k for k in ("EI", "I") if k in keys]
    if not moved:
        return []
    grid = [(fe, fi) for fe in SCREEN_FACTORS for fi in (SCREEN_FACTORS if "I" in moved else (1.0,))]
    if "EI" not in moved:
        grid = [(1.0, fi) for fi in SCREEN_FACTORS]
    scored = []
    for fe, fi in grid:
        v = dict(base)
        v["EI"], v["I"] = base["EI"] * fe, base["I"] * fi
        scored.append((screen_cost(model, v, short, keys), fe, fi, v))
    scored.sort(key=lambda c: c[0])
    return [(f"screen EI x{fe:.2f} I x{fi:.2f}", v) for _, fe, fi, v in scored[:SCREEN_STARTS]]


# The levels of each freed effect the effects' screen tries (the low-pass: times the record's rate).
# In this order: Coulomb friction last, so the tip mass's EI x I screens run on the linear model
# (compiled; with friction each screened point would be a loop in Python).
EFFECT_LEVELS = {"tip_mass_kg": tuple(0.001 * 2.0 ** i for i in range(5)),
                 "gauge_position_m": (0.003, 0.01, 0.03), "gauge_lowpass_hz": (0.1, 0.3, 1.0),
                 "coulomb_friction_nm": (0.001, 0.003, 0.01, 0.03), "backlash_rad": (2.5e-4, 1e-3, 4e-3)}


def screen_effects(model: RigModel, recs: list[Recording], keys: list[str], plain: dict, base: dict):
    """A start for the effects' fit: each freed effect in turn at EFFECT_LEVELS, the
    plain fit's first two poles kept by moving EI and I (`match_peaks`: a tip mass
    lowers the modes the plain fit found, which a stiffer link gave back) and the EI x I
    screen around the plain fit and around BASE (the plain fit may have failed), scored by
    `screen_cost` on the first FIRST_WINDOW_S; the best level of each.  None when
    no level beats the plain fit's own."""
    from .output_error import effect_start

    short = [r.slice(FIRST_WINDOW_S) for r in recs]
    rate = recs[0].rate_hz
    poles = model_poles_hz(model, plain, rate, 2 if "I" in keys else 1)
    v = dict(plain)
    for k in (k for k in EFFECT_LEVELS if k in keys):
        best = (screen_cost(model, v, short, keys), v.get(k, 0.0), v)
        for level in EFFECT_LEVELS[k]:
            c = dict(v)
            c[k] = level * rate if k == "gauge_lowpass_hz" else level
            if k == "gauge_position_m":
                c[k] = min(c[k], 0.5 * model.base.link_params().L)
            tries = [c]
            if k in DYNAMIC_KEYS and {"EI", "I"} & set(keys):
                # the plain fit's modes kept, and (the plain fit may have failed) the EI x I screen
                around_base = {**base, **{e: v[e] for e in EFFECT_KEYS}, k: c[k]}
                tries = [match_peaks(model, c, poles, rate)] + [t for _, t in screened_starts(model, short, c, keys)] \
                    + [t for _, t in screened_starts(model, short, around_base, keys)]
            for t in tries:
                cost = screen_cost(model, t, short, keys)
                if cost < best[0]:
                    best = (cost, t[k], t)
        v = best[2]
        if not v.get(k, 0.0) > 0:
            v[k] = effect_start(k, rate)
    return None if v == plain else ("screened effects", v)


def zero_band(model: RigModel, recs: list[Recording]) -> float:
    """HUB_ZERO_COUNTS encoder counts (HUB_ZERO_BAND_RAD for an unquantised angle): how far a
    record's θ offset sits from its first reading when the hub starts at rest where the model does."""
    q = model.encoder_quantum() or encoder_quantum(recs[0].theta)
    return HUB_ZERO_COUNTS * q if q > 0 else HUB_ZERO_BAND_RAD


def _grown_fit(model, recs, keys, values, nus, progress, stage, label,
               window: float = FIRST_WINDOW_S, delay: float = 0.0) -> tuple[Problem, object]:
    """Least squares on growing windows — the first FIRST_WINDOW_S (`window`) of each
    record, then twice that, ... (a lightly damped mode rings for many cycles
    in a long record, and the basin of the fit around its frequency narrows
    with the cycles fitted), then the whole records; channels scaled by their
    spread, the delay at `delay` (0: the starts')."""
    longest = max(r.duration_s for r in recs)
    w = window
    while w < longest:
        stage(f"start {label}: first {w:g} s of {longest:.1f} s")
        pb = Problem(model, [r.slice(w) for r in recs], keys, values, delay=delay, nuisance=nus, progress=progress,
                     zero_band=model.hub_zero_band)
        sol = pb.solve(max_nfev=40, tol=1e-6)
        values, nus = pb.values(sol.x), pb.nuisances(sol.x)
        w *= 2.0
    stage(f"start {label}: {len(recs)} record(s), {sum(r.duration_s for r in recs):.1f} s")
    pb = Problem(model, recs, keys, values, delay=delay, nuisance=nus, progress=progress,
                 zero_band=model.hub_zero_band)
    return pb, pb.solve(max_nfev=60, tol=1e-6)


def fit_records(model, recs, keys, starts, progress, stage, delays=PROFILE_DELAYS,
                prune: bool = False, start_delay: float = 0.0) -> tuple[Problem, np.ndarray, list]:
    """Multi-start output error.  From each start (sensor constants solved
    linearly first) the growing-window fit; the lowest cost wins (`prune`: the
    starts compete on the first window only, the best grows on: the effects'
    fit, whose simulations with Coulomb friction are a loop in Python).  Then the
    input delay by a profile — the fit repeated at each integer delay of
    `delays` with the other parameters refitted — and freed (a real
    number) from the best; then channels scaled by their residuals (maximum
    likelihood for white sensor noise) with a robust loss.  The starts are fitted at
    `start_delay` (a restart: the delay its point was found at).  Where a record does
    not start at rest, each integer delay is profiled as the command's and as the
    sensors' (`at_the_sensors`; the winner's kind left in `model.sensor_periods`).
    Returns the last problem, its solution and [(start, cost)]."""
    model.sensor_periods = 0
    best, costs = None, []
    longest = max(r.duration_s for r in recs)
    for label, values in starts:
        values, nus, _ = linear_start(model, values, recs, keys)
        if prune and FIRST_WINDOW_S < longest:
            stage(f"start {label}: first {FIRST_WINDOW_S:g} s of {longest:.1f} s")
            pb = Problem(model, [r.slice(FIRST_WINDOW_S) for r in recs], keys, values, nuisance=nus,
                         progress=progress, delay=start_delay, zero_band=model.hub_zero_band)
            sol = pb.solve(max_nfev=40, tol=1e-6)
        else:
            pb, sol = _grown_fit(model, recs, keys, values, nus, progress, stage, label, delay=start_delay)
        costs.append((label + (f" (first {FIRST_WINDOW_S:g} s)" if pb.recs[0] is not recs[0] else ""),
                      float(sol.cost)))
        if best is None or sol.cost < best[1].cost:
            best = (pb, sol)
    pb, sol = best
    if pb.recs[0] is not recs[0]:              # pruned: the winner grows to the whole records
        pb, sol = _grown_fit(model, recs, keys, pb.values(sol.x), pb.nuisances(sol.x), progress, stage, "best",
                             window=2.0 * FIRST_WINDOW_S, delay=start_delay)
    values, nus = pb.values(sol.x), pb.nuisances(sol.x)
    prof = None
    for d in delays:
        stage(f"delay profile: {d} period(s)")
        model.sensor_periods = 0
        pd = Problem(model, recs, keys, values, delay=float(d), nuisance=nus, progress=progress,
                     zero_band=model.hub_zero_band)
        sd = pd.solve(max_nfev=30, tol=1e-6)
        tries = [(0, float(d), pd, sd)] + (at_the_sensors(model, recs, keys, d, pd, sd, progress, stage) if d else [])
        for sp, din, p_, s_ in tries:
            if prof is None or s_.cost < prof[3].cost:
                prof = (sp, din, p_, s_)
    sp, d, pd, sd = prof
    model.sensor_periods = sp
    stage("fit with the input delay")
    pb = Problem(model, recs, keys, pd.values(sd.x), delay=float(d), nuisance=pd.nuisances(sd.x),
                 progress=progress, fit_delay=True, zero_band=model.hub_zero_band)
    sol = pb.solve(max_nfev=40, tol=1e-6)
    sig = []
    for r, (pt, ps), s0 in zip(recs, pb.predictions(sol.x), pb.sigmas):
        st = math.sqrt(float(np.mean((r.theta - pt) ** 2))) or s0[0]
        ss = math.sqrt(float(np.mean((r.strain - ps) ** 2))) if ps is not None else s0[1]
        sig.append((max(st, 1e-12), max(ss or s0[1], 1e-15)))
    stage("fit, residual-weighted, robust loss")
    pb2 = Problem(model, recs, keys, pb.values(sol.x), delay=pb.delay_at(sol.x), sigmas=sig,
                  nuisance=pb.nuisances(sol.x), progress=progress, fit_delay=True)
    return pb2, pb2.solve(loss="soft_l1", max_nfev=40).x, costs


REST_TIP_M = 1e-3             # a fitted initial tip deflection above this [m]: the record does not start at rest


def at_the_sensors(model, recs, keys, d: int, pd: Problem, sd, progress, stage) -> list:
    """The rig's `d` whole periods of delay as the sensors' instead of the command's.  From rest
    the two are the same; from an initial deflection (a closed-loop record released from a bent
    link) the sensors' delays the link's free response too, the command's does not.  Where a
    fitted record starts bent (|tip0| > REST_TIP_M) and the fit at `d` (pd, sd: the command's)
    describes the records (NRMSE within GATE_NRMSE: on a fit the gate refuses, the kind of delay
    means nothing), it is repeated with `model.sensor_periods` = d and the command's delay 0, the
    other keys refitted (`model.sensor_periods` is left at 0).
    Returns [(sensor periods, the command's delay, problem, solution)]: that fit, or none."""
    if not any(abs(nu.tip0) > REST_TIP_M for nu in pd.nuisances(sd.x)):
        return []
    if not all(v <= GATE_NRMSE[c] for c, v in _pooled_nrmse(recs, pd.predictions(sd.x)).items()):
        return []
    stage(f"delay profile: {d} period(s) at the sensors")
    model.sensor_periods = d
    ps = Problem(model, recs, keys, pd.values(sd.x), delay=0.0, nuisance=pd.nuisances(sd.x), progress=progress,
                 zero_band=model.hub_zero_band)
    ss = ps.solve(max_nfev=30, tol=1e-6)
    model.sensor_periods = 0
    return [(d, 0.0, ps, ss)]


def _plain_cost(model, recs, keys, values, nus, delay) -> tuple[float, int]:
    """½ Σ r² with the channels scaled by their spread (the starts' weighting) and the rows
    that count, at `values`, `nus` (no iteration): the profile's common scale."""
    p = Problem(model, recs, keys, values, delay=delay, nuisance=nus)
    r = p.residuals(p.x0())
    return 0.5 * float(r @ r), p.rows_used


def profile_effect(model, recs, keys, pb, x, progress, stage) -> tuple[dict | None, dict]:
    """The profile over each fitted tip mass and backlash: the key set to PROFILE_FACTORS × its fitted
    value, EI and I moved so the fit's first two poles stay (`match_peaks`: the mass/length
    trade a record of the first modes alone leaves nearly flat), every other key refitted
    (growing windows, the fitted delay held), each scored by `_plain_cost` on the whole
    records.

    Returns (a better start, or None; {key: [(factor, Δχ²)]}: 2 Δcost / s², s² the fit's
    residual variance on that scale; χ²(1) below 3.84 is inside the 95 % interval)."""
    profiled = [k for k in keys if k in PROFILED_EFFECTS]
    if not profiled or "EI" not in keys:
        return None, {}
    values, nus, delay = pb.values(x), pb.nuisances(x), pb.delay_at(x)
    c0, rows = _plain_cost(model, recs, keys, values, nus, delay)
    s2 = 2.0 * c0 / max(1, rows - pb.n)
    rate = recs[0].rate_hz
    poles = model_poles_hz(model, values, rate, 2 if "I" in keys else 1)
    better, best, out = None, c0, {}
    for k in profiled:
        out[k] = [(1.0, 0.0)]
        for f in PROFILE_FACTORS[k]:
            v = dict(values)
            v[k] = values[k] * f
            v, nk, _ = linear_start(model, match_peaks(model, v, poles, rate), recs, keys)
            held = [q for q in keys if q != k]
            pk, sol = _grown_fit(model, recs, held, v, nk, progress, stage, f"profile {k} x{f:g}", delay=delay)
            c, _ = _plain_cost(model, recs, keys, pk.values(sol.x), pk.nuisances(sol.x), delay)
            out[k].append((f, 2.0 * (c - c0) / s2))
            if c < best:
                better, best = pk.values(sol.x), c
        out[k].sort()
    return better, out


def within_box(values: dict, base: dict, keys: list[str]) -> dict:
    """`values` with each fitted key that left BASE's search box (LOG_BOUND around BASE: each
    growing window's box is around its own start, so a key can walk out) back at BASE's.  Such a key
    absorbed what the plain model lacks (closed-loop backlash draw 1: c at 1e-11 × BASE's), and at
    that value its own effect on the records vanishes: the effects' identifiability check held it there."""
    out = dict(values)
    for k in keys:
        if k in LOG_BOUND and base.get(k, 0.0) > 0.0 and not abs(math.log(max(values[k], 1e-300) / base[k])) <= LOG_BOUND[k]:
            out[k] = base[k]
    return out


def play_cost(model, recs, keys, values, nus, delay) -> tuple[float, dict, list]:
    """`_plain_cost` at `values` with each record's tip0 kept and the rest solved linearly — the
    θ zeros by their means, the strain gain (if fitted, one for all records) and offsets by least
    squares: one simulation a record.  Returns (cost, values with the gain, nuisances)."""
    sims = [model.simulate(values, r, delay, nu.tip0) for r, nu in zip(recs, nus)]
    v, out = dict(values), []
    with_gain, with_offset = GAIN_KEY in keys, OFFSET_KEY in keys
    gauged = [i for i, r in enumerate(recs) if r.strain is not None]
    if gauged and (with_gain or with_offset):
        rows, rhs = [], []
        for j, i in enumerate(gauged):
            r, (_, k), ss = recs[i], sims[i], channel_scales(recs[i])[1]
            use = ~r.strain_excluded if r.strain_excluded is not None else slice(None)
            a = np.zeros((len(k), 1 + len(gauged)))
            a[:, 0] = k / ss if with_gain else 0.0
            if with_offset:
                a[:, 1 + j] = 1.0 / ss
            b = (r.strain - (0.0 if with_gain else v[GAIN_KEY] * k) - (0.0 if with_offset else nus[i].strain_offset)) / ss
            rows.append(a[use])
            rhs.append(b[use])
        sol = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)[0]
        if with_gain and sol[0] > 0.0:
            v[GAIN_KEY] = float(sol[0])
    for i, (r, (th, _), nu) in enumerate(zip(recs, sims, nus)):
        use = ~r.theta_excluded if r.theta_excluded is not None else slice(None)
        so = float(sol[1 + gauged.index(i)]) if with_offset and i in gauged else nu.strain_offset
        out.append(Nuisance(theta_offset=float(np.mean((r.theta - th)[use])), strain_offset=so, tip0=nu.tip0))
    return _plain_cost(model, recs, keys, v, out, delay)[0], v, out


def screen_play(model, recs, keys, pb, x, progress, stage, delays=PROFILE_DELAYS) -> tuple[dict | None, float]:
    """At each integer delay of `delays` (the command's, the fit's sensor periods kept) the play
    alone on PLAY_GRID × its fit, the rest held (`play_cost`), the grid's best refined by
    `scipy.optimize.minimize_scalar` between its neighbours and refitted (growing windows, that
    delay held); the fit's own minimum (its delay, the play within a grid step) is not refitted.
    Returns (the lowest refit's values, its delay) where its `_plain_cost` is below the fit's, else
    (None, the fit's delay)."""
    from scipy.optimize import minimize_scalar

    values, nus, delay = pb.values(x), pb.nuisances(x), pb.delay_at(x)
    sp = model.sensor_periods
    c0, _ = _plain_cost(model, recs, keys, values, nus, delay)
    best, grid = (c0, None, delay + sp), np.log(PLAY_GRID)

    def at(logf, d):
        v = dict(values)
        v["backlash_rad"] = values["backlash_rad"] * math.exp(logf)
        return play_cost(model, recs, keys, v, nus, d)

    for total in delays:
        d = float(total - sp)
        if d < 0.0:
            continue
        stage(f"screen of the play at {total} period(s)")
        costs = [at(g, d)[0] for g in grid]
        i = int(np.argmin(costs))
        r = minimize_scalar(lambda g: at(g, d)[0], bounds=(grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]),
                            method="bounded", options={"xatol": 1e-3})
        g = float(r.x) if r.fun < costs[i] else float(grid[i])
        if abs(total - (delay + sp)) < 0.5 and abs(g) < grid[1] - grid[0]:
            continue                       # the fit's own minimum
        _, v, nk = at(g, d)
        pk, sol = _grown_fit(model, recs, keys, v, nk, progress, stage, f"play screen x{math.exp(g):.3f}", delay=d)
        c, _ = _plain_cost(model, recs, keys, pk.values(sol.x), pk.nuisances(sol.x), d)
        if c < best[0]:
            best = (c, pk.values(sol.x), d + sp)
    return best[1], best[2]


def profile_interval(points: list[tuple[float, float]], level: float = PROFILE_CHI2) -> tuple[float, float]:
    """The factors (lo, hi) on the fitted value inside which the profile's Δχ² stays below
    `level`: on each side the parabola in log(factor) through the fit (0) and the nearest
    profiled factor (exact for a quadratic cost; a flatter profile gives a wider interval)."""
    out = []
    for side in (-1.0, 1.0):
        near = min(((f, d) for f, d in points if (f - 1.0) * side > 0), key=lambda p: abs(p[0] - 1.0),
                   default=None)
        if near is None or not near[1] > 0:
            out.append(0.0 if side < 0 else math.inf)
            continue
        half = abs(math.log(near[0])) * math.sqrt(level / near[1])
        out.append(math.exp(side * half))
    return out[0], out[1]


def statistics(pb: Problem, x: np.ndarray, keys: list[str], warnings: list[str]):
    """Fitted values, their standard errors (cov = s² (JᵀJ)⁻¹, s² the residual
    variance), the delay's, and the correlation of the estimates; warnings for
    huge errors, flat directions, box edges.

    Returns:
        (values, stderr, delay standard error, correlation): the correlation is
        {"names": the fitted dynamic keys [+ "delay_periods"], "matrix": rows of
        cov[i, j] / sqrt(cov[i, i] cov[j, j]), NaN where a variance is unbounded}."""
    values = pb.values(x)
    J = pb.jacobian(x)
    r = pb.residuals(x)
    cov = _covariance(J) * (float(r @ r) / max(1, pb.rows_used - pb.n))
    nus = pb.nuisances(x)
    n_log = len(pb.log_keys)
    stderr = {k: values[k] * math.sqrt(cov[i, i]) if np.isfinite(cov[i, i]) else math.inf
              for i, k in enumerate(pb.log_keys)}
    if OFFSET_KEY in keys:
        # one value per record; the reported offset is their mean
        idx = [pb.n_global + 2 + pb.per_rec * i for i in range(len(pb.recs))]
        values[OFFSET_KEY] = float(np.mean([n.strain_offset for n in nus]))
        sub = cov[np.ix_(idx, idx)]
        stderr[OFFSET_KEY] = math.sqrt(float(np.sum(sub))) / len(idx) if np.isfinite(sub).all() else math.inf
    for k in pb.log_keys:
        if not stderr[k] <= HUGE_ERROR * abs(values[k]):
            warnings.append(f"{k} is poorly identified: standard error {_pct(stderr[k] / abs(values[k]))} "
                            "of its value; excite longer or harder, or hold it (--fit without it)")
    for i in range(n_log):
        for j in range(i + 1, n_log):
            d = math.sqrt(cov[i, i] * cov[j, j])
            if np.isfinite(d) and d > 0 and abs(cov[i, j] / d) > FLAT_CORRELATION:
                warnings.append(f"flat direction: {pb.log_keys[i]} and {pb.log_keys[j]} trade off "
                                f"(correlation {cov[i, j] / d:+.4f}); only a combination is identified — "
                                "hold one of them (--fit)")
    lo, hi = pb.bounds()
    for i, k in enumerate(pb.log_keys):
        if x[i] - lo[i] < 1e-6 or hi[i] - x[i] < 1e-6:
            warnings.append(f"{k} ended at the edge of its search box ({values[k]:.4g}): the model "
                            "may not describe this rig; check BASE's fixed values")
    delay_se = math.sqrt(cov[n_log, n_log]) if pb.fit_delay and np.isfinite(cov[n_log, n_log]) else math.nan
    names = list(pb.log_keys) + (["delay_periods"] if pb.fit_delay else [])
    return values, stderr, delay_se, {"names": names, "matrix": correlation_matrix(cov[:len(names), :len(names)])}


def correlation_matrix(cov: np.ndarray) -> list[list[float]]:
    """cov[i, j] / sqrt(cov[i, i] cov[j, j]) as rows; NaN where a variance is
    unbounded or zero (JSON: null)."""
    d = np.sqrt(np.diag(cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(d, d)
    ok = np.isfinite(d) & (d > 0)
    corr[~np.outer(ok, ok)] = np.nan
    np.fill_diagonal(corr, np.where(ok, 1.0, np.nan))
    return [[float(v) for v in row] for row in corr]


def strong_correlations(correlation: dict, above: float = SHOWN_CORRELATION) -> list[tuple[str, str, float]]:
    """The pairs of estimates whose |correlation| exceeds `above`, strongest first."""
    names, m = correlation.get("names", []), correlation.get("matrix", [])
    pairs = [(names[i], names[j], m[i][j]) for i in range(len(names)) for j in range(i + 1, len(names))
             if math.isfinite(m[i][j]) and abs(m[i][j]) > above]
    return sorted(pairs, key=lambda p: -abs(p[2]))


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %" if math.isfinite(x) else "unbounded"


# -- output ----------------------------------------------------------------------------
def format_report(ident: Identification) -> str:
    lines = [f"rtctl identify: {len(ident.runs)} record(s), {ident.samples} samples, against "
             f"{ident.base_name}; input {'motor volts' if ident.input_kind == 'volts' else 'torque'}, "
             f"{ident.delay:.3f} ± {ident.delay_stderr:.2g} period(s) late "
             f"({1e3 * ident.delay / ident.rate_hz:.2f} ms"
             + (f"; {ident.delay_sensor_periods} of them the sensors': a late reading"
                if ident.delay_sensor_periods else "") + f"); {ident.seconds:.1f} s",
             f"  {'parameter':40s} {'fitted':>12s} {'std error':>12s} {'base':>12s} {'change':>9s}"]
    for k in ident.keys + ident.held:
        v, b = ident.values[k], ident.base[k]
        se = ident.stderr.get(k)
        se_s = "held" if k in ident.held else (f"± {100 * se / abs(v):.2g} %" if k != OFFSET_KEY and v
                                               else f"± {se:.3g}")
        ch = f"{100 * (v / b - 1):+.1f} %" if b else f"{v - b:+.3g}"
        lines.append(f"  {k + ' [' + UNITS.get(k, '') + ']':40s} {v:12.6g} {se_s:>12s} {b:12.6g} {ch:>9s}")
    m = ident.modes_hz
    lines.append(f"  modes [Hz]                      hub free {' '.join(f'{f:.3f}' for f in m['free'])}   "
                 f"hub locked {' '.join(f'{f:.3f}' for f in m['locked'])}")
    lines.append(f"  strain spectrum peaks {' '.join(f'{f:.3f}' for f in ident.peaks_hz) or '-'} Hz;  the "
                 f"fitted model's poles with the hub damping {' '.join(f'{f:.3f}' for f in ident.poles_hz)} Hz")
    if ident.starts:
        lines.append("  starts (cost)  " + ";  ".join(f"{s} {c:.4g}" for s, c in ident.starts))
    rho, length = ident.measured.get("rho", math.nan), ident.measured.get("L", math.nan)
    lines.append(f"  held: rho {rho:.6g} kg/m, L {length:.6g} m (BASE's, measured) — the fit cannot check them: "
                 "a link 10 % heavier than stated scales EI, c, I, friction and motor_k_t by 10 % at the "
                 "same NRMSE (the modes do not move)")
    pairs = strong_correlations(ident.correlation)
    lines.append(f"  correlated (|r| > {SHOWN_CORRELATION:g}): "
                 + (";  ".join(f"{a}/{b} {r:+.3f}" for a, b, r in pairs) or "none")
                 + " (the full matrix: --json)")
    for k, (lo, hi, pts) in ident.profiles.items():
        lines.append(f"  profile {k}: 95 % interval {_pct(lo - 1.0)} .. +{_pct(hi - 1.0)} of its value (Δχ² "
                     + ", ".join(f"x{f:g} {d:.3g}" for f, d in pts if f != 1.0) + ", the rest refitted)")
    fit = ", ".join(f"{c} {100 * v:.2f} %" for c, v in ident.nrmse.items())
    hold = ", ".join(f"{c} {100 * v:.2f} %" for c, v in ident.holdout_nrmse.items()) or "-"
    lines.append(f"  NRMSE  fit: {fit};  held-out: {hold}")
    for w in ident.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def _toml_number(v: float) -> str:
    return repr(float(v))


def rig_path_for(out: Path) -> Path:
    """The rig file written next to the run config FILE.toml: FILE.rig.toml."""
    return out.with_name(out.stem + ".rig.toml")


def _relative(path: str, start: Path) -> str:
    """`path` relative to directory `start` with '/' separators (absolute across Windows drives)."""
    try:
        rel = os.path.relpath(os.path.abspath(path), os.path.abspath(start) or ".")
    except ValueError:           # Windows: another drive
        rel = os.path.abspath(path)
    return rel.replace(os.sep, "/")


def fitted_rig(ident: Identification, base: SimConfig) -> Rig:
    """BASE's simulated rig with the fit in: the link's EI, c, I, T, the motor's
    fitted constants, the gauge's gain and offset, the hub friction, the sensors'
    delay (0 or 1 period; rho and L are BASE's, measured).

    Args:
        ident: the identification.
        base: BASE's simulator [plant] (what the records were fitted against).
    Returns:
        The identified Rig."""
    v = ident.values
    rig = base.rig_model()
    link = base.link_params().with_overrides(**{k: v[k] for k in ("EI", "c", "I", "T")},
                                             tip_mass=v.get("tip_mass_kg", base.link_params().tip_mass))
    act = base.resolved("actuator")
    motor = rig.motor if act == rig.actuator else MotorSpec(model=act)
    motor = dataclasses.replace(motor, **{k[len("motor_"):]: v[k] for k in MOTOR_KEYS if k in ident.keys})
    gauge = dataclasses.replace(base.gauge(), v_per_curvature=v[GAIN_KEY],
                                offset_v=v.get(OFFSET_KEY, base.resolved("strain_offset_v")),
                                noise_v=base.resolved("strain_noise_v"),
                                position_m=v.get("gauge_position_m", base.gauge().position_m),
                                lowpass_hz=v.get("gauge_lowpass_hz", base.gauge().lowpass_hz))
    # the friction the fit simulated: its sign's smoothing as the record's rate needed it
    friction = stable_friction(dataclasses.replace(
        dataclasses.replace(base, coulomb_friction_nm=v.get("coulomb_friction_nm", base.friction().coulomb_nm)).friction(),
        hub_viscous_nm_s=v["hub_friction_nm_s"]), v["I"], ident.rate_hz)
    sensors = dataclasses.replace(rig.sensors, gauge=gauge,
                                  encoder_counts_per_rev=base.resolved("encoder_counts_per_rev"),
                                  tachometer=base.resolved("tachometer"), tip_sensor=base.resolved("tip_sensor"),
                                  delay_samples=min(int(round(ident.delay)), 1))
    gear = dataclasses.replace(base.gear(), backlash_rad=v.get("backlash_rad", base.gear().backlash_rad))
    return Rig(link=link, motor=motor, sensors=sensors, friction=friction, gear=gear,
               description=f"identified from {', '.join(ident.runs)} (BASE {ident.base_name})")


# The simulator's [plant] keys that are the rig's: identify writes them into the rig file.
RIG_PLANT_KEYS = ("EI", "rho", "L", "I", "T", "c", "segments", "hub_friction_nm_s", "motor_k_t", "motor_R_m",
                  "actuator", "encoder_counts_per_rev", GAIN_KEY, OFFSET_KEY, "strain_noise_v",
                  "tip_sensor", "tachometer", "tip_mass_kg", "coulomb_friction_nm", "gauge_position_m",
                  "gauge_lowpass_hz", "backlash_rad")


def write_toml(ident: Identification, out: Path) -> Path:
    """Write the identified rig file (FILE.rig.toml) and the run config FILE.toml
    that says `rig = "FILE.rig.toml"`: the simulator, the Kalman filter and the
    controller's nominal model all read the fit from the rig file.

    Args:
        ident: the identification.
        out: the run config's path.
    Returns:
        The rig file's path."""
    from rtctl.run.config import load_run_config
    cfg = load_run_config(ident.base_name)
    base_plant = base_config(cfg.plant.factory_config())
    rig = fitted_rig(ident, base_plant)
    rig_out = rig_path_for(out)
    base = ident.base_name
    if looks_like_path(base):
        base = _relative(base, out.parent)        # relative to FILE.toml (how `extends` resolves a path)
    base_rig = base_plant.rig_spec()
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    comments = {}
    for k in ident.keys:
        se = ident.stderr.get(k, math.nan)
        where = {GAIN_KEY: "sensors.gauge.v_per_curvature", OFFSET_KEY: "sensors.gauge.offset_v",
                 "hub_friction_nm_s": "friction.hub_viscous_nm_s", "tip_mass_kg": "link.tip_mass",
                 "coulomb_friction_nm": "friction.coulomb_nm", "gauge_position_m": "sensors.gauge.position_m",
                 "gauge_lowpass_hz": "sensors.gauge.lowpass_hz", "backlash_rad": "gear.backlash_rad"}.get(k) \
            or (f"motor.{k[len('motor_'):]}" if k in MOTOR_KEYS else f"link.{k}")
        comments[where] = f"fitted ± {se:.3g} (base {ident.base[k]:.6g})"
    for k in ident.measured:
        comments[f"link.{k}"] = "measured (BASE's)"
    comments["sensors.delay_samples"] = (f"fitted: the command takes effect {ident.delay:.3f} periods late "
                                         "(the Kalman filter's sensor_delay_samples, every plant)")
    header = (f"Written by `rtctl identify` at {stamp} from {', '.join(ident.runs)}.\n"
              f"The rig of BASE {ident.base_name} ({base_rig}) with the fitted values (docs/identify.md).\n"
              f"NRMSE fit {json.dumps(ident.nrmse)}, held-out {json.dumps(ident.holdout_nrmse)}\n"
              f"modes [Hz]: hub free {ident.modes_hz['free']}, hub locked {ident.modes_hz['locked']}")
    if ident.strain_unit == "rad":
        header += ("\nThe records' gauge channel is a link deflection angle [rad] (rtctl import): "
                   "sensors.gauge.v_per_curvature is in rad per 1/m of root curvature, not volts")
    text = rig_toml(rig, header=header, extends=None if looks_like_path(base_rig) else base_rig,
                    comments=comments)
    refused = []
    if ident.refused:
        why = "; ".join(ident.refused).replace("\\", "/").replace('"', "'")
        refused = [f'refused_by_identify = "{why}"    # the quality gate failed: delete this line only '
                   "if you know why", ""]
    text = "\n".join(refused) + text
    rig_rel = _relative(str(rig_out), out.parent)
    lines = refused + [f"# Written by `rtctl identify` at {stamp} from {', '.join(ident.runs)}.",
             f"# BASE with the identified rig {rig_rel}: the simulator simulates it, the Kalman filter",
             "# and the controller's nominal model read it (docs/identify.md).",
             f'extends = "{base}"', f'rig = "{rig_rel}"', "", "[plant]", 'name = "sim"']
    # BASE's own [plant] overrides of rig keys would hide the fit: restate them with its value.
    fitted_plant = {"EI": rig.link.EI, "rho": rig.link.rho, "L": rig.link.L, "I": rig.link.I,
                    "T": rig.link.T, "c": rig.link.c, "segments": rig.link.segments,
                    "hub_friction_nm_s": rig.friction.hub_viscous_nm_s, "actuator": rig.actuator,
                    "encoder_counts_per_rev": rig.sensors.encoder_counts_per_rev,
                    GAIN_KEY: rig.sensors.gauge.v_per_curvature, OFFSET_KEY: rig.sensors.gauge.offset_v,
                    "strain_noise_v": rig.sensors.gauge.noise_v, "tip_sensor": rig.sensors.tip_sensor,
                    "tachometer": rig.sensors.tachometer, "tip_mass_kg": rig.link.tip_mass,
                    "coulomb_friction_nm": rig.friction.coulomb_nm,
                    "gauge_position_m": rig.sensors.gauge.position_m, "gauge_lowpass_hz": rig.sensors.gauge.lowpass_hz,
                    "backlash_rad": rig.gear.backlash_rad}
    if rig.motor_params is not None:
        fitted_plant.update(motor_k_t=rig.motor_params.k_t, motor_R_m=rig.motor_params.R_m)
    opts = cfg.plant.options
    own, own_params = _stated_keys(ident.base_name)   # not what the loader fills in from the rig
    if "rig" in own:
        lines.append(f'rig = "{rig_rel}"    # BASE\'s [plant] names its rig')
    for k in RIG_PLANT_KEYS:
        if k in own and opts.get(k) is not None:
            val = fitted_plant[k]
            lines.append(f"{k} = {_toml_value(val)}    # BASE's [plant] sets it; the identified rig's value")
    # Likewise BASE's explicit controller model (e.g. rotflex's EI_nom): the identified link's.
    nominal = {p: getattr(rig.link, k) for k, p in NOMINAL_PARAMS.items() if p in own_params}
    if nominal:
        lines += ["", "[controller.params]"] + [
            f"{p} = {_toml_number(v)}    # BASE's [controller.params] sets it; the identified rig's value"
            for p, v in nominal.items()]
    if GAIN_KEY in ident.keys:
        lines += ["", "[estimator]",
                  f"curvature_per_volt = {_toml_number(1.0 / ident.values[GAIN_KEY])}    # 1/strain gain",
                  "# offset_v is left to `rtctl calibrate` (it drifts between sessions); this record's was "
                  f"{ident.values.get(OFFSET_KEY, 0.0):.5g} V"]
    fitted_motor = [k for k in MOTOR_KEYS if k in ident.keys]
    if fitted_motor:
        lines.append("# the Kalman filter's motor is the rig file's, with the fitted "
                     + ", ".join(k[len("motor_"):] for k in fitted_motor))
    out.parent.mkdir(parents=True, exist_ok=True)
    for path, body in ((rig_out, text), (out, "\n".join(lines) + "\n")):
        tmp = path.with_name(path.name + ".part")
        tmp.write_text(body, encoding="utf-8")
        os.replace(tmp, path)
    return rig_out


def _stated_keys(spec: str) -> tuple[set, set]:
    """The [plant] keys and [controller.params] keys BASE's files state themselves
    (not the ones the loader fills in from the rig)."""
    from rtctl.run.config import _load_mapping
    data, _ = _load_mapping(spec)
    plant = data.get("plant")
    params = (data.get("controller") or {}).get("params")
    return (set(plant) if isinstance(plant, dict) else set()), (set(params) if isinstance(params, dict) else set())


def _toml_value(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else f'"{v}"' if isinstance(v, str) \
        else _toml_number(v) if isinstance(v, float) else str(v)


def write_json(ident: Identification, out: Path) -> None:
    def clean(x):
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x if not isinstance(x, float) or math.isfinite(x) else None
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(clean(ident.to_json()), indent=2) + "\n", encoding="utf-8")


# -- the `rtctl identify` command (its parser: sim_backend/cli.py) -------------------------


def main(args) -> int:
    # every output is checked before the fit: an identify never runs only to lose its result
    out = paths.writable_file(Path(args.out), "--out", ".toml")
    paths.writable_file(rig_path_for(out), "--out (its rig file)", ".toml")
    if args.json:
        paths.writable_file(Path(args.json), "--json", ".json")
    overlap = set(map(os.path.abspath, args.runs)) & set(map(os.path.abspath, args.holdout))
    if overlap:
        raise ConfigError(f"{sorted(overlap)[0]} is both fitted and held out; a held-out run must be another run")
    ident = identify(args.runs, args.config, fit=args.fit, holdout=args.holdout, fit_effects=args.fit_effects,
                     progress=None if args.quiet else Progress(), span=parse_span(args.span, "--span"),
                     holdout_span=parse_span(args.holdout_span, "--holdout-span"))
    print(format_report(ident))
    rig_out = write_toml(ident, out)
    written = [str(out)]
    if args.json:
        write_json(ident, Path(args.json))
        written.append(args.json)
    written.insert(1, str(rig_out))
    print(f"  wrote {', '.join(written)}")
    print(verdict(ident, out))
    sys.stdout.flush()
    return 1 if ident.refused else 0


def verdict(ident: Identification, out: Path) -> str:
    """The report's last line: the quality gate's answer."""
    if ident.refused:
        return (f"rtctl identify: REFUSED — {'; '.join(ident.refused)}: {out} is marked "
                f"refused_by_identify (the loader refuses it); do not use this fit")
    held_out = bool(ident.holdout_nrmse or ident.still)
    hold = {**ident.holdout_nrmse, **ident.still} if held_out else ident.nrmse
    return ("rtctl identify: accepted — " + ("held-out" if held_out else "fit (no held-out run)")
            + " NRMSE " + ", ".join(f"{c} {100 * v:.2f} % <= {100 * GATE_NRMSE[c]:.0f} %" if c not in ident.still
                                    else f"{c} without motion: RMS residual {ident.still[c][0]:.3g} <= "
                                         f"{ident.still[c][1]:.3g} (the sensor's scale)"
                                    for c, v in sorted(hold.items(), key=lambda kv: kv[0] != "theta"))
            + f", standard errors <= {100 * GATE_STDERR:.0f} %")
