"""A recorded run as the model sees it: what the rig measured and applied.

`load_recording(run_dir)` reads `ticks.parquet` (+ `summary.json` when
present) and keeps only what a rig measures — the hub angle θ (encoder or
potentiometer, the `theta_meas` column; never `theta`, which is the
estimator's estimate — the Kalman filter's is smoothed through BASE's model), the raw strain-gauge volts (`strain_v`)
and the command the plant reported applying (`volts` for a voltage-driven
motor, else `tau_applied`) — placed on the loop's period grid (a lost sample
or a host stall leaves a gap in the grid; the command written last is held
over it, as the plant held it). The simulator's `true_*` columns are kept
apart in `truth`, for `rtctl replay` to draw; identification never reads them.

Every problem with the input is one `RecordError` line naming the file and
the fix: no ticks.parquet, a truncated or unreadable parquet, missing
columns, NaN samples, time not advancing.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtctl.core.errors import RtctlError

MEASURED = ("t", "theta", "strain_v", "volts", "tau_applied")
TRUTH = ("true_theta", "true_z_tip")
RAW_THETA = "theta_meas"         # the raw hub-angle sensor (records before it: `theta`, see _raw_theta)
ESTIMATE = ("z_tip",)           # the loop's estimate of z(L) (drawn by replay, never fitted)


class RecordError(RtctlError):
    """A run directory / record that cannot be used as it is."""


@dataclass
class Recording:
    path: Path
    rate_hz: float
    grid: np.ndarray              # period index of each sample (int64, grid[0] = 0)
    t: np.ndarray                 # sample times [s]
    theta: np.ndarray             # measured hub angle [rad]
    strain: np.ndarray | None     # strain-gauge volts, None = no gauge on this rig
    command: np.ndarray           # applied command at each sample tick (held to the next)
    input_kind: str               # "volts" (motor) or "torque" (ideal torque source)
    summary: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)      # true_theta, true_z_tip (simulator only)
    z_tip_estimate: np.ndarray | None = None       # the estimator's z(L) during the run
    # samples kept out of the fit's residuals (True: excluded; None: none), e.g. clipped at the ADC range
    theta_excluded: np.ndarray | None = None
    strain_excluded: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def periods(self) -> int:
        """Length of the period grid (samples + gaps)."""
        return int(self.grid[-1]) + 1

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    def input_on_grid(self, delay: int = 0) -> np.ndarray:
        """The command held over each period [k, k+1) of the grid, delayed by
        `delay` whole periods (zero before; a transport delay of the rig)."""
        u = np.zeros(self.periods)
        counts = np.diff(np.append(self.grid, self.periods))
        held = np.repeat(self.command, counts)
        if delay <= 0:
            u[:] = held
        elif delay < len(u):
            u[delay:] = held[:-delay]
        return u

    def slice(self, t_end: float) -> "Recording":
        """The first `t_end` seconds (a shorter problem for the first estimate)."""
        n = max(2, int(np.searchsorted(self.t, self.t[0] + t_end, side="right")))
        return self._take(slice(0, n))

    def masked(self, keep: np.ndarray) -> "Recording":
        """Only the samples `keep` selects (for comparing a held-out span; not
        to simulate: the command before the span is gone)."""
        return self._take(keep)

    def _take(self, idx) -> "Recording":
        """The samples `idx` (a slice or a boolean mask) of every per-sample array."""
        def part(x):
            return None if x is None else x[idx]
        return Recording(self.path, self.rate_hz, self.grid[idx], self.t[idx], self.theta[idx],
                         part(self.strain), self.command[idx], self.input_kind, self.summary,
                         {k: v[idx] for k, v in self.truth.items()}, part(self.z_tip_estimate),
                         part(self.theta_excluded), part(self.strain_excluded))


def _read_summary(run_dir: Path) -> dict:
    p = run_dir / "summary.json"
    if not p.exists():
        return {}
    try:
        data = json.loads(p.read_text("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordError(f"{p}: unreadable summary.json ({e}); delete it to use the ticks alone") from None
    return data if isinstance(data, dict) else {}


def _first_words(text: str, limit: int = 160) -> str:
    """The first line of `text`, cut after a whole sentence or word (never mid-word)."""
    line = text.splitlines()[0]
    if len(line) <= limit:
        return line
    head = line[:limit]
    cut = head.rfind(". ")
    return head[:cut + 1] if cut > 0 else head[:head.rfind(" ")] + " ..."


def _read_columns(path: Path) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except (pa.ArrowException, OSError, ValueError) as e:
        first = _first_words(str(e)) if str(e) else type(e).__name__
        raise RecordError(f"{path} is truncated or not a parquet file ({first}); the run was cut off "
                          "while writing: re-record it") from None
    missing = [c for c in MEASURED if c not in table.column_names]
    if missing:
        raise RecordError(f"{path} has no column(s) {', '.join(missing)}: not an rtctl record "
                          "(rtctl.run.record.COLUMNS); record it with `rtctl run`")
    out = {}
    for name in MEASURED + (RAW_THETA,) + TRUTH + ESTIMATE:
        if name in table.column_names:
            out[name] = np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)
    return out


def _first_bad(x: np.ndarray) -> int:
    return int(np.flatnonzero(~np.isfinite(x))[0])


def load_recording(run_dir: str | Path) -> Recording:
    """A run directory (or its ticks.parquet) → `Recording`; bad input → RecordError."""
    p = Path(run_dir)
    if p.is_file() and p.suffix == ".parquet":
        p = p.parent
    if not p.is_dir():
        raise RecordError(f"run directory {str(p)!r} does not exist; give a directory written by "
                          "`rtctl run` (runs/<stamp>)")
    ticks = p / "ticks.parquet"
    if not ticks.exists():
        raise RecordError(f"{p} has no ticks.parquet: not a finished rtctl run directory "
                          "(record one with `rtctl run --controller excite ...`)")
    cols = _read_columns(ticks)
    summary = _read_summary(p)
    t = cols["t"]
    n = len(t)
    if n < 100:
        raise RecordError(f"{ticks} has only {n} samples; identification needs a record of "
                          "several seconds (e.g. `rtctl run --controller excite --duration 16`)")
    # Which command did the plant apply: motor volts, or torque for an ideal source.
    volts, tau = cols["volts"], cols["tau_applied"]
    fin_v = np.isfinite(volts)
    if fin_v.all():
        command, kind = volts, "volts"
    elif not fin_v.any():
        command, kind = tau, "torque"
    else:
        i = int(np.flatnonzero(~fin_v)[0])
        raise RecordError(f"{ticks}: volts is NaN at sample {i} (t = {t[i]:.4f} s) but not everywhere: "
                          "a NaN sample in the applied command; re-record the run")
    cols["theta"] = _raw_theta(cols, summary, ticks)
    strain = cols["strain_v"]
    fin_s = np.isfinite(strain)
    if not fin_s.any():
        strain = None                              # this rig has no strain gauge
    for name, x in (("t", t), (RAW_THETA if RAW_THETA in cols else "theta", cols["theta"]), (kind if kind == "volts" else "tau_applied", command),
                    ("strain_v", strain)):
        if x is not None and not np.isfinite(x).all():
            i = _first_bad(x)
            raise RecordError(f"{ticks}: {name} has {int((~np.isfinite(x)).sum())} NaN/inf sample(s), the "
                              f"first at sample {i} (t = {t[min(i, n - 1)]:.4f} s): a sensor dropped out; "
                              "re-record the run (or check the wiring)")
    rate = _rate(summary, t, ticks)
    pos = (t - t[0]) * rate
    grid = np.rint(pos).astype(np.int64)
    off = np.abs(pos - grid) > 0.1
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise RecordError(f"{ticks}: sample {i} (t = {t[i]:.6f} s) is off the {rate:g} Hz period grid "
                          f"by {abs(pos[i] - grid[i]):.2f} periods: the device's clock is not the loop's "
                          "(a serial device that resynchronised after a stall?); record at the device's "
                          "own tick rate")
    if np.any(np.diff(grid) <= 0):
        i = int(np.flatnonzero(np.diff(grid) <= 0)[0]) + 1
        raise RecordError(f"{ticks}: time does not advance by a period at sample {i} (t = {t[i]:.6f} s "
                          f"after {t[i - 1]:.6f} s at {rate:g} Hz): repeated or reordered samples; re-record")
    truth = {k: cols[k] for k in TRUTH if k in cols and np.isfinite(cols[k]).all()}
    zt = cols.get("z_tip")
    return Recording(path=p, rate_hz=rate, grid=grid, t=t, theta=cols["theta"], strain=strain,
                     command=command, input_kind=kind, summary=summary, truth=truth,
                     z_tip_estimate=zt if zt is not None and np.isfinite(zt).all() else None)


def _raw_theta(cols: dict, summary: dict, ticks: Path) -> np.ndarray:
    """The hub-angle sensor's own readings.  A record without `theta_meas`
    (written before the loop recorded it) has only the estimate `theta`,
    which is the sensor itself for the filter estimator but not for the
    Kalman filter (its θ is smoothed through the base model: fitting it
    would fit the filter's model back)."""
    if RAW_THETA in cols:
        return cols[RAW_THETA]
    est = ((summary.get("config") or {}).get("estimator") or {}).get("state")
    if est not in (None, "filters"):
        raise RecordError(f"{ticks} has no {RAW_THETA} column and its estimator was {est!r}: its theta is "
                          "the estimate, not the encoder; re-record the run with this rtctl")
    return cols["theta"]


def _rate(summary: dict, t: np.ndarray, where: Path) -> float:
    rate = ((summary.get("config") or {}).get("run") or {}).get("rate_hz")
    if isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0:
        return float(rate)
    dt = np.diff(t)
    dt = dt[dt > 0]
    if not len(dt):
        raise RecordError(f"{where}: time t does not advance; re-record the run")
    return float(1.0 / np.median(dt))
