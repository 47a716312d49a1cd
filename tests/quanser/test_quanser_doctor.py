"""`rtctl doctor`: one line per check, SDK probing through importlib only."""

from __future__ import annotations

import ast
import sys
import types
from pathlib import Path

from drivers.quanser import fake_hil
from drivers.quanser.profiles import load_profile
from rtctl.cli.main import main
from rtctl.cli.commands import doctor


def test_runs_and_prints_one_line_per_check(capsys):
    rc = main(["doctor", "--no-cards"])
    out = capsys.readouterr().out.splitlines()
    assert rc in (0, 1)
    names = [line.split()[1] for line in out]
    for check in ("python", "numpy", "rerun-sdk", "pyserial", "quanser", "serial", "display"):
        assert any(n.startswith(check) for n in names), check
    assert all(line.split()[0] in ("ok", "warn", "FAIL", "info") for line in out)


def test_missing_sdk_line_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "quanser.hardware", None)      # import raises ImportError
    (status, name, result, fix), = doctor.check_sdk(try_cards=True)
    assert status == "info" and "does not import" in result
    assert "pip install" in fix and "python3-quanser-apis" in fix


def test_lists_the_cards_it_can_open(monkeypatch):
    # a quanser.hardware that is really the fake, with one QUBE-Servo 3 attached
    fake = fake_hil.module_for_profile(load_profile("fake-qube3"), virtual_clock=True)
    pkg, hw = types.ModuleType("quanser"), types.ModuleType("quanser.hardware")
    hw.HIL, hw.HILError = fake.HIL, fake.HILError
    monkeypatch.setitem(sys.modules, "quanser", pkg)
    monkeypatch.setitem(sys.modules, "quanser.hardware", hw)
    checks = doctor.check_sdk(try_cards=True)
    summary = [c for c in checks if c[1] == "quanser cards"][0]
    assert summary[0] == "ok" and summary[2] == "opened: qube_servo3_usb 0"
    q8 = [c for c in checks if c[1] == "card q8_usb"][0]
    assert "could not be found" in q8[2]
    assert fake.board().state()["is_open"] is False                 # closed again


def test_doctor_never_imports_drivers():
    tree = ast.parse(Path(doctor.__file__).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            assert not any(a.name.split(".")[0] in ("drivers", "sim_backend") for a in node.names)
        if isinstance(node, ast.ImportFrom):
            assert (node.module or "").split(".")[0] not in ("drivers", "sim_backend")
