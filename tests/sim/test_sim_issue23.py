"""What a new rig owner hit in replay and with a QUBE (#23)."""

from __future__ import annotations

import pytest

from rtctl.cli.main import main as cli
from sim_backend.identify_check import hidden_draw, record_sim


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return record_sim(hidden_draw(3), tmp_path_factory.mktemp("r23") / "rec", 1.0, "prbs", 3)


def test_replay_checks_out_before_the_work(rec, capsys, monkeypatch):
    import sim_backend.replay as rp

    def boom(*a, **k):
        raise AssertionError("replayed before --out was checked")
    monkeypatch.setattr(rp, "replay", boom)
    rc = cli(["replay", str(rec), "--config", "rotflex", "--out", "/proc/rp"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rtctl: error: --out '/proc/rp'") and len(err.strip().splitlines()) == 1


def test_a_non_simulator_config_does_not_point_back_to_the_qube(rec, capsys):
    rc = cli(["replay", str(rec), "--config", "qube-servo3"])
    err = capsys.readouterr().err
    assert rc == 2 and "QUBE-Servo has no such config" in err and "docs/quanser.md" in err


@pytest.mark.parametrize("extra, named", [
    (["--out", "/proc/x.toml"], "--out '/proc/x.toml'"),
    (["--out", "OUT/x.toml", "--json", "/proc/j.json"], "--json '/proc/j.json'"),
    (["--out", "OUT/x.toml", "--json", "OUT/j.txt"], "must be a .json file"),
    (["--out", "OUT/d.toml"], "is a directory"),
])
def test_identify_checks_every_output_before_the_fit(rec, capsys, monkeypatch, tmp_path, extra, named):
    import sim_backend.identify as ident

    def boom(*a, **k):
        raise AssertionError("fitted before the outputs were checked")
    monkeypatch.setattr(ident, "identify", boom)
    (tmp_path / "d.toml").mkdir()
    argv = [a.replace("OUT", str(tmp_path)) for a in extra]
    rc = cli(["identify", str(rec), "--config", "rotflex", "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("rtctl: error: ") and len(err.strip().splitlines()) == 1, err
    assert named.replace("OUT", str(tmp_path)) in err and "give" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.toml"]      # nothing written


def test_identify_json_has_the_correlation_matrix_and_the_report_the_strong_pairs(rec, capsys, tmp_path):
    import json

    import numpy as np

    rc = cli(["identify", str(rec), "--config", "rotflex", "--out", str(tmp_path / "f.toml"),
              "--json", str(tmp_path / "f.json"), "--quiet"])
    out = capsys.readouterr().out
    assert rc in (0, 1)
    js = json.loads((tmp_path / "f.json").read_text())
    corr = js["correlation"]
    names = corr["names"]
    assert set(js["params"]) - {"strain_offset_v"} <= set(names) and "delay_periods" in names
    m = np.array([[np.nan if v is None else v for v in row] for row in corr["matrix"]])
    assert m.shape == (len(names), len(names))
    ok = np.isfinite(np.diag(m))
    assert np.allclose(np.diag(m)[ok], 1.0) and np.allclose(m[np.ix_(ok, ok)], m[np.ix_(ok, ok)].T)
    assert (np.abs(m[np.ix_(ok, ok)]) <= 1 + 1e-9).all()
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("correlated (|r| > 0.9)"))
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if np.isfinite(m[i, j]) and abs(m[i, j]) > 0.9:
                assert f"{names[i]}/{names[j]}" in line, line
    assert "held: rho" in out and "scales EI, c, I, friction and motor_k_t by 10 %" in out


@pytest.mark.parametrize("argv", [
    ["model", "modes", "--count", "2"],
    ["model", "response", "--torque", "0.01", "--duration", "0.02", "--times", "0.01"],
    ["model", "check", "--energy-duration", "0.01", "--agree-duration", "0.01"],
])
def test_every_model_command_takes_config_and_preset_is_its_old_spelling(capsys, argv):
    assert cli([*argv, "--config", "rotflex", "--segments", "6"]) == 0
    new = capsys.readouterr()
    assert "config rotflex" in new.out and new.err == ""
    assert cli([*argv, "--preset", "rotflex", "--segments", "6"]) == 0
    old = capsys.readouterr()
    assert old.err.strip() == "rtctl: note: --preset rotflex is now --config rotflex " \
                              "(the old spelling works for this release)"
    assert old.out.splitlines()[1:] == new.out.splitlines()[1:]        # the same link, the same numbers


def test_model_export_takes_config(capsys, tmp_path):
    assert cli(["model", "export", "--config", "rotflex", "--format", "npz", "-o", str(tmp_path / "a.npz")]) == 0
    assert capsys.readouterr().err == ""
    assert cli(["model", "export", "rotflex", "--format", "npz", "-o", str(tmp_path / "b.npz")]) == 0
    assert "is now `model export --config rotflex`" in capsys.readouterr().err


def test_identify_counts_clipped_samples_and_keeps_them_out_of_the_fit(tmp_path, capsys):
    import json

    import numpy as np

    from sim_backend.identify import identify
    from sim_backend.output_error import Problem
    from sim_backend.recording import load_recording

    clipped = record_sim(hidden_draw(3), tmp_path / "rec", 1.0, "prbs", 3, extra={"plant.adc_range_v": 5.0})
    n_at = int((np.abs(load_recording(clipped).strain) >= 5.0 * 0.999).sum())
    assert n_at > 10
    cfg = tmp_path / "adc5.toml"
    cfg.write_text('extends = "rotflex"\n\n[plant]\nadc_range_v = 5.0\n')
    rc = cli(["identify", str(clipped), "--config", str(cfg), "--out", str(tmp_path / "f.toml"),
              "--json", str(tmp_path / "f.json"), "--quiet"])
    out = capsys.readouterr().out
    assert rc in (0, 1)
    said = [w for w in json.loads((tmp_path / "f.json").read_text())["warnings"] if "clipped" in w]
    assert len(said) == 1 and f"{n_at} strain sample(s) at the gauge ADC's +-5 V" in said[0], said
    assert "lower the excitation amplitude" in said[0] and said[0] in out
    # the fit's residuals are zero on those samples (the record marked, the Problem weighting them out)
    from sim_backend.identify import exclude_clipped
    rec = exclude_clipped(load_recording(clipped), 5.0, 10.0, [])
    assert int(rec.strain_excluded.sum()) == n_at and rec.theta_excluded is None
    from rtctl.run.config import load_run_config
    from sim_backend.rig_model import RigModel, base_config
    model = RigModel(base_config(load_run_config(str(cfg)).plant.factory_config()))
    pb = Problem(model, [rec], ["EI", "c"], model.base_values())
    x = pb.x0()
    res, J = pb.residuals(x), pb.jacobian(x)
    strain_rows = slice(len(rec.t), 2 * len(rec.t))
    assert (res[strain_rows][rec.strain_excluded] == 0).all() and (J[strain_rows][rec.strain_excluded] == 0).all()
    assert (res[strain_rows][~rec.strain_excluded] != 0).any() and pb.rows_used == 2 * len(rec.t) - n_at
