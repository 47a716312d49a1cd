"""SimPlant: pacing semantics, motor path (volts, back-EMF, saturation) against
hand values, sensors, safety, configuration errors."""

import math
import time
import tracemalloc

import numpy as np
import pytest

from rtctl.core.errors import ConfigError, PlantError
from rtctl.core.registry import create_plant as registry_create
from sim_backend.plant import SimPlant, create_plant

# SRV02 by hand (SRV02 User Manual values, docs/sources.md): η_g K_g η_m k_t = 0.9·70·0.69·0.00768, K_g k_m = 70·0.00768
SRV02_NM_PER_A = 0.3338496
SRV02_EMF = 0.5376
SRV02_R = 2.6
B_EQ = 0.015   # SRV02 high-gear viscous friction [N m s/rad], the rotflex default


def momentum(plant):
    """H = Iθ̇ + ∫ρ y q̇ dy (trapezoid) from the documented state layout."""
    p = plant.params
    N = p.segments
    x = plant.state
    h = p.L / N
    y = np.arange(1, N + 1) * h
    w = np.full(N, h)
    w[-1] = h / 2
    qd = y * x[N + 1] + x[N + 2:]
    return p.I * x[N + 1] + p.rho * np.dot(w, y * qd)


def test_lockstep_semantics_and_held_torque():
    plant = create_plant({"preset": "paper", "c": 0.0, "initial_tip_m": 0.0})
    plant.open(500.0, "lockstep")
    m = plant.read()
    assert (m.t, m.seq) == (0.0, 0)
    a = plant.write(0.04)
    assert a.torque_nm == 0.04 and math.isnan(a.volts) and a.enabled and not a.saturated
    for k in range(1, 11):
        m2 = plant.read()
        assert m2 is m                                 # owned and reused
        assert m.seq == k and m.t == pytest.approx(k / 500.0)
    # Torque held over 10 periods: dH/dt = τ exactly (c = 0), so H = τ t.
    assert momentum(plant) == pytest.approx(0.04 * 10 / 500.0, rel=1e-9)
    plant.write(0.0)
    plant.read()
    assert momentum(plant) == pytest.approx(0.04 * 10 / 500.0, rel=1e-9)
    plant.close()


def test_software_pacing_follows_the_wall_clock():
    plant = create_plant({})
    plant.open(1000.0, "realtime")
    before0 = time.perf_counter()
    m = plant.read()
    after0 = time.perf_counter()
    assert m.seq == 0 and m.t == 0.0
    plant.write(0.01)
    time.sleep(0.03)
    before1 = time.perf_counter()
    m = plant.read()
    after1 = time.perf_counter()
    lo = math.floor((before1 - after0) * 1000.0)
    hi = math.ceil((after1 - before0) * 1000.0)
    assert lo <= m.seq <= hi and m.seq >= 29
    assert m.t == pytest.approx(m.seq * 1e-3)
    seq = m.seq
    m = plant.read()                                   # immediately again: no time went back
    assert m.seq >= seq
    plant.close()


def test_unsupported_pacing_and_rate():
    plant = create_plant({})
    with pytest.raises(PlantError, match="pacing 'hardware'"):
        plant.open(1000.0, "hardware")
    with pytest.raises(PlantError, match="out of range"):
        plant.open(0.0, "lockstep")
    with pytest.raises(PlantError, match="before open"):
        plant.read()


def test_motor_volts_back_emf_and_saturation_hand_values():
    plant = create_plant({"preset": "rotflex", "encoder_counts_per_rev": 0, "strain_noise_v": 0.0})
    plant.open(1000.0, "lockstep")
    plant.read()
    a = plant.write(0.2)                               # at rest: V = R τ / (η_g K_g η_m k_t)
    assert a.volts == pytest.approx(SRV02_R * 0.2 / SRV02_NM_PER_A, rel=1e-12)
    assert a.volts == pytest.approx(1.5575875, rel=1e-6)
    assert a.torque_nm == pytest.approx(0.2, rel=1e-12) and not a.saturated
    for _ in range(200):
        plant.read()
        v_held = plant.write(0.2).volts
    m = plant.read()
    w = plant.state[plant.model.n]                     # hub speed at this sample
    assert w > 1.0
    assert m.current_a == pytest.approx((v_held - SRV02_EMF * w) / SRV02_R, rel=1e-12)
    a = plant.write(0.1)                               # back-EMF compensation
    assert a.volts == pytest.approx(SRV02_R * 0.1 / SRV02_NM_PER_A + SRV02_EMF * w, rel=1e-12)
    assert a.torque_nm == pytest.approx(0.1, rel=1e-12)
    a = plant.write(5.0)                               # beyond what 10 V can do
    assert a.saturated and a.volts == 10.0
    assert a.torque_nm == pytest.approx(SRV02_NM_PER_A * (10.0 - SRV02_EMF * w) / SRV02_R, rel=1e-12)
    a = plant.write(-5.0)                              # braking at speed: more than stall torque
    assert a.saturated and a.volts == -10.0
    assert a.torque_nm == pytest.approx(SRV02_NM_PER_A * (-10.0 - SRV02_EMF * w) / SRV02_R, rel=1e-12)
    assert plant.describe().torque_limit_nm == pytest.approx(SRV02_NM_PER_A * 10.0 / SRV02_R)
    plant.close()


def test_motor_delivers_back_emf_limited_torque_over_the_period():
    """c = 0: dH/dt = τ_delivered − B θ̇ = g V − (b + B) θ̇, so over k periods with
    V held H(t) − H(0) = g V t − (b + B)(θ(t) − θ(0)), g = k_tot/R, b = g K_g k_m."""
    plant = create_plant({"preset": "rotflex", "c": 0.0, "encoder_counts_per_rev": 0,
                          "strain_noise_v": 0.0})
    plant.open(1000.0, "lockstep")
    plant.read()
    for _ in range(50):                                # spin up
        plant.write(0.3)
        plant.read()
    h0, th0 = momentum(plant), plant.state[0]
    a = plant.write(0.25)
    volts = a.volts
    for _ in range(40):
        plant.read()
    g = SRV02_NM_PER_A / SRV02_R
    b = g * SRV02_EMF
    expected = g * volts * 0.040 - (b + B_EQ) * (plant.state[0] - th0)
    assert momentum(plant) - h0 == pytest.approx(expected, rel=1e-8)
    assert b * (plant.state[0] - th0) > 0.05 * abs(expected)   # back-EMF visibly matters


@pytest.mark.parametrize("friction", [0.0, B_EQ])
def test_disabled_amplifier_lets_the_link_coast(friction):
    """After safe_stop the armature is open: no torque, no back-EMF braking, so
    with c = 0 the angular momentum changes only by hub friction, −B Δθ."""
    plant = create_plant({"preset": "rotflex", "c": 0.0, "encoder_counts_per_rev": 0,
                          "hub_friction_nm_s": friction})
    plant.open(1000.0, "lockstep")
    plant.read()
    for _ in range(100):
        plant.write(0.3)
        plant.read()
    plant.safe_stop()
    h0, th0, t0 = momentum(plant), plant.state[0], plant.read().t
    for _ in range(200):
        plant.write(0.3)                               # ignored: disabled
        m = plant.read()
    assert m.t == pytest.approx(t0 + 0.2) and m.seq == 301
    assert momentum(plant) - h0 == pytest.approx(-friction * (plant.state[0] - th0), abs=1e-11)
    assert plant.state[0] - th0 > 0.1 and m.current_a == 0.0     # open armature


def test_motor_current_limit_clips_volts_at_speed():
    from rtctl.rig.motor import MotorParams
    from sim_backend import plant as plant_mod
    mot = MotorParams(current_limit=1.0)
    plant = SimPlant(plant_mod.SimConfig(preset="rotflex", actuator="srv02"))
    plant.motor = mot
    plant.open(1000.0, "lockstep")
    plant.read()
    a = plant.write(1.0)                               # needs 3 A at rest
    assert a.saturated and a.volts == pytest.approx(1.0 * SRV02_R)
    assert a.torque_nm == pytest.approx(SRV02_NM_PER_A * 1.0)


def test_encoder_quantisation():
    plant = create_plant({"preset": "paper", "encoder_counts_per_rev": 4096})
    plant.open(1000.0, "lockstep")
    plant.read()
    q = 2 * math.pi / 4096
    seen = set()
    for _ in range(300):
        plant.write(0.02)
        m = plant.read()
        assert 0.0 <= m.true_theta - m.theta < q + 1e-15
        counts = m.theta / q
        assert abs(counts - round(counts)) < 1e-9
        seen.add(round(counts))
    assert len(seen) > 10


def test_strain_gauge_and_its_calibration():
    plant = create_plant({"preset": "rotflex", "strain_noise_v": 0.0, "strain_offset_v": 0.3,
                          "initial_tip_m": 0.02})
    plant.open(1000.0, "lockstep")
    m = plant.read()
    cal = plant.describe().strain
    assert m.strain_v == pytest.approx(10.0 * m.true_zpp0 + 0.3)
    assert (m.strain_v - cal.offset_v) * cal.curvature_per_volt == pytest.approx(m.true_zpp0)
    # static tip-load shape: z(L) = z''(0) L²/3 (discrete z''(0) = 2z_1/h² is O(h): 2 % at 19)
    assert cal.tip_per_curvature * m.true_zpp0 == pytest.approx(0.02, rel=0.02)
    assert math.isnan(m.z_tip) and math.isnan(m.theta_dot)   # rig: no tip sensor, no tach


def test_strain_noise_statistics_and_seed():
    def run(seed):
        plant = create_plant({"preset": "rotflex", "strain_noise_v": 0.01, "seed": seed})
        plant.open(1000.0, "lockstep")
        out = []
        for _ in range(2000):
            m = plant.read()
            out.append(m.strain_v - 10.0 * m.true_zpp0)
            plant.write(0.0)
        return np.array(out)
    a, b, c = run(1), run(1), run(2)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert abs(a.std() - 0.01) < 0.001 and abs(a.mean()) < 0.001


def test_strain_noise_is_the_seeded_gauss_sequence():
    """The gauge's noise, drawn in blocks, is sample for sample what one
    random.Random(seed).gauss(0, sd) per read gives, across blocks and across a
    close and re-open (the sequence continues)."""
    import random
    plant = create_plant({"preset": "rotflex", "strain_noise_v": 0.004, "seed": 3, "strain_offset_v": 0.1})
    ref = random.Random(3)
    for _ in range(2):
        plant.open(1000.0, "lockstep")
        for k in range(301):
            m = plant.read()
            assert m.strain_v == 10.0 * m.true_zpp0 + 0.1 + ref.gauss(0.0, 0.004), k
            plant.write(0.01)
        plant.close()


def test_compiled_gauss_is_python_randoms_gauss():
    """The compiled Box-Muller on a numpy MT19937 in Random(seed)'s state gives
    random.Random(seed).gauss(0, sd), bit for bit, for small and large seeds."""
    import random
    from sim_backend.plant import gauss_pairs, python_random_state
    for seed in (0, 1, 3, 2 ** 40 + 7):
        ref = random.Random(seed)
        rs = python_random_state(seed)
        out = np.empty(20_000)
        gauss_pairs(rs.random_sample(out.size), 0.004, out)
        assert out.tolist() == [ref.gauss(0.0, 0.004) for _ in range(out.size)], seed


def test_paper_preset_sensors_are_ideal():
    plant = create_plant({"initial_tip_m": 0.01})
    plant.open(1000.0, "lockstep")
    plant.read()
    plant.write(0.05)
    m = plant.read()
    assert m.theta == m.true_theta and m.z_tip == m.true_z_tip and m.strain_v == m.true_zpp0
    assert m.theta_dot == plant.state[plant.model.n]
    info = plant.describe()
    assert "z_tip" in info.sensors and "theta_dot" in info.sensors
    assert info.torque_limit_nm == math.inf and math.isnan(info.volt_limit_v)
    assert info.hub_inertia == 0.0038 and info.link_length_m == 0.419
    assert info.pacing == ("lockstep", "realtime")


def test_one_sample_sensor_delay():
    plant = create_plant({"sensor_delay": True, "initial_tip_m": 0.01})
    plant.open(1000.0, "lockstep")
    prev = None
    for _ in range(20):
        m = plant.read()
        now = (m.true_theta, m.true_z_tip)
        if prev is None:
            assert m.z_tip == m.true_z_tip
        else:
            assert (m.theta, m.z_tip) == prev and m.z_tip != m.true_z_tip
        prev = now
        plant.write(0.03)


def test_beam_profile():
    plant = create_plant({"initial_tip_m": 0.01})
    assert plant.beam_profile() is None
    plant.open(1000.0, "lockstep")
    plant.read()
    y, z = plant.beam_profile()
    assert y[0] == 0.0 and y[-1] == pytest.approx(0.419) and len(y) == 20
    assert z[0] == 0.0 and z[-1] == pytest.approx(0.01)
    xi = y / 0.419
    np.testing.assert_allclose(z, 0.01 * (3 * xi ** 2 - xi ** 3) / 2, atol=1e-15)


def test_nan_torque_is_refused_and_output_zeroed():
    plant = create_plant({})
    plant.open(1000.0, "lockstep")
    plant.read()
    plant.write(0.1)
    with pytest.raises(PlantError, match="nan"):
        plant.write(math.nan)
    a = plant.write(0.2)                               # latched off after the fault
    assert a.torque_nm == 0.0 and not a.enabled
    plant.read()


def test_safe_stop_and_close():
    plant = create_plant({"preset": "rotflex"})
    plant.open(1000.0, "lockstep")
    plant.read()
    plant.write(0.5)
    with plant:
        pass                                           # __exit__ → close → safe_stop
    a = plant.write(0.5)
    assert a.torque_nm == 0.0 and a.volts == 0.0 and not a.enabled
    plant.safe_stop()                                  # idempotent
    plant.open(1000.0, "lockstep")                     # re-open starts fresh and enabled
    plant.read()
    assert plant.write(0.1).enabled


def test_explicit_integrator_plant_matches_zoh_plant():
    cfg = {"initial_tip_m": 0.01, "preset": "rotflex", "encoder_counts_per_rev": 0,
           "strain_noise_v": 0.0}
    a, b = create_plant(cfg), create_plant(dict(cfg, integrator="explicit"))
    for p in (a, b):
        p.open(1000.0, "lockstep")
    for k in range(500):
        ma, mb = a.read(), b.read()
        assert ma.true_theta == pytest.approx(mb.true_theta, abs=1e-6)
        assert ma.true_z_tip == pytest.approx(mb.true_z_tip, abs=1e-5)
        u = 0.2 * math.sin(k * 0.02)
        a.write(u)
        b.write(u)


@pytest.mark.parametrize("cfg,match", [
    ({"EI": -1.0}, r"plant\.EI = -1\.0 is out of range; allowed: > 0"),
    ({"segments": 3}, r"plant\.segments = 3 is out of range"),
    ({"segments": "x"}, r"plant\.segments"),
    ({"bogus": 1}, r"unknown key plant\.bogus"),
    ({"actuator": "v8"}, r"plant\.actuator = 'v8' is not allowed"),
    ({"preset": "lab"}, r"plant\.preset"),
    ({"integrator": "rk4"}, r"plant\.integrator"),
    ({"tip_sensor": "yes"}, r"plant\.tip_sensor"),
])
def test_config_errors_are_one_line(cfg, match):
    with pytest.raises(ConfigError, match=match) as e:
        create_plant(cfg)
    assert "\n" not in str(e.value)


def test_found_through_the_registry_and_name_key():
    plant = registry_create("sim", {"name": "sim", "preset": "rotflex"})
    assert isinstance(plant, SimPlant) and plant.describe().volt_limit_v == 10.0


def test_hot_path_retains_no_memory():
    plant = create_plant({"preset": "rotflex", "sensor_delay": True})
    plant.open(1000.0, "lockstep")
    plant.read()
    for _ in range(100):
        plant.read()
        plant.write(0.1)
    tracemalloc.start()
    s0 = tracemalloc.take_snapshot()
    for _ in range(2000):
        plant.read()
        plant.write(0.1)
    s1 = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(st.size_diff for st in s1.compare_to(s0, "filename") if st.size_diff > 0
                and "sim_backend" in str(st.traceback))
    assert grown < 4096
