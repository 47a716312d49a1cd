"""Protocol 1.1 (PROTOCOL.md): negotiation, GAUGE_INFO, seq over skipped periods,
the details 1.0 left open, a 1.0 device against the 1.1 host, `rtctl calibrate
--plant serial`. In-process devices (drivers.serial.loopback) run in simulated
time; the end-to-end tests run `rtctl emulate` over a pty."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

from drivers.calibration import load_calibration, write_calibration
from drivers.serial import protocol as P
from drivers.serial.calibrate import Operator, calibrate
from drivers.serial.loopback import DevicePort, make_device, open_plant
from drivers.serial.plant import SerialPlant, device_rig, load_config

TICK = 1000          # µs: make_device's 1 kHz base tick


def _hello(dev, minor=P.PROTOCOL_MINOR, now=0):
    dev.receive(P.encode("HELLO", P.MAGIC, 1, minor, 100), now)
    out = [P.decode(f) for f in dev.tx]
    dev.tx.clear()
    return out


def _tick(dev, n=1):
    """n base ticks; the messages the device sent."""
    out = []
    for _ in range(n):
        dev.tick(dev.t_us + TICK)
        out += [P.decode(f) for f in dev.tx]
        dev.tx.clear()
    return out


def _samples(msgs):
    return [m for s, m in msgs if s is P.SAMPLE]


def _start(dev, period_ticks=2):
    dev.receive(P.encode("START", period_ticks * TICK), dev.t_us)


# ------------------------------------------------------------------ negotiation
def test_a_1_1_hello_gets_device_info_then_gauge_info():
    dev = make_device(reported_gain=3.0)
    (s1, info), (s2, gauge) = _hello(dev)
    assert s1.name == "DEVICE_INFO" and info.minor == 1
    assert s2.name == "GAUGE_INFO" and gauge.v_per_curvature == 3.0 and gauge.position_m == 0.0


def test_a_1_0_host_gets_no_gauge_info_from_a_1_1_device():
    dev = make_device()
    msgs = _hello(dev, minor=0)
    assert [s.name for s, _ in msgs] == ["DEVICE_INFO"] and dev.session_minor == 0


def test_a_1_0_device_answers_minor_0_and_no_gauge_info():
    dev = make_device(protocol_minor=0)
    msgs = _hello(dev)
    assert [s.name for s, _ in msgs] == ["DEVICE_INFO"] and msgs[0][1].minor == 0


def test_seq_resets_at_hello_in_1_1_not_in_1_0():
    for minor, first_after_second_hello in ((1, 1), (0, 4)):
        dev = make_device(protocol_minor=minor)
        _hello(dev)
        for _ in range(3):
            dev.receive(P.encode("POLL"), dev.t_us)
        dev.tx.clear()
        _hello(dev)
        dev.receive(P.encode("POLL"), dev.t_us)
        assert P.decode(dev.tx[-1])[1].seq == first_after_second_hello


def test_a_16_character_name_has_no_nul_and_names_its_rig():
    (vec,) = [v for v in _vectors() if v.get("name") == 'b"bench-01@rotflex"']
    _, info = P.decode(bytes.fromhex(vec["frame"]))
    assert len(info.name) == 16 and b"\0" not in info.name
    assert device_rig(info) == ("rotflex", "bench-01@rotflex")


def _vectors():
    from tests.serial.test_serial_protocol import VECTORS
    return VECTORS


# ------------------------------------------------------------------ the open details of 1.0
def test_first_streamed_sample_is_one_period_after_the_start_tick():
    dev = make_device()
    _hello(dev)
    _tick(dev, 3)
    t_start = dev.t_us
    _start(dev, period_ticks=5)
    got = []
    for k in range(1, 12):
        got += [(k, s.t_us) for s in _samples(_tick(dev))]
    assert got[0] == (5, t_start + 5 * TICK) and got[1] == (10, t_start + 10 * TICK)


def test_switching_tick_reports_the_new_command_and_saturation_of_what_is_applied():
    dev = make_device()
    _hello(dev)
    _start(dev, period_ticks=2)
    _tick(dev, 2)
    lim = dev.cmd_limit
    dev.receive(P.encode("COMMAND", 5, lim + 500, 1, 0), dev.t_us)   # clipped, pending to the sample tick
    (between,) = [m for m in [_tick(dev)]]                         # a base tick: no sample, nothing applied
    assert not _samples(between) and dev.applied == 0 and not dev.saturated
    (s,) = _samples(_tick(dev))
    assert s.cmd_seq == 5 and s.applied == lim and s.status & P.ST_SATURATED and s.status & P.ST_ENABLED


def test_stop_keeps_the_output_and_applies_a_pending_command_at_the_next_base_tick():
    dev = make_device()
    _hello(dev)
    _start(dev, period_ticks=4)
    _tick(dev, 4)
    dev.receive(P.encode("COMMAND", 1, 700, 1, 0), dev.t_us)
    _tick(dev, 4)
    assert dev.applied == 700
    dev.receive(P.encode("COMMAND", 2, 900, 1, 0) + P.encode("STOP"), dev.t_us)
    _tick(dev)
    assert not dev.streaming and dev.enabled and dev.applied == 900 and dev.cmd_seq == 2


def test_poll_returns_the_inputs_latched_at_the_last_base_tick():
    dev = make_device()
    _hello(dev)
    _tick(dev, 7)
    dev.receive(P.encode("POLL"), dev.t_us + 400)        # arrives 0.4 ticks after the last base tick
    (s,) = _samples([P.decode(f) for f in dev.tx])
    assert s.t_us == 7 * TICK


def test_disabled_coasts():
    dev = make_device()
    (_, info), _ = _hello(dev)
    assert not info.flags & P.INFO_BRAKES_WHEN_DISABLED
    dev.rig.zoh.x[dev.rig.model.n] = 2.0           # hub spinning at 2 rad/s, output disabled
    _tick(dev, 50)
    omega = dev.rig.model.outputs(dev.rig.zoh.x)[1]
    assert omega > 1.5                              # only the hub's viscous friction slows it


# ------------------------------------------------------------------ skipped periods
@pytest.mark.parametrize("minor, seq_jump", [(1, 11), (0, 1)])
def test_a_stalled_device_skips_periods_in_seq(minor, seq_jump):
    dev = make_device(protocol_minor=minor)
    _hello(dev)
    _start(dev, period_ticks=2)
    (a,) = _samples(_tick(dev, 2))
    dev.stalled = True
    assert not _samples(_tick(dev, 20))             # 10 periods without a sample
    dev.stalled = False
    (b,) = _samples(_tick(dev, 2))
    assert b.seq - a.seq == seq_jump and b.status & P.ST_OVERRUN
    assert dev.skipped_periods == 10


def test_the_host_counts_skipped_periods_as_seq_gaps_in_1_1():
    plant, port = open_plant(pacing="hardware")
    seqs = []
    for k in range(40):
        if k == 10:                                  # the device hangs for 5 periods (2 ticks each)
            port.dev.stalled = True
            for _ in range(10):
                port.now_us += TICK
                port.dev.tick(port.now_us)
            port.dev.stalled = False
        seqs.append(plant.read().seq)
        plant.write(0.0)
    st = plant.stats()
    gaps = np.maximum(np.diff(seqs) - 1, 0)
    assert gaps.sum() == 5 and gaps[9] == 5 and st["device_skipped"] == 5 and st["protocol"] == "1.1"
    assert plant.stop_reason is None
    plant.close()


# ------------------------------------------------------------------ the host: 1.0 device, gauge precedence
def test_a_1_0_device_runs_with_the_rig_files_gauge():
    plant, _ = open_plant(make_device(protocol_minor=0), pacing="realtime")
    for _ in range(50):
        plant.read()
        plant.write(0.01)
        plant.heartbeat()
    assert plant.session_minor == 0 and plant.gauge is None and plant.stop_reason is None
    assert plant.describe().strain.curvature_per_volt == pytest.approx(1 / 10.0)   # rotflex.toml's 10 V
    assert "rig" in plant.describe().notes
    plant.close()


def test_the_gauge_precedence_config_then_calibration_then_device_then_rig(tmp_path):
    dev = make_device(reported_gain=4.0)
    plant, _ = open_plant(dev, calibration="none")
    assert plant.describe().strain.curvature_per_volt == pytest.approx(0.25)          # the device
    plant.close()
    cal = tmp_path / "cal.toml"
    write_calibration(cal, load_calibration_from({"strain_tip_m_per_volt": 0.02, "strain_offset_v": 0.1}))
    plant, _ = open_plant(dev, calibration=str(cal))
    s = plant.describe().strain
    assert s.curvature_per_volt == pytest.approx(0.02 / s.tip_per_curvature) and s.offset_v == 0.1
    plant.close()
    plant, _ = open_plant(dev, calibration=str(cal), strain={"curvature_per_volt": 0.7})
    assert plant.describe().strain.curvature_per_volt == 0.7 and plant.describe().strain.offset_v == 0.1
    plant.close()


def load_calibration_from(d):
    from drivers.calibration import Calibration
    return Calibration(rig="serial-rotflex", **d)


def test_describe_before_open_asks_the_device_for_its_gauge():
    port = DevicePort(make_device(reported_gain=5.0))
    plant = SerialPlant(load_config({"port": "fake://dev", "calibration": "none"}),
                        port_factory=lambda *a, **k: port)
    assert plant.describe().strain.curvature_per_volt == pytest.approx(0.2)


def test_gauge_reported_away_from_the_root_is_referred_to_the_root():
    dev = make_device()
    dev.gauge_report = (2.0, 0.0, 0.1, 200.0)            # 10 cm out, behind 200 Hz
    plant, _ = open_plant(dev, calibration="none")
    L = 0.419
    assert plant.describe().strain.curvature_per_volt == pytest.approx(L / ((L - 0.1) * 2.0))
    assert "200 Hz" in plant.describe().notes
    plant.close()


def test_no_counter_grows_with_every_normal_wait():
    """`timeouts` counted each empty port read, i.e. every normal wait for the next
    period (~one per sample); it is gone, and stale_reads counts only real ones."""
    plant, port = open_plant(pacing="hardware")
    for _ in range(200):
        plant.read()
        plant.write(0.0)
    st = plant.stats()
    assert "timeouts" not in st and st["stale_reads"] == 0 and st["samples"] >= 200
    plant.close()


# ------------------------------------------------------------------ calibrate (in process)
def test_calibrate_finds_zero_offset_gain_and_direction():
    dev = make_device(strain_noise_v=0.002)
    port = DevicePort(dev)
    plant = SerialPlant(load_config({"port": "fake://dev", "calibration": "none"}),
                        port_factory=lambda *a, **k: port)
    cal = calibrate(plant, Operator(False, hold_tip=dev.rig.hold_tip), samples=100, rate_hz=200.0,
                    tip_mm=20.0, skip_gain=False, check_volts=0.5, wall_clock=False)
    assert cal.encoder_zero_counts == 0 and abs(cal.strain_offset_v) < 1e-3
    tip_per_curvature = plant.describe().strain.tip_per_curvature
    # the true gauge: 2 V per 1/m of z''(0) = 3 z_L / L² (static tip-load shape), less the FD's h/(3L)
    assert cal.strain_tip_m_per_volt / tip_per_curvature == pytest.approx(0.5, rel=0.03)
    port.dev.tick(port.now_us + TICK)                  # the device takes the last COMMAND in
    assert port.dev.applied == 0 and not port.dev.enabled              # ends at 0, disabled


def test_calibrate_names_the_encoder_sign_when_the_count_runs_backwards():
    dev = make_device()
    port = DevicePort(dev)
    plant = SerialPlant(load_config({"port": "fake://dev", "calibration": "none", "encoder_sign": -1}),
                        port_factory=lambda *a, **k: port)
    with pytest.raises(Exception, match="plant.encoder_sign = 1"):
        calibrate(plant, Operator(False), samples=40, rate_hz=200.0, tip_mm=None, skip_gain=True,
                  check_volts=0.5, wall_clock=False)
    port.dev.tick(port.now_us + TICK)
    assert not port.dev.enabled


# ------------------------------------------------------------------ end to end over a pty
SLOW_VM = ("--watchdog-ms", "500")


def _run(port, tmp_path, *extra):
    cfg = tmp_path / "slow_vm.toml"
    # this shared VM stalls the host for 100s of ms under load: loosen the loop's own limits. The tip
    # limit too: these tests are about the link's accounting, and pdc's paper gains swing the tip to
    # 0.10 m here, 0.151 m once when the full suite loaded the host (CI of af49c8b, 24 Dec 21:02 UTC;
    # the tip limit's own tests are tests/loop/test_loop_safety*.py)
    cfg.write_text("[safety]\nstale_ticks = 100\nmax_consecutive_missed = 2000\ntip_limit_m = 0.25\n")
    cmd = [sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--plant", "serial", "--port", port,
           "--pace", "hardware", "--rate", "500", "--controller", "pdc", "--record", str(tmp_path),
           "--plant-opt", "watchdog_ms=400", "--plant-opt", "stale_ms=300", *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    runs = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert runs, r.stderr
    return r, json.loads((runs[-1] / "summary.json").read_text()), runs[-1]


def test_a_stalled_1_1_emulator_shows_its_skipped_periods_in_the_missed_count(emulator_factory, tmp_path):
    emu = emulator_factory(*SLOW_VM, "--faults", "stall=1.0:0.1")     # 50 periods at 500 Hz
    r, s, run_dir = _run(emu.port, tmp_path, "--duration", "2.5")
    assert r.returncode == 0, r.stderr
    link, timing = s["plant"]["stats"], s["timing"]
    assert link["protocol"] == "1.1" and link["device_skipped"] >= 45
    assert timing["missed_deadlines"] >= link["device_skipped"]
    assert f"missed deadlines {timing['missed_deadlines']}" in r.stdout + r.stderr      # the console line
    missed = np.asarray(pq.read_table(run_dir / "ticks.parquet")["missed"])
    assert missed.max() >= 45                                           # one tick carries the stall


def test_a_1_0_emulator_runs_with_the_1_1_host(emulator_factory, tmp_path):
    emu = emulator_factory(*SLOW_VM, "--protocol", "1.0")
    r, s, _ = _run(emu.port, tmp_path, "--duration", "1.5", "--quiet")
    assert r.returncode == 0, r.stderr
    assert s["stop_reason"] == "completed" and s["final_command_nm"] == 0.0
    assert s["plant"]["stats"]["protocol"] == "1.0" and "protocol 1.0" in s["plant"]["notes"]


def _until(stream, text, limit=4000, check=True):
    got = ""
    while text not in got and len(got) < limit:
        c = stream.read(1)
        if not c:
            break
        got += c
    assert text in got or not check, got
    return got


def test_rtctl_calibrate_plant_serial_against_the_emulator(emulator_factory, tmp_path):
    """The operator through stdin (Enter, the tip) and the emulator's hand on SIGUSR2."""
    emu = emulator_factory(*SLOW_VM, "--operator-tip", "20")
    out = tmp_path / "cal.toml"
    p = subprocess.Popen([sys.executable, "-m", "rtctl", "calibrate", "--plant", "serial", "--port", emu.port,
                          "--samples", "100", "--out", str(out)],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _until(p.stdout, "Step 1/3")
        p.stdin.write("\n"); p.stdin.flush()
        _until(p.stdout, "in mm")
        p.stdin.write("20\n"); p.stdin.flush()
        _until(p.stdout, "hold it still")
        emu.signal(signal.SIGUSR2)                      # the hand holds the tip at 20 mm
        # ... and then presses Enter: the emulator takes the signal at its next tick, and a
        # hold that lands inside calibrate's 100 samples is (rightly) "hold the tip steadier"
        time.sleep(0.5)
        p.stdin.write("\n"); p.stdin.flush()
        got = _until(p.stdout, "Step 3/3", check=False)
        if "Step 3/3" not in got:                       # the operator's error is the reason
            p.kill()
            raise AssertionError(f"no Step 3/3 after {got!r}; stderr: {p.stderr.read()!r}")
        emu.signal(signal.SIGUSR2)                      # and lets go
        p.stdin.write("\n"); p.stdin.flush()
        rest, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "direction check passed" in rest
    cal = load_calibration(out)
    tip_per_curvature = 0.419 ** 2 / 3
    assert cal.strain_tip_m_per_volt / tip_per_curvature == pytest.approx(0.5, rel=0.05)
    # the serial plant reads it
    assert SerialPlant(load_config({"port": emu.port, "calibration": str(out)})).calibration == cal


@pytest.mark.parametrize("args, msg", [
    (("--samples", "5", "--tip-mm", "20"), "--samples 5 is too few"),
    (("--tip-mm", "500"), "500 mm is out of range"),
    (("--motor-check", "5", "--skip-gain"), "--motor-check 5 V is out of range"),
    ((), "needs --tip-mm"),
])
def test_calibrate_bad_input_is_one_line(emulator_factory, args, msg):
    emu = emulator_factory(*SLOW_VM)
    r = subprocess.run([sys.executable, "-m", "rtctl", "calibrate", "--plant", "serial", "--port", emu.port,
                        "--yes", "--out", "/dev/null", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and msg in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_calibrate_without_a_port_or_with_a_dead_one_is_one_line(tmp_path):
    for extra in ((), ("--port", str(tmp_path / "nothing"))):
        r = subprocess.run([sys.executable, "-m", "rtctl", "calibrate", "--plant", "serial", "--yes", *extra],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode != 0 and r.stderr.startswith("rtctl: error:") and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
