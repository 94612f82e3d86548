"""The message layer of the simulator: range, delay and loss (CONTRACT.md ``communication``).

A message sent at step t reaches each UAV within the communication radius of the sender (their
true positions at t) at some step in ``[t+1, t+1+delay]`` or never. Delays and losses are drawn
per (message, receiver) from their own seeded stream, in the canonical order of (sender,
receiver) pairs, so that no result depends on the order in which agents are stepped.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: teams up to this size find their pairs by comparing all of them (:meth:`Network.near_pairs`)
SMALL = 16


class Network:
    """Deliveries in O(L log L + pairs) per step through a k-d tree of the senders' positions.

    Parameters
    ----------
    ids : list[int]       UAV ids, row k of every position array is ids[k]
    radius : float        communication radius (m)
    drop : float          probability that a delivery is lost
    delay : int           extra delay bound K: a delivery takes 1 + k steps, k uniform in {0..K}
    rng : numpy Generator the fault stream
    """

    def __init__(self, ids, radius: float, drop: float = 0.0, delay: int = 0, rng=None):
        self.ids = list(ids)
        self.radius, self.drop, self.delay = float(radius), float(drop), int(delay)
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.pending: dict = {}            # due step -> [(sending step, sender rows, receiver rows)]
        self.sent: dict = {}               # sending step -> outbox (object array, row k: row k's message)
        self.delivered = 0                 # deliveries made (for the benchmarks)

    def near_pairs(self, P, listed: bool = False) -> np.ndarray | list:
        """The unordered pairs of rows within range (k, 2), i < j, in no particular order: what
        :meth:`pairs` and ``Evidence.step`` (the same radius) derive theirs from.

        A k-d tree query; a team of at most :data:`SMALL` UAVs (the k-d tree's one leaf) compares
        every pair with the tree's own test — the squared difference summed in axis order against
        ``radius * radius`` — which gives the same pairs (docs/method.md §7.8; test).

        Parameters
        ----------
        P : ndarray (L, d)   true positions
        listed : bool        a team of at most :data:`SMALL` UAVs: the pairs as a list of tuples
                             ``(i, j)`` in the same order (what :meth:`send` and ``Evidence.step``
                             take as well, without a round trip through an array)
        """
        L = len(P)
        if L < 2:
            return [] if listed else np.zeros((0, 2), dtype=np.intp)
        if L <= SMALL:
            pl = self._near_small(P)
            return pl if listed else np.array(pl, np.intp).reshape(-1, 2)
        return cKDTree(P).query_pairs(self.radius, output_type="ndarray")

    def _near_small(self, P) -> list:
        """:meth:`near_pairs` of a team of at most :data:`SMALL` UAVs on Python floats: the pairs
        ``(i, j)``, i < j, in row order, whose squared difference summed in axis order is at most
        ``radius * radius`` (each step one IEEE double operation, as numpy's: the pairs of the numpy
        code this replaced, kept in ``tests/test_loop_fast11.py`` and compared there).

        Parameters
        ----------
        P : ndarray (L, d)   true positions, L <= SMALL
        """
        pl = np.asarray(P, float).tolist()
        r2 = self.radius * self.radius
        out = []
        for i, p in enumerate(pl):
            for j in range(i + 1, len(pl)):
                q = pl[j]
                s = 0.0
                for a, b in zip(p, q):
                    s += (a - b) * (a - b)
                if s <= r2:
                    out.append((i, j))
        return out

    def keys(self, P, near=None, dtype=np.int64) -> np.ndarray:
        """The directed pairs within range as sorted keys ``sender · L + receiver`` (k,): the order
        of :meth:`pairs` (keys are distinct, so one value sort is the lexicographic order).
        ``near``: :meth:`near_pairs` of the same positions, if known. ``dtype``: np.int32 for teams
        with ``L * L < 2**31`` (every key fits): the same values, so the same sorted order, by a value
        sort of half the width (:meth:`send`; the rows it queues are int64 either way)."""
        pr = np.asarray(self.near_pairs(P) if near is None else near, np.intp).reshape(-1, 2)
        L = dtype(len(self.ids))
        a, b = pr[:, 0].astype(dtype), pr[:, 1].astype(dtype)
        return np.sort(np.concatenate([a * L + b, b * L + a]))

    def pairs(self, P, near=None) -> np.ndarray:
        """All (sender row, receiver row) pairs within range, both directions, sorted: (k, 2).
        ``near``: :meth:`near_pairs` of the same positions, if known."""
        s, r = np.divmod(self.keys(P, near), len(self.ids))
        return np.column_stack([s, r])

    def send(self, t: int, P, outbox: list, pairs=None) -> None:
        """Queue ``outbox[k]`` (the message of row k, sent at step t) for every receiver in range
        (``pairs``: :meth:`near_pairs` of ``P``, if known).

        The losses, then the delays, are drawn in the order of :meth:`pairs`; every queued chunk
        (one per delay drawn) is kept sorted by (receiver, sender), the order of :meth:`due`."""
        L = len(self.ids)
        if L <= SMALL and self.drop == 0 and self.delay == 0:     # a few UAVs, no faults: Python ints
            self._send_small(t, outbox, self._near_small(P) if pairs is None else pairs)
            return
        key = self.keys(P, pairs, np.int32 if L * L < 2 ** 31 else np.int64)
        n = len(key)
        keep = ~(self.rng.random(n) < self.drop) if self.drop > 0 else None
        lag = self.rng.integers(0, self.delay + 1, n) if self.delay > 0 else None
        if keep is not None:
            key = key[keep]
            lag = lag[keep] if lag is not None else None
        self.sent[t] = _boxed(outbox)
        groups = [(0, key)] if lag is None else [(k, key[lag == k]) for k in range(self.delay + 1)]
        for k, kk in groups:
            if not len(kk):
                continue
            if keep is None and lag is None:     # every pair both ways: the same listing read the
                r, s = np.divmod(kk, L)          # other way round is sorted by (receiver, sender)
            else:
                r, s = np.divmod(np.sort((kk % L) * L + kk // L), L)
            self.pending.setdefault(t + 1 + k, []).append((t, s.astype(np.int64), r.astype(np.int64)))

    def _send_small(self, t: int, outbox: list, pairs) -> None:
        """:meth:`send` of a team of at most :data:`SMALL` UAVs without losses or delays (no draw
        from the fault stream): the directed keys ``sender · L + receiver`` sorted as Python ints,
        queued as one chunk of int64 rows (the general path's arrays, bit for bit:
        ``tests/test_loop_fast11.py``).

        Parameters
        ----------
        t : int          sending step
        outbox : list    row k's message at k (L,)
        pairs : (k, 2)   :meth:`near_pairs` of the positions (array or list of row pairs)
        """
        L = len(self.ids)
        pl = pairs.tolist() if isinstance(pairs, np.ndarray) else list(pairs)
        key = sorted([a * L + b for a, b in pl] + [b * L + a for a, b in pl])
        self.sent[t] = _boxed(outbox)
        if key:                                  # every pair both ways: the same listing read the
            r = np.array([k // L for k in key], np.int64)    # other way round is sorted by
            s = np.array([k % L for k in key], np.int64)     # (receiver, sender)
            self.pending.setdefault(t + 1, []).append((t, s, r))

    def due(self, t: int):
        """Deliveries due at step t as arrays (removed from the queue): receiver rows, sender rows and
        sending steps, each (k,) int64, sorted by receiver, then sender, then sending step. The
        message of a delivery is ``self.sent[step][sender]``."""
        chunks = self.pending.pop(t, [])
        for old in [s for s in self.sent if s < t - 1 - self.delay]:
            del self.sent[old]
        if not chunks:
            self.delivered = 0
            z = np.zeros(0, np.int64)
            return z, z, z
        if len(chunks) == 1:                     # one sending step: already in order
            ts, S, R = chunks[0]
            TS = np.full(len(S), ts, np.int64)
        else:                                    # (receiver, sender, step) as one key: a value sort
            L = len(self.ids)
            t0 = min(c[0] for c in chunks)
            span = max(c[0] for c in chunks) - t0 + 1
            key = np.sort(np.concatenate([(c[2] * L + c[1]) * span + (c[0] - t0) for c in chunks]))
            rs, TS = np.divmod(key, span)
            R, S = np.divmod(rs, L)
            TS += t0
        self.delivered = len(S)
        return R, S, TS

    def messages(self, S, TS) -> np.ndarray:
        """The messages of deliveries (sender rows S, sending steps TS): object array (k,)."""
        if not len(S):
            return np.empty(0, object)
        if len(TS) <= 64:                        # (a few: Python's min and max of the same ints)
            tl = TS.tolist()
            lo, hi = min(tl), max(tl)
        else:
            lo, hi = int(TS.min()), int(TS.max())
        if lo == hi:
            return self.sent[lo][S]
        out = np.empty(len(S), object)
        for ts in range(lo, hi + 1):
            sel = TS == ts
            if sel.any():
                out[sel] = self.sent[ts][S[sel]]
        return out

    def inboxes(self, t: int) -> dict:
        """Deliveries due at step t: {receiver row: [messages]} (removed from the queue)."""
        R, S, TS = self.due(t)
        if not len(R):
            return {}
        M = self.messages(S, TS)
        cut = np.flatnonzero(np.diff(R)) + 1
        starts = np.concatenate([[0], cut])
        return {int(R[a]): list(m) for a, m in zip(starts.tolist(), np.split(M, cut))}


def brute_force_pairs(P, radius: float) -> np.ndarray:
    """The same pairs as :meth:`Network.pairs`, by checking every pair (a test oracle)."""
    L = len(P)
    out = [(i, j) for i in range(L) for j in range(L) if i != j and np.linalg.norm(P[i] - P[j]) <= radius]
    return np.array(out, dtype=int).reshape(-1, 2)


def _boxed(outbox) -> np.ndarray:
    """The outbox as an object array (L,), element by element: a message may be a tuple."""
    box = np.empty(len(outbox), object)
    for i, o in enumerate(outbox):
        box[i] = o
    return box
