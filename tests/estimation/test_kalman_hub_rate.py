"""`[estimator.kalman] hub_rate_corner_rad_s` (rtctl/estimation/kalman.py `hub_rate`): the
controller's θ̇ from the hub's own equation I θ̈ = g u + d − b θ̇ + EI z''(0) with the gauge's
measured root moment, pulled toward the filter's θ̇ below the corner. Off by default (the
filter's θ̇ to the bit); on, it is that recurrence, leaves the filter itself untouched, and keeps
the loop on a link 6 % softer than the filter's model (docs/study.md "Robust high modes")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.estimation.estimator import build_estimator
from rtctl.estimation.kalman import HUB, HUB_STATE, TAIL, kalman_step, measurements
from rtctl.run.config import load_run_config
from rtctl.run.runner import run
from sim_backend.plant import SimConfig, SimPlant

H = 2e-3
EI = 0.16628058253208733          # rotflex's link
KEY = "estimator.kalman.hub_rate_corner_rad_s"


def _estimator(over=None):
    cfg = load_run_config("rotflex-one-filter", {"run.rate_hz": 1.0 / H, **(over or {})})
    return build_estimator(cfg.estimator, SimPlant(SimConfig(preset="rotflex")).describe(), 1.0 / H)


def _drive(est, seconds: float = 1.5, ei_scale: float = 0.94, check=None):
    """The rotflex simulator (EI × ei_scale, released from 40 mm) driven open loop by a swept
    voltage; per regular tick (S before the update, the sample, u, the State after)."""
    plant = SimPlant(SimConfig(preset="rotflex", EI=EI * ei_scale, initial_tip_m=0.04, seed=3))
    plant.open(1.0 / H, "lockstep")
    out = []
    try:
        for k in range(int(seconds / H)):
            m = plant.read()
            y = (m.theta, m.strain_v, m.theta_dot)      # the plant reuses its Measurement
            before = np.array(est.S, dtype=float)
            u = est.u
            st = est.update(m, k * H, H if k else 0.0)
            if check is not None:
                check(st)
            if k >= 2:
                out.append((before, y, u, (st.theta, st.theta_dot, st.z_tip, st.z_tip_dot, st.zpp0, st.zpp0_dot,
                                           st.nis, est.bias)))
            est.input(plant.write(1.5 * math.sin(2 * math.pi * (1.0 + 8.0 * k * H) * k * H)))
    finally:
        plant.close()
    return out


def _filters_step(est, before, y, u):
    """What kalman_step alone gives from the S before the tick (the filter without the observer)."""
    S = np.array(before)
    G = np.asarray(est._G0, dtype=float)
    return kalman_step(S, G, *measurements(G, *y), u)


def test_off_by_default_and_the_filters_theta_dot_to_the_bit():
    est = _estimator()
    assert est.design.cfg.hub_rate_corner_rad_s == 0.0
    G = np.asarray(est._G0)
    assert list(G[len(G) - TAIL + HUB:len(G) - TAIL + HUB + 6]) == [0.0] * 6
    for before, y, u, got in _drive(est):
        assert got == _filters_step(est, before, y, u)


def test_on_it_is_the_hub_equation_and_the_filter_is_untouched():
    wc = 10.0
    est = _estimator({KEY: wc})
    d = est.design
    g, b, I, EIf = d.input_gain, d.hub_damping, d.cfg.I, d.cfg.EI
    cpv, off = est.cal.curvature_per_volt, est.cal.offset_v
    o = len(est.S) - 1 - HUB_STATE
    last = None
    for before, y, u, got in _drive(est):
        filt = _filters_step(est, before, y, u)
        assert got[:1] + got[2:] == filt[:1] + filt[2:]          # every output but θ̇ is the filter's
        q, kap_prev = before[o], before[o + 1]
        kap = (y[1] - off) * cpv
        want = q + (wc * H * (filt[1] - q) + H * g / I * u + H / I * filt[7] - H * b / I * q
                    + H * EIf / (2.0 * I) * (kap + kap_prev))
        # the kernel's sum in another order: a few ulps of the largest term (|q| ≲ 10 rad/s)
        assert got[1] == pytest.approx(want, rel=0, abs=1e-12)
        assert last is None or kap_prev == last          # the last tick's root curvature
        last = kap


def test_it_needs_the_gauge():
    with pytest.raises(ConfigError, match="hub_rate_corner_rad_s needs the strain gauge"):
        _estimator({KEY: 10.0, "estimator.kalman.sensors": ["theta"]})


def test_a_stiffness_bank_feeds_back_its_selected_filters_hub_rate():
    est = _estimator({KEY: 10.0, "estimator.kalman.stiffness_bank": [0.95, 1.0, 1.05]})
    seen = set()

    def check(st):
        f = est.filters[est.selected]
        assert st.theta_dot == f.S[len(f.S) - 1 - HUB_STATE]
        seen.add(est.selected)

    _drive(est, seconds=0.6, check=check)
    assert seen


def _closed_loop(wc: float):
    """rotflex at 500 Hz, fault-free, no hysteresis, from rest, the link's EI 6 % below the
    filter's and the controller's model (the late mode-3 growth of docs/study.md "Diagnosis")."""
    cfg = load_run_config("rotflex-one-filter", {
        "plant.EI": EI * 0.94, "run.rate_hz": 500.0, "run.duration_s": 8.0, "run.pace": "lockstep",
        "actuator.faults": "none", "actuator.hysteresis": False, "plant.initial_tip_m": 0.0,
        "telemetry.enabled": False, "run.rt_priority": 0, "run.lock_memory": False, "run.cpu": -1, KEY: wc})
    res = run(cfg, record_dir=None, telemetry=None, realtime_tuning=False)
    t, z = res.columns["t"], res.columns["true_z_tip"]
    return res.stop_reason, float(np.abs(z[t > 6.0]).max()) if t[-1] > 6.0 else math.nan


def test_on_a_softer_link_the_hub_rate_keeps_the_loop():
    """The filter's θ̇ lets mode 3 (55 Hz) grow until estimator_diverged trips (measured 24 Dec
    2026: at 5–6 s); the hub-rate θ̇ completes with the tip 0.24 mm over the last 2 s."""
    assert _closed_loop(0.0)[0] == "estimator_diverged"
    stop, late = _closed_loop(10.0)
    assert stop == "completed" and late < 0.5e-3


def test_the_fd_links_hub_equation_is_exact():
    """What the observer integrates: for the FD link (rtctl.rig.modal.fd_matrices, the simulator's
    and the filter's) the hub row of M q̈ = e_θ τ − C q̇ − K q is I θ̈ = τ − b θ̇ + EI z''(0),
    z''(0) = 2 z_1/h² (the beam acts on the hub through its root moment alone), with the link's
    damping c and the hub's b in. Bounded by the solve's round-off, cond(M) n ε ‖q̈‖ (a backward-stable
    solve; 8× for the right-hand side's own sums)."""
    from rtctl.rig import load_rig
    from rtctl.rig.modal import fd_matrices
    link = load_rig("rotflex").link
    b, tau = 0.02, 0.1
    M, C, K = fd_matrices(link, b)
    n = M.shape[0]
    h = link.L / link.segments
    rng = np.random.default_rng(0)
    q, qd = rng.normal(size=n) * 1e-3, rng.normal(size=n) * 1e-2
    rhs = np.eye(n)[0] * tau - K @ q - C @ qd
    qdd = np.linalg.solve(M, rhs)
    want = (tau - b * qd[0] + link.EI * 2.0 * q[1] / h ** 2) / link.I
    bound = 8 * n * np.finfo(float).eps * np.linalg.cond(M) * np.linalg.norm(qdd)
    assert abs(qdd[0] - want) <= bound
