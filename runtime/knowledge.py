"""What one agent knows of the others: the freshest reference of each, its age, and the topology.

Nothing here is ever assumed fresh. A reference known from step ``t_s`` may have moved by at most
``δ`` per step since (the protocol's motion bound), so at step ``t`` the other's reference lies in
the disk ``B(c, δ (t − t_s))`` — docs/method.md §7, (K).

Layout (issue 9): the table is a structure of arrays and an inbox is merged in one vectorised
freshest-wins pass (:func:`freshest`) — the same result as merging its entries one by one in the
order (sender, step), own entry before the relayed ones. The table is *compact* (:class:`Store`):
it stores only the UAVs the agent heard of or that a filter could select, every other UAV being
*implicit* (its start, never heard of); its logical content is still the dense table of §7.1, and
every query and filter answers from it (docs/method.md §7.3, Proposition "compact tables"; §7.8).
The rows of every agent can live in one team-wide Store (the simulator's batched path); an agent's
table is then a row of it and the batched merge writes all of them at once.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from setsynth.scenario import RELAY_MAX_DEFAULT

from . import kernels, kernels_pass
from .messages import Message, Relay
from .separation import rownorm

#: at most this many relayed entries per message (a rotating window over the eligible ones, so
#: that every eligible entry goes out within ``ceil(n / RELAY_MAX)`` steps): a message's size, and
#: the work of merging an inbox, do not grow with the team (relays are for liveness only, §7)
RELAY_MAX = RELAY_MAX_DEFAULT          # (the scenario's ``communication.relay_max`` default)

_START_CACHE: dict = {}


def _starts_array(starts: dict) -> _Starts:
    """The team's starts (ids (L,), positions (L, d), uid → team row, k-d tree) of a public starts
    dict, computed once per dict and shared by every table built from it."""
    key = id(starts)
    hit = _START_CACHE.get(key)
    if hit is None or hit[0] is not starts:
        ids = np.array(sorted(int(k) for k in starts), dtype=int)
        P = np.array([np.asarray(starts[k], float) for k in ids], float).reshape(len(ids), -1)
        hit = (starts, _Starts(ids, P))
        _START_CACHE.clear()
        _START_CACHE[key] = hit
    return hit[1]


_I64_MIN, _I64_MAX = int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max)


def freshest(key, ts, cur_ts, scratch=None, live=None):
    """Indices of the entries a freshest-wins merge keeps, and their keys.

    Entries are given in merge order. For each key the entry with the largest step wins if that
    step is larger than the table's (``cur_ts[key]``); among equal steps the first (the strict ``>``
    of a sequential merge). Two scatter passes (``np.maximum.at`` of the steps, then
    ``np.minimum.at`` of the entry indices among the newest): no sort.

    Parameters
    ----------
    key : ndarray (E,) int    table cell of each entry (>= 0)
    ts : ndarray (E,) int     step of each entry
    cur_ts : ndarray (K,) int the table's steps, indexed by key
    scratch : (ndarray (K,) int64, ndarray (K,) int64), optional   work arrays indexed by key (any
                              content; only the cells of the entries are written)
    live : ndarray (m,) int, optional   ``flatnonzero(ts > cur_ts[key])`` if already known

    Returns
    -------
    sel : ndarray (k,) int    entry indices, at most one per key, in entry order
    """
    if live is None:
        if not len(key):
            return np.zeros(0, int)
        live = np.flatnonzero(ts > cur_ts[key])       # older entries can never win
    if not len(live):
        return live
    k, s = key[live].astype(np.int64), ts[live].astype(np.int64)    # (ufunc.at's fast path: one dtype)
    mx, win = scratch if scratch is not None else (np.empty(len(cur_ts), np.int64), np.empty(len(cur_ts), np.int64))
    mx[k] = _I64_MIN
    np.maximum.at(mx, k, s)
    top = s == mx[k]                                  # the newest entries of each key
    kt, lt = k[top], live[top]
    win[kt] = _I64_MAX
    np.minimum.at(win, kt, lt)                        # the first of them, in merge order
    return lt[win[kt] == lt]


def ages_of(t: int, ts, fz, out=None) -> np.ndarray:
    """``t − max(t_s, frozen)``, at least 0, elementwise (any shape): the steps a reference may have
    moved in since it was known (docs §7.1: (K)). ``out``: an int64 array of that shape to write to."""
    a = np.maximum(ts, fz, out=out)
    np.subtract(t, a, out=a)
    return np.maximum(a, 0, out=a)


class Work:
    """Scratch arrays of the table's shape (n, K), kept by the batched passes from step to step:
    an (L, L−1) temporary allocated afresh every step costs more in page faults than its arithmetic.
    The values computed in them are those of the same expressions without ``out``."""

    _DTYPES = {"a": np.int64, "f1": np.float64, "f2": np.float64, "keep": bool, "far": bool, "b": bool}

    def __init__(self, shape, only=None):
        """``only``: the names to make now (default all); the others are made on first use (the
        compiled passes need ``keep`` only: an (L, K) table of 10⁶ cells makes 23 MB of them)."""
        self.shape = tuple(shape)
        for name in self._DTYPES if only is None else only:
            getattr(self, name)

    def __getattr__(self, name):
        dt = Work._DTYPES.get(name)
        if dt is None:
            raise AttributeError(name)
        v = np.empty(self.shape, dt)
        v.fill(0)                              # touch every page now (set-up), not in the first step
        setattr(self, name, v)
        return v


def table_dist(C, R, work=None) -> np.ndarray:
    """``rownorm(C − R[:, None])`` (n, K) for tables C (n, K, d) and points R (n, d), the same bits
    (coordinate by coordinate, in index order), in ``work.f1`` when given."""
    R = np.asarray(R, float)
    if work is None:
        return rownorm(C - R[:, None, :])
    s, tmp = work.f1, work.f2
    for i in range(C.shape[-1]):
        np.subtract(C[..., i], R[:, None, i], out=tmp if i else s)
        if i:
            np.multiply(tmp, tmp, out=tmp)
            np.add(s, tmp, out=s)
        else:
            np.multiply(s, s, out=s)
    return np.sqrt(s, out=s)


def _dists(row, r) -> list:
    """:func:`table_dist` of one table row on Python floats (the same bits): ``‖c − r‖`` of every
    centre ``c`` of ``row`` (K,) of d floats, the squares summed coordinate by coordinate in index
    order, then the root (``math.sqrt``, correctly rounded as ``np.sqrt``)."""
    sqrt = math.sqrt
    if len(r) == 2:
        r0, r1 = r
        return [sqrt(x * x + y * y) for x, y in [(c0 - r0, c1 - r1) for c0, c1 in row]]
    if len(r) == 3:
        r0, r1, r2 = r
        return [sqrt(x * x + y * y + z * z) for x, y, z in [(c0 - r0, c1 - r1, c2 - r2) for c0, c1, c2 in row]]
    out = []
    for c in row:
        s = (c[0] - r[0]) * (c[0] - r[0])
        for i in range(1, len(r)):
            x = c[i] - r[i]
            s += x * x
        out.append(sqrt(s))
    return out


def near_mask(t: int, R, C, ts, fz, delta, reach, work=None):
    """Which table entries can constrain a move of n agents this step (the filter of
    :meth:`Knowledge.near`), computed entry by entry (the same bits for one agent or a team).

    Parameters
    ----------
    t : int
    R : ndarray (n, d)        each agent's reference r(t−1)
    C : ndarray (n, K, d)     each agent's table of centres
    ts, fz : ndarray (n, K) int   their steps and hold promises
    delta, reach : float or ndarray broadcastable to (n, K)
    work : Work, optional     scratch arrays; the results are then views of them (valid until the
                              next call with the same ``work``)

    Returns
    -------
    keep : ndarray (n, K) bool    disk ``B(c, δ a)`` within ``reach`` of a point within δ of r
    ages : ndarray (n, K) int
    """
    if work is None:
        a = ages_of(t, ts, fz)
        return table_dist(C, R) - delta * a <= reach + delta, a
    a = ages_of(t, ts, fz, out=work.a)
    dist = table_dist(C, R, work)
    da = np.multiply(a, delta, out=work.f2)
    np.subtract(dist, da, out=dist)
    return np.less_equal(dist, reach + delta, out=work.keep), a


def by_id(A, c, uid):
    """Selected table cells ``(A, c)`` (k,) (in ``np.nonzero`` order) reordered by agent, then by the
    id ``uid[A, c]`` of their UAV: the order of the logical (dense) table, whatever the columns'.

    Parameters
    ----------
    A, c : ndarray (k,) int   agent and column of every cell, sorted by agent
    uid : ndarray (n, K) int  the id of every column (>= 0 where selected)

    Returns
    -------
    A, c : ndarray (k,) int
    """
    if len(A) < 2:
        return A, c
    k = uid[A, c]
    if A[0] == A[-1]:                                  # one agent: by id alone
        if (k[1:] > k[:-1]).all():
            return A, c
        o = np.argsort(k, kind="stable")
        return A[o], c[o]
    top = int(k.max()) + 1
    if top * len(uid) >= 2 ** 62:
        o = np.lexsort((k, A))
    else:
        key = A * top + k
        if (key[1:] > key[:-1]).all():                 # already in order (columns inserted in id order)
            return A, c
        o = np.argsort(key, kind="stable")             # (runs: the columns appended at each insertion)
    return A[o], c[o]


def relay_select(t: int, R, C, ts, radius: float, max_age: int, work=None, dist=None, uid=None, counts=False,
                 own=None, rmax: int = RELAY_MAX, compiled=None):
    """The entries each of n agents relays at step t (the rule of :meth:`Knowledge.relay`): fresh
    (heard, ``s >= 0``, and age <= ``max_age``) and within ``radius`` of its new reference, at most
    ``rmax`` (the scenario's ``communication.relay_max``, default :data:`RELAY_MAX`) —
    when more are eligible, a window of that many that rotates with t over them (by table order),
    starting at position ``((t + id) · rmax) mod m`` (m: the eligible count, id: the relaying
    agent's own id): staggered by the relayer, so that neighbours with the same eligible UAVs relay
    different windows at the same step (docs/method.md §7.8, "relays").

    Parameters
    ----------
    R : ndarray (n, d)        each agent's new reference r(t)
    C : ndarray (n, K, d), ts : ndarray (n, K) int   the agents' tables
    work : Work, optional     scratch arrays
    dist : ndarray (n, K), optional   ``table_dist(C, R)`` if already computed
    uid : ndarray (n, K) int, optional   the id of every column: the eligible entries are then
                              taken by id (the logical table's order), else by column

    counts : bool             also return every agent's number of relayed entries
    own : ndarray (n,) int, optional   each agent's own id (the window's stagger; default 0)
    rmax : int                the window's length: relayed entries per message at most
    compiled : bool, optional  (with ``uid``) take the compiled sweep; default: its size rule
                              :func:`~.kernels_pass.use` (the same selection either way)

    Returns
    -------
    A, c : ndarray (k,) int   agent and table column of every relayed entry, sorted by agent, then
                              by id (``uid`` given) or column
    cnt : ndarray (n,) int    (``counts``) ``bincount(A, minlength=n)``
    """
    # a reference heard (s >= 0), not older than max_age: an entry with s = −1 never wins a merge
    lo = max(t - max_age, 0)
    if compiled is None:
        compiled = uid is not None and kernels_pass.use(ts.size)
    if uid is not None and compiled:                          # the compiled sweep (the same selection;
        n = len(ts)                                           # its packed rows, of placeholders, unused)
        _, _, _, _, _, c, roff, _ = kernels_pass.after_select(
            t, np.asarray(R, float), (uid, C, ts, ts, C, ts, ts), kernels_pass.full_counts(ts.shape),
            np.zeros((1, 1), bool), np.zeros(n + 1, np.int64), np.zeros((1, C.shape[2])), 0.0, 0.0, float(radius),
            lo, int(rmax), False, True, own=own)
        cnt = np.diff(roff)
        A = np.repeat(np.arange(n), cnt)
        return (A, c, cnt) if counts else (A, c)
    if uid is not None and ts.size <= SMALL:              # Python values: the same selection
        Rl = np.asarray(R, float).tolist()
        dl = [_dists(row, r) for row, r in zip(C.tolist(), Rl)] if dist is None else np.asarray(dist).tolist()
        cols = _relay_cols(t, dl, ts.tolist(), uid.tolist(), radius, lo,
                           None if own is None else np.asarray(own, np.int64).tolist(), rmax)
        cnt = np.array([len(x) for x in cols], np.int64)
        A = np.repeat(np.arange(len(cols)), cnt)
        c = np.array([j for x in cols for j in x], np.int64)
        return (A, c, cnt) if counts else (A, c)
    if dist is None:
        dist = table_dist(C, R, work)
    near = dist <= radius if work is None else np.less_equal(dist, radius, out=work.far)
    fresh = ts >= lo if work is None else np.greater_equal(ts, lo, out=work.b)
    A, c = np.nonzero(np.logical_and(near, fresh, out=near))
    if uid is not None:
        A, c = by_id(A, c, uid)
    cnt = np.bincount(A, minlength=len(R))
    m = cnt[A]
    if (m > rmax).any():
        p = np.arange(len(A)) - (np.cumsum(cnt) - cnt)[A]            # position among the agent's eligible
        sh = t if own is None else t + np.asarray(own, np.int64)[A]      # the relayer's stagger
        off = (sh * rmax) % np.maximum(m, 1)
        sel = (m <= rmax) | ((p - off) % np.maximum(m, 1) < rmax)
        A, c = A[sel], c[sel]
        cnt = np.minimum(cnt, rmax)              # (the window: rmax of an agent's m > rmax)
    return (A, c, cnt) if counts else (A, c)


def _relay_cols(t: int, dist, tsl, uidl, radius: float, lo: int, own, rmax: int) -> list:
    """:func:`relay_select`'s rule on Python values (lists (n,) of lists (K,): distances, steps, ids;
    ``own`` (n,) ints or None): every agent's relayed columns, by id — fresh (``ts >= lo``), within
    ``radius``, and when more than ``rmax`` are, the window of ``rmax`` from position
    ``((t + own) rmax) mod m``, cyclically. The same selection as the numpy code."""
    out = []
    for k in range(len(dist)):
        dk, tk, uk = dist[k], tsl[k], uidl[k]
        sel = [(uk[j], j) for j in range(len(dk)) if dk[j] <= radius and tk[j] >= lo]
        if len(sel) > 1:
            sel.sort()                               # by id (distinct in a row): the logical table's order
        m = len(sel)
        if m > rmax:
            o = ((t if own is None else t + own[k]) * rmax) % m
            sel = [sel[p] for p in range(m) if (p - o) % m < rmax]
        out.append([j for _, j in sel])
    return out


#: :func:`relay_select` (with ``uid``, off the compiled path) and :func:`pack_relays` on tables of at
#: most this many cells (n·K) compute on Python values (one agent's table in ``Knowledge.relay``): the
#: same selection and values without numpy's per-call overhead (the size rule of ``batch.SMALL_CELLS``)
SMALL = 32


def pack_relays(uid, C, ts, fz, sa, sb, su, A, c) -> np.ndarray:
    """The packed entries (see :class:`~.messages.Relay`) of table cells ``(A, c)``: (k, 5 + 2d).
    ``uid`` (n, K) is the id of every table column, the other arrays the tables (n, K[, d])."""
    d = C.shape[-1]
    if uid.size <= SMALL:                                  # Python values (float(): numpy's int -> float cast)
        if not len(A):
            return np.empty((0, 5 + 2 * d))
        uidl, Cl, tsl, fzl, sal, sbl, sul = (x.tolist() for x in (uid, C, ts, fz, sa, sb, su))
        return np.array([[float(uidl[k][j]), float(tsl[k][j]), float(fzl[k][j]), float(sul[k][j])] + Cl[k][j]
                         + sal[k][j] + [sbl[k][j]] for k, j in zip(np.asarray(A).tolist(), np.asarray(c).tolist())],
                        float)
    fi = np.asarray(A) * uid.shape[1] + c                  # flat cells (1-D gathers, the same values)
    M = np.empty((len(fi), 5 + 2 * d))
    M[:, 0], M[:, 1], M[:, 2], M[:, 3] = (x.reshape(-1)[fi] for x in (uid, ts, fz, su))
    M[:, 4:4 + d], M[:, 4 + d:4 + 2 * d] = C.reshape(-1, d)[fi], sa.reshape(-1, d)[fi]
    M[:, -1] = sb.reshape(-1)[fi]
    return M


#: the centre of a pad cell (a column past a row's explicit ones): finite, so that no arithmetic on
#: it gives inf or NaN (its square, 1e200, and a sum of three of them are finite), and so far that
#: no filter of §7 selects it (every filter compares a distance to a radius below 1e99)
PAD = 1e100

#: the ball made explicit around an agent is this much wider than the step's need (metres), so that
#: the k-d tree is asked again only when the need has outgrown it: the need grows by at most 2δ a
#: step (the disks by δ, the agent moves by δ), so every ~SLACK / 2δ steps. Any value >= 0 is
#: correct (a wider ball only makes more cells explicit). Measured, grid L = 1000, 100 steps,
#: batched: SLACK 1 / 4 / 12 m took 33.8 / 31.5 / 31.2 s CPU (27 000 / 8 300 / 3 200 tree queries,
#: 626 / 653 / 730 explicit cells per agent at the end); a wider ball costs K where the team is big
SLACK = 4.0


class Need:
    """How far from an agent's r(t−1) the filters of step t can select a UAV with its public start
    (an implicit UAV: ts = fz = su = −1, no message; its disk is ``B(start, δ_j (t + 1))``).

    The filters (docs §7.2, §7.5): the rows' ``‖c − r(t−1)‖ − δ_j a <= reach + δ_j``
    (:func:`near_mask`); after the step, around r(t), the evidence's ``‖c − r(t)‖ <= lim + δ_j a``.
    The relay never selects an implicit UAV (it relays references heard, ``s >= 0``:
    :func:`relay_select`). With ``‖r(t) − r(t−1)‖ <= δ`` (the motion rows (M) or a hold), a ball of
    radius :meth:`before` around r(t−1) contains every start any of them can select.

    Parameters
    ----------
    delta : float        the agent's own δ (its motion bound)
    delta_max : float    the largest δ_j of the others (``delta`` in a homogeneous team)
    reach : float        the rows' reach (σ_max + α_min, the largest pair's)
    evidence : float     the evidence radius without the disk: comm + own tube radius + the largest
                         other's + 1
    """

    def __init__(self, delta, delta_max, reach, evidence):
        self.delta, self.delta_max, self.reach = float(delta), float(max(delta, delta_max)), float(reach)
        self.evidence = float(evidence)

    @classmethod
    def of(cls, team, delta_j=None, radius_j=None) -> Need:
        """For an agent of ``team`` (its view) against the others' ``delta_j``, ``radius_j`` (k,)
        (default: the team's own δ and tube radius, a homogeneous team)."""
        dmax = float(np.max(delta_j)) if delta_j is not None and len(delta_j) else team.delta
        rmax = float(np.max(radius_j)) if radius_j is not None and len(radius_j) else team.shape.radius
        return cls(team.delta, dmax, team.reach, team.comm + team.shape.radius + rmax + 1.0)

    def after(self, t: int) -> float:
        """Around r(t): the evidence's radius for an implicit UAV."""
        return self.evidence + self.delta_max * (t + 1)

    def before(self, t: int) -> float:
        """Around r(t−1): the rows' radius ``reach + δ_max (t + 2)``, and :meth:`after` + δ."""
        return max(self.reach + self.delta_max * (t + 2), self.after(t) + self.delta)


def _widen(need):
    """A radius with a rounding margin (any larger radius is equally correct: it only makes more
    cells explicit): relative 1e-9 and absolute 1e-6 m, far above the rounding of a distance."""
    return need * (1.0 + 1e-9) + 1e-6


#: :meth:`Store.insert` of at least this many cells takes the compiled passes once a kernel has run
#: in the process (numba's start paid; below it the numpy passes' fixed cost is small too)
INSERT_COMPILED = 16


class Store:
    """Compact knowledge tables of n agents over a team of L UAVs (row a: agent a's table).

    A table's *logical* content is the dense one of docs §7.1: one entry per other UAV, sorted by
    id. A row keeps explicitly only the *explicit* UAVs — heard of (by message or relay) or made
    explicit because a filter could select them — in columns in the order made explicit (appended,
    never moved; the filters put what they select in id order, :func:`by_id`), padded to a common
    capacity ``K`` (doubled when a row is full, and L once that is at least L / 2: :meth:`capacity`).
    Every other UAV is *implicit*: its entry is its public start with ``ts = fz = su = −1``, zero
    side promise, no message (what the dense table holds for a UAV never heard of), and it is not
    stored. Pad columns hold those same values with the centre :data:`PAD`, so every filter
    rejects them. ``pos`` maps (agent row, team row) to the column (−1: implicit) for the merge's lookups.

    Invariant (docs §7.3, Proposition "compact tables"): every implicit UAV of row a has its start
    farther than ``mr[a]`` from ``mc[a]`` (the last ball made explicit, :meth:`materialise`), so a
    filter whose selection lies within that ball sees the dense table's entries.

    Parameters
    ----------
    ids : sequence of int (L,)    sorted UAV ids; team row u is ids[u]
    P : ndarray (L, d)            public starts
    owners : sequence of int (n,), optional   the team row of each table's owner (default: the
                                  whole team, table a owned by ids[a]); −1: no owner

    Attributes
    ----------
    C (n, K, d); ts, fz, su, lt, sn (n, K) int; sa (n, K, d); sb (n, K); lm (n, K) object
        centre, its step, hold promise, side promise, latest message's step, latest message,
        events applied (:class:`Knowledge`)
    cu : (n, K) int       team row of every column (L: a pad)
    col_ids : (n, K) int  UAV id of every column (−1: a pad)
    cnt : (n,) int        explicit columns of every row
    pos : (n, L + 1) int32   team row → column (−1: implicit; column L: always −1)
    tsm : (n, L + 1) int32   ``ts`` by team row (−1: implicit; column L: −1; the owner's own:
                             2³¹ − 1), kept by the merges: :func:`~.batch.merge_inboxes` tests
                             every entry against it (one gather from a 4-byte array) and looks the
                             column up for the entries newer than it only. A lower bound of the
                             table's steps is all the merge needs (it tests those entries again
                             against ``ts``)
    """

    FIELDS = ("C", "ts", "fz", "sa", "sb", "su", "lt", "lm", "sn")
    _ALL = FIELDS + ("cu", "col_ids")
    C: np.ndarray
    ts: np.ndarray
    fz: np.ndarray
    sa: np.ndarray
    sb: np.ndarray
    su: np.ndarray
    lt: np.ndarray
    lm: np.ndarray
    sn: np.ndarray
    cu: np.ndarray
    col_ids: np.ndarray

    def __init__(self, ids, P, owners=None, _shared=None):
        ids = np.asarray(ids, int)
        L, d = np.asarray(P).reshape(len(ids), -1).shape
        n = L if owners is None else len(owners)
        if n * (L + 1) >= 2 ** 31:          # merge_inboxes indexes the map (n, L + 1) in int32
            raise ValueError(f"a team of {L} UAVs has {L * (L - 1)} knowledge cells: the batched merge indexes "
                             f"them in int32 (at most 46 340 UAVs); use simulate(batched=False)")
        self.ids, self.L, self.d = ids, L, d
        if _shared is None:
            _shared = _Starts(ids, np.asarray(P, float).reshape(L, d))
        self._sh = _shared
        self.P, self.row_of_uid = _shared.P, _shared.row_of_uid
        self.owner = np.arange(L) if owners is None else np.asarray(owners, np.int64).reshape(-1)
        self.n = n
        self.pos = np.full((n, L + 1), -1, np.int32)
        self.tsm = np.full((n, L + 1), -1, np.int32)       # the steps ts by team row (the merge's test)
        own = self.owner >= 0
        self.tsm[np.flatnonzero(own), self.owner[own]] = np.iinfo(np.int32).max     # (no entry about me wins)
        self.cnt = np.zeros(n, np.int64)
        self.mc, self.mr = np.zeros((n, d)), np.full(n, -np.inf)
        self.K = 0
        self.scratch = None              # freshest's work arrays (n K,), made by the first numpy merge
        self.requeries = 0               # k-d tree queries made (one per agent and re-query)
        self._full = False               # True: every row's ball is the whole plane (mr = inf, mc finite)
        self.bound: list = []            # the Knowledge objects whose arrays are views of a row
        self._rows: list | None = None   # uid -> team row (:meth:`row_list`)
        self._grow(min(8, max(L, 1)))

    @property
    def shape(self) -> tuple:
        """(n, K): the tables' shape."""
        return (self.n, self.K)

    def row_list(self) -> list:
        """``row_of_uid`` as a list of Python ints (made on the first call; the lookup of
        :func:`~.kernels_merge.merge_small`)."""
        if self._rows is None:
            self._rows = self.row_of_uid.tolist()
        return self._rows

    def reserve(self, K: int) -> None:
        """Capacity at least K columns (at most L) now, so that the tables need not grow while
        the agents fly (a growth copies every array)."""
        K = min(int(K), max(self.L, 1))
        if K > self.K:
            self._grow(K)

    def capacity(self, top: int) -> int:
        """The capacity a growth to hold ``top`` columns takes: ``K`` doubled until it holds them,
        and then L (the widest a row can be) if that is at least half of it: a growth copies and
        touches every array (most of its cost is the new memory, measured: docs §7.8), so the tables
        never grow twice between L / 2 and L. Never above L, never more than four times ``top``
        (``top`` <= L)."""
        cap = max(self.L, 1)
        K = max(self.K, 1)
        while K < top:
            K *= 2
        return cap if 2 * K >= cap else K

    def _grow(self, K: int) -> None:
        """Capacity K columns (the new ones pads), the explicit columns copied."""
        n, d, k0 = self.n, self.d, self.K
        # (fz, su, lt, sn, cu in int32: steps, counts and rows fit, and the values are the same; ts
        # stays int64, the dtype of the ages computed from it). Every cell written once: the old
        # columns copied, the new ones filled with the pad values, or left to calloc's zero pages
        # where the pad is 0 (a table of 10⁶ cells is ~84 MB)
        pads = {"C": ((n, K, d), np.float64, PAD), "ts": ((n, K), np.int64, -1), "fz": ((n, K), np.int32, -1),
                "sa": ((n, K, d), np.float64, 0.0), "sb": ((n, K), np.float64, 0.0), "su": ((n, K), np.int32, -1),
                "lt": ((n, K), np.int32, -1), "lm": ((n, K), object, None), "sn": ((n, K), np.int32, 0),
                "cu": ((n, K), np.int32, self.L), "col_ids": ((n, K), np.int64, -1)}
        # Without numpy's advice of transparent huge pages (its default for arrays of 4 MiB and
        # more): where the kernel defragments for advised memory at fault time (THP "defrag" =
        # madvise, a common default), touching new advised memory stalls in compaction: measured
        # 1–6 ms per MB touched against 0.4–0.5 ms on plain pages (docs §7.8; L = 3000, the growth
        # 424 -> 848 columns: 1.0–1.5 s CPU against 0.1 s). A growth touches every array it allocates.
        hp = _hugepages(False)
        try:
            for name, (shape, dtype, v) in pads.items():
                if v == 0 and dtype is not object:
                    a = np.zeros(shape, dtype)     # (calloc: the pads' pages are zero until written)
                else:
                    a = np.empty(shape, dtype)     # (object: every cell None)
                    if dtype is not object:
                        a[:, k0:] = v
                if k0:
                    a[:, :k0] = getattr(self, name)
                setattr(self, name, a)
        finally:
            _hugepages(hp)
        self.K = K
        self.scratch = None
        for k in self.bound:             # their views of the old arrays: made again
            k._bind()

    def insert(self, a, u, compiled: bool | None = None) -> None:
        """Make cells explicit with their implicit values (start, ts = fz = su = −1, no message),
        appended after each row's explicit columns, by id.

        Parameters
        ----------
        a, u : ndarray (m,) int   agent rows and team rows (repeats and cells already explicit are
                                  skipped; never a row's owner)
        compiled : bool, optional   True: the compiled passes (:func:`~.kernels_merge.insert_mark`,
                                  :func:`~.kernels_merge.insert_write`; numba required, rows and
                                  team rows in range); False: the numpy code below (the reference);
                                  None (default): compiled when a kernel already ran in the process
                                  (numba's start paid), at least :data:`INSERT_COMPILED` cells, and
                                  the rows in range. The same Store either way.
        """
        L = self.L
        a, u = np.asarray(a, np.int64).reshape(-1), np.asarray(u, np.int64).reshape(-1)
        if not len(a):
            return
        if compiled is None:
            compiled = len(a) >= INSERT_COMPILED and kernels.path() == "numba"
        if compiled and self._in_range(a, u):
            from . import kernels_merge
            keep, add = kernels_merge.insert_mark(a, u, self.pos, self.n)
            if len(keep):
                top = int((self.cnt + add).max())
                if top > self.K:
                    self._grow(self.capacity(top))
                kernels_merge.insert_write(a, u, keep, add, self.pos, self.cnt, self.cu, self.col_ids, self.C,
                                           self.ids, self.P)
            return
        pf = self.pos.reshape(-1)      # (a view: flat cells a (L + 1) + u, the 2-D cells' values)
        f = a * (L + 1) + u
        if int(u.min()) < 0:           # (a negative column index: the cell numpy reads as pos[a, u])
            f = np.where(u < 0, f + (L + 1), f)
        new = pf[f] < 0
        if not new.all():
            a, u, f = a[new], u[new], f[new]
        if len(a) > 1:                 # repeats: keep one of each (pos as a scratch, reset below)
            i = np.arange(len(a), dtype=np.int32)
            pf[f] = i
            one = pf[f] == i
            if not one.all():
                a, u, f = a[one], u[one], f[one]
            if (f[1:] < f[:-1]).any():
                o = np.argsort(f, kind="stable")         # by row, then by id (fewer runs for by_id)
                a, u, f = a[o], u[o], f[o]
        if not len(a):
            return
        add = np.bincount(a, minlength=self.n)
        need = self.cnt + add
        top = int(need.max())
        if top > self.K:
            self._grow(self.capacity(top))
        start = np.cumsum(add) - add
        slot = self.cnt[a] + np.arange(len(a)) - start[a]          # after the row's explicit columns
        fc = a * self.K + slot                                     # (flat cells of the (n, K) tables)
        self.cu.reshape(-1)[fc], self.col_ids.reshape(-1)[fc] = u, self.ids[u]
        self.C.reshape(-1, self.d)[fc] = self.P[u]
        pf[f] = slot
        self.cnt += add

    def _in_range(self, a, u) -> bool:
        """Agent rows in [0, n) and team rows in [0, L) (the compiled insert indexes unchecked)."""
        return bool(int(a.min()) >= 0 and int(a.max()) < self.n and int(u.min()) >= 0 and int(u.max()) < self.L
                    and self.ids.dtype == np.int64 and self.P.dtype == np.float64)

    def covers(self, rows, p, need) -> np.ndarray:
        """(m,) bool: whether row ``rows[k]``'s explicit ball contains ``B(p[k], need)`` (every start
        within ``need`` of p[k] is explicit). ``rows`` (m,) int, ``p`` (m, d), ``need`` float or (m,)."""
        rows = np.asarray(rows, np.int64)
        p = np.asarray(p, float).reshape(len(rows), self.d)
        if self._full and _finite(p, need):     # every row's ball is everything: the same answer, True
            return np.ones(len(rows), bool)
        return rownorm(p - self.mc[rows]) + _widen(need) <= self.mr[rows]

    def covers_all(self, rows, p, need) -> bool:
        """``covers(rows, p, need).all()``: whether every row's ball contains its ``B(p[k], need)``.
        When every row's ball is everything and ``p`` an (m, d) float array, the answer without the
        (m,) array (``Step.after``'s check of every step).

        Parameters
        ----------
        rows : ndarray (m,) int; p : ndarray (m, d); need : float or ndarray (m,)

        Returns
        -------
        bool
        """
        if self._full and type(p) is np.ndarray and p.dtype == np.float64 and p.shape == (len(rows), self.d) \
                and _finite(p, need):
            return True
        return bool(self.covers(rows, p, need).all())

    def materialise(self, rows, p, need) -> int:
        """Make explicit, in every row ``rows[k]``, each implicit UAV whose start lies within
        ``need`` of ``p[k]`` (docs §7.3, Proposition "compact tables"): rows whose last ball does not
        contain ``B(p[k], need)`` ask the k-d tree of the starts for the ball of radius
        ``need + SLACK`` (with a rounding margin), which becomes their ball.

        Parameters
        ----------
        rows : ndarray (m,) int; p : ndarray (m, d); need : float or ndarray (m,)

        Returns
        -------
        int   the number of rows that asked the tree
        """
        rows = np.asarray(rows, np.int64)
        p = np.asarray(p, float).reshape(len(rows), self.d)
        if self._full and _finite(p, need):     # (covers: every row's ball is everything)
            return 0
        need = np.broadcast_to(np.asarray(need, float), rows.shape)
        todo = np.flatnonzero(~self.covers(rows, p, need))
        if not len(todo):
            return 0
        full = self.cnt[rows[todo]] >= self.L - (self.owner[rows[todo]] >= 0)     # every other UAV explicit
        if full.any():                  # (the tree's answer would make nothing explicit: its ball, the plane)
            r = rows[todo[full]]
            self.mc[r], self.mr[r] = p[todo[full]], np.inf
            todo = todo[~full]
            self._full = bool(np.all(self.mr == np.inf)) and bool(np.isfinite(self.mc).all())
            if not len(todo):
                return 0
        r, q = rows[todo], p[todo]
        rad = _widen(need[todo]) + SLACK
        # (unsorted: Store.insert puts every row's new cells in id order itself, on both of its paths,
        # so the order of a row's hits changes nothing; sorting them cost ~45 % of the query)
        hits = self._sh.tree().query_ball_point(q, rad, return_sorted=False)
        lens = np.fromiter((len(h) for h in hits), np.int64, len(hits))
        u = np.fromiter(itertools.chain.from_iterable(hits), np.int64, int(lens.sum()))
        a = np.repeat(r, lens)
        keep = u != self.owner[a]
        self.insert(a[keep], u[keep])
        self.mc[r], self.mr[r] = q, rad
        full = self.cnt[r] >= self.L - (self.owner[r] >= 0)         # every other UAV explicit
        self.mr[r[full]] = np.inf
        # (Knowledge.attach only raises a row's radius: it never undoes this)
        self._full = bool(np.all(self.mr == np.inf)) and bool(np.isfinite(self.mc).all())
        self.requeries += len(todo)
        return len(todo)

    def cell(self, agent_row, uid_row):
        """Flat cell index (into the (n, K) arrays) of team row ``uid_row`` in agent ``agent_row``'s
        table (−1 where implicit)."""
        c = self.pos[agent_row, uid_row].astype(np.int64)
        return np.where(c >= 0, np.asarray(agent_row) * self.K + c, -1)


def _hugepages(on: bool) -> bool:
    """Switch numpy's ``madvise(MADV_HUGEPAGE)`` of its new large arrays on or off (numpy's
    ``_set_madvise_hugepage``, Linux); returns the previous setting (True, and nothing switched,
    where numpy has no such switch)."""
    core = getattr(np, "_core", None) or getattr(np, "core", None)
    f = getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)
    return bool(f(on)) if f is not None else True


def _finite(p, need) -> bool:
    """Are all of ``p`` finite and ``need`` (float or array) > −inf (not NaN)? Then, for a row whose
    ball is everything (``mr = inf``, ``mc`` finite), :meth:`Store.covers`' test ``‖p − mc‖ +
    widen(need) <= inf`` holds (the left side is a number or +inf, never NaN)."""
    if type(need) is float:
        ok = need > -np.inf
    else:
        ok = bool(np.all(np.asarray(need) > -np.inf))
    return ok and bool(np.isfinite(p).all())


class _Starts:
    """The public starts of a team, shared by all its tables: ids (L,), positions P (L, d), uid →
    team row, and the k-d tree of P (built on first use)."""

    def __init__(self, ids, P):
        self.ids, self.P = ids, P
        self.row_of_uid = np.full(int(ids.max()) + 2 if len(ids) else 1, -1, np.int64)
        self.row_of_uid[ids] = np.arange(len(ids))
        self._tree = None

    def tree(self):
        if self._tree is None:
            from scipy.spatial import cKDTree
            self._tree = cKDTree(self.P)
        return self._tree


class Knowledge:
    """The agent's table of the others' references, their latest messages and topology events.

    The table is compact (:class:`Store`, one row: this agent's, or its row of a team-wide Store
    after :meth:`attach`): the arrays ``C, ts, fz, sa, sb, su, lt, lm, sn`` and ``cols`` (ids) are
    its columns — the explicit UAVs in the order made explicit, then pads. Its *logical* content is the dense
    table (``ids``: every other UAV, sorted; :meth:`logical`), which every query answers from: an
    implicit UAV's entry is its start with ``ts = fz = su = −1``, no message.

    Parameters
    ----------
    me : int
        The owner's UAV id.
    starts : dict[int, ndarray (d,)]
        Public start positions. Before any message, UAV k's reference is its start, known "from
        step −1" (every UAV starts at rest on its reference, so the disk argument holds from t = 0).
    """

    def __init__(self, me: int, starts: dict):
        self.me = int(me)
        sh = _starts_array(starts)
        all_ids = sh.ids
        mine = all_ids == self.me
        self.ids = all_ids[~mine]
        own = np.flatnonzero(mine)
        self._own = int(own[0]) if len(own) else -1             # my team row
        # its own one-row Store is made on the first use of the table (:meth:`__getattr__`): a table
        # attached to a team-wide Store first (the batched set-up) never makes one
        self._sh = sh
        self.detected: set = set()
        self.aggregated: dict = {}          # corridor -> {uid: chain position}
        self.exited: dict = {}              # corridor -> {uid: exit order}
        self.log: list = []                 # every event known, in the order learned (append-only)
        self._log_t: tuple = ()

    #: the table's attributes that exist once it has a Store (its own, or a row of a team's)
    _TABLE = frozenset(("_s", "_r", "C", "ts", "fz", "sa", "sb", "su", "lt", "lm", "sn", "cols", "_cc"))

    def __getattr__(self, name):
        """The table's arrays before it has a Store: its own one-row Store is made now (empty: every
        UAV implicit), as the constructor used to make it."""
        d = self.__dict__
        if name in Knowledge._TABLE and "_s" not in d and "_sh" in d:
            sh = d["_sh"]
            self._s, self._r = Store(sh.ids, sh.P, owners=[self._own], _shared=sh), 0
            self._s.bound.append(self)
            self._bind()
            return getattr(self, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def attach(self, store: Store, row: int) -> None:
        """Move this table into row ``row`` of a team-wide :class:`Store` (its arrays become views)."""
        if "_s" not in self.__dict__:        # no Store yet: an empty table, nothing to move
            self._s, self._r = store, int(row)
            store.bound.append(self)
            self._bind()
            return
        s, r = self._s, self._r
        k = int(s.cnt[r])
        cu = s.cu[r, :k]
        store.insert(np.full(k, row), cu)
        c = store.pos[row, cu]
        for name in Store.FIELDS:
            getattr(store, name)[row, c] = getattr(s, name)[r, :k]
        store.tsm[row, cu] = s.ts[r, :k]
        if s.mr[r] > store.mr[row]:
            store.mc[row], store.mr[row] = s.mc[r], s.mr[r]
        s.bound.remove(self)
        self._s, self._r = store, int(row)
        store.bound.append(self)
        self._bind()

    def _bind(self) -> None:
        """The table's arrays as views of its Store row (made again when the Store grows):
        ``C (K, d), ts, fz, sa (K, d), sb, su, lt, lm, sn`` and ``cols`` (the id of every column)."""
        s, r = self._s, self._r
        self.C, self.ts, self.fz, self.sa, self.sb = s.C[r], s.ts[r], s.fz[r], s.sa[r], s.sb[r]
        self.su, self.lt, self.lm, self.sn, self.cols = s.su[r], s.lt[r], s.lm[r], s.sn[r], s.col_ids[r]
        # uid -> column of the explicit UAVs looked up so far (a column never moves within a Store:
        # columns are appended, a growth copies them in place; emptied when the table moves, attach)
        self._cc: dict = {}

    # ---------------------------------------------------------------- layout
    def _team_row(self, uid) -> int:
        """The team row of ``uid`` (−1: not in the team)."""
        u = int(uid)
        return int(self._s.row_of_uid[u]) if 0 <= u < len(self._s.row_of_uid) else -1

    def _col(self, uid) -> int:
        """The column of ``uid`` (−1: implicit, me, or not in the team); remembered once explicit."""
        c = self._cc.get(uid)
        if c is not None:
            return c
        tr = self._team_row(uid)
        c = int(self._s.pos[self._r, tr]) if tr >= 0 else -1
        if c >= 0:
            self._cc[uid] = c
        return c

    def col(self, uid) -> int:
        """The column of ``uid``, making it explicit first if it is implicit (its logical entry
        does not change). For tests and white-box use; a KeyError for me or a UAV not in the team."""
        tr = self._team_row(uid)
        if tr < 0 or tr == self._own:
            raise KeyError(f"UAV {uid} has no entry in UAV {self.me}'s table")
        self._s.insert([self._r], [tr])
        return int(self._s.pos[self._r, tr])

    def dense_rows(self, cols) -> np.ndarray:
        """The logical rows (indices into ``ids``) of columns ``cols`` (k,) int (a pad: the last)."""
        cu = self._s.cu[self._r][cols]
        return np.minimum(cu - (cu > self._own), max(len(self.ids) - 1, 0))

    def per_column(self, x) -> np.ndarray:
        """(K,) the values of ``x`` (len(ids),), given per logical row, at every column (a pad: the
        last row's; no filter selects a pad)."""
        x = np.asarray(x)
        return x[self.dense_rows(np.arange(self._s.K))] if len(x) else np.zeros(self._s.K, x.dtype)

    def _covered(self, r, need) -> bool:
        s, k = self._s, self._r
        v = np.asarray(r, float) - s.mc[k]
        return bool(np.sqrt(v @ v) + _widen(need) <= s.mr[k])     # (Store.covers for one row)

    def materialise(self, r, need: float) -> None:
        """Make explicit every implicit UAV whose start lies within ``need`` of ``r`` (d,)
        (:meth:`Store.materialise`; a no-op when the last ball covers it)."""
        if not self._covered(r, need):
            self._s.materialise(np.array([self._r]), np.asarray(r, float)[None], need)

    def check_cover(self, r, need: float) -> None:
        """Raise if some implicit UAV's start may lie within ``need`` of ``r``: a filter about to run
        there, whose columns must not move any more, would miss it (never happens while
        ``‖r(t) − r(t−1)‖ <= δ``, the motion bound, docs §7.3)."""
        if not self._covered(r, need):
            raise RuntimeError(f"UAV {self.me}: knowledge table not made explicit within {need} of {r}")

    def logical(self) -> dict:
        """The dense table (docs §7.1) over ``ids``: arrays ``C (k, d), ts, fz, sa (k, d), sb, su, lt,
        lm, sn`` (k = len(ids)), row k about UAV ids[k]; implicit UAVs: their start, ts = fz = su = lt
        = −1, zero side promise, no message, sn 0."""
        s, r = self._s, self._r
        k = len(self.ids)
        own = np.arange(s.L) != self._own
        out = {"C": s.P[own].copy(), "ts": np.full(k, -1, np.int64), "fz": np.full(k, -1, np.int64),
               "sa": np.zeros((k, s.d)), "sb": np.zeros(k), "su": np.full(k, -1, np.int64),
               "lt": np.full(k, -1, np.int64), "lm": np.empty(k, dtype=object), "sn": np.zeros(k, np.int64)}
        n = int(s.cnt[r])
        rows = self.dense_rows(np.arange(n))
        for name in Store.FIELDS:
            out[name][rows] = getattr(s, name)[r, :n]
        return out

    def centres(self, uids) -> np.ndarray:
        """(k, d) the freshest known reference of each of ``uids`` (k,) (its start if implicit)."""
        uids = np.asarray(uids, np.int64).reshape(-1)
        if not len(uids):
            return np.zeros((0, self._s.d))
        tr = self._s.row_of_uid[uids]
        c = self._s.pos[self._r, tr]
        return np.where((c >= 0)[:, None], self.C[np.maximum(c, 0)], self._s.P[tr])

    # ---------------------------------------------------------------- input
    def read(self, inbox) -> None:
        """Merge an inbox (messages sent at earlier steps, in any order): freshest wins."""
        if isinstance(inbox, (list, tuple)) and not inbox:
            return                                  # (the batched path: merged before the step)
        msgs = sorted((m for m in inbox if m.sender != self.me), key=lambda m: (m.sender, m.t))
        if not msgs:
            return
        s = self._s
        snd = s.row_of_uid[np.fromiter((m.sender for m in msgs), np.int64, len(msgs))]
        self.merge(entries(msgs, s.row_of_uid), snd)
        self.merge_latest(msgs, snd)
        # event logs: only messages that carry events not applied yet from their sender (the
        # applied counts only grow, so a message below them now is below them later)
        nev = np.fromiter((len(m.events) for m in msgs), np.int64, len(msgs))
        for k in np.flatnonzero(nev > self.sn[s.pos[self._r, snd]]).tolist():
            self.merge_events(msgs[k])

    def merge(self, e, senders=None) -> None:
        """Freshest-wins merge of entries (team rows, ref, ts, fz, sa, sb, su) from :func:`entries`:
        the UAVs they can make newer than their implicit entry (ts >= 0) and the ``senders``
        (team rows (m,)) are made explicit first."""
        U, ref, ts, fz, sa, sb, su = e
        s, r = self._s, self._r
        col = s.pos[r, U]                           # (me: −1, never explicit, and not made explicit)
        add = U[(col < 0) & (ts >= 0) & (U != self._own)]
        snd = U[:0] if senders is None else np.asarray(senders, np.int64)
        snd = snd[s.pos[r, snd] < 0]
        if len(add) or len(snd):
            s.insert(np.full(len(add) + len(snd), r), np.concatenate([add, snd]))
            col = s.pos[r, U]
        cur = self.ts
        live = np.flatnonzero((col >= 0) & (ts > cur[col]))     # (the rest: implicit or older)
        sel = freshest(col, ts, cur, None, live)
        if len(sel):
            R = col[sel]
            self.C[R], self.ts[R], self.fz[R] = ref[sel], ts[sel], fz[sel]
            self.sa[R], self.sb[R], self.su[R] = sa[sel], sb[sel], su[sel]
            s.tsm[r, U[sel]] = ts[sel]

    def merge_latest(self, msgs, senders=None) -> None:
        """Keep each sender's latest message (``msgs`` sorted by (sender, t); senders explicit;
        ``senders``: their team rows, if known)."""
        s = self._s
        if senders is None:
            senders = s.row_of_uid[np.fromiter((m.sender for m in msgs), np.int64, len(msgs))]
        cols = s.pos[self._r, senders]
        t = np.fromiter((m.t for m in msgs), np.int64, len(msgs))
        sel = freshest(cols, t, self.lt)
        if len(sel):
            lt, lm = self.lt, self.lm
            lt[cols[sel]] = t[sel]
            for k in sel.tolist():
                lm[cols[k]] = msgs[k]

    def merge_events(self, msg) -> None:
        """Apply the part of the sender's event log not applied yet (the sender explicit). The log
        is append-only and the events commute (a set and two maps whose values are fixed by their
        key), so this is the same as applying every event of every message."""
        s = self._s
        n, k = len(msg.events), s.pos[self._r, s.row_of_uid[msg.sender]]
        sn = self.sn
        if n > sn[k]:
            for ev in msg.events[sn[k]:]:
                self.note(ev)
            sn[k] = n

    def note(self, ev) -> None:
        """Learn one topology event (this agent's own or heard): ("detect", c) |
        ("aggregate", c, chain, uid) | ("disaggregate", c, order, uid)."""
        if ev[0] == "detect":
            if ev[1] in self.detected:
                return
            self.detected.add(ev[1])
        elif ev[0] == "aggregate":
            m = self.aggregated.setdefault(ev[1], {})
            if ev[3] in m:
                return
            m[ev[3]] = ev[2]
        elif ev[0] == "disaggregate":
            m = self.exited.setdefault(ev[1], {})
            if ev[3] in m:
                return
            m[ev[3]] = ev[2]
        else:
            return
        self.log.append(tuple(ev))

    # ---------------------------------------------------------------- queries
    def ages(self, t: int) -> np.ndarray:
        """(k,) over ``ids`` (the logical table): the number of steps in which each reference may
        have moved since it was known: ``t − max(t_s, frozen)``, at least 0 (docs §7.1: (K))."""
        d = self.logical()
        return ages_of(t, d["ts"], d["fz"])

    def near(self, t: int, r, delta, reach, need: float | None = None):
        """Rows (ids, centres (k, d), ages (k,), table columns) of the UAVs whose disk can come within
        ``reach`` of any point within ``delta`` of ``r``; the others cannot constrain a move this step
        (:func:`near_mask` with this one agent). ``delta``, ``reach``: floats, or (K,) per column.

        Every implicit UAV it could select must be explicit first. With floats, ``near`` makes them
        explicit itself (radius ``reach + delta (t + 2)``). Per-column values describe the stored
        columns only (an implicit UAV's δ_j is not among them, and an insertion would move the
        columns under them), so the caller makes the step's need explicit beforehand and passes it
        as ``need`` (``Agent._rows``: :meth:`Need.before`); ``near`` checks that it is covered and
        raises otherwise (:meth:`check_cover`)."""
        if np.ndim(delta) or np.ndim(reach):
            if need is None:
                raise ValueError("Knowledge.near with per-column delta/reach needs the step's need (Need.before)")
            self.check_cover(r, need)
        else:
            self.materialise(r, float(reach) + float(delta) * (t + 2))
        keep, a = near_mask(t, np.asarray(r, float)[None], self.C[None], self.ts[None], self.fz[None],
                            delta, reach)
        c = np.flatnonzero(keep[0])
        ids = self.cols[c]
        if len(c) > 1 and np.any(ids[1:] < ids[:-1]):
            o = np.argsort(ids, kind="stable")          # by id: the logical table's order
            c, ids = c[o], ids[o]
        return ids, self.C[c], a[0][c], c

    def sides(self, t: int, rows):
        """Side commitments (axis (k, d), b (k,), valid (k,) bool) of the given table columns at step t."""
        return self.sa[rows], self.sb[rows], self.su[rows] >= t

    def relay(self, t: int, r, radius: float, max_age: int, rmax: int = RELAY_MAX) -> Relay:
        """Entries for other UAVs' tables: references heard (s >= 0, age <= max_age) within ``radius``, at most
        ``rmax`` of them (a window that rotates with t over the eligible ones, by id, staggered
        by this agent's id): :func:`relay_select` with this one agent (never an implicit UAV: only
        references heard)."""
        A, c = relay_select(t, np.asarray(r, float)[None], self.C[None], self.ts[None], radius, max_age,
                            uid=self.cols[None], own=np.array([self.me], np.int64), rmax=rmax)
        return Relay(pack_relays(self.cols[None], self.C[None], self.ts[None], self.fz[None], self.sa[None],
                                 self.sb[None], self.su[None], A, c))

    def reference(self, uid):
        """The freshest known reference of ``uid`` (d,) (its public start if never heard of)."""
        c = self._cc.get(uid)
        if c is not None:                       # explicit (its column remembered): self.C is row r of s.C
            return self.C[c].copy()
        s = self._s
        tr = s.row_of_uid[int(uid)]
        c = s.pos[self._r, tr]
        return (s.C[self._r, c] if c >= 0 else s.P[tr]).copy()

    def message(self, uid):
        """The latest message received from ``uid`` (None before any)."""
        k = self._cc.get(uid)
        if k is None:
            k = self._col(uid) if uid is not None else -1
            if k < 0:
                return None
        return self.lm[k]

    def known(self, t: int, max_age: int):
        """Latest messages not older than ``max_age`` steps (for liveness decisions only), by id."""
        lt = self.lt
        k = np.flatnonzero((lt >= 0) & (t - lt <= max_age))
        lm, cols = self.lm, self.cols
        k = k[np.argsort(cols[k], kind="stable")]
        return {int(cols[i]): lm[i] for i in k.tolist()}

    def events(self) -> tuple:
        """Everything known of the topology, for gossip: the log, in the order learned."""
        if len(self._log_t) != len(self.log):
            self._log_t = tuple(self.log)
        return self._log_t


def entries(msgs, rowof):
    """The entries of messages (each sender's own reference, then its relayed ones), in merge order,
    as arrays ``(rows (E,), ref (E, d), ts, fz, sa (E, d), sb, su)``; entries about UAVs without a row
    (``rowof`` −1: not in the team) are left out.

    Parameters
    ----------
    msgs : list of Message    in merge order
    rowof : ndarray (max id + 2,) int   uid -> row (the Store's team row)
    """
    d = len(msgs[0].ref)
    parts = []
    for m in msgs:
        parts.append(m._own.M)
        rl = m.relay
        if not isinstance(rl, Relay):
            rl = Relay.of(rl, d)
        if len(rl):
            parts.append(rl.M)
    return unpack(np.concatenate(parts), rowof)


def unpack(M, rowof):
    """Columns of packed entries (see :class:`~.messages.Relay`) with their rows; entries about UAVs
    without a row (``rowof`` −1) are left out."""
    d = (M.shape[1] - 5) // 2
    rows = rowof[M[:, 0].astype(np.int64)]
    ok = rows >= 0
    if not ok.all():
        M, rows = M[ok], rows[ok]
    return (rows, M[:, 4:4 + d], M[:, 1].astype(np.int64), M[:, 2].astype(np.int64), M[:, 4 + d:4 + 2 * d],
            M[:, -1], M[:, 3].astype(np.int64))


__all__ = ["Knowledge", "Store", "Need", "Work", "entries", "freshest", "near_mask", "relay_select", "by_id",
           "pack_relays", "ages_of", "RELAY_MAX", "PAD", "SLACK", "Message"]
