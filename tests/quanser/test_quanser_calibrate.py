"""`rtctl calibrate` against the fake card: it recovers the fake's hidden
sensor constants, refuses a moving link, and the driver then reads the file."""

from __future__ import annotations

import math

import pytest

from drivers.quanser.calibrate import calibrate
from drivers.calibration import default_calibration_path, load_calibration
from rtctl.cli.main import main
from rtctl.core.errors import ConfigError, PlantError


def test_cli_recovers_the_fakes_hidden_constants(tmp_path, capsys):
    out = tmp_path / "srv02.toml"
    rc = main(["calibrate", "--rig", "fake-srv02", "--yes", "--tip-mm", "20", "--out", str(out)])
    assert rc == 0
    cal = load_calibration(out)
    # truth in profiles/fake-srv02.toml [fake]: offset -0.021 V (noise 0.2 mV), gain 0.0108 m/V,
    # pot offset 0.05 V; 400 samples -> standard error of the mean 1e-5 V
    assert cal.rig == "fake-srv02" and cal.samples == 400
    assert cal.strain_offset_v == pytest.approx(-0.021, abs=5e-5)
    assert cal.strain_offset_std_v == pytest.approx(2e-4, rel=0.2)
    assert cal.strain_tip_m_per_volt == pytest.approx(0.0108, rel=1e-3)
    assert cal.pot_offset_v == pytest.approx(0.05, abs=1e-9)
    text = capsys.readouterr().out
    assert "potentiometer agrees with the encoder" in text and str(out) in text


def test_default_output_is_what_the_driver_reads(capsys):
    assert main(["calibrate", "--rig", "fake-qube3", "--yes", "--tip-mm", "-15"]) == 0
    path = default_calibration_path("fake-qube3")
    cal = load_calibration(path)
    assert cal.strain_tip_m_per_volt == pytest.approx(0.0095, rel=1e-3)   # sign-independent gain
    from drivers.quanser.plant import create_plant
    plant = create_plant({"rig": "fake-qube3"})
    assert plant.calibration_path == str(path)
    assert plant.describe().strain.offset_v == pytest.approx(0.0123, abs=5e-5)


def test_refuses_while_the_link_is_moving(qh):
    # the fake link starts from a 3 cm tip deflection: it rings at ~3 Hz during the rest step
    plant = qh.make_plant("fake-srv02", overrides={"fake": {"sim": {"preset": "rotflex", "tip0_m": 0.03}}})
    with pytest.raises(PlantError, match="is moving"):
        calibrate(plant, samples=200, rate_hz=200.0, tip_mm=20.0, skip_gain=False, interactive=False)
    assert qh.board_of(plant).state()["amplifier_enabled"] is False


def test_amplifier_stays_disabled_and_outputs_at_zero(qh):
    plant = qh.make_plant("fake-srv02")
    board = qh.board_of(plant)
    cal = calibrate(plant, samples=100, rate_hz=200.0, tip_mm=20.0, skip_gain=False, interactive=False)
    assert math.isfinite(cal.strain_tip_m_per_volt)
    volts = [v for _, kind, _, v in board.log if kind == "analog_out"]
    enables = [v for _, kind, _, v in board.log if kind == "digital_out"]
    assert volts and all(v == (0.0,) for v in volts)
    assert enables and all(v == (0.0,) for v in enables)


def test_reversed_pot_sign_is_reported(qh):
    plant = qh.make_plant("fake-srv02", overrides={"hub": {"pot_rad_per_volt": 0.6144,
                                                           "cross_check_rad": 3.0}})
    qh.board_of(plant).w.pot_rad_per_volt = -0.6144     # the rig's pot keeps its true sign
    with pytest.raises(PlantError, match=r"opposite sign.*pot_rad_per_volt = -0.6144"):
        calibrate(plant, samples=100, rate_hz=200.0, tip_mm=20.0, skip_gain=False, interactive=False)


def test_bad_arguments_are_one_line(tmp_path):
    with pytest.raises(ConfigError, match="--tip-mm"):
        from drivers.quanser.plant import create_plant
        calibrate(create_plant({"rig": "fake-qube3", "calibration": "none"}), samples=100, rate_hz=200.0,
                  tip_mm=None, skip_gain=False, interactive=False)
    assert main(["calibrate", "--rig", "fake-qube3", "--yes", "--tip-mm", "500",
                 "--out", str(tmp_path / "x.toml")]) == 2


def test_refuses_a_ringing_link_on_a_still_hub(qh):
    """Hub still, link ringing at 3.3 Hz with 1 mm tip amplitude: only the strain std can tell."""
    from drivers.quanser.profiles import load_profile
    base = qh.RigidHub(load_profile("fake-qube3").motor.params())

    class Ringing(type(base)):
        t = 0.0

        def step(self, volts, enabled):
            self.t += self.dt

        def outputs(self):
            z = 1e-3 * math.sin(2 * math.pi * 3.3 * self.t)
            return 0.0, 0.0, z, 3.0 * z / 0.419 ** 2

    plant = qh.make_plant("fake-qube3", physics=Ringing(base.motor))
    with pytest.raises(PlantError, match=r"the link is moving: strain-gauge std 0\.07"):
        calibrate(plant, samples=200, rate_hz=200.0, tip_mm=20.0, skip_gain=False, interactive=False)


@pytest.mark.parametrize("sign, ok", [(1, True), (-1, False)])
def test_motor_check_catches_a_reversed_encoder(qh, sign, ok, capsys):
    plant = qh.make_plant("fake-qube3", overrides={"hub": {"encoder_sign": sign}})
    qh.board_of(plant).w.encoder_sign = 1            # the rig's true wiring
    kw = dict(samples=100, rate_hz=200.0, tip_mm=20.0, skip_gain=False, interactive=False, motor_check=1.0)
    if ok:
        calibrate(plant, **kw)
        assert "motor check passed" in capsys.readouterr().out
    else:
        with pytest.raises(PlantError, match="NEGATIVE.*hub.encoder_sign = 1"):
            calibrate(plant, **kw)
    st = qh.board_of(plant).state()
    assert st["motor_volts"] == 0.0 and not st["amplifier_enabled"]
