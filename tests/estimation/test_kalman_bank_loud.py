"""`[estimator.kalman] stiffness_bank_loud`: loud filters (the preset's mode noise) run every tick
beside a quiet grid's moving window (rtctl.estimation.bank "Loud filters"). Where the quiet
filters explain the sensors the loud ones are never fed back; on a link off the quiet grid a
loud filter is fed back (the quiet window alone trips estimator_diverged); on a link on the
grid but far from the window's start a loud filter takes the window there, and the quiet
filters take the feedback back once their innovations are small again."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.estimation.estimator import build_estimator
from rtctl.run.config import load_run_config
from rtctl.run.runner import run
from rtctl.study import study
from rtctl.study.scenarios import load_scenarios
from sim_backend.plant import SimConfig, SimPlant

EI = 0.16628058          # rotflex's link
WINDOW = str(Path(__file__).resolve().parents[2] / "docs" / "rig" / "rotflex-window.toml")
GRID = load_run_config(WINDOW).estimator.kalman.stiffness_bank      # 169 scales, 0.125 % steps
STEP = 0.00125
# how near the link the window's fed-back filter ends: at rest after the step every quiet filter
# explains the samples alike and the walk stops short (measured 0.97375 for 0.97, 0.9325 for 0.93)
NEAR = 4 * STEP + 1e-12
LOUD = [0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2]
HOST = ("wake_latency_us", "compute_us", "wall_s")


def _run(ei_scale, duration, **keys):
    ov = {"run.pace": "lockstep", "run.duration_s": duration, "telemetry.enabled": False,
          "plant.EI": EI * ei_scale, "estimator.kalman.stiffness_bank_scouts": 0}
    ov.update({f"estimator.kalman.stiffness_bank_{k}": v for k, v in keys.items()})
    return run(load_run_config(WINDOW, ov), record_dir=None, telemetry=None)


def _loud(**keys):
    return {"loud": LOUD, "loud_mode_noise": 2.5e-8, **keys}


def test_loud_filters_that_never_win_leave_the_feedback_to_the_grid():
    """An entry threshold no tracked filter reaches: the loud filters run but are never fed
    back; the fed-back scale is the grid's and ends near the link (EI × 0.97; NEAR above)."""
    res = _run(0.97, 3.0, **_loud(loud_enter=1e9))
    assert res.stop_reason == "completed"
    ei = res.columns["ei_scale_hat"]
    assert np.all(np.isin(ei, GRID)) and abs(ei[-1] - 0.97) <= NEAR


def test_a_link_off_the_quiet_grid_is_held_by_a_loud_filter():
    """EI × 0.8, 9.5 % below the quiet grid's softest filter: the quiet window (no scouts) trips
    estimator_diverged; with the loud filters the run completes, fed back the loud 0.8 (the
    likelihood resolves the loud filters 5 % apart) from the first half second on."""
    quiet = _run(0.8, 2.0)
    assert quiet.stop_reason == "estimator_diverged"
    res = _run(0.8, 2.0, **_loud())
    assert res.stop_reason == "completed"
    t, ei = res.columns["t"], res.columns["ei_scale_hat"]
    assert np.all(ei[t >= 0.5] == 0.8)


def test_a_loud_filter_takes_the_window_to_the_link_and_the_quiet_ones_take_over():
    """EI × 0.93, on the quiet grid 56 steps below the window's start (no quiet scouts: the
    walk alone is too slow, docs/study.md): a loud filter wins, the window jumps to its scale,
    walks on, and a grid filter near the link is fed back from then to the end."""
    res = _run(0.93, 3.0, **_loud())
    assert res.stop_reason == "completed"
    t, ei = res.columns["t"], res.columns["ei_scale_hat"]
    assert ei[0] == 1.0 and np.any(np.isin(ei, LOUD) & (ei != 1.0))      # a loud filter fed back ...
    late = ei[t >= 2.0]
    assert np.all(np.isin(late, GRID)) and np.all(np.abs(late - 0.93) <= NEAR)   # ... then the grid's


@pytest.mark.parametrize("loud", ([1.0, 0.9], [0.9, 0.9], [0.9, -1.0]))
def test_bad_loud_scales_are_one_line(loud):
    cfg = load_run_config(WINDOW, {"estimator.kalman.stiffness_bank_loud": loud})
    with pytest.raises(ConfigError) as ei:
        build_estimator(cfg.estimator, SimPlant(SimConfig(preset="rotflex")).describe(), 1000.0)
    msg = str(ei.value)
    assert "estimator.kalman.stiffness_bank_loud" in msg and "ascending" in msg and "\n" not in msg


def _open_loop(ei_scale, ticks=3000, at=None, **keys):
    """The estimator alone on the link's EI × ei_scale, released from 60 mm and driven by a swept
    voltage (as test_kalman_bank_window's walks); how many ticks a loud filter was fed back.
    `at = (tick, scale)`: before that tick the bank is made to believe it feeds back the loud
    filter on that scale (its tracked loud index in the kernel's scratch)."""
    cfg = load_run_config(WINDOW, {"estimator.kalman.stiffness_bank_scouts": 0,
                                   **{f"estimator.kalman.stiffness_bank_{k}": v for k, v in _loud(**keys).items()}})
    plant = SimPlant(SimConfig(preset="rotflex", EI=EI * ei_scale, initial_tip_m=0.06, seed=4))
    b = build_estimator(cfg.estimator, plant.describe(), 1000.0)
    assert b.scales[b.grid:] == tuple(LOUD) and set(b.running) == set(b.window) | set(range(b.grid, len(b.scales)))
    assert b.filters[b.grid].design is not b.filters[b.start].design
    plant.open(1000.0, "lockstep")
    loud_ticks = 0
    try:
        for k in range(ticks):
            t = k * 1e-3
            if at is not None and k == at[0]:
                b.S[2 * len(b.scales) + 6] = b.scales.index(at[1], b.grid)
            b.update(plant.read(), t, 1e-3 if k else 0.0)
            loud_ticks += b.loud_fed_back
            assert b.loud_fed_back == (b.selected >= b.grid)
            b.input(plant.write(1.5 * math.sin(2 * math.pi * (1.0 + 8.0 * t) * t)))
    finally:
        plant.close()
    return b, loud_ticks


def test_open_loop_a_loud_filter_is_fed_back_until_the_window_reaches_the_link():
    """EI × 0.93: a loud filter is fed back while the tracked quiet one's innovations are large
    (measured: ~0.1 s to ~2 s, the loud 0.95), the window walks to the link meanwhile, and by
    the end a grid filter near it is fed back again (0.93)."""
    b, loud_ticks = _open_loop(0.93)
    assert b.window_shifts >= 50 and loud_ticks > 500
    assert not b.loud_fed_back and abs(b.ei_scale - 0.93) <= NEAR


@pytest.mark.parametrize("ei_scale, edge", ((0.85, 0), (1.15, -1)))
def test_open_loop_a_link_off_the_grid_keeps_a_loud_filter_and_the_window_at_the_grids_end(ei_scale, edge):
    """EI × 0.85 / 1.15, off the grid's 0.895 … 1.105: the loud filter at the link's scale is fed
    back to the end and the window sits at the grid's end nearest it. It jumps there from the
    nominal, and again only when its walk has taken the grid's end out of it (measured 19 and 1
    jumps in 3 s; entering from the loud filter on every tick would be ~3000)."""
    b, loud_ticks = _open_loop(ei_scale)
    assert b.loud_fed_back and b.ei_scale == ei_scale and loud_ticks > 2500
    assert range(b.grid)[edge] in b.window and 1 <= b.window_jumps <= 100


def test_the_first_loud_filter_fed_back_is_the_one_just_softer_than_the_window():
    """The mismatch set's EI × 1.2 (500 Hz, 20 mm, no fault) on docs/rig/rotflex-loud.toml. Before
    the loud likelihoods have evidence their ln det Σ alone ranks them, softest first: the loud 0.8
    used to be the first fed back (at 16 ms), and walking one loud scale at a time from there (a
    jump margin no filter beats) tripped estimator_diverged at 0.22 s. Now the first is the loud
    scale just softer than the window's (0.95), and the walk alone climbs to 1.2 and completes,
    never feeding back a softer loud scale."""
    rig = Path(WINDOW).parent
    (s,) = [s for s in load_scenarios(str(rig / "mismatch.toml")) if s.name == "EIp20-nofault-mu0.4-tip20-500hz"]
    s = dataclasses.replace(s, duration_s=1.0)
    base = study.study_config(str(rig / "rotflex-loud.toml"))
    walk = run(study.run_config(s, "hiftc-tuned", base=base,
                                params={"estimator.kalman.stiffness_bank_jump_margin": 1e9}),
               record_dir=None, telemetry=None)
    ei = np.asarray(walk.columns["ei_scale_hat"])
    assert walk.stop_reason == "completed" and ei[-1] == 1.2 and ei.min() >= 0.95


@pytest.mark.parametrize("margin, leaps", ((3.0, True), (1e9, False)))
def test_a_fed_back_loud_choice_leaps_to_the_likeliest_by_the_jump_margin(margin, leaps):
    """Open loop on EI × 0.85 (the loud 0.85 fed back from the first half second on), the bank
    told at 2 s that it feeds back the loud 1.2: with the jump margin the next tick's choice leaps
    to the loud likeliest, 0.85; without it (a margin no filter beats) it walks by the hysteresis,
    one loud scale at a time, and is still on the stiff side the next tick."""
    b, _ = _open_loop(0.85, ticks=2001, at=(2000, 1.2), jump_margin=margin)
    assert b.loud_fed_back
    assert (b.ei_scale == 0.85) if leaps else (b.ei_scale >= 1.15)
