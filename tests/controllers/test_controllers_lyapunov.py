"""Lemma 4 and (58)-(62) for the paper's gains, hand-computed; check-gains CLI."""

import math

import pytest

from rtctl.cli.main import main
from rtctl.control.gains import HIFTCGains
from rtctl.control.lyapunov import PlantParams, check_gains, lambda1, varpi


def test_conditions_hand_values_paper():
    g, p = HIFTCGains(), PlantParams()
    w1, w2, w3, w4 = varpi(g, p, pi2=10.0, pi3=10.0)
    assert w1 == pytest.approx(0.04 - 0.005 - 0.04 * 0.05 * 1.419 / 2, rel=1e-14)       # (58)
    assert w1 == pytest.approx(0.033581, rel=1e-12)
    assert w2 == pytest.approx(0.005 - 0.000175561 - 0.002095, abs=1e-12)                # (59)
    assert w3 == pytest.approx(1.0625 - 0.000625 - 0.5, rel=1e-12)                         # (60)
    assert w4 == pytest.approx(0.225 + 0.00015625 - 0.000175561 - 0.0625, abs=1e-12)      # (61)
    # Lemma 4: lambda1 = max(0.07095/pi1, 0.00877805*pi1 (T term), 0.00195*pi1 (k_theta term))
    assert lambda1(g, p, 1.0) == pytest.approx(0.05 * 1.419, rel=1e-12)
    assert lambda1(g, p, 10.0) == pytest.approx(0.05 * 0.1 * 0.419 ** 2 * 10 / 0.1, rel=1e-12)


def test_search_finds_the_optimum_and_paper_passes():
    rep = check_gains(HIFTCGains())
    assert rep.all_pass
    l1 = rep.conditions[0].value
    assert l1 == pytest.approx(math.sqrt(0.05 * 1.419 * 0.05 * 0.1 * 0.419 ** 2 / 0.1), rel=1e-9)  # 0.024956
    assert all(c.value > 0 for c in rep.conditions[1:5])
    assert any("not integrable" in n for n in rep.notes)


def test_failing_gain_sets():
    # (58) c alpha < rho beta2: beta2 = 1 makes varpi1 < 0 whatever the pi's
    rep = check_gains(HIFTCGains(beta2=1.0))
    assert not rep.all_pass and not rep.conditions[1].passed
    # no tension: (59) cannot hold
    rep = check_gains(HIFTCGains(), PlantParams(T=0.0))
    assert not rep.conditions[0].passed and not rep.conditions[2].passed   # lambda1 = inf, varpi2 < 0
    assert not rep.all_pass


def test_cli_paper_passes(capsys):
    assert main(["check-gains"]) == 0
    out = capsys.readouterr().out
    assert "(58)" in out and "varpi1" in out and "PASS" in out and "FAIL" not in out


def test_cli_config_with_bad_set_fails(tmp_path, capsys):
    f = tmp_path / "run.toml"
    f.write_text('[controller]\nname = "hiftc-paper"\nparams = { beta2 = 1.0 }\n'
                 '[plant]\nname = "sim"\nEI = 0.157\nrho = 0.1\nT = 0.1\nc = 0.04\nL = 0.419\nI = 0.0038\n')
    assert main(["check-gains", "--config", str(f)]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_cli_non_hiftc_is_one_line_error(capsys):
    assert main(["check-gains", "--controller", "pdc"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error:") and err.count("\n") == 1


def test_cli_unknown_plant_preset_is_one_line(tmp_path, capsys):
    f = tmp_path / "run.toml"
    f.write_text('[controller]\nname = "hiftc-paper"\n[plant]\nname = "sim"\npreset = "nosuch"\n')
    assert main(["check-gains", "--config", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error:") and "nosuch" in err and err.count("\n") == 1
