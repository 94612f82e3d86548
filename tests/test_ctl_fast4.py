"""Issue 9, round 5: the controllers' per-call cost made smaller without changing a bit.

The two-variable line walk (``qp._qp2_walk_py``, pure Python) has a compiled form
(``qp._walk_kernel``, numba, no fastmath) that the governor takes once numba is loaded in the
process (``qp._use_kernel``). It must give the Python walk's bits on every problem it answers, and
leave to the Python walk exactly the cases that walk settles otherwise (the full enumeration, a
vertex on more than two lines). Checked here on random problems (those of tests/test_fastqp2.py and
tests/test_qp_scaling.py, plus ties and near-parallel rows) and on every call the governor makes in
the reference mission. The old formula kept here is the Python walk as it stands (unchanged) and
the full enumeration ``qp._qp2_small`` it was proven equal to.
"""
import os

import numpy as np
import pytest

from setsynth.runtime import kernels, qp
from setsynth.runtime.qp import FEAS_TOL, _qp2_small, _qp2_walk, _qp2_walk_py

numba_on = pytest.mark.skipif(os.environ.get("SETSYNTH_JIT", "1") == "0" or not kernels.enabled(),
                              reason="numba not available or disabled")


def _kernel(Q, q, G, g, tol):
    """The compiled walk's raw answer ``(code, x, y)``."""
    a, b, c, ia, ib, ic = qp._qconst(Q)
    q0, q1 = qp._floats2(q)
    return qp._WALK(np.ascontiguousarray(G, float), np.ascontiguousarray(g, float), a, b, c, ia, ib, ic,
                    q0, q1, float(tol))


def _paths_of_py(Q, q, G, g, tol):
    """The Python walk's answer and the path it took (its COUNTS key)."""
    before = qp.COUNTS.copy()
    z = _qp2_walk_py(Q, q, G, g, tol)
    diff = qp.COUNTS - before
    (path,) = list(diff)
    return z, path


def _check_kernel(Q, q, G, g, tol, seen):
    """The kernel against the Python walk on one problem (bit for bit; code 3 only where the Python
    walk leaves its walk: the enumeration or a vertex on more than two lines)."""
    want, path = _paths_of_py(Q, q, G, g, tol)
    code, x, y = _kernel(Q, q, G, g, tol)
    seen[code] += 1
    if code == 3:
        assert path in ("enumeration", "walk")      # "walk": settled by _cheapest_vertex
        if path == "walk":                            # then the vertex had more than two lines
            seen["degenerate"] += 1
        return
    assert path == qp._PATHS[code]
    assert (x, y) == want and np.array([x, y]).tobytes() == np.array(want).tobytes()


def _problems():
    """Random problems: tests/test_fastqp2.py's and tests/test_qp_scaling.py's, with their ties."""
    from test_fastqp2 import problems as p2
    from test_qp_scaling import problems as ps
    for seed in range(3):
        yield from p2(seed)
        yield from ps(seed)


@numba_on
@pytest.mark.parametrize("tol", [FEAS_TOL, 0.0, -1e-9])
def test_kernel_same_bits_as_python_walk(tol):
    from collections import Counter
    seen: Counter = Counter()
    for Q, q, G, g in _problems():
        _check_kernel(Q, q, G, g, tol, seen)
    # every path of the kernel met (a negative tolerance: no vertex nor candidate meets its own row)
    assert seen[0] > 0 and seen[3] > 0
    if tol >= 0:
        assert seen[1] > 100 and seen[2] > 100 and seen["degenerate"] > 0


@numba_on
def test_kernel_ties_and_near_parallel_rows():
    """Ties in the one-row candidates' costs (duplicated rows: the insertion must keep row order),
    rows parallel within the thresholds, a target on a box's diagonal, bounds in [-1, 1] (the
    max(1, |g|) branch)."""
    from collections import Counter
    rng = np.random.default_rng(7)
    seen: Counter = Counter()
    e = np.vstack([np.eye(2), -np.eye(2)])
    for s in range(600):
        m = int(rng.integers(2, 12))
        G = rng.normal(size=(m, 2))
        G /= np.linalg.norm(G, axis=1)[:, None]
        g = rng.uniform(-0.2, 1.5, size=m)
        kind = s % 4
        if kind == 0:                       # the same row three times, and its mirror image
            G, g = np.vstack([G, G[:1], G[:1], G[:1] * [1, -1]]), np.r_[g, g[:1], g[:1], g[:1]]
        elif kind == 1:                     # a row and a copy turned by ~1e-16
            r = G[0] + rng.normal(size=2) * 1e-16
            G, g = np.vstack([G, r, -G[0]]), np.r_[g, g[0], -g[0] + 1e-3]
        elif kind == 2:                     # the motion box, target on the diagonal, exact power-of-two data
            G, g = np.vstack([G, e]), np.r_[g + 3.0, np.full(4, 0.25)]
        else:
            G, g = G * 1e-6, g * 1e-6
        q = np.array([-8.0, -8.0]) if kind == 2 else rng.normal(size=2) * 4
        Q = 2 * np.eye(2) if s % 2 else np.array([[2.0, 0.5], [0.5, 1.0]])
        _check_kernel(Q, q, G, g, FEAS_TOL, seen)
    assert seen[1] > 0 and seen[2] > 0


@numba_on
def test_dispatch_same_as_enumeration(monkeypatch):
    """Through the dispatcher on its compiled path: the enumeration's answer on every problem, and
    the same path counts as the Python walk's."""
    monkeypatch.setattr(qp, "_walked", qp.WALK_BUDGET)
    for Q, q, G, g in _problems():
        before = qp.COUNTS.copy()
        z = _qp2_walk(Q, q, G, g, FEAS_TOL)
        got = qp.COUNTS - before
        want_paths = qp.COUNTS.copy()
        w = _qp2_walk_py(Q, q, G, g, FEAS_TOL)
        assert z == w == _qp2_small(Q, q, G.tolist(), g.tolist(), FEAS_TOL)
        assert got == qp.COUNTS - want_paths


def test_size_rule(monkeypatch):
    """Without a kernel run in the process, the walk stays on Python floats until its budget; with
    ``SETSYNTH_JIT=0`` always."""
    monkeypatch.setattr(kernels, "_USED", False)
    monkeypatch.setattr(qp, "_walked", 0)
    assert not qp._use_kernel() and qp._walked == 1
    monkeypatch.setattr(qp, "_walked", qp.WALK_BUDGET - 2)
    assert not qp._use_kernel()
    assert qp._use_kernel() == kernels.enabled()
    monkeypatch.setenv("SETSYNTH_JIT", "0")
    assert not qp._use_kernel()


@numba_on
def test_kernel_on_the_reference_missions_calls(reference, monkeypatch):
    """Every call of the governor's walk in 120 steps of the reference mission (recorded on the
    Python path), answered by the kernel with the Python walk's bits."""
    from collections import Counter

    from setsynth.runtime import controllers, simulate
    calls = []

    def record(qc, Q, q0, q1, G, g, tol):             # (the governor's entry to the walk, qp._walk2)
        calls.append((Q, np.array([q0, q1]), np.array(G), np.array(g), tol))
        return _qp2_walk_py(Q, (q0, q1), G, g, tol)
    monkeypatch.setattr(controllers, "_walk2", record)
    simulate(reference.scenario, reference, seed=0, steps=120)
    assert len(calls) > 300
    seen: Counter = Counter()
    for c in calls:
        _check_kernel(*c, seen)
    assert seen[1] > 0 and seen[2] > 0


def test_dispatch_rule(monkeypatch):
    """The dispatcher's inlined rule: the Python walk for the first WALK_BUDGET − 1 calls of a process
    without a kernel run, then the kernel (when numba is enabled); at once after a kernel ran."""
    def compiled(*a):
        raise LookupError("kernel called")
    k = kernels.Kernel(compiled)
    k._c = compiled                       # as if compiled: the dispatcher calls it directly
    monkeypatch.setattr(qp, "_WALK", k)
    monkeypatch.setattr(kernels, "_USED", False)
    monkeypatch.setattr(qp, "_walked", 0)
    G, g = np.vstack([np.eye(2), -np.eye(2)]), np.full(4, 1.0)
    q = np.array([-10.0, -6.0])
    assert _qp2_walk(2 * np.eye(2), q, G, g, FEAS_TOL) == (1.0, 1.0) and qp._walked == 1
    monkeypatch.setattr(qp, "_walked", qp.WALK_BUDGET - 2)
    assert _qp2_walk(2 * np.eye(2), q, G, g, FEAS_TOL) == (1.0, 1.0)
    for used, walked in ((False, qp.WALK_BUDGET - 1), (True, 0)):
        monkeypatch.setattr(kernels, "_USED", used)
        monkeypatch.setattr(qp, "_walked", walked)
        if kernels.enabled():
            with pytest.raises(LookupError):
                _qp2_walk(2 * np.eye(2), q, G, g, FEAS_TOL)
        else:
            assert _qp2_walk(2 * np.eye(2), q, G, g, FEAS_TOL) == (1.0, 1.0)
    assert _qp2_walk(2 * np.eye(2), q, G.tolist(), g.tolist(), FEAS_TOL) == (1.0, 1.0)   # lists: Python


@numba_on
def test_kernel_non_finite_and_zero_rows():
    """NaN and infinite bounds, NaN entries, zero rows, a NaN cost: the kernel gives the Python
    walk's bits (or the same exception), or hands the problem over (code 3)."""
    rng = np.random.default_rng(3)
    Q = 2 * np.eye(2)

    def run(f, *a):
        try:
            r = f(*a)
        except (ArithmeticError, ValueError) as e:
            return ("raised", type(e).__name__)
        return ("ok", r if r is None or r == "handed over" else np.array(r).tobytes())

    def kernel(*a):
        code, x, y = _kernel(*a)
        return "handed over" if code == 3 else (x, y)
    answered = 0
    for s in range(1800):
        m = int(rng.integers(2, 10))
        G, g, q = rng.normal(size=(m, 2)), rng.uniform(-0.5, 1, size=m), rng.normal(size=2) * 4
        k = s % 6
        if k == 0:
            g[rng.integers(m)] = np.nan
        elif k == 1:
            G[rng.integers(m), rng.integers(2)] = np.nan
        elif k in (2, 3):
            g[rng.integers(m)] = np.inf if k == 2 else -np.inf
        elif k == 4:
            G[rng.integers(m)] = 0.0
        else:
            q[0] = np.nan
        got = run(kernel, Q, q, G, g, FEAS_TOL)
        if got == ("ok", "handed over"):
            continue
        assert got == run(_qp2_walk_py, Q, q, G, g, FEAS_TOL)
        answered += 1
    assert answered > 1000
