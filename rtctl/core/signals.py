"""Declared signals and the record row they are assembled into.

Every block of the loop (estimator, plant measurement, controller, each
actuator stage, safety, the loop's own timing) declares what it records as a
class-level tuple of `Signal`s. When a loop is built, `RowLayout` concatenates
the declarations of the blocks in that run into the row: one float64 column
per signal, in block order. The Parquet schema and its units, the Rerun entity
paths and the status line are read off the layout, so a new controller's
internals reach all of them from its own file.

Where a value comes from: `Signal.attr` names the attribute that holds it on
the block's *source* object (the block itself, or the data object it hands
the loop: the `State`, the `Measurement`, the `Applied`); None means the
signal's own name. A bool is recorded as 1.0 / 0.0. A block that keeps its
values elsewhere (a compiled kernel's buffer) defines `signal_values()`
returning them in declared order instead.

`row_writer` turns a layout into one generated function that packs a whole
row with a single `struct.pack_into` (the attribute reads inlined, no
per-field code at run time): the cost of the hand-written pack it replaces.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Iterable, Sequence


@dataclass(frozen=True, slots=True)
class Signal:
    """One recorded quantity.

    Args:
        name: the record column; one meaning per name (raw `_meas`, estimate,
            `true_` simulator truth are different names).
        unit: SI unit ("1" dimensionless, "1 (flag)" for 0/1), carried into
            ticks.parquet as field metadata.
        doc: one line: what it is, with the paper's equation number if any.
        attr: the source object's attribute holding the value (None: `name`).
        plot: Rerun entity path; signals sharing a path share a plot
            ("" : `/other/<name>`).
        label: legend name in the viewer ("" : the name).
    """

    name: str
    unit: str
    doc: str = ""
    attr: str | None = None
    plot: str = ""
    label: str = ""

    @property
    def source_attr(self) -> str:
        return self.attr or self.name


@dataclass(frozen=True, slots=True)
class Block:
    """One block's part of the row: its signals and where the values come from.

    Args:
        owner: who declared them (for messages: "controller hiftc-tuned").
        signals: the declared signals, in column order.
        source: the name of the row writer's argument the values are read
            from (`x`, `m`, `a`, ...), or None when `obj` is the source.
        obj: the block object itself, read through its attributes or its
            `signal_values()` (bound into the generated writer).
        args: True when every signal is a plain argument of the writer (the
            loop's own values: tick, t, the command chain, timing).
    """

    owner: str
    signals: tuple[Signal, ...]
    source: str | None = None
    obj: object = None
    args: bool = False


class RowLayout:
    """The columns of one run's record, in row order.

    Args:
        blocks: the blocks of the run, in the order their columns appear.

    Raises ValueError if two blocks declare the same name (one meaning per name).
    """

    def __init__(self, blocks: Iterable[Block]):
        self.blocks: tuple[Block, ...] = tuple(b for b in blocks if b.signals)
        self.signals: tuple[Signal, ...] = tuple(s for b in self.blocks for s in b.signals)
        self.names: tuple[str, ...] = tuple(s.name for s in self.signals)
        owners: dict[str, str] = {}
        for b in self.blocks:
            for s in b.signals:
                if s.name in owners:
                    raise ValueError(f"record column {s.name!r} is declared by both {owners[s.name]} "
                                     f"and {b.owner}: one meaning per signal name")
                owners[s.name] = b.owner
        self.index: dict[str, int] = {n: j for j, n in enumerate(self.names)}
        self.units: dict[str, str] = {s.name: s.unit for s in self.signals}
        self.n = len(self.names)

    def __len__(self) -> int:
        return self.n

    def by_name(self, name: str) -> Signal:
        return self.signals[self.index[name]]

    def view(self, row) -> "RowView":
        """`row` (one record row) readable by column name as well as by position."""
        return RowView(row, self.index)


class RowView:
    """One row, indexed by column name (or position); `get(name)` is NaN for a
    column this layout does not have (off the hot path: status lines, events)."""

    __slots__ = ("row", "index")

    def __init__(self, row, index: dict[str, int]):
        self.row, self.index = row, index

    def __getitem__(self, key):
        return self.row[key if isinstance(key, int) else self.index[key]]

    def get(self, name: str, default: float = math.nan) -> float:
        j = self.index.get(name)
        return default if j is None else float(self.row[j])


def names_of(signals: Sequence[Signal]) -> tuple[str, ...]:
    return tuple(s.name for s in signals)


def row_writer(layout: RowLayout, params: Sequence[str], columns: Iterable[str] | None = None):
    """One generated function `write(buf, offset, *params)` that packs a row.

    Args:
        layout: the row.
        params: the writer's arguments after (buf, offset), in order; each
            block's `source` (and each argument signal's name) must be one.
        columns: write only these columns (None: all), one `pack_into` per run
            of consecutive ones (the loop writes a row in two parts: what is
            known before the plant's write, then the rest, rtctl.loop.control_loop);
            a block read by `signal_values()` is written whole or not at all.

    Returns:
        The function. It reads every value as the layout says (an argument,
        `source.attr`, `obj.attr`, or `*obj.signal_values()`) and packs the
        row with one `struct.pack_into` at byte `offset` of `buf`.
    """
    env: dict = {"NAN": math.nan}
    keep = None if columns is None else set(columns)
    items: list[tuple[int, int, str]] = []      # (first column, how many, expression)
    j = 0
    for i, b in enumerate(layout.blocks):
        wanted = keep is None or any(s.name in keep for s in b.signals)
        if b.args:
            for s in b.signals:
                if s.source_attr not in params and (keep is None or s.name in keep):
                    raise ValueError(f"{b.owner}: {s.name!r} is not an argument of the row writer")
            exprs = [(1, s.source_attr) for s in b.signals]
        elif b.source is not None:
            if b.source not in params and wanted:
                raise ValueError(f"{b.owner}: source {b.source!r} is not an argument of the row writer")
            exprs = [(1, f"{b.source}.{s.source_attr}") for s in b.signals]
        else:
            name = f"_b{i}"
            env[name] = b.obj
            if getattr(b.obj, "signal_values", None) is not None:
                exprs = [(len(b.signals), f"*{name}.signal_values()")]
            else:
                exprs = [(1, f"{name}.{s.source_attr}") for s in b.signals]
        for n, e in exprs:
            names = layout.names[j:j + n]
            if keep is None or all(c in keep for c in names):
                items.append((j, n, e))
            elif any(c in keep for c in names):
                raise ValueError(f"{b.owner}: its columns {', '.join(names)} are written whole or not at all")
            j += n
    runs: list[list] = []                        # [first column, how many, expressions]
    for c, n, e in items:
        if runs and runs[-1][0] + runs[-1][1] == c:
            runs[-1][1] += n
            runs[-1][2].append(e)
        else:
            runs.append([c, n, [e]])
    lines = []
    for r, (c, n, exprs) in enumerate(runs):
        env[f"_pack{r}"] = struct.Struct(f"={n}d").pack_into
        at = "offset" if c == 0 else f"offset + {8 * c}"
        lines.append(f"    _pack{r}(buf, {at}, {', '.join(exprs)})\n")
    src = f"def write(buf, offset, {', '.join(params)}):\n" + ("".join(lines) or "    pass\n")
    exec(compiled(src, f"<row writer: {layout.n} columns>"), env)   # noqa: S102 - generated once
    write = env["write"]
    write.source = src
    return write


_CODE: dict = {}      # generated source -> its code object (a study builds hundreds of runs)


def compiled(src: str, name: str):
    """`compile(src)`, once per process and source (≈ 1 ms each: four a run otherwise)."""
    code = _CODE.get(src)
    if code is None:
        code = _CODE[src] = compile(src, name, "exec")
    return code
