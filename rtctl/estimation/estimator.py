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

from ..core import jit
from ..core.interfaces import StepKernel
from ..core.registry import ESTIMATORS
from ..core.signals import Signal
from ..core.errors import ConfigError
from ..core.plant import Measurement, PlantInfo, StrainCalibration
from ..core.state import STATE_SIGNALS, State

_isfinite = math.isfinite
# A h above this is a long step for FilteredDerivative (a stall, not a tick):
# 0.15 ms-worth at A = 150 rad/s would be 0.0225; a 1 kHz tick is A h = 0.15.
LONG_STEP = 1.0


# The filters' steps as kernels on a buffer S at offset o (rtctl.core.jit): the classes below
# and the estimator's kernel (filters_update) call them, so each filter's arithmetic is written once.
D_SIZE = 3            # a filtered derivative's S: x_prev, y, primed
LP_SIZE = 9           # a low-pass's S: x1, x2, y1, y2, primed, h of its coefficients, b0, a1, a2


@jit.kernel
def derivative_step(S, o, A, x, h):
    """A s/(s+A) at the measured step h (Tustin; a long step: the exact ramp response)."""
    if S[o + 2] == 0.0:              # first sample: no difference yet, output 0
        S[o] = x
        S[o + 2] = 1.0
        return S[o + 1]
    if h > 0.0:
        ah = A * h
        if ah <= LONG_STEP:
            inv = 1.0 / (2.0 + ah)
            S[o + 1] = (2.0 - ah) * inv * S[o + 1] + 2.0 * A * inv * (x - S[o])
        else:
            # a long step (a host stall, lost samples): Tustin's pole (2 - Ah)/(2 + Ah)
            # goes negative past Ah = 2 and the estimate rings with alternating sign;
            # the exact response to x ramping over the step has the pole e^(-Ah)
            e = math.exp(-ah)
            S[o + 1] = e * S[o + 1] + (1.0 - e) * (x - S[o]) / h
        S[o] = x
    return S[o + 1]                  # h <= 0 (a repeated sample): hold


@jit.kernel
def lowpass_step(S, o, wc, zeta, x, h):
    """wc²/(s² + 2 zeta wc s + wc²), Tustin at the measured step h (coefficients
    recomputed only when h changes); starts in steady state at the first sample."""
    if S[o + 4] == 0.0:
        S[o] = S[o + 1] = S[o + 2] = S[o + 3] = x
        S[o + 4] = 1.0
        return x
    if not h > 0.0:
        return S[o + 2]              # a repeated sample: hold
    if h != S[o + 5]:
        # s ← K (1 − z⁻¹)/(1 + z⁻¹), K = 2/h; numerator b0 (1 + 2 z⁻¹ + z⁻²)
        K = 2.0 / h
        w2 = wc * wc
        c = 2.0 * zeta * wc * K
        inv = 1.0 / (K * K + c + w2)
        S[o + 6] = w2 * inv
        S[o + 7] = 2.0 * (w2 - K * K) * inv
        S[o + 8] = (K * K - c + w2) * inv
        S[o + 5] = h
    y = S[o + 6] * (x + 2.0 * S[o] + S[o + 1]) - S[o + 7] * S[o + 2] - S[o + 8] * S[o + 3]
    S[o + 1] = S[o]
    S[o] = x
    S[o + 3] = S[o + 2]
    S[o + 2] = y
    return y


def _reset_filter(S, o: int, n: int, keep: int = 0) -> None:
    """Zero a filter's state (but its last `keep` entries: a low-pass keeps its coefficients)."""
    for i in range(o, o + n - keep):
        S[i] = 0.0


class FilteredDerivative:
    """A s/(s+A), Tustin-discretised at each call's measured step `h` (derivative_step)."""

    __slots__ = ("A", "S")

    def __init__(self, cutoff_rad_s: float):
        if not cutoff_rad_s > 0.0:
            raise ValueError("cutoff must be positive")
        self.A = float(cutoff_rad_s)
        self.S = jit.buffer([0.0] * D_SIZE)

    def reset(self) -> None:
        _reset_filter(self.S, 0, D_SIZE)

    def update(self, x: float, h: float) -> float:
        return float(derivative_step(self.S, 0, self.A, float(x), float(h)))


class LowPass2:
    """ωc²/(s² + 2ζωc s + ωc²), ζ = 1/√2 (Butterworth), Tustin at each call's step `h` (lowpass_step)."""

    __slots__ = ("wc", "zeta", "S")

    def __init__(self, cutoff_hz: float, zeta: float = math.sqrt(0.5)):
        if not cutoff_hz > 0.0:
            raise ValueError("cutoff must be positive")
        self.wc = 2.0 * math.pi * float(cutoff_hz)
        self.zeta = float(zeta)
        self.S = jit.buffer([0.0] * 5 + [-1.0] + [0.0] * 3)

    def reset(self) -> None:
        _reset_filter(self.S, 0, LP_SIZE, keep=4)

    def update(self, x: float, h: float) -> float:
        return float(lowpass_step(self.S, 0, self.wc, self.zeta, float(x), float(h)))


# filters_update's S: the three derivatives (θ, z(L), z''(0)), then the strain low-pass
O_THETA, O_TIP, O_ZPP0, O_LP = 0, D_SIZE, 2 * D_SIZE, 3 * D_SIZE
# its G: the cutoffs [rad/s], switches (1.0 = on), the low-pass's ωc, ζ, the calibration
(G_A_THETA, G_A_DEFL, G_TACH, G_TIP, G_HAS_DEFL, G_LP, G_LP_ALL, G_WC, G_ZETA,
 G_OFFSET, G_CPV, G_TPC) = range(12)
_NAN = math.nan


@jit.kernel("UniTuple(float64, 9)(float64[::1], float64[::1], float64, float64, float64, float64, "
            "float64, float64, float64)")
def filters_update(S, G, theta, strain_v, theta_dot, z_tip, t, dt, u):
    """The filters' tick (`Estimator.update` calls it; the fused chain of rtctl.loop.fused
    in the same place): θ̇ from the tachometer or the filtered differentiator, the
    deflection from the tip sensor or the gauge (low-passed), their rates. Returns
    (1, θ, θ̇, z(L), ż(L), z''(0), ż''(0), NaN, 0): the flag and outputs of an
    estimator's kernel (the filters finish every tick; no nis, no input u)."""
    if G[G_TACH] != 0.0:
        thd = theta_dot
        S[O_THETA] = theta               # the differentiator's x_prev follows the encoder
    else:
        thd = derivative_step(S, O_THETA, G[G_A_THETA], theta, dt)
    use_tip = G[G_TIP] != 0.0
    # Deflection: direct tip sensor if it has a finite sample, else strain.
    if math.isfinite(strain_v):
        zpp0 = (strain_v - G[G_OFFSET]) * G[G_CPV]
        zpp0_lp = zpp0 if G[G_LP] == 0.0 else lowpass_step(S, O_LP, G[G_WC], G[G_ZETA], zpp0, dt)
        if G[G_LP_ALL] != 0.0:
            zpp0 = zpp0_lp
        zt = z_tip if (use_tip and math.isfinite(z_tip)) else zpp0_lp * G[G_TPC]
    elif use_tip and math.isfinite(z_tip):
        zt = z_tip
        r = G[G_TPC]
        zpp0 = zt / r if r != 0.0 else 0.0
    elif G[G_HAS_DEFL] != 0.0:        # a sensor that should be there returned NaN:
        zt = _NAN                     # let the safety supervisor see it
        zpp0 = _NAN
    else:
        zt = 0.0
        zpp0 = 0.0
    ztd = derivative_step(S, O_TIP, G[G_A_DEFL], zt, dt)
    zpd = derivative_step(S, O_ZPP0, G[G_A_DEFL], zpp0, dt)
    return 1.0, theta, thd, zt, ztd, zpp0, zpd, _NAN, 0.0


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
        fc = cfg.strain_lowpass_hz
        # the filters' cutoffs as the classes check them; their state in one buffer (filters_update)
        d_theta = FilteredDerivative(cfg.velocity_cutoff_rad_s)
        d_defl = FilteredDerivative(cfg.deflection_cutoff_rad_s)
        lp = LowPass2(fc) if fc > 0.0 and "strain_v" in sensors else None
        self.lp_all = cfg.strain_lowpass_scope == "all"
        self.S = jit.buffer(list(d_theta.S) * 3 + list(LowPass2(1.0).S))
        c = self.cal
        self.G = jit.buffer([d_theta.A, d_defl.A, self.use_tach, self.use_tip, self.has_deflection,
                             lp is not None, self.lp_all, lp.wc if lp else 0.0, lp.zeta if lp else 0.0,
                             c.offset_v, c.curvature_per_volt, c.tip_per_curvature])
        self.state = State()          # theta_d: written by the reference (rtctl.control.reference)
        self.sources = {
            "theta_dot": "tachometer" if self.use_tach else
            f"filtered differentiator A={cfg.velocity_cutoff_rad_s:g} rad/s (Tustin)",
            "deflection": ("tip sensor, else strain gauge" if self.use_tip and "z_tip" in sensors
                           else "strain gauge" if "strain_v" in sensors else "none (z = 0)"),
        }
        if lp is not None:
            self.sources["strain_lowpass"] = (
                f"Butterworth 2nd order {fc:g} Hz (Tustin) on " + ("z(L) and z''(0)" if self.lp_all else "z(L)"))

    def reset(self) -> None:
        S = self.S
        for o in (O_THETA, O_TIP, O_ZPP0):
            _reset_filter(S, o, D_SIZE)
        _reset_filter(S, O_LP, LP_SIZE, keep=4)
        st = self.state
        st.t = st.theta = st.theta_dot = st.z_tip = st.z_tip_dot = st.zpp0 = st.zpp0_dot = 0.0

    def input(self, applied) -> None:
        """The filters need no input (wants_input is False: the loop never calls it)."""

    u = 0.0                  # the input filters_update takes (none)
    input_field = None       # (wants_input is False: no Applied field is kept)
    # where filters_update's outputs go (after its flag; "_": none: no nis, no extra)
    OUTPUTS = ("x.theta", "x.theta_dot", "x.z_tip", "x.z_tip_dot", "x.zpp0", "x.zpp0_dot", "_", "_")

    def kernel(self) -> StepKernel | None:
        """`filters_update` on S and G (compiled kernels only: the Python path has lists)."""
        return StepKernel(filters_update, self.S, self.G, self._rehome) if jit.ENABLED else None

    def _rehome(self, S, G) -> None:
        S[:] = self.S
        G[:] = self.G
        self.S, self.G = S, G

    def update(self, m: Measurement, t: float, dt: float) -> State:
        st = self.state
        st.t = t
        (_, st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot, _, _) = filters_update(
            self.S, self.G, m.theta, m.strain_v, m.theta_dot, m.z_tip, t, dt, 0.0)
        return st


def filters(cfg, info: PlantInfo, rate_hz: float) -> Estimator:
    """The estimator `filters` of rtctl.core.registry: this module's filters (no loop rate needed)."""
    return Estimator(cfg, info)


def build_estimator(cfg, info: PlantInfo, rate_hz: float):
    """The estimator `[estimator] state` selects (rtctl.core.registry.ESTIMATORS): these
    filters, or the model-based Kalman filter (rtctl.estimation.kalman), which needs the loop rate
    for its offline gains. θ_d is not the estimator's: the reference block writes it."""
    return ESTIMATORS.load(cfg.state)(cfg, info, rate_hz)
