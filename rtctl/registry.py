"""Find plants (and CLI sub-commands) by name without importing their packages.

Plants register under the entry-point group `rtctl.plants` as
`name = "package.module:create_plant"`, where

    create_plant(config: dict) -> rtctl.plant.Plant

receives the `[plant]` config table (already merged with CLI overrides).
Tests and third parties may also call `register_plant(name, factory)`.
"""

from __future__ import annotations

import functools
from importlib import metadata
from typing import Callable

from .errors import ConfigError, PlantError

_PLANTS: dict[str, Callable] = {}


def register_plant(name: str, factory: Callable) -> None:
    _PLANTS[name] = factory


def _entry_points(group: str) -> dict:
    return dict(_installed_entry_points(group))


@functools.lru_cache(maxsize=None)
def _installed_entry_points(group: str) -> dict:
    # Reading the installed distributions' metadata costs ~3 ms; what is
    # installed does not change while a process runs (studies call run() 100s of times).
    return {ep.name: ep for ep in metadata.entry_points(group=group)}


def plant_names() -> list[str]:
    return sorted(set(_PLANTS) | set(_entry_points("rtctl.plants")))


def plant_factory(name: str) -> Callable:
    if name in _PLANTS:
        return _PLANTS[name]
    eps = _entry_points("rtctl.plants")
    if name not in eps:
        raise ConfigError(f"unknown plant {name!r}; available: {', '.join(plant_names()) or 'none'} "
                          "(is the rtctl distribution installed? `pip install -e .`)")
    try:
        return eps[name].load()
    except ImportError as e:  # a plant's optional dependency is missing
        raise PlantError(f"plant {name!r} cannot be loaded: {e}") from None


def create_plant(name: str, config: dict | None = None):
    return plant_factory(name)(dict(config or {}))


def command_entry_points() -> dict:
    """Sub-commands contributed by other packages (group `rtctl.commands`)."""
    return _entry_points("rtctl.commands")
