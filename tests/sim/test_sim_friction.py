"""Hub Coulomb friction (smoothed, with a stiction band): the closed-form linear
speed decay of a coasting hub, the exact discrete energy balance, the stiction
band holding the hub, and off = the paper's plant."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from rtctl.core.errors import ConfigError
from rtctl.rig import Friction, Gauge
from sim_backend.friction import CoulombFriction
from sim_backend.plant import SimConfig, SimPlant
from sim_backend.effects import PlantEffects
from sim_backend.integrators import ZOHPropagator
from sim_backend.model import LinkModel
from sim_backend.params import PAPER

FC = 0.01                                           # 10 mN m, the 6-10 mN m


def hub(p, friction, omega0=0.0, tip=0.0, dt=1e-3):
    """The link with the hub friction, from z(L) = tip released, the hub at omega0."""
    m = LinkModel(p)
    fx = PlantEffects(friction, Gauge(), (m,), dt)
    integ = ZOHPropagator(m, dt)
    x0 = m.initial_state(tip=tip)
    x0[m.n] = omega0
    integ.reset(x0)
    fx.reset(integ.x)
    return m, fx, integ


def test_torque_shape_sign_band_and_smoothing():
    f = CoulombFriction(Friction(coulomb_nm=FC, stiction_nm=1.5 * FC, stiction_speed_rad_s=0.05,
                                 smoothing_rad_s=0.01))
    assert f.torque(0.0) == 0.0
    assert f.torque(10.0) == pytest.approx(-FC, rel=1e-12)        # far from rest: −F_c sign(ω)
    assert f.torque(-10.0) == pytest.approx(FC, rel=1e-12)
    # inside the band the level rises to the breakaway F_s
    assert abs(f.torque(0.05)) == pytest.approx((FC + 0.5 * FC * math.exp(-1.0)) * math.tanh(5.0), rel=1e-12)
    assert max(abs(f.torque(w)) for w in np.linspace(0, 0.2, 2001)) > 1.3 * FC


def test_coasting_hub_decelerates_linearly_and_stops_at_the_closed_form_time():
    # Rigid body under constant Coulomb torque: J ω̇ = −F_c, so the hub's angular
    # momentum H = M[θ] q̇ falls linearly, H(t) = H0 − F_c t, and stops at H0/F_c.
    # (The θ row of M q̈ + K q = B τ has no stiffness: exact with the flexible link too.)
    p = PAPER.with_overrides(c=0.0, T=0.0)
    fr = Friction(coulomb_nm=FC, smoothing_rad_s=0.01)
    dt = 1e-3
    m, fx, integ = hub(p, fr, omega0=2.0, dt=dt)
    H0 = float(m.M[0] @ integ.x[m.n:])
    t_stop = H0 / FC
    hs = []
    k = 0
    while True:
        fx.advance(integ, 0.0)
        k += 1
        hs.append(float(m.M[0] @ integ.x[m.n:]))
        if k * dt > 0.7 * t_stop:                    # ω > 0.5 rad/s: tanh(ω/ω_s) = 1
            break
    t = np.arange(1, len(hs) + 1) * dt
    # linear decay while the hub moves: to 1e-9 of H0 (tanh(ω/ω_s) = 1 to the bit there)
    assert np.max(np.abs(np.array(hs) - (H0 - FC * t))) < 1e-9 * H0
    for _ in range(int(0.6 * t_stop / dt)):         # past the stop time
        fx.advance(integ, 0.0)
    H_end = float(m.M[0] @ integ.x[m.n:])
    assert abs(H_end) < 0.01 * H0                    # at rest: only link vibration left
    # stop time: the first period where the hub speed reaches ~0, within one period + vibration
    integ.reset(np.concatenate([np.zeros(m.n), [2.0], np.zeros(m.n - 1)]))
    k = 0
    while float(m.M[0] @ integ.x[m.n:]) > 0.02 * H0:
        fx.advance(integ, 0.0)
        k += 1
    assert abs(k * dt - 0.98 * t_stop) < 2 * dt


def test_dissipated_energy_is_the_integral_of_friction_power():
    # Under the exact ZOH the friction torque is held per period: ΔE = Σ τ_f,k Δθ_k exactly.
    p = PAPER.with_overrides(c=0.0)
    fr = Friction(coulomb_nm=FC, stiction_nm=1.5 * FC, stiction_speed_rad_s=0.05, smoothing_rad_s=0.01)
    dt = 1e-3
    m, fx, integ = hub(p, fr, omega0=0.8, tip=0.02, dt=dt)
    e0 = m.energy(integ.x)
    work = 0.0
    for k in range(4000):                            # through the stop: the band and the sign
        u = 0.05 * math.sin(2 * math.pi * 0.7 * k * dt)
        th0, w0 = float(integ.x[0]), float(integ.x[m.n])
        tau_f = fx.friction.torque(w0)
        fx.advance(integ, u)
        work += (u + tau_f) * (float(integ.x[0]) - th0)
    e1 = m.energy(integ.x)
    assert e1 - e0 == pytest.approx(work, abs=1e-10 * e0)      # measured: 1e-12 of E0 over 4000 periods
    assert abs(work) > 0.0


def test_stiction_holds_the_hub_below_the_breakaway_torque():
    p = PAPER.with_overrides(T=0.0)
    fr = Friction(coulomb_nm=FC, stiction_nm=2 * FC, stiction_speed_rad_s=0.05, smoothing_rad_s=0.01)
    m, fx, integ = hub(p, fr)
    for _ in range(3000):                            # 1.5 F_c < F_s: the hub creeps only
        fx.advance(integ, 1.5 * FC)
    # creep at the closed-form speed where the friction balances the torque, ≈ 0.01 rad/s
    creep = brentq(lambda w: -fx.friction.torque(w) - 1.5 * FC, 1e-9, 0.03)
    assert float(integ.x[m.n]) == pytest.approx(creep, rel=0.02)
    assert creep < 0.011
    for _ in range(3000):                            # 3 F_c > F_s: it breaks away
        fx.advance(integ, 3 * FC)
    assert float(integ.x[m.n]) > 1.0


def test_too_small_smoothing_for_the_period_is_refused():
    m = LinkModel(PAPER)
    with pytest.raises(ConfigError, match="smoothing_rad_s"):
        PlantEffects(Friction(coulomb_nm=0.1, smoothing_rad_s=1e-3), Gauge(), (m,), 1e-3)


def test_plant_with_coulomb_friction_and_off_by_default():
    on = SimPlant(SimConfig(rig="rotflex", coulomb_friction_nm=FC))
    off = SimPlant(SimConfig(rig="rotflex"))
    assert off._fx_spec is None and on._fx_spec is not None
    for plant in (on, off):
        plant.open(1000.0, "lockstep")
        plant.read()
        for _ in range(300):
            plant.write(0.05)
            plant.read()
    assert on.read().true_theta < off.read().true_theta


def test_motor_plant_friction_acts_through_the_volts_and_after_safe_stop():
    # With a motor the friction torque enters as τ_f / g volts; after safe_stop (open
    # armature, gain 1) as a torque: the coasting hub's angular momentum falls by
    # F_c per second (no viscous friction, c = 0), as without the motor.
    cfg = SimConfig(rig="rotflex", coulomb_friction_nm=FC, hub_friction_nm_s=0.0, c=0.0, strain_noise_v=0.0)
    plant = SimPlant(cfg)
    plant.open(1000.0, "lockstep")
    plant.read()
    for _ in range(500):
        plant.write(0.1)
        plant.read()
    plant.safe_stop()
    m = plant.integ.model
    h0 = float(m.M[0] @ plant.state[m.n:])
    for _ in range(100):
        plant.read()
    h1 = float(m.M[0] @ plant.state[m.n:])
    assert float(plant.state[m.n]) > 0.5                  # still moving: the sign held
    assert h0 - h1 == pytest.approx(FC * 0.1, rel=1e-6)
