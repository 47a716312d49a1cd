"""Gain sets: typed, validated (rtctl.core.schema), loadable from TOML presets.

`HIFTCGains()` is the paper's set (Sec. IV) plus documented defaults for what
the paper omits; `rtctl/presets/gains/paper.toml` spells the same values out
(a test checks they agree). Every field is a `controller.params` key.
"""

from __future__ import annotations

import copy
import functools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..core.errors import ConfigError
from ..rig import Link, load_rig
from ..core.schema import from_mapping, meta

GAINS_DIR = Path(__file__).resolve().parent.parent / "presets" / "gains"

POS = meta(0.0, lo_open=True)        # > 0
NONNEG = meta(0.0)                    # >= 0

# The link a controller assumes when nothing says otherwise: the paper's (Sec. IV),
# from rtctl/rig/rigs/paper.toml.  A run passes its rig's link instead (nominal_params).
PAPER_LINK = load_rig("paper").link

# The controller parameters that hold its nominal model of the link, by Link field.
NOMINAL_PARAMS = {"EI": "EI_nom", "rho": "rho_nom", "L": "L_nom", "I": "I_nom", "T": "T_nom"}
# Which of them each controller has (hiftc-tuned: the extensions' EI, rho, L too).
_NOMINAL_OF = {"hiftc-tuned": ("EI", "rho", "L", "I", "T"), "hiftc": ("EI", "rho", "L", "I", "T"),
               "hiftc-paper": ("I", "T"), "bc": ("I", "T")}


def nominal_params(controller: str, link: Link) -> dict:
    """The controller's nominal-model parameters taken from a rig's link.

    Args:
        controller: a registered controller name.
        link: the rig's link.
    Returns:
        {"EI_nom": link.EI, ...} for the keys this controller has ({} for one without a model).
    """
    return {NOMINAL_PARAMS[k]: getattr(link, k) for k in _NOMINAL_OF.get(controller, ())}


def _default_centres() -> tuple:
    # 3 x 3 grid over W = [v, zeta_d]: v in N m / mu units (|v| ~ |u_fd| / 0.3),
    # zeta_d inside Lemma 2's bound (~0.61 for sigma1 + sigma2 = 1.8, eps = 1.2).
    return tuple((cv, cz) for cv in (-2.0, 0.0, 2.0) for cz in (-0.5, 0.0, 0.5))


@dataclass(frozen=True)
class HIFTCGains:
    # -- the paper's gains (Sec. IV) --------------------------------------
    alpha: float = field(default=1.0, metadata=meta(0.0, lo_open=True, doc="u_a = alpha theta_dot + beta2 theta_e"))
    beta2: float = field(default=0.05, metadata=POS)
    delta: float = field(default=0.8, metadata=meta(0.25, doc="(21) delta >= 0.25"))
    k_theta: float = field(default=4.5, metadata=POS)
    k: float = field(default=1.0, metadata=POS)
    k1: float = field(default=0.2, metadata=meta(0.0, doc="(21); the paper allows any real, negative k1 "
                                                           "can make z1 < 0, so >= 0 here"))
    r0: float = field(default=0.7, metadata=POS)         # r(t) = r0 + r1 exp(-r_decay t)
    r1: float = field(default=0.5, metadata=NONNEG)
    r_decay: float = field(default=0.2, metadata=NONNEG)
    gamma_rho: float = field(default=0.1, metadata=POS)  # (22) (the text's gamma_e)
    gamma_h: float = field(default=0.1, metadata=POS)    # (23)
    rho0: float = field(default=1.0, metadata=POS)       # rho_hat(0) (the text's "q_hat(0) = 1")
    h0: float = field(default=0.3, metadata=NONNEG)      # h_hat(0)
    mu0: tuple[float, float] = (0.32, 0.32)              # mu_hat(0)
    mu_min: tuple[float, float] = (0.2, 0.2)             # projection box (26)
    mu_max: tuple[float, float] = (0.4, 0.4)
    # -- not in the paper: documented defaults (docs/controllers.md) ------
    gamma_mu: tuple[float, float] = (0.5, 0.5)           # (24) Gamma_mu = diag(...)
    gamma_p: float = field(default=1.0, metadata=POS)    # (25) Gamma_p = gamma_p * I
    p_max: float = field(default=1.0, metadata=POS)      # ||p_hat||_F <= p_max (norm projection)
    sigma1: float = field(default=1.0, metadata=POS)     # (11) inverse shape: sigma1 > |sigma2|
    sigma2: float = field(default=0.8, metadata=meta())
    eps: float = field(default=1.2, metadata=meta(1.0, 20.0, doc="(11) epsilon >= 1"))
    rbf_centres: tuple[tuple[float, float], ...] = field(default_factory=_default_centres)  # (17) c_i
    rbf_widths: tuple[float, ...] = (1.5,)               # (17) b_i (one value = all nodes)
    T_nom: float = field(default=PAPER_LINK.T, metadata=NONNEG)  # tension T the controller assumes [N]
    I_nom: float = field(default=PAPER_LINK.I, metadata=POS)     # hub inertia I the controller assumes [kg m^2]
    # -- switchable, documented variants ---------------------------------
    sign: str = field(default="stabilising", metadata=meta(choices=("stabilising", "literal"),
                      doc="u_fd = -rho z1 u_a (proof (48)) or the text's u_fd = -rho beta1 = +rho z1 u_a"))
    inverse: str = field(default="paper", metadata=meta(choices=("paper", "exact"),
                         doc="zeta_d by (10)-(11), or the exact v-driven inverse of (5)-(6)"))
    leak_target: str = field(default="zero", metadata=meta(choices=("zero", "initial"),
                             doc="(22)-(23) leak rho_hat, h_hat toward 0 (paper) or toward rho0, h0"))
    kappa_rho: float = field(default=1.0, metadata=NONNEG)  # leak rate factor: -gamma_rho kappa_rho (rho - target)
    kappa_h: float = field(default=1.0, metadata=NONNEG)
    kappa_mu: float = field(default=0.0, metadata=meta(0.0, doc="(24) with a leak toward mu0, as (22)-(23) "
                            "have: Proj{Gamma_mu (u_a p^T H - kappa_mu (mu_hat - mu0))}; 0 = the paper's (24)"))
    h_drive: str = field(default="u_a", metadata=meta(choices=("u_a", "abs_u_a"),
                         doc="(23) driven by u_a (paper, lets h_hat go negative) or |u_a|"))
    rho_min: float | None = None                          # floor on rho_hat (None = none, the paper)
    h_min: float | None = None                            # floor on h_hat

    def validate(self) -> None:
        w = "controller.params"
        for name in ("mu0", "mu_min", "mu_max", "gamma_mu"):
            vals = getattr(self, name)
            if len(vals) != 2 or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in vals):
                raise ConfigError(f"{w}.{name} must be two finite numbers [mu1, mu2]")
        for i in range(2):
            lo, hi = self.mu_min[i], self.mu_max[i]
            if not 0.0 < lo < hi:
                raise ConfigError(f"{w}.mu_min[{i}] = {lo:g}, mu_max[{i}] = {hi:g}: the projection box (26) "
                                  "is empty or not positive; need 0 < mu_min < mu_max")
            if not lo <= self.mu0[i] <= hi:
                raise ConfigError(f"{w}.mu0[{i}] = {self.mu0[i]:g} is out of range; allowed: inside the "
                                  f"projection box [{lo:g}, {hi:g}]")
            if not self.gamma_mu[i] > 0.0:
                raise ConfigError(f"{w}.gamma_mu[{i}] = {self.gamma_mu[i]:g} is out of range; allowed: > 0")
        if not self.sigma1 > abs(self.sigma2):
            raise ConfigError(f"{w}.sigma1 = {self.sigma1:g} must exceed |sigma2| = {abs(self.sigma2):g} "
                              "(inverse (11), as beta > |chi| in (6))")
        if len(self.rbf_centres) == 0:
            raise ConfigError(f"{w}.rbf_centres is empty; the RBF (17) needs at least 1 node "
                              "(a list of [v, zeta_d] pairs)")
        if len(self.rbf_widths) not in (1, len(self.rbf_centres)):
            raise ConfigError(f"{w}.rbf_widths has {len(self.rbf_widths)} values; allowed: 1 or one per "
                              f"node ({len(self.rbf_centres)})")
        for i, b in enumerate(self.rbf_widths):
            if not (math.isfinite(b) and b > 0.0):
                raise ConfigError(f"{w}.rbf_widths[{i}] = {b!r} is out of range; allowed: > 0")
        for i, c in enumerate(self.rbf_centres):
            if not all(math.isfinite(x) for x in c):
                raise ConfigError(f"{w}.rbf_centres[{i}] must be two finite numbers [v, zeta_d]")
        if self.rho_min is not None and not (math.isfinite(self.rho_min) and self.rho_min >= 0.0):
            raise ConfigError(f"{w}.rho_min = {self.rho_min!r} is out of range; allowed: >= 0")
        if self.h_min is not None and not math.isfinite(self.h_min):
            raise ConfigError(f"{w}.h_min = {self.h_min!r} must be a finite number")

    @property
    def widths(self) -> tuple[float, ...]:
        n = len(self.rbf_centres)
        return self.rbf_widths * n if len(self.rbf_widths) == 1 else self.rbf_widths


@dataclass(frozen=True)
class BCGains:
    """(44) tau = -k u_a - (k1 + T) z_L - I beta2 theta_dot - k_theta theta_e."""

    k: float = field(default=0.09, metadata=NONNEG)
    k1: float = field(default=0.1, metadata=NONNEG)
    beta2: float = field(default=0.05, metadata=NONNEG)
    k_theta: float = field(default=5.0, metadata=NONNEG)
    alpha: float = field(default=1.0, metadata=NONNEG)   # u_a's alpha: not given for BC, HIFTC's 1
    T_nom: float = field(default=PAPER_LINK.T, metadata=NONNEG)
    I_nom: float = field(default=PAPER_LINK.I, metadata=POS)


@dataclass(frozen=True)
class PDCGains:
    """(43) tau = -kd theta_dot - kp theta_e."""

    kd: float = field(default=2.0, metadata=NONNEG)
    kp: float = field(default=8.0, metadata=NONNEG)


@functools.lru_cache(maxsize=64)
def _parse_toml(path: str, mtime_ns: int, size: int) -> dict:
    """Parsed once per file version (a study builds hundreds of controllers)."""
    with open(path, "rb") as fh:
        return tomllib.load(fh)


def load_gains_file(name_or_path: str) -> dict:
    """A gains TOML as a dict: a preset name under presets/gains/ or a path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = GAINS_DIR / f"{name_or_path}.toml"
    try:
        st = p.stat()
        return copy.deepcopy(_parse_toml(str(p.resolve()), st.st_mtime_ns, st.st_size))
    except FileNotFoundError:
        presets = ", ".join(sorted(x.stem for x in GAINS_DIR.glob("*.toml")))
        raise ConfigError(f"gain set {name_or_path!r} not found; presets: {presets or 'none'}, "
                          "or give a path to a .toml file") from None
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"cannot read gain set {str(p)!r}: {e}") from None


def hiftc_gains(params: Mapping[str, Any] | None = None, base: str | Mapping[str, Any] = "paper",
                where: str = "controller.params") -> HIFTCGains:
    """HIFTCGains from a base set (preset name, path, or dict) with `params` overriding keys."""
    data = dict(load_gains_file(base) if isinstance(base, str) else base)
    data.update(params or {})
    return from_mapping(HIFTCGains, data, where=where)
