"""What one agent knows of the others: the freshest reference of each, its age, and the topology.

Nothing here is ever assumed fresh. A reference known from step ``t_s`` may have moved by at most
``δ`` per step since (the protocol's motion bound), so at step ``t`` the other's reference lies in
the disk ``B(c, δ (t − t_s))`` — docs/method.md §7, (K).
"""
from __future__ import annotations

import numpy as np

from .messages import Message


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
        self.me = me
        self.ids = np.array(sorted(k for k in starts if k != me), dtype=int)
        self._row = {int(k): i for i, k in enumerate(self.ids)}
        self.C = np.array([starts[k] for k in self.ids], float).reshape(len(self.ids), -1)
        self.ts = np.full(len(self.ids), -1, dtype=int)
        k, d = self.C.shape
        self.fz = np.full(k, -1, dtype=int)             # promised to hold up to this step
        self.sa = np.zeros((k, d))                      # side commitment: sa·r >= sb up to step su
        self.sb = np.zeros(k)
        self.su = np.full(k, -1, dtype=int)
        self.latest: dict[int, Message] = {}
        self.detected: set = set()
        self.aggregated: dict = {}          # corridor -> {uid: chain position}
        self.exited: dict = {}              # corridor -> {uid: exit order}

    # ---------------------------------------------------------------- input
    def read(self, inbox) -> None:
        """Merge an inbox (messages sent at earlier steps, in any order): freshest wins."""
        for msg in sorted(inbox, key=lambda m: (m.sender, m.t)):
            if msg.sender == self.me:
                continue
            self._ref(msg.sender, msg.ref, msg.t, msg.frozen, msg.side)
            old = self.latest.get(msg.sender)
            if old is None or msg.t > old.t:
                self.latest[msg.sender] = msg
            for uid, r, ts, fz, side in msg.relay:
                if uid != self.me:
                    self._ref(uid, r, ts, fz, side)
            for ev in msg.events:
                self._apply(ev)

    def _ref(self, uid, r, ts, fz=-1, side=None):
        """A fresher entry replaces the whole entry: reference, promise, side commitment (the
        sender's latest commitments supersede its earlier ones, see Agent)."""
        k = self._row.get(int(uid))
        if k is not None and ts > self.ts[k]:
            self.C[k] = r
            self.ts[k] = ts
            self.fz[k] = fz
            if side is None:
                self.su[k] = -1
            else:
                self.sa[k], self.sb[k], self.su[k] = side[0], side[1], side[2]

    def _apply(self, ev):
        if ev[0] == "detect":
            self.detected.add(ev[1])
        elif ev[0] == "aggregate":
            self.aggregated.setdefault(ev[1], {})[ev[3]] = ev[2]
        elif ev[0] == "disaggregate":
            self.exited.setdefault(ev[1], {})[ev[3]] = ev[2]

    # ---------------------------------------------------------------- queries
    def ages(self, t: int) -> np.ndarray:
        """(k,) the number of steps in which each reference may have moved since it was known:
        ``t − max(t_s, frozen)``, at least 0 (docs §7.1: (K))."""
        return np.maximum(t - np.maximum(self.ts, self.fz), 0)

    def near(self, t: int, r, delta: float, reach: float):
        """Rows (ids, centres (k, d), ages (k,), table rows) of the UAVs whose disk can come within ``reach``
        of any point within ``delta`` of ``r``; the others cannot constrain a move this step."""
        a = self.ages(t)
        if not len(a):
            return self.ids, self.C, a, np.zeros(0, int)
        dist = np.linalg.norm(self.C - r, axis=1)
        keep = dist - delta * a <= reach + delta
        return self.ids[keep], self.C[keep], a[keep], np.flatnonzero(keep)

    def sides(self, t: int, rows):
        """Side commitments (axis (k, d), b (k,), valid (k,) bool) of the given table rows at step t."""
        return self.sa[rows], self.sb[rows], self.su[rows] >= t

    def relay(self, t: int, r, radius: float, max_age: int) -> tuple:
        """Entries for other UAVs' tables: fresh references (age <= max_age) within ``radius``."""
        a = t - self.ts
        keep = (a <= max_age) & (np.linalg.norm(self.C - r, axis=1) <= radius)
        return tuple((int(self.ids[k]), self.C[k].copy(), int(self.ts[k]), int(self.fz[k]),
                      None if self.su[k] < 0 else (self.sa[k].copy(), float(self.sb[k]), int(self.su[k])))
                     for k in np.flatnonzero(keep))

    def reference(self, uid):
        """The freshest known reference of ``uid`` (d,)."""
        return self.C[self._row[int(uid)]].copy()

    def message(self, uid):
        return self.latest.get(uid)

    def known(self, t: int, max_age: int):
        """Latest messages not older than ``max_age`` steps (for liveness decisions only)."""
        return {u: m for u, m in self.latest.items() if t - m.t <= max_age}

    def events(self) -> tuple:
        """Everything known of the topology, for gossip."""
        return tuple([("detect", c) for c in sorted(self.detected)]
                     + [("aggregate", c, k, u) for c in sorted(self.aggregated)
                        for u, k in sorted(self.aggregated[c].items())]
                     + [("disaggregate", c, k, u) for c in sorted(self.exited)
                        for u, k in sorted(self.exited[c].items())])
