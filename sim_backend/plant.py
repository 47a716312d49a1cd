"""`SimPlant`: the finite-difference link model behind the `rtctl.core.plant.Plant`
interface, with optional rig realism (motor, encoder, strain gauge, delay).

Pacing (see rtctl/core/plant.py):
  * "lockstep" — simulated time. The first read() returns the state at t = 0;
    every later read() advances exactly one period with the last written input
    held (zero-order hold) and samples.
  * "realtime" — real time. The clock starts at the first read() (t = 0);
    each read() advances the model, in whole periods with the held input, to
    the latest period boundary not after the current `time.perf_counter_ns()`
    (monotonic and high-resolution on Linux and Windows). Reading faster than
    the rate returns the same sample again (same `seq`); a late read skips
    ahead and `seq` jumps by the number of periods that went by.

Actuator:
  * "torque" — the paper's ideal torque source: write(tau) holds tau (clipped
    at `torque_limit_nm` when set).
  * a motor name from `rtctl.rig.motor.MOTORS` — voltage-driven DC motor + gearbox.
    write(tau) does what a real driver does: V = R τ/(η_g K_g η_m k_t) +
    K_g k_m ω with ω the hub speed at the last sample (back-EMF compensation),
    clipped at ±volt_limit (and at the current limit at that speed, if one is
    set); the model then integrates the torque the motor really delivers over
    the period, τ(t) = g V − b θ̇(t), exactly (b θ̇ is back-EMF damping, linear,
    so it is part of the ZOH matrix).  A disabled amplifier (safe_stop) is an
    open armature: no torque and no back-EMF braking; the link coasts.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import random
import time
from dataclasses import dataclass, field

import numpy as np

from rtctl.core.errors import ConfigError, PlantError
from rtctl.core import jit
from rtctl.core.interfaces import PlantKernel
from rtctl.core.jit import buffer, kernel
from rtctl.rig import (DEFAULT_RIG, MOTOR_MODELS, MOTORS, TORQUE_SOURCE, Friction, Gauge, Gear, MotorDrive,
                       MotorParams, Rig, load_rig, rig_names)
from rtctl.core.plant import Applied, Measurement, Plant, PlantInfo, StrainCalibration
from rtctl.core.schema import from_mapping, meta

from .backlash import BacklashIntegrator
from .effects import PlantEffects, effects_on
from .integrators import PAPER_DT, ExplicitIntegrator, ZOHPropagator, zoh_period
from .model import LinkModel
from .params import LinkParams

ACTUATORS = MOTOR_MODELS            # "torque" (an ideal source) or a motor of rtctl.rig.motor.MOTORS
PACINGS = ("lockstep", "realtime")
RATES_HZ = (1.0, 20_000.0)
_isfinite = math.isfinite
NOISE_BLOCK = 512        # gauge noise drawn this many samples at a time into P (the same sequence; even;
                         # a used-up block is a trip to Python: one in 512 ticks)
_TWOPI = 2.0 * math.pi   # random.TWOPI


def rig_defaults(rig: Rig) -> dict:
    """The [plant] keys of the simulator that a rig supplies (what None means in SimConfig)."""
    s, g = rig.sensors, rig.sensors.gauge
    return dict(actuator=rig.actuator, encoder_counts_per_rev=s.encoder_counts_per_rev,
                strain_gain_v_per_curvature=g.v_per_curvature, strain_offset_v=g.offset_v,
                strain_noise_v=g.noise_v, tip_sensor=s.tip_sensor, tachometer=s.tachometer,
                sensor_delay=s.delay_samples >= 1,
                hub_friction_nm_s=rig.friction.hub_viscous_nm_s,
                tip_mass_kg=rig.link.tip_mass, coulomb_friction_nm=rig.friction.coulomb_nm,
                gauge_position_m=g.position_m, gauge_lowpass_hz=g.lowpass_hz, adc_range_v=g.adc_range_v,
                backlash_rad=rig.gear.backlash_rad)


# Rig-realism defaults of the shipped rigs (rtctl/rig/rigs/*.toml), by name.
PRESET_DEFAULTS = {name: rig_defaults(load_rig(name)) for name in ("paper", "rotflex")}


def _pos(doc: str) -> dict:
    return meta(0.0, lo_open=True, doc=doc)


@dataclass(frozen=True)
class SimConfig:
    """`[plant]` keys of the simulator (name = "sim"): which rig it simulates
    (a run config's top-level `rig`) and per-key overrides of that rig's truth.
    None = the rig's value."""

    rig: str | None = field(default=None, metadata=meta(
        doc="the rig simulated: a rig name (rtctl/rig/rigs) or a rig file; default paper"))
    preset: str | None = field(default=None, metadata=meta(doc="old name of `rig`"))
    segments: int | None = field(default=None, metadata=meta(4, 2000))
    EI: float | None = field(default=None, metadata=_pos("bending stiffness [N m^2]"))
    rho: float | None = field(default=None, metadata=_pos("linear density [kg/m]"))
    L: float | None = field(default=None, metadata=_pos("link length [m]"))
    I: float | None = field(default=None, metadata=_pos("hub inertia [kg m^2]"))
    T: float | None = field(default=None, metadata=meta(0.0, doc="tension [N]"))
    c: float | None = field(default=None, metadata=meta(0.0, doc="damping [N s/m^2]"))
    hub_friction_nm_s: float | None = field(default=None, metadata=meta(0.0, 10.0))
    # Effects beyond the paper's model (docs/simulator.md "Rig effects"); None = the rig's.
    tip_mass_kg: float | None = field(default=None, metadata=meta(0.0, 100.0, doc="payload at y = L [kg]"))
    coulomb_friction_nm: float | None = field(default=None, metadata=meta(0.0, 10.0,
                                              doc="hub Coulomb friction [N m] (the rig's stiction band)"))
    gauge_position_m: float | None = field(default=None, metadata=meta(0.0, 100.0,
                                           doc="the gauge's distance from the root [m]"))
    gauge_lowpass_hz: float | None = field(default=None, metadata=meta(0.0, 1e6,
                                           doc="the gauge amplifier's low-pass [Hz]; 0 = none"))
    adc_range_v: float | None = field(default=None, metadata=meta(0.0, 1000.0,
                                      doc="the gauge ADC's range +-[V]; 0 = no clipping"))
    backlash_rad: float | None = field(default=None, metadata=meta(0.0, 1.0,
                                       doc="the gear's play, half-width b [rad] (the rig's [gear] for the rest); 0 = none"))
    # The motor's data-sheet constants, overridable (None = the rig's).
    motor_k_t: float | None = field(default=None, metadata=_pos("motor torque constant [N m/A]"))
    motor_R_m: float | None = field(default=None, metadata=_pos("armature resistance [ohm]"))
    initial_tip_m: float = field(default=0.0, metadata=meta(-0.2, 0.2))
    initial_theta: float = field(default=0.0, metadata=meta(-10.0, 10.0))
    actuator: str | None = field(default=None, metadata=meta(choices=ACTUATORS + (None,)))
    torque_limit_nm: float | None = field(default=None, metadata=meta(0.0, lo_open=True))
    encoder_counts_per_rev: int | None = field(default=None, metadata=meta(0, 10_000_000))
    strain_gain_v_per_curvature: float | None = field(default=None, metadata=meta(0.0, lo_open=True))
    strain_offset_v: float | None = field(default=None, metadata=meta(-100.0, 100.0))
    strain_noise_v: float | None = field(default=None, metadata=meta(0.0, 100.0))
    seed: int = field(default=0, metadata=meta(0))
    tip_sensor: bool | None = None
    tachometer: bool | None = None
    sensor_delay: bool | None = None      # None = the rig's sensors.delay_samples
    integrator: str = field(default="zoh", metadata=meta(choices=("zoh", "explicit")))
    explicit_dt: float = field(default=PAPER_DT, metadata=meta(0.0, 1e-2, lo_open=True))

    def validate(self) -> None:
        if self.preset is not None and self.preset not in rig_names():
            raise ConfigError(f"plant.preset = {self.preset!r} is not a rig; use one of "
                              f"{', '.join(rig_names())} (or plant.rig = a rig file)")
        if self.rig is not None and self.preset is not None and self.rig != self.preset:
            raise ConfigError(f"plant.rig = {self.rig!r} and plant.preset = {self.preset!r} disagree; "
                              "give only plant.rig")
        self.rig_model()                  # a bad rig file is this config's one-line error

    def rig_spec(self) -> str:
        """The rig's name or path (plant.rig, the older plant.preset, else the paper's)."""
        return self.rig or self.preset or DEFAULT_RIG

    def rig_model(self) -> Rig:
        try:
            return load_rig(self.rig_spec())
        except ConfigError as e:
            raise ConfigError(f"plant.rig: {e}") from None

    def resolved(self, key: str):
        v = getattr(self, key)
        return rig_defaults(self.rig_model())[key] if v is None else v

    def motor_params(self) -> MotorParams | None:
        """The motor (None for an ideal torque source), with the overridden constants."""
        act = self.resolved("actuator")
        if act == TORQUE_SOURCE:
            if self.motor_k_t is not None or self.motor_R_m is not None:
                raise ConfigError("plant.motor_k_t / plant.motor_R_m need a motor actuator "
                                  f"({', '.join(MOTORS)}), not actuator = 'torque'")
            return None
        rig = self.rig_model()
        base = rig.motor_params if act == rig.actuator else MOTORS[act]
        over = {k: v for k, v in (("k_t", self.motor_k_t), ("R_m", self.motor_R_m)) if v is not None}
        return dataclasses.replace(base, **over) if over else base

    def link_params(self) -> LinkParams:
        try:
            return self.rig_model().link.with_overrides(
                EI=self.EI, rho=self.rho, L=self.L, I=self.I, T=self.T, c=self.c,
                segments=self.segments, tip_mass=self.tip_mass_kg)
        except ConfigError as e:
            raise ConfigError(f"plant: {e}") from None

    def friction(self) -> Friction:
        """The rig's hub friction with plant.coulomb_friction_nm applied."""
        f = self.rig_model().friction
        c = self.coulomb_friction_nm
        if c is None or c == f.coulomb_nm:
            return f
        f = dataclasses.replace(f, coulomb_nm=c, stiction_nm=max(f.stiction_nm, c) if f.stiction_nm else 0.0)
        return f

    def gear(self) -> Gear:
        """The rig's gear with plant.backlash_rad applied."""
        g = self.rig_model().gear
        b = self.backlash_rad
        return g if b is None or b == g.backlash_rad else dataclasses.replace(g, backlash_rad=b)

    def gauge(self) -> Gauge:
        """The rig's strain gauge with the plant's gauge overrides applied."""
        g = self.rig_model().sensors.gauge
        over = {k: v for k, v in (("position_m", self.gauge_position_m), ("lowpass_hz", self.gauge_lowpass_hz),
                                  ("adc_range_v", self.adc_range_v)) if v is not None}
        g = dataclasses.replace(g, **over) if over else g
        L = self.link_params().L
        if g.position_m >= L:
            raise ConfigError(f"plant: the gauge's position {g.position_m!r} m must be below the link's "
                              f"length L = {L!r} m")
        return g


def driven_model(params: LinkParams, motor: MotorParams | None, hub_friction: float) -> LinkModel:
    """The link as its actuator drives it (rtctl.rig.motor.MotorDrive): input
    torque [N m] for an ideal source, else motor volts with τ = g V − b θ̇, plus
    viscous hub friction."""
    drive = MotorDrive(motor)
    return shared_model(params, drive.input_gain, drive.hub_damping(hub_friction))


@functools.lru_cache(maxsize=16)
def shared_model(params: LinkParams, input_gain: float, hub_damping: float) -> LinkModel:
    """One LinkModel per parameter set and process, with its cached period maps:
    a study opens a plant per run on the same link (assembly and two expm ≈ 1.3 ms
    a run). Plants only read a model; each integrator has its own state."""
    return LinkModel(params, input_gain=input_gain, hub_damping=hub_damping)


# The plant's parameters and hot state (SimPlant._P), for the kernels below: the sensor models',
# the input held and the periods advanced, write()'s drive, the last sample, the gauge's noise block
(P_ZPP_SCALE, P_Q, P_GAIN, P_OFFSET, P_NOISE, P_MOTOR, P_EMF, P_RM, P_ENABLED, P_TACH, P_TIP, P_DELAY,
 P_FRESH, P_PREV) = range(14)
P_U = P_PREV + 5              # (P_PREV..: the delayed sample: theta, strain_v, theta_dot, current_a, z_tip)
(P_U, P_OMEGA, P_K, P_DT, P_TLIM, P_TPA, P_VL, P_IL, P_NI, P_M) = range(P_U, P_U + 10)
# sim_sample's outputs after its flag: the Measurement's fields ("_": the true hub speed, not one)
SAMPLE_OUTPUTS = ("true_theta", "_", "true_z_tip", "true_zpp0", "theta", "strain_v", "theta_dot", "current_a", "z_tip",
                  "t", "seq")
SAMPLE_FIELDS = ("true_theta", "true_z_tip", "true_zpp0", "theta", "strain_v", "theta_dot", "current_a", "z_tip")
P_NZ = P_M + len(SAMPLE_FIELDS)   # the last sample (what sync() gives the Measurement), then the noise block
P_SIZE = P_NZ + NOISE_BLOCK
_NAN = math.nan


def python_random_state(seed: int) -> np.random.RandomState:
    """A numpy MT19937 in the state `random.Random(seed)` starts in: its
    `random_sample` gives Python's `random()` doubles, bit for bit (both the
    53-bit (a >> 5, b >> 6) of two 32-bit draws)."""
    version, internal, gauss_next = random.Random(seed).getstate()
    rs = np.random.RandomState()
    rs.set_state(("MT19937", np.array(internal[:-1], dtype=np.uint32), internal[-1]))
    return rs


@kernel("void(float64[::1], float64, float64[::1])")
def gauss_pairs(u, sigma, out):
    """`random.Random.gauss(0.0, sigma)` over the uniforms u its `random()` would
    draw: Box-Muller on each pair, its cosine then its sine (the cached second
    value), the same libm operations as random.py (len(u) even)."""
    for k in range(0, u.shape[0], 2):
        x2pi = u[k] * _TWOPI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - u[k + 1]))
        out[k] = 0.0 + math.cos(x2pi) * g2rad * sigma
        out[k + 1] = 0.0 + math.sin(x2pi) * g2rad * sigma


@kernel
def gauge_volts(P, curvature, noise):
    """The gauge's volts for the root curvature it sees: gain z'' + offset (+ its noise)."""
    sv = P[P_GAIN] * curvature + P[P_OFFSET]
    if P[P_NOISE] != 0.0:
        sv += noise
    return sv


@kernel
def sensor_outputs(P, th, thd, zl, sv, u, w):
    """The sample the plant reports: the encoder's floor quantiser, the gauge's volts sv,
    the tachometer, the motor's current at rotor speed w (volts u held), the tip sensor
    (NaN where the plant has none), one sample late with the sensor delay."""
    q = P[P_Q]
    th_s = math.floor(th / q) * q if q != 0.0 else th
    cur = _NAN
    if P[P_MOTOR] != 0.0:
        cur = (u - P[P_EMF] * w) / P[P_RM] if P[P_ENABLED] != 0.0 else 0.0
    thd_s = thd if P[P_TACH] != 0.0 else _NAN
    zl_s = zl if P[P_TIP] != 0.0 else _NAN
    if P[P_DELAY] != 0.0:                   # report the previous sample, keep this one
        o = P_PREV
        if P[P_FRESH] != 0.0:               # first sample after open: nothing older
            P[P_FRESH] = 0.0
            P[o] = th_s
            P[o + 1] = sv
            P[o + 2] = thd_s
            P[o + 3] = cur
            P[o + 4] = zl_s
        th_s, P[o] = P[o], th_s
        sv, P[o + 1] = P[o + 1], sv
        thd_s, P[o + 2] = P[o + 2], thd_s
        cur, P[o + 3] = P[o + 3], cur
        zl_s, P[o + 4] = P[o + 4], zl_s
    return th_s, sv, thd_s, cur, zl_s


@kernel
def keep_sample(P, th, zl, zpp, th_s, sv, thd_s, cur, zl_s):
    """The sample in P, in SAMPLE_FIELDS' order (SimPlant.sync gives it to the Measurement)."""
    P[P_M] = th
    P[P_M + 1] = zl
    P[P_M + 2] = zpp
    P[P_M + 3] = th_s
    P[P_M + 4] = sv
    P[P_M + 5] = thd_s
    P[P_M + 6] = cur
    P[P_M + 7] = zl_s


@kernel("UniTuple(float64, 12)(float64[:, ::1], float64[::1], float64[::1])")
def sim_sample(Phi_aug, w, P):
    """A lockstep read after the first, in one call: the gauge's next noise sample, one
    ZOH period with the held input (`zoh_period` on the propagator's buffer w = [x; u |
    scratch]), the sensor models. Returns (flag, the truth θ, θ̇, z(L), z''(0), the sample
    θ, strain_v, θ̇, current, z_tip, its time, the periods advanced); flag 1.0: done (the
    sample also kept in P), 0.0: the noise block is used up (nothing changed: draw one,
    call again), -1.0: the state is not finite (SimulationDiverged, from Python)."""
    ni = P[P_NI]
    nz = 0.0
    if P[P_NOISE] != 0.0:
        if ni >= NOISE_BLOCK:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        nz = P[P_NZ + int(ni)]
        P[P_NI] = ni + 1.0
    n1 = Phi_aug.shape[0] + 1
    u = P[P_U]
    th, thd, zl, zpp = zoh_period(Phi_aug, w[:n1], w[n1:], u, P[P_ZPP_SCALE])
    k = P[P_K] + 1.0
    P[P_K] = k
    P[P_OMEGA] = thd                  # the hub speed write() compensates back-EMF for
    # Φ is dense: a non-finite entry anywhere reaches θ and θ̇ at once.
    if not (math.isfinite(th) and math.isfinite(thd)):
        return -1.0, th, thd, zl, zpp, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, k
    sv = gauge_volts(P, zpp, nz)
    th_s, sv, thd_s, cur, zl_s = sensor_outputs(P, th, thd, zl, sv, u, thd)
    keep_sample(P, th, zl, zpp, th_s, sv, thd_s, cur, zl_s)
    return 1.0, th, thd, zl, zpp, th_s, sv, thd_s, cur, zl_s, k * P[P_DT], k


@kernel("UniTuple(float64, 3)(float64[::1], float64)")
def sim_apply(P, tau):
    """write()'s drive for a finite torque request (nothing on a disabled output): the torque clip, then for a motor
    the volts for tau at the hub speed of the last sample (back-EMF compensation,
    MotorParams.volts_for_torque / torque_for_volts, the same operations) within the
    amplifier's volt and current limits at that speed; the input held over the coming
    period into P. Returns (the torque delivered at this instant, the volts (NaN: a
    torque source), 1.0 if clipped)."""
    if P[P_ENABLED] == 0.0:           # after safe_stop the output stays at zero
        return 0.0, 0.0 if P[P_MOTOR] != 0.0 else _NAN, 0.0
    lim = P[P_TLIM]
    sat = 0.0
    if tau > lim:
        tau, sat = lim, 1.0
    elif tau < -lim:
        tau, sat = -lim, 1.0
    if P[P_MOTOR] == 0.0:
        P[P_U] = tau
        return tau, _NAN, sat
    R, tpa, emf_k, vl, il = P[P_RM], P[P_TPA], P[P_EMF], P[P_VL], P[P_IL]
    emf = emf_k * P[P_OMEGA]
    v = R * tau / tpa + emf
    if il > 0.0:                      # the amplifier's current limit at this speed
        vl_hi = min(vl, emf + il * R)
        vl_lo = max(-vl, emf - il * R)
    else:
        vl_hi, vl_lo = vl, -vl
    if v > vl_hi:
        v, sat = vl_hi, 1.0
    elif v < vl_lo:
        v, sat = vl_lo, 1.0
    P[P_U] = v
    i = (v - emf) / R
    if il > 0.0:
        i = min(max(i, -il), il)
    return tpa * i, v, sat


class SimPlant(Plant):
    name = "sim"

    def __init__(self, config: SimConfig | None = None):
        super().__init__()
        cfg = self.config = config or SimConfig()
        self.params = p = cfg.link_params()
        act = self.actuator = cfg.resolved("actuator")
        self.hub_friction = cfg.resolved("hub_friction_nm_s")   # viscous, at the hub
        self.motor: MotorParams | None = cfg.motor_params()
        self.model = driven_model(p, self.motor, self.hub_friction)
        if self.motor is not None:
            # Amplifier disabled: open armature, no torque and no back-EMF braking.
            self._model_off = shared_model(p, 1.0, self.hub_friction)
        # The commanded-torque clip; a motor is otherwise limited by its volts only
        # (braking at speed can exceed the stall torque).
        self.torque_limit = cfg.torque_limit_nm if cfg.torque_limit_nm is not None else math.inf
        self._cpr = cfg.resolved("encoder_counts_per_rev")
        self._q = 2.0 * math.pi / self._cpr if self._cpr else 0.0
        self._gain = cfg.resolved("strain_gain_v_per_curvature")
        self._offset = cfg.resolved("strain_offset_v")
        self._noise = cfg.resolved("strain_noise_v")
        self._tip = cfg.resolved("tip_sensor")
        self._tach = cfg.resolved("tachometer")
        self._delay = cfg.resolved("sensor_delay")
        friction, gauge, gear = cfg.friction(), cfg.gauge(), cfg.gear()
        # Coulomb friction, gauge position / low-pass / ADC, backlash: built at open (they need
        # the period); None, the paper's path, when all are off
        self._fx_spec = (friction, gauge, gear) if effects_on(friction, gauge, gear) else None
        if gear.backlash_rad > 0.0 and cfg.integrator != "zoh":
            raise ConfigError("plant: backlash needs integrator = \"zoh\" (its regions are exact ZOH steps)")
        self._fx: PlantEffects | None = None
        self._gauge_pos = gauge.position_m
        self._rng = None                  # the gauge's noise generator, at its first block (~0.1 ms)
        self._m = Measurement()
        self._applied = Applied()
        self._z = np.zeros(p.segments + 1)
        self.integ = None
        self._integ_off = None
        self.rate_hz = math.nan
        self.pacing = ""
        self._P = None                    # the kernels' parameters and hot state (P_*), at open
        self._enabled = False

    # -- lifecycle -----------------------------------------------------------
    def _open(self, rate_hz: float, pacing: str) -> None:
        if pacing not in PACINGS:
            raise PlantError(f"sim plant pacing {pacing!r} is not supported; use one of {', '.join(PACINGS)}")
        if not (isinstance(rate_hz, (int, float)) and RATES_HZ[0] <= rate_hz <= RATES_HZ[1]):
            raise PlantError(f"sim plant rate {rate_hz!r} Hz is out of range; use "
                             f"{RATES_HZ[0]:g}..{RATES_HZ[1]:g} Hz")
        self.rate_hz = float(rate_hz)
        self.pacing = pacing
        self._lockstep = pacing == "lockstep"
        period = 1.0 / self.rate_hz
        self._period_ns = round(1e9 * period)
        self._zoh = self.config.integrator == "zoh"
        self.integ = self._integrator(self.model, period)
        self._integ_off = self._integrator(self._model_off, period) if self.motor is not None else None
        self.integ.reset(self.model.initial_state(self.config.initial_tip_m, self.config.initial_theta))
        if self._fx_spec is not None:
            models = (self.model,) + ((self._model_off,) if self.motor is not None else ())
            friction, gauge, gear = self._fx_spec
            self._fx = PlantEffects(friction, gauge, models, period, gear)
            self._fx.reset(self.integ.x)
            swap = self._fx.integrators(self.model, self._model_off if self.motor is not None else None,
                                        self.integ.x)
            if swap is not None:          # backlash: the link behind the gear's play
                self.integ, self._integ_off = swap
        self._first = True
        self._t0_ns = 0
        self._enabled = True
        mot = self.motor
        P = [0.0] * P_SIZE
        P[:P_PREV] = [self.model._zpp_scale, self._q, self._gain, self._offset, bool(self._noise),
                      mot is not None, mot.emf_per_rad_s if mot else 0.0, mot.R_m if mot else 1.0,
                      True, self._tach, self._tip, self._delay, True]
        P[P_U] = 0.0                      # the model's input held: torque [N m] or volts [V]
        P[P_OMEGA] = self.model.outputs(self.integ.x)[1]
        P[P_DT] = self.integ.dt
        P[P_TLIM] = self.torque_limit     # write()'s constants: the clip, torque/A, volt and current limits
        P[P_TPA], P[P_VL], P[P_IL] = ((mot.torque_per_amp, mot.volt_limit, mot.current_limit)
                                      if mot is not None else (1.0, 0.0, 0.0))
        P[P_NI] = NOISE_BLOCK             # no noise block drawn yet
        if self._P is not None:           # re-opened: the gauge's noise sequence goes on
            P[P_NI:] = [float(v) for v in self._P[P_NI:P_SIZE]]
        self._P = buffer(P)
        # the lockstep read in one call (sim_sample) where nothing else acts on the period
        self._one_call = self._lockstep and self._fx is None and isinstance(self.integ, ZOHPropagator)
        self._fast = False                # _one_call after the first read: sim_sample's path
        m = self._m
        m.seq = 0
        self._applied.enabled = True

    def _integrator(self, model: LinkModel, period: float):
        if self._zoh:
            return ZOHPropagator(model, period)
        return ExplicitIntegrator(model, period, self.config.explicit_dt)

    def _close(self) -> None:
        self._enabled = False

    def safe_stop(self) -> None:
        self._enabled = False
        if self._P is not None:
            self.sync()                   # after fused ticks: the propagator's count
            self._P[P_U] = 0.0
            self._P[P_ENABLED] = 0.0
        off = self._integ_off
        if isinstance(off, BacklashIntegrator) and self.integ is not off:
            off.take_over(self.integ)     # the motor side and the gauge's filter too
            self.integ = off
        elif off is not None and self.integ is not off and np.all(np.isfinite(self.integ.x)):
            # Motor: continue on the disabled-amplifier model from the same state/time (a
            # diverged state stays where it is: safe_stop never raises).
            k = self.integ.k
            off.reset(self.integ.x.copy())
            off.k = k
            self.integ = off
        a = self._applied
        a.torque_nm = 0.0
        a.volts = 0.0 if self.motor is not None else math.nan
        a.saturated = False
        a.enabled = False

    # -- hot path --------------------------------------------------------------
    def read(self) -> Measurement:
        integ = self.integ
        if integ is None:
            raise PlantError("sim plant read() before open(rate_hz, pacing)")
        m = self._m
        P = self._P
        if self._fast:
            r = sim_sample(integ.Phi_aug, integ.w, P)
            if r[0] != 1.0:               # a new noise block, then the sample (or SimulationDiverged)
                self._resume()
                r = sim_sample(integ.Phi_aug, integ.w, P)
            (_, m.true_theta, _, m.true_z_tip, m.true_zpp0, m.theta, m.strain_v, m.theta_dot, m.current_a,
             m.z_tip, m.t, k) = r
            integ.k = m.seq = int(k)
            return m
        nz = self._take_noise() if self._noise else 0.0
        out = None
        fx = self._fx
        u = P[P_U]
        if self._first:
            self._first = False
            self._fast = self._one_call
            self._t0_ns = time.perf_counter_ns()
        elif self._lockstep:
            out = integ.advance(u) if fx is None else fx.advance(integ, u)
        else:
            target = (time.perf_counter_ns() - self._t0_ns) // self._period_ns
            while integ.k < target:
                out = integ.advance(u) if fx is None else fx.advance(integ, u)
        if out is None:                   # the first read, or the explicit integrator
            out = self.model.outputs(integ.x)
        th, thd, zl, zpp = out
        P[P_OMEGA] = thd                  # the hub speed write() compensates back-EMF for
        P[P_K] = integ.k
        m.t = integ.t
        m.seq = integ.k
        m.true_theta = th
        m.true_z_tip = zl
        m.true_zpp0 = zpp
        # Sensor models.
        sv = gauge_volts(P, zpp if fx is None else fx.curvature(integ, zpp), nz)
        if fx is not None:
            sv = fx.adc(sv)
        w = thd if fx is None or fx.backlash is None else integ.motor_speed   # the rotor's speed
        (m.theta, m.strain_v, m.theta_dot, m.current_a, m.z_tip) = sensor_outputs(P, th, thd, zl, sv, u, w)
        return m

    def _resume(self) -> None:
        """After a sim_sample that did not sample: a new noise block (the block was used
        up: nothing changed), else the state it left is not finite: SimulationDiverged."""
        P = self._P
        if P[P_NOISE] != 0.0 and P[P_NI] >= NOISE_BLOCK:
            self._draw_noise()
            return
        self.integ.k = int(P[P_K])
        self.integ.check_finite(P[P_U])            # raises

    def _take_noise(self) -> float:
        """The gauge's next noise sample (a new block when this one is used up)."""
        P = self._P
        if P[P_NI] >= NOISE_BLOCK:
            self._draw_noise()
        i = int(P[P_NI])
        P[P_NI] = i + 1
        return float(P[P_NZ + i])

    def _draw_noise(self) -> None:
        """The gauge's next NOISE_BLOCK noise samples, into P: the seeded sequence one
        random.Random(seed).gauss(0, sd) per sample would give, compiled in one
        go (gauss() costs ~0.25 µs a sample)."""
        if self._rng is None:
            self._rng = python_random_state(self.config.seed)
        out = np.empty(NOISE_BLOCK)
        gauss_pairs(self._rng.random_sample(NOISE_BLOCK), float(self._noise), out)
        P = self._P
        P[P_NZ:P_NZ + NOISE_BLOCK] = out if isinstance(P, np.ndarray) else out.tolist()
        P[P_NI] = 0

    def write(self, torque_nm: float) -> Applied:
        a = self._applied
        if not self._enabled:
            return a                      # after safe_stop the output stays at zero
        tau = float(torque_nm)
        if not _isfinite(tau):
            self.safe_stop()
            raise PlantError(f"sim plant write() got torque {torque_nm!r}; output set to zero")
        a.torque_nm, a.volts, sat = sim_apply(self._P, tau)
        a.saturated = sat != 0.0
        a.enabled = True
        return a

    @property
    def held_input(self) -> float:
        """The model's input held over the coming period: torque [N m] or, with a motor,
        volts [V] (what write() last set; setting it holds those volts as they are)."""
        return float(self._P[P_U])

    @held_input.setter
    def held_input(self, u: float) -> None:
        self._P[P_U] = float(u)

    # -- the fused tick (rtctl.loop.fused.FusedTick) --------------------------------
    def kernel(self, pacing: str):
        """read() and write() as compiled kernels for the fused tick: lockstep on the
        one-call path (ZOH, no effects), compiled kernels only; else None."""
        if not (jit.ENABLED and pacing == "lockstep" and self._fx_spec is None and self.config.integrator == "zoh"):
            return None
        sizes = (ZOHPropagator.buffer_size(self.model.nx), P_SIZE)
        return PlantKernel(sim_sample, sim_apply, sizes, self._rehome, self.sync, self._resume, SAMPLE_OUTPUTS)

    def _rehome(self, buf):
        """Once open on the one-call path: the propagator's buffer and P into buf, used from
        there on; returns Phi_aug. Else None (per block)."""
        integ = self.integ
        if integ is None or not self._one_call or not isinstance(integ, ZOHPropagator):
            return None
        nw = len(integ.w)
        if len(buf) != nw + len(self._P):
            return None
        buf[nw:] = self._P
        integ.rehome(buf[:nw])
        self._P = buf[nw:]
        return integ.Phi_aug

    def sync(self) -> Measurement:
        """The Python objects as the kernels left P: the propagator's count, the
        Measurement (the sample, its time and sequence)."""
        P, m = self._P, self._m
        if self._fast and self.integ.k != int(P[P_K]):
            k = self.integ.k = int(P[P_K])
            m.seq = k
            m.t = k * self.integ.dt
            (m.true_theta, m.true_z_tip, m.true_zpp0, m.theta, m.strain_v, m.theta_dot, m.current_a,
             m.z_tip) = (float(P[P_M + i]) for i in range(len(SAMPLE_FIELDS)))
        return m

    # -- description / inspection -------------------------------------------------
    def describe(self) -> PlantInfo:
        p = self.params
        sensors = ["theta", "strain_v", "true_theta", "true_z_tip", "true_zpp0"]
        if self._tip:
            sensors.append("z_tip")
        if self._tach:
            sensors.append("theta_dot")
        if self.motor is not None:
            sensors.append("current_a")
        notes = (f"FD-PDE link, rig {self.config.rig_spec()}, {p.segments} segments, "
                 f"integrator {self.config.integrator}, actuator {self.actuator}"
                 + (f", encoder {self._cpr} counts/rev" if self._cpr else "")
                 + (", one-sample sensor delay" if self._delay else "")
                 + (f", tip mass {p.tip_mass:g} kg" if p.tip_mass else "")
                 + (", effects: " + self._fx_spec_text() if self._fx_spec is not None else ""))
        return PlantInfo(
            name="sim", kind="simulator", sensors=tuple(sensors),
            # What the actuator can deliver: the clip, and for a motor its stall torque.
            torque_limit_nm=(self.torque_limit if self.motor is None
                             else min(self.torque_limit, self.motor.stall_torque())),
            volt_limit_v=self.motor.volt_limit if self.motor is not None else math.nan,
            rates_hz=RATES_HZ, pacing=PACINGS,
            # Inverts the gauge model strain_v = gain z''(0) + offset; z(L) = z''(0) L²/3
            # is the static tip-load shape ratio (a mode-shape assumption, exact only
            # for that shape).
            # A gauge at y_g reads (1 − y_g/L) of z''(0) on that shape.
            strain=StrainCalibration(curvature_per_volt=1.0 / (self._gain * (1.0 - self._gauge_pos / p.L)
                                                               if self._gauge_pos else self._gain),
                                     offset_v=self._offset,
                                     tip_per_curvature=p.L ** 2 / 3.0),
            link_length_m=p.L, hub_inertia=p.I, notes=notes)

    def _fx_spec_text(self) -> str:
        f, g, gr = self._fx_spec
        parts = [f"Coulomb friction {f.coulomb_nm:g} N m (breakaway {f.breakaway_nm:g})"
                 if f.breakaway_nm else "",
                 f"gauge at {g.position_m:g} m" if g.position_m else "",
                 f"gauge low-pass {g.lowpass_hz:g} Hz" if g.lowpass_hz else "",
                 f"ADC +-{g.adc_range_v:g} V" if g.adc_range_v else "",
                 f"backlash +-{gr.backlash_rad:g} rad" if gr.backlash_rad else ""]
        return ", ".join(x for x in parts if x)

    def stats(self) -> dict:
        fx = self._fx
        out = {}
        if fx is not None and fx.adc_range > 0.0:
            out["gauge_clipped_samples"] = fx.clipped
        if fx is not None and fx.backlash is not None:
            out["backlash_contacts"] = self.integ.contacts    # the play closed this many times
        return out

    def beam_profile(self):
        if self.integ is None:
            return None
        return self.model.profile(self.integ.x, self._z)

    @property
    def state(self) -> np.ndarray:
        """The model's physical state x = [q, q̇] (see sim_backend.model)."""
        return self.integ.x

    def energy(self) -> float:
        if isinstance(self.integ, BacklashIntegrator):
            return self.integ.energy()    # both sides of the play and the flanks' spring
        return self.model.energy(self.integ.x)


def create_plant(config: dict | None = None) -> SimPlant:
    """Entry point `rtctl.plants: sim`. Unknown/bad keys → one-line ConfigError."""
    data = dict(config or {})
    if data.get("name", "sim") == "sim":
        data.pop("name", None)
    return SimPlant(from_mapping(SimConfig, data, where="plant"))
