"""The repository cites only itself and public sources (issue 13): no tracked
file may point at a design file or a sibling directory that a user of the
repository does not have; the facts live in docs/sources.md, which names the
original sources."""

import os
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FORBIDDEN = ("DESIGN" + ".md", ".." + "/shared", ".." + "\\shared")     # split: this file is tracked too
TEXT = (".py", ".md", ".toml", ".txt", ".cfg", ".ini", ".sh", ".rules", ".service", ".env", ".conf", ".yml",
        ".yaml", ".json", "")


def _tracked_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, timeout=30, check=True)
        return [ROOT / p for p in out.stdout.decode().split("\0") if p]
    except (OSError, subprocess.SubprocessError):       # not a git checkout (an sdist): walk the tree
        skip = {".git", ".venv", "__pycache__", "runs", "node_modules"}
        return [Path(d) / f for d, dirs, files in os.walk(ROOT) if not dirs.__setitem__(
            slice(None), [x for x in dirs if x not in skip and not x.endswith(".egg-info")]) for f in files]


def test_no_tracked_file_cites_a_file_outside_the_repository():
    offenders = []
    for path in _tracked_files():
        if path.suffix not in TEXT or not path.is_file():
            continue
        text = path.read_text("utf-8", errors="replace")
        for i, line in enumerate(text.splitlines(), 1):
            if any(f in line for f in FORBIDDEN):
                offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()[:80]}")
    assert not offenders, "\n".join(offenders)


def test_the_sources_page_names_the_original_sources():
    text = (ROOT / "docs" / "sources.md").read_text("utf-8")
    for source in ("Chen et al.", "SRV02 User Manual", "QUBE-Servo 3", "Rotary Flexible Link", "FLEXGAGE",
                   "HIL SDK", "config_servo.m"):
        assert source in text, source
