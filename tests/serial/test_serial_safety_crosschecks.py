"""The supervisor's cross-checks through `rtctl emulate` (issue 22): a gauge whose
calibration the host mis-assumes (x 0.3) trips estimator_diverged, a config
that bang-bangs at the limit trips chatter, each within 0.5 s with one line; the
serial preset on a good emulated rig trips nothing; identify's fitted delay
reaches the Kalman filter of a `--plant serial` run and replay accepts identify's
output."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from drivers.serial.emulator import GAUGE_V_PER_CURVATURE
from rtctl.run.config import SafetySection, load_run_config
from rtctl.run.builder import build
from rtctl.cli.main import main as cli
from sim_backend.identify_check import excite_overrides, record_sim
from sim_backend.recording import load_recording
from sim_backend.replay import replay
from sim_backend.rig_model import RigModel, base_config
from tests.conftest import stall_free

# judged against the wall clock (an emulator process in real time) on what a loaded host changes:
# the README's test command runs these alone, after the parallel pass (pyproject `realtime`)
pytestmark = pytest.mark.realtime
SLOW_VM = ("--watchdog-ms", "500")
ROBUST = ("--plant-opt", "watchdog_ms=400", "--plant-opt", "stale_ms=150")
RATE = 500


def _run(port, tmp_path, *extra, config='extends = "serial-rotflex"\n'):
    cfg = tmp_path / "c.toml"
    safety = "stale_ticks = 100\n"                                 # this shared VM stalls
    cfg.write_text(config + safety if "[safety]" in config else config + "[safety]\n" + safety)
    cmd = [sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--plant", "serial", "--port", port,
           "--pace", "hardware", "--rate", str(RATE), "--record", str(tmp_path), *ROBUST, *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    return r, json.loads((run_dir / "summary.json").read_text())


@pytest.mark.parametrize("tip", [(), ("--tip", "0.088")])
def test_the_serial_preset_on_a_good_rig_trips_nothing(emulator_factory, tmp_path, tip):
    """From rest and released from 88 mm (the emulator holds the tip until START): the
    innovation's moving mean peaks at 0.53 / 0.23-0.27 of the 4.5 bound (500 Hz, 24 Dec;
    2.96 from 88 mm while the emulator let the tip go at START), and no tick reaches the torque
    limit. Unless the host stalls: until session 17 a missed deadline made the bank rebuild its
    gap step on the next tick (54 ms), and runs from 88 mm missed 86-227 deadlines, up to 34
    periods in a row, while the device held the last torque; those put 1-2 ticks at the limit or
    stopped at a tip or hub bound (docs/loop.md "Host stalls"). Now 3 of 16 runs miss 1-2. A run
    with a stall is repeated (tests/conftest.py stall_free); if every one had one, the run must
    end safely: completed, or a limit stop (the tip's, the hub angle's) with 0 N m written."""
    def attempt(i):
        emu = emulator_factory(*SLOW_VM, *tip)
        out = tmp_path / f"try{i}"
        out.mkdir()
        s = _run(emu.port, out, "--duration", "2", "--quiet")[1]
        emu.stop()
        return s, s["timing"]["missed_deadlines"]
    s, stalled = stall_free(attempt)
    safety = SafetySection()
    if stalled:
        assert s["stop_reason"] in ("completed", "gauge_tip_limit", "tip_limit", "theta_limit"), (
            s["stop_reason"], s["stop_detail"])
        assert s["final_command_nm"] == 0.0 and s["safety"]["reversal_fraction_peak"] < safety.chatter_reversal_fraction
        return
    assert s["stop_reason"] == "completed", (s["stop_reason"], s["stop_detail"])
    assert s["safety"]["innovation_mean_peak"] < 0.8 * safety.innovation_bound
    assert s["safety"]["reversal_ticks"] == 0 and s["safety"]["saturated_ticks"] == 0, s["safety"]
    if tip:                                   # released at START: the run saw the 88 mm
        assert s["metrics"]["max_abs_tip_m"] > 0.08


def test_a_gauge_read_0_3x_trips_estimator_diverged(emulator_factory, tmp_path):
    """Within 0.5 s of the start: the gauge-scale check's first judged tick, 0.35 s (docs/loop.md
    "Gauge scale"; the one-filter preset until 25 Dec tripped on its innovation at 0.24 s, its
    hub angle 36 mrad off the encoder; the bank's filters explain the gauge away)."""
    # the host's calibration 0.3x the device's gauge (protocol 1.1 reports the device's,
    # so the mis-set one is the config's override, as an operator's wrong entry would be)
    cal = f'extends = "serial-rotflex"\n[estimator]\ncurvature_per_volt = {0.3 / GAUGE_V_PER_CURVATURE!r}\n'
    emu = emulator_factory(*SLOW_VM)
    r, s = _run(emu.port, tmp_path, "--duration", "1", "--quiet", config=cal)
    assert s["stop_reason"] == "estimator_diverged", (s["stop_reason"], s["stop_detail"])
    assert s["stop_tick"] / RATE <= 0.5, s["stop_tick"]
    (line,) = [x for x in r.stderr.splitlines() if "estimator_diverged" in x]
    assert line.startswith("rtctl: stopped: estimator_diverged") and "Traceback" not in r.stderr
    assert s["stop_detail"].startswith("the strain gauge reads 0.") and 0.2 < s["safety"]["gauge_scale"] < 0.4
    assert s["final_command_nm"] == 0.0


@pytest.mark.parametrize("preset", ["serial-rotflex-one-filter", "serial-rotflex"])
def test_a_config_that_chatters_at_the_limit_trips_chatter(emulator_factory, tmp_path, preset):
    """PD with a derivative gain too stiff for the device's one-period delay: bang-bang
    between the 1 N m limits from the first ticks (> 5 % of the ticks of a 1 s window).
    On the bank preset (since 25 Dec) the bang-bang swings the link harder: over a pty the
    gauge's own tip bound (130 mm > 120) came first once in a fresh-clone CI run, the estimate's
    (132 mm) once under load, chatter in the local runs; each stops the run within 0.5 s with the
    output zeroed."""
    emu = emulator_factory(*SLOW_VM)
    r, s = _run(emu.port, tmp_path, "--duration", "1", "--controller", "pdc", "--param", "kd=6",
                "--param", "kp=8", "--faults", "none", "--hysteresis", "off", config=f'extends = "{preset}"\n')
    if preset == "serial-rotflex" and s["stop_reason"] in ("gauge_tip_limit", "tip_limit"):
        # the gauge's tip bound, or the estimate's (|z(L)| = 132 mm, once under load, 25 Dec)
        assert s["stop_tick"] / RATE < 0.5 and s["final_command_nm"] == 0.0
        assert "the strain gauge reads a tip of" in s["stop_detail"] or "m > 0.12 m" in s["stop_detail"]
        return
    assert s["stop_reason"] == "chatter", (s["stop_reason"], s["stop_detail"])
    assert s["stop_tick"] / RATE < 0.5
    assert "reversed between the 1 N m limits" in s["stop_detail"]
    # the console summary shows the ticks at the limit (and the RMS current of the motor model)
    assert "at the 1 N m safety torque limit" in r.stdout and "reversing from the other sign" in r.stdout
    assert "motor current" in r.stdout and s["motor"]["source"] in ("measured", "model")
    assert s["motor"]["rms_current_a"] > 0.0


def _serial_excite(port, root, duration, seed):
    from rtctl.run.runner import run
    o = excite_overrides(duration, "multisine", seed)
    o.update({"plant.name": "serial", "plant.port": port, "plant.watchdog_ms": 400, "plant.stale_ms": 150,
              "run.pace": "hardware", "run.rate_hz": RATE, "safety.stale_ticks": 100})
    # rotflex-bank15, the preset these records were made with until 25 Dec 2026: with today's rotflex
    # (182 designs, 20 filters a tick) the fitted delay came out 0.65 and 0.82 periods in 2 of 5 CI
    # runs (never alone, six reruns 1.00-1.33); the record's estimator is not what identify fits
    r = run(load_run_config("rotflex-bank15", o), record_dir=root, telemetry=False)
    assert r.ok, r.summary["stop_reason"]
    return r.run_dir


def test_identify_then_plant_serial_carries_the_fitted_delay_into_the_filter(emulator_factory, tmp_path):
    # one peer rig's link as identify fitted it (issue 22), behind the device's one-period delay
    emu = emulator_factory("--tcp", "0", "--rate", str(RATE), "--catch-up", "--watchdog-ms", "500",
                           "--link-param", "EI=0.152883,c=0.140716,I=0.00164596,rho=0.1551",
                           "--hub-friction", "0.0375224", "--strain-gain", "0.539255")
    fit = _serial_excite(emu.port, tmp_path / "fit", 4.0, 5)
    out = tmp_path / "F.toml"
    assert cli(["identify", str(fit), "--config", "rotflex", "--out", str(out), "--quiet"]) == 0
    assert "delay_samples = 1" in (tmp_path / "F.rig.toml").read_text()
    assert "sensor_delay" not in out.read_text()          # not a simulator-only [plant] key any more
    cfg = load_run_config(str(out), {"plant.name": "serial", "plant.port": emu.port, "run.rate_hz": RATE})
    assert cfg.estimator.kalman.sensor_delay_samples == 1
    assert build(cfg).estimator.design.delay == 1           # the filter built for --plant serial
    sim = load_run_config(str(out))                          # and the simulator's twin simulates it
    assert base_config(sim.plant.factory_config()).resolved("sensor_delay") is True
    replay(str(fit), str(out))                               # and replay takes identify's output


def test_replay_accepts_identify_output_on_a_rig_with_friction_the_model_lacks(tmp_path):
    """Hub friction 5x the model's that the fit is not allowed to take as friction: the
    motor constant absorbs it and the fitted stall torque moves far more than 5 % from
    the record's (identify's own quality gate refuses such a fit; its documented escape,
    deleting the refused_by_identify line, is what an operator replaying it does).
    Replay takes identify's output: the signature compares what identify does not fit."""
    fit = record_sim({"hub_friction_nm_s": 0.08}, tmp_path / "fit", 4.0, "multisine", 3)
    out = tmp_path / "F.toml"
    cli(["identify", str(fit), "--config", "rotflex", "--out", str(out), "--quiet",
         "--fit", "EI,c,I,motor_k_t,strain_gain_v_per_curvature,strain_offset_v"])
    for f in (out, tmp_path / "F.rig.toml"):
        f.write_text("".join(x for x in f.read_text().splitlines(True) if "refused_by_identify" not in x))
    model = RigModel(base_config(load_run_config(str(out)).plant.factory_config()))
    recorded = load_recording(fit).summary["plant"]["torque_limit_nm"]
    assert abs(model.torque_limit_nm() / recorded - 1.0) > 0.06     # what used to be refused
    rp = replay(str(fit), str(out))
    assert rp.nrmse["theta"] < 1.0
