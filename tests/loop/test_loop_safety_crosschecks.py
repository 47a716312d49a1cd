"""The safety supervisor's cross-checks that do not trust the estimator's model
(issue 22): estimator_diverged (the Kalman filter's innovation against its own
covariance), gauge_tip_limit (the tip bound on the gauge itself) and chatter;
each trips within 0.5 s with a one-line reason, and good configs trip nothing."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from rtctl.run.config import SafetySection, load_run_config
from rtctl.core.plant import StrainCalibration
from rtctl.rig import load_rig
from rtctl.run.runner import run
from rtctl.safety.supervisor import NIS_CAP, SafetySupervisor

RATE = 1000.0


def _x(nis=math.nan):
    return types.SimpleNamespace(theta=0.0, theta_dot=0.0, z_tip=0.0, zpp0=0.0, nis=nis)


def _m(k, strain_v=0.0):
    return types.SimpleNamespace(seq=k, t=k / RATE, theta=0.0, strain_v=strain_v)


def test_a_consistent_innovation_never_trips_and_a_sustained_one_does():
    rng = np.random.default_rng(0)
    sup = SafetySupervisor(SafetySection(), rate_hz=RATE)
    for k in range(20_000):                  # ν ~ χ²(2)/2: what a right model gives
        assert sup.limit(0.1, _x(float(rng.chisquare(2) / 2)), k, 1e-3) == 0.1
    assert not sup.tripped
    for k in range(20_000, 21_000):          # 10x its covariance: the model is wrong
        sup.limit(0.1, _x(10.0 * float(rng.chisquare(2) / 2)), k, 1e-3)
        if sup.tripped:
            break
    assert sup.reason == "estimator_diverged" and sup.trip_tick - 20_000 < 0.5 * RATE
    assert "\n" not in sup.detail and "normalised innovation" in sup.detail


def test_one_spike_of_innovation_does_not_trip():
    sup = SafetySupervisor(SafetySection(innovation_grace_s=0.0), rate_hz=RATE)
    sup.limit(0.0, _x(100.0), 0, 1e-3)       # α ν = 100/50 = 2 < 4.5 (window 0.05 s at 1 kHz)
    for k in range(1, 200):
        sup.limit(0.0, _x(1.0), k, 1e-3)
    assert not sup.tripped


def test_one_huge_innovation_counts_at_most_the_cap():
    """A prediction crossing zero has no model-error allowance: one tick of the serial
    preset's 88 mm release on the emulated rig gave nis ~250, which at 500 Hz (a 0.05 s
    window is 25 ticks) alone lifted the moving mean over the bound."""
    sup = SafetySupervisor(SafetySection(innovation_grace_s=0.0), rate_hz=500.0)
    for k in range(100):
        sup.limit(0.0, _x(1e6 if k == 50 else 1.0), k, 2e-3)
    assert not sup.tripped
    assert 1.0 < sup.nis_peak <= 1.0 + NIS_CAP / 25.0        # (uncapped: 4e4)


def test_no_model_no_innovation_check():
    sup = SafetySupervisor(SafetySection(), rate_hz=RATE)
    for k in range(100):
        sup.limit(0.0, _x(), k, 1e-3)        # the filters estimator: NaN
    assert not sup.tripped and sup.summary()["innovation_mean_peak"] == 0.0


def test_the_bias_bound_trips_on_the_estimators_torque_bias_after_the_grace():
    """[safety] bias_limit_nm: |d_hat| above it trips estimator_diverged with one line naming the
    bias and the gauge; not in the grace (the filter's start-up), never on NaN (no bias estimate),
    and off by default."""
    sup = SafetySupervisor(SafetySection(bias_limit_nm=0.2), rate_hz=RATE)     # grace 0.2 s: 200 ticks
    for k in range(200):
        assert sup.limit(0.1, _x(1.0), k, 1e-3, 0.5) == 0.1           # start-up: not judged
    assert not sup.tripped
    assert sup.limit(0.1, _x(1.0), 200, 1e-3, 0.5) == 0.0             # the same bias, once judged
    assert sup.reason == "estimator_diverged" and sup.trip_tick == 200
    sup = SafetySupervisor(SafetySection(bias_limit_nm=0.2), rate_hz=RATE)
    for k in range(1000):
        assert sup.limit(0.1, _x(1.0), k, 1e-3, 0.199 if k % 2 else math.nan) == 0.1
    assert not sup.tripped and sup.summary()["bias_peak_nm"] == 0.199
    assert sup.limit(0.1, _x(1.0), 1000, 1e-3, -0.201) == 0.0
    assert sup.reason == "estimator_diverged" and sup.trip_tick == 1000
    assert "\n" not in sup.detail and "bias of 0.201 N m" in sup.detail and "gauge" in sup.detail
    off = SafetySupervisor(SafetySection(), rate_hz=RATE)
    for k in range(300):
        off.limit(0.1, _x(1.0), k, 1e-3, 10.0)
    assert not off.tripped and off.summary()["bias_peak_nm"] == 10.0


def test_a_dead_gauge_under_the_quiet_serial_bank_trips_the_bias_bound():
    """docs/rig/serial-rotflex-bank-m3.toml's filters (modal noise on every mode, the encoder
    trusted less) explain a dead gauge with their own states, so the innovation check stays quiet
    and, released from 88 mm at 500 Hz, the true tip swings out to > 150 mm; the bias bound stops
    it while the tip is still near its start (docs/study.md "Rig effects the model leaves out")."""
    from pathlib import Path
    from rtctl.study import study as st
    from rtctl.study.scenarios import load_scenarios
    twin = str(Path(__file__).resolve().parents[2] / "docs" / "rig" / "serial-rotflex-bank-m3-twin.toml")
    scen = next(s for s in load_scenarios("robust") if s.name == "nofault-mu0.2-tip88-500hz")
    dead = {"estimator.curvature_per_volt": 0.001}           # the host reads 1 % of the gauge
    tips = {}
    for bound in (0.2, 0.0):
        base = st.study_config(twin, {"safety.bias_limit_nm": bound})
        r = run(st.run_config(scen, "hiftc-tuned", params=dead, base=base), record_dir=None, telemetry=None)
        tips[bound] = float(np.abs(r.col("true_z_tip")).max())
        if bound:
            s = r.summary
            assert s["stop_reason"] == "estimator_diverged" and "bias" in s["stop_detail"], s["stop_detail"]
            assert s["final_command_nm"] == 0.0
    assert tips[0.2] < 0.1 < 0.15 < tips[0.0], tips


def test_bang_bang_between_the_limits_trips_chatter_within_0_5_s():
    sup = SafetySupervisor(SafetySection(), rate_hz=500.0)
    for k in range(500):
        sup.limit(5.0 if k % 2 else -5.0, _x(), k, 2e-3)
        if sup.tripped:
            break
    assert sup.reason == "chatter" and sup.trip_tick < 0.5 * 500
    assert "reversed between the 1 N m limits" in sup.detail and "\n" not in sup.detail


def test_a_saturated_step_is_not_chatter():
    """A step that rides the limit for 0.3 s in one direction: no reversal, below the at-limit bound."""
    sup = SafetySupervisor(SafetySection(), rate_hz=RATE)
    for k in range(3000):
        sup.limit(5.0 if k < 300 else 0.2, _x(), k, 1e-3)
    assert not sup.tripped and sup.saturated_ticks == 300 and sup.reversal_ticks == 0


def test_riding_the_limit_trips_chatter_on_the_limit_fraction():
    sup = SafetySupervisor(SafetySection(chatter_limit_fraction=0.5), rate_hz=RATE)
    for k in range(3000):
        sup.limit(5.0, _x(), k, 1e-3)
        if sup.tripped:
            break
    assert sup.reason == "chatter" and "sat at the 1 N m limit" in sup.detail
    assert sup.trip_tick < 1000


def test_the_gauge_trips_the_tip_bound_whatever_the_estimate():
    cal = StrainCalibration(curvature_per_volt=0.1, offset_v=0.0, tip_per_curvature=0.0585)
    sup = SafetySupervisor(SafetySection(tip_limit_m=0.12), rate_hz=RATE, gauge=cal)
    volts = 0.13 / (0.1 * 0.0585)            # a 130 mm tip on the gauge; the estimate says 0
    for k in range(1000):
        if not sup.check_sample(_m(k, volts if k >= 100 else 0.0), k, 0, None):
            break
        sup.limit(0.0, _x(), k, 1e-3)
    assert sup.reason == "gauge_tip_limit" and (sup.trip_tick - 100) < 0.5 * RATE
    assert "strain gauge reads a tip of" in sup.detail
    off = SafetySupervisor(SafetySection(tip_limit_m=0.12, gauge_tip_factor=0.0), rate_hz=RATE, gauge=cal)
    for k in range(1000):
        assert off.check_sample(_m(k, volts), k, 0, None)


def _run(preset, **o):
    cfg = load_run_config(preset, {"run.pace": "lockstep", "telemetry.enabled": False, **o})
    return run(cfg, record_dir=None, telemetry=False)


# the link 30 % off the filter's model: the simulator's [plant] EI (or I) against the rig's
RIG = load_rig("rotflex").link


FAULT_FREE = {"actuator.faults": "none", "actuator.hysteresis": False}


@pytest.mark.parametrize("plant", [{"plant.EI": 0.7 * RIG.EI}, {"plant.EI": 1.3 * RIG.EI},
                                   {"plant.EI": 1.3 * RIG.EI, "plant.I": 0.7 * RIG.I},
                                   {"plant.EI": 0.7 * RIG.EI, **FAULT_FREE}, {"plant.EI": 1.3 * RIG.EI, **FAULT_FREE},
                                   {"plant.EI": 1.3 * RIG.EI, "run.rate_hz": 500.0},
                                   {"plant.EI": 0.7 * RIG.EI, "run.rate_hz": 500.0}])
def test_a_link_30_percent_off_the_filters_model_trips_estimator_diverged(plant):
    """Without the check these runs complete with z(L) estimates 10-13 mm off a 20 mm
    truth; the innovation check trips them within 0.5 s of the start (0.25-0.40 s at
    1 kHz, 0.21-0.23 s at 500 Hz, docs/loop.md "Trip latencies"), with the preset's faults and hysteresis on and
    off. (With faults, EI 30 % stiff took 0.69 s when the gauge's allowed model error
    was 10 % of its prediction: the faults halve the torque, the link swings gently,
    and the innovation stays within 10 % of the swing; the default is 5 %.)"""
    r = _run("rotflex-one-filter", **plant, **{"run.duration_s": 2.0})
    s = r.summary
    assert s["stop_reason"] == "estimator_diverged", s["stop_reason"]
    assert "\n" not in s["stop_detail"]
    # how far off the estimate was when it tripped, and since when
    ref = _run("rotflex-one-filter", **plant, **{"run.duration_s": 2.0, "safety.innovation_bound": 0.0})
    assert ref.summary["stop_reason"] == "completed"
    n = ref.names
    err = np.abs(ref.ticks[:, n.index("z_tip")] - ref.ticks[:, n.index("true_z_tip")])
    off = int(np.flatnonzero(err > 0.003)[0])
    assert err.max() > 0.008                   # the estimate really is wrong by then
    rate = plant.get("run.rate_hz", 1000.0)
    assert s["stop_tick"] / rate <= 0.5 and s["stop_tick"] > off, (s["stop_tick"], off)


@pytest.mark.parametrize("config, ei, stop, err_max", [
    ("rotflex-bank15", 0.5, "estimator_diverged", 0.0), ("rotflex-bank15", 0.7, "completed", 0.008),
    ("rotflex-bank15", 1.3, "completed", 0.008), ("rotflex-bank15", 1.6, "estimator_diverged", 0.0),
    ("rotflex", 0.4, "estimator_diverged", 0.0), ("rotflex", 0.5, "completed", 0.013),
    ("rotflex", 1.4, "completed", 0.013), ("rotflex", 1.6, "estimator_diverged", 0.0)])
def test_the_presets_bank_holds_its_reach_and_trips_beyond(config, ei, stop, err_max):
    """A link within the bank's reach completes with the estimate's |z(L)| error bounded (from the
    20 mm start; after 1 s under 4 mm), one beyond every filter trips on the innovation check within
    0.5 s, as it trips the one filter at 30 % (whose estimate is then > 8 mm off, the test above).
    `rotflex-bank15` (15 filters on EI x 0.8-1.2): 30 % off is within its softest or stiffest
    filter's reach (error 5.9 and 3.7 mm at most, 2.8 and 2.4 mm after 1 s, measured 24 Dec);
    50 % soft or 60 % stiff is beyond. `rotflex` (the quiet window on EI x 0.895-1.105 and loud
    filters on 0.6-1.2): 0.5 and 1.4 complete (12.3 and 11.1 mm at most, while the quiet window is
    fed back before the loud filters' evidence; 3.4 and 3.6 mm after 1 s, measured 25 Dec); 0.4 and
    1.6 trip at 0.29 and 0.20 s."""
    r = _run(config, **{"plant.EI": ei * RIG.EI, "run.duration_s": 2.0})
    s = r.summary
    assert s["stop_reason"] == stop, (s["stop_reason"], s["stop_detail"])
    if stop != "completed":
        assert s["stop_tick"] <= 500
        return
    n = r.names
    err = np.abs(r.ticks[:, n.index("z_tip")] - r.ticks[:, n.index("true_z_tip")])
    assert err.max() < err_max and err[1000:].max() < 0.004


@pytest.mark.parametrize("plant", [{"plant.EI": 1.2 * RIG.EI}, {"plant.EI": 0.8 * RIG.EI, **FAULT_FREE},
                                   {"plant.EI": 1.2 * RIG.EI, **FAULT_FREE}, {"plant.I": 1.2 * RIG.I}])
def test_the_20_percent_the_preset_is_robust_to_trips_nothing(plant):
    """(EI 20 % soft with the paper's faults is not here: its estimate does diverge,
    the innovation's moving mean reaches ~500 after 5 s, and it trips then.)"""
    s = _run("rotflex", **plant, **{"run.duration_s": 5.0}).summary
    assert s["stop_reason"] == "completed", (s["stop_reason"], s["stop_detail"])


# from rest and from the study's 88 mm, at 1 kHz and 500 Hz, faults + hysteresis on and off;
# not the preset without its hysteresis at 500 Hz from 88 mm: HIFTC's hysteresis inverse
# then over-drives (about 3x) and the command bang-bangs between the limits on 2300 of
# 2500 ticks for the whole run, which chatter rightly trips (docs/loop.md "Trip latencies")
GOOD = [({"plant.initial_tip_m": tip, "run.rate_hz": rate}, faults)
        for tip in (0.0, 0.088) for rate in (1000.0, 500.0) for faults in (FAULT_FREE, {})
        if not (tip and rate == 500.0 and faults)]


@pytest.mark.parametrize("preset", ["paper-sim", "rotflex"])
@pytest.mark.parametrize("start, faults", GOOD)
def test_good_configs_trip_nothing(preset, start, faults):
    r = _run(preset, **start, **faults, **{"run.duration_s": 10.0})
    s = r.summary
    assert s["stop_reason"] == "completed", (s["stop_reason"], s["stop_detail"])
    sf = s["safety"]
    assert sf["innovation_mean_peak"] < 0.5 * SafetySection().innovation_bound
    assert sf["reversal_ticks"] == 0


def test_the_summary_has_the_rms_motor_current():
    s = _run("rotflex", **{"run.duration_s": 1.0}).summary
    mc = s["motor"]
    assert mc["source"] == "measured" and 0.0 < mc["rms_current_a"] <= mc["peak_current_a"]
