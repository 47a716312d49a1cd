"""The telemetry consumer: a separate process that drains the shared rings and
logs batches to Rerun.

Started by `rtctl.telemetry.handle` as `python -m rtctl.telemetry.consumer
CFG_JSON` (a fresh interpreter, like multiprocessing's spawn method, on
Linux and Windows alike); its stdin is held open by the owner, EOF = owner
gone. Every `period_s` (50 ms) it copies the new rows, events and beam
profiles out of shared memory, turns them into Rerun chunks once per batch
(`Chunk.from_columns`: the `send_columns` data model, one chunk per entity,
on the `t` duration timeline in integer ns and the `tick` sequence
timeline), and sends those chunks to

* the file stream (`FileSink` → `telemetry.rrd`), on this process's main
  thread: it always gets everything that was not overwritten in the ring;
* the live stream (gRPC server, gRPC client or a spawned viewer), a second
  `RecordingStream` with the same recording id, fed by `LiveSink`, a thread
  with a bounded queue. A Rerun log call to an unreachable viewer blocks once
  its internal buffer is full (measured: after ~36 000 messages of 40 rows,
  ~350 MB, then forever); it blocks with the GIL released, so the file
  stream keeps going, and batches the live thread cannot take are counted
  in `live_dropped_rows` instead.
"""

from __future__ import annotations

import collections
import os
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from . import layout
from .events import EventDeriver
from .ring import (H_BATCHES, H_DROPPED, H_EV_DROPPED, H_EV_RSEQ, H_EV_WSEQ, H_LIVE, H_LIVE_DROPPED,
                   H_BEAT, H_PR_DROPPED, H_PR_RSEQ, H_PR_WSEQ, H_RRD_BYTES, H_RSEQ, H_STATE, H_STOP, H_WSEQ,
                   LEVELS, LIVE_CONNECTING, LIVE_FAILED, LIVE_OK, LIVE_STALLED, LIVE_UNDELIVERED, STATE_FAILED,
                   STATE_FINISHED, STATE_RUNNING, RingSpec, SharedBlock, read_ring)

APPLICATION_ID = "rtctl"
LIVE_QUEUE_BATCHES = 50      # ~2 s of batches held for a slow viewer, then dropped
STALL_S = 1.0                # a live send taking longer than this = viewer stalled
# Rows reach telemetry.rrd in chunks of FILE_CHUNK_S (wall time, or that much
# plant time in a lockstep run): the .rrd footer keeps ~0.7 kB of manifest per
# chunk in this process until the end (measured), so 13 chunks per 5 s grow
# it by ~3 MiB per 20 minutes, where 50 ms chunks grew it by 28 MiB/min.
FILE_CHUNK_S = 5.0
TRIM_EVERY_S = 30.0          # give freed heap pages back to the OS this often (trim_heap)


@dataclass
class Batch:
    rows: np.ndarray          # (n, n_columns) float64
    ev_tick: np.ndarray
    ev_t: np.ndarray
    ev_level: list
    ev_text: list
    pr_t: np.ndarray
    pr_tick: np.ndarray | None
    strips: list              # one (n_points, 2) array per profile

    @property
    def empty(self) -> bool:
        return not (len(self.rows) or len(self.ev_t) or len(self.pr_t))


class Sender:
    """Turns a batch into Rerun chunks once (`Chunk.from_columns`, the same
    model as `send_columns`), so the file and the live stream share them.
    One chunk per entity: a Scalars column of k components per row (the
    entity's series, layout.series_for) on both timelines."""

    def __init__(self, columns: tuple[str, ...], declared: dict | None = None):
        import rerun as rr

        self.groups = [(path, np.array([j for j, _s in members], dtype=np.intp), [s for _j, s in members])
                       for path, members in layout.series_for(columns, declared)]
        self.jt = columns.index(layout.TIME_COLUMN)
        self.jk = columns.index(layout.TICK_COLUMN) if layout.TICK_COLUMN in columns else None
        # Scalars columns built directly (descriptor + offsets): the archetype
        # helper costs twice as much.
        self.scalar_desc = list(rr.Scalars.columns(scalars=[0.0]))[0].component_descriptor()

    def send_static(self, rec, bp) -> None:
        import rerun as rr

        for path, _cols, series in self.groups:
            rec.log(path, rr.SeriesLines(names=[s.name for s in series], colors=[s.color for s in series],
                                         widths=[1.5] * len(series)), static=True)
            # which record column each component is: a run's layout holds only the
            # columns its blocks declare, so an entity's components vary by run
            rec.log(path, rr.AnyValues(**{layout.COLUMNS_KEY: [s.column for s in series]}), static=True)
        rec.log(layout.PROFILE_PATH, rr.LineStrips2D.from_fields(colors=[layout.GREEN], radii=0.002),
                static=True)
        rec.send_blueprint(bp, make_active=True, make_default=True)

    @staticmethod
    def _indexes(t: np.ndarray, tick: np.ndarray | None):
        import rerun as rr

        idx = [rr.TimeColumn(layout.TIME_COLUMN,
                             duration=layout.seconds_to_ns(t).astype("timedelta64[ns]"))]
        if tick is not None:
            idx.append(rr.TimeColumn(layout.TICK_COLUMN, sequence=tick.astype(np.int64)))
        return idx

    def chunks(self, b: Batch) -> list:
        import rerun as rr
        from rerun._baseclasses import ComponentColumn
        from rerun.chunk import Chunk

        out = []
        n = len(b.rows)
        if n:
            idx = self._indexes(b.rows[:, self.jt], None if self.jk is None else b.rows[:, self.jk])
            for path, cols, _series in self.groups:
                v = b.rows[:, cols]                 # (n, k) copy, row-major: row i = tick i's k scalars
                if np.isnan(v).all():               # an entity absent in this batch (documented)
                    continue
                k = len(cols)
                col = ComponentColumn(self.scalar_desc, rr.components.ScalarBatch(v.reshape(-1)),
                                      offsets=np.arange(0, (n + 1) * k, k, dtype=np.int32))
                out.append(Chunk.from_columns(path, idx, [col]))
        if len(b.ev_t):
            out.append(Chunk.from_columns(layout.EVENTS_PATH, self._indexes(b.ev_t, b.ev_tick),
                                          rr.TextLog.columns(text=b.ev_text, level=b.ev_level)))
        if len(b.pr_t):
            out.append(Chunk.from_columns(layout.PROFILE_PATH, self._indexes(b.pr_t, b.pr_tick),
                                          rr.LineStrips2D.columns(strips=b.strips)))
        return out


def merge_batches(batches: list[Batch]) -> Batch:
    """One batch holding several drains in order (the file gets ~1 s chunks:
    fewer, larger chunks store each timeline once per second, not 20 times)."""
    if len(batches) == 1:
        return batches[0]
    rows = np.concatenate([b.rows for b in batches])
    cat = lambda name: np.concatenate([getattr(b, name) for b in batches])   # noqa: E731
    pr_tick = None if batches[0].pr_tick is None else cat("pr_tick")
    return Batch(rows, cat("ev_tick"), cat("ev_t"), [x for b in batches for x in b.ev_level],
                 [x for b in batches for x in b.ev_text], cat("pr_t"), pr_tick,
                 [x for b in batches for x in b.strips])


class LiveSink(threading.Thread):
    """The live viewer stream, isolated from the file by a bounded queue."""

    def __init__(self, block: SharedBlock, mode: str, target: str, bind: str, recording_id: str,
                 columns: tuple[str, ...], declared: dict | None = None):
        super().__init__(name="rtctl-telemetry-live", daemon=True)
        self.block, self.mode, self.target, self.bind = block, mode, target, bind
        self.recording_id, self.columns, self.declared = recording_id, columns, declared
        self.queue: collections.deque = collections.deque()
        self.wake = threading.Event()
        self.busy_since: float | None = None
        self.failed = False
        self.undelivered = False
        self.started_ok = False
        self.finishing = False
        self.done = threading.Event()
        self.dropped_rows = 0

    def submit(self, n_rows: int, chunks: list) -> None:
        if self.failed or len(self.queue) >= LIVE_QUEUE_BATCHES:
            self.dropped_rows += n_rows
        else:
            self.queue.append((n_rows, chunks))
            self.wake.set()

    def accepting(self) -> bool:
        return not self.failed and len(self.queue) < LIVE_QUEUE_BATCHES

    def unsent_rows(self) -> int:
        return self.dropped_rows + sum(n for n, _c in list(self.queue))

    def state(self) -> int:
        if self.undelivered:
            return LIVE_UNDELIVERED
        if self.failed:
            return LIVE_FAILED
        busy = self.busy_since
        if busy is not None and time.monotonic() - busy > STALL_S:
            return LIVE_STALLED
        return LIVE_OK if self.started_ok else LIVE_CONNECTING

    def final_state(self) -> int:
        """The state at the end: a viewer that missed rows did not keep up,
        whatever the last send did."""
        st = self.state()
        return LIVE_STALLED if st in (LIVE_OK, LIVE_CONNECTING) and self.unsent_rows() else st

    def _open(self):
        import rerun as rr

        rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        bp = layout.blueprint()
        if self.mode == "serve":
            rec.set_sinks(rr.GrpcServerSink(bind_ip=self.bind, port=int(self.target),
                                            server_memory_limit="512MiB"), default_blueprint=bp)
        elif self.mode == "connect":
            rec.set_sinks(rr.GrpcSink(self.target), default_blueprint=bp)
        elif self.mode == "spawn":   # reuses a viewer already listening on that port
            from .viewer import rerun_executable
            rr.spawn(port=int(self.target), connect=True, memory_limit="25%", default_blueprint=bp,
                     recording=rec, executable_path=rerun_executable())
        else:
            raise ValueError(f"unknown live mode {self.mode!r}")
        Sender(self.columns, self.declared).send_static(rec, bp)
        return rec

    def run(self) -> None:
        try:
            self.busy_since = time.monotonic()
            rec = self._open()
            self.busy_since = None
            self.started_ok = True
            while True:
                self.wake.wait(0.2)
                self.wake.clear()
                while self.queue:
                    _n, chunks = self.queue.popleft()
                    self.busy_since = time.monotonic()
                    rec.send_chunks(chunks)
                    self.busy_since = None
                if self.finishing and not self.queue:
                    break
            self.busy_since = time.monotonic()
            try:
                rec.flush(timeout_sec=2.0)
            except Exception:   # nobody took the data (e.g. no viewer on the URL)
                self.undelivered = True
                self.block.set_message(f"live viewer ({self.mode} {self.target}) did not take the data "
                                       "before the end of the run (the file has everything)")
            self.busy_since = None
        except Exception as e:  # the live viewer is best effort; the file has everything
            self.failed = True
            self.block.set_message(f"live viewer ({self.mode} {self.target}): {e}".splitlines()[0])
        finally:
            self.done.set()

    def finish(self, timeout_s: float) -> None:
        self.finishing = True
        self.wake.set()
        self.done.wait(timeout_s)


class Drainer:
    """Copies new entries out of the three rings (reader side)."""

    def __init__(self, block: SharedBlock, columns: tuple[str, ...]):
        self.b = block
        s: RingSpec = block.spec
        self.spec = s
        self.r = self.ev_r = self.pr_r = 0
        self.dropped = self.ev_dropped = self.pr_dropped = 0
        self.jt = columns.index(layout.TIME_COLUMN)
        self.jk = columns.index(layout.TICK_COLUMN) if layout.TICK_COLUMN in columns else None
        self.last_t, self.last_tick = 0.0, 0
        self.deriver = EventDeriver(columns)

    def drain(self, no_tearing: bool = False) -> Batch:
        b, s, h, done = self.b, self.spec, self.b.header, no_tearing
        self.r, lost, (rows,) = read_ring(h, H_WSEQ, self.r, s.capacity, (b.rows,), done)
        self.ev_r, ev_lost, (ev_tick, ev_t, ev_level, ev_len, ev_text) = read_ring(
            h, H_EV_WSEQ, self.ev_r, s.event_capacity,
            (b.ev_tick, b.ev_t, b.ev_level, b.ev_len, b.ev_text), done)
        self.pr_r, pr_lost, (pr_t, pr_n, pr_y, pr_z, pr_seq) = read_ring(
            h, H_PR_WSEQ, self.pr_r, s.profile_capacity, (b.pr_t, b.pr_n, b.pr_y, b.pr_z, b.pr_seq), done)
        bad_t = 0
        if len(rows) and not np.isfinite(rows[:, self.jt]).all():   # no place on the timeline
            keep = np.isfinite(rows[:, self.jt])
            bad_t = int((~keep).sum())
            rows = rows[keep]
        levels = [LEVELS[int(c)] if 0 <= int(c) < len(LEVELS) else "INFO" for c in ev_level]
        texts = [bytes(ev_text[i, :int(ev_len[i])]).decode("utf-8", "replace") for i in range(len(ev_t))]
        if len(rows):
            t_next, tick_next = float(rows[0, self.jt]), int(rows[0, self.jk]) if self.jk is not None else -1
        else:
            t_next, tick_next = self.last_t, self.last_tick
        notes = []
        if lost:
            notes.append(f"telemetry: {lost} tick rows overwritten before the consumer read them "
                         f"(lost before tick {tick_next})")
        if bad_t:
            notes.append(f"telemetry: {bad_t} tick rows with a non-finite t not logged")
        if ev_lost:
            notes.append(f"telemetry: {ev_lost} events overwritten before they were read")
        extra = [(tick_next, t_next, "WARN", n) for n in notes]   # drops are events too: never silent
        extra += self.deriver.derive(rows)                           # fault windows, saturation, overruns
        if extra:
            ev_tick = np.concatenate([ev_tick, np.array([e[0] for e in extra], np.int64)])
            ev_t = np.concatenate([ev_t, np.array([e[1] for e in extra], np.float64)])
            levels += [e[2] for e in extra]
            texts += [e[3] for e in extra]
        self.dropped += lost + bad_t
        self.ev_dropped += ev_lost
        self.pr_dropped += pr_lost
        if len(rows):
            self.last_t = float(rows[-1, self.jt])
            self.last_tick = int(rows[-1, self.jk]) if self.jk is not None else -1
        strips = [np.column_stack((pr_y[i, :int(pr_n[i])], pr_z[i, :int(pr_n[i])])) for i in range(len(pr_t))]
        pr_tick = None if self.jk is None else self._ticks_for(pr_seq)
        h[H_RSEQ], h[H_DROPPED] = self.r, self.dropped
        h[H_EV_RSEQ], h[H_EV_DROPPED] = self.ev_r, self.ev_dropped
        h[H_PR_RSEQ], h[H_PR_DROPPED] = self.pr_r, self.pr_dropped
        return Batch(rows, ev_tick, ev_t, levels, texts, pr_t, pr_tick, strips)

    def _ticks_for(self, pr_seq: np.ndarray) -> np.ndarray:
        """Tick of each profile = tick of the row pushed just before it, read
        from the row ring (published before the profile, so intact unless
        the ring lapped it since: then -1)."""
        b, cap = self.b, self.spec.capacity
        ticks = b.rows[pr_seq % cap, self.jk].astype(np.int64)
        w = int(b.header[H_WSEQ])        # after the copy: a lapped slot shows here
        ok = (pr_seq >= 0) & (pr_seq > w - cap + 1)
        return np.where(ok, ticks, -1)


def _lower_priority() -> None:
    """The consumer must never compete with the control loop for a core."""
    try:
        if hasattr(os, "sched_setscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass
    try:
        if hasattr(os, "nice"):
            os.nice(10)
        else:  # Windows
            import ctypes
            BELOW_NORMAL = 0x4000
            ctypes.windll.kernel32.SetPriorityClass(ctypes.windll.kernel32.GetCurrentProcess(), BELOW_NORMAL)
    except Exception:
        pass


def _with_heartbeat(h, fn) -> None:
    """fn() on a helper thread while this one keeps beating; its exception re-raised."""
    err: list[BaseException] = []

    def call():
        try:
            fn()
        except BaseException as e:  # noqa: BLE001 - re-raised below
            err.append(e)

    t = threading.Thread(target=call, name="rtctl-telemetry-finish", daemon=True)
    t.start()
    while t.is_alive():
        h[H_BEAT] += 1
        t.join(0.1)
    if err:
        raise err[0]


def _malloc_trim():
    """glibc's malloc_trim, or None elsewhere (musl, macOS, Windows)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


_TRIM = _malloc_trim()


def trim_heap() -> None:
    """Give freed heap pages back to the OS (every TRIM_EVERY_S): the chunks'
    arrays come and go in several threads' malloc arenas, and without this
    the resident size creeps up (measured: +5.1 MiB over a simulated 20-minute
    run, +3.3 MiB trimming after every file chunk, most of it in the first
    minutes)."""
    if _TRIM is not None:
        _TRIM(0)


def _ignore_stop_signals() -> None:
    """Ctrl-C, a closed terminal or a service stop reach the whole process
    group; the owner decides when this process stops (H_STOP, or its death
    seen on the lifeline) so the .rrd gets the rows up to the safe stop.
    The owner kills it (SIGKILL) if it hangs."""
    import signal

    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGBREAK"):
        s = getattr(signal, name, None)
        if s is not None:
            try:
                signal.signal(s, signal.SIG_IGN)
            except (OSError, ValueError):
                pass


def _watch_lifeline() -> threading.Event:
    """Set when stdin reaches EOF: the owning process has exited (or crashed)."""
    gone = threading.Event()

    def watch():
        try:
            while sys.stdin.buffer.read(1):
                pass
        except Exception:
            pass
        gone.set()

    if sys.stdin is not None:
        threading.Thread(target=watch, name="rtctl-telemetry-lifeline", daemon=True).start()
    return gone


def main(cfg: dict) -> None:
    """Process entry point. `cfg` is plain data (see handle.TelemetryHandle)."""
    if "RTCTL_TELEMETRY_RUST_LOG" in os.environ:
        os.environ["RUST_LOG"] = os.environ["RTCTL_TELEMETRY_RUST_LOG"]
    else:  # rerun's own warnings (viewer unreachable...) are reported via status instead
        os.environ["RUST_LOG"] = "off"
    _lower_priority()
    _ignore_stop_signals()
    block = SharedBlock(RingSpec(**cfg["spec"]), name=cfg["block"])
    h = block.header
    code = 0
    rec = None
    try:
        import rerun as rr

        columns = tuple(cfg["columns"])
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=cfg["recording_id"])
        # No footer (a manifest of every chunk, held in memory to the end) for
        # long runs: memory stays flat; `rerun rrd optimize` can add it later.
        rec.set_sinks(rr.FileSink(cfg["rrd"], write_footer=bool(cfg.get("footer", True))))
        bp = layout.blueprint()
        declared = cfg.get("declared") or {}
        sender = Sender(columns, declared)
        sender.send_static(rec, bp)
        live = None
        if cfg.get("live_mode"):
            live = LiveSink(block, cfg["live_mode"], cfg["live_target"], cfg["bind"],
                            cfg["recording_id"], columns, declared)
            h[H_LIVE] = LIVE_CONNECTING
            live.start()
        drainer = Drainer(block, columns)
        parent_gone = _watch_lifeline()
        period = float(cfg["period_s"])
        lossless = bool(cfg.get("lossless"))
        h[H_STATE] = STATE_RUNNING
        batches = 0
        pending: list[Batch] = []          # drained, not yet in the file
        pending_rows = 0
        next_trim = time.monotonic() + TRIM_EVERY_S
        file_rows = max(1, int(FILE_CHUNK_S * float(cfg.get("rate_hz", 1000.0))))
        next_drain = time.monotonic() + period
        next_file = time.monotonic() + FILE_CHUNK_S
        beat = 0
        while True:
            # Wait one period (or until told to stop), then drain. H_STOP is
            # set only after the owner's last push, and read before draining,
            # so the final drain sees every row with no slot being written.
            while not (h[H_STOP] or parent_gone.is_set()) and time.monotonic() < next_drain:
                time.sleep(min(0.01, period))
            next_drain = max(next_drain + period, time.monotonic())
            beat += 1
            h[H_BEAT] = beat                 # the owner's proof that this process is not stuck
            stop = bool(h[H_STOP])
            b = drainer.drain(no_tearing=stop or lossless)
            stop = stop or parent_gone.is_set()
            if not b.empty:
                pending.append(b)
                if live is not None:         # the viewer gets every drain (50 ms), the file 5 s chunks
                    if live.accepting():
                        live.submit(len(b.rows), sender.chunks(b))
                    else:                    # stalled or failed: do not build what would be dropped
                        live.dropped_rows += len(b.rows)
            pending_rows += len(b.rows)
            if pending and (stop or time.monotonic() >= next_file or pending_rows >= file_rows):
                rec.send_chunks(sender.chunks(merge_batches(pending)))
                if time.monotonic() >= next_trim:    # (malloc_trim walks the heap: tens of ms)
                    trim_heap()
                    next_trim = time.monotonic() + TRIM_EVERY_S
                pending, pending_rows = [], 0
                next_file = time.monotonic() + FILE_CHUNK_S
                batches += 1
                h[H_BATCHES] = batches
            if live is not None:
                h[H_LIVE], h[H_LIVE_DROPPED] = live.state(), live.dropped_rows
            if stop:
                break
        # Finishing may take seconds on a slow disk: keep the heartbeat going
        # meanwhile (the owner kills a consumer whose heartbeat stops).
        _with_heartbeat(h, rec.flush)
        _with_heartbeat(h, rec.disconnect)   # writes the footer: the .rrd is complete now
        rec = None
        h[H_RRD_BYTES] = os.path.getsize(cfg["rrd"])
        if live is not None:
            live.finish(timeout_s=float(cfg.get("live_close_s", 3.0)))
            h[H_LIVE], h[H_LIVE_DROPPED] = live.final_state(), live.unsent_rows()
        h[H_STATE] = STATE_FINISHED
    except BaseException as e:  # report, keep what the file has, exit
        block.set_message(f"telemetry consumer failed: {type(e).__name__}: {e}".splitlines()[0])
        h[H_STATE] = STATE_FAILED
        code = 1
        if rec is not None:
            try:
                rec.flush(timeout_sec=5.0)
                rec.disconnect()
            except Exception:
                pass
    sys.stdout.flush()
    sys.stderr.flush()
    # A live gRPC stream stuck on an unreachable viewer would hang interpreter
    # shutdown; the file is already finished, so leave without waiting for it.
    os._exit(code)



if __name__ == "__main__":
    import json

    main(json.loads(sys.argv[1]))
