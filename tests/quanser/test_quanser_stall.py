"""A 2 s host stall on the Quanser path (the fake card, virtual clock): the
card's watchdog expires and locks its outputs, the loop's writes fail. The run
must stop as a safety stop (exit code 3, the stall counted as missed
deadlines, the stop tick's row recorded) and report the final command the card
actually holds (the driver's own report), not the last value it tried."""

from __future__ import annotations

import json

from rtctl.cli.commands.run import EXIT_TRIP, exit_code_for
from rtctl.run.config import load_run_config, preset_for_rig
from rtctl.run.recorder import read_ticks
from rtctl.run.runner import run


def test_two_second_stall_final_state_as_the_card_holds_it(qh, tmp_path):
    plant = qh.make_plant("fake-qube3")
    board = qh.board_of(plant)
    cfg = load_run_config(preset_for_rig("fake-qube3") or "qube-servo3",
                          {"run.pace": "hardware", "run.duration_s": 2.0, "telemetry.enabled": False})
    rate = cfg.run.rate_hz
    real_read, reads = plant.read, {"n": 0}

    def read():                       # the host stalls for 2 s before the 500th read
        reads["n"] += 1
        if reads["n"] == 500:
            board.clock.sleep(2.0)
        return real_read()

    plant.read = read
    res = run(cfg, plant=plant, record_dir=tmp_path)
    s = json.loads((res.run_dir / "summary.json").read_text())
    assert s["stop_reason"] == "overrun" and exit_code_for(s["stop_reason"]) == EXIT_TRIP
    cols = read_ticks(res.run_dir)
    assert s["stop_tick"] == 499 and cols["tick"][-1] == 499          # the stop tick's row is there
    lost = int(round(2.0 * rate)) - 1
    assert cols["missed"][-1] == lost and s["timing"]["missed_deadlines"] == lost
    assert board.wd_expirations                                       # the card did zero itself
    # the loop's own last write(0) failed (outputs locked); the driver reports what the card holds
    assert s["final_command_nm"] == 0.0 == plant.held_torque_nm()
    assert board.analog_out[0] == 0.0 and not board.amplifier_enabled()
    assert "0 V written" in plant.shutdown_log and "amplifier disabled" in plant.shutdown_log
