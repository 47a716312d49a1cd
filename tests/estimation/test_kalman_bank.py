"""`[estimator.kalman] stiffness_bank` (rtctl.estimation.bank): K steady-state filters on the
link's EI × s_k side by side, the controller fed by the one whose innovations are likeliest.
Off by default; a bank of one scale 1 is the single filter to the bit; on a simulated link
of known stiffness the bank picks that stiffness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.core import jit
from rtctl.core.errors import ConfigError
from rtctl.core.plant import Applied, Measurement
from rtctl.estimation.bank import KalmanBank
from rtctl.estimation.estimator import build_estimator
from rtctl.estimation.kalman import KalmanEstimator
from rtctl.run.config import load_run_config
from rtctl.run.runner import run
from sim_backend.plant import SimConfig, SimPlant

H = 1e-3
EI = 0.16628058          # rotflex's link, to the digits the scales are checked against
SCALES = [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1]
HOST = ("compute_us", "wall_s")     # the host's timing columns, not the run's arithmetic


def _bank_cfg(**kalman):
    return load_run_config("rotflex-one-filter", {f"estimator.kalman.{k}": v for k, v in kalman.items()})


def _drive(ei_scale: float, est, seconds: float = 2.5, seed: int = 4):
    """The rotflex simulator with the true EI × ei_scale, released from 60 mm and driven
    open loop by a swept voltage (the filters are not told the plant); per tick the
    estimator's State and the applied input. Returns the plant's truth z(L) per tick."""
    plant = SimPlant(SimConfig(preset="rotflex", EI=EI * ei_scale, initial_tip_m=0.06, seed=seed))
    plant.open(1.0 / H, "lockstep")
    tips = []
    try:
        for k in range(int(seconds / H)):
            m = plant.read()
            est.update(m, k * H, H if k else 0.0)
            t = k * H
            est.input(plant.write(1.5 * math.sin(2 * math.pi * (1.0 + 8.0 * t) * t)))
            tips.append(m.z_tip)
    finally:
        plant.close()
    return np.array(tips)


def _estimator(cfg):
    plant = SimPlant(SimConfig(preset="rotflex"))
    return build_estimator(cfg.estimator, plant.describe(), 1.0 / H)


def _drive_both(a, b, ticks=1200):
    """The same samples into two estimators (prime, gap steps, a sensor NaN on the way);
    asserts their States and d̂ equal to the bit every tick."""
    rng = np.random.default_rng(2)
    m, app = Measurement(), Applied()
    for k in range(ticks):
        m.theta = 0.3 * (1 - math.cos(2e-3 * k)) + 1e-3 * rng.normal()
        m.strain_v = 0.02 * math.sin(0.35 * k) + 0.002 * rng.normal()
        if k == 700:
            m.strain_v = math.nan                   # the Python path of a sensor NaN
        dt = 0.0 if k == 0 else (5e-3 if k % 400 == 0 else H)    # prime, gap steps
        x, y = a.update(m, k * H, dt), b.update(m, k * H, dt)
        for name in ("theta", "theta_dot", "z_tip", "z_tip_dot", "zpp0", "zpp0_dot", "nis"):
            assert np.array_equal(getattr(x, name), getattr(y, name), equal_nan=True), (k, name)
        assert a.bias == b.bias
        app.volts = 0.4 * math.sin(4e-3 * k)
        a.input(app)
        b.input(app)


@pytest.mark.parametrize("extra", [{}, {"hub_rate_corner_rad_s": 10.0, "gauge_offset_v": 0.05}])
def test_off_by_default_and_a_bank_of_one_is_the_filter_to_the_bit(extra):
    """The bank's tick (bank_update over one filter) against the filter's own kalman_update:
    the same bits, with the hub-rate observer and the gauge-offset state too."""
    assert load_run_config("rotflex-one-filter").estimator.kalman.stiffness_bank == ()
    one = _estimator(_bank_cfg(**extra))
    bank = _estimator(_bank_cfg(stiffness_bank=[1.0], **extra))
    assert type(one) is KalmanEstimator and type(bank) is KalmanBank
    _drive_both(one, bank)


def test_a_moving_window_over_the_whole_grid_is_the_full_bank_to_the_bit():
    """`stiffness_bank_active` = the bank's size (tests/estimation/test_kalman_bank_window.py
    has the window that moves)."""
    grid = [0.9, 0.925, 0.95, 0.975, 1.0, 1.025, 1.05, 1.075, 1.1]
    full = _estimator(_bank_cfg(stiffness_bank=grid, stiffness_bank_fed_back="below"))
    win = _estimator(_bank_cfg(stiffness_bank=grid, stiffness_bank_fed_back="below", stiffness_bank_active=9))
    assert win.window == range(9)
    _drive_both(full, win, ticks=1500)
    assert np.array_equal(full.S, win.S) and win.window_shifts == 0


@pytest.mark.skipif(not jit.ENABLED, reason="the fused tick needs compiled kernels")
def test_a_bank_of_one_in_the_fused_loop_is_the_run_to_the_bit():
    over = {"run.pace": "lockstep", "run.duration_s": 1.0, "telemetry.enabled": False,
            "plant.initial_tip_m": 0.088}
    a = run(load_run_config("rotflex-one-filter", over), record_dir=None, telemetry=None)
    b = run(load_run_config("rotflex-one-filter", {**over, "estimator.kalman.stiffness_bank": [1.0]}),
            record_dir=None, telemetry=None)
    for n in a.names:
        if n not in HOST:
            assert np.array_equal(a.columns[n], b.columns[n], equal_nan=True), n
    assert set(b.columns["ei_scale_hat"]) == {1.0}


@pytest.mark.parametrize("true_scale, softer, want", [(0.85, 0, 0.85), (1.0, 0, 1.0), (1.05, 0, 1.05),
                                                     (0.85, 1, 0.8)])
def test_on_a_link_of_known_stiffness_the_bank_selects_it(true_scale, softer, want):
    """The likeliest model is the true EI's (within the grid); with `softer` the filter fed
    back sits that many scales below it. The reported nis (what estimator_diverged watches)
    is the likeliest filter's: on the right model its mean is ≈ 1 (per sensor), whichever
    filter is fed back."""
    bank = _estimator(_bank_cfg(stiffness_bank=SCALES, stiffness_bank_softer=softer))
    nis = []
    orig = bank.update

    def update(m, t, dt):
        st = orig(m, t, dt)
        nis.append(st.nis)
        return st
    bank.update = update
    _drive(true_scale, bank)
    assert bank.ei_scale == want
    L = bank.likelihoods
    assert SCALES[int(np.argmin(L))] == true_scale == bank.scales[bank.likeliest]
    tail = np.array(nis[-1000:])
    assert np.isfinite(tail).all() and tail.mean() < 2.0
    assert tail[-1] == bank.S[len(SCALES) + bank.likeliest]


def test_a_bank_that_is_not_ascending_is_one_line_naming_the_key():
    with pytest.raises(ConfigError) as ei:
        _estimator(_bank_cfg(stiffness_bank=[1.0, 0.9]))
    assert "estimator.kalman.stiffness_bank" in str(ei.value) and "\n" not in str(ei.value)


@pytest.mark.parametrize("true_scale, want", [(1.0, 1.0), (0.9625, 0.95), (1.0375, 1.025)])
def test_fed_back_below_sits_at_or_below_the_links_stiffness(true_scale, want):
    """`stiffness_bank_fed_back = "below"` on the candidate's 2.5 % grid: the stiffest model
    at or below the stiffness interpolated from the likelihoods (+ the tolerance, 0.005):
    never the stiffer grid neighbour of a link midway between two scales (the side that
    destabilises its high modes), and on a link the grid holds, that scale itself (the
    nominal link keeps the nominal filter, not `softer`'s neighbour). Measured: the
    interpolated scale 0.996, 0.960, 1.035 (the likelihood rises faster on the stiff
    side, so the parabola errs soft)."""
    grid = [0.9, 0.925, 0.95, 0.975, 1.0, 1.025, 1.05, 1.075, 1.1]
    bank = _estimator(_bank_cfg(stiffness_bank=grid, stiffness_bank_fed_back="below"))
    _drive(true_scale, bank)
    assert bank.ei_scale == want
    assert abs(bank.scales[bank.likeliest] - true_scale) <= 0.0125 + 1e-12   # a grid neighbour


def test_fed_back_is_checked_one_line():
    with pytest.raises(ConfigError) as ei:
        _bank_cfg(stiffness_bank=SCALES, stiffness_bank_fed_back="nearest")
    assert "stiffness_bank_fed_back" in str(ei.value) and "\n" not in str(ei.value)


@pytest.mark.parametrize("true_scale, want", [(1.0, 1.0), (0.85, 0.8), (1.05, 1.0)])
def test_fed_back_nominal_keeps_the_nominal_filter_only_while_it_is_the_likeliest(true_scale, want):
    """`stiffness_bank_fed_back = "nominal"`: on the link the config describes the filter fed
    back is the nominal one (the single filter's run: the nominal robust set unchanged);
    on a link the bank finds off nominal, `softer` scales below the likeliest."""
    bank = _estimator(_bank_cfg(stiffness_bank=SCALES, stiffness_bank_fed_back="nominal"))
    _drive(true_scale, bank)
    assert bank.scales[bank.likeliest] == true_scale and bank.ei_scale == want
