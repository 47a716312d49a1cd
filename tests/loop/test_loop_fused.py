"""The fused command chain (rtctl.loop.fused): one compiled call for estimator +
controller + actuator stages, bit-identical to the per-block path for every block combination
the presets and the study use; a block without a kernel keeps the per-block path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.core import jit
from rtctl.core.errors import RtctlError
from rtctl.loop import fused
from rtctl.run import builder
from rtctl.run.builder import StallSpec
from rtctl.run.config import load_run_config
from rtctl.run.runner import run

HOST = ("wake_latency_us", "compute_us", "wall_s")
SERIAL_TWIN = str(Path(__file__).resolve().parents[2] / "docs" / "rig" / "serial-rotflex-twin.toml")
# back-to-back windows, a decaying bias, one that closes before the run ends
WINDOWS = ("[[window]]\nstart = 0.3\nend = 0.7\nsigma = 0.4\nbias = -0.05\nbias_decay = 0.5\n"
           "[[window]]\nstart = 0.7\nend = 1.1\nsigma = 0.8\nbias = 0.02\n"
           "[[window]]\nstart = 1.5\nend = 1.6\nsigma = 0.6\nbias = 0.1\n")


@pytest.fixture
def windows(tmp_path):
    def write(text=WINDOWS):
        p = tmp_path / f"w{len(text)}.toml"
        p.write_text(text, "utf-8")
        return str(p)
    return write


def _per_block(monkeypatch):
    real = fused.tick_chain
    monkeypatch.setattr(builder, "tick_chain", lambda *blocks: real(*blocks, fuse=False))


def _both(monkeypatch, preset, over, stalls=None):
    cfg = load_run_config(preset, {"run.pace": "lockstep", "run.duration_s": 2.0, "telemetry.enabled": False,
                                   **over})
    a = run(cfg, record_dir=None, telemetry=None, stalls=stalls)
    with monkeypatch.context() as m:
        _per_block(m)
        b = run(cfg, record_dir=None, telemetry=None, stalls=stalls)
    return a, b


def _bits(res) -> dict:
    return {n: res.columns[n].view(np.int64) for n in res.names if n not in HOST}


needs_jit = pytest.mark.skipif(not jit.ENABLED, reason="fusion needs compiled kernels")


@needs_jit
@pytest.mark.parametrize("preset, over, chain", [
    # the filters (in the call: filters_update), periodic faults (42)
    ("paper-sim", {}, "filters_update -> hiftc_step -> bouc_wen_stage -> fault_stage"),
    # the strain low-pass on z(L) and z''(0)
    ("paper-sim", {"estimator.strain_lowpass_hz": 12.0, "estimator.strain_lowpass_scope": "all"},
     "filters_update -> hiftc_step -> bouc_wen_stage -> fault_stage"),
    # Kalman (in the call: kalman_update), motor, gauge noise
    ("rotflex-one-filter", {}, "kalman_update -> hiftc_step -> bouc_wen_stage -> fault_stage"),
    ("rotflex-one-filter", {"actuator.faults": "none"}, "kalman_update -> hiftc_step -> bouc_wen_stage"),
    # the robust preset's option: the controller's outputs from the lowest modes (in G, same kernel)
    ("rotflex-one-filter", {"estimator.kalman.control_modes": 2}, "kalman_update -> hiftc_step -> bouc_wen_stage -> fault_stage"),
    ("paper-sim", {"actuator.hysteresis": False, "actuator.faults": "WINDOWS"},
     "filters_update -> hiftc_step -> fault_stage"),
    ("paper-sim", {"actuator.faults": "none", "controller.name": "hiftc"},
     "filters_update -> hiftc_step -> bouc_wen_stage"),
    ("paper-sim", {"actuator.hysteresis": False, "actuator.faults": "none"}, "filters_update -> hiftc_step"),
    # a Python controller: the stages in one call after it
    ("paper-sim", {"controller.name": "pdc"}, "bouc_wen_stage -> fault_stage"),
    ("rotflex-one-filter", {"controller.name": "bc"}, "bouc_wen_stage -> fault_stage"),
])
def test_the_fused_chain_is_the_per_block_chain_to_the_bit(monkeypatch, windows, preset, over, chain):
    over = {k: windows() if v == "WINDOWS" else v for k, v in over.items()}
    a, b = _both(monkeypatch, preset, over)
    ctrl = a.summary["controller"]
    # the whole tick in one call (the sample checks, the estimator, the chain, the limit, the row's head)
    # (with the simulator's read and write in it: sim_sample first, sim_apply after the limit)
    assert a.summary["command_chain"] == (f"fused: sim_sample -> sample_check -> {chain} -> limit_step -> sim_apply -> row"
                                          if chain.startswith(("filters", "kalman")) else
                                          f"controller {ctrl} per block (no kernel), fused: {chain}")
    assert b.summary["command_chain"].startswith("per block")
    assert a.names == b.names
    assert a.stop_reason == b.stop_reason == "completed"
    ba, bb = _bits(a), _bits(b)
    assert list(ba) == list(bb)
    for n in ba:
        assert np.array_equal(ba[n], bb[n]), n
    if "fault_stage" in chain:
        assert np.any(a.columns["fault_active"] == 1.0)


@needs_jit
@pytest.mark.parametrize("preset, chain", [
    ("paper-sim", "fused: sim_sample -> sample_check -> filters_update -> hiftc_step"),
    ("rotflex-one-filter", "fused: sim_sample -> sample_check -> kalman_update -> hiftc_step")])
def test_a_trip_in_the_fused_chain_stops_and_zeroes_as_per_block(monkeypatch, preset, chain):
    a, b = _both(monkeypatch, preset, {"safety.tip_limit_m": 0.05, "plant.initial_tip_m": 0.088})
    assert a.summary["command_chain"].startswith(chain)
    assert a.stop_reason == b.stop_reason == "tip_limit"
    assert a.summary["stop_tick"] == b.summary["stop_tick"] and a.summary["final_command_nm"] == 0.0
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n


@needs_jit
@pytest.mark.parametrize("preset, est", [("rotflex-one-filter", "kalman_update"), ("paper-sim", "filters_update")])
def test_host_stalls_in_the_fused_chain_are_the_per_block_ticks(monkeypatch, preset, est):
    # measured steps of whole periods: the Kalman filter's own matrices for each (its Python
    # path, then the chain on its estimate; the first tick primes it), the differentiators'
    # long steps (A h > 1: the exact ramp response)
    a, b = _both(monkeypatch, preset, {}, stalls=StallSpec(probability=0.02, min_periods=1, max_periods=12, seed=5))
    # (the stalls' plant wrapper has no kernels: the plant per block, the rest in one call)
    assert a.summary["command_chain"].startswith(f"fused: sample_check -> {est}")
    assert a.stop_reason == b.stop_reason
    assert np.any(np.diff(a.columns["t"]) > 1.5e-3)
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n


@pytest.mark.parametrize("over, why", [
    ({"controller.name": "pdc", "actuator.hysteresis": False, "actuator.faults": "none"},
     "controller pdc has no kernel, the path is direct"),
    ({"actuator.faults": "random:seed=3,rate=2"}, "actuator stage FaultWrapper has no kernel"),
])
def test_a_block_without_a_kernel_keeps_the_per_block_path(over, why):
    cfg = load_run_config("paper-sim", {"run.pace": "lockstep", "run.duration_s": 0.2, **over})
    b = builder.build(cfg)
    assert b.command_chain == f"per block ({why})" if jit.ENABLED else b.command_chain.startswith("per block")
    assert not any(type(blk.obj) is fused.ChainSignals for blk in b.layout.blocks)


@needs_jit
def test_the_generated_kernel_depends_on_the_chain_not_on_its_sizes(windows):
    srcs, sizes = set(), set()
    for faults in (windows(), windows(WINDOWS.split("[[window]]\n", 2)[1].join(["[[window]]\n", ""]))):
        b = builder.build(load_run_config("paper-sim", {"run.pace": "lockstep", "actuator.hysteresis": False,
                                                        "actuator.faults": faults}))
        ks = [k for _, k in fused._kernels(b.controller, b.path)[0]]
        srcs.add(fused.source(ks))
        sizes.add(len(ks[-1].G))
    assert len(srcs) == 1 and len(sizes) == 2


@needs_jit
def test_the_fused_blocks_are_read_for_the_row_in_one_call_with_the_same_columns():
    b = builder.build(load_run_config("paper-sim", {"run.pace": "lockstep"}))
    merged = [blk for blk in b.layout.blocks if isinstance(blk.obj, fused.ChainSignals)]
    assert len(merged) == 1 and merged[0].owner.startswith("controller hiftc-tuned + actuator stage")
    names = [s.name for s in merged[0].signals]
    assert names == ["u_a", "u_fd", "zeta_d", "rho_hat", "h_hat", "mu1_hat", "mu2_hat", "p_norm", "theta_ref",
                     "zeta", "u_f", "sigma", "bias", "fault_active"]
    # before the first tick: the blocks' reset state (rho0, h0, mu0; sigma 1)
    assert merged[0].obj.signal_values() == (b.controller.signal_values() + b.path.inner.signal_values()
                                             + b.path.signal_values())


@pytest.mark.parametrize("preset, over", [
    ("rotflex-one-filter", {}),                                             # motor current, gauge noise
    ("rotflex-one-filter", {"plant.sensor_delay": True, "plant.tachometer": True, "plant.tip_sensor": True}),
    ("paper-sim", {"plant.encoder_counts_per_rev": 4096}),
])
def test_the_simulators_read_in_one_call_is_its_read_per_step_to_the_bit(monkeypatch, preset, over):
    # zoh_sample (one ZOH period + the sensor models) against integ.advance, then the same
    # gauge_volts / sensor_outputs from Python (the path of the first read, effects, real time)
    from sim_backend.plant import SimPlant
    cfg = load_run_config(preset, {"run.pace": "lockstep", "run.duration_s": 1.0, "telemetry.enabled": False,
                                   **over})
    a = run(cfg, record_dir=None, telemetry=None)
    real = SimPlant._open

    def per_step(self, *args):
        real(self, *args)
        assert self._one_call
        self._one_call = False
    monkeypatch.setattr(SimPlant, "_open", per_step)
    b = run(cfg, record_dir=None, telemetry=None)
    assert a.names == b.names and a.stop_reason == b.stop_reason
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n


def _glitch(kind: str, at: int):
    """plant.read wrapped: from read `at` on, the sample is spoilt as `kind` says."""
    def wrap(plant):
        read = plant.read
        n = [0]
        held = {}

        def glitched():
            m = read()
            n[0] += 1
            if n[0] == at:
                held.update(seq=m.seq, t=m.t)
                if kind == "nan":
                    m.theta = float("nan")
                elif kind == "jump":
                    m.theta += 0.5
                elif kind == "backwards":
                    m.t -= 0.5
                elif kind == "stop":
                    plant._latch_stop("the device reports a fault")
            if kind == "stale" and n[0] >= at:
                m.seq, m.t = held["seq"], held["t"]
            return m
        plant.read = glitched
        return plant
    return wrap


@needs_jit
@pytest.mark.parametrize("preset, over, glitch, reason", [
    ("paper-sim", {}, "nan", "nan_guard"),              # the filters pass the NaN on: the call's limit trips
    ("rotflex-one-filter", {}, "nan", "nan_guard"),                # the Kalman filter's Python path, then limit
    ("rotflex-one-filter", {}, "jump", "theta_jump"),              # the call's sample checks trip
    ("paper-sim", {}, "backwards", "time_backwards"),
    ("rotflex-one-filter", {}, "stale", "stale_sensor"),
    ("paper-sim", {}, "stop", "plant_fault"),           # the plant's stop reason: per block
    ("paper-sim", {"safety.theta_max": 0.2625}, None, "theta_limit"),
    ("rotflex-one-filter", {"safety.max_consecutive_missed": 2}, "stalls", "overrun"),
    ("rotflex-one-filter", {"safety.torque_limit_nm": 0.02, "safety.chatter_limit_fraction": 0.5}, None, "chatter"),
    ("rotflex-one-filter", {"safety.innovation_bound": 1e-3, "safety.innovation_grace_s": 0.0}, None, "estimator_diverged"),
    ("rotflex-one-filter", {"safety.gauge_tip_factor": 20.0}, None, "gauge_tip_limit"),
    # the gauge-scale check, in the call's sample checks (bounds no gauge meets: it trips when judged)
    ("rotflex-one-filter", {"safety.gauge_scale_min": 0.999, "safety.gauge_scale_max": 1.0001}, None,
     "estimator_diverged"),
])
def test_every_safety_exit_of_the_fused_tick_is_the_per_block_one(monkeypatch, preset, over, glitch, reason):
    # each trip the supervisor's kernels can return, in the fused tick and per block: the same
    # tick, reason and detail, the same record to the bit, the actuator zeroed, no NaN written
    from rtctl.core.registry import create_plant
    cfg = load_run_config(preset, {"run.pace": "lockstep", "run.duration_s": 2.0, "telemetry.enabled": False,
                                   **over})
    stalls = StallSpec(probability=0.05, min_periods=3, max_periods=4, seed=2) if glitch == "stalls" else None

    def once():
        plant = create_plant(cfg.plant.name, cfg.plant.factory_config())
        if glitch not in (None, "stalls"):
            plant = _glitch(glitch, 500)(plant)
        return run(cfg, record_dir=None, telemetry=None, plant=plant, stalls=stalls)
    a = once()
    with monkeypatch.context() as m:
        _per_block(m)
        b = once()
    # a wrapped read (the glitches) or a wrapping plant (the stalls): the plant per block
    assert a.summary["command_chain"].endswith("limit_step -> row" if glitch else "limit_step -> sim_apply -> row")
    assert a.stop_reason == b.stop_reason == reason
    assert a.summary["stop_tick"] == b.summary["stop_tick"] and a.summary["stop_detail"] == b.summary["stop_detail"]
    assert a.summary["final_command_nm"] == b.summary["final_command_nm"] == 0.0
    assert np.all(np.isfinite(a.columns["tau"])) and np.all(np.isfinite(a.columns["tau_applied"]))
    assert a.columns["tau"][-1] == 0.0
    assert a.names == b.names
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n


@needs_jit
@pytest.mark.parametrize("preset, over", [
    ("rotflex-one-filter", {"estimator.kalman.stiffness_bank": [0.95, 1.0, 1.05]}),
    ("rotflex", {}),        # the preset: its 12-filter bank, the hub rate and the mode damper
    (SERIAL_TWIN, {}),      # the serial preset: its bank, the bias bound and the gauge-scale check on
])
def test_a_row_column_the_call_does_not_have_keeps_safety_and_the_row_per_block(monkeypatch, preset, over):
    # the stiffness bank records ei_scale_hat, which its kernel's outputs do not carry: the
    # estimator and the chain stay one call, the checks, the limit and the row per block
    a, b = _both(monkeypatch, preset, over)
    assert a.summary["command_chain"] == ("fused: bank_update -> hiftc_step -> bouc_wen_stage -> fault_stage "
                                          "(safety and row per block: row column 'ei_scale_hat' "
                                          "(estimator KalmanBank) is not in the fused call)")
    assert a.stop_reason == b.stop_reason
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n


def _upset(kind: str, plant, safety_of):
    """A status callback that, from t = 0.5 s on, upsets the simulator (or asks for a stop)
    the way a fault would: between ticks, so the fused and the per-block run see it alike."""
    from sim_backend.plant import P_Q
    done = []

    def status(row, missed, tel):
        if row["t"] < 0.5 or done:
            return
        done.append(1)
        if kind == "jump":                  # the hub moved further than the actuator can
            plant.integ.w[0] += 0.5
        elif kind == "nan":                 # the encoder reads NaN
            plant._P[P_Q] = float("nan")
        elif kind == "stop":
            plant._latch_stop("the device reports a fault")
        elif kind == "diverged":            # the model's state is no longer finite
            plant.integ.w[0] = float("inf")
        elif kind == "estop":
            safety_of().request_stop("operator_stop", "the operator's stop")
    return status


@needs_jit
@pytest.mark.parametrize("preset, kind, reason", [
    ("rotflex-one-filter", "jump", "theta_jump"),               # the call's sample checks trip: the rest in Python
    ("paper-sim", "jump", "theta_jump"),
    ("rotflex-one-filter", "nan", "nan_guard"),                 # the Kalman filter's Python path, then the limit
    ("paper-sim", "nan", "nan_guard"),               # the filters pass it on: the call's limit trips
    ("rotflex-one-filter", "stop", "plant_fault"),              # the plant's stop reason: the tick per block
    ("paper-sim", "estop", "operator_stop"),         # an e-stop request: the tick per block
    ("rotflex-one-filter", "diverged", "error: SimulationDiverged"),   # the plant's Python path raises, as read() does
])
def test_the_plants_read_and_write_in_the_call_leave_every_exit_as_per_block(monkeypatch, preset, kind, reason):
    from rtctl.core.registry import create_plant
    from rtctl.run import runner
    cfg = load_run_config(preset, {"run.pace": "lockstep", "run.duration_s": 1.0, "telemetry.enabled": False,
                                   "run.status_hz": 50.0})
    seen = {}
    real_build = runner.build

    def build(*a, **k):
        b = real_build(*a, **k)
        seen["safety"] = b.safety
        return b
    monkeypatch.setattr(runner, "build", build)

    def once():
        plant = create_plant(cfg.plant.name, cfg.plant.factory_config())
        status = _upset(kind, plant, lambda: seen["safety"])
        if reason.startswith("error"):      # run() raises the loop's exception, after the record
            with pytest.raises(RtctlError) as e:
                run(cfg, record_dir=None, telemetry=None, plant=plant, status=status)
            return str(e.value), plant
        return run(cfg, record_dir=None, telemetry=None, plant=plant, status=status), plant
    (a, pa) = once()
    with monkeypatch.context() as m:
        _per_block(m)
        (b, pb) = once()
    if reason.startswith("error"):
        assert a == b and "simulation diverged at t = 0.5" in a
        assert pa._applied.torque_nm == pb._applied.torque_nm == 0.0 and not pa._applied.enabled
        return
    assert a.summary["command_chain"].startswith("fused: sim_sample -> sample_check")
    assert b.summary["command_chain"].startswith("per block")
    assert a.stop_reason == b.stop_reason == reason
    assert a.summary["stop_tick"] == b.summary["stop_tick"] and a.summary["stop_detail"] == b.summary["stop_detail"]
    assert a.summary["final_command_nm"] == b.summary["final_command_nm"] == 0.0
    assert np.all(np.isfinite(a.columns["tau"])) and np.all(np.isfinite(a.columns["tau_applied"]))
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n
