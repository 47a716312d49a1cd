"""The true plant of a study apart from the config (#20): --true-plant, relative plant keys."""

from pathlib import Path

import pytest

from rtctl.core.errors import ConfigError
from rtctl.rig import load_rig
from rtctl.cli.commands.options import true_plant as parse
from rtctl.study.scenarios import Scenario, load_scenarios
from rtctl.study.study import run_config, run_study, study_config

RIG = Path(__file__).resolve().parents[2] / "docs" / "rig"


def test_parse_key_values_and_the_scale_shorthand():
    assert parse("EI*=0.9, c={scale=1.1},hub_friction_nm_s=0.002") == {
        "EI": {"scale": 0.9}, "c": {"scale": 1.1}, "hub_friction_nm_s": 0.002}


def test_parse_a_file_with_a_plant_table(tmp_path):
    f = tmp_path / "truth.toml"
    f.write_text("[plant]\nEI = { scale = 0.85 }\ncoulomb_friction_nm = 0.004\n")
    assert parse(str(f)) == {"EI": {"scale": 0.85}, "coulomb_friction_nm": 0.004}


@pytest.mark.parametrize("spec,needle", [("EI", "KEY=VALUE"), ("FOO=1", "FOO"), ("EI=-1", "EI"),
                                         ("EI={mul=2}", "scale"), ("initial_theta*=2", "relative")])
def test_bad_true_plant_is_one_line(spec, needle):
    with pytest.raises(ConfigError) as ei:
        parse(spec)
    assert needle in str(ei.value) and "\n" not in str(ei.value)


def test_relative_keys_scale_the_config_and_the_true_plant_is_the_simulators_only():
    rig = load_rig("rotflex")
    cfg = study_config("rotflex", truth={"EI": {"scale": 0.9}, "hub_friction_nm_s": {"scale": 1.3},
                                         "strain_gain_v_per_curvature": {"scale": 1.05}})
    p = cfg.data["plant"]
    assert p["EI"] == rig.link.EI * 0.9
    assert p["hub_friction_nm_s"] == rig.friction.hub_viscous_nm_s * 1.3
    assert p["strain_gain_v_per_curvature"] == rig.sensors.gauge.v_per_curvature * 1.05
    own = study_config("rotflex")
    assert cfg.data["controller"] == own.data["controller"] and cfg.data["estimator"] == own.data["estimator"]
    # a scenario's relative key is relative to the true plant under it
    s = Scenario(name="s", plant={"EI": {"scale": 1.1}, "c": 0.05})
    rc = run_config(s, "hiftc-tuned", base=cfg)
    assert rc.plant.options["EI"] == rig.link.EI * 0.9 * 1.1 and rc.plant.options["c"] == 0.05


def test_the_estimator_keeps_the_configs_gauge_calibration():
    """A true gauge 5 % off and 20 mV off its zero is an error the estimator is not told: its
    calibration is the config's plant's (what the simulator of the config reports), in the
    study's config and in every run built on it, scenario layers included."""
    own = study_config("rotflex")
    e = own.data["estimator"]
    gauge = load_rig("rotflex").sensors.gauge
    assert e["curvature_per_volt"] == pytest.approx(1.0 / gauge.v_per_curvature, rel=1e-15)
    assert e["offset_v"] == gauge.offset_v
    truth = {"strain_gain_v_per_curvature": {"scale": 1.05}, "strain_offset_v": {"add": 0.02}}
    cfg = study_config("rotflex", truth=truth)
    assert cfg.data["estimator"] == e
    s = Scenario(name="s", plant={"strain_gain_v_per_curvature": {"scale": 0.9}})
    rc = run_config(s, "hiftc-tuned", base=cfg)
    assert rc.plant.options["strain_gain_v_per_curvature"] == pytest.approx(gauge.v_per_curvature * 1.05 * 0.9)
    assert rc.plant.options["strain_offset_v"] == pytest.approx(gauge.offset_v + 0.02)
    assert (rc.estimator.curvature_per_volt, rc.estimator.offset_v) == (e["curvature_per_volt"], e["offset_v"])
    # what a config sets itself is its own
    mine = study_config("rotflex", {"estimator.offset_v": 0.003}, truth)
    assert mine.data["estimator"]["offset_v"] == 0.003
    assert mine.data["estimator"]["curvature_per_volt"] == e["curvature_per_volt"]


def test_stress_and_mismatch_are_relative():
    stress = {s.name: s for s in load_scenarios("stress")}
    assert stress["stress-EI-0.85"].plant == {"EI": {"scale": 0.85}}
    # docs/rig's mismatch and tuning sets: on rotflex, the floats they had as absolute values
    was = {"EI": (0.1995366990385048, 0.13302446602566986), "I": (0.0025199999999999997, 0.00168),
           "c": (0.07719770396506088, 0.05146513597670726)}
    cfg = study_config("rotflex")
    for name in ("mismatch.toml", "rotflex-tune.toml"):
        got = {}
        for s in load_scenarios(str(RIG / name)):
            for k, v in run_config(s, "hiftc-tuned", base=cfg).plant.options.items():
                if k in was:
                    got.setdefault(k, set()).add(v)
        assert got == {k: set(v) for k, v in was.items()}


def test_a_scenario_plant_the_simulator_refuses_is_one_line_before_any_run():
    s = Scenario(name="s", plant={"EI": {"scale": -1.0}}, duration_s=0.01)
    with pytest.raises(ConfigError) as ei:
        run_study([s], ("hiftc-tuned",), config=study_config("rotflex"), jobs=1)
    assert "scenario s" in str(ei.value) and "EI" in str(ei.value)


def test_compare_true_plant_is_recorded_and_a_bad_one_is_one_line(tmp_path, capsys):
    import json
    from rtctl.cli.main import main
    f = tmp_path / "one.toml"
    f.write_text('[[scenario]]\nname = "one"\nduration_s = 0.2\nfaults = "none"\n')
    common = ["compare", "--config", "rotflex", "--scenario", str(f), "--controller", "hiftc-tuned", "--jobs", "1",
              "--figures", "off", "--quiet"]
    assert main([*common, "--true-plant", "EI*=0.9,FOO=1", "--out", str(tmp_path / "bad")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error: --true-plant") and "FOO" in err and err.count("\n") == 1
    main([*common, "--true-plant", "EI*=0.9", "--out", str(tmp_path / "ok")])
    cfg = json.loads((tmp_path / "ok" / "table.json").read_text())["config"]
    assert cfg["true_plant"] == {"EI": {"scale": 0.9}}
    assert cfg["resolved"]["plant"]["EI"] == load_rig("rotflex").link.EI * 0.9
