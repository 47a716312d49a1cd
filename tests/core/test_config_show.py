"""`rtctl config show`: the resolved run config as TOML, with where each value came from."""

from __future__ import annotations

import re
import tomllib

from rtctl.cli.main import main as cli
from rtctl.run.config import load_run_config


def show(capsys, *argv) -> str:
    assert cli(["config", "show", *argv]) == 0
    return capsys.readouterr().out


def comment_of(text: str, table: str, key: str) -> str:
    """The provenance comment after `key = ...` in `[table]` ("" = the top level)."""
    current = ""
    for line in text.splitlines():
        m = re.match(r"^\[(.+)\]$", line)
        if m:
            current = m.group(1)
        elif current == table and re.match(rf"^#? ?{re.escape(key)}\s*=", line):
            return line.rsplit("#", 1)[1].strip()
    raise AssertionError(f"{table}.{key} not shown")


def test_show_says_where_each_value_came_from(capsys, tmp_path):
    site = tmp_path / "site.toml"
    site.write_text('extends = "rotflex"\n[run]\nduration_s = 3.0\n[plant]\nEI = 0.2\n')
    text = show(capsys, str(site), "--set", "run.rate_hz=500", "--set", "controller.params.beta2=90")
    assert comment_of(text, "run", "duration_s") == f"file {site}"
    assert comment_of(text, "plant", "EI") == f"file {site}"
    assert comment_of(text, "run", "rate_hz") == "override"
    assert comment_of(text, "controller.params", "beta2") == "override"
    assert comment_of(text, "controller.params", "alpha") == "preset rotflex"      # the preset's gains
    assert comment_of(text, "actuator", "faults") == "preset paper-sim"            # what rotflex extends
    assert comment_of(text, "controller.params", "L_nom") == "rig rotflex"         # with_rig filled it
    assert comment_of(text, "run", "theta_d") == "default"


def test_show_is_toml_that_loads_back_to_the_same_config(capsys, tmp_path):
    text = show(capsys, "rotflex", "--set", "run.duration_s=2")
    data = tomllib.loads(text)
    assert data["run"]["duration_s"] == 2.0 and data["rig"] == "rotflex"
    path = tmp_path / "shown.toml"
    path.write_text(text)
    want = load_run_config("rotflex", {"run.duration_s": 2.0}).to_dict()
    got = load_run_config(str(path)).to_dict()
    want.pop("source")
    got.pop("source")
    assert got == want


def test_show_operator_errors_are_one_line(capsys):
    assert cli(["config", "show", "no-such-preset"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error:") and "unknown preset" in err and "Traceback" not in err
    assert cli(["config", "show", "rotflex", "--set", "run.rate_hz"]) == 2
    assert "is not KEY=VALUE" in capsys.readouterr().err
