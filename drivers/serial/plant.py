"""`SerialPlant`: a rotary flexible link behind a microcontroller, over pyserial.

The device speaks the rtctl serial protocol (PROTOCOL.md). Two pacings:

* "hardware" — the device streams SAMPLEs on its own clock (START) and
  `read()` blocks on the next one, like Quanser's hardware-clocked task_read;
* "realtime" — the host paces; `read()` sends POLL and waits for the answer.

Every tick `write()` sends one COMMAND, which is also the device watchdog's
heartbeat. Link trouble (sequence gaps, CRC/framing errors, stale reads, short
reads, a lost port) is counted in `stats()`; what makes the data stale or the
output unsafe becomes `stop_reason`, which the loop's safety supervisor polls
every tick. On every exit path the device gets COMMAND 0 / disable / STOP and
the port is closed; `safe_stop()` never raises, even on a dead port.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import serial

from rtctl.core.errors import ConfigError, PlantError
from rtctl.rig import MOTORS, MotorParams, load_rig
from rtctl.core.plant import Applied, Measurement, Plant, PlantInfo, StrainCalibration
from rtctl.core.schema import from_mapping, meta

from drivers.calibration import Calibration, calibration_dir, load_calibration

from . import protocol as P

TWO_PI = 2.0 * math.pi
UART_BITS_PER_BYTE = 10                 # 8N1

# The rigs a serial device can be (rtctl/rig/rigs/NAME.toml): motor model, link
# length [m], hub inertia [kg m²] of each.
RIGS = {name: (r.actuator, r.link.L, r.link.I)
        for name, r in ((n, load_rig(n)) for n in ("rotflex", "qube-servo2", "qube-servo3"))}

# The gauge of `rtctl emulate` (2 V per 1/m of root curvature, no offset) and
# the static tip-load mode shape z(L) = z''(0) L²/3 of the ROTFLEX link; what a
# 1.1 emulator reports in GAUGE_INFO. A real rig must calibrate.
EMULATOR_STRAIN = StrainCalibration(curvature_per_volt=0.5, offset_v=0.0,
                                    tip_per_curvature=load_rig("rotflex").link.tip_per_curvature)


@dataclass(frozen=True)
class StrainOverride:
    """[plant.strain]: the gauge's calibration from the config; each key unset (None)
    comes from the next source (PlantInfo.strain: config > calibration file >
    the device's GAUGE_INFO > the rig file's sensors.gauge)."""

    curvature_per_volt: float | None = field(default=None, metadata=meta(doc="[1/m of z''(0) per V]"))
    offset_v: float | None = field(default=None, metadata=meta(-100.0, 100.0, doc="[V] at rest"))
    tip_per_curvature: float | None = field(default=None, metadata=meta(doc="z(L)/z''(0) [m²]"))


@dataclass(frozen=True)
class SerialConfig:
    """[plant] keys of `name = "serial"` (validated by rtctl.core.schema)."""

    port: str = field(default="", metadata=meta(doc="/dev/ttyACM0, COM3, socket://127.0.0.1:5555, /dev/pts/N"))
    baud: int = field(default=921_600, metadata=meta(1200, 20_000_000, doc="ignored by USB CDC and ptys"))
    rig: str = field(default="rotflex", metadata=meta(choices=tuple(RIGS)))
    motor: str = field(default="", metadata=meta(choices=("",) + tuple(MOTORS),
                       doc="motor model for torque -> volts; '' = the rig's"))
    volt_limit_v: float = field(default=0.0, metadata=meta(0.0, 48.0,
                                doc="0 = the smaller of the motor's and the device's limit"))
    backemf_compensation: bool = True
    speed_filter_rad_s: float = field(default=50.0, metadata=meta(1.0, 10_000.0,
                                      doc="cutoff A of the A s/(s+A) speed estimate used for back-EMF"))
    counts_per_rev: int = field(default=0, metadata=meta(0, 2 ** 31 - 1, doc="0 = what the device reports"))
    encoder_sign: int = field(default=1, metadata=meta(choices=(1, -1)))
    zero_encoder_at_open: bool = field(default=True, metadata=meta(
        doc="theta = 0 where the hub is at open (as the Quanser driver's set_encoder_counts); "
            "false = the device's own count"))
    strain: StrainOverride = field(default_factory=StrainOverride)
    calibration: str = field(default="auto", metadata=meta(
        doc="`rtctl calibrate --plant serial` file: auto = serial-RIG.toml in the calibration "
            "directory if it exists, none, or a path"))
    watchdog_ms: int = field(default=100, metadata=meta(5, 5000, doc="device watchdog to request"))
    open_timeout_s: float = field(default=2.0, metadata=meta(0.05, 60.0))
    read_timeout_periods: float = field(default=0.5, metadata=meta(0.1, 20.0,
                                        doc="realtime pacing: longest wait for the POLL answer, in periods "
                                            "(then the previous sample; longer waits cost deadlines)"))
    stale_ms: float = field(default=50.0, metadata=meta(0.5, 5000.0,
                            doc="stop when no fresh sample arrived for this long (below the watchdog)"))
    max_lost_fraction: float = field(default=0.05, metadata=meta(0.0, 1.0,
                                     doc="stop if more than this fraction of samples is lost (after 100)"))

    def validate(self) -> None:
        if not self.port.strip():
            raise ConfigError("plant.port is missing: set it to the device (/dev/ttyACM0, COM3, "
                              "socket://127.0.0.1:PORT, or the path `rtctl emulate` prints), "
                              "e.g. `--port /dev/ttyACM0`")

    @property
    def motor_params(self) -> MotorParams:
        return MOTORS[self.motor or RIGS[self.rig][0]]

    def calibration_file(self) -> Calibration | None:
        """The calibration `rtctl calibrate --plant serial` wrote, or None."""
        if self.calibration == "none":
            return None
        path = default_calibration_path(self.rig) if self.calibration == "auto" else Path(self.calibration)
        if self.calibration == "auto" and not path.is_file():
            return None
        return load_calibration(path)


def default_calibration_path(rig: str) -> Path:
    """Where `rtctl calibrate --plant serial` writes and the serial plant looks."""
    return calibration_dir() / f"serial-{rig}.toml"


def resolve_strain(cfg: SerialConfig, cal: Calibration | None, gauge) -> tuple[StrainCalibration, str]:
    """The gauge calibration the host uses, key by key: the config's [plant.strain]
    > the calibration file > the device's GAUGE_INFO (protocol 1.1) > the rig file.

    Args:
        cfg: the plant config; cal: the calibration file or None; gauge: a GAUGE_INFO
            message or None (a 1.0 device, or not connected).
    Returns:
        (the calibration, where its gain came from: config/calibration/device/rig).
    """
    rig = load_rig(cfg.rig)
    tip_per_curvature = rig.link.tip_per_curvature
    gain, offset, source = 1.0 / rig.sensors.gauge.v_per_curvature, rig.sensors.gauge.offset_v, "rig"
    if gauge is not None and gauge.v_per_curvature != 0.0 and math.isfinite(gauge.v_per_curvature):
        # GAUGE_INFO's gain is volts per 1/m at the gauge; under the static tip-load
        # shape z''(x) = z''(0) (L - x)/L, so per 1/m of root curvature it is less by (L - x)/L
        L, x = rig.link.L, min(max(gauge.position_m, 0.0), 0.9 * rig.link.L)
        gain, source = L / ((L - x) * gauge.v_per_curvature), "device"
        offset = gauge.offset_v if math.isfinite(gauge.offset_v) else 0.0
    if cal is not None:
        if cal.strain_tip_m_per_volt is not None:
            gain, source = cal.strain_tip_m_per_volt / tip_per_curvature, "calibration"
        if cal.strain_offset_v is not None:
            offset = cal.strain_offset_v
    o = cfg.strain
    if o.curvature_per_volt is not None:
        gain, source = o.curvature_per_volt, "config"
    return StrainCalibration(curvature_per_volt=gain,
                             offset_v=offset if o.offset_v is None else o.offset_v,
                             tip_per_curvature=tip_per_curvature if o.tip_per_curvature is None
                             else o.tip_per_curvature), source


def load_config(config: dict) -> SerialConfig:
    cfg = dict(config or {})
    cfg.pop("name", None)            # the [plant] table's own selector
    return from_mapping(SerialConfig, cfg, where="plant")


def create_plant(config: dict) -> "SerialPlant":
    """Entry point `rtctl.plants: serial`."""
    return SerialPlant(load_config(config))


class SerialPlant(Plant):
    """Plant over a serial (or socket://) link speaking PROTOCOL.md 1.1 (or 1.0)."""

    name = "serial"

    def __init__(self, cfg: SerialConfig, *, port_factory=serial.serial_for_url) -> None:
        super().__init__()
        self.cfg = cfg
        self.motor = cfg.motor_params
        self._port_factory = port_factory
        self._port = None
        self._decoder = P.FrameDecoder(P.TO_HOST)
        self._cmd = P.CommandEncoder()
        self._m = Measurement()
        self._applied = Applied()
        self.info = None                 # DEVICE_INFO namedtuple after open
        self.gauge = None                # GAUGE_INFO (protocol 1.1) or None
        self.session_minor = 0           # the protocol minor this session runs at
        self._probed = False             # describe() asked the device once before open
        self.calibration = cfg.calibration_file()
        self._reset_run_state()

    # ------------------------------------------------------------------ state
    def _reset_run_state(self) -> None:
        self._rate_hz = 0.0
        self._pacing = "realtime"
        self._period_s = 0.0
        self._read_timeout_s = 0.0
        self._enabled = False
        self._enable_seq = None          # seq of the first COMMAND with enable=1
        self._cmd_seq = 0
        self._hb_seq = 0
        self._sent_this_tick = False
        self._last_seq: int | None = None
        self._t0_us: int | None = None
        self._enc0: int | None = None        # encoder count taken as theta = 0
        self.encoder_count = 0               # the device's last raw count
        self._t_us_prev = 0
        self._t_wraps = 0
        self._theta_prev = 0.0
        self._t_prev = 0.0
        self._omega = 0.0
        self._fresh = False
        self._missed_run = 0
        self._last_fresh_s = 0.0
        self._streaming = False
        self._last_units = 0
        self._cmd_sent_ns: dict[int, int] = {}
        # counters (stats())
        self.samples = 0
        self.lost_samples = 0
        self.seq_gaps = 0
        self.device_skipped = 0          # periods the device reported skipping (1.1: seq gap + ST_OVERRUN)
        self.short_reads = 0
        self.late_samples = 0            # host was late: older queued samples skipped
        self.write_errors = 0
        self.stale_reads = 0
        self.status_msgs = 0
        self.device_overruns = 0         # samples flagged ST_OVERRUN (the device missed its own clock)
        self.last_status = None
        # latency records (µs), see stats()
        self.cmd_echo_us: list[float] = []   # COMMAND sent → first SAMPLE reporting it applied
        self.poll_rtt_us: list[float] = []   # POLL sent → its SAMPLE received (realtime pacing)
        self._rx_minus_dev_us: list[float] = []   # host receive time − device sample time
        self._poll_ns = 0

    # --------------------------------------------------------------- describe
    def describe(self) -> PlantInfo:
        rig_motor, link_len, inertia = RIGS[self.cfg.rig]
        if self.info is None and not self._probed and self.cfg.strain.curvature_per_volt is None:
            self._probe()                       # the gauge the device reports sizes the estimator
        strain, _ = resolve_strain(self.cfg, self.calibration, self.gauge)
        vlim = self._volt_limit()
        max_rate = float(self.info.max_rate_hz) if self.info else 10_000.0
        return PlantInfo(
            name=f"serial:{self.cfg.port}", kind="serial",
            sensors=("theta", "strain_v") + (("current_a",) if self._has_current() else ()),
            torque_limit_nm=self.motor.torque_for_volts(vlim, 0.0), volt_limit_v=vlim,
            rates_hz=(1.0, max_rate), pacing=("hardware", "realtime"), strain=strain,
            link_length_m=link_len, hub_inertia=inertia,
            notes=self._device_note())

    def _device_note(self) -> str:
        if self.info is None:
            return "not connected"
        name = self.info.name.rstrip(b"\0").decode(errors="replace")
        _, source = resolve_strain(self.cfg, self.calibration, self.gauge)
        lp = f", gauge low-pass {self.gauge.lowpass_hz:g} Hz" if self.gauge and self.gauge.lowpass_hz > 0 else ""
        return (f"device {name!r}, protocol {self.info.major}.{self.info.minor} (session 1."
                f"{self.session_minor}), strain gain from the {source}{lp}")

    def _probe(self) -> None:
        """One handshake before open (as identify()): DEVICE_INFO and GAUGE_INFO,
        so describe() can give the estimator the device's gauge. A port that does not
        answer leaves the rig's default; open() then reports the error."""
        self._probed = True
        try:
            self.identify()
        except (PlantError, ConfigError):
            self.info = self.gauge = None

    def _has_current(self) -> bool:
        return bool(self.info and self.info.flags & P.INFO_HAS_CURRENT)

    def _volt_limit(self) -> float:
        lim = self.motor.volt_limit
        if self.info is not None:
            dev = self.info.cmd_volts_per_unit * min(abs(self.info.cmd_min), abs(self.info.cmd_max))
            lim = min(lim, dev)
        if self.cfg.volt_limit_v > 0.0:
            lim = min(lim, self.cfg.volt_limit_v)
        return lim

    # -------------------------------------------------------------- lifecycle
    def _open(self, rate_hz: float, pacing: str) -> None:
        if pacing not in ("hardware", "realtime"):
            raise ConfigError(f"pacing {pacing!r} is not supported by the serial plant; "
                              "use hardware (device-timed) or realtime (host-timed)")
        if not (rate_hz > 0.0 and math.isfinite(rate_hz)):
            raise ConfigError(f"rate {rate_hz!r} Hz must be a positive number")
        self._check_baud(rate_hz)
        self._reset_run_state()
        self._stop_reason = None
        self._decoder = P.FrameDecoder(P.TO_HOST)
        self._rate_hz, self._pacing, self._period_s = rate_hz, pacing, 1.0 / rate_hz
        self._read_timeout_s = self.cfg.read_timeout_periods * self._period_s
        port = self.cfg.port
        try:
            self._port = self._port_factory(port, baudrate=self.cfg.baud, timeout=self._read_timeout_s,
                                            write_timeout=max(0.05, 4 * self._period_s))
        except (serial.SerialException, OSError, ValueError) as e:
            raise PlantError(f"cannot open serial port {port!r} ({_one_line(e)}); check the device is "
                             "plugged in and powered, the port name (Linux: ls /dev/ttyACM* /dev/ttyUSB*; "
                             "Windows: Device Manager > Ports), that your user may open it (Linux: "
                             "dialout group) and that no other program holds it") from None
        _no_nagle(self._port)
        try:
            probed = self.gauge
            self.info, self.gauge = self._handshake()
            self._check_device(rate_hz)
            if self._probed and probed != self.gauge:
                raise PlantError(f"the device on {port!r} reports another gauge calibration than when "
                                 "the run was set up (was the device changed?); start the run again")
            # Output 0, still disabled: the device enables (and arms its watchdog) on the
            # first write(), so the loop's set-up time between open and tick 0 is safe.
            self._send(self._cmd.frame(self._next_cmd_seq(), 0, False))
            self._enabled = True
            self._wait_first_sample()            # one POLLed sample proves the path end to end
        except BaseException:
            self.safe_stop()
            self._close()
            raise

    def identify(self) -> str | None:
        """The rig the device names in DEVICE_INFO (`NAME@RIG`), or None. Opens
        the port for one handshake and closes it (HELLO leaves the output 0 and
        disabled); `rtctl run --plant serial` picks its preset from the answer.
        A dead port or a silent device raises the PlantError open() would."""
        port = self.cfg.port
        try:
            self._port = self._port_factory(port, baudrate=self.cfg.baud, timeout=0.05, write_timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as e:
            raise PlantError(f"cannot open serial port {port!r} ({_one_line(e)}); check the device is plugged "
                             "in and powered and the port name") from None
        try:
            self._decoder = P.FrameDecoder(P.TO_HOST)
            self.info, self.gauge = self._handshake()
            self.session_minor = P.session_minor(P.PROTOCOL_MINOR, self.info.minor)
            return device_rig(self.info)[0] or None
        finally:
            self._close()

    def _check_baud(self, rate_hz: float) -> None:
        needed = P.SAMPLE.frame_size * UART_BITS_PER_BYTE * rate_hz
        if self.cfg.baud < needed and not self.cfg.port.startswith("socket://"):
            raise ConfigError(f"plant.baud = {self.cfg.baud} cannot carry {rate_hz:g} Hz samples "
                              f"({needed:.0f} bit/s needed); set plant.baud >= {needed * 1.2:.0f} "
                              "(USB CDC devices and ptys ignore the baud rate, any value works)")

    def _handshake(self):
        port = self._port
        try:
            port.reset_input_buffer()
            port.write(b"\x00" + P.encode("STOP"))            # end any partial frame, quiet a stream
        except (serial.SerialException, OSError) as e:
            raise PlantError(f"serial port {self.cfg.port!r} failed during the handshake "
                             f"({_one_line(e)}); check the cable and the device") from None
        hello = P.encode("HELLO", P.MAGIC, P.PROTOCOL_MAJOR, P.PROTOCOL_MINOR, self.cfg.watchdog_ms)
        deadline = time.monotonic() + self.cfg.open_timeout_s
        next_hello = 0.0
        info = None
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise PlantError(
                    f"no DEVICE_INFO from {self.cfg.port!r} within {self.cfg.open_timeout_s:g} s "
                    f"({self._decoder.frames_ok} valid and {self._decoder.bad_frames} bad frames, "
                    f"{self._decoder.bytes_in} bytes received); check the firmware speaks rtctl serial "
                    "protocol v1 (drivers/serial/PROTOCOL.md), the baud rate (plant.baud), and that the "
                    "device (or `rtctl emulate`) is running")
            if self._stop_reason:
                raise PlantError(self._stop_reason)
            if now >= next_hello:
                self._send_raw(hello)
                next_hello = now + 0.2
            for spec, msg in self._read_frames(min(0.05, deadline - now)):
                if spec.name == "DEVICE_INFO":
                    info = msg
                    if P.session_minor(P.PROTOCOL_MINOR, msg.minor) < 1:
                        return info, None                    # a 1.0 device: no GAUGE_INFO
                elif spec.name == "GAUGE_INFO" and info is not None:
                    return info, msg                         # sent right after DEVICE_INFO (1.1)
                if spec.name == "STATUS" and msg.code == P.E_BAD_VERSION:
                    raise PlantError(f"device on {self.cfg.port!r} refuses protocol "
                                     f"{P.PROTOCOL_MAJOR}.{P.PROTOCOL_MINOR}; update its firmware or rtctl")

    def _check_device(self, rate_hz: float) -> None:
        i, port = self.info, self.cfg.port
        if i.magic != P.MAGIC or i.major != P.PROTOCOL_MAJOR:
            raise PlantError(f"device on {port!r} speaks protocol {i.major}.{i.minor} (magic {i.magic!r}); "
                             f"rtctl speaks {P.PROTOCOL_MAJOR}.x: update the firmware or rtctl")
        self.session_minor = P.session_minor(P.PROTOCOL_MINOR, i.minor)
        dev_rig, name = device_rig(i)
        if dev_rig and dev_rig != self.cfg.rig:              # gains and motor model for another rig
            raise PlantError(f"device on {port!r} reports rig {dev_rig!r} (name {name!r}) but this run is "
                             f"sized for rig {self.cfg.rig!r}; run with `--plant serial --rig {dev_rig}` "
                             "(its preset) or set plant.rig to match the device")
        cpr = self.cfg.counts_per_rev or i.counts_per_rev
        if cpr <= 0:
            raise PlantError(f"device on {port!r} reports counts_per_rev = {i.counts_per_rev}; "
                             "set plant.counts_per_rev to the encoder's counts per revolution")
        if not (i.cmd_volts_per_unit > 0.0 and math.isfinite(i.cmd_volts_per_unit)) or i.cmd_max <= i.cmd_min:
            raise PlantError(f"device on {port!r} reports an unusable actuator scale "
                             f"({i.cmd_volts_per_unit!r} V/unit, units {i.cmd_min}..{i.cmd_max}); fix the firmware")
        if not (math.isfinite(i.adc_volts_per_lsb)):
            raise PlantError(f"device on {port!r} reports adc_volts_per_lsb = {i.adc_volts_per_lsb!r}; fix the firmware")
        if rate_hz > i.max_rate_hz:
            raise ConfigError(f"rate {rate_hz:g} Hz is above what the device on {port!r} supports "
                              f"({i.max_rate_hz} Hz); lower --rate")
        self._rad_per_count = self.cfg.encoder_sign * TWO_PI / cpr
        self._v_per_unit = float(i.cmd_volts_per_unit)
        self._units_lo = max(i.cmd_min, -round(self._volt_limit() / self._v_per_unit))
        self._units_hi = min(i.cmd_max, round(self._volt_limit() / self._v_per_unit))

    def _wait_first_sample(self) -> None:
        deadline = time.monotonic() + max(self.cfg.open_timeout_s, 10 * self._period_s)
        next_poll = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_poll:
                self._send_raw(_POLL)
                next_poll = time.monotonic() + 0.05
            got = False
            for spec, msg in self._read_frames(0.05):
                if spec.name == "SAMPLE":              # all of them: a skipped one is a seq gap
                    self._take_sample(msg, time.perf_counter_ns())
                    got = True
                elif spec.name == "STATUS":
                    self._on_status(msg)
            if got:
                self._fresh = False
                self._last_fresh_s = time.perf_counter()
                if self._stop_reason:
                    raise PlantError(f"device on {self.cfg.port!r} is not ready: {self._stop_reason}")
                return
            if self._stop_reason:
                raise PlantError(f"device on {self.cfg.port!r} refused to start: {self._stop_reason}")
        raise PlantError(f"device on {self.cfg.port!r} answered the handshake but sent no SAMPLE; "
                         "check its START/POLL handling (PROTOCOL.md §3)")

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:
                pass

    def safe_stop(self) -> None:
        """COMMAND 0 with enable=0, then STOP; never raises."""
        self._enabled = False
        self._last_units = 0
        self._applied.torque_nm = 0.0
        self._applied.volts = 0.0
        self._applied.enabled = False
        self._applied.saturated = False
        port = self._port
        if port is None:
            return
        try:
            # No flush(): tcdrain can wait forever on a hung device; the write itself
            # is bounded by the port's write_timeout.
            port.write(self._cmd.frame(self._next_cmd_seq(), 0, False) + P.encode("STOP"))
        except Exception:
            pass

    # ------------------------------------------------------------------- I/O
    def _next_cmd_seq(self) -> int:
        self._cmd_seq = (self._cmd_seq + 1) & 0xFFFFFFFF
        return self._cmd_seq

    def _send_raw(self, frame: bytes) -> None:
        try:
            self._port.write(frame)
        except serial.SerialTimeoutException:
            self.write_errors += 1
        except (serial.SerialException, OSError) as e:
            self.write_errors += 1
            self._latch_stop(f"serial link lost writing to {self.cfg.port!r} ({_one_line(e)})")

    def _send(self, frame: bytes) -> None:
        self._send_raw(frame)
        if self._stop_reason:
            raise PlantError(self._stop_reason)

    def _read_frames(self, timeout_s: float) -> list:
        """Whatever valid frames arrive within one port read (≤ timeout_s)."""
        port = self._port
        try:
            n = port.in_waiting
            data = port.read(n if n else 1)
            if not n and data:                         # the rest of a frame in flight
                more = port.in_waiting
                if more:
                    data += port.read(more)
        except (serial.SerialException, OSError) as e:
            self._latch_stop(f"serial link lost on {self.cfg.port!r} ({_one_line(e)}): device unplugged "
                       "or powered off?")
            return []
        if not data:            # the port's timeout: normal while waiting for the next period
            return []
        frames = self._decoder.feed(data)
        if not frames:
            self.short_reads += 1                       # bytes, but no complete frame yet
        return frames

    # ------------------------------------------------------------------ read
    def read(self) -> Measurement:
        if self._port is None:
            self._latch_stop("serial plant read while closed")
            return self._m
        self._sent_this_tick = False
        if self._pacing == "realtime":
            self._poll_ns = time.perf_counter_ns()
            self._send_raw(_POLL)
        elif not self._streaming:
            # START on the first read, not in open(): the loop's set-up time after
            # open() would otherwise queue (and overflow) samples nobody reads.
            self._send_raw(P.encode("START", round(1e6 / self._rate_hz)))
            self._streaming = True
            self._last_fresh_s = time.perf_counter()
        if self._pacing == "hardware":
            # The device is the clock: block until its next sample (like task_read),
            # never run a cycle on stale data; give up only at the stale limit.
            deadline = self._last_fresh_s + self.cfg.stale_ms * 1e-3
        else:
            deadline = time.perf_counter() + self._read_timeout_s
        self._fresh = False
        while self._stop_reason is None:
            frames = self._read_frames(self._read_timeout_s)
            rx_ns = time.perf_counter_ns()
            got = 0
            for spec, msg in frames:
                if spec is P.SAMPLE:
                    got += 1
                    self._take_sample(msg, rx_ns)
                elif spec.name == "STATUS":
                    self._on_status(msg)
            if got > 1:                          # the host was late: older queued samples skipped
                self.late_samples += got - 1
            if self._fresh:
                self._missed_run = 0
                self._last_fresh_s = time.perf_counter()
                if self._pacing == "realtime" and len(self.poll_rtt_us) < _LAT_CAP:
                    self.poll_rtt_us.append((rx_ns - self._poll_ns) * 1e-3)
                return self._m
            if time.perf_counter() >= deadline:
                break
        # no fresh sample: hand back the previous one (seq unchanged → stale)
        self.stale_reads += 1
        self._missed_run += 1
        quiet_ms = (time.perf_counter() - self._last_fresh_s) * 1e3
        if self._stop_reason is None and quiet_ms >= self.cfg.stale_ms:
            self._latch_stop(f"no sample from {self.cfg.port!r} for {quiet_ms:.1f} ms ({self._missed_run} reads; "
                       f"limit plant.stale_ms = {self.cfg.stale_ms:g}): device stalled or disconnected")
        return self._m

    def _take_sample(self, s, rx_ns: int) -> None:
        m = self._m
        # sequence
        if self._last_seq is not None:
            gap = (s.seq - self._last_seq - 1) & 0xFFFFFFFF
            if gap:
                if gap > 0x7FFFFFFF:                   # an older (duplicate/reordered) sample
                    self.late_samples += 1
                    return
                self.seq_gaps += 1
                self.lost_samples += gap
                if s.status & P.ST_OVERRUN and self.session_minor >= 1:
                    self.device_skipped += gap         # (1.1) the device let these periods pass
        self._last_seq = s.seq
        self.samples += 1
        self.encoder_count = s.encoder                 # raw, for `rtctl calibrate`
        # time: unwrap the u32 µs clock
        if s.t_us < self._t_us_prev:
            self._t_wraps += 1
        self._t_us_prev = s.t_us
        t_abs_us = (self._t_wraps << 32) + s.t_us
        if self._t0_us is None:
            self._t0_us = t_abs_us
        t = (t_abs_us - self._t0_us) * 1e-6
        if self._enc0 is None:                         # the first sample after open
            cal = self.calibration
            self._enc0 = s.encoder if self.cfg.zero_encoder_at_open else \
                (cal.encoder_zero_counts if cal is not None else 0)
        theta = ((s.encoder - self._enc0 + 2 ** 31) % 2 ** 32 - 2 ** 31) * self._rad_per_count
        # speed for back-EMF compensation: Tustin of A s/(s+A) on device time
        dt = t - self._t_prev
        if self.samples > 1 and dt > 0.0:
            a = self.cfg.speed_filter_rad_s
            self._omega = ((2.0 - a * dt) * self._omega + 2.0 * a * (theta - self._theta_prev)) / (2.0 + a * dt)
        self._theta_prev, self._t_prev = theta, t
        m.t = t
        m.seq = s.seq
        m.theta = theta
        m.strain_v = s.strain * self.info.adc_volts_per_lsb
        m.current_a = (s.current * self.info.current_amps_per_lsb) if s.status & P.ST_HAS_CURRENT else math.nan
        self._fresh = True
        # round trip: first sample that reports our command as applied
        sent = self._cmd_sent_ns.pop(s.cmd_seq, None)
        if sent is not None:
            if len(self.cmd_echo_us) < _LAT_CAP:
                self.cmd_echo_us.append((rx_ns - sent) * 1e-3)
            self._cmd_sent_ns.clear()
        if len(self._rx_minus_dev_us) < _LAT_CAP:
            # a device overrun shifts its clock against ours: start a new baseline there
            self._rx_minus_dev_us.append(math.nan if s.status & P.ST_OVERRUN else rx_ns * 1e-3 - t_abs_us)
        # what the device says about itself
        st = s.status
        if st & P.ST_OVERRUN:
            self.device_overruns += 1
        if st & P.ST_WATCHDOG:
            self._latch_stop(f"device watchdog expired (no command for {self.info.watchdog_ms} ms): output is 0 "
                       "and disabled; the host loop was too slow or the link stalled")
        elif st & P.ST_FAULT:
            self._latch_stop("device reports an amplifier fault: output forced to 0; check the amplifier")
        elif self._enabled and self._enable_seq is not None and not st & P.ST_ENABLED \
                and _seq_ge(s.cmd_seq, self._enable_seq):
            self._latch_stop("device disabled its output while the host had it enabled; see its STATUS")
        link_lost = self.lost_samples - self.device_skipped        # lost on the wire, not skipped
        if self.samples > 100 and self.cfg.max_lost_fraction < 1.0 and \
                link_lost > self.cfg.max_lost_fraction * (self.samples + self.lost_samples):
            self._latch_stop(f"{link_lost} of {self.samples + self.lost_samples} samples lost on "
                       f"{self.cfg.port!r}: link too noisy; check cable, baud and USB hub")

    def _on_status(self, st) -> None:
        self.status_msgs += 1
        self.last_status = st
        if st.code in (P.E_WATCHDOG, P.E_AMP_FAULT):
            self._latch_stop(f"device reports {P.ERROR_NAMES[st.code]} (flags {P.status_names(st.status)})")
        elif st.code == P.E_BAD_RATE:
            base = 1e6 / self.info.max_rate_hz if self.info else float("nan")
            self._latch_stop(f"device refused to stream at {self._rate_hz:g} Hz: choose a rate whose period is a "
                       f"multiple of its {base:g} us base tick (e.g. {self.info.max_rate_hz if self.info else 0}"
                       f", {self.info.max_rate_hz / 2 if self.info else 0:g} Hz), or use --pace realtime")
        elif st.code == P.E_NOT_READY and self._enabled:
            self._latch_stop(f"device refused a request: {P.ERROR_NAMES[st.code]}")

    # ----------------------------------------------------------------- write
    def write(self, torque_nm: float) -> Applied:
        a = self._applied
        if not self._enabled or self._port is None:
            return a
        if not math.isfinite(torque_nm):           # contract says never NaN: be safe anyway
            self._latch_stop(f"non-finite torque {torque_nm!r} reached the serial plant")
            torque_nm = 0.0
        omega = self._omega if self.cfg.backemf_compensation else 0.0
        v_req = self.motor.volts_for_torque(torque_nm, omega) if torque_nm != 0.0 else 0.0
        units = round(v_req / self._v_per_unit)
        saturated = False
        if units > self._units_hi:
            units, saturated = self._units_hi, True
        elif units < self._units_lo:
            units, saturated = self._units_lo, True
        volts = units * self._v_per_unit
        seq = self._next_cmd_seq()
        if self._enable_seq is None:
            self._enable_seq = seq
        if len(self._cmd_sent_ns) > 64:            # the device stopped echoing: don't grow
            self._cmd_sent_ns.clear()
        self._cmd_sent_ns[seq] = time.perf_counter_ns()
        self._send_raw(self._cmd.frame(seq, units, True))
        self._sent_this_tick = True
        self._last_units = units
        a.volts = volts
        a.torque_nm = self.motor.torque_for_volts(volts, self._omega)
        a.saturated = saturated
        a.enabled = True
        return a

    def heartbeat(self) -> None:
        """The COMMAND of each tick feeds the device watchdog; else send HEARTBEAT."""
        if self._enable_seq is not None and self._enabled and not self._sent_this_tick \
                and self._port is not None:
            self._hb_seq = (self._hb_seq + 1) & 0xFFFFFFFF
            self._send_raw(P.encode("HEARTBEAT", self._hb_seq))
        self._sent_this_tick = False

    def host_resumed(self) -> None:
        """The host did not read for a while on purpose (an operator's prompt, the
        output disabled): count the stale limit from now, not from the last sample."""
        self._last_fresh_s = time.perf_counter()

    # ----------------------------------------------------------------- stats
    @property
    def last_command_units(self) -> int:
        """Command units of the last COMMAND sent (0 after safe_stop)."""
        return self._last_units

    def stats(self) -> dict:
        d = self._decoder.counters()
        d.update(samples=self.samples, lost_samples=self.lost_samples, seq_gaps=self.seq_gaps,
                 device_skipped=self.device_skipped, short_reads=self.short_reads,
                 stale_reads=self.stale_reads, protocol=f"1.{self.session_minor}",
                 late_samples=self.late_samples, write_errors=self.write_errors,
                 status_msgs=self.status_msgs, device_overruns=self.device_overruns,
                 commands_sent=self._cmd_seq,
                 stop_reason=self._stop_reason, pacing=self._pacing, rate_hz=self._rate_hz)
        d["cmd_echo_us"] = _percentiles(self.cmd_echo_us)
        d["poll_rtt_us"] = _percentiles(self.poll_rtt_us)
        # delivery + wake latency beyond the best case seen: (rx − t_dev) − min(rx − t_dev),
        # the minimum taken between device overruns. Includes the device clock's drift.
        d["sample_latency_us"] = _percentiles(_above_segment_minimum(self._rx_minus_dev_us))
        return d


_POLL = P.encode("POLL")
_LAT_CAP = 2_000_000                    # latency samples kept (≈ 33 min at 1 kHz)


def device_rig(info) -> tuple[str, str]:
    """(rig, name) from DEVICE_INFO: the rig a name `NAME@RIG` gives, if it is one
    of RIGS, else ""."""
    name = info.name.rstrip(b"\0").decode(errors="replace")
    rig = name.rpartition("@")[2] if "@" in name else ""
    return (rig if rig in RIGS else ""), name


def _no_nagle(port) -> None:
    """socket:// ports: send each small frame at once (Nagle + delayed ACK can
    hold a COMMAND for ~40 ms, longer than the device watchdog)."""
    sock = getattr(port, "_socket", None)
    if sock is not None:
        try:
            import socket
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except (OSError, AttributeError):
            pass


def _seq_ge(a: int, b: int) -> bool:
    return ((a - b) & 0xFFFFFFFF) < 0x80000000


def _above_segment_minimum(xs: list[float]) -> list[float]:
    """x − min(x) within each run between NaN markers (device overruns)."""
    out, seg = [], []
    for x in xs + [math.nan]:
        if math.isnan(x):
            if seg:
                base = min(seg)
                out += [v - base for v in seg]
            seg = []
        else:
            seg.append(x)
    return out


def _percentiles(xs: list[float]) -> dict:
    from rtctl.core.distribution import distribution   # the loop's own p50/p99/p99.9/max, off the hot path
    return distribution(xs)


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__
