"""Round 12's passes (runtime/kernels_pass.py, runtime/safety.py, runtime/batch.py) against the code
they replace, kept here verbatim as oracles, bit for bit.

* ``kernels_pass._after_select``'s far bounds written out for d = 2 on scalars, against the kernel
  of main ebf4124 (``_after_select_v11`` below, run as Python; the new kernel run both compiled and
  as Python), on random compact tables with ties on every radius (``test_pass_kernels._tables``),
  cells on the new reference (‖D‖ = 0: the 1e-12 floor) and within 1e-13 of it, a box, a flat tube
  (zero widths), one vertex, a NaN vertex, and 3-D (the generic loop); and its relay window taken
  without the bit set (every place eligible: the window's places directly; else the ranks counted
  along the places), against the same kernel, with some and with every cell eligible, windows that
  wrap around, and windows longer than a row;
* the small paths' 2-D box written out (``separation._width`` and ``batch._far_bounds`` for four
  vertices: max, min and the finiteness sum without lists) against ebf4124's code, on vertex sets
  and directions with ties, ±0, flat shapes, huge, infinite and NaN values; ``certify_list`` with the
  Euclidean direction's width computed once, against ebf4124's (``test_pass_fast5._certify_case``);
* ``safety.Evidence.step`` with its certificates packed in one compiled sweep, against ebf4124's
  ``step`` (kept here as ``_step_v11``), step after step on random certificates.

Bits are compared as int64 views (a zero's sign and a NaN's payload count).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from test_pass_fast5 import _certify_case
from test_pass_kernels import COMM, DELTA, RELAY_AGE, RELAY_R, _tables

from setsynth.runtime import kernels, kernels_pass, safety, separation
from setsynth.runtime.batch import _far_bounds, evidence_limit
from setsynth.runtime.knowledge import RELAY_MAX
from setsynth.runtime.separation import DOTS, Shape, _dot

_order_update = kernels_pass._order_update_py     # (the oracle's helpers, run as Python)
_pop32 = kernels_pass._pop32_py


def _bits(x):
    x = np.ascontiguousarray(x)
    return x.view(np.int64) if x.dtype == np.float64 else x


def _same(x, y):
    return x.shape == y.shape and x.dtype == y.dtype and np.array_equal(_bits(x), _bits(y))


# ------------------------------------------------------------------ the oracle: main ebf4124's kernel
def _after_select_v11(t, Rn, C, ts, fz, sa, sb, su, uid, cnt, perm, pc, keep, rows_off, V, delta, lim, radius, lo_ts,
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
    cr = np.empty(min(cap, n * rmax) if do_relay else 0, np.int64)
    br = np.zeros((K + 31) // 32, np.int64)          # one row's relay-eligible places (in id order), as bits
    foff = np.zeros(n + 1, np.int64)
    roff = np.zeros(n + 1, np.int64)
    D = np.empty(d)
    mf = 0
    mr = 0
    for a in range(n):
        k = cnt[a]
        w1 = (k + 31) // 32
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
        for wd in range(w1):              # the relay-eligible places, 32 a word of bits
            bits = 0
            for e in range(wd * 32, min(k, wd * 32 + 32)):
                el = np.int64(FL[e] >> 1)
                bits |= el << (e & 31)
                m += el
            br[wd] = bits
        if do_far:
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
            c0 = 0                                        # eligible places before this word
            for wd in range(w1):
                bits = br[wd]
                if bits == 0:
                    continue
                c1 = c0 + _pop32(bits)
                if (c0 < a1 and c1 > a0) or (c0 < b1 and c1 > b0):
                    p = c0
                    while bits:
                        low = bits & -bits
                        bits ^= low
                        if (a0 <= p and p < a1) or (b0 <= p and p < b1):
                            cr[mr] = perm[a, wd * 32 + _pop32(low - 1)]
                            mr += 1
                        p += 1
                c0 = c1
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



def _vertices(kind, d):
    if kind == "flat":                                        # all vertices on one point: zero widths
        return np.full((4, d), 0.25)
    if kind == "one":
        return np.full((1, d), -0.5)
    V = np.array(np.meshgrid(*[[-0.75, 0.75]] * d)).reshape(d, -1).T
    V = np.vstack([V, np.zeros((1, d))])
    if kind == "nan":
        V[2, 1] = np.nan
    if kind == "nan0":
        V[0, 0] = np.nan
    return V


@pytest.mark.parametrize("d,kind,seed", [(2, "box", 0), (2, "flat", 1), (2, "one", 2), (2, "nan", 3), (2, "nan0", 4),
                                         (3, "box", 5), (2, "box", 6)])
def test_far_bounds_written_out_equal_the_old_kernel(d, kind, seed):
    rng = np.random.default_rng(1200 + seed)
    n, K, t = 10, 48, 9
    tab, cnt, R, Rn, sh = _tables(rng, n, K, d, t)
    uid, C, ts, fz, sa, sb, su = tab
    for a in range(1, n - 1):                                 # cells on the new reference, and just off it
        if cnt[a] > 3:
            C[a, 0] = Rn[a]
            C[a, 1] = Rn[a] + 1e-13
            C[a, 2] = Rn[a] - np.array([3e-13] + [0.0] * (d - 1))
    if seed == 6:                                             # large and tiny scales
        C *= 1e150
        Rn = Rn * 1e150
    V = _vertices(kind, d)
    keep = rng.random((n, K)) < 0.25
    rows_off = np.concatenate([[0], np.cumsum(rng.integers(0, 4, n))]).astype(np.int64)
    lim = evidence_limit(sh, sh.radius, COMM) * (1e150 if seed == 6 else 1.0)
    own = rng.integers(0, 3 * K, n)
    lo = max(t - RELAY_AGE, 0)
    kernels_pass._link()
    nfar = 0
    nall = 0
    for do_far, do_relay, rmax, every in ((True, True, RELAY_MAX, False), (True, True, 4, False),
                                          (True, False, 1, False), (False, True, 3, False), (True, True, 4, True),
                                          (False, True, 7, True), (True, True, K, True)):
        # every: every cell relay-eligible (the radius spans the table, the oldest step −1): m = k
        radius, lo_ts = (1e300, -1) if every else (RELAY_R, lo)
        outs = []
        for f in (_after_select_v11, kernels_pass._after_select.py) + ((kernels_pass._after_select,)
                                                                         if kernels.enabled() else ()):
            perm, pc = np.zeros((n, K), np.int32), np.zeros(n, np.int64)
            with np.errstate(all="ignore"):
                outs.append(f(t, Rn, C, ts, fz, sa, sb, su, uid, cnt, perm, pc, keep, rows_off, V, DELTA, lim,
                              radius, lo_ts, rmax, do_far, do_relay, own))
        old = outs[0]
        foff = old[4]
        far = np.array([e for a in range(n) for e in range(rows_off[a + 1] + foff[a], rows_off[a + 1] + foff[a + 1])],
                       np.int64)
        for new in outs[1:]:
            for x, y in zip(old[:4], new[:4]):                # (the rows' slots are left unset: not compared)
                assert len(x) == len(y) and _same(x[far], y[far])
            assert all(_same(x, y) for x, y in zip(old[4:], new[4:]))
        if do_relay:                                          # the guard's power: windows, wrapped ones too
            per = np.diff(old[6])
            if every:
                assert (per == np.minimum(rmax, cnt)).all() and (per == rmax).any()
                nall += 1
        if do_far:
            nfar = max(nfar, len(far))
            b = old[1][far]
            # the guard's power: far cells, among them cells on the reference (the floor of ‖D‖)
            assert len(far) > 20 and (kind not in ("nan", "nan0") or np.isnan(b).any() == (kind == "nan0"))
    assert nfar > 20 and nall == 3


# ------------------------------------------------------------------ the small paths' oracles (ebf4124)
def _width_v11(V, n) -> float:
    if len(n) == 2:
        n0, n1 = n
        P = [n0 * v0 + n1 * v1 for v0, v1 in V]
    elif len(n) == 3:
        n0, n1, n2 = n
        P = [n0 * v0 + n1 * v1 + n2 * v2 for v0, v1, v2 in V]
    else:
        P = [_dot(n, v) for v in V]
    hi, lo = max(P), min(P)
    t = sum(P)
    if hi - lo > 0.0 and t - t == 0.0:
        return hi - lo
    p = np.array(P)
    return float(p.max() - p.min())


def _far_bounds_v11(sel, row, r, dk, ak, V, delta) -> list:
    out = []
    if len(r) == 2:
        r0, r1 = r
        for _, j in sel:
            c0, c1 = row[j]
            x = dk[j]
            if not x > 1e-12:
                x = 1e-12
            e0, e1 = (r0 - c0) / x, (r1 - c1) / x
            P = [e0 * v0 + e1 * v1 for v0, v1 in V]
            w = max(P) - min(P)
            if not w > 0.0:
                w = _width_v11(V, (e0, e1))
            out.append(e0 * r0 + e1 * r1 - (e0 * c0 + e1 * c1 + delta * ak[j]) - w)
        return out
    d = len(r)
    dot = DOTS.get(d, _dot)
    for _, j in sel:
        c = row[j]
        x = dk[j]
        if not x > 1e-12:
            x = 1e-12
        E = [(r[i] - c[i]) / x for i in range(d)]
        out.append(dot(E, r) - (dot(E, c) + delta * ak[j]) - _width_v11(V, E))
    return out


def _fbits(xs) -> list:
    return np.array(xs, float).view(np.int64).tolist()


SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-300, -1e-300, 1e300, -1e300, np.inf, -np.inf, np.nan, 0.6000000000000001, 0.6]


def _vertex_sets(rng):
    """Lists of vertex tuples (2-D): boxes, with ties, flat (a segment, a point), ±0, huge, infinite
    and NaN coordinates, and sizes other than 4 (the written-out code takes exactly 4)."""
    out = [[(-0.6000000000000001, -0.6), (0.6, -0.6), (0.6, 0.6000000000000001), (-0.6, 0.6)],
           [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)],
           [(0.0, 0.0), (-0.0, 0.0), (0.0, -0.0), (-0.0, -0.0)],          # a point: zero widths (±0)
           [(-1.0, 0.0), (1.0, 0.0), (1.0, 0.0), (-1.0, 0.0)],            # a segment
           [(1e300, 1e300), (-1e300, 1e300), (1e300, -1e300), (-1e300, -1e300)],
           [(np.inf, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 0.0)],
           [(np.nan, 0.0), (0.0, 1.0), (1.0, 0.0), (0.0, 0.0)],
           [(0.0, 1.0), (1.0, 0.0), (0.0, 0.0), (np.nan, 0.0)],
           [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0)],
           [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0), (0.0, 0.0)]]
    for _ in range(20):
        out.append([tuple(float(x) for x in rng.choice(SPECIAL, 2)) if rng.random() < 0.3 else
                    tuple(rng.normal(size=2).tolist()) for _ in range(4)])
    return out


def _directions(rng, k):
    n = [tuple(x) for x in rng.normal(size=(k, 2)).tolist()]
    n += [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -0.0), (0.0, 0.0), (np.nan, 1.0), (np.inf, 0.0), (1e300, 1e300),
          (2 ** -0.5, 2 ** -0.5), (-(2 ** -0.5), 2 ** -0.5)]
    n += [tuple(float(x) for x in rng.choice(SPECIAL, 2)) for _ in range(40)]
    return n


def test_width_written_out_equals_the_old_code():
    rng = np.random.default_rng(1210)
    for V in _vertex_sets(rng):
        for n in _directions(rng, 60):
            with np.errstate(all="ignore"):
                assert _fbits([separation._width(V, n)]) == _fbits([_width_v11(V, n)]), (V, n)
    # the guard's power: widths > 0, zero widths, NaN and ∞ all met on the written-out path
    with np.errstate(all="ignore"):
        got = {_fbits([separation._width(V, n)])[0] for V in _vertex_sets(rng)[:8] for n in _directions(rng, 5)}
    assert {_fbits([0.0])[0], _fbits([np.inf])[0]} <= got and any(
        np.isnan(np.array([x]).view(float))[0] for x in got)


def test_far_bounds_written_out_equal_the_old_code():
    rng = np.random.default_rng(1211)
    delta = 0.3219820145537252
    for V in _vertex_sets(rng):
        for _ in range(6):
            K = 12
            r = rng.normal(size=2) * rng.choice([1.0, 1e-200, 1e200])
            row = (r + rng.normal(size=(K, 2)) * rng.choice([1e-14, 1.0, 10.0], (K, 1))).tolist()
            row[0] = r.tolist()                                       # on the reference: the 1e-12 floor
            row[1] = [r[0] + 1e-13, r[1]]
            if rng.random() < 0.3:
                row[2] = [np.nan, 0.0]
            rl = r.tolist()
            dk = [float(np.sqrt((c[0] - rl[0]) * (c[0] - rl[0]) + (c[1] - rl[1]) * (c[1] - rl[1]))) for c in row]
            ak = rng.integers(0, 30, K).tolist()
            sel = [(int(u), j) for u, j in zip(rng.permutation(K), range(K))]
            with np.errstate(all="ignore"):
                assert _fbits(_far_bounds(sel, row, rl, dk, ak, V, delta)) == \
                    _fbits(_far_bounds_v11(sel, row, rl, dk, ak, V, delta))


def _certify_list_v11(shape: Shape, r0s, Cs, ages, alpha_min: float, delta: float, sides=None):
    """:func:`certify_rows` row by row on Python floats (the same bits): ``r0s``, ``Cs`` (k,) of
    sequences of d floats (one reference per row), ``ages`` (k,) ints or floats, ``sides`` None or
    ``(S, b, valid)`` (k,) lists. Returns ``(N, Q, rhs)``: lists (k,) of d-tuples and floats; row k
    is ``−N[k]·r <= −rhs[k]``."""
    _, _, V, W, _, WS, _ = separation._cache(shape)
    W0 = W[0]
    d = len(W0)
    dot = DOTS.get(d, _dot)
    alpha_min, delta = float(alpha_min), float(delta)
    sqrt = math.sqrt
    Ns, Qs, rhs = [], [], []
    for k in range(len(Cs)):
        r, c = r0s[k], Cs[k]
        D = [r[i] - c[i] for i in range(d)]
        nrm = sqrt(dot(D, D))
        E = tuple([x / nrm for x in D]) if nrm > 1e-12 else W0      # (D / max(nrm, 1e-12))
        if d == 2:                                  # the candidates' gaps D·w − σ(w), written out
            D0, D1 = D
            gW = [D0 * w0 + D1 * w1 - sw for w0, w1, sw in WS]
        elif d == 3:
            D0, D1, D2 = D
            gW = [D0 * w0 + D1 * w1 + D2 * w2 - sw for w0, w1, w2, sw in WS]
        else:
            gW = [dot(D, w[:d]) - w[d] for w in WS]
        gb = max(gW)                                # the first of the largest: argmax's
        sg = sum(gW)
        if sg == sg:                                # (no NaN)
            j = gW.index(gb)
        else:                                       # a NaN (or ±inf): argmax's first NaN, else its first max
            nan = [i for i, x in enumerate(gW) if x != x]
            j = nan[0] if nan else int(np.argmax(gW))
            gb = gW[j]
        n = E if dot(D, E) - _width_v11(V, E) >= gb else W[j]
        q = dot(n, c) + delta * float(ages[k])
        wn = _width_v11(V, n)
        if sides is not None and sides[2][k]:
            sn = tuple([-x for x in sides[0][k]])
            qs = -float(sides[1][k])
            ws = _width_v11(V, sn)
            if dot(sn, r) - qs - ws > dot(n, r) - q - wn:
                n, q, wn = sn, qs, ws
        Ns.append(n)
        Qs.append(q)
        rhs.append(q + wn + alpha_min + separation.MARGIN)
    return Ns, Qs, rhs



@pytest.mark.parametrize("d,seed,flat", [(2, 0, False), (3, 1, False), (2, 2, True), (2, 3, False)])
def test_certify_list_equals_the_old_code(d, seed, flat):
    """E's width computed once (certify_list's chosen direction E), against ebf4124's code: rows with
    the Euclidean direction chosen (ties with the best candidate too), a candidate, a side promise,
    centres on the reference (E = W[0]), a flat tube, and non-finite centres."""
    rng = np.random.default_rng(1220 + seed)
    sh, r0, C, ages, S, b, valid, kind = _certify_case(rng, d, 300, flat)
    if seed == 3:
        C[5, 0], C[6, 1], S[7] = np.inf, np.nan, np.nan
        valid[7] = True
    args = (sh, r0.tolist(), C.tolist(), ages.tolist(), 0.5, 0.3219820145537252, (S.tolist(), b.tolist(),
                                                                                     valid.tolist()))
    with np.errstate(all="ignore"):
        new, old = separation.certify_list(*args), _certify_list_v11(*args)
    for x, y in zip(new, old):
        assert _fbits(np.array(x, float).ravel()) == _fbits(np.array(y, float).ravel())
    E = [n for n, (r, c) in zip(new[0], zip(r0.tolist(), C.tolist())) if not any(n == tuple(w) for w in sh.W.tolist())]
    assert len(E) > 20 or flat                                # (the guard's power: E chosen, its width reused)


# ------------------------------------------------------------------ Evidence.step (oracle: ebf4124's step)
def _step_v11(self, t: int, P, records, flat=None, pairs=None) -> None:
    """``records[k]`` is agent row k's ``last`` dict (action, ids, bound, ages).

    ``flat`` (the batched path): the same evidence as one array per field, grouped by agent
    row — ``(A (E,) agent rows, ids (E,), bound (E,), ages (E,))`` (``batch.Step.after``); the
    records then give only the action. The rows are those the records would give.
    ``pairs``: the unordered pairs of rows of ``P`` within the radius (``Network.near_pairs``,
    the same radius; an array (k, 2) or a list of pairs), if known."""
    if not self.enabled:
        return
    if self._py and self.L <= safety.SMALL_TEAM and -2 ** 31 <= t < 2 ** 31:
        if self._step_small(t, P, records, flat, pairs):
            return
    L, rowof = self.L, self._rowof
    moved = np.fromiter((rec.get("action") != "hold" for rec in records), bool, len(records))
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
    if pairs is not None:
        pr = pairs
    else:
        pr = safety.cKDTree(P).query_pairs(self.radius, output_type="ndarray") if L > 1 else np.zeros((0, 2), int)
    pr = np.asarray(pr, np.int64).reshape(-1, 2)
    pk = np.sort(np.minimum(pr[:, 0], pr[:, 1]) * L + np.maximum(pr[:, 0], pr[:, 1]))
    i, j = np.divmod(pk, L)
    if len(ck) >= safety.COMPILED and safety.kernels.path() == "numba":
        # the same choices and memory in two compiled sweeps over sorted keys
        ko, o = safety._sort_by_key(ck)
        ck, cb, cby, cage = safety._first_max_sorted(ko, o, b, me, ag, self.ids)
        bound, by, age, self.key, self.bound, self.by, self.age = safety._pair_memory(
            pk, moved, L, ck, cb, cby, cage, self.key, self.bound, self.by, self.age)
    else:
        bound, by, age = self._numpy_pairs(pk, i, j, moved, ck, b, me, ag)
    if len(pk):
        blk = np.empty(len(pk), dtype=safety._DTYPE)
        blk["t"], blk["uav_i"], blk["uav_j"] = t, self.ids[i], self.ids[j]
        blk["bound"], blk["by"], blk["age"] = bound, by, age
        self.rows.append(blk)           # (after the small path's pending rows: the property)


def _evidence_pair(rng, L):
    sh = Shape(np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]))
    ids = sorted(rng.choice(np.arange(1, 5 * L), L, replace=False).tolist())
    starts = {u: rng.uniform(0, 3 * L ** 0.5, 2) for u in ids}
    return ids, safety.Evidence(ids, starts, sh, 4.0), safety.Evidence(ids, starts, sh, 4.0)


@pytest.mark.skipif(not kernels.enabled(), reason="numba not installed (extra 'fast') or SETSYNTH_JIT=0")
@pytest.mark.parametrize("L,compiled", [(40, 0), (200, 0), (200, 900)])
def test_packed_certificates_equal_the_old_step(L, compiled, monkeypatch):
    """Evidence.step with its certificates packed in one sweep (safety._packed_keys) against ebf4124's
    step, step after step: the /safety rows and the pair memory bit for bit, with held agents,
    every pair certified any number of times, NaN, −inf and tied bounds, unknown ids (no row: the
    keys do not pack, the numpy code decides), steps where nobody moved, and COMPILED's threshold
    met and not met by the moved certificates."""
    monkeypatch.setattr(safety, "COMPILED", compiled)
    monkeypatch.setattr(safety.kernels, "path", lambda: "numba")
    calls = []
    kern = safety._packed_keys
    monkeypatch.setattr(safety, "_packed_keys", lambda *a: calls.append(kern(*a)) or calls[-1])
    rng = np.random.default_rng([1230, L, compiled])
    ids, new, old = _evidence_pair(rng, L)
    allp = np.array([(a, b) for a in range(L) for b in range(a + 1, L)], np.int64).reshape(-1, 2)
    for t in range(10):
        moved = rng.random(L) < (0.0 if t == 3 else 0.3 if t == 5 else 0.8)
        E = int(rng.integers(0, 12 * L))
        A = np.sort(rng.integers(0, L, E))
        other = (A + rng.integers(1, L, E)) % L
        fid = np.asarray(ids)[other]
        if t in (4, 7):                                          # an id without a row (rowof: −1)
            fid[rng.integers(0, E, 3)] = next(u for u in range(1, 5 * L) if u not in set(ids))
        bound = np.round(rng.uniform(-1, 2, E), 1)
        bound[rng.random(E) < 0.05] = np.nan
        bound[rng.random(E) < 0.05] = -np.inf
        ages = rng.integers(0, 4, E)
        pairs = allp[rng.random(len(allp)) < 0.4]
        pairs = pairs[rng.permutation(len(pairs))][:, ::(1 if t % 2 else -1)]
        recs = [{"action": "dmpc" if m else "hold"} for m in moved]
        new.step(t, None, recs, (A, fid, bound, ages), pairs=pairs)
        _step_v11(old, t, None, recs, (A, fid, bound, ages), pairs=pairs)
        a, b = new.table(), old.table()
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), t
        for x, y in zip((new.key, new.bound, new.by, new.age), (old.key, old.bound, old.by, old.age)):
            assert x.dtype == y.dtype and _same(x, y), t
    # the guard's power: the packed branch taken, and declined (unknown ids; too few certificates)
    took = [ok and len(c) >= compiled for ok, c, _ in calls]
    assert sum(took) >= 4 and not all(ok for ok, _, _ in calls) and (compiled == 0 or not all(took))
