"""The batched inbox merge as compiled loops (issue 9; :mod:`~.kernels`, numba): the same Store as
:func:`~.batch.merge_inboxes`' numpy path, bit for bit, without its (k, W) gathers.

The numpy path pads every message's packed entries to W rows and gathers, for every delivery, its
W slots, then sorts out the winners with two scatter passes (:func:`~.knowledge.freshest`). Here
the merge is what its specification says (``Knowledge.read``, docs/method.md §7.8): a sequential
loop over the deliveries in the order (receiver, sender, step) and over each message's entries
(own first, then relayed), that writes an entry into the receiver's cell when its step is strictly
newer than the cell's *current* step — freshest wins, the first among equals, by construction.

Compiled passes, and the structural part in numpy between them:

1. :func:`message_index`: the distinct messages of the step (first appearance) and the message of
   every delivery, from the (sender, step) pairs (no sort). Python then takes each distinct
   message's packed block (``Message._block``, own entry first: rows of ``pack_blocks``' array on
   the batched path) and concatenates them into one float array ``B`` with offsets (about 1 000
   blocks of at most 17 rows at L = 1000: the (k, W) gathers are never made);
2. :func:`scan`: the sequential merge itself, for every entry about an *explicit* cell. An entry
   is first tested against the int32 step mirror ``tsm`` of its (receiver, UAV) cell (a lower
   bound of the cell's step, 2³¹ − 1 for the receiver itself: never beaten), then against the
   cell's step. An entry newer than ``tsm`` about an *implicit* cell is deferred, and the cell is
   listed to be made explicit (so is every delivery's implicit sender);
3. ``Store.insert`` (numpy) of the listed cells: rare after the first steps; the Store may grow
   (its arrays are copied: the writes of 2 are kept);
4. :func:`apply`: the sequential merge of the deferred entries. A cell is either explicit for the
   whole of 2 or implicit for the whole of 2, so each cell sees its entries in merge order either
   way: the result is the one sequential merge;
   For deliveries sorted by receiver (``Network.due``: always on the simulator's path) 2–4 are one
   pass, :func:`scan_fill`: at the end of each receiver's run its listed cells are made explicit
   as ``Store.insert`` makes them and its deferred entries merged, while its row is in cache; only
   the rows that do not fit the capacity K go to ``Store.insert`` (it grows the Store) and
   :func:`apply`. The same Store, bit for bit (an insertion's columns depend on its row only; the
   growth on the widest row, one of those passed on). ``Store.insert`` itself is compiled
   (:func:`insert_mark`, :func:`insert_write`) once a kernel has run in the process;
5. :func:`latest`: the latest message of every sender (``lt``; the indices of the winning deliveries
   are returned and ``lm``, an object array, is written in numpy) and the deliveries whose event
   logs carry events not applied yet (applied in Python, ``Knowledge.merge_events``). Sorted by
   (receiver, sender), a cell's deliveries are one run: its winner is the run's last delivery that
   raised ``lt``, no (n K) scratch array (in any other order, one is made).

*Sorts*: :func:`scan_fill` and :func:`insert_write` sort a row's new cells with their own
heapsort loop, not ``np.sort``. (While these kernels were edited and recompiled many times,
tests/test_knowledge_compact.py failed from step 110 on — its compiled rows pass differing from
the dense reference — in every process that had run the compiled insertion first, with ``np.sort``
in it, and passed with the own loop; later the ``np.sort`` version passed too, after fresh
compilations: the cause, perhaps stale numba disk caches, is not known. With the own loop
``insert_write`` took 0.43 ms a step over the first 20 grid steps at L = 1000, 0.45–0.58 ms with
``np.sort``: no measurable cost.)

Entries about a UAV without a team row (``row_of_uid`` −1: not in the team) are skipped, as
``Knowledge.read`` skips them (the batched runs never send one).

*Small steps* (:func:`merge_small`, plain Python, no numba): a step of at most
:data:`SMALL_ENTRIES` packed entries on ``merge_inboxes``' default numpy path is merged as the same
sequential loop on Python ints — the Store's step tables read as lists, every cell's last winning
entry written at the end in one numpy assignment per field — instead of the numpy small path's ~80
calls of ~1 µs (the reference mission: ~18 deliveries and ~90 entries a step, 0.087 -> 0.071 ms a
step). It declines (returns False before writing anything) a step that must make a cell explicit,
which the numpy path then merges: after the first steps the reference mission never makes one.

When (:func:`use`; the numbers in docs/method.md §7.8, "compiled merge",
``benchmarks/merge_kernel.py``): the compiled merge runs when numba is available
(``kernels.enabled()``) and the step has at least :data:`MIN_DELIVERIES` deliveries, or the
process has merged :data:`BUDGET` deliveries on numpy so far, or a compiled kernel already ran in
the process (``kernels.path() == "numba"``). The first compiled
call of a process costs ``import numba`` (~0.14 s CPU) and numba's start (~0.25–0.3 s); the merge's
own functions then load from the disk cache in ~0.02 s. Per step the compiled merge is faster at
every size measured (CPU: 0.19 → 0.07 ms at 86 deliveries, 80 → 20 ms at 70 761, L = 1000), but
a short run would not pay for numba's start: the reference mission (5 UAVs, 18 deliveries a step,
622 steps: 11 000 deliveries) would save 0.07 s for ~0.4 s, and stays on numpy without importing
numba — unless another kernel already paid the start; a 20-step run at L = 100 (4 800 deliveries a
step) stays on numpy too, a long one switches after ~110 steps.
"""
from __future__ import annotations

import numpy as np

from . import kernels

#: a step of at least this many deliveries takes the compiled merge at once (L = 1000: ~74 500; it
#: saves ~0.85 µs a delivery, ~28 ms at this size: numba's start is paid back within ~15 steps)
MIN_DELIVERIES = 1 << 15

#: once this many deliveries have been merged on numpy (~1.1 µs each: ~0.5 s, the price of numba's
#: start), the compiled merge is taken (rent or buy: a run never pays more than about twice the
#: cheaper of the two; docs/method.md §7.8, "compiled merge")
BUDGET = 1 << 19

_merged = 0
_NONE = np.zeros(0, np.int64)       # (no scratch: :func:`latest` makes one if a step needs it)


def use(deliveries: int) -> bool:
    """Take the compiled merge for a step of ``deliveries`` deliveries? (Counts the step.) The size
    tests come first: below them numba is not even imported."""
    global _merged
    ok, _merged = kernels.rent_or_buy(deliveries, MIN_DELIVERIES, _merged, BUDGET)
    return ok


@kernels.kernel
def message_index(S, TS, L):
    """The distinct messages of a step's deliveries and the message of each delivery.

    Parameters
    ----------
    S, TS : ndarray (k,) int64   sender rows and sending steps (k >= 1)
    L : int                      team size (sender rows < L)

    Returns
    -------
    first : ndarray (m,) int64   a delivery of each distinct message, in order of first appearance
    inv : ndarray (k,) int64     delivery k carries distinct message ``inv[k]``
    """
    k = len(S)
    lo, hi = TS[0], TS[0]
    for i in range(k):
        lo = min(lo, TS[i])
        hi = max(hi, TS[i])
    table = np.full((hi - lo + 1) * L, -1, np.int64)
    first = np.empty(k, np.int64)
    inv = np.empty(k, np.int64)
    m = 0
    for i in range(k):
        key = (TS[i] - lo) * L + S[i]
        if table[key] < 0:
            table[key] = m
            first[m] = i
            m += 1
        inv[i] = table[key]
    return first[:m], inv


@kernels.kernel
def scan(R, S, inv, boff, B, row_of_uid, pos, tsm, C, ts, fz, sa, sb, su):
    """The sequential merge of every entry into an explicit cell, in merge order; the entries about
    implicit cells and the cells to make explicit are returned (the structural part, in numpy).

    An entry can only win if its step beats the int32 mirror ``tsm`` of its (receiver, UAV) cell (a
    lower bound of the cell's step; 2³¹ − 1 for the receiver itself). Such an entry about an
    explicit cell is merged at once (strict ``>`` against the cell's current step: freshest wins,
    the first among equals); one about an implicit cell is deferred: the cell is made explicit
    first, and since a cell is either explicit or implicit for the whole step, its entries stay in
    merge order either way.

    Parameters
    ----------
    R, S : ndarray (k,) int64     receiver and sender rows of every delivery, in merge order
    inv : ndarray (k,) int64      the distinct message of every delivery
    boff : ndarray (m + 1,) int64 message i's packed entries are ``B[boff[i]:boff[i+1]]``
    B : ndarray (E, 5 + 2d) float packed entries (:class:`~.messages.Relay` columns), own first
    row_of_uid : ndarray int64    uid → team row (−1: none)
    pos, tsm : ndarray (n, L + 1) int32   the Store's column map and step mirror (tsm written)
    C, sa : ndarray (n, K, d) float; ts : (n, K) int64; fz, su : (n, K) int32; sb : (n, K) float
                                  the tables (written in place)

    Returns
    -------
    D : ndarray (c, 3) int64     receiver row, row of ``B`` and team row of every deferred entry, in
                                 merge order (for :func:`apply`)
    ins : ndarray (i, 2) int64   (receiver row, team row) cells to make explicit: every delivery's
                                 implicit sender and the deferred entries' cells (repeats possible:
                                 ``Store.insert`` skips them)
    """
    k = len(R)
    E = len(B)
    d = C.shape[2]
    nu = len(row_of_uid)
    U = np.empty(E, np.int64)                 # every packed entry's team row (−1: none) and step
    T = np.empty(E, np.int64)
    for j in range(E):
        uid = np.int64(B[j, 0])
        U[j] = row_of_uid[uid] if 0 <= uid < nu else -1
        T[j] = np.int64(B[j, 1])
    D = np.empty((max(16, k // 16), 3), np.int64)      # deferred entries, cells to make explicit:
    ins = np.empty((max(16, k // 16), 2), np.int64)    # (grown by doubling; rare after the first steps)
    nd = 0
    ni = 0
    for i in range(k):
        r = R[i]
        if pos[r, S[i]] < 0:
            if ni == len(ins):
                g = np.empty((2 * ni, 2), np.int64)
                g[:ni] = ins
                ins = g
            ins[ni, 0] = r
            ins[ni, 1] = S[i]
            ni += 1
        for j in range(boff[inv[i]], boff[inv[i] + 1]):
            u = U[j]
            if u < 0:
                continue
            t = T[j]
            if t > tsm[r, u]:
                c = pos[r, u]
                if c < 0:
                    if nd == len(D):
                        h = np.empty((2 * nd, 3), np.int64)
                        h[:nd] = D
                        D = h
                    D[nd, 0] = r
                    D[nd, 1] = j
                    D[nd, 2] = u
                    nd += 1
                    if ni == len(ins):
                        g = np.empty((2 * ni, 2), np.int64)
                        g[:ni] = ins
                        ins = g
                    ins[ni, 0] = r
                    ins[ni, 1] = u
                    ni += 1
                elif t > ts[r, c]:
                    for q in range(d):
                        C[r, c, q] = B[j, 4 + q]
                        sa[r, c, q] = B[j, 4 + d + q]
                    ts[r, c] = t
                    fz[r, c] = np.int64(B[j, 2])
                    sb[r, c] = B[j, 4 + 2 * d]
                    su[r, c] = np.int64(B[j, 3])
                    tsm[r, u] = t
    return D[:nd], ins[:ni]


@kernels.kernel
def scan_fill(R, S, inv, boff, B, row_of_uid, pos, tsm, C, ts, fz, sa, sb, su, cu, col_ids, cnt, ids, P):
    """:func:`scan`, :meth:`~.knowledge.Store.insert` and :func:`apply` in one pass, for deliveries
    sorted by receiver (every receiver's deliveries one run): the same Store, bit for bit.

    Within a receiver's run the entries are merged as :func:`scan` does (an entry about an implicit
    cell deferred, the cell listed: marked −2 in ``pos``, so listed once). At the end of the run
    its listed cells are made explicit as ``Store.insert`` makes them (appended after the row's
    explicit columns, by team row = by id, with the implicit values: the start, the pads' other
    values), if they fit in the row's capacity K, and its deferred entries merged in merge order as
    :func:`apply` does. A row whose cells do not fit returns them, and its deferred entries, to the
    caller (``Store.insert`` grows the Store, then :func:`apply`): an insertion's slots depend on
    its row only, and the growth on the widest row, which is one of those returned. Each cell is
    explicit or implicit for the whole of its receiver's run, so it sees its entries in merge order
    either way (the proof of :func:`scan`).

    Parameters
    ----------
    R, S, inv, boff, B, row_of_uid, pos, tsm, C, ts, fz, sa, sb, su : as :func:`scan` (R sorted)
    cu : ndarray (n, K) int32; col_ids : ndarray (n, K) int64; cnt : ndarray (n,) int64
                                  the Store's columns' team rows, ids and counts (written)
    ids : ndarray (L,) int64; P : ndarray (L, d) float   the team's ids and starts

    Returns
    -------
    D, ins : as :func:`scan`, for the rows that did not fit only (``ins`` without repeats; their
             cells left implicit, ``pos`` −1)
    """
    k = len(R)
    E = len(B)
    d = C.shape[2]
    K = C.shape[1]
    nu = len(row_of_uid)
    U = np.empty(E, np.int64)
    T = np.empty(E, np.int64)
    for j in range(E):
        uid = np.int64(B[j, 0])
        U[j] = row_of_uid[uid] if 0 <= uid < nu else -1
        T[j] = np.int64(B[j, 1])
    D = np.empty((16, 3), np.int64)            # (the rows that do not fit: grown by doubling)
    ins = np.empty((16, 2), np.int64)
    nd = 0
    ni = 0
    lu = np.empty(pos.shape[1], np.int64)      # the run's listed cells (team rows; at most L + 1)
    # the run's deferred entries (row of B, team row), at most the run's entries: sized for the longest
    # run before the merge, so that the entry loop allocates nothing: a growth inside the loop, however
    # rare, costs the loop ~20 % (numba's code for it is slower; L = 1000, the grid's scan_fill alone,
    # CPU, best of 5: 15.2 -> 12.6 ms at step 10, 11.6 -> 9.0 ms at step 18, 25.1 -> 20.2 at step 3)
    longest = 0
    i = 0
    while i < k:
        r = R[i]
        e = 0
        while i < k and R[i] == r:
            e += boff[inv[i] + 1] - boff[inv[i]]
            i += 1
        longest = max(longest, e)
    ld = np.empty((longest, 2), np.int64)
    i = 0
    while i < k:
        r = R[i]
        nl = 0
        nl_d = 0
        while i < k and R[i] == r:
            s = S[i]
            if pos[r, s] == -1:
                pos[r, s] = -2
                lu[nl] = s
                nl += 1
            for j in range(boff[inv[i]], boff[inv[i] + 1]):
                u = U[j]
                if u < 0:
                    continue
                t = T[j]
                if t > tsm[r, u]:
                    c = pos[r, u]
                    if c < 0:
                        if c == -1:
                            pos[r, u] = -2
                            lu[nl] = u
                            nl += 1
                        ld[nl_d, 0] = j
                        ld[nl_d, 1] = u
                        nl_d += 1
                    elif t > ts[r, c]:
                        for q in range(d):
                            C[r, c, q] = B[j, 4 + q]
                            sa[r, c, q] = B[j, 4 + d + q]
                        ts[r, c] = t
                        fz[r, c] = np.int64(B[j, 2])
                        sb[r, c] = B[j, 4 + 2 * d]
                        su[r, c] = np.int64(B[j, 3])
                        tsm[r, u] = t
            i += 1
        if nl == 0:
            continue
        c0 = cnt[r]
        if c0 + nl <= K:                        # Store.insert of the run's cells, then apply
            new = lu[:nl]
            # heapsort of new[0:nl] (own loop, not np.sort: see the module docstring, "sorts")
            for ph in range(2):
                top = nl if ph == 0 else 0
                q0 = nl // 2 - 1 if ph == 0 else nl - 1
                for q in range(q0, -1 if ph == 0 else 0, -1):
                    if ph == 1:
                        new[0], new[q] = new[q], new[0]
                        top = q
                    root = q if ph == 0 else 0
                    while True:
                        ch = 2 * root + 1
                        if ch >= top:
                            break
                        if ch + 1 < top and new[ch] < new[ch + 1]:
                            ch += 1
                        if new[root] < new[ch]:
                            new[root], new[ch] = new[ch], new[root]
                            root = ch
                        else:
                            break
            for q in range(nl):
                u = new[q]
                c = c0 + q
                pos[r, u] = c
                cu[r, c] = u
                col_ids[r, c] = ids[u]
                for z in range(d):
                    C[r, c, z] = P[u, z]
            cnt[r] = c0 + nl
            for e in range(nl_d):
                j, u = ld[e, 0], ld[e, 1]
                c = pos[r, u]
                t = T[j]
                if t > ts[r, c]:
                    for q in range(d):
                        C[r, c, q] = B[j, 4 + q]
                        sa[r, c, q] = B[j, 4 + d + q]
                    ts[r, c] = t
                    fz[r, c] = np.int64(B[j, 2])
                    sb[r, c] = B[j, 4 + 2 * d]
                    su[r, c] = np.int64(B[j, 3])
                    tsm[r, u] = t
            continue
        while ni + nl > len(ins):               # the row does not fit: to the caller (unmarked)
            g = np.empty((2 * len(ins), 2), np.int64)
            g[:ni] = ins[:ni]
            ins = g
        for q in range(nl):
            pos[r, lu[q]] = -1
            ins[ni, 0] = r
            ins[ni, 1] = lu[q]
            ni += 1
        while nd + nl_d > len(D):
            h = np.empty((2 * len(D), 3), np.int64)
            h[:nd] = D[:nd]
            D = h
        for e in range(nl_d):
            D[nd, 0] = r
            D[nd, 1] = ld[e, 0]
            D[nd, 2] = ld[e, 1]
            nd += 1
    return D[:nd], ins[:ni]


@kernels.kernel
def insert_mark(a, u, pos, n):
    """The first pass of :meth:`~.knowledge.Store.insert`, compiled: the cells ``(a[k], u[k])`` to
    make explicit (implicit, ``pos < 0``; each once: marked −2 in ``pos``) and their count per row.

    Parameters
    ----------
    a, u : ndarray (m,) int64   agent rows (< n) and team rows (>= 0)
    pos : ndarray (n, L + 1) int32   the column map (the cells kept are marked −2)
    n : int

    Returns
    -------
    keep : ndarray (k,) int64   indices into a, u of the cells kept, in input order
    add : ndarray (n,) int64    cells kept per row
    """
    m = len(a)
    keep = np.empty(m, np.int64)
    add = np.zeros(n, np.int64)
    nk = 0
    for q in range(m):
        r, v = a[q], u[q]
        if pos[r, v] < 0 and pos[r, v] != -2:
            pos[r, v] = -2
            keep[nk] = q
            nk += 1
            add[r] += 1
    return keep[:nk], add


@kernels.kernel
def insert_write(a, u, keep, add, pos, cnt, cu, col_ids, C, ids, P):
    """The second pass of :meth:`~.knowledge.Store.insert`, compiled (capacity enough): every row's
    kept cells appended after its explicit columns, by team row (= by id), with the implicit
    values (the start; the other fields are the pads' already); ``pos``, ``cu``, ``col_ids``, ``C``
    and ``cnt`` written.

    Parameters
    ----------
    a, u : ndarray (m,) int64; keep : ndarray (k,) int64; add : ndarray (n,) int64   from :func:`insert_mark`
    pos : ndarray (n, L + 1) int32; cnt : ndarray (n,) int64; cu : ndarray (n, K) int32
    col_ids : ndarray (n, K) int64; C : ndarray (n, K, d) float; ids : ndarray (L,) int64; P : ndarray (L, d)
    """
    n = len(add)
    d = C.shape[2]
    start = np.empty(n + 1, np.int64)          # the kept cells grouped by row (a counting sort)
    start[0] = 0
    for r in range(n):
        start[r + 1] = start[r] + add[r]
    fill = start[:n].copy()
    byrow = np.empty(len(keep), np.int64)
    for q in range(len(keep)):
        r = a[keep[q]]
        byrow[fill[r]] = u[keep[q]]
        fill[r] += 1
    for r in range(n):
        if add[r] == 0:
            continue
        new = byrow[start[r]:start[r + 1]]
        # heapsort of new[0:len(new)] (own loop, not np.sort: see the module docstring, "sorts")
        for ph in range(2):
            top = len(new) if ph == 0 else 0
            q0 = len(new) // 2 - 1 if ph == 0 else len(new) - 1
            for q in range(q0, -1 if ph == 0 else 0, -1):
                if ph == 1:
                    new[0], new[q] = new[q], new[0]
                    top = q
                root = q if ph == 0 else 0
                while True:
                    ch = 2 * root + 1
                    if ch >= top:
                        break
                    if ch + 1 < top and new[ch] < new[ch + 1]:
                        ch += 1
                    if new[root] < new[ch]:
                        new[root], new[ch] = new[ch], new[root]
                        root = ch
                    else:
                        break
        c0 = cnt[r]
        for q in range(len(new)):
            v = new[q]
            c = c0 + q
            pos[r, v] = c
            cu[r, c] = v
            col_ids[r, c] = ids[v]
            for z in range(d):
                C[r, c, z] = P[v, z]
        cnt[r] = c0 + len(new)


@kernels.kernel
def apply(D, B, pos, C, ts, fz, sa, sb, su, tsm):
    """The sequential freshest-wins merge of deferred entries (all their cells explicit now): entry
    ``B[D[e, 1]]`` about team row ``D[e, 2]`` replaces receiver ``D[e, 0]``'s cell if its step is
    strictly newer than the cell's current one; ``tsm`` follows. Writes the tables in place.

    Parameters
    ----------
    D : ndarray (c, 3) int64   from :func:`scan`, in merge order
    B : ndarray (E, 5 + 2d) float
    pos : ndarray (n, L + 1) int32
    C, sa : ndarray (n, K, d) float; ts : (n, K) int64; fz, su : (n, K) int32; sb : (n, K) float
    tsm : ndarray (n, L + 1) int32
    """
    d = C.shape[2]
    for e in range(len(D)):
        r, j, u = D[e, 0], D[e, 1], D[e, 2]
        c = pos[r, u]
        t = np.int64(B[j, 1])
        if t > ts[r, c]:
            for i in range(d):
                C[r, c, i] = B[j, 4 + i]
                sa[r, c, i] = B[j, 4 + d + i]
            ts[r, c] = t
            fz[r, c] = np.int64(B[j, 2])
            sb[r, c] = B[j, 4 + 2 * d]
            su[r, c] = np.int64(B[j, 3])
            tsm[r, u] = t


@kernels.kernel
def latest(R, S, TS, inv, nev, pos, lt, sn, win):
    """The latest message of every sender (``lt`` written in place) and the deliveries with event
    logs longer than what the receiver applied from that sender.

    The deliveries of one (receiver, sender) cell are neighbours when sorted by (receiver, sender)
    (``Network.due``; checked): the cell's latest is then the last delivery of its run that raised
    ``lt``, found without a scratch array. In any other order each cell's winner is kept in ``win``
    (allocated here when shorter than n K).

    Parameters
    ----------
    R, S, TS : ndarray (k,) int64   the deliveries, in merge order (senders explicit)
    inv : ndarray (k,) int64; nev : ndarray (m,) int64   each distinct message's number of events
    pos : ndarray (n, L + 1) int32
    lt, sn : ndarray (n, K) int32   latest message's step and events applied, per cell
    win : ndarray (n K,) or (0,) int64   scratch (any content), used only for an unsorted step

    Returns
    -------
    sel : ndarray (w,) int64   the deliveries whose message becomes the cell's latest (one per cell,
                               in delivery order: a strictly later step, the first among equals)
    cell : ndarray (w,) int64  their flat cells of the (n, K) tables
    new : ndarray (v,) int64   the deliveries whose events are to be applied, in delivery order
    """
    k = len(R)
    K = lt.shape[1]
    ltf = lt.reshape(-1)
    snf = sn.reshape(-1)
    runs = True                      # (receiver, sender) sorted: every cell's deliveries one run
    for i in range(1, k):
        if R[i] < R[i - 1] or (R[i] == R[i - 1] and S[i] < S[i - 1]):
            runs = False
            break
    sel = np.empty(k, np.int64)
    cell = np.empty(k, np.int64)
    new = np.empty(k, np.int64)
    nn = 0
    m = 0
    if runs:
        last = -1                    # the run's latest delivery so far (−1: none raised lt)
        for i in range(k):
            c = R[i] * K + pos[R[i], S[i]]
            if i and (R[i] != R[i - 1] or S[i] != S[i - 1]) and last >= 0:
                sel[m] = last
                cell[m] = R[last] * K + pos[R[last], S[last]]
                m += 1
                last = -1
            if TS[i] > ltf[c]:
                ltf[c] = TS[i]
                last = i
            if nev[inv[i]] > snf[c]:
                new[nn] = i
                nn += 1
        if last >= 0:
            sel[m] = last
            cell[m] = R[last] * K + pos[R[last], S[last]]
            m += 1
        return sel[:m], cell[:m], new[:nn]
    if len(win) < len(ltf):
        win = np.empty(len(ltf), np.int64)
    lc = np.empty(k, np.int64)
    wrote = np.empty(k, np.int64)
    nw = 0
    for i in range(k):
        c = R[i] * K + pos[R[i], S[i]]
        lc[i] = c
        if TS[i] > ltf[c]:
            ltf[c] = TS[i]
            win[c] = i
            wrote[nw] = i
            nw += 1
        if nev[inv[i]] > snf[c]:
            new[nn] = i
            nn += 1
    for w in range(nw):
        i = wrote[w]
        if win[lc[i]] == i:
            sel[m] = i
            cell[m] = lc[i]
            m += 1
    return sel[:m], cell[:m], new[:nn]


def merge(store, knows, R, S, TS, messages) -> None:
    """:func:`~.batch.merge_inboxes` with the compiled passes (same arguments, same result, bit for
    bit; ``kernels.enabled()`` must be true). See the module docstring."""
    if not len(R):
        return
    R, S, TS = (np.ascontiguousarray(a, np.int64) for a in (R, S, TS))
    first, inv = message_index(S, TS, store.L)
    ms = messages[first].tolist()              # the distinct messages (one gather)
    blocks = [m._block for m in ms]
    boff = np.zeros(len(blocks) + 1, np.int64)
    np.cumsum(np.fromiter((len(b) for b in blocks), np.int64, len(blocks)), out=boff[1:])
    B = np.ascontiguousarray(np.concatenate(blocks), float)
    args = (R, S, inv, boff, B, store.row_of_uid, store.pos, store.tsm, store.C, store.ts, store.fz, store.sa,
            store.sb, store.su)
    if len(R) < 2 or bool((R[1:] >= R[:-1]).all()):      # every receiver's deliveries one run
        D, ins = scan_fill(*args, store.cu, store.col_ids, store.cnt, store.ids, store.P)
    else:
        D, ins = scan(*args)
    if len(ins):
        store.insert(ins[:, 0], ins[:, 1])    # (may grow the Store: the arrays below are read after it)
    if len(D):
        apply(D, B, store.pos, store.C, store.ts, store.fz, store.sa, store.sb, store.su, store.tsm)
    nev = np.fromiter((len(m.events) for m in ms), np.int64, len(ms))
    win = store.scratch[1] if store.scratch is not None and len(store.scratch[1]) == store.lt.size else _NONE
    sel, cell, new = latest(R, S, TS, inv, nev, store.pos, store.lt, store.sn, win)
    if len(sel):          # (every delivery the latest of its cell, as usual: sel is 0..k−1)
        store.lm.reshape(-1)[cell] = messages if len(sel) == len(messages) else messages[sel]
    for k in new.tolist():
        knows[int(R[k])].merge_events(messages[k])


#: :func:`merge_small` takes a step of at most this many packed entries (every delivery's, repeats
#: counted) ... Measured (grid runs, 20 steps, CPU µs a step of the merge, best of 3, merge_small /
#: the numpy path): 100 entries (L = 5) 65 / 80, 900 entries (L = 10) 175 / 113: even at ~220
SMALL_ENTRIES = 192

#: ... in a Store of at most this many cells of its (n, L + 1) map (its tables read as Python lists)
SMALL_CELLS = 1024


def merge_small(store, knows, R, S, TS, messages) -> bool:
    """:func:`~.batch.merge_inboxes` of a small step as the sequential merge itself, on Python ints
    (the Store's step tables read as lists, the winners written at the end): the same Store, bit for
    bit, without numpy's per-call cost (the reference mission: 5 UAVs, ~18 deliveries and ~90
    entries a step). Declines — returns False, nothing written — a step with more than
    :data:`SMALL_ENTRIES` entries, a Store of more than :data:`SMALL_CELLS` map cells, an entry
    about a UAV without a team row, or a cell to make explicit (an implicit sender, or a live entry
    about an implicit UAV): the caller's numpy path merges those.

    One loop over the deliveries does both the entries' merge and the latest-message test (the
    sender's cell is explicit, checked first, and neither part reads what the other writes: ``lt``
    and ``sn`` against ``ts`` and ``tsm``); the winners are written with ``ndarray.put`` on flat
    cells (the same values, cast as an assignment casts them, each cell once).

    Parameters
    ----------
    store, knows, R, S, TS, messages : as :func:`~.batch.merge_inboxes` (R, S, TS (k,) int, k >= 1)

    Returns
    -------
    bool   True: merged
    """
    n, L1 = store.pos.shape
    if n * L1 > SMALL_CELLS or len(store.row_of_uid) > 64 * SMALL_CELLS:    # (the uid lookup: a list)
        return False
    msgs = messages.tolist()
    blocks = [m._block for m in msgs]
    Bd = np.concatenate(blocks)
    if len(Bd) > SMALL_ENTRIES:
        return False
    rou = store.row_list()
    nu = len(rou)
    ut = Bd[:, :2].astype(np.int64).tolist()    # every entry's uid and step (integers, exact in float64)
    Rl, Sl, TSl = R.tolist(), S.tolist(), TS.tolist()
    pos, tsm, ts = store.pos.tolist(), store.tsm.tolist(), store.ts.tolist()
    lt, sn = store.lt.tolist(), store.sn.tolist()
    win: dict = {}                          # (receiver row, column) -> (row of Bd, team row): the last win
    late: dict = {}                         # (receiver row, column) -> the delivery: the latest
    new = []                                # the deliveries whose events are to be applied
    j = 0
    for i, blk in enumerate(blocks):        # the deliveries in merge order, each message's entries in order
        r = Rl[i]
        pr, mr, tr = pos[r], tsm[r], ts[r]
        cs = pr[Sl[i]]
        if cs < 0:
            return False                    # (an implicit sender: made explicit on the numpy path)
        j1 = j + len(blk)
        for q, (uid, t) in enumerate(ut[j:j1], j):
            u = rou[uid] if 0 <= uid < nu else -1
            if u < 0:
                return False                # (an entry about a UAV without a team row)
            if t > mr[u]:
                c = pr[u]
                if c < 0:
                    return False            # (a live entry about an implicit UAV)
                if t > tr[c]:
                    tr[c] = t
                    mr[u] = t
                    win[r, c] = (q, u)
        j = j1
        t = TSl[i]                          # the latest message of the sender (the first of its latest step)
        lr = lt[r]
        if t > lr[cs]:
            lr[cs] = t
            late[r, cs] = i
        if len(msgs[i].events) > sn[r][cs]:
            new.append(i)
    K = store.K
    if win:
        d = store.d
        fl, e, fm, tv = [], [], [], []      # flat cells of the (n, K) tables, rows of Bd, map cells, steps
        for (r, c), (k, u) in win.items():
            fl.append(r * K + c)
            e.append(k)
            fm.append(r * L1 + u)
            tv.append(ts[r][c])
        b = Bd.take(e, 0)
        fc = np.array(fl, np.int64)
        store.C.reshape(-1, d)[fc] = b[:, 4:4 + d]
        store.ts.put(fc, tv)
        store.fz.put(fc, b[:, 2])
        store.sa.reshape(-1, d)[fc] = b[:, 4 + d:4 + 2 * d]
        store.sb.put(fc, b[:, -1])
        store.su.put(fc, b[:, 3])
        store.tsm.put(fm, tv)
    if late:
        lc = np.array([r * K + c for r, c in late], np.int64)
        store.lt.put(lc, [TSl[i] for i in late.values()])
        store.lm.reshape(-1)[lc] = messages if len(late) == len(msgs) else messages[list(late.values())]
    for i in new:
        knows[Rl[i]].merge_events(msgs[i])
    return True


__all__ = ["MIN_DELIVERIES", "BUDGET", "SMALL_ENTRIES", "SMALL_CELLS", "use", "merge", "merge_small", "message_index",
           "scan", "scan_fill", "insert_mark", "insert_write", "apply", "latest"]
