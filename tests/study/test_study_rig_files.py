"""The files docs/rig/ names in its commands load as what they are: scenario sets,
run configs and tune spaces (a broken one would only show when a lab runs it)."""

from pathlib import Path

import pytest

from rtctl.run.config import load_run_config
from rtctl.study.scenarios import load_scenarios
from rtctl.study.study import param_path, study_config
from rtctl.study.tune import check_space, load_space

RIG = Path(__file__).resolve().parents[2] / "docs" / "rig"
SCENARIO_FILES = ("mismatch.toml", "robust-500hz.toml", "rotflex-tune.toml", "rotflex-envelope-tune.toml",
                  "rotflex-envelope-10.toml", "rotflex-envelope-20.toml", "rotflex-robust-envelope-tune.toml",
                  "paper-sim-envelope-20-s21.toml", "paper-sim-envelope-20-long.toml", "rotflex-bank-tune.toml",
                  "rotflex-envelope-tune-s41.toml", "rotflex-envelope-10-s42.toml", "serial-rotflex-cm2-tune.toml")
CONFIG_FILES = ("rotflex-delay.toml", "rotflex-robust.toml", "serial-rotflex-twin.toml",
                "serial-rotflex-robust.toml", "paper-sim-envelope.toml", "rotflex-bank.toml",
                "rotflex-hub.toml", "rotflex-bank-hub.toml", "rotflex-bank-hub-m3.toml",
                "rotflex-bank-hub-m3r.toml", "rotflex-sens-bank.toml", "serial-rotflex-bank-m3-twin.toml",
                "rotflex-theta-noise.toml", "rotflex-window.toml",
                "rotflex-window-wide.toml", "rotflex-window-gauge.toml", "serial-rotflex-bank-cm2-twin.toml",
                "serial-rotflex-bank-cm2t-twin.toml", "serial-rotflex-one-filter-twin.toml",
                "serial-rotflex-bank9-twin.toml", "rotflex-loud.toml")
# Run configs of the serial rig itself (`rtctl run --plant serial`; their twins above run the studies).
SERIAL_CONFIG_FILES = ("serial-rotflex-bank-m3.toml", "serial-rotflex-bank-cm2.toml", "serial-rotflex-bank-cm2t.toml")
SPACE_FILES = ("rotflex-space.toml", "rotflex-space-refine.toml", "rotflex-envelope-space.toml",
               "rotflex-robust-envelope-space.toml", "rotflex-robust-envelope-space-b.toml",
               "rotflex-robust-envelope-space-c.toml", "serial-rotflex-envelope-space.toml",
               "serial-rotflex-envelope-space-b.toml", "rotflex-bank-space.toml", "rotflex-hub-space.toml",
               "rig-owner-space.toml", "rotflex-m3-envelope-space.toml", "serial-rotflex-bank-space.toml",
               "rotflex-theta-noise-space.toml")


def test_every_file_is_covered():
    assert {p.name for p in RIG.glob("*.toml")} == {*SCENARIO_FILES, *CONFIG_FILES, *SERIAL_CONFIG_FILES,
                                                     *SPACE_FILES}


@pytest.mark.parametrize("name", SCENARIO_FILES)
def test_scenario_sets_load(name):
    assert load_scenarios(str(RIG / name))


@pytest.mark.parametrize("name", CONFIG_FILES)
def test_configs_load(name):
    assert load_run_config(str(RIG / name)).plant.name == "sim"


def test_the_rotflex_tuning_set_is_robust_plus_must_complete_mismatch_runs():
    scen = load_scenarios(str(RIG / "rotflex-tune.toml"))
    judged = [s for s in scen if s.criteria == "study"]
    assert [s.name for s in judged] == [s.name for s in load_scenarios("robust")]
    assert all(s.plant for s in scen if s.criteria == "completion")
    assert sum(s.criteria == "completion" for s in scen) == 88


@pytest.mark.parametrize("name", SERIAL_CONFIG_FILES)
def test_serial_configs_load(name):
    cfg = load_run_config(str(RIG / name))
    assert cfg.plant.name == "serial" and cfg.estimator.kalman.sensor_delay_samples == 1
    twin = load_run_config(str(RIG / name.replace(".toml", "-twin.toml"))).to_dict()
    serial = cfg.to_dict()      # its twin (the studies' config) is it on the simulator with the delay
    assert twin["plant"]["name"] == "sim" and twin["plant"]["sensor_delay"] is True
    assert all(twin[k] == serial[k] for k in ("controller", "estimator", "safety"))


@pytest.mark.parametrize("name", SPACE_FILES)
def test_spaces_load_and_hold_the_shipped_rotflex_set(name):
    space = load_space(str(RIG / name), "hiftc-tuned")
    cfg = study_config("rotflex")
    check_space(space, "hiftc-tuned", cfg)
    if name == "rotflex-space-refine.toml":       # the study the preset's set came from (its gains;
        data = load_run_config("rotflex-bank15").to_dict()      # its mode noise is rotflex-bank15's)
        for key, d in space.items():
            node = data
            for part in param_path(key).split("."):
                node = node[part]
            assert d.low <= node <= d.high, key


@pytest.mark.parametrize("name, n, spread", [("rotflex-envelope-10.toml", 64, 0.10),
                                             ("rotflex-envelope-20.toml", 64, 0.20)])
def test_the_envelope_draws_stay_in_their_envelope(name, n, spread):
    """docs/study.md "Robust presets": the held-out draws of the rotflex envelope."""
    from rtctl.rig import load_rig
    link = load_rig("rotflex").link
    scen = load_scenarios(str(RIG / name))
    assert len(scen) == n and all(s.criteria == "study" for s in scen)
    for s in scen:
        assert 0.15 <= abs(s.theta_d) <= 0.8 and abs(s.initial_tip_m) <= 0.088
        assert 0.2 <= s.bouc_wen.mu1 == s.bouc_wen.mu2 <= 0.4 and s.rate_hz in (500.0, 1000.0)
        for k in ("EI", "I", "c"):
            assert abs(s.plant[k] / getattr(link, k) - 1.0) <= spread
    assert {s.faults_label for s in scen} == {"random", "none"}


def test_the_robust_envelope_tuning_set_is_robust_plus_the_envelope_tuning_draws():
    """docs/study.md "Robust presets" (24 Dec): the set of the search that holds the robust set too."""
    scen = {s.name: s.params() for s in load_scenarios(str(RIG / "rotflex-robust-envelope-tune.toml"))}
    parts = load_scenarios("robust") + load_scenarios(str(RIG / "rotflex-envelope-tune.toml"))
    assert len(scen) == 76 and scen == {s.name: s.params() for s in parts}


def test_the_bank_tuning_set_is_robust_plus_40_envelope_draws_of_another_seed():
    """docs/study.md "The bank's remaining misses": the robust set, then 40 draws of the
    envelope-10 form with Sobol seed 11 (envelope-10, seed 10, stays held out)."""
    scen = load_scenarios(str(RIG / "rotflex-bank-tune.toml"))
    robust = load_scenarios("robust")
    assert [s.params() for s in scen[:36]] == [s.params() for s in robust]
    drawn = scen[36:]
    assert len(drawn) == 40 and all(s.name.startswith("t10-") and s.criteria == "study" for s in drawn)
    held_out = {s.name for s in load_scenarios("envelope-10")}
    assert not held_out & {s.name for s in drawn}


def test_the_bank_candidate_feeds_back_below():
    k = load_run_config(str(RIG / "rotflex-bank.toml")).estimator.kalman
    assert len(k.stiffness_bank) == 12 and k.stiffness_bank_fed_back == "below"


def test_the_loud_window_file_is_the_rotflex_preset_key_for_key():
    """docs/rig/rotflex-loud.toml, built on rotflex-bank15, is the rotflex preset since 25 Dec 2026
    (docs/study.md "The `rotflex` preset since 25 Dec 2026" quotes that file's measurements as the
    preset's); rotflex-bank15 is the preset before it with only its estimator's bank keys apart."""
    def flat(d, pre=""):
        out = {}
        for k, v in d.items():
            out.update(flat(v, f"{pre}{k}.") if isinstance(v, dict) else {pre + k: v})
        return out
    preset = flat(load_run_config("rotflex").to_dict())
    loud = flat(load_run_config(str(RIG / "rotflex-loud.toml")).to_dict())
    same = lambda c: {k: v for k, v in c.items() if k not in ("source", "run.rigs")}   # rigs: which --rig starts here
    assert same(preset) == same(loud)
    old = flat(load_run_config("rotflex-bank15").to_dict())
    apart = {k for k in preset if preset[k] != old.get(k)}
    assert apart == {"source", "run.rigs", "estimator.kalman.mode_noise", "estimator.kalman.stiffness_bank",
                     "estimator.kalman.stiffness_bank_tolerance", "estimator.kalman.stiffness_bank_active",
                     "estimator.kalman.stiffness_bank_jump_margin", "estimator.kalman.stiffness_bank_loud",
                     "estimator.kalman.stiffness_bank_loud_mode_noise"}, apart
