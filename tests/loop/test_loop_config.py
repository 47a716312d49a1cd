"""Run configs: presets load; malformed configs give one line, no traceback."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from rtctl.cli.main import main
from rtctl.run.config import load_run_config, preset_names
from rtctl.core.errors import ConfigError

# (TOML text, a fragment the one-line error must contain)
MALFORMED = [
    ("[run]\nduration_s = -1\n", "run.duration_s"),
    ("[run]\nduration_s = 'ten'\n", "run.duration_s"),
    ("[run]\nrate_hz = 0\n", "run.rate_hz"),
    ("[run]\nrate_hz = 50000\n", "run.rate_hz"),
    ("[run]\npace = 'fast'\n", "run.pace"),
    ("[run]\ntheta_d = 9.0\n", "run.theta_d"),
    ("[run]\nstatus_hz = true\n", "run.status_hz"),
    ("[run]\nspeed = 3\n", "unknown key run.speed"),
    ("[runn]\nduration_s = 1\n", "unknown key runn"),
    ("run = 3\n", "run must be a table"),
    ("[plant]\nname = 7\n", "plant.name"),
    ("plant = 'sim'\n", "plant must be a table"),
    ("[controller]\nname = ['hiftc']\n", "controller.name"),
    ("[controller]\nparams = 3\n", "controller.params"),
    ("[actuator]\nhysteresis = 'yes'\n", "actuator.hysteresis"),
    ("[actuator]\nfaults = 3\n", "actuator.faults"),
    ("[estimator]\nvelocity = 'magic'\n", "estimator.velocity"),
    ("[estimator]\nvelocity_cutoff_rad_s = -5\n", "estimator.velocity_cutoff_rad_s"),
    ("[estimator]\nvelocity_cutoff_rad_s = 4000\n", "Nyquist"),
    ("[estimator]\ncurvature_per_volt = 'x'\n", "estimator.curvature_per_volt"),
    ("[safety]\ntorque_limit_nm = 0\n", "safety.torque_limit_nm"),
    ("[safety]\ntheta_min = 1.0\ntheta_max = 0.5\n", "safety.theta_min"),
    ("[safety]\nstale_ticks = 1.5\n", "safety.stale_ticks"),
    ("[safety]\ntip_limit_m = nan\n", "safety.tip_limit_m"),
    ("[telemetry]\nviewer = 'projector'\n", "telemetry.viewer"),
    ("[telemetry]\nenabled = 1\n", "telemetry.enabled"),
    ("[run\nduration_s = 1\n", "not valid TOML"),
    ("extends = 'no-such-preset'\n", "unknown preset"),
    ("extends = 5\n", "extends"),
    ("source = 'x'\n", "unknown key source"),
    ("[actuator.bouc_wen]\nchi = 2.0\n", "chi"),
    ("[actuator.bouc_wen]\nkappa = 1.0\n", "actuator.bouc_wen.kappa"),
    ("[actuator]\nfaults = 'sometimes'\n", "actuator.faults"),
    ("[plant]\nsegments = 2\n", "plant.segments"),
    ("[controller]\nname = 'lqr'\n", "lqr"),
]


def test_presets_load():
    assert {"paper-sim", "rotflex", "qube-servo3"} <= set(preset_names())
    c = load_run_config(None)
    assert c.run.pace == "auto" and c.run.rate_hz == 1000.0 and c.run.duration_s == 10.0
    assert c.run.theta_d == pytest.approx(math.pi / 12)
    assert c.plant.name == "sim" and c.controller.name == "hiftc-tuned" and c.actuator.faults == "paper"
    r = load_run_config("rotflex")
    # the rig's realism comes from the rig file; the simulator is told which rig it simulates
    assert r.rig == "rotflex" and r.plant.options["rig"] == "rotflex"
    assert r.rig_model().actuator == "srv02" and r.rig_model().sensors.encoder_counts_per_rev == 4096
    q = load_run_config("qube-servo3")
    assert q.plant.factory_config() == {"name": "quanser", "rig": "qube-servo3"}   # sim keys dropped


def test_overrides_and_plant_switch():
    c = load_run_config("rotflex", {"run.duration_s": 2, "plant.name": "quanser", "plant.rig": "rotflex",
                                    "controller.params.k": 2.0})
    assert c.run.duration_s == 2.0
    assert c.plant.factory_config() == {"name": "quanser", "rig": "rotflex"}
    assert c.controller.params == {**load_run_config("rotflex").controller.params, "k": 2.0}
    # another controller drops the preset's HIFTC gains; a --param still applies
    p = load_run_config("rotflex", {"controller.name": "pdc", "controller.params.kp": 3.0})
    assert p.controller.params == {"kp": 3.0}
    assert (load_run_config("rotflex", {"controller.name": "hiftc"}).controller.params["beta2"]
            == load_run_config("rotflex").controller.params["beta2"])


def test_extending_file_merges_params_of_the_same_controller(tmp_path):
    f = tmp_path / "lab.toml"
    f.write_text('extends = "rotflex"\n[controller.params]\nbeta2 = 30.0\n')
    p = load_run_config(str(f)).controller.params
    rig = load_run_config("rotflex").controller.params
    assert p["beta2"] == 30.0 and p["alpha"] == rig["alpha"] and p["EI_nom"] == 0.16628   # the rig set kept
    f.write_text('extends = "rotflex"\n[controller]\nname = "pdc"\n[controller.params]\nkp = 0.5\n')
    assert load_run_config(str(f)).controller.params == {"kp": 0.5}
    with pytest.raises(ConfigError, match="run.rate_hz"):
        load_run_config(None, {"run.rate_hz": -3})


@pytest.mark.parametrize("text, fragment", MALFORMED)
def test_malformed_config_one_line(text, fragment, tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    code = main(["run", "--config", str(f), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("rtctl: error:") and fragment in lines[0], lines[0]
    assert "Traceback" not in err


def test_malformed_flags_one_line(capsys):
    for argv in (["run", "--duration", "abc"], ["run", "--pace", "warp"], ["run", "--hysteresis", "maybe"],
                 ["run", "--plant-opt", "novalue"], ["run", "--config", "no-such-preset"],
                 ["run", "--faults", "sometimes", "--pace", "lockstep"]):
        try:
            code = main(argv)
        except SystemExit as e:   # argparse errors exit 2 with one line
            code = e.code
        err = capsys.readouterr().err
        assert code == 2, argv
        assert len(err.strip().splitlines()) == 1 and err.startswith("rtctl: error:"), (argv, err)


def test_cli_subprocess_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[safety]\nslew_limit_nm_per_s = -1\n")
    r = subprocess.run([sys.executable, "-m", "rtctl", "run", "--config", str(f)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "safety.slew_limit_nm_per_s" in r.stderr
    assert "Traceback" not in r.stderr


def test_extends_a_file_relative_to_the_extending_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text('extends = "rotflex"\n[run]\nduration_s = 3.0\n')
    (tmp_path / "site.toml").write_text('extends = "sub/base.toml"\n[safety]\ntip_limit_m = 0.05\n')
    c = load_run_config(str(tmp_path / "site.toml"))
    assert c.run.duration_s == 3.0 and c.safety.tip_limit_m == 0.05
    assert c.rig == "rotflex" and c.plant.options["rig"] == "rotflex"
    (tmp_path / "loop.toml").write_text('extends = "loop.toml"\n')
    with pytest.raises(ConfigError, match="cycle"):
        load_run_config(str(tmp_path / "loop.toml"))
