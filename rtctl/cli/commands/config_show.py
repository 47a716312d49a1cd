"""`rtctl config show CONFIG [--set KEY=V ...]`: the resolved run config, with provenance.

Prints every key of the run config a run would use — the preset or file,
the files it `extends`, the rig's values filled in (rtctl.run.config.with_rig),
the defaults, then the `--set` overrides — as TOML that `rtctl run --config`
reads back, each value followed by a comment saying where it came from:
`preset NAME`, `file PATH`, `rig NAME`, `override` or `default`.
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping

from ...core.errors import ConfigError
from .options import key_value

# Keys rtctl.run.config.with_rig fills from the rig when no layer sets them.
RIG_FILLED = ("plant.rig", "estimator.kalman.", "controller.params.")


def register(subparsers) -> None:
    p = subparsers.add_parser("config", help="inspect run configs (config show)")
    sub = p.add_subparsers(dest="config_command", metavar="WHAT", required=True, parser_class=type(p))
    s = sub.add_parser("show", help="the whole resolved run config as TOML, with where each value came from",
                       description=__doc__.splitlines()[0])
    s.add_argument("config", metavar="CONFIG|PRESET", help="a run config TOML or a preset (e.g. rotflex)")
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="set",
                   help="a dotted override, as a run applies it (e.g. run.rate_hz=500; repeatable)")
    s.set_defaults(func=main)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def _has(data: Mapping, dotted: str) -> bool:
    node: Any = data
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return False
        node = node[part]
    return True


def _describe(source: str) -> str:
    return f"preset {source[len('preset:'):]}" if source.startswith("preset:") else f"file {source}"


def provenance(dotted: str, layers: list, overrides: Mapping[str, Any], rig: str) -> str:
    """Where the resolved value of `dotted` came from (the last layer wins, as in a merge)."""
    if any(dotted == k or dotted.startswith(k + ".") for k in overrides):
        return "override"
    for source, data in reversed(layers):
        if _has(data, dotted):
            return _describe(source)
    if any(dotted == k or (k.endswith(".") and dotted.startswith(k)) for k in RIG_FILLED):
        return f"rig {rig}"
    return "default"


def show_toml(resolved: Mapping, layers: list, overrides: Mapping[str, Any], rig: str) -> str:
    """The resolved mapping as TOML text, a provenance comment after each value.

    Args:
        resolved: RunConfig.to_dict() of the config.
        layers: rtctl.run.config.config_layers of it (base first).
        overrides: the dotted overrides applied.
        rig: the run's rig (for the values it filled in).
    Returns:
        TOML text (None values, which TOML cannot hold, as comments)."""
    out: list[str] = []

    def table(prefix: str, node: Mapping) -> None:
        scalars = [(k, v) for k, v in node.items() if not isinstance(v, Mapping)]
        tables = [(k, v) for k, v in node.items() if isinstance(v, Mapping)]
        if prefix and (scalars or not tables):
            out.extend(["", f"[{prefix}]"])
        width = max((len(k) for k, _ in scalars), default=0)
        for k, v in scalars:
            dotted = f"{prefix}.{k}" if prefix else k
            where = provenance(dotted, layers, overrides, rig)
            if v is None:
                out.append(f"# {k} = (unset: none)   # {where}")
            else:
                out.append(f"{k:{width}} = {_toml_value(v)}   # {where}")
        for k, v in tables:
            table(f"{prefix}.{k}" if prefix else k, v)

    table("", resolved)
    return "\n".join(out).lstrip("\n") + "\n"


def main(a) -> int:
    from ...run.config import config_layers, load_run_config

    overrides = dict(key_value(item, "--set") for item in a.set)
    cfg = load_run_config(a.config, overrides)
    resolved = cfg.to_dict()
    resolved.pop("source", None)
    try:
        text = show_toml(resolved, config_layers(a.config), overrides, cfg.rig)
    except TypeError as e:
        raise ConfigError(f"config show: {e}") from None
    print(f"# rtctl config show {a.config}" + "".join(f" --set {s}" for s in a.set))
    print("# every key a run uses; after each value: where it came from (preset / file / rig / override / "
          "default)")
    print(text, end="")
    return 0
