"""`run(cfg) -> RunResult`: one complete run, used by `rtctl run` and the study.

Three steps: build (`rtctl.run.builder.build`: every block from the `RunConfig`,
the wiring checked once), run (the `ControlLoop`, the record streamed), and
summarise (`_summary`: timing, metrics, safety, the record's state).

Called programmatically (hundreds of lockstep runs for `rtctl compare`) it is
side-effect free when asked: `record_dir=None, telemetry=None` touches no
disk, no network, no signal handlers, no scheduler settings, and keeps every
row in memory (`RunResult.ticks`).  With a record directory the rows stream
to disk while the loop runs (rtctl.run.recorder) and memory stays flat in the
run length; `RunResult.ticks` then reads them back on first use.  Lockstep
runs are deterministic: nothing in the signal path depends on the host clock.

Order: the record directory is created and proven writable before the plant
opens; then the plant, the telemetry, the writer thread, the loop; on every
way out the plant is closed first, then the telemetry (bounded waits; a
second signal cuts them short), then the record is finished.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .builder import PACE_TO_PLANT, StallSpec, build, resolve_pacing  # noqa: F401 - re-exported
from .config import RunConfig
from ..rig import load_rig
from ..loop.control_loop import ControlLoop
from .metrics import metrics_from_ticks, motor_current
from .record import COLUMNS
from .recorder import RecordWriter, prepare_run_dir, read_ticks, versions, write_summary
from ..loop.row_buffer import RowBuffer
from ..loop.rt import GcGuard, RealtimeSetup
from ..safety.supervisor import SignalStop
from ..telemetry import NullTelemetry, open_telemetry
from .timing import timing_stats

_DEFAULT = object()
TELEMETRY_PROFILE_HZ = 30.0


class RunResult:
    """One run: the summary, the tick record (in memory, or read back from
    `run_dir` on first use of `ticks`), the recorded beam profiles."""

    def __init__(self, ticks: np.ndarray | None, summary: dict, profiles: list | None = None,
                 run_dir: Path | None = None, names: tuple[str, ...] = COLUMNS):
        self._ticks = ticks
        self.names = tuple(names)            # the run's record columns (its RowLayout)
        self.summary = summary
        self.profiles = profiles or []       # [(t, y[ny], z[ny]), ...] if asked
        self.run_dir = run_dir

    @property
    def ticks(self) -> np.ndarray:
        """[n, len(names)] float64."""
        if self._ticks is None:
            names = self.names
            if self.run_dir is None:
                self._ticks = np.empty((0, len(names)))
            else:
                cols = read_ticks(self.run_dir)
                self._ticks = np.column_stack([cols[c] for c in names]) if len(cols["t"]) else \
                    np.empty((0, len(names)))
        return self._ticks

    @property
    def columns(self) -> dict:
        """{column name: 1-D view} of the tick record."""
        return {name: self.ticks[:, j] for j, name in enumerate(self.names)}

    def col(self, name: str) -> np.ndarray:
        return self.ticks[:, self.names.index(name)]

    @property
    def stop_reason(self) -> str:
        return self.summary["stop_reason"]

    @property
    def ok(self) -> bool:
        return self.summary["stop_reason"] == "completed"

    def profile_arrays(self):
        """(t[nt], y[ny], Z[nt, ny]) of the recorded beam profiles."""
        if not self.profiles:
            return np.empty(0), np.empty(0), np.empty((0, 0))
        t = np.array([p[0] for p in self.profiles])
        return t, self.profiles[0][1], np.vstack([p[2] for p in self.profiles])


FOOTER_MAX_S = 3600.0   # longer runs: telemetry.rrd without footer (consumer memory flat)


def open_telemetry_for(cfg: RunConfig, run_dir: Path | None, rate_hz: float, mode: str, cancel=None,
                       columns: tuple = COLUMNS):
    if not cfg.telemetry.enabled or run_dir is None:
        return NullTelemetry()
    viewer = None if cfg.telemetry.viewer == "none" else cfg.telemetry.viewer
    # Lockstep has no deadline to keep: push() may wait for the consumer, so the
    # .rrd holds every row and profile. In real time rows are dropped instead.
    return open_telemetry(run_dir, columns, rate_hz, viewer=viewer, bind=cfg.telemetry.bind,
                          lossless=mode == "lockstep", footer=cfg.run.duration_s <= FOOTER_MAX_S,
                          cancel=cancel)


def run(cfg: RunConfig, *, record_dir=_DEFAULT, telemetry=_DEFAULT, status=None,
        install_signals: bool = False, record_profile_hz: float = 0.0,
        realtime_tuning: bool | None = None, plant=None, controller=None, on_start=None,
        stalls: StallSpec | None = None) -> RunResult:
    """Run `cfg` once.

    record_dir: root for runs/<timestamp>/ (default cfg.run.record_dir; None = no files).
    telemetry: a handle, None/False for none, default = from cfg.telemetry (needs a record dir).
    status: callable(row, missed_deadlines_so_far, telemetry) at cfg.run.status_hz, or None.
    install_signals: route SIGINT/SIGTERM(/SIGBREAK) to a safe stop (main thread only).
    record_profile_hz: sample plant.beam_profile() at this rate into RunResult.profiles.
    realtime_tuning: SCHED_FIFO/affinity/mlockall (default: on unless run.pace = lockstep).
    plant / controller: pre-built objects (tests, studies) instead of by name.
    on_start: callable(run_dir, notes, pace) after the plant is open (the CLI prints a
        banner); pace is the one the loop keeps (`auto` resolved).
    stalls: lockstep only — inject seeded host stalls (StallSpec): skipped periods
        with the torque held, as a stalled real-time run sees them.
    """
    rc = cfg.run
    b = build(cfg, plant=plant, controller=controller, stalls=stalls)
    plant, info, mode, pace, ctrl, path, est, safety, pacer, layout, n_ticks, wall_clock = (
        b.plant, b.info, b.mode, b.pace, b.controller, b.path, b.estimator, b.safety, b.pacer, b.layout,
        b.n_ticks, b.wall_clock)

    run_dir = None
    if record_dir is _DEFAULT:
        record_dir = rc.record_dir
    tel = None
    out = None
    notes: list[str] = []
    tuning = wall_clock if realtime_tuning is None else realtime_tuning
    gc_guard = GcGuard(collect=wall_clock)
    started = time.time()
    writer = None
    # Signals are routed to a safe stop from before the plant opens until the
    # record is written: a stop during set-up trips on the first tick.
    with SignalStop(safety, enabled=install_signals) as signals:
        if record_dir is not None:     # before the plant opens: a bad directory costs nothing
            wants_tel = telemetry is not None and telemetry is not False and (
                telemetry is not _DEFAULT or cfg.telemetry.enabled)
            run_dir, disk_note = prepare_run_dir(record_dir, n_ticks=n_ticks, rate_hz=rc.rate_hz,
                                                 telemetry=wants_tel)
            if disk_note:
                notes.append(disk_note)
        buf = RowBuffer.for_run(layout.n, n_ticks, rc.rate_hz, streamed=run_dir is not None)
        if run_dir is not None:
            base = _progress_base(cfg, info, mode, pace, ctrl, started, run_dir)
            writer = RecordWriter(run_dir, buf, layout, progress=lambda: _progress(base, writer),
                                  on_failure=lambda msg: safety.request_stop("record_failed", msg))
            write_summary(run_dir, _progress(base, writer))
        # Telemetry before the plant: its consumer process can take seconds to start on
        # a loaded host, time a device would otherwise spend opened with its clock
        # (and a real rig's state) running before the first tick.
        if telemetry is _DEFAULT:
            tel = open_telemetry_for(cfg, run_dir, rc.rate_hz, mode,
                                     cancel=lambda: safety.estop is not None, columns=layout.signals)
        elif not telemetry:
            tel = NullTelemetry()
        else:
            tel = telemetry
        try:
            plant.open(rc.rate_hz, mode)
        except BaseException:
            if telemetry is _DEFAULT:
                tel.close(give_up=signals.hurry)
            raise
        try:
            live_tel = not isinstance(tel, NullTelemetry)
            loop = ControlLoop(plant=plant, estimator=est, controller=ctrl, path=path, safety=safety,
                               pacer=pacer, telemetry=tel, n_ticks=n_ticks, rate_hz=rc.rate_hz,
                               status=status, status_hz=rc.status_hz,
                               profile_hz=TELEMETRY_PROFILE_HZ if live_tel else 0.0,
                               record_profile_hz=record_profile_hz, buffer=buf, layout=layout,
                               command=b.command, sense=b.sense, tick=b.tick)
            if writer is not None:
                writer.start()
            with RealtimeSetup(rc.rt_priority, rc.cpu, rc.lock_memory, enabled=tuning) as rt:
                notes += list(rt.notes)
                if on_start is not None:
                    on_start(run_dir, notes, pace)
                tel.event(0, 0.0, "info", f"run started: {cfg.controller.name} on {info.name}, "
                                          f"{rc.rate_hz:g} Hz {pace}")
                with gc_guard, _short_switch_interval(writer is not None):
                    out = loop.run()
            if out.stop_reason != "completed":
                last = buf.last()
                t_stop = float(last[layout.index["t"]]) if last is not None else 0.0
                tel.event(max(out.stop_tick, 0), t_stop, "error",
                          f"stopped: {out.stop_reason} {out.stop_detail}".strip())
        finally:
            signals.shutting_down()
            plant.close()        # safe_stop + release, on every path
            tel_stats = {}
            if tel is not None:
                try:
                    tel_stats = tel.close(give_up=signals.hurry)
                except Exception as e:  # telemetry must never cost the record
                    tel_stats = {"error": f"{type(e).__name__}: {e}"}
            if pace in ("realtime", "paced"):
                notes.append(f"spin {rc.spin_us:g} us + learned sleep overshoot "
                             f"{pacer.oversleep_ns / 1000:.0f} us")
            if pace == "paced":
                notes.append(pacer.describe())
            record = {"streamed": writer is not None}
            n_run = out.n if out is not None else 0
            if writer is None:
                cols = {name: buf.rows[:n_run, j] for j, name in enumerate(layout.names)}
            else:
                record.update(_finish_record(writer, n_run))
                cols = _record_columns(run_dir, record, layout.names)
            summary = _summary(cfg, info, mode, pace, path, est, safety, out, cols, notes, gc_guard.runs,
                               tel_stats, started, run_dir, ctrl, _plant_stats(plant), record,
                               b.tick.describe() if b.tick is not None else b.command_chain)
            if run_dir is not None:
                try:
                    write_summary(run_dir, summary)
                    record["summary_written"] = True
                except OSError as e:
                    record["summary_written"] = False
                    record["summary_error"] = f"writing summary.json: {e.strerror or e}"
    result = RunResult(ticks=None if writer is not None else buf.rows[:n_run], summary=summary,
                       profiles=out.profiles if out else [], run_dir=run_dir, names=layout.names)
    if out is not None and out.exception is not None:
        e = out.exception
        if run_dir is not None:
            e.add_note(record_sentence(summary))
        raise e
    return result


# The summary's columns: what metrics and timing read (the rest stays on disk).
_SUMMARY_COLUMNS = ["tick", "t", "theta", "theta_d", "true_theta", "z_tip", "true_z_tip", "tau_cmd",
                    "missed", "wake_latency_us", "compute_us", "volts", "theta_dot", "current_a"]


def _finish_record(writer: RecordWriter, n_run: int) -> dict:
    stopped = writer.stop()
    ok, where = writer.finish() if stopped else (False, str(writer.parts_dir))
    d = {"complete": ok, "ticks_path": where, "ticks_on_disk": writer.buf.flushed, "ticks_run": n_run,
         "error": writer.error if stopped else "the record writer did not finish within 30 s (disk stuck)"}
    return d


def _record_columns(run_dir: Path, record: dict, names) -> dict:
    """The summary's columns of the run's record on disk (those its layout `names` has)."""
    wanted = [c for c in _SUMMARY_COLUMNS if c in names]
    try:
        return read_ticks(record["ticks_path"] if not record["complete"] else run_dir, columns=wanted)
    except Exception:   # noqa: BLE001 - nothing readable on disk: an empty summary, said so
        return {c: np.empty(0) for c in wanted}


def record_sentence(summary: dict) -> str:
    """One truthful sentence about what the record holds (for the console)."""
    rec = summary.get("record") or {}
    if not summary.get("run_dir"):
        return "no record was asked for"
    if not rec.get("streamed"):
        return f"the record is in {summary['run_dir']}"
    n = rec.get("ticks_on_disk", 0)
    tail = "" if rec.get("summary_written", True) else \
        f"; summary.json NOT updated ({rec.get('summary_error')}): it still says the run did not finish"
    if rec.get("complete"):
        return f"the record was written: {rec['ticks_path']} ({n} ticks){tail}"
    why = rec.get("error") or "unknown"
    why = "" if why == summary.get("stop_detail") else f" ({why})"       # said once is enough
    return (f"the record is INCOMPLETE{why}: {n} of {rec.get('ticks_run', n)} ticks are readable "
            f"in {rec.get('ticks_path')}{tail}")


class _short_switch_interval:
    """While the record writer thread runs beside the loop, let the interpreter
    hand the GIL back to the control thread within 0.2 ms (default 5 ms)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.old = None

    def __enter__(self):
        import sys
        if self.enabled:
            self.old = sys.getswitchinterval()
            sys.setswitchinterval(0.0002)
        return self

    def __exit__(self, *exc):
        import sys
        if self.old is not None:
            sys.setswitchinterval(self.old)


def _progress_base(cfg, info, mode, pace, ctrl, started, run_dir) -> dict:
    return {
        "stop_reason": "unfinished",
        "stop_detail": "the run has not finished: it is still running, or the process was killed "
                       "or crashed before it could write its final summary; the ticks so far are in "
                       "ticks.parts/",
        "stop_tick": -1,
        "finished": False,
        "ticks": 0,
        "duration_s": 0.0,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
        "controller": ctrl.name,
        "plant": {"name": info.name, "kind": info.kind, "pacing": mode},
        "pace": pace,
        "config": cfg.to_dict(),
        "config_source": cfg.source,
        "versions": versions(),
        "run_dir": str(run_dir),
    }


def _progress(base: dict, writer: RecordWriter | None) -> dict:
    d = dict(base)
    if writer is not None:
        d["ticks"] = writer.buf.flushed
        d["duration_s"] = writer.last_t
        d["updated_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return d


def _plant_stats(plant) -> dict:
    """The plant's own counters for the summary; a failing stats() must not lose the record."""
    try:
        return dict(plant.stats())
    except Exception as e:  # noqa: BLE001 - the record matters more than the counters
        return {"error": f"stats() failed: {e}"}


def _summary(cfg, info, mode, pace, path, est, safety, out, cols, notes, gc_runs, tel_stats, started,
             run_dir, ctrl, plant_stats=None, record=None, chain: str = "") -> dict:
    n = len(cols["t"])
    timing = timing_stats(rate_hz=cfg.run.rate_hz, pace=pace, grid_index=cols["tick"],
                          missed=cols["missed"], wake_latency_us=cols["wake_latency_us"],
                          compute_us=cols["compute_us"], gc_runs=gc_runs, notes=notes)
    metrics = metrics_from_ticks(cols) if n >= 2 else {}
    motor = motor_current(cols, load_rig(cfg.rig).drive) if n else {}
    if out is None:
        stop = {"stop_reason": "error: not started", "stop_detail": "", "stop_tick": -1}
    else:
        stop = {"stop_reason": out.stop_reason, "stop_detail": out.stop_detail, "stop_tick": out.stop_tick}
    return {
        **stop,
        "finished": True,
        "ticks": int(n),
        # what the device was left at: NaN (null) when neither the last write nor the driver can say
        "final_command_nm": 0.0 if out is None else float(out.final_command_nm),
        "duration_s": float(cols["t"][-1]) if n else 0.0,
        "wall_s": 0.0 if out is None else out.wall_s,
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
        "timing": timing,
        "metrics": metrics,
        "safety": safety.summary(),
        "motor": motor,
        "telemetry": tel_stats,
        "plant": {"name": info.name, "kind": info.kind, "pacing": mode, "sensors": list(info.sensors),
                  "torque_limit_nm": info.torque_limit_nm, "volt_limit_v": info.volt_limit_v, "notes": info.notes,
                  "stats": plant_stats or {}},
        "controller": ctrl.name,
        "actuator_path": path.describe(),
        "command_chain": chain,
        "estimator": est.sources,
        "config": cfg.to_dict(),
        "config_source": cfg.source,
        "versions": versions(),
        "run_dir": str(run_dir) if run_dir else None,
        "record": record or {},
    }
