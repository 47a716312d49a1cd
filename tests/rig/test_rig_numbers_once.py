"""Each physical number of a rig exists once in the source: its rig file.

The link's length, mass and hub inertia of every shipped rig are looked for
in the code (number tokens of every module under rtctl/, sim_backend/,
drivers/; comments and docstrings may quote them) and in the values of every
TOML file under rtctl/presets, rtctl/rig/rigs and drivers/ (comments may
quote them).  Each is found only in the rig files that state it, plus the two
named exceptions below.
"""

import io
import tokenize
import tomllib
from pathlib import Path

import pytest

from rtctl.rig import RIG_DIR, load_rig, rig_names

ROOT = Path(__file__).resolve().parents[2]

# (file, dotted key): a number equal to a rig's that is deliberately not the rig's.
EXCEPTIONS = {
    # the controller's model as it was when the QUBE gains were tuned against fake-qube3's hub
    ("rtctl/presets/configs/qube-servo3.toml", "controller.params.I_nom"),
    # the QUBE test double's hidden truth: a heavier hub than the rig file's
    ("drivers/quanser/profiles/fake-qube3.toml", "fake.sim.I"),
}


def _rig_numbers() -> dict[float, str]:
    out = {}
    for name in rig_names():
        link = load_rig(name).link
        for what, v in (("L", link.L), ("mass", link.mass), ("I", link.I)):
            out.setdefault(v, f"{name} {what}")
    # the mass as its source states it (rho is stored, m = rho L may round)
    out.setdefault(0.065, "rotflex mass")
    return out


NUMBERS = _rig_numbers()


def _py_hits(path: Path):
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text("utf-8")).readline):
        if tok.type == tokenize.NUMBER:
            try:
                v = float(tok.string.replace("_", ""))
            except ValueError:
                continue
            if v in NUMBERS:
                yield f"line {tok.start[0]}: {tok.string}", v


def _toml_values(node, prefix=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _toml_values(v, f"{prefix}.{k}" if prefix else k)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _toml_values(v, f"{prefix}[{i}]")
    elif isinstance(node, float) and not isinstance(node, bool):
        yield prefix, node


def _stated_by_rig_file(path: Path) -> set:
    """The numbers a rig file states itself (not inherited through extends)."""
    data = tomllib.loads(path.read_text("utf-8"))
    link = data.get("link", {})
    return {v for k, v in link.items() if k in ("L", "I") and isinstance(v, float)}


def test_rig_numbers_live_only_in_their_rig_files():
    hits = []
    for top in ("rtctl", "sim_backend", "drivers"):
        for path in sorted((ROOT / top).rglob("*.py")):
            for where, v in _py_hits(path):
                hits.append(f"{path.relative_to(ROOT)} {where} ({NUMBERS[v]})")
    tomls = [*(ROOT / "rtctl" / "presets").rglob("*.toml"), *RIG_DIR.glob("*.toml"),
             *(ROOT / "drivers").rglob("*.toml")]
    for path in sorted(set(tomls)):
        rel = path.relative_to(ROOT).as_posix()
        allowed = _stated_by_rig_file(path) if path.parent == RIG_DIR else set()
        for key, v in _toml_values(tomllib.loads(path.read_text("utf-8"))):
            if v in NUMBERS and v not in allowed and (rel, key) not in EXCEPTIONS:
                hits.append(f"{rel} {key} = {v!r} ({NUMBERS[v]})")
    assert not hits, "rig numbers outside their rig files:\n" + "\n".join(hits)


def test_the_search_finds_what_it_looks_for(tmp_path):
    """The token scan sees a literal in code in any spelling, and not in a comment."""
    p = tmp_path / "m.py"
    p.write_text('"""L = 0.419"""\nL = 0.419  # 0.0038\nI = 2.1e-3\nJ = 0.0021\n', "utf-8")
    assert [w for w, _ in _py_hits(p)] == ["line 2: 0.419", "line 3: 2.1e-3", "line 4: 0.0021"]


@pytest.mark.parametrize("name", ["paper", "rotflex"])
def test_each_shipped_link_number_is_in_its_rig_file(name):
    stated = _stated_by_rig_file(RIG_DIR / f"{name}.toml")
    link = load_rig(name).link
    assert {link.L, link.I} <= stated
