"""Table I metrics of a run (the paper's, plus vibration and effort).

Every metric is computed from the recorded arrays, so `rtctl run`'s
summary.json and `rtctl compare`'s table.json use one definition. Where the
simulator provides ground truth (true_theta, true_z_tip), metrics use it;
on hardware they use the estimates.
"""

from __future__ import annotations

import math

import numpy as np

SETTLING_BAND = 0.02     # ±2 % of the step |θ_d − θ(0)|
TIP_BAND_M = 1e-3        # |z(L)| < 1 mm
SSE_WINDOW_S = 1.0       # steady-state error: mean |θ − θ_d| over the last second

METRIC_KEYS = (
    "overshoot_pct", "settling_time_s", "steady_state_error_rad", "max_abs_tip_m",
    "tip_below_1mm_after_s", "max_abs_tip_after_1p5s_m", "max_abs_tip_after_2p5s_m",
    "peak_abs_torque_nm", "torque_energy",
)
# The fraction of ticks whose command the safety supervisor clipped at its torque limit
# (`rtctl run`'s "saturated" line); a study's runs carry it (it needs the limit).
TORQUE_LIMIT_KEY = "torque_limit_tick_fraction"


def _stays_within_after(t: np.ndarray, dev: np.ndarray, band: float, strict: bool = False) -> float | None:
    """Earliest time after which |dev| stays within `band` (`strict`: below it) to the
    end, on the linear interpolant of the samples: the band edge's crossing between the
    last sample outside and the next one. None if the last sample is outside (never
    settled).

    Interpolated rather than snapped to the next sample, so the time moves by O(h) when
    the trajectory moves by O(h): a sample that crosses the edge no longer moves it by a
    whole period (docs/study.md "Criteria")."""
    a = np.abs(dev)
    inside = a < band if strict else a <= band
    if inside.size == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    if outside.size == 0:
        return float(t[0])
    i = int(outside[-1])
    # |dev| = band between sample i (outside) and i + 1 (inside); |dev| is piecewise linear
    # there, and a sign change inside the period does not reach the edge on the other side
    d0, d1 = float(dev[i]), float(dev[i + 1])
    edge = math.copysign(band, d0)
    frac = (d0 - edge) / (d0 - d1)          # d0 != d1: one is outside, the other inside
    return float(t[i]) + min(1.0, max(0.0, frac)) * (float(t[i + 1]) - float(t[i]))


def _max_abs_after(t: np.ndarray, x: np.ndarray, t0: float) -> float | None:
    sel = t >= t0
    return float(np.max(np.abs(x[sel]))) if np.any(sel) else None


def torque_limit_fraction(tau, torque_limit_nm: float) -> float | None:
    """The fraction of ticks at the torque limit: |τ| beyond the limit, so clipped to it
    (the safety supervisor's `saturated_ticks` over the ticks: limit_step counts
    u > lim or u < -lim on the command before limiting, `tau_cmd`). None: no ticks."""
    tau = np.asarray(tau, float)
    if tau.size == 0:
        return None
    return int(np.count_nonzero(np.abs(tau) > float(torque_limit_nm))) / tau.size


def compute_metrics(t, theta, theta_d, z_tip, tau, torque_limit_nm: float | None = None) -> dict:
    """Metrics of one run.

    t, theta, theta_d, z_tip, tau: equal-length 1-D arrays (θ_d may vary, the
    step size is taken from its final value and θ(0)). `tau` is the torque the
    actuator path demanded (before safety limiting), so a run that *needs* more
    than the actuator limit shows it. With `torque_limit_nm` (the supervisor's limit),
    also TORQUE_LIMIT_KEY: the fraction of ticks at that limit.
    """
    t = np.asarray(t, float)
    theta = np.asarray(theta, float)
    theta_d = np.broadcast_to(np.asarray(theta_d, float), t.shape)
    z_tip = np.asarray(z_tip, float)
    tau = np.asarray(tau, float)
    limited = {} if torque_limit_nm is None else {TORQUE_LIMIT_KEY: torque_limit_fraction(tau, torque_limit_nm)}
    if t.size < 2:
        return {**{k: None for k in METRIC_KEYS}, **limited}
    target = float(theta_d[-1])
    step = target - float(theta[0])
    err = theta - theta_d
    if abs(step) > 0.0:
        over = (theta - target) * math.copysign(1.0, step)
        overshoot = max(0.0, float(np.max(over))) / abs(step) * 100.0
        band = SETTLING_BAND * abs(step)
    else:
        overshoot = 0.0
        band = SETTLING_BAND * max(abs(target), 1e-3)
    settling = _stays_within_after(t, theta - target, band)
    if settling is not None:
        settling -= float(t[0])
    last = t >= (t[-1] - SSE_WINDOW_S)
    sse = float(np.mean(np.abs(err[last])))
    dt = np.diff(t, prepend=t[0])
    energy = float(np.sum(tau * tau * dt))
    tip_ok = _stays_within_after(t, z_tip, TIP_BAND_M, strict=True)
    return {
        "overshoot_pct": overshoot,
        "settling_time_s": settling,
        "steady_state_error_rad": sse,
        "max_abs_tip_m": float(np.max(np.abs(z_tip))),
        "tip_below_1mm_after_s": None if tip_ok is None else tip_ok - float(t[0]),
        "max_abs_tip_after_1p5s_m": _max_abs_after(t, z_tip, t[0] + 1.5),
        "max_abs_tip_after_2p5s_m": _max_abs_after(t, z_tip, t[0] + 2.5),
        "peak_abs_torque_nm": float(np.max(np.abs(tau))),
        "torque_energy": energy,
        **limited,
    }


def metrics_from_ticks(cols: dict, torque_limit_nm: float | None = None) -> dict:
    """Metrics from recorded tick columns (name → array), preferring truth; with
    `torque_limit_nm`, the fraction of ticks at it too (compute_metrics)."""
    def pick(true_name, est_name):
        x = np.asarray(cols[true_name], float) if true_name in cols else None
        if x is not None and x.size and np.all(np.isfinite(x)):
            return x
        return np.asarray(cols[est_name], float)
    return compute_metrics(cols["t"], pick("true_theta", "theta"), cols["theta_d"],
                           pick("true_z_tip", "z_tip"), cols["tau_cmd"], torque_limit_nm)


def motor_current(cols: dict, drive) -> dict:
    """The command's RMS motor current: measured (`current_a`) where the plant
    reads it, else the rig's motor model i = (V − K_g k_m θ̇)/R_m from the volts
    applied and the estimated hub rate (`rtctl.rig.motor.MotorDrive.current_a`).

    Args:
        cols: the record's columns by name.
        drive: the rig's MotorDrive (a torque source: no current).
    Returns:
        {"rms_current_a", "peak_current_a", "source"} or {} (no motor, no volts).
    """
    measured = cols.get("current_a")
    if measured is not None and np.isfinite(measured).any():
        i, source = measured[np.isfinite(measured)], "measured"
    elif drive.is_torque_source or "volts" not in cols:
        return {}
    else:
        v, w = cols["volts"], cols["theta_dot"]
        ok = np.isfinite(v) & np.isfinite(w)
        if not ok.any():
            return {}
        i, source = drive.current_a(v[ok], w[ok]), "model"
    return {"rms_current_a": float(np.sqrt(np.mean(i * i))), "peak_current_a": float(np.max(np.abs(i))),
            "source": source}
