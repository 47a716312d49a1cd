"""The model's frequency response against the record's Welch estimate (sim_backend.frequency)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from rtctl.cli.main import main as cli
from rtctl.run.config import load_run_config
from sim_backend import frequency as fr
from sim_backend.identify_check import hidden_draw, record_sim
from sim_backend.recording import load_recording
from sim_backend.rig_model import base_config


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A hidden rig, its twin config (the truth), a 30 s PRBS record of it."""
    truth = hidden_draw(11)
    root = tmp_path_factory.mktemp("frequency")
    twin = root / "twin.toml"
    twin.write_text('extends = "rotflex"\n[plant]\n' + "".join(f"{k} = {v!r}\n" for k, v in truth.items()))
    base = base_config(load_run_config(str(twin)).plant.factory_config())
    return base, twin, record_sim(truth, root / "rec", 30.0, "prbs", 11)


def error_ratios(base, rec_dir):
    """|Ĥ − H| / (|H| ε) over the excited band (0.5..60 Hz, γ² > 0.5), both channels."""
    rec = load_recording(rec_dir)
    emp = fr.empirical(rec)
    model = fr.analytic(base, rec.rate_hz, 0.0, emp.f[1:])
    out = []
    for ch in fr.CHANNELS:
        H, eps, g2 = emp.H[ch][1:], emp.relative_error(ch)[1:], emp.coherence[ch][1:]
        band = (emp.f[1:] > 0.5) & (emp.f[1:] < 60.0) & (g2 > 0.5)
        assert band.sum() > 150
        out.append(np.abs(H[band] - model[ch][band]) / (np.abs(model[ch][band]) * eps[band]))
    return np.concatenate(out)


def test_model_response_is_the_estimate_within_its_random_error(rig):
    """With magnitude and phase errors each of relative std ε, |Ĥ − H|/(|H| ε) is χ with two
    degrees of freedom: P(> 3) = e^{−4.5} ≈ 1 %, median √(2 ln 2) ≈ 1.18 (ε counts only the
    non-overlapping segments, so it is if anything large). The leakage bias at the sharp
    pole-zero pairs is not in ε: a few percent of the frequencies are allowed outside."""
    base, _twin, rec_dir = rig
    r = error_ratios(base, rec_dir)
    assert np.mean(r < 3.0) > 0.95
    assert 0.6 < np.median(r) < 1.6
    # a model 20 % too stiff is far outside the estimate's error
    wrong = error_ratios(dataclasses.replace(base, EI=1.2 * base.link_params().EI), rec_dir)
    assert np.mean(wrong < 3.0) < 0.5 and np.median(wrong) > 5.0


def test_analytic_response_is_the_simulated_one(rig):
    """The analytic H at a frequency is the steady state of the model driven by that sine
    (the same ZOH, one period late: the command of tick k acts over period k + 1)."""
    base, _twin, rec_dir = rig
    rec = load_recording(rec_dir)
    f = 7.0
    H1 = fr.analytic(base, rec.rate_hz, 1.0, np.array([f]))["theta"][0]
    H0 = fr.analytic(base, rec.rate_hz, 0.0, np.array([f]))["theta"][0]
    assert H1 == pytest.approx(H0 * np.exp(-2j * np.pi * f / rec.rate_hz), rel=1e-12)
    half = fr.analytic(base, rec.rate_hz, 0.5, np.array([f]))["theta"][0]
    assert abs(half) == pytest.approx(abs(H0), rel=1e-3)               # a half period: phase only
    assert np.angle(half / H0) == pytest.approx(-np.pi * f / rec.rate_hz, rel=2e-2)


def test_replay_writes_the_bode_figure(rig, tmp_path, capsys):
    _base, twin, rec_dir = rig
    out = tmp_path / "rp"
    assert cli(["replay", str(rec_dir), "--config", str(twin), "--out", str(out)]) == 0
    assert "bode.png" in capsys.readouterr().out
    png = (out / "bode.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 30_000
