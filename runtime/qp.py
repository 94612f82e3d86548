"""Exact solvers for the runtime's two-variable problems (no modelling layer, no set-up per step).

Both online problems of setsynth have two decision variables (the input of the one-step DRHC-LF
problem (30)-(32); the equilibrium position of the grid command governor). For a strictly convex
QP ``min ½uᵀQu + qᵀu s.t. G u <= g`` in two variables the optimum is the unconstrained minimiser,
the minimiser on one constraint line, or the intersection of two constraint lines; all candidates
are formed at once (vectorised) and the cheapest feasible one is returned. Exact up to rounding,
with no iteration count, no warm start to manage and no failure mode but "infeasible".

The governor's line walk (:func:`_qp2_walk`) has a compiled form (:func:`_walk_kernel`, numba through
:mod:`.kernels`: the Python walk's IEEE operations in its order, no fastmath, so the same bits),
taken once a compiled kernel has run in the process (numba's start is paid: the large teams, whose
merge and passes load it in their set-up) or after :data:`WALK_BUDGET` calls; the reference
mission (~2 000 calls) keeps the Python walk :func:`_qp2_walk_py`, which is unchanged.
"""
from __future__ import annotations

import math
from collections import Counter
from operator import le as _le

import numpy as np

from . import kernels

FEAS_TOL = 1e-9

#: Zero and parallel thresholds, relative to the rows' norms (scale-free: multiplying a row and its
#: bound by any positive number changes no decision; absolute ones, before issue 9 round 3, dropped
#: the one-row candidate of a row of norm below ~1e-7 and returned a feasible but costlier point):
#: a row r is zero when ``rᵀQ⁻¹r <= DEN_REL · |r|² · tr Q⁻¹``; row k is parallel to the line of row i
#: when ``|r_k · d_i| <= PAR_REL · |r_k| |r_i|`` (d_i the line's direction, |d_i| = |r_i|); two rows
#: are parallel when ``|det| <= DET_REL · |a| |b|``; a row passes through a vertex v when
#: ``|r·v − g| <= ACT_REL · max(|r|, |g|)``. For the runtime's unit rows (norms 0.44–1) these are
#: the absolute values they replace (the same bits on the reference mission, docs §7.8).
DEN_REL = 1e-15
PAR_REL = 1e-15
DET_REL = 1e-12
ACT_REL = 1e-7
_ACT2 = ACT_REL * ACT_REL


_TRIU: dict = {}


def _pairs(G, g):
    m = len(g)
    if m not in _TRIU:
        _TRIU[m] = np.triu_indices(m, 1)
    I, J = _TRIU[m]
    det = G[I, 0] * G[J, 1] - G[I, 1] * G[J, 0]
    nrm = np.sqrt(G[:, 0] * G[:, 0] + G[:, 1] * G[:, 1])
    ok = np.abs(det) > DET_REL * (nrm[I] * nrm[J])
    I, J, det = I[ok], J[ok], det[ok]
    x = (g[I] * G[J, 1] - G[I, 1] * g[J]) / det
    y = (G[I, 0] * g[J] - g[I] * G[J, 0]) / det
    return np.column_stack([x, y])


def _feasible(C, G, g, tol):
    return np.all(C @ G.T <= g + tol * np.maximum(1.0, np.abs(g)), axis=1)


#: calls of the two-variable QP by path: ``u0`` (the unconstrained minimiser is feasible), ``one`` (one
#: active row), ``walk`` (two active rows, found by the line walk), ``enumeration`` (the walk handed over
#: to the full enumeration :func:`_qp2_small`: a tie it cannot settle, or no feasible vertex)
COUNTS: Counter = Counter()


_QC: dict = {}
_INF = float("inf")


def le_all(a, b) -> bool:
    """``(a <= b).all()`` for two float64 vectors (k,) — the same answer (a NaN compares False
    either way), without numpy's per-call overhead on a few entries (Python floats, short-circuit)."""
    return all(map(_le, a.tolist(), b.tolist()))


_QC_ID: tuple = (None, None)       # the last read-only Q object asked for (kept: its id is not reused) and its entry


def _qconst(Q):
    """``(a, b, c, ia, ib, ic)`` of a 2×2 Q: its entries (b: the mean of the off-diagonal ones) and
    those of Q⁻¹, computed as :func:`_qp2_small` computes them; cached by Q's bytes (and the last
    read-only Q by the object itself: the governor's Q is one constant array)."""
    global _QC_ID
    last = _QC_ID                   # one tuple, replaced as a whole (a thread never sees half of it)
    if Q is last[0]:
        return last[1]
    key = Q.tobytes() if type(Q) is np.ndarray and Q.dtype == np.float64 and Q.shape == (2, 2) else None
    hit = _QC.get(key) if key is not None else None
    if hit is None:
        a, b, c = float(Q[0][0]), 0.5 * (float(Q[0][1]) + float(Q[1][0])), float(Q[1][1])
        det = a * c - b * b
        hit = (a, b, c, c / det, -b / det, a / det)
        if key is not None:
            if len(_QC) > 64:
                _QC.clear()
            _QC[key] = hit
    if key is not None and not Q.flags.writeable and Q.base is None:   # cannot change: by identity
        _QC_ID = (Q, hit)
    return hit


def _floats2(q):
    """The two entries of q as Python floats."""
    if type(q) is np.ndarray and q.dtype == np.float64 and q.shape == (2,):
        return q.tolist()
    return float(q[0]), float(q[1])


#: the walk's calls on Python floats after which it takes its compiled form (:func:`_use_kernel`): ~0.5 s
#: of Python walks (measured 11–14 µs a call, the compiled walk 4 µs, on the calls of L = 1000 and of
#: the reference), about the price of numba's start — a rent-or-buy rule, like the passes' budget
WALK_BUDGET = 40000
_walked = 0
_PATHS = ("u0", "one", "walk")


def _use_kernel() -> bool:
    """Take the compiled walk for this call? numba importable and not disabled, and a kernel already
    ran in this process or the walk's calls so far reached :data:`WALK_BUDGET` (the rent-or-buy
    rule of :func:`~.kernels.rent_or_buy`; a call is never large enough alone). The reference
    mission (~2 000 calls) never loads numba for it."""
    global _walked
    ok, _walked = kernels.rent_or_buy(1, 2, _walked, WALK_BUDGET)
    return ok


def _qp2_walk(Q, q, G, g, tol):
    """:func:`_qp2_walk_py`'s answer: by its compiled form :func:`_walk_kernel` for float64 arrays
    G (k, 2), g (k,) when :func:`_use_kernel` says so (the same bits: tests/test_ctl_fast4.py), by
    :func:`_qp2_walk_py` otherwise and for the cases the kernel leaves to it (the full enumeration,
    a vertex on more than two lines). Returns ``(x, y)`` (Python floats) or None (infeasible)."""
    global _walked
    if not kernels._USED:                # no kernel ran yet: count the call (:func:`_use_kernel`'s rule, inlined)
        if _walked < WALK_BUDGET - 1:
            _walked += 1
            return _qp2_walk_py(Q, q, G, g, tol)
    if (type(G) is np.ndarray and type(g) is np.ndarray and G.dtype == _F8 and g.dtype == _F8
            and G.ndim == 2 and G.shape[1] == 2 and g.shape == (G.shape[0],)):
        q0, q1 = _floats2(q)            # (past the budget's count: _walk2 asks _use_kernel, as here before)
        return _walk2(_qconst(Q), Q, q0, q1, G, g, tol)
    return _qp2_walk_py(Q, q, G, g, tol)


def _walk2(qc, Q, q0, q1, G, g, tol):
    """:func:`_qp2_walk` for a caller that has already formed its inputs: ``qc = _qconst(Q)``, q as
    two Python floats ``q0, q1``, G a float64 C-contiguous (k, 2) array and g a float64 (k,) array
    (the governor's), so that none of :func:`_qp2_walk`'s conversions and type tests is needed. The
    same rule, the same calls, the same answer (tests/test_ctl_fast5.py)."""
    global _walked
    if not kernels._USED:
        if _walked < WALK_BUDGET - 1:
            _walked += 1
            return _walk_py(qc, Q, q0, q1, G, g, tol)
        ok = _use_kernel()
    else:
        ok = kernels.enabled()          # (:func:`_use_kernel` once a kernel ran: the same answer, no count)
    if ok:
        a, b, c, ia, ib, ic = qc
        code, x, y = (_WALK._c or _WALK)(G, g, a, b, c, ia, ib, ic, q0, q1, float(tol))
        if code < 3:
            COUNTS[_PATHS[code]] += 1
            return (x, y)
    return _walk_py(qc, Q, q0, q1, G, g, tol)


_F8 = np.dtype(np.float64)


def _qp2_walk_py(Q, q, G, g, tol):
    """:func:`_qp2_small`'s answer, found without enumerating every pair of rows.

    The candidates and the feasibility test are :func:`_qp2_small`'s, formula for formula. The
    one-row candidates are tried cheapest first (the first feasible one is the cheapest feasible
    one). With two active rows at the optimum, one of them is violated at the unconstrained
    minimiser u0 (otherwise u0 would solve the problem with just those two rows, hence be the
    optimum); the optimum is then the cheapest feasible point on the line of a violated row i. On
    that line the cost is that of i's one-row candidate plus a positive multiple of t², so its
    cheapest feasible point is the end of the line's feasible interval nearest the candidate, the
    vertex of i with the row bounding that end. The lines are walked cheapest candidate first and
    the walk stops when a candidate costs at least the best vertex so far. Every vertex it returns
    is formed by :func:`_qp2_small`'s vertex formula (rows in index order) and passes its
    feasibility test; a degenerate line (the candidate itself on the interval, parallel rows) or no
    feasible vertex at all goes to the full enumeration instead (counted in :data:`COUNTS`).
    Equal to the enumeration in exact arithmetic; in floating point the two could pick different
    vertices only among ties or vertices feasible within ``tol`` alone. Measured: the same bits on
    every call of the reference mission and of L = 1000 and on random problems
    (``tests/test_fastqp2.py``). The zero and parallel thresholds are relative to the rows' norms
    (:data:`DEN_REL`, …): a row and its bound scaled by a power of two give the same bits
    (``tests/test_qp_scaling.py``).
    """
    qc = _qconst(Q)
    q0, q1 = _floats2(q)
    return _walk_py(qc, Q, q0, q1, G, g, tol)


def _walk_py(qc, Q, q0, q1, G, g, tol):
    """:func:`_qp2_walk_py` on Q's constants ``qc`` (:func:`_qconst`) and q's two entries as Python
    floats (Q itself for the full enumeration)."""
    a, b, c, ia, ib, ic = qc
    u0, u1 = -(ia * q0 + ib * q1), -(ib * q0 + ic * q1)
    if isinstance(G, np.ndarray):
        Gl, gl = G.ravel().tolist(), np.asarray(g, float).tolist()   # (row-major: r0, r1 of each row)
        if tol >= 0:
            # feasible(u0, u1) first, without the rows' bounds: a row met with its bound g_i is met
            # with g_i + tol·max(1, |g_i|) >= g_i; a row that is not gets that bound
            it = iter(Gl)
            for r0, r1, gi in zip(it, it, gl):
                v = r0 * u0 + r1 * u1
                if v > gi and v > gi + tol * max(1.0, abs(gi)):
                    break
            else:
                COUNTS["u0"] += 1
                return (u0, u1)
        it = iter(Gl)
        src = zip(it, it, gl)
    else:
        src = ((r0, r1, gi) for (r0, r1), gi in zip(G, g))
    # one pass over the rows, in Python floats: each row's bound ``g_i + tol·max(1, |g_i|)`` (the
    # IEEE operations of the array form), its squared norm, whether u0 meets it, and its one-row
    # candidate; u0 is returned when it meets every row (its candidates, formed before that is
    # known, are then not used: the same answer as testing u0 first)
    zero = DEN_REL * (ia + ic)
    rows = []
    cand = []
    met = True
    for i, (r0, r1, gi) in enumerate(src):
        ag = abs(gi)
        li = gi + tol * (ag if ag > 1.0 else 1.0)                   # max(1.0, |g_i|) as the builtin picks
        rows.append((r0, r1, gi, li))
        s = r0 * u0 + r1 * u1
        if s > li:
            met = False
        e = s - gi
        if not e > 0:                       # met at u0 (or NaN): λ = e/den is not > 0, no candidate
            continue
        w0, w1 = ia * r0 + ib * r1, ib * r0 + ic * r1
        den = r0 * w0 + r1 * w1
        lam = e / den if den > zero * (r0 * r0 + r1 * r1) else 0.0
        if lam > 0:
            x, y = u0 - lam * w0, u1 - lam * w1
            cc = 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y      # cost(x, y)
            if cc < _INF:
                cand.append((cc, i, x, y))
    if met:
        COUNTS["u0"] += 1
        return (u0, u1)

    def feasible(x, y):
        for r0, r1, _, li in rows:
            if r0 * x + r1 * y > li:
                return False
        return True

    def cost(x, y):
        return 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y

    def enumeration():
        COUNTS["enumeration"] += 1
        return _qp2_small(Q, (q0, q1), [(r[0], r[1]) for r in rows], [r[2] for r in rows], tol)

    cand.sort()
    for cc, i, x, y in cand:
        if feasible(x, y):
            COUNTS["one"] += 1
            return (x, y)
    # two active rows: one of them is violated at u0; walk along each such line
    nn = [r0 * r0 + r1 * r1 for r0, r1, _, _ in rows]       # the rows' squared norms
    big = math.sqrt(max(nn)) * PAR_REL      # PAR_REL |r_k| <= big for every row k
    best, bc = None, _INF
    for cc, i, x, y in cand:
        if cc >= bc:
            break
        r0, r1 = rows[i][0], rows[i][1]
        ni = math.sqrt(nn[i])
        thm = big * ni                       # at least every row's parallel threshold on this line
        nthm = -thm
        d0, d1 = -r1, r0
        lo, hi, klo, khi = -_INF, _INF, -1, -1
        for k, (s0, s1, _, lk) in enumerate(rows):
            if k == i:
                continue
            al = s0 * d0 + s1 * d1
            be = lk - (s0 * x + s1 * y)
            # (lo only grows and hi only shrinks: once lo > hi the line is skipped, whatever follows)
            if al > thm or (al > 0.0 and al > math.sqrt(nn[k]) * PAR_REL * ni):
                t = be / al
                if t < hi:
                    hi, khi = t, k
                    if lo > hi:
                        break
            elif al < nthm or (al < 0.0 and -al > math.sqrt(nn[k]) * PAR_REL * ni):
                t = be / al
                if t > lo:
                    lo, klo = t, k
                    if lo > hi:
                        break
            elif be < 0:                     # parallel to the line (|al| within the row's threshold)
                lo, hi = 1.0, 0.0
                break
        if lo > hi:
            continue
        if lo > 0:
            k = klo
        elif hi < 0:
            k = khi
        else:
            return enumeration()
        if k < 0:
            continue
        ii, kk = (i, k) if i < k else (k, i)
        a0, a1, gA, _ = rows[ii]
        b0, b1, gB, _ = rows[kk]
        dd = a0 * b1 - a1 * b0
        if abs(dd) <= DET_REL * (math.sqrt(nn[ii]) * math.sqrt(nn[kk])):
            return enumeration()
        vx, vy = (gA * b1 - a1 * gB) / dd, (a0 * gB - gA * b0) / dd
        if not feasible(vx, vy):
            return enumeration()
        vc = cost(vx, vy)
        if vc < bc:
            best, bc = (vx, vy), vc
    if best is None:
        return enumeration()
    # more than two lines through the optimum (a degenerate vertex): the enumeration's choice among
    # the pairs of them, the cheapest as rounded, the first pair in index order among equals
    vx, vy = best
    act = [k for k, (r0, r1, gk, _) in enumerate(rows)        # |r·v − g| <= ACT_REL max(|r|, |g|)
           if (e := abs(r0 * vx + r1 * vy - gk)) <= ACT_REL * abs(gk) or e * e <= _ACT2 * nn[k]]
    if len(act) > 2:
        best = _cheapest_vertex([rows[k][:3] for k in act], feasible, cost)
        if best is None:
            return enumeration()
    COUNTS["walk"] += 1
    return best


SMALL = 24      # up to this many rows, plain Python floats beat numpy's per-call overhead


def _qp2_small(Q, q, G, g, tol):
    """The same enumeration as :func:`qp2` in plain floats (for the few rows left after pruning)."""
    a, b, c, ia, ib, ic = _qconst(Q)                     # Q and Q⁻¹
    q0, q1 = _floats2(q)
    u0, u1 = -(ia * q0 + ib * q1), -(ib * q0 + ic * q1)
    sl = [tol * max(1.0, abs(gi)) for gi in g]
    rows = list(zip(G, g, sl))
    zero = DEN_REL * (ia + ic)

    def feasible(x, y):
        for (r0, r1), gi, si in rows:
            if r0 * x + r1 * y > gi + si:
                return False
        return True

    def cost(x, y):
        return 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y

    if feasible(u0, u1):
        return (u0, u1)
    best, bc = None, float("inf")
    for (r0, r1), gi, si in rows:                          # one active row (KKT with λ > 0)
        w0, w1 = ia * r0 + ib * r1, ib * r0 + ic * r1
        den = r0 * w0 + r1 * w1
        lam = (r0 * u0 + r1 * u1 - gi) / den if den > zero * (r0 * r0 + r1 * r1) else 0.0
        if lam > 0:
            x, y = u0 - lam * w0, u1 - lam * w1
            if feasible(x, y):
                cc = cost(x, y)
                if cc < bc:
                    best, bc = (x, y), cc
    if best is not None:
        return best
    return _cheapest_vertex([(r0, r1, gi) for (r0, r1), gi, _ in rows], feasible, cost)    # two active rows


def _cheapest_vertex(lines, feasible, cost):
    """The cheapest feasible intersection of two of the lines ``a0 x + a1 y = g`` (pairs in index
    order, the first among equal costs; parallel pairs — :data:`DET_REL` — skipped), or None."""
    best, bc = None, float("inf")
    nr = [math.sqrt(a0 * a0 + a1 * a1) for a0, a1, _ in lines]
    for i, (a0, a1, gi) in enumerate(lines):
        for j, (b0, b1, gk) in enumerate(lines[i + 1:], i + 1):
            dd = a0 * b1 - a1 * b0
            if abs(dd) <= DET_REL * (nr[i] * nr[j]):
                continue
            x, y = (gi * b1 - a1 * gk) / dd, (a0 * gk - gi * b0) / dd
            if feasible(x, y):
                cc = cost(x, y)
                if cc < bc:
                    best, bc = (x, y), cc
    return best


def prune(G, g, box):
    """Rows of ``G u <= g`` that can bind inside the box ``|u| <= box``, and the box rows.

    A row with ``|G_i|·box <= g_i`` holds on the whole box, so it cannot change the solution; most
    facets of a one-step target set are of that kind, and dropping them shrinks the enumeration
    from O(m²) pairs to a few dozen.
    """
    keep = np.abs(G) @ box > g
    e = np.eye(len(box))
    return np.vstack([G[keep], e, -e]), np.concatenate([g[keep], box, box])


def qp2(Q, q, G, g, tol: float = FEAS_TOL, box=None):
    """Solve ``min ½uᵀQu + qᵀu  s.t.  G u <= g`` (and ``|u| <= box`` if given) for u ∈ R², Q ≻ 0.

    Returns
    -------
    u : ndarray, shape (2,) or None when infeasible
    """
    if box is not None:
        G, g = prune(G, g, box)
    if len(g) <= SMALL:
        u = _qp2_walk(Q, q, np.asarray(G, float), g, tol)
        return None if u is None else np.array(u)
    Q = np.asarray(Q, float)
    Qi = np.linalg.inv(Q)
    u0 = -Qi @ q
    r0 = G @ u0 - g
    slack = tol * np.maximum(1.0, np.abs(g))
    if np.all(r0 <= slack):
        return u0                                   # the unconstrained minimiser is feasible
    # one active row i: u = u0 − λ_i Q⁻¹ G_iᵀ; optimal (KKT) as soon as it is feasible with λ_i > 0
    GQ = G @ Qi
    den = np.sum(GQ * G, axis=1)
    zero = DEN_REL * (Qi[0, 0] + Qi[1, 1]) * (G[:, 0] * G[:, 0] + G[:, 1] * G[:, 1])
    lam = r0 / np.where(den > zero, den, np.inf)
    C1 = u0[None, :] - lam[:, None] * GQ
    ok = (lam > 0) & np.all(C1 @ G.T <= (g + slack)[None, :], axis=1)
    if np.any(ok):
        C1 = C1[ok]
        return C1[np.argmin(0.5 * np.einsum("ij,jk,ik->i", C1, Q, C1) + C1 @ q)]
    # two active rows: the cheapest feasible vertex
    C = _pairs(G, g)
    ok = _feasible(C, G, g, tol) if len(C) else np.zeros(0, bool)
    if not np.any(ok):
        return None
    C = C[ok]
    cost = 0.5 * np.einsum("ij,jk,ik->i", C, Q, C) + C @ q
    return C[np.argmin(cost)]


def lp2(c, G, g, tol: float = FEAS_TOL, box=None):
    """Solve ``min c·u  s.t.  G u <= g`` for u ∈ R² over a bounded feasible set (vertex enumeration)."""
    if box is not None:
        G, g = prune(G, g, box)
    C = _pairs(G, g)
    ok = _feasible(C, G, g, tol) if len(C) else np.zeros(0, bool)
    if not np.any(ok):
        return None
    C = C[ok]
    return C[np.argmin(C @ c)]


# ------------------------------------------------------------------ the walk, compiled (issue 9, round 5)
def _walk_kernel(G, g, a, b, c, ia, ib, ic, q0, q1, tol):
    """:func:`_qp2_walk_py`'s walk on arrays, operation for operation (compiled by numba, no
    fastmath: the same IEEE operations in the same order, so the same bits). G (k, 2), g (k,)
    float64. Returns ``(code, x, y)``: code 0 the unconstrained minimiser, 1 one active row, 2 the
    walk's vertex, 3 a case the kernel leaves to the Python walk (the full enumeration, a vertex
    with more than two lines through it); x, y the answer for codes 0–2."""
    inf = np.inf
    m = g.shape[0]
    u0, u1 = -(ia * q0 + ib * q1), -(ib * q0 + ic * q1)
    if tol >= 0:
        met0 = True
        for i in range(m):
            r0, r1, gi = G[i, 0], G[i, 1], g[i]
            v = r0 * u0 + r1 * u1
            ag = abs(gi)
            if v > gi and v > gi + tol * (ag if ag > 1.0 else 1.0):
                met0 = False
                break
        if met0:
            return 0, u0, u1
    zero = DEN_REL * (ia + ic)
    li = np.empty(m)
    ci = np.empty(m, np.int64)            # the candidates' rows, in row order, then sorted by cost
    cc = np.empty(m)
    cx = np.empty(m)
    cy = np.empty(m)
    nc = 0
    met = True
    for i in range(m):
        r0, r1, gi = G[i, 0], G[i, 1], g[i]
        ag = abs(gi)
        li[i] = gi + tol * (ag if ag > 1.0 else 1.0)
        s = r0 * u0 + r1 * u1
        if s > li[i]:
            met = False
        e = s - gi
        if not e > 0:
            continue
        w0, w1 = ia * r0 + ib * r1, ib * r0 + ic * r1
        den = r0 * w0 + r1 * w1
        lam = e / den if den > zero * (r0 * r0 + r1 * r1) else 0.0
        if lam > 0:
            x, y = u0 - lam * w0, u1 - lam * w1
            ct = 0.5 * (a * x * x + 2 * b * x * y + c * y * y) + q0 * x + q1 * y
            if ct < inf:
                # insertion by (cost, row): the order of Python's sort of (cost, row, x, y) tuples
                j = nc
                while j > 0 and ct < cc[j - 1]:
                    cc[j], ci[j], cx[j], cy[j] = cc[j - 1], ci[j - 1], cx[j - 1], cy[j - 1]
                    j -= 1
                cc[j], ci[j], cx[j], cy[j] = ct, i, x, y
                nc += 1
    if met:
        return 0, u0, u1
    for t in range(nc):
        x, y = cx[t], cy[t]
        ok = True
        for k in range(m):
            if G[k, 0] * x + G[k, 1] * y > li[k]:
                ok = False
                break
        if ok:
            return 1, x, y
    nn = np.empty(m)
    for k in range(m):
        nn[k] = G[k, 0] * G[k, 0] + G[k, 1] * G[k, 1]
    mx = nn[0]
    for k in range(1, m):                 # max(nn) as the builtin picks (the first of equals; NaN kept first)
        if nn[k] > mx:
            mx = nn[k]
    big = math.sqrt(mx) * PAR_REL
    found = False
    bx, by, bc = 0.0, 0.0, inf
    for t in range(nc):
        if cc[t] >= bc:
            break
        i, x, y = ci[t], cx[t], cy[t]
        r0, r1 = G[i, 0], G[i, 1]
        ni = math.sqrt(nn[i])
        thm = big * ni
        nthm = -thm
        d0, d1 = -r1, r0
        lo, hi, klo, khi = -inf, inf, -1, -1
        for k in range(m):
            if k == i:
                continue
            s0, s1, lk = G[k, 0], G[k, 1], li[k]
            al = s0 * d0 + s1 * d1
            be = lk - (s0 * x + s1 * y)
            if al > thm or (al > 0.0 and al > math.sqrt(nn[k]) * PAR_REL * ni):
                tt = be / al
                if tt < hi:
                    hi, khi = tt, k
                    if lo > hi:
                        break
            elif al < nthm or (al < 0.0 and -al > math.sqrt(nn[k]) * PAR_REL * ni):
                tt = be / al
                if tt > lo:
                    lo, klo = tt, k
                    if lo > hi:
                        break
            elif be < 0:
                lo, hi = 1.0, 0.0
                break
        if lo > hi:
            continue
        if lo > 0:
            k = klo
        elif hi < 0:
            k = khi
        else:
            return 3, 0.0, 0.0
        if k < 0:
            continue
        ii, kk = (i, k) if i < k else (k, i)
        a0, a1, gA = G[ii, 0], G[ii, 1], g[ii]
        b0, b1, gB = G[kk, 0], G[kk, 1], g[kk]
        dd = a0 * b1 - a1 * b0
        if abs(dd) <= DET_REL * (math.sqrt(nn[ii]) * math.sqrt(nn[kk])):
            return 3, 0.0, 0.0
        vx, vy = (gA * b1 - a1 * gB) / dd, (a0 * gB - gA * b0) / dd
        for k2 in range(m):
            if G[k2, 0] * vx + G[k2, 1] * vy > li[k2]:
                return 3, 0.0, 0.0
        vc = 0.5 * (a * vx * vx + 2 * b * vx * vy + c * vy * vy) + q0 * vx + q1 * vy
        if vc < bc:
            found = True
            bx, by, bc = vx, vy, vc
    if not found:
        return 3, 0.0, 0.0
    na = 0
    for k in range(m):
        e = abs(G[k, 0] * bx + G[k, 1] * by - g[k])
        if e <= ACT_REL * abs(g[k]) or e * e <= _ACT2 * nn[k]:
            na += 1
    if na > 2:
        return 3, 0.0, 0.0
    return 2, bx, by


_WALK = kernels.Kernel(_walk_kernel)
