"""`rtctl run --rig R` without --config starts from the preset made for R."""

from rtctl.run.config import load_run_config, preset_for_rig


def test_each_quanser_profile_maps_to_a_preset_sized_for_its_motor():
    assert preset_for_rig("fake-qube3") == "qube-servo3"
    assert preset_for_rig("qube-servo2") == "qube-servo3"
    assert preset_for_rig("srv02-rotflex-q2usb") == "rotflex"
    assert preset_for_rig("fake-srv02") == "rotflex"
    assert preset_for_rig("no-such-rig") is None


def test_the_qube_preset_limits_torque_to_the_qube_motor():
    cfg = load_run_config("qube-servo3", {"plant.rig": "fake-qube3"})
    assert cfg.safety.torque_limit_nm <= 0.056          # QUBE-Servo 3 stall torque at 10 V
    assert "fake-qube3" in cfg.run.rigs
