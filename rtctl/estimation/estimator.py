"""State estimation: raw `Measurement` → the `State` the controllers see.

Hub rate θ̇ — the Quanser filtered differentiator H(s) = A s / (s + A)
discretised with Tustin (s ← (2/h)(1 − z⁻¹)/(1 + z⁻¹)) at the *measured* step h:

    y_k = c1 y_{k−1} + c2 (x_k − x_{k−1}),   c1 = (2 − A h)/(2 + A h),  c2 = 2A/(2 + A h)

A measured step with A h > 1 (a host stall or lost samples, not a tick) uses
the exact response to x ramping over the step instead,
y_k = e^(−Ah) y_{k−1} + (1 − e^(−Ah)) (x_k − x_{k−1})/h: Tustin's pole
(2 − Ah)/(2 + Ah) is negative past Ah = 2 and would report a hub that stood
still during a 30 ms stall as moving backwards at 0.38× its old speed.
A ramp x = a t gives y = a exactly in steady state; a sine of frequency ω
is passed with gain A/√(A² + ω²)·(warping) and phase lead 90° − atan(ω/A).
Default A = 150 rad/s at 1 kHz (Quanser uses 50 rad/s at 500 Hz): at the
link's first mode (≈ 4 Hz cantilever, ≈ 25 rad/s) the lag against a true
derivative is atan(25/150) = 9.5° and the gain 0.986, while one 4096-count
encoder step (1.53 mrad) moves the estimate by only c2·Δθ ≈ 0.21 rad/s.
Against the quantum the cutoff trades lag for kicks: a count becomes a
torque kick kd·c2·Δθ ≈ 2A·kd·Δθ, and A must stay above the damping bandwidth
kd/J (docs/loop.md "Estimator" has the rotflex sweep that kept A = 150).
The QUBE tachometer replaces the differentiator when the plant has one.

Deflection — z(L) from a direct tip sensor (`Measurement.z_tip`) when finite,
else from the strain gauge through the calibration (`PlantInfo.strain`, each
field overridable in [estimator]):

    z''(0) = (strain_v − offset_v) · curvature_per_volt
    z(L)   = z''(0) · tip_per_curvature             (mode-shape ratio)

and z''(0) from the strain gauge when present, else z(L)/tip_per_curvature.
ż(L) and ż''(0) come from the same filtered differentiator (own cutoff).

Strain low-pass (`strain_lowpass_hz`, 0 = off) — the ratio z(L)/z''(0) is
L²/3 only for the static tip-load shape: mode 1 of the link has ≈ 0.85× that
(the estimate reads 17 % high) and mode 2 ≈ −L²/22 (the estimate has the wrong
sign and ~7× the size), so curvature from mode 2 and above turns into a false
z(L). A 2nd-order Butterworth ωc²/(s² + √2 ωc s + ωc²), Tustin at the
measured h (coefficients recomputed only when h changes), placed between the
modes removes it; `strain_lowpass_scope = "tip"` filters only the z(L)
estimate (safety, telemetry, the T z(L)² term of (21)), `"all"` also the z''(0)
the strain feedback uses (which adds lag at mode 1). It starts at rest on its
first sample, so an initial deflection gives no start-up transient.
"""

from __future__ import annotations

import math

from ..core.registry import ESTIMATORS
from ..core.signals import Signal
from ..core.errors import ConfigError
from ..core.plant import Measurement, PlantInfo, StrainCalibration
from ..core.state import STATE_SIGNALS, State

_isfinite = math.isfinite
# A h above this is a long step for FilteredDerivative (a stall, not a tick):
# 0.15 ms-worth at A = 150 rad/s would be 0.0225; a 1 kHz tick is A h = 0.15.
LONG_STEP = 1.0


class FilteredDerivative:
    """A s/(s+A), Tustin-discretised at each call's measured step `h`."""

    __slots__ = ("A", "x_prev", "y", "primed")

    def __init__(self, cutoff_rad_s: float):
        if not cutoff_rad_s > 0.0:
            raise ValueError("cutoff must be positive")
        self.A = float(cutoff_rad_s)
        self.reset()

    def reset(self) -> None:
        self.x_prev = 0.0
        self.y = 0.0
        self.primed = False

    def update(self, x: float, h: float) -> float:
        if not self.primed:          # first sample: no difference yet, output 0
            self.x_prev = x
            self.primed = True
            return self.y
        if h > 0.0:
            ah = self.A * h
            if ah <= LONG_STEP:
                inv = 1.0 / (2.0 + ah)
                self.y = (2.0 - ah) * inv * self.y + 2.0 * self.A * inv * (x - self.x_prev)
            else:
                # a long step (a host stall, lost samples): Tustin's pole (2 - Ah)/(2 + Ah)
                # goes negative past Ah = 2 and the estimate rings with alternating sign;
                # the exact response to x ramping over the step has the pole e^(-Ah)
                e = math.exp(-ah)
                self.y = e * self.y + (1.0 - e) * (x - self.x_prev) / h
            self.x_prev = x
        return self.y                # h <= 0 (a repeated sample): hold


class LowPass2:
    """ωc²/(s² + 2ζωc s + ωc²), ζ = 1/√2 (Butterworth), Tustin at each call's step `h`."""

    __slots__ = ("wc", "zeta", "h", "b0", "a1", "a2", "x1", "x2", "y1", "y2", "primed")

    def __init__(self, cutoff_hz: float, zeta: float = math.sqrt(0.5)):
        if not cutoff_hz > 0.0:
            raise ValueError("cutoff must be positive")
        self.wc = 2.0 * math.pi * float(cutoff_hz)
        self.zeta = float(zeta)
        self.h = -1.0
        self.reset()

    def reset(self) -> None:
        self.x1 = self.x2 = self.y1 = self.y2 = 0.0
        self.primed = False

    def _design(self, h: float) -> None:
        # s ← K (1 − z⁻¹)/(1 + z⁻¹), K = 2/h; numerator b0 (1 + 2 z⁻¹ + z⁻²)
        K = 2.0 / h
        w2 = self.wc * self.wc
        c = 2.0 * self.zeta * self.wc * K
        inv = 1.0 / (K * K + c + w2)
        self.b0 = w2 * inv
        self.a1 = 2.0 * (w2 - K * K) * inv
        self.a2 = (K * K - c + w2) * inv
        self.h = h

    def update(self, x: float, h: float) -> float:
        if not self.primed:          # start in steady state at the first sample
            self.x1 = self.x2 = self.y1 = self.y2 = x
            self.primed = True
            return x
        if not h > 0.0:
            return self.y1           # a repeated sample: hold
        if h != self.h:
            self._design(h)
        y = self.b0 * (x + 2.0 * self.x1 + self.x2) - self.a1 * self.y1 - self.a2 * self.y2
        self.x2 = self.x1
        self.x1 = x
        self.y2 = self.y1
        self.y1 = y
        return y


class Estimator:
    """Fills one reused `State` per tick."""

    # recorded from the State update() returns, and from the estimator itself
    state_signals = STATE_SIGNALS
    signals: tuple[Signal, ...] = ()
    wants_input = False       # the loop calls input(applied) after each write when True
    model_based = False       # the state is the sensors', filtered and calibrated (no rig model)
    required_sensors = ("theta",)   # PlantInfo.sensors it cannot run without (checked by the builder)

    def __init__(self, cfg, info: PlantInfo):
        """`cfg` is an `rtctl.run.config.EstimatorSection`."""
        sensors = set(info.sensors)
        if cfg.velocity == "tachometer" and "theta_dot" not in sensors:
            raise ConfigError(f"estimator.velocity = 'tachometer' but plant {info.name!r} has no "
                              "tachometer; use 'differentiator' or 'auto'")
        self.use_tach = cfg.velocity == "tachometer" or (cfg.velocity == "auto" and "theta_dot" in sensors)
        if cfg.deflection == "tip_sensor" and "z_tip" not in sensors:
            raise ConfigError(f"estimator.deflection = 'tip_sensor' but plant {info.name!r} has no "
                              "tip sensor; use 'strain' or 'auto'")
        if cfg.deflection == "strain" and "strain_v" not in sensors:
            raise ConfigError(f"estimator.deflection = 'strain' but plant {info.name!r} has no "
                              "strain gauge; use 'tip_sensor' or 'auto'")
        self.use_tip = cfg.deflection != "strain"
        cal = info.strain
        self.cal = StrainCalibration(
            curvature_per_volt=cal.curvature_per_volt if cfg.curvature_per_volt is None else cfg.curvature_per_volt,
            offset_v=cal.offset_v if cfg.offset_v is None else cfg.offset_v,
            tip_per_curvature=cal.tip_per_curvature if cfg.tip_per_curvature is None else cfg.tip_per_curvature)
        self.has_deflection = bool(sensors & {"z_tip", "strain_v"})
        self.d_theta = FilteredDerivative(cfg.velocity_cutoff_rad_s)
        self.d_tip = FilteredDerivative(cfg.deflection_cutoff_rad_s)
        self.d_zpp0 = FilteredDerivative(cfg.deflection_cutoff_rad_s)
        fc = cfg.strain_lowpass_hz
        self.lp_strain = LowPass2(fc) if fc > 0.0 and "strain_v" in sensors else None
        self.lp_all = cfg.strain_lowpass_scope == "all"
        self.state = State()          # theta_d: written by the reference (rtctl.control.reference)
        self.sources = {
            "theta_dot": "tachometer" if self.use_tach else
            f"filtered differentiator A={cfg.velocity_cutoff_rad_s:g} rad/s (Tustin)",
            "deflection": ("tip sensor, else strain gauge" if self.use_tip and "z_tip" in sensors
                           else "strain gauge" if "strain_v" in sensors else "none (z = 0)"),
        }
        if self.lp_strain is not None:
            self.sources["strain_lowpass"] = (
                f"Butterworth 2nd order {fc:g} Hz (Tustin) on " + ("z(L) and z''(0)" if self.lp_all else "z(L)"))

    def reset(self) -> None:
        self.d_theta.reset()
        self.d_tip.reset()
        self.d_zpp0.reset()
        if self.lp_strain is not None:
            self.lp_strain.reset()
        st = self.state
        st.t = st.theta = st.theta_dot = st.z_tip = st.z_tip_dot = st.zpp0 = st.zpp0_dot = 0.0

    def input(self, applied) -> None:
        """The filters need no input (wants_input is False: the loop never calls it)."""

    def update(self, m: Measurement, t: float, dt: float) -> State:
        st = self.state
        st.t = t
        theta = m.theta
        st.theta = theta
        if self.use_tach:
            st.theta_dot = m.theta_dot
            self.d_theta.x_prev = theta
        else:
            st.theta_dot = self.d_theta.update(theta, dt)
        # Deflection: direct tip sensor if it has a finite sample, else strain.
        cal = self.cal
        sv = m.strain_v
        zt = m.z_tip
        if _isfinite(sv):
            zpp0 = (sv - cal.offset_v) * cal.curvature_per_volt
            lp = self.lp_strain
            zpp0_lp = zpp0 if lp is None else lp.update(zpp0, dt)
            if self.lp_all:
                zpp0 = zpp0_lp
            z_tip = zt if (self.use_tip and _isfinite(zt)) else zpp0_lp * cal.tip_per_curvature
        elif self.use_tip and _isfinite(zt):
            z_tip = zt
            r = cal.tip_per_curvature
            zpp0 = zt / r if r != 0.0 else 0.0
        elif self.has_deflection:     # a sensor that should be there returned NaN:
            z_tip = zpp0 = math.nan   # let the safety supervisor see it
        else:
            z_tip = zpp0 = 0.0
        st.z_tip = z_tip
        st.zpp0 = zpp0
        st.z_tip_dot = self.d_tip.update(z_tip, dt)
        st.zpp0_dot = self.d_zpp0.update(zpp0, dt)
        return st


def filters(cfg, info: PlantInfo, rate_hz: float) -> Estimator:
    """The estimator `filters` of rtctl.core.registry: this module's filters (no loop rate needed)."""
    return Estimator(cfg, info)


def build_estimator(cfg, info: PlantInfo, rate_hz: float):
    """The estimator `[estimator] state` selects (rtctl.core.registry.ESTIMATORS): these
    filters, or the model-based Kalman filter (rtctl.estimation.kalman), which needs the loop rate
    for its offline gains. θ_d is not the estimator's: the reference block writes it."""
    return ESTIMATORS.load(cfg.state)(cfg, info, rate_hz)
