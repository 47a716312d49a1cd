"""The one registry: lazy "module:attribute" entries, aliases, compare defaults and
colours, help texts derived from it, third-party plants through entry points."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rtctl.core import registry
from rtctl.core.registry import CONTROLLERS, ESTIMATORS, FAULTS, PLANTS, Entry, Registry
from rtctl.core.errors import ConfigError, PlantError


def test_built_in_names_in_order():
    assert CONTROLLERS.names() == ["hiftc-paper", "hiftc-tuned", "hiftc", "bc", "pdc", "excite"]
    assert ESTIMATORS.names() == ["filters", "kalman"]
    assert PLANTS.names()[:3] == ["sim", "quanser", "serial"]
    assert "paper" in FAULTS


def test_compare_defaults_and_colours_come_from_the_registrations():
    from rtctl.study.figures import COLORS
    from rtctl.study.study import CONTROLLERS as STUDY_DEFAULTS
    # the order is the study's run order and its table's: what 122927c had
    assert STUDY_DEFAULTS == ("hiftc-paper", "hiftc-tuned", "bc", "pdc")
    assert COLORS == {"hiftc-tuned": "tab:blue", "hiftc-paper": "tab:orange", "bc": "tab:green", "pdc": "0.25"}


def test_alias_is_marked_and_shares_the_target():
    e = CONTROLLERS.entries["hiftc"]
    assert e.alias_of == "hiftc-tuned" and e.target == CONTROLLERS.entries["hiftc-tuned"].target
    assert "hiftc (= hiftc-tuned)" in CONTROLLERS.help_text()


def test_help_texts_are_derived(capsys):
    from rtctl.cli.main import build_parser
    parser = build_parser()
    with pytest.raises(SystemExit):
        parser.parse_args(["run", "--help"])
    out = capsys.readouterr().out.replace("\n", " ")
    out = " ".join(out.split())
    assert "hiftc (= hiftc-tuned)" in out and "sim, quanser, serial" in out


def test_registering_a_string_imports_nothing():
    r = Registry("widget")
    r.register("w", "no_such_package_for_rtctl.widgets:make", help="a widget")
    assert "no_such_package_for_rtctl" not in sys.modules
    with pytest.raises(ConfigError, match="not available in this build") as e:
        r.load("w")
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="unknown widget 'x'; use one of w"):
        r.load("x")


def test_a_target_must_name_module_and_attribute():
    with pytest.raises(ValueError):
        Registry("widget").register("w", "just_a_module")


def test_create_controller_forwards_rig(monkeypatch):
    from rtctl.control.factories import create_controller
    seen = {}

    def factory(params, rig=None):
        seen.update(params=params, rig=rig)
        return CONTROLLERS.load("pdc")(params)

    monkeypatch.setitem(CONTROLLERS.entries, "test-ctrl", Entry("test-ctrl", factory))
    rig = object()
    create_controller("test-ctrl", {"kp": 1.0}, rig=rig)
    assert seen == {"params": {"kp": 1.0}, "rig": rig}


def test_rtctl_imports_no_plant_package_until_a_plant_is_created():
    code = ("import sys, rtctl.run.runner, rtctl.study.study, rtctl.core.registry as r\n"
            "assert not {'sim_backend', 'drivers'} & {m.split('.')[0] for m in sys.modules}, 'early'\n"
            "r.create_plant('sim', {})\n"
            "assert 'sim_backend.plant' in sys.modules\n")
    subprocess.run([sys.executable, "-c", code], check=True)


class _EntryPoint:
    name = "third-party-rig"

    def __init__(self, factory):
        self.factory = factory

    def load(self):
        return self.factory


def test_a_third_party_plant_registers_through_its_entry_point(monkeypatch):
    made = []
    ep = _EntryPoint(lambda config: made.append(config) or "plant")
    real = registry.installed_entry_points
    monkeypatch.setattr(registry, "installed_entry_points",
                        lambda group: {ep.name: ep} if group == "rtctl.plants" else real(group))
    assert "third-party-rig" in registry.plant_names()
    assert registry.create_plant("third-party-rig", {"port": "x"}) == "plant" and made == [{"port": "x"}]


def test_unknown_plant_and_unloadable_plant_are_one_line(monkeypatch):
    with pytest.raises(ConfigError, match="unknown plant 'nope'"):
        registry.create_plant("nope")
    monkeypatch.setitem(PLANTS.entries, "broken", Entry("broken", "no_such_package_for_rtctl.plant:create_plant"))
    with pytest.raises(PlantError, match="plant 'broken' cannot be loaded"):
        registry.create_plant("broken")
