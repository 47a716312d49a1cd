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
steps; each step takes the region where it starts, exactly.  The error is
the region switch a step late: at most one step of a contact's time, and
½ k (δ̇ h)² of energy per switch — a fraction (ω_c h)² of the contact's
energy, ω_c = √(k / J_red).  `substeps` is chosen so that ω_c h <=
SUBSTEP_PHASE.  Angular momentum J_m φ̇ + M[θ]·q̇ changes only by the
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

from .integrators import _check_finite
from .model import LinkModel

SUBSTEP_PHASE = 0.1      # ω_c h per substep: the contact's oscillation resolved in ~60 steps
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
        self._maps = [self._map(region, row, lowpass_hz) for region in (GAP, PLUS, MINUS)]
        self._a = np.zeros(ns + 2)          # [X; u; 1]
        self._a[ns + 1] = 1.0
        self._tmp = np.zeros(ns)
        self._zpp_scale = model._zpp_scale
        self.k = 0
        self.contacts = 0                   # gap -> contact switches (impacts), for stats()
        self._region = GAP

    def _map(self, region: int, row, lowpass_hz: float) -> np.ndarray:
        """[Φ Γ_u Γ_1] of one region over a substep (exact ZOH of the affine system)."""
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
        return np.ascontiguousarray(zoh(A, B, self.dt / self.substeps))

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

    def _period(self, u: float, before: float = 0.0, first: int = 0) -> None:
        """One period in place: `before` held over the first `first` substeps, then u;
        each substep the exact map of the region it starts in."""
        a, tmp, ns, maps = self._a, self._tmp, self.ns, self._maps
        b, ip = self.b, self.i_phi
        a[ns] = before if first else u
        for j in range(self.substeps):
            if j == first:
                a[ns] = u
            d = a[ip] - a[0]
            r = PLUS if d > b else MINUS if d < -b else GAP
            if r != GAP and self._region == GAP:
                self.contacts += 1
            self._region = r
            np.dot(maps[r], a, tmp)
            a[:ns] = tmp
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
                the rig late, as `integrators.delayed_zoh_matrix`), here at the nearest
                substep (the switch up to half a substep off).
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
        first = min(self.substeps, max(0, round(frac * self.substeps))) if two else 0
        a, ns, ip, gain = self._a, self.ns, self.i_phi, self.model.input_gain
        X = np.empty((len(U), ns))
        applied = np.empty(len(U))
        for i in range(len(U)):
            X[i] = a[:ns]
            w = friction.torque(float(a[ip + 1])) / gain if friction is not None else 0.0
            applied[i] = u = float(after[i]) + w
            self._period(u, float(U[i, 0]) + w if first else 0.0, first)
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
