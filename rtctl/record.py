"""The per-tick record: one float64 row per tick, columns named here.

The loop fills a preallocated row (a numpy float64 vector) each tick; the
recorder writes rows to `ticks.parquet`, telemetry copies them into its ring.
Everyone indexes columns through `COL[...]` so the schema lives in one place.
"""

from __future__ import annotations

from .actuator.base import PATH_STATE_NAMES
from .controllers.base import INTERNAL_NAMES

# Signal columns: deterministic in lockstep (compared bit-for-bit by tests).
SIGNAL_COLUMNS = (
    "tick",          # tick index k (float64 holds ints exactly up to 2^53)
    "t",             # plant time [s]
    "theta",         # estimated hub angle [rad]
    "theta_dot",     # estimated hub rate [rad/s]
    "theta_d",       # reference [rad]
    "z_tip",         # estimated z(L) [m]
    "zpp0",          # estimated z''(0) [1/m]
    "true_theta",    # simulator truth (NaN on hardware)
    "true_z_tip",
    "strain_v",      # raw strain-gauge volts
    "theta_meas",    # raw hub-angle sensor (encoder/potentiometer) [rad]; "theta" is the estimate
    "v_cmd",         # controller output (HIFTC: v of (9); BC/PDC: torque)
    "tau_cmd",       # after the actuator path (hysteresis + faults)
    "tau",           # after safety limiting: what was commanded to the plant
    "tau_applied",   # what the plant reports it delivered
    "volts",         # motor volts written (NaN for an ideal torque source)
    "saturated",     # 1.0 if the plant clipped
) + INTERNAL_NAMES + PATH_STATE_NAMES

# Timing columns: differ run to run.
TIMING_COLUMNS = (
    "wake_latency_us",   # actual wake time minus deadline
    "compute_us",        # read→write compute (estimation + control + safety)
    "missed",            # periods skipped before this tick (overrun)
    "wall_s",            # monotonic wall time since start [s]
)

COLUMNS = SIGNAL_COLUMNS + TIMING_COLUMNS
COL = {name: i for i, name in enumerate(COLUMNS)}
N_COLUMNS = len(COLUMNS)

# Units of every column, carried into ticks.parquet as field metadata (b"unit").
UNITS = {
    "tick": "1", "t": "s", "theta": "rad", "theta_dot": "rad/s", "theta_d": "rad", "z_tip": "m",
    "zpp0": "1/m", "true_theta": "rad", "true_z_tip": "m", "strain_v": "V",
    "theta_meas": "rad",
    "v_cmd": "controller output (HIFTC: v of (9); BC/PDC: N m)", "tau_cmd": "N m", "tau": "N m",
    "tau_applied": "N m", "volts": "V", "saturated": "1 (flag)",
    "u_a": "HIFTC error signal alpha*theta_dot + beta2*theta_e (not a torque)", "u_fd": "N m", "zeta_d": "N m",
    "rho_hat": "1", "h_hat": "adaptive estimate (23)", "mu1_hat": "adaptive estimate",
    "mu2_hat": "adaptive estimate", "p_norm": "adaptive estimate",
    "zeta": "N m", "u_f": "N m", "sigma": "1", "bias": "N m", "fault_active": "1 (flag)",
    "wake_latency_us": "us", "compute_us": "us", "missed": "periods", "wall_s": "s",
}
assert set(UNITS) == set(COLUMNS), "every record column needs a unit"
