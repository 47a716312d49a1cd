"""`rtctl identify` recovers hidden link parameters from one excite run.

Rig realism on (the `rotflex` preset: SRV02 motor with back-EMF, 4096-count
encoder, noisy strain gauge, hub friction, no tip sensor, no tachometer) and
truth the fit is not told: EI, c, I, hub friction and the strain gain each
drawn within ±30 % of the preset (sim_backend.identify_check.hidden_draw).
The bounds are issue 11's done-when numbers; the method's own error on these
records is far below them (~0.1 %: sensor noise over thousands of samples),
so they hold on any machine.  The longer check over ten draws is
`python -m sim_backend.identify_check` (docs/identify.md).
"""

from __future__ import annotations

import json
import numpy as np
import pytest

from rtctl.cli.main import main as cli
from rtctl.run.config import load_run_config
from rtctl.rig import load_rig
from sim_backend.identify import identify, match_peaks, strain_peaks
from sim_backend.identify_check import BOUNDS, MODE_BOUND, NRMSE_BOUND, hidden_draw, preset_values, record_sim
from sim_backend.output_error import Problem, fit_nuisance, nrmse
from sim_backend.recording import load_recording
from sim_backend.rig_model import RigModel, base_config

FIT_S, HOLD_S = 4.0, 2.0
SEEDS = (1, 2, 3)


@pytest.fixture(scope="module")
def draws(tmp_path_factory):
    """Per seed: (truth, excite run to fit, PRBS run to hold out)."""
    out = {}
    for seed in SEEDS:
        truth = hidden_draw(seed)
        root = tmp_path_factory.mktemp(f"draw{seed}")
        out[seed] = (truth, record_sim(truth, root / "fit", FIT_S, "multisine", seed),
                     record_sim(truth, root / "hold", HOLD_S, "prbs", seed + 1000))
    return out


def test_draws_are_hidden_and_not_the_preset(draws):
    pre = preset_values()
    for truth, fit_dir, _ in draws.values():
        for k, v in truth.items():
            assert 0.7 * pre[k] <= v <= 1.3 * pre[k]
            assert abs(v / pre[k] - 1.0) > 1e-3          # not the preset itself
        # the record itself carries no true_* column the fit could use by mistake for θ/strain:
        rec = load_recording(fit_dir)
        assert not np.array_equal(rec.theta, rec.truth["true_theta"])   # encoder-quantised


@pytest.fixture(scope="module")
def identified(draws, tmp_path_factory):
    """`rtctl identify RUN --holdout HOLD --config rotflex --out F.toml --json F.json` per draw."""
    out = {}
    for seed, (truth, fit_dir, hold_dir) in draws.items():
        d = tmp_path_factory.mktemp(f"ident{seed}")
        toml, js = d / "fitted.toml", d / "fitted.json"
        code = cli(["identify", str(fit_dir), "--config", "rotflex", "--out", str(toml), "--json", str(js),
                    "--holdout", str(hold_dir), "--quiet"])
        assert code == 0
        out[seed] = (truth, toml, json.loads(js.read_text()))
    return out


@pytest.mark.parametrize("seed", SEEDS)
def test_identify_recovers_hidden_parameters(identified, seed):
    truth, _, data = identified[seed]
    p = data["params"]
    for k, lim in BOUNDS.items():
        assert abs(p[k] / truth[k] - 1.0) <= lim, (k, p[k], truth[k])
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    true_free = model.modes_hz({**model.base_values(), **truth}, 2)["free"]
    for f, ft in zip(data["modes_hz"]["free"], true_free):
        assert abs(f / ft - 1.0) <= MODE_BOUND
    assert data["holdout_nrmse"]["theta"] < NRMSE_BOUND and data["holdout_nrmse"]["strain_v"] < NRMSE_BOUND
    # every fitted key has a finite standard error; nothing flagged on a good excite run
    assert all(v is not None and v > 0 for v in data["stderr"].values())
    assert data["warnings"] == [], data["warnings"]


class ZDotDamped(RigModel):
    """The wrong structure: damping on the deflection rate ż only, not on the
    total velocity yθ̇ + ż that (1) damps (the rigid rotation undamped by c)."""

    def link(self, values):
        m = super().link(values)
        n = m.n
        m.C = np.zeros_like(m.C)
        m.C[1:, 1:] = np.diag(m.params.c * m.w)
        m.C[0, 0] = m.hub_damping
        m.A[n:, n:] = -np.linalg.solve(m.M, m.C)
        m._zoh_cache.clear()
        return m


def test_wrong_structure_fits_visibly_worse(draws):
    truth, fit_dir, hold_dir = draws[SEEDS[0]]
    rec, hold = load_recording(fit_dir), load_recording(hold_dir)
    base = base_config(load_run_config("rotflex").plant.factory_config())
    keys = ["EI", "c", "I", "hub_friction_nm_s", "motor_k_t", "strain_gain_v_per_curvature", "strain_offset_v"]
    scores = {}
    for cls in (RigModel, ZDotDamped):
        m = cls(base)
        start = match_peaks(m, m.base_values(), strain_peaks(rec), rec.rate_hz)
        pb = Problem(m, [rec], keys, start, fit_delay=True)
        sol = pb.solve(max_nfev=40)
        _, _, ps = fit_nuisance(m, pb.values(sol.x), hold, pb.delay_at(sol.x))
        scores[cls.__name__] = nrmse(hold.strain, ps)
    # the right model is at the sensor-noise floor; the wrong one carries a structural error
    assert scores["RigModel"] < 0.01
    assert scores["ZDotDamped"] > 5.0 * scores["RigModel"], scores


def test_cli_writes_a_run_config_and_the_json_the_issue_specifies(identified, capsys):
    truth, toml, data = identified[SEEDS[1]]
    assert set(data) == {"params", "stderr", "base", "modes_hz", "nrmse", "holdout_nrmse", "warnings",
                         "refused", "delay_periods", "delay_sensor_periods", "strain_unit", "correlation"}
    assert data["refused"] == [] and data["strain_unit"] == "V"
    keys = {"EI", "c", "I", "hub_friction_nm_s", "motor_k_t", "strain_gain_v_per_curvature", "strain_offset_v"}
    assert set(data["params"]) == set(data["stderr"]) == set(data["base"]) == keys
    assert data["base"]["EI"] == pytest.approx(preset_values()["EI"], rel=1e-12)
    assert set(data["modes_hz"]) == {"free", "locked"} and len(data["modes_hz"]["free"]) == 2
    assert set(data["nrmse"]) == set(data["holdout_nrmse"]) == {"theta", "strain_v"}
    # FILE.toml is a run config extending BASE with rig = the one rig file FILE.rig.toml: the
    # fitted values reach the simulator, the estimator and the controller from that file
    rig_file = toml.with_name(toml.stem + ".rig.toml")
    assert f'rig = "{rig_file.name}"' in toml.read_text()
    cfg = load_run_config(str(toml))
    assert cfg.plant.name == "sim" and cfg.rig == str(rig_file.resolve())
    rig = load_rig(str(rig_file))
    assert "EI" not in cfg.plant.options                      # the fit is stated once, in the rig file
    for k in ("EI", "c", "I"):
        assert getattr(rig.link, k) == data["params"][k]      # written exactly (repr floats)
    assert rig.friction.hub_viscous_nm_s == data["params"]["hub_friction_nm_s"]
    assert rig.motor_params.k_t == data["params"]["motor_k_t"]
    assert rig.sensors.gauge.v_per_curvature == data["params"]["strain_gain_v_per_curvature"]
    from sim_backend.plant import create_plant
    sim = create_plant(cfg.plant.factory_config())
    assert sim.params == rig.link and sim.motor == rig.motor_params
    # the controller's model: the fitted link (rotflex's own EI_nom, rho_nom restated with it)
    assert (cfg.controller.params["I_nom"], cfg.controller.params["EI_nom"]) == (rig.link.I, rig.link.EI)
    assert cfg.estimator.curvature_per_volt == pytest.approx(1.0 / data["params"]["strain_gain_v_per_curvature"])
    assert cfg.controller.name == load_run_config("rotflex").controller.name
    # ... and the Kalman filter's model is the identified link (rotflex runs state = "kalman")
    assert cfg.estimator.state == "kalman"
    for k in ("EI", "c", "I", "hub_friction_nm_s"):
        assert getattr(cfg.estimator.kalman, k) == pytest.approx(data["params"][k], rel=1e-12), k
    # ... and runs: its twin of the rig, lockstep, a short closed-loop run
    from rtctl.run.runner import run
    r = run(load_run_config(str(toml), {"run.pace": "lockstep", "run.duration_s": 0.5,
                                        "telemetry.enabled": False}), record_dir=None, telemetry=False)
    assert r.ok


def test_flat_direction_is_flagged(draws):
    """Back-EMF (∝ g K_g k_m), hub friction and g = η K_g k_t / R_m: with k_t, R_m and
    the friction all free only two combinations are identified."""
    _, fit_dir, _ = draws[SEEDS[2]]
    ident = identify([str(fit_dir)], "rotflex",
                     fit="EI,c,I,hub_friction_nm_s,motor_k_t,motor_R_m,strain_gain_v_per_curvature")
    flat = [w for w in ident.warnings if "flat direction" in w]
    assert len(flat) == 1 and "motor_R_m" in flat[0] and "motor_k_t" in flat[0], ident.warnings
    assert "motor_R_m" not in ident.keys and "motor_k_t" in ident.keys       # one held, the other fitted
    assert ident.values["motor_R_m"] == ident.base["motor_R_m"]


def test_base_given_as_a_file_the_documented_way(draws, tmp_path):
    """docs/identify.md step 1: a site file extending rotflex with the measured
    rho and L; FILE.toml written elsewhere extends it by a relative path."""
    _, fit_dir, _ = draws[SEEDS[0]]
    site = tmp_path / "site" / "my-rig.toml"
    site.parent.mkdir()
    site.write_text('extends = "rotflex"\n[plant]\nrho = 0.15513126491646778\nL = 0.419\n')
    out = tmp_path / "fits" / "my-rig-fitted.toml"
    assert cli(["identify", str(fit_dir), "--config", str(site), "--out", str(out), "--quiet"]) == 0
    assert 'extends = "../site/my-rig.toml"' in out.read_text()
    cfg = load_run_config(str(out))
    # the base's own [plant] keys are restated (they would hide the rig's), the fit is in the rig file
    assert cfg.plant.options["rho"] == 0.15513126491646778 and "EI" not in cfg.plant.options
    assert load_rig(cfg.rig).link.rho == 0.15513126491646778 and load_rig(cfg.rig).link.EI != load_rig("rotflex").link.EI
