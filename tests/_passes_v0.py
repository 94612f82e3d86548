"""The passes' selection kernels as they were before session 10 (runtime/kernels_pass.py at main 81465ed),
kept verbatim as plain Python functions: the reference that tests/test_pass_fast5.py compares the
new kernels with, bit for bit (run in Python on small tables: slow, exact). Not collected by pytest.
"""
import numpy as np

from setsynth.runtime.kernels_pass import SCREEN0, SCREEN1
from setsynth.runtime.kernels_pass import _order_update_py as _order_update
from setsynth.runtime.kernels_pass import _pop32_py as _pop32
from setsynth.runtime.kernels_pass import _sort_by_uid_py as _sort_by_uid


def rows_select_v0(t, R, C, ts, fz, uid, cnt, perm, pc, delta, rhs, keep):
    n, K, d = C.shape
    _order_update(uid, cnt, perm, pc)
    cap = 0
    for a in range(n):
        cap += cnt[a]
    A = np.empty(cap, np.int64)
    c = np.empty(cap, np.int64)
    ag = np.empty(cap, np.int64)
    off = np.zeros(n + 1, np.int64)
    # the screen (SCREEN below): a cell whose squared distance exceeds (rhs + δ a)² (1 + SCREEN)
    # fails the exact test, whatever the rounding; the others take the exact test
    scr = rhs >= 1e-100 and rhs < 1e100 and delta >= 0.0
    m = 0
    for a in range(n):
        lo = m
        k = cnt[a]
        for j in range(k, K):
            keep[a, j] = False
        for j in range(k):                # in column (memory) order; the few selected sorted by id below
            s = ts[a, j]
            f = fz[a, j]
            age = t - (s if s >= f else f)
            if age < 0:
                age = 0
            x = C[a, j, 0] - R[a, 0]
            acc = x * x
            for i in range(1, d):
                x = C[a, j, i] - R[a, i]
                acc = acc + x * x
            u = delta * age
            if scr:
                w = rhs + u
                if acc > w * w * SCREEN1:
                    keep[a, j] = False
                    continue
            ok = np.sqrt(acc) - u <= rhs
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



def after_select_v0(t, Rn, C, ts, fz, sa, sb, su, uid, cnt, perm, pc, keep, rows_off, V, delta, lim, radius, lo_ts,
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
    cf = np.empty(K if do_far else 0, np.int64)      # one row's far cells (columns, in id order)
    dcol = np.empty(K if do_far else 0)              # one row's far distances and ages, by column
    acol = np.empty(K if do_far else 0, np.int64)
    flag = np.zeros(K, np.uint8)                     # one row's cells: 1 far, 2 relay-eligible, by column
    cr = np.empty(min(cap, n * rmax) if do_relay else 0, np.int64)
    br = np.zeros((K + 31) // 32, np.int64)          # one row's relay-eligible places (in id order), as bits
    foff = np.zeros(n + 1, np.int64)
    roff = np.zeros(n + 1, np.int64)
    D = np.empty(d)
    # the screens on the squared distance (SCREEN): far, a cell beyond (lim + δ a)² (1 + SCREEN) fails;
    # relay, a cell within radius² (1 − SCREEN) passes, one beyond radius² (1 + SCREEN) fails; the
    # exact test decides every other cell
    scr = lim >= 1e-100 and lim < 1e100 and delta >= 0.0
    r2lo, r2hi = -1.0, np.inf
    if radius >= 1e-100 and radius < 1e100:
        r2lo = radius * radius * SCREEN0
        r2hi = radius * radius * SCREEN1
    mf = 0
    mr = 0
    for a in range(n):
        k = cnt[a]
        w1 = (k + 31) // 32
        for j in range(k):                # the tests, in column (memory) order
            x = C[a, j, 0] - Rn[a, 0]
            acc = x * x
            for i in range(1, d):
                x = C[a, j, i] - Rn[a, i]
                acc = acc + x * x
            fl = 0
            if do_far and not keep[a, j]:
                s = ts[a, j]
                f = fz[a, j]
                age = t - (s if s >= f else f)
                if age < 0:
                    age = 0
                w = lim + delta * age
                if not (scr and acc > w * w * SCREEN1):
                    dist = np.sqrt(acc)
                    if dist <= w:
                        fl = 1
                        dcol[j] = dist
                        acol[j] = age
            if do_relay and ts[a, j] >= lo_ts and acc <= r2hi:
                if acc <= r2lo or np.sqrt(acc) <= radius:
                    fl |= 2
            flag[j] = fl
        fixed = False
        while True:                       # the selections in id order (the Order); twice if it was stale
            nf = 0
            m = 0
            chk = 0
            prev = -1 << 62
            srt = True
            for wd in range(w1):          # 32 places a word of relay bits
                bits = 0
                for e in range(wd * 32, min(k, wd * 32 + 32)):
                    j = perm[a, e]
                    chk += j
                    u = uid[a, j]
                    if u >= 0:            # (pads, id −1, swept when cnt is not known: never selected)
                        if u <= prev:
                            srt = False
                        prev = u
                    fl = flag[j]
                    if fl & 1:
                        cf[nf] = j
                        nf += 1
                    el = np.int64(fl >> 1)    # (int64: a uint8 shifted by up to 31 would wrap, NEP 50)
                    bits |= el << (e & 31)
                    m += el
                br[wd] = bits
            if chk != k * (k - 1) // 2:
                raise RuntimeError("kernels_pass.Order is not a permutation of a row's columns (a Store "
                                   "row changed other than by appending columns)")
            if srt or fixed:
                break
            keys = np.empty(k, np.int64)  # a stale order: the row's sorted by id again
            for e in range(k):
                keys[e] = uid[a, perm[a, e]]
            o = np.argsort(keys, kind="mergesort")
            old = perm[a, :k].copy()
            for e in range(k):
                perm[a, e] = old[o[e]]
            fixed = True
        if do_far:
            for e in range(nf):                           # the bound along the Euclidean direction
                j = cf[e]
                for i in range(d):
                    D[i] = Rn[a, i] - C[a, j, i]
                nn = dcol[j]                              # (‖D‖: the distance above, the same bits)
                den = nn if nn >= 1e-12 else 1e-12
                for i in range(d):
                    D[i] = D[i] / den
                q = D[0] * C[a, j, 0]
                er = D[0] * Rn[a, 0]
                for i in range(1, d):
                    q = q + D[i] * C[a, j, i]
                    er = er + D[i] * Rn[a, i]
                q = q + delta * acol[j]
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
                ag[w] = acol[j]
                AA[w] = a
                mf += 1
        if do_relay:
            # the m eligible, by id; when more than rmax, the rotating window over them staggered by
            # the relayer's own id: places o, ..., o + rmax − 1 (mod m) among them, in increasing order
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
    # the relayed cells packed (messages.Relay's columns: uid, ts, fz, su, ref, sa, sb)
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

