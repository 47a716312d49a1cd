"""`rtctl tune` cannot make things worse (#20): the config's own set is trial 0, and
best.toml is a better set only if it beats it on the objective and the held-out set."""

import json

import pytest

optuna = pytest.importorskip("optuna")
pytest.importorskip("pyarrow.parquet")

from rtctl.cli.main import main  # noqa: E402
from rtctl.run.config import load_run_config  # noqa: E402
from tests.study.test_study_tune import SCEN as TUNE_SCEN  # noqa: E402

# the tune tests' two scenarios, 2 s long: the tip criteria after 1.5 s are measured, so sets differ
SCEN = TUNE_SCEN.replace("duration_s = 1.0", "duration_s = 2.0")
assert SCEN != TUNE_SCEN
SPACE = 'beta2 = {low = 40.0, high = 160.0, log = true}\nalpha = {low = 1.0, high = 3.0}\n'
# alpha far above the shipped 2.15 and beta2 far below its 100.8: every set of it is worse
WORSE_SPACE = 'beta2 = {low = 40.0, high = 45.0, log = true}\nalpha = {low = 4.0, high = 5.0}\n'


def _tune(tmp_path, space, out, *extra):
    (tmp_path / "s.toml").write_text(SCEN)
    (tmp_path / "space.toml").write_text(space)
    return main(["tune", "--scenario", str(tmp_path / "s.toml"), "--space", str(tmp_path / "space.toml"),
                 "--trials", "3", "--batch", "2", "--jobs", "1", "--seed", "5", "--quiet", "--out", str(out),
                 *extra])


def test_trial_0_is_the_configs_own_set_and_a_better_set_is_written_as_best(tmp_path, capsys):
    out = tmp_path / "better"
    assert _tune(tmp_path, SPACE, out) == 0
    rep = json.loads((out / "report.json").read_text())
    own = rep["own_set"]
    from rtctl.control.hiftc_tuned import load_tuned_file
    shipped = load_tuned_file()                                 # presets/gains/tuned.toml: paper-sim's set
    assert own["number"] == 0 and own["params"] == {"beta2": shipped["beta2"], "alpha": shipped["alpha"]}
    assert own["margin"] == rep["reference"]["margin"]          # the same runs as the config unchanged
    assert rep["verdict"]["better"] and rep["best"]["margin"] > own["margin"]
    best = (out / "best.toml").read_text()
    assert "Use it at once" in best and "NOT BETTER" not in best
    cfg = load_run_config(str(out / "best.toml"))
    assert {k: cfg.controller.params[k] for k in ("beta2", "alpha")} == rep["best"]["params"]
    assert "NOT BETTER" not in capsys.readouterr().out


def test_no_better_set_leaves_the_configs_own_marked_and_exits_non_zero(tmp_path, capsys):
    out = tmp_path / "worse"
    assert _tune(tmp_path, WORSE_SPACE, out) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("rtctl tune: NOT BETTER: no trial beat the config's own set (trial 0")
    rep = json.loads((out / "report.json").read_text())
    assert rep["best"]["number"] == 0 and not rep["verdict"]["better"]
    best = (out / "best.toml").read_text()
    assert best.startswith("# rtctl tune: NOT BETTER") and "Use it at once" not in best
    cfg = load_run_config(str(out / "best.toml"))
    assert {k: cfg.controller.params[k] for k in ("beta2", "alpha")} == rep["own_set"]["params"]
    assert "NOT BETTER" in (out / "report.md").read_text()


def test_better_on_the_objective_but_worse_on_the_true_plant_is_not_better(tmp_path, capsys):
    out = tmp_path / "truth"
    assert _tune(tmp_path, SPACE, out, "--true-plant", "EI*=0.8") == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "NOT BETTER" in last and "true plant" in last
    rep = json.loads((out / "report.json").read_text())
    v = rep["validate"]
    assert v["true_plant"] == {"EI": {"scale": 0.8}} and v["set"].endswith("s.toml")
    assert rep["best"]["margin"] > rep["own_set"]["margin"]                  # better on the model...
    assert v["best"]["margin"] <= v["reference"]["margin"]                  # ...not on the true plant
    assert (out / "best.toml").read_text().startswith("# rtctl tune: NOT BETTER")


def test_the_objective_over_noise_seeds_is_compares_worst_margin(tmp_path, capsys):
    from rtctl.study.scenarios import load_scenarios
    from rtctl.study.study import run_study, study_config
    out = tmp_path / "seeds"
    _tune(tmp_path, SPACE, out, "--trials", "1", "--seeds", "2", "--config", "rotflex")
    rep = json.loads((out / "report.json").read_text())
    assert rep["best"]["number"] == 0                       # one trial: the config's own set
    scen = [s.with_seeds(2) for s in load_scenarios(str(tmp_path / "s.toml"))]
    st = run_study(scen, ("hiftc-tuned",), jobs=1, config=study_config("rotflex"))
    assert rep["best"]["margin"] == st.worst_margin("hiftc-tuned")["margin"]
    assert all(len(st.outcomes[(s.name, "hiftc-tuned")].seed_runs) == 2 for s in scen)
    capsys.readouterr()


def _result(best, own, validate=None):
    import types
    return types.SimpleNamespace(best=best, own=own, validate=validate, reference=None)


def test_a_higher_worst_margin_that_passes_fewer_runs_is_not_better():
    # seen on an identified rig: trial 22 raised the worst margin (-0.444 vs -10) and passed 11 of 36
    # where the config's own set passed 21 -- written as best.toml before this guard
    from rtctl.study.tune import verdict
    own = {"number": 0, "margin": -10.0, "passes": 21}
    best = {"number": 22, "margin": -0.444, "attrs": {"passes": 11}}
    v = verdict(_result(best, own))
    assert not v["better"] and "passes 11 runs against the config's own 21" in v["why"]
    assert verdict(_result({**best, "attrs": {"passes": 21}}, own))["better"]      # as many: better
    val = {"set": "held.toml", "best": {"margin": 0.1, "passes": 3}, "reference": {"margin": 0.0, "passes": 4}}
    v = verdict(_result({**best, "attrs": {"passes": 30}}, own, val))
    assert not v["better"] and "held.toml" in v["why"] and "passes 3 runs against the config's own 4" in v["why"]


def test_a_config_value_a_log_range_cannot_hold_is_one_error_line(tmp_path, capsys):
    # trial 0 is the config's own set; paper-sim's tuned set has h_min = 0: not on a log scale
    space = 'h_min = {low = 1e-3, high = 1.0, log = true}\n'
    assert _tune(tmp_path, space, tmp_path / "log0") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rtctl: error: the config's own h_min = 0 cannot be a trial")
    assert "log = false" in err[0]
