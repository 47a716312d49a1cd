"""Read a telemetry `.rrd` back into numpy (tests, completeness checks).

Uses `rerun.chunk.RrdReader` (rerun-sdk 0.41); every temporal chunk of a
scalar entity becomes rows of (t [ns], tick, values), sorted by t, and each
component of an entity is returned under its record column's name
(layout.SERIES: the entity's i-th series is component i).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import layout


@dataclass
class Recording:
    # record column → (t [ns], tick, value)
    scalars: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    events: list[tuple[int, int, str, str]] = field(default_factory=list)   # (t_ns, tick, level, text)
    profiles: list[tuple[int, int, np.ndarray]] = field(default_factory=list)  # (t_ns, tick, (n, 2))
    static: dict[str, dict] = field(default_factory=dict)    # entity → {component: value}
    blueprint_views: list[str] = field(default_factory=list)  # view names in the stored blueprint
    blueprint_ranges: list[dict] = field(default_factory=list)  # their VisibleTimeRanges
    has_footer: bool = True


def _components(v) -> np.ndarray:
    """A list<double> column holding k scalars per row → float64 (n, k)."""
    import pyarrow.compute as pc

    if len(v) == 0:
        return np.zeros((0, 1))
    lengths = pc.list_value_length(v).to_numpy(zero_copy_only=False)
    k = int(lengths[0])
    if not (lengths == k).all():
        raise ValueError("expected the same number of scalars in every row")
    return v.flatten().to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, k)


def _entity_columns() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for s in layout.SERIES:
        out.setdefault(s.path, []).append(s.column)
    return out


def _col(rb, name):
    i = rb.schema.get_field_index(name)
    return None if i < 0 else rb.column(i)


def read_recording(path: str | Path) -> Recording:
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        reader = RrdReader(str(path))
    out = Recording(has_footer=not any("no footer" in str(w.message) for w in caught))
    parts: dict[str, list] = {}
    for ch in reader.stream():
        rb = ch.to_record_batch()
        ent = ch.entity_path
        if ch.is_static:
            d = out.static.setdefault(ent, {})
            for name in rb.schema.names:
                if not name.startswith("rerun."):
                    vals = [x for x in rb.column(name).to_pylist() if x is not None]   # rows of one chunk
                    if vals:
                        d[name] = vals[-1]
            continue
        t = _col(rb, layout.TIME_COLUMN)
        if t is None:
            continue
        t_ns = t.cast("int64").to_numpy()
        tick = _col(rb, layout.TICK_COLUMN)
        tick = tick.to_numpy() if tick is not None else np.full(len(t_ns), -1, np.int64)
        if ent == layout.EVENTS_PATH:
            texts = _col(rb, "TextLog:text").to_pylist()
            levels = _col(rb, "TextLog:level").to_pylist()
            out.events += [(int(a), int(b), lv[0] if lv else "", tx[0]) for a, b, lv, tx in
                           zip(t_ns, tick, levels, texts)]
        elif ent == layout.PROFILE_PATH:
            strips = _col(rb, "LineStrips2D:strips").to_pylist()
            out.profiles += [(int(a), int(b), np.asarray(s[0], dtype=np.float64)) for a, b, s in
                             zip(t_ns, tick, strips)]
        else:
            v = _col(rb, "Scalars:scalars")
            if v is None:
                continue
            parts.setdefault(ent, []).append((t_ns, tick, _components(v)))
    names = _entity_columns()
    for ent, ps in parts.items():
        t = np.concatenate([p[0] for p in ps])
        k = np.concatenate([p[1] for p in ps])
        v = np.concatenate([p[2] for p in ps])
        order = np.argsort(t, kind="stable")
        # the columns the file names (since declared signals), else the table's (older runs)
        cols = (out.static.get(ent, {}).get(layout.COLUMNS_KEY) or names.get(ent)
                or [ent.rsplit("/", 1)[-1]])      # /other/<column>
        for i, c in enumerate(cols[:v.shape[1]]):
            out.scalars[c] = (t[order], k[order], v[order, i])
    out.events.sort(key=lambda e: (e[0], e[1]))
    out.profiles.sort(key=lambda p: p[0])
    out.blueprint_views, out.blueprint_ranges = _blueprint(reader)
    return out


def _blueprint(reader) -> tuple[list[str], list[dict]]:
    """Names of the views in the blueprint stored in the file, and their time ranges."""
    names, ranges = [], []
    for entry in reader.blueprints():
        for ch in reader.stream(store=entry):
            rb = ch.to_record_batch()
            if not ch.entity_path.startswith("/view/"):
                continue
            col = _col(rb, "ViewBlueprint:display_name")
            if col is not None:
                names += [x[0] if isinstance(x, list) else x for x in col.to_pylist() if x]
            col = _col(rb, "VisibleTimeRanges:ranges")
            if col is not None:
                ranges += [r for x in col.to_pylist() if x for r in x]
    return names, ranges
