"""`rtctl bench-loop`: C cyclictest vs the rtctl loop, same rate, same machine
(the measuring is rtctl.bench.loop)."""

from __future__ import annotations

from ...bench import loop


def register(sub) -> None:
    p = sub.add_parser("bench-loop", help="cyclictest vs the rtctl loop's wake latency on this machine",
                       description=loop.__doc__.splitlines()[0])
    loop.add_options(p)
    p.set_defaults(func=loop.main)
