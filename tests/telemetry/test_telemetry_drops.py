"""Overrunning the ring: lost rows are counted exactly, reported in status,
stats and as an event in the recording; lossless mode (lockstep) loses none."""

from __future__ import annotations

import numpy as np

from rtctl.run.record import COL, COLUMNS
from rtctl.telemetry import open_telemetry
from rtctl.telemetry.readback import read_recording


def test_overrun_drops_are_counted_exactly_and_logged(tmp_path, make_rows, fast_drain):
    fast_drain(30.0)                      # the consumer will not drain before close()
    tel = open_telemetry(tmp_path, COLUMNS, 100.0)    # smallest ring: 4096 rows
    cap = tel._spec.capacity
    rows = make_rows(3 * cap + 17)
    for row in rows:
        tel.push(row)
    assert tel.dropped == 0               # not yet known: nobody has read
    stats = tel.close()
    lost = len(rows) - cap
    assert stats["dropped"] == lost and stats["rows_written"] == cap
    assert tel.dropped == lost
    rec = read_recording(tmp_path / "telemetry.rrd")
    _t, ticks, theta = rec.scalars["theta"]
    assert np.array_equal(ticks, np.arange(lost, len(rows)))        # exactly the newest `cap` rows
    assert np.array_equal(theta, rows[lost:, COL["theta"]])
    warn = [e for e in rec.events if e[2] == "WARN" and "overwritten" in e[3]]
    assert len(warn) == 1 and f"{lost} tick rows" in warn[0][3] and warn[0][1] == lost


def test_status_shows_drops_while_running(tmp_path, make_rows, fast_drain):
    fast_drain(0.2)
    tel = open_telemetry(tmp_path, COLUMNS, 100.0)
    cap = tel._spec.capacity
    for row in make_rows(2 * cap):
        tel.push(row)
    import time
    deadline = time.monotonic() + 20
    while tel.dropped == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert tel.dropped > 0 and f"drops={tel.dropped}" in tel.status()
    tel.close()


def test_lossless_mode_waits_instead_of_dropping(tmp_path, make_rows, fast_drain):
    fast_drain(0.02)
    tel = open_telemetry(tmp_path, COLUMNS, 100.0, lossless=True)
    rows = make_rows(4 * tel._spec.capacity)
    for row in rows:
        tel.push(row)
    stats = tel.close()
    assert stats["dropped"] == 0 and stats["rows_written"] == len(rows)
    _t, ticks, v = read_recording(tmp_path / "telemetry.rrd").scalars["tau"]
    assert np.array_equal(ticks, np.arange(len(rows))) and np.array_equal(v, rows[:, COL["tau"]])


def test_rows_without_a_finite_time_are_counted_not_logged(tmp_path, make_rows):
    rows = make_rows(10)
    rows[5, COL["t"]] = np.nan
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0)
    for row in rows:
        tel.push(row)
    stats = tel.close()
    assert stats["dropped"] == 1 and stats["rows_written"] == 9
    rec = read_recording(tmp_path / "telemetry.rrd")
    assert rec.scalars["theta"][1].tolist() == [0, 1, 2, 3, 4, 6, 7, 8, 9]
    assert any("non-finite t" in e[3] for e in rec.events)
