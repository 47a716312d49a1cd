"""Where a viewer can run, and which `rerun` executable to run."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path


def has_display() -> bool:
    """A viewer window can open here (Linux needs X11 or Wayland)."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def rerun_executable() -> str | None:
    """The `rerun` binary of this environment's rerun-sdk. Prefer the real
    binary inside the `rerun_cli` package: the `rerun` script in a venv's bin
    is a Python wrapper that starts it as a child, so stopping the wrapper
    would leave the viewer/server running. Else the wrapper next to this
    Python (a venv that is not activated has it off PATH), else PATH."""
    import importlib.util

    suffix = ".exe" if sys.platform == "win32" else ""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        pkg = Path(spec.origin).parent
        for cand in (pkg / "Rerun.app" / "Contents" / "MacOS" / "Rerun", pkg / f"rerun{suffix}"):
            if cand.is_file():
                return str(cand)
    exe = Path(sys.executable).parent / f"rerun{suffix}"
    if exe.is_file():
        return str(exe)
    return shutil.which("rerun")


def rerun_command() -> list[str]:
    """argv prefix that starts the rerun CLI (falls back to `python -m rerun`)."""
    exe = rerun_executable()
    return [exe] if exe else [sys.executable, "-m", "rerun"]


def command_line(argv: list[str]) -> str:
    """`argv` as one line to paste into this platform's shell."""
    return subprocess.list2cmdline(argv) if sys.platform == "win32" else shlex.join(argv)


def rerun_command_line(*args: str) -> str:
    """The `rerun ARGS` command as this machine runs it: the venv's own rerun by its full
    path, or `python -m rerun` (a bare `rerun` needs an activated venv)."""
    return command_line(rerun_command() + list(args))


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port nothing listens on right now (for servers we start ourselves)."""
    import socket

    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def stop_process(p) -> None:
    """Terminate a subprocess.Popen we started, then kill it if it lingers."""
    import subprocess

    if p.poll() is None:
        p.terminate()
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)
