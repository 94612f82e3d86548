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

from . import kernels

#: up to this many entries a stable argsort is quicker than packing keys for a value sort
SHORT = 256

#: from this many certificates a step, once numba is loaded (``kernels.path() == "numba"``: a
#: compiled kernel already ran, so this costs no import and no start), the per-pair choice and the
#: pair memory's update are the compiled loops :func:`_first_max_sorted` and :func:`_pair_memory`
#: (the numpy code's values, bit for bit: ``tests/test_sim_fast.py``)
COMPILED = 1 << 12

#: a team of at most this many UAVs takes :meth:`Evidence.step`'s path on Python values
#: (:meth:`Evidence._step_small`: dicts over the few pairs instead of sorts and searches; the same
#: rows and pair memory, bit for bit: ``tests/test_small_passes.py``). Measured (CPU µs per step,
#: Python / numpy, random certificates ~2L a step and half of all pairs in range, loaded machine):
#: L = 5 68 / 105, 8 84 / 113, 10 100 / 118, 12 136 / 129, 16 154 / 143
SMALL_TEAM = 10

DTYPE = [("t", "i4"), ("uav_i", "i4"), ("uav_j", "i4"), ("bound", "f8"), ("by", "i4"), ("age", "i4")]
_DTYPE = np.dtype(DTYPE)           # (made once: a dtype from a list is parsed at every use)


def _sort_by_key(key):
    """``(key[o], o)`` for ``o`` the order of a stable sort by key (int (E,)): above :data:`SHORT`
    entries one value sort of ``key · 2^b + index`` (2^b > E; distinct values, so a plain sort gives
    the stable order) when that fits in int64 and keys are >= 0; else a stable argsort."""
    E = len(key)
    sh = max(E, 1).bit_length()
    if E > SHORT and int(key.min()) >= 0 and int(key.max()) < 2 ** (62 - sh):
        c = np.sort((key << sh) | np.arange(E))
        return c >> sh, c & ((1 << sh) - 1)
    o = np.argsort(key, kind="stable")
    return key[o], o


def _latest_per_key(key, *vals):
    """For keys given in priority order (later wins), the last entry of each key: (keys sorted, vals)
    (:func:`_sort_by_key`)."""
    k, o = _sort_by_key(key)
    last = np.ones(len(k), bool)
    last[:-1] = k[1:] != k[:-1]
    sel = o[last]
    return (k[last],) + tuple(v[sel] for v in vals)


def _upsert(key, vals, new, nvals):
    """The pair memory updated in place: ``key`` (k,) sorted and distinct, ``vals`` its value
    arrays (k,); ``new`` (m,) sorted and distinct, ``nvals`` their values, which win. The result —
    keys sorted, every key's value the new one if it has one — is that of
    ``_latest_per_key(concatenate([key, new]), ...)``, without sorting the whole memory: the new
    keys already known are written in place (the memory's arrays are its own), and only the
    others are inserted (:func:`numpy.insert` at their ``searchsorted`` positions: sorted, and
    equal positions keep the new keys' order).

    Returns
    -------
    (key, *vals) : the updated arrays (new ones if a key was inserted, else ``key``, ``vals``)
    """
    if not len(new):
        return (key,) + tuple(vals)
    if not len(key):
        return (np.array(new, np.int64),) + tuple(np.array(nv, v.dtype) for v, nv in zip(vals, nvals))
    p = np.searchsorted(key, new)
    hit = key[np.minimum(p, len(key) - 1)] == new
    if np.count_nonzero(hit) == len(new):
        for v, nv in zip(vals, nvals):
            v[p] = nv
        return (key,) + tuple(vals)
    ph = p[hit]
    for v, nv in zip(vals, nvals):
        v[ph] = nv[hit]
    miss = ~hit
    pm = p[miss]
    return (np.insert(key, pm, new[miss]),) + tuple(np.insert(v, pm, nv[miss]) for v, nv in zip(vals, nvals))


def _first_max_per_key(key, val) -> np.ndarray:
    """For every distinct key, the index of its entry with the largest value (ties: the first);
    sorted by key. A NaN value is larger than every number: a key with a NaN entry gets its first
    NaN entry (a failed certificate is never hidden behind a valid one of the same pair; the
    /safety row then shows NaN, which no check ``bound >= α_min`` passes).

    Up to :data:`SHORT` entries one three-key lexsort (NaN, value, key; stable); above, one sort by
    key, entry index second (of the value ``key · 2^b + index``, 2^b > E, when that fits in int64:
    distinct values, so a plain value sort gives the stable order), then a comparison of neighbours
    when no key occurs more than twice (the simulator's case: a pair is certified at most once from
    each side), else two segmented reductions: the same as ``lexsort((arange, −val, key))`` then
    the first of each key, without the three-key sort.

    Parameters
    ----------
    key : ndarray (E,) int;  val : ndarray (E,) float

    Returns
    -------
    sel : ndarray (k,) int   entry indices, one per key, by increasing key
    """
    E = len(key)
    if not E:
        return np.zeros(0, np.int64)
    key, val = np.asarray(key, np.int64), np.asarray(val, float)
    if E <= SHORT:                               # per key: NaN first, then the largest, ties by index
        o = np.lexsort((-val, ~(val != val), key))
        ko = key[o]
        first = np.empty(E, bool)
        first[0] = True
        np.not_equal(ko[1:], ko[:-1], out=first[1:])
        return o[first]
    ko, o = _sort_by_key(key)
    vo = val[o]
    same = ko[1:] == ko[:-1]
    if not same.any():                           # every key once
        return o
    if not (same[1:] & same[:-1]).any():         # every key at most twice: compare each two
        p = np.flatnonzero(same)
        a, b = vo[p], vo[p + 1]
        second = (b > a) | ((b != b) & (a == a))    # the second is larger, or the first NaN
        keep = np.ones(E, bool)
        keep[np.where(second, p, p + 1)] = False
        return o[keep]
    start = np.flatnonzero(np.concatenate([[True], ~same]))
    mx = np.maximum.reduceat(vo, start)[np.cumsum(np.concatenate([[0], ~same]))]   # NaN: a NaN entry
    hit = vo == mx
    nan = mx != mx
    if nan.any():
        hit |= nan & (vo != vo)
    first = np.minimum.reduceat(np.where(hit, np.arange(E), E), start)
    return o[first]


@kernels.kernel
def _packed_keys(A, fid, rowof, moved, L):
    """The certificates of the rows that moved as :func:`_sort_by_key`'s packed values, in one sweep:
    ``(min(a, o) · L + max(a, o)) · 2^sh + e`` for every entry e with ``moved[a]`` (``a = A[e]``,
    ``o = rowof[fid[e]]``), in entry order, ``2^sh > len(A)``. ``ok`` False (nothing packed: the caller
    takes the numpy code, which raises or packs as before) when an index is out of range or a key
    is negative or too large to pack.

    Parameters
    ----------
    A, fid : ndarray (E,) int64   every entry's agent row and the other UAV's id
    rowof : ndarray (m,) int64    id -> row (−1: none; a negative index counts from the end, as numpy's)
    moved : ndarray (L,) bool; L : int

    Returns
    -------
    ok : bool; packed : ndarray (k,) int64; sh : int
    """
    E = len(A)
    sh = 0
    while (1 << sh) <= E:
        sh += 1
    lim = np.int64(1) << (62 - sh)
    out = np.empty(E, np.int64)
    nm, nr = len(moved), len(rowof)
    m = 0
    for e in range(E):
        a = A[e]
        u = fid[e]
        if a < 0 or a >= nm or u < -nr or u >= nr:
            return False, out[:0], sh
        if not moved[a]:
            continue
        o = rowof[u + nr if u < 0 else u]
        lo, hi = (a, o) if a < o else (o, a)
        key = lo * L + hi
        if key < 0 or key >= lim:
            return False, out[:0], sh
        out[m] = (key << sh) | e
        m += 1
    return True, out[:m], sh


@kernels.kernel
def _first_max_sorted(ko, o, val, me, ag, ids):
    """:func:`_first_max_per_key` after its sort, with the gathers of the winners: for every run of
    equal keys of ``ko`` (sorted; ``o`` the stable order, so a run is in entry order) the entry with
    the largest ``val`` (ties: the first), a NaN beating every number (the first NaN).

    Parameters
    ----------
    ko, o : ndarray (E,) int64   ``_sort_by_key(key)``
    val : ndarray (E,) float; me, ag : ndarray (E,) int64   value, agent row, age of every entry
    ids : ndarray (L,) int64      the UAV id of every row

    Returns
    -------
    key, bound, by, age : ndarray (k,)   one per distinct key, by increasing key: the key, the
                                  winner's value, its agent's id, its age
    """
    E = len(ko)
    ck = np.empty(E, np.int64)
    cb = np.empty(E, np.float64)
    cby = np.empty(E, np.int64)
    cage = np.empty(E, np.int64)
    m = 0
    s = 0
    while s < E:
        e = s + 1
        while e < E and ko[e] == ko[s]:
            e += 1
        best = o[s]
        bv = val[best]
        if bv == bv:                          # (a first NaN wins at once)
            for q in range(s + 1, e):
                v = val[o[q]]
                if v != v:                    # the first NaN of the run
                    best = o[q]
                    break
                if v > bv:
                    best = o[q]
                    bv = v
        ck[m] = ko[s]
        cb[m] = val[best]
        cby[m] = ids[me[best]]
        cage[m] = ag[best]
        m += 1
        s = e
    return ck[:m], cb[:m], cby[:m], cage[:m]


@kernels.kernel
def _pair_memory(pk, moved, L, ck, cb, cby, cage, key, mb, mby, mage):
    """The /safety rows of the pairs in range and the updated pair memory, by merging sorted keys
    (``Evidence.step``'s numpy code: its two searches and :func:`_upsert`, the same values).

    Parameters
    ----------
    pk : ndarray (P,) int64       the pairs in range, sorted keys ``a L + b`` (a < b)
    moved : ndarray (L,) bool     which rows moved
    ck, cb, cby, cage : ndarray (C,)   this step's certificates by increasing key (:func:`_first_max_sorted`)
    key, mb, mby, mage : ndarray (M,)  the pair memory, by increasing key

    Returns
    -------
    bound, by, age : ndarray (P,)        the rows of ``pk``: the certificate; else, when one of the
                                         two moved, −inf, −1, −1; else the memory's bound and age, by 0
                                         (none: −inf, 0, −1)
    key, mb, mby, mage : ndarray (M',)   the memory: its old entries, then the certificates, then
                                         the uncertified moves (later wins)
    """
    P, C, M = len(pk), len(ck), len(key)
    bound = np.empty(P, np.float64)
    by = np.zeros(P, np.int64)
    age = np.empty(P, np.int64)
    nocert = np.zeros(P, np.bool_)
    ic = 0
    im = 0
    for q in range(P):
        k = pk[q]
        while ic < C and ck[ic] < k:
            ic += 1
        while im < M and key[im] < k:
            im += 1
        if ic < C and ck[ic] == k:
            bound[q] = cb[ic]
            by[q] = cby[ic]
            age[q] = cage[ic]
        elif moved[k // L] or moved[k % L]:
            bound[q] = -np.inf
            by[q] = -1
            age[q] = -1
            nocert[q] = True
        elif im < M and key[im] == k:
            bound[q] = mb[im]
            age[q] = mage[im]
        else:
            bound[q] = -np.inf
            age[q] = -1
    n = M + C + P
    nk = np.empty(n, np.int64)
    nb = np.empty(n, np.float64)
    nby = np.empty(n, np.int64)
    nage = np.empty(n, np.int64)
    i = 0
    j = 0
    q = 0
    while q < P and not nocert[q]:
        q += 1
    w = 0
    while j < C or q < P:
        if j < C and (q >= P or ck[j] < pk[q]):
            k, b, y, a = ck[j], cb[j], cby[j], cage[j]
            j += 1
        else:
            k, b, y, a = pk[q], -np.inf, -1, -1
            q += 1
            while q < P and not nocert[q]:
                q += 1
        while i < M and key[i] < k:
            nk[w], nb[w], nby[w], nage[w] = key[i], mb[i], mby[i], mage[i]
            w += 1
            i += 1
        if i < M and key[i] == k:             # (replaced)
            i += 1
        nk[w], nb[w], nby[w], nage[w] = k, b, y, a
        w += 1
    while i < M:
        nk[w], nb[w], nby[w], nage[w] = key[i], mb[i], mby[i], mage[i]
        w += 1
        i += 1
    return bound, by, age, nk[:w], nb[:w], nby[:w], nage[:w]


def _memory(name: str) -> property:
    """A property of :class:`Evidence` over its array ``name`` of the pair memory, made from the small
    path's dict when that is newer (``Evidence._sync``); setting it drops the dict."""
    def get(self):
        self._sync()
        return getattr(self, name)

    def put(self, v):
        self._sync()
        setattr(self, name, v)
        self._mem = None
    return property(get, put)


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
        self._rows: list = []           # the /safety blocks (``rows``), and the small path's rows not yet one
        self._pend: list = []
        self._mem: dict | None = None   # the small path's pair memory as a dict (None: the arrays hold it)
        self._dirty = False             # (the dict newer than the arrays)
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
        # the small path writes its rows from Python ints: only for ids the rows' int32 fields hold as
        # the numpy path's cast does (the same values)
        self._py = self.L <= SMALL_TEAM and (not self.L or (int(self.ids.min()) >= -2 ** 31
                                                           and int(self.ids.max()) < 2 ** 31))
        self._row_of = {u: k for k, u in enumerate(self.ids.tolist())}
        self._idl = self.ids.tolist()

    # the pair memory: sorted arrays, or (after a step of the small path) the dict that path keeps from
    # step to step; either is made from the other only when read (the same values and dtypes)
    def _sync(self) -> None:
        mem = self._mem
        if self._dirty and mem is not None:
            keys = sorted(mem)
            v = [mem[q] for q in keys]
            self._key = np.array(keys, np.int64)
            self._bound = np.array([x[0] for x in v], float)
            self._by = np.array([x[1] for x in v], np.int64)
            self._age = np.array([x[2] for x in v], np.int64)
            self._dirty = False

    key, bound, by, age = _memory("_key"), _memory("_bound"), _memory("_by"), _memory("_age")

    @property
    def rows(self) -> list:
        """The /safety blocks so far (structured arrays, :data:`DTYPE`), in step order."""
        if self._pend:
            self._rows.append(np.array(self._pend, dtype=_DTYPE))
            self._pend = []
        return self._rows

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
        the same radius; an array (k, 2) or a list of pairs), if known."""
        if not self.enabled:
            return
        if self._py and self.L <= SMALL_TEAM and -2 ** 31 <= t < 2 ** 31:
            if self._step_small(t, P, records, flat, pairs):
                return
        L, rowof = self.L, self._rowof
        moved = np.fromiter((rec.get("action") != "hold" for rec in records), bool, len(records))
        if flat is not None and len(flat[0]) >= COMPILED and kernels.path() == "numba" and self._packed(
                t, P, moved, flat, pairs):
            return                                 # (the compiled sweeps from packed keys: the same rows)
        if flat is not None:
            A, fid, fb, fa = flat
            me, other = np.asarray(A, np.int64), rowof[np.asarray(fid, np.int64)]
            b, ag = np.asarray(fb, float), np.asarray(fa, np.int64)
            m = moved[me]
            if np.count_nonzero(m) < len(m):   # (count_nonzero: no Python-level wrapper)
                me, other, b, ag = me[m], other[m], b[m], ag[m]
        else:
            mk = np.flatnonzero(moved).tolist()
            if mk:
                lens = np.array([len(records[k]["ids"]) for k in mk], np.int64)
                me = np.repeat(np.asarray(mk, np.int64), lens)
                other = rowof[np.concatenate([np.asarray(records[k]["ids"], np.int64) for k in mk])]
                b = np.concatenate([np.asarray(records[k]["bound"], float) for k in mk])
                ag = np.concatenate([np.asarray(records[k]["ages"], np.int64) for k in mk])
            else:
                me = other = ag = np.zeros(0, np.int64)
                b = np.zeros(0)
        ck = np.minimum(me, other) * L + np.maximum(me, other)
        pk, i, j = self._pair_keys(P, pairs)
        if len(ck) >= COMPILED and kernels.path() == "numba":
            # the same choices and memory in two compiled sweeps over sorted keys
            ko, o = _sort_by_key(ck)
            ck, cb, cby, cage = _first_max_sorted(ko, o, b, me, ag, self.ids)
            bound, by, age, self.key, self.bound, self.by, self.age = _pair_memory(
                pk, moved, L, ck, cb, cby, cage, self.key, self.bound, self.by, self.age)
        else:
            bound, by, age = self._numpy_pairs(pk, i, j, moved, ck, b, me, ag)
        self._block(t, pk, i, j, bound, by, age)

    def _packed(self, t: int, P, moved, flat, pairs) -> bool:
        """:meth:`step`'s compiled branch with the certificates packed in one sweep
        (:func:`_packed_keys`: no gathers, filters and key arrays before the sort): the same sorted keys
        and the same entries (by their index among all entries: the kept ones' order), so the same
        choices, rows and memory. False (nothing done): fewer than :data:`COMPILED` certificates
        moved, or the keys do not pack (the numpy code decides those)."""
        L = self.L
        A, fid, fb, fa = flat
        me = np.asarray(A, np.int64)
        ok, c, sh = _packed_keys(me, np.asarray(fid, np.int64), self._rowof, moved, L)
        if not ok or len(c) < COMPILED:
            return False
        c.sort()
        ko, o = c >> sh, c & ((1 << sh) - 1)
        ck, cb, cby, cage = _first_max_sorted(ko, o, np.asarray(fb, float), me, np.asarray(fa, np.int64), self.ids)
        pk, i, j = self._pair_keys(P, pairs)
        bound, by, age, self.key, self.bound, self.by, self.age = _pair_memory(
            pk, moved, L, ck, cb, cby, cage, self.key, self.bound, self.by, self.age)
        self._block(t, pk, i, j, bound, by, age)
        return True

    def _pair_keys(self, P, pairs):
        """The pairs in range as sorted keys ``a·L + b`` (a < b) and their rows ``(pk, a, b)``."""
        L = self.L
        if pairs is not None:
            pr = pairs
        else:
            pr = cKDTree(P).query_pairs(self.radius, output_type="ndarray") if L > 1 else np.zeros((0, 2), int)
        pr = np.asarray(pr, np.int64).reshape(-1, 2)
        pk = np.sort(np.minimum(pr[:, 0], pr[:, 1]) * L + np.maximum(pr[:, 0], pr[:, 1]))
        i, j = np.divmod(pk, L)
        return pk, i, j

    def _block(self, t, pk, i, j, bound, by, age) -> None:
        """The /safety block of step t: the pairs ``pk`` (rows i, j) and their bound, by, age."""
        if len(pk):
            blk = np.empty(len(pk), dtype=_DTYPE)
            blk["t"], blk["uav_i"], blk["uav_j"] = t, self.ids[i], self.ids[j]
            blk["bound"], blk["by"], blk["age"] = bound, by, age
            self.rows.append(blk)           # (after the small path's pending rows: the property)

    def _step_small(self, t: int, P, records, flat, pairs) -> bool:
        """:meth:`step` on Python values for a few UAVs (the numpy path's rows and pair memory, bit
        for bit): the largest bound of each pair (ties: the first; a NaN beats every number, the
        first NaN) in a dict, the pairs in range looked up in it and in the memory. False (nothing
        done): as many certificates as :meth:`step` takes to its compiled loops (numba loaded)."""
        L, rowof = self.L, self._row_of
        moved = [rec.get("action") != "hold" for rec in records]
        if flat is not None:
            A, fid, fb, fa = flat
            ent = [e for e in zip(np.asarray(A, np.int64).tolist(), np.asarray(fid, np.int64).tolist(),
                                  np.asarray(fb, float).tolist(), np.asarray(fa, np.int64).tolist()) if moved[e[0]]]
        else:
            ent = []
            for k in range(len(records)):
                if moved[k]:
                    rec = records[k]
                    ent += zip([k] * len(rec["ids"]), np.asarray(rec["ids"], np.int64).tolist(),
                               np.asarray(rec["bound"], float).tolist(), np.asarray(rec["ages"], np.int64).tolist())
        if len(ent) >= COMPILED and kernels.path() == "numba":
            return False
        best: dict = {}                            # pair key -> its certificate (bound, by, age)
        for me, u, b, a in ent:
            o = rowof.get(u, -1)
            key = (me if me < o else o) * L + (o if me < o else me)
            cur = best.get(key)
            if cur is None or (cur[0] == cur[0] and (b != b or b > cur[0])):
                best[key] = (b, self._idl[me], a)
        if pairs is None:
            pairs = cKDTree(P).query_pairs(self.radius, output_type="ndarray") if L > 1 else np.zeros((0, 2), int)
        pr = pairs if type(pairs) is list else np.asarray(pairs, np.int64).reshape(-1, 2).tolist()
        pk = sorted((i if i < j else j) * L + (j if i < j else i) for i, j in pr)
        mem = self._mem
        if mem is None:                            # (kept as a dict from step to step on this path)
            mem = dict(zip(self.key.tolist(), zip(self.bound.tolist(), self.by.tolist(), self.age.tolist())))
        rows, nocert = [], []
        ninf = -np.inf
        ids = self._idl
        for q in pk:
            i, j = divmod(q, L)
            c = best.get(q)
            if c is not None:
                b, by, a = c
            elif moved[i] or moved[j]:                 # a move without a certificate for this pair: no bound
                b, by, a = ninf, -1, -1
                nocert.append(q)
            else:                                      # both held: the recorded bound, inherited (by 0)
                m = mem.get(q)
                b, by, a = (m[0], 0, m[2]) if m is not None else (ninf, 0, -1)
            rows.append((t, ids[i], ids[j], b, by, a))
        # the pair memory: old, then the certificates, then the uncertified moves (later wins)
        if best or nocert:
            mem.update(best)
            for q in nocert:
                mem[q] = (ninf, -1, -1)
            self._dirty = True                     # (the arrays made from it when read: _sync)
        self._mem = mem
        self._pend += rows                         # (one block of them when read: rows)
        return True

    def _numpy_pairs(self, pk, i, j, moved, ck, b, me, ag):
        """:meth:`step`'s certificates and pair memory in numpy (what :func:`_first_max_sorted` and
        :func:`_pair_memory` compute): the rows ``(bound, by, age)`` of the pairs ``pk``."""
        # the largest bound per pair (ties: the first, in the order of rows then records)
        sel = _first_max_per_key(ck, b)
        ck, cb, cby, cage = ck[sel], b[sel], self.ids[me[sel]], ag[sel]       # sorted by key
        # certified this step (a key past the end compares unequal to the last one)
        pc = np.minimum(np.searchsorted(ck, pk), len(ck) - 1)
        inc = ck[pc] == pk if len(ck) else np.zeros(len(pk), bool)
        # previously recorded (inherited when both held)
        if len(self.key):
            lpc = np.minimum(np.searchsorted(self.key, pk), len(self.key) - 1)
            inl = self.key[lpc] == pk
            bound = np.where(inl, self.bound[lpc], -np.inf)
            age = np.where(inl, self.age[lpc], -1)
        else:
            bound, age = np.full(len(pk), -np.inf), np.full(len(pk), -1, np.int64)
        by = np.zeros(len(pk), np.int64)
        nocert = (moved[i] | moved[j]) & ~inc       # a move without a certificate for this pair: no bound
        if np.count_nonzero(nocert):
            bound[nocert], by[nocert], age[nocert] = -np.inf, -1, -1
        if np.count_nonzero(inc):
            q = pc[inc]
            bound[inc], by[inc], age[inc] = cb[q], cby[q], cage[q]
        # the pair memory: old, then the certificates, then the uncertified moves (later wins; the
        # two are disjoint, each sorted: two in-place updates, the same as one _latest_per_key)
        mem = (self.bound, self.by, self.age)
        k, *mem = _upsert(self.key, mem, ck, (cb, cby, cage))
        if np.count_nonzero(nocert):
            k, *mem = _upsert(k, mem, pk[nocert], (bound[nocert], by[nocert], age[nocert]))
        self.key, (self.bound, self.by, self.age) = k, mem
        return bound, by, age

    def table(self) -> np.ndarray:
        rows = self.rows
        return np.concatenate(rows) if rows else np.zeros(0, dtype=DTYPE)
