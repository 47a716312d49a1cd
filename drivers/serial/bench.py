"""Benchmark: the rtctl loop closed over a real pty against `rtctl emulate`.

    python -m drivers.serial.bench [--rate 500] [--seconds 10] [--pace hardware|realtime]

Starts the emulator as a separate process, runs the real loop (`rtctl.run.runner`,
the same code as `rtctl run`, PDC by default) through `SerialPlant`, and prints
the loop's timing plus the serial link's own figures (JSON with --json):

* cycle deficit — three views: the loop's own (`timing.cycle_deficit_pct`),
  against the wall clock (ticks run vs seconds × rate), and against the device
  clock (samples the device should have sent over its elapsed time vs ticks
  that ran on a fresh one: includes the emulator's own overruns);
* sample latency (hardware pacing) — host receive time minus device sample
  time, minus its minimum: delivery + wake-up latency beyond the best case;
* command echo — COMMAND written → first SAMPLE reporting it applied (the
  device applies it at its next sample tick and reports it in that sample);
* POLL round trip (realtime pacing) — POLL written → its SAMPLE received.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np


def _start_emulator(device_rate: float, extra: list[str]) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "rtctl", "emulate", "--rate", f"{device_rate:g}", "--watchdog-ms", "250", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line.startswith("port: "):
        proc.kill()
        raise SystemExit(f"bench: the emulator did not start: {line!r} {proc.stderr.read()}")
    return proc, line.split(" ", 1)[1].strip()


def measure(rate: float, seconds: float, pace: str, controller: str, device_rate: float,
            emulator_args: list[str], plant_opts: dict, safety_opts: dict) -> dict:
    from rtctl.run.config import load_run_config
    from rtctl.run.record import COLUMNS
    from rtctl.run.runner import run

    from .plant import create_plant

    proc, port = _start_emulator(device_rate, emulator_args)
    try:
        overrides = {"plant.name": "serial", "plant.port": port, "run.rate_hz": rate,
                     "run.duration_s": seconds, "run.pace": pace, "controller.name": controller}
        overrides.update({f"plant.{k}": v for k, v in plant_opts.items()})
        overrides.update({f"safety.{k}": v for k, v in safety_opts.items()})
        cfg = load_run_config(None, overrides)
        plant = create_plant(cfg.plant.factory_config())
        result = run(cfg, plant=plant, record_dir=None, telemetry=None)
    finally:
        proc.terminate()
        try:
            _, emu_err = proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, emu_err = proc.communicate()
    s = result.summary
    cols = {name: result.ticks[:, j] for j, name in enumerate(COLUMNS)}
    n = len(cols["t"])
    t = cols["t"]
    fresh = int(np.count_nonzero(np.diff(t) > 0)) + 1 if n else 0
    dev_ideal = int(round((t[-1] - t[0]) * rate)) + 1 if n else 0
    wall_ideal = s["wall_s"] * rate
    st = plant.stats()
    return {
        "command": " ".join(sys.argv),
        "rate_hz": rate, "seconds": seconds, "pace": s["plant"]["pacing"], "controller": s["controller"],
        "stop_reason": s["stop_reason"], "stop_detail": s["stop_detail"], "ticks": n,
        "wall_s": s["wall_s"],
        "cycle_deficit_pct": {
            "loop": s["timing"]["cycle_deficit_pct"],
            "wall_clock": 100.0 * (1.0 - n / wall_ideal) if wall_ideal else math.nan,
            "device_clock": 100.0 * (1.0 - fresh / dev_ideal) if dev_ideal else math.nan,
        },
        "missed_deadlines": s["timing"]["missed_deadlines"],
        "wake_latency_us": s["timing"]["wake_latency_us"],
        "compute_us": s["timing"]["compute_us"],
        "sample_latency_us": st["sample_latency_us"],
        "cmd_echo_us": st["cmd_echo_us"],
        "poll_rtt_us": st["poll_rtt_us"],
        "link": {k: st[k] for k in ("samples", "lost_samples", "seq_gaps", "late_samples", "stale_reads",
                                    "device_skipped", "short_reads", "crc_errors", "framing_errors",
                                    "write_errors", "device_overruns")},
        "plant_opts": plant_opts,
        "host": s["timing"]["host"],
        "emulator": emu_err.strip().splitlines()[-1] if emu_err.strip() else "",
        "final_command_nm": s["final_command_nm"],
    }


def vm_baseline(seconds: float = 3.0, period_us: int = 1000) -> dict:
    """What this machine allows at all: a bare sleep loop on absolute deadlines
    (SCHED_FIFO where permitted), lateness distribution in µs."""
    import select
    import time

    from rtctl.loop.rt import RealtimeSetup

    with RealtimeSetup(priority=70, lock_memory=True) as rt:
        period = period_us * 1000
        t0 = time.monotonic_ns()
        late = []
        for k in range(1, int(seconds * 1e6 / period_us)):
            deadline = t0 + k * period
            now = time.monotonic_ns()
            if now < deadline:
                select.select([], [], [], (deadline - now) / 1e9)
            late.append((time.monotonic_ns() - deadline) / 1e3)
    late.sort()
    n = len(late)
    return {"n": n, "p50": late[n // 2], "p99": late[int(0.99 * n)], "p999": late[int(0.999 * n)],
            "max": late[-1], "over_5ms": sum(x > 5000 for x in late), "host": rt.notes}


def _fmt(d: dict) -> str:
    if not d or not d.get("n"):
        return "n/a"
    return f"p50 {d['p50']:.0f}  p99 {d['p99']:.0f}  p99.9 {d['p999']:.0f}  max {d['max']:.0f} us (n={d['n']})"


def report(a) -> int:
    """Run the benchmark `a` asks for (the options of cli.bench_main) and print it."""
    base = vm_baseline()
    if a.baseline_only:
        print(json.dumps(base, indent=2) if a.json else f"bare 1 kHz sleep loop: lateness {_fmt(base)}, "
              f"{base['over_5ms']} wake-ups > 5 ms late; host: {', '.join(base['host'])}")
        return 0
    r = measure(a.rate, a.seconds, a.pace, a.controller, a.device_rate, a.emulator_arg,
                {"stale_ms": a.stale_ms, "watchdog_ms": a.watchdog_ms},
                {"stale_ticks": max(10, int(a.stale_ms * 1e-3 * a.rate))})
    r["vm_baseline_us"] = base
    if a.json:
        print(json.dumps(r, indent=2))
        return 0
    c = r["cycle_deficit_pct"]
    print(f"serial closed loop over a pty: {r['controller']} at {r['rate_hz']:g} Hz, {r['pace']} pacing, "
          f"{r['ticks']} ticks in {r['wall_s']:.2f} s wall; stop: {r['stop_reason']} {r['stop_detail']}")
    print(f"  cycle deficit   loop {c['loop']:.3f} %, wall clock {c['wall_clock']:.3f} %, "
          f"device clock {c['device_clock']:.3f} %; missed deadlines {r['missed_deadlines']}")
    print(f"  sample latency  {_fmt(r['sample_latency_us'])}")
    print(f"  command echo    {_fmt(r['cmd_echo_us'])}")
    print(f"  POLL round trip {_fmt(r['poll_rtt_us'])}")
    print(f"  wake latency    {_fmt(r['wake_latency_us'])}")
    print(f"  compute         {_fmt(r['compute_us'])}")
    print(f"  link            {r['link']}")
    print(f"  host            {', '.join(r['host'])}")
    print(f"  machine         bare 1 kHz sleep loop just before: lateness {_fmt(base)}, "
          f"{base['over_5ms']} wake-ups > 5 ms late")
    print(f"  {r['emulator']}")
    return 0 if r["stop_reason"] == "completed" else 1


if __name__ == "__main__":   # its options are in cli.py, the package's only argparse
    from .cli import bench_main
    sys.exit(bench_main())
