"""Operator-facing one-line errors of issue 13: a reference outside the safety
limits, an oversized model grid, a mistyped option, fault-window errors that
name the file and the scenario. Each fails on the old behaviour (the run
started and tripped; a numpy MemoryError traceback; `see rtctl --help` with no
suggestion; a message without file or scenario / "unknown key scenario s: ...")."""

import pytest

from rtctl.cli.main import main
from rtctl.run.config import load_run_config
from rtctl.core.errors import ConfigError


def _err(capsys, argv) -> tuple[int, list[str]]:
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    return code, [line for line in capsys.readouterr().err.splitlines() if line.strip()]


@pytest.mark.parametrize("theta_d", [3.0, -2.0, 1.5708])
def test_reference_outside_safety_limits_is_a_config_error(theta_d):
    with pytest.raises(ConfigError, match=r"run.theta_d .* outside the safety limits"):
        load_run_config(None, {"run.theta_d": theta_d})


def test_reference_inside_widened_limits_is_accepted():
    cfg = load_run_config(None, {"run.theta_d": 2.0, "safety.theta_min": -3.0, "safety.theta_max": 3.0})
    assert cfg.run.theta_d == 2.0


def test_theta_d_3_refused_before_the_plant_opens(capsys, monkeypatch):
    import rtctl.core.registry as reg

    def no_plant(*a, **k):                    # must never be reached
        raise AssertionError("the plant was created")
    monkeypatch.setattr(reg, "create_plant", no_plant)
    code, err = _err(capsys, ["run", "--theta-d", "3", "--pace", "lockstep", "--no-telemetry", "-q"])
    assert code == 2 and len(err) == 1
    assert err[0].startswith("rtctl: error: run.theta_d = 3 rad is outside the safety limits")


def test_model_modes_refuses_a_grid_that_cannot_fit(capsys):
    code, err = _err(capsys, ["model", "modes", "--segments", "100000"])
    assert code == 2 and len(err) == 1 and err[0].startswith("rtctl: error: --segments 100000 needs ~")
    assert "use at most" in err[0]


def test_model_size_bound_scales_with_memory():
    from sim_backend.commands import check_model_size
    check_model_size(1000, memory_bytes=1 << 30)         # 128 MB of 512 MB: fine
    with pytest.raises(ConfigError, match="use at most 2047"):
        check_model_size(4000, memory_bytes=1 << 30)      # 2 GB of 512 MB: refused; sqrt(2^29 / 128) - 1 = 2047


def test_mistyped_option_suggests_the_closest_and_the_commands_help(capsys):
    code, err = _err(capsys, ["run", "--duraton", "3"])
    assert code == 2 and len(err) == 1
    assert "did you mean --duration?" in err[0] and "`rtctl run --help`" in err[0]


def _scenario_file(tmp_path, faults: str):
    p = tmp_path / "bad-faults.toml"
    p.write_text(f'[[scenario]]\nname = "s"\nduration_s = 1.0\nfaults = {faults}\n')
    return str(p)


@pytest.mark.parametrize("faults,what", [
    ("[{start = 2.0, end = 1.0, sigma = 0.5}]", "faults[0]: fault window [2, 1): need 0 <= start < end"),
    ("[{start = 0.0, end = 1.0, sigma = 0.5}, {start = 0.5, end = 1.5, sigma = 0.5}]",
     "faults: fault windows [0, 1) and [0.5, 1.5) overlap"),
    ("[{start = 0.0, stop = 1.0, sigma = 0.5}]", "unknown key faults[0].stop; allowed keys: bias"),
])
def test_fault_window_errors_name_file_and_scenario(tmp_path, faults, what):
    from rtctl.study.scenarios import load_scenarios
    path = _scenario_file(tmp_path, faults)
    with pytest.raises(ConfigError) as e:
        load_scenarios(path)
    assert str(e.value) == f"{path}: scenario[0] 's': " + str(e.value).split("'s': ", 1)[1]
    assert what in str(e.value)
