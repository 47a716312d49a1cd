"""Telemetry benchmarks (numbers go into docs/telemetry.md).

    python -m rtctl.bench.telemetry push [--seconds 30] [--rate 1000] [--viewer URL]
        A 1 kHz absolute-deadline loop in this process (SCHED_FIFO 80 where
        permitted, gc frozen, like `rtctl run`) pushes one record row
        per tick (plus an event per second and a beam profile at 30 Hz) and
        times every push. Reports the control-thread cost per tick
        (median/p99/p99.9/max, timer overhead subtracted), drops, rows in the
        .rrd, and the consumer process's CPU time.

    python -m rtctl.bench.telemetry loop [--seconds 300] [--rate 1000]
        Two real-time `rtctl run`s on the simulated rig, one with telemetry
        off and one streaming to a viewer URL where nothing listens; compares
        their cycle deficit and checks that the second run's .rrd holds every
        tick of its ticks.parquet exactly.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from ..run.record import COL, COLUMNS
from ..loop.rt import RealtimeSetup
from ..telemetry import open_telemetry
from ..telemetry.layout import SERIES, seconds_to_ns
from ..telemetry.readback import read_recording
from ..telemetry.viewer import free_port

from rtctl.rig import load_rig


def _pct(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def _timer_overhead_ns(n: int = 20000) -> float:
    pc = time.perf_counter_ns
    d = np.empty(n)
    for i in range(n):
        a = pc()
        d[i] = pc() - a
    return float(np.median(d))


def bench_push(seconds: float, rate_hz: float, viewer: str | None, out_dir: Path, rt_priority: int = 80) -> dict:
    tel = open_telemetry(out_dir, COLUMNS, rate_hz, viewer=viewer)
    n = int(seconds * rate_hz)
    period_ns = int(round(1e9 / rate_hz))
    cost = np.empty(n)
    row = np.zeros(len(COLUMNS))
    length = load_rig("rotflex").link.L        # a demo beam: the ROTFLEX link's length
    y = np.linspace(0.0, length, 20)
    z = np.zeros(20)
    overhead = _timer_overhead_ns()
    pc, sleep = time.perf_counter_ns, time.sleep
    missed = m = 0

    rt = RealtimeSetup(priority=rt_priority, enabled=rt_priority > 0)   # as `rtctl run` does
    rt.__enter__()
    gc.collect()
    gc.freeze()
    t0 = pc() + 50_000_000
    k = 0
    while k < n:
        deadline = t0 + k * period_ns
        now = pc()
        if now < deadline - 200_000:      # sleep, then a short spin onto the deadline
            sleep((deadline - now - 200_000) * 1e-9)
        while pc() < deadline:
            pass
        t = k / rate_hz
        row[COL["tick"]] = k
        row[COL["t"]] = t
        row[COL["theta"]] = 0.26 * (1.0 - math.exp(-t))
        a = pc()
        tel.push(row)
        cost[m] = pc() - a
        m += 1
        if k % int(rate_hz) == 0:
            tel.event(k, t, "INFO", f"bench second {k // int(rate_hz)}")
        if tel.profile_due(t):
            z[:] = 0.01 * math.sin(t) * (y / length) ** 2
            tel.profile(t, y, z)
        k_next = max(k + 1, (pc() - t0) // period_ns)   # never run a deadline already past
        missed += k_next - (k + 1)
        k = k_next
    gc.unfreeze()
    rt.__exit__(None, None, None)
    status = tel.status()
    t_close = time.monotonic()
    stats = tel.close()
    close_s = time.monotonic() - t_close
    us = (cost[:m] - overhead) / 1000.0
    rec = read_recording(stats["rrd"])
    rows_in_rrd = len(rec.scalars["theta"][0])
    child = os.times()
    return {
        "seconds": seconds, "rate_hz": rate_hz, "viewer": viewer or "none",
        "host": rt.notes, "ticks_pushed": stats["rows_pushed"], "missed_periods": int(missed),
        "push_us": {"p50": _pct(us, 50), "p99": _pct(us, 99), "p99.9": _pct(us, 99.9), "max": float(us.max())},
        "timer_overhead_ns": overhead,
        "dropped": stats["dropped"], "rows_in_rrd": rows_in_rrd, "rrd_bytes": stats["rrd_bytes"],
        "events": stats["events"], "profiles": stats["profiles"],
        "live": stats["viewer_state"], "live_dropped_rows": stats["live_dropped_rows"],
        "consumer_cpu_s": round(child.children_user + child.children_system, 2),
        "close_s": round(close_s, 2), "status_at_end": status,
    }


def _rtctl_run(tmp: Path, name: str, seconds: float, rate: float, extra: list[str]) -> dict:
    cfg = tmp / f"{name}.toml"
    enabled = "false" if "--no-telemetry" in extra else "true"
    # The paper-sim loop (same plant, hysteresis, faults) with PDC regulating
    # at rest and wide safety limits: on a loaded VM, host stalls (tens of ms)
    # destabilise the adaptive tracking run and trip or blow it up before the
    # end, and this benchmark is about the loop's timing, not the control.
    cfg.write_text(f'extends = "paper-sim"\n[run]\npace = "realtime"\nduration_s = {seconds}\nrate_hz = {rate}\n'
                   'theta_d = 0.0\n'
                   '[plant]\ninitial_tip_m = 0.0\n[controller]\nname = "pdc"\n'
                   '[safety]\ntip_limit_m = 1.0\ntheta_min = -100.0\ntheta_max = 100.0\n'
                   'max_consecutive_missed = 10000000\n'
                   f'[telemetry]\nenabled = {enabled}\n')
    args = [a for a in extra if a != "--no-telemetry"]
    rec = tmp / name
    r = subprocess.run([sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--out", str(rec),
                        "--quiet", *args], capture_output=True, text=True)
    run_dirs = [p for p in rec.iterdir() if p.is_dir()] if rec.is_dir() else []
    if r.returncode != 0 and not run_dirs:
        raise SystemExit(f"rtctl run ({name}) failed: {r.stderr.strip()}")
    run_dir, = run_dirs
    return {"run_dir": run_dir, "summary": json.loads((run_dir / "summary.json").read_text())}


def bench_loop(seconds: float, rate_hz: float, keep: Path | None) -> dict:
    tmp = Path(keep or tempfile.mkdtemp(prefix="rtctl-telbench-"))
    tmp.mkdir(parents=True, exist_ok=True)
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"     # nothing listens there
    out = {"seconds": seconds, "rate_hz": rate_hz, "viewer_url": url}
    for name, extra in (("off", ["--no-telemetry"]), ("unreachable", ["--viewer", url])):
        t0 = time.monotonic()
        r = _rtctl_run(tmp, name, seconds, rate_hz, extra)
        s = r["summary"]
        tm = s["timing"]
        out[name] = {"stop_reason": s["stop_reason"], "cycle_deficit_pct": tm["cycle_deficit_pct"], "missed_deadlines": tm["missed_deadlines"],
                     "ticks": tm["ticks"], "ideal_ticks": tm["ideal_ticks"],
                     "wake_p99_us": tm["wake_latency_us"]["p99"], "compute_p99_us": tm["compute_us"]["p99"],
                     "host": tm.get("host"), "wall_s": round(time.monotonic() - t0, 1),
                     "telemetry": {k: s["telemetry"].get(k) for k in
                                   ("rows_written", "dropped", "viewer_state", "live_dropped_rows",
                                    "rrd_bytes", "consumer")}}
        if name == "unreachable":
            table = pq.read_table(r["run_dir"] / "ticks.parquet")
            rec = read_recording(r["run_dir"] / "telemetry.rrd")
            tick = table.column("tick").to_numpy().astype(np.int64)
            t_ns = seconds_to_ns(table.column("t").to_numpy())
            bad = []
            for ser in SERIES:
                v = table.column(ser.column).to_numpy()
                if np.isnan(v).all():
                    continue
                got = rec.scalars.get(ser.column)
                if got is None:
                    bad.append(ser.path)
                    continue
                idx = np.searchsorted(tick, got[1])
                ok = (len(got[1]) == len(tick) or np.isnan(np.delete(v, idx)).all()) and \
                    np.array_equal(got[0], t_ns[idx]) and np.array_equal(got[2], v[idx], equal_nan=True)
                if not ok:
                    bad.append(ser.path)
            out[name]["rrd_complete"] = not bad and rec.has_footer
            out[name]["rrd_mismatch"] = bad
    out["deficit_difference_pct"] = round(out["unreachable"]["cycle_deficit_pct"] - out["off"]["cycle_deficit_pct"], 4)
    out["dir"] = str(tmp)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m rtctl.bench.telemetry", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("push", help="control-thread cost of telemetry at 1 kHz")
    a.add_argument("--seconds", type=float, default=30.0)
    a.add_argument("--rate", type=float, default=1000.0)
    a.add_argument("--viewer", default=None)
    a.add_argument("--rt-priority", type=int, default=80, help="SCHED_FIFO priority of the loop (0: none)")
    a.add_argument("--dir", type=Path, default=None, help="keep the .rrd here (default: a temp dir)")
    b = sub.add_parser("loop", help="cycle deficit of real-time runs with/without telemetry")
    b.add_argument("--seconds", type=float, default=300.0)
    b.add_argument("--rate", type=float, default=1000.0)
    b.add_argument("--dir", type=Path, default=None, help="keep the runs here (default: a temp dir)")
    args = p.parse_args(argv)
    if args.what == "push":
        d = args.dir or Path(tempfile.mkdtemp(prefix="rtctl-telbench-"))
        res = bench_push(args.seconds, args.rate, args.viewer, d, args.rt_priority)
    else:
        res = bench_loop(args.seconds, args.rate, args.dir)
    print(json.dumps(res, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
