"""`rtctl import`: CSV and MATLAB .mat logs (files the tests write) -> run
directories that identify reads; every bad input is one line."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.io import savemat

from rtctl.cli.main import main as cli
from sim_backend.identify import identify
from sim_backend.identify_check import cli_error_line as _error_line, hidden_draw, record_sim
from sim_backend.recording import load_recording

N, RATE = 1000, 500.0


def _signals():
    t = 0.002 + np.arange(N) / RATE
    th = 20.0 * np.sin(2 * math.pi * 0.7 * t)                # deg
    v = 2.0 * np.cos(2 * math.pi * 1.3 * t)                  # V
    a = 0.5 * np.sin(2 * math.pi * 3.1 * t)                  # deg (a link deflection angle)
    return t, th, v, a


def _check_run(out, th, v, a, angle=True):
    rec = load_recording(out)
    assert rec.rate_hz == RATE and len(rec.t) == N and rec.t[0] == 0.0
    np.testing.assert_allclose(rec.theta, np.deg2rad(th), rtol=1e-12)
    np.testing.assert_allclose(rec.command, v, rtol=1e-12)
    np.testing.assert_allclose(rec.strain, np.deg2rad(a) if angle else a, rtol=1e-12)
    assert rec.input_kind == "volts"
    schema = pq.read_schema(out / "ticks.parquet")
    assert schema.field("theta_meas").metadata[b"unit"] == b"rad"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["import"]["units"]["theta_meas"] == "rad"
    assert summary["import"]["strain_is_angle"] is angle
    return rec


def test_csv_with_comments_header_and_semicolons(tmp_path, capsys):
    t, th, v, a = _signals()
    f = tmp_path / "log.csv"
    body = "\n".join(f"{ti:.17g};{x:.17g};{y:.17g};{z:.17g}" for ti, x, y, z in zip(t, th, v, a))
    f.write_text("% exported by another tool\n# units: s deg V deg\ntime;theta;vm;alpha\n" + body + "\n")
    out = tmp_path / "run"
    assert cli(["import", "--signal", f"theta_meas={f}:theta:deg", "--signal", f"volts={f}:vm",
                "--signal", f"strain_v={f}:alpha:deg", "--out", str(out)]) == 0
    assert "500 Hz" in capsys.readouterr().out
    _check_run(out, th, v, a)


def test_mat_quarc_to_file_to_workspace_and_struct(tmp_path):
    t, th, v, a = _signals()
    # QUARC To File: [n_signals + 1, n], time in row 0
    savemat(tmp_path / "tofile.mat", {"rig": np.vstack([t, th, v, a])})
    out = tmp_path / "a"
    assert cli(["import", "--signal", f"theta_meas={tmp_path / 'tofile.mat'}:rig:0:deg",
                "--signal", f"volts={tmp_path / 'tofile.mat'}:rig:1",
                "--signal", f"strain_v={tmp_path / 'tofile.mat'}:rig:2:deg", "--out", str(out)]) == 0
    _check_run(out, th, v, a)
    # To Workspace arrays [n, 2] (time in column 0), one file per signal, the gauge in volts with a sign
    for name, x in (("vm", v), ("theta", th), ("alpha", a)):
        savemat(tmp_path / f"{name}.mat", {f"data_{name}": np.column_stack([t, x])})
    out = tmp_path / "b"
    assert cli(["import", "--signal", f"volts={tmp_path / 'vm.mat'}",
                "--signal", f"theta_meas={tmp_path / 'theta.mat'}::0:deg",
                "--signal", f"strain_v={tmp_path / 'alpha.mat'}::0:V:-1", "--out", str(out)]) == 0
    _check_run(out, th, v, -a, angle=False)
    # To Workspace "Structure With Time" and a map file
    savemat(tmp_path / "ws.mat", {"s": {"time": t, "signals": {"values": np.column_stack([th, v, a])}}})
    (tmp_path / "map.toml").write_text('[signals]\ntheta_meas = "ws.mat:s:0:deg"\nvolts = "ws.mat:s:1"\n'
                                       'strain_v = "ws.mat:s:2:deg"\n')
    out = tmp_path / "c"
    assert cli(["import", "--map", str(tmp_path / "map.toml"), "--out", str(out)]) == 0
    _check_run(out, th, v, a)


def test_bad_inputs_are_one_line(tmp_path, capsys):
    t, th, v, a = _signals()
    savemat(tmp_path / "x.mat", {"d": np.column_stack([t, th, v])})
    mat = tmp_path / "x.mat"
    out = str(tmp_path / "out")
    ok = ["--signal", f"volts={mat}:d:1"]
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={mat}:nope:0:deg", *ok, "--out", out])
    assert "no variable 'nope'" in line and "d" in line
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={mat}:d:0:furlong", *ok, "--out", out])
    assert "unknown unit 'furlong'" in line and "deg" in line
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={mat}:d:5:deg", *ok, "--out", out])
    assert "out of range" in line
    f = tmp_path / "ragged.csv"
    f.write_text("t,theta,vm\n0,1,2\n0.002,1\n")
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={f}:theta", "--signal", f"volts={f}:vm",
                                "--out", out])
    assert "ragged columns" in line and "row 2" in line
    tj = t.copy()
    tj[500:] += 0.0013
    savemat(tmp_path / "jit.mat", {"d": np.column_stack([tj, th, v])})
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={tmp_path / 'jit.mat'}:d:0:deg",
                                "--signal", f"volts={tmp_path / 'jit.mat'}:d:1", "--out", out])
    assert "non-uniform time" in line and "step 499" in line
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={mat}:d:0:deg", "--out", out])
    assert "exactly one applied command" in line
    line = _error_line(capsys, ["import", "--signal", f"theta_meas={tmp_path / 'gone.mat'}", *ok, "--out", out])
    assert "no such file" in line


def test_an_imported_record_identifies_as_the_original(tmp_path):
    # a simulator excite record exported as QUARC To File would write it, imported, identified
    src = record_sim(hidden_draw(3), tmp_path / "sim", 2.0, "multisine", 3)
    rec = load_recording(src)
    m = np.vstack([rec.t, np.rad2deg(rec.theta), rec.command, rec.strain])
    savemat(tmp_path / "log.mat", {"log": m})
    out = tmp_path / "imported"
    f = tmp_path / "log.mat"
    assert cli(["import", "--signal", f"theta_meas={f}:log:0:deg", "--signal", f"volts={f}:log:1",
                "--signal", f"strain_v={f}:log:2:V", "--out", str(out)]) == 0
    a = identify([str(src)], "rotflex")
    b = identify([str(out)], "rotflex")
    for k in ("EI", "I", "c", "strain_gain_v_per_curvature"):
        assert b.values[k] == pytest.approx(a.values[k], rel=1e-3), k
    assert not b.refused
