"""The per-step safety evidence (run file ``/safety``, docs/method.md §7.5).

For every pair (i, j) within communication range at step t, the certified lower bound on
``‖p_i(t+1) − p_j(t+1)‖`` that the protocol relied on:

* a UAV that moved at t certified, against its disk of the other, ``β = n·(r − c) − σ(n) − δa``
  (>= α_min by (C)); when both moved the larger of the two is kept;
* when both held, their references are those of step t−1, so the pair's bound of t−1 still holds
  (``by`` = 0: inherited);
* at t = 0 the bound of the public starts (``by`` = 0).

The table is what an outside check needs: ``bound >= α_min`` and ``distance(t+1) >= bound``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

DTYPE = [("t", "i4"), ("uav_i", "i4"), ("uav_j", "i4"), ("bound", "f8"), ("by", "i4"), ("age", "i4")]


def _latest_per_key(key, *vals):
    """For keys given in priority order (later wins), the last entry of each key: (keys sorted, vals)."""
    o = np.argsort(key, kind="stable")
    k = key[o]
    last = np.ones(len(k), bool)
    last[:-1] = k[1:] != k[:-1]
    sel = o[last]
    return (key[sel],) + tuple(v[sel] for v in vals)


def _first_max_per_key(key, val) -> np.ndarray:
    """For every distinct key, the index of its entry with the largest value (ties: the first);
    sorted by key. (A stable sort by key and two segmented reductions: the same as
    ``lexsort((arange, −val, key))`` then the first of each key, without the three-key sort.)

    Parameters
    ----------
    key : ndarray (E,) int;  val : ndarray (E,) float

    Returns
    -------
    sel : ndarray (k,) int   entry indices, one per key, by increasing key
    """
    if not len(key):
        return np.zeros(0, np.int64)
    o = np.argsort(key, kind="stable")
    ko, vo = key[o], val[o]
    start = np.flatnonzero(np.concatenate([[True], ko[1:] != ko[:-1]]))
    grp = np.repeat(np.arange(len(start)), np.diff(np.concatenate([start, [len(o)]])))
    hit = vo == np.maximum.reduceat(vo, start)[grp]
    first = np.minimum.reduceat(np.where(hit, np.arange(len(o)), len(o)), start)
    return o[first]


class Evidence:
    """Builds the /safety rows step by step (vectorised: per step O(pairs log pairs)).

    The last bound of every pair is kept as sorted arrays of pair keys ``a·L + b`` (a < b, rows)
    with the bound, the certifying UAV and the age.
    """

    def __init__(self, ids, starts, shape, radius: float, enabled: bool = True, pair_shape=None):
        """``pair_shape(a, b)`` (ids -> Shape), heterogeneous teams: the pair's shape (docs §7.7)
        for the bounds at the starts; default ``shape`` for every pair."""
        self.ids = np.asarray(list(ids), int)
        self.L = len(self.ids)
        self.radius, self.enabled, self.shape = radius, enabled, shape
        self.rows: list = []
        self._rowof = np.full(int(self.ids.max()) + 2 if self.L else 2, -1, np.int64)   # id -> row
        self._rowof[self.ids] = np.arange(self.L)
        S = np.array([starts[i] for i in self.ids.tolist()], float).reshape(self.L, -1)
        pr = cKDTree(S).query_pairs(radius + 1.0, output_type="ndarray") if self.L > 1 else np.zeros((0, 2), int)
        pr = np.sort(pr, axis=1)
        D = S[pr[:, 0]] - S[pr[:, 1]]
        n = D / np.maximum(np.linalg.norm(D, axis=1), 1e-12)[:, None]
        if pair_shape is None:
            gapW = D @ shape.W.T - shape.sigW[None, :]
            gapE = np.sum(n * D, axis=1) - shape.width(n) if len(pr) else np.zeros(0)
            gap = np.maximum(gapW.max(axis=1), gapE) if len(pr) else np.zeros(0)
        else:                                   # each pair its own shape (at the starts only: a loop)
            gap = np.zeros(len(pr))
            for q, (a, b) in enumerate(pr.tolist()):
                sh = pair_shape(int(self.ids[a]), int(self.ids[b]))
                W = np.vstack([sh.W, n[q]])
                gap[q] = float(np.max(W @ D[q] - sh.width(W)))
        key = pr[:, 0] * self.L + pr[:, 1]
        o = np.argsort(key)
        self.key, self.bound = key[o].astype(np.int64), gap[o]
        self.by, self.age = np.zeros(len(o), np.int64), np.zeros(len(o), np.int64)

    @property
    def last(self) -> dict:
        """{(row a, row b): (bound, by, age)} of every pair recorded so far (a < b, in key order)."""
        a, b = self.key // self.L, self.key % self.L
        return {(int(x), int(y)): (float(v), int(w), int(g)) for x, y, v, w, g in
                zip(a.tolist(), b.tolist(), self.bound.tolist(), self.by.tolist(), self.age.tolist())}

    def step(self, t: int, P, records, flat=None, pairs=None) -> None:
        """``records[k]`` is agent row k's ``last`` dict (action, ids, bound, ages).

        ``flat`` (the batched path): the same evidence as one array per field, grouped by agent
        row — ``(A (E,) agent rows, ids (E,), bound (E,), ages (E,))`` (``batch.Step.after``); the
        records then give only the action. The rows are those the records would give.
        ``pairs``: the unordered pairs of rows of ``P`` within the radius (``Network.near_pairs``,
        the same radius), if known."""
        if not self.enabled:
            return
        rowof = self._rowof
        moved = np.array([rec.get("action") != "hold" for rec in records], bool)
        mk = np.flatnonzero(moved)
        if flat is not None:
            A, fid, fb, fa = flat
            m = moved[A]
            me, other, b, ag = A[m], rowof[np.asarray(fid, np.int64)[m]], np.asarray(fb, float)[m], \
                np.asarray(fa, np.int64)[m]
        elif len(mk):
            lens = np.array([len(records[k]["ids"]) for k in mk.tolist()], np.int64)
            me = np.repeat(mk, lens)
            other = rowof[np.concatenate([np.asarray(records[k]["ids"], np.int64) for k in mk.tolist()])]
            b = np.concatenate([np.asarray(records[k]["bound"], float) for k in mk.tolist()])
            ag = np.concatenate([np.asarray(records[k]["ages"], np.int64) for k in mk.tolist()])
        else:
            me = other = ag = np.zeros(0, np.int64)
            b = np.zeros(0)
        ck = np.minimum(me, other) * self.L + np.maximum(me, other)
        # the largest bound per pair (ties: the first, in the order of rows then records)
        sel = _first_max_per_key(ck, b)
        ck, cb, cby, cage = ck[sel], b[sel], self.ids[me[sel]], ag[sel]       # sorted by key
        if pairs is not None:
            pr = pairs
        else:
            pr = cKDTree(P).query_pairs(self.radius, output_type="ndarray") if self.L > 1 else np.zeros((0, 2), int)
        pr = np.sort(pr.reshape(-1, 2), axis=1)
        pk = np.sort(pr[:, 0] * self.L + pr[:, 1])
        i, j = pk // self.L, pk % self.L
        # certified this step
        pos = np.searchsorted(ck, pk)
        inc = (pos < len(ck)) & (ck[np.minimum(pos, max(len(ck) - 1, 0))] == pk) if len(ck) else np.zeros(len(pk), bool)
        # previously recorded (inherited when both held)
        lp = np.searchsorted(self.key, pk)
        inl = (lp < len(self.key)) & (self.key[np.minimum(lp, max(len(self.key) - 1, 0))] == pk) \
            if len(self.key) else np.zeros(len(pk), bool)
        lpc = np.minimum(lp, max(len(self.key) - 1, 0))
        anymove = moved[i] | moved[j]
        bound = np.where(inl, self.bound[lpc] if len(self.key) else 0.0, -np.inf)
        age = np.where(inl, self.age[lpc] if len(self.key) else 0, -1)
        by = np.zeros(len(pk), np.int64)
        nocert = anymove & ~inc                     # a move without a certificate for this pair: no bound
        bound[nocert], by[nocert], age[nocert] = -np.inf, -1, -1
        pc = np.minimum(pos, max(len(ck) - 1, 0))
        if len(ck):
            bound[inc], by[inc], age[inc] = cb[pc[inc]], cby[pc[inc]], cage[pc[inc]]
        # the pair memory: old, then the certificates, then the uncertified moves (later wins)
        self.key, self.bound, self.by, self.age = _latest_per_key(
            np.concatenate([self.key, ck, pk[nocert]]), np.concatenate([self.bound, cb, bound[nocert]]),
            np.concatenate([self.by, cby, by[nocert]]), np.concatenate([self.age, cage, age[nocert]]))
        if len(pk):
            blk = np.zeros(len(pk), dtype=DTYPE)
            blk["t"], blk["uav_i"], blk["uav_j"] = t, self.ids[i], self.ids[j]
            blk["bound"], blk["by"], blk["age"] = bound, by, age
            self.rows.append(blk)

    def table(self) -> np.ndarray:
        return np.concatenate(self.rows) if self.rows else np.zeros(0, dtype=DTYPE)
