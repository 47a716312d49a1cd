"""p50/p99/p99.9/max/mean of a sample of durations: the one definition the run's
timing statistics (rtctl.run.timing) and a driver's link statistics share."""

from __future__ import annotations

import numpy as np

PERCENTILES = (("p50", 50.0), ("p99", 99.0), ("p999", 99.9))


def distribution(x_us: np.ndarray) -> dict:
    """p50/p99/p99.9/max/mean of finite samples [µs] (None if there are none)."""
    x = np.asarray(x_us, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {k: None for k, _ in PERCENTILES} | {"max": None, "mean": None, "n": 0}
    q = np.percentile(x, [p for _, p in PERCENTILES])
    out = {k: float(v) for (k, _), v in zip(PERCENTILES, q)}
    out.update(max=float(x.max()), mean=float(x.mean()), n=int(x.size))
    return out
