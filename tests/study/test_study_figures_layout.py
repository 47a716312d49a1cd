"""The figures' layout (issue 13): Fig. 2's panels on one z scale, Fig. 3's 2 %
band visible in a zoom, titles and legends off the traces, units on every
axis. Checked on the matplotlib figures write_figures saves."""

import math

import matplotlib.figure
import pytest

from rtctl.study.figures import write_figures
from rtctl.study.scenarios import load_scenarios
from rtctl.study.study import run_study

SCEN = '''
[[scenario]]
name = "layout"
duration_s = 1.0
rate_hz = 500.0
initial_tip_m = 0.02
faults = [{start = 0.2, end = 0.6, sigma = 0.5, bias = 0.05, bias_decay = 0.2}]
'''


@pytest.fixture(scope="module")
def figures(tmp_path_factory):
    d = tmp_path_factory.mktemp("figs")
    (d / "s.toml").write_text(SCEN)
    scen = load_scenarios(str(d / "s.toml"))
    st = run_study(scen, ("hiftc-tuned", "hiftc-paper", "pdc"), jobs=1, figures=True, faults_dir=d / "faults")
    saved = {}
    original = matplotlib.figure.Figure.savefig

    def keep(fig, path, *a, **k):
        saved[str(path).rsplit("-", 1)[-1]] = fig
        return original(fig, path, *a, **k)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(matplotlib.figure.Figure, "savefig", keep)
        s = scen[0]
        write_figures(s, {c: st.outcomes[(s.name, c)] for c in st.controllers}, d)
    return s, saved


def test_fig2_panels_share_one_z_scale(figures):
    _, saved = figures
    axes = saved["surface.png"].axes
    assert len(axes) == 2 and axes[0].get_zlim() == axes[1].get_zlim()
    assert all("[mm]" in ax.get_zlabel() for ax in axes)


def test_fig3_zoom_shows_the_2_percent_band(figures):
    s, saved = figures
    main, zoom = saved["theta.png"].axes
    band = 0.02 * s.theta_d
    lo, hi = zoom.get_ylim()
    assert lo < s.theta_d - band and s.theta_d + band < hi and hi - lo <= 12 * band   # the band is ≥ 1/6 of it
    assert "mrad" in zoom.get_title() and "2 %" in zoom.get_title()


@pytest.mark.parametrize("tag", ["theta.png", "tip.png"])
def test_titles_and_legends_stay_off_the_traces(figures, tag):
    fig = figures[1][tag]
    assert all(ax.get_legend() is None for ax in fig.axes) and fig.legends      # legend beside the panels
    assert "\n" in fig._suptitle.get_text()                                      # two lines: fits the width
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    canvas = FigureCanvasAgg(fig)                 # the figure was closed after saving
    canvas.draw()
    r = canvas.get_renderer()
    width = fig.bbox.width
    assert fig._suptitle.get_window_extent(r).x1 <= width + 1                    # not cut at the right edge


def test_fig4_zoom_and_fig5_axes_have_units(figures):
    _, saved = figures
    assert "mm" in saved["tip.png"].axes[1].get_title()
    assert all(ax.get_ylabel() == "hub torque [N m]" for ax in saved["inputs.png"].axes)
    assert not math.isnan(saved["inputs.png"].axes[0].get_ylim()[0])
