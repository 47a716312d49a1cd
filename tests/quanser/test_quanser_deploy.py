"""deploy/: scripts parse (bash -n), setup-rig.sh checks and sets the governor
on a fake sysfs, the unit/env/limits/udev files are well-formed, and the
example site config is a valid run config for a shipped rig profile."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
BASH = shutil.which("bash")


@pytest.mark.skipif(BASH is None, reason="bash not installed")
@pytest.mark.parametrize("script", sorted(p.name for p in DEPLOY.rglob("*.sh")))
def test_shell_scripts_parse(script):
    path = next(DEPLOY.rglob(script))
    r = subprocess.run([BASH, "-n", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def _fake_sysfs(tmp_path, governors):
    for i, g in enumerate(governors):
        d = tmp_path / f"cpu{i}" / "cpufreq"
        d.mkdir(parents=True)
        (d / "scaling_governor").write_text(g + "\n")
        (d / "scaling_available_governors").write_text("performance powersave schedutil\n")
    return tmp_path


@pytest.mark.skipif(BASH is None, reason="bash not installed")
def test_setup_rig_checks_then_applies_and_prints_what_changed(tmp_path):
    root = _fake_sysfs(tmp_path, ["powersave", "performance"])
    env = {"RTCTL_SYSFS_CPU": str(root), "PATH": "/usr/bin:/bin"}
    script = str(DEPLOY / "setup-rig.sh")
    check = subprocess.run([BASH, script], capture_output=True, text=True, env=env)
    assert "cpu0 is powersave (want performance" in check.stdout
    assert "cpu1 already performance" in check.stdout
    assert (root / "cpu0/cpufreq/scaling_governor").read_text().strip() == "powersave"   # check only
    assert check.returncode == 1
    apply = subprocess.run([BASH, script, "--apply"], capture_output=True, text=True, env=env)
    assert "cpu0 powersave -> performance (changed)" in apply.stdout
    assert re.search(r"setup-rig: 1 changed", apply.stdout)
    assert (root / "cpu0/cpufreq/scaling_governor").read_text().strip() == "performance"
    bad = subprocess.run([BASH, script, "--bogus"], capture_output=True, text=True, env=env)
    assert bad.returncode == 2 and "unknown option" in bad.stderr


def _ini(path):
    sections, cur = {}, None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("["):
            cur = sections.setdefault(line.strip("[]"), {})
            continue
        key, _, value = line.partition("=")
        assert _ and cur is not None, line
        cur.setdefault(key, []).append(value)
    return sections


def test_systemd_unit_stops_safely_and_never_restarts():
    unit = _ini(DEPLOY / "systemd/rtctl.service")
    assert set(unit) == {"Unit", "Service", "Install"}
    svc = unit["Service"]
    assert svc["KillSignal"] == ["SIGINT"] and svc["Restart"] == ["no"]
    assert svc["LimitMEMLOCK"] == ["infinity"] and int(svc["LimitRTPRIO"][0]) >= 80
    assert "130" in svc["SuccessExitStatus"][0].split()
    env = dict(line.split("=", 1) for line in (DEPLOY / "systemd/rtctl.env").read_text().splitlines()
               if line and not line.startswith("#"))
    for var in re.findall(r"\$\{(\w+)\}", svc["ExecStart"][0]):
        assert var in env, var
    assert "RTCTL_CALIBRATION_DIR" in env


def test_limits_entry_is_well_formed():
    rows = [line.split() for line in (DEPLOY / "limits.d/90-rtctl.conf").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    items = {r[2]: r[3] for r in rows if len(r) == 4 and r[0] == "@rtctl" and r[1] in "-softhard"}
    assert len(items) == len(rows)
    assert int(items["rtprio"]) >= 80 and items["memlock"] == "unlimited"


def test_udev_rule_syntax():
    rules = [line for line in (DEPLOY / "udev/70-quanser-usb.rules").read_text().splitlines()
             if line.strip() and not line.startswith("#")]
    assert rules
    for rule in rules:
        for part in (p.strip() for p in rule.split(",")):
            assert re.fullmatch(r'[A-Z_]+(\{\w+\})?(==|!=|=|\+=|:=)"[^"]*"', part), part
        assert 'GROUP="rtctl"' in rule


def test_example_site_config_is_valid_and_runs_on_the_fake(tmp_path):
    from rtctl.run.config import load_run_config
    from drivers.quanser.profiles import profile_names
    cfg = load_run_config(str(DEPLOY / "site-config.example.toml"))
    assert cfg.plant.name == "quanser" and cfg.plant.options["rig"] in profile_names()
    assert cfg.controller.name == "pdc" and cfg.safety.torque_limit_nm <= 0.2
    assert not cfg.actuator.hysteresis and cfg.actuator.faults == "none"
    from rtctl.cli.main import main
    rc = main(["run", "--config", str(DEPLOY / "site-config.example.toml"), "--rig", "fake-srv02",
               "--pace", "lockstep", "--duration", "3", "--out", str(tmp_path), "--quiet",
               "--plant-opt", 'calibration="none"'])
    assert rc == 0
