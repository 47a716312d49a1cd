"""End to end: a 10 s lockstep `rtctl run` on the simulated rig; the .rrd read
back with rerun.chunk.RrdReader must match ticks.parquet signal by signal —
values exact, times exact to the nanosecond, the blueprint present."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq

from rtctl.telemetry.layout import SERIES
from rtctl.telemetry.readback import read_recording


def test_lockstep_run_rrd_matches_ticks_parquet(tmp_path, ns_of):
    r = subprocess.run([sys.executable, "-m", "rtctl", "run", "--pace", "lockstep", "--duration", "10",
                        "--out", str(tmp_path), "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    run_dir, = [p for p in tmp_path.iterdir() if p.is_dir()]
    summary = json.loads((run_dir / "summary.json").read_text())
    tel = summary["telemetry"]
    assert tel["consumer"] == "ok" and tel["dropped"] == 0 and tel["rows_written"] == summary["ticks"] == 10001

    table = pq.read_table(run_dir / "ticks.parquet")
    cols = {name: table.column(name).to_numpy() for name in table.schema.names}
    ticks = cols["tick"].astype(np.int64)
    t_ns = np.array([ns_of(x) for x in cols["t"]])
    rec = read_recording(run_dir / "telemetry.rrd")
    assert rec.has_footer
    full = 0
    for s in SERIES:
        v = cols[s.column]
        if s.column not in rec.scalars:          # an entity entirely NaN all run is not sent
            assert np.isnan(v).all(), s.column
            continue
        got_t, got_tick, got_v = rec.scalars[s.column]
        # a batch in which a signal is entirely NaN is not sent: missing ticks must be NaN
        idx = np.searchsorted(ticks, got_tick)
        assert np.array_equal(ticks[idx], got_tick), s.column
        assert np.array_equal(got_t, t_ns[idx]), s.column
        assert np.array_equal(got_v, v[idx], equal_nan=True), s.column
        missing = np.setdiff1d(ticks, got_tick)
        assert np.isnan(v[missing]).all(), s.column
        full += len(got_tick) == len(ticks)
    assert full >= 15          # θ, θ̇, θ_d, z(L), τ..., timing: every tick present

    assert any(e[1] == 0 and "run started" in e[3] for e in rec.events)
    # fault windows: one event per edge of ticks.parquet's fault_active, at that tick
    fa = cols["fault_active"] > 0.5
    edges = np.flatnonzero(fa != np.concatenate(([False], fa[:-1])))
    assert len(edges) >= 8                               # the paper's (42): [0,1), [2,3), ...
    got = [e[1] for e in rec.events if e[3].startswith("fault window")]
    assert got == ticks[edges].tolist()
    assert len(rec.profiles) >= 250                      # ~30 Hz beam profile over 10 s
    for p_ns, p_tick, strip in rec.profiles:
        assert p_ns == t_ns[p_tick] and strip.shape[1] == 2 and len(strip) >= 10
    assert "Hub angle θ vs θ_d [rad]" in rec.blueprint_views and len(rec.blueprint_views) >= 10
