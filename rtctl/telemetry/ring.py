"""The shared-memory block between the control thread and the consumer process.

One `multiprocessing.shared_memory` block holds a header of int64 counters and
three single-writer rings: tick rows, events, beam profiles. The control
thread is the only writer of rows/events/profiles and of the write counters;
the consumer is the only writer of the read/drop counters. Nobody locks.

Publication protocol (per ring): the writer fills slot `seq % capacity`, then
stores `seq + 1` into the ring's write counter (an aligned 8-byte store). The
reader copies slots [r, w) and then re-reads the write counter w2: a slot
holding a sequence number <= w2 - capacity may have been (or be being)
overwritten while it was copied, so those rows are discarded and counted as
dropped. Rows are therefore either delivered intact or counted, never torn.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from multiprocessing import shared_memory

import numpy as np

# Header slots (int64).
H_WSEQ, H_RSEQ, H_DROPPED = 0, 1, 2            # rows: written, consumed, dropped
H_EV_WSEQ, H_EV_RSEQ, H_EV_DROPPED = 3, 4, 5    # events
H_PR_WSEQ, H_PR_RSEQ, H_PR_DROPPED = 6, 7, 8    # profiles
H_STATE = 9          # consumer state, see STATE_*
H_STOP = 10          # set to 1 by the owner: drain everything, finish the file, exit
H_LIVE = 11          # live sink state, see LIVE_*
H_LIVE_DROPPED = 12  # rows not delivered to the live viewer (the file has them)
H_BATCHES = 13       # batches written to the file
H_RRD_BYTES = 14     # size of the .rrd when finished
H_BEAT = 15          # consumer heartbeat: +1 every drain (a stuck consumer stops counting)
N_HEADER = 16

STATE_STARTING, STATE_RUNNING, STATE_FINISHED, STATE_FAILED = 0, 1, 2, 3
LIVE_OFF, LIVE_CONNECTING, LIVE_OK, LIVE_STALLED, LIVE_FAILED, LIVE_UNDELIVERED = 0, 1, 2, 3, 4, 5
LIVE_NAMES = {LIVE_OFF: "off", LIVE_CONNECTING: "connecting", LIVE_OK: "ok",
              LIVE_STALLED: "stalled", LIVE_FAILED: "failed",
              LIVE_UNDELIVERED: "undelivered"}   # the viewer never took the data (e.g. nobody listening)

TEXT_MAX = 240       # bytes of UTF-8 kept per event
MESSAGE_MAX = 512    # consumer error/note message

LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
LEVEL_CODE = {name: i for i, name in enumerate(LEVELS)}
LEVEL_CODE.update({"WARNING": LEVEL_CODE["WARN"], "FATAL": LEVEL_CODE["CRITICAL"]})


@dataclass(frozen=True)
class RingSpec:
    """Sizes of the block; both processes derive identical views from it."""

    n_columns: int
    capacity: int            # rows (power of two)
    event_capacity: int = 256
    profile_capacity: int = 64
    profile_points: int = 0  # max points per beam profile (0: no profiles)

    def to_dict(self) -> dict:
        return asdict(self)


def _pow2_at_least(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


def ring_spec(n_columns: int, rate_hz: float, profile_points: int = 0,
              seconds: float = 8.0) -> RingSpec:
    """A row ring holding `seconds` of ticks (at least 4096 rows): the consumer
    may stall for a few hundred ms (rerun serialisation, host stalls)."""
    return RingSpec(n_columns=n_columns, capacity=_pow2_at_least(max(4096, int(rate_hz * seconds))),
                    profile_points=int(profile_points))


def _layout(spec: RingSpec) -> list[tuple[str, np.dtype, tuple[int, ...]]]:
    p = max(1, spec.profile_points)
    return [
        ("header", np.dtype(np.int64), (N_HEADER,)),
        ("rows", np.dtype(np.float64), (spec.capacity, spec.n_columns)),
        ("ev_tick", np.dtype(np.int64), (spec.event_capacity,)),
        ("ev_t", np.dtype(np.float64), (spec.event_capacity,)),
        ("ev_level", np.dtype(np.int64), (spec.event_capacity,)),
        ("ev_len", np.dtype(np.int64), (spec.event_capacity,)),
        ("ev_text", np.dtype(np.uint8), (spec.event_capacity, TEXT_MAX)),
        ("pr_t", np.dtype(np.float64), (spec.profile_capacity,)),
        ("pr_n", np.dtype(np.int64), (spec.profile_capacity,)),
        ("pr_seq", np.dtype(np.int64), (spec.profile_capacity,)),   # row sequence it belongs to
        ("pr_y", np.dtype(np.float64), (spec.profile_capacity, p)),
        ("pr_z", np.dtype(np.float64), (spec.profile_capacity, p)),
        ("msg_len", np.dtype(np.int64), (1,)),
        ("msg", np.dtype(np.uint8), (MESSAGE_MAX,)),
    ]


def _offsets(spec: RingSpec) -> tuple[dict, int]:
    out, off = {}, 0
    for name, dt, shape in _layout(spec):
        off = (off + 63) // 64 * 64          # cache-line align every array
        out[name] = (off, dt, shape)
        off += dt.itemsize * int(np.prod(shape))
    return out, off


class SharedBlock:
    """Numpy views on one shared-memory block (create in the owner, attach in
    the consumer). Attributes are the arrays of `_layout`."""

    def __init__(self, spec: RingSpec, name: str | None = None):
        self.spec = spec
        offsets, size = _offsets(spec)
        self.offsets = {k: v[0] for k, v in offsets.items()}   # byte offset of each array
        if name is None:
            _start_resource_tracker()
            self.shm = shared_memory.SharedMemory(create=True, size=size)
            self.owner = True
        else:
            self.shm = _attach(name)
            self.owner = False
        for key, (off, dt, shape) in offsets.items():
            setattr(self, key, np.ndarray(shape, dtype=dt, buffer=self.shm.buf, offset=off))
        if self.owner:
            self.header[:] = 0

    @property
    def name(self) -> str:
        return self.shm.name

    # -- consumer → owner message (errors, notes) ---------------------------
    def set_message(self, text: str) -> None:
        b = text.encode("utf-8", "replace")[:MESSAGE_MAX]
        self.msg[:len(b)] = np.frombuffer(b, dtype=np.uint8)
        self.msg_len[0] = len(b)

    def message(self) -> str:
        return bytes(self.msg[:int(self.msg_len[0])]).decode("utf-8", "replace")

    def close(self) -> None:
        # Drop the numpy views first: SharedMemory.close() refuses while they live.
        for key, _dt, _shape in _layout(self.spec):
            setattr(self, key, None)
        try:
            self.shm.close()
        finally:
            if self.owner:
                try:
                    self.shm.unlink()
                except FileNotFoundError:
                    pass


def _start_resource_tracker() -> None:
    """multiprocessing's resource tracker (it unlinks the block if this process
    is killed) is a child in our process group and ignores only SIGINT and
    SIGTERM: a SIGHUP (terminal closed) would kill it, and its restarted copy
    prints a traceback at exit. Start it with SIGHUP ignored (inherited across
    exec); the owner's own handler is restored at once."""
    import signal
    import threading

    hup = getattr(signal, "SIGHUP", None)
    if os.name != "posix" or hup is None or threading.current_thread() is not threading.main_thread():
        return
    from multiprocessing import resource_tracker

    old = signal.signal(hup, signal.SIG_IGN)
    try:
        resource_tracker.ensure_running()
    finally:
        signal.signal(hup, old)


def _attach(name: str) -> shared_memory.SharedMemory:
    shm = shared_memory.SharedMemory(name=name)
    # Python < 3.13 on POSIX registers attached blocks with the resource
    # tracker, which would unlink the owner's block when this process exits
    # (bpo-39959). Windows has no tracker for shared memory.
    if os.name == "posix":
        try:
            from multiprocessing import resource_tracker
            resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001
        except Exception:
            pass
    return shm


def read_ring(header: np.ndarray, wslot: int, r: int, capacity: int,
              arrays: tuple[np.ndarray, ...], no_tearing: bool = False
              ) -> tuple[int, int, list[np.ndarray]]:
    """The reader's side of the protocol for one ring.

    `r` is the next sequence to read; `arrays` the ring's slot arrays (first
    axis = slot). Returns (end, dropped, copies): copies of every intact slot
    of sequences [end - len(copies[0]), end), and how many sequences since `r`
    were lost to overwriting. The next read starts at `end`. `no_tearing`:
    no unread slot can be being written (the writer has stopped for good, or
    it is lossless: it never writes past the published read counter)."""
    w = int(header[wslot])
    lo = max(r, w - capacity)
    parts = ring_slices(lo, w, capacity)
    copies = [np.concatenate([a[x:y] for x, y in parts]) if parts else a[:0].copy()
              for a in arrays]
    w2 = int(header[wslot])               # anything <= w2 - capacity may be torn
    first = min(max(lo, w2 - capacity + (0 if no_tearing else 1)), w)
    if first > lo:
        copies = [c[first - lo:] for c in copies]
    return w, first - r, copies


def ring_slices(first: int, end: int, capacity: int) -> list[tuple[int, int]]:
    """Slot ranges [a, b) covering sequences [first, end) of a ring."""
    if end <= first:
        return []
    a, b = first % capacity, end % capacity
    if end - first >= capacity or a >= b:
        return [(a, capacity), (0, b)] if b else [(a, capacity)]
    return [(a, b)]
