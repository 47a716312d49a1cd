from __future__ import annotations

from decimal import ROUND_HALF_EVEN, Decimal

import numpy as np
import pytest

from rtctl.run.record import COL, COLUMNS


def synthetic_rows(n: int, rate_hz: float = 1000.0, seed: int = 0) -> np.ndarray:
    """Record rows with every column distinct and awkward: random doubles,
    a signal absent all run (NaN), one with NaN gaps, times with µs jitter."""
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((n, len(COLUMNS))) * np.logspace(-6, 3, len(COLUMNS))
    k = np.arange(n)
    rows[:, COL["tick"]] = k
    rows[:, COL["t"]] = k / rate_hz + rng.uniform(-2e-5, 2e-5, n) * (k > 0)
    rows[:, COL["true_theta"]] = np.nan                  # absent (hardware)
    rows[k % 7 == 3, COL["volts"]] = np.nan              # gaps
    rows[:, COL["fault_active"]] = (k // 100) % 2
    rows[:, COL["saturated"]] = 0.0
    rows[:, COL["missed"]] = 0.0
    return rows


def exact_ns(t: float) -> int:
    """Nanoseconds of a double, rounded half-even from its exact binary value
    (independent of the float product the telemetry uses)."""
    return int((Decimal(t) * 1_000_000_000).to_integral_value(rounding=ROUND_HALF_EVEN))


@pytest.fixture
def fast_drain(monkeypatch):
    """Let a test choose how often the consumer drains (module constant)."""
    import rtctl.telemetry.handle as h

    def set_period(seconds: float) -> None:
        monkeypatch.setattr(h, "DRAIN_PERIOD_S", seconds)

    return set_period


@pytest.fixture
def make_rows():
    return synthetic_rows


@pytest.fixture
def ns_of():
    return exact_ns
