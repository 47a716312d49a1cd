"""`[estimator.kalman] mode_noise_modes`: the filter's mode noise on the lowest k link modes only
(rtctl/estimation/kalman.py; docs/study.md "Mode noise on the low modes")."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.core.registry import create_plant
from rtctl.estimation.estimator import build_estimator
from rtctl.run.config import load_run_config
from rtctl.study.sensitivity import count_kick

KEY = "estimator.kalman.mode_noise_modes"


def _design(over=None):
    cfg = load_run_config("rotflex-one-filter", over)
    plant = create_plant("sim", {k: v for k, v in cfg.plant.factory_config().items() if k != "name"})
    return build_estimator(cfg.estimator, plant.describe(), cfg.run.rate_hz).design, 1.0 / cfg.run.rate_hz


def test_every_mode_is_the_default_to_the_bit():
    """0 (the default) and k = modes are the same filter as before the option, bit for bit."""
    d0, dt = _design()
    dall, _ = _design({KEY: d0.cfg.modes})
    for a, b in zip(d0.gains(dt), dall.gains(dt)):
        assert np.array_equal(a, b)


def test_the_lowest_modes_only_cut_the_count_kick():
    """rotflex's kick of one encoder count: 0.103 N m with mode noise on all 19 modes, 0.0054 N m on
    the lowest two (measured 24 Dec 2026; 1e-6 relative: the Riccati solution's round-off, ~1e-10,
    with room for another BLAS)."""
    full, low = count_kick("rotflex-one-filter"), count_kick("rotflex-one-filter", {KEY: 2})
    assert full.tau == pytest.approx(-0.10325377230230257, rel=1e-6)
    assert low.tau == pytest.approx(-0.005360959874958303, rel=1e-6)
    assert abs(low.theta_dot) < 0.02 * abs(full.theta_dot)


def test_more_than_the_models_modes_is_a_config_error():
    with pytest.raises(ConfigError, match="mode_noise_modes = 20 is more than"):
        _design({KEY: 20})
