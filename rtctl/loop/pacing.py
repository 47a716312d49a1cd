"""Pacers: what makes one tick start on time.

The loop body is the same in every mode; only `pacer.wait()` differs:

* `RealtimePacer` — the host clock. Absolute integer-nanosecond deadlines
  t0 + k*T (no drift: a loop that sleeps `period - elapsed` loses 7–10 % of its
  cycles). It sleeps until `spin` ns — plus the sleep overshoot it has
  learned, together at most 80 % of the period — before the deadline, then
  busy-waits the rest (the OS timer slack and wake-up jitter are paid inside
  the spin, not after the deadline). If the deadline has already passed when
  `wait()` is called (an overrun), it never sleeps on it and never runs stale
  cycles back to back: it skips to the next grid point in the future and
  counts the periods it missed.
* `HardwarePacer` — the plant's `read()` blocks on the device's own sample
  clock (Quanser `task_read`); `wait()` returns at once.
* `LockstepPacer` — simulated time, no waiting (tests, batch studies).
* `PacedPacer` — simulated time paced to the host clock (`run.pace =
  "paced"`, the simulator's default): the plant is in lockstep (each read
  advances exactly one period), and the host sleeps to each deadline like
  `RealtimePacer`, so a run looks real time in the viewer and gives the
  lockstep run's result to the bit. After a host stall nothing is skipped:
  the simulation was paused with the host, the grid is re-anchored one period
  after the late tick, and the pause is counted (`pauses`, `paused_ns`).

`wait()` returns the number of periods missed before this tick; afterwards
`pacer.k` is the grid index of the tick and `pacer.latency_ns` how late the
wake-up was against its deadline (0 for lockstep, NaN-equivalent -1 for
hardware pacing where the host has no deadline).
"""

from __future__ import annotations

import time

_clock = time.perf_counter_ns   # CLOCK_MONOTONIC on Linux, QPC on Windows
_sleep = time.sleep


class LockstepPacer:
    """No waiting: each read() of a lockstep plant advances one period."""

    mode = "lockstep"
    has_deadlines = False

    def __init__(self, period_ns: int):
        self.period_ns = int(period_ns)
        self.k = -1
        self.latency_ns = 0
        self.t0_ns = 0

    def start(self) -> None:
        self.t0_ns = _clock()
        self.k = -1

    def wait(self) -> int:
        self.k += 1
        return 0

    def anchor(self, t_ns: int) -> None:
        """Nothing to align: no host deadlines."""


class HardwarePacer(LockstepPacer):
    """The plant blocks in read() on its own clock; the host only counts."""

    mode = "hardware"

    def __init__(self, period_ns: int):
        super().__init__(period_ns)
        self.latency_ns = -1


class RealtimePacer:
    """Absolute-deadline host pacing with a short spin before each deadline."""

    mode = "realtime"
    has_deadlines = True

    def __init__(self, period_ns: int, spin_ns: int = 150_000):
        if period_ns <= 0:
            raise ValueError("period_ns must be positive")
        self.period_ns = int(period_ns)
        self.spin_ns = max(0, min(int(spin_ns), self.period_ns))
        self.t0_ns = 0
        self.k = -1
        self.latency_ns = 0
        self.missed_total = 0
        self.oversleep_ns = 0
        self.oversleep_max_ns = max(0, (self.period_ns * 4) // 5 - self.spin_ns)

    def start(self) -> None:
        """Tick 0 is due now; later ticks at t0 + k*T."""
        self.t0_ns = _clock()
        self.k = -1
        self.missed_total = 0

    def _learn(self, over_ns: int) -> None:
        """Track how late sleep() returns (timer slack: ~50 µs on Linux without
        SCHED_FIFO, ~0.5-1 ms on Windows) as a slowly decaying maximum, and wake
        that much earlier, so the wake-up lands in the spin.  Lateness of a
        period or more is a host stall, not timer slack: it is not learned."""
        decayed = self.oversleep_ns - (self.oversleep_ns >> 8)     # x(1 - 1/256) per tick
        if 0 < over_ns < self.period_ns and over_ns > decayed:
            decayed = over_ns
        self.oversleep_ns = min(decayed, self.oversleep_max_ns)

    def anchor(self, t_ns: int) -> None:
        """Put the deadline grid's origin at `t_ns` (just after tick 0's read).

        A plant whose clock starts at its first read (the real-time simulator)
        then never sees a later read land before its own period boundary: every
        deadline is >= its clock origin + k*T, so read k samples period k."""
        self.t0_ns = int(t_ns)

    def _until(self, deadline: int, now: int) -> int:
        """Sleep to `spin` (+ the learned overshoot) before `deadline`, then spin to it."""
        wake_early = deadline - self.spin_ns - self.oversleep_ns
        if now < wake_early:
            _sleep((wake_early - now) * 1e-9)
            now = _clock()
            self._learn(now - wake_early)
        while now < deadline:   # the short spin
            now = _clock()
        return now

    def wait(self) -> int:
        period = self.period_ns
        t0 = self.t0_ns
        k = self.k + 1
        deadline = t0 + k * period
        now = _clock()
        missed = 0
        if now > deadline and k > 0:
            # Overrun: the deadline passed before we got here. Skip to the next
            # grid point in the future instead of running stale cycles.
            k_next = (now - t0) // period + 1
            missed = k_next - k
            k = k_next
            deadline = t0 + k * period
        if k > 0:
            now = self._until(deadline, now)
        self.latency_ns = now - deadline
        self.k = k
        self.missed_total += missed
        return missed


class PacedPacer(RealtimePacer):
    """Host-clock deadlines over a lockstep plant; a late tick pauses, never skips."""

    mode = "paced"

    def __init__(self, period_ns: int, spin_ns: int = 150_000):
        super().__init__(period_ns, spin_ns)
        self.pauses = 0
        self.paused_ns = 0

    def start(self) -> None:
        super().start()
        self.pauses = 0
        self.paused_ns = 0

    def wait(self) -> int:
        k = self.k + 1
        deadline = self.t0_ns + k * self.period_ns
        now = _clock()
        if now > deadline and k > 0:
            # Late: run now. Less than a period late, the grid stays (the next
            # ticks catch up); a period or more (a host stall), the next
            # deadline is one period after this tick. Either way the lockstep
            # plant lost nothing: it was paused with the host.
            late = now - deadline
            if late >= self.period_ns:
                self.pauses += 1
                self.paused_ns += late
                self.t0_ns += late
            self.k = k
            self.latency_ns = late
            return 0
        if k > 0:                      # on time: sleep + spin to the deadline
            now = self._until(deadline, now)
        self.k = k
        self.latency_ns = now - deadline
        return 0

    def describe(self) -> str:
        return (f"paced: simulated time paused {self.pauses} times for {self.paused_ns * 1e-6:.0f} ms "
                "in total (host stalls)") if self.pauses else "paced: simulated time never paused"


def make_pacer(mode: str, rate_hz: float, spin_us: float = 150.0):
    """`mode`: "realtime", "hardware", "lockstep" (the plant's pacing) or "paced"
    (a lockstep plant on host deadlines)."""
    period_ns = round(1e9 / rate_hz)
    if mode == "realtime":
        return RealtimePacer(period_ns, round(spin_us * 1000))
    if mode == "hardware":
        return HardwarePacer(period_ns)
    if mode == "lockstep":
        return LockstepPacer(period_ns)
    if mode == "paced":
        return PacedPacer(period_ns, round(spin_us * 1000))
    raise ValueError(f"unknown pacing mode {mode!r}")
