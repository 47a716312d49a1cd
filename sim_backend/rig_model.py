"""The simulator's model of one rig, driven by a recorded command.

`RigModel(base)` is built from a run config's `[plant]` (a `SimConfig`): the
very model `SimPlant` runs (`sim_backend.plant.driven_model`: the FD link,
the motor's τ = g V − b θ̇, viscous hub friction, the exact ZOH `[Φ Γ]` at
the record's rate) with some `[plant]` keys replaced by candidate values.
`simulate(values, rec)` drives it with the recorded command on the record's
period grid (`Recording.input_on_grid`) from rest — or from the static
tip-load shape z(L) = tip0 released at t = 0 — and returns what the rig's
sensors would read: θ and z''(0) at every recorded sample.  One compiled
loop over the record (`integrators.zoh_trajectory`): a 30 s record at
1 kHz in ≈ 10 ms.

Keys that can be fitted (`FIT_KEYS`) are the simulator's own `[plant]` keys,
so a fit writes straight back into a run config; masses and lengths (rho, L)
are what the user measured and stay held.

The rig effects (docs/simulator.md "Rig effects") are the plant's own code:
the tip mass is in the link's matrices; hub Coulomb friction is
`sim_backend.friction.CoulombFriction`, evaluated at each period's start and
held with the command as `PlantEffects.advance` does; the gauge's position is
`rtctl.rig.modal.curvature_row` and its low-pass `sim_backend.gauge.GaugeLowpass`
(its exact per-period update, read off through its own `step`).  With
friction on the trajectory is a loop over the periods (nonlinear); without,
the compiled linear one.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rtctl.core.errors import ConfigError
from rtctl.core.schema import from_mapping

from rtctl.core.jit import kernel
from rtctl.rig import Friction
from rtctl.rig.modal import curvature_row

from .backlash import BacklashIntegrator
from .friction import CoulombFriction, compiled_coulomb_torque
from .gauge import GaugeLowpass
from .integrators import delayed_zoh_matrix, zoh_trajectory
from .model import LinkModel
from .plant import SimConfig, driven_model
from .recording import Recording

from .keys import (DYNAMIC_KEYS, EFFECT_KEYS, EFFECTS, FIT_KEYS, GAUGE_KEYS, HELD_KEYS,  # noqa: F401
                   MOTOR_KEYS, SENSOR_KEYS, SIMULATED_KEYS)


def base_config(plant_section: dict) -> SimConfig:
    """The simulator's `[plant]` of a run config (a dict) as a SimConfig."""
    data = dict(plant_section)
    if data.get("name", "sim") != "sim":
        raise ConfigError(f"the base config's [plant] is {data.get('name')!r}: identification fits the "
                          "simulator's model of the rig, so the base config must describe the rig as the "
                          "simulator ([plant] name = \"sim\", e.g. --config rotflex for the SRV02 + "
                          "flexible link; a QUBE-Servo has no such config: docs/quanser.md \"QUBE-Servo 2/3\")")
    data.pop("name", None)
    return from_mapping(SimConfig, data, where="plant")


class RigModel:
    """The simulator's model of a rig, parameterised by its `[plant]` keys."""

    def __init__(self, base: SimConfig):
        self.base = base
        self.motor = base.motor_params()
        self._cache: dict = {}
        self._effects: dict = {}     # the friction law and the gauge at given effect values
        self._traj = None            # the last recorded trajectory (key, record, states, inputs)
        # Whole periods of the rig's delay that are the sensors' (they report the sample that many
        # periods old, as the simulator's `sensor_delay`), besides the command's delay `simulate`
        # is given: from rest the two are the same, from an initial deflection the sensors' delays
        # its free response too (identify chooses, `identify.fit_records`).
        self.sensor_periods = 0
        # How far identify's fits but the last keep the hub's zero (θ offset) from each record's first
        # reading [rad] (`identify.zero_band`), or None (free): its second pass after a refused fit.
        self.hub_zero_band: float | None = None

    # -- parameter values -------------------------------------------------------
    @property
    def has_motor(self) -> bool:
        return self.motor is not None

    def base_values(self) -> dict:
        """Every fittable key's value in the base config (presets resolved)."""
        b, p = self.base, self.base.link_params()
        out = {"EI": p.EI, "c": p.c, "I": p.I, "T": p.T, "tip_mass_kg": p.tip_mass,
               "hub_friction_nm_s": float(b.resolved("hub_friction_nm_s")),
               "strain_gain_v_per_curvature": float(b.resolved("strain_gain_v_per_curvature")),
               "strain_offset_v": float(b.resolved("strain_offset_v")),
               "coulomb_friction_nm": float(b.friction().coulomb_nm),
               "gauge_position_m": float(b.resolved("gauge_position_m")),
               "gauge_lowpass_hz": float(b.resolved("gauge_lowpass_hz")),
               "backlash_rad": float(b.gear().backlash_rad)}
        if self.motor is not None:
            out["motor_k_t"] = self.motor.k_t
            out["motor_R_m"] = self.motor.R_m
        return out

    def config(self, values: dict) -> SimConfig:
        """The base config with `values` ({plant key: value}) replaced."""
        try:
            return dataclasses.replace(self.base, **{k: float(v) for k, v in values.items()})
        except TypeError as e:
            raise ConfigError(f"not a [plant] key of the simulator: {e}") from None

    def link(self, values: dict) -> LinkModel:
        cfg = self.config({k: v for k, v in values.items() if k in DYNAMIC_KEYS})
        return driven_model(cfg.link_params(), cfg.motor_params(), float(cfg.resolved("hub_friction_nm_s")))

    def propagator(self, values: dict, rate_hz: float, frac: float = 0.0) -> tuple[LinkModel, np.ndarray]:
        """The model and its period map [Φ Γ] (frac = 0) or [Φ Γ_a Γ_b] (a command
        `frac` of a period late), cached."""
        key = (tuple(sorted((k, float(v)) for k, v in values.items() if k in DYNAMIC_KEYS)), float(rate_hz),
               float(frac))
        hit = self._cache.get(key)
        if hit is None:
            base = self._cache.get(key[:2] + (0.0,))
            model = base[0] if base is not None else self.link(values)
            dt = 1.0 / rate_hz
            phi = model.zoh_matrix(dt) if frac == 0.0 else delayed_zoh_matrix(model, dt, frac)
            hit = (model, np.ascontiguousarray(phi))
            if len(self._cache) > 128:
                self._cache.clear()
            self._cache[key] = hit
        return hit

    def modes_hz(self, values: dict, count: int = 2) -> dict:
        """Undamped natural frequencies of the link (hub free / hub locked) [Hz]."""
        m = LinkModel(self.config({k: v for k, v in values.items() if k in DYNAMIC_KEYS}).link_params())
        return {"free": [float(f) for f in m.natural_frequencies_hz("free", count)],
                "locked": [float(f) for f in m.natural_frequencies_hz("locked", count)]}

    # -- the effects ---------------------------------------------------------------
    def friction(self, values: dict, rate_hz: float) -> CoulombFriction | None:
        """The hub's Coulomb friction at `values` (None: off, the linear model), its sign's
        smoothing widened where the rig's would make the held torque overshoot rest at this
        rate (`stable_friction`), cached."""
        key = ("friction", float(values.get("coulomb_friction_nm", -1.0)), float(values.get("I", -1.0)),
               float(rate_hz))
        if key not in self._effects:
            if len(self._effects) > 256:
                self._effects.clear()
            f = self.config({k: values[k] for k in ("coulomb_friction_nm", "I") if k in values}).friction()
            hub = float(values.get("I", self.base.link_params().I))
            self._effects[key] = CoulombFriction(stable_friction(f, hub, rate_hz)) if f.breakaway_nm > 0.0 else None
        return self._effects[key]

    def nonlinear(self, values: dict) -> bool:
        """Coulomb friction or backlash is on: the response is no longer linear in the initial deflection."""
        return (self.config({k: values[k] for k in ("coulomb_friction_nm",) if k in values}).friction().breakaway_nm > 0
                or self.gear(values) is not None)

    def gear(self, values: dict):
        """The rig's gear with `values`' backlash_rad, or None without play (the rigid hub)."""
        g = self.config({k: values[k] for k in ("backlash_rad",) if k in values}).gear()
        return g if g.backlash_rad > 0.0 else None

    def backlash(self, values: dict, model: LinkModel, rate_hz: float):
        """`sim_backend.backlash.BacklashIntegrator` of `model` behind the gear's play at
        `values` (the gauge's row and low-pass as `PlantEffects` builds it), or None; cached."""
        gear = self.gear(values)
        if gear is None:
            return None
        g = self.config({k: values[k] for k in GAUGE_KEYS if k in values}).gauge()
        key = ("backlash", id(model), gear, float(g.position_m), float(g.lowpass_hz), float(rate_hz))
        hit = self._cache.get(key)
        if hit is None or hit[0] is not model:
            row = (np.concatenate([curvature_row(model.params, g.position_m), np.zeros(model.n)])
                   if g.position_m > 0.0 or g.lowpass_hz > 0.0 else None)
            hit = (model, BacklashIntegrator(model, gear, 1.0 / rate_hz, row=row, lowpass_hz=g.lowpass_hz), row)
            self._cache[key] = hit
        return hit[1], hit[2]

    def gauge_map(self, values: dict, model: LinkModel, rate_hz: float):
        """What the gauge reads of the state: None (z''(0), the paper's), or (row over x
        with z''(y_g) = row · x, the low-pass's (φ, a, γ) of s⁺ = φ·x + a s + γ u or None)."""
        gkey = ("gauge",) + tuple(float(values.get(k, -1.0)) for k in GAUGE_KEYS)
        g = self._effects.get(gkey)
        if g is None:
            if len(self._effects) > 256:
                self._effects.clear()
            g = self._effects[gkey] = self.config({k: values[k] for k in GAUGE_KEYS if k in values}).gauge()
        if not (g.position_m > 0.0 or g.lowpass_hz > 0.0):
            return None
        key = ("gauge", id(model), float(g.position_m), float(g.lowpass_hz), float(rate_hz))
        hit = self._cache.get(key)
        if hit is None or hit[0] is not model:
            row = np.concatenate([curvature_row(model.params, g.position_m), np.zeros(model.n)])
            lp = None
            if g.lowpass_hz > 0.0:
                f = GaugeLowpass(model.A, model.B, row, g.lowpass_hz, 1.0 / rate_hz)
                # its exact update's coefficients, read off through its own step
                zero = np.zeros(model.nx)
                phi = np.array([f.step(np.eye(1, model.nx, i)[0], 0.0, 0.0) for i in range(model.nx)])
                lp = (phi, f.step(zero, 1.0, 0.0), f.step(zero, 0.0, 1.0))
            hit = (model, row, lp)
            self._cache[key] = hit
        return hit[1], hit[2]

    # -- simulation -------------------------------------------------------------
    def simulate(self, values: dict, rec: Recording, delay: float = 0.0, tip0: float = 0.0,
                 u: np.ndarray | None = None, with_tip: bool = False) -> tuple[np.ndarray, ...]:
        """(θ, z''(y_g) as the gauge's amplifier puts it out) the model predicts at
        each recorded sample, driven by the recorded command (or `u` on the grid)
        reaching the plant `delay` periods late (any real number >= 0), from rest
        with z(L) = tip0, read `sensor_periods` late (the first sample repeated);
        `with_tip` adds z(L) (what a tip sensor would read).
        With the paper's gauge (at the root, no low-pass) the second is z''(0)."""
        d = int(math.floor(delay + 1e-12))
        frac = max(0.0, float(delay) - d)
        if frac < 1e-9:
            frac = 0.0
        model, phi = self.propagator(values, rec.rate_hz, frac)
        nx = model.nx
        m = 1 if frac == 0.0 else 2
        a = np.zeros(nx + m)
        if tip0:
            a[:nx] = model.initial_state(tip=tip0)
        if u is not None:
            U = np.zeros((len(u), m))
            U[:, m - 1] = u
        elif m == 1:
            U = rec.input_on_grid(d)[:, None]
        else:                                  # [the command before, the one after the switch]
            U = np.stack([rec.input_on_grid(d + 1), rec.input_on_grid(d)], axis=1)
        idx = rec.grid if not self.sensor_periods else np.maximum(rec.grid - self.sensor_periods, 0)
        friction = self.friction(values, rec.rate_hz)
        play = self.backlash(values, model, rec.rate_hz)
        if play is not None:
            # the plant's own integrator behind the play (PlantEffects.integrators): the gauge's
            # low-pass one of its states, settled on the initial curvature
            integ, row = play
            x0 = a[:nx].copy()
            integ.reset(x0, s=float(row @ x0) if row is not None else 0.0)
            X, _ = integ.trajectory(U if m == 2 else U[:, 0], frac=frac, friction=friction)
            if integ.filtered:
                k = X[:, integ.ns - 1]
            elif row is not None:
                k = X[:, :nx] @ row
            else:
                k = X[:, 1] * model._zpp_scale
            res = (X[idx, 0].copy(), k[idx])
            return res + (X[idx, model.N].copy(),) if with_tip else res
        gauge = self.gauge_map(values, model, rec.rate_hz)
        if friction is None and gauge is None:
            out = np.empty((len(U), 3))
            zoh_trajectory(phi, np.ascontiguousarray(U, dtype=float), a, np.zeros(nx + m), out)
            res = (out[idx, 0].copy(), out[idx, 1] * model._zpp_scale)
            return res + (out[idx, 2].copy(),) if with_tip else res
        X, applied = self._states(values, rec, delay, tip0, u, phi, U, a, friction, model)
        if gauge is None:
            k = X[:, 1] * model._zpp_scale
        else:
            row, lp = gauge
            k = X @ row
            if lp is not None:             # s_0 settled on the initial curvature (PlantEffects.reset)
                from scipy.signal import lfilter
                w = X @ lp[0] + lp[2] * applied
                s = np.empty(len(k))
                s[0] = k[0]
                s[1:] = lfilter([1.0], [1.0, -lp[1]], w[:-1], zi=[lp[1] * k[0]])[0]
                k = s
        res = (X[idx, 0].copy(), k[idx])
        return res + (X[idx, model.N].copy(),) if with_tip else res

    def _states(self, values, rec, delay, tip0, u, phi, U, a, friction, model) -> tuple[np.ndarray, np.ndarray]:
        """The state at every period's start and the input applied over each period
        (with the friction torque, in input units), cached by the dynamics (a change of
        the gauge alone reuses the trajectory)."""
        key = (tuple(sorted((k, float(v)) for k, v in values.items() if k in SIMULATED_KEYS and k not in GAUGE_KEYS)),
               float(delay), float(tip0), u is None)
        hit = self._traj
        if u is None and hit is not None and hit[0] == key and hit[1] is rec:
            return hit[2], hit[3]
        nx, m = model.nx, U.shape[1]
        X = np.empty((len(U), nx))
        if friction is None:
            state_trajectory(phi, np.ascontiguousarray(U, dtype=float), a, np.zeros(nx + m), X)
            applied = U[:, m - 1].copy()
        else:
            # PlantEffects.advance: the friction torque at the period's start, held with the command
            applied = np.empty(len(U))
            cmd = np.ascontiguousarray(U[:, m - 1], dtype=float)
            early = np.ascontiguousarray(U[:, 0], dtype=float)        # read only when m == 2
            friction_state_trajectory(phi, cmd, early, a, np.zeros(nx + m), X, applied, friction.coulomb,
                                      friction.extra, friction.band, friction.smooth, float(model.input_gain),
                                      model.n)
        if u is None:
            self._traj = (key, rec, X, applied)
        return X, applied

    def free_release(self, values: dict, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
        """(θ, z''(0)) of the link released from z(L) = 1 m with no input: the
        response is linear in the initial deflection (without Coulomb friction),
        so this is its derivative."""
        return self.simulate(values, rec, tip0=1.0, u=np.zeros(rec.periods))   # (no input: delay moot)

    # -- the rig's signature (is a record from this rig?) ---------------------------
    def torque_limit_nm(self) -> float:
        lim = self.base.torque_limit_nm if self.base.torque_limit_nm is not None else math.inf
        return lim if self.motor is None else min(lim, self.motor.stall_torque())

    def volt_limit_v(self) -> float:
        """The motor's volt limit (inf for a torque source): what identify does not fit."""
        return math.inf if self.motor is None else self.motor.volt_limit

    def encoder_quantum(self) -> float:
        cpr = self.base.resolved("encoder_counts_per_rev")
        return 2.0 * math.pi / cpr if cpr else 0.0


SMOOTHING_MARGIN = 1.05      # the sign's smoothing at least this times the held-torque bound


def stable_friction(f: Friction, hub_inertia: float, rate_hz: float) -> Friction:
    """`f` with its sign's smoothing at least SMOOTHING_MARGIN × dt F_s / I, the bound
    below which a friction torque held over a period overshoots rest (what
    `CoulombFriction.check_step` refuses): a fitted Coulomb level on a light hub
    at a slow rate needs a wider smoothing, and the rig file written carries it."""
    need = SMOOTHING_MARGIN * f.breakaway_nm / (float(rate_hz) * float(hub_inertia))
    return f if f.smoothing_rad_s >= need else dataclasses.replace(f, smoothing_rad_s=need)


@kernel
def state_trajectory(Phi_aug, U, a, tmp, X):
    """As `integrators.zoh_trajectory`, keeping the whole state: X[k] = x at the
    start of period k (what a gauge anywhere along the link reads)."""
    nx = Phi_aug.shape[0]
    m = U.shape[1]
    for k in range(U.shape[0]):
        X[k, :] = a[:nx]
        for j in range(m):
            a[nx + j] = U[k, j]
        np.dot(Phi_aug, a, tmp[:nx])
        a[:nx] = tmp[:nx]


@kernel
def friction_state_trajectory(Phi_aug, cmd, early, a, tmp, X, applied, coulomb, extra, band, smooth, gain, n):
    """`state_trajectory` with the hub's Coulomb friction (PlantEffects.advance): the
    friction torque at each period's start (hub speed a[n]) held with the command, in
    input units; applied[k] = the input over period k. With two inputs (a command a
    fraction of a period late) `early` is the command before the switch."""
    nx = Phi_aug.shape[0]
    m = a.shape[0] - nx
    for k in range(cmd.shape[0]):
        X[k, :] = a[:nx]
        w = compiled_coulomb_torque(a[n], coulomb, extra, band, smooth) / gain
        a[nx + m - 1] = cmd[k] + w
        if m == 2:
            a[nx] = early[k] + w
        np.dot(Phi_aug, a, tmp[:nx])
        a[:nx] = tmp[:nx]
        applied[k] = cmd[k] + w
