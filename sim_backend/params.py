"""The simulator's link presets, read from the rig files (rtctl.rig).

`LinkParams` is the rig model's `Link`; `PAPER` and `ROTFLEX` are the links
of rtctl/rig/rigs/paper.toml and rotflex.toml, whose comments give each
value's source and derivation (e.g. ROTFLEX's EI from its first cantilever
mode at 3.3 Hz).
"""

from __future__ import annotations

from rtctl.core.errors import ConfigError
from rtctl.rig import CANTILEVER_BETA_L, Link, load_rig

__all__ = ["CANTILEVER_BETA_L", "LinkParams", "PAPER", "ROTFLEX", "preset", "presets"]

LinkParams = Link

PAPER = load_rig("paper").link
ROTFLEX = load_rig("rotflex").link

presets: dict[str, LinkParams] = {"paper": PAPER, "rotflex": ROTFLEX}


def preset(name: str) -> LinkParams:
    """The link of a shipped rig (`paper`, `rotflex`, ...)."""
    try:
        return presets[name]
    except KeyError:
        raise ConfigError(f"unknown link preset {name!r}; use one of {', '.join(presets)}") from None
