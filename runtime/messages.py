"""What UAVs tell each other. A message is all another agent ever learns about its sender.

Also the mode codes of the run file (``MODES``): the names a message carries in ``mode``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

#: mode name -> code stored in ``/uav/mode`` (run file). "hold" is not a mode: it is an action.
MODES = {"grid": 0, "approach": 1, "platoon": 2, "done": 3, "depart": 4}


@dataclass(frozen=True, init=False)
class Message:
    """One broadcast, sent every step by every UAV (docs/method.md §7, the protocol).

    Attributes
    ----------
    sender : int          UAV id (1-based)
    t : int               the step it was sent at (its reference ``ref`` was chosen at that step)
    x : ndarray (n,)      the sender's measured state at ``t``
    ref : ndarray (d,)    the sender's committed reference r(t): its positions at t+1 lie in
                          ``ref + P Ξ_0`` whatever the disturbance, and stay there while it holds
    mode : str            a key of :data:`MODES`
    corridor : int        index of the corridor it is approaching / crossing, −1 otherwise
    chain : int           platoon chain position (0 outside the platoon)
    j : int               DRHC-LF set index j(t) (−1 outside the family)
    level : int           grid level (0 in the platoon)
    heading : ndarray (d,) unit direction of travel its followers build their slots in
    events : tuple        ("detect", c) | ("aggregate", c, chain, uid) | ("disaggregate", c, order, uid):
                          every topology change the sender knows of, in the order it learned them
                          (append-only: a receiver applies only what is beyond the part of the
                          sender's log it has applied, see Knowledge.merge_events)
    assumed : ndarray | Assumed  (k, d) its assumed future positions (16), for its grid followers' slots
                          (an :class:`Assumed` is computed on first use, from what the sender fixed at t)
    relay : Relay         the freshest entries the sender knows of other UAVs near it, with their
                          commitments (multi-hop knowledge; never needed for safety, see §7), at
                          most the scenario's relay_max; a tuple of (uid, ref, t, frozen, side) is accepted
    frozen : int          the sender promises to hold ``ref`` up to this step (−1: no promise)
    side : tuple | None   (axis (d,), b, until): the sender promises ``axis·r >= b`` for its reference at
                          every step up to ``until`` (platoon members: never back along the corridor)
    """

    sender: int
    t: int
    x: np.ndarray
    ref: np.ndarray
    mode: str
    corridor: int
    chain: int
    j: int
    level: int
    heading: np.ndarray
    events: tuple = field(default_factory=tuple)
    assumed: np.ndarray | Assumed | None = None
    relay: object = field(default_factory=tuple)
    frozen: int = -1
    side: tuple | None = None

    def __init__(self, sender, t, x, ref, mode, corridor, chain, j, level, heading, events=(), assumed=None,
                 relay=(), frozen=-1, side=None):
        # what the dataclass's own __init__ does (one object.__setattr__ per field: it is frozen),
        # with the fields' defaults (``tuple()`` is ``()``), set at once
        self.__dict__.update({"sender": sender, "t": t, "x": x, "ref": ref, "mode": mode, "corridor": corridor,
                              "chain": chain, "j": j, "level": level, "heading": heading, "events": events,
                              "assumed": assumed, "relay": relay, "frozen": frozen, "side": side})

    @functools.cached_property
    def _own(self) -> Relay:
        """The sender's own entry as a one-row :class:`Relay` (for the vectorised merge)."""
        return Relay(own_rows([self]))


    @functools.cached_property
    def _block(self) -> np.ndarray:
        """The packed entries of this message, own first then the relayed ones: (1 + k, 5 + 2d)."""
        rl = self.relay if isinstance(self.relay, Relay) else Relay.of(self.relay, len(self.ref))
        return np.concatenate([self._own.M, rl.M]) if len(rl) else self._own.M


class Assumed:
    """A message's assumed trajectory (16), (n, d), computed on first use by ``make()`` (a function of
    what the sender fixed when it sent the message: its plan and its reference — so the value does
    not depend on when it is computed) and kept, read-only. Only a grid follower computing its slots
    reads it (``len`` and a slice, as of the (n, d) array); most messages are never asked.

    Parameters
    ----------
    n : int
        Its number of rows.
    make : callable () -> ndarray (n, d), optional
        (default: ``head(n)``)
    head : callable k -> ndarray (k, d), optional
        Its first k rows alone (1 <= k <= n), the same values as those of ``make()`` (the rows of
        (16) are computed one after the other: a row never depends on the ones after it). A slice
        ``[a:b]`` (no step, 0 <= a <= b <= n) is then taken from the first b rows, without the
        others (a follower reads the first ``shift + level − 1`` rows only).

    A :class:`HoldBatch` may compute the whole array together with those of the other messages of
    the same step (the same values: ``make``/``head`` are then not called).
    """

    __slots__ = ("n", "_make", "_value", "_head", "_part", "_batch")

    def __init__(self, n: int, make=None, head=None):
        if make is None and head is None:
            raise ValueError("Assumed: give make or head")
        self.n, self._make = int(n), make
        self._value: np.ndarray | None = None
        self._head = head
        self._part: np.ndarray | None = None
        self._batch: tuple | None = None  # (HoldBatch, step) while pending in one

    def __len__(self) -> int:
        return self.n

    def _set(self, v: np.ndarray) -> None:
        """Its value (read-only, n rows), computed elsewhere (:meth:`HoldBatch.run`)."""
        self._value, self._make, self._head, self._part, self._batch = v, None, None, None, None

    def _from_batch(self) -> np.ndarray | None:
        """Its value from the batch it is pending in (computed there for the whole step), if any."""
        b = self._batch
        if b is not None:
            self._batch = None
            b[0].run(b[1])
        return self._value

    @property
    def array(self) -> np.ndarray:
        """The (n, d) array (read-only)."""
        v = self._value
        if v is None and self._batch is not None:
            v = self._from_batch()
        if v is None:
            v = np.asarray(self._make() if self._make is not None else self._head(self.n), float)
            if v.shape[0] != self.n:
                raise ValueError(f"assumed trajectory: {v.shape[0]} rows, {self.n} announced")
            v.setflags(write=False)
            self._set(v)
        return v

    def rows(self, k: int) -> np.ndarray:
        """The first ``k`` rows (k <= n), (k, d), read-only: from ``head(k)`` when the whole array
        has not been computed (kept: a later call for as many rows or fewer reuses them)."""
        if self._value is None and self._batch is not None:
            self._from_batch()
        if self._value is None and self._head is not None and 0 < k < self.n:
            p = self._part
            if p is None or len(p) < k:
                p = np.asarray(self._head(k), float)
                if p.shape[0] != k:
                    raise ValueError(f"assumed trajectory: {p.shape[0]} rows, {k} asked for")
                p.setflags(write=False)
                self._part = p
            return p[:k]
        return self.array[:k]

    def __getitem__(self, k):
        v = self._value
        if v is None and self._batch is not None:
            v = self._from_batch()
        if v is not None:
            return v[k]
        if type(k) is slice and k.step is None and self._head is not None:
            a, b = k.start or 0, k.stop
            if type(a) is int and type(b) is int and 0 <= a <= b <= self.n:
                return self.rows(b)[a:b]
        return self.array[k]

    def __array__(self, dtype=None, copy=None):
        a = self.array
        return a.astype(dtype) if dtype is not None else (a.copy() if copy else a)


class HoldBatch:
    """The assumed trajectories (16) of the messages of one step computed together (one tube): for
    each, the plan's positions, then ``z ← AK (z − S r) + S r`` from the plan's last state, for the
    rows beyond the plan. Every message of a step is added when it is sent; the first read of one of
    them (the next step: a follower's slots) computes them all, row by row for all of them at once.

    The same bits as each message's own ``Agent._assumed_now``: the same operations on each one's
    data — differences and sums elementwise, and ``AK @ w`` as a stack of matrix–vector products
    (``np.matmul(AK, W[:, :, None])``, which numpy evaluates as one product ``AK @ w_k`` per item,
    not as a matrix–matrix product; tests/test_slots_fast.py). Nothing of one message depends on
    another's: a batch only shares the calls. A step with fewer than :attr:`MIN` trajectories is
    not computed together (each one computes the rows read of it, when read: fewer calls for a
    small team, whose followers read few rows), nor is a step whose messages are not read within
    :attr:`KEEP` steps (dropped).

    Parameters
    ----------
    AK : ndarray (n, n)   the closed loop A + BK;  S : ndarray (n, d)   the reference's embedding
    """

    KEEP = 8
    MIN = 8

    def __init__(self, AK, S):
        self.AK, self.S = AK, S
        self.d = S.shape[1]
        self._pending: dict = {}             # step -> [(Assumed, preds (p, n), r (d,))]

    def add(self, t: int, a: Assumed, preds: np.ndarray, r: np.ndarray) -> None:
        """Add message step ``t``'s trajectory ``a`` (n rows, n >= len(preds) >= 1) of plan ``preds``
        (p, n) and reference ``r`` (d,); neither may change afterwards."""
        p = self._pending.get(t)
        if p is None:
            for s in [s for s in self._pending if s < t - self.KEEP]:
                for m in self._pending.pop(s):
                    m[0]._batch = None
            p = self._pending[t] = []
        p.append((a, preds, r))
        a._batch = (self, t)

    def run(self, t: int) -> None:
        """Compute every trajectory of step ``t`` still pending (grouped by plan length and rows), if
        there are at least :attr:`MIN` of them."""
        members = self._pending.get(t)
        if not members or len(members) < self.MIN:
            return                  # a few: each one computes its own rows when read (fewer calls)
        del self._pending[t]
        groups: dict = {}
        for m in members:
            groups.setdefault((m[1].shape, m[0].n), []).append(m)
        AK, S, d = self.AK, self.S, self.d
        for ((p, _), n), ms in groups.items():
            P = np.array([m[1] for m in ms], float)             # (G, p, nx)
            out = np.empty((len(ms), n, d))
            out[:, :p] = P[:, :, :d]
            if n > p:
                R = np.array([m[2] for m in ms], float)          # (G, d)
                SR = np.matmul(S, R[:, :, None])[:, :, 0]       # S @ r, for each
                Z = P[:, -1]
                for i in range(p, n):                           # z ← AK (z − S r) + S r, for each
                    Z = np.matmul(AK, (Z - SR)[:, :, None])[:, :, 0] + SR
                    out[:, i] = Z[:, :d]
            out.setflags(write=False)
            for m, v in zip(ms, out):                          # (the rows' read-only views)
                a = m[0]
                a._value = v
                a._make = a._head = a._part = a._batch = None


def own_rows(msgs) -> np.ndarray:
    """The senders' own entries of messages (n,), packed (:meth:`Relay.pack`): (n, 5 + 2d) — the
    reference known from the sending step, the hold promise, the side promise (none: zero axis,
    bound 0, until −1)."""
    n, d = len(msgs), len(msgs[0].ref)
    if n == 1:                  # one message (a sender's own entry, Message._own): one row from a list
        m = msgs[0]
        ref = np.asarray(m.ref, float).reshape(d).tolist()
        sd = m.side
        if sd is None:
            return np.array([[m.sender, m.t, m.frozen, -1] + ref + [0.0] * (d + 1)], float)
        sa = np.asarray(sd[0], float).reshape(-1).tolist()
        if len(sa) == d:
            return np.array([[m.sender, m.t, m.frozen, sd[2]] + ref + sa + [sd[1]]], float)
    M = np.empty((n, 5 + 2 * d))
    M[:, 0] = [m.sender for m in msgs]
    M[:, 1] = [m.t for m in msgs]
    M[:, 2] = [m.frozen for m in msgs]
    M[:, 4:4 + d] = np.array([m.ref for m in msgs], float).reshape(n, d)
    sides = [m.side for m in msgs]
    if all(sd is None for sd in sides):          # (no side promise: the packed "none")
        M[:, 3], M[:, 4 + d:4 + 2 * d], M[:, -1] = -1, 0.0, 0.0
        return M
    none = np.zeros(d)
    M[:, 3] = [-1 if sd is None else sd[2] for sd in sides]
    M[:, 4 + d:4 + 2 * d] = np.array([none if sd is None else sd[0] for sd in sides], float).reshape(n, d)
    M[:, -1] = [0.0 if sd is None else sd[1] for sd in sides]
    return M


#: pack_blocks writes rows as raw items from this many rows on (below: the 2-D assignments, fewer calls)
PACK_ITEMS = 256


def put_rows(B, at, X) -> None:
    """``B[at] = X`` for arrays of rows (B (n, c), X (k, c); ``at`` an index or mask of B's rows): when
    both are C-contiguous float64, each row as one c·8-byte item — a 1-D assignment of raw copies,
    the bytes of numpy's 2-D fancy or masked one and several times faster on many rows; otherwise
    that assignment itself."""
    c = B.shape[1]
    if (type(X) is np.ndarray and X.dtype == np.float64 and X.ndim == 2 and X.shape[1] == c
            and X.flags.c_contiguous and B.dtype == np.float64 and B.flags.c_contiguous):
        V = np.dtype((np.void, 8 * c))
        B.view(V).reshape(len(B))[at] = X.view(V).reshape(len(X))
    else:
        B[at] = X


def pack_blocks(msgs, M, off) -> None:
    """Build the packed entries (``Message._block``) of many messages at once: message k's block is
    its own entry, then the relayed rows ``M[off[k]:off[k+1]]`` (its ``relay.M``), the same values
    as ``_block`` computes for it alone. The blocks are views of one array, stored as each
    message's cached ``_block`` (the batched path: ``batch.Step.after``; docs §7.8).

    Parameters
    ----------
    msgs : list of Message (n,)
    M : ndarray (k, 5 + 2d)    the relayed rows of all messages, grouped by message
    off : sequence of int (n + 1,)   message k's rows are ``off[k]:off[k+1]``
    """
    n = len(msgs)
    if not n:
        return
    off = np.asarray(off, np.int64)
    own = off[:-1] + np.arange(n)                  # the row of message k's own entry
    N, c = len(M) + n, M.shape[1]
    B = np.empty((N, c))
    rel = np.ones(N, bool)                         # the relayed rows: all but the own ones, in order
    rel[own] = False
    O = own_rows(msgs)
    if N >= PACK_ITEMS:             # (the rows as raw items: the bytes of the assignments below)
        put_rows(B, rel, M)
        put_rows(B, own, O)
    else:
        B[rel] = M
        B[own] = O
    a, b = own.tolist(), (off[1:] + np.arange(1, n + 1)).tolist()
    for m, i, j in zip(msgs, a, b):                # a frozen dataclass: the cache is its __dict__
        m.__dict__["_block"] = B[i:j]


class Relay:
    """Relayed entries as one packed array (row k: one other UAV's freshest entry), columns
    ``uid, ts, fz, su, ref (d), sa (d), sb`` — ids and steps are integers, exact in float64.

    Attributes (views)
    ------------------
    uid : (k,) int    whose reference;  ts : (k,) int   the step it was chosen at
    fz : (k,) int     its hold promise (−1: none)
    ref : (k, d)      the reference r_uid(ts)
    sa, sb, su : (k, d), (k,), (k,) int   its side promise sa·r >= sb up to step su (−1: none)
    """

    __slots__ = ("M",)

    def __init__(self, M):
        self.M = M

    @classmethod
    def pack(cls, uid, ref, ts, fz, sa, sb, su) -> Relay:
        k, d = np.shape(ref)
        M = np.empty((k, 5 + 2 * d))
        M[:, 0], M[:, 1], M[:, 2], M[:, 3] = uid, ts, fz, su
        M[:, 4:4 + d], M[:, 4 + d:4 + 2 * d], M[:, -1] = ref, sa, sb
        return cls(M)

    @property
    def d(self) -> int:
        return (self.M.shape[1] - 5) // 2

    uid = property(lambda self: self.M[:, 0].astype(np.int64))
    ts = property(lambda self: self.M[:, 1].astype(np.int64))
    fz = property(lambda self: self.M[:, 2].astype(np.int64))
    su = property(lambda self: self.M[:, 3].astype(np.int64))
    ref = property(lambda self: self.M[:, 4:4 + self.d])
    sa = property(lambda self: self.M[:, 4 + self.d:4 + 2 * self.d])
    sb = property(lambda self: self.M[:, -1])

    def __len__(self) -> int:
        return len(self.M)

    @classmethod
    def of(cls, items, d: int) -> Relay:
        """From a tuple of ``(uid, ref, ts, frozen, side)`` (side: (axis, b, until) or None)."""
        items = list(items)
        k = len(items)
        sa, sb, su = np.zeros((k, d)), np.zeros(k), np.full(k, -1, np.int64)
        for i, it in enumerate(items):
            if it[4] is not None:
                sa[i], sb[i], su[i] = it[4][0], it[4][1], it[4][2]
        return cls.pack(np.array([int(it[0]) for it in items], np.int64),
                        np.array([np.asarray(it[1], float) for it in items]).reshape(k, d),
                        np.array([int(it[2]) for it in items], np.int64),
                        np.array([int(it[3]) for it in items], np.int64), sa, sb, su)
