"""Defects a new rig owner hit in compare and tune (#23)."""

import json

import pytest

from rtctl.cli.main import main
from rtctl.core.registry import CONTROLLERS
from rtctl.study.study import TUNED, tuned_name

SCEN = '''
[[scenario]]
name = "o1"
duration_s = 0.4
rate_hz = 500.0
faults = "none"
'''


@pytest.fixture
def scen(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(SCEN)
    return f


def test_an_alias_of_hiftc_tuned_is_judged_as_hiftc_tuned(scen, tmp_path, capsys):
    assert CONTROLLERS.canonical("hiftc") == TUNED and CONTROLLERS.canonical("pdc") == "pdc"
    assert tuned_name(("pdc", "hiftc")) == "hiftc" and tuned_name(("pdc",)) is None
    out = tmp_path / "out"
    main(["compare", "--scenario", str(scen), "--controller", "hiftc", "--jobs", "1",
          "--out", str(out), "--figures", "off"])
    assert "was not run" not in capsys.readouterr().err
    data = json.loads((out / "table.json").read_text())
    row = data["results"][0]
    assert data["tuned_all_pass"] is row["pass"]


# -- tune ----------------------------------------------------------------------------

SPACE = '''
beta2 = {low = 40.0, high = 160.0, log = true}
alpha = {low = 1.0, high = 3.0}
'''


def _tune(tmp_path, out, *extra):
    s = tmp_path / "s.toml"
    s.write_text(SCEN)
    sp = tmp_path / "space.toml"
    sp.write_text(SPACE)
    return main(["tune", "--scenario", str(s), "--space", str(sp), "--jobs", "1", "--out", str(out), *extra])


def test_tune_plots_draw_every_trial_with_units_and_whole_trial_ticks(tmp_path):
    optuna = pytest.importorskip("optuna")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rtctl.study.tune import Dim, TuneResult, _margin_axis, _param_axis, param_label, write_plots

    values = [-10.0, -3.2, 0.3, -0.7, -10.0, 0.1, -1.5, -10.0]    # an 8-trial tune, mostly failing
    study = optuna.create_study(direction="maximize")
    space = {"beta2": Dim(40.0, 160.0, log=True), "reference_time_s": Dim(0.3, 1.2)}
    dists = {"beta2": optuna.distributions.FloatDistribution(40.0, 160.0, log=True),
             "reference_time_s": optuna.distributions.FloatDistribution(0.3, 1.2)}
    for i, v in enumerate(values):
        study.add_trial(optuna.trial.create_trial(params={"beta2": 40.0 + 10 * i, "reference_time_s": 0.4 + 0.1 * i},
                                                  distributions=dists, value=v))
    best = {"number": 2, "params": study.trials[2].params, "margin": 0.3}
    paths = write_plots(TuneResult(study, space, best, 1.0, 8), tmp_path)
    assert [p.name for p in paths] == ["history.png", "slice.png"] and all(p.stat().st_size for p in paths)

    fig, ax = plt.subplots()
    _margin_axis(ax, values)
    lo, hi = ax.get_ylim()
    assert lo < min(values) and hi >= 1.0                     # every trial inside the axis (was [-1, 1])
    _param_axis(ax, space["beta2"], "beta2")
    fig.canvas.draw()
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_text()]
    assert len(labels) >= 2, labels                           # a log axis under a decade keeps labels
    assert param_label("reference_time_s") == "reference_time_s [s]"
    assert "[" in param_label("beta2") and param_label("strain_corner_rad_s").endswith("[rad/s]")
    plt.close(fig)


def test_best_toml_extends_the_tuned_file_by_a_relative_path(tmp_path):
    pytest.importorskip("optuna")
    site = tmp_path / "site" / "site.toml"
    site.parent.mkdir()
    site.write_text('extends = "paper-sim"\n')
    out = tmp_path / "tuned"
    assert _tune(tmp_path, out, "--trials", "1", "--config", str(site)) in (0, 1)
    best = (out / "best.toml").read_text()
    assert 'extends = "../site/site.toml"' in best.splitlines()
    from rtctl.run.config import load_run_config
    load_run_config(str(out / "best.toml"))                  # it loads from its own directory


def test_resume_mismatch_names_what_changed(tmp_path, capsys):
    pytest.importorskip("optuna")
    out = tmp_path / "a"
    assert _tune(tmp_path, out, "--trials", "1") in (0, 1)
    capsys.readouterr()
    rc = _tune(tmp_path, tmp_path / "b", "--trials", "1", "--seed", "6", "--resume",
               "--storage", str(out / "study.journal"))
    err = capsys.readouterr().err
    assert rc == 2 and "its seed differ" in err and err.count("\n") == 1


def test_empty_space_file_message_has_balanced_braces(tmp_path, capsys):
    from rtctl.core.errors import ConfigError
    from rtctl.study.tune import load_space
    sp = tmp_path / "empty.toml"
    sp.write_text("")
    with pytest.raises(ConfigError) as e:
        load_space(str(sp), "hiftc-tuned")
    assert str(e.value).endswith("log = true}")


# -- compare figures -------------------------------------------------------------------

def test_fig4_draws_the_scenarios_own_tip_criteria(tmp_path, monkeypatch):
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.axes import Axes
    from rtctl.study.scenarios import load_scenarios
    from rtctl.study.study import tip_criteria
    big = next(s for s in load_scenarios("paper") if s.initial_tip_m >= 0.05)
    assert tip_criteria(big) == [(1.5, 2e-3), (2.5, 1e-3)]         # the 88 mm case: two, neither +-1 mm at 1.5 s
    drawn = []
    real = Axes.hlines
    monkeypatch.setattr(Axes, "hlines", lambda self, y, a, b, **k: drawn.append((tuple(y), a)) or real(self, y, a, b, **k))
    f = tmp_path / "big.toml"
    f.write_text('[[scenario]]\nname = "big"\nduration_s = 3.0\nrate_hz = 500.0\ninitial_tip_m = 0.088\n')
    main(["compare", "--scenario", str(f), "--controller", "hiftc-tuned,pdc", "--jobs", "1",
          "--out", str(tmp_path / "o"), "--figures", "on"])
    assert ((-2.0, 2.0), 1.5) in drawn and ((-1.0, 1.0), 2.5) in drawn
    assert (tmp_path / "o" / "big-fig4-tip.png").stat().st_size > 0


def test_compare_colours_of_hiftc_paper_and_pdc_are_far_apart():
    from matplotlib.colors import to_rgb
    colors = CONTROLLERS.colors()
    a, b = to_rgb(colors["hiftc-paper"]), to_rgb(colors["pdc"])
    assert sum((x - y) ** 2 for x, y in zip(a, b)) ** 0.5 > 0.5     # tab:orange vs tab:red: 0.39
