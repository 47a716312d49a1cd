"""TOML files and names that may be files: one reader for run configs, rig files,
scenario files, tune spaces and calibration files, every problem one line."""

from __future__ import annotations

import os
import tomllib

from .errors import ConfigError


def looks_like_path(spec: str) -> bool:
    """A spec names a file (not a shipped preset, rig or set) when it looks like a path."""
    return spec.endswith(".toml") or "/" in spec or "\\" in spec or os.sep in spec


def parse_toml(text: str, where: str) -> dict:
    """TOML text as a mapping; bad TOML is one ConfigError line naming `where`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{where}: not valid TOML: {e}") from None


def read_toml_file(path, what: str = "config", alternatives: str = "") -> dict:
    """A TOML file as a mapping; unreadable / not UTF-8 / bad TOML → one ConfigError line.

    Args:
        path: the file.
        what: what the file is, for the message ("rig file", "scenario file").
        alternatives: what else the option accepts ("a preset (paper-sim, rotflex)").
    """
    hint = f"; give a TOML file{' or ' + alternatives if alternatives else ''}"
    try:
        with open(path, "rb") as f:
            text = f.read().decode("utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read {what} {str(path)!r}: {e.strerror}{hint}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{what} {str(path)!r} is not UTF-8 text") from None
    return parse_toml(text, f"{what} {str(path)!r}")
