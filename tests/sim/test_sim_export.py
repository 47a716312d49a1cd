"""`rtctl model export`: the rig's linear model for numpy / MATLAB / python-control,
and `rtctl model modes --config`."""

from __future__ import annotations

import json
import math
import runpy

import numpy as np
import pytest
import scipy.io

from rtctl.cli.main import main as cli


@pytest.fixture(scope="module")
def undamped(tmp_path_factory):
    """rotflex's link driven by an ideal torque source with no damping: the poles are ±j ω_i."""
    path = tmp_path_factory.mktemp("export") / "undamped.toml"
    path.write_text('extends = "rotflex"\n[plant]\nc = 0.0\nhub_friction_nm_s = 0.0\nactuator = "torque"\n'
                    'EI = 0.25\n')
    return path


def modes(capsys, config, count):
    assert cli(["model", "modes", "--config", str(config), "--count", str(count), "--json"]) == 0
    return json.loads(capsys.readouterr().out)["frequencies_hz"]


def test_modes_reads_a_config(capsys, undamped):
    """--config takes the link of the config's [plant] (here EI = 0.25 instead of rotflex's)."""
    f_cfg = modes(capsys, undamped, 3)
    f_pre = modes(capsys, "rotflex", 3)
    assert cli(["model", "modes", "--preset", "rotflex", "--count", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frequencies_hz"] == f_pre
    assert f_cfg[0] != pytest.approx(f_pre[0], rel=1e-3)


@pytest.mark.parametrize("fmt", ["npz", "mat"])
def test_export_poles_are_the_modes(capsys, tmp_path, undamped, fmt):
    f = modes(capsys, undamped, 5)
    out = tmp_path / f"m.{fmt}"
    assert cli(["model", "export", str(undamped), "--format", fmt, "--continuous", "--out", str(out)]) == 0
    d = np.load(out) if fmt == "npz" else scipy.io.loadmat(out)
    A, B, C, D = d["A"], d["B"], d["C"], d["D"]
    assert float(np.ravel(d["dt"])[0]) == 0.0
    assert A.shape == (40, 40) and B.shape == (40, 1) and C.shape == (4, 40) and D.shape == (4, 1)
    assert [s.strip() for s in d["output_names"]] == ["theta", "z_tip", "zpp0", "strain_v"]
    assert d["input_units"][0].strip() == "N m" and d["state_names"][0].strip() == "theta"
    lam = np.linalg.eigvals(A)
    osc = np.sort(lam.imag[lam.imag > 1e-6]) / (2 * math.pi)
    assert np.allclose(osc[:5], f, rtol=1e-9)
    assert np.max(np.abs(lam.real)) < 1e-6 * np.max(np.abs(lam))       # undamped
    # discrete at 1 kHz: z = e^{jω/1000}, the same frequencies below Nyquist
    assert cli(["model", "export", str(undamped), "--format", fmt, "--rate", "1000", "--out", str(out)]) == 0
    d = np.load(out) if fmt == "npz" else scipy.io.loadmat(out)
    assert float(np.ravel(d["dt"])[0]) == 1e-3
    z = np.linalg.eigvals(d["A"])
    fz = np.angle(z[z.imag > 1e-9]) / (2 * math.pi * 1e-3)      # the modes above 500 Hz alias
    for fi in (v for v in f if v < 500.0):
        assert np.min(np.abs(fz - fi)) < 1e-7 * fi


def test_export_python_control(capsys, tmp_path, undamped):
    control = pytest.importorskip("control")
    f = modes(capsys, undamped, 3)
    out = tmp_path / "m.py"
    assert cli(["model", "export", "--config", "rotflex", "--format", "python-control", "--rate", "500",
                "--out", str(out)]) == 0
    sys_ = runpy.run_path(str(out))["sys"]
    assert isinstance(sys_, control.StateSpace) and sys_.dt == 0.002
    assert sys_.output_labels == ["theta", "z_tip", "zpp0", "strain_v"] and sys_.input_labels == ["volts"]
    # the mat file loads into control.StateSpace too, and has the same poles
    assert cli(["model", "export", str(undamped), "--format", "mat", "--continuous",
                "--out", str(tmp_path / "u.mat")]) == 0
    d = scipy.io.loadmat(tmp_path / "u.mat")
    p = control.ss(d["A"], d["B"], d["C"], d["D"]).poles()
    assert np.allclose(np.sort(p.imag[p.imag > 1e-6])[:3] / (2 * math.pi), f, rtol=1e-9)


@pytest.mark.parametrize("argv, message", [
    (["--format", "xls", "--out", "{tmp}/m"], "--format 'xls' is not allowed"),
    (["--format", "npz", "--rate", "0", "--out", "{tmp}/m"], "--rate = '0' is out of range"),
    (["--format", "npz", "--out", "{tmp}/nodir/m"], "must be a file in an existing directory"),
])
def test_export_operator_errors(capsys, tmp_path, argv, message):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert cli(["model", "export", "--config", "rotflex", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error:") and message in err and "Traceback" not in err
