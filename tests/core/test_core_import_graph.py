"""The import graph of rtctl/, sim_backend/ and drivers/: no cycle, argparse only
in the command-line modules, no benchmark main inside a library module."""

from __future__ import annotations

import ast
from pathlib import Path

import rtctl

REPO = Path(rtctl.__file__).resolve().parent.parent
PACKAGES = ("rtctl", "sim_backend", "drivers")


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for p in sorted((REPO / pkg).rglob("*.py")):
            parts = list(p.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = p
    return out


def _is_main_guard(node) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__")


def _imports(mod: str, path: Path):
    """Every imported module name (module level and function-local). What runs only
    under `if __name__ == "__main__"` is an entry point, not a dependency."""
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]

    def walk(node):
        for ch in ast.iter_child_nodes(node):
            if _is_main_guard(ch):
                continue
            if isinstance(ch, ast.Import):
                yield from (a.name for a in ch.names)
            elif isinstance(ch, ast.ImportFrom):
                base = ch.module or ""
                if ch.level:
                    up = pkg.split(".")[:len(pkg.split(".")) - ch.level + 1]
                    base = ".".join(up + ([ch.module] if ch.module else []))
                yield base
                yield from (f"{base}.{a.name}" for a in ch.names)
            yield from walk(ch)

    yield from walk(ast.parse(path.read_text(encoding="utf-8")))


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph = {}
    for m, p in mods.items():
        deps = set()
        for name in _imports(m, p):
            while name and name not in mods:
                name = name.rpartition(".")[0]
            # a package's __init__ importing its own submodules is not a dependency back
            if name and name != m and not (p.name == "__init__.py" and name.startswith(m + ".")):
                deps.add(name)
        graph[m] = deps
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in graph:
        if v not in index:
            strong(v)
    return out


def test_no_import_cycle_between_modules():
    graph = _graph()
    assert len(graph) > 50
    assert _cycles(graph) == []


def test_the_cycle_check_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def _command_line_module(mod: str) -> bool:
    """rtctl's CLI (cli.py, commands/), its benchmarks (python -m rtctl.bench.X) and
    a plant package's cli.py are the only modules that parse a command line."""
    parts = mod.split(".")
    if parts[0] == "rtctl":
        return len(parts) > 1 and parts[1] in ("cli", "commands", "bench")
    return parts[-1] == "cli"


NOT_YET: set = set()


def test_argparse_only_in_command_line_modules():
    bad = [m for m, p in _modules().items()
           if not _command_line_module(m) and m not in NOT_YET and "argparse" in set(_imports(m, p))]
    assert bad == []


def test_no_benchmark_main_in_a_library_module():
    """A benchmark is a module of rtctl.bench (or a plant's bench.py)."""
    bad = [m for m in _modules() if m.split(".")[0] == "rtctl" and m.rpartition(".")[2].endswith("bench")
           and not _command_line_module(m)]
    assert bad == []
