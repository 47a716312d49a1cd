"""Actuator-path stages: their declared signals reach the record row, innermost
first; long Bouc–Wen input steps cost a bounded number of sub-steps and stay accurate."""

import math
import struct

import pytest

import rtctl.actuation.hysteresis as hyst
from rtctl.actuation.base import ActuatorPath, ActuatorWrapper
from rtctl.actuation.build import build_actuator_path
from rtctl.actuation.hysteresis import BoucWenParams, advance_input_domain
from rtctl.core.signals import Block, RowLayout, Signal, row_writer


def _row(path):
    layout = RowLayout([Block(type(s).__name__, s.signals, obj=s) for s in path.stages()])
    buf = bytearray(8 * layout.n)
    row_writer(layout, ())(buf, 0)
    return layout.names, list(struct.unpack(f"={layout.n}d", buf))


@pytest.mark.parametrize("hyst_on, faults", [(True, "paper"), (True, None), (False, "paper"), (False, None)])
def test_the_row_holds_each_stages_attributes(hyst_on, faults):
    path = build_actuator_path(BoucWenParams() if hyst_on else None, faults)
    want = (("zeta", "u_f") if hyst_on else ()) + (("sigma", "bias", "fault_active") if faults else ())
    for k in range(2500):                     # through fault windows opening and closing
        t = k * 1e-3
        path.apply(2.0 * math.sin(7.0 * t), t, 1e-3)
        names, row = _row(path)
        assert names == want
        got = {s.name: float(getattr(st, s.source_attr)) for st in path.stages() for s in st.signals}
        assert row == [got[n] for n in names]


def test_a_new_stage_declares_its_signal_in_its_own_class():
    class Custom(ActuatorWrapper):
        signals = (Signal("offset_nm", "N m", "a constant offset"),)

        def __init__(self, inner):
            super().__init__(inner)
            self.offset_nm = 0.25

        def apply(self, u, t, dt):
            return self.inner.apply(u, t, dt) + self.offset_nm

    path = Custom(build_actuator_path(BoucWenParams(), None))
    path.apply(0.3, 0.0, 1e-3)
    names, row = _row(path)
    assert names == ("zeta", "u_f", "offset_nm") and row == [path.inner.zeta, path.inner.u_f, 0.25]
    assert _row(ActuatorPath()) == ((), [])


def _fine(z, dx, *p):
    m = int(abs(dx) / 0.0002) + 1
    for _ in range(m):
        z = advance_input_domain(z, dx / m, *p)
    return z


def _py(f):
    """The Python function behind a compiled kernel (itself if not compiled)."""
    return getattr(f, "py_func", f)


def test_long_input_steps_are_bounded_and_accurate(monkeypatch):
    calls = {"n": 0}
    shape = _py(hyst.shape)

    def counting(*a):
        calls["n"] += 1
        return shape(*a)

    # count on the Python path: a compiled kernel has its callees frozen in
    monkeypatch.setattr(hyst, "shape", counting)
    monkeypatch.setattr(hyst, "_rk4", _py(hyst._rk4))
    monkeypatch.setattr(hyst, "_du_log", _py(hyst._du_log))
    step = _py(hyst.advance_input_domain)
    for dx in (1e6, -1e6, 3.0, 0.65):
        calls["n"] = 0
        step(-0.55, dx, 1.0, 0.8, 1.2, 0.32, 0.32)
        assert 4 <= calls["n"] <= 4 * hyst.MAX_SUBSTEPS   # four shape() per RK4 step
    monkeypatch.undo()
    zb = hyst.zeta_bound(1.0, 0.8, 1.2)
    assert advance_input_domain(0.0, 1e6, 1.0, 0.8, 1.2, 1.0, 0.0) == pytest.approx(zb, abs=1e-15)
    assert advance_input_domain(0.2, -1e6, 1.0, 0.8, 1.2, 1.0, 0.0) == pytest.approx(-zb, abs=1e-15)
    # against a 100x finer uniform RK4: the paper's shape, the exact inverse, and n = 1
    for p in ((1.0, 0.8, 1.2, 1.0, 0.0), (1.0, 0.8, 1.2, 0.32, 0.32), (1.0, 0.5, 1.0, 1.0, 0.0),
              (5.0, 4.5, 3.0, 1.0, 0.0)):
        for z0, dx in ((0.0, 2.5), (0.3, -4.0), (-0.4, 1.2), (0.1, 9.0)):
            assert advance_input_domain(z0, dx, *p) == pytest.approx(_fine(z0, dx, *p), abs=2e-6)


def test_n1_long_step_matches_closed_form():
    # n = 1, rising from 0: zeta = (1 - e^{-(beta+chi) v}) / (beta + chi)
    for v in (0.7, 1.5, 3.0, 10.0):
        z = advance_input_domain(0.0, v, 1.0, 0.5, 1.0, 1.0, 0.0)
        assert z == pytest.approx((1 - math.exp(-1.5 * v)) / 1.5, abs=5e-9)
