"""`rtctl identify --fit-effects backlash`: gear backlash in the fit (issue 21).

The fit's model runs the simulator's own backlash code (`RigModel.simulate` drives
`sim_backend.backlash.BacklashIntegrator.trajectory`, the integrator `PlantEffects`
builds; test_identify_effects.py checks it against a record's truth).
Hidden draws (identify_check.effect_draw(seed, "backlash"): the link's ±30 % draw and a
half-play the fit is not told; draw 1 1.23 mrad, draw 3 0.885 mrad), a 4 s 500 Hz excite
record, 2 s PRBS held out.  The fit with the effect costs 30-60 s of CPU (the profile over
the play and its restarts): behind `-m slow`; left out of the fit it is refused (a few
seconds), and the model the fit moves is continuous in what it moves (fast).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.rig import load_rig
from rtctl.run.config import load_run_config
from sim_backend.identify import _plain_cost, identify, screen_play, within_box, write_toml
from sim_backend.output_error import LOG_BOUND, Problem
from sim_backend.identify_check import DELAY_KEY, effect_draw, effect_failures, record_kind
from sim_backend.recording import load_recording
from sim_backend.rig_model import RigModel, base_config

SEED = 1
FIT_S, HOLD_S = 4.0, 2.0


def _records(root, seed: int, kind: str = "excite-500", delay: bool = False):
    truth = effect_draw(seed, "backlash", delay=delay)
    fit = record_kind(truth, root / "fit", kind, FIT_S, seed)
    hold = record_kind(truth, root / "hold", kind, HOLD_S, seed + 1000, "prbs", held_out=True)
    return truth, fit, hold


@pytest.fixture(scope="module")
def backlash_records(tmp_path_factory):
    return _records(tmp_path_factory.mktemp("backlash"), SEED)


def test_backlash_left_out_of_the_fit_is_refused(backlash_records, tmp_path):
    truth, fit, hold = backlash_records
    ident = identify([str(fit)], "rotflex", holdout=[str(hold)])
    assert ident.refused, ident.warnings
    assert any("backlash" in w for w in ident.warnings), ident.warnings
    # a fitted play is written to the rig file's [gear] (the slow test writes a real fit's)
    ident.values["backlash_rad"] = 1.25e-3
    ident.refused = []                 # (a refused file does not load)
    write_toml(ident, tmp_path / "fitted.toml")
    assert load_rig(str(tmp_path / "fitted.rig.toml")).gear.backlash_rad == 1.25e-3


@pytest.mark.slow
@pytest.mark.parametrize("seed", (SEED, 3))
def test_identify_recovers_the_hidden_backlash(backlash_records, seed, tmp_path):
    # draw 3 ended at -31 % with c +80 % and held-out strain 7.8 %, accepted (exit 0), while the
    # integrator's region switch came at the next substep: every start stalled in a false minimum
    truth, fit, hold = backlash_records if seed == SEED else _records(tmp_path, seed)
    ident = identify([str(fit)], "rotflex", fit_effects="backlash", holdout=[str(hold)])
    assert not effect_failures(ident, truth, "backlash"), effect_failures(ident, truth, "backlash")
    write_toml(ident, tmp_path / "fitted.toml")
    assert load_rig(str(tmp_path / "fitted.rig.toml")).gear.backlash_rad == ident.values["backlash_rad"]


@pytest.mark.parametrize("key", ("backlash_rad", "EI", "c", "delay"))
def test_the_backlash_model_is_continuous_in_what_the_fit_moves(backlash_records, key):
    """The fit's forward differences must see the slope: the prediction's derivative in each
    parameter (log) and in the delay is the same from a step of 1e-7 to 1e-4.  With the region
    switch taken at the next substep the trajectory jumped wherever a step moved a switch across
    a substep (EI: 3.9e4 at 1e-6 against 5.1e2 at 1e-3; the delay's slope 0 below a substep) and
    the least squares stalled in false minima (docs/identify.md "Backlash draw 3")."""
    truth, fit, _ = backlash_records
    rec = load_recording(str(fit)).slice(1.5)          # 0.5 s of rest, 1 s of excitation
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    values = {**model.base_values(), **{k: v for k, v in truth.items() if k != DELAY_KEY}}

    def predict(h):
        v, delay = dict(values), 0.3
        if key == "delay":
            delay += h
        else:
            v[key] *= np.exp(h)
        return np.concatenate(model.simulate(v, rec, delay))

    y0, n = predict(0.0), len(rec.t)
    scale = np.concatenate([np.full(n, np.std(y0[:n])), np.full(n, np.std(y0[n:]))])
    slopes = [np.linalg.norm((predict(h) - y0) / scale) / h for h in (1e-7, 1e-6, 1e-5, 1e-4)]
    assert slopes[0] > 0.0 and max(slopes) / min(slopes) < 1.1, slopes


@pytest.mark.slow
@pytest.mark.parametrize("kind, seed, delay", (("excite-1000", 3, False), ("closed-loop", 1, False),
                                               ("excite-500", 1, True), ("excite-500", 3, True)))
def test_identify_recovers_the_backlash_it_accepted_wrong_or_refused(kind, seed, delay, tmp_path):
    """Draws main's e628db7 accepted wrong (exit 0) — 1 kHz draw 3 without a delay (play -8.9 %, the
    delay +0.96 periods), closed-loop draw 1 without a delay (c held at 1e-11 x BASE: -100 %, the
    delay +0.30) — or refused (500 Hz draws 1 and 3 with their delays of 1 and 2 periods: the play
    3-4 % low) must be recovered (docs/identify.md "Backlash: the play's screen"), never accepted wrong."""
    truth, fit, hold = _records(tmp_path, seed, kind, delay)
    ident = identify([str(fit)], "rotflex", fit_effects="backlash", holdout=[str(hold)])
    bad = effect_failures(ident, truth, "backlash", kind)
    assert not bad, bad


def test_the_effects_fit_starts_inside_bases_box():
    """A key the plain fit walked out of BASE's search box (each growing window's box is around its own
    start) is put back at BASE's before the effects' fit: closed-loop backlash draw 1 walked c to
    1e-11 x BASE's, where its effect on the records vanished and the identifiability check held it."""
    base = {"EI": 0.17, "c": 0.064, "I": 0.0021}
    plain = {"EI": 0.17 * 4.9, "c": 0.064 * 1e-11, "I": 0.0021 / 5.1}
    out = within_box(plain, base, ["EI", "c", "I"])
    assert out == {"EI": plain["EI"], "c": base["c"], "I": base["I"]}
    assert math.log(5.1) > LOG_BOUND["I"] > math.log(4.9)


def test_the_plays_screen_finds_the_play_the_fit_missed(backlash_records):
    """`screen_play` from the truth with the play 10 % high (a minimum of the rugged cost the least
    squares stops in: from ±3.5 % of the play on 1 kHz draw 3): at the right delay the play alone,
    the rest held, is lowest near the truth, and the refit from there costs less than the fit."""
    truth, fit, _ = backlash_records
    rec = load_recording(str(fit)).slice(1.5)
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    keys = ["EI", "c", "I", "hub_friction_nm_s", "motor_k_t", "strain_gain_v_per_curvature", "strain_offset_v",
            "backlash_rad"]
    values = {**model.base_values(), **{k: v for k, v in truth.items() if k != DELAY_KEY}}
    values["backlash_rad"] *= 1.10
    pb = Problem(model, [rec], keys, values)
    better, delay = screen_play(model, [rec], keys, pb, pb.x0(), None, lambda s: None, delays=(0, 1))
    assert better is not None and delay == 0.0
    assert abs(better["backlash_rad"] / truth["backlash_rad"] - 1.0) < 0.01, better["backlash_rad"] / truth["backlash_rad"]
    assert _plain_cost(model, [rec], keys, better, pb.nuisances(pb.x0()), 0.0)[0] < \
        _plain_cost(model, [rec], keys, values, pb.nuisances(pb.x0()), 0.0)[0]
