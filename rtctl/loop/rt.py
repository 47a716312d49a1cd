"""Host real-time tuning for the loop: scheduling, affinity, memory, GC.

Everything here is best effort: each step is tried and reported as one short
note ("SCHED_FIFO 80", "SCHED_FIFO not permitted (needs CAP_SYS_NICE or
rtprio in limits.conf)"), never an error — a run without privileges still runs,
with worse latency, and says so in its summary.

Linux: os.sched_setscheduler(SCHED_FIFO), os.sched_setaffinity, mlockall via
ctypes.  Windows: timeBeginPeriod(1) (1 ms timer resolution) via winmm and
HIGH_PRIORITY_CLASS via kernel32.  The garbage collector: collect + freeze
after start-up, disabled inside the loop, and every collection that still
happens is counted through gc.callbacks.
"""

from __future__ import annotations

import ctypes
import gc
import os
import sys

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class RealtimeSetup:
    """Apply host tuning on `__enter__`, undo what can be undone on `__exit__`."""

    def __init__(self, priority: int = 80, cpu: int = -1, lock_memory: bool = True,
                 enabled: bool = True):
        self.priority = priority
        self.cpu = cpu
        self.lock_memory = lock_memory
        self.enabled = enabled
        self.notes: list[str] = []
        self._undo: list = []

    # -- Linux ----------------------------------------------------------------
    def _linux(self) -> None:
        if self.priority > 0 and hasattr(os, "sched_setscheduler"):
            try:
                old_policy = os.sched_getscheduler(0)
                old_param = os.sched_getparam(0)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self.notes.append(f"SCHED_FIFO {self.priority}")
                self._undo.append(lambda: os.sched_setscheduler(0, old_policy, old_param))
            except (PermissionError, OSError):
                self.notes.append("SCHED_FIFO not permitted (run as root, or give CAP_SYS_NICE / "
                                  "an rtprio limit; see deploy/)")
        if self.cpu >= 0 and hasattr(os, "sched_setaffinity"):
            try:
                old = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {self.cpu})
                self.notes.append(f"pinned to CPU {self.cpu}")
                self._undo.append(lambda: os.sched_setaffinity(0, old))
            except (OSError, ValueError) as e:
                self.notes.append(f"CPU affinity {self.cpu} not set ({e})")
        if self.lock_memory:
            try:
                libc = ctypes.CDLL(None, use_errno=True)
                if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
                    self.notes.append("memory locked")
                    self._undo.append(lambda: libc.munlockall())
                else:
                    err = ctypes.get_errno()
                    self.notes.append(f"mlockall not permitted ({os.strerror(err)}; raise memlock limit)")
            except (OSError, AttributeError):
                self.notes.append("mlockall unavailable")

    # -- Windows --------------------------------------------------------------
    def _windows(self) -> None:
        try:
            winmm = ctypes.WinDLL("winmm")
            if winmm.timeBeginPeriod(1) == 0:
                self.notes.append("timer resolution 1 ms")
                self._undo.append(lambda: winmm.timeEndPeriod(1))
        except (OSError, AttributeError):
            self.notes.append("timeBeginPeriod unavailable")
        if self.priority > 0:
            try:
                k32 = ctypes.WinDLL("kernel32")
                high = 0x00000080  # HIGH_PRIORITY_CLASS (REALTIME needs admin and can starve the OS)
                if k32.SetPriorityClass(k32.GetCurrentProcess(), high):
                    self.notes.append("HIGH_PRIORITY_CLASS")
                else:
                    self.notes.append("priority class not permitted")
            except (OSError, AttributeError):
                self.notes.append("SetPriorityClass unavailable")
        if self.cpu >= 0:
            self.notes.append("CPU affinity not set on Windows (use start /affinity)")
        if self.lock_memory:
            self.notes.append("memory locking not used on Windows")

    def __enter__(self) -> "RealtimeSetup":
        if not self.enabled:
            return self
        if sys.platform.startswith("win"):
            self._windows()
        elif sys.platform.startswith("linux"):
            self._linux()
        else:
            self.notes.append(f"no real-time tuning on {sys.platform}")
        return self

    def __exit__(self, *exc) -> None:
        while self._undo:
            try:
                self._undo.pop()()
            except Exception:  # undoing is best effort
                pass


class GcGuard:
    """Collect and freeze after start-up, keep the collector off in the loop,
    and count the collections that happen anyway (gc.callbacks)."""

    def __init__(self, enabled: bool = True, collect: bool = True):
        self.enabled = enabled
        self.collect = collect   # a full collection costs ~50-100 ms: worth it before a
        self.runs = 0            # real-time run, not before each of a study's lockstep runs
        self._was_enabled = True

    def _count(self, phase: str, info: dict) -> None:
        if phase == "start":
            self.runs += 1

    def __enter__(self) -> "GcGuard":
        gc.callbacks.append(self._count)
        if self.enabled:
            self._was_enabled = gc.isenabled()
            if self.collect:
                gc.collect()
            gc.freeze()          # start-up objects move to the permanent generation
            gc.disable()
            self.runs = 0
        return self

    def __exit__(self, *exc) -> None:
        if self._count in gc.callbacks:
            gc.callbacks.remove(self._count)
        if self.enabled:
            gc.unfreeze()
            if self._was_enabled:
                gc.enable()
