"""What `rtctl compare` leaves behind: checked before it runs, kept on Ctrl-C,
and enough to rerun it (#13)."""

import hashlib
import json
import os
import sys

import pytest

from rtctl.cli.main import main

SCEN = '''
[[scenario]]
name = "o1"
duration_s = 0.6
rate_hz = 500.0
faults = "none"
[[scenario]]
name = "o2"
duration_s = 0.6
rate_hz = 500.0
initial_tip_m = 0.02
'''


@pytest.fixture
def scen(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    return f


def _no_study(monkeypatch):
    import rtctl.study.study
    def boom(*a, **k):
        raise AssertionError("a simulation ran before --out was checked")
    monkeypatch.setattr(rtctl.study.study, "run_study", boom)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_unwritable_out_is_one_line_before_any_simulation(scen, monkeypatch, capsys):
    _no_study(monkeypatch)
    # /proc exists and takes no new files, not even from root
    assert main(["compare", "--scenario", str(scen), "--out", "/proc"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rtctl: error: --out '/proc': cannot write there")


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only dirs")
def test_read_only_out_dir(scen, tmp_path, monkeypatch, capsys):
    _no_study(monkeypatch)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(["compare", "--scenario", str(scen), "--out", str(ro)]) == 2
    finally:
        ro.chmod(0o700)
    assert "cannot write there" in capsys.readouterr().err


def test_ctrl_c_writes_what_finished(scen, tmp_path, monkeypatch, capsys):
    import rtctl.study.study
    real = rtctl.study.study.run_one
    calls = []

    def interrupted_third(job):
        calls.append(job[0].name)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(rtctl.study.study, "run_one", interrupted_third)
    out = tmp_path / "out"
    rc = main(["compare", "--scenario", str(scen), "--controller", "hiftc-tuned,pdc", "--jobs", "1",
               "--out", str(out), "--figures", "off"])
    assert rc == 130
    data = json.loads((out / "table.json").read_text())
    assert data["complete"] is False and data["runs_finished"] == 2 and data["runs_total"] == 4
    assert data["tuned_all_pass"] is False
    assert [(r["scenario"], r["controller"]) for r in data["results"]] == [("o1", "hiftc-tuned"), ("o1", "pdc")]
    assert "INCOMPLETE" in (out / "table.md").read_text()
    assert "interrupted" in capsys.readouterr().err


def test_overrides_gains_source_and_versions_are_recorded(scen, tmp_path):
    out = tmp_path / "out"
    rc = main(["compare", "--scenario", str(scen), "--controller", "hiftc-tuned,pdc", "--jobs", "1",
               "--param", "hiftc-tuned.beta2=60", "--out", str(out), "--figures", "off"])
    assert rc in (0, 1)
    md = (out / "table.md").read_text()
    gains = md.split("## Effective gains")[1]
    assert "`hiftc-tuned`" in gains and "beta2 = 60" in gains and "overrides beta2 = 60" in gains
    assert "hiftc-paper" not in gains and "`pdc`" not in gains           # only HIFTC sets that ran
    # kp = rho0 z1 beta2 with the shipped rho0 = 1, z1 = 1 + 0.3^2/1.2/(4*0.8)
    z1 = 1.0 + 0.3 ** 2 / 1.2 / 3.2
    assert f"kp = rho_hat z1 beta2 = {z1 * 60:.4g} N m/rad" in gains
    data = json.loads((out / "table.json").read_text())
    assert data["overrides"] == {"hiftc-tuned": {"beta2": 60}}
    src = data["scenario_source"]
    assert src["sha256"] == hashlib.sha256(scen.read_bytes()).hexdigest() and src["text"] == SCEN
    cmd = data["command"]
    assert cmd[:2] == ["rtctl", "compare"] and cmd[cmd.index("--param") + 1] == "hiftc-tuned.beta2=60"
    assert cmd[cmd.index("--scenario") + 1] == str(scen) and cmd[cmd.index("--jobs") + 1] == "1"
    for k in ("rtctl", "numpy", "scipy", "python"):
        assert k in data["versions"]
    assert data["complete"] is True and data["runs_finished"] == 4


def test_rate_above_the_run_range_is_refused_when_the_file_loads(tmp_path, capsys):
    f = tmp_path / "fast.toml"
    f.write_text('[[scenario]]\nname = "fast"\nrate_hz = 15000.0\n')
    assert main(["compare", "--scenario", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "rate_hz = 15000.0 is out of range; allowed: >= 1 and <= 10000" in err
    assert not (tmp_path / "o").exists()
