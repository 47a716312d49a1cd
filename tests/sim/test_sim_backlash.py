"""Gear backlash (sim_backend/backlash.py, the dead-zone model): each check against a
closed form or a conservation law — free travel across the play, the contact's
coefficient of restitution, angular momentum through impacts, the energy of an
elastic contact, the rigid hub as the play closes and the contact stiffens — and
the plant's plumbing ([plant] backlash_rad, the rig's [gear], off = the paper's path)."""

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.rig import Gear
from sim_backend.backlash import GAP, LOCATE, BacklashIntegrator, contact, split
from sim_backend.integrators import ZOHPropagator
from sim_backend.model import LinkModel
from sim_backend.params import PAPER
from sim_backend.plant import SimConfig, SimPlant, driven_model

P0 = PAPER.with_overrides(c=0.0, T=0.0)
B = 0.01


def _integ(params, gear, dt=1e-3, substeps=None, model=None):
    m = model or LinkModel(params)
    it = BacklashIntegrator(m, gear, dt, substeps=substeps)
    it.reset(m.initial_state())
    return m, it


def test_free_travel_across_the_play_takes_the_closed_form_time():
    # torque τ0 on the motor side alone (the hub and the link at rest, untouched):
    # φ = τ0 t² / (2 J_m) until the flank at δ = b, t* = √(2 b J_m / τ0); one substep a
    # period of 10 µs, the switch located inside it: the contact is the step that holds t*
    tau0, dt = 0.01, 1e-5
    m, it = _integ(P0, Gear(backlash_rad=B), dt=dt, substeps=1)
    jm = it.jm
    t_star = math.sqrt(2.0 * B * jm / tau0)
    while it.contacts == 0:
        t_prev = it.t
        it.advance(tau0)
        if it.contacts == 0:
            assert it.phi == pytest.approx(tau0 * it.t ** 2 / (2.0 * jm), rel=1e-9, abs=1e-15)
            assert np.all(it.x == 0.0)              # nothing reached the hub
    assert t_prev < t_star <= t_prev + dt


def test_free_travel_with_a_motor_follows_its_back_emf():
    # a motor's volts on the rotor: J_m φ̈ = g V − b_m φ̇, φ = (gV/b_m)(t − τ_m (1 − e^{−t/τ_m}))
    from rtctl.rig import MOTORS
    volts, dt = 1.0, 1e-3
    model = driven_model(P0, MOTORS["srv02"], 0.015)
    m, it = _integ(P0, Gear(backlash_rad=0.3, motor_side_fraction=0.967), dt=dt, model=model)
    g, bm = model.input_gain, model.hub_damping
    tm = it.jm / bm
    for _ in range(3):
        it.advance(volts)
        t = it.t
        assert it.contacts == 0
        assert it.phi == pytest.approx(g * volts / bm * (t - tm * (1.0 - math.exp(-t / tm))), rel=1e-10)
        assert it.motor_speed == pytest.approx(g * volts / bm * (1.0 - math.exp(-t / tm)), rel=1e-10)


def _one_impact(params, zeta, substeps, speed=1.0):
    """The motor side at `speed` mid-play, no input, the hub at rest: one contact."""
    m = LinkModel(params)
    it = BacklashIntegrator(m, Gear(backlash_rad=B, contact_damping_ratio=zeta), 1e-3, substeps=substeps)
    it.reset(m.initial_state(), phi_dot=speed)
    e0, h0 = it.energy(), it.momentum()
    for _ in range(40):
        it.advance(0.0)
    assert it.contacts == 1 and it.region() == GAP
    return m, it, e0, h0


@pytest.mark.parametrize("zeta", [0.1, 0.3])
def test_the_contact_restitution_is_the_spring_dampers(zeta):
    # rigid sides (a link of negligible mass): the relative speed after the contact is
    # −e × before, e = exp(−ζ π / √(1 − ζ²)) (a linear spring-damper over half its damped
    # period); a region switch a substep late would cost ~4 ζ ω_c h of e (first order), the
    # switch located inside the substep (LOCATE finer steps, the crossing interpolated) that
    # over LOCATE² at most
    light = P0.with_overrides(rho=1e-7)
    e = math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))
    for sub in (6, 24, 96):
        m, it, _, _ = _one_impact(light, zeta, sub)
        rel = it.motor_speed - float(it.x[m.n])
        assert abs(-rel / e - 1.0) <= 4.0 * zeta * it.w_c * (1e-3 / sub) / LOCATE ** 2


@pytest.mark.parametrize("substeps", [6, 24, 96])
def test_momentum_is_exact_and_an_elastic_contact_keeps_the_energy(substeps):
    # τ_s is internal: J_m φ̇ + M_h[θ]·q̇ is conserved to round-off through the impact; with
    # ζ = 0 (and c = 0) the energy too, up to the late switch: ½ k (δ̇ h)² per switch, a
    # fraction (ω_c h)² of the contact's energy at most
    m, it, e0, h0 = _one_impact(P0, 0.0, substeps)
    assert abs(it.momentum() / h0 - 1.0) < 1e-11
    assert abs(it.energy() / e0 - 1.0) <= (it.w_c * 1e-3 / substeps) ** 2
    assert float(np.abs(it.x[1:m.n]).max()) > 1e-5          # the impact set the link ringing


@pytest.mark.parametrize("substeps", [6, 24, 96])
def test_the_energy_lost_is_the_contacts_dissipation(substeps):
    # ζ = 0.2 on the paper's link (c = 0, no input): E0 − E = ∫ c δ̇² dt over the contacts,
    # summed by the trapezoid rule one substep a step (a step the contact begins or ends in: its
    # share in contact, from δ interpolated linearly, as the integrator locates the switch);
    # within (ω_c h)² of E0
    h = 1e-3 / substeps
    m = LinkModel(P0)
    it = BacklashIntegrator(m, Gear(backlash_rad=B, contact_damping_ratio=0.2), h, substeps=1)
    it.reset(m.initial_state(), phi_dot=1.0)
    e0, lost = it.energy(), 0.0
    for _ in range(40 * substeps):
        p0, v0 = abs(it.phi - float(it.x[0])) - B, it.motor_speed - float(it.x[m.n])
        it.advance(0.0)
        p1, v1 = abs(it.phi - float(it.x[0])) - B, it.motor_speed - float(it.x[m.n])
        if p0 > 0.0 or p1 > 0.0:            # the penetration: > 0 in contact
            share = 1.0 if min(p0, p1) > 0.0 else max(p0, p1) / abs(p1 - p0)
            lost += it.c_c * 0.5 * (v0 * v0 + v1 * v1) * share * h
    assert it.contacts >= 1 and lost > 0.05 * e0
    assert abs(e0 - it.energy() - lost) <= (it.w_c * h) ** 2 * e0


def test_momentum_follows_the_torque_through_many_impacts():
    # H = τ t exactly (c = 0, a torque source), whatever the play does
    m, it = _integ(P0, Gear(backlash_rad=B, contact_damping_ratio=0.2))
    impulse = 0.0
    for k in range(2000):
        u = 0.02 * math.sin(2 * math.pi * 2.0 * k / 1000.0)
        it.advance(u)
        impulse += u * 1e-3
    assert it.contacts > 20
    assert it.momentum() == pytest.approx(impulse, abs=1e-12 * 0.02)


def test_a_closed_play_with_a_stiffening_contact_is_the_rigid_hub():
    # b → 0, k → ∞: the two sides become the one hub of the paper's model, the θ error ∝ 1/k
    m = LinkModel(PAPER)
    rigid = ZOHPropagator(m, 1e-3)
    rigid.reset(m.initial_state(tip=0.01))
    u = [0.02 * math.sin(2 * math.pi * 1.5 * k / 1000) + 0.01 for k in range(300)]
    ref = np.array([rigid.advance(v) for v in u])
    errs = []
    for k in (1e3, 1e4):
        it = BacklashIntegrator(m, Gear(backlash_rad=1e-12, contact_stiffness_nm_rad=k, contact_damping_ratio=0.5),
                                1e-3)
        it.reset(m.initial_state(tip=0.01))
        out = np.array([it.advance(v) for v in u])
        errs.append(np.abs(out - ref).max(axis=0) / np.abs(ref).max(axis=0))
    assert errs[1][0] < 4e-5                                    # 300 periods at k = 1e4 N m/rad
    assert 8.0 < errs[0][0] / errs[1][0] < 12.0                 # θ: first order in 1/k


def test_the_split_and_the_contact():
    m = LinkModel(PAPER)
    hub, jm, jh = split(m, Gear(backlash_rad=B, motor_side_fraction=0.75))
    assert jm + jh == pytest.approx(PAPER.I) and jm == pytest.approx(0.75 * PAPER.I)
    assert hub.params.I == pytest.approx(jh)
    k, c, wc = contact(Gear(contact_stiffness_nm_rad=50.0, contact_damping_ratio=0.2), jm, jh)
    jred = jm * jh / (jm + jh)
    assert (k, c, wc) == pytest.approx((50.0, 0.4 * math.sqrt(50.0 * jred), math.sqrt(50.0 / jred)))


# -- the plant ---------------------------------------------------------------------------
def _run(cfg, n=600, amp=0.05):
    plant = SimPlant(cfg)
    plant.open(1000.0, "lockstep")
    rows = []
    for k in range(n):
        m = plant.read()
        rows.append((m.theta, m.strain_v, m.current_a))
        plant.write(amp * math.sin(2 * math.pi * 2.0 * k / 1000.0))
    return plant, np.array(rows)


def test_backlash_off_is_the_papers_path_to_the_bit():
    p0, a = _run(SimConfig(rig="rotflex"))
    p1, b = _run(SimConfig(rig="rotflex", backlash_rad=0.0))
    assert p1._fx_spec is None and np.array_equal(a, b, equal_nan=True)


def test_the_plant_simulates_the_rigs_play(tmp_path):
    rig = tmp_path / "play.toml"
    rig.write_text('extends = "rotflex"\n[gear]\nbacklash_rad = 0.002\n')
    plant, rows = _run(SimConfig(rig=str(rig)))
    assert isinstance(plant.integ, BacklashIntegrator)
    assert plant.stats()["backlash_contacts"] > 2
    assert "backlash +-0.002 rad" in plant.describe().notes
    same, rows2 = _run(SimConfig(rig="rotflex", backlash_rad=0.002))       # the [plant] key: the same
    assert np.array_equal(rows, rows2, equal_nan=True)
    _, rigid = _run(SimConfig(rig="rotflex"))
    assert np.abs(rows[:, 1] - rigid[:, 1]).max() > 0.01                   # the gauge sees the play
    # the armature current follows the rotor's speed, not the hub's
    it, mot = plant.integ, plant.motor
    cur = plant.read().current_a
    assert cur == pytest.approx((plant.held_input - mot.emf_per_rad_s * it.motor_speed) / mot.R_m, rel=1e-12)
    assert abs(it.motor_speed - float(it.x[it.n])) > 1e-6


def test_safe_stop_hands_the_whole_state_over():
    plant, _ = _run(SimConfig(rig="rotflex", backlash_rad=0.002), n=300)
    on = plant.integ
    phi, w, k = on.phi, on.motor_speed, on.k
    plant.safe_stop()
    off = plant.integ
    assert off is not on and (off.phi, off.motor_speed, off.k) == (phi, w, k)
    h0 = off.momentum()
    for _ in range(50):
        plant.read()
    # coasting, amplifier off: only the viscous friction on the rotor acts (c of the link too)
    assert abs(off.momentum()) < abs(h0) + 1e-12


def test_backlash_with_the_gauge_low_pass_filters_the_curvature():
    # a cutoff far above the link: the filter's output is the gauge's curvature, lagging 1/ω_c
    cfg = dict(rig="rotflex", backlash_rad=0.002, strain_noise_v=0.0)
    _, fast = _run(SimConfig(**cfg, gauge_lowpass_hz=5000.0))
    _, raw = _run(SimConfig(**cfg))
    scale = np.abs(raw[:, 1]).max()
    assert np.abs(fast[:, 1] - raw[:, 1]).max() < 0.02 * scale


def test_backlash_needs_the_exact_zoh():
    with pytest.raises(ConfigError, match="backlash needs integrator"):
        SimPlant(SimConfig(rig="rotflex", backlash_rad=0.002, integrator="explicit"))


# -- the serial emulator (`rtctl emulate --backlash RAD`, or its link rig's [gear]) ---------
def test_the_emulator_runs_the_same_backlash(tmp_path):
    from drivers.serial.emulator import EmulatedRig
    from rtctl.rig import MOTORS
    rig = tmp_path / "play.toml"
    rig.write_text('extends = "rotflex"\n[gear]\nbacklash_rad = 0.002\n')
    by_file = EmulatedRig(1e-3, motor=MOTORS["srv02"], link=str(rig), strain_noise_v=0.0)
    by_option = EmulatedRig(1e-3, motor=MOTORS["srv02"], backlash_rad=0.002, strain_noise_v=0.0)
    plain = EmulatedRig(1e-3, motor=MOTORS["srv02"], strain_noise_v=0.0)
    assert isinstance(by_file.zoh, BacklashIntegrator) and not plain.backlash
    ref = BacklashIntegrator(by_file.model, Gear(backlash_rad=0.002, motor_side_fraction=0.967), 1e-3)
    ref.reset(by_file.model.initial_state())
    for k in range(400):
        v = 2.0 * math.sin(2 * math.pi * 2.0 * k / 1000.0)
        enabled = k < 300                        # then the amplifier off: the play's state carries over
        for r in (by_file, by_option, plain):
            r.advance(v, enabled)
        if enabled:
            ref.advance(v)
            assert np.array_equal(by_file.zoh.x, ref.x)        # the simulator's integrator, to the bit
        assert by_file.sensors() == by_option.sensors()
    assert by_file.zoh is by_file._off and by_file.zoh.k == 400
    assert by_file.sensors() != plain.sensors()


def test_the_emulators_backlash_option_is_checked(capsys):
    from sim_backend.identify_check import cli_error_line
    line = cli_error_line(capsys, ["emulate", "--backlash", "2"])
    assert "--backlash 2 is out of range" in line


def test_the_trajectory_is_the_plants_steps_to_the_bit():
    # identification's path (a whole command sequence) against the plant's tick by tick,
    # with Coulomb friction held at the rotor's speed as the plant's PlantEffects holds it
    cfg = SimConfig(rig="rotflex", backlash_rad=0.002, coulomb_friction_nm=0.004, strain_noise_v=0.0,
                    encoder_counts_per_rev=0)
    plant = SimPlant(cfg)
    plant.open(1000.0, "lockstep")
    u = [1.5 * math.sin(2 * math.pi * 2.0 * k / 1000.0) for k in range(400)]
    theta = []
    for v in u:
        theta.append(plant.read().theta)
        plant.held_input = v              # the volts themselves (write() would compensate back-EMF)
    from sim_backend.friction import CoulombFriction
    fresh = BacklashIntegrator(plant.model, cfg.gear(), 1e-3)
    fresh.reset(plant.model.initial_state())
    X, applied = fresh.trajectory(u, friction=CoulombFriction(cfg.friction()))
    assert np.array_equal(X[:, 0], np.array(theta))
    # a switch inside the period at a whole substep: the same as two half-held inputs
    half = BacklashIntegrator(plant.model, cfg.gear(), 1e-3, substeps=12)
    half.reset(plant.model.initial_state())
    U2 = np.column_stack([[0.0] + u[:-1], u])          # the command half a period late
    X2, _ = half.trajectory(U2, frac=0.5)
    assert not np.array_equal(X2[:, 0], X[:, 0]) and np.abs(X2[:, 0] - X[:, 0]).max() < 0.05
