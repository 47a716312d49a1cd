"""Controllers by name (`rtctl run --controller NAME`, `compare`), and the
factories of the built-in ones (registered in rtctl.core.registry).

    create_controller("hiftc-paper")               # the paper's gains (preset `paper`)
    create_controller("hiftc-paper", {"k": 2.0})  # keys of HIFTCGains override, validated
    create_controller("hiftc")                     # = hiftc-tuned (rtctl.control.hiftc_tuned)
    create_controller("bc") / ("pdc")              # (44) / (43), keys of BCGains / PDCGains
    create_controller("excite", {"signal": "chirp"})  # identification experiment (rtctl.control.excite)
"""

from __future__ import annotations

import importlib
from typing import Any, Mapping

from ..core.registry import CONTROLLERS
from ..core.errors import ConfigError
from ..core.schema import from_mapping
from .base import Controller
from .bc import BC
from .excite import create as create_excite
from .gains import BCGains, PDCGains, hiftc_gains
from .hiftc import HIFTC
from .pdc import PDC

WHERE = "controller.params"


# Factories: factory(params, rig=None) -> Controller. `rig` is the run's rig model
# (rtctl.rig.Rig; the builder passes it, None outside a run), where a controller may
# take its nominal values from; the built-in ones get theirs as [controller.params],
# filled from the rig by rtctl.run.config.with_rig.

def hiftc_paper(params: Mapping[str, Any] | None, rig=None) -> Controller:
    return HIFTC(hiftc_gains(params, base="paper", where=WHERE), name="hiftc-paper")


def hiftc_tuned(params: Mapping[str, Any] | None, rig=None) -> Controller:
    try:
        mod = importlib.import_module("rtctl.control.hiftc_tuned")
    except ModuleNotFoundError as e:
        if e.name != "rtctl.control.hiftc_tuned":
            raise
        raise ConfigError("the tuned controller hiftc-tuned is not available in this build "
                          "(rtctl/control/hiftc_tuned.py is missing); use hiftc-paper, bc or pdc") from None
    return mod.create(dict(params) if params else None)


def bc(params: Mapping[str, Any] | None, rig=None) -> Controller:
    return BC(from_mapping(BCGains, params, where=WHERE))


def pdc(params: Mapping[str, Any] | None, rig=None) -> Controller:
    return PDC(from_mapping(PDCGains, params, where=WHERE))


def excite(params: Mapping[str, Any] | None, rig=None) -> Controller:
    return create_excite(params)


def controller_names() -> list[str]:
    return CONTROLLERS.names()


def create_controller(name: str, params: Mapping[str, Any] | None = None, rig=None) -> Controller:
    """A new controller `name` (a name of rtctl.core.registry.CONTROLLERS).

    Args:
        name: the controller's name (`hiftc` = `hiftc-tuned`).
        params: `[controller.params]`, validated by the controller's factory.
        rig: the rig model, forwarded to the factory.
    Returns:
        the controller.
    """
    if not isinstance(name, str) or name not in CONTROLLERS:
        raise CONTROLLERS.unknown(name)
    if params is not None and not isinstance(params, Mapping):
        raise ConfigError(f"{WHERE} must be a table of gain keys, got {type(params).__name__}")
    ctrl = CONTROLLERS.load(name)(params, rig=rig)
    canonical = CONTROLLERS.canonical(name)       # (a third-party name has no entry)
    if canonical == "hiftc-tuned" and getattr(ctrl, "name", "") in ("", "controller", "hiftc"):
        ctrl.name = canonical
    return ctrl
