"""QuanserPlant through the fake HIL: every exit path ends safe, dtypes are
exact and preallocated, the watchdog is fed and expires when stalled, torque
to volts matches hand values, volts clip, errors are one line."""

from __future__ import annotations

import math
import os
import signal

import numpy as np
import pytest

from drivers.quanser import fake_hil as fh
from drivers.quanser.plant import QuanserPlant, create_plant
from drivers.calibration import Calibration, load_calibration, write_calibration
from drivers.quanser.profiles import load_profile
from rtctl.core.errors import ConfigError, PlantError


def _safe_final_state(plant, board, *, led=True):
    st = board.state()
    assert st["motor_volts"] == 0.0
    assert st["amplifier_enabled"] is False
    if led:
        assert st["led"] == [1.0, 0.0, 0.0]                       # red
    assert st["tasks_alive"] == 0 and st["tasks_running"] == 0
    assert st["is_open"] is False and st["close_count"] == 1
    assert not plant.is_open and plant.card is None
    log = " | ".join(plant.shutdown_log)
    for step in ("0 V written", "task deleted", "card closed"):
        assert step in log
    return st


def _opened(qh, rig="fake-qube3", rate_hz=500.0, **kw):
    """A plant on a fake card, opened in lock-step (the fake's virtual clock)."""
    plant = qh.make_plant(rig, **kw)
    plant.open(rate_hz, "lockstep")
    return plant, qh.board_of(plant)


def _ticks(plant, n, torque=0.01):
    for _ in range(n):
        plant.read()
        plant.write(torque)
        plant.heartbeat()


# -- exit paths --------------------------------------------------------------------
def test_normal_end(qh):
    plant, board = _opened(qh)
    with plant:
        _ticks(plant, 200)
        assert board.amplifier_enabled() and board.state()["led"] == [0.0, 1.0, 0.0]
        assert board.analog_out[0] != 0.0
    _safe_final_state(plant, board)
    assert plant.exit_reason == "end of run, no plant fault"
    assert "amplifier disabled" in plant.shutdown_log and "LED red" in plant.shutdown_log


def test_exception_inside_a_tick(qh):
    plant, board = _opened(qh)
    with pytest.raises(ZeroDivisionError):
        with plant:
            _ticks(plant, 50)
            1 / 0
    _safe_final_state(plant, board)
    assert plant.exit_reason.startswith("ZeroDivisionError")


def test_sigint(qh):
    # Python's own handler raises KeyboardInterrupt; set it here, since a process started in the
    # background by a non-interactive shell inherits SIGINT ignored (and then nothing is raised)
    prev = signal.signal(signal.SIGINT, signal.default_int_handler)
    plant, board = _opened(qh)
    try:
        with pytest.raises(KeyboardInterrupt):
            with plant:
                _ticks(plant, 50)
                signal.raise_signal(signal.SIGINT)
                _ticks(plant, 1000)
    finally:
        signal.signal(signal.SIGINT, prev)
    _safe_final_state(plant, board)
    assert plant.exit_reason == "interrupted (SIGINT)"


@pytest.mark.skipif(not hasattr(signal, "SIGTERM") or os.name == "nt", reason="POSIX signal delivery")
def test_sigterm_becomes_a_clean_exit(qh):
    plant = qh.make_plant("fake-qube3")
    board = qh.board_of(plant)
    before = signal.getsignal(signal.SIGTERM)
    plant.open(500.0, "lockstep")
    with pytest.raises(SystemExit):
        with plant:
            _ticks(plant, 50)
            signal.raise_signal(signal.SIGTERM)
            _ticks(plant, 1000)
    _safe_final_state(plant, board)
    assert "SIGTERM" in plant.exit_reason
    assert signal.getsignal(signal.SIGTERM) == before            # handler restored


def test_safety_trip_from_a_fault_line(qh):
    plant, board = _opened(qh)
    with plant:
        _ticks(plant, 20)
        assert plant.stop_reason is None
        board.digital_in[2] = 1                                   # QUBE: motor stall error
        _ticks(plant, 1)
        assert "digital input 2" in plant.stop_reason
    _safe_final_state(plant, board)
    assert plant.exit_reason == plant.stop_reason


def test_sdk_error_mid_run_is_one_line_and_still_safe(qh):
    plant, board = _opened(qh)
    with pytest.raises(PlantError) as e:
        with plant:
            _ticks(plant, 20)
            board.inject_error("task_read", fh.QERR_BOARD_NOT_FOUND)
            _ticks(plant, 1)
    msg = str(e.value)
    assert "\n" not in msg and "could not be found" in msg and "-108" in msg
    _safe_final_state(plant, board)
    assert plant.exit_reason.startswith("PlantError")


def test_safe_stop_keeps_going_when_steps_fail_and_never_raises(qh):
    plant, board = _opened(qh)
    _ticks(plant, 10)
    board.inject_error("write_digital", fh.QERR_BOARD_NOT_FOUND)   # disabling fails...
    board.inject_error("close", fh.QERR_BOARD_NOT_FOUND)
    plant.close()                                                  # ...nothing raises
    log = " | ".join(plant.shutdown_log)
    assert "amplifier disabled FAILED" in log and "card close FAILED" in log
    assert board.analog_out[0] == 0.0                              # later steps still ran
    assert "task deleted" in log
    plant.close()                                                  # idempotent


def test_open_failure_is_one_line_and_leaves_outputs_safe(qh):
    plant = qh.make_plant("fake-qube3")
    board = qh.board_of(plant)
    board.inject_error("write_digital", fh.QERR_BOARD_NOT_FOUND)       # while configuring
    with pytest.raises(PlantError, match="configuring the card failed: The specified board"):
        plant.open(500.0, "lockstep")
    st = board.state()
    assert st["motor_volts"] == 0.0 and not st["amplifier_enabled"] and not st["is_open"]
    assert not plant.is_open and plant.exit_reason.startswith("open failed")


def test_start_failure_at_the_first_tick_is_safe(qh):
    plant = qh.make_plant("fake-qube3", overrides={"pacing": {"clock": "SYSTEM_CLOCK_1"}})
    board = qh.board_of(plant)
    board.caps = fh.CardCaps("none", "any", 2000.0, clocks=(0,))   # this card lacks that clock
    plant.open(500.0, "lockstep")
    assert not board.wd_running and not board.amplifier_enabled()  # nothing runs before the loop ticks
    with pytest.raises(PlantError, match="starting the reader task.*not supported"):
        with plant:
            plant.read()
    _safe_final_state(plant, board, led=False)


# -- dtypes and preallocation --------------------------------------------------------
class _Spy:
    """Wraps a fake card and records every array handed to the SDK."""

    def __init__(self, card, seen):
        self._card, self._seen = card, seen

    def __getattr__(self, name):
        fn = getattr(self._card, name)
        if not callable(fn):
            return fn

        def call(*args):
            for a in args:
                if isinstance(a, np.ndarray):
                    self._seen.append((name, a.dtype, id(a)))
            return fn(*args)
        return call


@pytest.mark.parametrize("rig, pacing", [("fake-qube3", "lockstep"), ("fake-srv02", "lockstep"),
                                         ("fake-qube3", "realtime")])
def test_driver_passes_exact_dtypes_and_reuses_its_buffers(qh, rig, pacing):
    profile = load_profile(rig)
    module = fh.module_for_profile(profile, virtual_clock=(pacing == "lockstep"))
    seen = []
    real_hil = module.HIL

    class SpyModule:
        HILError, Clock, BufferOverflowMode, DigitalState = fh.HILError, fh.Clock, fh.BufferOverflowMode, fh.DigitalState

        @staticmethod
        def HIL(*a):
            return _Spy(real_hil(*a), seen)

    plant = QuanserPlant(profile, hil_module=SpyModule)
    plant.open(200.0, pacing)
    with plant:
        _ticks(plant, 3)
        first = len(seen)
        _ticks(plant, 50)
        per_tick = seen[first:]
    expected = {"channels": np.uint32}
    for name, dtype, _ in seen:
        assert dtype in (np.uint32, np.float64, np.int32, np.int8), (name, dtype)
    # every array used per tick was allocated before the first tick (no per-tick arrays)
    ids_at_open = {i for _, _, i in seen[:first]}
    assert {i for _, _, i in per_tick} <= ids_at_open
    assert expected


def test_fake_catches_a_driver_that_would_pass_wrong_dtypes(qh):
    plant = qh.make_plant("fake-qube3")
    plant.open(200.0, "lockstep")
    with plant:
        plant._ao = np.zeros(1, np.float32)              # a bug a real card would not report
        with pytest.raises(fh.DtypeMisuse):
            plant.write(0.0)


# -- watchdog -----------------------------------------------------------------------------
def test_watchdog_reloaded_every_tick(qh):
    plant, board = _opened(qh)
    with plant:
        _ticks(plant, 300)
        assert board.reloads == 300
        assert board.wd_running and not board.wd_expired
        assert board.wd_timeout == plant.profile.watchdog.timeout_s


@pytest.mark.parametrize("rig", ["fake-qube3", "fake-srv02"])
def test_stalled_loop_lets_the_watchdog_expire(qh, rig):
    plant = qh.make_plant(rig)
    board = qh.board_of(plant)
    plant.open(500.0, "lockstep")
    with plant:
        _ticks(plant, 100, torque=0.02)
        v_before = board.analog_out[0]
        assert v_before != 0.0
        board.clock.sleep(plant.profile.watchdog.timeout_s + 0.15)   # the loop stalls past the timeout
        plant.read()
        with pytest.raises(PlantError, match="watchdog expired"):
            plant.write(0.02)                             # the card refuses writes now
        plant.heartbeat()
        assert "watchdog expired" in plant.stop_reason
        exp = board.wd_expirations[0]
        assert exp["before"]["enabled"] and not exp["after"]["enabled"]   # amplifier off on expiry
        if rig == "fake-srv02":
            assert exp["after"]["analog_out"][0] == 0.0   # Q8: 0 V on expiry too
        else:
            assert exp["after"]["analog_out"][0] == v_before   # QUBE (assumed): holds; enable is the safe state
    _safe_final_state(plant, board, led=(rig == "fake-qube3"))    # and still 0 V + disabled at the end


def test_q2usb_profile_requires_analog_expiration(qh):
    plant = qh.make_plant("fake-srv02", overrides={"watchdog": {"require_analog_expiration": True}})
    qh.board_of(plant).caps = fh.CardCaps("none", "tristate", 1e4)
    with pytest.raises(PlantError, match="cannot set the motor output to 0 V"):
        plant.open(500.0, "lockstep")


# -- torque -> volts -------------------------------------------------------------------------
def test_torque_to_volts_at_rest_hand_values(qh):
    # SRV02: V = R_m tau / (eta_g K_g eta_m k_t) = 2.6 * 0.1 / (0.9*70*0.69*0.00768)
    #        = 0.26 / 0.3338496 = 0.7787938 V
    plant = qh.make_plant("fake-srv02")
    plant.open(500.0, "lockstep")
    with plant:
        plant.read()
        a = plant.write(0.1)
        assert a.volts == pytest.approx(0.7787938, rel=1e-6)
        assert a.torque_nm == pytest.approx(0.1, rel=1e-12) and not a.saturated and a.enabled
        assert qh.board_of(plant).analog_out[0] == a.volts


def test_back_emf_compensation_from_the_tachometer_hand_values(qh):
    # QUBE-Servo 3 at 10 rad/s: V = 7.5 * 0.01 / 0.0422 + 0.0422 * 10 = 1.777251 + 0.422 = 2.199251 V
    profile = load_profile("fake-qube3")
    plant = qh.make_plant("fake-qube3", physics=qh.SpinningHub(profile.motor.params(), omega=10.0))
    plant.open(500.0, "lockstep")
    with plant:
        m = plant.read()
        assert m.theta_dot == pytest.approx(10.0, rel=1e-12)
        a = plant.write(0.01)
        assert a.volts == pytest.approx(2.1992512, rel=1e-6)
        assert a.torque_nm == pytest.approx(0.01, rel=1e-12)


def test_back_emf_from_the_differentiator_when_no_tachometer(qh):
    # SRV02 hub spinning at 2 rad/s, speed from A s/(s+A) on the 4096-count encoder; averaged
    # over 1 s the quantisation ripple cancels: V = 0.7787938 + 70 * 0.00768 * 2 = 1.8539938 V
    profile = load_profile("fake-srv02")
    plant = qh.make_plant("fake-srv02", physics=qh.SpinningHub(profile.motor.params(), omega=2.0),
                          overrides={"hub": {"pot_channel": -1}})
    plant.open(500.0, "lockstep")
    with plant:
        _ticks(plant, 250, torque=0.0)             # 12 filter time constants
        volts = []
        for _ in range(500):
            plant.read()
            volts.append(plant.write(0.1).volts)
            plant.heartbeat()
        assert np.mean(volts) == pytest.approx(1.8539938, rel=1e-3)


def test_voltage_clipping_and_saturation(qh):
    plant = qh.make_plant("fake-srv02", overrides={"motor": {"volt_limit": 6.0}})
    plant.open(500.0, "lockstep")
    with plant:
        plant.read()
        a = plant.write(5.0)                                       # needs 38.9 V
        assert a.volts == 6.0 and a.saturated
        assert a.torque_nm == pytest.approx(plant.motor.torque_for_volts(6.0, 0.0))
        a = plant.write(-5.0)
        assert a.volts == -6.0 and a.saturated
        a = plant.write(float("nan"))                              # never reaches the output
        assert a.volts == 0.0 and "non-finite torque" in plant.stop_reason
    assert plant.describe().volt_limit_v == 6.0


# -- pacing -----------------------------------------------------------------------------------
def test_hardware_pacing_blocks_on_the_card_clock(qh):
    import time
    plant = qh.make_plant("fake-qube3", virtual=False)
    plant.open(250.0, "hardware")
    with plant:
        t0 = time.monotonic()
        for _ in range(51):
            m = plant.read()
            plant.write(0.0)
            plant.heartbeat()
        elapsed = time.monotonic() - t0
    assert 0.19 <= elapsed < 0.6            # 50 periods of 4 ms, paced by task_read
    assert m.t == pytest.approx(m.seq / 250.0)


def test_overwrite_mode_skips_ahead_and_counts_lost_samples(qh):
    plant = qh.make_plant("fake-qube3")
    board = qh.board_of(plant)
    plant.open(100.0, "lockstep")
    with plant:
        _ticks(plant, 5)
        board.clock.sleep(0.035)           # a 35 ms host stall: samples 5, 6, 7 fall due meanwhile
        m = plant.read()
        assert m.seq == 7 and m.t == pytest.approx(0.07)   # the freshest sample, not a stale one
        assert board.clock.now() == pytest.approx(0.075)   # ...returned at once
        m = plant.read()
        assert m.seq == 8 and board.clock.now() == pytest.approx(0.08)


def test_pot_encoder_cross_check_trips(qh):
    plant = qh.make_plant("fake-srv02", overrides={"hub": {"pot_offset_v": 0.5}})   # 0.31 rad off
    plant.open(200.0, "lockstep")
    with plant:
        m = plant.read()
        assert math.isfinite(m.theta_aux)
        assert "hub angle sensors disagree" in plant.stop_reason


# -- configuration ---------------------------------------------------------------------------
def test_missing_sdk_is_one_line_naming_the_wheel(monkeypatch):
    import importlib
    real = importlib.import_module

    def no_sdk(name, *a):
        if name.startswith("quanser"):
            raise ModuleNotFoundError("No module named 'quanser'")
        return real(name, *a)
    monkeypatch.setattr(importlib, "import_module", no_sdk)
    monkeypatch.setattr("sys.platform", "linux")
    plant = create_plant({"rig": "qube-servo3"})
    with pytest.raises(PlantError) as e:
        plant.open(500.0, "hardware")
    msg = str(e.value)
    assert "\n" not in msg
    for word in ("quanser.hardware", "not on PyPI", "QUARC_DIR", "pip install", "python3-quanser-apis"):
        assert word in msg


def test_windows_only_cards_are_refused_on_linux(monkeypatch):
    monkeypatch.setattr("sys.platform", "linux")
    plant = create_plant({"rig": "srv02-rotflex-q2usb"})
    with pytest.raises(PlantError, match="Windows"):
        plant.open(500.0, "hardware")


def test_profile_errors_are_one_line():
    with pytest.raises(ConfigError, match="unknown Quanser rig profile 'nope'.*fake-qube3"):
        create_plant({"rig": "nope"})
    with pytest.raises(ConfigError, match="profile.hub.counts_per_rev"):
        create_plant({"rig": "fake-qube3", "profile": {"hub": {"counts_per_rev": 0}}})
    with pytest.raises(ConfigError, match="unknown key profile.outputs.ledz"):
        create_plant({"rig": "fake-qube3", "profile": {"outputs": {"ledz": 1}}})
    with pytest.raises(ConfigError, match="needs a rig profile"):
        create_plant({})
    with pytest.raises(ConfigError, match="tcp_port = 9000"):
        create_plant({"rig": "qlabs-qube3", "port": 9000})
    with pytest.raises(ConfigError, match="--port applies to Quanser Interactive Labs"):
        create_plant({"rig": "qube-servo3", "port": 18921})
    with pytest.raises(ConfigError, match="unknown key plant.baud"):
        create_plant({"rig": "qube-servo3", "baud": 1})


def test_qlabs_identifier_uses_the_port():
    plant = create_plant({"rig": "qlabs-qube3", "port": "18922"})
    assert plant.profile.card.resolved_identifier() == "0@tcpip://localhost:18922?nagle='off'"


def test_rate_and_pacing_are_checked_before_touching_the_card(qh):
    plant = qh.make_plant("fake-qube3")
    with pytest.raises(ConfigError, match="outside 1-2000 Hz"):
        plant.open(5000.0, "hardware")
    with pytest.raises(ConfigError, match="pacing 'bogus'"):
        plant.open(500.0, "bogus")
    assert qh.board_of(plant).opened_count == 0


# -- calibration file --------------------------------------------------------------------------
def test_calibration_round_trip_and_override(tmp_path):
    cal = Calibration(rig="fake-srv02", created="2026-01-01T00:00:00+00:00", encoder_zero_counts=12,
                      pot_offset_v=0.051, strain_offset_v=-0.0213, strain_offset_std_v=0.0002,
                      strain_tip_m_per_volt=0.01081, samples=400)
    path = tmp_path / "cal.toml"
    write_calibration(path, cal)
    assert load_calibration(path) == cal
    plant = create_plant({"rig": "fake-srv02", "calibration": str(path)})
    assert plant.profile.hub.pot_offset_v == 0.051
    s = plant.describe().strain
    assert s.offset_v == -0.0213
    assert s.curvature_per_volt == pytest.approx(0.01081 / (0.419 ** 2 / 3))
    # the rig's default calibration file is picked up automatically
    from drivers.calibration import default_calibration_path
    write_calibration(default_calibration_path("fake-srv02"), cal)
    assert create_plant({"rig": "fake-srv02"}).calibration == cal
    assert create_plant({"rig": "fake-srv02", "calibration": "none"}).calibration is None
    with pytest.raises(ConfigError, match="is for rig 'fake-srv02', not 'fake-qube3'"):
        create_plant({"rig": "fake-qube3", "calibration": str(path)})


def test_calibrated_encoder_zero_when_the_encoder_is_not_zeroed_at_open(qh):
    over = {"hub": {"zero_encoder_at_open": False}}
    cal = Calibration(rig="fake-qube3", encoder_zero_counts=100)
    for calibration, expected in ((cal, 0.0), (None, 100 * 2 * math.pi / 2048)):
        plant = qh.make_plant("fake-qube3", overrides=over, calibration=calibration)
        qh.board_of(plant).encoder_offset = 100          # the card kept its count from before
        plant.open(500.0, "lockstep")
        with plant:
            assert plant.read().theta == pytest.approx(expected, abs=1e-12)


def test_refuses_a_card_without_any_watchdog_safe_state(qh):
    # fake QUBE (assumed: no analog expiration state) with its enable line unwired
    plant = qh.make_plant("fake-qube3", overrides={"outputs": {"enable_channel": -1}})
    with pytest.raises(PlantError, match="accepts no watchdog safe state"):
        plant.open(500.0, "lockstep")
    assert qh.board_of(plant).state()["motor_volts"] == 0.0


def test_q8_profile_puts_all_dio_in_the_expiration_state(qh):
    plant, board = _opened(qh, "fake-srv02", overrides={"watchdog": {"digital_channels": [0, 1, 2, 3]}})
    with plant:
        assert board.wd_digital == {c: fh.DigitalState.TRISTATE for c in range(4)}
        assert board.wd_analog == {0: 0.0}
