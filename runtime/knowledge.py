"""What one agent knows of the others: the freshest reference of each, its age, and the topology.

Nothing here is ever assumed fresh. A reference known from step ``t_s`` may have moved by at most
``δ`` per step since (the protocol's motion bound), so at step ``t`` the other's reference lies in
the disk ``B(c, δ (t − t_s))`` — docs/method.md §7, (K).

Layout (issue 9): the table is a structure of arrays, one row per other UAV (sorted ids), and an
inbox is merged in one vectorised freshest-wins pass (:func:`freshest`) — the same result as
merging its entries one by one in the order (sender, step), own entry before the relayed ones.
The rows of every agent can live in one team-wide array (:class:`Store`, the simulator's batched
path); an agent's table is then a view of its row and the batched merge writes all of them at once.
"""
from __future__ import annotations

import numpy as np

from .messages import Message, Relay
from .separation import rownorm

#: at most this many relayed entries per message (a rotating window over the eligible ones, so
#: that every eligible entry goes out within ``ceil(n / RELAY_MAX)`` steps): a message's size, and
#: the work of merging an inbox, do not grow with the team (relays are for liveness only, §7)
RELAY_MAX = 16

_START_CACHE: dict = {}


def _starts_array(starts: dict):
    """(ids (L,), positions (L, d)) of a public starts dict, computed once per dict."""
    key = id(starts)
    hit = _START_CACHE.get(key)
    if hit is None or hit[0] is not starts:
        ids = np.array(sorted(int(k) for k in starts), dtype=int)
        P = np.array([np.asarray(starts[k], float) for k in ids], float).reshape(len(ids), -1)
        hit = (starts, ids, P)
        _START_CACHE.clear()
        _START_CACHE[key] = hit
    return hit[1], hit[2]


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
    mx[k] = np.iinfo(np.int64).min
    np.maximum.at(mx, k, s)
    top = s == mx[k]                                  # the newest entries of each key
    kt, lt = k[top], live[top]
    win[kt] = np.iinfo(np.int64).max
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

    def __init__(self, shape):
        self.a = np.empty(shape, np.int64)
        self.f1, self.f2 = np.empty(shape), np.empty(shape)
        self.keep, self.far, self.b = np.empty(shape, bool), np.empty(shape, bool), np.empty(shape, bool)
        for v in vars(self).values():          # touch every page now (set-up), not in the first step
            v.fill(0)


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


def relay_select(t: int, R, C, ts, radius: float, max_age: int, work=None, dist=None):
    """The entries each of n agents relays at step t (the rule of :meth:`Knowledge.relay`): fresh
    (age <= ``max_age``) and within ``radius`` of its new reference, at most :data:`RELAY_MAX` —
    when more are eligible, a window of that many that rotates with t over them (by table order).

    Parameters
    ----------
    R : ndarray (n, d)        each agent's new reference r(t)
    C : ndarray (n, K, d), ts : ndarray (n, K) int   the agents' tables
    work : Work, optional     scratch arrays
    dist : ndarray (n, K), optional   ``table_dist(C, R)`` if already computed

    Returns
    -------
    A, c : ndarray (k,) int   agent and table column of every relayed entry, sorted by (A, c)
    """
    if dist is None:
        dist = table_dist(C, R, work)
    near = dist <= radius if work is None else np.less_equal(dist, radius, out=work.far)
    fresh = ts >= t - max_age if work is None else np.greater_equal(ts, t - max_age, out=work.b)
    A, c = np.nonzero(np.logical_and(near, fresh, out=near))
    cnt = np.bincount(A, minlength=len(R))
    m = cnt[A]
    if np.any(m > RELAY_MAX):
        p = np.arange(len(A)) - (np.cumsum(cnt) - cnt)[A]            # position among the agent's eligible
        off = (t * RELAY_MAX) % np.maximum(m, 1)
        sel = (m <= RELAY_MAX) | ((p - off) % np.maximum(m, 1) < RELAY_MAX)
        A, c = A[sel], c[sel]
    return A, c


def pack_relays(uid, C, ts, fz, sa, sb, su, A, c) -> np.ndarray:
    """The packed entries (see :class:`~.messages.Relay`) of table cells ``(A, c)``: (k, 5 + 2d).
    ``uid`` (n, K) is the id of every table column, the other arrays the tables (n, K[, d])."""
    return Relay.pack(uid[A, c], C[A, c], ts[A, c], fz[A, c], sa[A, c], sb[A, c], su[A, c]).M


class Store:
    """The knowledge tables of a whole team in team-wide arrays (row a: agent a's table).

    Parameters
    ----------
    ids : sequence of int (L,)   sorted UAV ids; agent row a is ids[a]
    P : ndarray (L, d)           public starts
    """

    def __init__(self, ids, P):
        ids = np.asarray(ids, int)
        L, d = np.asarray(P).reshape(len(ids), -1).shape
        if L * max(L - 1, 1) >= 2 ** 31:          # batch.merge_inboxes indexes the cells in int32
            raise ValueError(f"a team of {L} UAVs has {L * (L - 1)} knowledge cells: the batched merge indexes "
                             f"them in int32 (at most 46 341 UAVs); use simulate(batched=False)")
        self.ids, self.L = ids, L
        self.row_of_uid = np.full(int(ids.max()) + 2 if L else 1, -1, np.int64)
        self.row_of_uid[ids] = np.arange(L)
        # column c of agent a's table is the UAV of row c + (c >= a)
        cols = np.arange(max(L - 1, 0))
        self.col_uid_row = cols[None, :] + (cols[None, :] >= np.arange(L)[:, None])     # (L, L-1)
        self.col_ids = ids[self.col_uid_row]                                            # (L, L-1) uid
        self.C = np.asarray(P, float)[self.col_uid_row].reshape(L, L - 1, d).copy()
        self.ts = np.full((L, L - 1), -1, dtype=np.int64)
        self.fz = np.full((L, L - 1), -1, dtype=np.int64)
        self.sa = np.zeros((L, L - 1, d))
        self.sb = np.zeros((L, L - 1))
        self.su = np.full((L, L - 1), -1, dtype=np.int64)
        self.lt = np.full((L, L - 1), -1, dtype=np.int64)
        self.lm = np.empty((L, L - 1), dtype=object)
        self.sn = np.zeros((L, L - 1), dtype=np.int64)
        self.scratch = None              # freshest's work arrays (L (L−1),), made by the first merge

    FIELDS = ("C", "ts", "fz", "sa", "sb", "su", "lt", "lm", "sn")

    def cell(self, agent_row, uid_row):
        """Flat cell index (into the (L, L−1) arrays) of UAV row ``uid_row`` in agent ``agent_row``'s table."""
        return agent_row * (self.L - 1) + uid_row - (uid_row > agent_row)


class Knowledge:
    """The agent's table of the others' references, their latest messages and topology events.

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
        all_ids, P = _starts_array(starts)
        mine = all_ids == self.me
        self.ids = all_ids[~mine]
        top = int(all_ids.max()) if len(all_ids) else 0
        self._rowof = np.full(top + 2, -1, dtype=np.int64)     # uid -> table row (−1: me / unknown)
        self._rowof[self.ids] = np.arange(len(self.ids))
        k, d = len(self.ids), P.shape[1] if P.ndim == 2 else 0
        self._bind(P[~mine].copy(), np.full(k, -1, np.int64), np.full(k, -1, np.int64), np.zeros((k, d)),
                   np.zeros(k), np.full(k, -1, np.int64), np.full(k, -1, np.int64), np.empty(k, dtype=object),
                   np.zeros(k, np.int64))
        self.detected: set = set()
        self.aggregated: dict = {}          # corridor -> {uid: chain position}
        self.exited: dict = {}              # corridor -> {uid: exit order}
        self.log: list = []                 # every event known, in the order learned (append-only)
        self._log_t: tuple = ()

    def _bind(self, C, ts, fz, sa, sb, su, lt, lm, sn):
        """The table's arrays, row k: UAV ids[k] — reference C (k, d), its step ts, hold promise fz,
        side promise sa (k, d), sb, su; the latest message's step lt and the message lm; the number
        of the sender's events already applied sn."""
        self.C, self.ts, self.fz, self.sa, self.sb, self.su = C, ts, fz, sa, sb, su
        self.lt, self.lm, self.sn = lt, lm, sn

    def attach(self, store: Store, row: int) -> None:
        """Move this table into row ``row`` of a team-wide :class:`Store` (its arrays become views)."""
        for name in Store.FIELDS:
            getattr(store, name)[row] = getattr(self, name)
        self._bind(*(getattr(store, n)[row] for n in Store.FIELDS))

    # ---------------------------------------------------------------- input
    def read(self, inbox) -> None:
        """Merge an inbox (messages sent at earlier steps, in any order): freshest wins."""
        msgs = sorted((m for m in inbox if m.sender != self.me), key=lambda m: (m.sender, m.t))
        if not msgs:
            return
        self.merge(entries(msgs, self._rowof))
        self.merge_latest(msgs)
        for m in msgs:
            self.merge_events(m)

    def merge(self, e) -> None:
        """Freshest-wins merge of entries (rows, ref, ts, fz, sa, sb, su) from :func:`entries`."""
        rows, ref, ts, fz, sa, sb, su = e
        sel = freshest(rows, ts, self.ts)
        if len(sel):
            R = rows[sel]
            self.C[R], self.ts[R], self.fz[R] = ref[sel], ts[sel], fz[sel]
            self.sa[R], self.sb[R], self.su[R] = sa[sel], sb[sel], su[sel]

    def merge_latest(self, msgs) -> None:
        """Keep each sender's latest message (``msgs`` sorted by (sender, t))."""
        rows = self._rowof[np.fromiter((m.sender for m in msgs), np.int64, len(msgs))]
        t = np.fromiter((m.t for m in msgs), np.int64, len(msgs))
        sel = freshest(rows, t, self.lt)
        if len(sel):
            self.lt[rows[sel]] = t[sel]
            for k in sel.tolist():
                self.lm[rows[k]] = msgs[k]

    def merge_events(self, msg) -> None:
        """Apply the part of the sender's event log not applied yet. The log is append-only and the
        events commute (a set and two maps whose values are fixed by their key), so this is the
        same as applying every event of every message."""
        n, k = len(msg.events), self._rowof[msg.sender]
        if n > self.sn[k]:
            for ev in msg.events[self.sn[k]:]:
                self.note(ev)
            self.sn[k] = n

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
        """(k,) the number of steps in which each reference may have moved since it was known:
        ``t − max(t_s, frozen)``, at least 0 (docs §7.1: (K))."""
        return ages_of(t, self.ts, self.fz)

    def near(self, t: int, r, delta: float, reach: float):
        """Rows (ids, centres (k, d), ages (k,), table rows) of the UAVs whose disk can come within ``reach``
        of any point within ``delta`` of ``r``; the others cannot constrain a move this step
        (:func:`near_mask` with this one agent)."""
        if not len(self.ids):
            return self.ids, self.C, self.ages(t), np.zeros(0, int)
        keep, a = near_mask(t, np.asarray(r, float)[None], self.C[None], self.ts[None], self.fz[None],
                            delta, reach)
        keep, a = keep[0], a[0]
        return self.ids[keep], self.C[keep], a[keep], np.flatnonzero(keep)

    def sides(self, t: int, rows):
        """Side commitments (axis (k, d), b (k,), valid (k,) bool) of the given table rows at step t."""
        return self.sa[rows], self.sb[rows], self.su[rows] >= t

    def relay(self, t: int, r, radius: float, max_age: int) -> Relay:
        """Entries for other UAVs' tables: fresh references (age <= max_age) within ``radius``, at most
        :data:`RELAY_MAX` of them (a window that rotates with t over the eligible ones, by id):
        :func:`relay_select` with this one agent."""
        A, c = relay_select(t, np.asarray(r, float)[None], self.C[None], self.ts[None], radius, max_age)
        return Relay(pack_relays(self.ids[None], self.C[None], self.ts[None], self.fz[None], self.sa[None],
                                 self.sb[None], self.su[None], A, c))

    def reference(self, uid):
        """The freshest known reference of ``uid`` (d,)."""
        return self.C[self._rowof[int(uid)]].copy()

    def message(self, uid):
        """The latest message received from ``uid`` (None before any)."""
        k = self._rowof[int(uid)] if uid is not None and 0 <= int(uid) < len(self._rowof) else -1
        return self.lm[k] if k >= 0 else None

    def known(self, t: int, max_age: int):
        """Latest messages not older than ``max_age`` steps (for liveness decisions only)."""
        k = np.flatnonzero((self.lt >= 0) & (t - self.lt <= max_age))
        return {int(self.ids[i]): self.lm[i] for i in k.tolist()}

    def events(self) -> tuple:
        """Everything known of the topology, for gossip: the log, in the order learned."""
        if len(self._log_t) != len(self.log):
            self._log_t = tuple(self.log)
        return self._log_t


def entries(msgs, rowof):
    """The entries of messages (each sender's own reference, then its relayed ones), in merge order,
    as arrays ``(rows (E,), ref (E, d), ts, fz, sa (E, d), sb, su)``; entries about UAVs without a row
    in the table (``rowof`` −1: the owner) are left out.

    Parameters
    ----------
    msgs : list of Message    in merge order
    rowof : ndarray (max id + 2,) int   uid -> table row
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
    """Columns of packed entries (see :class:`~.messages.Relay`) with their table rows; entries
    about UAVs without a row (``rowof`` −1) are left out."""
    d = (M.shape[1] - 5) // 2
    rows = rowof[M[:, 0].astype(np.int64)]
    ok = rows >= 0
    if not ok.all():
        M, rows = M[ok], rows[ok]
    return (rows, M[:, 4:4 + d], M[:, 1].astype(np.int64), M[:, 2].astype(np.int64), M[:, 4 + d:4 + 2 * d],
            M[:, -1], M[:, 3].astype(np.int64))


__all__ = ["Knowledge", "Store", "Work", "entries", "freshest", "near_mask", "relay_select", "pack_relays", "ages_of",
           "RELAY_MAX", "Message"]
