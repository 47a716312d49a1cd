"""Bit-for-bit behaviour check against a saved reference (`python -m rtctl.bench.golden`).

A refactor that claims "behaviour unchanged" must leave every deterministic
output identical to the bit. This records, through the operator's CLI only
(so the same script measures any version of rtctl):

* the tick arrays of 10 s lockstep runs of `paper-sim`, the one-filter `rotflex`
  of 122927c (preset `rotflex-one-filter`: `rotflex` until #20; case
  `rotflex`, so references saved before the switch still check) and the
  `rotflex` preset from #20 to 25 Dec 2026 (preset `rotflex-bank15`: its stiffness bank,
  hub rate and mode damper; case `rotflex-bank`) and the `rotflex` preset since (the quiet
  window with loud filters; case `rotflex-loud`), each with the paper's faults (42) and Bouc–Wen hysteresis
  (the presets' defaults);
* the per-scenario metrics of `rtctl compare --scenario robust` (table.json).

    python -m rtctl.bench.golden save REF.npz     # on the reference commit
    python -m rtctl.bench.golden check REF.npz    # on the change: exit 0 only if identical

The timing columns (wake latency, compute time, wall clock) depend on the host
and are left out. Bit identity is a same-machine claim: another CPU or another
numpy/scipy build may round differently (the committed reference names the
versions it was made with). Columns renamed since the reference are compared
under `RENAMED` (old name -> new name).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

CASES = {
    "paper-sim": ["--config", "paper-sim"],
    "rotflex": ["--config", "rotflex-one-filter"],
    "rotflex-bank": ["--config", "rotflex-bank15"],
    "rotflex-loud": ["--config", "rotflex"],
}
HOST_COLUMNS = ("wake_latency_us", "compute_us", "wall_s")
# Columns renamed since the reference: {name in the reference: name now}.
RENAMED: dict[str, str] = {}


def _rtctl(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "rtctl", *args], check=True, stdout=subprocess.DEVNULL)


def _ticks(case: str, work: Path) -> dict[str, np.ndarray]:
    out = work / case
    _rtctl("run", *CASES[case], "--pace", "lockstep", "--no-telemetry", "--duration", "10", "--quiet",
           "--out", str(out))
    (run_dir,) = [p for p in out.iterdir() if p.is_dir()]
    table = pq.read_table(run_dir / "ticks.parquet")
    return {c: table.column(c).to_numpy() for c in table.column_names if c not in HOST_COLUMNS}


def _robust(work: Path) -> str:
    out = work / "robust"
    _rtctl("compare", "--scenario", "robust", "--out", str(out), "--figures", "off")
    table = json.loads((out / "table.json").read_text("utf-8"))
    results = [{k: v for k, v in r.items() if k not in ("wall_s", "elapsed_s")} for r in table["results"]]
    return json.dumps(results, sort_keys=True)


def measure() -> dict[str, np.ndarray]:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        data = {f"{case}/{col}": v for case in CASES for col, v in _ticks(case, work).items()}
        data["robust/results"] = np.array(_robust(work))
    return data


def provenance() -> str:
    import scipy
    return json.dumps({"numpy": np.__version__, "scipy": scipy.__version__, "python": platform.python_version(),
                       "machine": platform.machine(), "processor": platform.processor(),
                       "jit": os.environ.get("RTCTL_JIT", "1")})


# Metrics whose definition changed on purpose since the reference, with the bound the
# change implies. The band-crossing times are read on the linear interpolant between
# the last sample outside the band and the next (docs/study.md "Criteria"), no longer
# snapped to that next sample: the new time is never later and at most one period
# earlier (2 ms: the slowest rate of the robust set is 500 Hz).
REDEFINED = {"settling_time_s": 2e-3, "tip_below_1mm_after_s": 2e-3}
# Metrics added since the reference (new keys, nothing else of a run changes): compared where the
# reference has them.
ADDED = ("torque_limit_tick_fraction",)


def _results_differ(want: str, got: str) -> list[str]:
    """robust/results: equal but for REDEFINED metrics, each within its bound."""
    a, b = json.loads(want), json.loads(got)
    if len(a) != len(b):
        return [f"robust/results: {len(a)} -> {len(b)} results"]
    bad = []
    for ra, rb in zip(a, b):
        where = f"robust/results {ra.get('scenario')} {ra.get('controller')}"
        for key in ADDED:
            if key not in ra["metrics"]:
                rb["metrics"].pop(key, None)
        for key, bound in REDEFINED.items():
            old, new = ra["metrics"].pop(key, None), rb["metrics"].pop(key, None)
            if (old is None) != (new is None) or (old is not None and not 0.0 <= old - new <= bound):
                bad.append(f"{where}: {key} {old!r} -> {new!r} (redefined: may move earlier by <= {bound} s)")
        for r in (ra, rb):        # the failure lines quote the redefined values
            r["failed"] = [f.split(" ")[0] if f.split(" ")[0] in REDEFINED else f for f in r.get("failed", [])]
        if ra != rb:
            bad.append(f"{where}: differs")
    return bad


def check(ref: dict, now: dict) -> list[str]:
    """Every difference, one line each (empty: identical)."""
    bad = []
    for key, want in ref.items():
        if key.startswith("_"):
            continue
        case, _, col = key.partition("/")
        got = now.get(f"{case}/{RENAMED.get(col, col)}")
        if got is None:
            bad.append(f"{key}: missing now")
        elif want.shape != got.shape:
            bad.append(f"{key}: shape {want.shape} -> {got.shape}")
        elif key == "robust/results":
            bad.extend(_results_differ(str(want), str(got)))
        elif want.dtype.kind == "U":
            if str(want) != str(got):
                bad.append(f"{key}: differs")
        elif not np.array_equal(want.view(np.uint64) if want.dtype == np.float64 else want,
                                got.astype(want.dtype).view(np.uint64) if want.dtype == np.float64 else got):
            diff = np.flatnonzero(~((want == got) | (np.isnan(want) & np.isnan(got))))
            first = int(diff[0]) if len(diff) else -1
            bad.append(f"{key}: {len(diff)} samples differ, first at row {first} "
                       f"({want[first] if first >= 0 else ''!r} -> {got[first] if first >= 0 else ''!r})")
    return bad


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rtctl.bench.golden", description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=("save", "check"))
    ap.add_argument("reference", type=Path, help="the .npz reference file")
    a = ap.parse_args(argv)
    now = measure()
    if a.action == "save":
        np.savez_compressed(a.reference, _provenance=np.array(provenance()), **now)
        print(f"saved {len(now)} arrays to {a.reference}")
        return 0
    with np.load(a.reference) as z:
        ref = {k: z[k] for k in z.files}
    bad = check(ref, now)
    made = json.loads(str(ref.get("_provenance", "{}")))
    for line in bad[:40]:
        print(line)
    if bad:
        print(f"golden: {len(bad)} of {len(ref) - 1} arrays differ (reference made with {made}; here {provenance()})")
        return 1
    print(f"golden: all {len(ref) - 1} arrays identical to the bit ({a.reference}; robust/results but for "
          f"the redefined {', '.join(REDEFINED)}, each within its bound)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
