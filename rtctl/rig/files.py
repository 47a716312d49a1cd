"""Rig files: one TOML file per physical rig, loaded into a `Rig`.

A shipped rig is named by its file in rtctl/rig/rigs/ (`paper`, `rotflex`,
`qube-servo3`, ...); a lab's own rig, or what `rtctl identify` wrote, is a
path.  A file may start from another rig with `extends = "rotflex"` (a name,
or a path relative to the file) and state only what differs.  Every problem is
one `ConfigError` line naming the file and the key.

    description = "..."
    extends = "rotflex"            # optional
    [link]     EI, rho, L, I, T, c, segments, tip_mass (rtctl.rig.link.Link)
    [motor]    model = "srv02" | "torque", R_m, k_t, ... overrides
    [sensors]  encoder_counts_per_rev, tachometer, tip_sensor, delay_samples
    [sensors.gauge]  v_per_curvature, offset_v, noise_v, position_m, lowpass_hz, adc_range_v
    [friction] hub_viscous_nm_s, coulomb_nm, stiction_nm, stiction_speed_rad_s, smoothing_rad_s
    [gear]     backlash_rad, motor_side_fraction, contact_stiffness_nm_rad, contact_damping_ratio
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path
from typing import Any, Mapping

from rtctl.core.errors import ConfigError
from rtctl.core.schema import from_mapping, to_mapping
from rtctl.core.tomlfile import looks_like_path, read_toml_file

from .model import Rig

RIG_DIR = Path(__file__).resolve().parent / "rigs"
DEFAULT_RIG = "paper"


def rig_names() -> list[str]:
    """The shipped rigs (files in rtctl/rig/rigs/)."""
    return list(_shipped())


@functools.lru_cache(maxsize=1)
def _shipped() -> tuple[str, ...]:
    # once a process: a study resolves its rig ~20 times a run (a directory listing each)
    return tuple(sorted(p.stem for p in RIG_DIR.glob("*.toml")))


def _read(path: Path, where: str) -> dict:
    data = read_toml_file(path, "rig file", f"a rig name ({', '.join(rig_names())})")
    if "refused_by_identify" in data:         # a fit that broke identify's quality gate
        raise ConfigError(f"rig file {where!r}: rtctl identify refused this fit ({data['refused_by_identify']}); "
                          "re-identify, or delete its refused_by_identify line to use it anyway")
    return data


def _locate(spec: str, relative_to: Path | None) -> tuple[Path, str]:
    if looks_like_path(spec):
        p = Path(spec)
        if not p.is_absolute() and relative_to is not None:
            p = relative_to / p
        return p.resolve(), spec
    if spec not in rig_names():
        raise ConfigError(f"unknown rig {spec!r}; rigs: {', '.join(rig_names())} (or give a path "
                          "to a rig .toml file)")
    return RIG_DIR / f"{spec}.toml", spec


def _merge(base: Mapping, top: Mapping) -> dict:
    """Deep merge; a [motor] naming another model drops the base's motor overrides."""
    out = copy.deepcopy(dict(base))
    bm, tm = out.get("motor"), top.get("motor")
    if isinstance(bm, Mapping) and isinstance(tm, Mapping) and "model" in tm \
            and tm["model"] != bm.get("model"):
        out.pop("motor")
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) \
            else copy.deepcopy(v)
    return out


def rig_mapping(spec: str, relative_to: Path | None = None, _seen: tuple = ()) -> dict:
    """The raw mapping of a rig file with its `extends` chain merged.

    Args:
        spec: a shipped rig's name or a path to a rig file.
        relative_to: the directory a relative path is taken from (None = the cwd).
    Returns:
        The merged mapping (not validated; `load_rig` validates it).
    """
    path, where = _locate(spec, relative_to)
    if path in _seen:
        raise ConfigError(f"rig file {where!r}: extends makes a cycle")
    data = _read(path, where)
    base = data.pop("extends", None)
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"rig file {where!r}: extends = {base!r} must be a rig name or path (a string)")
    try:
        _locate(base, path.parent)
    except ConfigError as e:
        raise ConfigError(f"rig file {where!r}: extends: {e}") from None
    return _merge(rig_mapping(base, path.parent, _seen + (path,)), data)


def load_rig(spec: str | None = None, relative_to: str | Path | None = None) -> Rig:
    """A rig by name (`rotflex`) or rig-file path, validated.

    Args:
        spec: a shipped rig's name or a rig file's path; None = the paper's rig.
        relative_to: directory of the file that named `spec` (a run config), for relative paths.
    Returns:
        The frozen Rig.  Any problem is one ConfigError line naming the file.
    """
    spec = DEFAULT_RIG if spec is None else spec
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"rig = {spec!r} must be a rig name ({', '.join(rig_names())}) or a path")
    rel = None if relative_to is None else Path(relative_to)
    path, _ = _locate(spec, rel)
    return _load(str(path) if looks_like_path(spec) else spec, str(rel) if rel else None)


@functools.lru_cache(maxsize=64)
def _load(spec: str, relative_to: str | None) -> Rig:
    data = rig_mapping(spec, Path(relative_to) if relative_to else None)
    data.setdefault("name", spec)
    if "name" in data and not isinstance(data["name"], str):
        raise ConfigError(f"rig {spec!r}: name must be a string")
    try:
        return from_mapping(Rig, data, where="rig")
    except ConfigError as e:
        raise ConfigError(f"rig {spec!r}: {e}") from None


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)                # the exact float: it parses back to the same bits
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"cannot write {v!r} to a rig file")


def rig_toml(rig: Rig, header: str = "", extends: str | None = None,
             comments: Mapping[str, str] | None = None) -> str:
    """A rig file's text that loads back to `rig` (every value written, floats exactly).

    Args:
        rig: the rig to write.
        header: comment lines put first (without '#').
        extends: a rig this file starts from (the values are all written anyway).
        comments: dotted key ("link.EI") -> a comment written after its value.
    Returns:
        The TOML text.
    """
    comments = dict(comments or {})
    lines = [f"# {h}" if h else "#" for h in header.splitlines()]
    if extends:
        lines.append(f"extends = {_toml_value(extends)}")
    lines.append(f"description = {_toml_value(rig.description)}")
    d = to_mapping(rig)

    def table(name: str, values: Mapping) -> None:
        lines.append("")
        lines.append(f"[{name}]")
        for k, v in values.items():
            if isinstance(v, Mapping) or v is None:
                continue
            c = comments.get(f"{name}.{k}")
            lines.append(f"{k} = {_toml_value(v)}" + (f"   # {c}" if c else ""))
        for k, v in values.items():
            if isinstance(v, Mapping):
                table(f"{name}.{k}", v)

    for section in ("link", "motor", "sensors", "friction", "gear"):
        table(section, d[section])
    return "\n".join(lines) + "\n"
