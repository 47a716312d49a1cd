"""rtctl never imports drivers/ or sim_backend/; every core command imports."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

import rtctl
from rtctl.cli.main import CORE_COMMANDS

ROOT = Path(rtctl.__file__).resolve().parent
FORBIDDEN = ("drivers", "sim_backend")


def _imports(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            yield str(node.args[0].value)


def test_rtctl_never_imports_drivers_or_sim_backend():
    bad = []
    files = sorted(ROOT.rglob("*.py"))
    assert len(files) > 10
    for f in files:
        for name in _imports(f):
            if name.split(".")[0] in FORBIDDEN:
                bad.append(f"{f.relative_to(ROOT.parent)}: {name}")
    assert not bad, bad


@pytest.mark.parametrize("name", CORE_COMMANDS)
def test_core_command_imports_and_registers(name):
    import argparse
    mod = importlib.import_module(f"rtctl.cli.commands.{name}")
    sub = argparse.ArgumentParser().add_subparsers()
    mod.register(sub)
    assert sub.choices, name
