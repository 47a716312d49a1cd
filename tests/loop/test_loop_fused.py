"""The fused command chain (rtctl.loop.fused): one compiled call for estimator +
controller + actuator stages, bit-identical to the per-block path for every block combination
the presets and the study use; a block without a kernel keeps the per-block path."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.core import jit
from rtctl.loop import fused
from rtctl.run import builder
from rtctl.run.builder import StallSpec
from rtctl.run.config import load_run_config
from rtctl.run.runner import run

HOST = ("wake_latency_us", "compute_us", "wall_s")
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
    monkeypatch.setattr(builder, "tick_chain", lambda e, c, p: real(e, c, p, fuse=False))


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
    ("rotflex", {}, "kalman_update -> hiftc_step -> bouc_wen_stage -> fault_stage"),
    ("rotflex", {"actuator.faults": "none"}, "kalman_update -> hiftc_step -> bouc_wen_stage"),
    # the robust preset's option: the controller's outputs from the lowest modes (in G, same kernel)
    ("rotflex", {"estimator.kalman.control_modes": 2}, "kalman_update -> hiftc_step -> bouc_wen_stage -> fault_stage"),
    ("paper-sim", {"actuator.hysteresis": False, "actuator.faults": "WINDOWS"},
     "filters_update -> hiftc_step -> fault_stage"),
    ("paper-sim", {"actuator.faults": "none", "controller.name": "hiftc"},
     "filters_update -> hiftc_step -> bouc_wen_stage"),
    ("paper-sim", {"actuator.hysteresis": False, "actuator.faults": "none"}, "filters_update -> hiftc_step"),
    # a Python controller: the stages in one call after it
    ("paper-sim", {"controller.name": "pdc"}, "bouc_wen_stage -> fault_stage"),
    ("rotflex", {"controller.name": "bc"}, "bouc_wen_stage -> fault_stage"),
])
def test_the_fused_chain_is_the_per_block_chain_to_the_bit(monkeypatch, windows, preset, over, chain):
    over = {k: windows() if v == "WINDOWS" else v for k, v in over.items()}
    a, b = _both(monkeypatch, preset, over)
    ctrl = a.summary["controller"]
    assert a.summary["command_chain"] == ("fused: " if chain.startswith(("filters", "kalman")) else
                                          f"controller {ctrl} per block (no kernel), fused: ") + chain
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
@pytest.mark.parametrize("preset, chain", [("paper-sim", "fused: filters_update -> hiftc_step"),
                                           ("rotflex", "fused: kalman_update -> hiftc_step")])   # the estimator too
def test_a_trip_in_the_fused_chain_stops_and_zeroes_as_per_block(monkeypatch, preset, chain):
    a, b = _both(monkeypatch, preset, {"safety.tip_limit_m": 0.05, "plant.initial_tip_m": 0.088})
    assert a.summary["command_chain"].startswith(chain)
    assert a.stop_reason == b.stop_reason == "tip_limit"
    assert a.summary["stop_tick"] == b.summary["stop_tick"] and a.summary["final_command_nm"] == 0.0
    for n, x in _bits(a).items():
        assert np.array_equal(x, _bits(b)[n]), n


@needs_jit
@pytest.mark.parametrize("preset, est", [("rotflex", "kalman_update"), ("paper-sim", "filters_update")])
def test_host_stalls_in_the_fused_chain_are_the_per_block_ticks(monkeypatch, preset, est):
    # measured steps of whole periods: the Kalman filter's own matrices for each (its Python
    # path, then the chain on its estimate; the first tick primes it), the differentiators'
    # long steps (A h > 1: the exact ramp response)
    a, b = _both(monkeypatch, preset, {}, stalls=StallSpec(probability=0.02, min_periods=1, max_periods=12, seed=5))
    assert a.summary["command_chain"].startswith(f"fused: {est}")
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
