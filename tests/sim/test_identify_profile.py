"""The profile over a fitted tip mass (sim_backend.identify.profile_effect, issue 21).

`identify_check --effects` seed 2, tip mass at 500 Hz on an 8 s record: every start
of the effects' fit (on records above 4000 samples they compete on the first 2 s) ended
with the tip mass 15 % low, the first modes within 1 % (a lighter tip on a softer
link: tip mass and EI correlate +0.86), held-out strain NRMSE 17 % under the 20 % gate,
exit 0.  The record does pin it: the profile's Δχ² at ±15 % is ~3e4.  The profile (the
tip mass set to 0.85 and 1.15 × its fit, the first two poles kept by EI and I, the rest
refitted) finds the lower cost and the fit restarts from it.

The default case is cheap: the same draw's 4 s record, the fit displaced to the wrong
minimum's side (tip mass × 0.85 held, the rest refitted), the profile must find the lower
cost towards the truth.  The 8 s identification itself is behind `-m slow`.
"""

from __future__ import annotations

import math

import pytest

from rtctl.run.config import load_run_config
from sim_backend.identify import (EFFECT_TOLERANCE, _grown_fit, linear_start, match_peaks, model_poles_hz,
                                  profile_effect, profile_interval)
from sim_backend.identify_check import effect_draw, effect_failures, record_kind
from sim_backend.output_error import Problem
from sim_backend.recording import load_recording
from sim_backend.rig_model import RigModel, base_config

SEED = 2


def test_the_profile_leaves_a_displaced_tip_mass_for_the_lower_cost(tmp_path):
    truth = effect_draw(SEED, "tip_mass")
    rec = load_recording(record_kind(truth, tmp_path, "excite-500", 4.0, SEED))
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    keys = ["EI", "c", "I", "hub_friction_nm_s", "motor_k_t", "strain_gain_v_per_curvature", "strain_offset_v",
            "tip_mass_kg"]
    right = {**model.base_values(), **truth}
    # the wrong minimum's side: tip mass 15 % low, the poles kept, everything else refitted
    wrong = dict(right)
    wrong["tip_mass_kg"] *= 0.85
    wrong = match_peaks(model, wrong, model_poles_hz(model, right, rec.rate_hz, 2), rec.rate_hz)
    wrong, nus, _ = linear_start(model, wrong, [rec], keys)
    pk, sol = _grown_fit(model, [rec], [k for k in keys if k != "tip_mass_kg"], wrong, nus, None,
                         lambda s: None, "displaced")
    pb = Problem(model, [rec], keys, pk.values(sol.x), nuisance=pk.nuisances(sol.x))
    better, profile = profile_effect(model, [rec], keys, pb, pb.x0(), None, lambda s: None)
    assert better is not None, profile
    assert abs(better["tip_mass_kg"] / truth["tip_mass_kg"] - 1.0) < abs(0.85 - 1.0)
    # up the profile (towards the truth) the cost falls: Δχ² < 0 at x1.15
    assert dict(profile["tip_mass_kg"])[1.15] < 0.0


def test_the_profile_interval_is_the_parabola_through_the_profiled_points():
    # Δχ² = a log(f)²: the interval is exp(±sqrt(3.84 / a)) whatever the point profiled
    a = 1e3
    pts = [(f, a * math.log(f) ** 2) for f in (0.85, 1.0, 1.15)]
    lo, hi = profile_interval(pts)
    assert math.isclose(math.log(hi), math.sqrt(3.84 / a), rel_tol=1e-12)
    assert math.isclose(math.log(lo), -math.sqrt(3.84 / a), rel_tol=1e-12)
    # a flat side (or one where the cost falls) is unbounded: refused by the tolerance
    lo, hi = profile_interval([(0.85, 0.5), (1.0, 0.0), (1.15, -1.0)])
    assert hi == math.inf and 1.0 - lo > EFFECT_TOLERANCE["tip_mass_kg"]


@pytest.mark.slow
def test_seed_2_tip_mass_at_500_hz_is_recovered_not_accepted_wrong(tmp_path):
    """The draw the gate accepted wrong (8 s fit, 4 s PRBS held out), through identify."""
    from sim_backend.identify import identify

    truth = effect_draw(SEED, "tip_mass")
    fit = record_kind(truth, tmp_path / "fit", "excite-500", 8.0, SEED)
    hold = record_kind(truth, tmp_path / "hold", "excite-500", 4.0, SEED + 1000, "prbs", held_out=True)
    ident = identify([str(fit)], "rotflex", fit_effects="tip_mass", holdout=[str(hold)])
    assert not effect_failures(ident, truth, "tip_mass"), effect_failures(ident, truth, "tip_mass")
    lo, hi, _ = ident.profiles["tip_mass_kg"]
    assert 1.0 - lo <= EFFECT_TOLERANCE["tip_mass_kg"] and hi - 1.0 <= EFFECT_TOLERANCE["tip_mass_kg"]
