"""Bad input to `rtctl identify` / `rtctl replay`: one line `rtctl: error: ...`
naming the problem and the fix, exit code 2, never a traceback."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rtctl.run.config import load_run_config
from rtctl.run.runner import run
from sim_backend.identify_check import (cli_error_line, excite_overrides, hidden_draw, record_sim,
                                        rewrite_ticks)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """A short excite run of a hidden rig (2 s)."""
    return record_sim(hidden_draw(7), tmp_path_factory.mktemp("good"), 2.0, "multisine", 7)


_error_line = cli_error_line


def _identify(capsys, run_dir, tmp_path, *extra) -> str:
    return _error_line(capsys, ["identify", str(run_dir), "--config", "rotflex", "--out",
                                str(tmp_path / "out.toml"), "--quiet", *extra])


def test_run_dir_without_ticks(capsys, tmp_path):
    d = tmp_path / "20261216-000000"
    d.mkdir()
    (d / "summary.json").write_text("{}")
    line = _identify(capsys, d, tmp_path)
    assert "no ticks.parquet" in line and "rtctl run" in line
    assert "does not exist" in _identify(capsys, tmp_path / "nope", tmp_path)


@pytest.mark.parametrize("estimator, why", [
    # the differentiator sees a still encoder: the command never leaves 0
    ("filters", "the applied command is constant"),
    # the Kalman filter's command moves (the gauge's noise through the filter), the hub
    # does not: the encoder toggles one count -- no excitation either
    ("kalman", "the hub never moved beyond its sensor's resolution"),
])
def test_record_without_excitation_names_the_parameters(capsys, tmp_path, estimator, why):
    # a PD hold at the start angle from rest
    o = excite_overrides(2.0)
    o.update({"controller.name": "pdc", "run.theta_d": 0.0, "plant.initial_tip_m": 0.0,
              "estimator.state": estimator})
    o = {k: v for k, v in o.items() if not k.startswith("controller.params")}
    r = run(load_run_config("rotflex", o), record_dir=tmp_path / "rec", telemetry=False)
    line = _identify(capsys, r.run_dir, tmp_path)
    assert "no excitation" in line and why in line, line
    for k in ("EI", "c", "I", "hub_friction_nm_s", "motor_k_t"):
        assert k in line
    assert "--controller excite" in line


def test_record_from_another_rig(capsys, tmp_path):
    # the QUBE-Servo 3 motor (0.056 N m) and a 2048-count encoder, identified against rotflex (SRV02)
    o = excite_overrides(1.5)
    o.update({"plant.actuator": "qube-servo3", "plant.encoder_counts_per_rev": 2048,
              "plant.initial_tip_m": 0.0})
    r = run(load_run_config("rotflex", o), record_dir=tmp_path / "rec", telemetry=False)
    line = _identify(capsys, r.run_dir, tmp_path)
    assert "different rig than the config 'rotflex'" in line
    assert "BASE" not in line and "Identify it" not in line and "qube-servo3 for a QUBE" not in line
    assert "0.05627 N m" in line and "3.068 mrad" in line and "--config" in line


_rewrite = rewrite_ticks


def test_nan_samples(capsys, tmp_path, good):
    def nan_strain(cols):
        cols["strain_v"][700:705] = np.nan
    d = _rewrite(good, tmp_path / "nan", nan_strain)
    line = _identify(capsys, d, tmp_path)
    assert "strain_v has 5 NaN" in line and "sample 700" in line and "re-record" in line


def test_excite_runs_on_the_model_free_estimator(good):
    # rotflex selects the Kalman filter; an excite run must not see the link through BASE's model
    summary = json.loads((good / "summary.json").read_text())
    assert summary["config"]["estimator"]["state"] == "kalman"
    assert "differentiator" in summary["estimator"]["theta_dot"], summary["estimator"]


def test_record_without_the_raw_angle_from_a_kalman_run(capsys, tmp_path, good):
    # before `theta_meas` a record had only the estimate `theta`: the Kalman filter's is not the encoder
    def drop_raw(cols):
        del cols["theta_meas"]
    d = _rewrite(good, tmp_path / "old", drop_raw)
    line = _identify(capsys, d, tmp_path)
    assert "no theta_meas column" in line and "'kalman'" in line and "re-record" in line


def test_truncated_parquet(capsys, tmp_path, good):
    d = tmp_path / "cut"
    shutil.copytree(good, d)
    data = (d / "ticks.parquet").read_bytes()
    (d / "ticks.parquet").write_bytes(data[: len(data) // 2])
    line = _identify(capsys, d, tmp_path)
    assert "truncated or not a parquet file" in line and "re-record" in line
    # replay reads records the same way
    line = _error_line(capsys, ["replay", str(d), "--config", "rotflex"])
    assert "truncated" in line


def test_bad_options(capsys, tmp_path, good):
    assert "measured (scale and ruler)" in _identify(capsys, good, tmp_path, "--fit", "EI,rho")
    assert "not a fittable [plant] key" in _identify(capsys, good, tmp_path, "--fit", "EI,stiffness")
    line = _error_line(capsys, ["identify", str(good), "--config", "rotflex", "--out", str(tmp_path / "x.txt")])
    assert "must be a .toml file" in line
    line = _error_line(capsys, ["identify", str(good), "--config", "rotflex", "--out", str(tmp_path / "x.toml"),
                                "--holdout", str(good)])
    assert "both fitted and held out" in line
    line = _error_line(capsys, ["identify", str(good), "--config", "qube-servo3", "--out", str(tmp_path / "x.toml")])
    assert "describe the rig as the simulator" in line
