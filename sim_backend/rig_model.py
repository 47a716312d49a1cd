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
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from rtctl.core.errors import ConfigError
from rtctl.core.schema import from_mapping

from .integrators import delayed_zoh_matrix, zoh_trajectory
from .model import LinkModel
from .plant import SimConfig, driven_model
from .recording import Recording

# Parameters inside the ZOH matrix (changing one means a new expm).
DYNAMIC_KEYS = ("EI", "c", "I", "hub_friction_nm_s", "motor_k_t", "motor_R_m", "T", "tip_mass_kg")
# Rig effects the fit may use (docs/simulator.md "Rig effects"): the tip mass is linear (a
# DYNAMIC_KEY); Coulomb friction and the gauge's position / low-pass act outside the linear
# trajectory simulate() runs, so a fit that frees them needs the plant's PlantEffects path.
EFFECT_KEYS = ("tip_mass_kg", "coulomb_friction_nm", "gauge_position_m", "gauge_lowpass_hz")
# Parameters of the strain-gauge model strain_v = gain z''(0) + offset.
SENSOR_KEYS = ("strain_gain_v_per_curvature", "strain_offset_v")
FIT_KEYS = DYNAMIC_KEYS + SENSOR_KEYS
HELD_KEYS = ("rho", "L", "segments")      # measured with a scale and a ruler: never fitted
MOTOR_KEYS = ("motor_k_t", "motor_R_m")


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
               "strain_offset_v": float(b.resolved("strain_offset_v"))}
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
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = hit
        return hit

    def modes_hz(self, values: dict, count: int = 2) -> dict:
        """Undamped natural frequencies of the link (hub free / hub locked) [Hz]."""
        m = LinkModel(self.config({k: v for k, v in values.items() if k in DYNAMIC_KEYS}).link_params())
        return {"free": [float(f) for f in m.natural_frequencies_hz("free", count)],
                "locked": [float(f) for f in m.natural_frequencies_hz("locked", count)]}

    # -- simulation -------------------------------------------------------------
    def simulate(self, values: dict, rec: Recording, delay: float = 0.0, tip0: float = 0.0,
                 u: np.ndarray | None = None, with_tip: bool = False) -> tuple[np.ndarray, ...]:
        """(θ, z''(0)) the model predicts at each recorded sample, driven by the
        recorded command (or `u` on the grid) reaching the plant `delay` periods
        late (any real number >= 0), from rest with z(L) = tip0; `with_tip`
        adds z(L) (what a tip sensor would read)."""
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
        out = np.empty((len(U), 3))
        zoh_trajectory(phi, np.ascontiguousarray(U, dtype=float), a, np.zeros(nx + m), out)
        idx = rec.grid
        res = (out[idx, 0].copy(), out[idx, 1] * model._zpp_scale)
        return res + (out[idx, 2].copy(),) if with_tip else res

    def free_release(self, values: dict, rec: Recording) -> tuple[np.ndarray, np.ndarray]:
        """(θ, z''(0)) of the link released from z(L) = 1 m with no input: the
        response is linear in the initial deflection, so this is its derivative."""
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
