"""The Kalman filter's modal model carries the rig's tip mass: (2) with the payload's
inertia, m (L θ̈ + z̈(L)) = EI z'''(L) − T z'(L), as the simulator integrates it.
Checked against the simulator's own modes (`rtctl model modes`) and the closed-form
frequency equations with a tip mass (docs/sources.md "The paper")."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rtctl.cli.main import main as cli
from rtctl.estimation.kalman import KalmanDesign
from rtctl.rig import load_rig
from rtctl.run.config import KalmanSection
from sim_backend.commands import frequency_equation_roots
from sim_backend.model import LinkModel
from sim_backend.plant import SimConfig, SimPlant

TIP = 0.02                   # 20 g on the paper's 38 g link


def _rig_files(tmp_path, tip=TIP):
    rig = tmp_path / "payload.toml"
    rig.write_text(f'extends = "paper"\n[link]\nT = 0.0\ntip_mass = {tip!r}\n')
    cfg = tmp_path / "payload-sim.toml"
    cfg.write_text('extends = "paper-sim"\nrig = "payload.toml"\n')
    return rig, cfg


def _design(rig_path, modes):
    rig = load_rig(str(rig_path))
    plant = SimPlant(SimConfig(rig=str(rig_path)))
    info = plant.describe()
    return KalmanDesign(KalmanSection(modes=modes, theta_noise_rad=1e-4).for_rig(rig), info, info.strain, 1000.0), rig


def _closed_form_hz(link, hub, count):
    mu = link.tip_mass / (link.rho * link.L)
    r = math.inf if hub == "locked" else link.I / (link.rho * link.L ** 3)
    return np.array([(lam / link.L) ** 2 * math.sqrt(link.EI / link.rho) / (2 * math.pi)
                     for lam in frequency_equation_roots(r, count, mu)])


def test_the_filter_takes_the_rigs_tip_mass(tmp_path):
    rig_path, _ = _rig_files(tmp_path)
    design, rig = _design(rig_path, modes=3)
    assert design.cfg.tip_mass == TIP
    sim = LinkModel(rig.link)
    # hub-locked: the kept modes are the FD link's own (Craig-Bampton keeps them exactly)
    np.testing.assert_allclose(design.model.cantilever_hz, sim.natural_frequencies_hz("locked", 3), rtol=1e-10)
    # all modes kept: a change of coordinates, the simulator's hub-free modes exactly
    full = KalmanDesign(KalmanSection(modes=rig.link.segments, theta_noise_rad=1e-4).for_rig(rig), *_info(rig_path), 1000.0)
    np.testing.assert_allclose(full.model.frequencies_hz(4), sim.natural_frequencies_hz("free", 3), rtol=1e-9)
    # and without the payload the filter's first mode would be far off (> 15 %)
    plain = LinkModel(rig.link.with_overrides(tip_mass=0.0)).natural_frequencies_hz("locked", 1)[0]
    assert design.model.cantilever_hz[0] < 0.85 * plain


def _info(rig_path):
    info = SimPlant(SimConfig(rig=str(rig_path))).describe()
    return info, info.strain


@pytest.mark.parametrize("hub", ["locked", "free"])
def test_the_filters_modes_match_the_closed_form_and_model_modes(tmp_path, capsys, hub):
    rig_path, cfg = _rig_files(tmp_path)
    design, rig = _design(rig_path, modes=2)
    exact = _closed_form_hz(rig.link, hub, 2)
    kept = design.model.cantilever_hz if hub == "locked" else design.model.frequencies_hz(3)
    # 19 segments: the FD model is second order, 0.18 / 0.9 % off on the locked modes 1/2
    # (docs/simulator.md "Rig effects"); two kept modes add Craig-Bampton's upper-bound error
    # on the free ones (< 0.1 % on mode 1 here)
    assert np.all(np.abs(kept / exact - 1.0) < [0.003, 0.012])
    assert cli(["model", "modes", "--config", str(cfg), "--hub", hub, "--count", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tip_mass_kg"] == TIP
    np.testing.assert_allclose(out["closed_form_hz"], exact, rtol=1e-12)
    sim = np.array(out["frequencies_hz"])
    if hub == "locked":
        np.testing.assert_allclose(kept, sim, rtol=1e-10)
    else:
        assert abs(kept[0] / sim[0] - 1.0) < 1e-3 and np.all(kept >= sim * (1 - 1e-12))


def test_the_fd_error_falls_four_fold_per_doubling_hub_free():
    link = load_rig("paper").link.with_overrides(T=0.0, tip_mass=TIP)
    exact = _closed_form_hz(link, "free", 3)
    errs = [np.abs(LinkModel(link.with_overrides(segments=n)).natural_frequencies_hz("free", 3) / exact - 1.0)
            for n in (19, 38, 76)]
    for a, b in zip(errs, errs[1:]):
        assert np.all((3.8 < a / b) & (a / b < 4.2))


def test_the_frequency_equations_reduce_to_the_known_ones():
    # μ = 0: the cantilever's β_n L and the tip-free hub equation; r → ∞: the clamped beam with a tip mass
    from rtctl.rig import CANTILEVER_BETA_L
    np.testing.assert_allclose(frequency_equation_roots(math.inf, 5), CANTILEVER_BETA_L, rtol=1e-12)
    assert frequency_equation_roots(1e9, 3, 0.3) == pytest.approx(frequency_equation_roots(math.inf, 3, 0.3),
                                                                  rel=1e-6)


def test_no_tip_mass_leaves_the_filter_as_it_was():
    rig = load_rig("rotflex")
    assert KalmanSection().for_rig(rig).tip_mass == 0.0
    a = KalmanSection().for_rig(rig)
    info = SimPlant(SimConfig(rig="rotflex")).describe()
    d0 = KalmanDesign(a, info, info.strain, 500.0)
    d1 = KalmanDesign(KalmanSection(**{**a.__dict__, "tip_mass": None}), info, info.strain, 500.0)
    assert np.array_equal(d0.model.M, d1.model.M) and np.array_equal(d0.Ac, d1.Ac)


def test_a_closed_loop_run_on_a_payload_rig_needs_the_filter_to_know_it(tmp_path):
    # rotflex (Kalman estimator, HIFTC) with 10 g at the tip, released from 30 mm: the filter
    # built from the rig follows z(L) (RMS error 0.27 mm of 6.8 mm, measured); told no payload
    # (the filter before it carried the tip mass) its f1 is 27 % high (3.29 vs 2.59 Hz) and the run's
    # safety supervisor stops it (estimator_diverged), or its error is far larger
    import pyarrow.parquet as pq
    from rtctl.run.config import load_run_config
    from rtctl.run.runner import run

    rig = tmp_path / "payload.toml"
    rig.write_text('extends = "rotflex"\n[link]\ntip_mass = 0.01\n')
    base = {"rig": str(rig), "run.duration_s": 3.0, "run.pace": "lockstep", "telemetry.enabled": False,
            "plant.initial_tip_m": 0.03}
    errs = {}
    for label, extra in (("known", {}), ("ignored", {"estimator.kalman.tip_mass": 0.0})):
        cfg = load_run_config("rotflex", {**base, **extra})
        assert cfg.estimator.kalman.tip_mass == (0.01 if label == "known" else 0.0)
        r = run(cfg, record_dir=tmp_path / label, telemetry=False)
        t = pq.read_table(r.run_dir / "ticks.parquet")
        z, zt = t.column("z_tip").to_numpy(), t.column("true_z_tip").to_numpy()
        errs[label] = (r, float(np.sqrt(np.mean((z - zt) ** 2))), float(np.sqrt(np.mean(zt ** 2))))
    r, err, rms = errs["known"]
    assert r.ok and r.stop_reason == "completed" and err < 0.1 * rms
    r, err_ignored, _ = errs["ignored"]
    assert r.stop_reason == "estimator_diverged" or err_ignored > 5.0 * err
