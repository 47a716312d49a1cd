"""Identification against hidden truth: the check and the benchmark.

    python -m sim_backend.identify_check --draws 10            # accuracy on 10 hidden draws
    python -m sim_backend.identify_check --bench --seconds 30  # time `identify` on one 30 s record
    python -m sim_backend.identify_check --effects --draws 3   # the rig effects (issue 21), every record kind
    python -m sim_backend.identify_check --effects --effect gauge --kind closed-loop --draws 3   # a subset

A draw is a rig the fit is not told: EI, c, I, hub friction and the strain
gain each uniform within ±30 % of the `rotflex` preset (seeded), simulated
with the preset's rig realism (SRV02 motor with back-EMF, 4096-count
encoder, a noisy strain gauge, no tip sensor, no tachometer).  Each draw
records one `excite` run (multisine) to fit and one PRBS run to hold out,
through `rtctl.run.runner.run` exactly as `rtctl run` records them, then runs
`identify` against the plain `rotflex` preset and compares with the truth.
The tests (tests/sim/test_sim_identify.py) use the same functions on short
records; this command runs the longer, heavier version.
"""

from __future__ import annotations

import math
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

from .params import ROTFLEX
from .plant import PRESET_DEFAULTS

SPREAD = 0.30                  # each hidden parameter within ±30 % of the preset
HIDDEN_KEYS = ("EI", "c", "I", "hub_friction_nm_s", "strain_gain_v_per_curvature")
# Done-when bounds of issue 11 (relative errors)
BOUNDS = {"EI": 0.03, "strain_gain_v_per_curvature": 0.03, "I": 0.05, "c": 0.30, "hub_friction_nm_s": 0.30}
MODE_BOUND = 0.01
NRMSE_BOUND = 0.05


def preset_values() -> dict:
    rig = PRESET_DEFAULTS["rotflex"]
    return {"EI": ROTFLEX.EI, "c": ROTFLEX.c, "I": ROTFLEX.I, "hub_friction_nm_s": rig["hub_friction_nm_s"],
            "strain_gain_v_per_curvature": rig["strain_gain_v_per_curvature"]}


def hidden_draw(seed: int) -> dict:
    """Seeded truth: each key uniform in preset × [0.7, 1.3]."""
    rng = random.Random(1_000_003 * seed + 17)
    return {k: v * rng.uniform(1.0 - SPREAD, 1.0 + SPREAD) for k, v in preset_values().items()}


def excite_overrides(duration_s: float, signal: str = "multisine", seed: int = 0) -> dict:
    """Run-config overrides of an excite run: the whole record is excitation
    except 0.5 s of rest first and ~20 % free decay at the end."""
    quiet = 0.5
    excite = max(1.0, 0.8 * duration_s - quiet)
    return {"controller.name": "excite", "controller.params.signal": signal, "controller.params.seed": seed,
            "controller.params.quiet_s": quiet, "controller.params.excite_s": excite,
            # chirp and prbs default to less than 10 % of the torque limit now (the strain channel's
            # ±10 V); the checks' rotflex records keep the 0.1 N m they were calibrated with
            **({"controller.params.amplitude": 0.1} if signal in ("chirp", "prbs") else {}),
            "actuator.faults": "none", "actuator.hysteresis": False, "run.duration_s": duration_s,
            "run.pace": "lockstep", "telemetry.enabled": False}


def record_sim(truth: dict, root: Path, duration_s: float, signal: str = "multisine", seed: int = 0,
               extra: dict | None = None) -> Path:
    """One lockstep `rotflex` run of the simulator with hidden `truth` ([plant] keys)."""
    from rtctl.run.config import load_run_config
    from rtctl.run.runner import run

    o = excite_overrides(duration_s, signal, seed)
    o.update({"plant.initial_tip_m": 0.0, "plant.seed": seed})
    o.update({f"plant.{k}": v for k, v in truth.items()})
    o.update(extra or {})
    r = run(load_run_config("rotflex", o), record_dir=root, telemetry=False)
    if not r.ok:
        raise RuntimeError(f"excite run stopped: {r.stop_reason} {r.summary.get('stop_detail')}")
    return r.run_dir


def record_fake_quanser(truth: dict, root: Path, duration_s: float, signal: str = "multisine",
                        seed: int = 0) -> Path:
    """One lockstep run through the Quanser driver against its fake HIL
    (`--rig fake-srv02`), the fake's link and strain gauge given `truth`
    ([fake.sim] EI, c, I, hub friction; [fake] strain volts per metre of tip)."""
    from rtctl.run.config import load_run_config
    from rtctl.run.runner import run

    sim = {k: truth[k] for k in ("EI", "c", "I", "hub_friction_nm_s")}
    fake = {"sim": sim, "seed": seed,
            "strain_tip_m_per_volt": ROTFLEX.L ** 2 / 3.0 / truth["strain_gain_v_per_curvature"]}
    o = excite_overrides(duration_s, signal, seed)
    o.update({"plant.name": "quanser", "plant.rig": "fake-srv02", "plant.calibration": "none",
              "plant.profile": {"fake": fake}})
    r = run(load_run_config("rotflex", o), record_dir=root, telemetry=False)
    if not r.ok:
        raise RuntimeError(f"excite run stopped: {r.stop_reason} {r.summary.get('stop_detail')}")
    return r.run_dir


def errors(ident, truth: dict) -> dict:
    """Relative error of each hidden key and of the first two hub-free modes."""
    from .rig_model import RigModel, base_config
    from rtctl.run.config import load_run_config

    out = {k: ident.values[k] / truth[k] - 1.0 for k in HIDDEN_KEYS}
    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    true_modes = model.modes_hz({**model.base_values(), **truth}, 2)["free"]
    for i, (f, ft) in enumerate(zip(ident.modes_hz["free"], true_modes)):
        out[f"mode{i + 1}_free"] = f / ft - 1.0
    return out


def failures(ident, truth: dict) -> list[str]:
    """What misses the done-when bounds (empty = all met)."""
    bad = []
    for k, e in errors(ident, truth).items():
        lim = BOUNDS.get(k, MODE_BOUND)
        if not abs(e) <= lim:
            bad.append(f"{k} {100 * e:+.2f} % (bound {100 * lim:g} %)")
    for ch in ("theta", "strain_v"):
        v = ident.holdout_nrmse.get(ch, math.inf)
        if not v < NRMSE_BOUND:
            bad.append(f"held-out NRMSE {ch} {100 * v:.2f} % (bound {100 * NRMSE_BOUND:g} %)")
    return bad


# -- the rig effects (issue 21) ------------------------------------------------------------
# Each effect's hidden range (the independently written rig: tip mass 4-10 g, Coulomb friction
# 6-10 mN m, a gauge 1 cm from the root behind a 200 Hz low-pass).  Coulomb up to 7 mN m: beyond, a
# friction torque held over a 2 ms period on the lightest drawn hub (0.7 x 2.1e-3 kg m^2) overshoots the
# rig's 0.01 rad/s sign smoothing (sim_backend.friction.check_step refuses it).
EFFECT_RANGES = {"coulomb": {"coulomb_friction_nm": (0.003, 0.007)}, "tip_mass": {"tip_mass_kg": (0.004, 0.010)},
                 "gauge": {"gauge_position_m": (0.005, 0.015), "gauge_lowpass_hz": (150.0, 300.0)},
                 "backlash": {"backlash_rad": (0.0005, 0.002)}}
# docs/identify.md "Rig effects": the done-when bounds (relative errors) and how they were derived.
EFFECT_BOUNDS = {"coulomb_friction_nm": 0.05, "tip_mass_kg": 0.05, "gauge_position_m": 0.10,
                 "gauge_lowpass_hz": 0.30, "backlash_rad": 0.05}
EFFECT_MODE_BOUND = 0.02       # the first two hub-locked and hub-free modes
DELAY_BOUND = 0.2              # periods
RECORD_KINDS = ("excite-500", "excite-1000", "closed-loop")


# The rig's delay [periods] the fit is not told (DELAY_KEY in a draw): 1 is the simulator's sensor delay
# (`plant.sensor_delay`: the sensors report the previous period's sample), 2 that and a command latched at
# the next tick (`delay_command`: the record's command one period ahead of what the plant applied).  A
# closed-loop record gets at most the sensor's period: shifting its command would lose the loop's first one.
DELAY_KEY = "delay_periods"
DELAYS = (0, 1, 2)


def effect_draw(seed: int, effect: str, delay: bool = True) -> dict:
    """Seeded truth of a rig with `effect` on: the link's hidden draw, the effect's keys and
    (`delay`) the rig's delay in periods, DELAY_KEY (its own seeded stream: the levels do not
    depend on it)."""
    rng = random.Random(7_000_003 * seed + 101)
    truth = hidden_draw(seed)
    truth.update({k: rng.uniform(lo, hi) for k, (lo, hi) in EFFECT_RANGES[effect].items()})
    if delay:
        truth[DELAY_KEY] = random.Random(9_000_011 * seed + 7).choice(DELAYS)
    return truth


def kind_delay(truth: dict, kind: str) -> int:
    """The delay [periods] a record of `kind` of rig `truth` has (closed loop: at most the sensor's)."""
    d = int(truth.get(DELAY_KEY, 0))
    return min(d, 1) if kind == "closed-loop" else d


def delay_command(run_dir: Path, periods: int) -> Path:
    """Rewrite a run's ticks in place so its recorded command is `periods` ahead of what the
    plant applied (the plant applies each recorded command that many periods late: a device
    latching at its next tick); the last `periods` samples dropped."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if periods <= 0:
        return run_dir
    t = pq.read_table(run_dir / "ticks.parquet")
    cols = {n: t.column(n).to_numpy()[:-periods] for n in t.column_names}
    for c in ("volts", "tau_applied"):
        cols[c] = t.column(c).to_numpy()[periods:]
    pq.write_table(pa.table(cols), run_dir / "ticks.parquet")
    return run_dir


def record_kind(truth: dict, root: Path, kind: str, seconds: float, seed: int, signal: str = "multisine",
                held_out: bool = False) -> Path:
    """One record of a hidden rig: an excite run at 500 Hz or 1 kHz, or a closed-loop `rtctl run`
    of the rotflex preset (HIFTC from its 2 cm tip deflection, its faults and hysteresis; on the
    model-free estimator when the preset's Kalman filter trips on the hidden link; `held_out`:
    released from the other side, -1.5 cm, a record of its own with motion to compare)."""
    delay = kind_delay(truth, kind)
    plant = {k: v for k, v in truth.items() if k != DELAY_KEY}
    if delay >= 1:
        plant["sensor_delay"] = True
    if kind == "closed-loop":
        from rtctl.run.config import load_run_config
        from rtctl.run.runner import run

        o = {"run.duration_s": seconds, "run.pace": "lockstep", "telemetry.enabled": False, "plant.seed": seed}
        if held_out:
            o["plant.initial_tip_m"] = -0.015
        o.update({f"plant.{k}": v for k, v in plant.items()})
        r = run(load_run_config("rotflex", o), record_dir=root, telemetry=False)
        if not r.ok and r.stop_reason == "estimator_diverged":
            # the preset's Kalman filter carries BASE's link, not the hidden one: the same loop on the
            # model-free estimator (still a closed-loop record of the same controller)
            o["estimator.state"] = "filters"
            r = run(load_run_config("rotflex", o), record_dir=root / "filters", telemetry=False)
        if not r.ok:
            raise RuntimeError(f"closed-loop run stopped: {r.stop_reason} {r.summary.get('stop_detail')}")
        return r.run_dir
    rate = float(kind.split("-")[1])
    return delay_command(record_sim(plant, root, seconds, signal, seed, extra={"run.rate_hz": rate}), delay - 1)


def effect_errors(ident, truth: dict, effect: str, kind: str = "excite-500") -> dict:
    """Relative errors of the first two hub-locked and hub-free modes and the effect's keys,
    and the delay's error in periods (against `kind_delay`: what a record of `kind` has)."""
    from .rig_model import RigModel, base_config
    from rtctl.run.config import load_run_config

    model = RigModel(base_config(load_run_config("rotflex").plant.factory_config()))
    true_modes = model.modes_hz({**model.base_values(), **{k: v for k, v in truth.items() if k != DELAY_KEY}}, 2)
    out = {}
    for hub in ("locked", "free"):
        for i, (f, ft) in enumerate(zip(ident.modes_hz[hub], true_modes[hub])):
            out[f"mode{i + 1}_{hub}"] = f / ft - 1.0
    out.update({k: ident.values[k] / truth[k] - 1.0 for k in EFFECT_RANGES[effect]})
    out["delay_periods"] = ident.delay - kind_delay(truth, kind)
    return out


def effect_failures(ident, truth: dict, effect: str, kind: str = "excite-500") -> list[str]:
    bad = []
    for k, e in effect_errors(ident, truth, effect, kind).items():
        lim = DELAY_BOUND if k == "delay_periods" else EFFECT_BOUNDS.get(k, EFFECT_MODE_BOUND)
        if not abs(e) <= lim:
            bad.append(f"{k} {e:+.3g} (bound {lim:g})")
    if ident.refused:
        bad.append("refused: " + "; ".join(ident.refused))
    return bad


def check_effects(draws: int, seconds: float, first_seed: int, effects=tuple(EFFECT_RANGES),
                  kinds=RECORD_KINDS, delay: bool = True) -> int:
    """Each effect on, each record kind, `draws` hidden draws: identify with --fit-effects
    naming the effect, a held-out record of the same kind (PRBS; closed loop: from -1.5 cm);
    `delay` False: the draws without their hidden delay (`effect_draw`)."""
    from .identify import identify

    failed = total = 0
    worst: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for effect in effects:
            for kind in kinds:
                for seed in range(first_seed, first_seed + draws):
                    truth = effect_draw(seed, effect, delay=delay)
                    root = Path(tmp) / f"{effect}-{kind}-{seed}"
                    try:
                        fit_dir = record_kind(truth, root / "fit", kind, seconds, seed)
                    except RuntimeError as e:     # the loop itself tripped: no record to identify
                        print(f"{effect:8s} {kind:11s} draw {seed}: no record ({e}); not counted", flush=True)
                        continue
                    try:
                        hold_dir = record_kind(truth, root / "hold", kind, seconds / 2, seed + 1000, "prbs",
                                               held_out=True)
                    except RuntimeError as e:
                        print(f"{effect:8s} {kind:11s} draw {seed}: no held-out record ({e}); not counted", flush=True)
                        continue
                    t0, c0 = time.perf_counter(), time.process_time()
                    ident = identify([str(fit_dir)], "rotflex", fit_effects=effect, holdout=[str(hold_dir)])
                    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
                    err = effect_errors(ident, truth, effect, kind)
                    bad = effect_failures(ident, truth, effect, kind)
                    failed += bool(bad)
                    total += 1
                    for k, e in err.items():
                        worst[k] = max(worst.get(k, 0.0), abs(e))
                    print(f"{effect:8s} {kind:11s} draw {seed} (delay {kind_delay(truth, kind)}): {dt:5.1f} s ({cpu:.1f} s CPU)  "
                          + "  ".join(f"{k} {e:+.4f}" if k == "delay_periods" else f"{k} {100 * e:+.2f}%"
                                      for k, e in err.items())
                          + "  held-out NRMSE " + ", ".join(f"{c} {100 * v:.2f}%" for c, v in ident.holdout_nrmse.items())
                          + f"  exit {1 if ident.refused else 0}"
                          + "  (link: " + " ".join(f"{k} {100 * (ident.values[k] / truth[k] - 1):+.2f}%"
                                                   for k in HIDDEN_KEYS) + ")"
                          + (f"  FAIL: {'; '.join(bad)}" if bad else ""), flush=True)
    print("worst |error|: " + ", ".join(f"{k} {v:.4f}" if k == "delay_periods" else f"{k} {100 * v:.3f} %"
                                        for k, v in worst.items()))
    print(f"{total - failed} of {total} identifications within the bounds")
    return 1 if failed else 0


def check(draws: int, seconds: float, holdout_s: float, first_seed: int) -> int:
    from .identify import identify

    worst: dict = {}
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(first_seed, first_seed + draws):
            truth = hidden_draw(seed)
            fit_dir = record_sim(truth, Path(tmp) / f"fit{seed}", seconds, "multisine", seed)
            hold_dir = record_sim(truth, Path(tmp) / f"hold{seed}", holdout_s, "prbs", seed + 1000)
            t0 = time.perf_counter()
            ident = identify([str(fit_dir)], "rotflex", holdout=[str(hold_dir)])
            dt = time.perf_counter() - t0
            err = errors(ident, truth)
            bad = failures(ident, truth)
            failed += bool(bad)
            for k, e in err.items():
                worst[k] = max(worst.get(k, 0.0), abs(e))
            for ch, v in ident.holdout_nrmse.items():
                worst[f"holdout_{ch}"] = max(worst.get(f"holdout_{ch}", 0.0), v)
            print(f"draw {seed}: {dt:5.1f} s  " + "  ".join(f"{k} {100 * e:+.3f}%" for k, e in err.items())
                  + f"  held-out NRMSE theta {100 * ident.holdout_nrmse['theta']:.2f}% strain "
                  f"{100 * ident.holdout_nrmse['strain_v']:.2f}%" + (f"  FAIL: {'; '.join(bad)}" if bad else ""))
    print("worst |error|: " + ", ".join(f"{k} {100 * v:.3f} %" for k, v in worst.items()))
    print(f"{draws - failed} of {draws} draws within the bounds")
    return 1 if failed else 0


def bench(seconds: float, seed: int) -> int:
    from .identify import identify
    from .output_error import Progress

    truth = hidden_draw(seed)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        d = record_sim(truth, Path(tmp), seconds, "multisine", seed)
        t_rec = time.perf_counter() - t0
        t0 = time.perf_counter()
        ident = identify([str(d)], "rotflex", progress=Progress())
        t_id = time.perf_counter() - t0
    bad = [b for b in failures(ident, truth) if "held-out" not in b]
    print(f"identify of a {seconds:g} s record ({ident.samples} samples at 1 kHz): {t_id:.1f} s "
          f"(recording it in lockstep took {t_rec:.1f} s); "
          + ("within the bounds" if not bad else "MISSED: " + "; ".join(bad)))
    return 0 if t_id <= 60.0 and not bad else 1



def rewrite_ticks(src: Path, dst: Path, edit) -> Path:
    """A copy of run directory `src` at `dst` with its ticks' columns edited
    in place by `edit({name: array})` (records identify must refuse, in tests)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    shutil.copytree(src, dst)
    t = pq.read_table(dst / "ticks.parquet")
    cols = {n: t.column(n).to_numpy().copy() for n in t.column_names}
    edit(cols)
    pq.write_table(pa.table(cols), dst / "ticks.parquet")
    return dst


def cli_error_line(capsys, argv: list[str]) -> str:
    """Run `rtctl argv` (in tests, with pytest's capsys): it must end with exit
    code 2 and exactly one `rtctl: error: ...` line, no traceback; returns it."""
    from rtctl.cli.main import main as cli

    assert cli(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rtctl: error: ") and "Traceback" not in err, err
    return lines[0]


if __name__ == "__main__":       # the command line lives in sim_backend/cli.py
    from .cli import identify_check_main
    sys.exit(identify_check_main())
