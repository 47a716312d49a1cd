"""The safety supervisor: the last stage before `plant.write`.

Every tick `limit(u, x, m, missed, dt)` returns the torque that may reach the
plant.  Limits that only shape the command (saturation, slew) clip; limits
that mean "this run must stop" *trip*: the supervisor latches a reason and
the tick, returns 0.0 from then on, and the loop stops — zero written,
`plant.safe_stop()`, close, record.  A NaN/inf never leaves `limit`.

Trip reasons (summary.json `stop_reason`; see docs/loop.md for what to do):

    nan_guard        non-finite command or state (controller/estimator blew up)
    theta_limit      hub angle outside [theta_min, theta_max]
    tip_limit        |z(L)| above tip_limit_m
    stale_sensor     sample sequence / time not advancing for stale_ticks reads
    time_backwards   a sample's time earlier than the previous sample's
    seq_backwards    a sample's sequence number below the previous one's
    theta_jump       the hub angle moved further in one step than the actuator can
                     move it (torque limit / hub inertia, with margin: a sensor spike,
                     a glitch, an encoder offset)
    plant_fault      the plant reported a stop reason (device error, lost data) or
                     refused a write
    overrun          max_consecutive_missed deadlines missed in a row
    record_failed    the record could not be written (disk full, I/O error, writer stuck)
    estimator_diverged  the model-based estimator's sensors disagree with its own
                     prediction for longer than its noise explains (below)
    gauge_tip_limit  the tip bound on the strain gauge itself (its calibration, no model)
    chatter          the command reverses between the torque limits, or sits at
                     the limit, on too many ticks of a sliding window
    signal SIGINT    operator e-stop (Ctrl-C), likewise SIGTERM / SIGHUP (terminal
                     closed, SSH dropped) / SIGBREAK and the console-close event on Windows
"""

from __future__ import annotations

import math
import signal
import sys
import threading

from ..core.signals import Signal
from ..core.plant import StrainCalibration

_isfinite = math.isfinite
_INF = math.inf

# theta_jump: the measured second difference of θ may exceed the actuator's own
# (torque_limit / hub_inertia) dt² by this factor (the beam's root moment, sensor
# noise and estimator-free raw samples), plus an absolute floor for encoder
# quantisation (a few counts of even a coarse 1024-count encoder).
JUMP_MARGIN = 20.0
JUMP_FLOOR_RAD = 0.02

# estimator_diverged: each tick's normalised innovation counts at most this much in
# the moving mean (below); a right model exceeds it with probability e^(-NIS_CAP n_y/2)
# per tick (χ²(n_y)/n_y; 2e-9 for two sensors), and it only caps, never trips
NIS_CAP = 20.0

# Cross-checks that do not trust the estimator's model ([safety] keys, deploy/RUNBOOK.md).
#
# estimator_diverged.  A Kalman filter whose model is right has innovations
# e = y − C s⁻ that are white with covariance Σ = C P⁻ Cᵀ + R (its own design).
# The kernel returns ν_k = Σ_j e_j² / (Σ_jj + a_j²) / n_y (State.nis), with a_j the
# model error the supervisor allows: innovation_model_error × the prediction ŷ_j on
# each sensor but the encoder, innovation_theta_allowance_rad on the encoder (a
# reduced model of a real link: its error grows with the motion, not with the
# sensor's noise).  With a_j = 0 and a right model ν is χ²(n_y)/n_y, mean 1 (the
# allowances only lower it).  The supervisor keeps the exponentially weighted mean
# w_k = w + α (ν_k − w), α = 1/(innovation_window_s · rate), close to χ²(n)/n with
# n = n_y (2 − α)/α (the mean and variance of a weighted sum of independent
# χ²(n_y) terms), and trips when w exceeds innovation_bound.  Defaults (window
# 0.05 s, bound 4.5, 5 %, 0.01 rad), two sensors: n ≈ 200 at 1 kHz, ≈ 100 at 500 Hz,
# so a right model would false-alarm per tick with probability below
# scipy.stats.chi2.sf(4.5 n, n) ≈ 1e-45 at 500 Hz.  What decides the allowances is
# the shipped filters' model error, measured (docs/loop.md "Trip latencies"): the
# rotflex preset on its own simulated rig peaks at w = 0.02-0.06 (rest or 88 mm,
# 500 Hz or 1 kHz, faults on or off); EI or I 20 % off from 20 mm completes; EI 30 %
# off trips 0.25-0.40 s into the run, with the paper's faults or without (with a 10 %
# allowance EI 30 % stiff with faults took 0.69 s: the faults halve the torque, the
# link swings gently and the innovation stays within 10 % of the swing).  The
# emulated rig is further from the filter's model (the serial preset released from
# 88 mm: 4.28 at 10 %, a trip at 5 %), so serial-rotflex allows 20 % (2.75); a gauge
# read 0.3x trips it at 0.24-0.28 s on the hub angle.  EI 20 % off released from
# 88 mm, and EI 20 % soft with the paper's faults after ~5 s, do trip: each of those
# runs fails the study's criteria with the check off too (docs/loop.md).  The first
# innovation_grace_s (0.2 s) are not judged (w is kept): the steady-state Σ holds once
# the filter has forgotten its start.  A large ν_k must persist: each tick's ν counts
# at most NIS_CAP (a prediction that crosses zero has no model-error allowance, and
# one such tick on the emulated rig gives ν ≈ 250), so one tick adds at most α NIS_CAP
# (0.8 at 500 Hz) to w.
#
# gauge_tip_limit.  The tip bound on the gauge alone: z(L) ≈ (v − offset) ·
# curvature_per_volt · tip_per_curvature (the static tip-load shape, right for the
# first mode), first-order low-passed at gauge_tip_lowpass_hz (the higher modes
# bend the root far more per mm of tip), times gauge_tip_factor (how far low the
# calibration may read), against tip_limit_m.
#
# chatter.  Two moving fractions of ticks (exponential window, chatter_window_s):
# ticks whose command is clipped at the torque limit, and of those the ones whose
# previous command had the other sign (a reversal: bang-bang between the limits).
# Updated only on ticks at the limit (the decay since the last one in one power),
# so a run that never saturates pays one compare.


class SafetySupervisor:
    """Saturation + slew shaping and latched trips."""

    # the record column of what limit() returns: what is commanded to the plant
    output = Signal("tau", "N m", "the command after safety limiting, written to the plant",
                    plot="/control", label="τ (after safety)")

    def __init__(self, cfg, plant_torque_limit_nm: float = math.inf, hub_inertia: float = math.nan,
                 rate_hz: float = math.nan, gauge: StrainCalibration | None = None):
        """Args:
            cfg: an `rtctl.run.config.SafetySection`.
            plant_torque_limit_nm: the plant's own torque limit (PlantInfo.torque_limit_nm).
            hub_inertia: [kg m²] from the plant (PlantInfo.hub_inertia; NaN: no theta_jump check).
            rate_hz: the loop rate (NaN: no estimator_diverged or chatter check).
            gauge: the strain gauge's calibration the estimator uses (None: no
                gauge_tip_limit check: the plant has no gauge, or the estimate is the
                sensors' own, not a model's)."""
        lim = float(cfg.torque_limit_nm)
        if _isfinite(plant_torque_limit_nm) and plant_torque_limit_nm > 0.0:
            lim = min(lim, float(plant_torque_limit_nm))
        self.torque_limit = lim
        self.theta_min = float(cfg.theta_min)
        self.theta_max = float(cfg.theta_max)
        self.tip_limit = float(cfg.tip_limit_m)
        self.slew = float(cfg.slew_limit_nm_per_s)
        self.stale_ticks = int(cfg.stale_ticks)
        self.max_missed = int(cfg.max_consecutive_missed)
        # largest hub acceleration the actuator can produce [rad/s²] (inf: unknown → no check)
        self.accel_max = (lim / hub_inertia if _isfinite(hub_inertia) and hub_inertia > 0.0 and _isfinite(lim)
                          else math.inf)
        self._jump_gain = JUMP_MARGIN * self.accel_max      # the theta_jump bound's constant factor
        rated = _isfinite(rate_hz) and rate_hz > 0.0
        self.innovation_bound = float(cfg.innovation_bound) if rated and cfg.innovation_bound > 0.0 else _INF
        self._nis_a = min(1.0, 1.0 / (cfg.innovation_window_s * rate_hz)) if rated else 0.0
        self.innovation_window_s = float(cfg.innovation_window_s)
        # the steady-state Σ holds once the filter has forgotten its start (the prime's prior)
        self._nis_from = int(math.ceil(cfg.innovation_grace_s * rate_hz)) if rated else 0
        # gauge_tip_limit: the tip per gauge volt k and the low-pass factor a, folded into
        # y ← q y + b v − c (q = 1 − a, b = a k, c = a k offset); off without a gauge
        g = gauge
        k = (g.curvature_per_volt * g.tip_per_curvature * float(cfg.gauge_tip_factor)
             if g is not None and rated else 0.0)
        self._gauge_on = bool(k) and _isfinite(k)
        a = (1.0 - math.exp(-2.0 * math.pi * cfg.gauge_tip_lowpass_hz / rate_hz)) if self._gauge_on else 0.0
        self._gauge_q, self._gauge_b = 1.0 - a, a * k if self._gauge_on else 0.0
        self._gauge_c = a * k * g.offset_v if self._gauge_on else 0.0
        # chatter: per-tick weight of the moving fractions and their bounds (inf: off)
        self._chat_a = min(1.0, 1.0 / (cfg.chatter_window_s * rate_hz)) if rated else 0.0
        self._chat_q = 1.0 - self._chat_a
        self.chatter_window_s = float(cfg.chatter_window_s)
        self.reversal_bound = (float(cfg.chatter_reversal_fraction)
                               if rated and cfg.chatter_reversal_fraction > 0.0 else _INF)
        self.limit_bound = float(cfg.chatter_limit_fraction) if rated and cfg.chatter_limit_fraction > 0.0 else _INF
        self.reset()

    def reset(self) -> None:
        self.tripped = False
        self.reason: str | None = None
        self.detail = ""
        self.trip_tick = -1
        self.last = 0.0              # last torque returned
        self.saturated_ticks = 0
        self.slew_limited_ticks = 0
        self._seq = None
        self._t = None
        self._th1 = self._th2 = math.nan   # the two previous raw hub angles
        self._dt1 = 0.0                     # the step between them [s]
        self._stale = 0
        self._missed_run = 0
        self.estop: str | None = None   # set asynchronously (signal handler, record writer)
        self.estop_detail = "operator stop"
        self.nis_mean = 0.0             # estimator_diverged's moving mean (w)
        self.nis_peak = 0.0             # its largest value this run
        self.gauge_tip = 0.0            # gauge_tip_limit's low-passed tip [m]
        self.limit_frac = 0.0           # chatter's moving fractions, as of tick _chat_k
        self.reversal_frac = 0.0
        self._chat_k = 0
        self.reversal_ticks = 0
        self.limit_frac_peak = 0.0
        self.reversal_frac_peak = 0.0

    def trip(self, reason: str, tick: int, detail: str = "") -> float:
        if not self.tripped:
            self.tripped = True
            self.reason = reason
            self.detail = detail
            self.trip_tick = tick
        self.last = 0.0
        return 0.0

    def request_stop(self, reason: str, detail: str = "operator stop") -> None:
        """Async-safe e-stop (only sets a flag; the loop acts on it next tick)."""
        if self.estop is None:
            self.estop_detail = detail
            self.estop = reason

    def check_sample(self, m, tick: int, missed: int, plant_stop: str | None) -> bool:
        """Per-tick checks of the raw sample and the pacing; True = still OK."""
        if self.tripped or self.estop is not None or plant_stop is not None:
            return self._refuse(tick, plant_stop)
        if missed:
            self._missed_run += missed
            if self._missed_run >= self.max_missed:
                self.trip("overrun", tick, f"{self._missed_run} deadlines missed in a row")
                return False
        else:
            self._missed_run = 0
        seq, t = m.seq, m.t
        t0 = self._t
        # every tick but the first: sequence and time advanced (t finite); the
        # other cases (backwards, stale, a wrapped counter, t not finite) decide here
        if not (t0 is not None and seq > self._seq and t0 < t < _INF):
            done = self._irregular_sample(seq, t, tick)
            if done is not None:
                return done
        self._stale = 0
        self._seq = seq
        self._t = t
        dt = t - t0 if t0 is not None else 0.0
        if self._gauge_on:            # y ← (1 − a) y + a · tip(v): the low-passed tip on the gauge
            y = self._gauge_q * self.gauge_tip + self._gauge_b * m.strain_v - self._gauge_c
            self.gauge_tip = y
            if y > self.tip_limit or y < -self.tip_limit:
                self.trip("gauge_tip_limit", tick, f"the strain gauge reads a tip of {abs(y) * 1e3:.1f} mm "
                                                   f"(through its calibration) > tip_limit_m "
                                                   f"{self.tip_limit * 1e3:g} mm, whatever the estimate says")
                return False
        th = m.theta
        if _isfinite(th):
            th1 = self._th1
            if th1 == th1 and dt > 0.0:
                # predicted from the last step's rate; what is left must be the
                # actuator's doing: |Δ²θ| <= margin · a_max · dt · max(dt, dt_prev) + floor
                dt1 = self._dt1
                th2 = self._th2
                pred = th1 + ((th1 - th2) * dt / dt1 if th2 == th2 and dt1 > 0.0 else 0.0)
                bound = self._jump_gain * dt * (dt1 if dt1 > dt else dt) + JUMP_FLOOR_RAD
                if abs(th - pred) > bound:
                    self.trip("theta_jump", tick, f"hub angle {th:.4f} rad, {th - pred:+.4f} rad from "
                                                  f"where the last step led ({th1:.4f} rad); the actuator "
                                                  f"can move it {bound:.4f} rad at most")
                    return False
            self._th2, self._th1, self._dt1 = th1, th, dt
        return True

    def _refuse(self, tick: int, plant_stop: str | None) -> bool:
        """check_sample after a trip, an e-stop request or a plant's stop reason."""
        if self.tripped:
            return False
        if self.estop is not None:
            self.trip(self.estop, tick, self.estop_detail)
        else:
            self.trip("plant_fault", tick, str(plant_stop))
        return False

    def _irregular_sample(self, seq, t, tick: int) -> bool | None:
        """check_sample for a sample that did not advance both sequence and time
        (or the first one): False = tripped, True = OK and nothing more to check
        (stale, or a time that is not finite), None = go on with the hub angle."""
        seq0, t0 = self._seq, self._t
        if t0 is not None and t < t0:
            self.trip("time_backwards", tick, f"sample time {t!r} s after {t0!r} s")
            return False
        if seq0 is not None and seq < seq0 and seq0 - seq < 1 << 31:   # (a 32-bit counter may wrap)
            self.trip("seq_backwards", tick, f"sample sequence {seq} after {seq0}")
            return False
        if seq == seq0 or (t0 is not None and not t > t0):
            self._stale += 1
            if self._stale >= self.stale_ticks:
                self.trip("stale_sensor", tick, f"sample seq {seq} / t {t!r} not advancing for "
                                                f"{self._stale} reads")
                return False
            self._seq = seq
            return True
        if not _isfinite(t):
            self._stale = 0
            self._seq = seq
            return True
        return None

    def limit(self, u: float, x, tick: int, dt: float) -> float:
        """Torque allowed to reach the plant for command `u` in state `x`."""
        if self.tripped:
            return 0.0
        theta = x.theta
        z = x.z_tip
        # one check for the common case (a sum of finite numbers is finite unless
        # it overflows; then the per-value checks below decide, as before)
        if not _isfinite(u + theta + x.theta_dot + z + x.zpp0) and not (
                _isfinite(u) and _isfinite(theta) and _isfinite(x.theta_dot) and _isfinite(z)
                and _isfinite(x.zpp0)):
            return self.trip("nan_guard", tick, f"u={u!r} theta={theta!r} theta_dot={x.theta_dot!r} "
                                                f"z_tip={z!r} zpp0={x.zpp0!r}")
        if theta < self.theta_min or theta > self.theta_max:
            return self.trip("theta_limit", tick, f"theta={theta:.4f} rad outside "
                                                  f"[{self.theta_min:g}, {self.theta_max:g}]")
        if abs(z) > self.tip_limit:
            return self.trip("tip_limit", tick, f"|z(L)|={abs(z):.4f} m > {self.tip_limit:g} m")
        nis = x.nis
        if nis >= 0.0:                  # a model-based estimate (NaN: none)
            if nis > NIS_CAP:           # one outlier tick weighs as much as NIS_CAP (below)
                nis = NIS_CAP
            w = self.nis_mean
            w += self._nis_a * (nis - w)
            self.nis_mean = w
            if w > self.nis_peak and tick >= self._nis_from:   # (the bound: only on a new peak)
                self.nis_peak = w
                if w > self.innovation_bound:
                    return self._diverged(x, tick)
        lim = self.torque_limit
        if u > lim:
            u = lim
            self.saturated_ticks += 1
            if self._at_limit(u, tick):
                return 0.0
        elif u < -lim:
            u = -lim
            self.saturated_ticks += 1
            if self._at_limit(u, tick):
                return 0.0
        if dt > 0.0:
            step = self.slew * dt
            last = self.last
            if u > last + step:
                u = last + step
                self.slew_limited_ticks += 1
            elif u < last - step:
                u = last - step
                self.slew_limited_ticks += 1
        self.last = u
        return u

    def _diverged(self, x, tick: int) -> float:
        """Trip estimator_diverged (the moving mean of the normalised innovation is above its bound)."""
        return self.trip("estimator_diverged", tick,
                         f"the estimator's sensors disagree with its model: normalised innovation "
                         f"{self.nis_mean:.3g} x its own covariance over {self.innovation_window_s:g} s "
                         f"(bound {self.innovation_bound:g}); estimate theta {x.theta:+.4f} rad vs encoder "
                         f"{self._th1:+.4f} rad, z''(0) {x.zpp0:+.4g} 1/m; check the rig file, the gauge "
                         "calibration, the delay")

    def _at_limit(self, u: float, tick: int) -> bool:
        """A tick clipped at the torque limit: the chatter fractions; True = tripped."""
        k = self._chat_k
        decay = self._chat_q ** (tick - k) if tick > k else 1.0
        a = self._chat_a
        self._chat_k = tick
        f = self.limit_frac * decay + a
        self.limit_frac = f
        r = self.reversal_frac * decay
        if u * self.last < 0.0:          # from the other sign: a reversal toward the other limit
            r += a
            self.reversal_ticks += 1
        self.reversal_frac = r
        if f > self.limit_frac_peak:
            self.limit_frac_peak = f
        if r > self.reversal_frac_peak:
            self.reversal_frac_peak = r
        if r > self.reversal_bound:
            self.trip("chatter", tick, f"the command reversed between the {self.torque_limit:g} N m limits on "
                                       f"{100.0 * r:.1f} % of ticks over {self.chatter_window_s:g} s (bound "
                                       f"{100.0 * self.reversal_bound:g} %): bang-bang; gains too stiff for "
                                       "the rig or a diverged estimate")
            return True
        if f > self.limit_bound:
            self.trip("chatter", tick, f"the command sat at the {self.torque_limit:g} N m limit on "
                                       f"{100.0 * f:.1f} % of ticks over {self.chatter_window_s:g} s (bound "
                                       f"{100.0 * self.limit_bound:g} %)")
            return True
        return False

    def summary(self) -> dict:
        return {"tripped": self.tripped, "reason": self.reason, "detail": self.detail,
                "tick": self.trip_tick, "torque_limit_nm": self.torque_limit,
                "saturated_ticks": self.saturated_ticks, "slew_limited_ticks": self.slew_limited_ticks,
                "reversal_ticks": self.reversal_ticks,
                "limit_fraction_peak": self.limit_frac_peak, "reversal_fraction_peak": self.reversal_frac_peak,
                "innovation_mean_peak": self.nis_peak, "gauge_tip_last_m": self.gauge_tip}


STOP_SIGNALS = tuple(s for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP", "SIGBREAK"))
                     if s is not None)
CONSOLE_CLOSE_GRACE_S = 4.5   # Windows ends the process ~5 s after a console-close event


class SignalStop:
    """Route SIGINT/SIGTERM/SIGHUP (and SIGBREAK + the console-close event on
    Windows) to `supervisor.request_stop` for the duration of a `with` block
    (main thread only), then restore.

    The first signal stops the loop safely (the next tick trips). `hurry()`
    becomes true on a second signal, or on any signal once `shutting_down()`
    was called: the runner then stops waiting for helpers (the telemetry
    process) and only finishes the record."""

    def __init__(self, supervisor: SafetySupervisor, enabled: bool = True):
        self.sup = supervisor
        self.enabled = enabled
        self.count = 0
        self._late = False
        self._down = False
        self._old: dict = {}
        self._console = None
        self.done = threading.Event()      # set on exit: the console-close handler may return

    def _handler(self, signum, frame) -> None:
        self.count += 1
        if self._down:
            self._late = True
        self.sup.request_stop(f"signal {signal.Signals(signum).name}")

    def shutting_down(self) -> None:
        self._down = True

    def hurry(self) -> bool:
        return self.count >= 2 or self._late

    def __enter__(self) -> "SignalStop":
        if self.enabled:
            for s in STOP_SIGNALS:
                try:
                    self._old[s] = signal.signal(s, self._handler)
                except (ValueError, OSError):   # not the main thread / not supported
                    pass
            if sys.platform == "win32":
                self._console = _install_console_close(self)
        return self

    def __exit__(self, *exc) -> None:
        self.done.set()
        for s, old in self._old.items():
            try:
                signal.signal(s, old)
            except (ValueError, OSError):
                pass
        self._old.clear()
        if self._console is not None:
            _remove_console_close(self._console)
            self._console = None


def _install_console_close(stop: SignalStop):
    """Windows: closing the console window (CTRL_CLOSE_EVENT), logoff and
    shutdown end the process ~5 s after the event, whatever Python does. The
    handler runs on its own thread: request the safe stop, then hold the
    process until the record is finished (`stop.done`) or the grace is over."""
    try:
        import ctypes
        from ctypes import wintypes

        kernel32 = ctypes.windll.kernel32
        HANDLER = ctypes.WINFUNCTYPE(wintypes.BOOL, wintypes.DWORD)
        CLOSE_EVENTS = {2: "console closed", 5: "logoff", 6: "shutdown"}

        def on_event(kind):
            if kind not in CLOSE_EVENTS:
                return False            # Ctrl-C / Ctrl-Break: Python's own SIGINT/SIGBREAK
            stop.count += 1
            stop.sup.request_stop("signal SIGHUP", f"Windows {CLOSE_EVENTS[kind]}")
            stop.done.wait(CONSOLE_CLOSE_GRACE_S)
            return True

        fn = HANDLER(on_event)
        if not kernel32.SetConsoleCtrlHandler(fn, True):
            return None
        return fn                       # keep a reference: the callback must stay alive
    except Exception:   # noqa: BLE001 - no console / no ctypes: signals still work
        return None


def _remove_console_close(fn) -> None:
    try:
        import ctypes
        ctypes.windll.kernel32.SetConsoleCtrlHandler(fn, False)
    except Exception:   # noqa: BLE001
        pass
