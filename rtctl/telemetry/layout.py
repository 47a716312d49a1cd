"""What the viewer shows: record column → entity path, series name, colour,
and the default blueprint for the rotary flexible link.

Entity paths are organised by meaning (hub, beam, control, motor, adapt,
hysteresis, fault, timing). Series that share a plot share an entity: one
`Scalars` row per tick carries all of them (component i = the entity's i-th
series, named and coloured by one static `SeriesLines`), so the two
timelines (`t`, `tick`) are stored once per entity instead of once per
signal — 12 entities for 31 signals, about a third of the bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

# Columns that index rows rather than being plotted.
TIME_COLUMN = "t"          # plant time [s] → the `t` duration timeline (ns)
TICK_COLUMN = "tick"       # tick index → the `tick` sequence timeline

EVENTS_PATH = "/events"
COLUMNS_KEY = "rtctl_columns"   # static per entity: the record column of each Scalars component
PROFILE_PATH = "/beam/profile"
PROFILE_HZ = 30.0          # beam profile z(y) update rate in the viewer
WINDOW_S = 5.0             # sliding time window of every plot


@dataclass(frozen=True)
class Series:
    column: str            # record column (a declared Signal's name)
    path: str              # entity path (series of one plot share it, in SERIES order)
    name: str              # legend name
    color: tuple[int, int, int]


BLUE, ORANGE, GREEN, RED = (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40)
PURPLE, BROWN, PINK, GREY = (148, 103, 189), (140, 86, 75), (227, 119, 194), (127, 127, 127)
OLIVE, CYAN = (188, 189, 34), (23, 190, 207)

SERIES: tuple[Series, ...] = (
    Series("theta", "/hub/angle", "θ (estimated)", BLUE),
    Series("theta_d", "/hub/angle", "θ_d (reference)", GREY),
    Series("true_theta", "/hub/angle", "θ (sim truth)", CYAN),
    Series("theta_meas", "/hub/angle", "θ (sensor reading)", BROWN),
    Series("theta_dot", "/hub/rate", "θ̇", ORANGE),
    Series("z_tip", "/beam/tip", "z(L) (estimated)", GREEN),
    Series("true_z_tip", "/beam/tip", "z(L) (sim truth)", OLIVE),
    Series("zpp0", "/beam/zpp0", "z''(0)", PURPLE),
    Series("strain_v", "/aux", "strain gauge [V]", BROWN),
    # u_a = alpha theta_dot + beta2 theta_e is the error signal that (20) multiplies, not a torque:
    # it gets its own view, away from the [N m] control chain
    Series("u_a", "/law/u_a", "u_a = α θ̇ + β2 θ_e", PINK),
    Series("u_fd", "/control", "u_fd (desired)", BLUE),
    Series("v_cmd", "/control", "v (controller output)", PURPLE),
    Series("u_f", "/control", "u_f (after hysteresis)", ORANGE),
    Series("tau_cmd", "/control", "τ (after faults)", RED),
    Series("tau", "/control", "τ (after safety)", GREEN),
    Series("tau_applied", "/control", "τ (applied)", GREY),
    Series("volts", "/motor/volts", "motor volts", BROWN),
    Series("saturated", "/aux", "saturated", RED),
    Series("rho_hat", "/adapt", "ρ̂", BLUE),
    Series("h_hat", "/adapt", "ĥ", ORANGE),
    Series("mu1_hat", "/adapt", "μ̂1", GREEN),
    Series("mu2_hat", "/adapt", "μ̂2", RED),
    Series("p_norm", "/adapt", "‖p̂‖", PURPLE),
    Series("zeta", "/hysteresis", "ζ (injected)", BLUE),
    Series("zeta_d", "/hysteresis", "ζ_d (inverse model)", ORANGE),
    Series("sigma", "/fault", "σ(t)", RED),
    Series("bias", "/fault", "bias", BROWN),
    Series("fault_active", "/fault", "fault active", GREY),
    Series("wake_latency_us", "/timing/us", "wake latency [µs]", BLUE),
    Series("compute_us", "/timing/us", "compute [µs]", ORANGE),
    Series("missed", "/aux", "missed periods", RED),
    Series("wall_s", "/aux", "wall time [s]", GREY),
)
_BY_COLUMN = {s.column: s for s in SERIES}


_PALETTE = (BLUE, ORANGE, GREEN, RED, PURPLE, BROWN, PINK, GREY, OLIVE, CYAN)


def series_for(columns: tuple[str, ...], declared: dict | None = None) -> list[tuple[str, list[tuple[int, Series]]]]:
    """[(entity path, [(column index, Series), ...]), ...] for every plotted
    column of a record layout, grouped by entity in SERIES order (the
    component order of the entity's Scalars). A column SERIES does not list
    goes where its declaration says (`declared`: {name: [entity path, legend
    name]}, from the blocks' rtctl.core.signals.Signal), else to its own
    entity /other/<name>."""
    known = {c: j for j, c in enumerate(columns)}
    declared = declared or {}
    groups: dict[str, list[tuple[int, Series]]] = {}
    for s in SERIES:
        if s.column in known:
            groups.setdefault(s.path, []).append((known[s.column], s))
    for j, c in enumerate(columns):
        if c not in (TIME_COLUMN, TICK_COLUMN) and c not in _BY_COLUMN:
            path, label = declared.get(c) or (f"/other/{c}", c)
            members = groups.setdefault(path, [])
            members.append((j, Series(c, path, label or c, _PALETTE[len(members) % len(_PALETTE)])))
    return list(groups.items())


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
                plot("Hub angle θ vs θ_d [rad]", "/hub/angle"),
                plot("Hub rate θ̇ [rad/s]", "/hub/rate"),
                plot("Tip deflection z(L) [m]", "/beam/tip"),
                plot("Root curvature z''(0) [1/m]", "/beam/zpp0"),
            ),
            rrb.Vertical(
                plot("Control chain u_fd → v → u_f → τ [N m]", "/control"),
                plot("HIFTC error signal u_a = α θ̇ + β2 (θ − θ_d)", "/law/u_a"),
                plot("Motor volts [V]", "/motor/volts"),
                plot("Adaptive estimates", "/adapt"),
                plot("Fault σ(t), bias, active", "/fault"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="Beam profile z(y) [m]", origin=PROFILE_PATH,
                                  visual_bounds=rrb.VisualBounds2D(x_range=[-0.01, 0.44],
                                                                   y_range=[-0.1, 0.1])),
                plot("Hysteresis ζ, ζ_d", "/hysteresis"),
                plot("Timing [µs]", "/timing/us"),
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
