"""`rtctl emulate` as a separate process, over a real pty (and TCP)."""

from __future__ import annotations

import os
import signal
import time

import pytest
import serial

from drivers.serial import protocol as P
from drivers.serial.plant import create_plant

from drivers.serial.loopback import make_device   # noqa: F401  (keeps the import path honest)


class RecordingPort:
    """Wraps a pyserial port and keeps every frame the plant tried to write."""

    def __init__(self, port):
        self._p = port
        self.attempted = bytearray()

    def write(self, data):
        self.attempted += data
        return self._p.write(data)

    def __getattr__(self, name):
        return getattr(self._p, name)


# Tests that are not about timing tolerate this shared, loaded VM's stalls
# (tens of ms happen): a longer device watchdog and stale limit.
SLOW_VM = ("--watchdog-ms", "500")
ROBUST = {"watchdog_ms": 400, "stale_ms": 150.0}


def _plant(port, **cfg):
    rec = {}

    def factory(url, **kw):
        rec["port"] = RecordingPort(serial.serial_for_url(url, **kw))
        return rec["port"]

    from drivers.serial.plant import SerialPlant, load_config
    return SerialPlant(load_config({"port": port, **cfg}), port_factory=factory), rec


def _commands(data):
    return [m for s, m in P.FrameDecoder(P.TO_DEVICE).feed(bytes(data)) if s.name == "COMMAND"]


def _pd_loop(plant, seconds, rate=500.0, theta_d=0.3):
    """A small closed loop (PD on the hub angle), device-paced."""
    n = int(seconds * rate)
    for k in range(n):
        m = plant.read()
        if plant.stop_reason:
            return k, m
        plant.write(0.6 * (theta_d - m.theta) - 0.02 * plant._omega)
        plant.heartbeat()
    return n, m


def test_sigterm_exits_cleanly_and_removes_the_link(emulator_factory, tmp_path):
    link = tmp_path / "rig"
    emu = emulator_factory("--link", str(link))
    assert emu.port == str(link) and os.path.realpath(link).startswith("/dev/")
    rc, err = emu.stop()
    assert rc == 0 and "stopped (SIGTERM)" in err
    assert not link.exists()


def test_closed_loop_over_a_real_pty(emulator_factory):
    emu = emulator_factory("--rate", "1000", *SLOW_VM)
    plant, rec = _plant(emu.port, **ROBUST)
    plant.open(500.0, "hardware")
    seq0, t0 = plant._last_seq, time.perf_counter()
    try:
        ticks, m = _pd_loop(plant, 1.2)
        assert plant.stop_reason is None, plant.stop_reason
        assert ticks == 600 and abs(m.theta - 0.3) < 0.1        # PD moved the hub to ~θ_d
        st = plant.stats()
        assert st["crc_errors"] == 0 and st["lost_samples"] == 0
        # device clock: 2 ms per sample, more where the emulator overran and skipped (ST_OVERRUN)
        assert (m.seq - seq0) * 0.002 - 1e-9 <= m.t <= time.perf_counter() - t0 + 0.01
    finally:
        plant.close()
    assert (_commands(rec["port"].attempted)[-1].command, _commands(rec["port"].attempted)[-1].enable) == (0, 0)


def test_software_pacing_over_tcp_then_a_second_host(emulator_factory):
    emu = emulator_factory("--tcp", "0", *SLOW_VM)
    assert emu.port.startswith("socket://127.0.0.1:")
    plant = create_plant({"port": emu.port, **ROBUST})
    plant.open(200.0, "realtime")
    try:
        for _ in range(100):
            m = plant.read()
            time.sleep(0.004)
            plant.write(0.05)
        assert plant.stop_reason is None and m.theta > 0.0
        assert plant.stats()["poll_rtt_us"]["n"] >= 95          # (a VM stall may eat one reply)
    finally:
        plant.close()
    # the device keeps running between hosts: a second connection handshakes again
    again = create_plant({"port": emu.port, **ROBUST})
    again.open(200.0, "hardware")
    try:
        seqs = [again.read().seq for _ in range(20)]
        assert again.stop_reason is None and seqs == sorted(set(seqs))
    finally:
        again.close()


@pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="POSIX signal (Windows: --faults disconnect=S)")
def test_unplug_mid_run_trips_within_3_periods_and_last_command_is_zero(emulator_factory):
    emu = emulator_factory(*SLOW_VM)
    plant, rec = _plant(emu.port, **ROBUST)
    plant.open(500.0, "hardware")
    _pd_loop(plant, 0.3)
    assert plant.stop_reason is None
    emu.signal(signal.SIGUSR1)                  # "pull the cable": the emulator closes the pty
    last_fresh = plant.samples
    reads_after = 0
    t0 = time.perf_counter()
    while plant.stop_reason is None and time.perf_counter() - t0 < 2.0:
        plant.read()
        if plant.samples == last_fresh:
            reads_after += 1
        last_fresh = plant.samples
        plant.write(0.2)
        plant.heartbeat()
    assert plant.stop_reason and "serial link lost" in plant.stop_reason, plant.stop_reason
    assert reads_after <= 3
    plant.close()                               # must not raise on the dead port
    last = _commands(rec["port"].attempted)[-1]
    assert (last.command, last.enable) == (0, 0)
    assert plant.write(0.2).volts == 0.0


def test_stall_trips_on_stale_data(emulator_factory):
    emu = emulator_factory("--faults", "stall=0.8:0.5", *SLOW_VM)
    plant, rec = _plant(emu.port, watchdog_ms=400, stale_ms=100.0)
    plant.open(500.0, "hardware")
    try:
        t0 = time.perf_counter()
        _pd_loop(plant, 3.0)
        assert plant.stop_reason and "no sample" in plant.stop_reason
        st = plant.stats()
        assert st["stale_reads"] >= 1 and st["samples"] > 300          # ran ~0.8 s, then the stall
    finally:
        plant.close()
    assert _commands(rec["port"].attempted)[-1].enable == 0


@pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="POSIX job control")
def test_hung_device_trips_on_stale_data_and_close_does_not_hang(emulator_factory):
    emu = emulator_factory(*SLOW_VM)
    plant, rec = _plant(emu.port, watchdog_ms=400, stale_ms=100.0)
    plant.open(500.0, "hardware")
    try:
        _pd_loop(plant, 0.3)
        emu.signal(signal.SIGSTOP)              # the firmware hangs: port open, nothing moves
        t0 = time.perf_counter()
        _pd_loop(plant, 5.0)
        assert "no sample" in plant.stop_reason
        assert time.perf_counter() - t0 < 1.0
        t1 = time.perf_counter()
        plant.close()
        assert time.perf_counter() - t1 < 0.5  # safe_stop + close never block on a hung device
    finally:
        emu.signal(signal.SIGCONT)
    last = _commands(rec["port"].attempted)[-1]
    assert (last.command, last.enable) == (0, 0)


def test_injected_drops_and_corruption_are_counted(emulator_factory):
    emu = emulator_factory("--faults", "drop=0.03,corrupt=0.03,garbage=0.02,seed=7", *SLOW_VM)
    plant = create_plant({"port": emu.port, "max_lost_fraction": 1.0, **ROBUST})
    plant.open(500.0, "hardware")
    try:
        _pd_loop(plant, 1.0)
        st = plant.stats()
    finally:
        plant.close()
    assert st["seq_gaps"] > 5 and st["lost_samples"] >= st["seq_gaps"]
    assert st["crc_errors"] + st["framing_errors"] > 5


def _raw(port):
    return serial.serial_for_url(port, baudrate=921600, timeout=0.05)


def _read_msgs(ser, dec, seconds):
    out, end = [], time.perf_counter() + seconds
    while time.perf_counter() < end:
        out += dec.feed(ser.read(max(1, ser.in_waiting)))
    return out


def test_emulator_watchdog_zeroes_output_when_the_host_goes_quiet(emulator_factory):
    emu = emulator_factory("--rate", "1000", "--watchdog-ms", "100")
    ser = _raw(emu.port)
    dec = P.FrameDecoder(P.TO_HOST)
    try:
        ser.write(P.encode("HELLO", P.MAGIC, 1, 0, 0))
        info = [m for s, m in _read_msgs(ser, dec, 0.3) if s.name == "DEVICE_INFO"][0]
        assert info.watchdog_ms == 100 and info.counts_per_rev == 4096
        ser.write(P.encode("START", 1000))
        msgs = []
        for k in range(20):                                  # 0.2 s of commands at 3 V
            ser.write(P.encode("COMMAND", k + 1, 3000, 1, 0))
            msgs += _read_msgs(ser, dec, 0.01)
        # ... then silence
        msgs += _read_msgs(ser, dec, 0.4)
        samples = [m for s, m in msgs if s.name == "SAMPLE"]
        on = [s for s in samples if s.applied == 3000 and s.status & P.ST_ENABLED]
        off = [s for s in samples if s.status & P.ST_WATCHDOG]
        assert on and off, "expected the output on, then the watchdog"
        last_seq = max(s.cmd_seq for s in on)
        last_cmd_t = min(s.t_us for s in samples if s.cmd_seq == last_seq)   # ≈ when it arrived
        first_off = off[0]
        assert first_off.applied == 0 and not first_off.status & P.ST_ENABLED
        # the trip comes watchdog_ms after the last command, within a couple of ticks — later
        # only if the emulator itself was not running (it then flags ST_OVERRUN)
        late_ok = 12_000 if not any(s.status & P.ST_OVERRUN for s in samples
                                    if last_cmd_t <= s.t_us <= first_off.t_us) else 250_000
        assert 100_000 - 2_000 <= first_off.t_us - last_cmd_t <= 100_000 + late_ok
        assert all(s.applied == 0 for s in samples if s.t_us >= first_off.t_us)
        assert any(s.name == "STATUS" and m.code == P.E_WATCHDOG for s, m in msgs)
        # latched: enabling again is refused until a new HELLO
        ser.write(P.encode("COMMAND", 21, 3000, 1, 0))
        msgs = _read_msgs(ser, dec, 0.1)
        assert any(s.name == "STATUS" and m.code == P.E_NOT_READY for s, m in msgs)
        assert all(m.applied == 0 for s, m in msgs if s.name == "SAMPLE")
        ser.write(P.encode("HELLO", P.MAGIC, 1, 0, 0) + P.encode("COMMAND", 22, 1000, 1, 0)
                  + P.encode("START", 1000))
        msgs = _read_msgs(ser, dec, 0.02)
        assert any(s.name == "SAMPLE" and m.applied == 1000 and not m.status & P.ST_WATCHDOG
                   for s, m in msgs)
    finally:
        ser.close()


def test_bad_arguments_are_one_line(capsys):
    from rtctl.cli.main import main
    for args, words in [(["--faults", "drop=2"], "bad fault"), (["--faults", "zap=1"], "unknown fault"),
                        (["--rate", "3"], "--rate 3 is out of range"), (["--tcp", "70000"], "--tcp 70000"),
                        (["--link-model", "lego"], "unknown rig 'lego'")]:
        assert main(["emulate", *args]) == 2
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
