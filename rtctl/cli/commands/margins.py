"""`rtctl margins --config CONFIG [--controller NAME]`: gain, phase and delay margins of a gain set.

The loop of CONFIG linearised at its operating point (rtctl/control/margins.py): the
rig's linear plant, the steady-state Kalman filter of [estimator] (or an
ideal estimator when the config runs the filters), the controller's PD
(kp = ρ̂₀ z1 β2, kd = ρ̂₀ z1 α at the goal) with hiftc-tuned's integral action
and strain feedback EI G/(s+a), sampled at run.rate_hz and broken at the
plant input.  Printed after the Lyapunov conditions of `rtctl check-gains`,
so a set can be compared with the margins a lab expects before it touches
the rig.  Exit 0 only if the linearised closed loop is stable.
"""

from __future__ import annotations

import argparse
import math

from ...core.errors import ConfigError
from . import check_gains, options

# The library is imported inside main (as in check_gains): `rtctl --help` must stay light.


def register(subparsers) -> None:
    p = subparsers.add_parser("margins", help="gain / phase / delay margins of the linearised loop, "
                                              "next to check-gains' Lyapunov conditions",
                              description=__doc__.splitlines()[0])
    options.add_config(p, help="run config TOML or preset (e.g. rotflex)")
    p.add_argument("old_config", nargs="?", metavar="CONFIG", help=argparse.SUPPRESS)   # `margins CONFIG`
    options.add_controller(p, help="controller name (default: the config's)")
    p.set_defaults(func=main)


def loop_of_config(config: str, controller: str | None = None):
    """(OpenLoop, description lines) of a run config's linearised loop."""
    from ...run.config import load_run_config
    from ...control.gains import HIFTCGains
    from ...control.factories import create_controller
    from ...core.registry import create_plant
    from ...estimation.estimator import build_estimator
    from ...control.margins import LinearLaw, open_loop
    from ...rig import MotorDrive

    cfg = load_run_config(config, {"controller.name": controller} if controller else None)
    ctrl = create_controller(cfg.controller.name, dict(cfg.controller.params))
    gains = getattr(ctrl, "gains", None)
    if not isinstance(gains, HIFTCGains):
        raise ConfigError(f"margins linearise a HIFTC law; controller {cfg.controller.name!r} has no HIFTC gains")
    law = LinearLaw.of_controller(ctrl, cfg.run.theta_d)
    # the simulator's plant of the config's rig: its link, motor, sensors and gauge calibration
    # (a rig's own driver would open the device)
    spec = cfg.plant.factory_config() if cfg.plant.name == "sim" else {"name": "sim", "rig": cfg.rig}
    plant = create_plant("sim", {k: v for k, v in spec.items() if k != "name"})
    info = plant.describe()
    rig = cfg.rig_model()
    link, motor, friction = plant.params, plant.motor, float(plant.hub_friction)
    kalman = None
    if cfg.estimator.state == "kalman" and not ctrl.model_free_estimator:
        kalman = build_estimator(cfg.estimator, info, cfg.run.rate_hz).design
    est = (f"the steady-state Kalman filter ({kalman.describe()})" if kalman is not None else
           f"an ideal estimator (theta, theta_dot, z''(0) sampled exactly: [estimator] state = "
           f"{cfg.estimator.state!r} is not linearised)")
    lines = [f"linearised loop of {config}: controller {cfg.controller.name} at the goal, kp = {law.kp:.4g} N m/rad, "
             f"kd = {law.kd:.4g} N m s/rad"
             + (f", integral rate {law.integral_rate:g} 1/s" if law.integral_rate else "")
             + (f", strain feedback EI G/(s+a) with EI = {law.EI:.4g} N m², G = {law.strain_gain:.4g} 1/s, "
                f"a = {law.strain_corner:.4g} rad/s" if law.strain_gain else ""),
             f"plant: rig {cfg.rig!r} link (EI = {link.EI:.4g}, {link.segments} segments), "
             + (f"motor {rig.actuator} (back-EMF compensated)" if motor is not None else "torque source")
             + f", hub friction {friction:g} N m s/rad"
             + ("" if cfg.plant.name == "sim" else f" (the simulator's model of the rig; plant {cfg.plant.name!r}'s "
                "latency only as the filter models it)")
             + f"; estimator: {est}; sampled at {cfg.run.rate_hz:g} Hz, broken at the plant input"]
    return open_loop(link, MotorDrive(motor), friction, law, cfg.run.rate_hz, kalman), lines


def format_margins(m) -> list[str]:
    gm = "inf (no -180 deg crossing below Nyquist with |L| < 1)" if not math.isfinite(m.gain_margin_db) else \
        f"{m.gain_margin_db:+.2f} dB at {m.phase_crossover_hz:.4g} Hz"
    pm = "inf (|L| never crosses 1)" if not math.isfinite(m.phase_margin_deg) else \
        f"{m.phase_margin_deg:.2f} deg at {m.gain_crossover_hz:.4g} Hz"
    dm = "inf" if not math.isfinite(m.delay_margin_s) else \
        f"{1e3 * m.delay_margin_s:.3g} ms = {m.delay_margin_periods:.3g} loop periods"
    if math.isfinite(m.gain_margin_low_db):
        gm += f"; {m.gain_margin_low_db:+.2f} dB at {m.phase_crossover_low_hz:.4g} Hz (gain reduction)"
    return [f"gain margin   {gm}", f"phase margin  {pm}", f"delay margin  {dm}",
            f"closed loop   {'stable' if m.closed_loop_stable else 'UNSTABLE'} "
            f"(largest pole |z| = {m.max_closed_loop_pole:.6f})"]


def main(a) -> int:
    from ...control.margins import margins

    options.take_old_config(a, "margins")
    if a.config is None:
        raise ConfigError("margins needs a run config: --config FILE|PRESET (e.g. --config rotflex)")

    try:
        check_gains.run(argparse.Namespace(config=a.config, old_config=None, controller=a.controller))
    except ConfigError as e:      # check-gains builds the config's own plant: a driver may need its device
        print(f"check-gains: the Lyapunov conditions were not checked: {e}")
    print()
    ol, lines = loop_of_config(a.config, a.controller)
    m = margins(ol)
    for line in lines + format_margins(m):
        print(line)
    return 0 if m.closed_loop_stable else 1
