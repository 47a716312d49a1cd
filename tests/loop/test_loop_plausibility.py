"""Plausibility trips of the safety supervisor: a hub-angle step the actuator
cannot produce in one period, time going backwards, the sample sequence going
backwards. Each one stops the run (zero written) with its named reason; the
fastest motion the actuator *can* produce, with encoder quantisation, does not."""

from __future__ import annotations

import math
import types

import pytest

from rtctl.cli.commands.run import EXIT_TRIP, exit_code_for
from rtctl.run.config import SafetySection
from rtctl.run.runner import run
from rtctl.safety.supervisor import JUMP_FLOOR_RAD, JUMP_MARGIN, SafetySupervisor

I_HUB, TAU_MAX, H = 0.004, 1.0, 1e-3        # the rigid test hub: a_max = 250 rad/s²


def _sup():
    return SafetySupervisor(SafetySection(torque_limit_nm=TAU_MAX, stale_ticks=5), math.inf, I_HUB)


def _feed(sup, samples):
    """samples: [(seq, t, theta)] → index of the first failing sample or None."""
    for k, (seq, t, th) in enumerate(samples):
        if not sup.check_sample(types.SimpleNamespace(seq=seq, t=t, theta=th), k, 0, None):
            return k
    return None


def test_the_actuators_own_fastest_motion_passes_with_quantisation():
    a = TAU_MAX / I_HUB                                   # full torque, both ways, 1024-count encoder
    q = 2 * math.pi / 1024
    th, om, samples = 0.0, 0.0, []
    for k in range(2000):
        samples.append((k, k * H, round(th / q) * q))
        acc = a if (k // 250) % 2 == 0 else -a
        th += om * H + 0.5 * acc * H * H
        om += acc * H
    assert _feed(_sup(), samples) is None


@pytest.mark.parametrize("spike", [0.3, -0.3, 0.05])
def test_a_spike_trips_theta_jump(spike):
    samples = [(k, k * H, 0.1 + 0.2 * k * H) for k in range(100)]    # a steady 0.2 rad/s move
    samples[60] = (60, 60 * H, samples[60][2] + spike)
    sup = _sup()
    assert _feed(sup, samples) == 60
    assert sup.reason == "theta_jump" and sup.trip_tick == 60
    # the bound the detail names is the actuator's: margin · a_max · dt² + floor
    assert f"{JUMP_MARGIN * TAU_MAX / I_HUB * H * H + JUMP_FLOOR_RAD:.4f} rad at most" in sup.detail


def test_an_offset_after_a_missed_period_still_trips():
    samples = [(k, k * H, 0.0) for k in range(50)] + [(51, 51 * H, 0.3)]   # one period lost, then +0.3 rad
    sup = _sup()
    assert _feed(sup, samples) == 50 and sup.reason == "theta_jump"


def test_after_a_long_stall_a_large_but_possible_move_passes():
    a = TAU_MAX / I_HUB
    samples = [(k, k * H, 0.0) for k in range(50)]
    dt = 0.06                                             # a 60 ms host stall, full torque meanwhile
    samples.append((50 + 60, 49 * H + dt, 0.5 * a * dt * dt))     # 0.45 rad: the actuator can do it
    assert _feed(_sup(), samples) is None


def test_time_backwards_trips():
    samples = [(k, k * H, 0.0) for k in range(20)] + [(20, 19 * H - 1.0, 0.0)]
    sup = _sup()
    assert _feed(sup, samples) == 20 and sup.reason == "time_backwards"


def test_sequence_backwards_trips_but_a_32_bit_wrap_does_not():
    samples = [(5000 + k, k * H, 0.0) for k in range(20)] + [(4019, 20 * H, 0.0)]   # back 1000
    sup = _sup()
    assert _feed(sup, samples) == 20 and sup.reason == "seq_backwards"
    wrap = [((2 ** 32 - 10 + k) % 2 ** 32, k * H, 0.0) for k in range(20)]
    assert _feed(_sup(), wrap) is None


class _Glitch:
    """Wraps the rigid test plant; from read `at` on, `edit(m)` alters the sample."""

    def __init__(self, plant, at, edit):
        self._p, self._at, self._edit, self._n = plant, at, edit, 0

    def read(self):
        m = self._p.read()
        self._n += 1
        if self._n > self._at:
            self._edit(m)
        return m

    def __getattr__(self, name):
        return getattr(self._p, name)


@pytest.mark.parametrize("reason, edit", [
    ("theta_jump", lambda m: setattr(m, "theta", m.theta + 0.3)),
    ("time_backwards", lambda m: setattr(m, "t", m.t - 1.0)),
    ("seq_backwards", lambda m: setattr(m, "seq", m.seq - 1000)),
])
def test_each_plausibility_trip_stops_the_run(reason, edit, rigid_plant, pd_controller, lockstep_cfg):
    inner = rigid_plant(I=I_HUB)
    res = run(lockstep_cfg(), plant=_Glitch(inner, 300, edit), controller=pd_controller(), record_dir=None)
    s = res.summary
    assert s["stop_reason"] == reason and s["stop_tick"] == 300, s["stop_detail"]
    assert res.col("tau")[-1] == 0.0 and inner.writes[-1] == 0.0 and inner.safe_stops >= 1
    assert exit_code_for(reason) == EXIT_TRIP
