"""The simulator: true plants, disturbances, message delivery, logging. Agents only see messages."""
from __future__ import annotations

import gc
import time
from dataclasses import dataclass, field

import numpy as np

from .agent import Agent, StackedRows
from .assumptions import check_mission
from .families import load_runtime_families, load_runtime_types
from .messages import MODES
from .metrics import compute_metrics, formation_ok, tube_box
from .network import Network
from .safety import Evidence
from .team import Team

#: action codes of ``/uav/action``
ACTIONS = {"hold": 0, "governor": 1, "dmpc": 2, "drhc": 3}


@dataclass
class RunResult:
    """Logged arrays (rows: time, UAV) and metrics recomputed from them."""

    scenario: object
    seed: int
    time: np.ndarray
    state: np.ndarray           # (T, L, n)
    input: np.ndarray           # (T-1, L, m)
    mode: np.ndarray            # (T, L) int8
    set_index: np.ndarray       # (T, L) int16
    level: np.ndarray           # (T, L) int8
    chain: np.ndarray           # (T, L) int8
    corridor: np.ndarray        # (T, L) int8, −1 outside approach/platoon
    events: list                # (t_seconds, uav, kind, corridor name)
    solve_times: np.ndarray     # (T-1, L) seconds
    families_sha256: str = ""
    reference: np.ndarray | None = None    # (T, L, d) r(t−1) at row t: p(t) ∈ r + P Ξ_0 (row 0: the starts)
    action: np.ndarray | None = None       # (T-1, L) int8, codes ACTIONS
    predecessor: np.ndarray | None = None  # (T, L) int16, grid predecessor id (0: none)
    lateral: np.ndarray | None = None      # (T, L) float32, grid lateral slot coordinate (topology.py)
    heading: np.ndarray | None = None      # (T, L, d) the frame of the UAV's grid slot
    safety: np.ndarray | None = None       # /safety table (safety.DTYPE)
    protocol: dict = field(default_factory=dict)   # δ, σ, spacing used, max_delay, …
    metrics: dict = field(default_factory=dict)
    disturbance: str = "uniform"
    drop: float = 0.0
    delay: int = 0

    @property
    def ok(self) -> bool:
        return bool(self.metrics.get("safe") and self.metrics.get("complete"))

    def write(self, path):
        from .runfile import write_run
        write_run(path, self)


DISTURBANCES = ("uniform", "vertex", "worst")


def disturbances(rng, kind, steps, L, box):
    """d(t) for every UAV: uniform in the box, or a random vertex of it every step ("worst" is
    chosen online from the states, see :func:`worst_disturbance`; this returns zeros for it)."""
    if kind == "uniform":
        return rng.uniform(-box, box, size=(steps, L, box.size))
    if kind == "vertex":
        return rng.choice([-1.0, 1.0], size=(steps, L, box.size)) * box
    if kind == "worst":
        return np.zeros((steps, L, box.size))
    raise ValueError(f"unknown disturbance kind {kind!r} ({', '.join(DISTURBANCES)})")


def worst_disturbance(x, sc):
    """A cheap adversary, one step ahead: every UAV gets the vertex of D that pushes its next
    position towards its nearest other UAV (shrinking the minimum pairwise distance)."""
    d = sc.model.dim
    P = x[:, :d]
    PBd = sc.disturbance.Bd[:d]
    D = np.zeros((len(x), len(sc.disturbance.box)))
    for k in range(len(x)):
        dist = np.linalg.norm(P - P[k], axis=1)
        dist[k] = np.inf
        w = P[int(np.argmin(dist))] - P[k]
        D[k] = np.sign(PBd.T @ w) * sc.disturbance.box
    return D


def simulate(scenario, families, *, seed: int | None = None, steps: int | None = None,
             disturbance: str = "uniform", drop: float = 0.0, delay: int = 0, progress=None,
             order=None, safety_log: bool = True, batched: bool = True) -> RunResult:
    """Fly the mission. ``families`` is a families file path (or a Families from ``setsynth.build``).

    All agents act at the same time: at step t each one sees only messages sent at t−1 or before
    (the :class:`~.network.Network`), so ``order`` — the order in which the simulator calls the
    agents, default by id — changes nothing (a test shuffles it). ``delay`` K draws per-delivery
    delays of up to K extra steps, ``drop`` loses each delivery with that probability; a ``delay``
    above the scenario's ``communication.max_delay`` is outside the guarantee (reported in
    ``protocol["within_guarantee"]``).

    ``batched`` (default) selects the batched path: the inbox merge of every agent is done in one
    vectorised pass on team-wide tables (:mod:`~.batch`) before the agents step, and (homogeneous
    teams) so are every agent's rows (C) before the step and its evidence and relay block after
    it; ``batched=False`` has every agent do all of it in its own step. The two give bit-identical
    runs (a test compares states, references, /safety rows and events).
    """
    if not 0.0 <= drop < 1.0:
        raise ValueError(f"drop must be in [0, 1), got {drop}")
    if delay < 0:
        raise ValueError(f"delay must be >= 0, got {delay}")
    from .smallqp import counting
    with counting() as qpc:          # this run's QP solves by path (this thread's only: docs §7.8)
        return _simulate(scenario, families, seed, steps, disturbance, drop, delay, progress, order, safety_log,
                         batched, qpc)


def _simulate(scenario, families, seed, steps, disturbance, drop, delay, progress, order, safety_log, batched,
              qpc) -> RunResult:
    """:func:`simulate`'s run; ``qpc`` counts its QP solves (``smallqp.counting``)."""
    sc = scenario
    if sc.team is None:
        from setsynth.errors import ScenarioError
        raise ScenarioError("a mission needs a team section", file=sc.source, key="team")
    path = getattr(families, "path", families)
    corridors, grid, sha = load_runtime_families(path, sc)
    team = Team(sc, corridors, grid, load_runtime_types(path, sc))
    check_mission(sc, team)
    seed = sc.seed if seed is None else int(seed)
    steps = sc.steps if steps is None else int(steps)
    ids = sorted(sc.team.start)
    L, m, d = len(ids), sc.model.m, sc.model.dim
    x = np.array([np.concatenate([sc.team.start[i], np.zeros(sc.model.n - d)])
                  if len(sc.team.start[i]) == d else sc.team.start[i] for i in ids], float)
    agents = []
    for k, i in enumerate(ids):
        agents.append(Agent(i, team, x[k]))
        if progress and (k == 0 or k % 100 == 99):   # the caller throttles (cli: at most twice a second)
            progress(f"setting up UAV {k + 1}/{L}")
    visit = list(range(L)) if order is None else [ids.index(i) for i in order]
    store, passes = None, None
    if batched:
        from .batch import Step, merge_inboxes
        from .knowledge import Store
        store = Store(ids, np.array([team.starts[i] for i in ids], float))
        for k, a in enumerate(agents):
            a.know.attach(store, k)
        # every table's first explicit ball (docs §7.3, "compact tables"): what step 0's filters can
        # select, made explicit in the set-up (one k-d tree query for the team) rather than in step 0
        store.materialise(np.arange(L), x[:, :d], np.array([a._need.before(0) for a in agents]))
        store.reserve(2 * int(store.cnt.max()) if L else 0)     # room for the UAVs heard of later
        if not team.heterogeneous:       # rows, evidence and relays: team-wide passes (batch.py)
            passes = Step(store, team)
    rng = np.random.default_rng(seed)
    D = disturbances(rng, disturbance, steps, L, sc.disturbance.box)
    net = Network(ids, team.comm, drop, delay, np.random.default_rng([seed, 1]))
    ev = Evidence(ids, team.starts, team.shape, team.comm, enabled=safety_log,
                  pair_shape=team.pair_shape_of if team.heterogeneous else None)
    A, B, Bd = sc.model.A, sc.model.B, sc.disturbance.Bd
    if team.heterogeneous:           # every UAV's own plant and disturbance box (docs §7.7)
        kinds = [team.kind(i).model for i in ids]
        Ak, Bk, Bdk = (np.array([getattr(k, a) for k in kinds]) for a in ("A", "B", "Bd"))
        dbox = np.array([k.d_box for k in kinds])
        D = disturbances(np.random.default_rng(seed), disturbance, steps, L, np.ones(dbox.shape[1])) * dbox
    # the per-step log: preallocated arrays, row t (cut to the rows flown at the end)
    S, U = np.empty((steps + 1, L, sc.model.n)), np.zeros((steps, L, m))
    R, act, st = np.empty((steps + 1, L, d)), np.zeros((steps, L), np.int8), np.zeros((steps, L))
    S[0], R[0] = x, x[:, :d]
    ilog = np.zeros((steps + 1, L, 6), np.int64)      # mode, j, level, chain, corridor, predecessor
    lat, head = np.zeros((steps + 1, L)), np.zeros((steps + 1, L, d))
    events = []
    nlog = [0] * L

    ncor = len(corridors)
    mlog = ModeLog(ilog, lat, head)                 # row(t, ...): True if every agent crossed every corridor
    mlog.row(0, agents, ncor)
    box = tube_box(sc, team.shape.V)
    Rt = R[0].copy()                                 # every agent's r(t−1)
    T1 = 1
    # every object of the set-up (agents, tables, families) lives for the whole run: kept out of the
    # cyclic garbage collector's passes while the loop allocates (gc.freeze; no value changes)
    gc.freeze()
    try:
        for t in range(steps):
            if batched:
                Rr, Sr, TSr = net.due(t)
                merge_inboxes(store, [a.know for a in agents], Rr, Sr, TSr, net.messages(Sr, TSr))
                boxes = {}
            else:
                boxes = net.inboxes(t)
            u = U[t]
            times = st[t]
            out = [None] * L
            clock = time.perf_counter
            if passes is not None:
                pre = passes.before(t, Rt)
                # every agent's (C) and (M) rows stacked at once (a big team: a small one stacks its own)
                stk = StackedRows(pre, Rt, team.delta) if L >= StackedRows.MIN else pre
                for n, k in enumerate(visit):
                    if progress and n % 100 == 0:
                        progress(f"step {t}/{steps}, UAV {n + 1}/{L}")
                    t0 = clock()
                    u[k], out[k] = agents[k].step(x[k], [], stk.of(k))
                    times[k] = clock() - t0
            else:
                for n, k in enumerate(visit):
                    if progress and n % 100 == 0:
                        progress(f"step {t}/{steps}, UAV {n + 1}/{L}")
                    t0 = clock()
                    u[k], out[k] = agents[k].step(x[k], boxes.get(k, []))
                    times[k] = clock() - t0
            # one pass over the agents after their steps: r(t), the records (``last``: the same dicts,
            # which passes.after fills in place), the action codes and the new events
            rl, lasts, codes = [], [], []
            for k, a in enumerate(agents):
                rl.append(a.r)
                rec = a.last
                lasts.append(rec)
                codes.append(ACTIONS[rec["action"]])
                lg = a.log
                if len(lg) > nlog[k]:
                    for e in lg[nlog[k]:]:
                        events.append((e[0] * sc.model.Ts, ids[k], e[1], corridors[e[2]].name if e[2] >= 0 else ""))
                    nlog[k] = len(lg)
            Rt = np.array(rl, float)
            if passes is not None:
                passes.after(t, agents, out, Rt)
            P = x[:, :d]
            pairs = net.near_pairs(P, listed=True)       # one k-d tree query for the network and /safety
            ev.step(t, P, lasts, None if passes is None else passes.evidence,
                    pairs=pairs if ev.radius == net.radius else None)     # (the same radius: team.comm)
            net.send(t, P, out, pairs=pairs)
            if disturbance == "worst":
                D[t] = worst_disturbance(x, sc)
                if team.heterogeneous:
                    D[t] = np.sign(D[t]) * dbox
            if team.heterogeneous:
                x = np.einsum("kij,kj->ki", Ak, x) + np.einsum("kij,kj->ki", Bk, u) + np.einsum("kij,kj->ki", Bdk, D[t])
            else:
                x = x @ A.T + u @ B.T + D[t] @ Bd.T
            S[t + 1], R[t + 1] = x, Rt
            act[t] = codes
            crossed = mlog.row(t + 1, agents, ncor)
            T1 = t + 2
            if progress:                                 # every step: the caller throttles (cli: 0.5 s)
                progress(f"step {t}/{steps}")
            if crossed and \
                    formation_ok(x, ilog[t + 1, :, 2], ilog[t + 1, :, 5], lat[t + 1], head[t + 1], ids, sc,
                                 team.spacing, box):
                break
    finally:
        gc.unfreeze()
    il = ilog[:T1]
    res = RunResult(sc, seed, np.arange(T1) * sc.model.Ts, S[:T1].copy(), U[:T1 - 1].copy(),
                    fit(il[..., 0], np.int8), fit(il[..., 1], np.int16), fit(il[..., 2], np.int8),
                    fit(il[..., 3], np.int8), fit(il[..., 4], np.int8), events, st[:T1 - 1].copy(), sha)
    res.reference = R[:T1].copy()
    res.action = act[:T1 - 1].copy()
    res.predecessor = fit(il[..., 5], np.int16)
    res.lateral = lat[:T1].astype(np.float32)
    res.heading = head[:T1].copy()
    res.safety = ev.table()
    res.disturbance, res.drop, res.delay = disturbance, drop, delay
    res.protocol = {"reference_step": team.delta, "max_delay": team.max_delay, "spacing": team.spacing,
                    "comm_radius": team.comm, "alpha_min": sc.alpha_min,
                    "tube_vertices": team.shape.V, "within_guarantee": bool(delay <= team.max_delay),
                    "delay": int(delay), "drop": float(drop),
                    "alpha_max": sc.alpha_max, "alpha_max_bound": alpha_max_bound(sc),
                    "path": "batched" if batched else "agent",
                    "qp_paths": {k: v for k, v in sorted(qpc.items()) if v > 0}}
    if team.heterogeneous:           # every type's tube and δ, and every UAV's type (docs §7.7)
        res.protocol["types"] = {k.name: {"tube_vertices": k.shape.V, "reference_step": k.delta}
                                 for k in team.kinds.values() if k.name is not None}
        res.protocol["top_tube_vertices"] = team.kinds[None].shape.V
        res.protocol["top_reference_step"] = team.kinds[None].delta
        res.protocol["uav_types"] = [team.type_of(i) or "" for i in ids]
    res.metrics = compute_metrics(res, corridors)
    return res


class ModeLog:
    """The per-step log of the agents' modes: rows of ``ilog`` (T, L, 6) int64 — mode code, j,
    level, chain, corridor, predecessor —, ``lat`` (T, L) and ``head`` (T, L, d).

    :meth:`row` reads every agent's modes in one pass. A row of ``ilog`` starts as a copy of the
    row before when the agents' integer tuples are those of the row before, and only the agents
    whose tuple differs are converted (tuples of equal values convert to the same int64s); a
    heading that is the same (read-only) array object as the row before is copied the same way
    (``modes`` never writes into a heading: a new one is a new array, see ``modes._readonly``).
    ``lat`` is converted in full (a float equality would not tell −0.0 from 0.0). The same rows
    as converting every list (docs/method.md §7.8; ``tests/test_loop_fast12.py``).

    Parameters
    ----------
    ilog : ndarray (T, L, 6) int64
    lat : ndarray (T, L)
    head : ndarray (T, L, d)
    """

    def __init__(self, ilog, lat, head) -> None:
        self.ilog, self.lat, self.head = ilog, lat, head
        self._il: list | None = None     # the last row's integer tuples and heading objects
        self._he: list | None = None
        self._row = -1

    def row(self, row: int, agents, ncor: int) -> bool:
        """Fill row ``row`` from ``agents`` (their ``modes``); True if every agent has crossed
        every one of the ``ncor`` corridors (the end test's first part)."""
        il, la, he = [], [], []
        every = True
        for a in agents:
            md = a.modes
            mode = md.mode
            il.append((MODES[mode], md.j if mode == "platoon" else -1, md.level, md.chain, md.corridor, md.pre or 0))
            la.append(md.lateral)
            he.append(md.heading)
            if every and len(md.crossed) != ncor:
                every = False
        ilog, head = self.ilog, self.head
        prev, prevh = (self._il, self._he) if self._row == row - 1 else (None, None)
        if prev is not None and len(prev) == len(il):
            ks = [k for k, (p, q) in enumerate(zip(il, prev)) if p != q]
            ilog[row] = ilog[row - 1]
            if ks:
                ilog[row, ks] = [il[k] for k in ks]
        else:
            ilog[row] = il
        self.lat[row] = la
        if prevh is not None and len(prevh) == len(he):
            ks = [k for k, (p, q) in enumerate(zip(he, prevh)) if p is not q]
            head[row] = head[row - 1]
            if ks:
                head[row, ks] = [he[k] for k in ks]
        else:
            head[row] = he
        self._il, self._he, self._row = il, he, row
        return every


def fit(a, dtype):
    """``a`` as the run file's integer type ``dtype`` (CONTRACT.md), or as the next wider one when a
    value does not fit (a platoon of more than 127 UAVs has chain positions above int8's range): a
    value is never wrapped (docs/contract-runtime.md).

    Parameters
    ----------
    a : ndarray of int
    dtype : numpy integer type (int8, int16 or int32)
    """
    a = np.asarray(a)
    for t in (dtype, np.int16, np.int32, np.int64):
        if np.dtype(t).itemsize < np.dtype(dtype).itemsize:
            continue
        info = np.iinfo(t)
        if not a.size or (int(a.min()) >= info.min and int(a.max()) <= info.max):
            return a.astype(t)
    return a.astype(np.int64)


def alpha_max_bound(sc) -> float:
    """The largest distance two UAVs of one platoon can have: the largest corridor region diameter
    (both are inside the region while in platoon mode; docs/method.md §7.4)."""
    best = 0.0
    for c in sc.corridors:
        V = np.asarray(c.region, float)
        best = max(best, float(np.max(np.linalg.norm(V[:, None] - V[None], axis=2))))
    return best
