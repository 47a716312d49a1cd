"""Identification through the real drivers' paths, each rig given a truth the
fit is not told: the Quanser driver against its fake HIL (`--rig fake-srv02`,
lockstep on the fake's virtual clock) and the serial driver against `rtctl
emulate` (a separate process in real time, over TCP).  Same bounds as the
simulator records (issue 11).

The serial rig runs at 500 Hz, the emulator's own tick rate: a command reaches
the device's output at its next tick, one period late, or later when this
shared VM stalls the host between sample and command — a late command is a
model error of the size of the command's change over a period, so the held-out
run is a smooth chirp rather than a PRBS (whose every switch would be one)."""

from __future__ import annotations

import json

import pytest


from sim_backend.identify import identify
from sim_backend.identify_check import BOUNDS, MODE_BOUND, NRMSE_BOUND, errors, record_fake_quanser
from tests.conftest import stall_free

RATE = 500.0      # the serial rig's loop and device tick [Hz]


def _check(ident, truth, delay: tuple[float, float]):
    err = errors(ident, truth)
    for k, lim in BOUNDS.items():
        assert abs(err[k]) <= lim, (k, err)
    assert abs(err["mode1_free"]) <= MODE_BOUND and abs(err["mode2_free"]) <= MODE_BOUND, err
    for ch in ("theta", "strain_v"):
        assert ident.holdout_nrmse[ch] < NRMSE_BOUND, ident.holdout_nrmse
    assert delay[0] <= ident.delay <= delay[1], ident.delay


def test_quanser_driver_with_fake_hil(tmp_path):
    # a link stiffer and lighter-hubbed than the preset, a gauge the profile does not know
    truth = {"EI": 0.19, "c": 0.05, "I": 0.0024, "hub_friction_nm_s": 0.012,
             "strain_gain_v_per_curvature": 5.9}
    fit = record_fake_quanser(truth, tmp_path / "fit", 4.0, "multisine", 3)
    hold = record_fake_quanser(truth, tmp_path / "hold", 2.0, "prbs", 4)
    summary = json.loads((fit / "summary.json").read_text())
    assert summary["plant"]["kind"] == "quanser-fake"
    ident = identify([str(fit)], "rotflex", holdout=[str(hold)])
    _check(ident, truth, delay=(0.0, 0.05))   # the card's write applies from the sample on


def _serial_run(port: str, root, duration: float, signal: str, seed: int):
    """`rtctl run --plant serial --port PORT --pace hardware --rate 500 --controller excite`
    (the runner in this process: the same loop, without a second interpreter's start-up)."""
    from rtctl.run.config import load_run_config
    from rtctl.run.runner import run
    from sim_backend.identify_check import excite_overrides

    o = excite_overrides(duration, signal, seed)
    o.update({"plant.name": "serial", "plant.port": port, "plant.watchdog_ms": 400, "plant.stale_ms": 150,
              "run.pace": "hardware", "run.rate_hz": RATE,
              "safety.stale_ticks": 100})          # this shared VM stalls: loosen the stale limits
    # rotflex-bank15, the preset these records were made with until 25 Dec 2026: with today's rotflex
    # (182 designs, 20 filters a tick) the fitted delay came out 0.65 and 0.82 periods in 2 of 5 CI
    # runs (never alone, six reruns 1.00-1.33); the record's estimator is not what identify fits
    r = run(load_run_config("rotflex-bank15", o), record_dir=root, telemetry=False)
    assert r.ok, r.summary["stop_reason"]
    return r.run_dir


def _missed(run_dir) -> int:
    return json.loads((run_dir / "summary.json").read_text())["timing"]["missed_deadlines"]


@pytest.mark.realtime          # its fitted delay is the host's timing: alone, after the parallel pass
def test_serial_driver_with_emulator(emulator_factory, tmp_path):
    truth = {"EI": 0.15, "c": 0.075, "I": 0.0026, "hub_friction_nm_s": 0.018,
             "strain_gain_v_per_curvature": 2.4}
    # --catch-up: the emulated physics never pauses when the emulator process stalls
    # (a real device's link does not either); its device clock stays the physics' clock
    emu = emulator_factory("--tcp", "0", "--rate", str(RATE), "--catch-up", "--watchdog-ms", "500",
                   "--link-param", f"EI={truth['EI']},c={truth['c']},I={truth['I']}",
                   "--hub-friction", str(truth["hub_friction_nm_s"]),
                   "--strain-gain", str(truth["strain_gain_v_per_curvature"]))
    def attempt(i):       # a record the host stalled in holds stale commands: made again (stall_free)
        fit = _serial_run(emu.port, tmp_path / f"fit{i}", 4.0, "multisine", 5)
        hold = _serial_run(emu.port, tmp_path / f"hold{i}", 2.0, "chirp", 6)
        return (fit, hold), sum(_missed(d) for d in (fit, hold))
    (fit, hold), _ = stall_free(attempt)
    ident = identify([str(fit)], "rotflex", holdout=[str(hold)])
    # the device latches a command at its next tick: one period late, later when
    # the host was slow to answer a sample (never earlier)
    _check(ident, truth, delay=(0.95, 1.5))
