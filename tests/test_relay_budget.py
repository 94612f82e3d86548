"""The relay budget ``communication.relay_max`` (docs/method.md §7.8, "Relay budget").

A message relays at most ``relay_max`` entries: a window of that length rotating over the eligible
ones (heard, not older than relay_age, within relay_radius; by id), starting at position
``((t + own id) · relay_max) mod m``. Checked against that rule written here, on the numpy path,
the compiled sweep, and whole runs (batched and agent by agent, bit for bit).
"""
from __future__ import annotations

import numpy as np
import pytest

from setsynth.runtime import kernels, kernels_pass, simulate
from setsynth.runtime.knowledge import PAD, relay_select

RADIUS, AGE = 6.0, 4


def _table(rng, n, K, t):
    """n tables of K columns in shuffled id order: about two thirds eligible."""
    uid = np.stack([rng.permutation(K) + 100 for _ in range(n)])
    C = rng.uniform(-5, 5, (n, K, 2))
    C[:, ::7] = PAD                                     # far: never within the radius
    ts = rng.integers(t - 2 * AGE, t, (n, K))
    ts[:, ::5] = -1                                     # never heard
    return uid, C, ts


def _rule(t, r, uid, C, ts, own, rmax):
    """The window of docs §7.8 on one table: the ids relayed."""
    ok = (ts >= max(t - AGE, 0)) & (np.linalg.norm(C - r, axis=1) <= RADIUS) & (ts >= 0)
    ids = np.sort(uid[ok])
    m = len(ids)
    if m <= rmax:
        return ids.tolist(), m
    start = ((t + own) * rmax) % m
    return sorted(ids[(start + np.arange(rmax)) % m].tolist()), m


@pytest.mark.parametrize("rmax", [1, 3, 7, 16, 200])
def test_relay_select_takes_a_window_of_relay_max_entries(rmax):
    rng = np.random.default_rng(rmax)
    n, K, t = 5, 100, 30
    uid, C, ts = _table(rng, n, K, t)
    R = rng.uniform(-1, 1, (n, 2))
    own = np.array([3, 4, 5, 40, 41])
    A, c = relay_select(t, R, C, ts, RADIUS, AGE, uid=uid, own=own, rmax=rmax)
    windows = 0
    for k in range(n):
        got = uid[k, c[A == k]].tolist()
        want, m = _rule(t, R[k], uid[k], C[k], ts[k], own[k], rmax)
        assert got == want and len(got) == min(m, rmax)
        windows += m > rmax
    assert windows == (n if rmax <= 16 else 0)          # the window in use (or a budget above every m)


def test_consecutive_relayers_cover_relay_max_times_their_number():
    """The stagger with any budget: 4 relayers with one table, budget 5, relay 20 distinct entries."""
    rng = np.random.default_rng(2)
    uid, C, ts = _table(rng, 1, 80, 30)
    C[:] = rng.uniform(-1, 1, C.shape)
    ts[:] = 29
    tab = [np.repeat(x, 4, axis=0) for x in (uid, C, ts)]
    A, c = relay_select(30, np.zeros((4, 2)), tab[1], tab[2], RADIUS, AGE, uid=tab[0], own=np.arange(4) + 9,
                        rmax=5)
    got = [set(tab[0][k, c[A == k]].tolist()) for k in range(4)]
    assert all(len(g) == 5 for g in got) and len(set().union(*got)) == 20


@pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast')")
@pytest.mark.parametrize("rmax", [1, 5, 16, 33])
def test_the_compiled_sweep_takes_the_same_window(rmax, monkeypatch):
    rng = np.random.default_rng(50 + rmax)
    n, K, t = 6, 90, 40
    uid, C, ts = _table(rng, n, K, t)
    R = rng.uniform(-1, 1, (n, 2))
    own = rng.integers(0, 500, n)
    monkeypatch.setattr(kernels_pass, "use", lambda cells: False)
    A0, c0 = relay_select(t, R, C, ts, RADIUS, AGE, uid=uid, own=own, rmax=rmax)
    monkeypatch.setattr(kernels_pass, "use", lambda cells: True)
    A1, c1 = relay_select(t, R, C, ts, RADIUS, AGE, uid=uid, own=own, rmax=rmax)
    assert np.array_equal(A0, A1) and np.array_equal(c0, c1)
    assert np.bincount(A0, minlength=n).max() == min(rmax, 90)


@pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast')")
def test_a_budget_beyond_any_table_is_no_window_on_either_path(monkeypatch):
    """A budget above the row's columns selects every eligible entry, on the compiled sweep too
    (its output sizes n · rmax would wrap around int64 for a budget near 2⁶²: clamped to K)."""
    rng = np.random.default_rng(8)
    uid, C, ts = _table(rng, 4, 40, 30)
    R = rng.uniform(-1, 1, (4, 2))
    want = [relay_select(30, R, C, ts, RADIUS, AGE, uid=uid, own=np.arange(4), rmax=r) for r in (40, 2 ** 62)]
    monkeypatch.setattr(kernels_pass, "use", lambda cells: True)
    for r in (40, 2 ** 62):
        A, c = relay_select(30, R, C, ts, RADIUS, AGE, uid=uid, own=np.arange(4), rmax=r)
        assert all(np.array_equal(A, w[0]) and np.array_equal(c, w[1]) for w in want)


def test_the_plain_python_relay_sweep_counts_every_eligible_entry():
    """The kernel's plain-Python form (``Kernel.py``, the reference for tiny data) gives the numpy
    selection: its bit set of the eligible must not lose places 8–31 of a word (a uint8 flag
    shifted under NumPy 2's promotion rules did)."""
    rng = np.random.default_rng(12)
    uid, C, ts = _table(rng, 3, 70, 30)
    C[:] = rng.uniform(-1, 1, C.shape)
    ts[:] = 29
    R = np.zeros((3, 2))
    own = np.array([0, 5, 11])
    n, K = ts.shape
    perm, pc = kernels_pass.Order().arrays(n, K)
    *_, c, roff, _ = kernels_pass._after_select.py(
        30, R, C, ts, ts, C, ts, ts, uid, np.full(n, K), perm, pc, np.zeros((n, K), bool), np.zeros(n + 1, np.int64),
        np.zeros((1, 2)), 0.0, 0.0, RADIUS, 30 - AGE, 16, False, True, own)
    A, c0 = relay_select(30, R, C, ts, RADIUS, AGE, uid=uid, own=own, rmax=16)
    assert np.array_equal(np.diff(roff), np.bincount(A, minlength=n)) and np.array_equal(c, c0)


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    """30 UAVs in levels of 10 flying in the open: wider than the communication radius."""
    from setsynth.generate import grid_scenario
    from setsynth.pipeline import build
    d = tmp_path_factory.mktemp("wide")
    out = {}
    for budget in (3, 16):
        p = d / f"w{budget}.yaml"
        p.write_text(grid_scenario(30, 10, corridor=False, steps=25, relay_max=budget))
        out[budget] = build(p, d / f"w{budget}.h5", progress=None)
    return out


def test_a_mission_honours_its_relay_budget_on_both_paths(wide, monkeypatch):
    """relay_max reaches every message (batched — compiled sweep and numpy passes — and agent by agent,
    the same bits), and it matters."""
    from test_scale import _same

    from setsynth.runtime import messages
    sizes = []
    init = messages.Message.__init__

    def spy(self, *a, **k):
        init(self, *a, **k)
        rel = getattr(self, "relay", None)
        blk = getattr(rel, "M", None) if rel is not None else None
        if blk is not None:
            sizes.append(len(blk))

    fams = wide[3]
    assert fams.scenario.relay_max == 3
    a = simulate(fams.scenario, fams, batched=True)
    monkeypatch.setattr(messages.Message, "__init__", spy)
    b = simulate(fams.scenario, fams, batched=False)
    monkeypatch.undo()
    _same(a, b)
    monkeypatch.setattr(kernels_pass, "use", lambda cells: False)      # the numpy passes, batched
    _same(a, simulate(fams.scenario, fams, batched=True))
    monkeypatch.undo()
    assert sizes and max(sizes) == 3
    c = simulate(wide[16].scenario, wide[16], batched=True)
    # fewer relays: older entries, hence other certified bounds (the /safety rows' ages and bounds)
    assert a.safety.shape != c.safety.shape or not np.array_equal(a.safety, c.safety)
