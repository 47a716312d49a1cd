"""`rtctl soak`: a long real-time run, watched from outside: memory and record size.

Starts `rtctl run --duration MINUTES*60 --pace paced` (the simulated rig on
the host clock, real time; any `rtctl run` option may follow `--`), and every
minute prints the resident memory (RSS) of the run process and of its
telemetry process, and the size of telemetry.rrd and of the tick record, with
their growth over that minute. At the end it writes soak.json into the run
directory and checks the limits of docs/loop.md: RSS growth <= 5 MiB per
process from minute 1 to the end (minute 0 is start-up: imports, kernels,
the first buffers), telemetry.rrd <= 30 MB per minute. Exit 0 within the
limits, 1 outside them. Needs Linux (/proc) to read another process's RSS.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ...core.errors import ConfigError
from . import options

RSS_GROWTH_LIMIT_MIB = 5.0
RRD_LIMIT_MB_PER_MIN = 30.0


def register(sub) -> None:
    p = sub.add_parser("soak", help="a long real-time run reporting memory and record size every minute",
                       description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=20.0, metavar="M", help="run length (default 20)")
    options.add_out(p, default="runs", help="record under DIR/<timestamp>/ (default runs)", old=("--record",))
    p.add_argument("--every", type=float, default=60.0, metavar="S", help="report period [s] (default 60)")
    p.add_argument("run_args", nargs="*", metavar="-- RUN-ARGS",
                   help="more `rtctl run` options after `--` (e.g. -- --pace realtime --rate 500)")
    p.set_defaults(func=main)


def rss_mib(pid: int) -> float:
    """Resident set size of a process [MiB] (Linux /proc; NaN if it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def telemetry_pid(pid: int) -> int | None:
    """The run's telemetry consumer among its children (not the resource tracker)."""
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                for c in f.read().split():
                    with open(f"/proc/{c}/cmdline", "rb") as g:
                        if b"rtctl.telemetry.consumer" in g.read():
                            return int(c)
    except OSError:
        pass
    return None


def _size(p: Path) -> int:
    if p.is_file():
        return p.stat().st_size
    if p.is_dir():
        return sum(f.stat().st_size for f in p.iterdir() if f.is_file())
    return 0


def _run_dir(root: Path, before: set) -> Path | None:
    new = [d for d in root.iterdir() if d.is_dir() and d.name not in before] if root.is_dir() else []
    return max(new, key=lambda d: d.stat().st_mtime) if new else None


def main(a) -> int:
    if not sys.platform.startswith("linux"):
        raise ConfigError("rtctl soak reads process memory from /proc: run it on Linux")
    if not a.minutes > 0 or not a.every > 0:
        raise ConfigError("--minutes and --every must be positive")
    root = Path(a.out)
    before = {d.name for d in root.iterdir()} if root.is_dir() else set()
    args = list(a.run_args)
    cmd = [sys.executable, "-m", "rtctl", "run", "--duration", f"{a.minutes * 60:g}", "--out", str(root),
           "--quiet"] + ([] if "--pace" in args else ["--pace", "paced"]) + args
    print(f"rtctl soak: {' '.join(cmd[1:])}", flush=True)
    proc = subprocess.Popen(cmd)

    def forward(signum, frame):     # stop the run the way an operator would; it records and exits
        proc.send_signal(signum)

    for name in ("SIGINT", "SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), forward)
    samples = []
    t0 = time.monotonic()
    run_dir = None
    try:
        next_at = t0
        while proc.poll() is None:
            now = time.monotonic()
            if now < next_at:
                time.sleep(min(0.5, next_at - now))
                continue
            next_at += a.every
            run_dir = run_dir or _run_dir(root, before)
            tel = telemetry_pid(proc.pid)
            s = {"minute": round((now - t0) / 60.0, 2), "rss_run_mib": rss_mib(proc.pid),
                 "rss_telemetry_mib": rss_mib(tel) if tel else float("nan"),
                 "rrd_bytes": _size(run_dir / "telemetry.rrd") if run_dir else 0,
                 "ticks_bytes": (_size(run_dir / "ticks.parts") + _size(run_dir / "ticks.parquet"))
                 if run_dir else 0}
            prev = samples[-1] if samples else None
            samples.append(s)
            d = (lambda k: (s[k] - prev[k]) / 1e6 / max(1e-9, s["minute"] - prev["minute"])) if prev else None
            print(f"soak {s['minute']:6.2f} min  RSS run {s['rss_run_mib']:7.1f} MiB  telemetry "
                  f"{s['rss_telemetry_mib']:7.1f} MiB  rrd {s['rrd_bytes'] / 1e6:7.1f} MB"
                  + (f" (+{d('rrd_bytes'):.1f} MB/min)" if d else "")
                  + f"  ticks {s['ticks_bytes'] / 1e6:7.1f} MB"
                  + (f" (+{d('ticks_bytes'):.1f} MB/min)" if d else ""), flush=True)
    finally:
        code = proc.wait()
    run_dir = run_dir or _run_dir(root, before)
    report = _report(samples, run_dir, code)
    print(report["text"], flush=True)
    if run_dir is not None:
        (run_dir / "soak.json").write_text(json.dumps({k: v for k, v in report.items() if k != "text"},
                                                      indent=2) + "\n")
    return 0 if report["within_limits"] else 1


def _report(samples: list[dict], run_dir: Path | None, run_exit: int) -> dict:
    base = [s for s in samples if s["minute"] >= 0.99]
    out = {"samples": samples, "run_exit": run_exit, "run_dir": str(run_dir) if run_dir else None,
           "limits": {"rss_growth_mib": RSS_GROWTH_LIMIT_MIB, "rrd_mb_per_min": RRD_LIMIT_MB_PER_MIN}}
    if len(base) < 2 or run_dir is None:
        out.update(within_limits=False, text="rtctl soak: too short to judge (needs >= 2 samples after minute 1)")
        return out
    first, last = base[0], base[-1]
    growth = {k: last[k] - first[k] for k in ("rss_run_mib", "rss_telemetry_mib")}
    summary = {}
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        pass
    minutes = float(summary.get("duration_s") or 0.0) / 60.0 or last["minute"]
    rrd = _size(run_dir / "telemetry.rrd")
    ticks = _size(run_dir / "ticks.parquet") or _size(run_dir / "ticks.parts")
    rate = {"rrd_mb_per_min": rrd / 1e6 / minutes, "ticks_mb_per_min": ticks / 1e6 / minutes}
    ok = (run_exit == 0 and all(abs(g) <= RSS_GROWTH_LIMIT_MIB for g in growth.values())
          and rate["rrd_mb_per_min"] <= RRD_LIMIT_MB_PER_MIN)
    out.update(rss_growth_mib=growth, from_minute=first["minute"], to_minute=last["minute"], **rate,
               run_minutes=minutes, stop_reason=summary.get("stop_reason"), within_limits=ok)
    out["text"] = (f"rtctl soak: {minutes:.1f} min, stop {summary.get('stop_reason')}; RSS growth "
                   f"minute {first['minute']:.0f} -> {last['minute']:.0f}: run {growth['rss_run_mib']:+.1f} MiB, "
                   f"telemetry {growth['rss_telemetry_mib']:+.1f} MiB (limit {RSS_GROWTH_LIMIT_MIB:g}); "
                   f"telemetry.rrd {rate['rrd_mb_per_min']:.1f} MB/min (limit {RRD_LIMIT_MB_PER_MIN:g}), "
                   f"ticks.parquet {rate['ticks_mb_per_min']:.1f} MB/min; "
                   + ("within limits" if ok else "OUTSIDE the limits"))
    return out
