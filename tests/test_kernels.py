"""The optional compiled kernels (runtime/kernels.py): switch, path record, compiled = Python."""
import subprocess
import sys

import numpy as np
import pytest

from setsynth.runtime import kernels


@kernels.kernel
def _dot_loop(a, b):
    s = 0.0
    for i in range(len(a)):
        s += a[i] * b[i]                 # no fastmath: no contraction into an FMA, the same bits
    return s


def test_disabled_by_environment():
    code = "from setsynth.runtime import kernels; print(kernels.enabled(), kernels.path())"
    out = subprocess.run([sys.executable, "-c", code], env={"SETSYNTH_JIT": "0", "PATH": ""},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "numpy"]


def test_compiled_gives_python_bits():
    if not kernels.enabled():
        pytest.skip("numba not installed (extra 'fast')")
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=1001), rng.normal(size=1001)
    assert _dot_loop(a, b) == _dot_loop.py(a, b)
    assert kernels.path() == "numba"


def test_uncompiled_call_refuses_when_disabled(monkeypatch):
    monkeypatch.setenv("SETSYNTH_JIT", "0")
    k = kernels.kernel(lambda x: x)
    with pytest.raises(RuntimeError, match="numba is not available"):
        k(1)
