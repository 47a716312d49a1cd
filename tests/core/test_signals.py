"""Declared signals → the record row (rtctl.core.signals, rtctl.run.record.record_layout)."""

import math
import struct

import numpy as np
import pyarrow.parquet as pq
import pytest

from rtctl.run.config import load_run_config
from rtctl.control.pdc import PDC
from rtctl.core.signals import Block, RowLayout, Signal, row_writer
from rtctl.core.errors import ConfigError
from rtctl.estimation.estimator import Estimator
from rtctl.run.record import COLUMNS
from rtctl.run.runner import run


class _Obj:
    def __init__(self):
        self.a, self.flag = 1.5, True


class _Buffered:
    signals = (Signal("p", "1"), Signal("q", "1"))

    def signal_values(self):
        return [3.0, 4.0]


def test_the_writer_reads_arguments_sources_attributes_and_signal_values():
    obj = _Obj()
    layout = RowLayout([Block("loop", (Signal("k", "1"),), args=True),
                        Block("data", (Signal("x_a", "1", attr="a"),), source="d"),
                        Block("block", (Signal("a", "1"), Signal("flag", "1 (flag)")), obj=obj),
                        Block("kernel", _Buffered.signals, obj=_Buffered())])
    buf = bytearray(8 * layout.n)
    row_writer(layout, ("k", "d"))(buf, 0, 7, obj)
    assert layout.names == ("k", "x_a", "a", "flag", "p", "q")
    assert struct.unpack(f"={layout.n}d", buf) == (7.0, 1.5, 1.5, 1.0, 3.0, 4.0)
    assert layout.view(list(struct.unpack(f"={layout.n}d", buf))).get("flag") == 1.0
    assert math.isnan(layout.view([0.0] * layout.n).get("absent"))


def test_one_meaning_per_name():
    with pytest.raises(ValueError, match="'bias' is declared by both"):
        RowLayout([Block("faults", (Signal("bias", "N m"),), obj=None),
                   Block("estimator", (Signal("bias", "N m"),), obj=None)])


class TwoInternals(PDC):
    """A controller with two internal signals: declared here, nowhere else."""

    name = "pdc-two"
    signals = (Signal("p_term", "N m", "proportional part"), Signal("d_term", "N m", "derivative part"))

    def reset(self):
        self.p_term = self.d_term = 0.0

    def step(self, x, t, dt, fb):
        g = self.gains
        self.p_term = -g.kp * (x.theta - x.theta_d)
        self.d_term = -g.kd * x.theta_dot
        return self.d_term + self.p_term


def test_a_controllers_declared_internals_reach_the_record(tmp_path):
    cfg = load_run_config("paper-sim", {"run.pace": "lockstep", "run.duration_s": 0.5, "telemetry.enabled": False})
    res = run(cfg, controller=TwoInternals(), record_dir=tmp_path)
    assert {"p_term", "d_term"} <= set(res.names) and set(COLUMNS[:17]) <= set(res.names)
    c = res.columns
    assert (c["p_term"] + c["d_term"] == c["v_cmd"]).all()
    units = {f.name: f.metadata[b"unit"].decode() for f in pq.read_schema(res.run_dir / "ticks.parquet")}
    assert units["p_term"] == units["d_term"] == "N m"


def test_theta_d_is_the_set_point_and_theta_ref_what_the_tuned_controller_tracks():
    cfg = load_run_config("paper-sim", {"run.pace": "lockstep", "run.duration_s": 1.0, "telemetry.enabled": False,
                                        "plant.initial_tip_m": 0.0})
    c = run(cfg, record_dir=None).columns
    assert (c["theta_d"] == cfg.run.theta_d).all()
    ref = c["theta_ref"]                    # min-jerk from the first sample's θ to θ_d over 0.5 s
    assert ref[0] == c["theta"][0] and ref[-1] == pytest.approx(cfg.run.theta_d, abs=1e-12)
    assert 0.0 < ref[250] < cfg.run.theta_d and np.all(np.diff(ref) >= -1e-15)


def test_the_builder_checks_the_sensors_the_estimator_needs(monkeypatch):
    monkeypatch.setattr(Estimator, "required_sensors", ("theta", "theta_aux"))
    cfg = load_run_config("paper-sim", {"run.pace": "lockstep", "run.duration_s": 0.1, "telemetry.enabled": False})
    with pytest.raises(ConfigError, match="needs the sensor.s. theta_aux, which plant 'sim' does not have"):
        run(cfg, record_dir=None)
