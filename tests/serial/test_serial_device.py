"""The emulator's device state machine (PROTOCOL.md §5) in simulated time."""

from __future__ import annotations

from hypothesis import assume, given, settings, strategies as st

from drivers.serial import protocol as P
from drivers.serial.emulator import Faults
from drivers.serial.loopback import make_device

import pytest
from rtctl.core.errors import ConfigError


def _out(dev):
    msgs = P.FrameDecoder(P.TO_HOST).feed(b"".join(dev.tx))
    dev.tx.clear()
    return msgs


def _ready(dev, now=0, watchdog_ms=0):
    dev.receive(P.encode("HELLO", P.MAGIC, 1, 0, watchdog_ms), now)
    (spec, info), = _out(dev)
    assert spec.name == "DEVICE_INFO"
    return info


def _enabled(units=2000, dev=None):
    dev = dev or make_device(watchdog_ms=50)
    _ready(dev)                                          # HELLO resets a reused device
    dev.receive(P.encode("COMMAND", 1, units, 1, 0), 0)
    dev.tick(1000)
    assert dev.enabled and dev.applied == units
    return dev


def test_device_info_describes_the_emulated_board():
    dev = make_device()
    info = _ready(dev, watchdog_ms=40)
    assert (info.magic, info.major, info.counts_per_rev, info.max_rate_hz) == (P.MAGIC, 1, 4096, 1000)
    assert info.watchdog_ms == 40 and info.cmd_max == 10000 and info.cmd_min == -10000
    assert info.adc_volts_per_lsb == pytest.approx(10 / 32768) and info.flags & P.INFO_HAS_CURRENT
    assert info.name.rstrip(b"\0") == b"emu@rotflex"              # PROTOCOL.md: name@RIG


def test_watchdog_zeroes_and_latches_until_hello():
    dev = _enabled()
    for t in range(2000, 30_001, 1000):                  # commands for 30 ms
        dev.receive(P.encode("HEARTBEAT", t), t)
        dev.tick(t)
    _out(dev)
    t = 30_000
    while dev.enabled:                                   # then silence
        t += 1000
        dev.tick(t)
    assert t == 30_000 + 51_000                          # first tick with > 50 ms since the last feed
    assert dev.applied == 0 and dev.latched
    (spec, st), = _out(dev)
    assert spec.name == "STATUS" and st.code == P.E_WATCHDOG and st.watchdog_trips == 1
    assert st.status & P.ST_WATCHDOG and not st.status & P.ST_ENABLED
    dev.receive(P.encode("COMMAND", 2, 3000, 1, 0), t)   # refused while latched
    (spec, st), = _out(dev)
    assert st.code == P.E_NOT_READY
    dev.tick(t + 1000)
    assert dev.applied == 0
    _ready(dev, t + 1000)                                # HELLO clears the latch
    dev.receive(P.encode("COMMAND", 3, 3000, 1, 0), t + 1000)
    dev.tick(t + 2000)
    assert dev.applied == 3000 and not dev.latched


def test_command_before_hello_is_refused():
    dev = make_device()
    dev.receive(P.encode("COMMAND", 1, 3000, 1, 0), 0)
    (spec, st), = _out(dev)
    assert st.code == P.E_NOT_READY
    dev.tick(1000)
    assert dev.applied == 0 and not dev.enabled


def test_bad_version_and_rate_are_reported():
    dev = make_device()
    dev.receive(P.encode("HELLO", P.MAGIC, 2, 0, 0), 0)
    assert [m.code for _, m in _out(dev)] == [P.E_BAD_VERSION]
    _ready(dev)
    dev.receive(P.encode("START", 1500), 0)              # not a multiple of the 1000 us tick
    dev.receive(P.encode("START", 500), 0)               # faster than max_rate_hz
    assert [m.code for _, m in _out(dev)] == [P.E_BAD_RATE, P.E_BAD_RATE]


def test_streaming_period_overrun_and_saturation():
    dev = make_device()
    _ready(dev)
    dev.receive(P.encode("COMMAND", 1, 25000, 1, 0) + P.encode("START", 2000), 0)
    for k in range(1, 11):
        dev.tick(k * 1000)
    samples = [m for s, m in _out(dev) if s.name == "SAMPLE"]
    assert [s.t_us for s in samples] == [2000, 4000, 6000, 8000, 10000]
    assert all(s.applied == 10000 and s.status & P.ST_SATURATED and s.cmd_seq == 1 for s in samples)
    dev.tick(17_000, skipped=6)                          # the device fell behind 6 ticks
    (spec, s), = _out(dev)
    assert s.status & P.ST_OVERRUN and s.t_us == 17_000 and s.seq == samples[-1].seq + 1   # no burst
    dev.receive(P.encode("STOP"), 17_000)
    dev.tick(18_000)
    assert _out(dev) == []


def test_disable_command_zeroes_output():
    dev = _enabled()
    dev.receive(P.encode("COMMAND", 2, 4000, 0, 0), 1000)
    dev.tick(2000)
    assert dev.applied == 0 and not dev.enabled


_FUZZ_DEVICE = make_device(watchdog_ms=50)       # one rig (two expm) for all examples


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_garbage_never_changes_the_output(junk):
    msgs = P.FrameDecoder(P.TO_DEVICE).feed(junk)
    assume(not msgs)                                     # (a valid frame inside random bytes: ~never)
    dev = _FUZZ_DEVICE
    dev.decoder = P.FrameDecoder(P.TO_DEVICE)            # a fresh link for each example
    dev._bad_seen, dev._last_bad_report_us = 0, -10 ** 9
    _enabled(2000, dev)
    _out(dev)
    dev.receive(junk, 1500)
    dev.tick(2000)
    assert dev.applied == 2000 and dev.enabled and dev.cmd_seq == 1
    if dev.decoder.bad_frames:
        s = [m for sp, m in _out(dev) if sp.name == "STATUS"]
        assert s and s[0].code in (P.E_BAD_CRC, P.E_BAD_FRAME)


def test_fault_spec_parsing():
    f = Faults.parse("drop=0.1,corrupt=0.2,garbage=0.05,stall=2:0.3,disconnect=7,seed=3")
    assert (f.drop, f.corrupt, f.garbage, f.stall_at, f.stall_for, f.disconnect_at, f.seed) == \
        (0.1, 0.2, 0.05, 2.0, 0.3, 7.0, 3)
    assert Faults.parse("none") == Faults()
    for bad in ("drop=1.5", "stall=-1:1", "zap=1", "drop"):
        with pytest.raises(ConfigError):
            Faults.parse(bad)


def test_status_counters_count_since_hello():
    dev = make_device()
    _ready(dev)
    raw = bytearray(P.payload("COMMAND", 1, 5, 1, 0))
    raw[3] ^= 0x10                                       # CRC now wrong
    dev.receive(P.cobs_encode(bytes(raw)) + b"\x00", 0)
    (spec, st), = _out(dev)
    assert (st.code, st.rx_crc_errors) == (P.E_BAD_CRC, 1)
    _ready(dev, 1000)
    dev.receive(P.encode("START", 1500), 1000)           # any STATUS shows the counters again
    (spec, st), = _out(dev)
    assert (st.code, st.rx_crc_errors, st.rx_frame_errors) == (P.E_BAD_RATE, 0, 0)


def test_a_streamed_command_takes_effect_at_the_next_sample_tick_a_disable_at_once():
    """PROTOCOL.md §3.1: while streaming (1 kHz base tick, 2 ms period), a COMMAND
    answering the sample at t_k acts from t_k+1 = t_k + 2 ms, not at the 1 ms tick
    between: a fixed one-period delay (serial-rotflex's sensor_delay_samples = 1).
    Disabling takes the next base tick."""
    dev = make_device(watchdog_ms=100)
    _ready(dev)
    dev.receive(P.encode("START", 2000), 0)
    t = 0
    for _ in range(2):                                   # up to the first streamed sample
        t += 1000
        dev.tick(t)
    (spec, s0), = _out(dev)
    assert spec.name == "SAMPLE" and s0.applied == 0
    dev.receive(P.encode("COMMAND", 1, 1500, 1, 0), t + 200)
    dev.tick(t + 1000)                                   # the base tick between samples
    assert not dev.enabled and dev.applied == 0 and not _out(dev)
    volts_before = dev.rig.volts
    dev.tick(t + 2000)                                   # the next sample tick: latched with it
    (spec, s1), = _out(dev)
    assert (s1.applied, s1.cmd_seq) == (1500, 1) and dev.enabled
    assert volts_before == 0.0                           # nothing acted before this tick
    dev.receive(P.encode("COMMAND", 2, 0, 0, 0), t + 2200)
    dev.tick(t + 3000)                                   # disable: the next base tick
    assert not dev.enabled and dev.applied == 0 and dev.cmd_seq == 2
