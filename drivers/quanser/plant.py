"""`QuanserPlant`: the rotary flexible link on a Quanser HIL card.

The Quanser Python HIL API (`quanser.hardware`) ships with the Quanser SDK,
not PyPI, so it is imported lazily inside `open()`; a fake of the same API
(`drivers.quanser.fake_hil`, a test double) is used for `fake-*` profiles or
when a `hil_module` is injected.

Per tick: `read()` blocks in `task_read` on the card's hardware clock
("hardware" pacing, the default on a rig) or samples immediately ("realtime"
pacing); `write(tau)` turns hub torque into motor volts through the motor
model with back-EMF compensation from the measured speed, clips at the
profile's limit and writes them; `heartbeat()` reloads the card's watchdog.

Every exit path ends in `safe_stop()` (0 V, amplifier disabled, LED red,
task stopped and deleted, watchdog stopped) and `close()` (card closed):
the `with` block, `close()`, an atexit hook, and SIGTERM (turned into
SystemExit when nobody else handles it).  `safe_stop()` never raises; what it
did and why is in `shutdown_log` and printed as one line on stderr.
"""

from __future__ import annotations

import atexit
import importlib
import math
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from rtctl.core.errors import ConfigError, PlantError
from rtctl.core.plant import Applied, Measurement, Plant, PlantInfo, StrainCalibration, pacing_mode

from ..calibration import Calibration, default_calibration_path, load_calibration
from .profiles import Profile, apply_calibration, load_profile

SDK_MODULE = "quanser.hardware"
SDK_HINT = ("the Quanser HIL SDK is not on PyPI; install its Python wheel in this environment — "
            "Windows: pip install the .whl from %QUARC_DIR%\\python (or the Quanser SDK's python "
            "folder); Linux: sudo apt install python3-quanser-apis from Quanser's SDK repository and "
            "use a venv made with --system-site-packages (docs/quanser.md)")
TASK_SAMPLES = int(np.iinfo(np.int32).max)   # "until task_stop": 2^31-1 samples (24 days at 1 kHz);
                                             # -1 does not fit the C t_uint32 the wrapper passes
_U32, _F64, _I32, _I8 = np.uint32, np.float64, np.int32, np.int8
_TWO_PI = 2.0 * math.pi


def load_hil_module():
    """Import Quanser's `quanser.hardware`, or raise one PlantError line saying how to install it."""
    try:
        return importlib.import_module(SDK_MODULE)
    except ImportError as e:
        raise PlantError(f"cannot import {SDK_MODULE} ({e}); {SDK_HINT}") from None


def hil_error_text(e: BaseException) -> str:
    """The SDK's own message for a HILError (its str() is empty), one line."""
    try:
        msg = str(e.get_error_message()).strip()
    except Exception:
        msg = ""
    code = getattr(e, "error_code", None)
    text = msg or str(e).strip() or type(e).__name__
    return " ".join(f"{text} (Quanser error {code})".split()) if code is not None else " ".join(text.split())


def _chan(values) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(list(values), dtype=_U32))


class _Differentiator:
    """Filtered differentiator A s/(s + A), Tustin-discretised (Quanser practice)."""

    def __init__(self, a_rad_s: float):
        self.a = float(a_rad_s)
        self.reset(0.0)

    def reset(self, x: float) -> None:
        self.x_prev, self.y = x, 0.0

    def update(self, x: float, dt: float) -> float:
        if dt > 0.0:
            k = self.a * dt
            self.y = (2.0 * self.a * (x - self.x_prev) + (2.0 - k) * self.y) / (2.0 + k)
        self.x_prev = x
        return self.y


class QuanserPlant(Plant):
    name = "quanser"

    def __init__(self, profile: Profile, *, hil_module=None, calibration: Calibration | None = None,
                 calibration_path: str = "", state_file: str = "", enable_amplifier: bool = True):
        super().__init__()
        self.enable_amplifier = enable_amplifier   # False: sensors only (calibration)
        self.nominal_profile = profile
        self.calibration = calibration
        self.calibration_path = calibration_path
        self.profile = apply_calibration(profile, calibration) if calibration else profile
        self.motor = self.profile.motor.params()
        self._hil_injected = hil_module
        self.hil = None
        self.state_file = state_file
        self.card = None
        self.task = None
        self.shutdown_log: list[str] = []
        self.exit_reason: str | None = None
        self._stopped = True
        self._lock = threading.RLock()
        self._meas = Measurement()
        self._applied = Applied()
        self._prev_sigterm = None
        self._enabled = False
        self._watchdog_on = False
        self._watchdog_armed = False
        self._started = False
        self.notes: list[str] = []
        self._preallocate()

    # -- static description ----------------------------------------------------
    def describe(self) -> PlantInfo:
        p = self.profile
        sensors = ["theta"]
        if p.strain.channel >= 0:
            sensors.append("strain_v")
        if p.speed.tach_channel >= 0:
            sensors.append("theta_dot")
        if p.current.channel >= 0:
            sensors.append("current_a")
        if p.hub.pot_channel >= 0 and p.hub.encoder_channel >= 0:
            sensors.append("theta_aux")
        default = pacing_mode(p.pacing.default)
        pacing = [default] + [m for m in ("hardware", "realtime") if m != default]
        if p.card.provider == "fake":
            pacing.append("lockstep")          # the fake's virtual clock (tests only)
        curv = p.strain.tip_m_per_volt / p.strain.tip_per_curvature
        kind = "quanser-fake" if p.card.provider == "fake" else "quanser"
        notes = [p.notes] if p.notes else []
        if p.card.provider == "fake":
            notes.append("TEST DOUBLE: drivers.quanser.fake_hil, no hardware")
        if p.strain.channel >= 0 and p.strain.tip_m_per_volt == 0.0:
            notes.append("strain gauge uncalibrated: run `rtctl calibrate`")
        notes += self.notes
        return PlantInfo(
            name=f"quanser:{p.name}", kind=kind, sensors=tuple(sensors),
            torque_limit_nm=self.motor.stall_torque(), volt_limit_v=self.motor.volt_limit,
            rates_hz=(p.pacing.rate_min_hz, p.pacing.rate_max_hz), pacing=tuple(pacing),
            strain=StrainCalibration(curvature_per_volt=curv, offset_v=p.strain.offset_v,
                                     tip_per_curvature=p.strain.tip_per_curvature),
            link_length_m=p.link_length_m, notes="; ".join(notes))

    # -- buffers: exact dtypes, allocated once ---------------------------------
    def _preallocate(self) -> None:
        p = self.profile
        self._enc_idx = 0 if p.hub.encoder_channel >= 0 else -1
        ai = []
        self._cur_idx = self._strain_idx = self._pot_idx = -1
        for attr, ch in (("_cur_idx", p.current.channel), ("_strain_idx", p.strain.channel),
                         ("_pot_idx", p.hub.pot_channel)):
            if ch >= 0:
                setattr(self, attr, len(ai))
                ai.append(ch)
        self._ai_ch = _chan(ai)
        self._enc_ch = _chan([p.hub.encoder_channel] if p.hub.encoder_channel >= 0 else [])
        self._di_ch = _chan(p.outputs.fault_lines)
        self._oth_ch = _chan([p.speed.tach_channel] if p.speed.tach_channel >= 0 else [])
        self._ai = np.zeros(len(ai), _F64)
        self._enc = np.zeros(len(self._enc_ch), _I32)
        self._di = np.zeros(len(self._di_ch), _I8)
        self._oth = np.zeros(len(self._oth_ch), _F64)
        self._ao_ch = _chan([p.outputs.motor_channel])
        self._ao = np.zeros(1, _F64)
        self._en_ch = _chan([p.outputs.enable_channel] if p.outputs.enable_channel >= 0 else [])
        self._en = np.zeros(len(self._en_ch), _I8)
        self._wd_dig_ch = _chan(dict.fromkeys(list(self._en_ch) + list(p.watchdog.digital_channels)))
        self._led_ch = _chan(p.outputs.led_channels)
        self._led = np.zeros(len(self._led_ch), _F64)
        self._enc_set = np.zeros(len(self._enc_ch), _I32)
        # The API takes None (with a count of 0) for an unused channel group.
        self._task_ch = [a if len(a) else None for a in (self._ai_ch, self._enc_ch, self._di_ch, self._oth_ch)]
        self._task_buf = [a if len(a) else None for a in (self._ai, self._enc, self._di, self._oth)]

    # -- lifecycle -------------------------------------------------------------
    def _load_hil(self, virtual_clock: bool):
        if self._hil_injected is not None:
            return self._hil_injected
        if self.profile.card.provider == "fake":
            from . import fake_hil
            return fake_hil.module_for_profile(self.profile, virtual_clock=virtual_clock,
                                               state_file=self.state_file)
        return load_hil_module()

    def _hil_call(self, what: str, fn, *args):
        try:
            return fn(*args)
        except self.hil.HILError as e:
            raise PlantError(f"Quanser {self.profile.card.type}: {what} failed: {hil_error_text(e)}") from None

    def _open(self, rate_hz: float, pacing: str) -> None:
        p = self.profile
        info = self.describe()
        if pacing not in info.pacing:
            raise ConfigError(f"pacing {pacing!r} is not available for rig {p.name}; use one of "
                              f"{', '.join(info.pacing)}")
        if not p.pacing.rate_min_hz <= rate_hz <= p.pacing.rate_max_hz:
            raise ConfigError(f"run.rate_hz = {rate_hz:g} is outside {p.pacing.rate_min_hz:g}-"
                              f"{p.pacing.rate_max_hz:g} Hz for rig {p.name} (profile pacing.rate_*_hz)")
        if p.watchdog.enabled and p.watchdog.timeout_s < 2.0 / rate_hz:
            raise ConfigError(f"watchdog.timeout_s = {p.watchdog.timeout_s:g} is shorter than two periods at "
                              f"{rate_hz:g} Hz; raise it in the rig profile")
        if p.card.provider == "sdk":
            plat = "windows" if sys.platform == "win32" else "linux"
            if plat not in p.card.platforms:
                raise PlantError(f"card {p.card.type} is supported by Quanser's "
                                 f"{'/'.join(p.card.platforms)} SDK only, not on {plat}; run rtctl on "
                                 "the rig's Windows PC (docs/quanser.md)")
        self.rate_hz, self.period = float(rate_hz), 1.0 / rate_hz
        self.pacing = pacing
        self.hil = self._load_hil(virtual_clock=(pacing == "lockstep"))
        self.shutdown_log, self.exit_reason, self._stop_reason, self.notes = [], None, None, []
        card = self.hil.HIL()
        ident = p.card.resolved_identifier()
        try:
            card.open(p.card.type, ident)
        except self.hil.HILError as e:
            where = "Quanser Interactive Labs running with the virtual QUBE on that port" if "tcpip" in ident \
                else f"the {p.card.type} connected by USB, powered, and not open in QUARC or another program"
            raise PlantError(f"cannot open Quanser card {p.card.type} {ident!r}: {hil_error_text(e)}; "
                             f"is {where}?") from None
        self.card = card
        self._stopped = False
        try:
            self._configure()
        except BaseException as e:
            self.exit_reason = f"open failed: {_describe_exc(type(e), e)}"
            self.safe_stop()
            self._close()
            if isinstance(e, self.hil.HILError):
                raise PlantError(f"Quanser {p.card.type}: configuring the card failed: {hil_error_text(e)}") \
                    from None
            raise
        self._install_exit_hooks()

    def _configure(self) -> None:
        p, card = self.profile, self.card
        # Outputs to a known safe state before anything else.
        self._hil_call("zeroing the motor output", card.write_analog, self._ao_ch, 1, self._ao)
        self._set_enable(False)
        if p.outputs.set_digital_directions and len(self._en_ch):
            self._hil_call("setting the enable line as output", card.set_digital_directions,
                           None, 0, self._en_ch, len(self._en_ch))
        self._zero_sensors()
        self._arm_watchdog()
        if self.pacing in ("hardware", "lockstep"):
            self._create_task()
        self._seq = -1
        self._t_prev = None
        self._diff = _Differentiator(p.speed.filter_rad_s)
        self._omega = 0.0
        self._first = True
        self._started = False

    def _start(self) -> None:
        """At the first read, not at open: the loop may spend a while setting up
        (record directory, telemetry, mlockall) and neither the watchdog nor the
        sample clock should run — nor the amplifier be on — before it ticks."""
        p, card = self.profile, self.card
        if self._watchdog_armed:
            self._hil_call("starting the watchdog", card.watchdog_start, float(p.watchdog.timeout_s))
            self._watchdog_on = True
        if self.task is not None:
            clock = getattr(self.hil.Clock, p.pacing.clock)
            self._hil_call(f"starting the reader task at {self.rate_hz:g} Hz on {p.pacing.clock}",
                           card.task_start, self.task, clock, self.rate_hz, TASK_SAMPLES)
            self._overflows = 0
        self._t0 = time.monotonic()
        self._set_enable(self.enable_amplifier)
        self._set_led(p.outputs.led_running)
        self._started = True

    def _zero_sensors(self) -> None:
        p = self.profile
        self._enc_zero = 0
        if len(self._enc_ch):
            if p.hub.zero_encoder_at_open:
                self._enc_set[:] = 0
                self._hil_call("zeroing the encoder", self.card.set_encoder_counts,
                               self._enc_ch, len(self._enc_ch), self._enc_set)
            elif self.calibration is not None:
                self._enc_zero = self.calibration.encoder_zero_counts

    def _arm_watchdog(self) -> None:
        w, card = self.profile.watchdog, self.card
        self._watchdog_armed = False
        if not w.enabled:
            self.notes.append("watchdog disabled in the profile")
            return
        analog_safe = digital_safe = False
        if w.analog_expiration:
            try:
                card.watchdog_set_analog_expiration_state(self._ao_ch, 1, np.zeros(1, _F64))
                analog_safe = True
            except self.hil.HILError as e:
                if w.require_analog_expiration:
                    raise PlantError(f"card {self.profile.card.type} cannot set the motor output to 0 V on "
                                     f"watchdog expiry ({hil_error_text(e)}) and the profile requires it") \
                        from None
                self.notes.append("card keeps the analog output on watchdog expiry; the amplifier "
                                  "enable line is the watchdog's safe state")
        if len(self._wd_dig_ch):
            ds = self.hil.DigitalState
            state = ds.TRISTATE if w.digital_expiration_state == "tristate" else (
                ds.LOW if self.profile.outputs.enable_active_high else ds.HIGH)
            try:
                card.watchdog_set_digital_expiration_state(self._wd_dig_ch, len(self._wd_dig_ch),
                                                           np.full(len(self._wd_dig_ch), state, _I32))
                digital_safe = len(self._en_ch) > 0
            except self.hil.HILError as e:
                self.notes.append(f"card refused the digital watchdog expiration state ({hil_error_text(e)})")
        if not (analog_safe or digital_safe):
            raise PlantError(f"card {self.profile.card.type} accepts no watchdog safe state (neither 0 V on "
                             "the motor output nor the amplifier enable line): a stalled loop would keep "
                             "driving the motor; check the profile's [watchdog] and [outputs] settings")
        if len(self._led_ch):
            try:
                card.watchdog_set_other_expiration_state(
                    self._led_ch, len(self._led_ch), np.asarray(self.profile.outputs.led_stopped, _F64))
            except self.hil.HILError:
                pass                         # cosmetic: not every card supports it
        self._watchdog_armed = True          # started at the first read (see _start)

    def _create_task(self) -> None:
        p, card, hil = self.profile, self.card, self.hil
        size = p.pacing.buffer_samples(self.rate_hz, p.watchdog.timeout_s)
        ai, enc, di, oth = self._task_ch
        self.task = self._hil_call(
            "creating the hardware-timed reader task", card.task_create_reader, size,
            ai, len(self._ai_ch), enc, len(self._enc_ch), di, len(self._di_ch), oth, len(self._oth_ch))
        if p.pacing.overflow_mode == "overwrite":
            try:
                card.task_set_buffer_overflow_mode(self.task, hil.BufferOverflowMode.OVERWRITE_ON_OVERFLOW)
            except hil.HILError as e:
                raise PlantError(f"card {p.card.type} cannot overwrite on task-buffer overflow "
                                 f"({hil_error_text(e)}); set pacing.overflow_mode = \"error\" in the rig "
                                 "profile") from None

    def _install_exit_hooks(self) -> None:
        atexit.register(self.close)
        if threading.current_thread() is threading.main_thread():
            try:
                if signal.getsignal(signal.SIGTERM) in (signal.SIG_DFL, None):
                    self._prev_sigterm = signal.signal(signal.SIGTERM, _sigterm_to_exit)
            except (ValueError, OSError, AttributeError):
                self._prev_sigterm = None

    def _remove_exit_hooks(self) -> None:
        atexit.unregister(self.close)
        if self._prev_sigterm is not None:
            try:
                if signal.getsignal(signal.SIGTERM) is _sigterm_to_exit:
                    signal.signal(signal.SIGTERM, self._prev_sigterm)
            except (ValueError, OSError):
                pass
            self._prev_sigterm = None

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None and self.exit_reason is None:
            self.exit_reason = _describe_exc(exc_type, exc)
        self.close()

    # -- per tick ----------------------------------------------------------------
    def read(self) -> Measurement:
        m, p, card = self._meas, self.profile, self.card
        if card is None:
            raise PlantError("the Quanser plant is not open")
        try:
            if not self._started:
                self._start()
            if self.task is not None:
                n = card.task_read(self.task, 1, *self._task_buf)
                if n != 1:
                    self._latch_stop("the card's reader task stopped delivering samples")
                    raise PlantError("Quanser reader task returned no sample (task stopped)")
                lost = 0
                if p.pacing.overflow_mode == "overwrite":
                    ov = card.task_get_buffer_overflows(self.task)
                    lost, self._overflows = ov - self._overflows, ov
                self._seq += 1 + lost
                t = self._seq * self.period
                dt = self.period * (1 + lost) if not self._first else 0.0
            else:
                if len(self._ai_ch):
                    card.read_analog(self._ai_ch, len(self._ai_ch), self._ai)
                if len(self._enc_ch):
                    card.read_encoder(self._enc_ch, len(self._enc_ch), self._enc)
                if len(self._di_ch):
                    card.read_digital(self._di_ch, len(self._di_ch), self._di)
                if len(self._oth_ch):
                    card.read_other(self._oth_ch, len(self._oth_ch), self._oth)
                t = time.monotonic() - self._t0
                self._seq += 1
                dt = 0.0 if self._t_prev is None else t - self._t_prev
        except self.hil.HILError as e:
            msg = hil_error_text(e)
            self._latch_stop(f"card read failed: {msg}")
            raise PlantError(f"Quanser {p.card.type}: reading the sensors failed: {msg}") from None
        self._t_prev = t
        m.t, m.seq = t, self._seq
        self._convert(m, dt)
        return m

    def _convert(self, m: Measurement, dt: float) -> None:
        p = self.profile
        h = p.hub
        theta_enc = theta_pot = math.nan
        if self._enc_idx >= 0:
            theta_enc = h.encoder_sign * (int(self._enc[0]) - self._enc_zero) * _TWO_PI / h.counts_per_rev
        if self._pot_idx >= 0:
            theta_pot = (float(self._ai[self._pot_idx]) - h.pot_offset_v) * h.pot_rad_per_volt
        if h.source == "encoder":
            m.theta, m.theta_aux = theta_enc, theta_pot
        else:
            m.theta, m.theta_aux = theta_pot, theta_enc
        if self._enc_idx >= 0 and self._pot_idx >= 0:
            d = math.remainder(theta_enc - theta_pot, _TWO_PI)
            if not abs(d) <= h.cross_check_rad:
                self._latch_stop(f"hub angle sensors disagree: encoder {theta_enc:.3f} rad vs potentiometer "
                           f"{theta_pot:.3f} rad (more than hub.cross_check_rad = {h.cross_check_rad:g}); "
                           "check the pot offset (rtctl calibrate) and the wiring")
        m.strain_v = float(self._ai[self._strain_idx]) if self._strain_idx >= 0 else math.nan
        m.current_a = float(self._ai[self._cur_idx]) * p.current.amps_per_volt if self._cur_idx >= 0 else math.nan
        if len(self._oth_ch):
            m.theta_dot = h.encoder_sign * float(self._oth[0]) * _TWO_PI / h.counts_per_rev
        else:
            m.theta_dot = math.nan
        if self._first:
            self._diff.reset(m.theta)
            self._first = False
        omega_d = self._diff.update(m.theta, dt)
        self._omega = m.theta_dot if p.speed.source == "tach" else omega_d
        for i in range(len(self._di)):
            if self._di[i]:
                self._latch_stop(f"fault line (digital input {int(self._di_ch[i])}) is high: amplifier fault or "
                           "motor stall; check the link is free and let the amplifier cool")
        if not (math.isfinite(m.theta) and math.isfinite(self._omega)):
            self._latch_stop(f"non-finite sensor reading (theta = {m.theta!r}); check the sensor wiring")
        if m.strain_v == m.strain_v and not math.isfinite(m.strain_v):
            self._latch_stop("non-finite strain-gauge reading")

    def write(self, torque_nm: float) -> Applied:
        a, card = self._applied, self.card
        if card is None:
            raise PlantError("the Quanser plant is not open")
        omega = self._omega if math.isfinite(self._omega) else 0.0
        if not math.isfinite(torque_nm):
            self._latch_stop(f"non-finite torque command {torque_nm!r}; output held at 0 V")
            torque_nm = 0.0
        v = self.motor.volts_for_torque(torque_nm, omega)
        lim = self.motor.volt_limit
        vc = lim if v > lim else (-lim if v < -lim else v)
        if not math.isfinite(vc):
            vc = 0.0
        self._ao[0] = vc
        try:
            card.write_analog(self._ao_ch, 1, self._ao)
        except self.hil.HILError as e:
            msg = hil_error_text(e)
            if self._watchdog_expired():
                msg = f"the card's watchdog expired (loop stalled > {self.profile.watchdog.timeout_s:g} s): {msg}"
            self._latch_stop(f"motor write failed: {msg}")
            raise PlantError(f"Quanser {self.profile.card.type}: writing the motor voltage failed: {msg}") from None
        a.volts = vc
        a.saturated = vc != v
        a.torque_nm = self.motor.torque_for_volts(vc, omega)
        a.enabled = self._enabled
        return a

    def write_zero(self) -> Applied:
        """Write exactly 0 V (no back-EMF term): calibration and holding still."""
        a = self._applied
        self._ao[0] = 0.0
        try:
            self.card.write_analog(self._ao_ch, 1, self._ao)
        except self.hil.HILError as e:
            self._latch_stop(f"motor write failed: {hil_error_text(e)}")
            raise PlantError(f"Quanser {self.profile.card.type}: writing 0 V failed: {hil_error_text(e)}") from None
        a.volts, a.torque_nm, a.saturated, a.enabled = 0.0, 0.0, False, self._enabled
        return a

    def heartbeat(self) -> None:
        if not self._watchdog_on or self.card is None:
            return
        try:
            ok = self.card.watchdog_reload()
        except self.hil.HILError as e:
            self._latch_stop(f"watchdog reload failed: {hil_error_text(e)}")
            return
        if not ok:
            self._latch_stop(f"the card's watchdog expired: the loop stalled longer than watchdog.timeout_s = "
                       f"{self.profile.watchdog.timeout_s:g} s; outputs went to their safe state")

    def _watchdog_expired(self) -> bool:
        try:
            return bool(self._watchdog_on and self.card.watchdog_is_expired())
        except Exception:
            return False

    # -- outputs ------------------------------------------------------------------
    def _set_enable(self, on: bool) -> None:
        if not len(self._en_ch):
            self._enabled = on
            return
        level = on == self.profile.outputs.enable_active_high
        self._en[:] = 1 if level else 0
        self.card.write_digital(self._en_ch, len(self._en_ch), self._en)
        self._enabled = on

    def _set_led(self, rgb) -> None:
        if len(self._led_ch):
            self._led[:] = rgb
            self.card.write_other(self._led_ch, len(self._led_ch), self._led)

    # -- every exit ---------------------------------------------------------------
    def safe_stop(self) -> None:
        """0 V, amplifier off, LED red, task stopped + deleted, watchdog stopped.
        Each step runs even if an earlier one failed; never raises."""
        with self._lock:
            if self._stopped or self.card is None:
                return
            self._stopped = True
            if self.exit_reason is None:
                exc = sys.exc_info()[1]
                self.exit_reason = (_describe_exc(type(exc), exc) if exc is not None
                                    else self._stop_reason or "end of run, no plant fault")
            log = self.shutdown_log
            card = self.card

            def step(label, fn, *args):
                try:
                    fn(*args)
                    log.append(label)
                except BaseException as e:       # keep going: the next step may still help
                    text = hil_error_text(e) if self.hil and isinstance(e, self.hil.HILError) else repr(e)
                    log.append(f"{label} FAILED ({text})")

            if self._watchdog_expired():
                # The card went to its expiration states and now refuses writes;
                # clear it and immediately disable + zero, so the final state is
                # 0 V and disabled even on cards whose analog output holds on expiry.
                step("watchdog expired earlier; cleared to regain the outputs", card.watchdog_clear)
            self._ao[0] = 0.0
            if len(self._en_ch):
                step("amplifier disabled", self._set_enable, False)
            else:
                self._enabled = False
            step("0 V written", card.write_analog, self._ao_ch, 1, self._ao)
            if len(self._led_ch):
                step("LED red", self._set_led, self.profile.outputs.led_stopped)
            if self.task is not None:
                step("task stopped", card.task_stop, self.task)
                step("task deleted", card.task_delete, self.task)
                self.task = None
            if self._watchdog_on:
                step("watchdog stopped", card.watchdog_stop)
                self._watchdog_on = False
            self._applied.volts, self._applied.torque_nm, self._applied.enabled = 0.0, 0.0, False

    def held_torque_nm(self) -> float:
        """The torque the motor gets now, by the card's own state (the loop asks
        when its last write failed): 0 once the amplifier is disabled or 0 V
        was written by safe_stop(), or while the watchdog holds the outputs in
        their expiration states (the enable line off, by the profile); NaN when
        none of that can be confirmed."""
        log = self.shutdown_log
        if "amplifier disabled" in log or "0 V written" in log or self._watchdog_expired():
            return 0.0
        return math.nan

    def _close(self) -> None:
        with self._lock:
            card, self.card = self.card, None
            if card is not None:
                try:
                    card.close()
                    self.shutdown_log.append("card closed")
                except BaseException as e:
                    self.shutdown_log.append(f"card close FAILED ({e!r})")
                print(f"quanser: stopped ({self.exit_reason or 'end of run, no plant fault'}): "
                      + ", ".join(self.shutdown_log), file=sys.stderr)
            self._remove_exit_hooks()


def _describe_exc(exc_type, exc) -> str:
    if exc_type is None:
        return "normal end"
    if issubclass(exc_type, KeyboardInterrupt):
        return "interrupted (SIGINT)"
    if issubclass(exc_type, SystemExit):
        return f"exit ({exc})" if str(exc) else "exit"
    text = " ".join(str(exc).split())
    return f"{exc_type.__name__}: {text}" if text else exc_type.__name__


def _sigterm_to_exit(signum, frame):
    raise SystemExit(f"SIGTERM (signal {signum})")


_OPTION_KEYS = ("name", "rig", "port", "calibration", "state_file", "profile", "hil_module")


def create_plant(config: dict) -> QuanserPlant:
    """Entry point `rtctl.plants: quanser`.  Keys: rig (profile name or .toml
    path, required), port (Quanser Interactive Labs TCP port), calibration
    (file, "none" to ignore; default the rig's file in the calibration
    directory if present), state_file (fake only), profile (table of
    overrides merged over the profile), hil_module (tests)."""
    config = dict(config or {})
    unknown = [k for k in config if k not in _OPTION_KEYS]
    if unknown:
        raise ConfigError(f"unknown key plant.{unknown[0]} for the quanser plant; allowed: "
                          f"{', '.join(k for k in _OPTION_KEYS if k != 'hil_module')}")
    rig = config.get("rig")
    if not rig:
        from .profiles import profile_names
        raise ConfigError("the quanser plant needs a rig profile: --rig NAME (or plant.rig); available: "
                          + ", ".join(profile_names()))
    overrides = dict(config.get("profile") or {})
    port = config.get("port")
    if port not in (None, ""):
        try:
            port = int(port)
        except (TypeError, ValueError):
            raise ConfigError(f"--port {port!r} must be a TCP port number for the quanser plant") from None
        overrides.setdefault("card", {})["tcp_port"] = port
    profile = load_profile(str(rig), overrides)
    if port not in (None, "") and "{port}" not in profile.card.identifier:
        raise ConfigError(f"--port applies to Quanser Interactive Labs profiles only (rig {profile.name} "
                          f"opens {profile.card.type} {profile.card.identifier!r})")
    cal_opt = config.get("calibration")
    cal, cal_path = None, ""
    if cal_opt != "none":
        path = Path(cal_opt) if cal_opt else default_calibration_path(profile.name)
        if cal_opt or path.exists():
            cal, cal_path = load_calibration(path), str(path)
            if cal.rig and cal.rig != profile.name:
                raise ConfigError(f"calibration file {path} is for rig {cal.rig!r}, not {profile.name!r}; "
                                  "run `rtctl calibrate --rig " + profile.name + "`")
    state_file = str(config.get("state_file") or "")
    if not state_file and profile.card.provider == "fake":
        import os
        state_file = os.environ.get("RTCTL_FAKE_HIL_STATE", "") or profile.fake.state_file
    return QuanserPlant(profile, hil_module=config.get("hil_module"), calibration=cal,
                        calibration_path=cal_path, state_file=state_file)
