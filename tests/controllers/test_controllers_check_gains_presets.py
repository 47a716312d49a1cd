"""`rtctl check-gains rotflex | qube-servo3 | FILE` checks the gains on that
config's plant (issue 13): before, a preset's plant was refused ("knows only
the paper's parameters") or the paper's plant was silently used."""

import math

import pytest

from rtctl.cli.main import main
from rtctl.run.config import load_run_config


def _report(capsys, *argv):
    code = main(["check-gains", *argv])
    return code, capsys.readouterr().out


def _rotflex_link():
    # the ROTFLEX link as documented (docs/sources.md): 65 g over 0.419 m, first
    # cantilever mode 3.3 Hz -> EI = rho (2 pi f1 L^2 / (beta1 L)^2)^2, 1 % damping of it
    L, rho, f1, b1 = 0.419, 0.065 / 0.419, 3.3, 1.875104068711961
    EI = rho * (2 * math.pi * f1 * L ** 2 / b1 ** 2) ** 2
    c = 2 * rho * (2 * math.pi * f1) * 0.01
    return EI, rho, c


def test_rotflex_preset_is_checked_on_the_rotflex_link(capsys):
    code, out = _report(capsys, "rotflex")
    assert code == 1                                   # the rig gains do not meet (58)-(61): said, not refused
    EI, rho, c = _rotflex_link()
    assert f"EI={EI:g} rho={rho:g} T=0 c={c:g} L=0.419 I=0.0021" in out
    assert "plant 'sim' rig 'rotflex'" in out
    assert "controller hiftc-tuned" in out


def test_qube_preset_uses_the_controllers_nominal_link(capsys):
    params = load_run_config("qube-servo3").controller.params
    code, out = _report(capsys, "qube-servo3")
    assert code in (0, 1)
    assert f"EI={params['EI_nom']:g} rho={params['rho_nom']:g} T={params['T_nom']:g}" in out
    assert f"I={params['I_nom']:g}" in out and "controller EI_nom" in out
    # L is the controller's too (the rig's link, L_nom); c, which it has no key for, the run's rig's
    assert f"L={params['L_nom']:g}" in out and "c: rig 'qube-servo3'" in out


def test_explicit_plant_keys_win_over_the_preset(tmp_path, capsys):
    f = tmp_path / "mine.toml"
    f.write_text('extends = "rotflex"\n[plant]\nc = 0.5\n')
    code, out = _report(capsys, str(f))
    EI, rho, _ = _rotflex_link()
    assert f"EI={EI:g} rho={rho:g} T=0 c=0.5 " in out and "c: [plant]" in out
