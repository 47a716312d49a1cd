"""The compiled kernels (rtctl.core.jit): the same run as the Python path, and no
compilation inside the control loop."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from rtctl.core import jit
from rtctl.run.config import load_run_config
from rtctl.run.record import COLUMNS
from rtctl.run.runner import StallSpec, run

# Host-clock columns differ between any two runs; everything else is the signal path.
WALL = {"wake_latency_us", "compute_us", "wall_s"}
OVERRIDES = {"run.pace": "lockstep", "run.duration_s": 2.0, "telemetry.enabled": False}
# (preset, controller, initial tip deflection): the rig-faithful rotflex sim has
# an encoder, a noisy strain gauge and the SRV02 motor model, and its estimator is the
# Kalman filter (rtctl.estimation.kalman: its per-tick kernel runs compiled and as Python here)
CASES = [("paper-sim", "hiftc-tuned", 0.088), ("paper-sim", "hiftc-paper", 0.02),
         ("rotflex", "hiftc-tuned", 0.02)]
STALLS = dict(probability=0.01, seed=7, min_periods=3, max_periods=20)

_CHILD = """
import sys, numpy as np
from rtctl.core import jit
from rtctl.run.config import load_run_config
from rtctl.run.runner import StallSpec, run
assert not jit.ENABLED, jit.REASON
out = {}
for preset, ctrl, tip in %(cases)r:
    cfg = load_run_config(preset, {**%(over)r, "controller.name": ctrl, "plant.initial_tip_m": tip})
    res = run(cfg, record_dir=None, telemetry=None, stalls=StallSpec(**%(stalls)r))
    out[preset + "/" + ctrl] = res.ticks
    out[preset + "/" + ctrl + "/names"] = np.array(res.names)
np.savez(sys.argv[1], **out)
"""


def _compiled_runs() -> dict:
    out = {}
    for preset, ctrl, tip in CASES:
        cfg = load_run_config(preset, {**OVERRIDES, "controller.name": ctrl, "plant.initial_tip_m": tip})
        res = run(cfg, record_dir=None, telemetry=None, stalls=StallSpec(**STALLS))
        out[f"{preset}/{ctrl}"] = res.ticks
        out[f"{preset}/{ctrl}/names"] = np.array(res.names)
    return out


@pytest.mark.skipif(not jit.ENABLED, reason=f"no compiled kernels here ({jit.REASON})")
def test_compiled_and_python_kernels_give_the_same_record(tmp_path):
    """Closed loop with hysteresis, the paper's faults, an 88 mm start and host
    stalls (overrun recovery): every signal column equal to the last bit."""
    path = tmp_path / "python.npz"
    env = {**os.environ, "RTCTL_JIT": "0"}
    code = _CHILD % {"over": OVERRIDES, "stalls": STALLS, "cases": CASES}
    subprocess.run([sys.executable, "-c", code, str(path)], check=True, env=env, timeout=300)
    py = np.load(path)
    compiled = _compiled_runs()
    assert set(py.files) == set(compiled)
    for name, ticks in compiled.items():
        if name.endswith("/names"):
            continue
        names = [str(c) for c in compiled[name + "/names"]]
        assert names == [str(c) for c in py[name + "/names"]] and set(COLUMNS) <= set(names), name
        signals = [j for j, c in enumerate(names) if c not in WALL]
        a, b = ticks[:, signals], py[name][:, signals]
        assert a.shape == b.shape and a.shape[0] > 1500, name   # 2001 grid points less the stalls
        assert not np.isnan(a[:, names.index("tau")]).any(), name
        diff = [names[signals[j]] for j in range(a.shape[1])
                if not np.array_equal(a[:, j], b[:, j], equal_nan=True)]
        assert not diff, f"{name}: columns differ between compiled and Python kernels: {diff}"


@pytest.mark.skipif(not jit.ENABLED, reason=f"no compiled kernels here ({jit.REASON})")
def test_the_loop_never_compiles():
    """The loop's kernels are compiled (or loaded from the cache) at import, for
    one declared signature, so the first tick of a real-time run does not stall
    for a compile — and no input type makes a later tick do it."""
    from rtctl.actuation.hysteresis import advance_input_domain
    from rtctl.control.hiftc_kernel import hiftc_step
    from sim_backend.integrators import zoh_period

    kernels = (hiftc_step, advance_input_domain, zoh_period)
    import rtctl.loop.control_loop as loop_mod

    seen = {}
    real_run = loop_mod.ControlLoop.run

    def run_and_look(self):
        seen["before"] = [len(k.signatures) for k in kernels]
        out = real_run(self)
        seen["after"] = [len(k.signatures) for k in kernels]
        return out

    loop_mod.ControlLoop.run = run_and_look
    try:
        cfg = load_run_config("paper-sim", {**OVERRIDES, "run.duration_s": 0.5})
        run(cfg, record_dir=None, telemetry=None)
    finally:
        loop_mod.ControlLoop.run = real_run
    assert all(n >= 1 for n in seen["before"]), seen
    assert seen["after"] == seen["before"], f"a kernel was compiled inside the loop: {seen}"


def test_buffer_type_follows_the_mode():
    b = jit.buffer([1, 2.5])
    assert list(b) == [1.0, 2.5]
    assert isinstance(b, np.ndarray) == jit.ENABLED
    assert jit.describe().startswith("compiled" if jit.ENABLED else "Python")


def test_rtctl_jit_0_turns_compilation_off():
    code = "from rtctl.core import jit; print(jit.ENABLED, jit.REASON)"
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, "RTCTL_JIT": "0"},
                         capture_output=True, text=True, check=True).stdout
    assert out.startswith("False disabled by RTCTL_JIT=0")


@pytest.mark.skipif(not jit.ENABLED, reason=f"no compiled kernels here ({jit.REASON})")
def test_odd_input_types_are_converted_not_compiled():
    """An int or numpy scalar from a driver is converted to the declared float64;
    a type that cannot be converted is a TypeError (the loop stops safely on it)."""
    from rtctl.control.hiftc import HIFTC
    from rtctl.control.hiftc_kernel import hiftc_step
    from rtctl.core.state import State

    c = HIFTC()
    v = c.step(State(theta=0.1, theta_dot=0.0, theta_d=0.26, z_tip=0.0), 0.5, 0.001)
    c.reset()
    w = c.step(State(theta=np.float64(0.1), theta_dot=0, theta_d=0.26, z_tip=np.float32(0.0)), 0.5, 0.001)
    assert v == w
    assert len(hiftc_step.signatures) == 1
    with pytest.raises(TypeError):
        c.step(State(theta="0.1"), 0.5, 0.001)


@pytest.mark.skipif(not jit.ENABLED, reason=f"no compiled kernels here ({jit.REASON})")
def test_a_kernel_numba_cannot_compile_runs_as_python():
    before = list(jit.FALLBACKS)
    with pytest.warns(RuntimeWarning, match="runs as Python"):
        @jit.kernel("float64(float64)")
        def needs_objects(x):
            return float(len(type(x).__name__))   # type objects: not nopython
    try:
        assert needs_objects(2.0) == 5.0 and not hasattr(needs_objects, "signatures")
        assert "needs_objects runs as Python" in jit.describe()
    finally:
        jit.FALLBACKS[:] = before
