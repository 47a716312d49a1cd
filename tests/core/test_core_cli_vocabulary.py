"""One vocabulary across commands (#23): the same thing is the same option
everywhere; old spellings work for a release with a one-line note."""

import argparse

import pytest

from rtctl.cli.main import build_parser, main
from rtctl.cli.commands.options import WORKFLOW_ORDER


def _subparsers():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return p, sub


def _options(parser) -> set:
    return {o for a in parser._actions for o in a.option_strings if a.help is not argparse.SUPPRESS}


def test_help_lists_the_commands_in_workflow_order():
    _, sub = _subparsers()
    shown = [a.dest for a in sub._choices_actions]
    assert shown[:5] == ["run", "identify", "replay", "tune", "compare"]
    ranked = [n for n in shown if n in WORKFLOW_ORDER]
    assert ranked == sorted(ranked, key=WORKFLOW_ORDER.index)


@pytest.mark.parametrize("command", ["run", "identify", "replay", "tune", "compare", "check-gains"])
def test_config_is_config_or_c(command):
    _, sub = _subparsers()
    assert {"--config", "-c"} <= _options(sub.choices[command])


@pytest.mark.parametrize("command", ["run", "identify", "replay", "tune", "compare", "calibrate", "soak"])
def test_output_is_out_or_o(command):
    _, sub = _subparsers()
    opts = _options(sub.choices[command])
    assert {"--out", "-o"} <= opts and "--record" not in opts


@pytest.mark.parametrize("command", ["run", "tune", "compare"])
def test_controller_plant_opt_quiet_are_on_every_command_that_runs_the_simulator(command):
    _, sub = _subparsers()
    assert {"--controller", "--plant-opt", "--quiet"} <= _options(sub.choices[command])


def test_compare_help_names_every_shipped_scenario_set(capsys):
    with pytest.raises(SystemExit):
        main(["compare", "--help"])
    out = capsys.readouterr().out
    assert "paper" in out and "robust" in out and "stress" in out


def test_old_spellings_still_work_with_a_note(capsys):
    p = build_parser()
    a = p.parse_args(["run", "--record", "somewhere"])
    assert a.out == "somewhere"
    assert "rtctl: note: --record is now --out" in capsys.readouterr().err
    a = p.parse_args(["compare", "--controllers", "hiftc,pdc"])
    assert a.controller == "hiftc,pdc"
    assert "--controllers is now --controller" in capsys.readouterr().err


def test_param_takes_the_same_spellings_in_run_and_compare():
    from rtctl.cli.commands.options import controller_params
    from rtctl.cli.commands.run import overrides_from_args
    from rtctl.core.registry import CONTROLLERS
    a = build_parser().parse_args(["run", "--param", "hiftc-tuned.beta2=80", "--param", "alpha=2"])
    o = overrides_from_args(a)
    assert o["controller.params.beta2"] == 80 and o["controller.params.alpha"] == 2
    assert controller_params(["beta2=80"], ("pdc",), CONTROLLERS) == {"pdc": {"beta2": 80}}
    assert controller_params(["hiftc-tuned.beta2=80"], ("hiftc-tuned", "pdc"), CONTROLLERS) == \
        {"hiftc-tuned": {"beta2": 80}}
    from rtctl.core.errors import ConfigError
    with pytest.raises(ConfigError, match="CONTROLLER.KEY=VALUE"):
        controller_params(["beta2=80"], ("hiftc-tuned", "pdc"), CONTROLLERS)


def test_run_param_for_another_controller_is_one_line(tmp_path, capsys):
    rc = main(["run", "--controller", "pdc", "--param", "hiftc-tuned.beta2=80", "--pace", "lockstep",
               "--duration", "0.01", "--no-telemetry", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "the run's controller is 'pdc'" in err


def test_check_gains_takes_config_and_the_old_positional_with_a_note(capsys):
    assert main(["check-gains", "--config", "paper-sim"]) in (0, 1)
    assert "note" not in capsys.readouterr().err
    assert main(["check-gains", "paper-sim"]) in (0, 1)
    assert "rtctl: note: `check-gains paper-sim` is now `check-gains --config paper-sim`" in capsys.readouterr().err
