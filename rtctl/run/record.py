"""The per-tick record: one float64 row per tick, its columns declared by the blocks.

A run's row is assembled when its loop is built (`record_layout`) from what
each block declares (rtctl.core.signals): the loop's tick and time, the
estimator's State, the plant's Measurement (the four raw/truth columns of every
record, plus the plant's optional sensors), the command chain (controller
output → actuator path → safety), what the plant applied, the controller's
internals, each actuator stage (innermost first), the estimator's own
signals, and the loop's timing. The recorder writes the rows to
`ticks.parquet` with the layout's names and units; telemetry and the status
line index the same layout.

`COLUMNS` / `COL` / `UNITS` are the layout of the paper's chain (HIFTC,
Bouc-Wen hysteresis, faults, the filters estimator, no optional sensors):
the columns every default `rtctl run` record has, for tools that make rows
without a loop. A run's own layout is `ControlLoop.layout` / `RunResult.names`.
"""

from __future__ import annotations

from ..actuation.base import ActuatorPath
from ..actuation.faults import FaultWrapper
from ..actuation.hysteresis import HysteresisWrapper
from ..control.hiftc import HIFTC
from ..core.signals import Block, RowLayout, Signal
from ..estimation.estimator import Estimator
from ..core.plant import APPLIED_SIGNALS, MEASUREMENT_SIGNALS, optional_measurement_signals
from ..safety.supervisor import SafetySupervisor

# The loop's own values (arguments of the row writer, rtctl.core.signals.row_writer).
HEAD_SIGNALS = (
    Signal("tick", "1", "tick index k (float64 holds ints exactly up to 2^53)"),
    Signal("t", "s", "plant time since the first sample"),
)
# Timing columns: differ run to run (not compared by the determinism tests).
TIMING_SIGNALS = (
    Signal("wake_latency_us", "us", "actual wake time minus deadline", plot="/timing/us",
           label="wake latency [µs]"),
    Signal("compute_us", "us", "read→write compute (estimation + control + actuator path + safety)",
           plot="/timing/us", label="compute [µs]"),
    Signal("missed", "periods", "periods skipped before this tick (overrun)", plot="/aux", label="missed periods"),
    Signal("wall_s", "s", "monotonic wall time since start", plot="/aux", label="wall time [s]"),
)


def record_layout(*, estimator, sensors, controller, path, controller_name: str = "") -> RowLayout:
    """The row of a run with these blocks (instances, or classes for the names only).

    Args:
        estimator: the estimator (its `state_signals` from the State, `signals` from itself).
        sensors: the plant's `PlantInfo.sensors` (which optional Measurement fields exist).
        controller: the controller (its `output` and `signals`).
        path: the actuator path (its `output`; each stage of `stages()` with its `signals`),
            or a sequence of stages innermost first.

    Returns:
        The RowLayout; ValueError if two blocks declare one name.
    """
    stages = path.stages() if isinstance(path, ActuatorPath) else tuple(path)
    name = controller_name or getattr(controller, "name", type(controller).__name__)
    return RowLayout([
        Block("the loop", HEAD_SIGNALS, args=True),
        Block("the estimator's State", estimator.state_signals, source="x"),
        Block("the plant's Measurement", MEASUREMENT_SIGNALS, source="m"),
        Block("the command chain", (controller.output, ActuatorPath.output, SafetySupervisor.output), args=True),
        Block("the plant's Applied", APPLIED_SIGNALS, source="a"),
        Block(f"controller {name}", tuple(controller.signals), obj=controller),
        *(Block(f"actuator stage {s.__name__ if isinstance(s, type) else type(s).__name__}",
                tuple(s.signals), obj=s) for s in stages),
        # declared later than the paper's record: after it, so its columns keep their positions
        Block("the plant's optional sensors", optional_measurement_signals(sensors), source="m"),
        Block(f"estimator {type(estimator).__name__}", tuple(estimator.signals), obj=estimator),
        Block("the loop's timing", TIMING_SIGNALS, args=True),
    ])


_PAPER = record_layout(estimator=Estimator, sensors=(), controller=HIFTC,
                       path=(HysteresisWrapper, FaultWrapper), controller_name="hiftc")
COLUMNS = _PAPER.names
COL = _PAPER.index
N_COLUMNS = _PAPER.n
UNITS = _PAPER.units
TIMING_COLUMNS = tuple(s.name for s in TIMING_SIGNALS)
SIGNAL_COLUMNS = tuple(c for c in COLUMNS if c not in TIMING_COLUMNS)
