"""The import graph: the layers of rtctl/ and their one-way dependencies (issue #19,
step 4), no cycle between packages or modules, argparse only on the command line.

    core <- rig <- (estimation, control, actuation, safety, telemetry) <- loop <- run
         <- study <- bench <- cli

A module may import its own package and any layer below its own, never one above
(module-level imports and function-local ones alike: a local import hides a
dependency, it does not remove it). The five block layers do not import one
another, except as ALLOWED_PEERS says; telemetry depends only on core. The
plants (sim_backend/, drivers/) import only rtctl.core, rtctl.rig and
rtctl.actuation; their tools (bench.py, the identification over the rig model,
the importer, the model commands, the emulator) may also use the run layer, as a
script using rtctl would, and their command line (cli.py) is part of rtctl's CLI. rtctl never imports drivers/ or sim_backend/: the built-in
plants are "module:create_plant" strings in rtctl.core.registry, imported by
importlib when a run creates one (data, not an import). No two packages import
each other, even through others.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

import rtctl

REPO = Path(rtctl.__file__).resolve().parent.parent
LAYERS = {"core": 0, "rig": 1,
          "estimation": 2, "control": 2, "actuation": 2, "safety": 2, "telemetry": 2,
          "loop": 3, "run": 4, "study": 5, "bench": 6, "cli": 7}
BLOCKS = {name for name, rank in LAYERS.items() if rank == 2}
# Block layers that may use another block layer: HIFTC's inverse (9) steps the same
# Bouc-Wen model (5)-(7) as the actuator path (control.hiftc_kernel -> actuation.hysteresis).
ALLOWED_PEERS = {("control", "actuation")}
ONLY_CORE = {"telemetry"}
PLANT_LAYERS = {"core", "rig", "actuation"}
PLANT_TOOL_LAYERS = PLANT_LAYERS | {"estimation", "control", "safety", "telemetry", "loop", "run"}
PLANT_TOOLS = {"bench", "identify", "replay", "emulator", "importer"}
# A plant package's command line (its cli.py, the `rtctl model` commands, and the identification check that runs
# `rtctl identify` in process) is part of rtctl's CLI layer: it may use all of rtctl.
PLANT_CLI = {"cli", "identify_check", "commands", "export"}
PLANTS = ("sim_backend", "drivers")
# rtctl/__init__.py (the BLAS thread setting, __version__) sits under everything;
# rtctl/__main__.py (`python -m rtctl`) is the command line.
TOP_MODULES = {"rtctl": "core", "rtctl.__main__": "cli"}
# Imports that still point the wrong way, each with what removes it. The tests fail on
# any other, and on an entry here that is gone (delete it then).
KNOWN: dict = {}


def _modules(pkg: str) -> dict[str, Path]:
    out = {}
    for p in sorted((REPO / pkg).rglob("*.py")):
        parts = list(p.relative_to(REPO).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def _is_main_guard(node) -> bool:
    return (isinstance(node, ast.If) and isinstance(node.test, ast.Compare)
            and isinstance(node.test.left, ast.Name) and node.test.left.id == "__name__")


def imports(mod: str, path: Path) -> list[tuple[str, int, bool]]:
    """(imported module or name, line, function-local) of every import statement.

    What runs only under `if __name__ == "__main__"` is an entry point, not a
    dependency; `if TYPE_CHECKING:` imports are annotations only."""
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    out = []

    def walk(node, local):
        for ch in ast.iter_child_nodes(node):
            if _is_main_guard(ch) or (isinstance(ch, ast.If) and "TYPE_CHECKING" in ast.unparse(ch.test)):
                continue
            inner = local or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(ch, ast.Import):
                out.extend((a.name, ch.lineno, inner) for a in ch.names)
            elif isinstance(ch, ast.ImportFrom):
                base = ch.module or ""
                if ch.level:
                    up = pkg.split(".")[:len(pkg.split(".")) - ch.level + 1]
                    base = ".".join(up + ([ch.module] if ch.module else []))
                out.append((base, ch.lineno, inner))
                out.extend((f"{base}.{a.name}", ch.lineno, inner) for a in ch.names)
            elif (isinstance(ch, ast.Call) and getattr(ch.func, "attr", getattr(ch.func, "id", ""))
                  in ("import_module", "__import__") and ch.args and isinstance(ch.args[0], ast.Constant)):
                out.append((str(ch.args[0].value), ch.lineno, True))     # a literal name is an import
            walk(ch, inner)

    walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)), False)
    return out


def layer_of(mod: str) -> str | None:
    """The rtctl layer of a module name (`rtctl.run.config` -> "run"), else None."""
    if mod in TOP_MODULES:
        return TOP_MODULES[mod]
    parts = mod.split(".")
    return parts[1] if parts[0] == "rtctl" and len(parts) > 1 and parts[1] in LAYERS else None


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


RTCTL = _modules("rtctl")


def test_every_rtctl_module_is_in_a_layer():
    assert len(RTCTL) > 50
    assert [m for m in RTCTL if layer_of(m) is None] == []


def test_each_layer_package_says_what_it_is():
    for name in LAYERS:
        init = REPO / "rtctl" / name / "__init__.py"
        assert init.is_file(), init
        assert ast.get_docstring(ast.parse(init.read_text(encoding="utf-8"))), f"{init} has no docstring"


def _violation(src: str, dst: str) -> str | None:
    a, b = layer_of(src), layer_of(dst)
    if a is None or b is None or a == b:
        return None
    if src in TOP_MODULES and a == "core" and b != "core":
        return "rtctl/__init__.py imports a layer"
    if a in ONLY_CORE and b != "core":
        return f"{a} may import only core"
    if LAYERS[b] > LAYERS[a]:
        return f"{a} imports {b}, a layer above it"
    if LAYERS[b] == LAYERS[a] and (a, b) not in ALLOWED_PEERS:
        return f"{a} imports its peer {b}"
    return None


def _rtctl_violations() -> dict[tuple[str, str], str]:
    bad = {}
    for mod, path in RTCTL.items():
        for name, line, local in imports(mod, path):
            if name.split(".")[0] in PLANTS:
                bad[mod, name] = f"{path.relative_to(REPO)}:{line}: imports {name} (rtctl never imports a plant)"
                continue
            dst = _resolve(name, RTCTL)
            why = dst and _violation(mod, dst)
            if why:
                bad.setdefault((mod, dst), f"{path.relative_to(REPO)}:{line}: {why} ({dst}"
                                           f"{', function-local' if local else ''})")
    return bad


def _plant_violations() -> dict[tuple[str, str], str]:
    bad = {}
    for pkg in PLANTS:
        for mod, path in _modules(pkg).items():
            leaf = mod.rpartition(".")[2]
            allowed = (set(LAYERS) if leaf in PLANT_CLI else
                       PLANT_TOOL_LAYERS if leaf in PLANT_TOOLS else PLANT_LAYERS)
            for name, line, local in imports(mod, path):
                if name.split(".")[0] != "rtctl":
                    continue
                dst = _resolve(name, RTCTL)
                layer = layer_of(dst) if dst else None
                if layer not in allowed:
                    bad.setdefault((mod, dst), f"{path.relative_to(REPO)}:{line}: imports {dst} (layer {layer}"
                                               f"{', function-local' if local else ''}); allowed: "
                                               f"{', '.join(sorted(allowed))}")
    return bad


def test_rtctl_imports_point_down_the_layers():
    bad = [msg for key, msg in _rtctl_violations().items() if key not in KNOWN]
    assert bad == [], "\n".join(bad)


def test_plants_import_only_core_rig_and_actuation():
    bad = [msg for key, msg in _plant_violations().items() if key not in KNOWN]
    assert bad == [], "\n".join(bad)


def test_every_known_exception_still_exists():
    gone = set(KNOWN) - set(_rtctl_violations()) - set(_plant_violations())
    assert gone == set(), f"fixed: delete {sorted(gone)} from KNOWN"


def _package_graph() -> dict[str, set[str]]:
    """rtctl's layer packages and the plant packages, and which import which."""
    def package(mod: str) -> str | None:
        if mod.split(".")[0] in PLANTS:
            return ".".join(mod.split(".")[:2]) if mod.count(".") >= 1 else mod
        layer = layer_of(mod)
        return f"rtctl.{layer}" if layer else None

    graph: dict[str, set[str]] = {}
    known = dict(RTCTL)
    for pkg in PLANTS:
        known.update(_modules(pkg))
    for mod, path in known.items():
        src = package(mod)
        for name, _, _ in imports(mod, path):
            dst = _resolve(name, known)
            if (mod, dst) in KNOWN:
                continue
            dst = package(dst) if dst else None
            if src and dst and dst != src:
                graph.setdefault(src, set()).add(dst)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (scipy's csgraph)."""
    nodes = sorted(set(graph) | {w for ws in graph.values() for w in ws})
    at = {v: k for k, v in enumerate(nodes)}
    edges = [(at[v], at[w]) for v, ws in graph.items() for w in ws]
    rows, cols = zip(*edges) if edges else ((), ())
    adj = csr_matrix((np.ones(len(edges)), (rows, cols)), shape=(len(nodes), len(nodes)))
    _, label = connected_components(adj, directed=True, connection="strong")
    groups: dict[int, list[str]] = {}
    for v, c in zip(nodes, label):
        groups.setdefault(int(c), []).append(v)
    return sorted(sorted(g) for g in groups.values() if len(g) > 1)


def test_no_import_cycle_between_packages():
    assert cycles(_package_graph()) == []


@pytest.mark.parametrize("src, dst, why", [
    ("rtctl.core.schema", "rtctl.run.config", "above"),
    ("rtctl.control.hiftc", "rtctl.estimation.kalman", "peer"),
    ("rtctl.telemetry.ring", "rtctl.rig.motor", "only core"),
    ("rtctl.loop.control_loop", "rtctl.study.study", "above"),
])
def test_the_rule_rejects(src, dst, why):
    assert why in _violation(src, dst)


@pytest.mark.parametrize("src, dst", [
    ("rtctl.run.runner", "rtctl.core.errors"), ("rtctl.cli.main", "rtctl.bench.loop"),
    ("rtctl.control.gains", "rtctl.actuation.faults"), ("rtctl.study.study", "rtctl.study.executor"),
])
def test_the_rule_allows(src, dst):
    assert _violation(src, dst) is None


def test_the_cycle_check_sees_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# -- the module graph: no cycle, argparse only on the command line, no bench in the library

def _all_modules() -> dict[str, Path]:
    out = dict(RTCTL)
    for pkg in PLANTS:
        out.update(_modules(pkg))
    return out


def _module_graph() -> dict[str, set[str]]:
    mods = _all_modules()
    graph = {}
    for m, p in mods.items():
        deps = set()
        for name, _, _ in imports(m, p):
            dst = _resolve(name, mods)
            # a package's __init__ importing its own submodules is not a dependency back
            if dst and dst != m and not (p.name == "__init__.py" and dst.startswith(m + ".")):
                deps.add(dst)
        graph[m] = deps
    return graph


def test_no_import_cycle_between_modules():
    graph = _module_graph()
    assert len(graph) > 50
    assert cycles(graph) == []


def _command_line_module(mod: str) -> bool:
    """rtctl's CLI (rtctl.cli), its benchmarks (python -m rtctl.bench.X) and a plant
    package's command line (PLANT_CLI) are the only modules that parse a command line."""
    parts = mod.split(".")
    if parts[0] == "rtctl":
        return len(parts) > 1 and parts[1] in ("cli", "bench")
    return parts[-1] in PLANT_CLI


def test_argparse_only_in_command_line_modules():
    bad = [m for m, p in _all_modules().items()
           if not _command_line_module(m) and "argparse" in {name for name, _, _ in imports(m, p)}]
    assert bad == []


def test_no_benchmark_main_in_a_library_module():
    """A benchmark is a module of rtctl.bench (or a plant's bench.py)."""
    bad = [m for m in RTCTL if m.rpartition(".")[2].endswith("bench") and not _command_line_module(m)]
    assert bad == []
