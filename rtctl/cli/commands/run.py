"""`rtctl run`: one run of a controller against a plant, recorded.

With no arguments: the `paper-sim` preset — tuned HIFTC on the simulated link,
the paper's scenario (θ_d = π/12, Bouc–Wen hysteresis, the faults of (42)),
real time at 1 kHz for 10 s, recorded to runs/<timestamp>/.

Exit codes: 0 completed; 3 safety trip (the reason is printed); 128+signal
for an operator stop (130 SIGINT, 143 SIGTERM); 2 bad input; 1 internal error.
"""

from __future__ import annotations

import math
import os
import signal
import sys

from ...core.registry import CONTROLLERS, PLANTS
from ...core.errors import ConfigError, RtctlError
from . import options
from ...core.plant import pacing_mode

# The library is imported inside the functions below: `rtctl` imports every command module
# to build its parser, and `rtctl --help` must not load the kernels (numba: seconds when cold).

EXIT_TRIP = 3
# Controllers that hold the hub where it started and ignore run.theta_d (an identification
# experiment): no fault or hysteresis injection unless the command line asks, and no
# overshoot/settling/steady error in the summary (there is no step to measure them against).
REFERENCE_FREE = ("excite",)


def register(sub) -> None:
    p = sub.add_parser("run", help="run a controller against a plant (default: HIFTC on the simulated rig)",
                       description=__doc__.splitlines()[0])
    options.add_config(p, help="a TOML run config or a shipped preset (paper-sim, rotflex, qube-servo3); "
                               "default paper-sim")
    p.add_argument("--plant", metavar="NAME", help=f"plant by name ({PLANTS.help_text()})")
    p.add_argument("--rig", metavar="PROFILE", help="rig profile (plant key `rig`)")
    p.add_argument("--port", metavar="PORT", help="device/serial port (plant key `port`)")
    options.add_plant_opt(p)
    options.add_controller(p, help=CONTROLLERS.help_text())
    options.add_param(p)
    p.add_argument("--duration", type=float, metavar="S", help="run length [s]")
    p.add_argument("--rate", type=float, metavar="HZ", help="loop rate [Hz]")
    p.add_argument("--pace", choices=("realtime", "paced", "lockstep", "hardware", "auto"),
                   help="realtime: the plant on the host clock; paced: a simulator's own time, ticked "
                        "at the rate of the host clock (a host stall pauses it); lockstep: as fast as "
                        "possible; hardware: the device clock; auto (default): hardware if the plant "
                        "has a device clock, else paced for a simulator")
    p.add_argument("--theta-d", type=float, metavar="RAD", help="hub angle reference [rad]")
    p.add_argument("--faults", metavar="SPEC", help="none | paper | FILE.toml | random:seed=N,...")
    p.add_argument("--hysteresis", choices=("on", "off"), help="inject Bouc-Wen hysteresis")
    options.add_out(p, help="record under DIR/<timestamp>/ (default runs)", old=("--record",))
    p.add_argument("--viewer", metavar="none|serve|spawn|URL", help="live telemetry viewer")
    p.add_argument("--bind", metavar="ADDR", help="telemetry server address (with --viewer serve)")
    p.add_argument("--no-telemetry", action="store_true", help="no telemetry process, no telemetry.rrd")
    p.add_argument("--status", action="store_true", help="print the live status line even if stderr is not a TTY")
    options.add_quiet(p, help="no status line, no summary table")
    p.set_defaults(func=main)


def overrides_from_args(a) -> dict:
    o: dict = {}
    simple = {"plant": "plant.name", "rig": "plant.rig", "port": "plant.port",
              "controller": "controller.name", "duration": "run.duration_s", "rate": "run.rate_hz",
              "pace": "run.pace", "theta_d": "run.theta_d", "faults": "actuator.faults",
              "out": "run.record_dir", "viewer": "telemetry.viewer", "bind": "telemetry.bind"}
    for attr, key in simple.items():
        v = getattr(a, attr, None)
        if v is not None:
            o[key] = v
    if a.no_telemetry:
        o["telemetry.enabled"] = False
    if a.hysteresis is not None:
        o["actuator.hysteresis"] = a.hysteresis == "on"
    o.update(options.plant_overrides(a.plant_opt))
    for text in a.param:
        k, v = options.key_value(text)
        ctrl, dot, key = k.partition(".")
        if dot and ctrl in CONTROLLERS:           # CONTROLLER.KEY=VALUE, as compare spells it
            a.param_controllers = {*getattr(a, "param_controllers", ()), ctrl}
            k = key
        o[f"controller.params.{k}"] = v
    return o


class StatusLine:
    """theta, z(L), tau, missed deadlines so far, telemetry — one line on stderr,
    rewritten in place on a TTY (ASCII only: Windows consoles may not be UTF-8).
    `row` is the loop's row read by column name (rtctl.core.signals.RowView)."""

    def __init__(self, stream=sys.stderr):
        from ...core.console import LiveLine
        self.line = LiveLine(stream)
        self.misses = 0

    def __call__(self, row, missed_total, tel) -> None:
        g = row.get
        line = (f"t {g('t'):6.2f} s  theta {g('theta'):+.4f} rad  z(L) {g('z_tip') * 1e3:+7.2f} mm  "
                f"tau {g('tau'):+.3f} N m  missed {missed_total}  "
                f"lat {g('wake_latency_us'):5.0f} us  {tel.status()}")     # status() has the drops
        self.line.show(line)

    def end(self) -> None:
        self.line.end()


def _fmt(v, unit="", scale=1.0, digits=4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{digits}g}{unit}"


def saturation_line(s: dict, plant_clipped: int = 0) -> str:
    """Ticks whose command was clipped (safety torque limit, or the plant's
    volt limit), with their fraction: gains too stiff for the rig show here
    first. Empty when nothing was clipped."""
    safety = s.get("safety") or {}
    limited, n = int(safety.get("saturated_ticks", 0)), max(int(s.get("ticks", 0)), 1)
    if not limited and not plant_clipped:
        return ""
    parts = []
    if limited:
        rev = int(safety.get("reversal_ticks", 0))
        parts.append(f"{limited} of {s['ticks']} ticks ({100.0 * limited / n:.1f} %) at the "
                     f"{safety.get('torque_limit_nm', float('nan')):g} N m safety torque limit"
                     + (f", {rev} reversing from the other sign" if rev else ""))
    if plant_clipped:
        parts.append(f"{plant_clipped} ({100.0 * plant_clipped / n:.1f} %) clipped by the plant")
    return "  saturated      " + ";  ".join(parts)


def summary_table(s: dict, plant_clipped: int = 0) -> str:
    from ...run.timing import format_timing
    m = s.get("metrics") or {}
    step = [] if CONTROLLERS.canonical(s["controller"]) in REFERENCE_FREE else [
        f"  overshoot      {_fmt(m.get('overshoot_pct'), ' %')}",
        f"  settling       {_fmt(m.get('settling_time_s'), ' s')}",
        f"  steady error   {_fmt(m.get('steady_state_error_rad'), ' rad')}"]
    lines = [
        f"rtctl run: {s['controller']} on {s['plant']['name']} ({s['timing']['pace']}), "
        f"{s['ticks']} ticks, {s['duration_s']:.3f} s, stop: {s['stop_reason']}",
        *step,
        f"  max |z(L)|     {_fmt(m.get('max_abs_tip_m'), ' mm', 1e3)};  |z(L)| < 1 mm after "
        f"{_fmt(m.get('tip_below_1mm_after_s'), ' s')}",
        f"  peak |tau|     {_fmt(m.get('peak_abs_torque_nm'), ' N m')};  final command "
        + (_fmt(s['final_command_nm'], ' N m') if _fmt(s['final_command_nm']) != "-" else
           "unknown (the last write failed and the device could not say)"),
        format_timing(s["timing"]),
    ]
    sat = saturation_line(s, plant_clipped)
    if sat:
        lines.insert(len(step) + 3, sat)
    motor = s.get("motor") or {}
    lines.insert(len(step) + 3, f"  motor current  {motor['rms_current_a']:.3g} A rms, {motor['peak_current_a']:.3g} A peak"
                    f" ({'measured' if motor['source'] == 'measured' else 'the rig motor model, from the volts'})"
                 if motor else "  motor current  - (no motor model: an ideal torque source)")
    if s.get("run_dir"):
        rec = s.get("record") or {}
        if rec.get("complete", True):
            lines.append(f"  record         {s['run_dir']}/ticks.parquet, summary.json")
        else:
            lines.append(f"  record         INCOMPLETE: {rec.get('ticks_on_disk', 0)} ticks in {rec.get('ticks_path')}")
    return "\n".join(lines)


def exit_code_for(stop_reason: str) -> int:
    if stop_reason == "completed":
        return 0
    if stop_reason.startswith("signal "):
        sig = getattr(signal, stop_reason.split()[1], None)
        return 128 + int(sig) if sig is not None else 130
    if stop_reason.startswith("error"):
        return 1
    return EXIT_TRIP


def _rig_the_device_reports(a) -> str | None:
    """Ask the plant what rig it is, if it can tell before a run (a serial device's
    DEVICE_INFO names it), so the preset fits the motor it will drive."""
    from ...core.registry import create_plant
    plant = {**({"port": a.port} if a.port else {}),
             **dict(options.key_value(t, "--plant-opt") for t in a.plant_opt)}
    identify = getattr(create_plant(a.plant, plant), "identify", None)
    return identify() if callable(identify) else None


def main(a) -> int:
    from ...run.config import load_run_config, preset_for_rig
    from ...run.runner import run

    config = a.config
    preset_note = ""
    rig, said = a.rig, ""
    if config is None and a.plant and not rig:
        rig = _rig_the_device_reports(a)
        said = " (the device says so)" if rig else ""
    if config is None and (rig or a.plant):
        config = preset_for_rig(rig, a.plant)     # e.g. a QUBE needs gains sized for its 0.056 N m motor
        if config:
            what = f"rig {rig!r}{said}" if rig else f"plant {a.plant!r}"
            preset_note = f"; preset {config!r} for {what} (--config to choose another)"
    overrides = overrides_from_args(a)
    if said:
        overrides["plant.rig"] = rig              # size the plant's motor model for it too
    cfg = load_run_config(config, overrides)
    for ctrl in getattr(a, "param_controllers", ()):
        if CONTROLLERS.canonical(ctrl) != CONTROLLERS.canonical(cfg.controller.name):
            raise ConfigError(f"--param for {ctrl!r}, but the run's controller is {cfg.controller.name!r}")
    injection_note = ""
    if CONTROLLERS.canonical(cfg.controller.name) in REFERENCE_FREE:
        quiet = {**({"actuator.faults": "none"} if a.faults is None else {}),
                 **({"actuator.hysteresis": False} if a.hysteresis is None else {})}
        if quiet:
            cfg = load_run_config(config, {**overrides, **quiet})
        injection_note = (f"; injecting faults {cfg.actuator.faults}, hysteresis "
                          f"{'on' if cfg.actuator.hysteresis else 'off'}"
                          + (" (--faults/--hysteresis to inject)" if quiet else ""))
    show_status = not a.quiet and (a.status or sys.stderr.isatty()) and cfg.run.status_hz > 0
    status = StatusLine() if show_status else None

    def banner(run_dir, notes, pace):
        if not a.quiet:
            shown = f"auto: {pace}" if cfg.run.pace == "auto" else pace
            print(f"rtctl run: {cfg.controller.name} on {cfg.plant.name}, {cfg.run.duration_s:g} s at "
                  f"{cfg.run.rate_hz:g} Hz ({shown}); host: {', '.join(notes) or '-'}"
                  + preset_note + injection_note + (f"; recording to {run_dir}" if run_dir else ""),
                  file=sys.stderr, flush=True)

    try:
        result = run(cfg, status=status, install_signals=True, on_start=banner)
    except RtctlError:
        if status:
            status.end()
        raise
    except Exception as e:  # a bug, not bad input: the loop already zeroed the output and recorded
        if status:
            status.end()
        if os.environ.get("RTCTL_DEBUG"):
            raise
        record = "; ".join(getattr(e, "__notes__", [])) or "no record"
        print(f"rtctl: error: internal error in the loop: {type(e).__name__}: {e} (output zeroed; "
              f"{record}; set RTCTL_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
    if status:
        status.end()
    s = result.summary
    if not a.quiet:
        clipped = int((result.col("saturated") > 0.0).sum()) if len(result.ticks) else 0
        print(summary_table(s, clipped))
    code = exit_code_for(s["stop_reason"])
    tel = s.get("telemetry") or {}
    if tel.get("viewer_state") in ("stalled", "undelivered", "failed"):
        print(f"rtctl: warning: the live viewer {tel.get('viewer')} was {tel['viewer_state']}: "
              f"{tel.get('live_dropped_rows', 0)} rows did not reach it (telemetry.rrd has them: "
              f"rtctl view {s.get('run_dir')})", file=sys.stderr)
    if str(tel.get("consumer", "ok")).startswith("killed") or tel.get("lossless_abandoned_at_row", -1) >= 0:
        print(f"rtctl: warning: telemetry: consumer {tel.get('consumer')}, {tel.get('dropped', 0)} rows not in "
              "telemetry.rrd (ticks.parquet has every row)", file=sys.stderr)
    rec = s.get("record") or {}
    if code == 0 and not rec.get("complete", True):
        code = 1        # the control part completed, the record did not: not a success
    if code:
        from ...run.runner import record_sentence
        where = f"; {record_sentence(s)}" if s.get("run_dir") else ""
        tm = s["timing"]
        host = ""
        if code == EXIT_TRIP and tm["missed_deadlines"] and pacing_mode(s["plant"]["pacing"]) == "realtime":
            host = (f"; the host missed {tm['missed_deadlines']} deadlines ({tm['cycle_deficit_pct']:.1f} %) "
                    "before it - on a loaded or virtual machine try --pace paced (or lockstep)")
        print(f"rtctl: stopped: {s['stop_reason']} at tick {s['stop_tick']}"
              + (f" ({s['stop_detail']})" if s.get("stop_detail") else "") + where + host, file=sys.stderr)
    return code
