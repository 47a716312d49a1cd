"""Pacers and timing statistics with a fake clock (no real sleeping)."""

from __future__ import annotations

import numpy as np
import pytest

import rtctl.loop.pacing as pacing
from rtctl.loop.pacing import LockstepPacer, PacedPacer, RealtimePacer, make_pacer
from rtctl.core.distribution import distribution
from rtctl.run.timing import timing_stats

MS = 1_000_000


class FakeClock:
    def __init__(self):
        self.now = 10 * MS
        self.sleeps = []

    def clock(self):
        self.now += 100          # every reading costs 100 ns (so the spin terminates)
        return self.now

    def sleep(self, s):
        assert s > 0, "slept on a passed deadline"
        self.sleeps.append(s)
        self.now += int(s * 1e9) + 20_000     # the OS wakes us 20 µs late


@pytest.fixture
def fake(monkeypatch):
    f = FakeClock()
    monkeypatch.setattr(pacing, "_clock", f.clock)
    monkeypatch.setattr(pacing, "_sleep", f.sleep)
    return f


def test_absolute_deadlines_do_not_drift(fake):
    p = RealtimePacer(MS, spin_ns=150_000)
    p.start()
    t0 = p.t0_ns
    assert p.wait() == 0 and p.k == 0 and not fake.sleeps   # tick 0 is due at start
    for k in range(1, 1001):
        fake.now += 300_000                  # 300 µs of work per tick
        assert p.wait() == 0
        assert p.k == k
        assert 0 <= p.latency_ns < 1_000     # woke in the spin, right at the deadline
    assert fake.now - t0 == pytest.approx(1000 * MS, abs=2_000)   # no accumulated drift


def test_overrun_skips_to_next_grid_point_and_counts(fake):
    p = RealtimePacer(MS, spin_ns=150_000)
    p.start()
    t0 = p.t0_ns
    p.wait()
    p.wait()                                 # ticks 0 and 1 on time
    fake.now = t0 + 4 * MS + 300_000         # tick 1's work overran past deadlines 2, 3, 4
    n_sleeps = len(fake.sleeps)
    missed = p.wait()
    assert missed == 3 and p.k == 5          # skipped 2, 3, 4; runs at 5, not back to back
    assert fake.now >= t0 + 5 * MS
    assert len(fake.sleeps) == n_sleeps + 1  # slept toward deadline 5 only
    assert p.missed_total == 3


def test_late_wake_is_latency_not_a_miss(fake):
    p = RealtimePacer(MS, spin_ns=0)         # no spin: the 20 µs OS lateness shows
    p.start()
    p.wait()
    assert p.wait() == 0
    assert 20_000 <= p.latency_ns < 21_000


def test_anchor_moves_grid_origin(fake):
    p = RealtimePacer(MS)
    p.start()
    p.wait()
    p.anchor(fake.now + 5_000)
    p.wait()
    assert fake.now >= p.t0_ns + MS


def test_lockstep_and_factory():
    p = make_pacer("lockstep", 1000.0)
    assert isinstance(p, LockstepPacer)
    p.start()
    assert [p.wait() for _ in range(3)] == [0, 0, 0] and p.k == 2
    assert make_pacer("realtime", 500.0).period_ns == 2 * MS
    assert make_pacer("hardware", 1000.0).mode == "hardware"
    with pytest.raises(ValueError):
        make_pacer("psychic", 1000.0)


def test_timing_stats_deficit_and_percentiles():
    ks = np.array([0, 1, 2, 5, 6, 7, 8, 9], float)     # 2 skipped of 10
    missed = np.array([0, 0, 0, 2, 0, 0, 0, 0], float)
    lat = np.arange(8, dtype=float)
    s = timing_stats(rate_hz=1000, pace="realtime", grid_index=ks, missed=missed, wake_latency_us=lat,
                     compute_us=lat * 2, gc_runs=1)
    assert s["cycle_deficit_pct"] == pytest.approx(20.0)
    assert s["missed_deadlines"] == 2 and s["ideal_ticks"] == 10 and s["gc_runs"] == 1
    assert s["wake_latency_us"]["p50"] == pytest.approx(3.5) and s["wake_latency_us"]["max"] == 7.0
    assert s["compute_us"]["max"] == 14.0
    d = distribution(np.r_[np.arange(1000.0), np.nan])
    assert d["p99"] == pytest.approx(np.percentile(np.arange(1000.0), 99)) and d["n"] == 1000
    assert timing_stats(rate_hz=1000, pace="lockstep", grid_index=ks, missed=missed, wake_latency_us=lat,
                        compute_us=lat, gc_runs=0)["wake_latency_us"]["p50"] is None


def test_learns_sleep_overshoot_but_not_stalls(monkeypatch):
    f = FakeClock()
    late = {"ns": 600_000}                    # a Windows-like timer: sleep returns 600 µs late

    def sleep(s):
        f.now += int(s * 1e9) + late["ns"]
    monkeypatch.setattr(pacing, "_clock", f.clock)
    monkeypatch.setattr(pacing, "_sleep", sleep)
    p = RealtimePacer(MS, spin_ns=150_000)
    p.start()
    p.wait()
    lat = []
    for _ in range(20):
        f.now += 100_000
        p.wait()
        lat.append(p.latency_ns)
    assert lat[0] > 400_000                   # the first sleep overshoots the deadline
    assert max(lat[2:]) < 1_000               # then it wakes early enough to land in the spin
    assert p.oversleep_ns <= p.oversleep_max_ns == 650_000
    late["ns"] = 5 * MS                        # a host stall is not timer slack
    before = p.oversleep_ns
    f.now += 100_000
    p.wait()
    assert p.oversleep_ns <= before


def test_paced_pacer_pauses_after_a_stall_instead_of_skipping(fake):
    p = PacedPacer(MS, spin_ns=150_000)
    p.start()
    t0 = p.t0_ns
    assert p.wait() == 0 and p.k == 0
    assert p.wait() == 0 and p.k == 1 and 0 <= p.latency_ns < 1_000   # slept to deadline 1
    fake.now = t0 + 5 * MS + 400_000          # a 4.4 ms host stall after tick 1
    assert p.wait() == 0 and p.k == 2         # nothing skipped: the simulation was paused
    late_tick = fake.now
    assert p.latency_ns == pytest.approx(3.4 * MS, abs=1_000)
    assert p.pauses == 1 and p.paused_ns == p.latency_ns
    assert p.wait() == 0 and p.k == 3         # the next deadline is one period after the late tick
    assert fake.now - late_tick == pytest.approx(MS, abs=2_000)
    fake.now += MS + 200_000                   # late by less than a period: catch up, no pause
    assert p.wait() == 0 and p.k == 4 and p.pauses == 1
    assert "paused 1 times" in p.describe()
    assert make_pacer("paced", 1000.0).mode == "paced"
