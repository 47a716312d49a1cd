"""The gauge-scale cross-check (rtctl.safety.gauge_scale): the root curvature the hub's motion
implies through the link alone, against the gauge. Checked against the closed-form quasi-static
root moment of a cantilever on an accelerating hub (nobody's model here), for linearity in the
gauge, in closed loop on the serial preset's twin (a good gauge judged near 1; one read x 0.3
trips estimator_diverged at the judging start), and off unless a config asks for it."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.core import jit
from rtctl.core.errors import ConfigError
from rtctl.core.plant import StrainCalibration
from rtctl.rig.link import Link
from rtctl.rig.modal import modal_model
from rtctl.run.builder import build
from rtctl.run.config import SafetySection, load_run_config
from rtctl.run.runner import run
from rtctl.safety import gauge_scale as gs

TWIN = str(Path(__file__).resolve().parents[2] / "docs" / "rig" / "serial-rotflex-twin.toml")
FROM_S = SafetySection().gauge_scale_from_s                       # 0.35 s
ROTFLEX = dict(EI=0.16628, rho=0.15513, L=0.419, I=0.0021)      # the rig file's link (rtctl/rig/rigs)


def _judge(link, rate, f_hz, gauge=1.0, lo=0.5, hi=2.0):
    """Feed the check a hub move θ = A (t − sin ωt / ω) (at rest at t = 0, θ̈(0) = 0) and the
    quasi-static root curvature z''(0) = −ρ L³ θ̈ / (3 EI) of a free-tipped cantilever under its
    own inertial load ρ y θ̈ (Euler–Bernoulli: z''(0) = ∫ q(y) y dy / EI), times `gauge`."""
    mm = modal_model(link, link.segments)
    cal = StrainCalibration(curvature_per_volt=1.0, offset_v=0.0, tip_per_curvature=0.05)
    G = jit.buffer([0.0, 0.0] + [float(x) for x in gs.parameters(mm, rate, cal, lo, hi, FROM_S, 1.0)])
    S = jit.buffer([0.0] * gs.state_size(mm))
    w = 2.0 * math.pi * f_hz
    A = 5.0 / w                     # θ̈ up to 5 rad/s²: well above the check's excitation floor
    trips = []
    for k in range(int(rate) + 1):
        t = k / rate
        kap = -link.rho * link.L ** 3 * (A * w * math.sin(w * t)) / (3.0 * link.EI)
        if gs.gauge_scale_step(S, G, 0, 2, A * (t - math.sin(w * t) / w), gauge * kap, 1.0 / rate, float(k)) != 0.0:
            trips.append(k)
    return float(S[gs.X_S]), trips, mm


@pytest.mark.parametrize("segments, rate", [(19, 1000.0), (19, 500.0), (40, 1000.0)])
def test_a_slow_move_is_judged_at_the_closed_form_root_moment(segments, rate):
    link = Link(**ROTFLEX, segments=segments)
    f = 0.25
    s, trips, mm = _judge(link, rate, f)
    # the method's error: the model's mode 1 responds dynamically, 1/(1 − (f/f1)²) above the
    # quasi-static truth, and rings from the move's start (its jerk) at the same order: 2 (f/f1)²;
    # the two kept modes carry this share of the static root moment (the rest: their residual);
    # the FD link's static root curvature against the closed form (its discretisation)
    f1 = mm.cantilever_hz[0]
    w2, Mt, c = np.diag(mm.K)[1:], mm.M[1:, 0], mm.zpp0_row[1:]
    per_mode = -c * Mt / w2
    kept = abs(per_mode[:gs.MODES].sum() / per_mode.sum() - 1.0)
    fd = abs(per_mode.sum() / (-link.rho * link.L ** 3 / (3.0 * link.EI)) - 1.0)
    assert kept < 0.01 and fd < 0.01
    assert abs(s - 1.0) <= 2.0 * (f / f1) ** 2 + kept + fd, (s, f1, kept, fd)
    assert trips == []


def test_the_judged_scale_is_linear_in_the_gauge_and_trips_outside_the_bounds():
    link = Link(**ROTFLEX, segments=19)
    s1, _, _ = _judge(link, 1000.0, 0.25)
    s3, trips, _ = _judge(link, 1000.0, 0.25, gauge=0.3)
    assert s3 == pytest.approx(0.3 * s1, rel=1e-9)            # the regression is linear in the gauge
    # judged from gauge_scale_from_s once the move has excited the link enough, and every tick
    # from then until gauge_scale_until_s
    assert trips and FROM_S * 1000 <= trips[0] < 500 and trips == list(range(trips[0], 1001))
    _, high, _ = _judge(link, 1000.0, 0.25, gauge=3.0)        # a gauge reading 3x: above 2
    assert high == trips


def _twin(over, seconds=1.2):
    cfg = load_run_config(TWIN, {"run.pace": "lockstep", "run.duration_s": seconds, "run.rate_hz": 500.0,
                                 "telemetry.enabled": False, **over})
    return run(cfg, record_dir=None, telemetry=None)


@pytest.mark.parametrize("tip", [0.0, 0.088])
def test_the_serial_preset_judges_a_good_gauge_near_one_and_trips_one_read_0_3x(tip):
    """On its twin (the simulator's FD link, the one-period delay), from rest and released from
    88 mm: the good gauge judged 0.95-1.06 over the robust set (docs/loop.md "Gauge scale"); a
    calibration 0.3x the gauge's stops at the first judged tick with one line."""
    good = _twin({"plant.initial_tip_m": tip})
    lo, hi = good.summary["safety"]["gauge_scale_range"]
    assert good.summary["stop_reason"] == "completed" and 0.85 < lo <= hi < 1.15, (lo, hi)
    cal = build(load_run_config(TWIN)).estimator.cal.curvature_per_volt     # the plant's, as the filter takes it
    bad = _twin({"plant.initial_tip_m": tip, "estimator.curvature_per_volt": 0.3 * cal})
    s = bad.summary
    assert s["stop_reason"] == "estimator_diverged" and s["stop_tick"] == math.ceil(FROM_S * 500.0)
    assert s["stop_detail"].startswith("the strain gauge reads 0.") and "curvature_per_volt" in s["stop_detail"]
    assert 0.2 < s["safety"]["gauge_scale"] < 0.4 and s["final_command_nm"] == 0.0


def test_the_check_is_off_unless_asked_and_its_bounds_are_validated():
    r = _twin({"safety.gauge_scale_min": 0.0}, seconds=0.4)
    assert math.isnan(r.summary["safety"]["gauge_scale"])
    assert all(math.isnan(x) for x in r.summary["safety"]["gauge_scale_range"])
    assert load_run_config("paper-sim").safety.gauge_scale_min == load_run_config("rotflex-one-filter").safety.gauge_scale_min == 0.0
    assert load_run_config("rotflex").safety.gauge_scale_min == 0.45           # the SRV02 preset sets it
    base = load_run_config(TWIN).safety
    with pytest.raises(ConfigError, match="gauge_scale_max .* must be above"):
        dataclasses.replace(base, gauge_scale_max=0.4).validate()
    with pytest.raises(ConfigError, match="gauge_scale_from_s .* must be below"):
        dataclasses.replace(base, gauge_scale_from_s=1.0).validate()


@pytest.mark.parametrize("probability", [0.05, 0.2])
def test_missed_periods_step_the_check_by_the_samples_clock(probability):
    """Host stalls of 1-3 periods (a sample the host never read): the check steps its link model
    over the periods the samples' own clock says passed. Stepping one period per read instead
    judged 0.59-0.78 at 5 % of ticks stalled and tripped at 0.32 at 20 % (measured 25 Dec), the
    false alarm a real-time pty run of the emulator showed once in six."""
    from rtctl.run.builder import StallSpec
    cfg = load_run_config(TWIN, {"run.pace": "lockstep", "run.duration_s": 1.2, "run.rate_hz": 500.0,
                                 "telemetry.enabled": False})
    r = run(cfg, record_dir=None, telemetry=None,
            stalls=StallSpec(probability=probability, min_periods=1, max_periods=3, seed=3))
    lo, hi = r.summary["safety"]["gauge_scale_range"]
    assert r.summary["timing"]["missed_deadlines"] > 0
    assert r.summary["stop_reason"] == "completed" and 0.9 < lo <= hi < 1.1, (lo, hi)


def test_a_record_is_judged_as_the_run_judged_it(tmp_path):
    """`python -m rtctl.bench.gauge_scale --record DIR` (how a real rig's record is checked,
    docs/loop.md "Gauge scale"): a recorded twin run's theta_meas and strain_v through the same
    config judge the range the run's own supervisor reported, and 0.3x of it for a gauge 0.3x."""
    from rtctl.bench.gauge_scale import judge_record, main
    cfg = load_run_config(TWIN, {"run.pace": "lockstep", "run.duration_s": 1.2, "run.rate_hz": 500.0,
                                 "telemetry.enabled": False})
    r = run(cfg, record_dir=tmp_path, telemetry=False)
    (rec,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    judged = judge_record(TWIN, str(rec))
    assert judged["rate_hz"] == 500.0
    assert judged["range"] == pytest.approx(r.summary["safety"]["gauge_scale_range"], rel=1e-9)
    assert judge_record(TWIN, str(rec), 0.3)["range"] == pytest.approx([0.3 * x for x in judged["range"]], rel=1e-9)
    assert main(["--config", TWIN, "--record", str(tmp_path / "none")]) == 2

