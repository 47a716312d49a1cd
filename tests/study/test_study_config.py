"""`rtctl compare --config`: the study on any run config, scenario keys on top."""

import dataclasses
import json
import math

import pytest

from rtctl.control.gains import nominal_params
from rtctl.rig import load_rig

from rtctl.cli.main import main
from rtctl.run.config import load_run_config
from rtctl.core.errors import ConfigError
from rtctl.run.metrics import metrics_from_ticks
from rtctl.study.scenarios import load_scenarios
from rtctl.study.study import run_config, run_study, study_config
from rtctl.study.true_plant import pin_gauge_view

SCEN = '''
[[scenario]]
name = "rig"
duration_s = 1.0
rate_hz = 500.0
theta_d = 0.2
initial_tip_m = 0.03
hysteresis = true
bouc_wen = {mu1 = 0.25, mu2 = 0.35}
faults = "none"
plant = { EI = 0.15, c = 0.05 }
'''


@pytest.fixture(scope="module")
def scen(tmp_path_factory):
    f = tmp_path_factory.mktemp("cfg") / "s.toml"
    f.write_text(SCEN)
    return load_scenarios(str(f))


def test_config_keeps_its_plant_estimator_safety_and_gains_under_the_scenario(scen):
    (s,) = scen
    cfg = run_config(s, "hiftc-tuned", None, {"beta2": 40.0}, study_config("rotflex"))
    rot = load_run_config("rotflex")
    opts = cfg.plant.options
    # the config's rig realism ...
    assert cfg.rig == rot.rig == "rotflex" and opts["rig"] == rot.plant.options["rig"]
    # (the gauge's calibration pinned to what the config's simulator reports: rotflex's gauge)
    gauge = load_rig("rotflex").sensors.gauge
    assert cfg.estimator == dataclasses.replace(rot.estimator, curvature_per_volt=1.0 / gauge.v_per_curvature,
                                                offset_v=gauge.offset_v, tip_per_curvature=load_rig("rotflex").link.L ** 2 / 3.0)
    assert (cfg.safety.theta_min, cfg.safety.tip_limit_m) == (rot.safety.theta_min, rot.safety.tip_limit_m)
    # ... with the scenario's keys on top
    assert (opts["initial_tip_m"], opts["EI"], opts["c"]) == (0.03, 0.15, 0.05)
    assert (cfg.run.rate_hz, cfg.run.theta_d, cfg.run.duration_s, cfg.run.pace) == (500.0, 0.2, 1.0, "lockstep")
    assert cfg.actuator.faults == "none" and cfg.actuator.bouc_wen["mu2"] == 0.35
    # the config's gains, --param on top key by key; another controller gets none of them
    assert cfg.controller.params == {**rot.controller.params, "beta2": 40.0}
    assert run_config(s, "pdc", None, None, study_config("rotflex")).controller.params == {}


def test_compare_config_runs_what_an_independent_run_config_runs(scen, tmp_path):
    """The study's number for (scenario, rotflex) equals a run of the same config
    written by hand through load_run_config, on the true theta (not the encoder's)."""
    from rtctl.run.runner import run
    (s,) = scen
    st = run_study(scen, ("hiftc-tuned",), jobs=1, config=study_config("rotflex"))
    got = st.outcomes[("rig", "hiftc-tuned")]
    by_hand = load_run_config("rotflex", {
        "run.duration_s": 1.0, "run.rate_hz": 500.0, "run.theta_d": 0.2, "run.pace": "lockstep",
        "run.rt_priority": 0, "run.lock_memory": False, "telemetry.enabled": False,
        "plant.initial_tip_m": 0.03, "plant.EI": 0.15, "plant.c": 0.05, "actuator.faults": "none",
        "actuator.bouc_wen": {"mu1": 0.25, "mu2": 0.35, "beta": 1.0, "n": 1.2, "chi": 0.8}})
    res = run(by_hand, record_dir=None, telemetry=None, realtime_tuning=False)
    assert got.stop_reason == res.stop_reason == "completed"
    assert got.metrics == metrics_from_ticks(res.columns, res.summary["safety"]["torque_limit_nm"])   # + at the limit
    cols = res.columns
    assert not all(cols["theta"] == cols["true_theta"])     # 4096-count encoder: metrics use the truth
    plain = run_study(scen, ("hiftc-tuned",), jobs=1).outcomes[("rig", "hiftc-tuned")]
    assert plain.metrics != got.metrics                      # the paper plant is another plant


def test_cli_records_the_resolved_config(scen, tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    out = tmp_path / "out"
    rc = main(["compare", "--config", "rotflex", "--scenario", str(f), "--controller", "hiftc-tuned",
               "--out", str(out), "--param", "hiftc-tuned.alpha=0.5", "--jobs", "1", "--figures", "off"])
    assert rc in (0, 1)
    data = json.loads((out / "table.json").read_text())
    rec = data["config"]
    assert rec["source"] == "preset:rotflex" and rec["given"] is True
    want = {k: v for k, v in load_run_config("rotflex").to_dict().items() if k != "source"}
    pin_gauge_view(want)
    assert rec["resolved"] == want
    assert rec["resolved"]["rig"] == "rotflex" and rec["resolved"]["plant"]["rig"] == "rotflex"
    assert "config preset:rotflex" in capsys.readouterr().out


def test_non_sim_config_is_one_line(capsys):
    with pytest.raises(ConfigError, match=r"plant is 'quanser'.*simulator"):
        study_config("qube-servo3")
    assert main(["compare", "--config", "nope-preset"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown preset" in err


def test_default_study_is_the_paper_sim_config():
    b = study_config(None)
    assert b.source == "preset:paper-sim" and not b.given
    (s,) = load_scenarios("paper")
    cfg = run_config(s, "hiftc-tuned")
    # no gains of its own: only the rig's link as the controller's nominal model
    assert cfg.plant.options["rig"] == "paper"
    assert cfg.controller.params == nominal_params("hiftc-tuned", load_rig("paper").link)
    assert cfg.run.theta_d == pytest.approx(math.pi / 12)
