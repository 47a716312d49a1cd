"""Intermittent actuator faults (14): tau = sigma(t) u_f + u_{f,h}(t).

A fault window h is active for t in [start, end): the actuator keeps a
fraction sigma_h of its effect and adds a floating bias
u_{f,h}(t) = bias * exp(-bias_decay * t), with t the absolute time as in the
paper's (42). Outside every window sigma = 1 and the bias is 0 (Remark 4).

Schedules:
* `PeriodicSchedule` — the paper's (42): sigma = 0.5, bias 0.1 e^{-0.2 t} on
  [g-1, g) for odd g, i.e. [0,1), [2,3), [4,5), ... (`paper_schedule()`);
* `WindowSchedule` — an explicit, sorted, non-overlapping list of windows;
* `RandomSchedule` — seeded Poisson arrivals (rate per second), durations,
  sigma and bias drawn uniformly from ranges; generated lazily, so any
  horizon works and the same seed always gives the same windows.

Window edges are compared with a 1 ns tolerance, so a loop whose tick times
are k*dt in floating point (1000 * 0.001 may be 0.9999999999999999) switches on
tick round(start/dt) exactly, never one tick late.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
import random
from dataclasses import dataclass, field

import numpy as np

from ..core import jit
from ..core.interfaces import StepKernel
from ..core.jit import Slot, kernel
from ..core.signals import Signal
from ..core.errors import ConfigError
from ..core.schema import meta
from .base import ActuatorPath, ActuatorWrapper

EDGE_TOL = 1e-9  # [s]


@dataclass(frozen=True)
class FaultWindow:
    start: float = field(metadata=meta(0.0, doc="window opens at this time [s]"))
    end: float = field(metadata=meta(0.0, doc="window closes at this time [s] (exclusive)"))
    sigma: float = field(default=0.5, metadata=meta(0.0, 1.0, lo_open=True,
                         doc="(14) efficiency factor sigma_h, 0 < sigma_h <= 1"))
    bias: float = field(default=0.0, metadata=meta(-100.0, 100.0, doc="bias amplitude [N m]"))
    bias_decay: float = field(default=0.0, metadata=meta(0.0, 1e6,
                              doc="bias(t) = bias*exp(-bias_decay*t), t absolute [1/s]"))

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for k in ("start", "end", "sigma", "bias", "bias_decay"):
            if not math.isfinite(getattr(self, k)):
                raise ConfigError(f"fault window {k} = {getattr(self, k)!r} must be a finite number")
        if not 0.0 <= self.start < self.end:
            raise ConfigError(f"fault window [{self.start:g}, {self.end:g}): need 0 <= start < end")
        if not 0.0 < self.sigma <= 1.0:
            raise ConfigError(f"fault window sigma = {self.sigma:g} is out of range; allowed: > 0 and <= 1")
        if self.bias_decay < 0.0:
            raise ConfigError(f"fault window bias_decay = {self.bias_decay:g} is out of range; allowed: >= 0")

    def bias_at(self, t: float) -> float:
        return decayed_bias(self.bias, self.bias_decay, t)


# -- the schedule as a table (one copy of the window logic, compiled or not) ----
# T[0] the kind; PERIODIC: T[1:7] = offset, period, on, sigma, bias, bias_decay (one
# window, index 0, every period); WINDOWS: T[1] = n, then starts[n], ends[n],
# sigmas[n], biases[n], decays[n] (sorted, disjoint; index i = the i-th window).
PERIODIC, WINDOWS = 0.0, 1.0


@kernel
def decayed_bias(bias: float, decay: float, t: float) -> float:
    """u_{f,h}(t) = bias e^(-bias_decay t) (14), t absolute as in (42)."""
    return bias * math.exp(-decay * t) if decay else bias


@kernel
def window_index(T, cur, c: int, t: float) -> int:
    """The index of the window active at t (edges with EDGE_TOL), -1 for none.
    cur[c]: the index found last (the loop asks in increasing t: O(1) amortised)."""
    if T[0] == PERIODIC:
        x = t - T[1] + EDGE_TOL
        if x < 0.0:
            return -1
        j = math.floor(x / T[2])
        return 0 if x - j * T[2] < T[3] else -1
    n = int(T[1])
    if n == 0:
        return -1
    x = t + EDGE_TOL
    i = int(cur[c])
    if not (i < n and T[2 + i] <= x and (i + 1 == n or T[2 + i + 1] > x)):
        i = int(np.searchsorted(T[2:2 + n], x, side="right")) - 1    # bisect_right(starts, x) - 1
        if i < 0:
            return -1
        cur[c] = i
    return i if T[2 + i] <= x < T[2 + n + i] else -1


class FaultSchedule(ABC):
    """Maps a time to the active window (or None), through its table (`window_index`)."""

    def window_at(self, t: float) -> FaultWindow | None:
        i = window_index(self.table, self._cur, 0, t)
        return self.window(i) if i >= 0 else None

    @property
    @abstractmethod
    def table(self):
        """The schedule as `window_index`'s table T (a kernel buffer)."""

    @abstractmethod
    def window(self, i: int) -> FaultWindow:
        """The window of index i (what `window_index` returned)."""

    grows = False                # True: the table grows as time goes on (`grow`)

    def grow(self, t: float) -> bool:
        """Extend the table to cover time t; True if it changed (a new buffer)."""
        return False

    @abstractmethod
    def windows_until(self, t_end: float) -> list[FaultWindow]:
        """All windows that open before t_end (for reports and figures)."""

    def describe(self) -> str:
        return type(self).__name__


class PeriodicSchedule(FaultSchedule):
    """The same window every `period` seconds: [offset + j*period, ... + on)."""

    def __init__(self, period: float = 2.0, on: float = 1.0, offset: float = 0.0,
                 sigma: float = 0.5, bias: float = 0.1, bias_decay: float = 0.2):
        if not (period > 0.0 and 0.0 < on <= period and offset >= 0.0):
            raise ConfigError(f"periodic fault schedule: need period > 0, 0 < on <= period, offset >= 0 "
                              f"(got period={period:g}, on={on:g}, offset={offset:g})")
        self.period, self.on, self.offset = period, on, offset
        self._proto = FaultWindow(offset, offset + on, sigma, bias, bias_decay)
        self._table = jit.buffer([PERIODIC, offset, period, on, sigma, bias, bias_decay])
        self._cur = jit.buffer([0.0])

    @property
    def table(self):
        return self._table

    def window(self, i: int) -> FaultWindow:
        return self._proto          # the same window every period

    def windows_until(self, t_end: float) -> list[FaultWindow]:
        p = self._proto
        out, j = [], 0
        while self.offset + j * self.period < t_end:
            s = self.offset + j * self.period
            out.append(FaultWindow(s, s + self.on, p.sigma, p.bias, p.bias_decay))
            j += 1
        return out

    def describe(self) -> str:
        p = self._proto
        return (f"periodic(period={self.period:g}, on={self.on:g}, sigma={p.sigma:g}, "
                f"bias={p.bias:g}*exp(-{p.bias_decay:g} t))")


def paper_schedule() -> PeriodicSchedule:
    """(42): tau = 0.5 u_f + 0.1 e^{-0.2 t} on [g-1, g), g odd; else tau = u_f."""
    return PeriodicSchedule(period=2.0, on=1.0, offset=0.0, sigma=0.5, bias=0.1, bias_decay=0.2)


class WindowSchedule(FaultSchedule):
    """An explicit list of windows (sorted by start, not overlapping)."""

    def __init__(self, windows: list[FaultWindow] | tuple[FaultWindow, ...]):
        ws = sorted(windows, key=lambda w: w.start)
        for a, b in zip(ws, ws[1:]):
            if b.start < a.end:
                raise ConfigError(f"fault windows [{a.start:g}, {a.end:g}) and [{b.start:g}, {b.end:g}) "
                                  "overlap; make them disjoint")
        self.windows = ws
        self._cur = jit.buffer([0.0])
        self._load()

    def _load(self) -> None:
        ws = self.windows
        self._table = jit.buffer([WINDOWS, float(len(ws))] + [w.start for w in ws] + [w.end for w in ws]
                                 + [w.sigma for w in ws] + [w.bias for w in ws] + [w.bias_decay for w in ws])

    @property
    def table(self):
        return self._table

    def window(self, i: int) -> FaultWindow:
        return self.windows[i]

    def windows_until(self, t_end: float) -> list[FaultWindow]:
        return [w for w in self.windows if w.start < t_end]

    def describe(self) -> str:
        return f"windows({len(self.windows)})"


@dataclass(frozen=True)
class RandomFaultSpec:
    """A seeded random schedule: Poisson window arrivals, uniform parameters."""

    seed: int = field(default=0, metadata=meta(0, 2**63 - 1))
    rate: float = field(default=0.5, metadata=meta(0.0, 1000.0, lo_open=True,
                        doc="mean number of windows per second"))
    duration_min: float = field(default=0.2, metadata=meta(0.0, 1e6, lo_open=True))
    duration_max: float = field(default=1.0, metadata=meta(0.0, 1e6, lo_open=True))
    sigma_min: float = field(default=0.3, metadata=meta(0.0, 1.0, lo_open=True))
    sigma_max: float = field(default=1.0, metadata=meta(0.0, 1.0, lo_open=True))
    bias_min: float = field(default=-0.1, metadata=meta(-100.0, 100.0))
    bias_max: float = field(default=0.1, metadata=meta(-100.0, 100.0))
    bias_decay: float = field(default=0.0, metadata=meta(0.0, 1e6))
    start: float = field(default=0.0, metadata=meta(0.0, 1e9, doc="no window opens before this [s]"))

    def validate(self) -> None:
        for lo, hi in (("duration_min", "duration_max"), ("sigma_min", "sigma_max"),
                       ("bias_min", "bias_max")):
            if getattr(self, lo) > getattr(self, hi):
                raise ConfigError(f"random fault spec: {lo} = {getattr(self, lo):g} must not exceed "
                                  f"{hi} = {getattr(self, hi):g}")


class RandomSchedule(FaultSchedule):
    def __init__(self, spec: RandomFaultSpec):
        spec.validate()
        self.spec = spec
        self._rng = random.Random(spec.seed)
        self._next_start = spec.start + self._rng.expovariate(spec.rate)
        self._inner = WindowSchedule([])

    def _extend(self, t: float) -> None:
        s, rng, ws = self.spec, self._rng, self._inner.windows
        n = len(ws)
        while self._next_start <= t + EDGE_TOL:
            start = self._next_start
            end = start + rng.uniform(s.duration_min, s.duration_max)
            ws.append(FaultWindow(start, end, rng.uniform(s.sigma_min, s.sigma_max),
                                  rng.uniform(s.bias_min, s.bias_max), s.bias_decay))
            # the next arrival counts from this window's end: windows never overlap
            self._next_start = end + rng.expovariate(s.rate)
        if len(ws) != n:
            self._inner._load()

    grows = True

    def grow(self, t: float) -> bool:
        if t + EDGE_TOL >= self._next_start:
            self._extend(t)
            return True
        return False

    def window_at(self, t: float) -> FaultWindow | None:
        self.grow(t)
        return self._inner.window_at(t)

    @property
    def table(self):
        return self._inner.table

    def window(self, i: int) -> FaultWindow:
        return self._inner.window(i)

    def windows_until(self, t_end: float) -> list[FaultWindow]:
        self._extend(t_end)
        return self._inner.windows_until(t_end)

    def describe(self) -> str:
        s = self.spec
        return (f"random(seed={s.seed}, rate={s.rate:g}/s, duration {s.duration_min:g}..{s.duration_max:g} s, "
                f"sigma {s.sigma_min:g}..{s.sigma_max:g}, bias {s.bias_min:g}..{s.bias_max:g})")


# The stage's state S (fault_stage): the recorded signals first.
SIGMA, BIAS, ACTIVE, WINDOW, TRANSITION, CURSOR = range(6)
STATE_SIZE = 6


@kernel("float64(float64[::1], float64[::1], float64, float64, float64)")
def fault_stage(S, T, u_f: float, t: float, dt: float) -> float:
    """tau = sigma(t) u_f + bias(t) (14) with the window of table T active at t."""
    w = window_index(T, S, CURSOR, t)
    if w == S[WINDOW]:
        S[TRANSITION] = 0.0
        if w < 0:
            return u_f                       # (14) with sigma = 1, bias = 0
    else:
        # +1 a window opened, -1 it closed (back-to-back windows: +1)
        S[TRANSITION] = 1.0 if w >= 0 else -1.0
        S[WINDOW] = w
        if w < 0:
            S[SIGMA] = 1.0
            S[BIAS] = 0.0
            S[ACTIVE] = 0.0
            return u_f
        S[SIGMA] = T[4] if T[0] == PERIODIC else T[2 + 2 * int(T[1]) + w]
        S[ACTIVE] = 1.0
    if T[0] == PERIODIC:
        b, decay = T[5], T[6]
    else:
        n = int(T[1])
        b, decay = T[2 + 3 * n + w], T[2 + 4 * n + w]
    bias = decayed_bias(b, decay, t)
    S[BIAS] = bias
    return S[SIGMA] * u_f + bias             # (14)


class FaultWrapper(ActuatorWrapper):
    """tau = sigma(t) * inner(u) + bias(t)   (14)."""

    signals = (
        Signal("sigma", "1", "the fault's gain σ(t) of (14)", plot="/fault", label="σ(t)"),
        Signal("bias", "N m", "the fault's additive torque bias of (14)", plot="/fault", label="bias"),
        Signal("fault_active", "1 (flag)", "1.0 inside a fault window", plot="/fault", label="fault active"),
    )

    sigma = Slot("_s", SIGMA)
    bias = Slot("_s", BIAS)

    def __init__(self, inner: ActuatorPath, schedule: FaultSchedule):
        super().__init__(inner)
        self.schedule = schedule
        self._s = jit.buffer([0.0] * STATE_SIZE)
        self._np = not isinstance(self._s, list)
        self._head = self._s[:len(self.signals)] if self._np else None
        self.reset_own()

    def reset_own(self) -> None:
        # sigma 1, bias 0, no fault, no window (-1), no transition, cursor 0 (in place: views stay)
        self._s[:] = [1.0, 0.0, 0.0, -1.0, 0.0, 0.0]

    def apply(self, u: float, t: float, dt: float) -> float:
        u_f = self.inner.apply(u, t, dt)
        sch = self.schedule
        if sch.grows:
            sch.grow(t)
        return fault_stage(self._s, sch.table, u_f, t, dt)

    @property
    def fault_active(self) -> bool:
        return bool(self._s[ACTIVE] != 0.0)

    @property
    def window(self) -> FaultWindow | None:
        """The window active at the last apply (None: none)."""
        i = int(self._s[WINDOW])
        return self.schedule.window(i) if i >= 0 else None

    def signal_values(self) -> list:
        """sigma, bias, fault_active: the first entries of S."""
        return self._head.tolist() if self._np else self._s[:3]

    def kernel(self) -> StepKernel | None:
        """fault_stage on S and the schedule's table (not for a table that grows as the run goes)."""
        if not self._np or self.schedule.grows:
            return None
        return StepKernel(fault_stage, self._s, self.schedule.table, self._rehome, len(self.signals))

    def _rehome(self, S, G) -> None:
        S[:] = self._s
        self._s = S
        self._head = S[:len(self.signals)]
        # G: the schedule's table stays the schedule's (read only; the fused call has a copy)
        G[:] = self.schedule.table

    def transition(self) -> int:
        """+1 if a fault window opened at the last apply(), -1 if one closed, else 0."""
        return int(self._s[TRANSITION])

    def transition_text(self, t: float) -> str:
        """A one-line event for telemetry text logs ('' if nothing changed)."""
        tr = self.transition()
        if tr > 0 and self.window is not None:
            w = self.window
            return (f"fault window opened at t={t:.6g} s: [{w.start:g}, {w.end:g}) sigma={w.sigma:g} "
                    f"bias={w.bias:g}*exp(-{w.bias_decay:g} t)")
        if tr < 0:
            return f"fault window closed at t={t:.6g} s"
        return ""

    def describe(self) -> str:
        return f"Faults[{self.schedule.describe()}]({self.inner.describe()})"
