"""Physical parameters of the flexible link model (1)–(4), validated.

Two presets:

* ``PAPER``  — the paper's simulation values (Sec. IV): EI = 0.157 N m²,
  T = 0.1 N, L = 0.419 m, rho = 0.1 kg/m, c = 0.04 N s/m², I = 0.0038 kg m².
  The paper's Δy = 0.0221 m does not divide L (L/Δy ≈ 18.96), so the integer
  choice of 19 segments is the default resolution.
* ``ROTFLEX`` — the Quanser rotary flexible link on an SRV02 (docs/sources.md
  "The flexible link", from Quanser's Rotary Flexible Link manual): L = 0.419 m and m = 0.065 kg give rho = m/L; EI is chosen so
  the first cantilever (hub-locked) mode is 3.3 Hz, the middle of the
  documented 3–3.5 Hz; no axial tension (T = 0); c gives ≈1 % modal damping of
  that first mode (zeta_n = c/(2 rho omega_n)), a typical value for a thin
  metal link — an assumption, to be identified on the rig; the hub inertia is
  the SRV02 high-gear load-side inertia: rotor + tachometer reflected through
  the gearbox, eta_g K_g² (J_rotor + J_tach) = 0.9·70²·(3.90e-7 + 7.06e-8)
  = 2.03e-3 kg m², plus ≈1e-4 kg m² of gears/output shaft (the 9.76e-5 "J_eq
  without load" entry of the SRV02 User Manual, Table 3.1, whose extracted copy
  we saw is garbled) → I = 2.1e-3 kg m². The link's own inertia
  is NOT added to I: the model carries it through the distributed mass rho
  (∫ rho y² dy = m L²/3 ≈ 3.8e-3 kg m², which is where the paper's I = 0.0038
  most likely comes from).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from rtctl.errors import ConfigError
from rtctl.schema import check_range

# Cantilever (clamped-free) eigenvalues beta_n L, n = 1..5 (Euler-Bernoulli beam
# theory; docs/sources.md "The paper", closed forms).
CANTILEVER_BETA_L = (1.875104068711961, 4.694091132974175, 7.854757438237613,
                     10.995540734875467, 14.137168391046471)


@dataclass(frozen=True)
class LinkParams:
    EI: float          # bending stiffness [N m²]
    rho: float         # linear mass density [kg/m]
    L: float           # link length [m]
    I: float           # hub inertia [kg m²]
    T: float = 0.0     # axial tension [N]
    c: float = 0.0     # viscous damping on the total velocity q_dot [N s/m²]
    segments: int = 19  # finite-difference segments (h = L / segments)

    def __post_init__(self) -> None:
        for name in ("EI", "rho", "L", "I"):
            check_range(f"link.{name}", float(getattr(self, name)), 0.0, lo_open=True)
        for name in ("T", "c"):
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
        return self.rho * self.L

    def with_overrides(self, **kw) -> "LinkParams":
        """Copy with some fields replaced (None values are ignored)."""
        fields = {f.name for f in dataclasses.fields(self)}
        bad = [k for k in kw if k not in fields]
        if bad:
            raise ConfigError(f"unknown link parameter {bad[0]!r}; allowed: {', '.join(sorted(fields))}")
        return dataclasses.replace(self, **{k: v for k, v in kw.items() if v is not None})

    def cantilever_hz(self, n: int = 1) -> float:
        """Closed-form n-th clamped-free (hub locked, T = 0) frequency [Hz]."""
        bl = CANTILEVER_BETA_L[n - 1]
        return bl * bl / (2.0 * math.pi * self.L ** 2) * math.sqrt(self.EI / self.rho)


PAPER = LinkParams(EI=0.157, rho=0.1, L=0.419, I=0.0038, T=0.1, c=0.04, segments=19)

_ROTFLEX_L = 0.419
_ROTFLEX_RHO = 0.065 / _ROTFLEX_L
_ROTFLEX_F1_HZ = 3.3
# f1 = (beta1 L)^2 / (2 pi L^2) sqrt(EI/rho)  =>  EI = rho (2 pi f1 L^2 / (beta1 L)^2)^2
_ROTFLEX_EI = _ROTFLEX_RHO * (2.0 * math.pi * _ROTFLEX_F1_HZ * _ROTFLEX_L ** 2
                              / CANTILEVER_BETA_L[0] ** 2) ** 2
# zeta1 = c / (2 rho omega1) = 1 %
_ROTFLEX_C = 2.0 * _ROTFLEX_RHO * (2.0 * math.pi * _ROTFLEX_F1_HZ) * 0.01
ROTFLEX = LinkParams(EI=_ROTFLEX_EI, rho=_ROTFLEX_RHO, L=_ROTFLEX_L, I=2.1e-3, T=0.0,
                     c=_ROTFLEX_C, segments=19)

presets: dict[str, LinkParams] = {"paper": PAPER, "rotflex": ROTFLEX}


def preset(name: str) -> LinkParams:
    try:
        return presets[name]
    except KeyError:
        raise ConfigError(f"unknown link preset {name!r}; use one of {', '.join(presets)}") from None
