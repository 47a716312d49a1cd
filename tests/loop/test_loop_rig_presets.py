"""The rig presets run sanely in lockstep: the rig-faithful ROTFLEX simulator
(SRV02 motor, 4096-count encoder, noisy strain gauge, no tachometer) and the
QUBE-Servo 3 preset against the Quanser driver's fake HIL.

Criteria are the ones docs/loop.md "Rig presets" reports, with margin: a run
completes (no safety trip), the actuator is rarely saturated, the hub reaches
θ_d and the true tip deflection decays.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.run.config import load_run_config
from rtctl.run.runner import run



def _run(preset, **over):
    cfg = load_run_config(preset, {"run.pace": "lockstep", "run.duration_s": 2.5,
                                   "telemetry.enabled": False, **over})
    return run(cfg, record_dir=None, telemetry=None)


def _saturated_fraction(res):
    return res.summary["safety"]["saturated_ticks"] / res.summary["ticks"]


@pytest.mark.parametrize("tip0", [0.02, 0.088])
def test_rotflex_preset_completes_without_chatter(tip0):
    res = _run("rotflex", **{"plant.initial_tip_m": tip0})
    s, m = res.summary, res.summary["metrics"]
    assert s["stop_reason"] == "completed" and s["ticks"] == 2501
    assert _saturated_fraction(res) < 0.01               # the study gains: 31 % over 10 s
    assert m["overshoot_pct"] < 5.0 and m["settling_time_s"] < 1.0
    assert m["peak_abs_torque_nm"] < 1.0
    t, z = res.col("t"), res.col("true_z_tip")
    assert np.max(np.abs(z[t >= 1.5])) < 0.004            # true tip, from 20 or 88 mm
    # the strain-derived z(L) the safety supervisor sees stays within 2x of the truth late on
    # (unfiltered, mode 2 read through the static ratio L^2/3 was ~15x)
    late = t >= 1.0
    assert np.max(np.abs(res.col("z_tip")[late])) < 2.0 * np.max(np.abs(z[late])) + 1e-3
    assert abs(res.col("theta")[-1] - math.pi / 12) < 3e-3


def test_rotflex_preset_estimator_is_the_kalman_filter_on_the_rotflex_link():
    cfg = load_run_config("rotflex")
    k = cfg.estimator.kalman
    assert cfg.estimator.state == "kalman" and k.motor == "srv02" and k.encoder_counts_per_rev == 4096
    p = cfg.controller.params
    assert (k.EI, k.rho, k.I) == pytest.approx((p["EI_nom"], p["rho_nom"], p["I_nom"]), rel=1e-4)
    # the filters estimator stays configured for `state = "filters"`
    assert cfg.estimator.strain_lowpass_hz == 12.0 and cfg.estimator.velocity == "differentiator"


def test_qube_preset_completes_on_the_fake_hil():
    pytest.importorskip("drivers.quanser.fake_hil")
    res = _run("qube-servo3", **{"plant.rig": "fake-qube3"})
    s, m = res.summary, res.summary["metrics"]
    assert s["stop_reason"] == "completed" and s["ticks"] == 2501
    assert _saturated_fraction(res) < 0.01
    assert m["peak_abs_torque_nm"] < 0.05                 # the QUBE's stall torque is ~0.056 N m
    assert m["overshoot_pct"] < 5.0 and m["settling_time_s"] < 1.5


@pytest.mark.parametrize("ei_factor", [1.2, 0.8])
def test_rotflex_completes_with_the_links_stiffness_20_percent_off_its_model(ei_factor):
    """The true link's EI ±20 % off the filter's model: the preset (its bank of filters with
    mode_noise, process noise on each link mode) completes and the tip settles; one filter
    without mode noise (the design before) trips tip_limit — the mis-placed modes'
    strain fed back through the loop."""
    ei = load_run_config("rotflex").estimator.kalman.EI * ei_factor
    res = _run("rotflex", **{"plant.EI": ei, "run.duration_s": 4.0})
    assert res.summary["stop_reason"] == "completed"
    t, z = res.col("t"), res.col("true_z_tip")
    assert np.max(np.abs(z[t >= 1.5])) < 0.004
    one = {"plant.EI": ei, "run.duration_s": 4.0, "estimator.kalman.mode_noise": 0.0}
    old = _run("rotflex-one-filter", **one, **{"safety.innovation_bound": 0.0})
    assert old.summary["stop_reason"] == "tip_limit"
    # the supervisor's innovation check (issue 22) stops that filter earlier, before the tip runs away
    now = _run("rotflex-one-filter", **one)
    assert now.summary["stop_reason"] == "estimator_diverged"
    assert now.summary["stop_tick"] < old.summary["stop_tick"]
