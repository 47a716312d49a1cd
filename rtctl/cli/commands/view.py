"""`rtctl view RUN_DIR`: open a recorded run's telemetry in the Rerun viewer.

Opens RUN_DIR/telemetry.rrd (or an .rrd path) with the `rerun` viewer that
ships with rerun-sdk; the recording carries its default layout. The viewer
is capped at `--memory-limit` (default 25 % of the machine's memory; beyond
it Rerun drops the oldest data instead of exhausting memory: a 20-minute
1 kHz recording is ~400 MB on disk). Where there
is no display (Linux without $DISPLAY/$WAYLAND_DISPLAY) it prints the command
to run instead, and the web-viewer alternative (`--web`).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from ...core.errors import ConfigError

# The library is imported inside the functions below: `rtctl` imports every command module
# to build its parser, and `rtctl --help` must not load the kernels (numba: seconds when cold).


def register(sub) -> None:
    p = sub.add_parser("view", help="open a recorded run in the Rerun viewer",
                       description=__doc__.splitlines()[0])
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run directory (runs/<timestamp>) or an .rrd file")
    p.add_argument("--web", action="store_true",
                   help="serve the web viewer instead (open the printed http:// address in a browser)")
    p.add_argument("--web-port", type=int, default=9090, metavar="PORT", help="web viewer port (default 9090)")
    p.add_argument("--memory-limit", default="25%", metavar="SIZE",
                   help="cap the viewer's memory, e.g. 25%% (of this machine) or 4GB (default 25%%)")
    p.add_argument("--print", dest="print_only", action="store_true",
                   help="only print the command that opens the viewer")
    p.set_defaults(func=main)


def rrd_path(arg: str) -> Path:
    from ...telemetry import RRD_NAME

    p = Path(arg)
    if p.is_dir():
        f = p / RRD_NAME
        if f.is_file():
            return f
        others = sorted(p.glob("*.rrd"))
        if len(others) == 1:                      # e.g. a replay directory's replay.rrd
            return others[0]
        if others:
            raise ConfigError(f"{p} has {len(others)} .rrd files ({', '.join(o.name for o in others)}); "
                              "give the one to open")
        if (p / "replay.json").is_file():
            raise ConfigError(f"{p} is a replay directory without its replay.rrd; run `rtctl replay` again")
        raise ConfigError(f"{p} has no {RRD_NAME} (was the run recorded with telemetry off?); "
                          "give a run directory from `rtctl run`")
    if p.is_file() and p.suffix == ".rrd":
        return p
    raise ConfigError(f"{arg!r} is not a run directory or an .rrd file; give a path like runs/<timestamp>")


def _quote(cmd: list[str]) -> str:
    from ...telemetry.viewer import command_line
    return command_line(cmd)


def main(a) -> int:
    from ...telemetry import has_display, rerun_command

    rrd = rrd_path(a.run_dir).resolve()
    if not 0 < a.web_port < 65536:
        raise ConfigError(f"--web-port {a.web_port} must be 1..65535")
    lim = str(a.memory_limit).strip()
    if not lim or not (lim.rstrip("%").replace(".", "", 1).isdigit() or lim[-2:].upper() in ("KB", "MB", "GB")
                       or lim[-1:].upper() == "B"):
        raise ConfigError(f"--memory-limit {a.memory_limit!r}: give a size like 25% or 4GB")
    native = rerun_command() + ["--memory-limit", lim, str(rrd)]
    web = rerun_command() + ["--serve-web", "--web-viewer-port", str(a.web_port), "--server-memory-limit", lim,
                             str(rrd)]
    if a.print_only:
        print(_quote(web if a.web else native))
        return 0
    if a.web:
        print(f"rtctl view: web viewer on http://127.0.0.1:{a.web_port} (Ctrl-C to stop)", file=sys.stderr)
        return subprocess.call(web)
    if not has_display():
        print("rtctl view: no display here ($DISPLAY/$WAYLAND_DISPLAY unset). On a machine with a display:\n"
              f"  {_quote(native)}\nor serve the web viewer from here and open it in a browser:\n"
              f"  {_quote(web)}")
        return 0
    kwargs = {"creationflags": subprocess.DETACHED_PROCESS} if sys.platform == "win32" else \
        {"start_new_session": True}
    subprocess.Popen(native, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                     **kwargs)
    print(f"rtctl view: opened {rrd} in the Rerun viewer", file=sys.stderr)
    return 0
