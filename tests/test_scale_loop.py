"""The simulator loop (issue 9): a run's QP path counts are its own, also with runs in threads."""
from __future__ import annotations

import sys
import threading

import numpy as np

from setsynth.runtime import simulate
from setsynth.runtime.smallqp import counting, qp_counts


def _h(run):
    return (run.state.tobytes(), run.safety.tobytes(), repr(run.events))


def test_qp_paths_are_per_run_with_two_runs_in_threads(reference):
    sc = reference.scenario
    kw = [dict(seed=0, steps=120), dict(seed=1, steps=100, drop=0.1)]
    solo = [simulate(sc, reference, **k) for k in kw]
    assert all(r.protocol["qp_paths"].get("daqp", 0) > 0 for r in solo)
    out = [None, None]
    go = threading.Barrier(2)

    def fly(i):
        go.wait()
        out[i] = simulate(sc, reference, **kw[i])
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)                  # the two runs interleave finely
    try:
        th = [threading.Thread(target=fly, args=(i,)) for i in range(2)]
        for t in th:
            t.start()
        for t in th:
            t.join()
    finally:
        sys.setswitchinterval(old)
    for a, b in zip(solo, out):
        assert b is not None and _h(a) == _h(b)
        assert b.protocol["qp_paths"] == a.protocol["qp_paths"]


def test_counting_blocks_nest_and_stay_in_their_thread():
    from setsynth.runtime.smallqp import solve_qp
    Q, q = np.eye(2), np.array([-1.0, -1.0])
    G, g = np.array([[1.0, 1.0]]), np.array([1.0])
    n0 = sum(qp_counts().values())
    with counting() as outer:
        solve_qp(Q, q, G, g)
        with counting() as inner:
            solve_qp(Q, q, G, g)
            seen = {}
            t = threading.Thread(target=lambda: seen.update(n=sum(_solve_in_own_block().values())))
            t.start()
            t.join()
        solve_qp(Q, q, G, g)
    assert sum(outer.values()) == 3 and sum(inner.values()) == 1 and seen["n"] == 1
    assert sum(qp_counts().values()) - n0 == 4            # the process-wide counter still counts all
    with counting() as a:
        with counting() as b:                             # closed while equal to the outer one
            pass
        solve_qp(Q, q, G, g)
    assert sum(a.values()) == 1 and not b


def _solve_in_own_block():
    from setsynth.runtime.smallqp import solve_qp
    with counting() as c:
        solve_qp(np.eye(2), np.zeros(2), np.array([[1.0, 0.0]]), np.array([1.0]))
    return c
