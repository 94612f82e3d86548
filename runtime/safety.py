"""The per-step safety evidence (run file ``/safety``, docs/method.md §7.5).

For every pair (i, j) within communication range at step t, the certified lower bound on
``‖p_i(t+1) − p_j(t+1)‖`` that the protocol relied on:

* a UAV that moved at t certified, against its disk of the other, ``β = n·(r − c) − σ(n) − δa``
  (>= α_min by (C)); when both moved the larger of the two is kept;
* when both held, their references are those of step t−1, so the pair's bound of t−1 still holds
  (``by`` = 0: inherited);
* at t = 0 the bound of the public starts (``by`` = 0).

The table is what an outside check needs: ``bound >= α_min`` and ``distance(t+1) >= bound``.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

DTYPE = [("t", "i4"), ("uav_i", "i4"), ("uav_j", "i4"), ("bound", "f8"), ("by", "i4"), ("age", "i4")]


class Evidence:
    """Builds the /safety rows step by step."""

    def __init__(self, ids, starts, shape, radius: float, enabled: bool = True, pair_shape=None):
        """``pair_shape(a, b)`` (ids -> Shape), heterogeneous teams: the pair's shape (docs §7.7)
        for the bounds at the starts; default ``shape`` for every pair."""
        self.ids = list(ids)
        self.radius, self.enabled, self.shape = radius, enabled, shape
        self.last: dict = {}
        self.rows: list = []
        S = np.array([starts[i] for i in self.ids])
        for a, b in cKDTree(S).query_pairs(radius + 1.0, output_type="ndarray").tolist():
            D = S[a] - S[b]
            if pair_shape is not None:
                shape = pair_shape(self.ids[a], self.ids[b])
            n = D / max(np.linalg.norm(D), 1e-12)
            W = np.vstack([shape.W, n])
            gap = W @ D - shape.width(W)
            self.last[(a, b)] = (float(np.max(gap)), 0, 0)

    def step(self, t: int, P, records) -> None:
        """``records[k]`` is agent row k's ``last`` dict (action, ids, bound, ages)."""
        if not self.enabled:
            return
        rowof = {u: k for k, u in enumerate(self.ids)}
        cert, moved = {}, set()
        for k, rec in enumerate(records):
            if rec.get("action") == "hold":
                continue
            moved.add(k)
            uid = self.ids[k]
            for o, b, a in zip(rec["ids"].tolist(), rec["bound"].tolist(), rec["ages"].tolist()):
                key = tuple(sorted((k, rowof[o])))
                if key not in cert or b > cert[key][0]:
                    cert[key] = (b, uid, a)
        for key, v in cert.items():
            self.last[key] = v
        pr = cKDTree(P).query_pairs(self.radius, output_type="ndarray")
        for a, b in pr.tolist():
            key = (a, b) if a < b else (b, a)
            if key in cert:
                bound, by, age = cert[key]
            elif a in moved or b in moved:  # a move without a certificate for this pair: no bound
                bound, by, age = -np.inf, -1, -1
                self.last[key] = (bound, by, age)
            else:                           # both held: the bound of their unchanged references
                bound, _, age = self.last.get(key, (-np.inf, -1, -1))
                by = 0
            self.rows.append((t, self.ids[key[0]], self.ids[key[1]], bound, by, age))

    def table(self) -> np.ndarray:
        return np.array(self.rows, dtype=DTYPE)
