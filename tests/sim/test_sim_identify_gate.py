"""The quality gate of `rtctl identify`: a record that cannot identify a
parameter ends non-zero with the reason; a fit above the documented NRMSE
thresholds says so on its last line, is marked refused_by_identify (the
loaders refuse it) and exits 1."""

from __future__ import annotations

import pytest

from rtctl.cli.main import main as cli
from rtctl.run.config import load_run_config
from rtctl.core.errors import ConfigError
from rtctl.rig import load_rig
from sim_backend.identify import GATE_NRMSE, SCREEN_STARTS, candidate_starts
from sim_backend.recording import load_recording
from sim_backend.rig_model import RigModel, base_config
from sim_backend.identify_check import hidden_draw, record_sim, rewrite_ticks as _rewrite


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return record_sim(hidden_draw(5), tmp_path_factory.mktemp("good"), 2.0, "multisine", 5)


def test_constant_gauge_ends_nonzero_with_the_reason(capsys, tmp_path, good):
    def dead_gauge(cols):
        cols["strain_v"][:] = 0.0125
    d = _rewrite(good, tmp_path / "dead", dead_gauge)
    assert cli(["identify", str(d), "--config", "rotflex", "--out", str(tmp_path / "o.toml"), "-q"]) == 2
    line = capsys.readouterr().err.strip()
    assert line.startswith("rtctl: error: ") and "no gauge excitation" in line
    assert "strain_gain_v_per_curvature" in line and "constant" in line
    assert not (tmp_path / "o.toml").exists()


def test_a_fit_the_model_cannot_describe_is_refused(capsys, tmp_path, good):
    # the gauge's samples reversed in time: no link model explains them
    def scrambled(cols):
        cols["strain_v"][:] = cols["strain_v"][::-1].copy()
    d = _rewrite(good, tmp_path / "bad", scrambled)
    out = tmp_path / "fit.toml"
    assert cli(["identify", str(d), "--config", "rotflex", "--out", str(out), "-q"]) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("rtctl identify: REFUSED") and "NRMSE strain_v" in last
    assert f"> {100 * GATE_NRMSE['strain_v']:.3g} %" in last
    for path in (out, out.with_name("fit.rig.toml")):
        assert path.read_text().startswith("refused_by_identify = ")
    with pytest.raises(ConfigError, match="refused this fit"):
        load_run_config(str(out))
    with pytest.raises(ConfigError, match="refused this fit"):
        load_rig(str(out.with_name("fit.rig.toml")))
    # the explicit override: delete the line
    text = out.read_text().splitlines()
    out.write_text("\n".join(line for line in text if not line.startswith("refused_by_identify")) + "\n")
    rig = out.with_name("fit.rig.toml")
    rig.write_text("\n".join(line for line in rig.read_text().splitlines()
                             if not line.startswith("refused_by_identify")) + "\n")
    load_run_config(str(out))


def test_a_good_record_is_accepted_on_the_last_line(capsys, tmp_path, good):
    out = tmp_path / "fit.toml"
    assert cli(["identify", str(good), "--config", "rotflex", "--out", str(out), "-q",
                "--span", "0:1.5", "--holdout-span", "1.5:2"]) == 0
    text = capsys.readouterr().out
    last = text.strip().splitlines()[-1]
    assert last.startswith("rtctl identify: accepted — held-out NRMSE"), last
    assert "a link 10 % heavier than stated scales EI, c, I, friction and motor_k_t by 10 %" in text
    assert "refused_by_identify" not in out.read_text()
    load_run_config(str(out))


def test_the_base_config_is_among_the_starts(good):
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    base = model.base_values()
    first = dict(base, EI=1.5 * base["EI"])
    keys = ["EI", "I", "c", "strain_gain_v_per_curvature"]
    starts = candidate_starts(model, [load_recording(good)], base, first, keys)
    assert starts[0] == ("BASE", base)
    assert starts[1] == ("spectrum peaks", first)
    assert all(label.startswith("screen") for label, _ in starts[2:]) and len(starts) == 2 + SCREEN_STARTS
    assert len({tuple(sorted(v.items())) for _, v in starts}) == len(starts)


def test_a_fitted_span_must_start_at_the_record_start(capsys, tmp_path, good):
    assert cli(["identify", str(good), "--config", "rotflex", "--out", str(tmp_path / "o.toml"), "-q",
                "--span", "0.5:2"]) == 2
    assert "starts at the record's start" in capsys.readouterr().err


def test_a_held_out_span_without_motion_is_judged_on_the_sensors_scale(capsys, tmp_path, good):
    # the record's first 0.4 s are rest (excite's quiet_s): θ never leaves its count and the
    # gauge its noise, so NRMSE is noise over noise; the RMS residual is judged instead, and the
    # model that predicts rest there passes
    out = tmp_path / "fit.toml"
    assert cli(["identify", str(good), "--config", "rotflex", "--out", str(out), "-q",
                "--holdout-span", "0:0.4"]) == 0
    text = capsys.readouterr().out
    last = text.strip().splitlines()[-1]
    assert last.startswith("rtctl identify: accepted"), last
    assert "theta without motion: RMS residual" in last and "strain_v without motion: RMS residual" in last
    assert "judged on the sensor's scale instead" in text


def test_a_held_out_hub_without_motion_the_model_moves_is_refused(capsys, tmp_path, good):
    # the held-out record's hub held by a hand (θ constant) while the command drives it:
    # θ's NRMSE is unbounded noise over no signal; on the encoder's scale the residual is
    # far above 3 × q/√12, so the fit is refused with that reason and exit 1
    def held(cols):
        col = "theta_meas" if "theta_meas" in cols else "theta"
        cols[col][:] = cols[col][0]
    d = _rewrite(good, tmp_path / "held", held)
    out = tmp_path / "fit.toml"
    assert cli(["identify", str(good), "--config", "rotflex", "--out", str(out), "-q",
                "--holdout", str(d)]) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("rtctl identify: REFUSED") and "held-out theta without motion: RMS residual" in last
    assert out.read_text().startswith("refused_by_identify = ")
