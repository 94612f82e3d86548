"""The message layer of the simulator: range, delay and loss (CONTRACT.md ``communication``).

A message sent at step t reaches each UAV within the communication radius of the sender (their
true positions at t) at some step in ``[t+1, t+1+delay]`` or never. Delays and losses are drawn
per (message, receiver) from their own seeded stream, in the canonical order of (sender,
receiver) pairs, so that no result depends on the order in which agents are stepped.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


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

    def near_pairs(self, P) -> np.ndarray:
        """The unordered pairs of rows within range (k, 2), as the k-d tree gives them (i < j, in no
        particular order): what :meth:`pairs` and ``Evidence.step`` (the same radius) derive theirs from.

        Parameters
        ----------
        P : ndarray (L, d)   true positions
        """
        if len(P) < 2:
            return np.zeros((0, 2), dtype=int)
        return cKDTree(P).query_pairs(self.radius, output_type="ndarray")

    def pairs(self, P, near=None) -> np.ndarray:
        """All (sender row, receiver row) pairs within range, both directions, sorted: (k, 2).
        ``near``: :meth:`near_pairs` of the same positions, if known."""
        pr = self.near_pairs(P) if near is None else near
        if not len(pr):
            return np.zeros((0, 2), dtype=int)
        both = np.vstack([pr, pr[:, ::-1]])
        return both[np.lexsort((both[:, 1], both[:, 0]))]

    def send(self, t: int, P, outbox: list, pairs=None) -> None:
        """Queue ``outbox[k]`` (the message of row k, sent at step t) for every receiver in range
        (``pairs``: :meth:`near_pairs` of ``P``, if known)."""
        pr = self.pairs(P, pairs)
        n = len(pr)
        lost = self.rng.random(n) < self.drop if self.drop > 0 else np.zeros(n, bool)
        lag = self.rng.integers(0, self.delay + 1, n) if self.delay > 0 else np.zeros(n, int)
        keep = ~lost
        pr, lag = pr[keep], lag[keep]
        box = np.empty(len(outbox), object)
        for i, o in enumerate(outbox):           # element by element: a message may be a tuple
            box[i] = o
        self.sent[t] = box
        for k in np.unique(lag).tolist():
            sel = lag == k
            self.pending.setdefault(t + 1 + k, []).append((t, pr[sel, 0], pr[sel, 1]))

    def due(self, t: int):
        """Deliveries due at step t as arrays (removed from the queue): receiver rows, sender rows and
        sending steps, each (k,), sorted by receiver, then sender, then sending step. The message of
        a delivery is ``self.sent[step][sender]``."""
        chunks = self.pending.pop(t, [])
        for old in [s for s in self.sent if s < t - 1 - self.delay]:
            del self.sent[old]
        if not chunks:
            self.delivered = 0
            z = np.zeros(0, np.int64)
            return z, z, z
        S = np.concatenate([c[1] for c in chunks]).astype(np.int64)
        R = np.concatenate([c[2] for c in chunks]).astype(np.int64)
        TS = np.concatenate([np.full(len(c[1]), c[0], np.int64) for c in chunks])
        o = np.lexsort((TS, S, R))
        self.delivered = len(S)
        return R[o], S[o], TS[o]

    def messages(self, S, TS) -> np.ndarray:
        """The messages of deliveries (sender rows S, sending steps TS): object array (k,)."""
        out = np.empty(len(S), object)
        for ts in np.unique(TS).tolist():
            sel = TS == ts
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
