"""Gear backlash: the play between the motor's gear train and the hub (off unless the rig has it).

The dead-zone model of backlash (Nordin & Gutman 2002, docs/sources.md
"Backlash"): two inertias, the motor side J_m (rotor and gears, reflected to
the output: `motor_side_fraction` of the hub's I) at angle φ and the hub side
(the rest of I, with the link clamped to it) at θ, coupled through the shaft
torque

    τ_s = k (δ − b) + c δ̇   (δ > b),   0   (|δ| <= b),   k (δ + b) + c δ̇   (δ < −b)

with δ = φ − θ, 2b the play, k the flanks' contact stiffness and c =
2 ζ √(k J_red) its damping (ζ `contact_damping_ratio`, J_red = J_m J_h /
(J_m + J_h) the two rigid sides).  The motor (g u − b_m φ̇: the input, its
back-EMF and the hub's viscous and Coulomb friction, all on the gearbox)
drives φ; τ_s drives the hub as a hub torque in (4); the encoder and the
gauge read the hub side.

Each of the three regions is linear (affine: the −σ k b term is a constant
input), so each has an exact ZOH.  A period is split into `substeps` equal
steps; each step takes the region where it starts, exactly, unless it ends in
another: then the switch is located inside it (`_locate`: LOCATE finer exact
steps, the crossing of δ = ±b interpolated linearly inside the finer step it
falls in, the rest of that step in the new region to first order).  Without
that the switch came up to a step late and the trajectory jumped wherever a
parameter moved a switch across a step's boundary: the fit's forward
differences saw the jumps, not the slope, and its least squares stalled
(docs/identify.md "Backlash").  The error left is the interpolation inside a
finer step: at most a fraction (ω_c h / LOCATE)² of a contact's energy,
ω_c = √(k / J_red).  `substeps` is chosen so that ω_c h <= SUBSTEP_PHASE.  Angular momentum J_m φ̇ + M[θ]·q̇ changes only by the
input's and the dampers' torques: τ_s is internal, in every region, so the
law holds to round-off (tests/sim/test_sim_backlash.py).

b = 0 is "no backlash": the plant never builds this (the paper's rigid hub).
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.core.errors import ConfigError
from rtctl.rig import Gear
from rtctl.rig.modal import zoh

from rtctl.core.jit import Slot, kernel

from .integrators import _check_finite
from .model import LinkModel

SUBSTEP_PHASE = 0.1      # ω_c h per substep: the contact's oscillation resolved in ~60 steps
LOCATE = 16              # finer steps of a substep in which the region switches (the switch located in them)
GAP, PLUS, MINUS = 0, 1, 2   # the regions: in the play, the motor ahead (δ > b), behind (δ < −b)


def split(model: LinkModel, gear: Gear) -> tuple[LinkModel, float, float]:
    """(the hub side's link model, J_m, J_h): the hub inertia I split at the play."""
    p = model.params
    jm = gear.motor_side_fraction * p.I
    hub = LinkModel(p.with_overrides(I=p.I - jm))
    return hub, jm, p.I - jm


def contact(gear: Gear, jm: float, jh: float) -> tuple[float, float, float]:
    """(k, c, ω_c) of the flanks' contact on the two rigid sides."""
    k = float(gear.contact_stiffness_nm_rad)
    jred = jm * jh / (jm + jh)
    return k, 2.0 * gear.contact_damping_ratio * math.sqrt(k * jred), math.sqrt(k / jred)


class BacklashIntegrator:
    """The link behind a gear with play, one control period at a time (the ZOHPropagator's
    interface: reset, advance, x, k, t, model; plus the motor side and the gauge's filter).

    State X = [q, q̇ (the hub side's link, the plant's x), φ, φ̇, s (the gauge's low-pass, if
    any)]; inputs [u, 1].
    """

    def __init__(self, model: LinkModel, gear: Gear, dt: float, *, row: np.ndarray | None = None,
                 lowpass_hz: float = 0.0, substeps: int | None = None):
        """Args:
            model: the rigid link as the actuator drives it (input gain g, hub damping b_m):
                what the plant would integrate without backlash; its outputs() read x.
            gear: the rig's gear (backlash_rad > 0).
            dt: the control period [s].
            row: z''(y_g) = row · x, the gauge amplifier's input (with lowpass_hz > 0).
            lowpass_hz: the amplifier's low-pass cutoff; 0 = none.
            substeps: steps per period (None: from SUBSTEP_PHASE).
        """
        if not gear.backlash_rad > 0.0:
            raise ConfigError("gear.backlash_rad must be > 0 for a backlash model (0 = none)")
        self.model = model
        self.gear = gear
        self.dt = float(dt)
        self.hub, self.jm, self.jh = hub, jm, jh = split(model, gear)
        self.k_c, self.c_c, self.w_c = k, c, wc = contact(gear, jm, jh)
        self.b = float(gear.backlash_rad)
        self.substeps = substeps or max(1, math.ceil(self.dt * wc / SUBSTEP_PHASE))
        n = self.n = model.n
        nx = self.nx = 2 * n
        self.i_phi = nx
        self.filtered = lowpass_hz > 0.0
        ns = self.ns = nx + 2 + (1 if self.filtered else 0)
        self._maps = np.stack([self._map(region, row, lowpass_hz) for region in (GAP, PLUS, MINUS)])
        self._fine = np.stack([self._map(region, row, lowpass_hz, LOCATE) for region in (GAP, PLUS, MINUS)])
        self._next = np.zeros(ns)
        # [contacts, the region, substeps]: the kernel's counters
        self._counts = np.array([0, GAP, self.substeps], dtype=np.int64)
        self._one = np.zeros(1)                 # advance's one period: its command, ...
        self._one_applied = np.zeros(1)
        self._one_X = np.zeros((1, ns))
        self._no_friction = np.zeros(5)
        self._a = np.zeros(ns + 2)          # [X; u; 1]
        self._a[ns + 1] = 1.0
        self._tmp = np.zeros(ns)
        self._zpp_scale = model._zpp_scale
        self.k = 0

    contacts = Slot("_counts", 0, int)      # gap -> contact switches (impacts), for stats()
    _region = Slot("_counts", 1, int)

    def _map(self, region: int, row, lowpass_hz: float, split: int = 1) -> np.ndarray:
        """[Φ Γ_u Γ_1] of one region over a substep / `split` (exact ZOH of the affine system)."""
        hub, n, nx, ns = self.hub, self.n, self.nx, self.ns
        k, c, b = self.k_c, self.c_c, self.b
        A = np.zeros((ns, ns))
        B = np.zeros((ns, 2))
        A[:nx, :nx] = hub.A
        ip, iw = nx, nx + 1
        A[ip, iw] = 1.0
        A[iw, iw] = -self.model.hub_damping / self.jm
        B[iw, 0] = self.model.input_gain / self.jm
        if region != GAP:
            # τ_s = k (φ − θ) + c (φ̇ − θ̇) − σ k b, on the hub (+) and the motor (−)
            ts = np.zeros(ns)
            ts[ip], ts[0], ts[iw], ts[n] = k, -k, c, -c
            sigma = 1.0 if region == PLUS else -1.0
            hub_col = hub.B                                  # M_h⁻¹ e_θ in the velocity rows
            A[:nx] += np.outer(hub_col[:nx], ts)
            B[:nx, 1] += hub_col[:nx] * (-sigma * k * b)
            A[iw] -= ts / self.jm
            B[iw, 1] += sigma * k * b / self.jm
        if self.filtered:
            wc = 2.0 * math.pi * float(lowpass_hz)
            A[ns - 1, :nx] = wc * np.asarray(row, dtype=float)
            A[ns - 1, ns - 1] = -wc
        return np.ascontiguousarray(zoh(A, B, self.dt / (self.substeps * split)))

    # -- the ZOHPropagator's interface ----------------------------------------
    def reset(self, x0, phi: float | None = None, phi_dot: float | None = None, s: float = 0.0) -> None:
        """The hub side's state x0; the motor side mid-play (φ = θ) at the hub's speed unless given."""
        a = self._a
        a[:self.nx] = x0
        a[self.i_phi] = float(x0[0]) if phi is None else phi
        a[self.i_phi + 1] = float(x0[self.n]) if phi_dot is None else phi_dot
        if self.filtered:
            a[self.ns - 1] = s
        a[self.ns] = 0.0
        self.k = 0
        self.contacts = 0
        self._region = self.region()
        _check_finite(self.model, a[:self.nx], 0.0, 0.0)

    def take_over(self, other: "BacklashIntegrator") -> None:
        """Continue from another integrator's whole state and time (the amplifier switched)."""
        self._a[:self.ns] = other._a[:other.ns]
        self.k = other.k
        self.contacts = other.contacts
        self._region = other._region

    @property
    def x(self) -> np.ndarray:
        return self._a[:self.nx]

    @property
    def t(self) -> float:
        return self.k * self.dt

    @property
    def phi(self) -> float:
        """The motor side's angle φ [rad] (reflected to the output shaft)."""
        return float(self._a[self.i_phi])

    @property
    def motor_speed(self) -> float:
        """φ̇ [rad/s]: what the back-EMF and the gearbox's friction see."""
        return float(self._a[self.i_phi + 1])

    @property
    def s(self) -> float:
        """The gauge amplifier's output (with a low-pass)."""
        return float(self._a[self.ns - 1])

    def region(self) -> int:
        d = self._a[self.i_phi] - self._a[0]
        return PLUS if d > self.b else MINUS if d < -self.b else GAP

    def _period(self, u: float) -> None:
        """One period in place with u held (`run_periods`)."""
        self._one[0] = u
        run_periods(self._maps, self._fine, self._a, self._tmp, self._next, self._one, self._one, 0, 0.0,
                    self.b, self.i_phi, self._no_friction, self._one_X, self._one_applied, self._counts)
        self.k += 1

    def advance(self, u: float):
        """One period with u held; returns (θ, θ̇, z(L), z''(0)) after it."""
        self._period(u)
        a, n, ip = self._a, self.n, self.i_phi
        out = float(a[0]), float(a[n]), float(a[n - 1]), float(a[1]) * self._zpp_scale
        if not (math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(a[ip + 1])):
            _check_finite(self.model, a[:self.ns], self.k * self.dt, u)
        return out

    def trajectory(self, U, *, frac: float = 0.0, friction=None) -> tuple[np.ndarray, np.ndarray]:
        """A whole command sequence from the current state (identification, replay).

        Args:
            U: (K,) the command held over each period; or (K, 2) [the command before,
                the one after] a switch `frac` of the period in (a command that reaches
                the rig late, as `integrators.delayed_zoh_matrix`); the substep the switch
                falls in holds the two averaged by their shares of it (continuous in
                `frac`: the fit's delay has a slope).
            frac: where the command switches inside a period (with a (K, 2) U).
            friction: a `friction.CoulombFriction` (or None): its torque at the motor
                side's speed at each period's start, held (as the plant's PlantEffects).
        Returns:
            (X, applied): X[k] the whole state [x, φ, φ̇, (s)] at the start of period k
            (what a sample there reads), applied[k] the input held after the switch
            (the command + the friction torque in input units).
        """
        U = np.asarray(U, dtype=float)
        two = U.ndim == 2
        after = U[:, -1] if two else U
        pos = min(float(self.substeps), max(0.0, frac * self.substeps)) if two else 0.0
        first = int(math.floor(pos))
        part = pos - first
        a, ns = self._a, self.ns
        X = np.empty((len(U), ns))
        applied = np.empty(len(U))
        fric = self._no_friction if friction is None else np.array(
            [self.model.input_gain, friction.coulomb, friction.extra, friction.band, friction.smooth])
        run_periods(self._maps, self._fine, a, self._tmp, self._next, np.ascontiguousarray(after),
                    np.ascontiguousarray(U[:, 0]) if two else np.ascontiguousarray(after), first, part,
                    self.b, self.i_phi, fric, X, applied, self._counts)
        self.k += len(U)
        if not np.all(np.isfinite(a[:ns])):
            _check_finite(self.model, a[:ns], self.k * self.dt, float(after[-1]))
        return X, applied

    # -- energy and momentum (the checks) --------------------------------------
    def energy(self) -> float:
        """E = the hub side's link energy + ½ J_m φ̇² + ½ k (|δ| − b)² in contact."""
        a = self._a
        d = abs(a[self.i_phi] - a[0]) - self.b
        spring = 0.5 * self.k_c * d * d if d > 0.0 else 0.0
        w = a[self.i_phi + 1]
        return self.hub.energy(a[:self.nx]) + 0.5 * self.jm * w * w + spring

    def momentum(self) -> float:
        """H = J_m φ̇ + M_h[θ] · q̇ about the hub's axis."""
        a = self._a
        return self.jm * float(a[self.i_phi + 1]) + float(self.hub.M[0] @ a[self.n:self.nx])


@kernel
def run_periods(maps, fine, a, tmp, nxt, after, before, first, part, b, ip, fric, X, applied, counts):
    """Periods in place on a = [X; u; 1] (BacklashIntegrator's state): period i holds
    `before[i]` over the first `first` substeps and `part` of the next (that substep's input
    the two averaged by their shares), then `after[i]`, both plus the Coulomb friction
    torque at the motor side's speed at the period's start (fric = [the input gain, F_c,
    F_s − F_c, ω_st, ω_s] as `friction.CoulombFriction.torque`; gain 0: none); each substep
    the exact map (maps[region]) of the region it starts in, a switch inside it located
    (`locate`).  X[i] = the state at period i's start, applied[i] the input after the
    switch; counts = [contacts, the region, substeps] updated.  Compiled (the loop over
    25 substeps a period was 85 % of a backlash identification in Python); the same
    np.dot products compiled or not."""
    ns = tmp.shape[0]
    substeps = counts[2]
    for i in range(after.shape[0]):
        X[i, :] = a[:ns]
        w = 0.0
        if fric[0] != 0.0:
            om = a[ip + 1]
            level = fric[1]
            if fric[2]:
                q = om / fric[3]
                level += fric[2] * math.exp(-q * q)
            w = -level * math.tanh(om / fric[4]) / fric[0]
        u = after[i] + w
        applied[i] = u
        early = before[i] + w
        a[ns] = early if first else u
        for j in range(substeps):
            if j == first:
                a[ns] = part * early + (1.0 - part) * u if part else u
            elif j == first + 1:
                a[ns] = u
            d = a[ip] - a[0]
            r = PLUS if d > b else MINUS if d < -b else GAP
            if r != GAP and counts[1] == GAP:
                counts[0] += 1
            np.dot(maps[r], a, tmp)
            d = tmp[ip] - tmp[0]
            if r != (PLUS if d > b else MINUS if d < -b else GAP):
                r = locate(fine, a, nxt, r, b, ip, counts)
            else:
                a[:ns] = tmp
            counts[1] = r


@kernel
def locate(fine, a, nxt, r, b, ip, counts):
    """The substep from `a` (starting in region `r`, ending in another) in LOCATE finer exact
    steps: in the finer step where δ crosses ±b the state at the crossing is interpolated
    linearly and the rest of that step taken in the new region to first order (continuous
    in the crossing time, so in the parameters), the finer steps after it each in the region
    where it starts.  Returns the region at the end (counts[0]: the contacts)."""
    ns = nxt.shape[0]
    located = False
    for _ in range(LOCATE):
        np.dot(fine[r], a, nxt)
        d0 = a[ip] - a[0]
        d1 = nxt[ip] - nxt[0]
        r1 = PLUS if d1 > b else MINUS if d1 < -b else GAP
        if located or r1 == r:
            if r1 != GAP and r == GAP:
                counts[0] += 1
            a[:ns] = nxt
            r = r1
            continue
        edge = (b if r1 == PLUS else -b) if r == GAP else (b if r == PLUS else -b)
        s = min(1.0, max(0.0, (edge - d0) / (d1 - d0))) if d1 != d0 else 0.0
        a[:ns] += s * (nxt - a[:ns])             # the state at the crossing
        r = GAP if r != GAP else r1
        if r != GAP:
            counts[0] += 1
        np.dot(fine[r], a, nxt)
        a[:ns] += (1.0 - s) * (nxt - a[:ns])     # the rest of the finer step in the new region
        located = True
    return r
