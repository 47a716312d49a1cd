"""The gauge channel beyond the root gauge: its position along the link (FD
curvature, interpolated), its amplifier's low-pass (exact under the ZOH: the
first-order step and frequency responses) and the ADC's range (clipping)."""

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.rig.modal import curvature_row
from sim_backend.gauge import GaugeLowpass
from sim_backend.model import LinkModel
from sim_backend.params import PAPER, ROTFLEX
from sim_backend.plant import SimConfig, SimPlant


def run(cfg, ticks=400, torque=0.05):
    plant = SimPlant(cfg)
    plant.open(1000.0, "lockstep")
    out = [plant.read().strain_v]
    for k in range(ticks):
        plant.write(torque * math.sin(2 * math.pi * 3.0 * k * 1e-3))
        out.append(plant.read().strain_v)
    return plant, np.array(out)


def test_root_row_is_the_root_curvature():
    m = LinkModel(PAPER)
    r = curvature_row(PAPER, 0.0)
    x = m.initial_state(tip=0.03)
    assert r[1] == m._zpp_scale and np.count_nonzero(r) == 1
    assert float(r @ x[:m.n]) == m.zpp0(x)


def test_curvature_at_a_position_converges_to_the_static_shape():
    # the static tip-load shape z = tip (3ξ² − ξ³)/2 has z''(y) = 3 tip (1 − y/L)/L²: a
    # cubic, so the interior second differences and their interpolation are exact; in the
    # first cell the root's ghost point (κ_0 = 2 z_1/h²) is first order
    for y in (0.1, 0.25):
        p = PAPER.with_overrides(segments=19)
        m = LinkModel(p)
        x = m.initial_state(tip=0.01)
        exact = 3 * 0.01 * (1 - y / p.L) / p.L ** 2
        assert float(curvature_row(p, y) @ x[:m.n]) == pytest.approx(exact, rel=1e-12)
    for y in (0.005, 0.01):
        errs = []
        for N in (19, 38, 76):
            p = PAPER.with_overrides(segments=N)
            m = LinkModel(p)
            x = m.initial_state(tip=0.01)
            exact = 3 * 0.01 * (1 - y / p.L) / p.L ** 2
            errs.append(abs(float(curvature_row(p, y) @ x[:m.n]) / exact - 1))
        assert errs[-1] < 0.03                       # within 3 % at 76 segments
        assert errs[0] > errs[1] > errs[2]


def test_gauge_at_the_root_is_the_plant_of_today_to_the_bit():
    _, a = run(SimConfig(rig="rotflex", strain_noise_v=0.0))
    _, b = run(SimConfig(rig="rotflex", strain_noise_v=0.0, gauge_position_m=0.0, gauge_lowpass_hz=0.0,
                         adc_range_v=0.0))
    assert np.array_equal(a, b)


def test_gauge_away_from_the_root_reads_less():
    _, root = run(SimConfig(rig="rotflex", strain_noise_v=0.0))
    _, mid = run(SimConfig(rig="rotflex", strain_noise_v=0.0, gauge_position_m=0.2))
    assert 0.2 < np.std(mid) / np.std(root) < 0.8


def test_lowpass_step_response_is_the_first_order_closed_form():
    # a constant input: A = 0, row = [1]: s(t) = 1 − e^{−ω_c t} at every sample, exactly
    fc, dt = 200.0, 1e-3
    lp = GaugeLowpass(np.zeros((1, 1)), np.zeros(1), np.array([1.0]), fc, dt)
    s, x = 0.0, np.array([1.0])
    for k in range(1, 20):
        s = lp.step(x, s, 0.0)
        assert s == pytest.approx(1 - math.exp(-2 * math.pi * fc * k * dt), abs=1e-14)


@pytest.mark.parametrize("f_in", [20.0, 200.0, 400.0])
def test_lowpass_frequency_response_is_the_first_order_closed_form(f_in):
    # input cos(w t) from a harmonic oscillator x = (cos, −sin/w·w): steady-state gain
    # 1/√(1 + (f/f_c)²) and phase −atan(f/f_c), sampled at 10 kHz
    fc, dt = 200.0, 1e-4
    w = 2 * math.pi * f_in
    A = np.array([[0.0, 1.0], [-w * w, 0.0]])
    from rtctl.rig.modal import zoh
    Phi = zoh(A, np.zeros(2), dt)[:, :2]
    lp = GaugeLowpass(A, np.zeros(2), np.array([1.0, 0.0]), fc, dt)
    x, s = np.array([1.0, 0.0]), 0.0
    n = int(round(0.2 / dt))
    out = np.empty(n)
    for k in range(n):
        s = lp.step(x, s, 0.0)
        x = Phi @ x
        out[k] = s
    t = np.arange(1, n + 1) * dt
    keep = t > 0.1                                   # transient e^{−ω_c t} gone
    gain = 1 / math.sqrt(1 + (f_in / fc) ** 2)
    expect = gain * np.cos(w * t - math.atan(f_in / fc))
    assert np.max(np.abs(out[keep] - expect[keep])) < 1e-9


def test_plant_lowpass_lags_and_attenuates_the_gauge():
    _, raw = run(SimConfig(rig="rotflex", strain_noise_v=0.0, gauge_position_m=0.01))
    plant, lp = run(SimConfig(rig="rotflex", strain_noise_v=0.0, gauge_position_m=0.01, gauge_lowpass_hz=5.0))
    assert np.std(lp) < np.std(raw)
    assert plant.stats() == {}


def test_adc_clips_and_counts():
    plant, v = run(SimConfig(rig="rotflex", strain_noise_v=0.0, adc_range_v=0.05), torque=0.5)
    assert np.max(np.abs(v)) == 0.05
    n = int(np.sum(np.abs(v) == 0.05))
    assert n > 10 and plant.stats() == {"gauge_clipped_samples": n}


def test_gauge_beyond_the_tip_is_refused():
    with pytest.raises(ConfigError, match="below the link's length"):
        SimPlant(SimConfig(rig="rotflex", gauge_position_m=ROTFLEX.L))
