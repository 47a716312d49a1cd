"""rtctl — real-time HIFTC control of the Quanser rotary flexible link.

`rtctl` holds the loop, the Plant interface, controllers, actuator-path
wrappers, estimation, safety, telemetry, config and the CLI.  It never imports
`drivers` or `sim_backend`: plants are found by name (see `rtctl.core.registry`).
"""

import os as _os

__version__ = "0.1.0"

# One BLAS thread: the per-tick products are tiny (a 40x41 matvec), and OpenBLAS's
# worker threads only spin on the second core that telemetry needs (measured:
# `python -m rtctl.bench.lockstep` 81 ms wall but 160 ms CPU per 10 s run with them,
# 78 ms / 78 ms without). Set here, before any rtctl module imports numpy, so
# every entry point (the CLI, `python -m rtctl.bench.lockstep`, a script) gets it; a
# value the user set wins, and a numpy already imported keeps its threads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
# pyarrow's default allocator (jemalloc) reserves a 1 GiB arena that a
# memory-locked real-time run (mlockall, rtctl.loop.rt) would fault in whole
# (measured: 1.6 GiB RSS instead of ~0.5); the system allocator is enough for
# the record writer's one row group per second. A value the user set wins.
_os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", "system")
