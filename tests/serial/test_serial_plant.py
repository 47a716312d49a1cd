"""SerialPlant against an in-process device (simulated time) and bad input."""

from __future__ import annotations

import math
import socket
import time

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from drivers.serial import plant as SP
from drivers.serial import protocol as P
from rtctl.core.errors import ConfigError, PlantError
from rtctl.rig.motor import MOTORS

from drivers.serial.loopback import make_device, open_plant


def _commands(written: bytes):
    dec = P.FrameDecoder(P.TO_DEVICE)
    return [m for s, m in dec.feed(bytes(written)) if s.name == "COMMAND"]


def _run(plant, n, tau=0.05):
    for _ in range(n):
        plant.read()
        plant.write(tau)
        plant.heartbeat()


# ------------------------------------------------------------------ config
@pytest.mark.parametrize("cfg, words", [
    ({}, "plant.port is missing"),
    ({"port": "/dev/x", "baud": 0}, "plant.baud"),
    ({"port": "/dev/x", "bogus": 1}, "unknown key plant.bogus"),
    ({"port": "/dev/x", "motor": "v8"}, "plant.motor"),
    ({"port": "/dev/x", "rig": "lego"}, "plant.rig"),
    ({"port": "/dev/x", "stale_ms": 0}, "plant.stale_ms"),
    ({"port": "/dev/x", "encoder_sign": 2}, "plant.encoder_sign"),
    ({"port": "/dev/x", "strain": {"gain": 1}}, "plant.strain.gain"),
    ({"port": "/dev/x", "volt_limit_v": "ten"}, "plant.volt_limit_v"),
])
def test_bad_config_is_one_line(cfg, words):
    with pytest.raises(ConfigError) as e:
        SP.create_plant(cfg)
    assert words in str(e.value) and "\n" not in str(e.value)


def test_plant_name_key_is_accepted():
    p = SP.create_plant({"name": "serial", "port": "/dev/ttyACM0", "rig": "qube-servo3"})
    assert p.motor == MOTORS["qube-servo3"]


def test_baud_too_low_for_rate_names_the_fix():
    p = SP.create_plant({"port": "/dev/null-device", "baud": 115200})
    with pytest.raises(ConfigError, match=r"plant.baud = 115200 cannot carry 1000 Hz.*set plant.baud >="):
        p.open(1000.0, "hardware")


def test_missing_port_is_one_line_plant_error():
    p = SP.create_plant({"port": "/dev/rtctl-no-such-port"})
    with pytest.raises(PlantError) as e:
        p.open(500.0, "hardware")
    msg = str(e.value)
    assert "'/dev/rtctl-no-such-port'" in msg and "plugged in" in msg and "\n" not in msg
    p.close()                                            # safe on a plant that never opened


def test_refused_socket_is_one_line_plant_error():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                            # nobody listens there now
    p = SP.create_plant({"port": f"socket://127.0.0.1:{port}"})
    with pytest.raises(PlantError, match="cannot open serial port"):
        p.open(500.0, "hardware")


def test_silent_device_times_out_with_a_hint():
    # loop:// echoes our own frames back: a "device" that never answers HELLO.
    p = SP.create_plant({"port": "loop://", "open_timeout_s": 0.2})
    with pytest.raises(PlantError, match=r"no DEVICE_INFO from 'loop://' within 0.2 s.*PROTOCOL.md"):
        p.open(500.0, "hardware")
    assert not p.is_open


def test_rate_above_device_max_is_refused():
    with pytest.raises(ConfigError, match="above what the device"):
        open_plant(make_device(rate_hz=500.0), rate=1000.0)


# ------------------------------------------------------------------ running
@pytest.mark.parametrize("pacing", ["hardware", "realtime"])
def test_closed_loop_in_process(pacing):
    plant, port = open_plant(pacing=pacing)
    info = plant.describe()
    assert info.kind == "serial" and "hardware" in info.pacing and info.volt_limit_v == 10.0
    seqs = []
    for k in range(400):
        m = plant.read()
        seqs.append(m.seq)
        a = plant.write(-2.0 * m.theta + 0.05)            # push, with a soft spring back
        plant.heartbeat()
    assert plant.stop_reason is None
    assert all(b == a + 1 for a, b in zip(seqs, seqs[1:]))
    assert m.theta > 0.001 and math.isfinite(m.strain_v) and math.isfinite(m.current_a)
    assert abs(m.t - 400 * 0.002) < 1e-9 or pacing == "realtime"   # open() took sample 0
    st = plant.stats()
    assert st["lost_samples"] == 0 and st["crc_errors"] == 0 and st["cmd_echo_us"]["n"] > 300
    plant.close()
    last = _commands(port.written)[-1]
    assert (last.command, last.enable) == (0, 0)
    port.dev.tick(port.now_us + 1000)                    # the device applies the final command
    assert port.dev.applied == 0 and not port.dev.enabled
    assert port.closed


def test_torque_to_volts_with_back_emf_compensation():
    plant, port = open_plant()
    _run(plant, 300, tau=0.08)                           # spin up
    w = plant._omega
    assert w > 0.5
    a = plant.write(0.08)
    motor = MOTORS["srv02"]
    v_expected = motor.R_m * 0.08 / motor.torque_per_amp + motor.emf_per_rad_s * w   # rtctl.rig.motor docstring
    assert abs(a.volts - v_expected) <= 0.0005 + 1e-9   # 1 mV DAC quantisation
    assert abs(a.torque_nm - 0.08) < 1e-3
    # ... and without compensation the same torque needs less volts
    plant2, _ = open_plant(backemf_compensation=False)
    _run(plant2, 300, tau=0.08)
    assert abs(plant2.write(0.08).volts - motor.R_m * 0.08 / motor.torque_per_amp) <= 0.0005 + 1e-9


def test_saturation_is_reported():
    plant, _ = open_plant(volt_limit_v=3.0)
    plant.read()
    a = plant.write(5.0)
    assert a.saturated and a.volts == pytest.approx(3.0)


def test_nan_torque_commands_zero_and_stops():
    plant, port = open_plant()
    plant.read()
    a = plant.write(float("nan"))
    assert a.volts == 0.0 and "non-finite" in plant.stop_reason
    assert _commands(port.written)[-1].command == 0


def test_sequence_gaps_are_counted():
    n = [0]

    def drop_every_tenth_sample(frame):
        if frame[1] == P.SAMPLE.code:
            n[0] += 1
            if n[0] % 10 == 0:
                return b""
        return frame

    plant, _ = open_plant(mangle=drop_every_tenth_sample, max_lost_fraction=1.0)
    _run(plant, 200)
    st = plant.stats()
    assert st["seq_gaps"] >= 15 and st["lost_samples"] == st["seq_gaps"]
    assert plant.stop_reason is None


def test_crc_failures_are_counted_and_too_many_losses_stop():
    n = [0]

    def corrupt_every_fifth(frame):
        if frame[1] == P.SAMPLE.code:
            n[0] += 1
            if n[0] % 5 == 0:
                b = bytearray(frame)
                b[12] = b[12] % 255 + 1                       # changed, never 0x00: stays one frame
                return bytes(b)
        return frame

    plant, _ = open_plant(mangle=corrupt_every_fifth, max_lost_fraction=0.1)
    _run(plant, 300)
    st = plant.stats()
    bad = st["crc_errors"] + st["framing_errors"]
    assert bad >= 20 and st["seq_gaps"] == bad          # each corrupted sample: one bad frame, one gap
    assert "samples lost" in plant.stop_reason          # 20 % lost > the 10 % allowed (after 100)
    assert 100 <= st["samples"] <= 130


def test_stalled_device_trips_within_stale_periods():
    stalled = [False]
    plant, port = open_plant(mangle=lambda f: b"" if stalled[0] else f)     # the link goes silent
    _run(plant, 50)
    stalled[0] = True
    reads = 0
    t0 = time.perf_counter()
    while plant.stop_reason is None and reads < 1000:
        plant.read()
        plant.write(0.05)
        reads += 1
    quiet_ms = (time.perf_counter() - t0) * 1e3
    assert "no sample" in plant.stop_reason and "plant.stale_ms = 50" in plant.stop_reason
    assert 50.0 <= quiet_ms < 50.0 + 1.5 * 2.0 + 30.0      # limit + one read timeout (+ scheduling)
    plant.close()
    assert _commands(port.written)[-1].enable == 0


def test_dead_port_trips_at_once_and_safe_stop_never_raises():
    plant, port = open_plant()
    _run(plant, 20)
    port.dead = True
    plant.read()
    assert "serial link lost" in plant.stop_reason
    plant.write(0.1)                 # must not raise on a dead port
    plant.heartbeat()
    plant.safe_stop()
    plant.close()
    plant.close()                    # idempotent
    assert plant.write(0.1).volts == 0.0 and not plant.is_open


def test_device_watchdog_flag_stops_the_run():
    plant, port = open_plant()
    _run(plant, 20)
    for _ in range(70):              # host reads but stops commanding: > 100 ms watchdog at 500 Hz
        plant.read()
    assert "watchdog" in plant.stop_reason
    assert port.dev.latched and port.dev.applied == 0


# ------------------------------------------------------------------ fuzz: receive path
_FUZZ_DEVICE = make_device()                           # reused: each open() re-handshakes (HELLO resets)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(max_size=80), min_size=1, max_size=12), st.sampled_from(["hardware", "realtime"]))
def test_garbage_into_the_receive_path_never_crashes_or_commands(junk, pacing):
    plant, port = open_plant(_FUZZ_DEVICE, pacing=pacing, max_lost_fraction=1.0)
    for chunk in junk:
        before = len(port.written)
        port.inject += chunk
        m = plant.read()
        sent_during_read = _commands(port.written[before:])
        assert sent_during_read == []                     # receiving never sends a command
        assert math.isfinite(m.theta) and math.isfinite(m.t)
        plant.write(0.0)
    plant.close()
    assert _commands(port.written)[-1].enable == 0


# ------------------------------------------------------------------ emulator physics vs closed forms
def test_strain_gauge_reads_the_static_tip_deflection():
    """Released from the static tip-load shape z = z_L (3ξ² − ξ³)/2, the root
    curvature is 3 z_L/L² (closed form); the FD ghost-point value differs by
    h/(3L) ≈ 1.75 % at 19 segments. Through gauge, 16-bit ADC and the plant's
    calibration the tip estimate must land there."""
    dev = make_device(tip0_m=0.01)
    _, strain_count, _ = dev.rig.sensors()               # at t = 0, before the release moves it
    plant, _ = open_plant(dev)
    cal = plant.describe().strain
    strain_v = strain_count * plant.info.adc_volts_per_lsb
    z_tip = (strain_v - cal.offset_v) * cal.curvature_per_volt * cal.tip_per_curvature
    L, h = 0.419, 0.419 / 19
    assert z_tip == pytest.approx(0.01 * (1 - h / (3 * L)), abs=2e-5)     # ± ADC LSB scale
    assert z_tip == pytest.approx(0.01, rel=0.02)


def test_an_initial_tip_is_held_until_the_hosts_first_command_reaches_the_output():
    """`rtctl emulate --tip M`: the link waits in the static tip-load shape, however
    long the device runs before the host connects, through START and the stream's
    first sample, and is let go as the host's first command reaches the output (the
    next sample tick): the simulator twin's t = 0, which the host's filter primes
    for (released at START, the link rang two periods before the filter thought it
    moved, docs/serial.md "The emulated rig and its simulator twin")."""
    dev = make_device(tip0_m=0.05)
    x0 = dev.rig.zoh.x.copy()
    for k in range(1, 2001):                 # 2 s of device ticks with no host
        dev.tick(k * 1000)
    assert (dev.rig.zoh.x == x0).all()
    plant, _ = open_plant(dev)
    try:
        first = plant.read()                  # START; sample 0: still held
        strain0 = first.strain_v
        assert dev.rig.held_tip == 0.05 and (dev.rig.zoh.x == x0).all()
        plant.write(0.05)
        plant.heartbeat()
        assert plant.read().strain_v == strain0     # sample 1, the tick the command took effect: held
        assert dev.rig.held_tip is None and dev.applied != 0 and (dev.rig.zoh.x == x0).all()
        _run(plant, 100)
        _, _, z_tip, _ = dev.rig.model.outputs(dev.rig.zoh.x)
        assert z_tip < 0.04                   # ringing down (first mode ~ 10 Hz)
    finally:
        plant.safe_stop()
        plant.close()


def test_encoder_is_floor_quantised():
    plant, port = open_plant()
    _run(plant, 200, tau=0.05)
    theta_true = float(port.dev.rig.zoh.x[0])
    q = 2 * math.pi / 4096
    assert plant._m.theta == pytest.approx(math.floor(theta_true / q) * q, abs=q + 1e-12)


def test_motor_driven_link_reaches_the_back_emf_speed():
    """Constant volts, hub free: θ̇ settles where delivered torque g V − b θ̇
    balances hub friction f θ̇ and the link damping c∫(yθ̇)² dy →
    ω = g V / (b + f + c L³/3) (rtctl.rig.motor constants, ROTFLEX c, SRV02 B_eq)."""
    from drivers.serial.emulator import SRV02_VISCOUS_FRICTION
    from sim_backend.params import ROTFLEX
    dev = make_device()
    motor = MOTORS["srv02"]
    g = motor.eta_g * motor.K_g * motor.eta_m * motor.k_t / motor.R_m
    b = g * motor.K_g * motor.k_m
    w_ss = g * 1.0 / (b + SRV02_VISCOUS_FRICTION + ROTFLEX.c * ROTFLEX.L ** 3 / 3)
    dev.ready = True
    dev.pending = (1, 1000, True)                        # 1 V
    for k in range(3000):                                # 3 s ≫ (I_hub + I_link)/b ≈ 0.09 s
        dev.last_feed_us = k * 1000
        dev.tick(k * 1000)
    theta_dot = float(dev.rig.zoh.x[dev.rig.model.n])
    assert theta_dot == pytest.approx(w_ss, rel=2e-3)
    _, _, current = dev.rig.sensors()                    # i = (V − K_g k_m ω)/R_m, 1/1024 A counts
    assert current / 1024 == pytest.approx((1.0 - motor.emf_per_rad_s * theta_dot) / motor.R_m, abs=1e-3)


def test_disabled_amplifier_coasts_without_back_emf_braking():
    """Open bridge: only friction and link damping decelerate, ω(t) decays with
    the slower (I_total)/(f + cL³/3) time constant instead of the motor's."""
    dev = make_device()
    dev.ready = True
    dev.pending = (1, 3000, True)
    for k in range(500):
        dev.last_feed_us = k * 1000
        dev.tick(k * 1000)
    dev.pending = (2, 0, False)                          # disable: output 0, bridge open
    dev.tick(500_000)
    n = dev.rig.model.n
    x0 = dev.rig.zoh.x.copy()
    w0 = float(x0[n])
    for k in range(501, 551):
        dev.tick(k * 1000)
    coast = float(dev.rig.zoh.x[n]) / w0
    # the same 50 ms from the same state with the bridge shorted (enabled, 0 V) brakes harder
    rig2 = make_device().rig
    rig2.zoh.reset(x0)
    for _ in range(50):
        rig2.advance(0.0, True)
    braked = float(rig2.zoh.x[n]) / w0
    assert braked < coast < 1.0 and dev.rig.sensors()[2] == 0     # no current when disabled
