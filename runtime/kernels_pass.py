"""Compiled selection loops of the batched passes (issue 9): rows, evidence and relay.

The numpy passes (:func:`~.batch.rows_pass`, :func:`~.batch.evidence_pass`,
:func:`~.batch.relay_pass`) sweep whole (n, K) tables several times: the ages, the distance (d
sweeps), the filter, ``np.nonzero`` of it, then a sort of the selection by id
(:func:`~.knowledge.by_id`). The kernels here sweep each agent row's ``cnt[a]`` explicit columns
(a pad is never selected: its centre is :data:`~.knowledge.PAD`) in column (memory) order, in loops
without branches that numba (LLVM) vectorises — the squared distances, then every cell's ages and
tests, written to per-row buffers — and only then pick the few selected cells (session 10: a
branch per cell, its outcome not predictable, cost more than the arithmetic). The rows' few
selected cells (~3 per agent) are then sorted by id; the evidence's and relay's cells are taken in
the order of their ids by a second, light sweep of the row (:class:`Order`, a per-row permutation
kept up to date from step to step: the columns of a row only ever get appended): a gather of one
byte of flags and the id per place in id order (the check that the order holds), then the far
cells compacted and the relay-eligible as a bit set over the places in id order, so that the
relay window (``rmax`` of m eligible) is found by counting bits, and the cells come out in the
logical table's order — by agent, then by id. The far evidence's bounds and the relay's packed
rows are computed in the same call. The rows (C) of the selected cells are compiled too
(:func:`certify`: :func:`~.separation.certify_rows`' operations row by row).

Squared-distance screens (the rows' kernel): a test ``‖c − r‖ − δ a <= ρ`` is decided without the
square root when the squared distance is beyond ``(ρ + δ a)² (1 + SCREEN)`` (fails), ``SCREEN =
1e-12``: far above the few units of 2⁻⁵³ by which the computed square and the rounded root can be
off, so such a cell provably gets the exact test's answer; every other cell takes the exact test
(``tests/test_passes_fast.py``: cells within ulps of every radius). The screen is used for radii
from 1e-100 to 1e100 (squares normal and finite). The evidence and relay kernel takes every cell's
root (a vectorised root costs less than the branch a screen needs) and has no screen.

Every floating-point value is computed by the same IEEE operations as the numpy code, in the same
order: the age ``max(t − max(ts, fz), 0)`` in integers, its product with δ as a double, the
squared distance summed coordinate by coordinate in index order (``table_dist`` /
``separation.rownorm``) then its square root, the same comparisons (``<=``, ``>=``), and for a far
cell the unit direction ``D / max(‖D‖, 1e-12)`` (``‖D‖``: the root computed for its test, the same
bits: ``c − r`` and ``r − c`` have the same squares), ``q = E·c + δ a`` and the bound
``E·r − q − (max_v E·v − min_v E·v)`` (``separation.bounds``/``Shape.width``: dot products summed in
index order; a max and a min are exact in any order). numba's defaults (no ``fastmath``: no
reassociation, no contraction into an FMA) keep those operations, so the selections and the
values are the numpy path's bits; ``tests/test_pass_kernels.py`` compares both paths on random
tables with ties on every radius, ``tests/test_pass_fast5.py`` the kernels with those of main
81465ed. The rows' evidence bounds stay numpy (on the few selected rows: ~4 per agent).

When (:func:`use`): numba importable and not disabled (``SETSYNTH_JIT=0``, :mod:`~.kernels`), and
either a kernel has already run in this process (numba's import and the load of the cached
machine code are paid), or the call is large — at least :data:`MIN_CELLS` table cells (n·K) — or
the calls so far have swept :data:`BUDGET` cells on numpy (a rent-or-buy rule: the load is paid
once the numpy passes have cost about as much as it). Measured on the 2-core development machine
(docs/method.md §7.8, "compiled passes"; CPU times): importing numba 0.22 s and the first call
(loading the cached kernels, numba's dispatch machinery) 0.30 s, once per process; the compiled
passes save ~40–80 ns per table cell and step (grid runs, batched: 0.8 ms/step at L = 100,
n·K = 10⁴; 5.8 ms at L = 300, 9·10⁴; 33 ms at L = 1000, 8·10⁵: 20 against 53 ms/step). So the reference mission (5 UAVs,
tables of 4 columns: ~60 cells a step) never loads numba — forced, its batched run took 1.25–1.33 s
CPU against 1.02–1.05 s on numpy —, L = 1000 loads them in its set-up (``batch.Step``) and uses
them from the first step, L = 100 after ~400 steps.
"""
from __future__ import annotations

import numpy as np

from . import kernels

#: a call of at least this many table cells (n·K) takes the kernels at once (~15 ms saved a step)
MIN_CELLS = 1 << 18

#: once the calls have swept this many cells on numpy, the kernels are loaded (~0.5 s of numpy
#: passes at ~60 ns a cell: the price of the load)
BUDGET = 1 << 23

_swept = 0


def use(cells: int) -> bool:
    """Take the compiled path for a call over ``cells`` table cells (n·K)? (Counts the call.)"""
    global _swept
    ok, _swept = kernels.rent_or_buy(cells, MIN_CELLS, _swept, BUDGET)
    return ok


class Order:
    """The columns of every row of a Store in id order: ``perm[a, :pc[a]]`` (int32) are row a's first
    ``pc[a]`` columns sorted by their ids. Rows only ever get columns appended (never moved), so
    the kernels bring it up to date by merging each row's new columns in (:func:`_order_update`).
    An Order belongs to one Store (``batch.Step`` keeps one). The rows' sweep does not depend on it;
    the evidence and relay sweep checks every row it reads: out of id order (a row reordered
    other than by appending), the row is sorted by id again (the same selection); not a
    permutation of the row's columns (a sum check), it raises."""

    def __init__(self):
        self.perm = np.zeros((0, 0), np.int32)
        self.pc = np.zeros(0, np.int64)

    def arrays(self, n: int, K: int):
        """``(perm (n, K), pc (n,))`` for tables of shape (n, K) (grown, or made afresh)."""
        if self.perm.shape != (n, K):
            perm = np.zeros((n, K), np.int32)
            if len(self.pc) == n and self.perm.shape[1] <= K:
                perm[:, :self.perm.shape[1]] = self.perm
            else:
                self.pc = np.zeros(n, np.int64)
            self.perm = perm
        return self.perm, self.pc


# ------------------------------------------------------------------ helpers (compiled on first use)
def _sort_by_uid_py(c, x, lo, hi, u):
    """Sort ``c[lo:hi]`` (table columns of one row) by their ids ``u[c]`` (unique within a row),
    ``x[lo:hi]`` along; nothing when already in order."""
    done = True
    for e in range(lo + 1, hi):
        if u[c[e]] < u[c[e - 1]]:
            done = False
            break
    if done:
        return False
    k = np.empty(hi - lo, np.int64)
    for e in range(lo, hi):
        k[e - lo] = u[c[e]]
    o = np.argsort(k)
    cc, xx = c[lo:hi].copy(), x[lo:hi].copy()
    for e in range(hi - lo):
        c[lo + e] = cc[o[e]]
        x[lo + e] = xx[o[e]]
    return True


def _order_update_py(uid, cnt, perm, pc):
    """Bring :class:`Order` up to date: merge every row's columns ``pc[a]:cnt[a]`` (sorted by id)
    into ``perm[a, :pc[a]]``."""
    K = perm.shape[1]
    keys = np.empty(K, np.int64)
    new = np.empty(K, np.int32)
    for a in range(len(cnt)):
        p0, p1 = pc[a], cnt[a]
        if p1 == p0:
            continue
        if p1 < p0:                       # (never: rows only grow) made afresh
            p0 = 0
        u = uid[a]
        k = p1 - p0
        done = True                       # the new columns: one run sorted by id (one insertion), or sort
        for e in range(k):
            new[e] = p0 + e
            if e and u[p0 + e] < u[p0 + e - 1]:
                done = False
        if not done:
            for e in range(k):
                keys[e] = u[p0 + e]
            o = np.argsort(keys[:k])
            for e in range(k):
                new[e] = p0 + o[e]
        # merged from the back, in place: the old columns with smaller ids than every new one stay
        i, jn, w = p0 - 1, k - 1, p1 - 1
        while jn >= 0:
            if i >= 0 and u[perm[a, i]] > u[new[jn]]:
                perm[a, w] = perm[a, i]
                i -= 1
            else:
                perm[a, w] = new[jn]
                jn -= 1
            w -= 1
        pc[a] = p1


#: the relative margin of the squared-distance screens (``SCREEN1 = 1 + 1e-12``, ``SCREEN0 = 1 − 1e-12``):
#: far above the rounding of a squared distance and its square root (a few units of 2⁻⁵³)
SCREEN1 = 1.0 + 1e-12
SCREEN0 = 1.0 - 1e-12

def _pop32_py(x):
    """The number of set bits of ``x`` (an int below 2³²)."""
    x = x - ((x >> 1) & 0x55555555)
    x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F
    x = x + (x >> 8)
    x = x + (x >> 16)
    return x & 0x3F


_sort_by_uid = _sort_by_uid_py
_order_update = _order_update_py
_pop32 = _pop32_py


def _link() -> None:
    """Before the first compiled call: the helpers the kernels call, compiled too (numba resolves
    a kernel's globals when it compiles it; a :class:`~.kernels.Kernel` object is not callable there)."""
    global _sort_by_uid, _order_update, _pop32
    if _sort_by_uid is _sort_by_uid_py and kernels.enabled():
        import numba
        _sort_by_uid = numba.njit(cache=True, nogil=True)(_sort_by_uid_py)
        _order_update = numba.njit(cache=True, nogil=True)(_order_update_py)
        _pop32 = numba.njit(cache=True, nogil=True)(_pop32_py)


# ------------------------------------------------------------------ the kernels
@kernels.kernel
def _rows_select(t, R, C, ts, fz, uid, cnt, perm, pc, delta, rhs, keep):
    n, K, d = C.shape
    _order_update(uid, cnt, perm, pc)
    cap = 0
    for a in range(n):
        cap += cnt[a]
    A = np.empty(cap, np.int64)
    c = np.empty(cap, np.int64)
    ag = np.empty(cap, np.int64)
    off = np.zeros(n + 1, np.int64)
    acc_ = np.empty(K)                    # one row's squared distances and ages, by column
    age_ = np.empty(K, np.int64)
    # the screen (SCREEN below): a cell whose squared distance exceeds (rhs + δ a)² (1 + SCREEN) fails
    # the exact test, whatever the rounding; the others (candidates) take the exact test
    noscr = not (rhs >= 1e-100 and rhs < 1e100 and delta >= 0.0)
    m = 0
    for a in range(n):
        lo = m
        k = cnt[a]
        for j in range(k, K):
            keep[a, j] = False
        # in column (memory) order, in loops without branches (vectorised): the squared distances, then
        # the ages and the screen (keep: the candidates), then the exact test of the few candidates
        if d == 2:
            p0, p1 = R[a, 0], R[a, 1]
            for j in range(k):
                x = C[a, j, 0] - p0
                y = C[a, j, 1] - p1
                acc_[j] = x * x + y * y   # ((x·x) + (y·y): the generic loop's sum)
        else:
            for j in range(k):
                x = C[a, j, 0] - R[a, 0]
                s2 = x * x
                for i in range(1, d):
                    x = C[a, j, i] - R[a, i]
                    s2 = s2 + x * x
                acc_[j] = s2
        for j in range(k):
            s = ts[a, j]
            f = np.int64(fz[a, j])
            age = t - (s if s >= f else f)
            age = age if age >= 0 else 0
            age_[j] = age
            w = rhs + delta * age
            keep[a, j] = noscr | (acc_[j] <= w * w * SCREEN1)
        for j in range(k):                # the selected, in column order; sorted by id below
            if keep[a, j]:
                age = age_[j]
                ok = np.sqrt(acc_[j]) - delta * age <= rhs
                keep[a, j] = ok
                if ok:
                    A[m] = a
                    c[m] = j
                    ag[m] = age
                    m += 1
        if m - lo > 24:
            _sort_by_uid(c, ag, lo, m, uid[a])
        else:                             # insertion sort by id (ids are unique within a row)
            for e in range(lo + 1, m):
                cj = c[e]
                aj = ag[e]
                key = uid[a, cj]
                q = e - 1
                while q >= lo and uid[a, c[q]] > key:
                    c[q + 1] = c[q]
                    ag[q + 1] = ag[q]
                    q -= 1
                c[q + 1] = cj
                ag[q + 1] = aj
        off[a + 1] = m
    return A[:m].copy(), c[:m].copy(), ag[:m].copy(), off


def rows_select(t, R, C, ts, fz, uid, cnt, delta, rhs, keep, order=None):
    """The rows' near filter (:func:`~.knowledge.near_mask`): ``‖c − r‖ − δ a <= rhs``, compiled.

    Parameters
    ----------
    t : int; R : ndarray (n, d) float; C : ndarray (n, K, d); ts, fz : ndarray (n, K) int
    uid : ndarray (n, K) int   the id of every column
    cnt : ndarray (n,) int     explicit columns of every row (the rest: pads, never selected)
    delta : float; rhs : float  ``reach + δ``
    keep : ndarray (n, K) bool  written: the filter (False on the pads)
    order : Order, optional     the rows' id order, kept from call to call (brought up to date here
                                for :func:`after_select`; the rows' selection does not use it)

    Returns
    -------
    A, c, ages : ndarray (P,) int   the selected cells by agent, then id; their ages
    off : ndarray (n + 1,) int      agent k's cells are ``off[k]:off[k+1]``
    """
    _link()
    perm, pc = (order or Order()).arrays(*ts.shape)
    return _rows_select(t, R, C, ts, fz, uid, cnt, perm, pc, delta, rhs, keep)


@kernels.kernel
def _after_select(t, Rn, C, ts, fz, sa, sb, su, uid, cnt, perm, pc, keep, rows_off, V, delta, lim, radius, lo_ts,
                  rmax, do_far, do_relay, own):
    n, K, d = C.shape
    _order_update(uid, cnt, perm, pc)
    cap = 0
    for a in range(n):
        cap += cnt[a]
    P = rows_off[n]
    capf = P + cap if do_far else 0
    ids = np.empty(capf, np.int64)          # the evidence, by agent: its P rows' slots (left), then far
    bnd = np.empty(capf)
    ag = np.empty(capf, np.int64)
    AA = np.empty(capf, np.int64)
    cf = np.empty(K, np.int64)                       # one row's far cells (columns, in id order)
    acc_ = np.empty(K)                               # one row's distances and ages, by column
    age_ = np.empty(K, np.int64)
    flag = np.zeros(K, np.uint8)                     # one row's cells: 1 far, 2 relay-eligible, by column
    FL = np.zeros(K, np.uint8)                       # the same, and the ids, by place in id order
    U = np.zeros(K, np.int64)
    cr = np.empty(min(cap, n * rmax) + 1 if do_relay else 0, np.int64)     # (one slot to spare: below)
    foff = np.zeros(n + 1, np.int64)
    roff = np.zeros(n + 1, np.int64)
    D = np.empty(d)
    nV = V.shape[0]
    mf = 0
    mr = 0
    for a in range(n):
        k = cnt[a]
        # sweep 1, in column (memory) order, in loops without branches (vectorised): the squared
        # distances, then every cell's distance (its root), age and tests (no screens: the roots of a
        # vectorised loop cost less than a branch per cell)
        if d == 2:
            p0, p1 = Rn[a, 0], Rn[a, 1]
            for j in range(k):
                x = C[a, j, 0] - p0
                y = C[a, j, 1] - p1
                acc_[j] = x * x + y * y   # ((x·x) + (y·y): the generic loop's sum)
        else:
            for j in range(k):
                x = C[a, j, 0] - Rn[a, 0]
                s2 = x * x
                for i in range(1, d):
                    x = C[a, j, i] - Rn[a, i]
                    s2 = s2 + x * x
                acc_[j] = s2
        rl = np.uint8(do_relay)
        if do_far:                        # (keep is read only then: relay_select passes none)
            for j in range(k):
                dist = np.sqrt(acc_[j])
                acc_[j] = dist
                s = ts[a, j]
                f = np.int64(fz[a, j])
                age = t - (s if s >= f else f)
                age = age if age >= 0 else 0
                age_[j] = age
                c1 = (np.uint8(1) ^ np.uint8(keep[a, j])) & np.uint8(dist <= lim + delta * age)
                flag[j] = c1 | ((rl & np.uint8(s >= lo_ts) & np.uint8(dist <= radius)) << np.uint8(1))
        else:
            for j in range(k):
                dist = np.sqrt(acc_[j])
                flag[j] = (rl & np.uint8(ts[a, j] >= lo_ts) & np.uint8(dist <= radius)) << np.uint8(1)
        fixed = False
        while True:                       # sweep 2, in id order (the Order); twice if it was stale
            chk = 0
            for e in range(k):            # the flags and ids by place (gathers, vectorised)
                j = perm[a, e]
                chk += j
                U[e] = uid[a, j]
                FL[e] = flag[j]
            if chk != k * (k - 1) // 2:
                raise RuntimeError("kernels_pass.Order is not a permutation of a row's columns (a Store "
                                   "row changed other than by appending columns)")
            # in id order: every id after a real one (>= 0) larger than it (pads, id −1, swept when cnt is
            # not known, are never selected: they sort first; a pad after a real id also re-sorts the
            # row, which gives the same selection)
            bad = False
            for e in range(1, k):
                bad |= (U[e - 1] >= 0) & (U[e] <= U[e - 1])
            if not bad or fixed:
                break
            keys = np.empty(k, np.int64)  # a stale order: the row's sorted by id again
            for e in range(k):
                keys[e] = uid[a, perm[a, e]]
            o = np.argsort(keys, kind="mergesort")
            old = perm[a, :k].copy()
            for e in range(k):
                perm[a, e] = old[o[e]]
            fixed = True
        nf = 0                            # the far cells in id order (without a branch)
        m = 0
        for e in range(k):
            cf[nf] = perm[a, e]
            nf += FL[e] & 1
        if do_relay:                      # the relay-eligible places: their count (vectorised)
            for e in range(k):
                m += np.int64(FL[e] >> 1)
        if do_far and d == 2:             # (the loop below written out for d = 2, on scalars: the same
            r0, r1 = Rn[a, 0], Rn[a, 1]   # operations in the same order)
            w = rows_off[a + 1] + mf
            for e in range(nf):
                j = cf[e]
                c0, c1 = C[a, j, 0], C[a, j, 1]
                nn = acc_[j]
                den = nn if nn >= 1e-12 else 1e-12
                e0 = (r0 - c0) / den
                e1 = (r1 - c1) / den
                q = e0 * c0 + e1 * c1 + delta * age_[j]
                er = e0 * r0 + e1 * r1
                hi = e0 * V[0, 0] + e1 * V[0, 1]
                lo = hi
                for v in range(1, nV):
                    p = e0 * V[v, 0] + e1 * V[v, 1]
                    hi = p if p > hi else hi
                    lo = p if p < lo else lo
                ids[w] = uid[a, j]
                bnd[w] = er - q - (hi - lo)
                ag[w] = age_[j]
                AA[w] = a
                w += 1
            mf += nf
        elif do_far:
            for e in range(nf):                           # the bound along the Euclidean direction
                j = cf[e]
                for i in range(d):
                    D[i] = Rn[a, i] - C[a, j, i]
                nn = acc_[j]                                # (‖D‖: the distance above, the same bits)
                den = nn if nn >= 1e-12 else 1e-12
                for i in range(d):
                    D[i] = D[i] / den
                q = D[0] * C[a, j, 0]
                er = D[0] * Rn[a, 0]
                for i in range(1, d):
                    q = q + D[i] * C[a, j, i]
                    er = er + D[i] * Rn[a, i]
                q = q + delta * age_[j]
                hi = D[0] * V[0, 0]
                for i in range(1, d):
                    hi = hi + D[i] * V[0, i]
                lo = hi
                for v in range(1, V.shape[0]):
                    p = D[0] * V[v, 0]
                    for i in range(1, d):
                        p = p + D[i] * V[v, i]
                    if p > hi:
                        hi = p
                    if p < lo:
                        lo = p
                w = rows_off[a + 1] + mf                  # after agent a's rows and its earlier far cells
                ids[w] = uid[a, j]
                bnd[w] = er - q - (hi - lo)
                ag[w] = age_[j]
                AA[w] = a
                mf += 1
        if do_relay:
            a0, a1, b0, b1 = 0, m, 0, 0
            if m > rmax:
                o = ((t + own[a]) * rmax) % m
                ex = o + rmax - m
                if ex > 0:
                    a0, a1, b0, b1 = 0, ex, o, m
                else:
                    a0, a1 = o, o + rmax
            # the eligible places whose rank (among the eligible, in id order) is in the window, in
            # place order: every place eligible (m = k), a place's rank is the place itself; else the
            # ranks counted along the places, up to the window's end (the writes without a branch
            # stay below the row's last selected slot: cr has one slot to spare)
            if m == k:
                for e in range(a0, a1):
                    cr[mr] = perm[a, e]
                    mr += 1
                for e in range(b0, b1):
                    cr[mr] = perm[a, e]
                    mr += 1
            else:
                end = b1 if b1 > 0 else a1
                p = 0
                for e in range(k):
                    if p >= end:
                        break
                    el = np.int64(FL[e] >> 1)
                    cr[mr] = perm[a, e]
                    mr += el & np.int64(((a0 <= p) & (p < a1)) | ((b0 <= p) & (p < b1)))
                    p += el
        foff[a + 1] = mf
        roff[a + 1] = mr
    M = np.empty((mr, 5 + 2 * d))
    for a in range(n):
        for e in range(roff[a], roff[a + 1]):
            j = cr[e]
            M[e, 0] = uid[a, j]
            M[e, 1] = ts[a, j]
            M[e, 2] = fz[a, j]
            M[e, 3] = su[a, j]
            for i in range(d):
                M[e, 4 + i] = C[a, j, i]
                M[e, 4 + d + i] = sa[a, j, i]
            M[e, 4 + 2 * d] = sb[a, j]
    E = P + mf if do_far else 0
    return ids[:E], bnd[:E], ag[:E], AA[:E], foff, cr[:mr], roff, M


def after_select(t, Rn, tables, cnt, keep, rows_off, V, delta, lim, radius, lo_ts, rmax, do_far=True,
                 do_relay=True, order=None, own=None):
    """The evidence's far cells and the relay's block after the step, compiled, in one sweep.

    Far (:func:`~.batch.evidence_pass`): ``‖c − r‖ <= lim + δ a`` and not a row (``keep``), with
    its bound ``E·r − (E·c + δ a) − σ(E)`` along ``E = (r − c) / max(‖r − c‖, 1e-12)``, written
    into the evidence's final layout (by agent: its rows, then its far cells by id), the rows'
    slots left for :func:`~.batch.evidence_pass` to fill. Relay (:func:`~.knowledge.relay_select`):
    ``‖c − r‖ <= radius`` and ``ts >= lo_ts``, at most ``rmax`` per agent — when more are eligible,
    the window of ``rmax`` of them (by id) starting at position ``((t + own) · rmax) mod m`` (m: the
    eligible count, own: the agent's own id), cyclically — packed (:func:`~.knowledge.pack_relays`).

    Parameters
    ----------
    t : int; Rn : ndarray (n, d) float   the new references
    tables : (uid, C, ts, fz, sa, sb, su)   the tables (n, K[, d]), as in :func:`~.batch.rows_pass`
    cnt : ndarray (n,) int; keep : ndarray (n, K) bool   explicit columns; the rows' filter
    rows_off : ndarray (n + 1,) int   the rows' offsets (``Rows.off``): agent k has
                                ``rows_off[k+1] − rows_off[k]`` rows
    V : ndarray (k, d)          the tube's hull vertices (``Shape.hull_vertices``)
    delta, lim, radius : float; lo_ts, rmax : int; do_far, do_relay : bool   which filters to run
    order : Order, optional
    own : ndarray (n,) int, optional   every agent's own id (the relay window's stagger; default 0)

    Returns
    -------
    ids, bound, ages, agent : ndarray (P + F,)   the evidence (the rows' P slots unset): the far
                                cells' ids, bounds, ages and agents
    foff : ndarray (n + 1,) int     agent k's far cells: ``foff[k+1] − foff[k]``
    cr : ndarray (k,) int           relayed columns by agent, then id
    roff : ndarray (n + 1,) int
    M : ndarray (k, 5 + 2d)         their packed entries
    """
    _link()
    uid, C, ts, fz, sa, sb, su = tables
    perm, pc = (order or Order()).arrays(*ts.shape)
    own = np.zeros(len(ts), np.int64) if own is None else np.ascontiguousarray(own, np.int64)
    # a window longer than a row is no window (m <= K eligible): the same selection, and the kernel's
    # n · rmax sizes stay far from int64's wrap-around
    rmax = max(1, min(int(rmax), ts.shape[1]))
    return _after_select(t, Rn, C, ts, fz, sa, sb, su, uid, cnt, perm, pc, keep, rows_off, V, delta, lim, radius,
                         lo_ts, rmax, do_far, do_relay, own)


@kernels.kernel
def _certify(t, R, C, sa, sb, su, A, c, ages, W, sigW, V, alpha_min, delta, margin):
    P = len(A)
    d = C.shape[2]
    nW, nV = W.shape[0], V.shape[0]
    N = np.empty((P, d))
    Q = np.empty(P)
    rhs = np.empty(P)
    odd = np.zeros(P, np.bool_)
    D = np.empty(d)
    E = np.empty(d)
    S = np.empty(d)
    for e in range(P):
        a, j = A[e], c[e]
        reg = True                        # (a regular row: every value finite, every width > 0)
        for i in range(d):
            D[i] = R[a, i] - C[a, j, i]
        nrm = D[0] * D[0]
        for i in range(1, d):
            nrm = nrm + D[i] * D[i]
        nrm = np.sqrt(nrm)
        if nrm > 1e-12:
            for i in range(d):
                E[i] = D[i] / nrm
        else:
            for i in range(d):
                E[i] = W[0, i]
        best, gb = 0, 0.0                 # the candidates' gaps D·w − σ(w): the first largest
        for w in range(nW):
            g = D[0] * W[w, 0]
            for i in range(1, d):
                g = g + D[i] * W[w, i]
            g = g - sigW[w]
            if w == 0 or g > gb:
                best, gb = w, g
            reg = reg and g - g == 0.0
        ge = D[0] * E[0]                  # the Euclidean direction's gap D·E − σ(E)
        for i in range(1, d):
            ge = ge + D[i] * E[i]
        hi = E[0] * V[0, 0]
        for i in range(1, d):
            hi = hi + E[i] * V[0, i]
        lo = hi
        for v in range(1, nV):
            p = E[0] * V[v, 0]
            for i in range(1, d):
                p = p + E[i] * V[v, i]
            hi = p if p > hi else hi
            lo = p if p < lo else lo
        wE = hi - lo
        reg = reg and wE > 0.0 and ge - ge == 0.0 and wE - wE == 0.0
        ge = ge - wE
        useE = ge >= gb
        for i in range(d):
            N[e, i] = E[i] if useE else W[best, i]
        q = N[e, 0] * C[a, j, 0]          # the disk's q = n·c + δ a and n's width
        for i in range(1, d):
            q = q + N[e, i] * C[a, j, i]
        q = q + delta * np.float64(ages[e])
        hi = N[e, 0] * V[0, 0]
        for i in range(1, d):
            hi = hi + N[e, i] * V[0, i]
        lo = hi
        for v in range(1, nV):
            p = N[e, 0] * V[v, 0]
            for i in range(1, d):
                p = p + N[e, i] * V[v, i]
            hi = p if p > hi else hi
            lo = p if p < lo else lo
        wn = hi - lo
        reg = reg and wn > 0.0 and q - q == 0.0 and wn - wn == 0.0
        if su[a, j] >= t:                 # a valid side promise: its row if its gap at r0 is larger
            for i in range(d):
                S[i] = -sa[a, j, i]
            qs = -sb[a, j]
            hi = S[0] * V[0, 0]
            for i in range(1, d):
                hi = hi + S[i] * V[0, i]
            lo = hi
            for v in range(1, nV):
                p = S[0] * V[v, 0]
                for i in range(1, d):
                    p = p + S[i] * V[v, i]
                hi = p if p > hi else hi
                lo = p if p < lo else lo
            ws = hi - lo
            gd = N[e, 0] * R[a, 0]
            gs = S[0] * R[a, 0]
            for i in range(1, d):
                gd = gd + N[e, i] * R[a, i]
                gs = gs + S[i] * R[a, i]
            gd = gd - q - wn
            gs = gs - qs - ws
            reg = reg and ws > 0.0 and gd - gd == 0.0 and gs - gs == 0.0
            if gs > gd:
                for i in range(d):
                    N[e, i] = S[i]
                q, wn = qs, ws
        Q[e] = q
        rhs[e] = q + wn + alpha_min + margin
        odd[e] = not reg
    return N, Q, rhs, odd


def certify(shape, t, R, tables, A, c, ages, alpha_min, delta):
    """:func:`~.separation.certify_rows` of the selected cells ``(A, c)`` of the tables, directions
    chosen at ``R[A]``, side promises valid while ``su >= t``, compiled: the numpy code's IEEE operations
    in its order, row by row (the same bits). A row whose values are not all finite or one of whose
    widths is not > 0 (a flat tube: the sign of a zero width, or a NaN, is numpy's) is taken from the
    numpy code (on those rows alone: row by row, the same bits as with every row).

    Parameters
    ----------
    shape : Shape; t : int; R : ndarray (n, d)   references r(t−1)
    tables : (C (n, K, d), sa (n, K, d), sb (n, K), su (n, K))
    A, c : ndarray (P,) int   agent and column of every row; ages : ndarray (P,) int
    alpha_min, delta : float

    Returns
    -------
    G (P, d), g (P,), N (P, d), Q (P,)   as :func:`~.separation.certify_rows`
    """
    from .separation import MARGIN, certify_rows
    C, sa, sb, su = tables
    _link()
    N, Q, rhs, odd = _certify(t, R, C, sa, sb, su, A, c, ages, shape.W, shape.sigW, shape.hull_vertices,
                              float(alpha_min), float(delta), MARGIN)
    if odd.any():
        o = np.flatnonzero(odd)
        Ao, co = A[o], c[o]
        _, go, No, Qo = certify_rows(shape, R[Ao], C[Ao, co], ages[o], alpha_min, delta,
                                     (sa[Ao, co], sb[Ao, co], su[Ao, co] >= t))
        N[o], Q[o], rhs[o] = No, Qo, -go
    return -N, -rhs, N, Q


def warm(tables, cnt, V) -> None:
    """Load the kernels now (the set-up of a run that will use them: ``batch.Step``), for tables of
    these dtypes and layouts (``tables`` as in :func:`after_select`, ``cnt`` (n,), ``V`` (k, d)), so that
    the first step does not pay numba's import and load. Computes nothing kept."""
    uid, C, ts, fz, sa, sb, su = (x[:1] for x in tables)
    keep = np.zeros(ts.shape, bool)
    R = np.zeros((1, C.shape[2]))
    rows_select(0, R, C, ts, fz, uid, cnt[:1], 0.0, 0.0, keep)
    after_select(0, R, (uid, C, ts, fz, sa, sb, su), cnt[:1], keep, np.zeros(2, np.int64), V, 0.0, 0.0, 0.0, 0, 1)
    none = np.zeros(0, np.int64)               # (no rows: the kernel loaded, for the shape's C-ordered W)
    _certify(0, R, C, sa, sb, su, none, none, none, np.ascontiguousarray(V, float), np.zeros(len(V)), V, 0.0, 0.0,
             0.0)


def full_counts(shape) -> np.ndarray:
    """``cnt`` for tables whose explicit column counts are not known: every column (n,) (pads are
    then swept too, and never selected)."""
    return np.full(shape[0], shape[1], np.int64)


__all__ = ["use", "Order", "rows_select", "after_select", "certify", "warm", "full_counts", "MIN_CELLS", "BUDGET"]
