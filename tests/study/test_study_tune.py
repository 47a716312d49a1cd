"""`rtctl tune`: the objective, resume without re-evaluation, the outputs, and
one line for each bad input."""

import json
import math

import pytest

optuna = pytest.importorskip("optuna")
pq = pytest.importorskip("pyarrow.parquet")

from rtctl.cli.main import main  # noqa: E402
from rtctl.core.errors import ConfigError  # noqa: E402
from rtctl.study.scenarios import Scenario, load_scenarios  # noqa: E402
from rtctl.study.study import WORST_MARGIN, RunOutcome, margins  # noqa: E402
from rtctl.study.tune import score  # noqa: E402

SCEN = '''
[defaults]
duration_s = 1.0
rate_hz = 500.0
faults = "none"
[[scenario]]
name = "u1"
[[scenario]]
name = "u2"
initial_tip_m = 0.01
'''
SPACE = '''
beta2 = {low = 40.0, high = 160.0, log = true}
alpha = {low = 1.0, high = 3.0}
'''


@pytest.fixture
def files(tmp_path):
    (tmp_path / "s.toml").write_text(SCEN)
    (tmp_path / "space.toml").write_text(SPACE)
    return tmp_path / "s.toml", tmp_path / "space.toml"


def test_margins_are_one_minus_value_over_bound():
    s = Scenario(name="m", initial_tip_m=0.0, torque_limit_nm=0.5)
    met = {"settling_time_s": 0.35, "steady_state_error_rad": 0.0, "overshoot_pct": 3.0,
           "max_abs_tip_after_1p5s_m": None, "peak_abs_torque_nm": 0.125}
    m = margins(met, s)
    assert m["settling_time_s"] == pytest.approx(0.5)                # 1 - 0.35/0.7
    assert m["steady_state_error_rad"] == 1.0
    assert m["overshoot_pct"] == pytest.approx(-0.5)                 # 1 - 3/2: missed by half
    assert m["max_abs_tip_after_1p5s_m"] == WORST_MARGIN             # never measured
    assert m["peak_abs_torque_nm"] == pytest.approx(0.75)            # the scenario's own limit
    assert m["completed"] == 1.0
    assert margins({**met, "overshoot_pct": 1e6}, s)["overshoot_pct"] == WORST_MARGIN   # clipped
    assert margins(met, s, "trip: tip_limit")["completed"] == WORST_MARGIN


def test_score_is_the_minimum_and_names_where_it_binds():
    a, b = Scenario(name="a"), Scenario(name="b", initial_tip_m=0.088)
    good = {"settling_time_s": 0.07, "steady_state_error_rad": 3e-4, "overshoot_pct": 0.2,
            "max_abs_tip_after_1p5s_m": 5e-4, "max_abs_tip_after_2p5s_m": 1e-4, "peak_abs_torque_nm": 0.1}
    ob = {**good, "max_abs_tip_after_1p5s_m": 1.5e-3}               # 88 mm bound 2 mm: margin 0.25
    sc = score([a, b], {"a": RunOutcome("a", "x", good, "completed", 0.0),
                        "b": RunOutcome("b", "x", ob, "completed", 0.0)})
    assert sc["margin"] == pytest.approx(0.25)
    assert (sc["binding_criterion"], sc["binding_scenario"]) == ("max_abs_tip_after_1p5s_m", "b")
    assert sc["criteria"]["settling_time_s"]["margin"] == pytest.approx(0.9)    # 1 - 0.07/0.7 on a
    assert sc["passes"] == 2
    assert sc["worst_values"]["max_abs_tip_after_1p5s_m"] == 1.5e-3
    tripped = score([a], {"a": RunOutcome("a", "x", good, "trip: theta_limit", 0.0)})
    assert tripped["margin"] == WORST_MARGIN and tripped["binding_criterion"] == "completed"


def _tune(files, out, *extra):
    s, sp = files
    return main(["tune", "--scenario", str(s), "--space", str(sp), "--jobs", "1", "--batch", "2",
                 "--seed", "5", "--out", str(out), *extra])


def test_resume_evaluates_only_the_new_trials_and_outputs_are_usable(files, tmp_path, capsys):
    from rtctl.run.config import load_run_config
    from rtctl.study.study import run_study, study_config
    out = tmp_path / "out"
    assert _tune(files, out, "--trials", "3") in (0, 1)
    first = pq.read_table(out / "trials.parquet").to_pydict()
    assert first["state"] == ["COMPLETE"] * 3
    # a crash in the middle of a trial: it stays RUNNING in the journal
    from rtctl.study.tune import open_storage
    st = optuna.load_study(study_name=json.loads((out / "report.json").read_text())["study_name"],
                           storage=open_storage(out / "study.journal"))
    crashed = st.ask({"beta2": optuna.distributions.FloatDistribution(40.0, 160.0, log=True),
                      "alpha": optuna.distributions.FloatDistribution(1.0, 3.0)})
    assert _tune(files, out, "--trials", "6", "--resume") in (0, 1)
    rep = json.loads((out / "report.json").read_text())
    t = pq.read_table(out / "trials.parquet").to_pydict()
    done = [i for i, s in enumerate(t["state"]) if s == "COMPLETE"]
    assert rep["trials_complete"] == 6 and rep["trials_run_now"] <= 3
    for k in ("param.beta2", "param.alpha", "margin"):          # the first three are untouched
        assert t[k][:3] == first[k]
    assert t["state"][crashed.number] == "FAIL"
    redo = [i for i in done if t["param.beta2"][i] == crashed.params["beta2"]]
    assert len(redo) == 1                                       # the crashed set, evaluated once
    evaluated = [(t["param.beta2"][i], t["param.alpha"][i]) for i in done if t["same_as_trial"][i] is None]
    assert len(evaluated) == len(set(evaluated))                # nothing evaluated twice
    # best.toml is a run config: compare --config best.toml scores what the tune said
    cfg = load_run_config(str(out / "best.toml"))
    assert cfg.controller.name == "hiftc-tuned"
    assert {k: cfg.controller.params[k] for k in ("beta2", "alpha")} == rep["best"]["params"]
    scen = load_scenarios(str(files[0]))
    st2 = run_study(scen, ("hiftc-tuned",), jobs=1, config=study_config(str(out / "best.toml")))
    again = score(scen, {s.name: st2.outcomes[(s.name, "hiftc-tuned")] for s in scen})
    assert again["margin"] == rep["best"]["margin"]
    md = (out / "report.md").read_text()
    assert f"worst margin **{rep['best']['margin']:+.4f}**" in md and "## Top trials" in md
    for f in ("history.png", "slice.png"):
        assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    capsys.readouterr()


def test_ctrl_c_keeps_finished_trials_and_resume_evaluates_each_set_once(files, tmp_path, monkeypatch, capsys):
    import rtctl.study.study
    real = rtctl.study.study.run_one
    evaluated = []                       # (params) of every trial run that really ran

    def counting(job, stop_at=[7]):
        if job[4]:                       # a trial's run (the reference set has no params)
            if len(evaluated) + 1 == stop_at[0]:
                stop_at[0] = -1
                raise KeyboardInterrupt  # Ctrl-C during the 4th trial's first run
            evaluated.append(tuple(sorted(job[4].items())))
        return real(job)

    monkeypatch.setattr(rtctl.study.study, "run_one", counting)
    out = tmp_path / "c"
    assert _tune(files, out, "--trials", "5") == 130
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted"] and rep["trials_complete"] == 3      # trial 2 finished with trial 3 in flight
    assert _tune(files, out, "--trials", "5", "--resume") in (0, 1)
    t = pq.read_table(out / "trials.parquet").to_pydict()
    assert t["state"].count("COMPLETE") == 5 and t["state"][3] == "FAIL"
    assert (t["param.beta2"][4], t["param.alpha"][4]) == (t["param.beta2"][3], t["param.alpha"][3])
    assert len(evaluated) == 5 * 2 and len(set(evaluated)) == 5     # 5 sets x 2 scenarios, each once
    capsys.readouterr()


def test_validate_is_reported(files, tmp_path):
    out = tmp_path / "v"
    assert _tune(files, out, "--trials", "2", "--validate", str(files[0])) in (0, 1)
    rep = json.loads((out / "report.json").read_text())
    assert rep["validate"]["set"] == str(files[0])
    assert rep["validate"]["best"]["margin"] == rep["best"]["margin"]       # the same set: the same runs
    assert rep["validate"]["reference"]["margin"] == rep["reference"]["margin"]
    assert "Held-out set" in (out / "report.md").read_text()


@pytest.mark.parametrize("space,extra,needle", [
    ("gain_x = {low = 1.0, high = 2.0}\n", [], "unknown key 'gain_x'"),
    ("beta2 = {low = 50.0, high = 50.0}\n", [], "low = 50 must be below high = 50"),
    ("beta2 = {low = 10.0, high = 5.0}\n", [], "must be below"),
    ("beta2 = {low = 0.0, high = 5.0, log = true}\n", [], "log = true needs low > 0"),
    ("\"estimator.kalman.mode_nois\" = {low = 1e-9, high = 1e-7, log = true}\n", [],
     "unknown key 'estimator.kalman.mode_nois' for the run config"),
    ("\"estimator.kalman.mode_noise\" = {low = -1.0, high = 1.0}\n", [],
     "estimator.kalman.mode_noise = -1 is not accepted by the run config"),
    (SPACE, ["--trials", "0"], "--trials = 0"),
    (SPACE, ["--scenario", "no-such-set"], "unknown scenario 'no-such-set'"),
    (SPACE, ["--cluster", "tcp://127.0.0.1:1"], "cannot reach the Dask scheduler"),
    (SPACE, ["--cluster", "local:0"], "local:N with N >= 1"),
])
def test_bad_input_is_one_line(files, tmp_path, capsys, monkeypatch, space, extra, needle):
    import rtctl.study.executor
    monkeypatch.setattr(rtctl.study.executor, "CONNECT_TIMEOUT_S", 1.0)
    sp = tmp_path / "bad_space.toml"
    sp.write_text(space)
    args = ["tune", "--scenario", str(files[0]), "--space", str(sp), "--out", str(tmp_path / "o"), *extra]
    if "--trials" not in extra:
        args += ["--trials", "1"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rtctl: error: ") and needle in err, err


def test_storage_of_another_study_is_refused(files, tmp_path, capsys):
    out = tmp_path / "a"
    assert _tune(files, out, "--trials", "1") in (0, 1)
    capsys.readouterr()
    s, sp = files
    rc = main(["tune", "--scenario", str(s), "--space", str(sp), "--jobs", "1", "--seed", "6", "--trials", "1",
               "--storage", str(out / "study.journal"), "--out", str(tmp_path / "b"), "--resume"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds another study" in err
    assert _tune(files, out, "--trials", "1") == 2                  # the same study, without --resume
    assert "pass --resume" in capsys.readouterr().err


def test_completion_scenarios_are_judged_on_completing_alone():
    from rtctl.study.study import evaluate
    s = load_scenarios_text(SCEN.replace('name = "u2"', 'name = "u2"\ncriteria = "completion"'))[1]
    awful = {"settling_time_s": None, "steady_state_error_rad": 1.0, "overshoot_pct": 80.0,
             "max_abs_tip_after_1p5s_m": 0.05, "max_abs_tip_after_2p5s_m": 0.05, "peak_abs_torque_nm": 9.0}
    assert s.criteria == "completion" and margins(awful, s) == {"completed": 1.0}
    assert evaluate(awful, s) == (True, [])
    assert margins(awful, s, "trip: tip_limit") == {"completed": WORST_MARGIN}
    assert evaluate(awful, s, "trip: tip_limit")[0] is False
    assert score([s], {"u2": RunOutcome("u2", "x", awful, "trip: tip_limit", 0.0)})["margin"] == WORST_MARGIN
    from rtctl.core.errors import ConfigError
    with pytest.raises(ConfigError, match="criteria = 'tip' is not allowed; use one of 'study', 'completion'"):
        load_scenarios_text(SCEN.replace('name = "u2"', 'name = "u2"\ncriteria = "tip"'))


def load_scenarios_text(text):
    import tomllib
    from rtctl.study.scenarios import parse_scenarios
    return parse_scenarios(tomllib.loads(text), "s.toml")


def test_rotflex_config_tunes_mechanically(tmp_path):
    (tmp_path / "s.toml").write_text(SCEN)
    out = tmp_path / "r"
    assert main(["tune", "--config", "rotflex", "--scenario", str(tmp_path / "s.toml"), "--trials", "2",
                 "--jobs", "1", "--out", str(out)]) in (0, 1)
    best = (out / "best.toml").read_text()
    assert 'extends = "rotflex"' in best
    from rtctl.run.config import load_run_config
    cfg = load_run_config(str(out / "best.toml"))
    assert cfg.rig == "rotflex" and cfg.plant.options["rig"] == "rotflex"   # the rig plant, kept
    assert cfg.controller.params["EI_nom"] == 0.16628                 # the preset's params under the tuned ones
    rep = json.loads((out / "report.json").read_text())
    assert set(rep["best"]["params"]) == {"beta2", "alpha", "strain_gain", "strain_corner_rad_s",
                                          "integral_rate", "reference_time_s"}
    assert math.isfinite(rep["best"]["margin"])


def test_estimator_keys_are_searched_with_the_gains_and_written_to_their_table(tmp_path):
    """A space key spelled estimator.* is a run-config key: it reaches the runs and
    best.toml writes it under [estimator.kalman], where the config loader finds it."""
    (tmp_path / "s.toml").write_text(SCEN)
    (tmp_path / "sp.toml").write_text('beta2 = {low = 60.0, high = 110.0, log = true}\n'
                                      '"estimator.kalman.mode_noise" = {low = 1e-9, high = 1e-7, log = true}\n')
    out = tmp_path / "e"
    assert main(["tune", "--config", "rotflex", "--scenario", str(tmp_path / "s.toml"), "--space",
                 str(tmp_path / "sp.toml"), "--trials", "2", "--batch", "2", "--jobs", "1", "--seed", "3",
                 "--out", str(out)]) in (0, 1)
    rep = json.loads((out / "report.json").read_text())
    best = rep["best"]["params"]
    assert set(best) == {"beta2", "estimator.kalman.mode_noise"}
    from rtctl.run.config import load_run_config
    cfg = load_run_config(str(out / "best.toml"))
    assert cfg.estimator.kalman.mode_noise == best["estimator.kalman.mode_noise"]
    assert cfg.controller.params["beta2"] == best["beta2"]
    assert cfg.estimator.kalman.strain_noise_v == 0.002                # the preset's other keys kept
    tr = pq.read_table(out / "trials.parquet").to_pydict()
    assert len(set(tr["param.estimator.kalman.mode_noise"])) == 2
    from rtctl.study.study import run_config, study_config            # what a trial's runs were given
    run = run_config(load_scenarios_text(SCEN)[0], "hiftc-tuned", None,
                     {"estimator.kalman.mode_noise": 2.5e-8, "beta2": 70.0}, study_config("rotflex"))
    assert run.estimator.kalman.mode_noise == 2.5e-8 and run.controller.params["beta2"] == 70.0


def test_mean_clipped_is_the_mean_of_each_runs_worst_margin_clipped_to_one():
    a, b, c = Scenario(name="a"), Scenario(name="b", initial_tip_m=0.088), Scenario(name="c")
    good = {"settling_time_s": 0.07, "steady_state_error_rad": 3e-4, "overshoot_pct": 0.2,
            "max_abs_tip_after_1p5s_m": 5e-4, "max_abs_tip_after_2p5s_m": 1e-4, "peak_abs_torque_nm": 0.1}
    ob = {**good, "max_abs_tip_after_1p5s_m": 1.5e-3}               # 88 mm bound 2 mm: margin 0.25
    outs = {"a": RunOutcome("a", "x", good, "completed", 0.0), "b": RunOutcome("b", "x", ob, "completed", 0.0),
            "c": RunOutcome("c", "x", good, "trip: theta_limit", 0.0)}
    worst, mean = score([a, b, c], outs), score([a, b, c], outs, "mean-clipped")
    assert worst["value"] == worst["margin"] == WORST_MARGIN        # the default: unchanged
    m = worst["scenario_margins"]
    assert m["c"] == WORST_MARGIN and m["b"] == pytest.approx(0.25)
    assert mean["value"] == mean["mean_clipped"] == pytest.approx((m["a"] + 0.25 - 1.0) / 3)   # the trip: -1
    assert {k: v for k, v in mean.items() if k not in ("value", "objective")} == \
        {k: v for k, v in worst.items() if k not in ("value", "objective")}
    with pytest.raises(ConfigError, match="objective 'mean'"):
        score([a], outs, "mean")


def test_objective_mean_clipped_tunes_on_it_and_keeps_the_guard(files, tmp_path, capsys):
    out = tmp_path / "mean"
    assert _tune(files, out, "--trials", "3", "--objective", "mean-clipped", "--quiet") in (0, 1)
    rep = json.loads((out / "report.json").read_text())
    assert rep["objective"] == "mean-clipped"
    t = pq.read_table(out / "trials.parquet").to_pylist()
    assert len(t) == 3
    for r in t:                       # each trial's value: the mean of its runs' margins, clipped
        runs = [r["scenario_margin.u1"], r["scenario_margin.u2"]]
        assert r["margin"] == pytest.approx(sum(min(max(m, -1.0), 1.0) for m in runs) / 2)
        assert r["worst_margin"] == min(runs)
    own, best = rep["own_set"], rep["best"]
    assert own["number"] == 0 and best["margin"] >= own["margin"]
    assert rep["reference"]["value"] == own["margin"]           # the config's set, judged the same way
    assert rep["verdict"]["better"] == (best["number"] != 0)
    assert "mean clipped margin" in capsys.readouterr().out
    # another objective is another study: its storage is refused, naming the part
    s, sp = files
    code = main(["tune", "--scenario", str(s), "--space", str(sp), "--jobs", "1", "--batch", "2", "--seed", "5",
                 "--trials", "3", "--quiet", "--out", str(out), "--resume"])
    assert code == 2 and "objective" in capsys.readouterr().err


def test_enqueue_evaluates_a_configs_set_after_trial_0(files, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('extends = "paper-sim"\n[controller.params]\nbeta2 = 90.0\nalpha = 1.5\n')
    out = tmp_path / "enq"
    _tune(files, out, "--trials", "2", "--enqueue", str(cfg), "--quiet")
    t = pq.read_table(out / "trials.parquet").to_pylist()
    assert (t[1]["param.beta2"], t[1]["param.alpha"]) == (90.0, 1.5)
