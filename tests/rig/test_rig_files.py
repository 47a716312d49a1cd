"""Rig files: loading, one-line errors, extends, the write/load round trip, and
run configs that name a rig (by name, by a file path, and the old [plant] preset)."""

import math
import subprocess
import sys

import pytest

from rtctl.run.config import load_run_config
from rtctl.control.gains import nominal_params
from rtctl.core.errors import ConfigError
from rtctl.rig import Link, MotorDrive, load_rig, rig_names, rig_toml
from rtctl.rig.motor import MOTORS


def test_shipped_rigs_load():
    assert {"paper", "rotflex", "qube-servo2", "qube-servo3"} <= set(rig_names())
    r = load_rig("rotflex")
    assert r.link.L == 0.419 and r.link.I == 2.1e-3 and r.link.mass == pytest.approx(0.065)
    assert r.link.cantilever_hz() == pytest.approx(3.3)              # EI's derivation
    assert r.link.c / (2.0 * r.link.rho * 2.0 * math.pi * 3.3) == pytest.approx(0.01)   # 1 % damping
    assert r.actuator == "srv02" and r.motor_params is MOTORS["srv02"]
    q = load_rig("qube-servo3")                                      # extends rotflex
    assert q.link == r.link and q.actuator == "qube-servo3" and q.sensors.tachometer
    assert load_rig("paper").drive.is_torque_source and load_rig().link == load_rig("paper").link


def test_motor_drive_is_the_one_torque_volts_model():
    m = MOTORS["srv02"]
    d = MotorDrive(m)
    g = m.torque_per_amp / m.R_m
    assert d.input_gain == g and d.emf_damping == g * m.emf_per_rad_s
    assert d.hub_damping(0.015) == g * m.emf_per_rad_s + 0.015
    assert d.torque_for_volts(d.volts_for_torque(0.3, 2.0), 2.0) == pytest.approx(0.3)
    assert d.current_a(5.0, 1.0) == (5.0 - m.emf_per_rad_s * 1.0) / m.R_m
    t = MotorDrive()
    assert (t.input_gain, t.emf_damping, t.hub_damping(0.01)) == (1.0, 0.0, 0.01)


@pytest.mark.parametrize("text, match", [
    ("[link]\nEI = 0.1\n", r"missing key rig\.link\.rho"),
    ("[link]\nEI = 0.1\nrho = 0.1\nL = 0.4\nI = -1.0\n", r"link\.I"),
    ("[link]\nEI = 0.1\nrho = 0.1\nL = 0.4\nI = 1.0\nmass = 3\n", r"unknown key rig\.link\.mass"),
    ('extends = "rotflex"\n[motor]\nmodel = "maxon"\n', r"rig\.motor\.model"),
    ('extends = "nope"\n', r"unknown rig 'nope'"),
    ('extends = "rotflex"\n[sensors.gauge]\nposition_m = 0.5\n', r"position_m"),
    ('extends = "rotflex"\n[friction]\ncoulomb_nm = 0.01\nstiction_nm = 0.005\n', r"stiction_nm"),
    ('extends = "rotflex"\n[link]\ntip_mass = -0.01\n', r"link\.tip_mass"),
    ('extends = "rotflex"\n[motor]\nmodel = "torque"\nR_m = 3.0\n', r"needs a motor model"),
    ('extends = "rotflex"\n[motor]\nR_m = -3.0\n', r"motor\.R_m = -3"),
    ("[link\n", r"not valid TOML"),
])
def test_rig_file_errors_are_one_line(tmp_path, text, match):
    p = tmp_path / "lab.toml"
    p.write_text(text, "utf-8")
    with pytest.raises(ConfigError, match=match) as e:
        load_rig(str(p))
    assert "\n" not in str(e.value) and "lab.toml" in str(e.value)


def test_unknown_rig_and_missing_file_and_cycle(tmp_path):
    with pytest.raises(ConfigError, match="unknown rig 'lab'; rigs: paper"):
        load_rig("lab")
    with pytest.raises(ConfigError, match="cannot read rig file"):
        load_rig(str(tmp_path / "none.toml"))
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n', "utf-8")
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n', "utf-8")
    with pytest.raises(ConfigError, match="cycle"):
        load_rig(str(tmp_path / "a.toml"))


def test_a_lab_rig_extends_a_shipped_one_relative_paths_from_the_file(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text('extends = "rotflex"\n[link]\nI = 0.0025\n', "utf-8")
    (tmp_path / "lab.toml").write_text('extends = "sub/base.toml"\n[friction]\nhub_viscous_nm_s = 0.02\n',
                                       "utf-8")
    r = load_rig(str(tmp_path / "lab.toml"))
    rot = load_rig("rotflex")
    assert r.link == Link(**{**vars(rot.link), "I": 0.0025}) and r.friction.hub_viscous_nm_s == 0.02
    assert r.motor == rot.motor and r.sensors == rot.sensors


@pytest.mark.parametrize("name", ["paper", "rotflex", "qube-servo3"])
def test_written_rig_file_loads_to_the_same_rig(tmp_path, name):
    rig = load_rig(name)
    p = tmp_path / "w.toml"
    p.write_text(rig_toml(rig, header="a test", comments={"link.EI": "fitted"}), "utf-8")
    assert load_rig(str(p)) == rig


def test_run_config_names_a_rig_file_relative_to_itself(tmp_path):
    rig = load_rig("rotflex")
    (tmp_path / "rigs").mkdir()
    (tmp_path / "rigs" / "lab.toml").write_text(
        'extends = "rotflex"\n[link]\nEI = 0.2\n[friction]\nhub_viscous_nm_s = 0.02\n', "utf-8")
    (tmp_path / "run.toml").write_text('extends = "rotflex"\nrig = "rigs/lab.toml"\n', "utf-8")
    cfg = load_run_config(str(tmp_path / "run.toml"))
    assert cfg.rig == str((tmp_path / "rigs" / "lab.toml").resolve())
    k = cfg.estimator.kalman                       # the filter's model is the lab's rig
    assert (k.EI, k.rho, k.I, k.hub_friction_nm_s) == (0.2, rig.link.rho, rig.link.I, 0.02)
    assert cfg.controller.params["L_nom"] == rig.link.L and cfg.controller.params["I_nom"] == rig.link.I
    assert cfg.controller.params["EI_nom"] == 0.16628   # rotflex's explicit override stays
    from sim_backend.plant import create_plant
    plant = create_plant(cfg.plant.factory_config())   # the simulator simulates it
    assert plant.params.EI == 0.2 and plant.hub_friction == 0.02


def test_explicit_overrides_stay_explicit():
    cfg = load_run_config("rotflex", {"estimator.kalman.EI": 0.2, "controller.params.I_nom": 0.003,
                                      "plant.c": 0.05})
    assert cfg.estimator.kalman.EI == 0.2 and cfg.controller.params["I_nom"] == 0.003
    assert cfg.plant.options["c"] == 0.05 and cfg.estimator.kalman.c == load_rig("rotflex").link.c
    assert nominal_params("pdc", load_rig("rotflex").link) == {}
    assert load_run_config("rotflex", {"controller.name": "pdc"}).controller.params == {}


def test_old_plant_preset_loads_with_a_one_line_note(tmp_path, capsys):
    p = tmp_path / "old.toml"
    p.write_text('extends = "paper-sim"\n[plant]\nname = "sim"\npreset = "rotflex"\n', "utf-8")
    cfg = load_run_config(str(p))
    assert cfg.rig == "rotflex" and cfg.plant.options["rig"] == "rotflex"
    assert cfg.estimator.kalman.EI == load_rig("rotflex").link.EI
    (note,) = cfg.deprecations
    assert "[plant] preset is deprecated" in note and "rig = 'rotflex'" in note
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("rtctl: note: ")
    load_run_config(str(p))
    assert capsys.readouterr().err == ""                 # once per process


def test_shipped_presets_use_no_deprecated_key():
    for name in ("paper-sim", "rotflex", "serial-rotflex", "qube-servo3"):
        assert load_run_config(name).deprecations == ()


def test_bad_rig_in_a_run_config_is_one_line():
    r = subprocess.run([sys.executable, "-m", "rtctl", "run", "--config", "paper-sim", "--duration", "0.01",
                        "--pace", "lockstep", "--no-telemetry", "--plant-opt", "rig=lab"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: error:") and "unknown rig 'lab'" in lines[0]


def test_old_style_link_repeats_load_with_a_note_each_section(tmp_path, capsys):
    """A file written before rig files (the old rotflex preset's way: the link in
    [estimator.kalman], I_nom in [controller.params]) loads to the same values,
    with one line per section saying the rig supplies them now."""
    rig = load_rig("rotflex")
    link = "".join(f"{k} = {getattr(rig.link, k)!r}\n" for k in ("EI", "rho", "L", "I", "T", "c", "segments"))
    p = tmp_path / "old.toml"
    p.write_text('extends = "paper-sim"\n[plant]\nname = "sim"\npreset = "rotflex"\n'
                 '[controller.params]\nI_nom = 0.0021\nEI_nom = 0.16628\n'
                 '[estimator]\nstate = "kalman"\n[estimator.kalman]\n' + link + 'motor = "srv02"\n', "utf-8")
    cfg = load_run_config(str(p))
    assert all(getattr(cfg.estimator.kalman, k) == getattr(rig.link, k) for k in ("EI", "rho", "L", "I", "T", "c"))
    assert cfg.controller.params["I_nom"] == rig.link.I and cfg.controller.params["EI_nom"] == 0.16628
    notes = cfg.deprecations
    assert len(notes) == 3 and "[plant] preset" in notes[0]
    assert "[estimator.kalman] EI, rho, L, I, T, c, segments, motor repeat the rig's values" in notes[1]
    assert "[controller.params] I_nom repeats the rig's value" in notes[2]   # EI_nom differs: an override
    assert capsys.readouterr().err.count("rtctl: note: ") == 3


def test_rig_effects_are_off_in_every_shipped_rig_and_load_from_a_file(tmp_path):
    for name in rig_names():
        r = load_rig(name)
        g = r.sensors.gauge
        assert r.link.tip_mass == 0.0 and r.friction.coulomb_nm == 0.0 and r.friction.stiction_nm == 0.0
        assert (g.position_m, g.lowpass_hz, g.adc_range_v) == (0.0, 0.0, 0.0)
    f = tmp_path / "lab.toml"
    f.write_text('extends = "rotflex"\n[link]\ntip_mass = 0.008\n[friction]\ncoulomb_nm = 0.008\n'
                 'stiction_nm = 0.012\n[sensors.gauge]\nposition_m = 0.01\nlowpass_hz = 200.0\n'
                 'adc_range_v = 10.0\n')
    r = load_rig(str(f))
    assert r.link.tip_mass == 0.008 and r.friction.breakaway_nm == 0.012
    assert r.sensors.gauge.position_m == 0.01 and r.sensors.gauge.adc_range_v == 10.0
    out = tmp_path / "back.toml"
    out.write_text(rig_toml(r))
    assert load_rig(str(out)) == r


def test_a_key_that_overrides_its_bases_other_value_is_not_a_repeat(tmp_path, capsys):
    """identify's fitted config extends rotflex, whose [controller.params] EI_nom (5 digits) is not
    the rig's; the fitted file sets EI_nom to its rig's link to override it. That is needed: no note.
    The same key in a file whose bases never set it is a repeat and keeps its note."""
    rig = load_rig("rotflex")
    over = tmp_path / "fitted.toml"
    over.write_text(f'extends = "rotflex"\n[controller.params]\nEI_nom = {rig.link.EI!r}\n', "utf-8")
    cfg = load_run_config(str(over))
    assert cfg.controller.params["EI_nom"] == rig.link.EI and cfg.deprecations == ()
    assert "rtctl: note:" not in capsys.readouterr().err
    plain = tmp_path / "plain.toml"
    plain.write_text(f'extends = "rotflex"\n[controller.params]\nI_nom = {rig.link.I!r}\n', "utf-8")
    notes = load_run_config(str(plain)).deprecations
    assert len(notes) == 1 and "[controller.params] I_nom repeats the rig's value" in notes[0]
