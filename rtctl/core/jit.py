"""Optional compilation of the per-tick numeric kernels with numba.

The hot-path kernels (the HIFTC step, the Bouc–Wen input-domain integrator,
the simulator's sample) are written once, as plain Python on scalars and
flat float64 buffers, and decorated with `kernel`. With numba installed they
are compiled to machine code on first use (and cached on disk, so later
processes load them in milliseconds); without it — or with `RTCTL_JIT=0` in
the environment — the very same functions run as Python. Both paths compute
the same IEEE-754 arithmetic (numba is used without fast-math, so no
reassociation or FMA contraction): a run is the same run either way, and
tests/core/test_jit.py checks that on whole closed-loop records.

Why numba (docs/loop.md "Lockstep speed" has the numbers): a 10 s lockstep
run at 1 kHz took 186 ms in pure Python, 60 % of it in the controller and
the actuator path; compiled it takes well under the 100 ms the study needs.

`buffer(values)` makes the state buffer a kernel works on: a float64 numpy
array when compiled (numba needs typed memory), a plain list when not
(indexing a list from Python is ~4× cheaper than indexing an array).
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

_WANT = os.environ.get("RTCTL_JIT", "1").strip().lower() not in ("0", "off", "false", "no")

FALLBACKS: list[str] = []     # kernels this numba could not compile (they run as Python)
ENABLED = False
REASON = "disabled by RTCTL_JIT=0" if not _WANT else ""


def source_fingerprint() -> str:
    """A digest of the kernels' source: every module of rtctl, sim_backend and
    drivers that mentions `kernel`. numba's disk cache keys a compiled function
    by its own file's time stamp only, so a kernel whose callee in another module
    changed (or a generated kernel, whose text names its callees only) would load
    machine code built from the old callee; keying the cache directory by this
    digest makes every change of kernel source a fresh cache, and two checkouts
    of different code never share one."""
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for pkg in ("rtctl", "sim_backend", "drivers"):
        for dirpath, dirnames, filenames in os.walk(root / pkg):
            dirnames[:] = sorted(d for d in dirnames if d != "__pycache__")
            for f in sorted(filenames):
                if f.endswith(".py"):
                    path = Path(dirpath) / f
                    data = path.read_bytes()
                    if b"kernel" in data:
                        h.update(path.relative_to(root).as_posix().encode())
                        h.update(data)
    return h.hexdigest()[:16]


def user_cache_dir(*parts: str) -> Path:
    """A writable directory for rtctl's caches: RTCTL_CACHE_DIR, else the user's
    cache directory (LOCALAPPDATA on Windows, XDG_CACHE_HOME or ~/.cache), else
    the temp directory; `parts` below it."""
    env = os.environ.get("RTCTL_CACHE_DIR")
    if env:
        candidates = [Path(env)]
    else:
        base = os.environ.get("LOCALAPPDATA") if sys.platform == "win32" else os.environ.get("XDG_CACHE_HOME")
        candidates = [(Path(base) if base else Path.home() / ".cache") / "rtctl"]
    candidates.append(Path(tempfile.gettempdir()) / "rtctl-cache")
    for d in candidates:
        d = d.joinpath(*parts)
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            continue
    raise OSError("no writable directory for rtctl's compiled kernels (set RTCTL_CACHE_DIR)")


FINGERPRINT = ""
if _WANT:
    try:
        import numba as _numba
        ENABLED = True
        REASON = f"numba {_numba.__version__}"
    except Exception as e:  # noqa: BLE001 - any import failure means: run as Python
        REASON = f"numba not available ({type(e).__name__}: {e}); kernels run as Python"
if ENABLED:
    from numba.core import config as _numba_config
    FINGERPRINT = source_fingerprint()
    # NUMBA_CACHE_DIR (a service's cache, deploy/README.md) stays the root; below it, one
    # directory per kernel source (see source_fingerprint)
    _root = os.environ.get("NUMBA_CACHE_DIR")
    _numba_config.CACHE_DIR = str((Path(_root) / FINGERPRINT) if _root else user_cache_dir("numba", FINGERPRINT))


def inline(fn):
    """A small kernel compiled into each kernel that calls it (numba's inline="always": at the
    call there is no call, and no array arguments are passed or reference-counted); for the
    helpers of a per-tick kernel that calls them many times a tick, where the calls cost more
    than the arithmetic (the stiffness bank, docs/study.md "The bank's tick, inlined"). Each caller
    compiles its own copy, so it costs compile time: not for large kernels."""
    if not ENABLED:
        return fn
    return _numba.njit(inline="always", cache=True, nogil=True, fastmath=False, error_model="python")(fn)


def kernel(fn_or_signature):
    """Compile a function with numba (nopython, cached, no fast-math) if available.

    `@kernel` compiles on first call, for the argument types of that call.
    `@kernel("float64(float64, ...)")` compiles now, for that signature only,
    and never again: arguments are converted to it (an int where a float64 is
    declared is fine) or rejected with TypeError. The kernels the control loop
    calls are declared this way, so no input can make the loop stop to compile.
    """
    opts = dict(cache=True, nogil=True, fastmath=False, error_model="python")
    if callable(fn_or_signature):
        if not ENABLED:
            return fn_or_signature
        # compiled on first call (or inlined into the declared kernel that calls it, whose
        # compilation is what gets announced): nothing to announce at import
        return _numba.njit(**opts)(fn_or_signature)
    sig = fn_or_signature

    def decorate(fn):
        if not ENABLED:
            return fn
        try:
            disp = _numba.njit(**opts)(fn)      # what njit(sig) does, with a look at the cache first
            _announce_if_cold(disp)
            disp.compile(sig)
            disp.disable_compile()
            return disp
        except Exception as e:  # noqa: BLE001 - a numba that cannot compile it: run it as Python
            first = (str(e).splitlines() or [""])[0][:120]
            FALLBACKS.append(f"{fn.__name__} runs as Python ({type(e).__name__}: {first})")
            warnings.warn(f"rtctl.core.jit: {FALLBACKS[-1]}", RuntimeWarning, stacklevel=2)
            return fn
    return decorate


COLD_CACHE_NOTE = "rtctl: compiling kernels once, ~30 s (cached on disk for later runs)"
_announced = False


def _announce_if_cold(disp) -> None:
    """Say so before the first compilation on a machine: a cold cache makes the
    first command silent for ~30 s otherwise. Looks at numba's cache index (a
    private API: if it changed, say nothing rather than fail)."""
    global _announced
    if _announced:
        return
    try:
        index = disp._cache._cache_file._load_index()      # {} when absent or stale
        cold = not index              # one signature per kernel: any entry is this machine's
    except Exception:  # noqa: BLE001
        return
    if cold:
        _announced = True
        print(COLD_CACHE_NOTE, file=sys.stderr, flush=True)


def buffer(values) -> "np.ndarray | list":
    """A kernel's mutable state buffer holding `values` (float64)."""
    if ENABLED:
        return np.array(values, dtype=np.float64)
    return [float(v) for v in values]


class Slot:
    """An attribute that lives in one of a kernel's buffers (the owner's `buf`, e.g. `_s`)."""

    __slots__ = ("buf", "index", "cast")

    def __init__(self, buf: str, index: int, cast=float):
        self.buf, self.index, self.cast = buf, index, cast

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        return self.cast(getattr(obj, self.buf)[self.index])

    def __set__(self, obj, value) -> None:
        getattr(obj, self.buf)[self.index] = float(value)


def describe() -> str:
    """One line for summaries and `rtctl doctor`."""
    if not ENABLED:
        return "Python kernels: " + REASON
    return "compiled kernels: " + REASON + "".join("; " + f for f in FALLBACKS)
