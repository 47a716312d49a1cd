"""The hub's zero in a fit (#21): a refused fit whose θ offset left the record's first reading
is repeated with it held (`identify.zero_band`), and the pass that fits the records better
is kept.

The case that needed it: closed-loop tip-mass draw 3 (8 s from 2 cm, the sensors one period
late) ended with the offset at -0.071 rad, k_t +36 % and the gauge gain -24 %, refused; held, it
is exact. The free pass stays first: a real hub that stiction holds drifts from its model and the
free offset absorbs it (docs/identify.md "The hub's zero").
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import sim_backend.identify as ident_mod
from rtctl.run.config import load_run_config
from sim_backend.identify_check import effect_draw, effect_failures, record_kind
from sim_backend.output_error import Nuisance, Problem
from sim_backend.recording import load_recording
from sim_backend.rig_model import RigModel, base_config


def _model() -> RigModel:
    return RigModel(base_config(load_run_config("rotflex").plant.factory_config()))


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    truth = effect_draw(1, "coulomb")
    return load_recording(str(record_kind(truth, tmp_path_factory.mktemp("rec") / "fit", "excite-500", 1.0, 1)))


def test_a_held_zero_bounds_each_records_offset_about_its_first_reading(record):
    model = _model()
    q = model.encoder_quantum()
    assert q > 0
    assert model.hub_zero_band is None                                # the first pass: free
    band = ident_mod.zero_band(model, [record])
    assert band == ident_mod.HUB_ZERO_COUNTS * q
    keys = ["EI", "I"]
    free = Problem(model, [record], keys, model.base_values())
    held = Problem(model, [record], keys, model.base_values(), zero_band=band)
    j = free.n_global                                                 # the record's θ offset
    assert np.isinf(free.bounds()[0][j]) and np.isinf(free.bounds()[1][j])
    lo, hi = held.bounds()
    assert lo[j] == pytest.approx(record.theta[0] - band) and hi[j] == pytest.approx(record.theta[0] + band)
    # the other unknowns' boxes are the free problem's
    assert np.array_equal(np.delete(lo, j), np.delete(free.bounds()[0], j))


def _fake(refused, nrmse, moved=True):
    return ident_mod.Identification(
        base_name="rotflex", keys=[], values={}, base={}, stderr={}, held=[], delay=0.0, delay_stderr=0.0,
        rate_hz=500.0, modes_hz={}, poles_hz=[], peaks_hz=[], nrmse=nrmse, holdout_nrmse={}, warnings=[],
        runs=[], holdout_runs=[], nuisance=[Nuisance()], seconds=0.0, samples=0, input_kind="volts",
        refused=refused, hub_zero_moved=moved)


@pytest.mark.parametrize("held_cost, kept", ((0.01, "held"), (0.5, "free")))
def test_the_pass_that_fits_better_is_kept(monkeypatch, held_cost, kept):
    passes = {False: _fake(["held-out NRMSE theta 26.1 % > 10 %"], {"theta": 0.27, "strain_v": 0.015}),
              True: _fake([], {"theta": held_cost, "strain_v": 0.0})}
    calls = []

    def one_pass(runs, base, *, hub_zero_pinned=False, **kw):
        calls.append(hub_zero_pinned)
        return replace(passes[hub_zero_pinned], warnings=[])

    monkeypatch.setattr(ident_mod, "identify_pass", one_pass)
    out = ident_mod.identify(["r"], "rotflex")
    assert calls == [False, True]
    assert (out.refused == []) == (kept == "held")
    assert any(f"kept the one with it {kept}" in w and "26.1 %" in w for w in out.warnings), out.warnings


@pytest.mark.parametrize("refused, moved", (([], True), (["held-out NRMSE theta 26.1 % > 10 %"], False)))
def test_no_second_pass_for_an_accepted_fit_or_a_zero_that_stayed(monkeypatch, refused, moved):
    calls = []

    def one_pass(runs, base, *, hub_zero_pinned=False, **kw):
        calls.append(hub_zero_pinned)
        return _fake(refused, {"theta": 0.2}, moved)

    monkeypatch.setattr(ident_mod, "identify_pass", one_pass)
    ident_mod.identify(["r"], "rotflex")
    assert calls == [False]


@pytest.mark.slow
def test_closed_loop_tip_mass_draw_3_is_recovered(tmp_path):
    """The hidden draw that ended refused with the hub zero 0.071 rad off: recovered within the
    bounds (`effect_failures`: the first two modes 2 %, the delay 0.2 periods, the mass 5 %)."""
    truth = effect_draw(3, "tip_mass")
    fit = record_kind(truth, tmp_path / "fit", "closed-loop", 8.0, 3)
    hold = record_kind(truth, tmp_path / "hold", "closed-loop", 4.0, 1003, "prbs", held_out=True)
    out = ident_mod.identify([str(fit)], "rotflex", fit_effects="tip_mass", holdout=[str(hold)])
    assert not effect_failures(out, truth, "tip_mass", "closed-loop"), effect_failures(out, truth, "tip_mass",
                                                                                        "closed-loop")
    assert any("kept the one with it held" in w for w in out.warnings), out.warnings
