"""The tick's compute — the sample checks, the estimate, the command chain, the
safety limit and the record row's head — as one callable the loop calls,
`tick(m, k, missed, t, dt, fb, j) -> (tau_cmd, tau)`, per block or as one compiled call.

The row is written in two parts: the head (every column known before the plant's
write: the tick, the estimate, the sample, the command chain and its blocks'
signals) by the tick into ring row j, the tail (what the plant applied, the
loop's timing) by the loop after the write (`tail_writer`). Per block, the head
is one generated `pack_into` (rtctl.core.signals.row_writer) after the blocks'
methods: safety.check_sample, estimator.update, the command chain (fused or not,
rtctl.loop.fused), safety.limit.

Fused (`FusedTick`, when the estimator, the controller, every stage and the
safety supervisor declare kernels): one generated kernel runs the supervisor's
`sample_check`, the estimator's kernel, the chain, the supervisor's `limit_step`,
and writes the row's head into the ring, all on the blocks' own buffers (the
slabs of rtctl.loop.fused). The same kernels in the same order as per block: the
record is the per-block record to the bit (tests/loop/test_loop_fused.py). A tick
the call does not finish goes back to Python where the per-block path would have
been: a trip of the sample checks (latched with its detail, then the estimator's
method, as per block), a tick the estimator leaves to its Python path (its
method, then the chain on its estimate in the chain's own call, then
safety.limit), a trip of the limit (latched; the call already wrote the row
with tau 0). The supervisor's flags (tripped, an e-stop request, the plant's
stop reason) are read in Python before the call; any of them: the per-block
path (check_sample refuses, trips, and the actuator gets 0).

Around the tick, the loop's step (`make_step`, `step(k, missed, j) -> t`): the
plant's read, the tick, the plant's write, the estimator's input, the feedback
and the row's tail — per block, or, when the plant declares kernels for its
read and write too (`Plant.kernel`: the simulator in lockstep), one compiled
call for all of it (`FusedTick.bind_step`, rtctl.loop.fused), the ticks it
leaves to Python going through the per-block step or its parts.
"""

from __future__ import annotations

import math
import time

from ..core.errors import PlantError
from ..core.plant import Plant
from ..core.signals import RowLayout, row_writer

NAN = math.nan

# the one column a step with the plant in the fused call leaves to the loop (its own compute time)
TIMING_COLUMN = "compute_us"
# the row writer's arguments for the head (the tick's) and the tail (the loop's, after the write)
HEAD_ARGS = ("tick", "t", "x", "m", "v_cmd", "tau_cmd", "tau")
TAIL_ARGS = ("a", "wake_latency_us", "compute_us", "missed", "wall_s")


def tail_columns(layout: RowLayout) -> list[str]:
    """The columns written after the plant's write: the Applied's and the loop's timing."""
    out = []
    for b in layout.blocks:
        for s in b.signals:
            if b.source in TAIL_ARGS or (b.args and s.source_attr in TAIL_ARGS):
                out.append(s.name)
    return out


def tail_writer(layout: RowLayout):
    """tail(buf, offset, a, wake_latency_us, compute_us, missed, wall_s): the row's tail."""
    return row_writer(layout, TAIL_ARGS, tail_columns(layout))


def head_writer(layout: RowLayout):
    """head(buf, offset, tick, t, x, m, v_cmd, tau_cmd, tau): every other column."""
    tail = set(tail_columns(layout))
    return row_writer(layout, HEAD_ARGS, [n for n in layout.names if n not in tail])


def make_tick(*, plant, estimator, safety, command, sense, fused, layout: RowLayout, rows):
    """The loop's tick: the fused one where `fused` (a FusedTick) compiled for this layout, else
    per block. rows: the ring (float64, C order); j below is the row index in it."""
    head = head_writer(layout)
    view = memoryview(rows).cast("B")
    stride = 8 * layout.n
    est_update, check_sample, limit = estimator.update, safety.check_sample, safety.limit

    def per_block(m, k, missed, t, dt, fb, j):
        if check_sample(m, k, missed, plant.stop_reason):
            if sense is not None:       # the estimator in the command chain's call
                x, v, tau_cmd = sense(m, t, dt, fb)
            else:
                x = est_update(m, t, dt)
                v, tau_cmd = command(x, t, dt, fb)
            tau = limit(tau_cmd, x, k, dt, getattr(estimator, "bias", NAN))     # d̂, for the bias bound
        else:
            x = est_update(m, t, dt)
            v = tau_cmd = tau = 0.0
        head(view, j * stride, k, t, x, m, v, tau_cmd, tau)
        return tau_cmd, tau

    if fused is None or fused.fn is None:
        return per_block
    return fused.bind(plant=plant, rows=rows, view=view, head=head, stride=stride, command=command,
                      per_block=per_block)


class StepState:
    """What the steps keep between ticks, and what the loop reads of them."""

    __slots__ = ("first", "t_first", "t_prev", "seq_prev", "missed_total")

    def __init__(self):
        self.first = True             # no sample yet: the next read is the first
        self.t_first = NAN            # the first sample's time (t counts from it)
        self.t_prev = 0.0
        self.seq_prev = None          # the device clock's last sequence number (hardware pacing)
        self.missed_total = 0         # the device clock's lost samples so far


def make_step(*, plant, pacer, tick, estimator, safety, fb, fused, layout: RowLayout, rows, t_start: int,
              clock=time.perf_counter_ns):
    """The loop's step, `step(k, missed, j) -> t`: read -> update -> write for grid tick k
    into ring row j (`missed`: the pacer's), the row whole; t the sample's time since the
    first. Per block: plant.read(), `tick` (per block or fused), plant.write(), the
    estimator's input, the feedback, the plant's heartbeat, the row's tail. With the
    plant's kernels in the fused tick (FusedTick.bind_step): one compiled call, the
    per-block step for the ticks it leaves to Python. Returns (step, StepState)."""
    st = StepState()
    read, write = plant.read, plant.write
    hardware = pacer.mode == "hardware"
    est_input = estimator.input if estimator.wants_input else None
    # the base's heartbeat does nothing: skip it (judged on the method the loop calls,
    # so a delegating wrapper's inner plant decides, not the wrapper's class)
    heartbeat = plant.heartbeat
    beat = getattr(heartbeat, "__func__", None) is not Plant.heartbeat
    write_tail = tail_writer(layout)
    view = memoryview(rows).cast("B")
    stride = 8 * layout.n
    trip = safety.trip

    def finish(k, missed, j, t, t_read, tau_cmd, tau):
        """write, the feedback the next step gets, the row's tail."""
        t_comp = clock()
        try:
            applied = write(tau)
            if est_input is not None:
                est_input(applied)
        except PlantError as e:    # the device refused (it may have zeroed itself)
            trip("plant_fault", k, str(e))
            applied = _FAILED_WRITE
        fb.saturated = tau != tau_cmd or applied.saturated
        fb.applied_nm = applied.torque_nm
        if beat:
            heartbeat()
        st.t_prev = t
        lat = pacer.latency_ns
        write_tail(view, j * stride, applied,          # TAIL_ARGS
                   lat * 1e-3 if lat >= 0 else NAN, (t_comp - t_read) * 1e-3, missed, (t_read - t_start) * 1e-9)

    def per_block(k, missed, j):
        m = read()
        t_read = clock()
        if st.first:
            st.first = False
            pacer.anchor(t_read)
            st.t_first = m.t
            t = dt = 0.0
        else:
            t = m.t - st.t_first
            dt = t - st.t_prev
        if hardware:
            if st.seq_prev is not None:
                gap = m.seq - st.seq_prev - 1     # the device clock's lost samples
                missed = gap if gap > 0 else 0
                st.missed_total += missed
            st.seq_prev = m.seq
        tau_cmd, tau = tick(m, k, missed, t, dt, fb, j)
        finish(k, missed, j, t, t_read, tau_cmd, tau)
        return t

    step = None
    if fused is not None and fused.plant_fn is not None:
        step = fused.bind_step(plant=plant, fb=fb, per_block_step=per_block, finish=finish, st=st, clock=clock,
                               pacer=pacer, t_start=t_start, compute_at=8 * layout.index[TIMING_COLUMN], view=view)
    return (step or per_block), st


class _FailedWrite:
    """`Applied` of a write the device refused: nothing known was applied."""
    torque_nm = NAN
    volts = NAN
    saturated = False
    enabled = False


_FAILED_WRITE = _FailedWrite()
