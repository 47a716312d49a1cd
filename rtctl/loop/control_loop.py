"""The fixed-rate control loop: one tick, identical in every pacing mode.

    pacer.wait()                     host-clock deadline / hardware clock / lockstep
    m   = plant.read()               raw sample + its timestamp
    x   = estimator.update(m)        θ, θ̇ (filtered), z(L), z''(0) in SI
    v, tau = command(x, t, dt, fb)   controller.step (HIFTC: v of (9); BC/PDC: torque), then
                                     path.apply: injected hysteresis (5)–(6) + faults (14) —
                                     one compiled call when every block has a kernel, with the
                                     estimator in it when it has one too (rtctl.loop.fused)
    a   = safety.limit(tau, x)       saturation, slew, limits, e-stop; never NaN
    applied = plant.write(a)
    estimator.input(applied)         (if estimator.wants_input: the Kalman filter predicts with it)
    feedback = applied, clipped (a != tau or applied.saturated)   → the next step's fb
    plant.heartbeat()
    row → record buffer → telemetry.push(row)     (O(1), never blocks)

The row's columns are what the blocks declare (rtctl.run.record.record_layout,
rtctl.core.signals): one generated function, made when the loop is built,
reads them and packs the row.

ros2_control style read → update → write, with `t` the plant's sample time
since the first sample and `dt` the *measured* step (0 on the first tick).
The record buffer (`rtctl.loop.row_buffer.RowBuffer`) is preallocated — the whole
run for a programmatic run without a record directory, else a ring of a few
seconds that the record writer thread empties to disk — and each row is
packed into it whole; scalar work is plain Python floats (the
controller, the Bouc-Wen integrator and the simulator step are compiled
kernels, rtctl/core/jit.py).

Every way out of `run()` — the duration reached, a safety trip, a signal, an
exception — passes through the same `finally`: write(0), safe_stop(), and the
rows so far stay in the buffer for the recorder. A plant that raises
`PlantError` in write() (a device that already zeroed itself, e.g. a Quanser
card whose watchdog expired) trips `plant_fault` on that tick, and its row is
recorded; `final_command_nm` is then the driver's own report of what the
device holds (`plant.held_torque_nm()`, NaN if it cannot tell).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..core.interfaces import Feedback
from ..core.signals import RowLayout
from .fused import command_chain
from .row_buffer import RowBuffer
from .tick import HEAD_ARGS, TAIL_ARGS, make_step, make_tick
from ..telemetry import NullTelemetry

_clock = time.perf_counter_ns
# The row writer's (rtctl.core.signals.row_writer) arguments after (buffer, offset): the loop's values by column
# name, and the data objects blocks are read from (x: State, m: Measurement, a: Applied); the tick
# writes the head, the loop the tail after the plant's write (rtctl.loop.tick)
WRITER_ARGS = HEAD_ARGS + TAIL_ARGS
NAN = math.nan


class LoopOutcome:
    """What `ControlLoop.run` leaves behind (the rows live in `loop.rows`)."""

    __slots__ = ("n", "stop_reason", "stop_detail", "stop_tick", "final_command_nm",
                 "exception", "wall_s", "profiles")

    def __init__(self):
        self.n = 0
        self.stop_reason = "completed"
        self.stop_detail = ""
        self.stop_tick = -1
        self.final_command_nm = 0.0
        self.exception: BaseException | None = None
        self.wall_s = 0.0
        self.profiles: list = []


class ControlLoop:
    """Wires plant, estimator, controller, actuator path, safety and pacer."""

    def __init__(self, *, plant, estimator, controller, path, safety, pacer, telemetry,
                 n_ticks: int, rate_hz: float, status=None, status_hz: float = 0.0,
                 profile_hz: float = 0.0, record_profile_hz: float = 0.0, buffer: RowBuffer | None = None,
                 room_wait_s: float = 10.0, layout: RowLayout, command=None, sense=None, tick=None):
        self.plant = plant
        self.estimator = estimator
        self.controller = controller
        self.path = path
        self.safety = safety
        self.pacer = pacer
        self.telemetry = telemetry
        self.n_ticks = int(n_ticks)
        self.rate_hz = float(rate_hz)
        self.status = status
        # controller + actuator path: command(x, t, dt, fb) -> (v, tau_cmd), fused or per block
        # (the builder's, rtctl.run.builder.BuiltLoop.command; else made here)
        self.command = command if command is not None else command_chain(controller, path, fuse=False)[0]
        # estimator + command chain in one: sense(m, t, dt, fb) -> (x, v, tau_cmd), or None
        # (estimator.update, then command; rtctl.loop.fused.tick_chain)
        self.sense = sense
        self.layout = layout        # the run's declared row (rtctl.run.record.record_layout, by the builder)
        self.buffer = buffer if buffer is not None else RowBuffer(self.layout.n, max(1, self.n_ticks), bounded=False)
        if self.buffer.rows.shape[1] != self.layout.n:
            raise ValueError(f"row buffer of {self.buffer.rows.shape[1]} columns for a {self.layout.n}-column layout")
        self.rows = self.buffer.rows
        # the tick's compute and the row's head: tick(m, k, missed, t, dt, fb, j) -> (tau_cmd, tau),
        # one compiled call when the builder fused it (`tick`: rtctl.loop.fused.FusedTick), else per block
        self.tick = make_tick(plant=plant, estimator=estimator, safety=safety, command=self.command, sense=sense,
                              fused=tick, layout=layout, rows=self.rows)
        self.fused = tick if tick is not None and tick.fn is not None else None
        # lockstep (no deadlines): wait this long for the record writer when the ring is full
        self.room_wait_s = float(room_wait_s)
        self.status_every = _every(rate_hz, status_hz) if status is not None else 0
        self.profile_every = _every(rate_hz, profile_hz)
        self.record_profile_every = _every(rate_hz, record_profile_hz)

    def run(self) -> LoopOutcome:
        out = LoopOutcome()
        plant, safety, pacer, tel = self.plant, self.safety, self.pacer, self.telemetry
        rows = self.rows
        buf = self.buffer
        cap = buf.capacity
        soft = cap // 2 if buf.bounded else 1 << 62      # next row index at which to see the writer
        wait_room = 0.0 if pacer.has_deadlines or pacer.mode == "hardware" else self.room_wait_s
        n_grid = self.n_ticks
        wait = pacer.wait
        push = tel.push
        fb = Feedback()                                    # the last tick, into the next step
        live_tel = not isinstance(tel, NullTelemetry)
        status, status_every = self.status, self.status_every
        view = self.layout.view
        prof_every = self.profile_every if tel.wants_profiles else 0
        profile_due = tel.profile_due
        rec_prof_every = self.record_profile_every
        if (prof_every or rec_prof_every) and plant.beam_profile() is None:
            prof_every = rec_prof_every = 0

        i = 0
        tick_k = -1
        t_start = _clock()
        # read -> update -> write and the row, for one grid tick (rtctl.loop.tick.make_step): per
        # block, or one compiled call with the plant's read and write in it
        step, st = make_step(plant=plant, pacer=pacer, tick=self.tick, estimator=self.estimator, safety=safety,
                             fb=fb, fused=self.fused, layout=self.layout, rows=rows, t_start=t_start, clock=_clock)
        pacer.start()
        try:
            while True:
                missed = wait()
                k = pacer.k
                if k >= n_grid:
                    break
                tick_k = k
                if i >= soft:              # the ring: wake the writer; full → wait (lockstep) or trip
                    soft, _end = buf.room(i, wait_room)
                    if soft < 0:
                        safety.trip("record_failed", k, "the record writer fell "
                                    f"{cap} rows behind (disk too slow or stuck)")
                        break
                j = i % cap
                t = step(k, missed, j)
                i += 1
                buf.n = i
                if live_tel:
                    push(rows[j])
                if safety.tripped:
                    break
                # -- off the critical path: profiles and status, at a few Hz -------------
                if prof_every and profile_due(t):
                    p = plant.beam_profile()
                    if p is not None:
                        tel.profile(t, p[0], p[1])
                if rec_prof_every and k % rec_prof_every == 0:
                    p = plant.beam_profile()
                    if p is not None:
                        out.profiles.append((t, np.array(p[0], float), np.array(p[1], float)))
                if status_every and k % status_every == 0:
                    status(view(rows[j]), pacer.missed_total if pacer.has_deadlines else st.missed_total, tel)
        except BaseException as e:  # KeyboardInterrupt included: record, then re-raise
            out.exception = e
        finally:
            try:
                plant.write(0.0)
                last_written = 0.0
            except Exception:   # a dead device: safe_stop() below still disables it
                last_written = NAN
            try:
                plant.safe_stop()
            except Exception as e:  # the contract says it never raises; keep the record anyway
                if out.exception is None:
                    out.exception = e
            if last_written != last_written:      # the last write failed: ask the driver
                try:
                    last_written = float(plant.held_torque_nm())
                except Exception:   # noqa: BLE001 - unknown is reported as unknown
                    last_written = NAN
            out.wall_s = (_clock() - t_start) * 1e-9
            out.n = i
            out.final_command_nm = last_written
            if safety.tripped:
                out.stop_reason = safety.reason
                out.stop_detail = safety.detail
                out.stop_tick = safety.trip_tick
            elif out.exception is not None:
                e = out.exception
                out.stop_reason = ("signal SIGINT" if isinstance(e, KeyboardInterrupt)
                                   else f"error: {type(e).__name__}")
                out.stop_detail = str(e)
                out.stop_tick = tick_k
        return out


def _every(rate_hz: float, hz: float) -> int:
    """Ticks between events at `hz` (0 = never)."""
    if not hz or hz <= 0.0:
        return 0
    return max(1, round(rate_hz / hz))
