"""rtctl serial protocol 1.1 (speaks 1.0 too): pure encode/decode (no I/O). Spec: PROTOCOL.md.

A frame on the wire is ``COBS(type | body | crc16_le) 0x00``:

* ``type``  — one byte, host→device codes 0x01..0x7F, device→host 0x81..0xFF;
* ``body``  — the message's fixed-size little-endian fields (``MESSAGES``);
* ``crc16`` — CRC-16/CCITT-FALSE over type+body, sent little-endian;
* COBS (Cheshire & Baker) removes every 0x00 so 0x00 only ever ends a frame,
  which lets a receiver resynchronise after garbage at the next 0x00.

Everything here is deterministic and allocation-light so the plant can use it
on the hot path; `FrameDecoder` never raises on bad input — it counts.
"""

from __future__ import annotations

import binascii
import struct
from collections import namedtuple
from dataclasses import dataclass

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 1        # the newest minor this side speaks; a session runs at min(host, device)
MAGIC = b"RTCL"
DELIMITER = 0x00
CRC_INIT = 0xFFFF

# ---------------------------------------------------------------- status flags
# (SAMPLE.status and STATUS.status)
ST_ENABLED = 1 << 0        # output stage enabled (amplifier on)
ST_WATCHDOG = 1 << 1       # watchdog expired; latched until the next HELLO
ST_STREAMING = 1 << 2      # device-timed streaming is running
ST_SATURATED = 1 << 3      # last command was clipped to [cmd_min, cmd_max]
ST_HAS_CURRENT = 1 << 4    # SAMPLE.current is a real measurement
ST_RX_ERROR = 1 << 5       # a bad frame was received since the previous SAMPLE
ST_OVERRUN = 1 << 6        # the device missed one of its own sample deadlines
ST_FAULT = 1 << 7          # amplifier fault input asserted

STATUS_FLAG_NAMES = {ST_ENABLED: "enabled", ST_WATCHDOG: "watchdog", ST_STREAMING: "streaming",
                     ST_SATURATED: "saturated", ST_HAS_CURRENT: "has_current",
                     ST_RX_ERROR: "rx_error", ST_OVERRUN: "overrun", ST_FAULT: "fault"}

# ---------------------------------------------------------------- error codes
# (STATUS.code)
E_OK = 0
E_BAD_CRC = 1
E_BAD_FRAME = 2          # COBS error or wrong length for the type
E_UNKNOWN_TYPE = 3
E_BAD_VERSION = 4        # HELLO magic/major version not supported
E_BAD_RATE = 5           # START period unsupported (too fast / not a multiple of the base tick)
E_WATCHDOG = 6           # no COMMAND/HEARTBEAT within watchdog_ms: output 0, disabled
E_NOT_READY = 7          # COMMAND/START before a successful HELLO (or after a watchdog trip)
E_AMP_FAULT = 8
E_OVERRUN = 9

ERROR_NAMES = {E_OK: "ok", E_BAD_CRC: "bad CRC", E_BAD_FRAME: "bad frame",
               E_UNKNOWN_TYPE: "unknown message type", E_BAD_VERSION: "unsupported protocol version",
               E_BAD_RATE: "unsupported stream rate", E_WATCHDOG: "watchdog expired",
               E_NOT_READY: "not ready (no HELLO, or watchdog latched)",
               E_AMP_FAULT: "amplifier fault", E_OVERRUN: "device overrun"}

ACT_DAC = 0        # actuator_type: command units drive a DAC (volts)
ACT_PWM = 1        # command units are signed PWM duty

INFO_HAS_CURRENT = 1 << 0   # DEVICE_INFO.flags
INFO_HAS_ENABLE = 1 << 1
INFO_HAS_FAULT_IN = 1 << 2
INFO_BRAKES_WHEN_DISABLED = 1 << 3   # 1.1: disabled output shorts the motor (brake), else it coasts

NO_STRAIN_CHANNEL = 0xFF


@dataclass(frozen=True)
class MessageSpec:
    name: str
    code: int
    fields: tuple[str, ...]
    fmt: str                       # struct format of the body (little-endian)

    def __post_init__(self) -> None:
        object.__setattr__(self, "struct", struct.Struct("<" + self.fmt))
        object.__setattr__(self, "tuple", namedtuple(self.name.title().replace("_", ""), self.fields))

    @property
    def to_device(self) -> bool:
        return self.code < 0x80

    @property
    def payload_size(self) -> int:        # type + body + crc
        return 1 + self.struct.size + 2

    @property
    def frame_size(self) -> int:          # COBS adds 1 byte (payload < 254) + delimiter
        return self.payload_size + 2


MESSAGES: dict[str, MessageSpec] = {m.name: m for m in (
    # host → device
    MessageSpec("HELLO", 0x01, ("magic", "major", "minor", "watchdog_ms"), "4sBBH"),
    MessageSpec("COMMAND", 0x02, ("seq", "command", "enable", "flags"), "IhBB"),
    MessageSpec("HEARTBEAT", 0x03, ("seq",), "I"),
    MessageSpec("START", 0x04, ("period_us",), "I"),
    MessageSpec("STOP", 0x05, (), ""),
    MessageSpec("POLL", 0x06, (), ""),
    # device → host
    MessageSpec("DEVICE_INFO", 0x81,
                ("magic", "major", "minor", "n_encoders", "n_analog", "strain_channel",
                 "actuator_type", "flags", "reserved", "counts_per_rev", "adc_volts_per_lsb",
                 "current_amps_per_lsb", "cmd_volts_per_unit", "cmd_min", "cmd_max",
                 "max_rate_hz", "watchdog_ms", "timer_tick_ns", "name"),
                "4sBBBBBBBBIfffhhHHI16s"),
    MessageSpec("SAMPLE", 0x82,
                ("seq", "t_us", "encoder", "strain", "current", "applied", "status", "cmd_seq"),
                "IIiihhHI"),
    MessageSpec("STATUS", 0x83,
                ("code", "detail", "status", "rx_crc_errors", "rx_frame_errors", "watchdog_trips"),
                "BBHHHH"),
    # 1.1: sent right after DEVICE_INFO when the HELLO asked for minor >= 1
    MessageSpec("GAUGE_INFO", 0x84,
                ("v_per_curvature", "offset_v", "position_m", "lowpass_hz"), "ffff"),
)}
BY_CODE: dict[int, MessageSpec] = {m.code: m for m in MESSAGES.values()}
TO_DEVICE = frozenset(m.code for m in MESSAGES.values() if m.to_device)
TO_HOST = frozenset(m.code for m in MESSAGES.values() if not m.to_device)
MAX_PAYLOAD = max(m.payload_size for m in MESSAGES.values())
MAX_ENCODED = 64   # PROTOCOL.md §2: a longer run without 0x00 is junk (longest valid: MAX_PAYLOAD + 1)

SAMPLE = MESSAGES["SAMPLE"]
COMMAND = MESSAGES["COMMAND"]
Sample = SAMPLE.tuple
DeviceInfo = MESSAGES["DEVICE_INFO"].tuple
Status = MESSAGES["STATUS"].tuple
GaugeInfo = MESSAGES["GAUGE_INFO"].tuple


def session_minor(host_minor: int, device_minor: int) -> int:
    """The minor version a session runs at (PROTOCOL.md §8): the lower of the two."""
    return min(host_minor, device_minor)


class ProtocolError(ValueError):
    """A single frame could not be decoded (only raised by the one-shot helpers)."""


# ---------------------------------------------------------------- CRC, COBS
def crc16(data: bytes, init: int = CRC_INIT) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0
    (check value over b"123456789" = 0x29B1). binascii.crc_hqx is exactly this
    polynomial, unreflected, with a caller-chosen initial value."""
    return binascii.crc_hqx(data, init)


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing; the output contains no 0x00."""
    out = bytearray()
    chunks = bytes(data).split(b"\x00")
    last = len(chunks) - 1
    for i, chunk in enumerate(chunks):
        while len(chunk) >= 254:                # a 0xFF block has no implied zero
            out.append(0xFF)
            out += chunk[:254]
            chunk = chunk[254:]
            if i == last and not chunk:
                return bytes(out)
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Inverse of cobs_encode (no delimiter); ProtocolError on a malformed block."""
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        end = i + code
        if code == 0 or end > n:
            raise ProtocolError("COBS block overruns the frame" if code else "0x00 inside a frame")
        block = enc[i + 1:end]
        if 0 in block:
            raise ProtocolError("0x00 inside a frame")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------- messages
def _spec(name: str) -> MessageSpec:
    try:
        return MESSAGES[name]
    except KeyError:
        raise ProtocolError(f"unknown message {name!r}; known: {', '.join(MESSAGES)}") from None


def payload(name: str, /, *values, **fields) -> bytes:
    """type | body | crc16 (unframed), fields by position or by name."""
    spec = _spec(name)
    if fields:
        values = tuple(fields[f] for f in spec.fields)
    body = bytes([spec.code]) + spec.struct.pack(*values)
    return body + crc16(body).to_bytes(2, "little")


def encode(name: str, /, *values, **fields) -> bytes:
    """One complete wire frame: COBS(payload) + 0x00."""
    return cobs_encode(payload(name, *values, **fields)) + b"\x00"


def parse_payload(raw: bytes):
    """Check CRC, type and length of an unframed payload → (spec, namedtuple)."""
    if len(raw) < 3:
        raise ProtocolError(f"frame too short ({len(raw)} bytes)")
    if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "little"):
        raise ProtocolError("CRC mismatch")
    spec = BY_CODE.get(raw[0])
    if spec is None:
        raise ProtocolError(f"unknown message type 0x{raw[0]:02X}")
    if len(raw) != spec.payload_size:
        raise ProtocolError(f"{spec.name} must be {spec.payload_size} bytes, got {len(raw)}")
    return spec, spec.tuple._make(spec.struct.unpack_from(raw, 1))


def decode(frame: bytes):
    """Decode one complete frame (with or without its trailing 0x00)."""
    if frame.endswith(b"\x00"):
        frame = frame[:-1]
    return parse_payload(cobs_decode(frame))


class CommandEncoder:
    """COMMAND frames for the hot path: one reused buffer, no dict lookups."""

    __slots__ = ("_body",)

    def __init__(self) -> None:
        self._body = bytearray(1 + COMMAND.struct.size)
        self._body[0] = COMMAND.code

    def frame(self, seq: int, command: int, enable: bool) -> bytes:
        COMMAND.struct.pack_into(self._body, 1, seq & 0xFFFFFFFF, command, 1 if enable else 0, 0)
        crc = crc16(self._body)
        return cobs_encode(self._body + bytes((crc & 0xFF, crc >> 8))) + b"\x00"


# ---------------------------------------------------------------- stream decoder
class FrameDecoder:
    """Split a byte stream into messages; survives garbage and truncation.

    Feed whatever the port returned; complete, valid frames come out as
    (spec, namedtuple).  Anything else is dropped and counted — a frame only
    counts as valid if its COBS structure, CRC, type, direction and exact
    length all check, so a corrupted byte cannot turn into a message (up to
    the CRC's 1-in-65536 miss rate).  `accept` limits the direction: the host
    never decodes a COMMAND, the device never decodes a SAMPLE.
    """

    def __init__(self, accept: frozenset[int] = TO_HOST) -> None:
        self.accept = accept
        self._buf = bytearray()
        self._overflow = False
        self.frames_ok = 0
        self.crc_errors = 0
        self.framing_errors = 0     # COBS errors, over-long runs without a delimiter
        self.length_errors = 0      # right CRC, wrong size for its type
        self.unknown_type = 0       # right CRC, unknown type or wrong direction
        self.bytes_in = 0

    @property
    def bad_frames(self) -> int:
        return self.crc_errors + self.framing_errors + self.length_errors + self.unknown_type

    def reset(self) -> None:
        """Forget a partial frame (after a port flush)."""
        self._buf.clear()
        self._overflow = False

    def clear_counts(self) -> None:
        self.frames_ok = self.crc_errors = self.framing_errors = 0
        self.length_errors = self.unknown_type = self.bytes_in = 0

    def feed(self, data: bytes) -> list:
        self.bytes_in += len(data)
        out = []
        start = 0
        buf = self._buf
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                tail = data[start:]
                if len(buf) + len(tail) > MAX_ENCODED:
                    if not self._overflow:           # count one error per run of junk
                        self.framing_errors += 1
                        self._overflow = True
                    buf.clear()
                else:
                    buf += tail
                return out
            if self._overflow:                       # the junk run ends here: resync
                self._overflow = False
                buf.clear()
            else:
                buf += data[start:end]
                if buf:
                    msg = self._frame(bytes(buf))
                    if msg is not None:
                        out.append(msg)
                    buf.clear()
            start = end + 1

    def _frame(self, enc: bytes):
        if len(enc) > MAX_ENCODED:
            self.framing_errors += 1
            return None
        try:
            raw = cobs_decode(enc)
        except ProtocolError:
            self.framing_errors += 1
            return None
        if len(raw) < 3:
            self.framing_errors += 1
            return None
        if crc16(raw[:-2]) != int.from_bytes(raw[-2:], "little"):
            self.crc_errors += 1
            return None
        spec = BY_CODE.get(raw[0])
        if spec is None or spec.code not in self.accept:
            self.unknown_type += 1
            return None
        if len(raw) != spec.payload_size:
            self.length_errors += 1
            return None
        self.frames_ok += 1
        return spec, spec.tuple._make(spec.struct.unpack_from(raw, 1))

    def counters(self) -> dict:
        return {"frames_ok": self.frames_ok, "crc_errors": self.crc_errors,
                "framing_errors": self.framing_errors, "length_errors": self.length_errors,
                "unknown_type": self.unknown_type, "bytes_in": self.bytes_in}


def status_names(status: int) -> str:
    return ",".join(n for bit, n in STATUS_FLAG_NAMES.items() if status & bit) or "none"
