"""A short compare of one scenario through the runner: table.json, table.md, figures."""

import json
import math

import pytest

from rtctl.study.scenarios import load_scenarios
from rtctl.study.study import run_study, write_tables
from rtctl.study.figures import write_figures

SCEN = '''
[[scenario]]
name = "short"
duration_s = 1.5
rate_hz = 500.0
initial_tip_m = 0.02
bouc_wen = {mu1 = 0.3, mu2 = 0.3}
faults = [{start = 0.2, end = 0.6, sigma = 0.5, bias = 0.05, bias_decay = 0.2}]
'''


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    d = tmp_path_factory.mktemp("cmp")
    f = d / "s.toml"
    f.write_text(SCEN)
    scen = load_scenarios(str(f))
    lines = []
    st = run_study(scen, ("hiftc-tuned", "pdc"), jobs=1, figures=True, faults_dir=d / "faults",
                   on_scenario=lambda k, n, s, rows, el: lines.append((k, n, s.name, sorted(rows))))
    return st, d, lines


def test_table_json_structure(study):
    st, d, lines = study
    md, js = write_tables(st, d / "out")
    data = json.loads(js.read_text())
    assert set(data) >= {"criteria", "results"}
    assert data["criteria"]["applies_to"] == "hiftc-tuned"
    assert len(data["results"]) == 2
    for r in data["results"]:
        assert set(r) >= {"scenario", "params", "controller", "metrics", "pass"}
        assert r["scenario"] == "short" and isinstance(r["pass"], bool)
        for k in ("initial_tip_m", "rate_hz", "theta_d", "faults", "mu1", "mu2"):
            assert k in r["params"]
        assert r["params"]["rate_hz"] == 500.0 and r["params"]["faults"] == "windows"
        for k in ("overshoot_pct", "settling_time_s", "steady_state_error_rad", "max_abs_tip_m",
                  "tip_below_1mm_after_s", "max_abs_tip_after_1p5s_m", "max_abs_tip_after_2p5s_m",
                  "peak_abs_torque_nm", "torque_energy"):
            assert k in r["metrics"]
        assert r["metrics"]["max_abs_tip_after_2p5s_m"] is None     # a 1.5 s run has no t > 2.5 s
        assert r["pass"] == (not r["failed"])
        assert r["stop_reason"] == "completed"
    assert {r["controller"] for r in data["results"]} == {"hiftc-tuned", "pdc"}
    assert "| short | hiftc-tuned |" in md.read_text()
    assert lines == [(1, 1, "short", ["hiftc-tuned", "pdc"])]
    assert (d / "faults" / "short.faults.toml").exists()


def test_runs_saw_the_fault_window_and_the_reference(study):
    st, d, _ = study
    o = st.outcomes[("short", "hiftc-tuned")]
    t, fa = o.traces["t"], o.traces["fault_active"]
    on = t[fa > 0.5]
    assert on.min() == pytest.approx(0.2, abs=2e-3) and on.max() == pytest.approx(0.598, abs=3e-3)
    assert abs(o.traces["theta"][-1] - math.pi / 12) < 0.02
    assert o.profiles is not None and o.profiles[2].shape[1] == len(o.profiles[1])


def test_figures_written(study):
    st, d, _ = study
    s = st.scenarios[0]
    paths = write_figures(s, {c: st.outcomes[(s.name, c)] for c in st.controllers}, d / "fig")
    names = sorted(p.name for p in paths)
    assert names == ["short-fig2-surface.png", "short-fig3-theta.png", "short-fig4-tip.png",
                     "short-fig5-inputs.png"]
    for p in paths:
        b = p.read_bytes()
        assert b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) > 5000
