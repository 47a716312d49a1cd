"""The runner end to end: record contents, determinism, real time vs lockstep, profiles."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rtctl.run.config import load_run_config
from rtctl.run.record import COLUMNS, SIGNAL_COLUMNS
from rtctl.run.recorder import read_ticks
from rtctl.run.runner import run

SUMMARY_KEYS = ("stop_reason", "ticks", "final_command_nm", "timing", "metrics", "config", "versions")
TIMING_KEYS = ("rate_hz", "cycle_deficit_pct", "missed_deadlines", "wake_latency_us", "compute_us", "gc_runs")
METRIC_KEYS = ("overshoot_pct", "settling_time_s", "steady_state_error_rad", "max_abs_tip_m",
               "tip_below_1mm_after_s", "peak_abs_torque_nm")


def _sim(preset="paper-sim", **over):
    base = {"run.pace": "lockstep", "run.duration_s": 1.0, "controller.name": "pdc",
            "telemetry.enabled": False}
    base.update(over)
    return load_run_config(preset, base)


def test_record_has_every_column_and_the_summary_keys(tmp_path):
    res = run(_sim(), record_dir=tmp_path)
    s = json.loads((res.run_dir / "summary.json").read_text())
    for k in SUMMARY_KEYS:
        assert k in s
    for k in TIMING_KEYS:
        assert k in s["timing"]
    for k in ("p50", "p99", "p999", "max"):
        assert k in s["timing"]["wake_latency_us"] and s["timing"]["compute_us"][k] is not None
    for k in METRIC_KEYS:
        assert k in s["metrics"]
    assert s["stop_reason"] == "completed" and s["ticks"] == 1001 and s["final_command_nm"] == 0.0
    cols = read_ticks(res.run_dir)
    assert tuple(cols) == res.names and set(COLUMNS) - set(res.names) == {     # PDC has no internals
        "u_a", "u_fd", "zeta_d", "rho_hat", "h_hat", "mu1_hat", "mu2_hat", "p_norm"}
    assert len(cols["t"]) == 1001 and cols["t"][-1] == pytest.approx(1.0)
    # every signal column is filled (NaN only where a quantity does not exist for PDC / this plant)
    for name in ("t", "theta", "theta_dot", "theta_d", "z_tip", "zpp0", "true_theta", "true_z_tip",
                 "v_cmd", "tau_cmd", "tau", "tau_applied", "compute_us", "wall_s"):
        assert np.all(np.isfinite(cols[name])), name
    # the recorded tick index is the grid index and t = k/rate in lockstep
    assert np.array_equal(cols["tick"], np.arange(1001.0))
    assert np.allclose(cols["t"], cols["tick"] * 1e-3)


def test_nothing_written_when_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = run(_sim(), record_dir=None, telemetry=None)
    assert res.run_dir is None and list(tmp_path.iterdir()) == []
    assert res.ticks.shape == (1001, len(res.names))


@pytest.mark.parametrize("preset, controller", [("paper-sim", "hiftc-tuned"), ("rotflex", "pdc")])
def test_lockstep_is_deterministic(preset, controller):
    a = run(_sim(preset, **{"controller.name": controller}), record_dir=None)
    b = run(_sim(preset, **{"controller.name": controller}), record_dir=None)
    assert a.names == b.names and set(SIGNAL_COLUMNS) - {"u_a", "u_fd", "zeta_d", "rho_hat", "h_hat", "mu1_hat",
                                                           "mu2_hat", "p_norm"} <= set(a.names)
    for name in a.names:
        if name in ("wake_latency_us", "compute_us", "wall_s"):
            continue
        x, y = a.col(name), b.col(name)
        assert np.array_equal(x, y, equal_nan=True), name
    assert np.std(a.col("theta")) > 0          # something happened


@pytest.mark.parametrize("preset, controller", [("paper-sim", "hiftc-tuned"), ("rotflex", "pdc")])
def test_realtime_follows_lockstep_until_a_host_stall(preset, controller):
    cfg_rt = _sim(preset, **{"run.pace": "realtime", "run.duration_s": 0.5, "controller.name": controller})
    rt = run(cfg_rt, record_dir=None)
    ls = run(_sim(preset, **{"run.duration_s": 0.5, "controller.name": controller}), record_dir=None)
    # A host stall shows as a skipped grid point (missed > 0) or as a late sample
    # (the plant's time ahead of the tick's grid time, a stall between wake and read).
    disturbed = (rt.col("missed") > 0) | (np.abs(rt.col("t") - rt.col("tick") * 1e-3) > 1e-9)
    first_miss = int(np.argmax(disturbed)) if np.any(disturbed) else len(disturbed)
    if first_miss < 100:
        pytest.skip(f"host stalled at tick {first_miss}; nothing to compare")
    # Up to the first missed deadline the real-time run samples the same instants with
    # the same held inputs, and the sensor models (encoder quantisation, seeded strain
    # noise in rotflex) are deterministic: the trajectory is the same.
    n = first_miss
    assert np.array_equal(rt.col("tick")[:n], ls.col("tick")[:n])
    assert np.allclose(rt.col("theta")[:n], ls.col("theta")[:n], rtol=0, atol=1e-12)
    assert np.allclose(rt.col("tau")[:n], ls.col("tau")[:n], rtol=0, atol=1e-12)


def test_profiles_sampled_for_figures():
    res = run(_sim(**{"run.duration_s": 0.5}), record_dir=None, record_profile_hz=100.0)
    t, y, Z = res.profile_arrays()
    assert len(t) == 51 and Z.shape == (51, len(y)) and y[-1] == pytest.approx(0.419)
    assert Z[0, -1] == pytest.approx(0.088)       # the initial tip deflection
    assert np.allclose(np.diff(t), 0.01)


def test_hardware_pacing_counts_lost_samples(rigid_plant, pd_controller, lockstep_cfg):
    plant = rigid_plant(pacing=("hardware",), lose_at=(100, 200))
    res = run(lockstep_cfg(**{"run.pace": "auto"}), plant=plant, controller=pd_controller(), record_dir=None,
              realtime_tuning=False)
    s = res.summary
    assert s["plant"]["pacing"] == "hardware" and s["stop_reason"] == "completed"
    assert s["timing"]["missed_deadlines"] == 6
    assert np.flatnonzero(res.col("missed")).tolist() == [100, 200]
    # with hardware pacing a tick is one device sample taken: 1001 of them, 6 lost between
    assert s["ticks"] == 1001 and s["timing"]["ideal_ticks"] == 1007
    assert s["timing"]["cycle_deficit_pct"] == pytest.approx(100 * 6 / 1007)
    assert res.col("tick")[-1] == 1000 and res.col("t")[-1] == pytest.approx(1.006)
    assert np.all(np.isnan(res.col("wake_latency_us")))   # no host deadline to be late for


def test_pace_not_supported_is_one_line(rigid_plant, pd_controller, lockstep_cfg):
    from rtctl.core.errors import ConfigError
    with pytest.raises(ConfigError, match="does not support hardware pacing"):
        run(lockstep_cfg(**{"run.pace": "hardware"}), plant=rigid_plant(), controller=pd_controller(),
            record_dir=None)


def test_cli_flags_map_to_config_keys():
    from rtctl.cli.main import build_parser
    from rtctl.cli.commands.run import overrides_from_args
    a = build_parser().parse_args(["run", "--plant", "serial", "--rig", "rotflex", "--port", "/dev/pts/3",
                                   "--plant-opt", "baud=115200", "--plant-opt", "preset=rotflex",
                                   "--param", "k=2.5", "--hysteresis", "off", "--faults", "none",
                                   "--duration", "3", "--rate", "500", "--pace", "lockstep"])
    o = overrides_from_args(a)
    assert o == {"plant.name": "serial", "plant.rig": "rotflex", "plant.port": "/dev/pts/3",
                 "plant.baud": 115200, "plant.preset": "rotflex", "controller.params.k": 2.5,
                 "actuator.hysteresis": False, "actuator.faults": "none", "run.duration_s": 3.0,
                 "run.rate_hz": 500.0, "run.pace": "lockstep"}
    cfg = load_run_config(None, o)
    assert cfg.plant.factory_config() == {"name": "serial", "rig": "rotflex", "port": "/dev/pts/3",
                                          "baud": 115200, "preset": "rotflex"}


def test_paced_run_equals_the_lockstep_run(rigid_plant, pd_controller, lockstep_cfg):
    """Paced: the simulator's time, ticked on host deadlines — the lockstep result
    to the bit (signal columns), with the wall clock's timing columns."""
    from rtctl.run.config import load_run_config
    over = {"run.duration_s": 0.3, "telemetry.enabled": False, "plant.initial_tip_m": 0.02}
    lock = run(load_run_config("paper-sim", {**over, "run.pace": "lockstep"}), record_dir=None)
    paced = run(load_run_config("paper-sim", {**over, "run.pace": "paced"}), record_dir=None,
                realtime_tuning=False)
    assert paced.ok and paced.summary["timing"]["pace"] == "paced"
    assert paced.summary["plant"]["pacing"] == "lockstep"
    assert paced.summary["wall_s"] >= 0.29                       # it took real time
    assert any(h.startswith("paced:") for h in paced.summary["timing"]["host"])
    for name in ("t", "theta", "z_tip", "v_cmd", "tau", "tau_applied", "u_fd", "zeta", "missed"):
        assert np.array_equal(paced.col(name), lock.col(name), equal_nan=True), name
    assert paced.summary["timing"]["wake_latency_us"]["p50"] is not None


def test_paced_needs_a_plant_with_lockstep(rigid_plant, pd_controller, lockstep_cfg):
    from rtctl.core.errors import ConfigError
    with pytest.raises(ConfigError, match="does not support lockstep pacing"):
        run(lockstep_cfg(**{"run.pace": "paced"}), plant=rigid_plant(pacing=("hardware",)),
            controller=pd_controller(), record_dir=None)


def test_auto_pace_is_the_device_clock_else_paced_else_the_host_clock():
    from rtctl.run.runner import resolve_pacing
    assert resolve_pacing("auto", ("hardware", "realtime", "lockstep"), "q") == ("hardware", "hardware")
    assert resolve_pacing("auto", ("lockstep", "realtime"), "sim") == ("lockstep", "paced")
    assert resolve_pacing("auto", ("realtime",), "x") == ("realtime", "realtime")
    assert resolve_pacing("realtime", ("lockstep", "realtime"), "sim") == ("realtime", "realtime")
    assert resolve_pacing("lockstep", ("lockstep", "realtime"), "sim") == ("lockstep", "lockstep")


def test_one_pacing_vocabulary_the_old_plant_word_software_still_means_realtime():
    """run.pace, the plant's pacing and the pacer's mode share one vocabulary; a plant
    written for the old word ("software") still runs, in today's word."""
    from rtctl.run.builder import resolve_pacing
    from rtctl.loop.pacing import make_pacer
    from rtctl.core.plant import PACING_MODES, pacing_mode
    assert PACING_MODES == ("lockstep", "realtime", "hardware")
    assert pacing_mode("software") == "realtime" and pacing_mode("lockstep") == "lockstep"
    assert make_pacer("realtime", 1000.0).mode == "realtime"
    assert resolve_pacing("realtime", ("lockstep", "realtime"), "sim") == ("realtime", "realtime")
