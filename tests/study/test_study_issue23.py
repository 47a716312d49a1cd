"""Defects a new rig owner hit in compare and tune (#23)."""

import json

import pytest

from rtctl.cli import main
from rtctl.core.registry import CONTROLLERS
from rtctl.study import TUNED, tuned_name

SCEN = '''
[[scenario]]
name = "o1"
duration_s = 0.4
rate_hz = 500.0
faults = "none"
'''


@pytest.fixture
def scen(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    return f


def test_an_alias_of_hiftc_tuned_is_judged_as_hiftc_tuned(scen, tmp_path, capsys):
    assert CONTROLLERS.canonical("hiftc") == TUNED and CONTROLLERS.canonical("pdc") == "pdc"
    assert tuned_name(("pdc", "hiftc")) == "hiftc" and tuned_name(("pdc",)) is None
    out = tmp_path / "out"
    main(["compare", "--scenario", str(scen), "--controllers", "hiftc", "--jobs", "1",
          "--out", str(out), "--figures", "off"])
    assert "was not run" not in capsys.readouterr().err
    data = json.loads((out / "table.json").read_text())
    row = data["results"][0]
    assert data["tuned_all_pass"] is row["pass"]
