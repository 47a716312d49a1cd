"""`rtctl replay`: the model driven by a record's applied command, against the record."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rtctl.cli.main import main as cli
from rtctl.run.config import load_run_config
from sim_backend.identify_check import hidden_draw, record_sim
from sim_backend.recording import load_recording
from sim_backend.replay import replay
from sim_backend.rig_model import RigModel, base_config


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A hidden rig, a run config holding its truth (a perfect identification), a record."""
    truth = hidden_draw(11)
    root = tmp_path_factory.mktemp("replay")
    twin = root / "twin.toml"
    twin.write_text('extends = "rotflex"\n[plant]\n' + "".join(f"{k} = {v!r}\n" for k, v in truth.items()))
    return truth, twin, record_sim(truth, root / "rec", 2.0, "prbs", 11)


def test_the_model_is_the_plants_own_to_the_bit(rig):
    """RigModel drives the same driven_model/ZOH product as SimPlant: the true
    θ and z(L) the plant recorded are reproduced exactly from the applied volts."""
    truth, twin, rec_dir = rig
    rec = load_recording(rec_dir)
    model = RigModel(base_config(load_run_config(str(twin)).plant.factory_config()))
    th, _zpp, zl = model.simulate(model.base_values(), rec, with_tip=True)
    assert np.array_equal(th, rec.truth["true_theta"])
    assert np.array_equal(zl, rec.truth["true_z_tip"])


def test_fractional_delay_is_the_exact_zoh_of_a_late_command(rig):
    """A command half a period late at 1 kHz == the plain ZOH at 2 kHz with the
    command held one 2 kHz step late (same model, exact both ways)."""
    import dataclasses
    truth, twin, rec_dir = rig
    rec = load_recording(rec_dir)
    model = RigModel(base_config(load_run_config(str(twin)).plant.factory_config()))
    v = model.base_values()
    th_half, k_half = model.simulate(v, rec, delay=0.5)
    fine = dataclasses.replace(rec, rate_hz=2 * rec.rate_hz, grid=2 * rec.grid)
    # the held command on the 2 kHz grid is the 1 kHz one repeated: shift it by one fine step
    u = np.concatenate([[0.0], np.repeat(rec.input_on_grid(0), 2)])[:fine.periods]
    th_fine, k_fine = model.simulate(v, fine, u=u)
    scale = np.max(np.abs(th_fine)) + np.max(np.abs(k_fine))
    assert np.max(np.abs(th_half - th_fine)) < 1e-9 * scale
    assert np.max(np.abs(k_half - k_fine)) < 1e-9 * scale
    th0, _ = model.simulate(v, rec, delay=0.0)
    assert np.max(np.abs(th_half - th0)) > 1e-6 * scale     # and the delay does matter


def test_replay_writes_png_rrd_json_with_nrmse(rig, tmp_path, capsys):
    truth, twin, rec_dir = rig
    out = tmp_path / "out"
    assert cli(["replay", str(rec_dir), "--config", str(twin), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "NRMSE theta" in text and "true_z_tip" in text
    data = json.loads((out / "replay.json").read_text())
    n = data["nrmse"]
    # the twin is the truth: only the sensors differ (quantisation, gauge noise), and
    # the session's zeros replay fits from them (θ zero, strain offset, initial tip)
    assert n["theta"] < 0.05 and n["strain_v"] < 0.01
    assert n["true_theta"] < 0.005 and n["true_z_tip"] < 0.005
    png = (out / "replay.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    rrd = out / "replay.rrd"
    assert rrd.stat().st_size > 10_000
    # the preset (the wrong EI, I, ... for this rig) replays visibly worse
    pre = replay(str(rec_dir), "rotflex").nrmse
    assert pre["strain_v"] > 10 * n["strain_v"]


def test_a_rig_file_config_replays_like_the_plant_keys(rig, tmp_path):
    """The truth written as one rig file (what `rtctl identify` writes) and a run
    config that names it: replay's model is the same, to the bit."""
    truth, twin, rec_dir = rig
    where = {"EI": "link", "c": "link", "I": "link", "hub_friction_nm_s": "friction",
             "strain_gain_v_per_curvature": "sensors.gauge", "strain_offset_v": "sensors.gauge"}
    name = {"hub_friction_nm_s": "hub_viscous_nm_s", "strain_gain_v_per_curvature": "v_per_curvature",
            "strain_offset_v": "offset_v"}
    tables: dict = {}
    for k, v in truth.items():
        tables.setdefault(where[k], []).append(f"{name.get(k, k)} = {v!r}")
    (tmp_path / "lab.rig.toml").write_text('extends = "rotflex"\n' + "".join(
        f"[{t}]\n" + "\n".join(lines) + "\n" for t, lines in tables.items()))
    (tmp_path / "lab.toml").write_text('extends = "rotflex"\nrig = "lab.rig.toml"\n')
    rec = load_recording(rec_dir)
    a = RigModel(base_config(load_run_config(str(twin)).plant.factory_config()))
    b = RigModel(base_config(load_run_config(str(tmp_path / "lab.toml")).plant.factory_config()))
    assert a.base_values() == b.base_values()
    th_a, zpp_a = a.simulate(a.base_values(), rec)[:2]
    th_b, zpp_b = b.simulate(b.base_values(), rec)[:2]
    assert np.array_equal(th_a, th_b) and np.array_equal(zpp_a, zpp_b)
    r = replay(str(rec_dir), str(tmp_path / "lab.toml"))
    assert r is not None
