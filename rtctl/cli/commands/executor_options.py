"""The executor options shared by the study commands (`compare`, `tune`)."""

from __future__ import annotations

from ...study.executor import INSTALL_HINT


def add_arguments(p) -> None:
    """The executor options of a study command."""
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="local worker processes (default: 2, or fewer CPUs); 1 = in this process")
    p.add_argument("--cluster", default=None, metavar="local:N|tcp://HOST:PORT",
                   help="run the simulations on Dask distributed: a LocalCluster of N processes, or a "
                        f"running scheduler (docs/tune.md; needs {INSTALL_HINT})")
