"""Mode transitions and mode targets (the paper's DMPC algorithm, steps 9-26; METHOD §1-2).

grid → (corridor detected) approach → (in B(x_in, R_in) ∩ ∪T_j: LF-Agg) platoon → (in B(x_fin,
R_fin): LF-Dis) depart → (past the departure line) grid → … → done (the leader at the goal).

None of this is needed for safety: a mode only chooses the *target* and the controller that
proposes a move; every move is certified (or replaced by holding) by the agent (§7). Liveness
devices here (queue slots, exit keep-out) are therefore allowed to be heuristic.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from setsynth.formation import right_of

from .topology import topology


@functools.lru_cache(maxsize=64)
def _topology(order: tuple, sizes: tuple, reach: float) -> dict:
    """:func:`topology` of public data, computed once per process for every agent that derives the
    same order (it is O(L · level width); each agent used to compute it for the whole team). Callers
    must not mutate the result (set_topology copies what it keeps)."""
    return topology(order, sizes, reach)


@functools.lru_cache(maxsize=256)
def _edges(key: bytes, k: int):
    """Edge data of a polygon (vertices as bytes): starts a (k, 2), edges e = a_{i+1} − a_i (k, 2),
    their squared lengths (k,), and the same as a tuple of plain-float rows (a0, a1, e0, e1, ee)."""
    a = np.frombuffer(key, dtype=float).reshape(k, 2)
    e = np.roll(a, -1, axis=0) - a
    ee = np.sum(e * e, axis=1)
    rows = tuple(zip(a[:, 0].tolist(), a[:, 1].tolist(), e[:, 0].tolist(), e[:, 1].tolist(), ee.tolist()))
    return a, e, ee, rows


def edges(poly: np.ndarray):
    """:func:`_edges` of a polygon (k, 2) (cached by its bytes)."""
    P = np.ascontiguousarray(poly, dtype=float)
    return _edges(P.tobytes(), P.shape[0])


def closest_point(poly: np.ndarray, p: np.ndarray):
    """Closest point of a convex polygon (CCW vertices) to p, and whether p is inside; in 3-D of
    the convex hull of the points (:func:`setsynth.runtime.obstacles.closest_point_3d`).

    In 2-D: the closest point of every edge (the projection clipped to the segment), the nearest
    of them (the first on ties), inside when p is on the inner side of (or on) every edge. Plain
    float arithmetic, in the same operation order as the vectorised form: the same bits.
    """
    if poly.shape[1] == 3:
        from .obstacles import closest_point_3d
        return closest_point_3d(poly, p)
    p0, p1 = float(p[0]), float(p[1])
    best0 = best1 = 0.0
    bd = float("inf")
    inside = True
    pd = _probe_data(poly)                      # a team obstacle's edge rows, by the object
    rows = pd[0] if pd is not None else edges(poly)[3]
    for a0, a1, e0, e1, ee in rows:
        w0, w1 = p0 - a0, p1 - a1
        t = (w0 * e0 + w1 * e1) / ee
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
        q0, q1 = a0 + t * e0, a1 + t * e1
        r0, r1 = q0 - p0, q1 - p1
        dd = r0 * r0 + r1 * r1
        if dd < bd:
            bd, best0, best1 = dd, q0, q1
        if e0 * w1 - e1 * w0 < 0:
            inside = False
    return np.array([best0, best1]), inside


def segment_clear_2d(poly: np.ndarray, P: np.ndarray, rho: float) -> bool:
    """Is every point of P (s, 2) outside the polygon and at least ``rho`` from it? (the test of
    :func:`closest_point` applied to every point at once)."""
    a, e, ee, _ = edges(poly)
    px, py = P[:, 0:1], P[:, 1:2]
    wx, wy = px - a[:, 0], py - a[:, 1]                        # (s, k): sample minus edge start
    ex, ey = e[:, 0], e[:, 1]
    t = (wx * ex + wy * ey) / ee
    np.clip(t, 0.0, 1.0, out=t)
    rx, ry = a[:, 0] + t * ex - px, a[:, 1] + t * ey - py      # closest point of each edge − sample
    if np.sqrt(np.min(rx * rx + ry * ry)) < rho:
        return False
    return not np.any(np.all(ex * wy - ey * wx >= 0, axis=1))  # a sample inside (or on) the polygon


_PROBE: dict = {}

#: :meth:`Modes.visible` probes a polygon of at most this many edges only: its 1 + k probes cost
#: k (1 + k) edge tests in Python floats, wasted when the segment is clear (measured, 49 samples:
#: 8 µs at k = 4 against 29 µs for ``segment_clear_2d``; 195 µs at k = 32 against 43 µs)
PROBE_EDGES = 8


def _probe_data(poly: np.ndarray):
    """A polygon's :func:`edges` rows, its vertex mean (c0, c1) and whether :func:`blocked_sample`
    may be used on it (every edge of positive squared length, every coordinate below 1e100 in
    magnitude: no division by zero, no overflow, no NaN in the sample test); cached per polygon
    object (kept in the entry, so that its id is not reused while remembered). Only for read-only
    arrays that own their data (the team's obstacles); others: None."""
    hit = _PROBE.get(id(poly))
    if hit is not None and hit[0] is poly:
        return hit[1]
    if type(poly) is not np.ndarray or poly.flags.writeable or poly.base is not None:
        return None
    rows = edges(poly)[3]
    P = poly.tolist()
    ok = all(r[4] > 0.0 for r in rows) and all(abs(v) < 1e100 for q in P for v in q)
    n = max(len(P), 1)
    c0 = sum(q[0] for q in P) / n
    c1 = sum(q[1] for q in P) / n
    if len(_PROBE) > 1024:
        _PROBE.clear()
    data = (rows, c0, c1, ok)
    _PROBE[id(poly)] = (poly, data)
    return data


def blocked_sample(rows, al, Dl, s: float, rho: float) -> bool:
    """Is the sample ``p = a + s D`` (``a + S[:, None] * D``'s row of ``s``) of a segment inside the
    polygon of :func:`edges` rows ``rows`` or nearer than ``rho`` to it, as :func:`segment_clear_2d`
    computes it for that row? The same IEEE operations in the same order, in Python floats (``rows``
    and ``al``, ``Dl`` (a, D as lists) finite, below 1e100, every edge of positive length: see
    :func:`_probe_data`). True means ``segment_clear_2d`` on samples that include this one is False:
    the smallest distance is at most this sample's (``np.min``; ``sqrt`` is monotone) and an inside
    sample makes its ``np.any`` true."""
    p0, p1 = al[0] + s * Dl[0], al[1] + s * Dl[1]
    inside = True
    for a0, a1, e0, e1, ee in rows:
        w0, w1 = p0 - a0, p1 - a1
        t = (w0 * e0 + w1 * e1) / ee
        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)         # np.clip (no NaN here)
        r0, r1 = a0 + t * e0 - p0, a1 + t * e1 - p1
        if math.sqrt(r0 * r0 + r1 * r1) < rho:
            return True
        if not e0 * w1 - e1 * w0 >= 0:
            inside = False
    return inside


def _probe_index(c0: float, c1: float, al, Dl, n: int) -> int:
    """The sample (of n, evenly spaced from a to a + D) nearest the projection of (c0, c1) on the
    segment: where a segment through an obstacle is most likely blocked (a guess: any index is a
    valid probe)."""
    dd = Dl[0] * Dl[0] + Dl[1] * Dl[1]
    if not dd > 0.0:
        return 0
    u = ((c0 - al[0]) * Dl[0] + (c1 - al[1]) * Dl[1]) / dd
    u = 0.0 if not u > 0.0 else (1.0 if u > 1.0 else u)
    return int(round(u * (n - 1)))


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` of a float64 vector without its overhead: ``sqrt(v.dot(v))``, what
    it computes for a 1-D real array (the same bits)."""
    return math.sqrt(v.dot(v))


def _far(a, b, dist: float) -> bool:
    """``np.sqrt(e @ e) >= dist`` for ``e = a − b`` (float64 (d,) arrays), the same answer: decided
    from ``max|e_k| <= ‖e‖ <= Σ|e_k|`` (Python floats: the same subtractions) when one of them is
    beyond ``dist`` by a relative 1e-9 (far above the rounding of the dot product and the root) or
    the sum below it with an absolute 1e-150 to spare (any underflow of the squares), else from the
    sum of squares against dist² with the same margins, else by the array formula itself."""
    return _far_l(a.tolist(), b.tolist(), a, b, dist)


def _far_l(al, bl, a, b, dist: float) -> bool:
    """:func:`_far` with ``al``, ``bl``: ``a.tolist()`` and ``b.tolist()``."""
    if len(al) == 2:                       # the loop below, unrolled (s = 0.0 + v0 = v0: v0 >= 0)
        v0, v1 = abs(al[0] - bl[0]), abs(al[1] - bl[1])
        s = v0 + v1
        m = v0 if v0 > 0.0 else 0.0
        if v1 > m:
            m = v1
    else:
        s = m = 0.0
        for ak, bk in zip(al, bl):
            v = abs(ak - bk)
            s += v
            if v > m:
                m = v
    if m >= dist * (1.0 + 1e-9):
        return True
    if s * (1.0 + 1e-9) + 1e-150 < dist:
        return False
    # between the two (max|e_k| < dist < Σ|e_k|): the squares summed in Python floats, against dist²,
    # with the same relative margin (far above the rounding of either sum of squares, of dist² and of
    # the root) and an absolute 1e-300 below (far above any underflow of the squares); only while
    # nothing over- or underflows there
    if len(al) == 2:
        ss = v0 * v0 + v1 * v1
    else:
        ss = 0.0
        for ak, bk in zip(al, bl):
            v = ak - bk
            ss += v * v
    dd = dist * dist
    if 1e-290 < dd < 1e290 and ss < 1e290:
        if ss >= dd * (1.0 + 1e-9):
            return True
        if ss * (1.0 + 1e-9) + 1e-300 < dd:
            return False
    e = a - b
    return bool(np.sqrt(e @ e) >= dist)


_SAMPLES: dict = {}


def _samples(n: int) -> np.ndarray:
    """``np.linspace(0, 1, n)``, cached per n (read-only)."""
    S = _SAMPLES.get(n)
    if S is None:
        if len(_SAMPLES) > 4096:
            _SAMPLES.clear()
        S = _SAMPLES[n] = _readonly(np.linspace(0.0, 1.0, n))
    return S


def _length_bound(a, b, al=None, bl=None) -> float:
    """An upper bound of ``sqrt((b − a)·(b − a))`` as computed (rounded): ``Σ|b_k − a_k|`` (at least
    the Euclidean length) with a relative margin of 1e-9 (far above the rounding of the sum, the
    dot product and the root) and an absolute one of 1e-150 (beyond any underflow of the squares).
    A point farther than this plus ρ from every obstacle is farther than the computed length plus
    ρ: :meth:`Modes.visible` then returns True without the length (monotone rounding of ``+ ρ``).
    ``al``, ``bl``: ``a.tolist()``, ``b.tolist()`` when the caller has them."""
    if al is None:
        al = a.tolist()
    if bl is None:
        bl = b.tolist()
    if len(al) == 2:                       # the loop below, unrolled (0.0 + x = x for x >= 0)
        s = abs(bl[0] - al[0]) + abs(bl[1] - al[1])
    else:
        s = 0.0
        for ak, bk in zip(al, bl):
            s += abs(bk - ak)
    return s * (1.0 + 1e-9) + 1e-150


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


_HALF: dict = {}

#: :func:`_far_l`'s first threshold ``dist · (1 + 1e-9)`` for the breadcrumb distance 0.5 (the same
#: product: Python folds ``1.0 + 1e-9`` as it adds at run time, and 0.5 · c is exact)
_FAR_HI = 0.5 * (1.0 + 1e-9)

#: slot offsets of headings that cannot change, for the whole process: (id(heading), Δlateral,
#: Δlevel, spacing) -> (heading, the Modes._off entry) (Modes._slot_offset)
_OFFSETS: dict = {}


def _half_width(shape) -> float:
    """Half the smallest width of a shape, ``0.5 min σ_W``, cached per shape object."""
    hit = _HALF.get(id(shape))
    if hit is None or hit[0] is not shape:
        hit = _HALF[id(shape)] = (shape, 0.5 * float(np.min(shape.sigW)))
    return hit[1]


#: :func:`known_pairs` walks a table of at most this many columns in Python (beyond it: ``known``)
KNOWN_SMALL = 32


def known_pairs(know, t: int, max_age: int) -> list:
    """The ``(uid, message)`` pairs of ``know.known(t, max_age)`` (latest messages not older than
    ``max_age`` steps), in the table's column order instead of by id: for callers whose answer does
    not depend on the order (a count). A table of at most :data:`KNOWN_SMALL` columns is walked in
    Python (the same integer tests on its ``lt``: received at, −1 never; columns are distinct ids),
    without ``known``'s arrays, sort and dictionary; a table without ``lt`` arrays: through ``known``.

    Returns
    -------
    list of (int, Message)
    """
    lt = getattr(know, "lt", None)
    if lt is None or len(lt) > KNOWN_SMALL:         # (another table type: its known itself)
        return list(know.known(t, max_age).items())
    lm, cols = know.lm, know.cols
    return [(int(cols[i]), lm[i]) for i, ti in enumerate(lt.tolist()) if ti >= 0 and t - ti <= max_age]


class Modes:
    """The mode state of one agent and its transitions."""

    def __init__(self, uid, team):
        self.id, self.T = uid, team
        self.set_topology(team.initial_order)
        self.mode = "grid"
        self.corridor = -1
        self.crossed: set = set()
        self.chain, self.j = 0, -1
        # the leader's heading at t = 0 (public data: its start and the first target, as
        # leader_target computes it), so that no member flies its first steps in another frame
        # while the leader's heading travels down its chain of predecessors; replaced, never
        # changed in place (messages share it)
        self.heading = team.initial_heading
        self.my_exit = None
        self.depart_to = None
        self.dep_axis = None
        self._queue: dict = {}           # corridor -> (queue slots, all on one lane)
        self._off = None                 # slot_offset's last (heading bits, Δlateral, Δlevel, spacing, offset,
        #                                  the heading if it cannot change (else None), the offset as floats)
        self._trail_l = None             # (trail[-1], its floats): the last breadcrumb (read-only) as floats
        self._rho = None                 # visible's (shape, half width) of the agent's own shape
        self._probe_last = None          # _visible_2d's last blocking probe: (obstacle, probe point x, y)

    def set_topology(self, order):
        self.trail: list = []            # the predecessor's references, as heard (breadcrumbs)
        topo = _topology(tuple(order), tuple(self.T.sizes), self.T.topo_reach)
        self.level, self.pre, self.lateral, nb = topo[self.id]
        self.neighbours = list(nb)
        self.pre_lateral = topo[self.pre][2] if self.pre is not None else 0
        self.pre_rise = float(self.level - topo[self.pre][0]) if self.pre is not None else 1.0    # 1 or 0

    def next_corridor(self):
        """The smallest corridor index not crossed yet, −1 when all are."""
        crossed = self.crossed
        for c in range(len(self.T.corridors)):
            if c not in crossed:
                return c
        return -1

    def _walls_near(self, c, p):
        cor = self.T.corridors[c]
        near = set(self.T.obstacles_near_list(p, self.T.R))
        return any(np.linalg.norm(closest_point(self.T.obstacles[k], p)[0] - p) <= self.T.R
                   for k in cor.walls if k in near)

    def _order(self, know):
        """The grid order after the last corridor crossed: the exit order as known, then the UAVs
        not known to have left yet (in the initial order)."""
        last = max(self.crossed) if self.crossed else None
        if last is None:
            return self.T.initial_order
        ex = dict(know.exited.get(last, {}))
        ex[self.id] = self.my_exit
        first = [u for u, _ in sorted(ex.items(), key=lambda kv: (kv[1], kv[0]))]
        return first + [u for u in self.T.initial_order if u not in ex]

    def _refresh_topology(self, know):
        """Re-derive level/predecessor/slot when more of the exit order becomes known."""
        if not self.crossed or self.mode not in ("grid", "depart", "done"):
            return
        key = (max(self.crossed), len(know.exited.get(max(self.crossed), {})))
        if key != getattr(self, "_topo_key", None):
            self._topo_key = key
            trail = self.trail
            pre = self.pre
            self.set_topology(self._order(know))
            if self.pre == pre:
                self.trail = trail

    def update(self, t, x, know, log):
        """Apply the transitions for this step's measurement; append events to ``log``."""
        if self.mode == "grid" and self.level != 1 and not self.crossed:
            # a grid follower before any crossing: of the transitions below only grid → approach (a
            # detected corridor) can apply; without it, none does (nothing crossed: the next corridor
            # is the first, if any — next_corridor's answer)
            if not self.T.corridors or 0 not in know.detected:
                return
        T = self.T
        d = T.model.dim
        nxt = self.next_corridor()
        if self.mode == "grid" and self.level == 1 and nxt >= 0 and nxt not in know.detected \
                and self._walls_near(nxt, x[:d]):
            know.note(("detect", nxt))
            log.append((t, "detect", nxt))
        if self.mode == "depart" and self.dep_axis @ (x[:d] - self.depart_to) >= -1.0:
            self.mode = "grid"
        if self.mode == "grid" and nxt >= 0 and nxt in know.detected:
            self.mode, self.corridor = "approach", nxt
        if self.mode == "approach":
            cor = T.corridors[self.corridor]
            if _norm(x - cor.entrance) <= cor.R_in and cor.index_of(x) >= 0:
                self.chain = len(know.aggregated.get(self.corridor, {})) + 1
                know.note(("aggregate", self.corridor, self.chain, self.id))
                log.append((t, "aggregate", self.corridor))
                self.mode, self.level = "platoon", 0
        if self.mode == "platoon":
            cor = T.corridors[self.corridor]
            if _norm(x - cor.exit) <= cor.R_fin:
                c = self.corridor
                self.my_exit = len(know.exited.get(c, {}))
                know.note(("disaggregate", c, self.my_exit, self.id))
                log.append((t, "disaggregate", c))
                self.crossed.add(c)
                self.set_topology(self._order(know))
                self.chain, self.j, self.corridor = 0, -1, -1
                self.mode, self.depart_to, self.dep_axis = "depart", cor.departure, cor.axis
        if self.crossed:                             # (_refresh_topology does nothing before a crossing)
            self._refresh_topology(know)
        if self.mode == "grid" and self.level == 1 and self.next_corridor() < 0 \
                and _norm(x - T.goal) <= 1.0:
            self.mode = "done"
        if self.mode == "done" and self.level != 1:
            self.mode = "grid"

    # ------------------------------------------------------------------ targets
    def leader_target(self, x):
        T = self.T
        d = T.model.dim
        c = self.next_corridor()
        tgt = T.corridors[c].entrance[:d] if c >= 0 else T.goal[:d]
        v = tgt - x[:d]
        if d == 3:                      # the grid keeps to the horizontal plane: a horizontal heading
            v = v * np.array([1.0, 1.0, 0.0])
        if np.linalg.norm(v) > 0.5:
            self.heading = _readonly(v / np.linalg.norm(v))
        return tgt

    def slot_offset(self, heading):
        """Offset of this follower's slot from its predecessor's reference:
        ``spacing · (Δlateral · right_of(h) − Δlevel · h)``, Δlevel = 1 (the predecessor one level up)
        or 0 (in the same level: docs §5, "Formation"). In 2-D in Python floats with right_of(h) =
        (h_1, −h_0), the same IEEE operations as on arrays (read-only); ``1.0 · h`` is h exactly."""
        return self._slot_offset(heading)[0]

    def _slot_offset(self, heading):
        """:meth:`slot_offset` and the offset as Python floats (its ``tolist()``)."""
        T = self.T
        c, e = self.lateral - self.pre_lateral, self.pre_rise
        sp = T.spacing
        hit = self._off
        # the same heading object, which cannot have changed (read-only, owning its data): its bits
        if hit is not None and hit[5] is heading and hit[1] == c and hit[2] == e and hit[3] == sp:
            return hit[4], hit[6]
        h = heading if type(heading) is np.ndarray and heading.dtype == np.float64 else np.asarray(heading, float)
        fixed = h if h is heading and not h.flags.writeable and h.base is None else None
        if fixed is not None:
            # a heading that cannot change is shared down a chain of followers (each takes its
            # predecessor's): the offsets of the same slot computed once for the team, by the object
            key = (id(h), c, e, sp)
            got = _OFFSETS.get(key)
            if got is not None and got[0] is h:
                self._off = got[1]
                return got[1][4], got[1][6]
        hb = h.tobytes()                       # the heading's bits: the same offset for the same bits
        if hit is not None and hit[0] == hb and hit[1] == c and hit[2] == e and hit[3] == sp:
            self._off = hit[:5] + (fixed, hit[6])
            return hit[4], hit[6]
        if len(h) == 2:
            h0, h1 = h.tolist()
            ol = [sp * (c * h1 - e * h0), sp * (c * -h0 - e * h1)]
            off = _readonly(np.array(ol))
        else:
            off = _readonly(sp * (c * right_of(h) - e * h))
            ol = off.tolist()
        self._off = (hb, c, e, sp, off, fixed, ol)
        if fixed is not None:
            if len(_OFFSETS) > 4096:
                _OFFSETS.clear()
            _OFFSETS[key] = (h, self._off)      # (h kept: its id is not reused while remembered)
        return off, ol

    def follower_slots(self, t, know, r):
        """(target, slots for DMPC or None): the predecessor's reference plus the slot offset, and
        its assumed trajectory shifted by the message's age (16). When an obstacle hides the slot
        from the reference ``r``, the target is the latest visible point of the predecessor's trail
        (it flew round the obstacle) and there are no DMPC slots.

        In 2-D the helpers' first tests run inline, in the same operations (no call when they
        decide): the breadcrumb test's screens of :func:`_far_l` (dist 0.5), the remembered slot
        offset of the same heading object (:meth:`_slot_offset`'s first test), the clip of
        :meth:`Team.clip_slot_l` in the box it last used for this model and shape, and
        :meth:`visible`'s no-obstacle-near screen (:meth:`Team.obstacles_far` of the length bound
        plus ρ, the team's remembered gap of ``r`` when it is that object); the helpers decide
        every other case (``tests/test_modes_fast12.py``)."""
        pre = self.pre
        pm = know.message(pre)
        if pm is None or pm.mode not in ("grid", "done"):
            return None, None
        ref = know.reference(pre)                # the freshest, relayed if need be (a copy)
        rl = ref.tolist()
        trail = self.trail
        two = len(rl) == 2
        if trail:                                               # ‖trail[-1] − ref‖ >= 0.5
            q = trail[-1]
            tq = self._trail_l
            if tq is None or tq[0] is not q:                    # (a breadcrumb is read-only: its floats kept)
                tq = self._trail_l = (q, q.tolist())
            ql = tq[1]
            far = None
            if two and len(ql) == 2:                            # _far_l's first two screens, inline
                v0, v1 = abs(ql[0] - rl[0]), abs(ql[1] - rl[1])
                m = v0 if v0 > 0.0 else 0.0
                if v1 > m:
                    m = v1
                if m >= _FAR_HI:
                    far = True
                elif (v0 + v1) * (1.0 + 1e-9) + 1e-150 < 0.5:
                    far = False
            if far is None:
                far = _far_l(ql, rl, q, ref, 0.5)
        if not trail or far:
            ref.setflags(write=False)           # (a copy of the table's: the trail's own, never changed)
            trail.append(ref)
            if len(trail) > 200:
                del trail[:-200]
        h = self.heading = pm.heading
        T = self.T
        hit = self._off                                         # _slot_offset's first test, inline
        if hit is not None and hit[5] is h and hit[1] == self.lateral - self.pre_lateral \
                and hit[2] == self.pre_rise and hit[3] == T.spacing:
            off, ol = hit[4], hit[6]
        else:
            off, ol = self._slot_offset(h)
        box = T._slot_last
        if two and len(ol) == 2 and box is not None and box[0] is T.model and box[1] is T.shape:
            # clip_slot_l's 2-D form, inline (its remembered box of this model and shape)
            lo, hi = box[4], box[5]
            q0, q1 = rl[0] + ol[0], rl[1] + ol[1]
            if lo[0] > q0:
                q0 = lo[0]
            if hi[0] < q0:
                q0 = hi[0]
            if lo[1] > q1:
                q1 = lo[1]
            if hi[1] < q1:
                q1 = hi[1]
            tl = [q0, q1]
        else:
            tl = T.clip_slot_l(rl, ol)                          # clip(ref + off), as floats
        target = np.array(tl)
        if not T.obstacles:                                     # (visible without obstacles: True)
            vis = True
        else:
            al = r.tolist()
            vis = None
            box = T._ob_box
            if two and len(al) == 2 and box is not None:
                # visible's first test: obstacles_far(r, _length_bound(r, target) + ρ)
                hw = self._rho
                if hw is None or hw[0] is not T.shape:
                    hw = self._rho = (T.shape, _half_width(T.shape))
                gl = T._gap_last
                g = gl[1] if gl is not None and gl[0] is r else T._gap_all(r)
                if g > (abs(tl[0] - al[0]) + abs(tl[1] - al[1])) * (1.0 + 1e-9) + 1e-150 + hw[1]:
                    vis = True
            if vis is None:
                vis = self.visible(r, target, al, tl)
        if not vis:
            # follow the trail: from the trail point nearest to r, the farthest one in sight
            E = np.array(self.trail) - r
            k0 = int(np.argmin(np.sqrt(np.add.reduce(E * E, axis=1))))
            for q in reversed(self.trail[k0 + 1:]):
                if self.visible(r, q, al):
                    return q, None
            return self.trail[min(k0 + 1, len(self.trail) - 1)], None
        shift = t - pm.t
        A = pm.assumed
        if A is not None:
            b = shift + self.level - 1
            if len(A) >= b:
                return target, A[shift: b] + off
        return target, None

    def visible(self, a, b, al=None, bl=None) -> bool:
        """Does the segment a–b keep clear (by the tube radius) of every obstacle? (sampled: points
        0.25 m apart or closer, both ends included; in 2-D all samples are tested at once).
        ``al``, ``bl``: ``a.tolist()``, ``b.tolist()`` when the caller has them."""
        T = self.T
        if not T.obstacles:
            return True
        hw = self._rho
        if hw is None or hw[0] is not T.shape:
            hw = self._rho = (T.shape, _half_width(T.shape))
        rho = hw[1]                                      # the hold set's smallest half-width
        if al is None:
            al = a.tolist()
        if bl is None:
            bl = b.tolist()
        if T.obstacles_far(a, _length_bound(a, b, al, bl) + rho):
            return True                                  # no obstacle near (see _length_bound)
        D = b - a
        if len(al) == 2 and T._ob_boxes is not None:
            return self._visible_2d(T, a, D, al, bl, rho)
        L = np.sqrt(D @ D)
        near = T.obstacles_near_list(a, L + rho)
        if not near:
            return True
        # obstacles whose box (grown by rho) meets the segment's box
        boxes = T._ob_boxes
        if boxes is not None:           # a few obstacles: the same comparisons in Python floats
            al, bl = a.tolist(), b.tolist()
            lo_s = [min(u, v) for u, v in zip(al, bl)]      # np.minimum / np.maximum: exact
            hi_s = [max(u, v) for u, v in zip(al, bl)]
            near = [k for k in near
                    if not (any(h < lo - rho for h, lo in zip(hi_s, boxes[k][0]))
                            or any(lo2 > hi + rho for lo2, hi in zip(lo_s, boxes[k][1])))]
        else:
            seg_lo, seg_hi = np.minimum(a, b), np.maximum(a, b)
            near = np.asarray(near, np.intp)
            near = near[~(np.any(seg_hi < T.ob_lo[near] - rho, axis=1)
                          | np.any(seg_lo > T.ob_hi[near] + rho, axis=1))].tolist()
        if not len(near):
            return True
        S = _samples(max(2, int(L / 0.25) + 1))
        # first one sample per 2-D obstacle, in Python floats (the one nearest the obstacle's middle):
        # a sample blocked there is blocked in segment_clear_2d too (blocked_sample), and the answer
        # (False when any obstacle blocks) does not depend on the order the obstacles are tested in
        if d2 := [k for k in near if T.obstacles[k].shape[1] == 2]:
            al, Dl = a.tolist(), D.tolist()
            if all(abs(v) < 1e100 for v in al + Dl):
                n = len(S)
                for k in d2:
                    pd = _probe_data(T.obstacles[k])
                    if pd is not None and pd[3] and len(pd[0]) <= PROBE_EDGES:
                        rows, c0, c1, _ = pd
                        if blocked_sample(rows, al, Dl, float(S[_probe_index(c0, c1, al, Dl, n)]), rho):
                            return False
                        for r in rows:                  # then the samples nearest its vertices
                            if blocked_sample(rows, al, Dl, float(S[_probe_index(r[0], r[1], al, Dl, n)]), rho):
                                return False
        for k in near:
            ob = T.obstacles[k]
            if ob.shape[1] == 2:                        # every sample at once
                if not segment_clear_2d(ob, a + S[:, None] * D, rho):
                    return False
                continue
            for s in S:
                p = a + s * D
                q, inside = closest_point(ob, p)
                if inside or np.linalg.norm(q - p) < rho:
                    return False
        return True

    def _visible_2d(self, T, a, D, al, bl, rho) -> bool:
        """:meth:`visible` past its first screen, in 2-D with a few obstacles (the team's Python-float
        boxes): the same tests in the same operations, unrolled — the length ``sqrt(D·D)`` (``math``'s
        root of numpy's dot: the same correctly rounded value as ``np.sqrt``), the near obstacles,
        the box filter with the builtins' min/max picks, the coordinates' 1e100 check, the probes and
        the full sampled test. One probe more is tried first: the one (obstacle, probe point) that
        last found a blocked sample for this agent, if that obstacle passed the box filter — a
        blocked probe means the full test fails (:func:`blocked_sample`), so the answer is the same
        whichever probe is tried first; only fewer are tried (consecutive segments from one point,
        a trail walked back, are blocked by the same corner)."""
        L = math.sqrt(D @ D)
        near = T.obstacles_near_list(a, L + rho)
        if not near:
            return True
        a0, a1 = al
        b0, b1 = bl
        lo0 = b0 if b0 < a0 else a0                      # min(a_k, b_k), max(a_k, b_k) as the builtins pick
        lo1 = b1 if b1 < a1 else a1
        hi0 = b0 if b0 > a0 else a0
        hi1 = b1 if b1 > a1 else a1
        boxes = T._ob_boxes
        keep = []
        for k in near:                                   # obstacles whose box (grown by rho) meets the segment's
            (l0, l1), (h0, h1) = boxes[k]
            if not (hi0 < l0 - rho or hi1 < l1 - rho or lo0 > h0 + rho or lo1 > h1 + rho):
                keep.append(k)
        if not keep:
            return True
        S = _samples(max(2, int(L / 0.25) + 1))
        obs = T.obstacles
        d0, d1 = b0 - a0, b1 - a1                       # D.tolist(): the same subtractions
        if abs(a0) < 1e100 and abs(a1) < 1e100 and abs(d0) < 1e100 and abs(d1) < 1e100:
            Dl = [d0, d1]
            n = len(S)
            last = self._probe_last
            if last is not None and last[0] in keep:
                pd = _probe_data(obs[last[0]])
                if pd is not None and pd[3] and len(pd[0]) <= PROBE_EDGES and obs[last[0]].shape[1] == 2:
                    if blocked_sample(pd[0], al, Dl, float(S[_probe_index(last[1], last[2], al, Dl, n)]), rho):
                        return False
            for k in keep:
                ob = obs[k]
                if ob.shape[1] != 2:
                    continue
                pd = _probe_data(ob)
                if pd is not None and pd[3] and len(pd[0]) <= PROBE_EDGES:
                    rows, c0, c1, _ = pd
                    if blocked_sample(rows, al, Dl, float(S[_probe_index(c0, c1, al, Dl, n)]), rho):
                        self._probe_last = (k, c0, c1)
                        return False
                    for r in rows:                      # then the samples nearest its vertices
                        if blocked_sample(rows, al, Dl, float(S[_probe_index(r[0], r[1], al, Dl, n)]), rho):
                            self._probe_last = (k, r[0], r[1])
                            return False
        for k in keep:
            ob = obs[k]
            if ob.shape[1] == 2:                        # every sample at once
                if not segment_clear_2d(ob, a + S[:, None] * D, rho):
                    return False
                continue
            for s in S:
                p = a + s * D
                q, inside = closest_point(ob, p)
                if inside or np.linalg.norm(q - p) < rho:
                    return False
        return True

    def queue_target(self, x, t, know):
        """The front-runner flies to x_in; the others queue behind it on the corridor's queue snake
        (:func:`queue_snake`), in the order of their positions along it (ties: by id)."""
        T = self.T
        cor = T.corridors[self.corridor]
        d = T.model.dim
        if self.corridor not in self._queue:
            slots = queue_snake(T, self.corridor)
            self._queue[self.corridor] = (slots, straight_queue(slots, cor.entrance[:d]))
        slots, straight = self._queue[self.corridor]
        if straight and d == 2:
            # the one-lane rule below in Python floats: ‖p − x_in‖ as np.linalg.norm(·, axis=1) computes
            # it for d = 2 (differences, squares, one sum of two: its order does not matter), then the rank
            c = self.corridor
            x0, x1 = cor.entrance[:2].tolist()
            sqrt = math.sqrt
            p0, p1 = x[:2].tolist()
            e0, e1 = p0 - x0, p1 - x1
            mine = sqrt(e0 * e0 + e1 * e1)
            rank, me = 0, self.id
            for uid, msg in known_pairs(know, t, 2 + T.max_delay):      # (a count: in any order)
                if msg.mode == "approach" and msg.corridor == c:
                    p0, p1 = msg.x[:2].tolist()
                    e0, e1 = p0 - x0, p1 - x1
                    q = sqrt(e0 * e0 + e1 * e1)
                    if q < mine or (q == mine and uid < me):
                        rank += 1
            rank = min(rank, len(slots) - 1)
            return cor.entrance[:d].copy() if rank == 0 else slots[rank].copy()
        others = [(uid, msg.x[:d]) for uid, msg in know.known(t, 2 + T.max_delay).items()
                  if msg.mode == "approach" and msg.corridor == self.corridor]
        xin = cor.entrance[:d]
        if straight:
            # the queue fits in one lane: the order is the distance to x_in (the rule before the snake)
            key = lambda P: np.linalg.norm(np.array(P) - xin, axis=1)     # noqa: E731
        else:
            key = lambda P: snake_positions_cached(slots, P)    # noqa: E731
        mine = key([x[:d]])[0]
        Pa = np.array([p for _, p in others]) if others else None
        if others:
            pos = key([p for _, p in others]) if not straight else key(Pa)
            ids = np.array([u for u, _ in others])
            rank = int(np.sum((pos < mine) | ((pos == mine) & (ids < self.id))))
        else:
            rank = 0
        rank = min(rank, len(slots) - 1)
        tgt = xin.copy() if rank == 0 else slots[rank].copy()
        if straight or not others:
            return tgt
        # keep the queue spacing to the UAVs ahead (car following): go only as far towards the slot
        # as keeps every one of them at least 0.9 queue_spacing away (or no closer than now)
        ahead = (pos < mine) | ((pos == mine) & (ids < self.id))
        if not np.any(ahead):
            return tgt
        Q = Pa[ahead]
        p0 = x[:d]
        now = np.linalg.norm(Q - p0, axis=1)
        need = np.minimum(0.9 * T.queue_spacing, now)
        lam = np.linspace(0.0, 1.0, 21)
        pts = p0[None, :] + lam[:, None] * (tgt - p0)[None, :]
        ok = np.all(np.linalg.norm(pts[:, None, :] - Q[None], axis=2) >= need[None, :] - 1e-9, axis=1)
        k = int(np.argmin(ok)) - 1 if not ok.all() else len(lam) - 1
        return pts[max(k, 0)].copy()


@functools.lru_cache(maxsize=16)
def _snake(key, xin, axis, right, lo, hi, s, n):
    xin, axis, right, lo, hi = (np.array(v) for v in (xin, axis, right, lo, hi))
    margin = 0.5

    def inside(p):
        return bool(np.all(p >= lo + margin) and np.all(p <= hi - margin))
    depth = 0
    while depth < n - 1 and inside(xin - s * (depth + 1) * axis):
        depth += 1
    if depth >= n - 1:                               # one lane behind the entrance holds everyone
        return np.array([xin] + [xin - s * (i + 1) * axis for i in range(n - 1)])
    # a stem of two slots, then rows across the axis, as wide as the arena allows, joined end to end
    back = xin - 2 * s * axis
    m = 0
    while inside(back + (m + 1) * s * right) and inside(back - (m + 1) * s * right):
        m += 1
    out = [xin, xin - s * axis]
    row, j = list(range(0, m + 1)), 0
    while len(out) < n:
        c = xin - (2 + j) * s * axis
        out += [np.clip(c + l * s * right, lo, hi) for l in row]
        j += 1
        row = list(range(m, -m - 1, -1)) if j % 2 else list(range(-m, m + 1))
    return np.array(out[:n])


def queue_snake(team, c: int) -> np.ndarray:
    """The queue slots of corridor c, (n_uav, d): slot 0 is the entrance x_in, the others are
    ``queue_spacing`` apart. If the whole team fits in one lane behind the entrance (inside the
    references' box: the arena shrunk by PΞ_0), that lane; else a stem of one slot behind the
    entrance, then rows across the axis, as wide as the arena allows, joined end to end (the first
    row from the axis to one side, the next across the whole width back, …): a snake, so that when
    the queue moves up by one every UAV's slot moves to the neighbouring one. Public data only:
    every agent computes the same slots. Liveness only (docs §7.8): a target, never a constraint."""
    T = team
    d = T.model.dim
    cor = T.corridors[c]
    ax = np.asarray(cor.axis[:d], float)
    ax = ax / np.linalg.norm(ax)
    lo = T.model.arena_lo + T.shape.support(-np.eye(d))        # the references' box (tube inside the arena)
    hi = T.model.arena_hi - T.shape.support(np.eye(d))
    return _snake((id(T), c), tuple(cor.entrance[:d]), tuple(ax), tuple(right_of(ax)), tuple(lo), tuple(hi),
                  float(T.queue_spacing), int(T.n_uav))


def snake_point(slots, s: float) -> np.ndarray:
    """The point at position ``s`` (in slots, 0: x_in) along the polyline through the slots, (d,)."""
    k = int(np.clip(np.floor(s), 0, len(slots) - 1))
    if k >= len(slots) - 1:
        return slots[-1].copy()
    f = s - k
    return slots[k] + f * (slots[k + 1] - slots[k])


def straight_queue(slots, xin) -> bool:
    """Do all the queue slots lie on one lane (behind x_in along the axis)?"""
    if len(slots) < 3:
        return True
    v = slots[1:] - xin
    u = v[0] / max(np.linalg.norm(v[0]), 1e-12)
    return bool(np.all(np.abs(v @ np.array([u[1], -u[0]]) if len(u) == 2 else
                              np.linalg.norm(v - np.outer(v @ u, u), axis=1)) < 1e-9))


_SNAKE_POS: dict = {}


def snake_positions_cached(slots, points) -> np.ndarray:
    """:func:`snake_position` of each point (a list of float64 (d,) arrays), remembered per (slots object,
    point): every agent ranks the same messages' positions on the same (shared) slots, so each
    point is computed once per step instead of once per agent. The same bits as one call on all the
    points: each point's position depends on that point alone (sums over its d coordinates, an
    argmin over the segments), never on the others in the batch (``tests/test_fastqp2.py``)."""
    hit = _SNAKE_POS.get(id(slots))
    if hit is None or hit[0] is not slots:
        hit = _SNAKE_POS[id(slots)] = (slots, {})
    memo = hit[1]
    if len(memo) > 65536:
        memo.clear()
    keys = [p.tobytes() for p in points]                # float64 (d,) arrays: their bytes
    todo = [i for i, k in enumerate(keys) if k not in memo]
    if todo:
        new = snake_position(slots, np.array([points[i] for i in todo], float))
        for i, v in zip(todo, new.tolist()):
            memo[keys[i]] = v
    return np.array([memo[k] for k in keys], float)


def snake_position(slots, P) -> np.ndarray:
    """Position along the queue snake (arc length in slots: 0 at x_in) of each point of P (k, d),
    from its closest point on the polyline through the slots: (k,)."""
    if len(slots) < 2:
        return np.zeros(len(P))
    a, b = slots[:-1], slots[1:]
    e = b - a
    ee = np.maximum(np.sum(e * e, axis=1), 1e-12)
    w = P[:, None, :] - a[None]                                           # (k, n-1, d)
    s = np.clip(np.sum(w * e[None], axis=2) / ee[None], 0.0, 1.0)
    dist = np.sum((w - s[..., None] * e[None]) ** 2, axis=2)
    k = np.argmin(dist, axis=1)
    return k + s[np.arange(len(P)), k]
