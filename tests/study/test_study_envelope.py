"""Operating envelopes (#20): [[envelope]] draws, the shipped envelopes, noise seeds."""

import pytest

from rtctl.core.errors import ConfigError
from rtctl.study.scenarios import load_scenarios, parse_scenarios
from rtctl.study.study import check_plants, run_one, run_study, study_config

TINY = {"envelope": [{
    "name": "e", "n": 8, "seed": 3, "fault_free": 0.5, "duration_s": 0.3,
    "theta_d": {"low": -0.8, "high": 0.8, "min_abs": 0.1}, "initial_tip_m": {"low": -0.088, "high": 0.088},
    "mu": {"low": 0.2, "high": 0.4}, "rate_hz": {"choices": [500.0, 1000.0]},
    "faults": {"sigma": {"low": 0.5, "high": 1.0}, "bias": {"low": -0.1, "high": 0.1}, "rate": 1.0,
               "duration": {"low": 0.2, "high": 1.0}},
    "plant": {"EI": {"scale": {"low": 0.9, "high": 1.1}}}}]}


def test_an_envelope_draws_reproducibly_within_its_ranges():
    a = parse_scenarios(TINY, "tiny")
    assert [s.params() for s in a] == [s.params() for s in parse_scenarios(TINY, "tiny")]
    assert len(a) == 8 and a[0].name == "e-0-nofault"
    assert [s.faults == "none" for s in a] == [True, False] * 4          # fault-free in every set
    for s in a:
        assert 0.1 <= abs(s.theta_d) <= 0.8 and abs(s.initial_tip_m) <= 0.088
        assert 0.2 <= s.bouc_wen.mu1 == s.bouc_wen.mu2 <= 0.4 and s.rate_hz in (500.0, 1000.0)
        assert 0.9 <= s.plant["EI"]["scale"] <= 1.1
        if s.faults != "none":
            r = s.faults["random"]
            assert 0.5 <= r["sigma_min"] == r["sigma_max"] <= 1.0 and abs(r["bias_min"]) <= 0.1
    other = parse_scenarios({"envelope": [{**TINY["envelope"][0], "seed": 4}]}, "tiny")
    assert [s.theta_d for s in other] != [s.theta_d for s in a]
    halton = parse_scenarios({"envelope": [{**TINY["envelope"][0], "sequence": "halton"}]}, "tiny")
    assert [s.theta_d for s in halton] != [s.theta_d for s in a]


@pytest.mark.parametrize("change,needle", [({"n": 0}, "n"), ({"fault_free": 0.0}, "fault_free"),
                                           ({"sequence": "grid"}, "sequence"),
                                           ({"theta_d": {"low": 1.0, "high": 0.5}}, "low"),
                                           ({"faults": {"sigma": 0.5}}, "bias"),
                                           ({"plant": {"EI": {"scale": {"low": -1.0, "high": 0.5}}}}, "EI")])
def test_bad_envelopes_are_one_line(change, needle):
    bad = {"envelope": [{**TINY["envelope"][0], **change}]}
    with pytest.raises(ConfigError) as ei:
        s = parse_scenarios(bad, "bad")
        run_study(s[:2], ("hiftc-tuned",), jobs=1, config=study_config("rotflex"))
    assert needle in str(ei.value) and "\n" not in str(ei.value)


@pytest.mark.parametrize("name,tol", [("envelope-10", 0.1), ("envelope-20", 0.2)])
def test_the_shipped_envelopes(name, tol):
    scen = load_scenarios(name)
    assert len(scen) == 200 and all(s.seeds == 3 for s in scen)
    assert sum(s.faults == "none" for s in scen) == 50
    assert {s.rate_hz for s in scen} == {500.0, 1000.0}
    assert all(abs(s.theta_d) <= 0.8 and abs(s.initial_tip_m) <= 0.088 and s.duration_s <= 30.0 for s in scen)
    for key, t in (("EI", tol), ("I", tol), ("c", tol), ("hub_friction_nm_s", 0.3),
                   ("strain_gain_v_per_curvature", 0.05)):
        scales = [s.plant[key]["scale"] for s in scen]
        assert 1 - t <= min(scales) < 1 - 0.8 * t and 1 + 0.8 * t < max(scales) <= 1 + t


def test_noise_seeds_judge_on_the_worst_and_seed_zero_is_the_single_run():
    (s,) = parse_scenarios({"scenario": [{"name": "n", "duration_s": 3.0, "initial_tip_m": 0.02}]}, "x")
    cfg = study_config("rotflex")
    one = run_study([s], ("hiftc-tuned",), jobs=1, config=cfg)
    three = run_study([s.with_seeds(3)], ("hiftc-tuned",), jobs=1, config=cfg)
    o1, o3 = one.outcomes[("n", "hiftc-tuned")], three.outcomes[("n", "hiftc-tuned")]
    assert not o1.seed_runs and [r["seed"] for r in o3.seed_runs] == [0, 1, 2]
    ms = [r["margin"] for r in o3.seed_runs]
    tips = {run_one((s, "hiftc-tuned", False, None, None, cfg, k)).metrics["max_abs_tip_after_1p5s_m"]
            for k in range(3)}
    assert len(tips) == 3                                       # the gauge noise differs per seed
    assert min(ms) == three.worst_margin("hiftc-tuned")["margin"]
    assert ms[0] == one.worst_margin("hiftc-tuned")["margin"]   # seed 0 is the run of one seed
    row = three.rows()[0]
    assert row["seeds"]["worst_seed"] == o3.seed and row["seeds"]["spread"] == max(ms) - min(ms)
    assert "seeds" not in one.rows()[0] and "seeds" not in s.params()


def test_sensitivity_reruns_with_one_plant_parameter_changed(tmp_path, capsys):
    from rtctl.cli.main import main
    f = tmp_path / "one.toml"
    f.write_text('[[scenario]]\nname = "one"\nduration_s = 2.0\nfaults = "none"\ninitial_tip_m = 0.02\n')
    out = tmp_path / "s"
    main(["compare", "--config", "rotflex", "--scenario", str(f), "--controller", "hiftc-tuned", "--jobs", "1",
          "--figures", "off", "--quiet", "--sensitivity", "1e-5", "--out", str(out)])
    import json
    sens = json.loads((out / "sensitivity.json").read_text())
    table = json.loads((out / "table.json").read_text())
    assert sens["nominal"]["hiftc-tuned"]["margin"] == table["worst_margin"]["hiftc-tuned"]["margin"]
    keys = [r["key"] for r in sens["keys"]]
    assert {"EI", "I", "c", "hub_friction_nm_s", "strain_gain_v_per_curvature", "motor_R_m"} <= set(keys)
    assert "tip_mass_kg" not in keys                     # 0 on the rig: nothing to scale
    ei = sens["keys"][keys.index("EI")]
    assert ei["perturbed"] == ei["value"] * (1 + 1e-5)
    d = ei["controllers"]["hiftc-tuned"]
    assert d["delta"] == d["margin"] - sens["nominal"]["hiftc-tuned"]["margin"]
    # one scenario: its margin is the worst margin, so its change is the worst margin's
    from rtctl.study.sensitivity import TARGET
    assert d["largest_scenario"] == "one" and d["largest_scenario_delta"] == d["delta"]
    assert d["scenarios_moved"] == (abs(d["delta"]) > TARGET)
    assert "largest change" in (out / "sensitivity.md").read_text()
    assert "worst margin moves by up to" in capsys.readouterr().out


def test_the_effects_envelope_draws_what_the_model_leaves_out():
    """envelope-effects: the identified envelope's ranges plus Coulomb friction, a tip payload and
    the gauge's position and low-pass, each drawn over its whole range (absolute, untold)."""
    scen = load_scenarios("envelope-effects")
    assert len(scen) == 100 and all(s.seeds == 3 for s in scen)
    assert sum(s.faults == "none" for s in scen) == 25
    assert {s.rate_hz for s in scen} == {500.0, 1000.0}
    assert all(abs(s.theta_d) <= 0.8 and abs(s.initial_tip_m) <= 0.088 and s.duration_s <= 20.0 for s in scen)
    for key, t in (("EI", 0.1), ("I", 0.1), ("c", 0.1)):
        scales = [s.plant[key]["scale"] for s in scen]
        assert 1 - t <= min(scales) < 1 - 0.8 * t and 1 + 0.8 * t < max(scales) <= 1 + t
    for key, high in (("coulomb_friction_nm", 0.01), ("tip_mass_kg", 0.006), ("gauge_position_m", 0.04)):
        v = [s.plant[key] for s in scen]
        assert 0.0 <= min(v) < 0.1 * high and 0.9 * high < max(v) <= high
    assert {s.plant["gauge_lowpass_hz"] for s in scen} == {0.0, 200.0, 400.0}
    cfg = study_config("rotflex")
    check_plants(scen, cfg)                     # every draw is a plant the simulator accepts
