"""The model-based estimator (rtctl.estimation.kalman, rtctl.rig.modal) against truth it did not write:
the simulator's FD matrices and natural frequencies, and Monte-Carlo errors on the
simulator against the filter's own designed steady-state covariance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.run.config import EstimatorSection, KalmanSection, load_run_config
from rtctl.core.errors import ConfigError
from rtctl.estimation.estimator import build_estimator
from rtctl.estimation.kalman import OUT_NAMES, KalmanEstimator
from rtctl.rig.modal import fd_matrices, modal_model
from rtctl.rig import Link
from rtctl.core.plant import Applied, Measurement
from sim_backend.model import LinkModel
from sim_backend.params import PAPER, ROTFLEX
from sim_backend.plant import SimConfig, SimPlant

H = 1e-3


def _geometry(p, segments=None) -> Link:
    return Link(EI=p.EI, rho=p.rho, L=p.L, I=p.I, T=p.T, c=p.c, segments=segments or p.segments)


def _kalman(p, **kw) -> KalmanSection:
    return KalmanSection(**{"EI": p.EI, "rho": p.rho, "L": p.L, "I": p.I, "T": p.T, "c": p.c,
                            "segments": p.segments, **kw})


@pytest.mark.parametrize("params", [PAPER, ROTFLEX], ids=["paper", "rotflex"])
def test_fd_matrices_are_the_simulators(params):
    """rtctl may not import the simulator: the same energy-consistent FD matrices,
    assembled independently from the physical parameters, to round-off."""
    sim = LinkModel(params, hub_damping=0.08)
    M, C, K = fd_matrices(_geometry(params), hub_damping=0.08)
    eps = 64 * np.finfo(float).eps
    assert np.abs(M - sim.M).max() <= eps * np.abs(sim.M).max()
    assert np.abs(C - sim.C).max() <= eps * np.abs(sim.C).max()
    assert np.abs(K - sim.K).max() <= eps * np.abs(sim.K).max()


@pytest.mark.parametrize("params", [PAPER, ROTFLEX], ids=["paper", "rotflex"])
def test_reduced_model_frequencies(params):
    """All modes kept: the hub-free frequencies are the simulator's (a change of
    coordinates); few modes: Craig-Bampton's kept frequencies are upper bounds
    (Rayleigh-Ritz) that converge from above; the hub-locked ones are exact."""
    full = LinkModel(params).natural_frequencies_hz("free", 5)
    locked = LinkModel(params).natural_frequencies_hz("locked", 3)
    mm = modal_model(_geometry(params), params.segments)
    np.testing.assert_allclose(mm.frequencies_hz(6), full, rtol=1e-9)
    prev = None
    for m in (2, 3, 5, 8):
        f = modal_model(_geometry(params), m).frequencies_hz(3)[:2]
        assert np.all(f >= full[:2] * (1 - 1e-9))
        if prev is not None:
            assert np.all(f <= prev * (1 + 1e-9))
        prev = f
    np.testing.assert_allclose(modal_model(_geometry(params), 3).cantilever_hz, locked, rtol=1e-9)


def _monte_carlo(kc: KalmanSection, plant_cfg: SimConfig, n: int, *, noise_scale=1.0, bias_step=0.0,
                 seed=5, burn=3000, delay=False):
    """Drive the simulator with the process the filter was designed for: a known
    input, plus white ZOH torque noise (PSD torque_noise²) and a random-walk bias
    (the filter is not told either), sensors = truth + Gaussian noise of the
    design's variance × noise_scale (`delay`: the previous tick's). Returns errors [n - burn, 5] of
    (θ, θ̇, z(L), z''(0), bias) and the filter."""
    plant = SimPlant(plant_cfg)
    info = plant.describe()
    est = KalmanEstimator(EstimatorSection(state="kalman", kalman=kc), info, 1.0 / H)
    plant.open(1.0 / H, "lockstep")
    rng = np.random.default_rng(seed)
    meas, app = Measurement(), Applied()
    sw = kc.torque_noise_nm_sqrt_s / math.sqrt(H)
    sd = kc.bias_drift_nm_per_sqrt_s * math.sqrt(H)
    gain = 1.0 / info.strain.curvature_per_volt
    s_th = noise_scale * kc.theta_noise_rad
    s_sv = noise_scale * kc.strain_noise_v
    w = rng.normal(0.0, 1.0, size=(n, 4))
    bias = 0.0
    errs = np.empty((n, 5))
    i_thd = plant.model.n
    prev = None
    for k in range(n):
        m = plant.read()
        meas.t, meas.seq = m.t, m.seq
        now = (m.true_theta, m.true_zpp0)
        seen = now if (prev is None or not delay) else prev
        prev = now
        meas.theta = seen[0] + s_th * w[k, 0]
        meas.strain_v = gain * seen[1] + s_sv * w[k, 1]
        st = est.update(meas, k * H, H if k else 0.0)
        errs[k] = (st.theta - m.true_theta, st.theta_dot - plant.state[i_thd], st.z_tip - m.true_z_tip,
                   st.zpp0 - m.true_zpp0, est.bias - bias)
        u = 0.1 * math.sin(2 * math.pi * 0.7 * k * H) - 0.3 * m.true_theta
        app.torque_nm = u
        est.input(app)
        plant.write(u + bias + bias_step + sw * w[k, 2])
        bias += sd * w[k, 3]
    return errs[burn:], est


def _batch_check(e: np.ndarray, var: float, batches: int = 25) -> float:
    """z-score of mean(e²) against the designed variance; the standard error
    from batch means (the errors are correlated in time)."""
    b = (e[: len(e) // batches * batches] ** 2).reshape(batches, -1).mean(axis=1)
    se = b.std(ddof=1) / math.sqrt(batches)
    return (b.mean() - var) / se


MC_KALMAN = dict(encoder_counts_per_rev=0, theta_noise_rad=5e-4, strain_noise_v=0.002, modes=8,
                 torque_noise_nm_sqrt_s=3e-3, bias_drift_nm_per_sqrt_s=0.05)
MC_PLANT = dict(preset="rotflex", segments=8, actuator="torque", hub_friction_nm_s=0.0,
                encoder_counts_per_rev=0, strain_noise_v=0.0)


def test_designed_covariance_matches_monte_carlo_on_the_simulator():
    """The filter's model = the simulator's FD model (8 segments, all modes kept, so
    the exact-ZOH prediction is the plant's): its steady-state filtered covariance
    must be what the simulator's errors show, within the sampling error (4 standard
    errors from 25 batch means of 1.4 s each) — and a sensor noise 2x the design
    must be caught by the same statistic."""
    p = ROTFLEX
    kc = _kalman(p, segments=8, **MC_KALMAN)
    e, est = _monte_carlo(kc, SimConfig(**MC_PLANT), 38_000)
    var = np.diag(est.design.output_covariance(H))
    design = {name: var[i] for i, name in enumerate(OUT_NAMES)}
    for j, name in enumerate(("theta", "theta_dot", "z_tip", "zpp0")):
        z = _batch_check(e[:, j], design[name])
        assert abs(z) < 4.0, (name, z, np.mean(e[:, j] ** 2), design[name])
        assert abs(np.mean(e[:, j])) < 4.0 * math.sqrt(design[name] / 25.0) + 1e-12, name
    # the same check fails when the world is not what the filter was designed for
    e2, _ = _monte_carlo(kc, SimConfig(**MC_PLANT), 20_000, noise_scale=2.0)
    assert _batch_check(e2[:, 0], design["theta"]) > 4.0


def test_an_unknown_torque_bias_does_not_bias_theta_dot():
    """A constant 0.05 N m the filter is not told about: with the bias state, θ̇ is
    unbiased and d̂ finds the torque; without it, θ̇ is off by many standard errors."""
    p = ROTFLEX
    kc = _kalman(p, segments=8, **{**MC_KALMAN, "bias_drift_nm_per_sqrt_s": 0.05})
    e, est = _monte_carlo(kc, SimConfig(**MC_PLANT), 20_000, bias_step=0.05)
    sd = np.sqrt(np.diag(est.design.output_covariance(H)))
    thd = e[:, 1]
    se = thd.reshape(20, -1).mean(axis=1).std(ddof=1) / math.sqrt(20)
    assert abs(thd.mean()) < 4 * se
    assert abs(e[:, 4].mean() - 0.05) < 0.05 * 0.1        # d̂ ≈ 0.05 + the random walk (err = d̂ - d_walk)
    kc0 = _kalman(p, segments=8, **{**MC_KALMAN, "disturbance": False})
    e0, _ = _monte_carlo(kc0, SimConfig(**MC_PLANT), 20_000, bias_step=0.05)
    assert abs(e0[:, 1].mean()) > 10 * max(se, sd[1] / 100)


def test_a_long_step_predicts_exactly():
    """A stall of n periods: the prediction is the exact ZOH over n·h, i.e. Aⁿ and
    Σ Aʲ B of the one-period model, to round-off."""
    p = ROTFLEX
    plant = SimPlant(SimConfig(preset="rotflex"))
    est = KalmanEstimator(EstimatorSection(state="kalman", kalman=_kalman(p, modes=3, motor="srv02",
                                                                          encoder_counts_per_rev=4096)),
                          plant.describe(), 1000.0)
    A1, B1, _ = est.design.discrete(H)
    A7, B7, K7, _ = est.design.gap_gains(7 * H, H)
    An = np.linalg.matrix_power(A1, 7)
    Bn = sum(np.linalg.matrix_power(A1, j) @ B1 for j in range(7))
    assert np.abs(A7 - An).max() < 1e-9 * np.abs(An).max()
    assert np.abs(B7 - Bn).max() < 1e-9 * np.abs(Bn).max()
    # after a gap the measurement weighs more than in steady state (the prior grew)
    _, _, K1, _ = est.design.gains(H)
    O = est.design.O                       # the gain from the encoder's innovation to θ̂
    assert abs((O @ K7)[0, 0]) > abs((O @ K1)[0, 0])
    # the whole-period step a stall takes (n predictions, then the correction): the same
    # exact ZOH as the matrix exponential over 7 h, and a prior that grows with the gap
    W7 = est.design.whole_periods(7)
    assert np.abs(W7[0] - A7).max() < 1e-9 * np.abs(A7).max()
    assert np.abs(W7[1] - B7).max() < 1e-9 * np.abs(B7).max()
    W1 = est.design.whole_periods(1)
    assert W1[0] is A1 or np.array_equal(W1[0], est.design.gains(H)[0])
    assert np.array_equal(W1[2], K1)
    sig = [np.diag(est.design.whole_periods(n)[3]) for n in (1, 2, 7, 30)]
    assert all(np.all(b > a) for a, b in zip(sig, sig[1:]))
    assert abs((O @ W7[2])[0, 0]) > abs((O @ K1)[0, 0])


def test_a_real_time_run_builds_the_stall_steps_before_its_first_tick(monkeypatch):
    """A stall of up to PREPARED_STALL_S ends on a tick without design work: the steps are built
    when the loop is (rtctl.run.builder, any pace but lockstep); a longer one is built then."""
    from rtctl.estimation import kalman
    from rtctl.run.builder import PREPARED_STALL_S
    n = math.ceil(PREPARED_STALL_S * 1000.0)
    real = kalman.KalmanDesign.whole_periods
    for again in (False, True):
        monkeypatch.setattr(kalman.KalmanDesign, "whole_periods", real)
        est = _rotflex_estimator()
        est.allow_model_error(0.1, 0.01)           # the builder's order
        est.prepare_stalls(n)
        if again:
            est.allow_model_error(0.2, 0.01)       # a later allowance rebuilds them, still kept

        def no_design_work(*a):
            raise AssertionError("design work on the tick")
        monkeypatch.setattr(kalman.KalmanDesign, "whole_periods", no_design_work)
        m = Measurement()
        m.theta, m.strain_v = 0.0, est.cal.offset_v
        est.update(m, 0.0, 0.0)
        for k, gap in enumerate((1, *range(2, n + 1), 1)):
            est.update(m, (k + 1) * H, gap * H)
            assert math.isfinite(est.state.theta_dot)
        with pytest.raises(AssertionError, match="design work"):
            est.update(m, 1.0, (n + 1) * H)


def test_rotflex_preset_runs_on_the_kalman_filter():
    cfg = load_run_config("rotflex-one-filter", {"run.pace": "lockstep", "run.duration_s": 1.0, "telemetry.enabled": False})
    from rtctl.run.runner import run
    res = run(cfg, record_dir=None, telemetry=None, realtime_tuning=False)
    assert res.stop_reason == "completed"
    assert "Kalman" in res.summary["estimator"]["state"]
    c = res.columns
    assert np.all(np.isfinite(c["theta_dot"]))
    # from the static tip-load start: within about one encoder count all the way
    assert np.max(np.abs(c["theta"] - c["true_theta"])) < 2 * math.pi / 4096
    assert np.max(np.abs(c["z_tip"] - c["true_z_tip"])) < 1e-3


def _build(over: dict, plant_over: dict | None = None):
    plant = SimPlant(SimConfig(**{"preset": "rotflex", **(plant_over or {})}))
    cfg = load_run_config("rotflex-one-filter", {f"estimator.kalman.{k}": v for k, v in over.items()})
    return build_estimator(cfg.estimator, plant.describe(), 1000.0)


@pytest.mark.parametrize("over, plant_over, key", [
    ({"sensors": ["strain_v"]}, None, "estimator.kalman.sensors"),
    ({"sensors": ["theta_dot"]}, None, "estimator.kalman.sensors"),             # the plant has no tachometer
    ({"sensors": ["theta", "z_tip"]}, None, "estimator.kalman.sensors"),
    ({"strain_noise_v": -0.1}, None, "estimator.kalman.strain_noise_v"),
    ({"strain_noise_v": 0.0}, None, "estimator.kalman.strain_noise_v"),
    ({"encoder_counts_per_rev": 0, "theta_noise_rad": 0.0}, None, "estimator.kalman.encoder_counts_per_rev"),
    ({"torque_noise_nm_sqrt_s": 0.0, "bias_drift_nm_per_sqrt_s": 0.0}, None,
     "estimator.kalman.torque_noise_nm_sqrt_s"),
    ({"motor": "srv02"}, {"actuator": "torque"}, "estimator.kalman.motor"),
    ({"motor": "no-such-motor"}, None, "estimator.kalman.motor"),
    ({"modes": 3, "feedback_modes": 4}, None, "estimator.kalman.feedback_modes"),
    ({"modes": 25}, None, "estimator.kalman.modes"),
    ({"EI": -1.0}, None, "estimator.kalman.EI"),
])
def test_bad_kalman_configs_are_one_line_naming_the_key(over, plant_over, key):
    with pytest.raises(ConfigError) as ei:
        _build(over, plant_over)
    msg = str(ei.value)
    assert key in msg and "\n" not in msg, msg


@pytest.mark.parametrize("ny", [1, 2, 3])
def test_kalman_compiled_and_python_give_the_same_bits(ny, monkeypatch):
    """The per-tick kernel on one buffer (a sparse A), compiled and as Python (`.py_func`, its
    callees' too: a compiled callee handed lists would be compiled code on reflected lists)."""
    from rtctl.core import jit
    from rtctl.estimation import kalman
    from rtctl.estimation.kalman import kalman_step, step_buffer
    if not jit.ENABLED:
        pytest.skip(jit.REASON)
    for name in ("layout", "sparse_row", "predict_correct", "innovations", "outputs", "step_nis"):
        monkeypatch.setattr(kalman, name, getattr(kalman, name).py_func)
    rng = np.random.default_rng(1)
    ns = 9
    A = 0.1 * rng.normal(size=(ns, ns)) * (rng.random((ns, ns)) < 0.4)     # |A| < 1: stays finite
    W = rng.normal(size=(ny, ny))
    G = step_buffer(A, rng.normal(size=ns), 0.1 * rng.normal(size=(ns, ny)), rng.normal(size=(ny, ns)),
                    rng.normal(size=(len(OUT_NAMES), ns)), W @ W.T + np.eye(ny), rng.random(ny))
    S1 = rng.normal(size=2 * ns + len(OUT_NAMES))
    S2 = [float(v) for v in S1]
    for k in range(50):
        y = (math.sin(k), math.cos(3 * k), 0.3, 0.1 * k)
        out1 = kalman_step(S1, G, *y)
        out2 = kalman_step.py_func(S2, list(G), *y)
        assert tuple(out1) == tuple(out2)
    assert S1.tolist() == S2


def _rotflex_estimator():
    cfg = load_run_config("rotflex-one-filter")
    plant = SimPlant(SimConfig(preset="rotflex", actuator="srv02", encoder_counts_per_rev=4096,
                               tip_sensor=False))
    return build_estimator(cfg.estimator, plant.describe(), 1000.0)


def _nonzeros_of_A(G) -> int:
    """The nonzeros kalman_step's G keeps of A (its sparse block's last row start)."""
    from rtctl.estimation.kalman import layout
    ns, _, iA = layout(np.asarray(G, float))[:3]
    return int(G[iA + ns])


def test_the_modal_basis_makes_each_step_sparse_and_is_the_same_filter(monkeypatch):
    """In the damped-mode basis each step's A is 2×2 blocks + the bias column
    (≤ 3 nonzeros a row + one), at the loop period and over a stall; and the filter
    run there gives the outputs of the same filter in Craig–Bampton coordinates,
    to the basis' round-off (the entries it zeroes are ≤ 1e-9 of |A|)."""
    from rtctl.estimation.kalman import KalmanDesign
    est = _rotflex_estimator()
    ns = est.ns
    for key in (64, 7 * 64):
        A = est.design.gap_gains(key / 64 * 1e-3, 1e-3)[0] if key != 64 else est.design.gains(1e-3)[0]
        assert np.count_nonzero(A) <= 3 * ns + ns
    assert _nonzeros_of_A(est._matrices(7 * 64)) <= 4 * ns
    from rtctl.estimation import kalman
    monkeypatch.setattr(kalman, "_DESIGNS", {})          # not the design built above
    monkeypatch.setattr(KalmanDesign, "_modal_basis", staticmethod(lambda Ac, r, nd: (np.eye(len(Ac)),) * 2 + (Ac,)))
    ref = _rotflex_estimator()
    assert _nonzeros_of_A(ref._G0) > ns * ns // 2            # dense there
    rng = np.random.default_rng(0)
    m, app = Measurement(), Applied()
    out, out_ref = [], []
    for k in range(3000):
        m.theta = 0.26 * (1 - math.cos(k * 1e-3)) + 1e-3 * rng.normal()
        m.strain_v = 0.01 * math.sin(20e-3 * k) + 0.002 * rng.normal()
        dt = 0.0 if k == 0 else (7e-3 if k % 500 == 0 else 1e-3)
        for e, o in ((est, out), (ref, out_ref)):
            st = e.update(m, k * 1e-3, dt)
            o.append((st.theta, st.theta_dot, st.z_tip, st.zpp0, e.bias))
            app.volts = 0.5 * math.sin(3e-3 * k)
            e.input(app)
    out, out_ref = np.array(out), np.array(out_ref)
    assert np.all(np.abs(out - out_ref) <= 1e-6 * np.abs(out_ref).max(axis=0))


def test_a_one_sample_sensor_delay_is_modelled_exactly_over_a_period():
    """sensor_delay_samples = 1: the sample read at t_k is C s(t_k − h), carried as
    ny extra states: over one period m⁺ = C s (no input, no noise), and the
    delayed filter on a delayed simulator is as good as the plain one on a plain one."""
    p = ROTFLEX
    kc = _kalman(p, segments=8, **{**MC_KALMAN, "sensor_delay_samples": 1})
    e, est = _monte_carlo(kc, SimConfig(**MC_PLANT), 12_000, delay=True)
    d = est.design
    A, B, Q = d.discrete(H)
    nx = d.nx
    assert np.array_equal(A[nx:, :nx], d.Cm) and not A[nx:, nx:].any() and not B[nx:].any()
    var = np.diag(d.output_covariance(H))
    for j, name in enumerate(("theta", "theta_dot")):
        assert abs(_batch_check(e[:, j], var[OUT_NAMES.index(name)], batches=15)) < 4.0, name
