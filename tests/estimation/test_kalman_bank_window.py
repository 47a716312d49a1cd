"""`[estimator.kalman] stiffness_bank_active = N` (rtctl.estimation.bank): a moving window of N
consecutive filters of a fine stiffness bank runs each tick, following the tracked model; the
filter entering starts from its neighbour's state through the two designs' modal bases. Off
(0) by default (a window over the whole grid is the full bank to the bit: test_kalman_bank.py);
fused it is the per-block run to the bit; on a link off the grid's centre the window walks to
the link's stiffness."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.core import jit
from rtctl.core.errors import ConfigError
from rtctl.estimation import bank as bank_mod
from rtctl.estimation.estimator import build_estimator
from rtctl.loop import fused
from rtctl.run import builder
from rtctl.run.config import load_run_config
from rtctl.run.runner import run
from sim_backend.plant import SimConfig, SimPlant

H = 1e-3
EI = 0.16628058          # rotflex's link
WINDOW = str(Path(__file__).resolve().parents[2] / "docs" / "rig" / "rotflex-window.toml")
GRID = load_run_config(WINDOW).estimator.kalman.stiffness_bank      # 169 scales, 0.125 % steps
STEP = 0.00125
NO_SCOUTS = {"estimator.kalman.stiffness_bank_scouts": 0}
HOST = ("wake_latency_us", "compute_us", "wall_s")
needs_jit = pytest.mark.skipif(not jit.ENABLED, reason="fusion needs compiled kernels")


def _estimator(cfg):
    plant = SimPlant(SimConfig(preset="rotflex"))
    return build_estimator(cfg.estimator, plant.describe(), 1.0 / H)


def test_off_by_default_the_bank_runs_every_filter():
    kc = load_run_config("rotflex-bank15").estimator.kalman
    assert kc.stiffness_bank_active == 0
    b = _estimator(load_run_config("rotflex-bank15"))
    assert b.window == range(len(kc.stiffness_bank)) and b.window_shifts == 0
    assert len(b.G) == bank_mod.HEAD + bank_mod.PER * len(b.filters) + sum(len(f._G0) for f in b.filters)


def test_a_filter_entering_the_window_continues_its_neighbours_estimate():
    """The map T_new⁻¹ T_old carries the neighbour's state into the entering design's modal
    basis: both designs share the Craig–Bampton coordinates (the hub-locked modes do not
    change shape with EI), so the outputs O s agree to the maps' round-off (measured 1.8e-10
    of |O| on θ, z(L), z''(0) and their rates)."""
    b = _estimator(load_run_config(WINDOW))
    k = b.window.start - 1                      # the filter below the window
    nb = b.window.start
    rng = np.random.default_rng(0)
    s = b.filters[nb].S
    s[:b.filters[nb].ns] = rng.normal(size=b.filters[nb].ns) * 1e-3
    bank_mod.enter(b.S, b.G, k, nb)
    old, new = b.filters[nb], b.filters[k]
    O_old, O_new = old.design.O, new.design.O
    y_old, y_new = O_old @ np.asarray(old.S[:old.ns]), O_new @ np.asarray(new.S[:new.ns])
    assert np.allclose(y_new, y_old, rtol=1e-8, atol=1e-8 * np.abs(y_old).max())
    assert b.S[k] == b.S[nb] and b.S[len(b.filters) + k] == b.S[len(b.filters) + nb]


def test_on_a_link_off_the_grids_centre_the_window_walks_to_its_stiffness():
    """EI × 0.95 with the candidate's window of 7 on the 169-grid and no scouts (the window
    starts on 0.99625 … 1.00375, 40 grid steps above the link): the run completes and the
    fed-back filter ends, and stays from 2 s on, within one grid step of the link. One step:
    the likelihoods resolve the grid (the test of the 2.5 % bank holds the likeliest to a
    neighbour of the truth), and `below` feeds back the stiffest scale at or below the
    interpolated one + half a step. Measured: fed back 0.95 from 2 s on."""
    cfg = load_run_config(WINDOW, {"run.pace": "lockstep", "run.duration_s": 3.0, "telemetry.enabled": False,
                                   "plant.EI": EI * 0.95, **NO_SCOUTS})
    res = run(cfg, record_dir=None, telemetry=None)
    assert res.stop_reason == "completed"
    ei = res.columns["ei_scale_hat"]
    assert ei[0] == 1.0 and abs(ei[-1] - 0.95) <= STEP + 1e-12
    assert np.all(np.abs(ei[res.columns["t"] >= 2.0] - 0.95) <= STEP + 1e-12)


def _walk(cfg, ei_scale, ticks=2000):
    """The estimator alone on the simulator with the link's EI × ei_scale, released from 60 mm
    and driven open loop by a swept voltage."""
    b = _estimator(cfg)
    plant = SimPlant(SimConfig(preset="rotflex", EI=EI * ei_scale, initial_tip_m=0.06, seed=4))
    plant.open(1.0 / H, "lockstep")
    try:
        for k in range(ticks):
            m = plant.read()
            b.update(m, k * H, H if k else 0.0)
            t = k * H
            b.input(plant.write(1.5 * math.sin(2 * math.pi * (1.0 + 8.0 * t) * t)))
    finally:
        plant.close()
    return b


def test_the_estimator_walks_and_reports_its_window():
    b = _walk(load_run_config(WINDOW, NO_SCOUTS), 0.95)
    i95 = GRID.index(0.95)
    assert i95 in b.window and b.window_shifts >= 36 and b.window_jumps == 0
    assert abs(b.scales[b.likeliest] - 0.95) <= STEP + 1e-12


def test_scouts_take_the_window_to_a_link_its_walk_would_not_reach_in_time():
    """EI × 1.09, 72 grid steps above the window's start: one filter a tick is too slow for the
    start-up (the innovation check trips at 0.2 s in the closed loop, docs/study.md); the
    candidate's 8 scouts (every 24th filter, 3 % apart) see the stiffer link and the window
    jumps onto the likeliest, then walks the last steps."""
    b = _walk(load_run_config(WINDOW), 1.09)
    assert b.scouts == tuple(range(0, 169, 24))
    assert set(b.running) == set(b.window) | set(b.scouts)
    assert b.window_jumps >= 1 and GRID.index(1.09) in b.window
    assert abs(b.scales[b.likeliest] - 1.09) <= STEP + 1e-12


@needs_jit
def test_a_window_in_the_fused_loop_is_the_per_block_run_to_the_bit(monkeypatch):
    cfg = load_run_config(WINDOW, {"run.pace": "lockstep", "run.duration_s": 1.5, "telemetry.enabled": False,
                                   "plant.EI": EI * 0.9})
    a = run(cfg, record_dir=None, telemetry=None)
    real = fused.tick_chain
    with monkeypatch.context() as m:
        m.setattr(builder, "tick_chain", lambda *blocks: real(*blocks, fuse=False))
        b = run(cfg, record_dir=None, telemetry=None)
    assert a.summary["command_chain"].startswith("fused: bank_update -> hiftc_step")
    assert not b.summary["command_chain"].startswith("fused")
    assert a.stop_reason == b.stop_reason == "completed"
    for n in a.names:
        if n not in HOST:
            assert np.array_equal(a.columns[n].view(np.int64), b.columns[n].view(np.int64)), n
    assert a.columns["ei_scale_hat"].min() < 0.91      # the window jumped onto a scout and walked


@pytest.mark.parametrize("active, scouts, bank, key, words", [
    (8, 0, GRID, "active", "odd number"), (1, 0, GRID, "active", "odd number"),
    (171, 0, GRID, "active", "more than the bank's 169"), (9, 0, (), "active", "needs a stiffness bank"),
    (0, 8, GRID, "scouts", "needs a moving window"), (9, 1, GRID, "scouts", "from 2"),
    (9, 170, GRID, "scouts", "from 2")])
def test_bad_windows_are_one_line_naming_the_key(active, scouts, bank, key, words):
    cfg = load_run_config("rotflex", {"estimator.kalman.stiffness_bank": list(bank),
                                      "estimator.kalman.stiffness_bank_active": active,
                                      "estimator.kalman.stiffness_bank_scouts": scouts})
    with pytest.raises(ConfigError) as ei:
        _estimator(cfg)
    msg = str(ei.value)
    assert f"estimator.kalman.stiffness_bank_{key}" in msg and words in msg and "\n" not in msg


def test_a_negative_window_is_a_schema_error():
    with pytest.raises(ConfigError) as ei:
        load_run_config("rotflex", {"estimator.kalman.stiffness_bank_active": -1})
    assert "stiffness_bank_active" in str(ei.value) and "\n" not in str(ei.value)


def test_the_fed_back_outputs_are_its_whole_output_block_on_walks_and_jumps():
    """Each filter's tick computes only the outputs its own next tick reads (θ̇, d̂); the bank
    completes the block of the one it feeds back (`complete`). So on every tick the estimate
    the loop reads is O s of the fed-back filter, in the kernel's order, to the bit — and on a
    jump tick, where it entered from the scout, the scout's (its state is the scout's mapped,
    its outputs copied). EI × 1.09 with the candidate's scouts: the window jumps, then walks."""
    from rtctl.estimation.kalman import N_OUT, outputs
    b = _estimator(load_run_config(WINDOW))
    plant = SimPlant(SimConfig(preset="rotflex", EI=EI * 1.09, initial_tip_m=0.06, seed=4))
    plant.open(1.0 / H, "lockstep")
    checked = jumps = 0
    try:
        for k in range(1500):
            m = plant.read()
            was = b.window_jumps
            st = b.update(m, k * H, H if k else 0.0)
            if k:
                sel = b.filters[b.selected]
                S = np.array(sel.S)
                if b.window_jumps == was:
                    outputs(S, sel._G0, 0, N_OUT)       # O s from its state, as kalman_step writes it
                else:
                    jumps += 1
                io = 2 * sel.ns
                got = (st.theta, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot)
                want = (S[io], S[io + 2], S[io + 3], S[io + 4], S[io + 5])
                assert np.array_equal(np.array(got).view(np.int64), np.array(want).view(np.int64)), k
                checked += 1
            b.input(plant.write(1.5 * math.sin(2 * math.pi * (1.0 + 8.0 * k * H) * k * H)))
    finally:
        plant.close()
    assert checked == 1499 and jumps >= 1 and b.window_shifts >= 1
