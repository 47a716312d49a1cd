"""Fault model (14), the paper's schedule (42), window lists, random schedules, specs."""

import math

import pytest

from rtctl.actuation.base import ActuatorPath
from rtctl.actuation.build import build_actuator_path, find_wrapper, parse_fault_spec
from rtctl.actuation.faults import FaultWindow, FaultWrapper, RandomFaultSpec, RandomSchedule, WindowSchedule
from rtctl.actuation.hysteresis import BoucWenParams, HysteresisWrapper
from rtctl.core.errors import ConfigError


def _ticks(rate_hz, seconds):
    dt = 1.0 / rate_hz
    return [(k, k * dt) for k in range(int(seconds * rate_hz) + 1)]


@pytest.mark.parametrize("rate_hz", [1000.0, 500.0, 300.0])
def test_paper_schedule_42_switches_at_the_right_ticks(rate_hz):
    fw = FaultWrapper(ActuatorPath(), parse_fault_spec("paper"))
    events = []
    for k, t in _ticks(rate_hz, 5.0):
        tau = fw.apply(1.0, t, 1.0 / rate_hz)
        g = math.floor(round(t * rate_hz) / rate_hz + 1e-12)   # [g-1, g) with g odd <=> floor(t) even
        faulty = g % 2 == 0
        assert fw.fault_active == faulty, (k, t)
        if faulty:   # (42): 0.5 u_f + 0.1 e^{-0.2 t}
            assert tau == pytest.approx(0.5 + 0.1 * math.exp(-0.2 * t), rel=1e-15)
            assert fw.sigma == 0.5 and fw.bias == pytest.approx(0.1 * math.exp(-0.2 * t))
        else:
            assert tau == 1.0 and fw.sigma == 1.0 and fw.bias == 0.0
        if fw.transition():
            events.append((k, fw.transition()))
    r = int(rate_hz)
    # opens at tick 0 (t = 0), closes at t = 1, opens at 2, ... at exactly tick round(edge*rate)
    assert events == [(0, 1), (r, -1), (2 * r, 1), (3 * r, -1), (4 * r, 1), (5 * r, -1)]


def test_window_list_edges_bias_decay_and_text():
    sched = WindowSchedule([FaultWindow(0.25, 0.5, 0.8, -0.2, 1.0), FaultWindow(0.5, 0.75, 0.3, 0.0, 0.0)])
    fw = FaultWrapper(ActuatorPath(), sched)
    seen = {}
    for k, t in _ticks(1000.0, 1.0):
        tau = fw.apply(2.0, t, 1e-3)
        seen[k] = (fw.fault_active, fw.transition(), tau)
    assert seen[249][0] is False and seen[250][:2] == (True, 1)
    assert seen[250][2] == pytest.approx(0.8 * 2.0 - 0.2 * math.exp(-0.25))
    assert seen[499][2] == pytest.approx(0.8 * 2.0 - 0.2 * math.exp(-0.499))
    assert seen[500][:2] == (True, 1) and seen[500][2] == pytest.approx(0.6)   # back-to-back: a new window
    assert seen[749][0] is True and seen[750][:2] == (False, -1) and seen[750][2] == 2.0
    fw.reset()
    fw.apply(1.0, 0.3, 1e-3)
    assert "opened" in fw.transition_text(0.3)
    d = {s.name: getattr(fw, s.source_attr) for s in fw.signals}      # what the record reads
    assert d == {"sigma": 0.8, "bias": pytest.approx(-0.2 * math.exp(-0.3)), "fault_active": True}


def test_random_schedule_seeded_within_ranges_and_query_independent():
    spec = RandomFaultSpec(seed=7, rate=2.0, duration_min=0.1, duration_max=0.3, sigma_min=0.4,
                           sigma_max=0.9, bias_min=-0.05, bias_max=0.05, bias_decay=0.1)
    a = RandomSchedule(spec).windows_until(30.0)
    s2 = RandomSchedule(spec)                 # queried tick by tick instead
    for k in range(30001):
        s2.window_at(k * 1e-3)
    b = s2.windows_until(30.0)
    assert a == b and len(a) > 20
    for w, nxt in zip(a, a[1:]):
        assert 0.1 <= w.end - w.start <= 0.3 and 0.4 <= w.sigma <= 0.9 and -0.05 <= w.bias <= 0.05
        assert w.end <= nxt.start
    assert RandomSchedule(spec.__class__(seed=8, rate=2.0)).windows_until(30.0) != a
    # the spec string gives the same schedule
    c = parse_fault_spec("random:seed=7,rate=2,duration=0.1..0.3,sigma=0.4..0.9,bias=-0.05..0.05,decay=0.1")
    assert c.windows_until(30.0) == a


def test_build_path_order_faults_of_hysteresis():
    path = build_actuator_path(BoucWenParams(), "paper")
    hw = find_wrapper(path, HysteresisWrapper)
    tau = path.apply(0.4, 0.5, 1e-3)
    assert tau == pytest.approx(0.5 * hw.u_f + 0.1 * math.exp(-0.1))    # (14) on (5)
    vals = [getattr(st, s.source_attr) for st in path.stages() for s in st.signals]   # innermost first
    assert vals == [hw.zeta, hw.u_f, 0.5, pytest.approx(0.1 * math.exp(-0.1)), True]
    assert type(build_actuator_path(None, "none")) is ActuatorPath


def test_window_file(tmp_path):
    f = tmp_path / "w.toml"
    f.write_text("[[window]]\nstart = 1.0\nend = 2.0\nsigma = 0.5\nbias = 0.1\nbias_decay = 0.2\n")
    s = parse_fault_spec(str(f))
    assert s.windows == [FaultWindow(1.0, 2.0, 0.5, 0.1, 0.2)]
    f.write_text("[[window]]\nstart = 1.0\nend = 2.0\nsigma = 1.5\n")
    with pytest.raises(ConfigError, match=r"window\[0\]\.sigma = 1.5 is out of range; allowed: > 0 and <= 1"):
        parse_fault_spec(str(f))


@pytest.mark.parametrize("spec,needle", [
    ("random:rate=-1", "rate = -1.0 is out of range; allowed: > 0"),
    ("random:seed=x", "seed"),
    ("random:sigma=0.9..0.2", "sigma_min"),
    ("random:sigma=0..0.5", "sigma_min = 0.0 is out of range"),
    ("random:wobble=3", "unknown key actuator.faults.random.wobble"),
    ("sometimes", "not a fault spec"),
    ("missing_file.toml", "not found"),
])
def test_bad_fault_specs_one_line(spec, needle):
    with pytest.raises(ConfigError) as e:
        parse_fault_spec(spec)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_overlapping_windows_rejected():
    with pytest.raises(ConfigError, match="overlap"):
        WindowSchedule([FaultWindow(0.0, 1.0), FaultWindow(0.5, 2.0)])


def test_file_named_random_is_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "random_faults.toml").write_text("[[window]]\nstart = 0.5\nend = 0.6\n")
    assert parse_fault_spec("random_faults.toml").windows == [FaultWindow(0.5, 0.6)]
    assert parse_fault_spec("random").spec == RandomFaultSpec()
