"""Actuator-path state: the per-tick fast path equals the dict path; long
Bouc–Wen input steps cost a bounded number of sub-steps and stay accurate."""

import math

import pytest

import rtctl.actuator.hysteresis as hyst
from rtctl.actuator.base import PATH_STATE_NAMES, ActuatorPath, ActuatorWrapper
from rtctl.actuator.build import build_actuator_path
from rtctl.actuator.hysteresis import BoucWenParams, advance_input_domain


def _dict_values(path):
    d = {}
    path.state(d)
    return [float(d.get(k, math.nan)) for k in PATH_STATE_NAMES]


def _same(a, b):
    return all((x == y) or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b))


@pytest.mark.parametrize("hyst_on, faults", [(True, "paper"), (True, None), (False, "paper"), (False, None)])
def test_fast_state_values_equal_the_dict_path(hyst_on, faults):
    path = build_actuator_path(BoucWenParams() if hyst_on else None, faults)
    out = [0.0] * len(PATH_STATE_NAMES)
    for k in range(2500):                     # through fault windows opening and closing
        t = k * 1e-3
        path.apply(2.0 * math.sin(7.0 * t), t, 1e-3)
        path.state_values(out)
        assert _same(out, _dict_values(path))
    assert path._fast_values is True


def test_a_wrapper_with_only_state_falls_back_to_the_dict():
    class Custom(ActuatorWrapper):
        def state(self, out):
            self.inner.state(out)
            out["bias"] = 0.25

    path = Custom(build_actuator_path(BoucWenParams(), None))
    path.apply(0.3, 0.0, 1e-3)
    out = [0.0] * len(PATH_STATE_NAMES)
    path.state_values(out)
    assert out[3] == 0.25 and out[0] == path.inner.zeta and math.isnan(out[2])
    assert path._fast_values is False
    ident = ActuatorPath()
    ident.state_values(out)
    assert all(math.isnan(x) for x in out)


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
