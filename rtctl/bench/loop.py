"""`rtctl bench-loop` (= `python -m rtctl.bench.loop`): C cyclictest vs the rtctl loop, same rate, same machine.

1. C `cyclictest` (Debian/Ubuntu package `rt-tests`: `sudo apt-get install
   rt-tests`) at the loop's interval and priority for S seconds; its latency
   histogram gives p50/p99/p99.9/max.
2. The rtctl loop — by default the full `rtctl run` loop against the
   simulator in real time (config `paper-sim`, telemetry and recording off) —
   for the same S seconds: wake latency, compute time, missed deadlines, cycle
   deficit.
3. Both distributions side by side, the p99 ratio, and the issue's targets
   (deficit <= 0.5 %, p99 <= 1.5x cyclictest's, compute p99 <= 200 us).

`--pacer-only` times the bare host-clock pacer (no plant, no controller).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time

import numpy as np

from ..run.config import load_run_config
from ..core.errors import ConfigError
from ..loop.pacing import RealtimePacer
from ..loop.rt import GcGuard, RealtimeSetup
from ..run.timing import timing_stats

HIST_MAX_US = 100_000
TARGET_DEFICIT_PCT = 0.5
TARGET_P99_RATIO = 1.5
TARGET_COMPUTE_P99_US = 200.0


def add_options(p) -> None:
    """The options of `rtctl bench-loop` (and `python -m rtctl.bench.loop`)."""
    p.add_argument("--seconds", type=float, default=10.0, metavar="S", help="length of each part (default 10)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ", help="loop rate (default 1000)")
    p.add_argument("--priority", type=int, default=80, metavar="P", help="SCHED_FIFO priority, 0 = none")
    p.add_argument("--config", "-c", metavar="FILE|PRESET", default=None,
                   help="run config for the loop part (default paper-sim)")
    p.add_argument("--controller", metavar="NAME", default=None,
                   help="controller for the loop part (default: the config's, hiftc-tuned)")
    p.add_argument("--pacer-only", action="store_true", help="time the bare pacer instead of the full loop")
    p.add_argument("--no-cyclictest", action="store_true", help="skip the cyclictest part")
    p.add_argument("--lockstep", type=int, default=0, metavar="N",
                   help="instead: time N lockstep runs of the config (duration --seconds) and exit")
    p.add_argument("--json", metavar="FILE", help="also write the numbers to FILE")


# -- cyclictest ---------------------------------------------------------------

def _hist_stats(counts: np.ndarray, overflows: int, max_us: float) -> dict:
    """p50/p99/p99.9 from a 1-µs histogram (overflow samples count as > the range)."""
    total = int(counts.sum()) + overflows
    if total == 0:
        return {"p50": None, "p99": None, "p999": None, "max": None, "n": 0}
    cum = np.cumsum(counts)
    out = {}
    for key, q in (("p50", 0.50), ("p99", 0.99), ("p999", 0.999)):
        need = q * total
        idx = int(np.searchsorted(cum, need, side="left"))
        out[key] = float(idx) if idx < counts.size else float(max_us)  # in the overflow: >= max
    out["max"] = float(max_us)
    out["n"] = total
    out["mean"] = float(np.sum(np.arange(counts.size) * counts) / max(1, counts.sum()))
    return out


def parse_cyclictest(text: str) -> dict:
    """Parse `cyclictest -q -h N` output (one thread)."""
    counts = np.zeros(HIST_MAX_US, dtype=np.int64)
    overflows = 0
    max_us = None
    total = None
    for line in text.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)\s*$", line)
        if m:
            b = int(m.group(1))
            if b < counts.size:
                counts[b] = int(m.group(2))
            continue
        if line.startswith("# Histogram Overflows:"):
            overflows = sum(int(x) for x in line.split(":")[1].split())
        elif line.startswith("# Total:"):
            total = sum(int(x) for x in line.split(":")[1].split())
        elif line.startswith("# Max Latencies:"):
            max_us = max(int(x) for x in line.split(":")[1].split())
    if counts.sum() + overflows == 0:
        raise ValueError("no histogram in cyclictest output")
    stats = _hist_stats(counts, overflows, float(max_us if max_us is not None else np.flatnonzero(counts)[-1]))
    stats["overflows"] = overflows
    stats["cycles"] = total if total is not None else int(counts.sum()) + overflows
    return stats


def run_cyclictest(seconds: float, rate_hz: float, priority: int) -> tuple[dict | None, str]:
    exe = shutil.which("cyclictest")
    if exe is None:
        return None, ("cyclictest not installed: `sudo apt-get install rt-tests` (Debian/Ubuntu) "
                      "or build it from the rt-tests sources")
    interval = max(1, round(1e6 / rate_hz))
    duration = max(1, round(seconds))
    # A fixed duration (not a loop count): cyclictest skips intervals it slept
    # through, so its cycle count over the duration gives the host's own deficit.
    base = [exe, "-q", "-t1", f"-i{interval}", f"-D{duration}", f"-h{HIST_MAX_US}"]
    attempts = [base + ["-m", f"-p{priority}"]] if priority > 0 else []
    attempts.append(base)
    err = ""
    for cmd in attempts:
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 30)
        except subprocess.TimeoutExpired:
            return None, "cyclictest did not finish in time"
        if r.returncode == 0:
            try:
                stats = parse_cyclictest(r.stdout)
            except ValueError as e:
                err = str(e)
                continue
            stats["command"] = " ".join(cmd)
            ideal = duration * 1e6 / interval
            stats["cycle_deficit_pct"] = max(0.0, 100.0 * (ideal - stats["cycles"]) / ideal)
            return stats, ""
        err = (r.stderr or r.stdout).strip().splitlines()[-1:] or [f"exit {r.returncode}"]
        err = err[0]
    return None, f"cyclictest failed: {err}"


# -- the rtctl side -----------------------------------------------------------

def run_pacer_only(seconds: float, rate_hz: float, priority: int, spin_us: float) -> dict:
    n = max(1, round(seconds * rate_hz))
    lat = np.empty(n)
    missed = np.empty(n)
    ks = np.empty(n)
    pacer = RealtimePacer(round(1e9 / rate_hz), round(spin_us * 1000))
    with RealtimeSetup(priority, -1, True) as rt, GcGuard() as g:
        pacer.start()
        for i in range(n):
            missed[i] = pacer.wait()
            lat[i] = pacer.latency_ns * 1e-3
            ks[i] = pacer.k
            if pacer.k >= n - 1:
                break
        used = i + 1
    return timing_stats(rate_hz=rate_hz, pace="realtime", grid_index=ks[:used], missed=missed[:used],
                        wake_latency_us=lat[:used], compute_us=np.zeros(used), gc_runs=g.runs,
                        notes=rt.notes)


def run_full_loop(config: str | None, seconds: float, rate_hz: float, priority: int,
                  controller: str | None = None) -> dict:
    over = {"run.duration_s": seconds, "run.rate_hz": rate_hz, "run.pace": "realtime",
            "run.rt_priority": priority, "telemetry.enabled": False}
    if controller:
        over["controller.name"] = controller
    from ..run.runner import run          # here: the command's parser is built on every `rtctl` start
    cfg = load_run_config(config, over)
    res = run(cfg, record_dir=None, telemetry=None, install_signals=True)
    t = dict(res.summary["timing"])
    t["stop_reason"] = res.summary["stop_reason"]
    t["controller"] = res.summary["controller"]
    return t


def _row(name: str, d: dict | None) -> str:
    if not d or d.get("p50") is None:
        return f"  {name:<22} n/a"
    return (f"  {name:<22} p50 {d['p50']:8.1f}  p99 {d['p99']:8.1f}  p99.9 {d['p999']:8.1f}  "
            f"max {d['max']:9.1f} us")


def bench_lockstep(config: str | None, seconds: float, rate_hz: float, runs: int,
                   controller: str | None = None) -> dict:
    """Wall time of `runs` lockstep runs through `rtctl.run.runner.run` (no files,
    no telemetry), split into set-up and loop, with the per-tick compute."""
    over = {"run.duration_s": seconds, "run.rate_hz": rate_hz, "run.pace": "lockstep",
            "telemetry.enabled": False}
    if controller:
        over["controller.name"] = controller
    from ..run.runner import run
    cfg = load_run_config(config, over)
    total, loop, comp, cpu = [], [], [], []
    for _ in range(runs + 1):                 # the first run warms imports and caches
        t0, c0 = time.perf_counter(), time.process_time()
        res = run(cfg, record_dir=None, telemetry=None)
        total.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        loop.append(res.summary["wall_s"])
        comp.append(res.summary["timing"]["compute_us"]["p50"])
    total, loop, comp, cpu = total[1:], loop[1:], comp[1:], cpu[1:]
    return {"runs": runs, "ticks": res.summary["ticks"], "controller": res.summary["controller"],
            "command_chain": res.summary.get("command_chain", ""),
            "total_ms": {"min": 1e3 * min(total), "median": 1e3 * float(np.median(total))},
            # CPU time of run() (this process; steadier than wall on a shared host)
            "cpu_ms": {"min": 1e3 * min(cpu), "median": 1e3 * float(np.median(cpu))},
            "loop_ms": {"min": 1e3 * min(loop), "median": 1e3 * float(np.median(loop))},
            "us_per_tick_min": 1e6 * min(loop) / res.summary["ticks"],
            "compute_us_p50": float(np.median(comp))}


def main(a) -> int:
    from ..run.recorder import _jsonable
    if not a.seconds > 0 or not 1 <= a.rate <= 10_000:
        raise ConfigError("bench-loop: --seconds must be > 0 and --rate within 1..10000 Hz")
    if a.lockstep:
        b = bench_lockstep(a.config, a.seconds, a.rate, a.lockstep, a.controller)
        print(f"bench-loop --lockstep: {b['runs']} runs of {b['ticks']} ticks ({b['controller']}, "
              f"{a.seconds:g} s at {a.rate:g} Hz)\n"
              f"  run() total   min {b['total_ms']['min']:.1f} ms, median {b['total_ms']['median']:.1f} ms "
              f"(CPU min {b['cpu_ms']['min']:.1f} ms)\n"
              f"  loop only     min {b['loop_ms']['min']:.1f} ms, median {b['loop_ms']['median']:.1f} ms "
              f"({b['us_per_tick_min']:.2f} us/tick)\n"
              f"  compute p50   {b['compute_us_p50']:.2f} us/tick (estimation + control + actuator path + safety)\n"
              f"  command chain {b['command_chain']}")
        if a.json:
            with open(a.json, "w", encoding="utf-8") as f:
                json.dump(_jsonable(b), f, indent=2)
        return 0
    report: dict = {"seconds": a.seconds, "rate_hz": a.rate, "priority": a.priority}
    ct = None
    if not a.no_cyclictest:
        print(f"bench-loop: cyclictest {a.seconds:g} s at {a.rate:g} Hz ...", file=sys.stderr, flush=True)
        ct, note = run_cyclictest(a.seconds, a.rate, a.priority)
        if ct is None:
            print(f"bench-loop: {note}", file=sys.stderr)
        report["cyclictest"] = ct
    what = "bare pacer" if a.pacer_only else f"rtctl loop ({a.config or 'paper-sim'}, real time)"
    if a.pacer_only:
        a.controller = None
    print(f"bench-loop: {what} {a.seconds:g} s at {a.rate:g} Hz ...", file=sys.stderr, flush=True)
    if a.pacer_only:
        rt = run_pacer_only(a.seconds, a.rate, a.priority, 150.0)
    else:
        rt = run_full_loop(a.config, a.seconds, a.rate, a.priority, a.controller)
    report["rtctl"] = rt

    lines = [f"bench-loop: {a.rate:g} Hz, {a.seconds:g} s each, priority {a.priority}",
             "  wake latency:"]
    lines.append(_row("cyclictest (C)", ct))
    lines.append(_row(f"rtctl {'pacer' if a.pacer_only else 'loop'}", rt["wake_latency_us"]))
    if not a.pacer_only:
        lines.append("  compute (estimation + control + actuator path + safety):")
        lines.append(_row("rtctl loop", rt["compute_us"]))
    lines.append(f"  rtctl: {rt['ticks']} of {rt['ideal_ticks']} ticks, cycle deficit "
                 f"{rt['cycle_deficit_pct']:.3f} %, missed deadlines {rt['missed_deadlines']} in "
                 f"{rt['overrun_events']} overruns, gc runs {rt['gc_runs']}; host: {', '.join(rt['host']) or '-'}")
    if not a.pacer_only:
        lines.append(f"  rtctl loop: {rt['controller']}, stop: {rt['stop_reason']}")
    if ct:
        lines.append(f"  cyclictest: {ct['cycles']} cycles in {max(1, round(a.seconds))} s, cycle deficit "
                     f"{ct['cycle_deficit_pct']:.3f} % (the host's own); {ct.get('overflows', 0)} samples > "
                     f"{HIST_MAX_US} us; {ct['command']}")
    checks = []
    checks.append(("cycle deficit <= 0.5 %", rt["cycle_deficit_pct"] <= TARGET_DEFICIT_PCT,
                   f"{rt['cycle_deficit_pct']:.3f} %"))
    if ct:
        extra = rt["cycle_deficit_pct"] - ct["cycle_deficit_pct"]
        report["deficit_over_cyclictest_pct"] = extra
        checks.append(("deficit - cyclictest's <= 0.5 % (info)", extra <= TARGET_DEFICIT_PCT,
                       f"{extra:+.3f} % points"))
    p99 = rt["wake_latency_us"].get("p99")
    if ct and ct.get("p99") and p99 is not None:
        ratio = p99 / ct["p99"]
        report["p99_ratio"] = ratio
        checks.append(("wake p99 <= 1.5x cyclictest p99", ratio <= TARGET_P99_RATIO,
                       f"ratio {ratio:.2f} ({p99:.1f} / {ct['p99']:.1f} us)"))
    if not a.pacer_only and rt["compute_us"].get("p99") is not None:
        c99 = rt["compute_us"]["p99"]
        checks.append(("compute p99 <= 200 us", c99 <= TARGET_COMPUTE_P99_US, f"{c99:.1f} us"))
    lines.append("  targets:")
    for name, ok, val in checks:
        lines.append(f"    {'PASS' if ok else 'FAIL'}  {name:<34} {val}")
    report["checks"] = {name: {"pass": ok, "value": val} for name, ok, val in checks}
    print("\n".join(lines))
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(_jsonable(report), f, indent=2)
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m rtctl.bench.loop", description=__doc__.splitlines()[0])
    add_options(parser)
    sys.exit(main(parser.parse_args()))
