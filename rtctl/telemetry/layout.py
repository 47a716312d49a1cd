"""What the viewer shows: record column → entity path, series name, colour,
and the default blueprint for the rotary flexible link.

Entity paths are organised by meaning (hub, beam, control, motor, adapt,
hysteresis, fault, timing), one scalar series per entity so each series has
its own name and colour (SeriesLines, logged once as static data).
"""

from __future__ import annotations

from dataclasses import dataclass

# Columns that index rows rather than being plotted.
TIME_COLUMN = "t"          # plant time [s] → the `t` duration timeline (ns)
TICK_COLUMN = "tick"       # tick index → the `tick` sequence timeline

EVENTS_PATH = "/events"
PROFILE_PATH = "/beam/profile"
PROFILE_HZ = 30.0          # beam profile z(y) update rate in the viewer
WINDOW_S = 5.0             # sliding time window of every plot


@dataclass(frozen=True)
class Series:
    column: str            # record column (rtctl.record.COLUMNS)
    path: str              # entity path
    name: str              # legend name
    color: tuple[int, int, int]


BLUE, ORANGE, GREEN, RED = (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)
PURPLE, BROWN, PINK, GREY = (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127)
OLIVE, CYAN = (188, 189, 34), (23, 190, 207)

SERIES: tuple[Series, ...] = (
    Series("theta", "/hub/theta", "θ (estimated)", BLUE),
    Series("theta_d", "/hub/theta_d", "θ_d (reference)", GREY),
    Series("true_theta", "/hub/true_theta", "θ (sim truth)", CYAN),
    Series("theta_dot", "/hub/theta_dot", "θ̇", ORANGE),
    Series("z_tip", "/beam/tip", "z(L) (estimated)", GREEN),
    Series("true_z_tip", "/beam/true_tip", "z(L) (sim truth)", OLIVE),
    Series("zpp0", "/beam/zpp0", "z''(0)", PURPLE),
    Series("strain_v", "/sensors/strain_v", "strain gauge [V]", BROWN),
    # u_a = alpha theta_dot + beta2 theta_e is the error signal that (20) multiplies, not a torque:
    # it gets its own view, away from the [N m] control chain
    Series("u_a", "/law/u_a", "u_a = α θ̇ + β2 θ_e", PINK),
    Series("u_fd", "/control/u_fd", "u_fd (desired)", BLUE),
    Series("v_cmd", "/control/v_cmd", "v (controller output)", PURPLE),
    Series("u_f", "/control/u_f", "u_f (after hysteresis)", ORANGE),
    Series("tau_cmd", "/control/tau_cmd", "τ (after faults)", RED),
    Series("tau", "/control/tau", "τ (after safety)", GREEN),
    Series("tau_applied", "/control/tau_applied", "τ (applied)", GREY),
    Series("volts", "/motor/volts", "motor volts", BROWN),
    Series("saturated", "/motor/saturated", "saturated", RED),
    Series("rho_hat", "/adapt/rho_hat", "ρ̂", BLUE),
    Series("h_hat", "/adapt/h_hat", "ĥ", ORANGE),
    Series("mu1_hat", "/adapt/mu1_hat", "μ̂1", GREEN),
    Series("mu2_hat", "/adapt/mu2_hat", "μ̂2", RED),
    Series("p_norm", "/adapt/p_norm", "‖p̂‖", PURPLE),
    Series("zeta", "/hysteresis/zeta", "ζ (injected)", BLUE),
    Series("zeta_d", "/hysteresis/zeta_d", "ζ_d (inverse model)", ORANGE),
    Series("sigma", "/fault/sigma", "σ(t)", RED),
    Series("bias", "/fault/bias", "bias", BROWN),
    Series("fault_active", "/fault/active", "fault active", GREY),
    Series("wake_latency_us", "/timing/wake_latency_us", "wake latency [µs]", BLUE),
    Series("compute_us", "/timing/compute_us", "compute [µs]", ORANGE),
    Series("missed", "/timing/missed", "missed periods", RED),
    Series("wall_s", "/timing/wall_s", "wall time [s]", GREY),
)
_BY_COLUMN = {s.column: s for s in SERIES}


def series_for(columns: tuple[str, ...]) -> list[tuple[int, Series]]:
    """(column index, Series) for every plotted column of a record layout.
    A column this table does not know is still logged, under /other/<name>."""
    out = []
    for j, c in enumerate(columns):
        if c in (TIME_COLUMN, TICK_COLUMN):
            continue
        out.append((j, _BY_COLUMN.get(c) or Series(c, f"/other/{c}", c, GREY)))
    return out


def blueprint():
    """The default layout: tracking, beam, control chain, adaptation, faults,
    hysteresis, timing, events, all on a sliding 5 s window of `t`."""
    import rerun.blueprint as rrb

    window = rrb.VisibleTimeRange(
        TIME_COLUMN,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-WINDOW_S),
        end=rrb.TimeRangeBoundary.cursor_relative())

    def plot(name: str, *paths: str):
        return rrb.TimeSeriesView(name=name, origin="/", contents=list(paths), time_ranges=window)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                plot("Hub angle θ vs θ_d [rad]", "/hub/theta", "/hub/theta_d", "/hub/true_theta"),
                plot("Hub rate θ̇ [rad/s]", "/hub/theta_dot"),
                plot("Tip deflection z(L) [m]", "/beam/tip", "/beam/true_tip"),
                plot("Root curvature z''(0) [1/m]", "/beam/zpp0"),
            ),
            rrb.Vertical(
                plot("Control chain u_fd → v → u_f → τ [N m]", "/control/**"),
                plot("HIFTC error signal u_a = α θ̇ + β2 (θ − θ_d)", "/law/u_a"),
                plot("Motor volts [V]", "/motor/volts"),
                plot("Adaptive estimates", "/adapt/**"),
                plot("Fault σ(t), bias, active", "/fault/**"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="Beam profile z(y) [m]", origin=PROFILE_PATH,
                                  visual_bounds=rrb.VisualBounds2D(x_range=[-0.01, 0.44],
                                                                   y_range=[-0.1, 0.1])),
                plot("Hysteresis ζ, ζ_d", "/hysteresis/**"),
                plot("Timing [µs]", "/timing/wake_latency_us", "/timing/compute_us"),
                rrb.TextLogView(name="Events", origin=EVENTS_PATH),
            ),
            column_shares=[1.0, 1.0, 1.0],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        # the `t` timeline, following the newest data: the 5 s window slides with the run
        rrb.TimePanel(timeline=TIME_COLUMN, play_state="following", state="collapsed"),
    )


def seconds_to_ns(t):
    """Plant time [s] (float64) → integer nanoseconds on the `t` timeline:
    `np.rint(t * 1e9)` (IEEE double product, round half to even), as int64.
    Every `t` the telemetry writes goes through this one function, so a reader
    can reproduce each time stamp exactly from the record's `t` column."""
    import numpy as np

    return np.rint(np.asarray(t, dtype=np.float64) * 1e9).astype(np.int64)
