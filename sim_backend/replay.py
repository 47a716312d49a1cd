"""`rtctl replay RUN_DIR --config FILE [--out DIR]`: the sim-vs-real check.

Drives the model of FILE's `[plant]` (usually the run config `rtctl
identify` wrote) with the command the record says the plant applied, and
overlays model and measurement — θ, the strain-gauge volts, z(L), and their
spectra (Welch) — in `replay.png` and in `replay.rrd` for the Rerun viewer
(`rerun replay.rrd`), with the NRMSE per
channel (`replay.json`).  Only the session's own zeros are fitted to the
record — the θ zero, the strain offset and an initial tip deflection, by
linear least squares; the dynamics are FILE's.  On a simulator record the
true θ and z(L) (the `true_*` columns) are drawn too, and the model is
scored against them.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.errors import ConfigError

from .identify import check_same_rig
from .output_error import fit_nuisance, nrmse
from .recording import Recording, load_recording
from .rig_model import RigModel, base_config

APPLICATION_ID = "rtctl-replay"
WELCH_SEGMENT = 4096
COLOURS = {"measured": "0.45", "model": "tab:blue", "true": "tab:green", "estimator": "tab:orange"}
RR_COLOURS = {"measured": [120, 120, 120], "model": [31, 119, 180], "true": [44, 160, 44],
              "estimator": [255, 127, 14]}


@dataclass
class Replay:
    rec: Recording
    t: np.ndarray
    traces: dict          # channel -> {source: array}
    nrmse: dict           # "theta", "strain_v" (+ "true_theta", "true_z_tip" on a simulator record)
    delay: float
    config: str

    def spectra(self) -> dict:
        """channel -> (f, {source: PSD}) (Welch, the mean removed)."""
        from scipy import signal

        n = len(self.t)
        seg = min(WELCH_SEGMENT, 2 ** int(math.floor(math.log2(max(n // 4, 16)))))
        out = {}
        for ch, srcs in self.traces.items():
            spec = {}
            f = None
            for s, y in srcs.items():
                f, p = signal.welch(y - np.mean(y), fs=self.rec.rate_hz, nperseg=seg)
                spec[s] = p
            out[ch] = (f, spec)
        return out


def replay(run_dir: str, config: str, delay: float | None = None) -> Replay:
    from rtctl.config import load_run_config

    cfg = load_run_config(config)
    base = base_config(cfg.plant.factory_config())
    model = RigModel(base)
    rec = load_recording(run_dir)
    check_same_rig(rec, model, config)
    values = model.base_values()
    if delay is None:
        delay = 1.0 if base.sensor_delay else 0.0
    nu, pt, ps = fit_nuisance(model, values, rec, delay)
    th, _k, zl = model.simulate(values, rec, delay, nu.tip0, with_tip=True)
    traces = {"theta": {"measured": rec.theta, "model": pt}}
    scores = {"theta": nrmse(rec.theta, pt)}
    if ps is not None:
        traces["strain_v"] = {"measured": rec.strain, "model": ps}
        scores["strain_v"] = nrmse(rec.strain, ps)
    traces["z_tip"] = {"model": zl}
    if rec.z_tip_estimate is not None:
        traces["z_tip"]["estimator"] = rec.z_tip_estimate
    if "true_theta" in rec.truth:
        # the simulator's truth against the model's own state (no sensor, no offsets)
        traces["theta"]["true"] = rec.truth["true_theta"]
        scores["true_theta"] = nrmse(rec.truth["true_theta"], th)
    if "true_z_tip" in rec.truth:
        traces["z_tip"]["true"] = rec.truth["true_z_tip"]
        scores["true_z_tip"] = nrmse(rec.truth["true_z_tip"], zl)
    return Replay(rec=rec, t=rec.t - rec.t[0], traces=traces, nrmse=scores, delay=delay, config=config)


LABELS = {"theta": ("hub angle θ", "rad"), "strain_v": ("strain gauge", "V"), "z_tip": ("tip deflection z(L)", "m")}


def write_png(rp: Replay, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    chans = list(rp.traces)
    spectra = rp.spectra()
    fig, axes = plt.subplots(len(chans), 2, figsize=(13, 3.0 * len(chans)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1]})
    for row, ch in enumerate(chans):
        name, unit = LABELS[ch]
        ax, sx = axes[row]
        for src, y in rp.traces[ch].items():
            ax.plot(rp.t, y, color=COLOURS[src], lw=0.8 if src == "measured" else 1.0,
                    ls="--" if src == "true" else "-", label=src)
        score = rp.nrmse.get(ch)
        ax.set_title(f"{name}" + (f" — NRMSE {100 * score:.2f} %" if score is not None else ""), fontsize=10)
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", fontsize=8)
        f, spec = spectra[ch]
        for src, p in spec.items():
            sx.semilogy(f[1:], p[1:], color=COLOURS[src], lw=0.9, ls="--" if src == "true" else "-", label=src)
        sx.set_xlim(0, min(60.0, f[-1]))
        top = max(float(np.max(p[1:])) for p in spec.values())
        if top > 0:
            sx.set_ylim(top * 1e-8, top * 3.0)      # eight decades: noise floors stay readable
        sx.set_title(f"{name}: spectrum", fontsize=10)
        sx.set_ylabel(f"{unit}²/Hz")
    axes[-1][0].set_xlabel("t [s]")
    axes[-1][1].set_xlabel("f [Hz]")
    fig.suptitle(f"rtctl replay {rp.rec.path.name} with {rp.config} (command {rp.delay:.3g} period(s) late)", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_rrd(rp: Replay, path: Path) -> Path:
    import rerun as rr
    import rerun.blueprint as rrb

    rec = rr.RecordingStream(APPLICATION_ID)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec.set_sinks(rr.FileSink(str(path)))
    time_idx = [rr.TimeColumn("t", duration=np.rint(rp.t * 1e9).astype("int64").astype("timedelta64[ns]"))]
    spectra = rp.spectra()
    views = []
    for ch, srcs in rp.traces.items():
        name, unit = LABELS[ch]
        for src, y in srcs.items():
            ent = f"replay/{ch}/{src}"
            rec.log(ent, rr.SeriesLines(names=src, colors=[RR_COLOURS[src]], widths=1.2), static=True)
            rec.send_columns(ent, indexes=time_idx, columns=rr.Scalars.columns(scalars=np.ascontiguousarray(y)))
        f, spec = spectra[ch]
        keep = (f > 0) & (f <= 60.0)
        # spectra on their own timeline: frequency in mHz (a sequence index)
        f_idx = [rr.TimeColumn("frequency_mHz", sequence=np.rint(f[keep] * 1e3).astype(np.int64))]
        for src, p in spec.items():
            ent = f"spectrum/{ch}/{src}"
            rec.log(ent, rr.SeriesLines(names=f"{src} log10 PSD", colors=[RR_COLOURS[src]], widths=1.2),
                    static=True)
            rec.send_columns(ent, indexes=f_idx,
                             columns=rr.Scalars.columns(scalars=np.log10(np.maximum(p[keep], 1e-300))))
        score = rp.nrmse.get(ch)
        title = f"{name} [{unit}]" + (f", NRMSE {100 * score:.2f} %" if score is not None else "")
        views.append(rrb.Horizontal(
            rrb.TimeSeriesView(origin=f"/replay/{ch}", name=title),
            rrb.TimeSeriesView(origin=f"/spectrum/{ch}", name=f"{name}: log10 PSD vs frequency [mHz]"),
            column_shares=[2, 1]))
    rec.send_blueprint(rrb.Blueprint(rrb.Vertical(*views), collapse_panels=True), make_active=True,
                       make_default=True)
    rec.flush()
    rec.disconnect()
    return path


def _check_writable(out: Path) -> None:
    """Create `out` and prove a file can be written there, or one line saying why not."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {str(out)!r} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".rtctl-write-check"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ConfigError(f"--out {str(out)!r}: cannot write there ({e.strerror or e}); "
                          "give a writable directory") from None


def main(args) -> int:
    if args.delay is not None and not 0.0 <= args.delay <= 10.0:
        raise ConfigError(f"--delay {args.delay:g} must be 0..10 periods")
    run_dir = Path(args.run).parent if Path(args.run).suffix == ".parquet" else Path(args.run)
    out = Path(args.out) if args.out else run_dir / f"replay-{Path(args.config).stem}"
    if args.out or run_dir.is_dir():         # (a missing run directory: replay() says so)
        _check_writable(out)                 # before the fit: a replay never runs only to lose its figures
    rp = replay(args.run, args.config, args.delay)
    png = write_png(rp, out / "replay.png")
    rrd = write_rrd(rp, out / "replay.rrd")
    (out / "replay.json").write_text(json.dumps({"run": str(rp.rec.path), "config": args.config,
                                                 "delay_periods": rp.delay, "nrmse": rp.nrmse}, indent=2) + "\n",
                                     encoding="utf-8")
    print(f"rtctl replay: {rp.rec.path} through {args.config} ({len(rp.t)} samples, command {rp.delay:.3g} period(s) late)")
    for ch, v in rp.nrmse.items():
        print(f"  NRMSE {ch:12s} {100 * v:8.3f} %")
    print(f"  wrote {png}, {rrd} (open with `rtctl view {out}`), {out / 'replay.json'}")
    return 0
