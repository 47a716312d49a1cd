"""`excite`: a system-identification experiment as a controller.

    tau = -kp (theta - theta_0) - kd theta_dot + e(t)

A gentle PD keeps the hub near the angle it started at (theta_0, the first
sample; `run.theta_d` is ignored: an identification run must not step the
hub), and e(t) is the excitation torque:

    [0, quiet_s)                      e = 0: the record starts at rest (sensor offsets)
    [quiet_s, quiet_s + excite_s)     e = the chosen signal, faded in and out over fade_s
    after that, to the end of the run e = 0: free decay, the link rings out

Signals (`signal`), each scaled so its peak is `amplitude` [N m] and its
power lies in [f_min_hz, f_max_hz]:

* `chirp`     — logarithmic sweep f_min → f_max (equal time per octave);
* `multisine` — the sum of sines on a log-spaced grid of `lines` frequencies
  with Schroeder phases (low crest factor), normalised to the peak;
* `prbs`      — a maximum-length binary sequence (scipy.signal.max_len_seq)
  clocked at 2.5 f_max (flat power to ≈ f_max), ±amplitude;
* `steps`     — random levels in [−amplitude, amplitude] held `step_s` each
  (the rigid-body and low-frequency response; rings the modes at each edge).

Defaults (`rtctl run --controller excite`): multisine 0.5–35 Hz (the rotflex
link's first two hub-free modes are ≈ 5.4 and 21 Hz, hub-locked 3.3 and
20 Hz), amplitude 10 % (chirp 8 %, prbs 6 %: the gauge's ±10 V) of the actuator's torque limit (the safety
saturation, itself capped at the motor's stall torque: 0.1 N m on the
SRV02 + ROTFLEX with a 1 N m limit, 8 % of its 1.28 N m stall torque), kp =
0.3 and kd = 0.03 per N m of that limit (a 1.1 Hz, ζ ≈ 0.6 hold of the
ROTFLEX rigid body, J ≈ 5.9e-3 kg m²; one 1.53 mrad encoder count is
0.5 mN m through kp). The hold runs on the model-free estimator (the
differentiator and the strain calibration, `[estimator] state = "filters"`)
even when the config selects the Kalman filter: that filter's model is
what the run is recorded to identify. The safety supervisor keeps θ and tip limits as in
every run. docs/identify.md has the recommended run.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import ConfigError
from ..core.schema import from_mapping, meta
from ..core.state import State
from ..core.signals import Signal
from ..core.interfaces import NO_FEEDBACK, Feedback
from .base import Controller

SIGNALS = ("chirp", "multisine", "prbs", "steps")
# Default excitation peak, fraction of the torque limit, per signal: each keeps the ROTFLEX
# strain channel inside the ±10 V of a Q2-USB input with room (rig-faithful simulator,
# 16 s, `--config rotflex`: multisine ±3.4 V, steps ±7.7 V; at 0.1 chirp reached −9.0 V and
# prbs −13.0 V, hence 0.08 and 0.06 for them: ≈ ±7.2 V and ±7.8 V).
AMPLITUDE_OF_LIMIT = {"chirp": 0.08, "multisine": 0.1, "prbs": 0.06, "steps": 0.1}
KP_OF_LIMIT = 0.3            # default kp [N m/rad] per N m of torque limit
KD_OF_LIMIT = 0.03           # default kd [N m s/rad] per N m of torque limit
PRBS_CLOCK_OF_FMAX = 2.5     # PRBS power is flat (−3 dB at 0.44 f_clock) to ≈ f_max


@dataclass(frozen=True)
class ExciteParams:
    """`controller.params` of `excite`; None = sized from the torque limit."""

    signal: str = field(default="multisine", metadata=meta(choices=SIGNALS))
    amplitude: float | None = field(default=None, metadata=meta(0.0, lo_open=True,
                                    doc="peak excitation torque [N m]; default 10 % of the torque limit (chirp 8 %, prbs 6 %)"))
    f_min_hz: float = field(default=0.5, metadata=meta(0.01, 1000.0))
    f_max_hz: float = field(default=35.0, metadata=meta(0.1, 5000.0))
    quiet_s: float = field(default=0.5, metadata=meta(0.0, 3600.0, doc="rest before the excitation [s]"))
    excite_s: float = field(default=12.0, metadata=meta(0.0, 86_400.0, lo_open=True,
                            doc="excitation length [s]; the run's remainder is free decay"))
    fade_s: float = field(default=0.2, metadata=meta(0.0, 60.0, doc="cosine fade in/out [s]"))
    lines: int = field(default=60, metadata=meta(1, 5000, doc="multisine: number of frequencies"))
    step_s: float = field(default=0.4, metadata=meta(0.001, 60.0, doc="steps: hold time of each level [s]"))
    seed: int = field(default=0, metadata=meta(0, 2 ** 31 - 1, doc="prbs/steps: sequence seed"))
    kp: float | None = field(default=None, metadata=meta(0.0, doc="hold stiffness [N m/rad]"))
    kd: float | None = field(default=None, metadata=meta(0.0, doc="hold damping [N m s/rad]"))

    def validate(self) -> None:
        if not self.f_min_hz < self.f_max_hz:
            raise ConfigError(f"controller.params.f_min_hz ({self.f_min_hz:g}) must be below "
                              f"f_max_hz ({self.f_max_hz:g})")
        if 2.0 * self.fade_s > self.excite_s:
            raise ConfigError(f"controller.params.fade_s = {self.fade_s:g} s is more than half of "
                              f"excite_s = {self.excite_s:g} s; shorten the fade or lengthen the excitation")


class Excitation:
    """e(t) [N m] of one `ExciteParams`, tabulated once at the loop rate (the
    loop holds each command for a period anyway): a table lookup per tick."""

    def __init__(self, p: ExciteParams, amplitude: float, rate_hz: float):
        self.p = p
        self.amp = float(amplitude)
        self.rate = float(rate_hz)
        T = p.excite_s
        s = np.arange(int(math.floor(T * self.rate)) + 1) / self.rate     # time into the excitation
        if p.signal == "chirp":
            # log sweep: phase 2π f0 T/ln(k) (k^(s/T) − 1), k = f1/f0
            k = p.f_max_hz / p.f_min_hz
            e = np.sin(2.0 * math.pi * p.f_min_hz * T / math.log(k) * (k ** (s / T) - 1.0))
        elif p.signal == "multisine":
            n = p.lines
            f = np.geomspace(p.f_min_hz, p.f_max_hz, n) if n > 1 else np.array([p.f_min_hz])
            j = np.arange(1, n + 1)
            phase = -math.pi * j * (j - 1) / n                              # Schroeder phases
            e = np.zeros_like(s)
            for w, ph in zip(2.0 * math.pi * f, phase):
                e += np.sin(w * s + ph)
            e /= max(float(np.max(np.abs(e))), 1e-300)
        elif p.signal == "prbs":
            from scipy.signal import max_len_seq
            fc = PRBS_CLOCK_OF_FMAX * p.f_max_hz
            need = int(math.ceil(T * fc)) + 1
            nbits = max(4, min(24, math.ceil(math.log2(need + 1))))
            rng = random.Random(p.seed)
            state = np.array([rng.randint(0, 1) for _ in range(nbits)], dtype=np.int8)
            state[0] = 1 if not state.any() else state[0]
            bits = max_len_seq(nbits, state=state, length=need)[0]
            e = 2.0 * bits[np.minimum((s * fc).astype(int), need - 1)].astype(float) - 1.0
        else:   # steps
            rng = random.Random(p.seed)
            levels = np.array([rng.uniform(-1.0, 1.0) for _ in range(int(math.ceil(T / p.step_s)) + 1)])
            e = levels[np.minimum((s / p.step_s).astype(int), len(levels) - 1)]
        self.table = self.amp * self._window(s) * e
        self.table[-1] = 0.0                      # the excitation ends at zero

    def _window(self, s: np.ndarray) -> np.ndarray:
        """Cosine fade in and out over fade_s (s = time into the excitation)."""
        f, T = self.p.fade_s, self.p.excite_s
        if f <= 0.0:
            return np.ones_like(s)
        w = np.ones_like(s)
        a, b = s < f, s > T - f
        w[a] = 0.5 - 0.5 * np.cos(math.pi * s[a] / f)
        w[b] = 0.5 - 0.5 * np.cos(math.pi * (T - s[b]) / f)
        return w

    def __call__(self, t: float) -> float:
        i = int(round((t - self.p.quiet_s) * self.rate))
        if i < 0 or i >= len(self.table):
            return 0.0
        return float(self.table[i])


class Excite(Controller):
    name = "excite"
    # With the Kalman filter on a link 30 % off its model (an unidentified rig)
    # the hold fed the filter's runaway θ̇ (218 rad/s, z(L) 0.28 m vs a true
    # 0.047 m) back to saturation; the differentiator sees what the encoder sees.
    model_free_estimator = True
    signals = (Signal("excitation_nm", "N m", "the excitation torque e(t) added to the hold", attr="e",
                      plot="/control", label="e(t) (excitation)"),)

    def __init__(self, params: ExciteParams | None = None):
        self.params = params or ExciteParams()
        self.torque_limit = 1.0              # until the loop says (configure_loop)
        self.rate_hz = 1000.0
        self._configure(check=False)
        self.reset()

    def _configure(self, check: bool = True) -> None:
        p, lim = self.params, self.torque_limit
        self.amplitude = p.amplitude if p.amplitude is not None else AMPLITUDE_OF_LIMIT[p.signal] * lim
        self.kp = p.kp if p.kp is not None else KP_OF_LIMIT * lim
        self.kd = p.kd if p.kd is not None else KD_OF_LIMIT * lim
        nyquist = 0.5 * self.rate_hz
        if check and p.f_max_hz >= nyquist:
            raise ConfigError(f"controller.params.f_max_hz = {p.f_max_hz:g} Hz is not below the Nyquist "
                              f"frequency of the {self.rate_hz:g} Hz loop ({nyquist:g} Hz); use "
                              f"f_max_hz < {nyquist:g} (or a faster --rate)")
        if check and math.isfinite(lim) and self.amplitude > 0.5 * lim:
            raise ConfigError(f"controller.params.amplitude = {self.amplitude:g} N m is more than half the "
                              f"torque limit {lim:g} N m: the hold would saturate; use <= {0.5 * lim:g}")
        self.excitation = Excitation(p, self.amplitude, self.rate_hz)

    def configure_loop(self, rate_hz: float, torque_limit_nm: float) -> None:
        if math.isfinite(torque_limit_nm) and torque_limit_nm > 0.0:
            self.torque_limit = float(torque_limit_nm)
        self.rate_hz = float(rate_hz)
        self._configure()

    def reset(self) -> None:
        self.theta0 = math.nan
        self.e = 0.0

    def step(self, x: State, t: float, dt: float, fb: Feedback = NO_FEEDBACK) -> float:
        if self.theta0 != self.theta0:          # NaN: the first sample sets the hold angle
            self.theta0 = x.theta
        self.e = e = self.excitation(t)
        return -self.kp * (x.theta - self.theta0) - self.kd * x.theta_dot + e



def create(params) -> Excite:
    return Excite(from_mapping(ExciteParams, params, where="controller.params"))
