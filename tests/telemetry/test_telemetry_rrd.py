"""Synthetic rows through the real ring and consumer process, read back from
the .rrd with rerun.chunk.RrdReader: values exact, times exact to the ns."""

from __future__ import annotations

import time

import numpy as np
import pytest

from rtctl.run.config import load_run_config
from rtctl.run.record import COL, COLUMNS
from rtctl.run.runner import run
from rtctl.telemetry import open_telemetry
from rtctl.telemetry.layout import SERIES, seconds_to_ns, series_for
from rtctl.telemetry.readback import read_recording

N = 3000   # 3 s at 1 kHz


def _run(tmp_path, rows, **kw):
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0, **kw)
    y = np.linspace(0.0, 0.419, 20)
    pushed_profiles = []
    for k, row in enumerate(rows):
        tel.push(row)
        t = row[COL["t"]]
        if k in (0, 1234, N - 1):
            tel.event(k, t, ("info", "WARN", "error")[k % 3], f"event {k} σ=0.5 ✓")
        if tel.profile_due(t):
            z = np.sin(y * (k + 1)) * 1e-2
            tel.profile(t, y, z)
            pushed_profiles.append((k, t, z))
        if k % 250 == 0:
            time.sleep(0.01)   # let the consumer drain in several batches
    return tel, tel.close(), pushed_profiles


def test_every_signal_exact_values_and_ns_times(tmp_path, make_rows, ns_of):
    rows = make_rows(N)
    tel, stats, profiles = _run(tmp_path, rows)
    assert stats["consumer"] == "ok" and stats["dropped"] == 0
    assert stats["rows_pushed"] == stats["rows_written"] == N
    rec = read_recording(tmp_path / "telemetry.rrd")
    assert rec.has_footer
    t = rows[:, COL["t"]]
    expect_ns = np.array([ns_of(x) for x in t])          # exact decimal rounding, independent
    assert np.array_equal(seconds_to_ns(t), expect_ns)
    checked = 0
    for s in SERIES:
        col = rows[:, COL[s.column]]
        got_t, got_tick, got_v = rec.scalars[s.column]   # a signal absent all run is sent as NaN
        assert np.array_equal(got_t, expect_ns), s.column      # when its entity has other signals
        assert np.array_equal(got_tick, np.arange(N)), s.column
        assert np.array_equal(got_v, col, equal_nan=True), s.column   # NaN gaps kept as NaN
        assert s.name in rec.static[s.path]["SeriesLines:names"]
        checked += 1
    assert checked == len(SERIES)
    # one legend name per component, in the entity's component order
    for path, members in series_for(COLUMNS):
        assert rec.static[path]["SeriesLines:names"] == [m.name for _j, m in members]
    assert len(series_for(COLUMNS)) == 12                  # timelines stored once per entity
    # every record column except t/tick has a series
    assert {s.column for s in SERIES} == set(COLUMNS) - {"t", "tick"}

    mine = [e for e in rec.events if e[3].startswith("event ")]
    assert [(e[1], e[2], e[3]) for e in mine] == [
        (0, "INFO", "event 0 σ=0.5 ✓"), (1234, "WARN", "event 1234 σ=0.5 ✓"), (N - 1, "ERROR", f"event {N - 1} σ=0.5 ✓")]
    assert [e[0] for e in mine] == [ns_of(t[k]) for k in (0, 1234, N - 1)]
    fault = [e for e in rec.events if e[3].startswith("fault window")]
    assert [e[1] for e in fault] == list(range(100, N, 100))     # every edge of the synthetic windows

    assert len(rec.profiles) == len(profiles) >= 80      # ~30 Hz over 3 s
    y = np.linspace(0.0, 0.419, 20)
    for (t_ns, tick, strip), (k, tk, z) in zip(rec.profiles, profiles):
        assert t_ns == ns_of(tk) and tick == k
        # Vec2D is float32 in Rerun: exact after the same cast
        assert np.array_equal(strip, np.column_stack((y, z)).astype(np.float32).astype(np.float64))

    # the default blueprint travels in the file, with the 5 s sliding window
    assert "Hub angle θ vs θ_d [rad]" in rec.blueprint_views
    assert "Beam profile z(y) [m]" in rec.blueprint_views and "Events" in rec.blueprint_views
    assert rec.blueprint_ranges and all(r["timeline"] == "t" and r["range"]["start"] == -5_000_000_000
                                        for r in rec.blueprint_ranges)


def test_long_profiles_are_thinned_keeping_both_ends(tmp_path):
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0, profile_points=16)
    y = np.linspace(0.0, 0.419, 101)
    row = np.zeros(len(COLUMNS))
    tel.push(row)
    tel.profile(0.0, y, y ** 2)
    tel.close()
    (_t, _k, strip), = read_recording(tmp_path / "telemetry.rrd").profiles
    assert strip.shape == (16, 2)
    assert strip[0, 0] == 0.0 and strip[-1, 0] == np.float32(0.419)
    assert np.allclose(strip[:, 1], strip[:, 0] ** 2, rtol=1e-6)


def test_status_and_stats_report_state(tmp_path):
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0)
    assert tel.status().startswith("tel ok drops=0")
    assert str(tmp_path / "telemetry.rrd") in tel.banner()
    stats = tel.close()
    assert tel.close() == stats                         # idempotent
    assert stats["viewer"] is None and stats["viewer_state"] == "off"
    assert stats["rrd_bytes"] == (tmp_path / "telemetry.rrd").stat().st_size
    tel.push(np.zeros(len(COLUMNS)))                    # late calls are harmless
    assert tel.status() == "tel closed"


def test_fault_saturation_and_overrun_events_are_derived_from_rows(tmp_path, make_rows):
    rows = make_rows(1000)
    rows[:, COL["fault_active"]] = 0.0
    rows[200:400, COL["fault_active"]] = 1.0        # one window: opens at 200, closes at 400
    rows[:, COL["sigma"]] = np.where(rows[:, COL["fault_active"]] > 0, 0.5, 1.0)
    rows[:, COL["bias"]] = 0.1
    rows[:, COL["saturated"]] = 0.0
    rows[700:703, COL["saturated"]] = 1.0
    rows[:, COL["missed"]] = 0.0
    rows[850, COL["missed"]] = 3.0
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0)
    for k, row in enumerate(rows):
        tel.push(row)
        if k % 100 == 0:
            time.sleep(0.02)   # edges may fall on batch boundaries
    tel.close()
    ev = [(e[1], e[2], e[3]) for e in read_recording(tmp_path / "telemetry.rrd").events]
    assert (200, "WARN", "fault window opens: σ = 0.5, bias = +0.1 N m") in ev
    assert (400, "INFO", "fault window closes") in ev
    assert (700, "WARN", "actuator saturated") in ev and (703, "INFO", "actuator back within limits") in ev
    over = [e for e in ev if e[2].startswith("overrun")]
    assert len(over) == 1 and over[0][0] == 850 and "3 periods skipped" in over[0][2]
    assert len(ev) == 5


def test_push_accepts_lists_and_strided_rows(tmp_path, make_rows):
    rows = make_rows(4)
    wide = np.zeros((4, 2 * len(COLUMNS)))
    wide[:, ::2] = rows                                   # strided views of the same rows
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0)
    tel.push(rows[0])
    tel.push(list(rows[1]))
    tel.push(wide[2, ::2])
    tel.push(rows[3].astype(np.float32).astype(np.float64))
    with pytest.raises(ValueError):
        tel.push(np.zeros(3))                            # wrong length is an error, not garbage
    tel.close()
    _t, ticks, v = read_recording(tmp_path / "telemetry.rrd").scalars["theta"]
    assert ticks.tolist() == [0, 1, 2, 3]
    assert v[:3].tolist() == rows[:3, COL["theta"]].tolist()


def test_each_component_is_read_back_as_the_column_it_is(tmp_path):
    """A run records only the columns its blocks declare (PDC: no u_fd in /control):
    the file names each entity's columns, so a component is never read as its neighbour."""
    cfg = load_run_config("paper-sim", {"run.pace": "lockstep", "run.duration_s": 0.5, "controller.name": "pdc",
                                        "telemetry.viewer": "none"})
    res = run(cfg, record_dir=tmp_path)
    rec = read_recording(res.run_dir / "telemetry.rrd")
    cols = res.columns
    assert "u_fd" not in cols and {"v_cmd", "u_f", "tau_cmd", "tau"} <= set(rec.scalars)
    for name, (_t, _k, v) in rec.scalars.items():
        assert np.array_equal(v, cols[name][:len(v)], equal_nan=True), name
