"""The tick's command chain — controller, then the actuator stages innermost first —
as one callable, `command(x, t, dt, fb) -> (v, tau_cmd)`, fused into one compiled
call when every block of it declares a kernel (`rtctl.core.interfaces.StepKernel`).

Fused: the blocks' own kernels, called in the per-block order from one generated
kernel over two slabs (every block's state S and parameters G, side by side; each
block is re-homed onto its views, so its methods, the record and the fused call
share one state). The same kernels on the same buffers in the same order, without
fast-math: the fused run is the per-block run to the bit
(tests/loop/test_loop_fused.py). What it saves is the Python between them: the
controller's and each stage's method, their attribute look-ups and one dispatch
per kernel (a compiled call costs ~0.3 µs to enter from Python, ~0.14 µs more per
array argument: hence two slabs, with the offsets in G's head, not 2 arrays a block).

Per block: any block without a kernel (a Python controller, a stage whose table
grows during the run, RTCTL_JIT=0) — each block's method, as before.

The generated source depends only on which kernels are chained (the offsets are
data), so it is compiled once per machine and combination and cached on disk
like every other kernel (a file in `cache_dir()`: numba caches only functions
that have a source file).

The whole tick (`FusedTick`, when the safety supervisor declares its kernels too):
its `sample_check` first, then the estimator's kernel and the chain as above, its
`limit_step`, and the row's head written into the ring — one call a tick
(rtctl.loop.tick says how the loop calls it and what goes back to Python). Its
source depends on the chain and on the row's columns (where each value goes), so
it is compiled once per machine and chain and row.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import struct
import sys
from pathlib import Path

import numpy as np

from ..core import jit
from ..core.interfaces import IDENTITY
from ..core.signals import Block, RowLayout, compiled
from ..safety.supervisor import T_NAN as T_LIMIT_FIRST    # the first of limit_step's trips
from .tick import TIMING_COLUMN

# the generated kernel's signature: the two slabs, then the controller's inputs (-> v, tau_cmd),
# or, after a controller without a kernel, the stages' (-> tau_cmd)
SIGNATURE = ("UniTuple(float64, 2)(float64[::1], float64[::1], float64, float64, float64, float64, "
             "float64, float64, float64, boolean)")
STAGES_SIGNATURE = "float64(float64[::1], float64[::1], float64, float64, float64)"
# with the estimator first (`tick_chain`): the slabs, the raw sample (or the estimate), t, dt, the
# estimator's input, theta_d, saturated, given -> the estimator's flag and 8 outputs, v, tau_cmd
ESTIMATOR_SIGNATURE = ("UniTuple(float64, 11)(float64[::1], float64[::1], float64, float64, float64, float64, "
                       "float64, float64, float64, float64, boolean, boolean)")
G_TAIL = 4           # the fused tick's G ends with the plant's offsets in S (w from, P from, P to), then theta_d
SYNC = 9             # the fused tick's S ends with a flag (1: newer than the Python objects), the estimate,
FEEDBACK = 8         # then, with the plant in the call (tick_source), what the next tick takes: the feedback
                     # (saturated, applied torque), the estimator's input u, a flag (1: newer than the Python
                     # objects), the first sample's time, the last tick's t; this tick's command and torque
ESTIMATOR_PY = -1.0  # the fused tick's code: the estimator left this tick to its Python path
SAMPLE = ("theta", "strain_v", "theta_dot", "z_tip")   # the raw sample an estimator's kernel takes (a0..a3)
HEAD = 6             # G's head, per block: S from, S to, G from, G to, its signals' copy from, how many
_compiled: dict = {}     # generated source → its compiled kernel (per process)
NAN = math.nan


class ChainSignals:
    """The fused blocks' recorded signals side by side (the fused call copies each
    block's leading S entries here after the chain): one `signal_values()` for the
    row instead of one per block (rtctl.run.builder merges their record blocks)."""

    def __init__(self, blocks, R):
        self.blocks = tuple(blocks)       # the controller and stages whose signals these are
        self.R = R

    def signal_values(self) -> list:
        return self.R.tolist()


def command_chain(controller, path, fuse: bool = True):
    """Args: fuse=False: per block even where every block has a kernel (the reference
    the fused call is checked against).

    Returns:
        (command, description, signals): command(x, t, dt, fb) -> (v, tau_cmd); what
        runs ("fused: <kernels>" or "per block (<why>)") for the summary; the fused
        blocks' ChainSignals (None per block)."""
    blocks, lead, why = _kernels(controller, path) if fuse else (None, False, "asked for")
    kernels = None if blocks is None else [k for _, k in blocks]
    if kernels is not None:
        fn, why = _compiled_or_why(source(kernels, lead))
        if fn is None:
            kernels = None
    step = controller.step
    if kernels is None:
        apply = path.apply

        def command(x, t, dt, fb):
            v = step(x, t, dt, fb)
            return v, apply(v, t, dt)
        return command, f"per block ({why})", None
    S, G, R = slabs(kernels)
    text = "fused: " + _names(kernels)
    if lead:
        def command(x, t, dt, fb, _fn=fn, _S=S, _G=G):
            return _fn(_S, _G, x.theta, x.theta_dot, x.z_tip, x.zpp0, x.theta_d, t, dt, fb.saturated)
    else:                             # a Python controller, then the stages in one call
        def command(x, t, dt, fb, _fn=fn, _S=S, _G=G):
            v = step(x, t, dt, fb)
            return v, _fn(_S, _G, v, t, dt)
        text = f"controller {controller.name} per block (no kernel), {text}"
    return command, text, ChainSignals([b for b, _ in blocks], R)


def _kernels(controller, path):
    """The chain's (block, kernel) in call order, whether the controller leads it, or
    (None, False, why not). A controller without a kernel runs before the chain."""
    if not jit.ENABLED:
        return None, False, "Python kernels"
    k = controller.kernel()
    out = [] if k is None else [(controller, k)]
    for st in path.stages():
        k = st.kernel()
        if k is None:
            return None, False, f"actuator stage {type(st).__name__} has no kernel"
        if k is not IDENTITY:
            out.append((st, k))
    if not out:
        return None, False, f"controller {controller.name} has no kernel, the path is direct"
    return out, out[0][0] is controller, ""


def merged_layout(layout: RowLayout, chain: ChainSignals) -> RowLayout:
    """`layout` with the fused blocks' record blocks (consecutive: the controller, then
    the stages innermost first, as `rtctl.run.record.record_layout` orders them) as one
    block read from `chain`: the same columns in the same order."""
    ids = [id(b) for b in chain.blocks]
    blocks = list(layout.blocks)
    at = [i for i, b in enumerate(blocks) if b.obj is not None and id(b.obj) in ids]
    if not at:
        return layout
    lo, hi = at[0], at[-1] + 1
    inside = [id(b.obj) for b in blocks[lo:hi]]
    if at != list(range(lo, hi)) or inside != [i for i in ids if i in inside]:
        raise ValueError("the fused blocks' record columns are not side by side in call order")
    merged = Block(" + ".join(b.owner for b in blocks[lo:hi]),
                   tuple(s for b in blocks[lo:hi] for s in b.signals), obj=chain)
    if len(merged.signals) != len(chain.R):
        raise ValueError(f"the fused blocks declare {len(merged.signals)} signals but keep {len(chain.R)}")
    return RowLayout(blocks[:lo] + [merged] + blocks[hi:])


def slabs(kernels, tail: int = 0, g_tail: int = 0):
    """The two slabs of the fused call, each block re-homed onto its views (G's head:
    the offsets), and after the blocks' states in S the copy of their recorded
    signals (R, as of now), then `tail` more entries (the fused tick's estimate), and
    `g_tail` more in G (its theta_d; see `tick_source`). Returns (S, G, R)."""
    n = len(kernels)
    s_sizes = [len(k.S) for k in kernels]
    g_sizes = [len(k.G) for k in kernels]
    r_sizes = [k.signals for k in kernels]
    S = np.zeros(sum(s_sizes) + sum(r_sizes) + tail)
    G = np.zeros(HEAD * n + sum(g_sizes) + g_tail)
    s0, g0, r0 = 0, HEAD * n, sum(s_sizes)
    for i, k in enumerate(kernels):
        G[HEAD * i:HEAD * i + HEAD] = (s0, s0 + s_sizes[i], g0, g0 + g_sizes[i], r0, r_sizes[i])
        k.rehome(S[s0:s0 + s_sizes[i]], G[g0:g0 + g_sizes[i]])
        S[r0:r0 + r_sizes[i]] = S[s0:s0 + r_sizes[i]]
        s0 += s_sizes[i]
        g0 += g_sizes[i]
        r0 += r_sizes[i]
    return S, G, S[sum(s_sizes):len(S) - tail]


def source(kernels, lead: bool = True, estimator: bool = False) -> str:
    """The generated kernel: each block's kernel on its views, in order (`lead`: the
    first is the controller's, else all are stages after a Python controller's v;
    `estimator`: before the controller, the estimator's, see `tick_chain`)."""
    if estimator:
        return _estimator_source(kernels)
    lines = _imports(kernels)
    views = _views
    if lead:
        lines += ["", "", f"@kernel({SIGNATURE!r})",
                  "def command(S, G, theta, theta_dot, z_tip, zpp0, theta_d, t, dt, saturated):",
                  f"    v = _k0({views(0)}, theta, theta_dot, z_tip, zpp0, theta_d, t, dt, saturated)",
                  "    u = v"]
    else:
        lines += ["", "", f"@kernel({STAGES_SIGNATURE!r})",
                  "def command(S, G, v, t, dt):",
                  "    u = v"]
    lines += _stages(1 if lead else 0, len(kernels))
    lines += _copy_signals(len(kernels)) + ["    return v, u" if lead else "    return u"]
    return "\n".join(lines) + "\n"


def _imports(kernels) -> list:
    """The generated module's head: the decorator, and block i's kernel as `_k<i>`."""
    lines = ["from rtctl.core.jit import kernel"]
    for i, k in enumerate(kernels):
        mod, _, name = k.name.rpartition(".")
        lines.append(f"from {mod} import {name} as _k{i}")
    return lines


def _stages(first: int, stop: int) -> list:
    """The actuator stages `first` .. `stop` - 1, each on the last one's output u."""
    return [f"    u = _k{i}({_views(i)}, u, t, dt)" for i in range(first, stop)]


def _names(kernels) -> str:
    """The kernels in call order, for the summary."""
    return " -> ".join(k.name.rpartition(".")[2] for k in kernels)


def _views(i: int) -> str:
    o = HEAD * i
    return f"S[int(G[{o}]):int(G[{o + 1}])], G[int(G[{o + 2}]):int(G[{o + 3}])]"


def _copy_signals(n: int) -> list:
    return [f"    for i in range({n}):      # the recorded signals, side by side",
            f"        o = {HEAD} * i",
            "        s0 = int(G[o])",
            "        r0 = int(G[o + 4])",
            "        for j in range(int(G[o + 5])):",
            "            S[r0 + j] = S[s0 + j]"]


def _estimator_source(kernels) -> str:
    """kernels[0] the estimator's (raw sample -> flag and its 8 outputs), then the chain a
    controller leads. `given`: the estimate is already made (the estimator's Python path
    ran): a0..a3 are θ, θ̇, z(L), z''(0) and only the chain runs. Else a0..a3 are the raw
    sample (θ, strain_v, θ̇, z_tip) and the chain runs only on a tick the estimator's
    kernel completed (flag 1); otherwise nothing changed and the flag says why."""
    lines = _imports(kernels)
    lines += ["", "", f"@kernel({ESTIMATOR_SIGNATURE!r})",
              "def command(S, G, a0, a1, a2, a3, t, dt, u_in, theta_d, saturated, given):",
              "    if given:",
              "        f, theta, theta_dot, z_tip, zpp0 = 1.0, a0, a1, a2, a3",
              "        o1 = o2 = o3 = o4 = 0.0",
              "    else:",
              f"        f, theta, theta_dot, z_tip, o1, zpp0, o2, o3, o4 = _k0({_views(0)}, a0, a1, a2, a3, t, dt, u_in)",
              "        if f != 1.0:",
              "            return f, theta, theta_dot, z_tip, o1, zpp0, o2, o3, o4, 0.0, 0.0",
              f"    v = _k1({_views(1)}, theta, theta_dot, z_tip, zpp0, theta_d, t, dt, saturated)",
              "    u = v"]
    lines += _stages(2, len(kernels))
    lines += _copy_signals(len(kernels))
    lines.append("    return f, theta, theta_dot, z_tip, o1, zpp0, o2, o3, o4, v, u")
    return "\n".join(lines) + "\n"


def _compiled_or_why(src: str, name: str = "command", what: str = "the fused kernel"):
    """(the compiled kernel `name` of `src`, "") or (None, why it stays per block)."""
    try:
        fn = _compile_source(src, name)
    except OSError as e:          # no writable cache directory for the generated source
        return None, f"cannot write {what}: {e}"
    if not hasattr(fn, "py_func"):     # numba could not compile it (rtctl.core.jit.FALLBACKS)
        return None, f"{what} did not compile"
    return fn, ""


def _compile_source(src: str, name: str = "command"):
    """The generated kernel `name` of `src`, compiled (once per process; on disk per machine)."""
    fn = _compiled.get(src)
    if fn is None:
        digest = hashlib.sha256(src.encode()).hexdigest()[:16]
        module = f"rtctl_fused_{digest}"
        path = cache_dir() / f"{module}.py"
        if not (path.exists() and path.read_text("utf-8") == src):
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(src, "utf-8")
            os.replace(tmp, path)           # a concurrent worker writes the same bytes
        spec = importlib.util.spec_from_file_location(module, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[module] = mod
        spec.loader.exec_module(mod)
        fn = _compiled[src] = getattr(mod, name)
    return fn


def cache_dir() -> Path:
    """Where the generated kernels live: beside numba's cache of this kernel source
    (rtctl.core.jit: a directory per source fingerprint, so a generated module that
    imports a changed kernel is a new module)."""
    return jit.user_cache_dir("fused", jit.FINGERPRINT or "python")


def tick_chain(estimator, controller, path, safety=None, plant=None, fuse: bool = True):
    """The estimator, then the command chain: where every block has a kernel and the
    controller leads, one compiled call per tick (`sense`); else the command chain
    alone (`command_chain`) after the estimator's own method. With the safety
    supervisor's kernel too, the whole tick (`FusedTick`: the sample checks, the
    estimate, the chain, the limit and the row's head) is one call, compiled for the
    run's row by the builder (`FusedTick.compile`); `sense` stays for its Python path.
    `plant`: the plant's PlantKernel (or None): room for its state in the slab, and its
    read and write in the tick too.

    Returns:
        (sense, command, description, signals, tick): sense(m, t, dt, fb) -> (x, v, tau_cmd),
        or None (the loop calls estimator.update, then command); command(x, t, dt, fb)
        -> (v, tau_cmd); what runs, for the summary; the fused blocks' ChainSignals; the
        FusedTick or None."""
    ek = estimator.kernel() if fuse and jit.ENABLED and hasattr(estimator, "kernel") else None
    blocks, lead, why = _kernels(controller, path) if ek is not None else (None, False, "")
    if blocks is not None and lead:
        kernels = [ek] + [k for _, k in blocks]
        fn, _ = _compiled_or_why(source(kernels, True, True))
        if fn is not None:
            sk = safety.kernel() if safety is not None and hasattr(safety, "kernel") else None
            full = kernels + [sk] if sk is not None else kernels
            room = sum(plant.sizes) if plant is not None and sk is not None else 0
            S, G, R = slabs(full, room + SYNC + FEEDBACK if sk is not None else 0, G_TAIL if sk is not None else 0)
            if sk is not None:          # the plant's w and P: S[G[-4]:G[-3]], S[G[-3]:G[-2]] (FusedTick.bind_step)
                p0 = len(S) - SYNC - FEEDBACK - room
                G[-4:-1] = (p0, p0 + (plant.sizes[0] if room else 0), p0 + room)
            text = "fused: " + _names(kernels)
            sense, command = _fused_sense(fn, S, G, estimator)
            tick = FusedTick(full, S, G, estimator, safety, plant if room else None) if sk is not None else None
            return sense, command, text, ChainSignals([b for b, _ in blocks], R), tick
    command, text, signals = command_chain(controller, path, fuse)
    return None, command, text, signals, None


def _fused_sense(fn, S, G, est):
    """sense(m, t, dt, fb) and command(x, t, dt, fb) on the fused kernel: the estimator's
    regular tick in the call; any other tick (its Python path: prime, a gap, a NaN) is
    the estimator's own update, then the chain on its estimate (given=True)."""
    targets = ", ".join(est.OUTPUTS)
    src = ("def sense(m, t, dt, fb):\n"
           "    r = fn(S, G, m.theta, m.strain_v, m.theta_dot, m.z_tip, t, dt, est.u, x.theta_d, fb.saturated, False)\n"
           "    if r[0] == 1.0:\n"
           "        x.t = t\n"
           f"        (_, {targets}, v, u) = r\n"
           "        return x, v, u\n"
           "    y = update(m, t, dt)\n"
           "    r = fn(S, G, y.theta, y.theta_dot, y.z_tip, y.zpp0, t, dt, 0.0, y.theta_d, fb.saturated, True)\n"
           "    return y, r[9], r[10]\n"
           "\n"
           "def command(x, t, dt, fb):\n"
           "    r = fn(S, G, x.theta, x.theta_dot, x.z_tip, x.zpp0, t, dt, 0.0, x.theta_d, fb.saturated, True)\n"
           "    return r[9], r[10]\n")
    env = {"fn": fn, "S": S, "G": G, "est": est, "x": est.state, "update": est.update}
    exec(compiled(src, "<fused estimator + command chain>"), env)   # noqa: S102 - our own text
    return env.pop("sense"), env.pop("command")     # (popped: no function <-> globals cycle keeps a run alive)


class FusedTick:
    """The whole tick's compute as one compiled call (see the module's text).

    Args:
        kernels: the estimator's, the chain's and the supervisor's StepKernels, in that
            order, already on the slabs S and G (rtctl.loop.fused.slabs, with SYNC more
            entries at the end of S).
        estimator, safety: their blocks (the Python paths, the estimate's targets)."""

    def __init__(self, kernels, S, G, estimator, safety, plant=None):
        self.kernels = list(kernels)
        self.S, self.G = S, G
        self.estimator, self.safety = estimator, safety
        self.fn = None
        self.why = ""
        self.extra: tuple[str, ...] = ()
        self.plant = plant        # the plant's PlantKernel (its state has room in S), or None
        self.plant_fn = None      # the tick with the plant's read and write in it, once compiled
        self.plant_why = ""
        self.plant_bound = None   # after bind_step: whether this run's plant is in the call

    def compile(self, layout: RowLayout, skip) -> bool:
        """Generate and compile the kernel for this row (but the columns `skip`, the
        loop's after the write); False (and `why`) when a head column is not one the
        call has (it then stays per block). With a plant kernel, also the tick with the
        plant's read and write in it and the row's tail (`plant_fn`; the loop uses it
        when the opened plant's state can move into the slab, bind_step)."""
        plant = self.plant
        try:
            src, self.extra = tick_source(self.kernels, self.estimator, layout, skip)
        except ValueError as e:
            self.why = str(e)
            return False
        self.fn, self.why = _compiled_or_why(src, "tick", "the fused tick")
        field = getattr(self.estimator, "input_field", "") if self.estimator.wants_input else None
        if self.fn is not None and plant is not None and field != "":
            try:
                src = tick_source(self.kernels, self.estimator, layout, [TIMING_COLUMN], plant, field)[0]
                self.plant_fn, self.plant_why = _compiled_or_why(src, "tick", "the fused tick with the plant")
            except ValueError as e:
                self.plant_why = str(e)
        return self.fn is not None

    def describe(self) -> str:
        """What runs, for the summary: the kernels in call order."""
        check = getattr(self.kernels[-1].check, "py_func", self.kernels[-1].check).__name__
        text = f"{check} -> {_names(self.kernels)}"
        if self.plant_fn is not None and self.plant_bound is not False:
            read, write = (n.rpartition(".")[2] for n in self.plant.names)
            text = f"{read} -> {text} -> {write}"
        return f"fused: {text} -> row"

    def bind(self, *, plant, rows, view, head, stride, command, per_block):
        """The loop's tick on this run's ring."""
        est, sup = self.estimator, self.safety
        x = est.state
        S = self.S
        sync_at = len(S) - SYNC - FEEDBACK
        targets = [_target(o, x, est) for o in est.OUTPUTS]
        est_update, limit = est.update, sup.limit
        self.G[len(self.G) - 1] = x.theta_d          # the reference (rtctl.control.reference): once, before the run
        self.sync = sync = _syncer(S, sync_at, targets)

        def slow(c, m, k, missed, t, dt, fb, j, tau, tau_cmd):
            sync()
            if c == ESTIMATOR_PY:       # the checks passed; the estimator's Python path, then the chain
                y = est_update(m, t, dt)
                v, tau_cmd = command(y, t, dt, fb)
                tau = limit(tau_cmd, y, k, dt, getattr(est, "bias", math.nan))
                head(view, j * stride, k, t, y, m, v, tau_cmd, tau)
                return tau_cmd, tau
            if c < T_LIMIT_FIRST:       # a trip of the sample checks: the estimator only, as per block
                sup.sample_trip(c, m, k)
                head(view, j * stride, k, t, est_update(m, t, dt), m, 0.0, 0.0, 0.0)
                return 0.0, 0.0
            sup.limit_trip(c, tau_cmd, x, k)      # a trip of the limit: the row has tau 0
            return tau_cmd, 0.0

        extra = "".join(f", m.{a}" for a in self.extra)
        src = ("def tick(m, k, missed, t, dt, fb, j):\n"
               "    if sup.tripped or sup.estop is not None or plant.stop_reason is not None:\n"
               "        return per_block(m, k, missed, t, dt, fb, j)\n"
               "    c, tau, tau_cmd = fn(S, G, rows, j, m.theta, m.strain_v, m.theta_dot, m.z_tip, m.seq, m.t, t, dt,\n"
               f"                         est.u, fb.saturated, missed, k{extra})\n"
               "    if c == 0.0:\n"
               "        return tau_cmd, tau\n"
               "    return slow(c, m, k, missed, t, dt, fb, j, tau, tau_cmd)\n")
        self.rows, self.stride = rows, stride
        env = {"fn": self.fn, "S": S, "G": self.G, "rows": rows, "est": est, "x": x, "sup": sup, "plant": plant,
               "per_block": _synced(per_block, sync), "slow": slow}
        exec(compiled(src, "<fused tick>"), env)   # noqa: S102 - our own text
        self.slow = slow
        return env.pop("tick")      # (popped: no cycle through its globals keeps the run's ring alive)

    def bind_step(self, *, plant, fb, per_block_step, finish, st, clock, pacer, t_start, compute_at, view):
        """The loop's step with the plant's read and write in the call (read -> update ->
        write and the row, rtctl.loop.tick.make_step), or None when this run's plant is
        not the kernel's (not compiled with one, not open on its path, a wrapped read or
        write). Call after bind (it uses bind's sync and slow)."""
        pk = self.plant
        S, G = self.S, self.G
        A = (pk.rehome(S[int(G[-4]):int(G[-2])])
             if self.plant_fn is not None and _own(plant, "read") and _own(plant, "write") else None)
        self.plant_bound = A is not None
        if A is None:
            return None
        est, sup, sync, slow, fn = self.estimator, self.safety, self.sync, self.slow, self.plant_fn
        fq = len(S) - FEEDBACK
        plant_sync = pk.sync

        def to_python():
            """The Python objects (the estimate, the sample, the feedback, the estimator's
            input, the last tick's t) as the fused ticks left them: before a tick Python does."""
            sync()
            if S[fq + 3] == 1.0:
                S[fq + 3] = 0.0
                fb.saturated = S[fq] != 0.0
                fb.applied_nm = float(S[fq + 1])
                est.u = float(S[fq + 2])
                st.t_prev = float(S[fq + 5])
            return plant_sync()

        def from_python():
            """What a tick in Python left, for the next fused one."""
            S[fq] = fb.saturated
            S[fq + 1] = fb.applied_nm
            S[fq + 2] = est.u
            S[fq + 4] = st.t_first
            S[fq + 5] = st.t_prev

        def in_python(k, missed, j):
            to_python()
            t = per_block_step(k, missed, j)
            from_python()
            return t

        pack = struct.Struct("=d").pack_into
        rows, stride, nan, plant_py, write_py = self.rows, self.stride, NAN, PLANT_PY, WRITE_PY

        def step(k, missed, j):
            if st.first or sup.tripped or sup.estop is not None or plant.stop_reason is not None:
                return in_python(k, missed, j)
            t_read = clock()
            lat = pacer.latency_ns
            lat_us, wall_s = lat * 1e-3 if lat >= 0 else nan, (t_read - t_start) * 1e-9
            c, t = fn(S, G, rows, A, j, k, missed, lat_us, wall_s)
            if c == plant_py:            # its Python path (a new noise block; a diverged state raises)
                pk.resume()
                c, t = fn(S, G, rows, A, j, k, missed, lat_us, wall_s)
            if c == 0.0:
                pack(view, j * stride + compute_at, (clock() - t_read) * 1e-3)
                return t
            m = to_python()
            tau_cmd, tau = float(S[fq + 6]), float(S[fq + 7])
            if c >= T_LIMIT_FIRST:       # a trip of the limit: the call wrote tau 0 and the row
                sup.limit_trip(c, tau_cmd, est.state, k)
                pack(view, j * stride + compute_at, (clock() - t_read) * 1e-3)
                return t
            dt = t - st.t_prev
            if c != write_py:            # the sample checks tripped, or the estimator's Python path
                tau_cmd, tau = slow(c, m, k, missed, t, dt, fb, j, 0.0, 0.0)
            finish(k, missed, j, t, t_read, tau_cmd, tau)
            from_python()
            return t

        return step


def _syncer(S, at, targets):
    def sync():
        """The Python objects (the State, the estimator's outputs) as the last fused tick left them."""
        if S[at] == 1.0:
            S[at] = 0.0
            for i, tgt in enumerate(targets):
                if tgt is not None:
                    setattr(tgt[0], tgt[1], float(S[at + 1 + i]))
    return sync


def _own(plant, name: str) -> bool:
    """The plant's method `name` is its class's own (not one a wrapper put on the instance)."""
    return getattr(getattr(plant, name), "__func__", None) is getattr(type(plant), name, None)


def _synced(per_block, sync):
    def tick(m, k, missed, t, dt, fb, j):
        sync()
        return per_block(m, k, missed, t, dt, fb, j)
    return tick


def _target(out: str, x, est):
    """Where one of the estimator kernel's outputs goes: (object, attribute) or None ("_")."""
    obj, _, attr = out.partition(".")
    return None if obj == "_" else ((x if obj == "x" else est), attr)


# the fused tick's codes besides 0.0 (done), ESTIMATOR_PY and the supervisor's trips
PLANT_PY = -2.0      # the plant's sample kernel did not sample (its Python path: a new noise block, a diverged state)
WRITE_PY = -3.0      # the row's head is written; the write is the plant's Python one (a torque it refuses)
TAIL_VALUES = {"a.torque_nm": "at", "a.volts": "volts", "a.saturated": "sat",
               "missed": "float(missed)", "wake_latency_us": "lat_us", "wall_s": "wall_s"}


def tick_source(kernels, estimator, layout: RowLayout, skip, plant=None,
                input_field: str | None = None) -> tuple[str, tuple[str, ...]]:
    """The fused tick's generated kernel for this row (but the columns `skip`). kernels:
    [estimator, controller, stages..., safety]; `plant` (a PlantKernel): its read first
    and its write after the limit, the row's tail too (but `skip`), the estimator's
    input (`input_field` of the Applied, None: none) and the feedback kept in S.
    Returns (source, the sample's fields beyond SAMPLE the row reads, in argument order:
    none with the plant). Raises ValueError when a row column is none of the call's values."""
    n = len(kernels)
    est_vars = {}
    for i, o in enumerate(estimator.OUTPUTS):
        if o != "_":
            est_vars[o] = f"e{i}"
    fields = set(plant.fields) if plant is not None else set()
    extra: list[str] = []
    tail = set(skip)
    writes: list[str] = []
    applied: list[str] = []        # the write's columns, after it
    col = 0
    for b in layout.blocks:
        ncol = len(b.signals)
        if all(s.name in tail for s in b.signals):
            col += ncol
            continue
        if isinstance(b.obj, ChainSignals):
            writes += ["    r0 = int(G[4])",
                       f"    for i in range({ncol}):",
                       f"        R[row, {col} + i] = S[r0 + i]"]
            col += ncol
            continue
        for s in b.signals:
            a = s.source_attr
            if s.name in tail:
                col += 1
                continue
            if b.args:
                e = {"tick": "kf", "t": "t", "v_cmd": "v", "tau_cmd": "u", "tau": "tau"}.get(a, TAIL_VALUES.get(a))
            elif b.source == "x":
                e = "theta_d" if a == "theta_d" else est_vars.get(f"x.{a}")
            elif b.source == "m" and plant is not None:
                e = f"m_{a}" if a in fields else None
            elif b.source == "m":
                if a in SAMPLE:
                    e = f"a{SAMPLE.index(a)}"
                else:
                    if a not in extra:
                        extra.append(a)
                    e = f"m_{a}"
            elif b.source == "a":
                e = TAIL_VALUES.get(f"a.{a}")
            elif b.obj is estimator and f"est.{a}" in est_vars:
                e = est_vars[f"est.{a}"]
            else:
                e = None
            if e is None:
                raise ValueError(f"row column {s.name!r} ({b.owner}) is not in the fused call")
            (applied if b.source == "a" else writes).append(f"    R[row, {col}] = {e}")
            col += 1
    lines = ["from math import nan as _NAN", "from math import isfinite as _isfinite"] + _imports(kernels)
    check = getattr(kernels[-1].check, "py_func", kernels[-1].check)
    lines.append(f"from {check.__module__} import {check.__name__} as _check")
    sv = _views(n - 1)
    nis = est_vars.get("x.nis", "_NAN")      # "_": the estimate has no nis (the filters: the State's NaN)
    bias = est_vars.get("est.bias", "_NAN")  # d̂, for the supervisor's bias bound (none: NaN)
    q = f"S.shape[0] - {SYNC + FEEDBACK}"
    if plant is None:
        margs = "".join(f", m_{a}" for a in extra)
        sig = ("UniTuple(float64, 3)(float64[::1], float64[::1], float64[:, ::1], int64, "
               + ", ".join(["float64"] * 9) + ", boolean, int64, int64" + ", float64" * len(extra) + ")")
        lines += ["", "", f"@kernel({sig!r})",
                  f"def tick(S, G, R, row, a0, a1, a2, a3, seq, t_raw, t, dt, u_in, saturated, missed, k{margs}):"]
        fail = "0.0, 0.0"
    else:
        for i, name in enumerate(plant.names):
            mod, _, fn = name.rpartition(".")
            lines.append(f"from {mod} import {fn} as _p{i}")
        sig = ("UniTuple(float64, 2)(float64[::1], float64[::1], float64[:, ::1], float64[:, ::1], "
               "int64, int64, int64, float64, float64)")
        outs = ", ".join(f"m_{f}" if f != "_" else f"_o{i}" for i, f in enumerate(plant.fields))
        lines += ["", "", f"@kernel({sig!r})",
                  "def tick(S, G, R, A, row, k, missed, lat_us, wall_s):",
                  "    ng = G.shape[0]",
                  "    w = S[int(G[ng - 4]):int(G[ng - 3])]      # the plant's state, in the slab (tick_chain)",
                  "    P = S[int(G[ng - 3]):int(G[ng - 2])]",
                  f"    f, {outs} = _p0(A, w, P)",
                  "    if f != 1.0:",
                  f"        return {PLANT_PY!r}, 0.0",
                  "    a0, a1, a2, a3, seq, t_raw = m_theta, m_strain_v, m_theta_dot, m_z_tip, m_seq, m_t",
                  f"    fq = S.shape[0] - {FEEDBACK}      # what the last tick left for this one (FusedTick.bind_step)",
                  "    t = t_raw - S[fq + 4]",
                  "    dt = t - S[fq + 5]",
                  "    saturated = S[fq] != 0.0",
                  "    u_in = S[fq + 2]"]
        fail = "t"
    lines += ["    kf = float(k)",
              "    theta_d = G[G.shape[0] - 1]     # the reference's, written once before the run (FusedTick.bind)",
              f"    c = _check({sv}, seq, t_raw, a0, a1, float(missed), kf)",
              "    if c > 1.0:",
              f"        return c, {fail}",
              f"    f, e0, e1, e2, e3, e4, e5, e6, e7 = _k0({_views(0)}, a0, a1, a2, a3, t, dt, u_in)",
              "    if f != 1.0:",
              f"        return {ESTIMATOR_PY!r}, {fail}",
              f"    v = _k1({_views(1)}, e0, e1, e2, e4, theta_d, t, dt, saturated)",
              "    u = v"]
    lines += _stages(2, n - 1)
    lines += _copy_signals(n - 1)
    lines += [f"    c, tau = _k{n - 1}({sv}, u, e0, e1, e2, e4, {nis}, {bias}, kf, dt)",
              f"    q = {q}      # the estimate, for the Python objects (FusedTick.sync)",
              "    S[q] = 1.0"] + [f"    S[q + {i + 1}] = e{i}" for i in range(8)]
    if plant is None:
        lines += writes
        lines.append("    return c, tau, u")
        return "\n".join(lines) + "\n", tuple(extra)
    lines += writes
    lines += ["    S[fq + 6] = u                # the command and the torque, for a tick Python finishes",
              "    S[fq + 7] = tau",
              "    if not _isfinite(tau):      # (the limit never gives one) the plant's write refuses it, in Python",
              f"        return {WRITE_PY!r}, t",
              "    at, volts, sat = _p1(P, tau)",
              "    S[fq] = 1.0 if (tau != u or sat != 0.0) else 0.0",
              "    S[fq + 1] = at"]
    if input_field is not None:
        lines.append(f"    S[fq + 2] = {TAIL_VALUES['a.' + input_field]}")
    lines += ["    S[fq + 3] = 1.0",
              "    S[fq + 5] = t"]
    lines += applied
    lines.append("    return c, t")
    return "\n".join(lines) + "\n", ()
