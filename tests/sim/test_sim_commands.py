"""`rtctl model modes|response` and `rtctl bench-sim` through the real CLI."""

import json
import math

import numpy as np
import pytest

from rtctl.cli.main import main
from sim_backend.plant import create_plant

BETA_L = (1.8751040687, 4.6940911330, 7.8547574382)


def run_json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_modes_locked_json_matches_cantilever(capsys):
    out = run_json(capsys, ["model", "modes", "--segments", "76", "--hub", "locked",
                            "--tension", "0", "--json"])
    f = out["frequencies_hz"]
    exact = [(b / 0.419) ** 2 * math.sqrt(0.157 / 0.1) / (2 * math.pi) for b in BETA_L]
    assert np.all(np.abs(np.array(f[:3]) - exact) / exact < 0.005)
    assert out["segments"] == 76 and out["hub"] == "locked"


def test_modes_free_excludes_rigid_mode(capsys):
    out = run_json(capsys, ["model", "modes", "--segments", "19", "--hub", "free", "--json"])
    f = out["frequencies_hz"]
    assert f[0] > 1.0 and f == sorted(f)               # no 0 Hz rigid mode
    assert out["tension_n"] == 0.1 and "closed_form_hz" not in out
    out0 = run_json(capsys, ["model", "modes", "--hub", "free", "--tension", "0", "--json"])
    assert out0["frequencies_hz"][0] < f[0]            # tension stiffens
    assert abs(out0["rel_error"][0]) < 0.005


def test_modes_text_output(capsys):
    assert main(["model", "modes", "--hub", "locked", "--tension", "0"]) == 0
    text = capsys.readouterr().out
    assert "f_model [Hz]" in text and "3.98" in text


def test_response_json_matches_lockstep_plant(capsys):
    out = run_json(capsys, ["model", "response", "--torque", "0.05", "--duration", "2",
                            "--times", "0.25,1,2", "--json"])
    assert out["t_s"] == [0.25, 1.0, 2.0]
    plant = create_plant({})
    plant.open(1000.0, "lockstep")
    plant.read()
    got = {}
    for k in range(1, 2001):
        plant.write(0.05)
        m = plant.read()
        if k in (250, 1000, 2000):
            got[k] = (m.true_theta, m.true_z_tip)
    for i, k in enumerate((250, 1000, 2000)):
        assert out["theta_rad"][i] == pytest.approx(got[k][0], rel=1e-8)
        assert out["zL_m"][i] == pytest.approx(got[k][1], rel=1e-6, abs=1e-12)
    # early on the rigid-body estimate τ t²/(2 J) holds roughly (J = I + ρL³/3)
    J = 0.0038 + 0.1 * 0.419 ** 3 / 3
    assert out["theta_rad"][0] == pytest.approx(0.05 * 0.25 ** 2 / (2 * J), rel=0.05)
    assert out["zL_m"][0] < 0                          # the tip lags the hub


@pytest.mark.parametrize("argv,msg", [
    (["model", "modes", "--segments", "3"], "--segments = '3' is out of range"),
    (["model", "modes", "--segments", "x"], "--segments = 'x' is not an integer"),
    (["model", "modes", "--hub", "spinning"], "--hub = 'spinning'"),
    (["model", "modes", "--tension", "-1"], "--tension = '-1' is out of range"),
    (["model", "modes", "--preset", "lab"], "unknown link preset 'lab'"),
    (["model", "response", "--torque", "a", "--duration", "1", "--times", "1"], "--torque = 'a'"),
    (["model", "response", "--torque", "1", "--duration", "1", "--times", "2"], "outside [0, --duration"),
    (["model", "response", "--torque", "1", "--duration", "1", "--times", "x"], "--times = 'x'"),
    (["model", "response", "--torque", "1", "--duration", "0", "--times", "0"], "--duration = '0'"),
])
def test_bad_cli_values_are_one_line_errors(capsys, argv, msg):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error: ") and msg in err and err.count("\n") == 1


def test_bench_sim_quick_json(capsys):
    out = run_json(capsys, ["bench-sim", "--quick", "--scenarios", "50", "--json"])
    assert out["plant_read_write_us"][0] > 0 and out["explicit"]["realtime_factor"] > 0
    assert out["batch_shared"]["scenarios"] == 50


def test_model_check_json(capsys):
    out = run_json(capsys, ["model", "check", "--energy-duration", "2", "--agree-duration", "1",
                            "--json"])
    assert out["energy_drift_zoh"] <= 1e-9 and out["energy_drift_explicit"] <= 1e-3
    assert out["max_abs_dtheta_rad"] < 1e-4 and out["max_abs_dzL_m"] < 1e-4
    assert out["max_abs_zL_m"] > 1e-3
