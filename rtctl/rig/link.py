"""The flexible link of model (1)–(4): its physical parameters, validated.

One `Link` is what the simulator integrates (sim_backend), what the Kalman
filter's modal model is reduced from (rtctl.rig.modal, rtctl.estimation.kalman) and what the
controller's nominal model is (EI_nom, rho_nom, L_nom, I_nom, T_nom).  Its
values live in the rig files (rtctl/rig/rigs/*.toml), each with its source.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rtctl.core.errors import ConfigError
from rtctl.core.schema import check_range

# Cantilever (clamped-free) eigenvalues beta_n L, n = 1..5 (Euler-Bernoulli beam
# theory; docs/sources.md "The paper", closed forms).
CANTILEVER_BETA_L = (1.875104068711961, 4.694091132974175, 7.854757438237613,
                     10.995540734875467, 14.137168391046471)

LINK_KEYS = ("EI", "rho", "L", "I", "T", "c", "segments")
# Fields beyond the paper's model (off = 0); with_overrides accepts them too.
LINK_EFFECT_KEYS = ("tip_mass",)


@dataclass(frozen=True)
class Link:
    """The link and the hub it is clamped to (SI units)."""

    EI: float          # bending stiffness [N m²]
    rho: float         # linear mass density [kg/m]
    L: float           # link length [m]
    I: float           # hub inertia [kg m²] (the link's own inertia is carried by rho)
    T: float = 0.0     # axial tension [N]
    c: float = 0.0     # viscous damping on the total velocity q_dot [N s/m²]
    segments: int = 19  # finite-difference segments (h = L / segments)
    tip_mass: float = 0.0  # payload at y = L [kg]; 0 = the paper's free tip, BC (2)

    def __post_init__(self) -> None:
        for name in ("EI", "rho", "L", "I"):
            check_range(f"link.{name}", float(getattr(self, name)), 0.0, lo_open=True)
        for name in ("T", "c", "tip_mass"):
            check_range(f"link.{name}", float(getattr(self, name)), 0.0)
        if isinstance(self.segments, bool) or not isinstance(self.segments, int):
            raise ConfigError(f"link.segments = {self.segments!r} must be an integer >= 4")
        check_range("link.segments", self.segments, 4, 100_000)

    @property
    def h(self) -> float:
        """Grid spacing Δy [m]."""
        return self.L / self.segments

    @property
    def mass(self) -> float:
        """The link's mass rho L [kg]."""
        return self.rho * self.L

    @property
    def tip_per_curvature(self) -> float:
        """z(L) / z''(0) of the static tip-load shape, L²/3 [m²]."""
        return self.L ** 2 / 3.0

    def with_overrides(self, **kw) -> "Link":
        """Copy with some fields replaced (None values are ignored).

        Args:
            **kw: field names of Link with their new values.
        Returns:
            The new Link (validated); an unknown name is a one-line ConfigError.
        """
        allowed = LINK_KEYS + LINK_EFFECT_KEYS
        bad = [k for k in kw if k not in allowed]
        if bad:
            raise ConfigError(f"unknown link parameter {bad[0]!r}; allowed: {', '.join(sorted(allowed))}")
        return dataclasses.replace(self, **{k: v for k, v in kw.items() if v is not None})

    def cantilever_hz(self, n: int = 1) -> float:
        """Closed-form n-th clamped-free (hub locked, T = 0) frequency [Hz]."""
        bl = CANTILEVER_BETA_L[n - 1]
        return bl * bl / (2.0 * math.pi * self.L ** 2) * math.sqrt(self.EI / self.rho)
