"""One executor for every study (`rtctl compare`, `rtctl tune`).

A study is a set of independent simulations; where they run is this module's
business only:

    --jobs N                 the local process pool (concurrent.futures), N workers;
                             N = 1 runs the tasks in this process, one after the other
    --cluster local:N        Dask distributed: a LocalCluster of N worker processes
    --cluster tcp://H:P      Dask distributed: an existing scheduler (`dask scheduler`,
                             `dask worker tcp://H:P` on each machine; docs/tune.md)

All three hand back `concurrent.futures.Future`s (Dask's through its
`Client.get_executor`), so `TaskPool` drives them the same way. Simulations are
deterministic and every seed travels inside the task, so the results are the
same value for value whichever executor ran them.

A lost worker costs its task a retry, never the study: Dask reschedules the
tasks of a worker that died (its scheduler's `allowed-failures`), and a
local pool whose worker process died (BrokenProcessPool) is rebuilt and its
unfinished tasks are submitted again, up to `MAX_TRIES` times per task.

Dask is an optional extra: `pip install 'rtctl[cluster]'`.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import logging
import multiprocessing as mp
from concurrent.futures.process import BrokenProcessPool
import os
import signal
import sys
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from ..core.errors import ConfigError, RtctlError

MAX_TRIES = 3                 # attempts per task before a lost worker fails the study
CONNECT_TIMEOUT_S = 10.0
INSTALL_HINT = "pip install 'rtctl[cluster]' (Dask distributed)"


class TaskLost(RtctlError):
    """A task lost its worker MAX_TRIES times (it may be what kills the worker)."""


@dataclass(frozen=True)
class ExecutorSpec:
    """What --jobs / --cluster asked for."""

    jobs: int = 1
    cluster: str | None = None     # None | "local:N" | "tcp://host:port"

    @property
    def same_host(self) -> bool:
        """The workers see this machine's files (the pool, a LocalCluster)."""
        return self.cluster is None or self.cluster.startswith("local:")

    def label(self) -> str:
        if self.cluster is None:
            return f"{self.jobs} process(es)" if self.jobs > 1 else "1 process (in this one)"
        return f"Dask {self.cluster}"


def default_jobs() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def parse_spec(jobs: int | None, cluster: str | None) -> ExecutorSpec:
    """--jobs / --cluster → ExecutorSpec; a bad value is one ConfigError line."""
    if jobs is not None and cluster is not None:
        raise ConfigError("give --jobs (the local process pool) or --cluster (Dask), not both")
    if cluster is None:
        n = default_jobs() if jobs is None else jobs
        if not (isinstance(n, int) and n >= 1):
            raise ConfigError(f"--jobs = {n!r} is out of range; allowed: an integer >= 1")
        return ExecutorSpec(jobs=n)
    text = cluster.strip()
    if text.startswith("local:"):
        n = text[len("local:"):]
        if not (n.isdigit() and int(n) >= 1):
            raise ConfigError(f"--cluster {cluster!r}: write local:N with N >= 1 worker processes, e.g. local:2")
        return ExecutorSpec(jobs=int(n), cluster=f"local:{int(n)}")
    if text.startswith("tcp://") and text[len("tcp://"):].rpartition(":")[2].isdigit():
        return ExecutorSpec(cluster=text)
    raise ConfigError(f"--cluster {cluster!r}: write local:N (a Dask LocalCluster of N processes) or "
                      "tcp://HOST:PORT (a running `dask scheduler`)")


# -- the pool -----------------------------------------------------------------

class _InProcess(cf.Executor):
    """jobs = 1: run each task at submit, in this process (no pickling, no fork)."""

    def submit(self, fn, /, *args, **kwargs):
        f: cf.Future = cf.Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as e:          # KeyboardInterrupt too: the caller decides
            if isinstance(e, KeyboardInterrupt):
                raise
            f.set_exception(e)
        return f


def _ignore_sigint() -> None:
    # Ctrl-C is the parent's to handle: it stops submitting and collects what
    # finished; a worker interrupted mid-run would only return a broken result.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _mp_context():
    # fork is cheapest where it exists and is safe (Linux); elsewhere spawn.
    return mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")


def _dask():
    try:
        import distributed
    except ImportError:
        raise ConfigError(f"--cluster needs Dask, which is not installed: {INSTALL_HINT}") from None
    return distributed


@functools.lru_cache(maxsize=None)     # once: a failed import is not cached by Python (~1 ms a call)
def _lost_worker_errors() -> tuple:
    errs: list = [BrokenProcessPool]
    try:
        from distributed import KilledWorker
        from distributed.comm.core import CommClosedError
        errs += [KilledWorker, CommClosedError]
    except ImportError:
        pass
    return tuple(errs)


class TaskPool:
    """submit(fn, *args) → task id; `next_done()` → (task id, result) as tasks finish.

    Use as a context manager; `close(cancel=True)` drops what has not started."""

    def __init__(self, spec: ExecutorSpec):
        self.spec = spec
        self._client = None
        self._cluster = None
        self._generation = 0            # the local pool rebuilt after a lost worker
        self._tasks: dict[cf.Future, tuple] = {}   # future → (tid, fn, args, tries, generation)
        self._next_id = 0
        self._closed = False
        self._backend = self._open()
        self.retries = 0                # tasks resubmitted after a lost worker

    # -- backends --
    def _open(self) -> cf.Executor:
        s = self.spec
        if s.cluster is None:
            if s.jobs <= 1:
                return _InProcess()
            return cf.ProcessPoolExecutor(s.jobs, mp_context=_mp_context(), initializer=_ignore_sigint)
        distributed = _dask()
        if s.cluster.startswith("local:"):
            self._cluster = distributed.LocalCluster(n_workers=s.jobs, threads_per_worker=1, processes=True,
                                                     dashboard_address=None, silence_logs=logging.ERROR)
            self._client = distributed.Client(self._cluster)
        else:
            try:
                self._client = distributed.Client(s.cluster, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as e:
                raise ConfigError(f"--cluster {s.cluster}: cannot reach the Dask scheduler ({type(e).__name__}); "
                                  "start one with `dask scheduler` and workers with `dask worker "
                                  f"{s.cluster}` (docs/tune.md), or use --cluster local:N") from None
        return self._client.get_executor(pure=False)

    @property
    def workers(self) -> int:
        if self._client is not None:
            return max(1, sum(w.get("nthreads", 1) for w in self._client.scheduler_info()["workers"].values()))
        return self.spec.jobs

    def describe(self) -> str:
        if self._client is not None:
            return f"Dask {self.spec.cluster} ({self.workers} worker thread(s))"
        return self.spec.label()

    # -- tasks --
    def submit(self, fn: Callable, *args: Any) -> int:
        tid = self._next_id
        self._next_id += 1
        self._launch(tid, fn, args, 1)
        return tid

    def _launch(self, tid: int, fn: Callable, args: tuple, tries: int) -> None:
        try:
            fut = self._backend.submit(fn, *args)
        except BrokenProcessPool:
            self._rebuild()
            fut = self._backend.submit(fn, *args)
        self._tasks[fut] = (tid, fn, args, tries, self._generation)

    def _rebuild(self) -> None:
        self._backend.shutdown(wait=False, cancel_futures=True)
        self._generation += 1
        self._backend = self._open()

    @property
    def pending(self) -> int:
        return len(self._tasks)

    def next_done(self) -> tuple[int, Any]:
        """Block until a task finishes; its (id, result). A task whose worker was
        lost is submitted again (and the local pool rebuilt) instead."""
        lost = _lost_worker_errors()
        while True:
            if not self._tasks:
                raise RuntimeError("next_done() with no task pending")
            done, _ = cf.wait(list(self._tasks), return_when=cf.FIRST_COMPLETED)
            fut = min(done, key=lambda f: self._tasks[f][0])
            tid, fn, args, tries, gen = self._tasks.pop(fut)
            err = fut.exception()
            if err is None:
                return tid, fut.result()
            if not isinstance(err, lost):
                raise err
            if tries >= MAX_TRIES:
                raise TaskLost(f"a task lost its worker {tries} times ({type(err).__name__}); it may be what "
                               "kills the worker (memory?) — check the workers' logs") from None
            if isinstance(err, BrokenProcessPool) and gen == self._generation:
                self._rebuild()
            self.retries += 1
            self._launch(tid, fn, args, tries + 1)

    def finished(self) -> list[tuple[int, Any]]:
        """(id, result) of the tasks already done, without waiting (what to keep
        when a study is stopped)."""
        out = []
        for fut in [f for f in self._tasks if f.done() and not f.cancelled() and f.exception() is None]:
            out.append((self._tasks.pop(fut)[0], fut.result()))
        return sorted(out, key=lambda x: x[0])

    def map_unordered(self, fn: Callable, items: list) -> Iterator[tuple[int, Any]]:
        """(index, fn(item)) for every item, in completion order. In this process
        one task at a time (each result is reported, and kept on Ctrl-C, as it
        finishes); elsewhere all at once, for the scheduler to spread."""
        first = self._next_id
        window = 1 if isinstance(self._backend, _InProcess) else max(1, len(items))
        todo = iter(items)
        for it in todo:
            self.submit(fn, it)
            if len(self._tasks) >= window:
                break
        while self._tasks:
            tid, res = self.next_done()
            yield tid - first, res
            for it in todo:
                self.submit(fn, it)
                if len(self._tasks) >= window:
                    break

    # -- closing --
    def close(self, cancel: bool = False) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if self._client is not None:
                if cancel:
                    self._backend.shutdown(wait=False)      # Dask's executor: cancels what is left
                self._client.close()
                if self._cluster is not None:
                    self._cluster.close()
            else:
                self._backend.shutdown(wait=True, cancel_futures=cancel)
        finally:
            self._tasks.clear()

    def __enter__(self) -> "TaskPool":
        return self

    def __exit__(self, et, e, tb) -> None:
        self.close(cancel=et is not None)
