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
        self.pending: dict = {}            # step -> {receiver row: [messages]}
        self.delivered = 0                 # deliveries made (for the benchmarks)

    def pairs(self, P) -> np.ndarray:
        """All (sender row, receiver row) pairs within range, both directions, sorted: (k, 2)."""
        tree = cKDTree(P)
        pr = tree.query_pairs(self.radius, output_type="ndarray")
        if not len(pr):
            return np.zeros((0, 2), dtype=int)
        both = np.vstack([pr, pr[:, ::-1]])
        return both[np.lexsort((both[:, 1], both[:, 0]))]

    def send(self, t: int, P, outbox: list) -> None:
        """Queue ``outbox[k]`` (the message of row k, sent at step t) for every receiver in range."""
        pr = self.pairs(P)
        n = len(pr)
        lost = self.rng.random(n) < self.drop if self.drop > 0 else np.zeros(n, bool)
        lag = self.rng.integers(0, self.delay + 1, n) if self.delay > 0 else np.zeros(n, int)
        for (s, r), gone, k in zip(pr.tolist(), lost.tolist(), lag.tolist()):
            if not gone:
                self.pending.setdefault(t + 1 + k, {}).setdefault(r, []).append(outbox[s])

    def inboxes(self, t: int) -> dict:
        """Deliveries due at step t: {receiver row: [messages]} (removed from the queue)."""
        box = self.pending.pop(t, {})
        self.delivered = sum(len(v) for v in box.values())
        return box


def brute_force_pairs(P, radius: float) -> np.ndarray:
    """The same pairs as :meth:`Network.pairs`, by checking every pair (a test oracle)."""
    L = len(P)
    out = [(i, j) for i in range(L) for j in range(L) if i != j and np.linalg.norm(P[i] - P[j]) <= radius]
    return np.array(out, dtype=int).reshape(-1, 2)
