"""Calibrate a serial rig: encoder zero and direction, gauge offset and gain.

`rtctl calibrate --plant serial --port PORT` writes the calibration file the
serial plant reads (`plant.calibration = "auto"`: serial-RIG.toml in the
calibration directory), in the Quanser driver's format ([calibration] with
encoder_zero_counts, strain_offset_v, strain_tip_m_per_volt).  Steps:

1. rest: N samples, amplifier disabled, link still.  The raw encoder count
   here is theta = 0 (used with `plant.zero_encoder_at_open = false`); the
   gauge mean is its offset.  A moving hub or a noisy gauge is refused.
2. gain: the operator holds the tip still at a known deflection (mm, typed
   in or `--tip-mm`); tip_m_per_volt = tip / (v - offset).  Its sign is the
   gauge's sign against PROTOCOL.md's convention (positive tip = the way
   positive hub rotation turns it).
3. direction: a small positive command (`--motor-check` volts, 0.3 s) must
   turn the hub the way the encoder counts up (PROTOCOL.md §3.1); else the
   encoder sign to set is named.  Then COMMAND 0, disabled.

Non-interactive (`--yes`): no Enter is awaited and the tip comes from
`--tip-mm` (or `--skip-gain`); `rtctl emulate` plays the operator on SIGUSR2.
"""

from __future__ import annotations

import datetime
import math
import sys
import time
from pathlib import Path

import numpy as np

from drivers.calibration import Calibration, write_calibration
from rtctl.core.errors import ConfigError, PlantError

from .plant import SerialPlant, default_calibration_path, load_config

MAX_REST_STD_V = 0.02         # gauge noise above this at rest: the link is moving
DEFAULT_CHECK_V = 0.5         # the direction check's command [V]
CALIBRATE_STALE_MS = 500.0    # plant.stale_ms while calibrating


class Operator:
    """The person at the rig: prompts on stdout, answers from stdin (a pipe works);
    `hold_tip` is where a test's emulated operator acts (None = a person does).
    `plant` (set by calibrate) is told when a prompt ends, so the time the person
    took does not count as a stalled device."""

    def __init__(self, interactive: bool, hold_tip=None) -> None:
        self.interactive = interactive
        self.hold = hold_tip
        self.plant: SerialPlant | None = None

    def _resumed(self) -> None:
        if self.plant is not None:
            self.plant.host_resumed()

    def say(self, text: str) -> None:
        print(text, flush=True)

    def wait(self, prompt: str) -> None:
        if not self.interactive:
            self.say(prompt)
            return
        try:
            input(f"{prompt} — press Enter when ready (Ctrl-C aborts) ")
        except EOFError:
            raise ConfigError("no operator input on stdin; rerun with --yes and --tip-mm") from None
        self._resumed()

    def ask_tip_mm(self) -> float:
        if not self.interactive:
            raise ConfigError("the gain step needs --tip-mm (a known tip deflection) or --skip-gain")
        try:
            tip_mm = float(input("Step 2/3: tip deflection you will hold, in mm (e.g. 20): "))
        except (EOFError, ValueError):
            raise ConfigError("no valid tip deflection given; type a number of mm or use --tip-mm MM") from None
        self._resumed()
        return tip_mm

    def hold_tip(self, tip_m: float | None) -> None:
        if self.hold is not None:
            self.hold(tip_m)


class Ticker:
    """Host pacing of the POLLs: sleep to each period on the wall clock, or not at
    all (an in-process device in simulated time)."""

    def __init__(self, rate_hz: float, wall_clock: bool = True) -> None:
        self.period = 1.0 / rate_hz
        self.wall_clock = wall_clock
        self._next = time.perf_counter()

    def wait(self) -> None:
        if self.wall_clock:
            self._next = max(self._next + self.period, time.perf_counter())
            time.sleep(max(0.0, self._next - time.perf_counter()))


def _collect(plant: SerialPlant, tick: Ticker, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n samples with the output disabled: (theta, strain volts, raw encoder counts)."""
    theta, strain, counts = np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)
    for i in range(n):
        tick.wait()
        m = plant.read()
        if plant.stop_reason:
            raise PlantError(f"calibration stopped: {plant.stop_reason}")
        theta[i], strain[i], counts[i] = m.theta, m.strain_v, plant.encoder_count
    return theta, strain, counts


def calibrate(plant: SerialPlant, op: Operator, *, samples: int, rate_hz: float, tip_mm: float | None,
              skip_gain: bool, check_volts: float, wall_clock: bool = True) -> Calibration:
    """Run the procedure on an unopened SerialPlant.

    Args:
        plant: the plant (its config names the port and the rig).
        op: the operator (prompts, answers, an emulated hand).
        samples: samples per step; rate_hz: their rate (host-paced POLLs).
        tip_mm: the held tip deflection [mm], None = ask the operator.
        skip_gain: keep the gain of the next source (device, rig file).
        check_volts: the direction check's command [V], 0.2..2.
        wall_clock: pace the POLLs at rate_hz (False: an in-process device in simulated time).
    Returns:
        The Calibration to write.
    """
    if samples < 20:
        raise ConfigError(f"--samples {samples} is too few; use at least 20")
    if not 0.2 <= check_volts <= 2.0:
        raise ConfigError(f"--motor-check {check_volts:g} V is out of range; use 0.2 to 2 V")
    if tip_mm is not None:
        _check_tip_mm(tip_mm)
    if not skip_gain and tip_mm is None and not op.interactive:
        raise ConfigError("the gain step needs --tip-mm (a known tip deflection) or --skip-gain")
    plant.open(rate_hz, "realtime")
    op.plant = plant
    tick = Ticker(rate_hz, wall_clock)
    with plant:
        op.wait("Step 1/3: let the link hang still (the amplifier is disabled)")
        theta, strain, counts = _collect(plant, tick, samples)
        step = 2 * math.pi / (plant.cfg.counts_per_rev or plant.info.counts_per_rev)
        if np.ptp(theta) > 2 * step:
            raise PlantError(f"the hub is moving ({np.ptp(theta):.4f} rad during the rest step); let the link "
                             "settle and retry")
        offset, std = float(np.mean(strain)), float(np.std(strain))
        if std > MAX_REST_STD_V:
            raise PlantError(f"the link is moving: gauge std {std:.4f} V > {MAX_REST_STD_V:g} V at rest; let it "
                             "settle (or damp it by hand) and retry")
        cal = {"rig": f"serial-{plant.cfg.rig}", "samples": samples,
               "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               "encoder_zero_counts": int(np.median(counts)), "strain_offset_v": offset,
               "strain_offset_std_v": std}
        op.say(f"encoder zero {cal['encoder_zero_counts']} counts; gauge offset {offset:+.5f} V "
               f"(std {std:.5f} V over {samples} samples)")
        if not skip_gain:
            cal["strain_tip_m_per_volt"] = _gain(plant, tick, op, offset, std, samples, tip_mm)
        _direction(plant, tick, op, check_volts, rate_hz)
    return Calibration(**cal)


def _check_tip_mm(tip_mm: float) -> None:
    if not (math.isfinite(tip_mm) and 2.0 <= abs(tip_mm) <= 100.0):
        raise ConfigError(f"tip deflection {tip_mm:g} mm is out of range; use 2 to 100 mm (about 20 is typical)")


def _gain(plant: SerialPlant, tick: Ticker, op: Operator, offset: float, std: float, samples: int, tip_mm) -> float:
    if tip_mm is None:
        tip_mm = op.ask_tip_mm()
        _check_tip_mm(tip_mm)
    op.wait(f"Step 2/3: deflect the tip by {tip_mm:g} mm (positive = the way positive hub rotation turns "
            "it) and hold it still")
    op.hold_tip(tip_mm * 1e-3)
    _, held, _ = _collect(plant, tick, samples)
    op.hold_tip(None)
    dv, held_std = float(np.mean(held)) - offset, float(np.std(held))
    if abs(dv) < 10.0 * max(std, held_std, 1e-6):
        raise PlantError(f"the gauge changed only {dv:+.5f} V for {tip_mm:g} mm (noise {held_std:.5f} V); check "
                         "its wiring and amplifier and hold the tip steadier")
    gain = tip_mm * 1e-3 / dv
    sign = "" if gain > 0 else ("; the gauge reads NEGATIVE for a positive tip (its bridge is reversed against "
                                "PROTOCOL.md): the calibration carries the sign")
    op.say(f"gauge gain {gain:.6g} m of tip per V ({dv:+.5f} V for {tip_mm:g} mm, noise {held_std:.5f} V){sign}")
    return gain


def _direction(plant: SerialPlant, tick: Ticker, op: Operator, volts: float, rate_hz: float) -> None:
    """+volts for 0.3 s, then 0 and disabled: the count must go up (PROTOCOL.md §3.1).
    A reversed sign would make every feedback loop positive feedback."""
    op.wait(f"Step 3/3: the hub will turn briefly ({volts:g} V for 0.3 s); keep hands clear")
    torque = plant.motor.torque_for_volts(volts, 0.0)
    theta0 = plant.read().theta
    theta = theta0
    for _ in range(max(2, int(0.3 * rate_hz))):
        plant.write(torque)
        plant.heartbeat()
        tick.wait()
        theta = plant.read().theta
        if plant.stop_reason:
            raise PlantError(f"calibration stopped: {plant.stop_reason}")
    plant.safe_stop()
    moved = theta - theta0
    step = 2 * math.pi / (plant.cfg.counts_per_rev or plant.info.counts_per_rev)
    if abs(moved) < 3 * step:
        raise PlantError(f"the hub did not move ({moved:+.4f} rad) with {volts:g} V: check the amplifier power, "
                         "its enable and the motor cable")
    if moved < 0:
        raise PlantError(f"a positive command turned the hub NEGATIVE ({moved:+.3f} rad): the encoder counts "
                         f"against the motor; set plant.encoder_sign = {-plant.cfg.encoder_sign} (or swap "
                         "the encoder's A/B) and re-run calibrate")
    op.say(f"direction check passed: +{volts:g} V turned the hub {moved:+.3f} rad (the count went up)")


def run_calibrate(args) -> int:
    """`rtctl calibrate --plant serial`: the procedure, then the file."""
    # no control loop to feed: a stale limit for a loaded host, not for a 500 Hz loop
    options = {"port": args.port or "", "calibration": "none", "stale_ms": CALIBRATE_STALE_MS}
    if args.rig:
        options["rig"] = args.rig
    plant = SerialPlant(load_config(options))
    if not args.rig:                                    # the rig the device names, else the default
        rig = plant.identify()
        if rig:
            plant = SerialPlant(load_config({**options, "rig": rig}))
    op = Operator(interactive=not args.yes and sys.stdin is not None)
    cal = calibrate(plant, op, samples=args.samples, rate_hz=args.rate, tip_mm=args.tip_mm,
                    skip_gain=args.skip_gain, check_volts=args.motor_check or DEFAULT_CHECK_V)
    out = Path(args.out) if args.out else default_calibration_path(plant.cfg.rig)
    write_calibration(out, cal)
    print(f"calibration for {cal.rig} written to {out}")
    return 0
