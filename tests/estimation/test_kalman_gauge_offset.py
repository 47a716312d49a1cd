"""`[estimator.kalman] gauge_offset_v` (rtctl/estimation/kalman.py): the strain gauge's zero
error as a random-walk state the gauge reads beside z''(0). Off by default (no state, the
design as before); on, the gauge's row reads it, it is learned from a constant zero error the
filter was not told (a constant does not ring like the link's modes), and a stiffness bank of
filters that trust their link model (the quiet mode noise of docs/rig/rotflex-window.toml) no
longer trips estimator_diverged on a 21 mV zero error (docs/loop.md "The gauge's zero")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.estimation.estimator import build_estimator
from rtctl.estimation.kalman import GAUGE, TAIL
from rtctl.run.config import load_run_config
from rtctl.run.runner import run
from sim_backend.plant import SimConfig, SimPlant

H = 2e-3
QUIET = {"estimator.kalman.mode_noise": 1.27e-10}          # docs/rig/rotflex-window.toml's filters
ON = {"estimator.kalman.gauge_offset_v": 0.05, "estimator.kalman.gauge_offset_drift_v_per_sqrt_s": 1e-3}


def _estimator(over=None):
    # the filter told the gauge's zero is 0 V (the plant's own calibration would tell it the truth)
    cfg = load_run_config("rotflex-one-filter", {"run.rate_hz": 1.0 / H, "estimator.offset_v": 0.0, **(over or {})})
    return build_estimator(cfg.estimator, SimPlant(SimConfig(preset="rotflex")).describe(), 1.0 / H)


def test_off_by_default_no_state():
    est = _estimator()
    d = est.design
    assert d.cfg.gauge_offset_v == 0.0 and d.i_gauge == -1
    assert d.nx == 2 * d.model.r + 1                   # p, ṗ, the input bias
    G = np.asarray(est._G0)
    assert G[len(G) - TAIL + GAUGE] == -1.0


def test_on_the_gauge_reads_the_state_and_nothing_else_does():
    est = _estimator(ON)
    d = est.design
    ig = d.i_gauge
    assert d.nx == 2 * d.model.r + 2 and ig == d.nx - 1
    row = list(d.sensors).index("strain_v")
    assert d.Cm[row, ig] == 1.0                        # curvature units: z''(0) + the zero error
    assert d.Cm[list(d.sensors).index("theta"), ig] == 0.0
    assert not d.Ac[ig].any() and not d.Ac[:, ig].any()     # a random walk: no dynamics, no coupling
    assert not d.O[:, ig].any()                        # the controller's outputs do not include it
    A, _, Q = d.discrete(H)
    assert A[ig, ig] == 1.0
    q = (1e-3 * d.curvature_per_volt) ** 2 * H
    assert Q[ig, ig] == pytest.approx(q, rel=1e-12)
    G = np.asarray(est._G0)
    assert G[len(G) - TAIL + GAUGE] == ig


def test_it_needs_the_gauge():
    with pytest.raises(ConfigError, match="gauge_offset_v = 0.05 estimates the gauge's zero"):
        _estimator({**ON, "estimator.kalman.sensors": ["theta"]})


@pytest.mark.parametrize("delta", [-0.021, 0.05])
def test_a_constant_zero_error_is_learned(delta):
    """The rotflex simulator with a gauge zero of `delta` volts the filter was not told, released
    from 40 mm and driven open loop by a swept voltage: after 2 s and after 6 s the estimate is
    within 4 of the filter's own steady-state standard deviations of that state (measured 24 Dec
    2026: −21.1 and −20.9 mV for −21 mV, σ 0.59 mV)."""
    est = _estimator({**QUIET, **ON})
    d = est.design
    ig, cpv = d.i_gauge, d.curvature_per_volt
    sigma = math.sqrt(d.filtered_covariance(H)[ig, ig]) / cpv
    plant = SimPlant(SimConfig(preset="rotflex", initial_tip_m=0.04, seed=3, strain_offset_v=delta))
    plant.open(1.0 / H, "lockstep")
    seen = {}
    try:
        for k in range(int(6.0 / H)):
            st = est.update(plant.read(), k * H, H if k else 0.0)
            if k + 1 in (int(2.0 / H), int(6.0 / H)):
                seen[k + 1] = est.S[ig] / cpv
            est.input(plant.write(1.5 * math.sin(2 * math.pi * (1.0 + 8.0 * k * H) * k * H)))
    finally:
        plant.close()
    assert math.isfinite(st.nis)
    for got in seen.values():
        assert abs(got - delta) < 4.0 * sigma, (seen, sigma)


def _quiet_closed_loop(over):
    """rotflex-bank15's 15 filters (the rotflex preset's bank until 25 Dec 2026) made quiet, at 500 Hz for 3 s from rest, the gauge's
    true zero 21 mV below what it was told. The zero error is in every filter's gauge innovations,
    so it makes a wrong stiffness the likeliest (one quiet filter alone completes)."""
    cfg = load_run_config("rotflex-bank15", {
        **QUIET, **over, "plant.strain_offset_v": -0.021, "estimator.offset_v": 0.0, "plant.initial_tip_m": 0.0,
        "run.rate_hz": 500.0, "run.duration_s": 3.0, "run.pace": "lockstep", "telemetry.enabled": False,
        "run.rt_priority": 0, "run.lock_memory": False, "run.cpu": -1})
    return run(cfg, record_dir=None, telemetry=None, realtime_tuning=False).stop_reason


def test_a_quiet_filter_trips_on_the_zero_error_and_completes_with_the_state():
    assert _quiet_closed_loop({}) == "estimator_diverged"
    assert _quiet_closed_loop(ON) == "completed"
