"""docs/writing-a-controller.md, followed once: the controller of
example_controller.py, added with its one module and the one registration line
below, runs through the standard `rtctl.run.runner.run` and its two declared
signals reach the record (with units), the viewer's layout and the status row."""

from __future__ import annotations

from importlib.metadata import EntryPoint

import numpy as np
import pyarrow.parquet as pq
import pytest

from rtctl.run.builder import build
from rtctl.run.config import load_run_config
from rtctl.control.factories import create_controller
import rtctl.core.registry as registry
from rtctl.core.registry import CONTROLLERS
from rtctl.core.signals import Signal
from rtctl.core.errors import ConfigError
from rtctl.rig import load_rig
from rtctl.run.runner import run
from rtctl.telemetry.layout import series_for
from tests.guides.example_controller import PIDAntiWindup

NAME = "pid-aw"


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    monkeypatch.setattr(CONTROLLERS, "entries", dict(CONTROLLERS.entries))   # undone after the test
    # step 5 of the guide: the one registration line
    CONTROLLERS.register(NAME, "tests.guides.example_controller:create", help="PD + integral, anti-windup")


def config(**over):
    o = {"controller.name": NAME, "run.pace": "lockstep", "run.duration_s": 3.0, "telemetry.enabled": False}
    o.update(over)
    return load_run_config("paper-sim", o)


def test_runs_and_records_its_signals_with_units(tmp_path):
    r = run(config(**{"controller.params.ki": 4.0}), record_dir=tmp_path)
    assert r.ok, r.summary["stop_detail"]
    assert r.summary["controller"] == NAME
    assert r.summary["final_command_nm"] == 0.0
    schema = pq.read_schema(r.run_dir / "ticks.parquet")
    assert schema.field("pid_e_int").metadata[b"unit"] == b"rad s"
    assert schema.field("pid_u_i").metadata[b"unit"] == b"N m"
    e_int, u_i = r.col("pid_e_int"), r.col("pid_u_i")
    assert np.all(np.isfinite(e_int)) and np.any(e_int != 0.0)
    assert np.array_equal(u_i, np.clip(-4.0 * e_int, -0.2, 0.2))       # what the law says, tick by tick


def test_anti_windup_holds_the_integral_while_clipped():
    # a torque limit the PD part exceeds: the supervisor clips, the integral must not wind up
    r = run(config(**{"safety.torque_limit_nm": 0.05, "actuator.faults": "none",
                      "actuator.hysteresis": False}), record_dir=None, telemetry=None)
    assert r.ok, r.summary["stop_detail"]
    c = r.columns
    clipped = (c["tau"] != c["tau_cmd"]) | (c["saturated"] != 0.0)
    assert clipped[:-1].any()
    held = clipped[:-1]                                        # fb of tick k is tick k-1's clip
    assert np.array_equal(c["pid_e_int"][1:][held], c["pid_e_int"][:-1][held])
    assert not np.array_equal(c["pid_e_int"][1:][~held], c["pid_e_int"][:-1][~held])


def test_its_signals_reach_the_viewer_layout_and_the_status_row():
    r = run(config(**{"run.duration_s": 0.2}), record_dir=None, telemetry=None)
    layout = build(config()).layout
    assert layout.units["pid_e_int"] == "rad s" and layout.units["pid_u_i"] == "N m"
    declared = {s.name: [s.plot, s.label] for s in layout.signals if s.plot}
    groups = dict(series_for(layout.names, declared))
    assert [s.column for _, s in groups["/pid"]] == ["pid_e_int", "pid_u_i"]
    row = layout.view(r.ticks[-1])                              # what the status line reads
    assert row.get("pid_u_i") == r.col("pid_u_i")[-1]


@pytest.mark.parametrize("params, words", [
    ({"kp": -1.0}, "controller.params.kp = -1.0 is out of range"),
    ({"k_p": 1.0}, "unknown key controller.params.k_p"),
    ({"ki": "high"}, "controller.params.ki = 'high' has the wrong type"),
    ({"i_limit_nm": 0.0}, "controller.params.i_limit_nm = 0.0 is out of range"),
])
def test_bad_params_are_one_line_config_errors(params, words):
    with pytest.raises(ConfigError) as e:
        create_controller(NAME, params)
    assert words in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError):                           # the same through a run config
        run(config(**{f"controller.params.{k}": v for k, v in params.items()}), record_dir=None, telemetry=None)


def test_unregistered_it_is_an_unknown_controller(monkeypatch):
    monkeypatch.setattr(CONTROLLERS, "entries", {k: v for k, v in CONTROLLERS.entries.items() if k != NAME})
    with pytest.raises(ConfigError, match="unknown controller 'pid-aw'"):
        create_controller(NAME)


def test_a_third_party_package_registers_it_by_entry_point(monkeypatch):
    # what `[project.entry-points."rtctl.controllers"] pid-aw = "..."` in its pyproject gives
    monkeypatch.setattr(CONTROLLERS, "entries", {k: v for k, v in CONTROLLERS.entries.items() if k != NAME})
    ep = EntryPoint(NAME, "tests.guides.example_controller:create", "rtctl.controllers")
    monkeypatch.setattr(registry, "installed_entry_points",
                        lambda group: {NAME: ep} if group == "rtctl.controllers" else {})
    assert NAME in CONTROLLERS.names()
    assert create_controller(NAME, {"ki": 1.0}).gains.ki == 1.0


def test_the_factory_gets_the_runs_rig(monkeypatch):
    seen = []
    CONTROLLERS.register("rig-probe", lambda params, rig=None: seen.append(rig) or create_controller(NAME))
    build(load_run_config("rotflex", {"controller.name": "rig-probe", "telemetry.enabled": False}))
    assert seen[0] == load_rig("rotflex")


def test_a_signal_name_another_block_declares_is_a_one_line_config_error(monkeypatch):
    monkeypatch.setattr(PIDAntiWindup, "signals", (Signal("theta", "rad", "a clash"),))
    with pytest.raises(ConfigError, match="record column 'theta' is declared by both .* and controller pid-aw"):
        build(config())
