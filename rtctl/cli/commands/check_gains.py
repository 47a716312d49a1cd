"""`rtctl check-gains [--config CONFIG] [--controller NAME]`: Lemma 4 and (58)–(62) offline.

CONFIG is a run config (TOML file) or a preset (rotflex, qube-servo3, ...):
its [controller] (name, params) picks the gain set; the plant parameters EI,
rho, T, c, L, I come from [plant] (flat keys or a [plant.link] table), else
from the configured plant's link model (the simulator's rig), else from
the controller's nominal model (EI_nom, ...: the rig's link unless the
config overrides it), else the run's rig (rtctl/rig), else the paper's; the
report says which. [actuator] gives the true mu (bouc_wen) and
the smallest sigma of the fault schedule. Without CONFIG the paper's plant
and faults are used. Exit 0 only if every condition holds.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from typing import Any, Mapping

from ...core.errors import ConfigError, PlantError
from ...rig import load_rig
from ...core.schema import from_mapping
from . import options

# The library is imported inside the functions below: `rtctl` imports every command module
# to build its parser, and `rtctl --help` must not load the kernels (numba: seconds when cold).

PLANT_KEYS = ("EI", "rho", "T", "c", "L", "I")


def register(subparsers) -> None:
    p = subparsers.add_parser("check-gains", help="check a HIFTC gain set against Lemma 4 and (58)-(62)",
                              description=__doc__.splitlines()[0])
    options.add_config(p, help="run config TOML or preset (controller, plant, actuator sections)")
    p.add_argument("old_config", nargs="?", metavar="CONFIG", help=argparse.SUPPRESS)   # the old spelling
    options.add_controller(p, help="controller name (default: the config's, else hiftc-paper)")
    p.set_defaults(func=run)


def _load(path: str) -> dict:
    try:  # the loop's loader resolves `extends` presets; fall back to the raw file
        from ...run.config import load_run_config
    except ImportError:
        load_run_config = None
    if load_run_config is not None:
        return load_run_config(path).to_dict()
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {path!r} not found") from None
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"cannot read config {path!r}: {e}") from None


NOMINAL_KEYS = {"EI": "EI_nom", "rho": "rho_nom", "T": "T_nom", "L": "L_nom", "I": "I_nom"}


def _plant_object_params(plant: Mapping[str, Any]) -> dict:
    """EI, rho, T, c, L, I of the configured plant, if it carries a link model
    (the simulator's `params`, whatever preset it names); {} for a rig."""
    from ...core.registry import create_plant
    cfg = dict(plant)
    name = cfg.pop("name", "sim")
    try:
        obj = create_plant(name, cfg)          # a bad [plant] is a ConfigError line, as for `rtctl run`
    except (PlantError, ImportError, OSError):  # a rig whose driver cannot load here: no link model
        return {}
    link = getattr(obj, "params", None)
    return {k: float(getattr(link, k)) for k in PLANT_KEYS if isinstance(getattr(link, k, None), (int, float))}


def _plant_params(plant: Mapping[str, Any], controller_params: Mapping[str, Any] | None = None,
                  rig: str | None = None):
    """The plant the conditions are checked on, key by key: [plant] (flat or
    [plant.link]) > the configured plant's own link model (simulator presets:
    paper, rotflex, ...) > the controller's nominal model (EI_nom, ... of a rig
    preset: the link the gains were designed for) > the paper's values.
    Returns (PlantParams, {key: where it came from})."""
    from ...control.lyapunov import PlantParams
    src = dict(plant.get("link", {})) if isinstance(plant.get("link"), Mapping) else {}
    src.update({k: plant[k] for k in PLANT_KEYS if k in plant})
    origin = {k: "[plant]" for k in src}
    for k, v in _plant_object_params(plant).items():
        if k not in src:
            spec = plant.get("rig", plant.get("preset"))
            src[k], origin[k] = v, f"plant {plant.get('name', 'sim')!r}" + (
                f" rig {spec!r}" if isinstance(spec, str) else "")
    nominal = controller_params or {}
    for k, nk in NOMINAL_KEYS.items():
        if k not in src and isinstance(nominal.get(nk), (int, float)):
            src[k], origin[k] = float(nominal[nk]), f"controller {nk}"
    if rig is not None:
        link = load_rig(rig).link
        for k in PLANT_KEYS:
            if k not in src:
                src[k], origin[k] = float(getattr(link, k)), f"rig {rig!r}"
    for k in PLANT_KEYS:
        origin.setdefault(k, "the paper's value")
    return from_mapping(PlantParams, {k: src[k] for k in PLANT_KEYS if k in src}, where="plant"), origin


def _sigma_min(faults: Any) -> float:
    from ...actuation.build import fault_schedule_from
    from ...actuation.faults import PeriodicSchedule, RandomSchedule, WindowSchedule
    sched = fault_schedule_from(faults)
    if sched is None:
        return 1.0
    if isinstance(sched, RandomSchedule):
        return sched.spec.sigma_min
    if isinstance(sched, PeriodicSchedule):
        return sched.windows_until(sched.offset + 1e-9)[0].sigma
    if isinstance(sched, WindowSchedule):
        return min((w.sigma for w in sched.windows), default=1.0)
    return 0.5


def _print_effective(gains, theta_d: float, sigma_min: float) -> None:
    """What the law amounts to as a PD loop (why the paper's gains cannot track)."""
    from ...control.lyapunov import effective_gains
    eff = effective_gains(gains, theta_d)
    for label, e in eff.items():
        print(f"effective PD at the {label:<5}: z1 = {e['z1']:.4g}, kp = rho_hat z1 beta2 = {e['kp']:.4g} N m/rad, "
              f"kd = rho_hat z1 alpha = {e['kd']:.4g} N m s/rad (rho_hat = {gains.rho0:g})")
    kp, kd = eff["goal"]["kp"], eff["goal"]["kd"]
    print(f"overdamped hub (I << kd^2/kp): theta_e decays with time constant kd/kp = {kd / kp:.3g} s "
          f"(2 % settling ~ {4 * kd / kp:.3g} s); the leak in (22) shrinks rho_hat by e^(-gamma_rho t) "
          f"= e^(-{gains.gamma_rho:g} t) when u_a ~ 0" + ("" if gains.leak_target == "zero" else " (off: leak_target = initial)"))
    print(f"a 0.1 N m fault bias (42) at sigma = {sigma_min:g} is balanced only at |theta_e| = "
          f"0.1 / (sigma kp) = {0.1 / (sigma_min * kp):.3g} rad (theta_d = {theta_d:.4g} rad)")


def run(args) -> int:
    from ...control.lyapunov import PlantParams, check_gains, format_report
    from ...control.factories import create_controller

    options.take_old_config(args, "check-gains")
    cfg: dict = _load(args.config) if args.config else {}
    ctl = cfg.get("controller", {}) or {}
    name = args.controller or ctl.get("name") or "hiftc-paper"
    params = ctl.get("params") if (not args.controller or args.controller == ctl.get("name")) else None
    controller = create_controller(name, params or None)
    gains = getattr(controller, "gains", None)
    from ...control.gains import HIFTCGains
    if not isinstance(gains, HIFTCGains):
        raise ConfigError(f"check-gains applies to HIFTC gain sets; controller {name!r} has none "
                          "(its conditions (58)-(62) are HIFTC's)")
    plant, origin = _plant_params(cfg.get("plant", {}) or {}, params, cfg.get("rig")) if cfg \
        else (PlantParams(), {})
    act = cfg.get("actuator", {}) or {}
    bw = act.get("bouc_wen", {}) or {}
    mu_true = (float(bw.get("mu1", 0.3)), float(bw.get("mu2", 0.3)))
    sigma_min = _sigma_min(act.get("faults", "paper") if cfg else "paper")
    rep = check_gains(gains, plant, mu_true=mu_true, sigma_min=sigma_min)
    title = (f"check-gains: controller {name}, plant EI={plant.EI:g} rho={plant.rho:g} T={plant.T:g} "
             f"c={plant.c:g} L={plant.L:g} I={plant.I:g}")
    by_origin: dict[str, list[str]] = {}
    for k, where in origin.items():
        by_origin.setdefault(where, []).append(k)
    if by_origin:
        title += "\nplant parameters from: " + "; ".join(f"{', '.join(ks)}: {w}" for w, ks in by_origin.items())
    for line in format_report(rep, title):
        print(line)
    _print_effective(gains, float((cfg.get("run", {}) or {}).get("theta_d", math.pi / 12)), sigma_min)
    return 0 if rep.all_pass else 1
