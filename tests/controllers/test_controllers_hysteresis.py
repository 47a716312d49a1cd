"""Bouc–Wen (5)-(7): hand values, closed forms (n = 1), rate independence, Lemma 2."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from rtctl.actuation.base import ActuatorPath
from rtctl.actuation.hysteresis import (BoucWenParams, HysteresisWrapper, advance_input_domain, shape,
                                        zeta_bound)
from rtctl.core.errors import ConfigError


def test_shape_7_corrected_hand_values():
    # f = 1 - sgn(v_dot) beta |z|^(n-1) z - chi |z|^n, beta=1, chi=0.8, n=1.2
    a = 0.5 ** 1.2  # 0.43527528...
    assert a == pytest.approx(0.4352752816480622, rel=1e-14)
    assert shape(0.5, +1.0, 1.0, 0.8, 1.2) == pytest.approx(1 - 1.8 * a, rel=1e-14)   # 0.216505
    assert shape(0.5, -1.0, 1.0, 0.8, 1.2) == pytest.approx(1 + 0.2 * a, rel=1e-14)   # 1.087055
    assert shape(-0.5, +1.0, 1.0, 0.8, 1.2) == pytest.approx(1 + 0.2 * a, rel=1e-14)
    assert shape(-0.5, -1.0, 1.0, 0.8, 1.2) == pytest.approx(1 - 1.8 * a, rel=1e-14)
    assert shape(0.0, 1.0, 1.0, 0.8, 1.2) == 1.0
    # f vanishes exactly at Lemma 2's bound (the n-th root, not the printed cube root)
    zb = (1 / 1.8) ** (1 / 1.2)
    assert zeta_bound(1.0, 0.8, 1.2) == pytest.approx(zb)
    assert shape(zb, 1.0, 1.0, 0.8, 1.2) == pytest.approx(0.0, abs=1e-14)


def test_uf_is_5_and_loading_branch_matches_closed_form_n1():
    # n = 1, v rising from 0: d zeta/dv = 1 - (beta+chi) zeta -> zeta = (1 - e^{-(b+c) v}) / (b+c)
    p = BoucWenParams(mu1=0.3, mu2=0.7, beta=1.0, chi=0.5, n=1.0)
    hw = HysteresisWrapper(ActuatorPath(), p)
    for k in range(1, 1501):
        v = k * 0.001
        u = hw.apply(v, k * 1e-3, 1e-3)
        zeta = (1 - math.exp(-1.5 * v)) / 1.5
        assert hw.zeta == pytest.approx(zeta, abs=1e-10)
        assert u == pytest.approx(0.3 * v + 0.7 * hw.zeta, abs=1e-15)   # (5)
    # unloading (v falling, zeta > 0): d zeta/dv = 1 + (beta - chi) zeta
    v1, z1 = 1.5, hw.zeta
    for k in range(1, 501):
        v = v1 - k * 0.001
        hw.apply(v, 0.0, 1e-3)
        zeta = ((1 + 0.5 * z1) * math.exp(0.5 * (v - v1)) - 1) / 0.5
        assert hw.zeta == pytest.approx(zeta, abs=1e-10)
    assert [s.name for s in hw.signals] == ["zeta", "u_f"]       # recorded from these attributes
    assert hw.u_f == pytest.approx(0.3 * v + 0.7 * hw.zeta)


def test_rate_independent_and_substeps_converged():
    # one big step == 1000 small ones == a 1000x finer reference (paper parameters)
    for z0, dv in ((0.0, 2.0), (0.3, -2.0)):
        z_big = advance_input_domain(z0, dv, 1.0, 0.8, 1.2, 1.0, 0.0)
        z = z0
        for _ in range(1000):
            z = advance_input_domain(z, dv / 1000, 1.0, 0.8, 1.2, 1.0, 0.0)
        zf = z0
        for _ in range(100000):
            zf = advance_input_domain(zf, dv / 100000, 1.0, 0.8, 1.2, 1.0, 0.0)
        assert z_big == pytest.approx(zf, abs=3e-7)
        assert z == pytest.approx(zf, abs=3e-7)
    # the wrapper gives the same zeta whatever the time step between samples
    a = HysteresisWrapper(ActuatorPath())
    b = HysteresisWrapper(ActuatorPath())
    a.apply(0.7, 0.0, 1e-3)
    for k in range(1, 71):
        b.apply(0.01 * k, 0.0, 1e-6)
    assert a.zeta == pytest.approx(b.zeta, abs=3e-7)


def test_nan_input_keeps_state():
    hw = HysteresisWrapper(ActuatorPath())
    hw.apply(0.5, 0.0, 1e-3)
    z = hw.zeta
    assert math.isnan(hw.apply(math.nan, 0.0, 1e-3))
    assert hw.zeta == z


@settings(max_examples=150, deadline=None)
@given(st.floats(0.1, 5.0), st.floats(-0.9, 0.9), st.floats(1.0, 3.0),
       st.lists(st.floats(-20.0, 20.0, allow_nan=False), min_size=1, max_size=40))
def test_lemma2_bound_random_inputs(beta, chi_frac, n, vs):
    """Lemma 2 (n-th root): |zeta| < (1/(beta+chi))^(1/n) for any input sequence."""
    chi = chi_frac * beta
    hw = HysteresisWrapper(ActuatorPath(), BoucWenParams(beta=beta, chi=chi, n=n))
    bound = zeta_bound(beta, chi, n)
    for v in vs:
        hw.apply(v, 0.0, 1e-3)
        assert abs(hw.zeta) < bound * (1 + 1e-12)   # strict up to float rounding at the asymptote


@pytest.mark.parametrize("kw,key", [({"beta": 0.5, "chi": 0.8}, "beta"), ({"n": 0.5}, "n"),
                                    ({"mu1": 0.3, "mu2": -0.3}, "mu1"), ({"mu1": 0.0}, "mu1")])
def test_bad_params_rejected_one_line(kw, key):
    with pytest.raises(ConfigError) as e:
        BoucWenParams(**kw)
    msg = str(e.value)
    assert "\n" not in msg and key in msg
