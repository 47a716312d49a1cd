"""Output paths proven writable before the work (one-line errors), so no command
runs for minutes only to lose its results: the run record, identify, replay,
compare and tune all check here."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .errors import ConfigError


def writable_dir(path: Path, option: str = "--out") -> Path:
    """Create `path` and prove a file can be written there — before the work, so a
    command never runs only to lose its results.  Returns `path`."""
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{option} {str(path)!r} exists and is not a directory; give a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"{option} {str(path)!r}: cannot write there ({e.strerror or e}); give a writable "
                          "directory") from None
    _probe(path, f"{option} {str(path)!r}: cannot write there", "give a writable directory")
    return path


def _probe(directory: Path, what: str, fix: str) -> None:
    """Create and delete a temporary file in `directory`, or one line: `what (why); fix`."""
    try:
        if not directory.is_dir():
            raise NotADirectoryError(20, "not a directory")
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as e:
        raise ConfigError(f"{what} ({e.strerror or e}); {fix}") from None


def writable_file(path: Path, option: str, suffix: str) -> Path:
    """Prove the file `path` can be written later — before the work, writing nothing
    (no directory is created): it ends with `suffix`, is not a directory, and its
    nearest existing parent is a directory a file can be created in.

    Args:
        path: the output file.
        option: the option that named it (for the message).
        suffix: the file's required suffix, e.g. ".toml".
    Returns:
        `path`."""
    if path.suffix != suffix:
        raise ConfigError(f"{option} {str(path)!r} must be a {suffix} file; give e.g. {path.stem or 'out'}{suffix}")
    if path.is_dir():
        raise ConfigError(f"{option} {str(path)!r} is a directory; give a file in it, e.g. "
                          f"{str(path / ('out' + suffix))!r}")
    parent = path.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    _probe(parent, f"{option} {str(path)!r}: cannot write in {str(parent)!r}", "give a path in a writable directory")
    return path
