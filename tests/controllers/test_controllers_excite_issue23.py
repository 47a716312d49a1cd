"""An excite run as a new rig owner starts it (#23): no injection unless asked,
no step metrics, no excitation above Nyquist."""

import pytest

from rtctl.cli.main import main

BASE = ["run", "--config", "rotflex", "--controller", "excite", "--pace", "lockstep", "--no-telemetry"]


def test_excite_refuses_f_max_above_nyquist_in_one_line(tmp_path, capsys):
    rc = main(BASE + ["--duration", "0.1", "--param", "f_max_hz=600", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "Nyquist" in err and "f_max_hz < 500" in err and len(err.strip().splitlines()) == 1


def test_excite_injects_nothing_unless_asked_and_reports_no_step_metrics(tmp_path, capsys):
    rc = main(BASE + ["--duration", "1.0", "--out", str(tmp_path)])
    out, err = capsys.readouterr()
    assert rc == 0, err                                   # was: theta_limit at 0.78 s
    assert "injecting faults none, hysteresis off" in err
    assert "overshoot" not in out and "steady error" not in out and "settling" not in out
    assert "max |z(L)|" in out


def test_excite_injects_what_the_command_line_asks(tmp_path, capsys):
    main(BASE + ["--duration", "0.05", "--faults", "paper", "--hysteresis", "on", "--out", str(tmp_path)])
    assert "injecting faults paper, hysteresis on" in capsys.readouterr().err


@pytest.mark.parametrize("signal", ["prbs", "chirp"])
def test_excite_defaults_keep_the_strain_channel_inside_the_adc_range(tmp_path, signal):
    # docs/identify.md's held-out run (prbs, seed 1, 12 s) drove the gauge to -11.3 V .. -13 V
    from rtctl.run.recorder import read_ticks
    rc = main(BASE + ["--duration", "12", "--param", f"signal={signal}", "--param", "seed=1", "--plant-opt",
                      "initial_tip_m=0", "--quiet", "--out", str(tmp_path)])
    assert rc == 0
    strain = read_ticks(next(tmp_path.iterdir()))["strain_v"]
    assert abs(strain).max() < 9.0, abs(strain).max()            # a Q2-USB input is +-10 V
