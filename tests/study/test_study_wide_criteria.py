"""#20 item 5's bounds as the named criteria set `wide` (rtctl.study.study.CRITERIA_SETS) and
the metric it needs, the fraction of ticks at the torque limit (rtctl.run.metrics)."""

import numpy as np
import pytest

from rtctl.run.metrics import TORQUE_LIMIT_KEY, compute_metrics, torque_limit_fraction
from rtctl.study.scenarios import Scenario, load_scenarios
from rtctl.study.study import (CRITERIA_SETS, LARGE_TIP_BOUNDS, SMALL_TIP_BOUNDS, RunOutcome, StudyResult,
                               checks_for, criteria, evaluate, margins, score, worst_of_seeds)

TD = 0.3


def test_fraction_at_the_limit_counts_the_clipped_ticks():
    """1000 ticks: 30 beyond +1 N m, 7 beyond -1 N m, 5 exactly at +-1 N m (the supervisor clips
    only u > lim or u < -lim, so those are not at the limit's clip): 37/1000."""
    t = np.arange(1000) * 1e-3
    tau = 0.4 * np.sin(2 * np.pi * t)
    tau[100:130] = 1.3
    tau[500:507] = -1.0000001
    tau[[200, 300, 400, 600, 700]] = [1.0, -1.0, 1.0, -1.0, 1.0]
    m = compute_metrics(t, TD * (1 - np.exp(-t / 0.1)), TD, 0 * t, tau, torque_limit_nm=1.0)
    assert m[TORQUE_LIMIT_KEY] == 37 / 1000
    assert torque_limit_fraction(tau, 0.5) == (30 + 7 + 5) / 1000
    assert TORQUE_LIMIT_KEY not in compute_metrics(t, 0 * t, TD, 0 * t, tau)      # no limit: not measured
    assert torque_limit_fraction(np.empty(0), 1.0) is None


def test_fraction_is_the_supervisors_saturated_ticks():
    """On a run the safety supervisor clips (a 0.05 N m limit, a 0.6 rad step): the metric
    from the record equals the supervisor's saturated_ticks over the ticks (`rtctl run`'s line)."""
    from rtctl.run.config import load_run_config
    from rtctl.run.metrics import metrics_from_ticks
    from rtctl.run.runner import run
    cfg = load_run_config("rotflex", {"run.duration_s": 0.4, "run.pace": "lockstep", "run.rt_priority": 0,
                                      "run.lock_memory": False, "telemetry.enabled": False, "run.theta_d": 0.6,
                                      "actuator.faults": "none", "safety.torque_limit_nm": 0.05})
    res = run(cfg, record_dir=None, telemetry=None, realtime_tuning=False)
    sup = res.summary["safety"]
    assert sup["saturated_ticks"] > 0
    got = metrics_from_ticks(res.columns, sup["torque_limit_nm"])[TORQUE_LIMIT_KEY]
    assert got == sup["saturated_ticks"] / res.summary["ticks"]


def wide(tip=0.0, **kw):
    return Scenario(name="w", initial_tip_m=tip, criteria="wide", **kw)


def ok_metrics(**kw):
    """Within every bound of `wide` but none of the study's (overshoot 30 %, peak 3 N m)."""
    m = {"settling_time_s": 1.2, "max_abs_tip_after_2p5s_m": 1.5e-3, TORQUE_LIMIT_KEY: 0.03,
         "overshoot_pct": 30.0, "steady_state_error_rad": 0.05, "max_abs_tip_after_1p5s_m": 9e-3,
         "peak_abs_torque_nm": 3.0}
    return {**m, **kw}


@pytest.mark.parametrize("tip", [0.0, 0.088])        # one set for every initial tip
def test_wide_bounds_as_the_issue_words_them(tip):
    s = wide(tip)
    assert evaluate(ok_metrics(), s) == (True, [])
    assert not evaluate(ok_metrics(), Scenario(name="s", initial_tip_m=tip))[0]     # the study's: fails
    eps = 1e-9
    # "settles (2 %) within 1.5 s": <= 1.5 s
    assert evaluate(ok_metrics(settling_time_s=1.5), s)[0]
    assert evaluate(ok_metrics(settling_time_s=1.5 + eps), s)[1] == ["settling_time_s 1.5 (need <= 1.5)"]
    assert not evaluate(ok_metrics(settling_time_s=None), s)[0]                     # never settled
    # "|z(L)| < 2 mm after 2.5 s": strictly below
    assert evaluate(ok_metrics(max_abs_tip_after_2p5s_m=2e-3 - eps), s)[0]
    assert evaluate(ok_metrics(max_abs_tip_after_2p5s_m=2e-3), s)[1] == [
        "max_abs_tip_after_2p5s_m 0.002 (need < 0.002)"]
    # "spends <= 5 % of ticks at the torque limit"
    assert evaluate(ok_metrics(**{TORQUE_LIMIT_KEY: 0.05}), s)[0]
    assert not evaluate(ok_metrics(**{TORQUE_LIMIT_KEY: 0.05 + eps}), s)[0]
    assert not evaluate({k: v for k, v in ok_metrics().items() if k != TORQUE_LIMIT_KEY}, s)[0]   # not measured
    # "completes without a trip"
    assert evaluate(ok_metrics(), s, "safety: tip_limit")[1] == ["stopped: safety: tip_limit"]


def test_wide_margins_and_score():
    s = wide()
    m = margins(ok_metrics(settling_time_s=0.75, max_abs_tip_after_2p5s_m=1e-3, **{TORQUE_LIMIT_KEY: 0.01}), s)
    assert m == pytest.approx({"settling_time_s": 0.5, "max_abs_tip_after_2p5s_m": 0.5, TORQUE_LIMIT_KEY: 0.8,
                               "completed": 1.0})
    assert margins(ok_metrics(), s, "safety: at_limit")["completed"] == -10.0
    outcomes = {"w": RunOutcome("w", "hiftc-tuned", ok_metrics(**{TORQUE_LIMIT_KEY: 0.06}), "completed", 0.0)}
    sc = score([s], outcomes)
    assert sc["binding_criterion"] == TORQUE_LIMIT_KEY and sc["margin"] == pytest.approx(1 - 0.06 / 0.05)
    assert sc["passes"] == 0


def test_study_set_is_unchanged():
    """The default set judges as before: the two tiers, then the scenario's torque limit."""
    assert CRITERIA_SETS and list(CRITERIA_SETS)[0] == "study"
    s, l = Scenario(name="s"), Scenario(name="l", initial_tip_m=0.088, torque_limit_nm=0.7)
    assert checks_for(s) == SMALL_TIP_BOUNDS + (("peak_abs_torque_nm", "<=", 1.0),)
    assert checks_for(l) == LARGE_TIP_BOUNDS + (("peak_abs_torque_nm", "<=", 0.7),)
    assert checks_for(Scenario(name="c", criteria="completion")) == ()
    c = criteria()
    assert c["name"] == "study" and c["all"]["peak_abs_torque_nm"]["bound"] == "scenario torque_limit_nm (default 1.0)"
    w = criteria("wide")
    assert w["all"][TORQUE_LIMIT_KEY] == {"op": "<=", "bound": 0.05} and "initial_tip_below_0.05m" not in w


def test_scenario_files_name_the_sets():
    from rtctl.core.errors import ConfigError
    from rtctl.study.scenarios import parse_scenarios
    env = load_scenarios("envelope-20")
    assert all(s.criteria == "study" and s.also_judged_by == ("wide",) for s in env)
    w = env[0].with_criteria("wide")
    assert w.criteria == "wide" and w.also_judged_by == ("study",)
    assert env[0].with_criteria("study") is env[0] and env[0].with_criteria(None) is env[0]
    assert load_scenarios("envelope-10")[0].also_judged_by == ()
    with pytest.raises(ConfigError, match="use one of study, completion, wide"):
        env[0].with_criteria("item5")
    with pytest.raises(ConfigError, match="criteria"):
        parse_scenarios({"scenario": [{"name": "x", "criteria": "item5"}]}, "f.toml")
    with pytest.raises(ConfigError, match="also_judged_by: unknown criteria set 'x'"):
        parse_scenarios({"scenario": [{"name": "x", "also_judged_by": ["x"]}]}, "f.toml")


def _outcome(name, seed, metrics, stop="completed"):
    return RunOutcome(name, "hiftc-tuned", metrics, stop, 1.0, seed=seed)


def test_a_set_beside_is_judged_on_its_own_worst_seed():
    """Seed 0 is the study's worst (the 1.5 s tip), seed 1 item 5's (7 % of ticks at the limit):
    under `wide` the scenario fails on seed 1, though the study's worst seed passes it."""
    s = Scenario(name="e", initial_tip_m=0.0, also_judged_by=("wide",), seeds=2)
    seed0 = ok_metrics(settling_time_s=0.5, overshoot_pct=1.0, steady_state_error_rad=1e-3,
                       max_abs_tip_after_1p5s_m=1.1e-3, peak_abs_torque_nm=0.9, **{TORQUE_LIMIT_KEY: 0.0})
    seed1 = {**seed0, "max_abs_tip_after_1p5s_m": 0.5e-3, TORQUE_LIMIT_KEY: 0.07}
    o = worst_of_seeds(s, [_outcome("e", 0, seed0), _outcome("e", 1, seed1)])
    assert o.seed == 0
    st = StudyResult([s], ("hiftc-tuned",), {("e", "hiftc-tuned"): o}, 1.0)
    (row,) = st.rows()
    assert not row["pass"] and row["seeds"][TORQUE_LIMIT_KEY] == [0.0, 0.07]
    assert row["also_judged_by"]["wide"] == {"pass": False, "worst_seed": 1,
                                             "failed": ["torque_limit_tick_fraction 0.07 (need <= 0.05)"]}
    w = st.worst_margin("hiftc-tuned", "wide")
    assert w["passes"] == 0 and w["runs"] == 1 and w["criterion"] == TORQUE_LIMIT_KEY
    assert w["margin"] == pytest.approx(1 - 0.07 / 0.05) and w["misses"] == {TORQUE_LIMIT_KEY: 1}
    assert st.judged_by() == {"study": 1} and st.also_judged_by() == ("wide",)


def test_compare_bad_criteria_is_one_line(tmp_path, capsys):
    from rtctl.cli.main import main
    f = tmp_path / "one.toml"
    f.write_text('[[scenario]]\nname = "one"\nduration_s = 0.2\nfaults = "none"\n')
    for cmd in (["compare", "--scenario", str(f), "--controller", "hiftc-tuned", "--jobs", "1", "--quiet"],
                ["tune", "--scenario", str(f), "--trials", "1"]):
        assert main([*cmd, "--criteria", "item5", "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("rtctl: error: --criteria: unknown criteria set 'item5'; "
                                                       "use one of study, completion, wide"), err


def test_compare_records_the_set_that_judged(tmp_path, capsys):
    """`--criteria wide`: table.json names it and the scenario's own set is reported beside; the
    console's last lines give the pass count under the judging set."""
    import json
    from rtctl.cli.main import main
    f = tmp_path / "one.toml"
    f.write_text('[[scenario]]\nname = "one"\nduration_s = 0.3\nfaults = "none"\nrate_hz = 500.0\n')
    out = tmp_path / "o"
    assert main(["compare", "--config", "rotflex", "--scenario", str(f), "--controller", "hiftc-tuned",
                 "--jobs", "1", "--quiet", "--figures", "off", "--criteria", "wide", "--out", str(out)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-4] == "  judged by wide (1):" and lines[-3].startswith("  hiftc-tuned  passes 0/1, worst margin")
    assert "misses: settling_time_s 1" in lines[-2] and "torque_limit_tick_fraction" in lines[-2]
    assert any(x.startswith("  hiftc-tuned  passes ") and "under study" in x for x in lines)
    data = json.loads((out / "table.json").read_text())
    assert data["judged_by"] == {"wide": 1} and data["criteria"]["name"] == "wide"
    assert set(data["criteria_sets"]) == {"wide", "study"}
    (row,) = data["results"]
    assert row["params"]["criteria"] == "wide" and row["params"]["also_judged_by"] == ["study"]
    assert 0.0 <= row["metrics"][TORQUE_LIMIT_KEY] <= 1.0
    assert "settling_time_s never" in " ".join(row["failed"])          # 0.3 s: a 2 % band not held yet
    assert data["also_judged_by"]["study"]["hiftc-tuned"]["runs"] == 1
