"""`rtctl replay RUN_DIR --config FILE [--out DIR]`: the sim-vs-real check.

Drives the model of FILE's `[plant]` (usually the run config `rtctl
identify` wrote) with the command the record says the plant applied, and
overlays model and measurement — θ, the strain-gauge volts, z(L), and their
spectra (Welch) — in `replay.png` and in `replay.rrd` for the Rerun viewer
(`rerun replay.rrd`), with the NRMSE per
channel (`replay.json`), a residual row (measured − model), and in
`bode.png` the model's frequency response over the record's Welch estimate
(sim_backend.frequency).  Only the session's own zeros are fitted to the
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

from rtctl.core import paths
from rtctl.core.errors import ConfigError

from .identify import check_same_rig
from .output_error import fit_nuisance, nrmse
from .recording import Recording, load_recording
from .frequency import analytic, empirical, modes_hz
from .plant import SimConfig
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
    base: SimConfig | None = None      # the model's [plant]: its frequency response (bode.png)

    def spectra(self) -> dict:
        """channel -> (f, {source: PSD}) (Welch, the mean removed)."""
        from scipy import signal          # here: scipy.signal costs every `rtctl` start ~0.6 s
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
    from rtctl.run.config import load_run_config

    cfg = load_run_config(config)
    base = base_config(cfg.plant.factory_config())
    model = RigModel(base)
    rec = load_recording(run_dir)
    check_same_rig(rec, model, config)
    values = model.base_values()
    if delay is None:
        delay = 1.0 if base.resolved("sensor_delay") else 0.0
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
    return Replay(rec=rec, t=rec.t - rec.t[0], traces=traces, nrmse=scores, delay=delay, config=config,
                  base=base)


LABELS = {"theta": ("hub angle θ", "rad"), "strain_v": ("strain gauge", "V"), "z_tip": ("tip deflection z(L)", "mm")}
SCALE = {"z_tip": 1e3}          # traces are SI; figures show z(L) in mm


def write_png(rp: Replay, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    chans = list(rp.traces)
    spectra = rp.spectra()
    fitted = [ch for ch in chans if "measured" in rp.traces[ch] and "model" in rp.traces[ch]]
    fig, axes = plt.subplots(len(chans) + 1, 2, figsize=(13, 3.0 * (len(chans) + 1)), squeeze=False,
                             gridspec_kw={"width_ratios": [2.2, 1]})
    for row, ch in enumerate(chans):
        name, unit = LABELS[ch]
        ax, sx = axes[row]
        scale = SCALE.get(ch, 1.0)
        for src, y in rp.traces[ch].items():
            ax.plot(rp.t, scale * y, color=COLOURS[src], lw=0.8 if src == "measured" else 1.0,
                    ls="--" if src == "true" else "-", label=src)
        score = rp.nrmse.get(ch)
        ax.set_title(f"{name}" + (f" — NRMSE {100 * score:.2f} %" if score is not None else ""), fontsize=10)
        ax.set_ylabel(unit)
        ax.legend(loc="upper right", fontsize=8)
        f, spec = spectra[ch]
        for src, p in spec.items():
            sx.semilogy(f[1:], scale ** 2 * p[1:], color=COLOURS[src], lw=0.9, ls="--" if src == "true" else "-",
                        label=src)
        sx.set_xlim(0, min(60.0, f[-1]))
        top = max(float(np.max(scale ** 2 * p[1:])) for p in spec.values())
        if top > 0:
            sx.set_ylim(top * 1e-8, top * 3.0)      # eight decades: noise floors stay readable
        sx.set_title(f"{name}: spectrum", fontsize=10)
        sx.set_ylabel(f"{unit}²/Hz")
    _residual_panel(rp, fitted, axes[-1][0], axes[-1][1])
    axes[-1][0].set_xlabel("t [s]")
    axes[-1][1].set_xlabel("f [Hz]")
    fig.suptitle(f"rtctl replay {rp.rec.path.name} with {rp.config} (command {rp.delay:.3g} period(s) late)", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _residual_panel(rp: Replay, chans: list, ax, sx) -> None:
    """measured − model per fitted channel, each relative to its measured RMS (one axis for all),
    and the residuals' spectra: what the model leaves unexplained, and at which frequencies."""
    from scipy import signal
    ax.axhline(0.0, color="0.6", lw=0.6)
    for ch, colour in zip(chans, ("tab:purple", "tab:red")):
        tr = rp.traces[ch]
        r = tr["measured"] - tr["model"]
        rms = float(np.sqrt(np.mean((tr["measured"] - np.mean(tr["measured"])) ** 2))) or 1.0
        ax.plot(rp.t, 100.0 * r / rms, color=colour, lw=0.7, label=f"{LABELS[ch][0]} ({LABELS[ch][1]})")
        seg = min(WELCH_SEGMENT, 2 ** int(math.floor(math.log2(max(len(r) // 4, 16)))))
        f, p = signal.welch(r - np.mean(r), fs=rp.rec.rate_hz, nperseg=seg)
        sx.semilogy(f[1:], p[1:] / rms ** 2, color=colour, lw=0.9, label=LABELS[ch][0])
    ax.set_title("residual: measured − model (each relative to its measured RMS)", fontsize=10)
    ax.set_ylabel("% of RMS")
    ax.legend(loc="upper right", fontsize=8)
    sx.set_xlim(0, min(60.0, 0.5 * rp.rec.rate_hz))
    sx.set_title("residual: spectrum", fontsize=10)
    sx.set_ylabel("1/Hz (relative)")


def write_bode(rp: Replay, path: Path) -> Path:
    """The model's frequency response (line) over the record's estimate (dots, ±1 random-error
    band), magnitude [dB], phase [deg] and coherence, for command → θ and command → strain,
    with the hub-free (poles) and hub-locked (zeros of → θ) modes marked (sim_backend.frequency)."""
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    emp = empirical(rp.rec)
    keep = (emp.f > 0) & (emp.f <= min(60.0, 0.45 * rp.rec.rate_hz))
    f = emp.f[keep]
    model = analytic(rp.base, rp.rec.rate_hz, rp.delay, f)
    modes = modes_hz(rp.base, 4)
    cmd = "V" if rp.rec.input_kind == "volts" else "N m"
    chans = [ch for ch in ("theta", "strain_v") if ch in emp.H]
    fig, axes = plt.subplots(3, len(chans), figsize=(6.5 * len(chans), 8.5), squeeze=False, sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1.6, 1]})
    for col, ch in enumerate(chans):
        name, unit = LABELS[ch]
        mag, ph, coh = axes[0][col], axes[1][col], axes[2][col]
        H, Hm, g2 = emp.H[ch][keep], model[ch], emp.coherence[ch][keep]
        eps = np.minimum(emp.relative_error(ch)[keep], 0.99)
        good = g2 > 0.5
        db = 20 * np.log10(np.abs(H))
        mag.fill_between(f, db + 20 * np.log10(1 - eps), db + 20 * np.log10(1 + eps), color=COLOURS["measured"],
                         alpha=0.25, lw=0, label="record ±1 random error")
        mag.plot(f[good], db[good], ".", ms=3, color=COLOURS["measured"], label="record (H1, γ² > 0.5)")
        mag.plot(f[~good], db[~good], ".", ms=2, color="0.8", label="record (γ² ≤ 0.5)")
        mag.plot(f, 20 * np.log10(np.abs(Hm)), color=COLOURS["model"], lw=1.2, label=f"model ({rp.config})")
        unwrap = np.unwrap(np.angle(Hm))
        # the record's phase on the model's branch: both read as the same multiple of 360°
        pe = np.angle(H) + 2 * np.pi * np.round((unwrap - np.angle(H)) / (2 * np.pi))
        ph.plot(f[good], np.degrees(pe[good]), ".", ms=3, color=COLOURS["measured"])
        ph.plot(f[~good], np.degrees(pe[~good]), ".", ms=2, color="0.8")
        ph.plot(f, np.degrees(unwrap), color=COLOURS["model"], lw=1.2)
        coh.plot(f, g2, color=COLOURS["measured"], lw=0.9)
        for ax in (mag, ph, coh):
            for i, v in enumerate(modes["free"]):
                ax.axvline(v, color="tab:red", lw=0.7, ls="--", alpha=0.7,
                           label="hub-free modes, undamped (poles)" if ax is mag and i == 0 else None)
            if ch == "theta":
                for i, v in enumerate(modes["locked"]):
                    ax.axvline(v, color="tab:green", lw=0.7, ls=":", alpha=0.9,
                               label="hub-locked modes, undamped (zeros)" if ax is mag and i == 0 else None)
            ax.grid(True, which="both", alpha=0.3)
        mag.set_xscale("log")
        mag.set_title(f"command → {name}", fontsize=10)
        mag.set_ylabel(f"|H| [dB re 1 {unit}/{cmd}]")
        ph.set_ylabel("phase [deg]")
        coh.set_ylabel("coherence γ²")
        coh.set_ylim(0, 1.05)
        coh.set_xlabel("f [Hz]")
        mag.legend(loc="lower left", fontsize=7)
    coh.set_xlim(f[0], f[-1])
    fig.suptitle(f"rtctl replay {rp.rec.path.name}: frequency response of {rp.config} over the record's "
                 f"(Welch, {emp.averages} averages, command {rp.delay:.3g} period(s) late)", fontsize=10)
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
            rec.send_columns(ent, indexes=time_idx, columns=rr.Scalars.columns(scalars=np.ascontiguousarray(SCALE.get(ch, 1.0) * y)))
        f, spec = spectra[ch]
        keep = (f > 0) & (f <= 60.0)
        # spectra on their own timeline: frequency in mHz (a sequence index)
        f_idx = [rr.TimeColumn("frequency_mHz", sequence=np.rint(f[keep] * 1e3).astype(np.int64))]
        for src, p in spec.items():
            ent = f"spectrum/{ch}/{src}"
            rec.log(ent, rr.SeriesLines(names=f"{src} log10 PSD", colors=[RR_COLOURS[src]], widths=1.2),
                    static=True)
            rec.send_columns(ent, indexes=f_idx,
                             columns=rr.Scalars.columns(scalars=np.log10(np.maximum(SCALE.get(ch, 1.0) ** 2 * p[keep], 1e-300))))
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


def main(args) -> int:
    if args.delay is not None and not 0.0 <= args.delay <= 10.0:
        raise ConfigError(f"--delay {args.delay:g} must be 0..10 periods")
    run_dir = Path(args.run).parent if Path(args.run).suffix == ".parquet" else Path(args.run)
    out = Path(args.out) if args.out else run_dir / f"replay-{Path(args.config).stem}"
    if args.out or run_dir.is_dir():         # (a missing run directory: replay() says so)
        paths.writable_dir(out)            # before the fit: a replay never runs only to lose its figures
    rp = replay(args.run, args.config, args.delay)
    png = write_png(rp, out / "replay.png")
    rrd = write_rrd(rp, out / "replay.rrd")
    bode = write_bode(rp, out / "bode.png")
    (out / "replay.json").write_text(json.dumps({"run": str(rp.rec.path), "config": args.config,
                                                 "delay_periods": rp.delay, "nrmse": rp.nrmse}, indent=2) + "\n",
                                     encoding="utf-8")
    print(f"rtctl replay: {rp.rec.path} through {args.config} ({len(rp.t)} samples, command {rp.delay:.3g} period(s) late)")
    for ch, v in rp.nrmse.items():
        print(f"  NRMSE {ch:12s} {100 * v:8.3f} %")
    print(f"  wrote {png}, {bode}, {rrd} (open with `rtctl view {out}`), {out / 'replay.json'}")
    return 0
