"""`rtctl` command line. Every operator-facing error is one line, no traceback.

Core sub-commands live in `rtctl.cli.commands.<name>` (each has
`register(subparsers)` which adds its parser and sets `func(args) -> int`).
The simulator and drivers contribute more through the `rtctl.commands`
entry-point group (see pyproject.toml), so rtctl never imports them itself.
"""

from __future__ import annotations

# (rtctl/__init__.py, imported first, sets one BLAS thread before numpy loads)
import argparse
import importlib
import os
import signal
import sys


def interrupt_on_stop_signals() -> None:
    """Until a run routes signals to its safe stop (rtctl.safety.supervisor.SignalStop),
    SIGTERM and SIGHUP interrupt like Ctrl-C does, so a stop during start-up
    (imports, kernel compilation: the first seconds) prints `rtctl:
    interrupted`, not a traceback and not a silent -15."""
    def interrupt(signum, frame):
        global _SIGNAL
        _SIGNAL = signum
        raise KeyboardInterrupt

    for name in ("SIGINT", "SIGTERM", "SIGHUP", "SIGBREAK"):
        s = getattr(signal, name, None)
        if s is not None:
            try:
                signal.signal(s, interrupt)
            except (OSError, ValueError):   # not the main thread
                pass


_SIGNAL = int(signal.SIGINT)

from .. import __version__
from .commands.options import order_by_workflow
from ..core.errors import RtctlError

CORE_COMMANDS = ("run", "compare", "tune", "check_gains", "view", "doctor", "bench_loop", "soak", "config_show", "margins")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse's convention)
        self.exit(2, f"rtctl: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    from ..core.registry import command_entry_points

    parser = _Parser(prog="rtctl", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"rtctl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in CORE_COMMANDS:
        try:
            module = importlib.import_module(f"rtctl.cli.commands.{name}")
        except ModuleNotFoundError as e:  # only tolerated while a command is unwritten;
            if e.name != f"rtctl.cli.commands.{name}":  # tests/test_cli.py requires all of them
                raise
            continue
        module.register(sub)
    for name, ep in sorted(command_entry_points().items()):
        try:
            ep.load()(sub)
        except ImportError as e:
            sub.add_parser(name, help=f"(unavailable: {e})").set_defaults(
                func=lambda a, _e=e, _n=name: _unavailable(_n, _e))
    order_by_workflow(sub)
    return parser


def _unavailable(name: str, err: Exception) -> int:
    print(f"rtctl: error: command {name!r} is unavailable: {err}", file=sys.stderr)
    return 2


def _unknown_options(parser: argparse.ArgumentParser, args, extras: list[str]) -> None:
    """One line for options the command does not have, with the closest one it
    does (`--duraton` -> `--duration`) and the command's own --help."""
    import difflib
    command = getattr(args, "command", None)
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    target = subs[0].choices.get(command) if subs and command else None
    target = target or parser
    known = [o for a in target._actions for o in a.option_strings if o.startswith("--")]
    first = next((x for x in extras if x.startswith("-")), extras[0])
    close = difflib.get_close_matches(first.split("=", 1)[0], known, n=1, cutoff=0.6)
    hint = f"; did you mean {close[0]}?" if close else ""
    what = f"for `{target.prog}`" if target is not parser else ""
    target.exit(2, f"rtctl: error: unrecognized argument{'s' if len(extras) > 1 else ''} "
                   f"{' '.join(extras)} {what}{hint} (see `{target.prog} --help`)\n".replace("  ", " "))


def main(argv: list[str] | None = None) -> int:
    try:
        if argv is None:        # the command line (not a test calling main([...])); in the try: a
            interrupt_on_stop_signals()     # stop arriving while it installs is "interrupted" too
        parser = build_parser()
        args, extras = parser.parse_known_args(argv)
        if extras:
            _unknown_options(parser, args, extras)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except RtctlError as e:
        print(f"rtctl: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rtctl: interrupted", file=sys.stderr)
        return 128 + _SIGNAL
    except BrokenPipeError:  # `rtctl ... | head`: the reader left; not an error
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return 0


if __name__ == "__main__":
    sys.exit(main())
