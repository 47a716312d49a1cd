"""`rtctl identify --fit-effects`: the rig effects of issue 21 fitted on hidden draws.

Truth the fit is not told (sim_backend.identify_check.effect_draw: the link's
hidden draw, ±30 % of rotflex, and the effect's level from a seeded RNG), the
simulator with that effect on, identify against the plain `rotflex` preset
(no effect: every effect starts from none).  The bounds are the done-when
numbers of docs/identify.md "Rig effects" (identify_check.EFFECT_BOUNDS,
EFFECT_MODE_BOUND, DELAY_BOUND).  Short records here (4 s fit, 2 s held out;
seconds per identification); the full set of hidden draws, 500 Hz / 1 kHz /
closed loop per effect, is `python -m sim_backend.identify_check --effects`.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rtctl.cli.main import main as cli
from rtctl.rig import load_rig
from rtctl.run.config import load_run_config
from sim_backend.identify import GATE_NRMSE, identify, write_toml
from sim_backend.identify_check import (EFFECT_RANGES, effect_draw, effect_failures, hidden_draw, kind_delay,
                                        record_kind, record_sim)
from sim_backend.recording import load_recording
from sim_backend.rig_model import RigModel, base_config

FIT_S, HOLD_S = 4.0, 2.0
# (effect, record kind, seed): each effect once, each record kind once; the draws' hidden delays
# (identify_check.kind_delay): 1, 0, 2 periods on the excite records, 0 and 1 (the sensors') closed loop
CASES = (("coulomb", "excite-500", 1), ("tip_mass", "excite-1000", 2), ("gauge", "excite-500", 3),
         ("coulomb", "closed-loop", 2), ("gauge", "closed-loop", 1))


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    out = {}
    for effect, kind, seed in CASES:
        truth = effect_draw(seed, effect)
        root = tmp_path_factory.mktemp(f"{effect}-{kind}")
        fit = record_kind(truth, root / "fit", kind, FIT_S, seed)
        hold = record_kind(truth, root / "hold", kind, HOLD_S, seed + 1000, "prbs", held_out=True)
        out[(effect, kind, seed)] = (truth, fit, hold)
    return out


def _identify(fit, hold, kind, effects):
    return identify([str(fit)], "rotflex", fit_effects=effects, holdout=[str(hold)])


@pytest.mark.parametrize("backlash_rad", (0.0, 0.001), ids=("no-play", "backlash"))
def test_the_model_identify_fits_is_the_simulators(tmp_path, backlash_rad):
    """Every effect on at once (with and without gear backlash): RigModel.simulate (the plant's
    own effect code; with backlash its `BacklashIntegrator`) gives the record's true θ and its
    noiseless gauge volts (float32-free columns: the round-off of a different evaluation order only)."""
    truth = {"coulomb_friction_nm": 0.005, "tip_mass_kg": 0.006, "gauge_position_m": 0.012,
             "gauge_lowpass_hz": 180.0, "strain_noise_v": 0.0}
    if backlash_rad:
        truth["backlash_rad"] = backlash_rad
    rec = load_recording(record_sim(truth, tmp_path, 2.0, "multisine", 1, extra={"run.rate_hz": 500.0}))
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    values = {**model.base_values(), **{k: v for k, v in truth.items() if k != "strain_noise_v"}}
    th, k = model.simulate(values, rec)
    assert np.max(np.abs(th - rec.truth["true_theta"])) < 1e-7 * np.ptp(th)
    v = values["strain_gain_v_per_curvature"] * k + values["strain_offset_v"]
    assert np.max(np.abs(v - rec.strain)) < 1e-5 * np.ptp(rec.strain)
    # and none of it is the linear model's: each effect moves the prediction
    plain = model.simulate(model.base_values(), rec)
    assert np.max(np.abs(plain[1] - k)) > 0.05 * np.ptp(k)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_identify_recovers_the_hidden_effect(records, case, tmp_path):
    truth, fit, hold = records[case]
    effect, kind, seed = case
    # the Coulomb excite record through `auto`: the score test must find the effect itself
    auto = case == ("coulomb", "excite-500", 1)
    ident = _identify(fit, hold, kind, "auto" if auto else effect)
    assert not effect_failures(ident, truth, effect, kind), effect_failures(ident, truth, effect, kind)
    if auto:
        assert "coulomb_friction_nm" in ident.keys and not set(ident.keys) & {"tip_mass_kg", "gauge_position_m"}
    if kind_delay(truth, kind) >= 2:
        # more than the twin's period: said, with the replay's fix
        assert any("periods late" in w and "rtctl replay --delay" in w for w in ident.warnings), ident.warnings
    if kind == "closed-loop" and kind_delay(truth, kind):
        # released from a bent link: the late reading is the sensors' (the free response read late too)
        assert ident.delay_sensor_periods == 1
    # accepted (exit 0) only within the documented gate
    assert all(v <= GATE_NRMSE[c] for c, v in ident.holdout_nrmse.items() if c not in ident.unjudged)
    # the rig file written carries the fitted effect
    write_toml(ident, tmp_path / "fitted.toml")
    rig = load_rig(str(tmp_path / "fitted.rig.toml"))
    written = {"coulomb_friction_nm": rig.friction.coulomb_nm, "tip_mass_kg": rig.link.tip_mass,
               "gauge_position_m": rig.sensors.gauge.position_m, "gauge_lowpass_hz": rig.sensors.gauge.lowpass_hz}
    for k in EFFECT_RANGES[effect]:
        assert written[k] == ident.values[k]


@pytest.fixture(scope="module")
def coulomb_left_out(records, tmp_path_factory):
    """The Coulomb record fitted without the effect, through the command line."""
    truth, fit, hold = records[("coulomb", "excite-500", 1)]
    d = tmp_path_factory.mktemp("left-out")
    out, js = d / "fitted.toml", d / "fitted.json"
    return cli(["identify", str(fit), "--holdout", str(hold), "--config", "rotflex", "--out", str(out),
                "--json", str(js), "--quiet"]), out, json.loads(js.read_text())


def test_an_effect_left_out_of_the_fit_is_refused_not_reported(coulomb_left_out, capsys):
    code, out, data = coulomb_left_out
    assert code == 1
    assert any("coulomb" in r and "score test" in r for r in data["refused"]), data["refused"]
    assert out.read_text().startswith("refused_by_identify")


@pytest.mark.parametrize("case", (("tip_mass", "excite-1000", 2), ("gauge", "excite-500", 3)),
                         ids=lambda c: f"{c[0]}-{c[1]}")
def test_a_linear_effect_left_out_of_the_fit_is_refused(records, case):
    """The tip mass (1 kHz, no delay) and the gauge's position and low-pass (500 Hz, 2 periods late) in
    the record, not in the fit: refused, not reported with small errors.  The gauge is named by the
    score test; the tip mass is not (the plain fit moves EI, I and reads 0.8 period of delay into it)
    but its held-out strain NRMSE, 34 %, breaks the gate."""
    truth, fit, hold = records[case]
    ident = _identify(fit, hold, case[1], None)
    assert ident.refused, ident.warnings
    if case[0] == "gauge":
        assert any("gauge (gauge_position_m)" in r and "score test" in r for r in ident.refused), ident.refused
    else:
        assert any("held-out NRMSE strain_v" in r for r in ident.refused), ident.refused


def test_a_late_reading_is_the_models_sensor_periods(tmp_path):
    """The simulator's sensor delay on a record that starts bent (released from 1 cm): the model
    read `sensor_periods` = 1 late gives the record's noiseless gauge volts and its encoder θ; the
    command one period late instead does not (from rest the two are the same)."""
    rec = load_recording(record_sim({"strain_noise_v": 0.0, "sensor_delay": True}, tmp_path, 2.0, "multisine", 1,
                                    extra={"run.rate_hz": 500.0, "plant.initial_tip_m": 0.01}))
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    values = model.base_values()

    def volts(k):
        return values["strain_gain_v_per_curvature"] * k + values["strain_offset_v"]
    model.sensor_periods = 1
    th, k = model.simulate(values, rec, 0.0, 0.01)
    span = np.ptp(rec.strain)
    assert np.max(np.abs(volts(k) - rec.strain)) < 1e-5 * span
    q = 2 * np.pi / 4096
    assert np.max(np.abs(th - rec.theta)) <= q * (1 + 1e-9)          # the encoder's floor quantiser
    model.sensor_periods = 0
    _, k1 = model.simulate(values, rec, 1.0, 0.01)
    assert np.max(np.abs(volts(k1) - rec.strain)) > 0.01 * span


def test_an_asked_effect_the_record_cannot_show_ends_nonzero_with_the_reason(tmp_path, capsys):
    """A clean record (no tip mass): --fit-effects tip_mass cannot pin it (its standard error,
    or the edge of its box): exit 1, the reason on the last line."""
    truth = hidden_draw(2)
    fit = record_sim(truth, tmp_path / "fit", FIT_S, "multisine", 2, extra={"run.rate_hz": 500.0})
    hold = record_sim(truth, tmp_path / "hold", HOLD_S, "prbs", 3, extra={"run.rate_hz": 500.0})
    code = cli(["identify", str(fit), "--holdout", str(hold), "--config", "rotflex", "--out",
                str(tmp_path / "f.toml"), "--fit-effects", "tip_mass", "--quiet"])
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert code == 1 and "REFUSED" in last and "tip_mass_kg" in last, last


def test_fit_effects_names_are_checked(records, tmp_path, capsys):
    from sim_backend.identify_check import cli_error_line
    _, fit, _ = records[("coulomb", "excite-500", 1)]
    line = cli_error_line(capsys, ["identify", str(fit), "--config", "rotflex", "--out", str(tmp_path / "f.toml"),
                                   "--fit-effects", "backlashy"])
    assert "--fit-effects backlashy" in line and "coulomb" in line
