"""rtctl.estimation.riccati: the doubling solution of the filter's DARE, asked when scipy's
solve_discrete_are gives up (its reordering fails on round-off for the fine bank's low-noise
filters). It agrees with scipy where scipy solves, a design whose scipy solve fails still
builds the same filter, and an equation without a stabilising solution is still one line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg

from rtctl.core.errors import ConfigError
from rtctl.estimation import kalman, riccati
from rtctl.estimation.kalman import KalmanDesign
from rtctl.run.config import load_run_config
from rtctl.rig import load_rig
from sim_backend.plant import SimConfig, SimPlant


def _design(mode_noise=1.27e-10, **kalman_keys):
    kc = load_run_config("rotflex").estimator.kalman.for_rig(load_rig("rotflex"))
    kc = dataclasses.replace(kc, stiffness_bank=(), mode_noise=mode_noise, **kalman_keys)
    info = SimPlant(SimConfig(preset="rotflex")).describe()
    return KalmanDesign(kc, info, info.strain, 500.0)


def test_doubling_agrees_with_scipy_where_scipy_solves():
    """The fine bank's filter (41 states, mode_noise 1.27e-10, 500 Hz): the two solutions'
    relative difference is the equation's conditioning times round-off (measured 4e-11 in P,
    2.4e-11 in K, doubling's residual 3e-13, scipy's 6e-12); 1e-8 allows for another BLAS."""
    d = _design()
    A, _, Q = d.discrete(d.period)
    P0 = scipy.linalg.solve_discrete_are(A.T, d.C.T, Q, d.R)
    P1 = riccati.doubling(A, d.C, Q, d.R)
    assert P1 is not None and riccati.residual(P1, A, d.C, Q, d.R) < riccati.RESIDUAL
    assert np.linalg.norm(P1 - P0) <= 1e-8 * np.linalg.norm(P0)


def test_a_design_whose_scipy_solve_fails_falls_back_to_doubling(monkeypatch):
    want = _design().gains(0.002)
    real = scipy.linalg.solve_discrete_are

    def fails(*a, **k):
        raise np.linalg.LinAlgError("Reordering of (A, B) failed because the transformed matrix pair (A, B) "
                                    "would be too far from generalized Schur form")
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", fails)
    got = _design().gains(0.002)
    monkeypatch.setattr(scipy.linalg, "solve_discrete_are", real)
    for w, g in zip(want, got):
        assert np.linalg.norm(g - w) <= 1e-8 * np.linalg.norm(w)


def test_no_stabilising_solution_is_still_one_line():
    """A mode the sensors cannot see and no process noise excites leaves the DARE without a
    stabilising solution: scipy fails, doubling's answer is no filter (it does not settle,
    or its filter is not stable), and the design says which key to raise."""
    A = np.diag([1.05, 0.5])                  # an unstable mode the sensor does not see
    C = np.array([[0.0, 1.0]])
    Q = np.diag([0.0, 1.0])
    R = np.eye(1)
    P = riccati.doubling(A, C, Q, R)
    assert P is None or max(abs(np.linalg.eigvals((np.eye(2) - P @ C.T @ np.linalg.inv(C @ P @ C.T + R) @ C)
                                                  @ A))) >= 1.0
    with pytest.raises(ConfigError) as ei:
        _design(mode_noise=0.0, torque_noise_nm_sqrt_s=0.0, bias_drift_nm_per_sqrt_s=0.0).gains(0.002)
    assert "torque_noise_nm_sqrt_s" in str(ei.value) and "\n" not in str(ei.value)


def test_designs_are_shared_by_what_the_filter_reads():
    """The cache keys a design by what KalmanDesign reads: two plants that differ only in the
    true link's inertia (a study's perturbed true plant) share the design; another gauge gain
    (the gauge noise in curvature) does not."""
    kc = load_run_config("rotflex").estimator.kalman.for_rig(load_rig("rotflex"))
    kc = dataclasses.replace(kc, stiffness_bank=())
    info = SimPlant(SimConfig(preset="rotflex")).describe()
    a = kalman.design_for(kc, info, info.strain, 500.0)
    other = dataclasses.replace(info, hub_inertia=info.hub_inertia * (1 + 1e-5), notes="perturbed")
    assert kalman.design_for(kc, other, other.strain, 500.0) is a
    gauge = dataclasses.replace(info.strain, curvature_per_volt=info.strain.curvature_per_volt * 1.05)
    assert kalman.design_for(kc, info, gauge, 500.0) is not a
