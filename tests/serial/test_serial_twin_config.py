"""docs/rig/serial-rotflex-twin.toml is the serial preset's simulated twin (#20 item 5 judges
`serial-rotflex` on it, docs/study.md): the preset's gains and Kalman filter unchanged, the
simulator with the rotflex rig and the device's one-period sensor delay."""

from pathlib import Path

from rtctl.run.config import load_run_config

TWIN = Path(__file__).resolve().parents[2] / "docs" / "rig" / "serial-rotflex-twin.toml"


def test_the_twin_is_the_serial_preset_on_the_simulator_with_the_delay():
    twin, preset = load_run_config(str(TWIN)).to_dict(), load_run_config("serial-rotflex").to_dict()
    assert twin["plant"]["name"] == "sim" and twin["plant"]["rig"] == "rotflex"
    assert twin["plant"]["sensor_delay"] is True
    assert twin["controller"] == preset["controller"]
    assert twin["estimator"] == preset["estimator"]
    assert twin["estimator"]["kalman"]["sensor_delay_samples"] == 1
    assert twin["safety"] == preset["safety"]
