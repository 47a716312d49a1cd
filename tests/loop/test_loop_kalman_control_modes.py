"""`estimator.kalman.control_modes`: the filter estimates every mode of its model but the
controller's outputs (θ, θ̇, z(L), ż(L), z''(0), ż''(0)) are built from the hub and the
lowest k damped modes only (docs/study.md "Robust presets: what was tried")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.core.plant import Applied, Measurement
from rtctl.estimation.estimator import build_estimator
from rtctl.run.config import load_run_config
from sim_backend.plant import SimConfig, SimPlant


def _estimator(**kalman):
    plant = SimPlant(SimConfig(preset="rotflex"))
    cfg = load_run_config("rotflex-one-filter", {f"estimator.kalman.{k}": v for k, v in kalman.items()})
    return build_estimator(cfg.estimator, plant.describe(), 1000.0)


def _mode_columns(design):
    """(frequency [Hz], columns) of each damped flexible mode of the design's modal basis."""
    A, n1 = design.Ac, 2 * design.model.r
    out, i = [], 0
    while i < n1:
        if i + 1 < n1 and A[i, i + 1] != 0.0:
            b = A[i:i + 2, i:i + 2]
            out.append((math.sqrt(abs(np.linalg.det(b))) / (2 * math.pi), [i, i + 1]))
            i += 2
        else:
            i += 1
    return out


def test_the_modes_above_k_are_left_out_of_the_outputs_only():
    full, cut = _estimator(), _estimator(control_modes=2)
    modes = _mode_columns(cut.design)
    assert len(modes) == cut.design.model.r - 1          # one damped pair per link mode
    f = [m[0] for m in modes]
    assert f == sorted(f) and 4.0 < f[0] < 5.0 and 50.0 < f[2] < 60.0   # rotflex: 4.5, 21, 57 Hz, ...
    for k, (_, cols) in enumerate(modes):
        kept = np.abs(cut.design.O[:6, cols]).max()
        assert (kept > 0.0) if k < 2 else (kept == 0.0)
        np.testing.assert_array_equal(full.design.O[:6, cols] if k < 2 else 0.0, cut.design.O[:6, cols])
    np.testing.assert_array_equal(full.design.O[6], cut.design.O[6])      # the bias
    # the filter itself is the same: gains and state to the bit; the outputs are O_k s
    np.testing.assert_array_equal(full.design.gains(1e-3)[2], cut.design.gains(1e-3)[2])
    rng = np.random.default_rng(3)
    m, app = Measurement(), Applied()
    ns, O = cut.ns, cut.design.O
    for k in range(1500):
        m.theta = 0.3 * (1 - math.cos(2e-3 * k)) + 1e-3 * rng.normal()
        m.strain_v = 0.02 * math.sin(0.35 * k) + 0.002 * rng.normal()     # 56 Hz in the gauge
        dt = 0.0 if k == 0 else (5e-3 if k % 400 == 0 else 1e-3)
        for e in (full, cut):
            st = e.update(m, k * 1e-3, dt)
            app.volts = 0.4 * math.sin(4e-3 * k)
            e.input(app)
        np.testing.assert_array_equal(np.asarray(full.S[:ns]), np.asarray(cut.S[:ns]))
    s = np.asarray(cut.S[:ns])
    want = O[:6] @ s
    got = np.array([st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot])
    # a sum of ns products in another order: γ_ns Σ|O_ij s_j|
    bound = 2 * ns * np.finfo(float).eps * (np.abs(O[:6]) @ np.abs(s))
    assert np.all(np.abs(got - want) <= bound)
    assert abs(cut.state.zpp0 - full.state.zpp0) > 0.0          # the 56 Hz strain is not reported


def test_control_modes_beyond_the_model_is_one_line_naming_the_key():
    with pytest.raises(ConfigError) as ei:
        _estimator(control_modes=25)
    assert "estimator.kalman.control_modes" in str(ei.value) and "\n" not in str(ei.value)
