"""A FAKE of Quanser's Python HIL API (`quanser.hardware`) — a test double.

It is NOT the Quanser SDK and talks to no hardware.  It exists so the whole
Quanser driver path (open, hardware-timed reads, watchdog, safe stop, close)
runs in CI on machines without a rig.  What it reproduces, on purpose:

* the same names and signatures as `quanser.hardware`: `HIL(card_type,
  card_identifier)`, `read_analog/read_encoder/read_other/read_digital/
  write_analog/write_digital/write_other(channels, num_channels, buffer)`,
  `set_encoder_counts`, `set_digital_directions`, the `task_*` functions,
  the `watchdog_*` functions, `close`, `is_valid`; `HILError(error_code)`
  with a negative Quanser error code and `get_error_message()`; `Clock`,
  `BufferOverflowMode`, `DigitalState`;
* the wrapper's memory contract, strictly: the real wrapper hands raw array
  memory to C (`ffi.from_buffer("t_uint32[]", channels)`), so a wrong dtype,
  a too-short or a non-contiguous array reads or writes wrong memory without
  any error.  The fake raises `DtypeMisuse` in exactly those cases;
* `task_read` blocks until the next sample of the task's clock (monotonic
  clock, or a virtual clock for lock-step tests), with a task buffer of
  `samples_in_buffer` samples and the documented overflow modes (error by
  default; overwrite/discard on request; wait/synchronized are refused,
  as on hardware cards);
* a watchdog that expires when not reloaded within its timeout: outputs go to
  the configured expiration states, further writes fail (the card is
  "protected" until `watchdog_clear`), `watchdog_reload` returns False, and
  the expiry is recorded;
* a plant inside it: the FD flexible-link model from `sim_backend`
  (`LinkModel` + exact `ZOHPropagator`) driven by the motor volts through the
  DC-motor model (back-EMF included), sensed as quantised encoder counts,
  tachometer counts/s, motor current, potentiometer and strain-gauge volts.

Every write is logged; `FakeBoard.state()` and the JSON state file
(`state_file`) expose the final outputs to tests, across processes too.
Assumptions that could not be checked against a real card are marked
"(assumed)" below and in docs/quanser.md.
"""

from __future__ import annotations

import array
import atexit
import collections
import json
import math
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from rtctl.rig import MotorDrive, load_rig

# The fake gauge's z(L)/z''(0) default: the ROTFLEX link's static tip-load shape L²/3.
ROTFLEX_TIP_PER_CURVATURE = load_rig("rotflex").link.tip_per_curvature

# -- error codes (Quanser's QERR_* numbers; the API raises HILError(-code)) --
QERR_NOT_SUPPORTED = 6
QERR_INVALID_CARD_HANDLE = 88
QERR_INVALID_TASK_HANDLE = 105
QERR_BOARD_NOT_FOUND = 108
QERR_BUFFER_OVERFLOW = 111
QERR_INVALID_ANALOG_INPUT_CHANNEL = 121
QERR_INVALID_ENCODER_INPUT_CHANNEL = 124
QERR_INVALID_DIGITAL_INPUT_CHANNEL = 127
QERR_INVALID_OTHER_INPUT_CHANNEL = 130
QERR_INVALID_ANALOG_OUTPUT_CHANNEL = 133
QERR_INVALID_DIGITAL_OUTPUT_CHANNEL = 139
QERR_INVALID_OTHER_OUTPUT_CHANNEL = 142
QERR_CLOCK_NOT_SUPPORTED = 144
QERR_HARDWARE_CLOCK_IN_USE = 145
QERR_CLOCK_FREQUENCY_TOO_HIGH = 150
QERR_TOO_MANY_SAMPLES_FOR_BUFFER = 159
QERR_UNRECOGNIZED_BOARD_TYPE = 179
QERR_INVALID_NUMBER_OF_SAMPLES_IN_BUFFER = 320
QERR_DIGITAL_OUTPUT_LOCKED = 430
QERR_ANALOG_OUTPUT_LOCKED = 431
QERR_HIL_WATCHDOG_SET_ANALOG_EXPIRATION_STATE_NOT_SUPPORTED = 591
QERR_ANALOG_EXPIRATION_STATE_NOT_ZERO = 601
QERR_DIGITAL_EXPIRATION_STATE_NOT_TRISTATE = 602

_MESSAGES = {
    QERR_NOT_SUPPORTED: "The operation is not supported by this card.",
    QERR_INVALID_CARD_HANDLE: "The card handle is invalid (the card is not open).",
    QERR_INVALID_TASK_HANDLE: "The task handle is invalid.",
    QERR_BOARD_NOT_FOUND: "The specified board could not be found. Check that it is connected and powered.",
    QERR_BUFFER_OVERFLOW: "For a read operation, the buffer has overflowed. The sampling frequency is too "
                          "fast for the rate at which data is being read from the buffer.",
    QERR_INVALID_ANALOG_INPUT_CHANNEL: "An invalid analog input channel was specified.",
    QERR_INVALID_ENCODER_INPUT_CHANNEL: "An invalid encoder input channel was specified.",
    QERR_INVALID_DIGITAL_INPUT_CHANNEL: "An invalid digital input channel was specified.",
    QERR_INVALID_OTHER_INPUT_CHANNEL: "An invalid other input channel was specified.",
    QERR_INVALID_ANALOG_OUTPUT_CHANNEL: "An invalid analog output channel was specified.",
    QERR_INVALID_DIGITAL_OUTPUT_CHANNEL: "An invalid digital output channel was specified.",
    QERR_INVALID_OTHER_OUTPUT_CHANNEL: "An invalid other output channel was specified.",
    QERR_CLOCK_NOT_SUPPORTED: "The specified clock is not supported by this card.",
    QERR_HARDWARE_CLOCK_IN_USE: "The hardware clock is already in use by another task.",
    QERR_CLOCK_FREQUENCY_TOO_HIGH: "The clock frequency is too high for this card.",
    QERR_TOO_MANY_SAMPLES_FOR_BUFFER: "More samples were requested than the task buffer holds.",
    QERR_UNRECOGNIZED_BOARD_TYPE: "The board type is not recognized.",
    QERR_INVALID_NUMBER_OF_SAMPLES_IN_BUFFER: "The number of samples in the task buffer is invalid.",
    QERR_DIGITAL_OUTPUT_LOCKED: "The digital outputs are locked: the watchdog expired (call watchdog_clear).",
    QERR_ANALOG_OUTPUT_LOCKED: "The analog outputs are locked: the watchdog expired (call watchdog_clear).",
    QERR_HIL_WATCHDOG_SET_ANALOG_EXPIRATION_STATE_NOT_SUPPORTED:
        "This card does not support setting analog expiration states for the watchdog.",
    QERR_ANALOG_EXPIRATION_STATE_NOT_ZERO: "The analog expiration states must be 0 V for this card.",
    QERR_DIGITAL_EXPIRATION_STATE_NOT_TRISTATE: "The digital expiration states must be tristate for this card.",
}

INFINITE = -1   # task_start num_samples for "run until task_stop"


class HILError(Exception):
    """Like quanser.hardware.HILError: carries a negative Quanser error code;
    str() is just that number — the text comes from get_error_message()."""

    def __init__(self, error_code: int):
        self.error_code = error_code

    def get_error_message(self, locale=None, buffer_size=-1) -> str:
        return _MESSAGES.get(-self.error_code, f"Unknown Quanser error {self.error_code}.")


class DtypeMisuse(TypeError):
    """Raised where the real wrapper would silently misread or overrun memory."""


class Clock:
    SYSTEM_CLOCK_4, SYSTEM_CLOCK_3, SYSTEM_CLOCK_2, SYSTEM_CLOCK_1 = -4, -3, -2, -1
    HARDWARE_CLOCK_0, HARDWARE_CLOCK_1, HARDWARE_CLOCK_2, HARDWARE_CLOCK_3 = 0, 1, 2, 3


class BufferOverflowMode:
    ERROR_ON_OVERFLOW = 0
    OVERWRITE_ON_OVERFLOW = 1
    DISCARD_ON_OVERFLOW = 2
    WAIT_ON_OVERFLOW = 3       # simulated cards only
    SYNCHRONIZED = 4           # simulated cards only


class DigitalState:
    LOW, HIGH, TRISTATE, NO_CHANGE = 0, 1, 2, 3


# -- the memory contract -------------------------------------------------------
_ARRAY_TYPECODES = {"I": np.uint32, "i": np.int32, "d": np.float64, "b": np.int8}


def _as_array(buf, dtype, count: int, what: str, *, writable: bool) -> np.ndarray:
    """View `buf` as the C array the wrapper would hand to the HIL library,
    refusing every case where that view would be wrong."""
    dtype = np.dtype(dtype)
    if count == 0 and buf is None:
        return np.zeros(0, dtype)
    if buf is None:
        raise DtypeMisuse(f"{what} is None but {count} elements were requested")
    if isinstance(buf, array.array):
        want = _ARRAY_TYPECODES.get(buf.typecode)
        if want is None or np.dtype(want) != dtype:
            raise DtypeMisuse(f"{what} is array('{buf.typecode}'); the wrapper reads it as {dtype} "
                              "memory, which would give wrong values")
        arr = np.frombuffer(buf, dtype=dtype)
    elif isinstance(buf, np.ndarray):
        if buf.dtype != dtype:
            raise DtypeMisuse(f"{what} has dtype {buf.dtype}; the wrapper reinterprets its memory as "
                              f"{dtype}, which would silently give wrong values")
        if not buf.flags.c_contiguous:
            raise DtypeMisuse(f"{what} is not C-contiguous; the wrapper needs one flat buffer")
        arr = buf.reshape(-1)
    else:
        raise DtypeMisuse(f"{what} must be a numpy array of {dtype} (got {type(buf).__name__}); "
                          "the wrapper passes raw buffer memory to C")
    if arr.size < count:
        raise DtypeMisuse(f"{what} holds {arr.size} elements but {count} were requested; the wrapper "
                          "would read or write past its end")
    if writable and not arr.flags.writeable:
        raise DtypeMisuse(f"{what} is read-only but the card writes into it")
    return arr


def _num(n, what: str) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise DtypeMisuse(f"{what} must be a non-negative integer, got {n!r}")
    return int(n)


# -- clocks --------------------------------------------------------------------
class MonotonicClock:
    """Real time: task_read really blocks."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep_until(self, t: float) -> None:
        while True:
            dt = t - self.now()
            if dt <= 0:
                return
            time.sleep(dt)

    def sleep(self, dt: float) -> None:
        self.sleep_until(self.now() + dt)


class VirtualClock:
    """Simulated time for lock-step tests: blocking advances time instantly."""

    def __init__(self):
        self._t = 0.0

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        self._t = max(self._t, t)

    def sleep(self, dt: float) -> None:
        self._t += max(0.0, dt)


# -- the plant inside the card -------------------------------------------------
class LinkPhysics:
    """sim_backend's FD flexible link driven by motor volts (exact ZOH).

    With the amplifier enabled the hub torque is tau = g V - b theta_dot,
    g = eta_g K_g eta_m k_t / R_m and b = g K_g k_m (back-EMF); disabled, the
    armature is open and the motor delivers no torque (a second model with
    no input and no back-EMF damping).  `[fake.sim]` holds the hidden link
    truth: the rig whose link it is (`rig`, or its older name `preset`; a rig
    name or file, default rotflex), Link overrides (EI, c, I, ...), the viscous
    hub friction `hub_friction_nm_s` (in both, default 0) and `tip0_m`."""

    def __init__(self, motor, sim: dict, dt: float):
        from sim_backend.integrators import ZOHPropagator
        from sim_backend.model import LinkModel

        sim = dict(sim)
        tip0 = float(sim.pop("tip0_m", 0.0))
        friction = float(sim.pop("hub_friction_nm_s", 0.0))
        rig = sim.pop("rig", None) or sim.pop("preset", "rotflex")
        sim.pop("preset", None)
        params = load_rig(str(rig)).link.with_overrides(**sim)
        drive = MotorDrive(motor)
        self.motor = motor
        self._on = LinkModel(params, input_gain=drive.input_gain, hub_damping=drive.hub_damping(friction))
        self._off = LinkModel(params, input_gain=1.0, hub_damping=friction)
        self._zoh = ZOHPropagator
        self.L = params.L
        self.x = self._on.initial_state(tip=tip0)
        self.set_dt(dt)

    def set_dt(self, dt: float) -> None:
        self.dt = float(dt)
        self._p_on = self._zoh(self._on, self.dt)
        self._p_off = self._zoh(self._off, self.dt)

    def step(self, volts: float, enabled: bool) -> None:
        if enabled:
            self._p_on.step(self.x, volts)
        else:
            self._p_off.step(self.x, 0.0)

    def outputs(self) -> tuple[float, float, float, float]:
        """(theta, theta_dot, z(L), z''(0))."""
        return self._on.outputs(self.x)

    def turn(self, rad: float) -> None:
        self.x[0] += rad


@dataclass
class RigWiring:
    """What each channel of the fake card is connected to (from the profile)."""

    card_type: str
    identifier: str
    encoder_channel: int = 0
    counts_per_rev: int = 2048
    encoder_sign: int = 1
    motor_channel: int = 0
    enable_channel: int = -1
    enable_active_high: bool = True
    current_channel: int = -1
    strain_channel: int = -1
    pot_channel: int = -1
    pot_rad_per_volt: float = -0.6144
    tach_channel: int = -1
    led_channels: tuple = ()
    fault_lines: tuple = ()
    # hidden truth
    strain_offset_v: float = 0.0
    strain_tip_m_per_volt: float = 0.01
    tip_per_curvature: float = ROTFLEX_TIP_PER_CURVATURE
    strain_noise_v: float = 0.0
    pot_offset_v: float = 0.0
    seed: int = 0
    n_analog_in: int = 2
    n_analog_out: int = 1
    n_encoders: int = 1
    n_digital: int = 8


# Card capabilities (assumed where marked): which watchdog expiration states
# each card accepts and the highest task rate.
@dataclass(frozen=True)
class CardCaps:
    analog_expiration: str          # "none" (unsupported), "zero" (0 V only), "any"
    digital_expiration: str         # "any" or "tristate" (Q8 series)
    max_rate_hz: float
    clocks: tuple = (Clock.HARDWARE_CLOCK_0, Clock.HARDWARE_CLOCK_1, Clock.SYSTEM_CLOCK_1)


CARD_CAPS = {
    "qube_servo2_usb": CardCaps("none", "any", 2000.0),     # (assumed) enable line only
    "qube_servo3_usb": CardCaps("none", "any", 2000.0),     # (assumed)
    "q2_usb": CardCaps("zero", "any", 10000.0),             # (assumed)
    "q8_usb": CardCaps("zero", "tristate", 10000.0),        # Q8 series: 0 V + tristate
}


class _Task:
    def __init__(self, board, samples_in_buffer, ai, enc, di, oth):
        self.board = board
        self.size = samples_in_buffer
        self.ai, self.enc, self.di, self.oth = ai, enc, di, oth
        self.mode = BufferOverflowMode.ERROR_ON_OVERFLOW
        self.buffer: collections.deque = collections.deque()
        self.running = False
        self.deleted = False
        self.rate = 0.0
        self.t0 = 0.0
        self.produced = 0          # samples taken so far
        self.total = INFINITE
        self.overflows = 0
        self.overflow_pending = False


class FakeBoard:
    """One fake card plus the rig wired to it.  Thread-safe (one lock)."""

    def __init__(self, wiring: RigWiring, physics, clock=None, state_file: str = ""):
        if wiring.card_type not in CARD_CAPS:
            raise ValueError(f"fake card type {wiring.card_type!r} unknown")
        self.w = wiring
        self.caps = CARD_CAPS[wiring.card_type]
        self.physics = physics
        self.clock = clock or MonotonicClock()
        self.state_file = state_file
        self.lock = threading.RLock()
        self.rng = np.random.default_rng(wiring.seed)
        self.is_open = False
        self.opened_count = 0
        self.analog_out = {c: 0.0 for c in range(wiring.n_analog_out)}
        self.digital_out = {c: DigitalState.LOW for c in range(wiring.n_digital)}
        self.digital_in = {c: 0 for c in range(wiring.n_digital)}
        self.other_out = {c: 0.0 for c in wiring.led_channels}
        self.digital_dirs_out: set[int] = set()
        self.encoder_offset = 0
        self.t_phys = 0.0
        self.hold_tip_m: float | None = None   # "operator holds the tip" (calibration)
        self.tasks: list[_Task] = []
        self.log: collections.deque = collections.deque(maxlen=200_000)
        self.writes = 0
        self.wd_analog: dict[int, float] = {}
        self.wd_digital: dict[int, int] = {}
        self.wd_other: dict[int, float] = {}
        self.wd_timeout = 0.0
        self.wd_running = False
        self.wd_last_reload = 0.0
        self.wd_expired = False
        self.wd_expirations: list[dict] = []
        self.reloads = 0
        self.close_count = 0
        self.injected: dict[str, tuple[int, int]] = {}
        if state_file:
            atexit.register(self.write_state)

    # -- test hooks: a simulated operator and injected SDK errors ------------
    def operator_hold_tip(self, z_m: float | None) -> None:
        """The operator holds the tip at z_m (None = lets go)."""
        with self.lock:
            self.poll()
            self.hold_tip_m = None if z_m is None else float(z_m)

    def operator_turn_hub(self, rad: float) -> None:
        """The operator turns the (disabled) hub by hand."""
        with self.lock:
            self.poll()
            self.physics.turn(rad)

    def inject_error(self, method: str, code: int, count: int = 1) -> None:
        """The next `count` calls of HIL.<method> raise HILError(-code)."""
        with self.lock:
            self.injected[method] = (code, count)

    def take_injected(self, method: str) -> None:
        hit = self.injected.get(method)
        if hit:
            code, count = hit
            if count <= 1:
                del self.injected[method]
            else:
                self.injected[method] = (code, count - 1)
            raise HILError(-code)

    # -- physics ----------------------------------------------------------
    def amplifier_enabled(self) -> bool:
        ch = self.w.enable_channel
        if ch < 0:
            return True                        # no enable line: the amplifier is always on
        s = self.digital_out.get(ch, DigitalState.LOW)
        if s == DigitalState.TRISTATE:
            return False                       # floating enable: amplifier off (assumed pull-down)
        return (s == DigitalState.HIGH) == self.w.enable_active_high

    def _motor_volts(self) -> float:
        v = self.analog_out.get(self.w.motor_channel, 0.0)
        return max(-15.0, min(15.0, v))          # the amplifier's own rail

    def _expire_watchdog(self, t: float) -> None:
        self.wd_expired = True
        before = {"analog_out": dict(self.analog_out), "enabled": self.amplifier_enabled()}
        self.analog_out.update(self.wd_analog)
        for ch, s in self.wd_digital.items():
            if s != DigitalState.NO_CHANGE:
                self.digital_out[ch] = s
        self.other_out.update(self.wd_other)
        self.wd_expirations.append({"t": t, "before": before, "after": {
            "analog_out": dict(self.analog_out), "enabled": self.amplifier_enabled()}})
        self.log.append((t, "watchdog_expired", (), ()))

    def advance_to(self, t: float) -> None:
        """Integrate the rig up to board time t (whole physics steps), applying a
        watchdog expiry at the step where it happens."""
        dt = self.physics.dt
        while self.t_phys + dt <= t + 1e-12:
            if self.wd_running and not self.wd_expired and self.t_phys >= self.wd_last_reload + self.wd_timeout:
                self._expire_watchdog(self.wd_last_reload + self.wd_timeout)
            self.physics.step(self._motor_volts(), self.amplifier_enabled())
            self.t_phys += dt
        if self.wd_running and not self.wd_expired and t > self.wd_last_reload + self.wd_timeout:
            self._expire_watchdog(self.wd_last_reload + self.wd_timeout)

    def poll(self) -> float:
        t = self.clock.now()
        self.advance_to(t)
        return t

    # -- sensors ----------------------------------------------------------
    def _truth(self):
        th, thd, ztip, zpp0 = self.physics.outputs()
        if self.hold_tip_m is not None:             # static tip-load shape: z''(0) = 3 z / L^2
            ztip = self.hold_tip_m
            zpp0 = 3.0 * ztip / self.physics.L ** 2
        return th, thd, ztip, zpp0

    def encoder_counts(self, ch: int) -> int:
        th = self._truth()[0]
        raw = math.floor(self.w.encoder_sign * th * self.w.counts_per_rev / (2 * math.pi) + 0.5)
        return int(np.int32(raw + self.encoder_offset))

    def analog_in(self, ch: int) -> float:
        th, thd, _, zpp0 = self._truth()
        w = self.w
        if ch == w.current_channel:
            if not self.amplifier_enabled():
                return 0.0
            m = self.physics.motor
            return (self._motor_volts() - m.emf_per_rad_s * thd) / m.R_m
        if ch == w.strain_channel:
            v = w.strain_offset_v + zpp0 * w.tip_per_curvature / w.strain_tip_m_per_volt
            if w.strain_noise_v:
                v += float(self.rng.normal(0.0, w.strain_noise_v))
            return max(-10.0, min(10.0, v))
        if ch == w.pot_channel:
            # absolute angle within one turn, centred on 0; 10 V span of the ADC
            wrapped = math.remainder(th, 2 * math.pi)
            return max(-10.0, min(10.0, w.pot_offset_v + wrapped / w.pot_rad_per_volt))
        return 0.0

    def other_in(self, ch: int) -> float:
        if ch == self.w.tach_channel:
            return self.w.encoder_sign * self._truth()[1] * self.w.counts_per_rev / (2 * math.pi)
        return 0.0

    def write_state(self) -> None:
        if not self.state_file:
            return
        try:
            tmp = self.state_file + ".tmp"
            with open(tmp, "w", encoding="utf-8") as f:
                json.dump(self.state(), f, indent=1)
            os.replace(tmp, self.state_file)
        except OSError:
            pass

    def state(self) -> dict:
        """Final/current outputs, for tests."""
        with self.lock:
            return {
                "card_type": self.w.card_type, "identifier": self.w.identifier,
                "is_open": self.is_open, "close_count": self.close_count,
                "analog_out": {str(k): v for k, v in self.analog_out.items()},
                "motor_volts": self.analog_out.get(self.w.motor_channel, 0.0),
                "digital_out": {str(k): int(v) for k, v in self.digital_out.items()},
                "amplifier_enabled": self.amplifier_enabled(),
                "led": [self.other_out.get(c, 0.0) for c in self.w.led_channels],
                "tasks_alive": sum(1 for t in self.tasks if not t.deleted),
                "tasks_running": sum(1 for t in self.tasks if t.running),
                "watchdog_running": self.wd_running, "watchdog_expired": self.wd_expired,
                "watchdog_expirations": self.wd_expirations, "watchdog_reloads": self.reloads,
                "writes": self.writes, "t": self.clock.now(),
            }


_VALID_CHANNELS = {
    "analog_in": lambda b, c: 0 <= c < b.w.n_analog_in,
    "encoder": lambda b, c: 0 <= c < b.w.n_encoders,
    "digital_in": lambda b, c: 0 <= c < b.w.n_digital,
    "other_in": lambda b, c: c == b.w.tach_channel,
    "analog_out": lambda b, c: 0 <= c < b.w.n_analog_out,
    "digital_out": lambda b, c: 0 <= c < b.w.n_digital,
    "other_out": lambda b, c: c in b.w.led_channels,
}
_INVALID_CODE = {
    "analog_in": QERR_INVALID_ANALOG_INPUT_CHANNEL, "encoder": QERR_INVALID_ENCODER_INPUT_CHANNEL,
    "digital_in": QERR_INVALID_DIGITAL_INPUT_CHANNEL, "other_in": QERR_INVALID_OTHER_INPUT_CHANNEL,
    "analog_out": QERR_INVALID_ANALOG_OUTPUT_CHANNEL, "digital_out": QERR_INVALID_DIGITAL_OUTPUT_CHANNEL,
    "other_out": QERR_INVALID_OTHER_OUTPUT_CHANNEL,
}


class FakeHILModule:
    """Stands in for the `quanser.hardware` module: attributes HIL, HILError,
    Clock, BufferOverflowMode, DigitalState, bound to a set of fake boards."""

    HILError = HILError
    Clock = Clock
    BufferOverflowMode = BufferOverflowMode
    DigitalState = DigitalState
    DtypeMisuse = DtypeMisuse
    IS_FAKE = True

    def __init__(self, boards: list[FakeBoard]):
        self.boards = {(b.w.card_type, b.w.identifier): b for b in boards}
        module = self

        class HIL(_FakeHIL):
            _module = module
        self.HIL = HIL

    def board(self, card_type: str = None, identifier: str = None) -> FakeBoard:
        if card_type is None:
            return next(iter(self.boards.values()))
        return self.boards[(card_type, identifier)]


class _FakeHIL:
    """Method-for-method stand-in for quanser.hardware.HIL (see module doc)."""

    _module: FakeHILModule

    def __init__(self, card_type=None, card_identifier=None):
        self._board: FakeBoard | None = None
        if card_type is not None or card_identifier is not None:
            self.open(card_type, card_identifier)

    # -- configuration ------------------------------------------------------
    def open(self, card_type, card_identifier):
        self.close()
        if card_type not in CARD_CAPS:
            raise HILError(-QERR_UNRECOGNIZED_BOARD_TYPE)
        board = self._module.boards.get((card_type, str(card_identifier)))
        if board is None:
            raise HILError(-QERR_BOARD_NOT_FOUND)
        with board.lock:
            board.is_open = True
            board.opened_count += 1
            board.poll()
        self._board = board

    def close(self):
        b = self._board
        if b is None:
            return
        b.take_injected("close")
        with b.lock:
            b.poll()
            for t in b.tasks:            # closing the card ends its tasks
                t.running = False
                t.deleted = True
            b.wd_running = False
            b.is_open = False
            b.close_count += 1
        self._board = None
        b.write_state()

    def is_valid(self):
        return self._board is not None

    def _b(self) -> FakeBoard:
        if self._board is None:
            raise HILError(-QERR_INVALID_CARD_HANDLE)
        return self._board

    def _channels(self, b, kind, channels, num_channels) -> list[int]:
        n = _num(num_channels, f"num_{kind}_channels")
        arr = _as_array(channels, np.uint32, n, f"{kind} channels", writable=False)
        chans = [int(c) for c in arr[:n]]
        ok = _VALID_CHANNELS[kind]
        for c in chans:
            if not ok(b, c):
                raise HILError(-_INVALID_CODE[kind])
        return chans

    def set_digital_directions(self, input_channels, num_input_channels, output_channels,
                               num_output_channels):
        b = self._b()
        with b.lock:
            self._channels(b, "digital_in", input_channels, num_input_channels)
            outs = self._channels(b, "digital_out", output_channels, num_output_channels)
            b.digital_dirs_out.update(outs)

    def set_encoder_counts(self, channels, num_channels, buffer):
        b = self._b()
        with b.lock:
            chans = self._channels(b, "encoder", channels, num_channels)
            vals = _as_array(buffer, np.int32, len(chans), "encoder counts buffer", writable=False)
            b.poll()
            for c, v in zip(chans, vals):
                b.encoder_offset = 0
                b.encoder_offset = int(v) - b.encoder_counts(c)
            b.log.append((b.clock.now(), "set_encoder_counts", tuple(chans), tuple(int(v) for v in vals)))

    # -- immediate I/O ------------------------------------------------------
    def _read(self, method, kind, channels, num_channels, buffer, dtype, sense):
        b = self._b()
        b.take_injected(method)
        with b.lock:
            chans = self._channels(b, kind, channels, num_channels)
            out = _as_array(buffer, dtype, len(chans), f"{kind} buffer", writable=True)
            b.poll()
            for i, c in enumerate(chans):
                out[i] = sense(b, c)

    def read_analog(self, channels, num_channels, buffer):
        self._read("read_analog", "analog_in", channels, num_channels, buffer, np.float64, FakeBoard.analog_in)

    def read_encoder(self, channels, num_channels, buffer):
        self._read("read_encoder", "encoder", channels, num_channels, buffer, np.int32, FakeBoard.encoder_counts)

    def read_digital(self, channels, num_channels, buffer):
        self._read("read_digital", "digital_in", channels, num_channels, buffer, np.int8,
                   lambda b, c: b.digital_in.get(c, 0))

    def read_other(self, channels, num_channels, buffer):
        self._read("read_other", "other_in", channels, num_channels, buffer, np.float64, FakeBoard.other_in)

    def _write(self, kind, channels, num_channels, buffer, dtype, store, locked_code):
        b = self._b()
        b.take_injected("write_" + kind.split("_")[0])
        with b.lock:
            chans = self._channels(b, kind, channels, num_channels)
            vals = _as_array(buffer, dtype, len(chans), f"{kind} buffer", writable=False)
            t = b.poll()
            if b.wd_expired:
                raise HILError(-locked_code)
            for c, v in zip(chans, vals):
                store(b, c, v)
            b.writes += 1
            b.log.append((t, kind, tuple(chans), tuple(float(v) for v in vals[:len(chans)])))

    def write_analog(self, channels, num_channels, buffer):
        def store(b, c, v):
            b.analog_out[c] = float(v)
        self._write("analog_out", channels, num_channels, buffer, np.float64, store,
                    QERR_ANALOG_OUTPUT_LOCKED)

    def write_digital(self, channels, num_channels, buffer):
        def store(b, c, v):
            b.digital_out[c] = DigitalState.HIGH if int(v) else DigitalState.LOW
        self._write("digital_out", channels, num_channels, buffer, np.int8, store,
                    QERR_DIGITAL_OUTPUT_LOCKED)

    def write_other(self, channels, num_channels, buffer):
        def store(b, c, v):
            b.other_out[c] = float(v)
        self._write("other_out", channels, num_channels, buffer, np.float64, store,
                    QERR_ANALOG_OUTPUT_LOCKED)

    # -- tasks --------------------------------------------------------------
    def task_create_reader(self, samples_in_buffer, analog_channels, num_analog_channels,
                           encoder_channels, num_encoder_channels, digital_channels,
                           num_digital_channels, other_channels, num_other_channels):
        b = self._b()
        with b.lock:
            size = _num(samples_in_buffer, "samples_in_buffer")
            if size < 1:
                raise HILError(-QERR_INVALID_NUMBER_OF_SAMPLES_IN_BUFFER)
            ai = self._channels(b, "analog_in", analog_channels, num_analog_channels)
            enc = self._channels(b, "encoder", encoder_channels, num_encoder_channels)
            di = self._channels(b, "digital_in", digital_channels, num_digital_channels)
            oth = self._channels(b, "other_in", other_channels, num_other_channels)
            task = _Task(b, size, ai, enc, di, oth)
            b.tasks.append(task)
            return task

    def task_create_analog_reader(self, samples_in_buffer, channels, num_channels):
        return self.task_create_reader(samples_in_buffer, channels, num_channels, None, 0, None, 0, None, 0)

    def task_create_encoder_reader(self, samples_in_buffer, channels, num_channels):
        return self.task_create_reader(samples_in_buffer, None, 0, channels, num_channels, None, 0, None, 0)

    def task_create_other_reader(self, samples_in_buffer, channels, num_channels):
        return self.task_create_reader(samples_in_buffer, None, 0, None, 0, None, 0, channels, num_channels)

    def _task(self, task) -> _Task:
        b = self._b()
        if not isinstance(task, _Task) or task.board is not b or task.deleted:
            raise HILError(-QERR_INVALID_TASK_HANDLE)
        return task

    def task_set_buffer_overflow_mode(self, task, mode):
        with self._b().lock:
            t = self._task(task)
            if mode in (BufferOverflowMode.WAIT_ON_OVERFLOW, BufferOverflowMode.SYNCHRONIZED):
                raise HILError(-QERR_NOT_SUPPORTED)    # simulated cards only; this "is" hardware
            if mode not in (0, 1, 2):
                raise HILError(-QERR_NOT_SUPPORTED)
            t.mode = mode

    def task_get_buffer_overflows(self, task):
        with self._b().lock:
            return self._task(task).overflows

    def task_start(self, task, clock, frequency, num_samples):
        b = self._b()
        with b.lock:
            t = self._task(task)
            if clock not in b.caps.clocks:
                raise HILError(-QERR_CLOCK_NOT_SUPPORTED)
            if clock >= 0 and any(o.running and o is not t for o in b.tasks):
                raise HILError(-QERR_HARDWARE_CLOCK_IN_USE)
            if not (frequency > 0) or frequency > b.caps.max_rate_hz:
                raise HILError(-QERR_CLOCK_FREQUENCY_TOO_HIGH)
            b.poll()
            b.physics.set_dt(1.0 / frequency)   # samples fall on physics steps (expm: slow)
            now = b.clock.now()                  # the task starts when task_start returns
            t.rate, t.t0, t.total = float(frequency), now, int(num_samples)
            b.t_phys = now
            t.produced, t.overflows, t.overflow_pending = 0, 0, False
            t.buffer.clear()
            t.running = True

    def _produce(self, b: FakeBoard, t: _Task, now: float) -> None:
        """Take every sample due by `now` into the task buffer."""
        while t.running and (t.total < 0 or t.produced < t.total):
            ts = t.t0 + t.produced / t.rate
            if ts > now + 1e-12:
                break
            b.advance_to(ts)
            sample = ([b.analog_in(c) for c in t.ai], [b.encoder_counts(c) for c in t.enc],
                      [b.digital_in.get(c, 0) for c in t.di], [b.other_in(c) for c in t.oth], ts)
            t.produced += 1
            if len(t.buffer) >= t.size:
                t.overflows += 1
                if t.mode == BufferOverflowMode.ERROR_ON_OVERFLOW:
                    t.overflow_pending = True
                    continue
                if t.mode == BufferOverflowMode.DISCARD_ON_OVERFLOW:
                    continue
                t.buffer.popleft()          # overwrite the oldest
            t.buffer.append(sample)

    def task_read(self, task, num_samples, analog_buffer, encoder_buffer, digital_buffer, other_buffer):
        b = self._b()
        t = self._task(task)
        n = _num(num_samples, "num_samples")
        b.take_injected("task_read")
        ab = _as_array(analog_buffer, np.float64, n * len(t.ai), "task analog buffer", writable=True)
        eb = _as_array(encoder_buffer, np.int32, n * len(t.enc), "task encoder buffer", writable=True)
        db = _as_array(digital_buffer, np.int8, n * len(t.di), "task digital buffer", writable=True)
        ob = _as_array(other_buffer, np.float64, n * len(t.oth), "task other buffer", writable=True)
        if n > t.size:
            raise HILError(-QERR_TOO_MANY_SAMPLES_FOR_BUFFER)
        got = 0
        while got < n:
            with b.lock:
                self._task(task)
                now = b.clock.now()
                self._produce(b, t, now)
                if t.overflow_pending:
                    raise HILError(-QERR_BUFFER_OVERFLOW)
                while t.buffer and got < n:
                    a, e, d, o, _ts = t.buffer.popleft()
                    na, ne, nd, no = len(a), len(e), len(d), len(o)
                    ab[got * na:(got + 1) * na] = a
                    eb[got * ne:(got + 1) * ne] = e
                    db[got * nd:(got + 1) * nd] = d
                    ob[got * no:(got + 1) * no] = o
                    got += 1
                if got >= n or not t.running or (0 <= t.total <= t.produced):
                    b.advance_to(now)
                    return got
                t_next = t.t0 + t.produced / t.rate
            b.clock.sleep_until(t_next)      # block outside the lock, like the ISR-fed buffer
        return got

    def task_read_analog(self, task, num_samples, buffer):
        return self.task_read(task, num_samples, buffer, None, None, None)

    def task_read_encoder(self, task, num_samples, buffer):
        return self.task_read(task, num_samples, None, buffer, None, None)

    def task_read_other(self, task, num_samples, buffer):
        return self.task_read(task, num_samples, None, None, None, buffer)

    def task_stop(self, task):
        b = self._b()
        with b.lock:
            self._task(task).running = False

    def task_delete(self, task):
        b = self._b()
        with b.lock:
            t = self._task(task)
            t.running = False
            t.deleted = True

    def task_stop_all(self):
        b = self._b()
        with b.lock:
            for t in b.tasks:
                t.running = False

    def task_delete_all(self):
        b = self._b()
        with b.lock:
            for t in b.tasks:
                t.running = False
                t.deleted = True

    # -- watchdog -------------------------------------------------------------
    def watchdog_set_analog_expiration_state(self, channels, num_channels, voltages):
        b = self._b()
        with b.lock:
            chans = self._channels(b, "analog_out", channels, num_channels)
            vals = _as_array(voltages, np.float64, len(chans), "analog expiration states", writable=False)
            if b.caps.analog_expiration == "none":
                raise HILError(-QERR_HIL_WATCHDOG_SET_ANALOG_EXPIRATION_STATE_NOT_SUPPORTED)
            if b.caps.analog_expiration == "zero" and any(float(v) != 0.0 for v in vals[:len(chans)]):
                raise HILError(-QERR_ANALOG_EXPIRATION_STATE_NOT_ZERO)
            b.wd_analog.update({c: float(v) for c, v in zip(chans, vals)})

    def watchdog_set_digital_expiration_state(self, channels, num_channels, states):
        b = self._b()
        with b.lock:
            chans = self._channels(b, "digital_out", channels, num_channels)
            vals = _as_array(states, np.int32, len(chans), "digital expiration states", writable=False)
            if b.caps.digital_expiration == "tristate" and any(
                    int(v) not in (DigitalState.TRISTATE, DigitalState.NO_CHANGE) for v in vals[:len(chans)]):
                raise HILError(-QERR_DIGITAL_EXPIRATION_STATE_NOT_TRISTATE)
            b.wd_digital.update({c: int(v) for c, v in zip(chans, vals)})

    def watchdog_set_other_expiration_state(self, channels, num_channels, states):
        b = self._b()
        with b.lock:
            chans = self._channels(b, "other_out", channels, num_channels)
            vals = _as_array(states, np.float64, len(chans), "other expiration states", writable=False)
            b.wd_other.update({c: float(v) for c, v in zip(chans, vals)})

    def watchdog_start(self, timeout):
        b = self._b()
        with b.lock:
            now = b.poll()
            b.wd_timeout = float(timeout)
            b.wd_last_reload = now
            b.wd_running = True
            b.wd_expired = False

    def watchdog_reload(self):
        b = self._b()
        b.take_injected("watchdog_reload")
        with b.lock:
            now = b.poll()
            if b.wd_expired:
                return False
            b.wd_last_reload = now
            b.reloads += 1
            return True

    def watchdog_is_expired(self):
        b = self._b()
        with b.lock:
            b.poll()
            return b.wd_expired

    def watchdog_clear(self):
        b = self._b()
        with b.lock:
            b.poll()
            b.wd_expired = False
            b.wd_last_reload = b.clock.now()

    def watchdog_stop(self):
        b = self._b()
        with b.lock:
            b.poll()
            b.wd_running = False


def wiring_from_profile(profile) -> RigWiring:
    """The fake rig the profile describes (channels) with the profile's hidden truth."""
    p, f = profile, profile.fake
    return RigWiring(
        card_type=p.card.type, identifier=p.card.resolved_identifier(),
        encoder_channel=p.hub.encoder_channel, counts_per_rev=p.hub.counts_per_rev,
        encoder_sign=p.hub.encoder_sign, motor_channel=p.outputs.motor_channel,
        enable_channel=p.outputs.enable_channel, enable_active_high=p.outputs.enable_active_high,
        current_channel=p.current.channel, strain_channel=p.strain.channel,
        pot_channel=p.hub.pot_channel, pot_rad_per_volt=p.hub.pot_rad_per_volt,
        tach_channel=p.speed.tach_channel, led_channels=tuple(p.outputs.led_channels),
        fault_lines=tuple(p.outputs.fault_lines),
        strain_offset_v=f.strain_offset_v, strain_tip_m_per_volt=f.strain_tip_m_per_volt,
        tip_per_curvature=p.strain.tip_per_curvature, strain_noise_v=f.strain_noise_v,
        pot_offset_v=f.pot_offset_v, seed=f.seed,
        n_analog_in=max(2, p.strain.channel + 1, p.hub.pot_channel + 1, p.current.channel + 1),
        n_analog_out=max(1, p.outputs.motor_channel + 1),
        n_encoders=max(1, p.hub.encoder_channel + 1),
        n_digital=max(8, p.outputs.enable_channel + 1, *(c + 1 for c in p.outputs.fault_lines)),
    )


def module_for_profile(profile, *, virtual_clock: bool = False, state_file: str = "",
                       physics=None) -> FakeHILModule:
    """A fake `quanser.hardware` with one board wired as `profile` describes,
    the rig inside driven by sim_backend's model (or `physics`, for tests)."""
    if physics is None:
        physics = LinkPhysics(profile.motor.params(), profile.fake.sim, dt=1e-3)
    clock = VirtualClock() if virtual_clock else MonotonicClock()
    board = FakeBoard(wiring_from_profile(profile), physics, clock, state_file=state_file)
    return FakeHILModule([board])
