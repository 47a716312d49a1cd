"""The calibration file `rtctl calibrate` writes and both drivers read (Quanser and
serial): one format, one place, so neither driver imports the other."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from rtctl.core.schema import from_mapping
from rtctl.core.tomlfile import read_toml_file


@dataclass(frozen=True)
class Calibration:
    """What `rtctl calibrate` measured; overrides the profile's nominal values."""

    rig: str = ""
    created: str = ""
    encoder_zero_counts: int = 0
    pot_offset_v: float | None = None
    strain_offset_v: float | None = None
    strain_offset_std_v: float | None = None
    strain_tip_m_per_volt: float | None = None
    samples: int = 0


def calibration_dir() -> Path:
    """Where `rtctl calibrate` writes by default and the driver looks."""
    env = os.environ.get("RTCTL_CALIBRATION_DIR")
    if env:
        return Path(env)
    if sys.platform == "win32":
        return Path(os.environ.get("APPDATA", Path.home())) / "rtctl" / "calibration"
    return Path(os.environ.get("XDG_CONFIG_HOME", Path.home() / ".config")) / "rtctl" / "calibration"


def default_calibration_path(rig: str) -> Path:
    return calibration_dir() / f"{Path(rig).stem}.toml"


def load_calibration(path: Path) -> Calibration:
    data = read_toml_file(path, "calibration file")
    return from_mapping(Calibration, data.get("calibration", data), where="calibration")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    return '"' + str(v).replace("\\", "\\\\").replace('"', '\\"') + '"'


def write_calibration(path: Path, cal: Calibration) -> None:
    lines = ["# Written by `rtctl calibrate`; read by the driver of this rig (Quanser or serial).",
             "[calibration]"]
    for k, v in cal.__dict__.items():
        if v is not None:
            lines.append(f"{k} = {_toml_value(v)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    os.replace(tmp, path)   # atomic: a crash never leaves half a calibration
