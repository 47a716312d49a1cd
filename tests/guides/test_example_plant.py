"""docs/writing-a-plant.md, followed once: the plant of example_plant.py, added
with its one module and the one registration line below, driven by the standard
loop (`rtctl.run.runner.run`, the pdc controller): the safety contract on every way
out, its declared sensors, and its record."""

from __future__ import annotations

import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from rtctl.run.config import load_run_config
from rtctl.control.factories import create_controller
from rtctl.core.registry import PLANTS, create_plant
from rtctl.core.errors import ConfigError
from rtctl.run.runner import run

NAME = "rigid-hub"
RATE = 1000.0


@pytest.fixture(autouse=True)
def registered(monkeypatch):
    monkeypatch.setattr(PLANTS, "entries", dict(PLANTS.entries))            # undone after the test
    # step 8 of the guide: the one registration line
    PLANTS.register(NAME, "tests.guides.example_plant:create_plant", help="a rigid hub on the rig's motor")


def config(**over):
    o = {"plant.name": NAME, "controller.name": "pdc", "run.pace": "lockstep", "run.duration_s": 2.0,
         "telemetry.enabled": False, "actuator.faults": "none", "actuator.hysteresis": False}
    o.update(over)
    return load_run_config("paper-sim", o)


class Spy:
    """The plant, with its writes and safe_stop calls counted (instance attributes: the loop
    looks them up on the object, so nothing in the plant's module changes)."""

    def __init__(self, **plant_keys):
        self.plant = p = create_plant(NAME, plant_keys)
        self.writes, self.stops = [], 0
        write, stop = p.write, p.safe_stop

        def spy_write(tau):
            self.writes.append(tau)
            return write(tau)

        def spy_stop():
            self.stops += 1
            stop()

        p.write, p.safe_stop = spy_write, spy_stop

    def assert_stopped(self):
        assert self.stops >= 1                            # safe_stop ran (the loop's finally, then close())
        assert self.writes[-1] == 0.0                     # the last command was zero
        a = self.plant._a
        assert (a.torque_nm, a.volts, a.enabled) == (0.0, 0.0, False)
        assert self.plant.write(0.3).torque_nm == 0.0     # and stays zero after the stop


def test_normal_end_records_the_declared_sensors(tmp_path):
    spy = Spy()
    r = run(config(), record_dir=tmp_path, plant=spy.plant)
    assert r.ok, r.summary["stop_detail"]
    assert r.summary["final_command_nm"] == 0.0
    spy.assert_stopped()
    assert r.summary["plant"]["sensors"] == ["theta", "current_a", "true_theta"]
    schema = pq.read_schema(r.run_dir / "ticks.parquet")
    assert schema.field("current_a").metadata[b"unit"] == b"A"             # a declared optional sensor
    assert "theta_dot_tach" not in schema.names and "true_zpp0" not in schema.names   # undeclared ones
    c = r.columns
    assert len(c["t"]) == int(2.0 * RATE) + 1 and np.all(np.diff(c["tick"]) == 1)
    assert np.all(np.isnan(c["strain_v"])) and np.all(np.isnan(c["true_z_tip"]))   # absent: NaN
    q = 2.0 * math.pi / 4096                                               # rotflex's encoder
    assert np.allclose(c["theta_meas"] / q, np.round(c["theta_meas"] / q), rtol=0, atol=1e-6)
    assert np.all(np.abs(c["theta_meas"] - c["true_theta"]) <= q)
    assert abs(c["true_theta"][-1] - math.pi / 12) < 0.01                  # pdc brought it to θ_d
    assert np.all(np.abs(c["volts"]) <= 10.0)


def test_exception_inside_a_tick_stops_safely(tmp_path):
    spy = Spy()
    ctrl = create_controller("pdc")
    step = ctrl.step

    def failing_step(x, t, dt, fb):
        if t >= 0.5:
            raise RuntimeError("controller bug")
        return step(x, t, dt, fb)

    ctrl.step = failing_step
    with pytest.raises(RuntimeError, match="controller bug"):
        run(config(), record_dir=tmp_path, plant=spy.plant, controller=ctrl)
    spy.assert_stopped()
    (run_dir,) = tmp_path.iterdir()
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["stop_reason"] == "error: RuntimeError" and summary["final_command_nm"] == 0.0
    assert summary["ticks"] == int(0.5 * RATE)                            # every tick before it recorded


def test_safety_trip_stops_safely():
    spy = Spy(initial_theta=2.0)                          # beyond safety.theta_max = pi/2
    r = run(config(), record_dir=None, telemetry=None, plant=spy.plant)
    assert r.stop_reason == "theta_limit"
    assert r.summary["final_command_nm"] == 0.0
    spy.assert_stopped()


def test_realtime_pacing():
    spy = Spy()
    r = run(config(**{"run.pace": "realtime", "run.duration_s": 0.3}), record_dir=None, telemetry=None,
            plant=spy.plant, realtime_tuning=False)
    assert r.ok, r.summary["stop_detail"]
    spy.assert_stopped()
    assert r.summary["plant"]["pacing"] == "realtime"


def test_bad_plant_keys_and_pacing_are_one_line_errors():
    with pytest.raises(ConfigError, match=r"^unknown key plant\.rigg; allowed keys: initial_theta, rig$"):
        create_plant(NAME, {"rigg": "rotflex"})
    with pytest.raises(ConfigError, match="run.pace = 'hardware': plant 'rigid-hub' does not support hardware"):
        run(config(**{"run.pace": "hardware"}), record_dir=None, telemetry=None)
