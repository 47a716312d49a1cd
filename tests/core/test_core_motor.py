"""rtctl.rig.motor against hand-computed SRV02 values (SRV02 User Manual constants, docs/sources.md)."""

import pytest

from rtctl.core.errors import ConfigError
from rtctl.rig.motor import MOTORS, MotorParams


def test_srv02_hand_values():
    m = MOTORS["srv02"]
    kt_hub = 0.9 * 70 * 0.69 * 0.00768          # η_g K_g η_m k_t
    assert m.torque_per_amp == pytest.approx(kt_hub)
    # stall torque at 10 V: 10 / 2.6 A times the hub torque constant ≈ 1.284 N m
    assert m.stall_torque() == pytest.approx(10 / 2.6 * kt_hub)
    # back-EMF at 2 rad/s: 70 * 0.00768 * 2 = 1.0752 V
    assert m.volts_for_torque(0.0, 2.0) == pytest.approx(1.0752)
    # torque → volts → torque is the identity at any speed
    for tau, w in [(0.3, 0.0), (-0.7, 3.0), (0.1, -5.0)]:
        assert m.torque_for_volts(m.volts_for_torque(tau, w), w) == pytest.approx(tau)


def test_current_limit_and_validation():
    m = MotorParams(current_limit=1.0)
    assert m.torque_for_volts(100.0, 0.0) == pytest.approx(m.torque_per_amp)
    with pytest.raises(ConfigError, match="motor.R_m"):
        MotorParams(R_m=0.0)
    with pytest.raises(ConfigError, match="motor.eta_g"):
        MotorParams(eta_g=1.5)
