"""Calibrate a Quanser rig: zero, strain offset at rest, strain gain, calibration file.

`rtctl calibrate --rig PROFILE` zeroes the hub angle, measures the
strain-gauge offset at rest, guides a strain gain check and writes a
calibration file that the rig's profile then reads.

The amplifier stays DISABLED for the whole procedure (the plant is opened
with `enable_amplifier=False`); 0 V is written every tick so the watchdog
stays fed.  Steps:

1. rest: N samples with the link still.  The encoder is zeroed here (the
   rest position is theta = 0); the potentiometer volts at rest become its
   offset; the strain-gauge mean is its offset.  A strain std above
   `strain.max_offset_std_v` (or an encoder that moves) means the link is
   moving: refuse, settle, retry.
2. potentiometer sign (rigs with both sensors, interactive): the operator
   turns the hub by hand; encoder and pot must agree in sign.
3. gain: the operator deflects the tip by a known amount (`--tip-mm`) and
   holds it; tip_m_per_volt = tip / (v - offset).

For a `fake-*` profile the operator is simulated (the fake's hooks hold the
tip and turn the hub), so the whole command runs in CI.
"""

from __future__ import annotations

import datetime
import math
import sys
from pathlib import Path

import numpy as np

from rtctl.core.errors import ConfigError, PlantError

from ..calibration import Calibration, default_calibration_path, write_calibration


class _Operator:
    """Talks to the person at the rig, or plays them on a fake card."""

    def __init__(self, plant, interactive: bool):
        self.plant = plant
        self.interactive = interactive
        hil = plant.hil
        self.fake = hil.board() if getattr(hil, "IS_FAKE", False) else None

    def say(self, text: str) -> None:
        print(text, flush=True)

    def wait(self, prompt: str) -> None:
        if self.interactive:
            try:
                input(f"{prompt} — press Enter when ready (Ctrl-C aborts) ")
            except EOFError:
                raise ConfigError("no operator input on stdin; rerun with --yes and --tip-mm") from None
        else:
            self.say(prompt)

    def hold_tip(self, tip_m: float | None) -> None:
        if self.fake is not None:
            self.fake.operator_hold_tip(tip_m)

    def turn_hub(self, rad: float) -> None:
        if self.fake is not None:
            self.fake.operator_turn_hub(rad)


def _collect(plant, n: int) -> dict[str, np.ndarray]:
    """n ticks at 0 V: hub angle, aux angle, strain volts, raw pot volts."""
    out = {k: np.empty(n) for k in ("theta", "theta_aux", "strain_v", "pot_v")}
    pot_idx = plant._pot_idx
    for i in range(n):
        m = plant.read()
        plant.write_zero()
        plant.heartbeat()
        if plant.stop_reason:
            raise PlantError(f"calibration stopped: {plant.stop_reason}")
        out["theta"][i] = m.theta
        out["theta_aux"][i] = m.theta_aux
        out["strain_v"][i] = m.strain_v
        out["pot_v"][i] = plant._ai[pot_idx] if pot_idx >= 0 else math.nan
    return out


def calibrate(plant, *, samples: int, rate_hz: float, tip_mm: float | None, skip_gain: bool,
              interactive: bool, motor_check: float = 0.0) -> Calibration:
    """Run the procedure on an (unopened) QuanserPlant; return the calibration."""
    if samples < 20:
        raise ConfigError(f"--samples {samples} is too few; use at least 20")
    prof = plant.profile
    if prof.strain.channel >= 0 and not skip_gain and tip_mm is None and not interactive:
        raise ConfigError("the gain check needs --tip-mm (a known tip deflection) or --skip-gain")
    info = plant.describe()
    pacing = "lockstep" if "lockstep" in info.pacing else info.pacing[0]
    plant.enable_amplifier = False
    plant.open(rate_hz, pacing)
    with plant:
        op = _Operator(plant, interactive)
        if op.fake is not None:
            op.say(f"(rig {prof.name} is the FAKE card: a simulated operator does the manual steps)")
        op.wait("Step 1/3: let the link hang still (amplifier is disabled)")
        rest = _collect(plant, samples)
        enc_moved = np.ptp(rest["theta"]) if prof.hub.encoder_channel >= 0 else 0.0
        if prof.hub.source == "encoder" and enc_moved > 4 * math.pi / prof.hub.counts_per_rev:
            raise PlantError(f"the hub is moving ({enc_moved:.4f} rad during the rest step); let the link "
                             "settle, hold the hub still and retry")
        cal = {"rig": prof.name, "created": datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds"), "samples": samples, "encoder_zero_counts": int(plant._enc[0]) if
            (len(plant._enc) and not prof.hub.zero_encoder_at_open) else 0}
        if prof.hub.pot_channel >= 0:
            cal["pot_offset_v"] = float(np.mean(rest["pot_v"]))
        offset = std = None
        if prof.strain.channel >= 0:
            offset, std = float(np.mean(rest["strain_v"])), float(np.std(rest["strain_v"]))
            if std > prof.strain.max_offset_std_v:
                raise PlantError(f"the link is moving: strain-gauge std {std:.4f} V > "
                                 f"strain.max_offset_std_v = {prof.strain.max_offset_std_v:g} V; let it settle "
                                 "(or damp it by hand) and retry")
            cal["strain_offset_v"], cal["strain_offset_std_v"] = offset, std
            op.say(f"strain offset {offset:+.5f} V (std {std:.5f} V over {samples} samples)")
        if prof.hub.pot_channel >= 0 and prof.hub.encoder_channel >= 0:
            _check_pot_sign(plant, op, cal["pot_offset_v"], samples)
        if prof.strain.channel >= 0 and not skip_gain:
            cal["strain_tip_m_per_volt"] = _gain_check(plant, op, offset, std, samples, tip_mm)
        op.hold_tip(None)
        if motor_check:
            _motor_check(plant, op, motor_check)
    return Calibration(**cal)


def _motor_check(plant, op: _Operator, volts: float) -> None:
    """+V for 0.3 s, then 0 V: the hub must turn the positive encoder way.
    A reversed sign would make every feedback loop positive feedback."""
    if not (0.2 <= volts <= 2.0):
        raise ConfigError(f"--motor-check {volts:g} V is out of range; use 0.2 to 2 V")
    op.wait(f"Motor check: the hub will turn briefly ({volts:g} V for 0.3 s); keep hands clear")
    plant._hil_call("enabling the amplifier", plant._set_enable, True)
    n = max(2, int(0.3 * plant.rate_hz))
    m = plant.read()
    theta0 = m.theta
    a = plant._applied
    for _ in range(n):
        plant._ao[0] = volts
        plant._hil_call("writing the check voltage", plant.card.write_analog, plant._ao_ch, 1, plant._ao)
        plant.heartbeat()
        m = plant.read()
    plant.write_zero()
    plant._hil_call("disabling the amplifier", plant._set_enable, False)
    a.volts = 0.0
    moved = m.theta - theta0
    step = 2 * math.pi / plant.profile.hub.counts_per_rev
    if abs(moved) < 3 * step:
        raise PlantError(f"the hub did not move ({moved:+.4f} rad) with {volts:g} V: check the amplifier "
                         "power, its enable and gain, and the motor cable")
    if moved < 0:
        raise PlantError(f"positive volts turned the hub NEGATIVE ({moved:+.3f} rad): the encoder and motor "
                         "signs disagree; set hub.encoder_sign = "
                         f"{-plant.profile.hub.encoder_sign} in the rig profile (and re-run calibrate)")
    op.say(f"motor check passed: +{volts:g} V turned the hub {moved:+.3f} rad")


def _check_pot_sign(plant, op: _Operator, pot_offset_v: float, samples: int) -> None:
    h = plant.profile.hub
    if not (op.interactive or op.fake is not None):
        op.say("Step 2/3: potentiometer sign not checked (needs an operator; rerun without --yes)")
        return
    op.wait("Step 2/3: turn the hub by hand about +30 degrees (positive encoder direction) and hold it")
    op.turn_hub(math.radians(30.0))
    turned = _collect(plant, max(20, samples // 4))
    enc = float(np.mean(turned["theta"] if h.source == "encoder" else turned["theta_aux"]))
    pot = (float(np.mean(turned["pot_v"])) - pot_offset_v) * h.pot_rad_per_volt
    op.turn_hub(math.radians(-30.0))
    if abs(enc) < math.radians(5.0):
        raise PlantError(f"the hub turned only {math.degrees(enc):.1f} degrees; turn it about 30 and retry")
    if enc * pot < 0:
        raise PlantError(f"the potentiometer reads the opposite sign of the encoder ({enc:+.3f} vs {pot:+.3f} "
                         f"rad); set hub.pot_rad_per_volt = {-h.pot_rad_per_volt:+g} in the rig profile")
    if abs(pot - enc) > h.cross_check_rad:
        raise PlantError(f"potentiometer {pot:+.3f} rad vs encoder {enc:+.3f} rad differ by more than "
                         f"hub.cross_check_rad; check hub.pot_rad_per_volt ({h.pot_rad_per_volt:g})")
    op.say(f"potentiometer agrees with the encoder: {pot:+.3f} vs {enc:+.3f} rad")


def _gain_check(plant, op: _Operator, offset: float, std: float, samples: int, tip_mm) -> float:
    if tip_mm is None:
        if not op.interactive:
            raise ConfigError("the gain check needs --tip-mm (a known tip deflection) or --skip-gain")
        try:
            tip_mm = float(input("Step 3/3: tip deflection you will hold, in mm (e.g. 20): "))
        except (EOFError, ValueError):
            raise ConfigError("no valid tip deflection given; use --tip-mm MM") from None
    if not (math.isfinite(tip_mm) and 2.0 <= abs(tip_mm) <= 100.0):
        raise ConfigError(f"--tip-mm {tip_mm:g} is out of range; use 2 to 100 mm (about 20 mm is typical)")
    tip_m = tip_mm / 1000.0
    op.wait(f"Step 3/3: deflect the tip by {tip_mm:g} mm (positive = direction of positive hub rotation) "
            "and hold it there")
    op.hold_tip(tip_m)
    held = _collect(plant, samples)
    op.hold_tip(None)
    dv = float(np.mean(held["strain_v"])) - offset
    held_std = float(np.std(held["strain_v"]))
    if abs(dv) < 10.0 * max(std, held_std, 1e-6):
        raise PlantError(f"the strain gauge changed only {dv:+.5f} V for {tip_mm:g} mm (noise {held_std:.5f} V); "
                         "check its wiring/amplifier and hold the tip steadier")
    gain = tip_m / dv
    op.say(f"strain gain {gain:.6g} m/V ({dv:+.5f} V for {tip_mm:g} mm, noise {held_std:.5f} V)")
    return gain


def run_calibrate(args) -> int:
    from .plant import create_plant

    plant = create_plant({"rig": args.rig, "port": args.port, "calibration": "none"})
    interactive = not args.yes and sys.stdin is not None and sys.stdin.isatty()
    cal = calibrate(plant, samples=args.samples, rate_hz=args.rate, tip_mm=args.tip_mm,
                    skip_gain=args.skip_gain, interactive=interactive, motor_check=args.motor_check)
    out = Path(args.out) if args.out else default_calibration_path(plant.profile.name)
    write_calibration(out, cal)
    print(f"calibration for {cal.rig} written to {out}")
    return 0
