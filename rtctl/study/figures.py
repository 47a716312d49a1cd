"""PNG figures of one scenario like the paper's Figs. 2–5 (matplotlib, Agg).

    fig2  deflection surface z(y, t) (from the runner's recorded beam profiles),
          one panel per HIFTC variant, all on one z and colour scale
    fig3  hub angle θ(t) of every controller against θ_d, and a zoom on the 2 % band
    fig4  tip deflection z(L, t) of every controller, and a zoom on ±3 mm
    fig5  u_fd (the law's output) against u_f (after the hysteresis) for HIFTC,
          fault windows shaded

Files: `<out>/<scenario>-fig2-surface.png`, ... Nothing here needs a display.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.registry import CONTROLLERS
from .scenarios import Scenario
from .study import tip_criteria

SURFACE_SECONDS = 3.0     # Fig. 2 shows the first seconds, where the vibration is
COLORS = CONTROLLERS.colors()       # {name: colour} of rtctl.core.registry


def _plt():
    # matplotlib (~0.3 s to import) only when a figure is drawn, with the Agg backend
    # chosen before pyplot loads (no display needed)
    import matplotlib
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    return plt


def _shade_faults(ax, tr) -> None:
    fa = tr.get("fault_active")
    if fa is None or not np.any(fa > 0.5):
        return
    t = tr["t"]
    on = fa > 0.5
    edges = np.flatnonzero(np.diff(on.astype(int)))
    starts = list(t[edges[on[edges + 1]] + 1]) if edges.size else []
    if on[0]:
        starts = [t[0]] + starts
    ends = list(t[edges[~on[edges + 1]] + 1]) if edges.size else []
    if on[-1]:
        ends = ends + [t[-1]]
    for a, b in zip(starts, ends):
        ax.axvspan(a, b, color="0.85", zorder=0, lw=0)


def write_figures(s: Scenario, outcomes: dict, out_dir: Path) -> list[Path]:
    """`outcomes`: controller → RunOutcome (with traces). Returns the PNG paths."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    # draw the tuned controller last, so it is on top
    runs = {c: o for c, o in sorted(outcomes.items(), key=lambda co: CONTROLLERS.canonical(co[0]) == "hiftc-tuned")
            if o.traces}
    title = (f"{s.name}: theta_d = {s.theta_d:.4g} rad, {s.rate_hz:g} Hz, tip(0) = {s.initial_tip_m * 1e3:g} mm, "
             f"faults {s.faults_label}, mu = {s.bouc_wen.mu1:g}/{s.bouc_wen.mu2:g}"
             if s.hysteresis else f"{s.name}: no hysteresis, faults {s.faults_label}")

    # Fig. 2: surface(s)
    surf = [(c, o) for c, o in runs.items() if o.profiles is not None and c.startswith("hiftc")]
    surf.sort(key=lambda co: 0 if co[0] == "hiftc-tuned" else 1)
    if surf:
        fig = plt.figure(figsize=(6.0 * len(surf), 4.8))
        shown = []
        for c, o in surf:
            t, y, Z = o.profiles
            keep = t <= SURFACE_SECONDS + 1e-9      # the decay is over in the first seconds
            shown.append((c, t[keep], y, Z[keep] * 1e3))
        # one z axis and one colour scale for every panel: side by side they compare
        zmax = max(float(np.nanmax(np.abs(Z))) for *_, Z in shown) or 1.0
        for i, (c, t, y, Zmm) in enumerate(shown):
            ax = fig.add_subplot(1, len(shown), i + 1, projection="3d")
            Y, T = np.meshgrid(y, t)
            ax.plot_surface(T, Y, Zmm, cmap="viridis", vmin=-zmax, vmax=zmax, linewidth=0,
                            antialiased=False, rcount=min(len(t), 400), ccount=len(y))
            ax.set_zlim(-zmax, zmax)
            ax.set_xlabel("t [s]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z(y,t) [mm]", labelpad=8)
            ax.view_init(elev=28, azim=-70)
            ax.set_title(f"{c}")
        fig.suptitle(f"Fig. 2 - deflection z(y,t), same z scale in both panels\n{title}", fontsize=9)
        fig.subplots_adjust(left=0.02, right=0.93, top=0.86, bottom=0.04, wspace=0.12)
        p = out_dir / f"{s.name}-fig2-surface.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)

    first = next(iter(runs.values())).traces if runs else None

    def line_figure(key, scale, ylabel, tag, what, decorate, zoom=None):
        """One panel, plus a zoom panel `zoom = (lo, hi, title)` when given; the
        title above both, the legend outside the traces (right of the panels)."""
        fig, axes = plt.subplots(2 if zoom else 1, 1, figsize=(9, 6.6 if zoom else 4.4), squeeze=False,
                                 layout="constrained")
        for j, ax in enumerate(axes[:, 0]):
            for c, o in runs.items():
                canonical = CONTROLLERS.canonical(c)          # an alias (hiftc) in its target's colour
                ax.plot(o.traces["t"], o.traces[key] * scale, label=c, color=COLORS.get(canonical),
                        lw=1.6 if canonical == "hiftc-tuned" else 1.0)
            decorate(ax, j)
            if first is not None:
                _shade_faults(ax, first)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if j == 1:
                ax.set_ylim(zoom[0], zoom[1])
                ax.set_title(zoom[2], fontsize=8)
        ax.set_xlabel("t [s] (grey: fault windows)")
        fig.suptitle(f"{what}\n{title}", fontsize=9)
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside right center", fontsize=8)   # clear of the title
        p = out_dir / f"{s.name}-{tag}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)

    band = 0.02 * abs(s.theta_d)              # the settling band of the metrics (2 %)

    def theta_marks(ax, panel):
        ax.axhline(s.theta_d, color="k", ls="--", lw=0.8, label="theta_d" if panel == 0 else None)
        ax.axhspan(s.theta_d - band, s.theta_d + band, color="tab:purple", alpha=0.18, lw=0,
                   label="2 % band" if panel == 0 else None)
        for edge in (s.theta_d - band, s.theta_d + band):
            ax.axhline(edge, color="tab:purple", ls=":", lw=0.8)

    tip_bounds = tip_criteria(s)               # the scenario's own (T, bound): 88 mm has two
    t_end = float(first["t"][-1]) if first is not None else s.duration_s

    def tip_marks(ax, panel):
        for k, (t0, b) in enumerate(tip_bounds):
            style = dict(color="k", lw=1.2, ls=("--", "-.", ":")[k % 3], zorder=4)   # above the traces
            ax.hlines([-b * 1e3, b * 1e3], t0, t_end, **style,
                      label=f"|z(L)| < {b * 1e3:g} mm after {t0:g} s" if panel == 0 else None)
            ax.axvline(t0, color="k", lw=0.6, ls=style["ls"], zorder=4)

    zoom_rad = 5 * band if band > 0 else 0.05
    line_figure("theta", 1.0, "theta [rad]", "fig3-theta", "Fig. 3 - hub angle theta(t) against theta_d",
                theta_marks, zoom=(s.theta_d - zoom_rad, s.theta_d + zoom_rad,
                                   f"zoom: theta_d +-{zoom_rad * 1e3:.3g} mrad; shaded: the 2 % settling band "
                                   f"(+-{band * 1e3:.3g} mrad)"))
    line_figure("z_tip", 1e3, "z(L,t) [mm]", "fig4-tip",
                "Fig. 4 - tip deflection z(L,t) with the scenario's tip criteria"
                + ("" if tip_bounds else " (none: judged on completing)"), tip_marks,
                zoom=(-3.0, 3.0, "zoom: z(L) within +-3 mm"))

    # Fig. 5: u_fd vs u_f for the HIFTC variants
    hif = [(c, o) for c, o in runs.items() if c.startswith("hiftc")]
    if hif:
        fig, axes = plt.subplots(len(hif), 1, figsize=(8, 3.0 * len(hif)), squeeze=False)
        for ax, (c, o) in zip(axes[:, 0], hif):
            tr = o.traces
            _shade_faults(ax, tr)
            ax.plot(tr["t"], tr["u_fd"], label="u_fd (law)", lw=1.0)
            uf = tr["u_f"]
            if np.any(np.isfinite(uf)):
                ax.plot(tr["t"], uf, label="u_f (after hysteresis)", lw=1.0, ls="--")
            ax.plot(tr["t"], tr["tau_cmd"], label="tau (after faults)", lw=0.8, alpha=0.7)
            ax.set_ylabel("hub torque [N m]")
            ax.set_title(f"{c}", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
            lim = np.nanmax(np.abs(np.concatenate([tr["u_fd"], tr["tau_cmd"]])))
            if math.isfinite(lim) and lim > 0:
                ax.set_ylim(-1.1 * lim, 1.1 * lim)
        axes[-1, 0].set_xlabel("t [s] (grey: fault windows)")
        fig.suptitle(f"Fig. 5 - control inputs of the HIFTC variants\n{title}", fontsize=9)
        fig.tight_layout()
        p = out_dir / f"{s.name}-fig5-inputs.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths
