"""`rtctl emulate`: the device side of the rtctl serial protocol, in real time.

A stand-in for the microcontroller of PROTOCOL.md, backed by the simulator:
the flexible link (`sim_backend` LinkModel, exact ZOH over the device tick)
driven by motor volts through the motor model (τ = g V − b θ̇, the back-EMF
damping folded into the linear model), with the sensors a real board has —
a quadrature encoder (floor quantisation), a strain-gauge bridge on a 16-bit
±10 V ADC (gain, noise) and a motor-current sense.

It serves a POSIX pseudo-terminal (prints the slave path; `--link` symlinks
it) or, anywhere including Windows, a TCP port on 127.0.0.1 (`--tcp PORT`,
connect with `socket://127.0.0.1:PORT`). Faults on request (`--faults`):
dropped and corrupted frames, garbage bytes, a stall (the device hangs: it hears
nothing and lets its sample periods pass), a disconnect after N s or on SIGUSR1.
It speaks protocol 1.1, or 1.0 (`--protocol 1.0`) to test an older device. Its own watchdog zeroes and disables the output when the
host goes quiet. SIGTERM/SIGINT end it cleanly (exit code 0).
"""

from __future__ import annotations

import dataclasses
import errno
import gc
import math
import os
import random
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass

from rtctl.core.errors import ConfigError, PlantError
from rtctl.rig import MOTORS, MotorDrive, MotorParams, load_rig

from . import protocol as P
from .plant import EMULATOR_STRAIN

ADC_BITS = 16
ADC_RANGE_V = 10.0
ADC_LSB_V = ADC_RANGE_V / 2 ** (ADC_BITS - 1)      # 0.000305 V
CURRENT_LSB_A = 1.0 / 1024.0
CMD_V_PER_UNIT = 0.001                              # 1 unit = 1 mV (a DAC device)
# strain bridge: volts per 1/m of z''(0) (2 V: ±10 V spans ±5 1/m, which covers the
# root bending of a full-torque hub acceleration); the plant's default calibration.
GAUGE_V_PER_CURVATURE = 1.0 / EMULATOR_STRAIN.curvature_per_volt
# DEVICE_INFO.name: "emu@RIG" names the rig it emulates (PROTOCOL.md §3.2), so the host
# refuses a run sized for another one; the rig of each motor (drivers.serial.plant.RIGS)
RIG_OF_MOTOR = {"srv02": "rotflex", "qube-servo2": "qube-servo2", "qube-servo3": "qube-servo3"}
# B_eq [N m s/rad], SRV02 high gear: the rotflex rig's (rtctl/rig/rigs/rotflex.toml)
SRV02_VISCOUS_FRICTION = load_rig("rotflex").friction.hub_viscous_nm_s
TX_BACKLOG_LIMIT = 4096                             # bytes queued before frames are dropped


# ------------------------------------------------------------------- faults
@dataclass
class Faults:
    drop: float = 0.0          # probability each outgoing frame is lost
    corrupt: float = 0.0       # probability one byte of an outgoing frame is altered
    garbage: float = 0.0       # probability random junk precedes an outgoing frame
    stall_at: float = -1.0     # link silent (both ways) from this time [s] ...
    stall_for: float = 0.0     # ... for this long
    disconnect_at: float = -1.0  # close the port and exit at this time [s]
    seed: int = 0

    @classmethod
    def parse(cls, spec: str) -> "Faults":
        """`drop=0.01,corrupt=0.005,garbage=0.01,stall=2:0.2,disconnect=5,seed=1` (or `none`)."""
        f = cls()
        spec = (spec or "").strip()
        if spec in ("", "none"):
            return f
        for item in spec.split(","):
            key, sep, val = item.strip().partition("=")
            try:
                if not sep:
                    raise ValueError
                if key in ("drop", "corrupt", "garbage"):
                    p = float(val)
                    if not 0.0 <= p <= 1.0:
                        raise ValueError
                    setattr(f, key, p)
                elif key == "stall":
                    at, _, dur = val.partition(":")
                    f.stall_at, f.stall_for = float(at), float(dur or 0.1)
                    if f.stall_at < 0 or f.stall_for <= 0:
                        raise ValueError
                elif key == "disconnect":
                    f.disconnect_at = float(val)
                    if f.disconnect_at < 0:
                        raise ValueError
                elif key == "seed":
                    f.seed = int(val)
                else:
                    raise KeyError(key)
            except KeyError:
                raise ConfigError(f"unknown fault {key!r} in --faults {spec!r}; use drop=P, corrupt=P, "
                                  "garbage=P, stall=AT:SECONDS, disconnect=AT, seed=N") from None
            except ValueError:
                raise ConfigError(f"bad fault {item.strip()!r} in --faults: probabilities are 0..1, times "
                                  "are seconds >= 0, e.g. drop=0.01,stall=2:0.2,disconnect=5") from None
        return f


# ------------------------------------------------------------------- the rig
class EmulatedRig:
    """Link + motor + sensors, advanced one device tick at a time (volts held).

    Amplifier enabled: τ = g V − b θ̇ (g = η_g K_g η_m k_t / R_m, b = g K_g k_m,
    rtctl.rig.motor with armature inductance neglected) — linear, so the back-EMF
    folds into the model and the ZOH stays exact. Disabled: the bridge is open,
    no torque and no back-EMF braking (a second propagator, same state).
    Viscous hub friction acts in both.
    """

    def __init__(self, tick_s: float, *, motor: MotorParams, rig: str = "rotflex", link: str = "rotflex",
                 counts_per_rev: int = 4096, tip0_m: float = 0.0, strain_noise_v: float = 0.002,
                 hub_friction_nm_s: float = SRV02_VISCOUS_FRICTION, seed: int = 0,
                 link_overrides: dict | None = None,
                 strain_gain_v_per_curvature: float = GAUGE_V_PER_CURVATURE,
                 backlash_rad: float | None = None) -> None:
        from sim_backend.backlash import BacklashIntegrator
        from sim_backend.integrators import ZOHPropagator
        from sim_backend.model import LinkModel

        self.motor = motor
        self.rig_name = rig
        params = load_rig(link).link.with_overrides(**(link_overrides or {}))
        self.gauge = float(strain_gain_v_per_curvature)
        drive = MotorDrive(motor)
        self.g = drive.input_gain
        self.b = drive.emf_damping
        self.model = LinkModel(params, input_gain=self.g, hub_damping=drive.hub_damping(hub_friction_nm_s))
        off = LinkModel(params, hub_damping=hub_friction_nm_s)
        # gear backlash (sim_backend.backlash): the link rig's [gear], or backlash_rad
        gear = load_rig(link).gear
        gear = gear if backlash_rad is None else dataclasses.replace(gear, backlash_rad=backlash_rad)
        self.backlash = gear.backlash_rad > 0.0
        if self.backlash:
            self._on = BacklashIntegrator(self.model, gear, tick_s)
            self._off = BacklashIntegrator(off, gear, tick_s)
        else:
            self._on = ZOHPropagator(self.model, tick_s)
            self._off = ZOHPropagator(off, tick_s)
        self.zoh = self._on
        self.zoh.reset(self.model.initial_state(tip=tip0_m))
        self.cpr = counts_per_rev
        self.noise = strain_noise_v
        self.rng = random.Random(seed)
        self.volts = 0.0
        self.enabled = False
        # an initial tip is held still (as an operator holds it) until the output first
        # carries a host command (Device.tick), then let go: the simulator's t = 0, the
        # release its twin (`--plant sim`, sensor_delay) runs and the host's filter primes
        # for -- every sample before it reads the held link, none a ring-down
        self.held_tip: float | None = tip0_m if tip0_m else None
        self.release_at_first_command = self.held_tip is not None

    def hold_tip(self, tip_m: float | None) -> None:
        """An operator's hand: hold the tip still at tip_m [m] in the static tip-load
        shape, hub at rest where it is (None = let go); `rtctl calibrate` needs it."""
        self.held_tip = tip_m
        self.release_at_first_command = False
        if tip_m is not None:
            self.zoh.reset(self.model.initial_state(tip=tip_m, theta=float(self.zoh.x[0])))

    def advance(self, volts: float, enabled: bool = True) -> None:
        if self.held_tip is not None:              # held: nothing moves until let go
            self.volts, self.enabled = (volts if enabled else 0.0), enabled
            return
        if enabled != (self.zoh is self._on):
            other = self._on if enabled else self._off
            if self.backlash:
                other.take_over(self.zoh)          # the rotor's side of the play too
            else:
                other.reset(self.zoh.x)
            self.zoh = other
        self.volts = volts if enabled else 0.0
        self.enabled = enabled
        self.zoh.advance(self.volts if enabled else 0.0)

    def sensors(self) -> tuple[int, int, int]:
        """(encoder count, strain ADC count, current count) now."""
        theta, omega, _z_tip, zpp0 = self.model.outputs(self.zoh.x)
        enc = math.floor(theta * self.cpr / (2.0 * math.pi))
        enc = (enc + 2 ** 31) % 2 ** 32 - 2 ** 31                      # int32 counter wrap
        v = self.gauge * zpp0 + (self.rng.gauss(0.0, self.noise) if self.noise else 0.0)
        lim = 2 ** (ADC_BITS - 1)
        strain = max(-lim, min(lim - 1, round(v / ADC_LSB_V)))
        if self.backlash:
            omega = self.zoh.motor_speed                                   # the rotor's, behind the play
        amps = (self.volts - self.motor.emf_per_rad_s * omega) / self.motor.R_m if self.enabled else 0.0
        current = max(-32768, min(32767, round(amps / CURRENT_LSB_A)))
        return enc, strain, current


# ------------------------------------------------------------------- the device
class Device:
    """Protocol state machine of PROTOCOL.md §5, independent of the transport.

    `receive(bytes, now_us)` handles host frames; `tick(now_us)` runs one base
    tick (physics, command latch, watchdog, streamed sample); outgoing frames
    collect in `self.tx` (the transport sends them).
    """

    def __init__(self, rig: EmulatedRig, *, base_tick_us: int, watchdog_ms: int = 50,
                 volt_limit: float = 10.0, protocol_minor: int = P.PROTOCOL_MINOR,
                 reported_gain: float | None = None) -> None:
        self.rig = rig
        self.minor = protocol_minor         # what DEVICE_INFO says; 0 = behave as a 1.0 device
        self.session_minor = 0              # min(host's HELLO minor, ours), set at HELLO
        # GAUGE_INFO (1.1): the gauge's calibration as the firmware knows it; a wrong
        # value here emulates a device with a mis-set constant
        self.gauge_report = (rig.gauge if reported_gain is None else reported_gain, 0.0, 0.0, 0.0)
        self.stalled = False                # a hung device: its sample periods pass unsampled
        self.skipped_periods = 0            # sample periods the device let pass without a SAMPLE
        self.base_tick_us = base_tick_us
        self.max_watchdog_ms = watchdog_ms
        self.watchdog_ms = watchdog_ms
        self.cmd_limit = round(volt_limit / CMD_V_PER_UNIT)
        self.decoder = P.FrameDecoder(P.TO_DEVICE)
        self.tx: list[bytes] = []
        self.ready = False
        self.enabled = False
        self.latched = False
        self.streaming = False
        self.period_ticks = 1
        self.saturated = False
        self.rx_error = False
        self.overrun = False
        self.applied = 0            # units on the output now
        self.pending = None         # (seq, units, enable) to latch (see tick)
        self.cmd_seq = 0
        self.last_feed_us = 0
        self.t_us = 0
        self.ticks = 0
        self.seq = 0
        self.watchdog_trips = 0
        self.samples_sent = 0
        self.commands_rx = 0
        self._phase = 0
        # device time of the latest HELLO: the fault clock's origin, so faults count from
        # the run's open, not from a probe (`rtctl run` asks the device its rig first)
        self.hello_us = None
        self._bad_seen = 0
        self._last_bad_report_us = -10 ** 9

    # -- helpers --------------------------------------------------------------
    def status(self) -> int:
        s = P.ST_HAS_CURRENT
        if self.enabled:
            s |= P.ST_ENABLED
        if self.latched:
            s |= P.ST_WATCHDOG
        if self.streaming:
            s |= P.ST_STREAMING
        if self.saturated:
            s |= P.ST_SATURATED
        if self.rx_error:
            s |= P.ST_RX_ERROR
        if self.overrun:
            s |= P.ST_OVERRUN
        return s

    def _status_msg(self, code: int, detail: int = 0) -> None:
        d = self.decoder
        self.tx.append(P.encode("STATUS", code, detail, self.status(), min(d.crc_errors, 0xFFFF),
                                min(d.framing_errors + d.length_errors + d.unknown_type, 0xFFFF),
                                min(self.watchdog_trips, 0xFFFF)))

    def _info(self) -> bytes:
        return P.encode("DEVICE_INFO", P.MAGIC, P.PROTOCOL_MAJOR, self.minor, 1, 2, 0, P.ACT_DAC,
                        P.INFO_HAS_CURRENT | P.INFO_HAS_ENABLE, 0, self.rig.cpr, ADC_LSB_V, CURRENT_LSB_A,
                        CMD_V_PER_UNIT, -self.cmd_limit, self.cmd_limit, round(1e6 / self.base_tick_us),
                        self.watchdog_ms, 1000, f"emu@{self.rig.rig_name}".encode()[:16])

    def _zero(self) -> None:
        self.enabled = False
        self.applied = 0
        self.pending = None

    def sample(self) -> bytes:
        enc, strain, current = self.rig.sensors()
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        frame = P.encode("SAMPLE", self.seq, self.t_us & 0xFFFFFFFF, enc, strain, current, self.applied,
                         self.status(), self.cmd_seq)
        self.rx_error = False
        self.overrun = False
        self.samples_sent += 1
        return frame

    # -- host → device ----------------------------------------------------------
    def receive(self, data: bytes, now_us: int) -> None:
        for spec, msg in self.decoder.feed(data):
            self._handle(spec.name, msg, now_us)
        bad = self.decoder.bad_frames
        if bad != self._bad_seen:
            self._bad_seen = bad
            self.rx_error = True
            if now_us - self._last_bad_report_us >= 100_000:          # at most every 100 ms
                self._last_bad_report_us = now_us
                self._status_msg(P.E_BAD_CRC if self.decoder.crc_errors else P.E_BAD_FRAME)

    def _handle(self, name: str, msg, now_us: int) -> None:
        if name == "HELLO":
            if msg.magic != P.MAGIC or msg.major != P.PROTOCOL_MAJOR:
                self._status_msg(P.E_BAD_VERSION, msg.major)
                return
            self._zero()
            self.streaming = False
            self.latched = False
            self.ready = True
            self.session_minor = P.session_minor(msg.minor, self.minor)
            if self.minor >= 1:                         # 1.1: seq restarts at every HELLO
                self.seq = 0
            self.hello_us = now_us
            self.decoder.clear_counts()                 # STATUS counters count "since HELLO"
            self._bad_seen = 0
            self.watchdog_ms = min(msg.watchdog_ms, self.max_watchdog_ms) if msg.watchdog_ms \
                else self.max_watchdog_ms
            self.last_feed_us = now_us
            self.tx.append(self._info())
            if self.session_minor >= 1:
                self.tx.append(P.encode("GAUGE_INFO", *self.gauge_report))
        elif name == "COMMAND":
            self.commands_rx += 1
            self.last_feed_us = now_us
            if msg.enable and (not self.ready or self.latched):
                self._status_msg(P.E_NOT_READY, P.MESSAGES["COMMAND"].code)
                return
            self.pending = (msg.seq, msg.command, bool(msg.enable))
        elif name == "HEARTBEAT":
            self.last_feed_us = now_us
        elif name == "START":
            if not self.ready:
                self._status_msg(P.E_NOT_READY, P.MESSAGES["START"].code)
            elif msg.period_us < self.base_tick_us or msg.period_us % self.base_tick_us:
                self._status_msg(P.E_BAD_RATE, 0)
            else:
                self.period_ticks = msg.period_us // self.base_tick_us
                self.streaming = True
                self._phase = self.ticks
        elif name == "STOP":
            self.streaming = False
        elif name == "POLL":
            self.tx.append(self.sample())

    # -- one base tick -----------------------------------------------------------
    def tick(self, now_us: int, skipped: int = 0) -> None:
        """Advance the physics to now (1 + `skipped` ticks), latch the command,
        run the watchdog, stream a sample when due."""
        volts = self.applied * CMD_V_PER_UNIT
        for _ in range(1 + skipped):
            self.rig.advance(volts, self.enabled)
        before = self.ticks - self._phase
        self.ticks += 1 + skipped
        self.t_us = now_us
        if skipped:
            self.overrun = True
        periods = ((self.ticks - self._phase) // self.period_ticks - before // self.period_ticks
                   if self.streaming else 0)         # sample periods that ended in this tick
        sample_due = periods > 0
        # While streaming, an enabling COMMAND takes effect at the next sample tick:
        # exactly one period after the sample it answers, whatever the base clock and
        # the host's jitter within the period (PROTOCOL.md §3.1) -- the delay the
        # host's estimator models (estimator.kalman.sensor_delay_samples = 1).
        # Disabling, or without a stream, at the next base tick.
        if self.pending is not None and (sample_due or not self.streaming or not self.pending[2]):
            seq, units, enable = self.pending
            self.pending = None
            self.cmd_seq = seq
            if enable:
                clipped = max(-self.cmd_limit, min(self.cmd_limit, units))
                self.saturated = clipped != units
                self.applied, self.enabled = clipped, True
                if self.rig.release_at_first_command:
                    # the initial tip is let go as the first command reaches the output:
                    # this tick's physics (and its sample) still saw the held link, the
                    # next ones move under this command. Released at START instead, the
                    # link rang two periods (sample 0 comes a period after START, the
                    # first command a period later) before the host's filter, primed on
                    # sample 0 as the link at rest "now" (one-period delay), thought it
                    # moved: its hub angle ran 10-20 mrad off (docs/serial.md "The emulated
                    # rig and its simulator twin").
                    self.rig.hold_tip(None)
            else:
                self.saturated = False
                self._zero()
        if self.enabled and now_us - self.last_feed_us > self.watchdog_ms * 1000:
            self._zero()                                      # PROTOCOL.md §5: output 0, disabled
            self.latched = True
            self.watchdog_trips += 1
            self._status_msg(P.E_WATCHDOG)
        if sample_due:
            # one sample for the periods crossed, never a burst; the periods without
            # one (a stalled device, ticks skipped) advance seq in 1.1 (PROTOCOL.md §3.2)
            skipped = periods if self.stalled else periods - 1
            if skipped:
                self.overrun = True
                self.skipped_periods += skipped
                if self.session_minor >= 1:
                    self.seq = (self.seq + skipped) & 0xFFFFFFFF
            if not self.stalled:
                self.tx.append(self.sample())


# ------------------------------------------------------------------- transports
class PtyLink:
    """POSIX pseudo-terminal: the host opens the slave path like a serial port."""

    def __init__(self, link_path: str | None = None) -> None:
        if not hasattr(os, "openpty"):
            raise PlantError("pseudo-terminals are POSIX-only; on Windows use `rtctl emulate --tcp PORT` "
                             "and connect with --port socket://127.0.0.1:PORT (or a com0com pair)")
        import tty
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)                    # no echo, no CR/LF translation: a binary link
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self._slave)
        self.url = self.path
        self.link = None
        if link_path:
            if os.path.islink(link_path) and os.path.exists(link_path):
                # A pty slave exists only while its master is open: another emulator serves it.
                target = os.readlink(link_path)
                self.close()
                raise PlantError(f"--link {link_path!r} is live (-> {target}, served by another "
                                 "`rtctl emulate`); stop that one first or choose another --link path")
            try:
                if os.path.islink(link_path):          # dangling: left by an emulator that died
                    os.unlink(link_path)
                os.symlink(self.path, link_path)
            except OSError as e:
                self.close()
                raise PlantError(f"cannot create --link {link_path!r} ({e.strerror}); choose a writable "
                                 "path that is not an existing file") from None
            self.link = link_path
            self.url = link_path

    def fileno(self) -> int:
        return self.master

    def read(self) -> bytes:
        try:
            return os.read(self.master, 4096)
        except BlockingIOError:
            return b""
        except OSError as e:
            if e.errno == errno.EIO:               # no slave open: nothing to read
                return b""
            raise

    def write(self, data: bytes) -> int:
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0
        except OSError as e:
            if e.errno == errno.EIO:
                return len(data)                   # nobody listening: the bytes vanish
            raise

    def close(self) -> None:
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link:
            try:
                if os.readlink(self.link) == self.path:     # never delete another emulator's link
                    os.unlink(self.link)
            except OSError:
                pass
            self.link = None


class TcpLink:
    """127.0.0.1:PORT, one client at a time (`socket://127.0.0.1:PORT`)."""

    def __init__(self, port: int) -> None:
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind(("127.0.0.1", port))
        except OSError as e:
            self.server.close()
            raise PlantError(f"cannot listen on 127.0.0.1:{port} ({e.strerror}); pick another --tcp port "
                             "(0 = any free port)") from None
        self.server.listen(1)
        self.server.setblocking(False)
        self.client = None
        self.url = f"socket://127.0.0.1:{self.server.getsockname()[1]}"

    def fileno(self) -> int:
        return (self.client or self.server).fileno()

    def read(self) -> bytes:
        if self.client is None:
            try:
                self.client, _ = self.server.accept()
            except BlockingIOError:
                return b""
            self.client.setblocking(False)
            self.client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return b""
        try:
            data = self.client.recv(4096)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:                               # host went away: wait for the next one
            self.client.close()
            self.client = None
        return data

    def write(self, data: bytes) -> int:
        if self.client is None:
            return len(data)
        try:
            return self.client.send(data)
        except BlockingIOError:
            return 0
        except OSError:
            return len(data)

    def close(self) -> None:
        for s in (self.client, self.server):
            if s is not None:
                try:
                    s.close()
                except OSError:
                    pass


# ------------------------------------------------------------------- real-time loop
class Emulator:
    def __init__(self, link, device: Device, faults: Faults, catch_up: bool = False) -> None:
        self.link = link
        self.catch_up = catch_up
        self.unplug = False             # set by SIGUSR1: disconnect after the next tick
        self.operator_toggle = False    # set by SIGUSR2: hold the tip at operator_tip_m / let go
        self.operator_tip_m = 0.02
        self._t0 = 0
        self.device = device
        self.faults = faults
        self.rng = random.Random(faults.seed)
        self.stop_reason: str | None = None
        self.backlog = bytearray()
        self.dropped = self.corrupted = self.garbage = self.tx_overflow = 0
        self.overruns = self.skipped_ticks = self.max_late_us = 0

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason

    def _emit(self, frame: bytes) -> None:
        f, rng = self.faults, self.rng
        if f.drop and rng.random() < f.drop:
            self.dropped += 1
            return
        if f.corrupt and rng.random() < f.corrupt:
            b = bytearray(frame)
            i = rng.randrange(len(b) - 1)          # keep the delimiter: one corrupted frame
            b[i] ^= rng.randrange(1, 256)
            frame = bytes(b)
            self.corrupted += 1
        if f.garbage and rng.random() < f.garbage:
            frame = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))) + frame
            self.garbage += 1
        if len(self.backlog) + len(frame) > TX_BACKLOG_LIMIT:   # host not reading: drop, like a USB device
            self.tx_overflow += 1
            return
        self.backlog += frame

    def _flush(self) -> None:
        if self.backlog:
            n = self.link.write(bytes(self.backlog))
            del self.backlog[:n]

    def run(self) -> int:
        """Tick on absolute deadlines t0 + k·tick; between ticks, wait for host bytes.

        When this process misses ticks (a host stall — a real board never has
        one), the default re-anchors t0: device time and physics pause, the
        next sample carries ST_OVERRUN and the host merely sees a late sample.
        `catch_up` instead advances the physics over the missed ticks with the
        held command (the world does not wait) and skips their samples.
        Fault times count from the host's latest HELLO, in device time.
        """
        dev = self.device
        tick_ns = dev.base_tick_us * 1000
        self._t0 = time.monotonic_ns()
        k = 0
        f = self.faults
        while self.stop_reason is None:
            t0 = self._t0
            deadline = t0 + (k + 1) * tick_ns
            now = time.monotonic_ns()
            el = (now - t0) / 1e9 - (dev.hello_us / 1e6 if dev.hello_us is not None else math.inf)
            stalled = f.stall_at >= 0 and f.stall_at <= el < f.stall_at + f.stall_for
            if now < deadline:
                wait = (deadline - now) / 1e9
                if stalled:                                # the link is dead: hear and say nothing
                    time.sleep(wait)
                    continue
                w = [self.link] if self.backlog else []
                try:
                    rr, ww, _ = select.select([self.link], w, [], wait)
                except InterruptedError:
                    continue
                if rr:
                    self._receive()
                if ww:
                    self._flush()
                continue
            late = (now - deadline) // tick_ns              # whole ticks missed by this process
            self.max_late_us = max(self.max_late_us, (now - deadline) // 1000)
            if late:
                self.overruns += 1
                self.skipped_ticks += late
                if not self.catch_up:
                    self._t0 += late * tick_ns              # device time pauses with the process
                    late = 0
                    dev.overrun = True
            if not stalled:
                # what arrived while this process was not running counts as received
                # before the tick (a real device takes it in an interrupt)
                self._receive()
            dev.stalled = stalled
            if self.operator_toggle:
                self.operator_toggle = False
                rig = dev.rig
                rig.hold_tip(None if rig.held_tip is not None else self.operator_tip_m)
            k += 1 + late
            dev.tick(k * dev.base_tick_us, skipped=late)
            self._drain()
            if not stalled:
                self._flush()
            if self.unplug or (f.disconnect_at >= 0 and el >= f.disconnect_at):
                self._pull_cable("disconnect (SIGUSR1)" if self.unplug else
                                 f"disconnect fault at {f.disconnect_at:g} s")
        return 0

    def _pull_cable(self, reason: str) -> None:
        """Disconnect just after the host has answered this tick's sample (or after
        50 ms): a pty hang-up discards unread bytes, so the host's trip latency is
        measured from a fresh sample rather than from a stall of this process."""
        seen = self.device.commands_rx
        end = time.monotonic() + 0.05
        while self.device.commands_rx == seen and time.monotonic() < end:
            rr, _, _ = select.select([self.link], [], [], max(0.0, end - time.monotonic()))
            if rr:
                self._receive()
        self.request_stop(reason)

    def _receive(self) -> None:
        data = self.link.read()
        if data:
            self.device.receive(data, (time.monotonic_ns() - self._t0) // 1000)
            self._drain()
            self._flush()

    def _drain(self) -> None:
        tx = self.device.tx
        if tx:
            for frame in tx:
                self._emit(frame)
            tx.clear()

    def summary(self) -> str:
        d = self.device
        return (f"rtctl emulate: stopped ({self.stop_reason}); {d.ticks} ticks, {d.samples_sent} samples, "
                f"{d.decoder.frames_ok} frames received, {d.decoder.bad_frames} bad, "
                f"{d.watchdog_trips} watchdog trips; injected {self.dropped} dropped, "
                f"{self.corrupted} corrupted, {self.garbage} garbage; {self.tx_overflow} tx overflows; "
                f"{self.overruns} overruns ({self.skipped_ticks} ticks, {d.skipped_periods} sample periods "
                f"skipped), protocol 1.{d.minor}, latest tick "
                f"{self.max_late_us / 1000:.1f} ms late")


# ------------------------------------------------------------------- CLI
PROTOCOL_MINORS = {"1.0": 0, "1.1": 1}        # --protocol: the version the emulated firmware speaks
LINK_PARAM_KEYS = ("EI", "c", "I", "rho", "L", "T")


def parse_link_params(spec: str) -> dict:
    """`EI=0.15,c=0.05,I=0.0024` → {"EI": 0.15, ...} (the link preset's overrides)."""
    out: dict = {}
    for item in (spec or "").split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, val = item.partition("=")
        key = key.strip()
        if key not in LINK_PARAM_KEYS:
            raise ConfigError(f"--link-param {item!r}: unknown key; use {', '.join(LINK_PARAM_KEYS)}")
        try:
            v = float(val)
            if not sep or not math.isfinite(v) or v < 0.0 or (v == 0.0 and key not in ("c", "T")):
                raise ValueError
        except ValueError:
            raise ConfigError(f"--link-param {item!r}: the value must be a positive number "
                              "(c and T may be 0)") from None
        out[key] = v
    return out


def main(args) -> int:
    if not 10.0 <= args.rate <= 20_000.0:
        raise ConfigError(f"--rate {args.rate:g} is out of range; allowed: 10 to 20000 Hz")
    tick_us = round(1e6 / args.rate)
    if abs(1e6 / tick_us - args.rate) > 1e-6 * args.rate:
        raise ConfigError(f"--rate {args.rate:g} Hz has no whole-microsecond period; use e.g. 1000, 500, 2000")
    if not 5 <= args.watchdog_ms <= 60_000:
        raise ConfigError(f"--watchdog-ms {args.watchdog_ms} is out of range; allowed: 5 to 60000")
    if not 1 <= args.counts_per_rev <= 2 ** 31 - 1:
        raise ConfigError(f"--counts-per-rev {args.counts_per_rev} must be a positive integer")
    if args.backlash is not None and not 0.0 <= args.backlash <= 1.0:
        raise ConfigError(f"--backlash {args.backlash:g} is out of range; allowed: 0 (none) to 1 rad")
    if not (abs(args.tip) < 0.2 and args.strain_noise >= 0.0 and 0.0 <= args.hub_friction <= 10.0):
        raise ConfigError("--tip must be within ±0.2 m, --strain-noise >= 0 and --hub-friction 0..10 N m s/rad")
    if not (math.isfinite(args.strain_gain) and args.strain_gain > 0.0):
        raise ConfigError(f"--strain-gain {args.strain_gain:g} must be a positive number of volts per 1/m")
    faults = Faults.parse(args.faults)
    motor = MOTORS[args.motor]
    rig = EmulatedRig(tick_us * 1e-6, motor=motor, rig=RIG_OF_MOTOR.get(args.motor, args.motor),
                      link=args.link_model, counts_per_rev=args.counts_per_rev,
                      tip0_m=args.tip, strain_noise_v=args.strain_noise, hub_friction_nm_s=args.hub_friction,
                      seed=faults.seed, link_overrides=parse_link_params(args.link_param),
                      strain_gain_v_per_curvature=args.strain_gain, backlash_rad=args.backlash)
    if args.reported_strain_gain is not None and not (math.isfinite(args.reported_strain_gain)
                                                     and args.reported_strain_gain >= 0.0):
        raise ConfigError(f"--reported-strain-gain {args.reported_strain_gain:g} must be >= 0 volts per 1/m "
                          "(0 = the device reports no gain)")
    device = Device(rig, base_tick_us=tick_us, watchdog_ms=args.watchdog_ms, volt_limit=motor.volt_limit,
                    protocol_minor=PROTOCOL_MINORS[args.protocol], reported_gain=args.reported_strain_gain)
    if args.tcp is not None:
        if not 0 <= args.tcp <= 65535:
            raise ConfigError(f"--tcp {args.tcp} is not a TCP port (0..65535)")
        link = TcpLink(args.tcp)
    else:
        link = PtyLink(args.link)
    emu = Emulator(link, device, faults, catch_up=args.catch_up)
    if not (math.isfinite(args.operator_tip) and 0.0 < abs(args.operator_tip) <= 100.0):
        raise ConfigError(f"--operator-tip {args.operator_tip:g} must be 0 < |MM| <= 100")
    emu.operator_tip_m = args.operator_tip * 1e-3
    previous = {}

    def on_signal(signum, _frame):
        emu.request_stop(signal.Signals(signum).name)

    for name in ("SIGTERM", "SIGINT", "SIGHUP"):
        if hasattr(signal, name):
            previous[name] = signal.signal(getattr(signal, name), on_signal)
    if hasattr(signal, "SIGUSR1"):                       # "pull the plug" on demand
        previous["SIGUSR1"] = signal.signal(signal.SIGUSR1, lambda s, f: setattr(emu, "unplug", True))
    if hasattr(signal, "SIGUSR2"):                       # the operator holds / lets go of the tip
        previous["SIGUSR2"] = signal.signal(signal.SIGUSR2, lambda s, f: setattr(
            emu, "operator_toggle", True))
    from rtctl.loop.rt import RealtimeSetup
    rt = RealtimeSetup(priority=max(0, min(99, args.rt_priority)), lock_memory=True,
                       enabled=args.rt_priority > 0)
    try:
        rt.__enter__()
        # The simulator's imports leave ~10^5 objects; a full collection over them
        # stalls for tens of ms. Freeze them out of the collector's view (the tick
        # path itself allocates only acyclic objects).
        gc.collect()
        gc.freeze()
        print(f"port: {link.url}", flush=True)
        print(f"rtctl emulate: {args.rate:g} Hz device clock, {args.link_model} link, {args.motor} motor, "
              f"watchdog <= {args.watchdog_ms} ms, faults: {args.faults}; connect with "
              f"`rtctl run --plant serial --port {link.url}`; host: {', '.join(rt.notes) or '-'}",
              file=sys.stderr, flush=True)
        emu.run()
    finally:
        rt.__exit__(None, None, None)
        link.close()
        for name, h in previous.items():
            signal.signal(getattr(signal, name), h)
        print(emu.summary(), file=sys.stderr, flush=True)
    return 0
