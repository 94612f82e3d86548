"""Round 12's shortcuts in the loop's modules against the code they replace, kept here as oracles:
``metrics.realised_distances`` (the /safety slack's distances by flat 1-D gathers) and
``assumptions.check_mission``'s vectorised start screen."""
import numpy as np
import pytest

from setsynth.runtime import metrics
from setsynth.runtime.separation import rownorm


def _realised_oracle(X, d, ti, a, b):
    """``compute_metrics``'s distances as they were (ebf4124): two-array fancy indexing."""
    P = X[:, :, :d]
    return rownorm(P[ti, a] - P[ti, b])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("d,n", [(2, 4), (3, 6)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_realised_distances_bits(d, n, dtype):
    rng = np.random.default_rng(d * 10 + n)
    T, L, k = 7, 13, 500
    X = rng.normal(scale=50.0, size=(T, L, n)).astype(dtype)
    X[2, 3, :d] = X[2, 4, :d]                      # a zero distance
    X[3, 5, 0] = np.nan                            # a NaN and an infinity propagate
    X[4, 6, 1] = np.inf
    X[5, 7, :d] = X[5, 8, :d] + np.finfo(float).eps     # tiny differences
    X[6, 0, :d] = 1e200                            # overflow to inf in the square
    ti = rng.integers(0, T, k)
    a, b = rng.integers(0, L, k), rng.integers(0, L, k)
    ti[:5], a[:5], b[:5] = [2, 3, 4, 5, 6], [3, 5, 6, 7, 0], [4, 1, 2, 8, 1]
    new = metrics.realised_distances(X, d, ti, a, b)
    old = _realised_oracle(X, d, ti, a, b)
    assert new.dtype == old.dtype and new.shape == old.shape
    assert new.tobytes() == old.tobytes()
    # a non-contiguous state array (a view) and int32 indices (the /safety columns' type)
    Xv = np.concatenate([X, X], axis=1)[:, ::2]
    assert metrics.realised_distances(Xv, d, ti.astype(np.int32), a.astype(np.int32), b).tobytes() == \
        _realised_oracle(Xv, d, ti, a, b).tobytes()


def test_realised_distances_empty():
    X = np.zeros((3, 4, 4))
    z = np.zeros(0, np.int64)
    assert metrics.realised_distances(X, 2, z, z, z).shape == (0,)


def _suspect_oracle(sc, team, ids, lo, hi, ob_box):
    """The UAVs on which ``check_mission``'s per-UAV start body (ebf4124) does anything but
    ``continue``: not at rest, the hold set leaving the arena, or a candidate obstacle."""
    from setsynth.runtime.assumptions import may_overlap
    d = sc.model.dim
    out = []
    for u in ids:
        s = np.asarray(sc.team.start[u], float)
        if len(s) > d and np.any(s[d:] != 0):
            out.append(u)
            continue
        sh = team.kind(u).shape if hasattr(team, "kind") else team.shape
        H = s[:d] + sh.V
        if np.any(H < lo - 1e-12) or np.any(H > hi + 1e-12):
            out.append(u)
            continue
        hlo, hhi = H.min(axis=0), H.max(axis=0)
        if [k for k, (olo, ohi) in enumerate(ob_box) if may_overlap(hlo, hhi, olo, ohi)]:
            out.append(u)
    return out


def _fake_mission(rng, d, L, hetero):
    from types import SimpleNamespace as NS

    from setsynth.runtime.assumptions import OVERLAP
    n = 2 * d
    lo, hi = np.zeros(d), np.full(d, 100.0)
    V1 = rng.uniform(-0.6, 0.6, size=(6, d))
    V2 = rng.uniform(-1.1, 1.1, size=(5, d))
    start = {}
    for u in range(1, L + 1):
        p = rng.uniform(0, 100, d)
        start[u] = p if u % 3 else np.concatenate([p, np.zeros(d)])
    ob_box = [(np.full(d, 40.0), np.full(d, 60.0)), (np.full(d, 10.0), np.array([20.0] * (d - 1) + [12.0]))]
    start[2] = np.concatenate([start[2], [0.0] * (d - 1) + [1e-300]])      # moving, barely
    start[4] = np.concatenate([start[4], [np.nan] * d])                      # a NaN velocity
    start[5] = np.full(d, np.nan)                                            # a NaN position
    start[7] = -V1.min(axis=0) - 1e-12                                      # at the arena's edge
    start[8] = hi - V1.max(axis=0) + 2e-12                                   # just past it
    start[10] = np.full(d, 40.0) - V1.max(axis=0) + 2 * OVERLAP             # at the slab test's edge
    start[11] = np.full(d, 40.0) - V1.max(axis=0) + 2 * OVERLAP + 1e-9      # overlapping it
    start[13] = np.array([1.0] * d + [0.0] * (d - 1))                       # another length: a suspect
    sh1, sh2 = NS(V=V1), NS(V=V2)
    if hetero:
        kinds = {u: NS(shape=sh2 if u % 2 else sh1) for u in start}
        team = NS(kind=lambda u: kinds[u], shape=sh1)
    else:
        team = NS(shape=sh1)
    sc = NS(model=NS(dim=d, n=n), team=NS(start=start))
    return sc, team, sorted(start), lo, hi, ob_box


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("hetero", [False, True])
def test_start_suspects_are_the_oracles(d, hetero):
    from setsynth.runtime.assumptions import _start_suspects
    rng = np.random.default_rng(d + 7 * hetero)
    sc, team, ids, lo, hi, ob_box = _fake_mission(rng, d, 300, hetero)
    want = _suspect_oracle(sc, team, [u for u in ids if u != 13], lo, hi, ob_box)
    got = _start_suspects(sc, team, ids, lo, hi, ob_box)
    assert [u for u in got if u != 13] == want and 13 in got
    assert {2, 4, 8, 11} <= set(want) and 5 not in want and len(want) < len(ids) // 2   # (NaN: no test fires)


def test_check_mission_same_first_error(reference):
    """A whole mission with two bad starts: the first one (in id order) is the one reported."""
    from setsynth.errors import ScenarioError
    from setsynth.runtime.assumptions import check_mission
    from setsynth.runtime.families import load_runtime_families, load_runtime_types
    from setsynth.runtime.team import Team
    fams = reference
    sc = fams.scenario
    corridors, grid, _ = load_runtime_families(fams.path, sc)
    team = Team(sc, corridors, grid, load_runtime_types(fams.path, sc))
    check_mission(sc, team)
    ids = sorted(sc.team.start)
    keep = {u: sc.team.start[u] for u in ids}
    try:
        sc.team.start[ids[3]] = np.array([sc.constraints.arena_upper[0] + 5.0, keep[ids[3]][1]])
        sc.team.start[ids[1]] = np.concatenate([keep[ids[1]][:2], [0.1, 0.0]])
        with pytest.raises(ScenarioError, match=f"UAV {ids[1]} must start at rest"):
            check_mission(sc, team)
        sc.team.start[ids[1]] = keep[ids[1]]
        with pytest.raises(ScenarioError, match=f"UAV {ids[3]}'s hold set around its start leaves the arena"):
            check_mission(sc, team)
    finally:
        sc.team.start.update(keep)


class _OracleLog:
    """The simulator's ``snapshot`` as it was (ebf4124): every list converted, every row."""

    def __init__(self, ilog, lat, head):
        self.ilog, self.lat, self.head = ilog, lat, head

    def row(self, row, agents, ncor):
        from setsynth.runtime.messages import MODES
        mds = [a.modes for a in agents]
        self.ilog[row] = [(MODES[md.mode], md.j if md.mode == "platoon" else -1, md.level, md.chain, md.corridor,
                           md.pre or 0) for md in mds]
        self.lat[row] = [md.lateral for md in mds]
        self.head[row] = [md.heading for md in mds]
        return all(len(a.modes.crossed) == ncor for a in agents)


def _ro(*v):
    a = np.array(v, float)
    a.setflags(write=False)
    return a


def test_mode_log_rows_against_the_oracle():
    from types import SimpleNamespace as NS

    from setsynth.runtime.simulator import ModeLog
    rng = np.random.default_rng(3)
    L, T, d = 9, 12, 2
    h0 = _ro(0.0, 1.0)
    agents = [NS(modes=NS(mode="grid", j=-1, level=2 + k // 3, chain=0, corridor=-1, pre=k or None,
                          lateral=float(k % 3) - 1.0, heading=h0, crossed=set())) for k in range(L)]
    logs = []
    for cls in (ModeLog, _OracleLog):
        logs.append((np.zeros((T, L, 6), np.int64), np.zeros((T, L)), np.zeros((T, L, d)), cls))
    rows = [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11]               # (row 4 skipped: the next row in full)
    outs = {0: [], 1: []}
    for r in rows:
        m = agents[r % L].modes
        if r == 2:
            m.mode, m.j, m.corridor, m.chain, m.level = "platoon", 3, 0, 2, 0    # a change of one agent
        if r == 3:
            m.heading = _ro(*m.heading)                                          # equal values, a new object
        if r == 5:
            m.heading = _ro(*rng.normal(size=d))
            m.lateral = -0.0                                                     # −0.0 and 0.0 told apart
        if r == 6:
            agents[0].modes.lateral = 0.0 if agents[0].modes.lateral else -0.0
            agents[1].modes.lateral = float("nan")
        if r == 7:
            m.pre = None
            m.level = True                                                       # a bool converts as 1
        if r == 9:
            for a in agents:
                a.modes.crossed = {0}
        if r == 10:
            agents[2].modes.crossed = set()
        for i, (il, la, he, cls) in enumerate(logs):
            if r == 0:
                logs[i] = (il, la, he, cls(il, la, he))
            outs[i].append(logs[i][3].row(r, agents, 1))
    assert outs[0] == outs[1] and outs[0][-3:] == [True, False, False]
    for new, old in zip(logs[0][:3], logs[1][:3]):
        assert new.tobytes() == old.tobytes()
    assert np.any(logs[0][0][1] != logs[0][0][3]) and np.signbit(logs[0][1][5, 5 % L])


def test_mode_log_whole_run(reference, monkeypatch):
    """The reference mission with the oracle log: every logged array the same bits."""
    from setsynth.runtime import simulator
    fams = reference
    new = simulator.simulate(fams.scenario, fams, seed=0, steps=250)
    monkeypatch.setattr(simulator, "ModeLog", _OracleLog)
    old = simulator.simulate(fams.scenario, fams, seed=0, steps=250)
    for k in ("state", "reference", "input", "mode", "set_index", "level", "chain", "corridor", "predecessor",
              "lateral", "heading", "action", "safety"):
        a, b = getattr(new, k), getattr(old, k)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), k
    assert new.events == old.events and len(set(new.mode.ravel().tolist())) > 1


def test_run_file_level_one_reads_back_the_same(reference, tmp_path):
    """The run file at gzip level 1 (with shuffle, h5py's chunks): every array reads back bit for
    bit, every compressed dataset is plain gzip (deflate) + shuffle, readable by any HDF5 reader."""
    import h5py

    from setsynth.runtime.runfile import read_run
    from setsynth.runtime.simulator import simulate
    run = simulate(reference.scenario, reference, seed=0, steps=40)
    run.write(tmp_path / "r.h5")
    back = read_run(tmp_path / "r.h5")
    for k, f in (("state", "state"), ("input", "input"), ("mode", "mode"), ("set_index", "set_index"),
                 ("level", "level"), ("chain", "chain_position"), ("reference", "reference"), ("action", "action"),
                 ("predecessor", "predecessor"), ("lateral", "lateral"), ("heading", "heading"),
                 ("safety", "safety")):
        a, b = getattr(run, k), back[f]
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), k
    with h5py.File(tmp_path / "r.h5") as f:
        for name in ("uav/state", "uav/input", "uav/heading", "safety"):
            ds = f[name]
            assert ds.compression == "gzip" and ds.compression_opts == 1 and ds.shuffle, name


def _send_oracle(self, t, P, outbox, pairs=None):
    """``Network.send``'s general path as it was (ebf4124): int64 keys, faults drawn when asked for."""
    from setsynth.runtime.network import _boxed
    L = len(self.ids)
    key = self.keys(P, pairs)
    n = len(key)
    keep = ~(self.rng.random(n) < self.drop) if self.drop > 0 else None
    lag = self.rng.integers(0, self.delay + 1, n) if self.delay > 0 else None
    if keep is not None:
        key = key[keep]
        lag = lag[keep] if lag is not None else None
    self.sent[t] = _boxed(outbox)
    groups = [(0, key)] if lag is None else [(k, key[lag == k]) for k in range(self.delay + 1)]
    for k, kk in groups:
        if not len(kk):
            continue
        if keep is None and lag is None:
            r, s = np.divmod(kk, L)
        else:
            r, s = np.divmod(np.sort((kk % L) * L + kk // L), L)
        self.pending.setdefault(t + 1 + k, []).append((t, s, r))


def _same_queue(a, b):
    assert sorted(a.pending) == sorted(b.pending)
    for due in a.pending:
        assert len(a.pending[due]) == len(b.pending[due])
        for (ta, sa, ra), (tb, sb, rb) in zip(a.pending[due], b.pending[due]):
            assert ta == tb and sa.dtype == sb.dtype == np.int64 and ra.dtype == rb.dtype == np.int64
            assert sa.tobytes() == sb.tobytes() and ra.tobytes() == rb.tobytes()
    assert a.rng.bit_generator.state == b.rng.bit_generator.state


@pytest.mark.parametrize("drop,delay", [(0.0, 0), (0.3, 0), (0.0, 2), (0.25, 3)])
@pytest.mark.parametrize("L", [17, 60])
def test_send_int32_keys_as_int64(L, drop, delay):
    from setsynth.runtime.network import Network
    rng = np.random.default_rng(L + 100 * delay)
    a = Network(list(range(1, L + 1)), 20.0, drop, delay, np.random.default_rng(5))
    b = Network(list(range(1, L + 1)), 20.0, drop, delay, np.random.default_rng(5))
    for t in range(4):
        P = rng.uniform(0, 60, size=(L, 2 + t % 2))
        P[1] = P[0] + np.array([20.0] + [0.0] * (P.shape[1] - 1))       # exactly at the radius
        out = [("m", t, k) for k in range(L)]
        a.send(t, P, out, pairs=a.near_pairs(P) if t % 2 else None)
        _send_oracle(b, t, P, out)
        _same_queue(a, b)
        assert [m for m in a.sent[t]] == [m for m in b.sent[t]]
        for due in range(t + 1):
            ra, rb = a.due(due), b.due(due)
            assert all(x.tobytes() == y.tobytes() for x, y in zip(ra, rb))


def test_send_keys_past_int32_stay_int64():
    """A team with L * L >= 2**31 (int32 keys would overflow) takes the int64 keys."""
    from setsynth.runtime.network import Network
    L = 46341
    P = np.zeros((L, 2))
    P[:, 0] = np.arange(L) * 10.0
    P[L - 1, 0] = P[L - 2, 0] + 5.0                    # one pair, the largest rows
    a = Network(list(range(L)), 6.0)
    b = Network(list(range(L)), 6.0)
    a.send(0, P, [None] * L)
    _send_oracle(b, 0, P, [None] * L)
    _same_queue(a, b)
    assert a.pending[1][0][1].tolist() == [L - 1, L - 2]
