"""The true plant of a study: what the simulator simulates, apart from the config.

The run config is the controller's and the estimator's view of the rig (its
`rig`, [controller.params], [estimator]); the simulator reads only [plant]. A
study states the truth there, in three layers, each on the one before:

    the config's [plant]  ->  --true-plant FILE|KEY=V,...  ->  a scenario's `plant` table

Every simulator [plant] key is accepted (the link, hub friction, the gauge, the
motor, the rig effects: docs/simulator.md lists them), absolute or relative
to the layer below:

    EI = 0.15                       # absolute [N m^2]
    EI = { scale = 0.85 }           # 0.85 x the value below (the config's rig, or --true-plant's)
    strain_offset_v = { add = 0.01 }

so `EI = { scale = 0.9 }` means "the true link 10 % softer than the model"
on every rig. A key the simulator does not know, or a value it refuses, is one
line from `check` (through the plant's own factory) before a study starts.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Mapping

from ..core import registry
from ..core.errors import ConfigError
from ..rig import DEFAULT_RIG, load_rig

RELATIVE = ("scale", "add")

# Where the simulator's [plant] keys take their value when the config does not set them:
# the rig's field (sim_backend.plant.SimConfig: None = the rig's value).
RIG_FIELDS = {
    "EI": "link.EI", "rho": "link.rho", "L": "link.L", "I": "link.I", "T": "link.T", "c": "link.c",
    "tip_mass_kg": "link.tip_mass",
    "hub_friction_nm_s": "friction.hub_viscous_nm_s", "coulomb_friction_nm": "friction.coulomb_nm",
    "strain_gain_v_per_curvature": "sensors.gauge.v_per_curvature", "strain_offset_v": "sensors.gauge.offset_v",
    "strain_noise_v": "sensors.gauge.noise_v", "gauge_position_m": "sensors.gauge.position_m",
    "gauge_lowpass_hz": "sensors.gauge.lowpass_hz", "adc_range_v": "sensors.gauge.adc_range_v",
    "motor_k_t": "motor_params.k_t", "motor_R_m": "motor_params.R_m", "backlash_rad": "gear.backlash_rad",
}


def is_relative(v: Any) -> bool:
    return isinstance(v, Mapping)


def check_entry(key: str, v: Any, where: str) -> None:
    """A plant value's form: a number/bool/string, or {scale = F} / {add = D}."""
    if not is_relative(v):
        return
    if len(v) != 1 or next(iter(v)) not in RELATIVE:
        raise ConfigError(f"{where}.{key} = {dict(v)!r}: write a value, {{scale = F}} or {{add = D}}")
    f = next(iter(v.values()))
    if isinstance(f, bool) or not isinstance(f, (int, float)) or not math.isfinite(f):
        raise ConfigError(f"{where}.{key}.{next(iter(v))} = {f!r} is not a finite number")


def check_table(table: Any, where: str) -> dict:
    """A plant table as written (before any config): every entry's form, the relative
    keys among those with a base, the absolute ones through the simulator's checks."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where} must be a table of simulator [plant] keys, e.g. {{ EI = {{ scale = 0.9 }} }}")
    for k, v in table.items():
        check_entry(k, v, where)
        if is_relative(v) and k not in RIG_FIELDS:
            raise ConfigError(f"{where}.{k}: a relative value needs a base, and {k!r} is not a key with one "
                              f"(relative keys: {', '.join(RIG_FIELDS)}); give it as an absolute value")
    absolute = {k: v for k, v in table.items() if not is_relative(v)}
    if absolute:
        items = _cache_key(absolute)
        if items is None:                      # a list or table value: the simulator says what is wrong
            return check({"name": "sim", **absolute}, where) or dict(table)
        _check_cached(items, where)
    return dict(table)


def _cache_key(table: Mapping) -> tuple | None:
    """A plant table's items, sorted, as an lru_cache key; None if a value is a list or a table."""
    items = tuple(sorted(table.items(), key=lambda kv: kv[0]))
    try:
        hash(items)
    except TypeError:
        return None
    return items


@functools.lru_cache(maxsize=256)
def _check_cached(items: tuple, where: str) -> None:
    try:
        registry.create_plant("sim", dict(items))
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def base_value(plant: Mapping, key: str, where: str) -> float:
    """The value of `key` in the [plant] table `plant` (a config's), else its rig's."""
    if plant.get(key) is not None:
        return plant[key]
    path = RIG_FIELDS[key]                     # check_table: a relative key is one of these
    obj: Any = load_rig(plant.get("rig") or plant.get("preset") or DEFAULT_RIG)
    for part in path.split("."):
        obj = getattr(obj, part)
        if obj is None:
            raise ConfigError(f"{where}.{key}: the rig has no motor (an ideal torque source); nothing to scale")
    return obj


def resolve(table: Mapping, plant: Mapping, where: str = "plant") -> dict:
    """`table`'s keys as absolute values on top of the [plant] table `plant`."""
    out = {}
    for k, v in table.items():
        if is_relative(v):
            check_entry(k, v, where)
            (op, f), = v.items()
            b = base_value(plant, k, where)
            v = b * f if op == "scale" else b + f
            if isinstance(b, int) and not isinstance(b, bool) and float(v).is_integer():
                v = int(v)
        out[k] = v
    return out


GAUGE_VIEW = ("curvature_per_volt", "offset_v", "tip_per_curvature")   # [estimator] keys


def pin_gauge_view(data: dict) -> None:
    """The estimator's gauge calibration, pinned to what the config's own plant reports.

    A simulator tells the estimator its gauge's gain and zero (PlantInfo.strain), as a
    rig's profile or `rtctl calibrate` does. In a study that report is the true plant's:
    a true gauge 5 % off, or a zero 20 mV off, would reach the estimator as a calibration
    it was given, and not as an error. So the `[estimator]` keys left unset (GAUGE_VIEW)
    are set here from the config's [plant], before any --true-plant or scenario layer.
    What the config sets itself is kept."""
    est = data["estimator"]
    if all(est.get(k) is not None for k in GAUGE_VIEW):
        return
    items = _cache_key(data["plant"])
    cal = _reported_gauge(items) if items is not None else _reported_gauge.__wrapped__(tuple(data["plant"].items()))
    for k, v in zip(GAUGE_VIEW, cal):
        if est.get(k) is None:
            est[k] = v


@functools.lru_cache(maxsize=64)
def _reported_gauge(items: tuple) -> tuple:
    opts = dict(items)
    name = opts.pop("name", "sim")
    try:
        strain = registry.create_plant(name, opts).describe().strain
    except ConfigError as e:
        raise ConfigError(f"plant: {e}") from None
    return tuple(float(getattr(strain, k)) for k in GAUGE_VIEW)


def check(plant: Mapping, where: str) -> None:
    """The simulator's own check of a [plant] table (unknown key, a value out of range): one line."""
    opts = dict(plant)
    name = opts.pop("name", "sim")
    try:
        registry.create_plant(name, opts)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None
