"""The first import on a machine compiles the kernels (~30 s): say so, once,
and only when numba's on-disk cache has nothing for them (issue 13)."""

import subprocess
import sys

import pytest

from rtctl.core import jit

pytestmark = pytest.mark.skipif(not jit.ENABLED, reason="numba not available / RTCTL_JIT=0")

MODULE = '''
from rtctl.core.jit import kernel

@kernel("float64(float64)")
def twice(x):
    return 2.0 * x

@kernel("float64(float64)")
def thrice(x):
    return 3.0 * x

assert twice(1.5) == 3.0 and thrice(1.0) == 3.0
'''


def test_cold_cache_is_announced_once_then_silent(tmp_path):
    (tmp_path / "coldmod.py").write_text(MODULE)
    run = [sys.executable, "-c", "import coldmod"]
    first = subprocess.run(run, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    assert first.stderr.count(jit.COLD_CACHE_NOTE) == 1          # two kernels, one line
    second = subprocess.run(run, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0 and jit.COLD_CACHE_NOTE not in second.stderr

