"""`rtctl run --plant serial` starts from a preset sized for the rig (issue 13):
before, the serial rig ran the paper simulation's gains (46 % of ticks at the
torque limit on the emulator's SRV02 + ROTFLEX). The closed loop runs against
the emulator's own device and physics in simulated device time
(drivers/serial/loopback.py: device-timed SAMPLEs, the command applied at the
next sample tick, strain noise as `rtctl emulate`), so it is deterministic."""

import dataclasses
from pathlib import Path

import pytest

import rtctl.core.registry as registry
from rtctl.cli.commands.run import summary_table
from rtctl.run.config import SafetySection, load_run_config, preset_for_rig
from rtctl.run.runner import run


def test_the_serial_plant_and_its_rigs_map_to_presets():
    assert preset_for_rig(None, "serial") == "serial-rotflex"
    assert preset_for_rig("rotflex", "serial") == "serial-rotflex"
    assert preset_for_rig("qube-servo3", "serial") == "qube-servo3"     # the QUBE motor's gains
    assert preset_for_rig("fake-srv02", "quanser") == "rotflex"         # Quanser profiles as before
    assert preset_for_rig(None, "sim") is None                          # -> the default paper-sim


def test_the_one_filter_serial_preset_is_rotflex_with_the_serial_plant():
    # the serial preset until 25 Dec 2026 (session 15), kept to the bit: the one-filter rotflex
    # (its bank, hub rate and mode damper were tuned without the delay) with the serial plant
    s, r = load_run_config("serial-rotflex-one-filter"), load_run_config("rotflex-one-filter")
    assert s.plant.name == "serial" and s.plant.options["rig"] == "rotflex"
    # rotflex's limits carry over, the supervisor's cross-checks
    # included (the emulated rig runs as its simulator twin: docs/serial.md) ...
    assert s.safety == r.safety
    assert s.controller.name == r.controller.name
    # ... the filter is told the device's one-period command latency (PROTOCOL.md §3.1),
    # and the gains are tuned for it (the keys rotflex sets, every one), with the filter
    # noise intensities they were tuned with (no mode_noise: rotflex's retune added it)
    assert s.estimator.kalman.sensor_delay_samples == 1
    assert set(s.controller.params) == set(r.controller.params)
    tuned_with = {"sensor_delay_samples": 1, "torque_noise_nm_sqrt_s": 0.00014481,
                  "bias_drift_nm_per_sqrt_s": 0.26808, "mode_noise": 0.0}
    told = dataclasses.replace(r.estimator, kalman=dataclasses.replace(r.estimator.kalman, **tuned_with))
    assert s.estimator == told
    assert s.run.rigs == ()                 # `--plant serial` without --config: serial-rotflex


def test_the_serial_preset_is_the_one_filter_preset_with_the_bank_told_the_delay_and_two_cross_checks():
    """serial-rotflex (since session 15, #20): the one-filter serial preset's plant, limits and
    filter noise intensities, with the stiffness bank (every filter told the one-period delay, in
    rtctl.estimation.bank), two fed-back modes, the hub rate, modal noise with the encoder trusted
    less, the 110 Hz mode damper and gains retuned with them (docs/study.md "Rig effects the model
    leaves out"); the bias bound and the gauge-scale check on."""
    s, o = load_run_config("serial-rotflex"), load_run_config("serial-rotflex-one-filter")
    assert s.plant == o.plant and s.rig == o.rig
    assert s.safety == dataclasses.replace(o.safety, bias_limit_nm=0.2, gauge_scale_min=0.45, gauge_scale_max=4.0)
    robust = {"stiffness_bank": (0.8, 0.85, 0.875, 0.9, 0.925, 0.95, 0.975, 1.0, 1.025, 1.05, 1.075, 1.1, 1.125,
                                 1.16, 1.2),
              "stiffness_bank_fed_back": "below", "stiffness_bank_tolerance": 0.005, "control_modes": 2,
              "hub_rate_corner_rad_s": 10.0, "mode_noise": 1e-7, "theta_noise_rad": 0.01}
    assert s.estimator == dataclasses.replace(o.estimator, kalman=dataclasses.replace(o.estimator.kalman, **robust))
    assert s.estimator.kalman.sensor_delay_samples == 1
    assert set(s.controller.params) == set(o.controller.params) | {"mode_damping_gain", "mode_damping_hz",
                                                                    "mode_damping_q"}
    assert (s.controller.params["mode_damping_gain"], s.controller.params["mode_damping_hz"]) == (1.0, 110.0)
    # the candidate file it was measured as, with the gauge-scale check on
    c = load_run_config(str(Path(__file__).resolve().parents[2] / "docs" / "rig" / "serial-rotflex-bank-cm2t.toml"))
    assert s.controller == c.controller and s.estimator == c.estimator
    assert s.safety == dataclasses.replace(c.safety, gauge_scale_min=0.45, gauge_scale_max=4.0)


def _loopback_factory(tip0_m: float):
    from drivers.serial import plant as SP
    from drivers.serial.loopback import DevicePort, make_device

    def factory(config):
        device = make_device(rate_hz=1000.0, strain_noise_v=0.002, tip0_m=tip0_m)   # `rtctl emulate`'s
        return SP.SerialPlant(SP.load_config({**config, "port": "loopback://"}),
                              port_factory=lambda *a, **k: DevicePort(device))
    return factory


def _run_on_the_emulated_rig(monkeypatch, preset, tip0_m=0.0, seconds=6.0):
    monkeypatch.setitem(registry.PLANTS.entries, "serial", registry.Entry("serial", _loopback_factory(tip0_m)))
    cfg = load_run_config(preset, {"plant.name": "serial", "plant.port": "loopback://", "run.rate_hz": 500.0,
                                   "run.pace": "hardware", "run.duration_s": seconds,
                                   "telemetry.enabled": False})
    return run(cfg, record_dir=None, telemetry=None)


@pytest.mark.parametrize("tip0_m", [0.0, 0.088])
def test_the_serial_preset_meets_its_documented_numbers_on_the_emulated_rig(monkeypatch, tip0_m):
    r = _run_on_the_emulated_rig(monkeypatch, preset_for_rig(None, "serial"), tip0_m)
    m, safety = r.summary["metrics"], r.summary["safety"]
    assert r.ok
    # docs/serial.md "The emulated rig in closed loop": overshoot 1.0 % / 2.9 %, settling
    # 0.60 / 0.74 s at 500 Hz (0 / 88 mm); the bounds below are those documented in the
    # preset (from the 88 mm release: the robust set's 5 %)
    assert m["overshoot_pct"] <= (3.0 if tip0_m == 0.0 else 5.0) and m["settling_time_s"] <= 1.3
    assert safety["saturated_ticks"] == 0 and (r.col("saturated") > 0).sum() == 0
    # and no cross-check comes near tripping (issue 22; the innovation's moving mean
    # peaks at 0.57 / 0.40 of the 4.5 bound; 2.75 from 88 mm while the emulator let the
    # tip go at START, docs/serial.md "The emulated rig and its simulator twin")
    assert safety["innovation_mean_peak"] < 0.7 * SafetySection().innovation_bound and safety["reversal_ticks"] == 0
    # the gauge-scale check judged the emulator's gauge (its own link model, its own 2 V per 1/m
    # reported over protocol 1.1) near 1, well inside the preset's 0.45 .. 4 (rtctl.safety.gauge_scale)
    assert 0.75 < safety["gauge_scale"] < 1.35, safety["gauge_scale"]


def test_the_console_summary_says_when_ticks_saturated(monkeypatch):
    r = _run_on_the_emulated_rig(monkeypatch, "paper-sim", seconds=3.0)     # the old default: too stiff
    n = r.summary["safety"]["saturated_ticks"]
    assert n > 0.2 * r.summary["ticks"]
    text = summary_table(r.summary)
    assert f"saturated      {n} of {r.summary['ticks']} ticks ({100 * n / r.summary['ticks']:.1f} %)" in text
    assert "saturated" not in summary_table({**r.summary, "safety": {**r.summary["safety"], "saturated_ticks": 0}})


def test_a_device_naming_another_rig_is_refused_before_the_loop_runs():
    """DEVICE_INFO.name "emu@qube-servo3": a run sized for the SRV02 (rotflex) must
    not drive the QUBE's motor; the plant refuses at open, output never enabled."""
    from drivers.serial.loopback import make_device, open_plant
    from rtctl.core.errors import PlantError
    with pytest.raises(PlantError, match=r"reports rig 'qube-servo3'.*--plant serial --rig qube-servo3"):
        open_plant(make_device(motor="qube-servo3"), rig="rotflex")
    plant, port = open_plant(make_device(motor="qube-servo3"), rig="qube-servo3")
    try:
        assert plant.describe().notes.startswith("device 'emu@qube-servo3'")
    finally:
        plant.safe_stop()
        plant.close()


def test_rtctl_run_plant_serial_starts_from_the_preset_of_the_rig_the_device_names(monkeypatch, tmp_path):
    """`rtctl run --plant serial --port P` (no --config, no --rig) asks the device:
    an emulated QUBE (emu@qube-servo3) gets the QUBE preset and its 0.05 N m limit."""
    import json

    from drivers.serial import plant as SP
    from drivers.serial.loopback import DevicePort, make_device
    from rtctl.cli.main import main

    def factory(config):
        device = make_device(motor="qube-servo3")
        return SP.SerialPlant(SP.load_config(config), port_factory=lambda *a, **k: DevicePort(device))
    monkeypatch.setitem(registry.PLANTS.entries, "serial", registry.Entry("serial", factory))
    code = main(["run", "--plant", "serial", "--port", "loopback://", "--pace", "hardware", "--duration", "0.2",
                 "--no-telemetry", "-q", "--out", str(tmp_path)])
    summary = json.loads(next(tmp_path.glob("*/summary.json")).read_text())
    assert code == 0 and summary["config_source"] == "preset:qube-servo3"
    assert summary["safety"]["torque_limit_nm"] <= 0.056


@pytest.mark.parametrize("tip0_m", [0.0, 0.088])
@pytest.mark.parametrize("name", ["serial-rotflex-bank-cm2.toml"])    # (-cm2t: the preset, above)
def test_the_serial_candidate_files_meet_the_presets_bounds_on_the_emulated_rig(monkeypatch, name, tip0_m):
    """docs/rig/serial-rotflex-bank-cm2.toml (the bank fed back two modes) and -cm2t (its gains
    retuned; docs/study.md "Rig effects the model leaves out") in device time on the emulator's own
    physics: each completes within the preset's documented bounds without a saturated tick (measured
    24 Dec at 500 Hz from 0 / 88 mm: cm2 overshoot 0.94 / 1.76 %, settling 0.67 / 0.66 s)."""
    cand = str(Path(__file__).resolve().parents[2] / "docs" / "rig" / name)
    r = _run_on_the_emulated_rig(monkeypatch, cand, tip0_m)
    m, safety = r.summary["metrics"], r.summary["safety"]
    assert r.ok and r.summary["stop_reason"] == "completed"
    assert m["overshoot_pct"] <= (3.0 if tip0_m == 0.0 else 5.0) and m["settling_time_s"] <= 1.3
    assert safety["saturated_ticks"] == 0
