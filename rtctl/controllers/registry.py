"""Controllers by name (`rtctl run --controller NAME`, `compare`).

    create_controller("hiftc-paper")               # the paper's gains (preset `paper`)
    create_controller("hiftc-paper", {"k": 2.0})  # keys of HIFTCGains override, validated
    create_controller("hiftc")                     # = hiftc-tuned (rtctl.controllers.hiftc_tuned)
    create_controller("bc") / ("pdc")              # (44) / (43), keys of BCGains / PDCGains
    create_controller("excite", {"signal": "chirp"})  # identification experiment (rtctl.controllers.excite)
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping

from ..errors import ConfigError
from ..schema import from_mapping
from .base import Controller
from .bc import BC
from .gains import BCGains, PDCGains, hiftc_gains
from .hiftc import HIFTC
from .pdc import PDC

WHERE = "controller.params"


def _hiftc_paper(params: Mapping[str, Any] | None) -> Controller:
    return HIFTC(hiftc_gains(params, base="paper", where=WHERE), name="hiftc-paper")


def _hiftc_tuned(params: Mapping[str, Any] | None) -> Controller:
    try:
        mod = importlib.import_module("rtctl.controllers.hiftc_tuned")
    except ModuleNotFoundError as e:
        if e.name != "rtctl.controllers.hiftc_tuned":
            raise
        raise ConfigError("the tuned controller hiftc-tuned is not available in this build "
                          "(rtctl/controllers/hiftc_tuned.py is missing); use hiftc-paper, bc or pdc") from None
    return mod.create(dict(params) if params else None)


def _bc(params: Mapping[str, Any] | None) -> Controller:
    return BC(from_mapping(BCGains, params, where=WHERE))


def _pdc(params: Mapping[str, Any] | None) -> Controller:
    return PDC(from_mapping(PDCGains, params, where=WHERE))


def _excite(params: Mapping[str, Any] | None) -> Controller:
    from .excite import create
    return create(params)


_FACTORIES: dict[str, Callable[[Mapping[str, Any] | None], Controller]] = {
    "hiftc-paper": _hiftc_paper,
    "hiftc-tuned": _hiftc_tuned,
    "hiftc": _hiftc_tuned,        # "hiftc" means the tuned one
    "bc": _bc,
    "pdc": _pdc,
    "excite": _excite,
}


def controller_names() -> list[str]:
    return list(_FACTORIES)


def create_controller(name: str, params: Mapping[str, Any] | None = None) -> Controller:
    try:
        factory = _FACTORIES[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown controller {name!r}; use one of {', '.join(_FACTORIES)}") from None
    if params is not None and not isinstance(params, Mapping):
        raise ConfigError(f"{WHERE} must be a table of gain keys, got {type(params).__name__}")
    ctrl = factory(params)
    if name in ("hiftc-tuned", "hiftc") and getattr(ctrl, "name", "") in ("", "controller", "hiftc"):
        ctrl.name = "hiftc-tuned"
    return ctrl
