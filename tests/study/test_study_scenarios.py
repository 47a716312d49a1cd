"""Scenario files: the shipped sets and one-line errors for bad files."""

import math
import subprocess
import sys

import pytest

from rtctl.core.errors import ConfigError
from rtctl.study.scenarios import load_scenarios


def test_robust_set_is_the_documented_36():
    scen = load_scenarios("robust")
    assert len(scen) == 36
    names = {s.name for s in scen}
    assert len(names) == 36
    combos = {(s.faults, s.bouc_wen.mu1, s.bouc_wen.mu2, s.initial_tip_m, s.rate_hz) for s in scen}
    want = {(f, mu, mu, tip, rate) for f in ("paper", "none") for mu in (0.2, 0.3, 0.4)
            for tip in (0.0, 0.02, 0.088) for rate in (1000.0, 500.0)}
    assert combos == want
    for s in scen:
        assert s.theta_d == pytest.approx(math.pi / 12)
        assert s.duration_s == 10.0 and s.hysteresis
        assert (s.bouc_wen.beta, s.bouc_wen.n, s.bouc_wen.chi) == (1.0, 1.2, 0.8)
        assert s.torque_limit_nm == 1.0
    assert "fault-mu0.3-tip88-1000hz" in names
    assert "nofault-mu0.2-tip0-500hz" in names
    assert "fault-mu0.4-tip20-500hz" in names


def test_paper_set_and_lookup_by_name():
    (p,) = load_scenarios("paper")
    assert p.faults == "paper" and p.initial_tip_m == 0.088 and p.rate_hz == 1000.0
    assert (p.bouc_wen.mu1, p.bouc_wen.mu2) == (0.3, 0.3)
    prm = p.params()
    for key in ("initial_tip_m", "rate_hz", "theta_d", "faults", "mu1", "mu2"):
        assert key in prm
    (one,) = load_scenarios("fault-mu0.2-tip20-500hz")
    assert (one.bouc_wen.mu1, one.initial_tip_m, one.rate_hz) == (0.2, 0.02, 500.0)
    assert load_scenarios("robust:nofault-mu0.4-tip88-1000hz")[0].faults == "none"


GOOD = '''
[[scenario]]
name = "w1"
faults = [{start = 0.5, end = 1.0, sigma = 0.5, bias = 0.05}]
plant = {EI = 0.2, c = 0.05}
'''


def test_window_faults_and_plant_overrides(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(GOOD)
    (s,) = load_scenarios(str(f))
    assert s.faults_label == "windows"
    assert s.plant == {"EI": 0.2, "c": 0.05}


BAD = [
    ('[[scenario]]\nname = "a"\nrate_hz = 15000.0\n', "rate_hz"),
    ('[[scenario]]\nname = "a"\nspeed = 1\n', "unknown key"),
    ('[[scenario]]\nname = "a b"\n', "name"),
    ('[[scenario]]\nname = "a"\nfaults = "sometimes"\n', "faults"),
    ('[[scenario]]\nname = "a"\nfaults = [{start = 2.0, end = 1.0}]\n', "start < end"),
    ('[[scenario]]\nname = "a"\nbouc_wen = {mu1 = 0.3, mu2 = -0.3}\n', "mu2"),
    ('[[scenario]]\nname = "a"\nbouc_wen = {beta = 0.5, chi = 0.8}\n', "beta"),
    ('[[scenario]]\nname = "a"\ninitial_tip_m = 0.5\n', "initial_tip_m"),
    ('[[scenario]]\nname = "a"\nplant = {EI = -1.0}\n', "EI"),
    ('[[scenario]]\nname = "a"\nplant = {mass = 1.0}\n', "mass"),
    ('[[scenario]]\nname = "a"\ntheta_d = "pi/12"\n', "theta_d"),
    ('[[scenario]]\nname = "a"\nduration_s = 0.0\n', "duration_s"),
    ('[[scenario]]\ntheta_d = 0.1\n', "name"),
    ('[[scenario]]\nname = "a"\n[[scenario]]\nname = "a"\n', "twice"),
    ('[[matrix]]\nname = "m-{mu}"\nmu = []\n', "empty"),
    ('[[matrix]]\nname = "m-{nope}"\nmu = [0.2]\n', "unknown field"),
    ('[[matrix]]\nmu = [0.2]\n', "name"),
    ('title = "x"\n', "unknown key"),
    ('', "no scenarios"),
    ('[[scenario]\nname = "a"\n', "not valid TOML"),
    ('[[scenario]]\nname = "a"\nfaults = {random = {seed = 1, rate = -2.0}}\n', "rate"),
]


@pytest.mark.parametrize("text,needle", BAD)
def test_bad_files_give_one_line(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_scenarios(str(f))
    msg = str(ei.value)
    assert "\n" not in msg
    assert needle in msg


def test_unknown_set_and_missing_file():
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenarios("nope")
    with pytest.raises(ConfigError, match="cannot read"):
        load_scenarios("/nonexistent/x.toml")


def test_cli_bad_scenario_file_is_one_line(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('[[scenario]]\nname = "a"\nrate_hz = 15000.0\n')
    p = subprocess.run([sys.executable, "-m", "rtctl", "compare", "--scenario", str(f), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rtctl: error:") and "rate_hz" in err[0]
    assert "Traceback" not in p.stderr
