"""The control thread's side of telemetry: `open_telemetry` and the handle.

Every hot-path method (`push`, `event`, `profile`) writes into preallocated
shared memory and publishes a counter; none takes a lock, waits, calls rerun
or allocates arrays. The consumer process (`rtctl.telemetry.consumer`) does
everything else.
"""

from __future__ import annotations

import atexit
import ipaddress
import json
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError, RtctlError
from . import layout
from .viewer import has_display, rerun_command_line
from .ring import (H_BATCHES, H_DROPPED, H_EV_DROPPED, H_EV_RSEQ, H_EV_WSEQ, H_LIVE, H_LIVE_DROPPED,
                   H_BEAT, H_PR_DROPPED, H_PR_RSEQ, H_PR_WSEQ, H_RRD_BYTES, H_RSEQ, H_STATE, H_STOP, LEVEL_CODE,
                   LIVE_CONNECTING,
                   LIVE_NAMES, STATE_FAILED, STATE_FINISHED, STATE_RUNNING, STATE_STARTING,
                   TEXT_MAX, SharedBlock, ring_spec)

RRD_NAME = "telemetry.rrd"
DEFAULT_PORT = 9876
DRAIN_PERIOD_S = 0.05          # consumer drains every 50 ms (brief: 20–50 ms)
START_TIMEOUT_S = 60.0         # spawn + `import rerun` on a loaded 2-core VM
CLOSE_TIMEOUT_S = 60.0         # finishing the .rrd, at most, while the consumer shows progress
STUCK_S = 5.0                  # no heartbeat for this long: the consumer is stuck (SIGSTOP, hung I/O)
LOSSLESS_WAIT_S = 3.0          # lockstep/paced: wait this long for ring room, then go lossy
DEFAULT_PROFILE_POINTS = 128   # profile_points=0: room for this many; longer profiles are thinned
URL_SCHEMES = ("rerun+http://", "rerun+https://", "rerun://")


def parse_viewer(viewer: str | None) -> tuple[str | None, str]:
    """`viewer` → (live mode, target): None | "serve[:PORT]" | "spawn[:PORT]" | URL."""
    if viewer is None or viewer in ("", "none", "off"):
        return None, ""
    v = str(viewer).strip()
    for mode in ("serve", "spawn"):
        if v == mode or v.startswith(mode + ":"):
            port = v[len(mode) + 1:] or str(DEFAULT_PORT)
            if not port.isdigit() or not 0 < int(port) < 65536:
                raise ConfigError(f"telemetry viewer {v!r}: port must be 1..65535, e.g. {mode}:{DEFAULT_PORT}")
            return mode, port
    if v.startswith(URL_SCHEMES) and "://" in v and len(v.split("://", 1)[1]) > 0:
        return "connect", v
    raise ConfigError(f"telemetry viewer {v!r} is not understood; use 'serve', 'spawn' or a viewer URL "
                      f"like rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy (or leave it unset for file only)")


def attach_command(bind: str, port: str) -> str:
    """The command that attaches a viewer: on another machine (a wildcard bind) its
    `rerun`; on this one this venv's rerun by its full path (no activated venv needed)."""
    host = bind
    if bind in ("0.0.0.0", "::"):
        return f"rerun rerun+http://<this-host-address>:{port}/proxy"
    if ":" in bind:
        host = f"[{bind}]"
    return rerun_command_line(f"rerun+http://{host}:{port}/proxy")


def _check_port_free(bind: str, port: int, mode: str) -> None:
    """Fail before the run, in one line, if the viewer port is taken (the
    gRPC server would otherwise fail later, in the background)."""
    import socket

    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((bind, port))
        except OSError as e:
            raise ConfigError(f"telemetry viewer port {port} on {bind} is not available ({e.strerror}); "
                              f"another viewer or server may be using it: use --viewer {mode}:PORT "
                              "with a free port") from None


def viewer_unreachable(url: str, timeout_s: float = 1.0) -> str:
    """"" if something accepts TCP connections at the viewer URL's host:port,
    else why not (the run still goes on: the file gets everything)."""
    import socket
    from urllib.parse import urlsplit

    try:
        u = urlsplit(url.split("+", 1)[1] if url.startswith("rerun+") else url.replace("rerun://", "http://", 1))
        host, port = u.hostname or "127.0.0.1", u.port or DEFAULT_PORT
    except ValueError as e:
        return str(e)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return ""
    except OSError as e:
        return e.strerror or str(e) or type(e).__name__


class NullTelemetry:
    """Telemetry switched off: the same methods, doing nothing."""

    dropped = 0
    wants_profiles = False

    def push(self, row: np.ndarray) -> None:
        pass

    def event(self, tick: int, t: float, level: str, text: str) -> None:
        pass

    def profile_due(self, t: float) -> bool:
        return False

    def profile(self, t: float, y: np.ndarray, z: np.ndarray) -> None:
        pass

    def status(self) -> str:
        return "tel off"

    def close(self, give_up=None) -> dict:
        return {"enabled": False}


class TelemetryHandle:
    """Owner of the shared block and the consumer process (see module doc)."""

    wants_profiles = True

    def __init__(self, run_dir: Path, columns: tuple[str, ...], rate_hz: float,
                 viewer: str | None = None, bind: str = "127.0.0.1", profile_points: int = 0,
                 lossless: bool = False, footer: bool = True, cancel=None):
        # columns: names, or the run's declared Signals (their plot / label reach the viewer)
        declared = {c.name: [c.plot, c.label] for c in columns if not isinstance(c, str) and c.plot}
        columns = tuple(c if isinstance(c, str) else c.name for c in columns)
        if layout.TIME_COLUMN not in columns:
            raise ConfigError(f"telemetry needs a {layout.TIME_COLUMN!r} column in the record")
        if not (rate_hz > 0 and np.isfinite(rate_hz)):
            raise ConfigError(f"telemetry rate_hz = {rate_hz!r} must be a positive number")
        try:
            ipaddress.ip_address(bind)
        except ValueError:
            raise ConfigError(f"telemetry bind address {bind!r} is not an IP address; "
                              "use 127.0.0.1 (this machine only) or 0.0.0.0 (all interfaces)") from None
        self.mode, self.target = parse_viewer(viewer)
        self.note = ""
        if self.mode == "spawn" and not has_display():
            self.note = ("no display ($DISPLAY/$WAYLAND_DISPLAY unset): not spawning a viewer, "
                         "recording to file only; use --viewer serve and attach from another machine")
            self.mode, self.target = None, ""
        if self.mode == "serve":   # (spawn reuses a viewer already on its port)
            _check_port_free(bind, int(self.target), self.mode)
        self.unreachable = ""
        if self.mode == "connect":
            self.unreachable = viewer_unreachable(self.target)
        self.viewer, self.bind, self.columns = viewer, bind, columns
        run_dir = Path(run_dir)
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"cannot create run directory {run_dir}: {e.strerror}") from None
        self.rrd_path = run_dir / RRD_NAME
        self._closed = False
        self._stats: dict | None = None
        self._t_next_profile = -np.inf
        self._profile_dt = 1.0 / layout.PROFILE_HZ

        if profile_points < 0:
            raise ConfigError(f"telemetry profile_points = {profile_points} must be >= 0")
        spec = ring_spec(len(columns), rate_hz, profile_points or DEFAULT_PROFILE_POINTS)
        self._block = b = SharedBlock(spec)
        self._spec = spec
        self._hdr = b.header
        self._mask = spec.capacity - 1
        self._ncol = spec.n_columns
        # Flat float64 / int64 memoryviews of the row ring and header: a slice
        # assignment from the caller's row is a plain memcpy through the buffer
        # protocol, ~40 % cheaper per tick than np.copyto in a paced loop.
        rows_off = b.offsets["rows"]
        self._rows_mv = b.shm.buf[rows_off:rows_off + spec.capacity * spec.n_columns * 8].cast("d")
        self._hdr_mv = b.shm.buf[b.offsets["header"]:b.offsets["header"] + 8 * 16].cast("q")
        self._wseq = 0
        self._ev_mask, self._ev_wseq = spec.event_capacity - 1, 0
        self._pr_mask, self._pr_wseq = spec.profile_capacity - 1, 0
        self._ev_text_off = b.offsets["ev_text"]
        self._buf = b.shm.buf
        self.lossless = bool(lossless)
        self.went_lossy_at = -1          # row at which a stalled consumer ended the lossless mode
        self.cancel = cancel             # () -> bool: a stop was requested (do not wait then)
        if self.lossless:   # lockstep: simulated time, so waiting for the consumer costs nothing real
            self.push = self._push_lossless
        cfg = {"block": b.name, "spec": spec.to_dict(), "columns": list(columns), "declared": declared,
               "rrd": str(self.rrd_path), "recording_id": str(uuid.uuid4()),
               "live_mode": self.mode, "live_target": self.target, "bind": bind,
               "period_s": DRAIN_PERIOD_S, "lossless": bool(lossless), "footer": bool(footer),
               "rate_hz": float(rate_hz)}
        self.recording_id = cfg["recording_id"]
        # A fresh interpreter (what the "spawn" start method does, minus the
        # re-import of the caller's __main__): same on Linux and Windows. Its
        # stdin is a lifeline: EOF means this process is gone, finish the file.
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "rtctl.telemetry.consumer", json.dumps(cfg)],
                stdin=subprocess.PIPE, close_fds=True)
        except OSError as e:
            self._block.close()
            raise RtctlError(f"telemetry could not start its consumer process ({e})") from None
        try:
            self._wait_started()
        except BaseException:
            self._abort()
            raise
        atexit.register(self.close)

    # -- consumer process ----------------------------------------------------
    def _alive(self) -> bool:
        return self._proc.poll() is None

    def _join(self, timeout: float) -> None:
        try:
            self._proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            pass
        if self._proc.stdin is not None and not self._alive():
            try:
                self._proc.stdin.close()
            except OSError:
                pass

    def _wait_started(self) -> None:
        deadline = time.monotonic() + START_TIMEOUT_S
        while self._hdr[H_STATE] == STATE_STARTING:
            if not self._alive() or time.monotonic() > deadline:
                break
            time.sleep(0.01)
        state = int(self._hdr[H_STATE])
        if state != STATE_RUNNING:
            why = self._block.message() or ("did not start within "
                                            f"{START_TIMEOUT_S:.0f} s" if self._alive() else "exited")
            raise RtctlError(f"telemetry could not start ({why}); run without --viewer/telemetry "
                             f"or check that {self.rrd_path.parent} is writable")
        if self.mode == "serve":   # binding is immediate: report a busy port now, not silently
            deadline = time.monotonic() + 10.0
            while self._hdr[H_LIVE] == LIVE_CONNECTING and time.monotonic() < deadline:
                time.sleep(0.01)

    def live_state(self) -> str:
        return LIVE_NAMES.get(int(self._hdr[H_LIVE]), "?") if self.mode else "off"

    def banner(self) -> str:
        """One line for the operator: where the data goes and how to watch it."""
        parts = [f"telemetry → {self.rrd_path}"]
        if self.mode == "serve":
            if self.live_state() == "failed":
                parts.append(f"viewer server NOT running ({self._block.message()})")
            else:
                parts.append(f"attach a viewer: {attach_command(self.bind, self.target)}")
        elif self.mode == "connect":
            parts.append(f"streaming to {self.target}")
        elif self.mode == "spawn":
            parts.append(f"spawning a viewer on port {self.target} (or using the one already there)")
        if self.note:
            parts.append(self.note)
        return "; ".join(parts)

    # -- hot path (control thread) -------------------------------------------
    def push(self, row: np.ndarray) -> None:
        """Copy one record row into the ring and publish it. O(1), never waits.
        `row`: C-contiguous float64 of len(columns) (anything else array-like
        takes a slower numpy path)."""
        s = self._wseq
        o = (s & self._mask) * self._ncol
        try:
            self._rows_mv[o:o + self._ncol] = row
        except (TypeError, ValueError, NotImplementedError):
            self._block.rows[s & self._mask] = row        # lists, other dtypes, strided views
        s += 1
        self._wseq = s
        self._hdr_mv[0] = s                                # H_WSEQ: publish

    def _push_lossless(self, row: np.ndarray) -> None:
        """push() for lockstep runs: wait while the ring is full instead of
        overwriting (the consumer is dead → stop waiting, rows count as dropped)."""
        s = self._wseq
        if self.lossless and s - int(self._hdr[H_RSEQ]) >= self._spec.capacity:
            self._wait_room(H_RSEQ, s, self._spec.capacity)
        TelemetryHandle.push(self, row)

    def _wait_room(self, rslot: int, s: int, capacity: int) -> None:
        """Lossless mode, ring full: wait for the consumer at most
        LOSSLESS_WAIT_S, then give the lossless mode up for the rest of the run
        (a stopped, hung or dead consumer must never hold the loop: rows are
        overwritten from then on, counted as dropped and reported)."""
        n = 0
        deadline = time.monotonic() + LOSSLESS_WAIT_S
        while s - int(self._hdr[rslot]) >= capacity:
            if self._hdr[H_STATE] != STATE_RUNNING or (n % 200 == 0 and not self._alive()):
                return          # consumer gone: overwrite; close() counts the loss
            if time.monotonic() > deadline or (n % 200 == 0 and self.cancel is not None and self.cancel()):
                self._go_lossy()
                return
            time.sleep(0.0005)
            n += 1

    def _go_lossy(self) -> None:
        if not self.lossless:
            return
        self.lossless = False
        self.went_lossy_at = self._wseq
        print(f"rtctl: warning: the telemetry process did not drain for {LOSSLESS_WAIT_S:g} s (stopped or "
              f"stuck); the run goes on and telemetry.rrd may miss rows from row {self._wseq} "
              "(ticks.parquet has them all)", file=sys.stderr, flush=True)

    def event(self, tick: int, t: float, level: str, text: str) -> None:
        """A rare, human-readable event (trip, fault window, overrun...)."""
        b = self._block
        s = self._ev_wseq
        if self.lossless and s - int(self._hdr[H_EV_RSEQ]) >= self._spec.event_capacity:
            self._wait_room(H_EV_RSEQ, s, self._spec.event_capacity)
        i = s & self._ev_mask
        data = str(text).encode("utf-8", "replace")[:TEXT_MAX]
        off = self._ev_text_off + i * TEXT_MAX
        self._buf[off:off + len(data)] = data
        b.ev_len[i] = len(data)
        b.ev_tick[i] = tick
        b.ev_t[i] = t
        b.ev_level[i] = LEVEL_CODE.get(str(level).upper(), LEVEL_CODE["INFO"])
        s += 1
        self._ev_wseq = s
        self._hdr[H_EV_WSEQ] = s

    def profile_due(self, t: float) -> bool:
        """True when a beam profile at time t would be logged (~30 Hz): lets
        the loop skip fetching a profile it would not send."""
        return self._spec.profile_points > 0 and t >= self._t_next_profile

    def profile(self, t: float, y: np.ndarray, z: np.ndarray) -> None:
        """Beam profile z(y) at time t; calls closer than 1/30 s are ignored.
        A profile longer than the ring's `profile_points` is thinned evenly
        (both ends kept)."""
        if not self.profile_due(t):
            return
        self._t_next_profile = t + self._profile_dt
        b = self._block
        s = self._pr_wseq
        if self.lossless and s - int(self._hdr[H_PR_RSEQ]) >= self._spec.profile_capacity:
            self._wait_room(H_PR_RSEQ, s, self._spec.profile_capacity)
        i = s & self._pr_mask
        n = min(len(y), len(z))
        p = self._spec.profile_points
        if n > p:
            k = np.rint(np.linspace(0, n - 1, p)).astype(np.intp)
            y, z, n = np.asarray(y)[k], np.asarray(z)[k], p
        b.pr_y[i, :n] = y[:n]
        b.pr_z[i, :n] = z[:n]
        b.pr_n[i] = n
        b.pr_t[i] = t
        b.pr_seq[i] = self._wseq - 1     # the last pushed row: the consumer takes its tick
        s += 1
        self._pr_wseq = s
        self._hdr[H_PR_WSEQ] = s

    # -- status / summary -----------------------------------------------------
    @property
    def dropped(self) -> int:
        """Tick rows overwritten before the consumer read them (not in the .rrd)."""
        return int(self._hdr[H_DROPPED]) if not self._closed else int((self._stats or {}).get("dropped", 0))

    def status(self) -> str:
        if self._closed:
            return "tel closed"
        h = self._hdr
        alive = self._alive()
        state = "ok" if alive and h[H_STATE] == STATE_RUNNING else ("DEAD" if not alive else "ending")
        out = f"tel {state} drops={int(h[H_DROPPED])}"
        lag = self._wseq - int(h[H_RSEQ])
        if lag > self._spec.capacity // 2:
            out += f" lag={lag}"
        if self.mode:
            out += f" live={self.live_state()}"
            if h[H_LIVE_DROPPED]:
                out += f" live_drops={int(h[H_LIVE_DROPPED])}"
        return out

    def close(self, give_up=None) -> dict:
        """Drain everything, finish the .rrd, stop the consumer. Idempotent.
        Returns the statistics for summary.json. Bounded: a consumer that
        shows no progress (heartbeat) for STUCK_S, or that takes longer than
        CLOSE_TIMEOUT_S, or `give_up()` turning true (a second signal), is
        killed — SIGKILL, which also ends a SIGSTOPped process — and reaped;
        the .rrd then keeps what it had (readable, without its footer)."""
        if self._closed:
            return dict(self._stats or {})
        self._closed = True
        try:
            atexit.unregister(self.close)
        except Exception:
            pass
        h = self._hdr
        h[H_STOP] = 1
        t0 = time.monotonic()
        deadline = t0 + CLOSE_TIMEOUT_S
        beat, beat_at = int(h[H_BEAT]), t0
        killed = ""
        while h[H_STATE] == STATE_RUNNING and self._alive():
            now = time.monotonic()
            if int(h[H_BEAT]) != beat:
                beat, beat_at = int(h[H_BEAT]), now
            if give_up is not None and give_up():
                killed = "interrupted by a second signal"
                break
            if now - beat_at > STUCK_S:
                killed = f"no progress for {STUCK_S:g} s (stopped or hung)"
                break
            if now > deadline:
                killed = f"not finished after {CLOSE_TIMEOUT_S:g} s"
                break
            time.sleep(0.01)
        if not killed:   # finished (or failed/died): it exits by itself
            end = time.monotonic() + 5.0
            while self._alive() and time.monotonic() < end and not (give_up is not None and give_up()):
                time.sleep(0.01)
        state = int(h[H_STATE])
        if self._alive():
            self._proc.kill()
            self._join(5.0)
            killed = killed or "did not exit"
        else:
            self._join(0.1)
        consumer = {STATE_FINISHED: "ok", STATE_FAILED: "failed"}.get(state, "died" if state else "never started")
        if killed and state != STATE_FINISHED:
            consumer = f"killed: {killed}"
        rows_sent = int(h[H_RSEQ]) - int(h[H_DROPPED])
        self._stats = {
            "enabled": True,
            "rrd": str(self.rrd_path),
            "rrd_bytes": int(h[H_RRD_BYTES]) or (self.rrd_path.stat().st_size if self.rrd_path.exists() else 0),
            "rows_pushed": self._wseq,
            "rows_written": rows_sent,
            "dropped": int(h[H_DROPPED]) + (self._wseq - int(h[H_RSEQ])),  # unread at the end = lost too
            "events": self._ev_wseq,
            "events_dropped": int(h[H_EV_DROPPED]),
            "profiles": self._pr_wseq,
            "profiles_dropped": int(h[H_PR_DROPPED]),
            "batches": int(h[H_BATCHES]),
            "consumer": consumer,
            "viewer": self.viewer or None,
            "viewer_state": self.live_state() if self.mode else ("off" if not self.note else "no display"),
            "live_dropped_rows": int(h[H_LIVE_DROPPED]),
            "message": self._block.message() or self.note,
            "lossless_abandoned_at_row": self.went_lossy_at,
            "viewer_unreachable_at_start": self.unreachable or None,
            "recording_id": self.recording_id,
        }
        self._release()
        return dict(self._stats)

    def _release(self) -> None:
        for mv in (self._rows_mv, self._hdr_mv, self._buf):
            if mv is not None and mv is not self._block.shm.buf:
                mv.release()
        self._rows_mv = self._hdr_mv = self._buf = None
        self._hdr = np.zeros(32, np.int64)   # status()/dropped after close read harmless zeros
        self._block.close()
        self.push = self.event = self.profile = _ignore   # late calls must not touch freed memory

    def _abort(self) -> None:
        self._closed = True
        if self._alive():
            self._proc.kill()
            self._join(5.0)
        self._release()

    def __enter__(self) -> "TelemetryHandle":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ignore(*args, **kwargs) -> None:
    return None


def open_telemetry(run_dir: Path, columns: tuple, rate_hz: float, viewer: str | None = None,
                   bind: str = "127.0.0.1", profile_points: int = 0, lossless: bool = False,
                   announce: bool = True, footer: bool = True, cancel=None) -> TelemetryHandle:
    """Start telemetry for one run: `run_dir/telemetry.rrd` always, plus the
    live viewer `viewer` (None: file only; "serve[:PORT]": gRPC server on
    `bind`; "spawn[:PORT]": a local viewer window if a display exists; a
    `rerun+http://HOST:PORT/proxy` URL: a running viewer). `profile_points`:
    max points per beam profile (0: 128). `lossless=True` (lockstep runs
    only): push() waits for the consumer instead of dropping rows, at most
    LOSSLESS_WAIT_S (or until `cancel()` is true), then drops and says so.
    `footer=False`: no .rrd footer (long runs: its manifest would grow the
    consumer's memory by ~0.7 kB per chunk).
    `announce`: print the viewer line (attach command, notes) on stderr when
    there is a live viewer or a note. Returns once the consumer process has
    the file open."""
    tel = TelemetryHandle(Path(run_dir), tuple(columns), rate_hz, viewer, bind, profile_points, lossless,
                          footer, cancel)
    if announce and (tel.mode or tel.note):
        print(f"rtctl: {tel.banner()}", file=sys.stderr, flush=True)
    if tel.unreachable:      # said whether or not the banner is shown: the operator expects a picture
        print(f"rtctl: warning: no viewer reachable at {tel.target} ({tel.unreachable}); the run goes on, "
              f"recording to {tel.rrd_path} only - start a viewer there first (`rerun`), or use "
              "--viewer serve and attach one later", file=sys.stderr, flush=True)
    return tel
