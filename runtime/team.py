"""Public, static mission data every agent holds (from the scenario and the families file).

Heterogeneous teams (docs/method.md §7.7): every UAV type has its own :class:`Kind` (model, tube
Ξ_0, gain K, δ, families); which UAV has which type and every type's Ξ_0 and δ are public, so an
agent knows, for every other UAV, the δ_j and the pair shape it certifies against.
"""
from __future__ import annotations

import copy
import math

import numpy as np

from .controllers import Governor, Model, PlatoonStep, Tube
from .modes import _readonly
from .separation import Shape


class Kind:
    """The controllers and constants of one UAV type (``name`` None: the top-level model).

    Attributes
    ----------
    name : str or None
    model : Model
    tube : Tube
        Ξ_0 and K of the type's grid pair.
    shape : Shape
        PΞ_0, the tube's position cross-section.
    governor : Governor
    platoon : list of PlatoonStep
        One per corridor, on the type's own families.
    corridors : list of CorridorData
        The type's families (the geometry is the corridor's).
    delta : float
        δ, the motion bound of the type's references (m per step).
    """

    def __init__(self, name, sc, corridors, grid, path="families file"):
        m = sc.model
        self.name, self.corridors = name, corridors
        self.model = Model(m.A, m.B, sc.disturbance.Bd, sc.constraints.input_box, sc.disturbance.box, m.dim,
                           sc.constraints.arena_lower, sc.constraints.arena_upper, sc.constraints.velocity_box,
                           m.Ts)
        self.tube = Tube(self.model, grid.K, grid.Xi0, grid.vertices)
        from .assumptions import check_tube
        check_tube(self.tube, path if name is None else f"{path} (type {name})")
        self.shape = self.tube.shape
        self.governor = Governor(self.tube)
        self.platoon = [PlatoonStep(self.tube, c) for c in corridors]
        com = communication(sc)
        #: δ: the scenario's, else 0.95 Ts × the smallest per-axis speed of Ξ_0 (a reference moving
        #: faster than the tube's velocity extent could not be followed)
        vmax = float(np.min(np.max(np.abs(self.tube.vertices[:, m.dim:]), axis=0)))
        self.delta = com["reference_step"] if com["reference_step"] is not None else 0.95 * m.Ts * vmax


def pair_shape(a: Shape, b: Shape) -> Shape:
    """The pair shape ``½(PΞ_a ⊕ PΞ_b)``: for centrally symmetric tubes its width along n is
    ``h_a(−n) + h_b(n)``, the pair's σ_ab(n), and its diameter the pair's σ_max (docs §7.7)."""
    if a is b:
        return a
    from scipy.spatial import ConvexHull, QhullError

    def hull(V):
        try:
            return V[ConvexHull(V).vertices]
        except (QhullError, ValueError):
            return V
    Va, Vb = hull(a.V), hull(b.V)
    return Shape(hull(0.5 * (Va[:, None, :] + Vb[None, :, :]).reshape(-1, Va.shape[1])))


class Team:
    """Everything an agent may know without a message: the scenario, the families, the protocol's
    constants (docs/method.md §7).

    Parameters
    ----------
    scenario : Scenario
    corridors : list of CorridorData
        The top-level families.
    grid : GridData
    types : dict, optional
        Heterogeneous teams: type name -> (corridors, grid) of that type
        (:func:`~.families.load_runtime_types`).
    """

    def __init__(self, scenario, corridors, grid, types=None):
        sc = scenario
        self.sc, self.corridors = sc, corridors
        m = sc.model
        top = Kind(None, sc, corridors, grid)
        self.model, self.tube, self.shape, self.governor, self.platoon = \
            top.model, top.tube, top.shape, top.governor, top.platoon
        types = types or {}
        missing = sorted(set(sc.type_names()) - set(types))
        if missing:
            from setsynth.errors import StoreError
            raise StoreError(f"families file: no families for UAV type(s) {', '.join(missing)}")
        #: the kind of every UAV type (None: the top level)
        self.kinds = {None: top, **{n: Kind(n, sc.type_view(n), c, g) for n, (c, g) in sorted(types.items())}}
        self.heterogeneous = len(self.kinds) > 1
        self._pairs: dict = {}
        self._views: dict = {}
        self._slot_box: dict = {}           # clip_slot's box, by (model, shape) of the view
        self._slot_last = None              # the last one used (a view sets its own)
        self._gap_last = None               # (point, gap) of the last read-only point (_gap_all)
        self._near_last = None              # (point, gaps to each obstacle box) of the same (obstacles_near)
        self._dmpc_cache: dict = {}         # FollowerDMPC's constant matrices, by (model, tube, N)
        self.sizes = [len(lv) for lv in sc.team.levels]
        #: DMPC-P_F horizon cap: N = min(level − 1, max_horizon). The paper's N = level − 1 makes a
        #: follower's QP grow with its depth; the safety argument (docs §7) never uses N.
        self.max_horizon = 4
        self.initial_order = [u for lv in sc.team.levels for u in lv]
        self.n_uav = len(self.initial_order)
        self.starts = {int(k): np.asarray(v, float)[: m.dim] for k, v in sc.team.start.items()}
        # own read-only copies (the same values): caches keyed by the object (modes._probe_data) may
        # then rely on them never changing
        self.obstacles = [_readonly(np.array(o, float)) for o in sc.obstacles]
        self.ob_normals = [_edge_normals(o) for o in self.obstacles]
        last = corridors[-1].exit[: m.dim] if corridors else np.asarray(sc.team.start[min(sc.team.start)])[: m.dim]
        v = sc.team.goal[: m.dim] - last
        #: the last leg's direction (from the last corridor's exit to the goal): UAVs on it promise not
        #: to come back along it (docs §7.2, step 6), a public constant so that promises share an axis
        self.final_axis = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.eye(m.dim)[0]
        self.ob_lo = np.array([o.min(axis=0) for o in self.obstacles]).reshape(-1, m.dim)
        self.ob_hi = np.array([o.max(axis=0) for o in self.obstacles]).reshape(-1, m.dim)
        self._ob_box = (self.ob_lo.min(axis=0).tolist(), self.ob_hi.max(axis=0).tolist()) \
            if len(self.obstacles) else None
        self._ob_boxes = list(zip(self.ob_lo.tolist(), self.ob_hi.tolist())) if len(self.obstacles) <= 16 else None
        self.alpha_min, self.R, self.comm = sc.alpha_min, sc.perception_radius, sc.comm_radius
        self.goal = sc.team.goal
        com = communication(sc)
        self.delta = top.delta
        self.max_delay = com["max_delay"]
        self.relay_radius = com["relay_radius"]
        self.relay_age = com["relay_age"]
        self.relay_max = com["relay_max"]
        #: a platoon UAV promises never to move back along its corridor's axis for this many steps
        #: (rolling; docs §7.2): the UAVs behind it may then rely on a half-space, not a growing disk
        self.side_horizon = 60
        #: a UAV held by a higher-priority one promises to hold this many more steps (§7.4)
        self.yield_steps = 3 + 2 * self.max_delay
        # formation spacing: the scenario's, raised to what the protocol can hold at rest under the
        # delay bound (a follower's slot meets (C) against its predecessor with age 1 + max_delay);
        # heterogeneous: the largest over ordered pairs (i behind j: σ_max,ij and j's δ), one number
        # for the team so that every UAV computes the same slots (docs §7.7)
        present = sorted({sc.type_of(u) for u in sc.team.start}, key=str)
        pairs = [(a, b) for a in present for b in present]
        need = max(self.pair_shape(a, b).diameter + sc.alpha_min + self.kinds[b].delta * (1 + self.max_delay) + 0.05
                   for a, b in pairs)
        self.spacing = max(sc.team.spacing, need)
        # the formation's reach (docs §5, "Formation"): a member follows the level above only while
        # that predecessor's slot is within half the communication radius (else its neighbour in
        # its own level): in formation, every follower then hears its predecessor
        self.topo_reach = max(1.0, math.sqrt(max((self.comm / (2.0 * self.spacing)) ** 2 - 1.0, 0.0)))
        self.initial_heading = self._initial_heading()
        self.queue_spacing = max(self.pair_shape(a, b).diameter + sc.alpha_min
                                 + self.kinds[b].delta * (2 + self.max_delay) + 0.2 for a, b in pairs)
        # a disk beyond this distance (after the disk's growth) cannot constrain a move
        self.reach = self.shape.diameter + sc.alpha_min + 1e-3
        if self.heterogeneous:        # the team-level shape (figures, formation check): every type's tube
            self.shape = Shape(np.vstack([k.shape.V for k in self.kinds.values()]))

    # ---------------------------------------------------------------- heterogeneous teams
    def type_of(self, uid):
        """The type name of UAV ``uid`` (None: the top level)."""
        return self.sc.type_of(uid)

    def kind(self, uid) -> Kind:
        """The :class:`Kind` UAV ``uid`` flies."""
        return self.kinds[self.type_of(uid)]

    def pair_shape(self, ta, tb) -> Shape:
        """The pair shape of types ``ta`` and ``tb`` (names or None), cached; σ_ab(n) is its width."""
        key = (ta, tb) if str(ta) <= str(tb) else (tb, ta)
        if key not in self._pairs:
            self._pairs[key] = pair_shape(self.kinds[key[0]].shape, self.kinds[key[1]].shape)
        return self._pairs[key]

    def pair_shape_of(self, a: int, b: int) -> Shape:
        """The pair shape of UAVs ``a`` and ``b`` (ids)."""
        return self.pair_shape(self.type_of(a), self.type_of(b))

    def view(self, uid):
        """The team as UAV ``uid`` sees itself in it: its own model, tube, shape, governor, platoon
        steps, families and δ in place of the top level's (everything else shared). A homogeneous
        team is its own view."""
        if not self.heterogeneous:
            return self
        t = self.type_of(uid)
        if t not in self._views:
            k = self.kinds[t]
            v = copy.copy(self)
            v.model, v.tube, v.shape, v.governor, v.platoon, v.corridors, v.delta = \
                k.model, k.tube, k.shape, k.governor, k.platoon, k.corridors, k.delta
            v.reach = max(self.pair_shape(t, o).diameter for o in self.kinds) + self.alpha_min + 1e-3
            self._views[t] = v
        return self._views[t]

    def pair_constants(self, uid, ids):
        """What UAV ``uid`` uses against the UAVs ``ids`` (rows of its knowledge table).

        Returns
        -------
        delta : ndarray, shape (k,)
            Each other UAV's δ_j.
        radius : ndarray, shape (k,)
            Each other UAV's tube radius max‖Pξ‖.
        groups : list of (Shape, float, ndarray of bool, shape (k,))
            Per type of the others (sorted by ``str`` of the name): the pair shape, that type's δ, which rows
            have it.
        """
        me = self.type_of(uid)
        ids = np.asarray(ids, np.int64).reshape(-1)
        names, code = self._type_codes()            # O(L) once for the team, then O(k) per UAV
        inside = (ids >= 0) & (ids < len(code))
        c = code[np.where(inside, ids, 0)]
        if len(c) and (c[~inside].size or c.min() < 0):      # an id outside the team: the top level's
            names = sorted(set(names) | {None}, key=str)
            tj = [self.type_of(int(j)) for j in ids]
            c = np.array([names.index(t) for t in tj], np.int64)
        delta = np.array([self.kinds[t].delta for t in names], float)[c]
        radius = np.array([self.kinds[t].shape.radius for t in names], float)[c]
        groups = [(self.pair_shape(me, names[q]), self.kinds[names[q]].delta, c == q)
                  for q in np.unique(c).tolist()]
        return delta, radius, groups

    def _type_codes(self):
        """The team's type names sorted by ``str`` and an id -> index-in-names table (−1: not in the
        team), built once (every UAV's :meth:`pair_constants` looks its table's types up in it)."""
        tc = getattr(self, "_tcodes", None)
        if tc is None:
            uids = sorted(int(u) for u in self.sc.team.start)
            names = sorted({self.sc.type_of(u) for u in uids}, key=str)
            at = {n: q for q, n in enumerate(names)}
            code = np.full(max(uids) + 1 if uids else 1, -1, np.int64)
            code[uids] = [at[self.sc.type_of(u)] for u in uids]
            tc = self._tcodes = (names, code)
        return tc

    def dmpc(self, N: int):
        """A fresh DMPC-P_F solver of horizon N. Each agent owns its solvers: OSQP keeps state
        between solves (warm start, adapted rho), so a shared one would make an agent's answer
        depend on which agent solved before it. The constant matrices (read-only) are computed
        once per (model, tube, N) and shared through the team's cache."""
        from .dmpc import FollowerDMPC
        return FollowerDMPC(self.model, self.tube, N, cache=self._dmpc_cache)


    def _initial_heading(self) -> np.ndarray:
        """The heading the leader takes at t = 0 (``Modes.leader_target`` at its start, at rest):
        towards the first corridor's entrance (or the goal), horizontal in 3-D; e_y if that is within
        0.5 m. Every agent starts with it (docs §5, "Formation"). Read-only."""
        d = self.model.dim
        lead = np.asarray(self.starts[self.initial_order[0]], float)[:d]
        tgt = self.corridors[0].entrance[:d] if len(self.corridors) else self.goal[:d]
        v = tgt - lead
        if d == 3:
            v = v * np.array([1.0, 1.0, 0.0])
        h = v / np.linalg.norm(v) if np.linalg.norm(v) > 0.5 else np.eye(d)[1].copy()
        h.setflags(write=False)
        return h

    def clip_slot(self, p, off=None):
        """A slot moved into the arena shrunk by the tube's extent (the references' feasible box):
        ``clip(p)``, or ``clip(p + off)`` (the sum entry by entry in Python floats: the same IEEE
        additions as ``p + off`` on arrays)."""
        return np.array(self.clip_slot_l(p.tolist(), None if off is None else off.tolist()))

    def clip_slot_l(self, pl, ol=None) -> list:
        """:meth:`clip_slot` of ``p`` and ``off`` given as lists of floats (``tolist()``), as a list."""
        box = self._slot_last
        if box is None or box[0] is not self.model or box[1] is not self.shape:
            key = (id(self.model), id(self.shape))
            box = self._slot_box.get(key)
            if box is None or box[0] is not self.model or box[1] is not self.shape:
                lo = self.model.arena_lo + self.shape.support(-np.eye(self.model.dim))   # h(−e) = −min: inward
                hi = self.model.arena_hi - self.shape.support(np.eye(self.model.dim))
                box = self._slot_box[key] = (self.model, self.shape, lo, hi, lo.tolist(), hi.tolist())
            self._slot_last = box
        lo, hi = box[4], box[5]
        if len(pl) == 2 and ol is not None:      # the general form below, unrolled (the same operations)
            o0, o1 = ol
            q0, q1 = pl[0] + o0, pl[1] + o1
            # min(max(q, l), h) as the builtins pick (the first argument unless the other is beyond it)
            l0, l1, h0, h1 = lo[0], lo[1], hi[0], hi[1]
            if l0 > q0:
                q0 = l0
            if h0 < q0:
                q0 = h0
            if l1 > q1:
                q1 = l1
            if h1 < q1:
                q1 = h1
            return [q0, q1]
        if ol is not None:
            pl = [a + b for a, b in zip(pl, ol)]
        # np.clip's values (a min and a max: no rounding), in Python floats
        return [min(max(pk, lk), hk) for pk, lk, hk in zip(pl, lo, hi)]

    def obstacles_far(self, p, radius: float) -> bool:
        """True when no obstacle is near p: :meth:`obstacles_near` ``(p, radius)`` would be empty by its
        first test (the box of all obstacles farther than ``radius``; also True without obstacles)."""
        return self._ob_box is None or self._gap_all(p) > radius

    def _gap_all(self, p) -> float:
        """:func:`_box_gap` of p to the box of all obstacles; remembered for the last point given that
        cannot change (a read-only array owning its data, kept so that its id is not reused): an
        agent asks for its reference twice in a step (free space, visibility). In 2-D
        :func:`_box_gap`'s unrolled form inline (``tests/test_modes_fast12.py``)."""
        hit = self._gap_last
        if hit is not None and hit[0] is p:
            return hit[1]
        pl = p.tolist()
        lo, hi = self._ob_box
        if len(pl) == 2:                 # _box_gap's 2-D form, inline (the same operations)
            a, b = lo[0] - pl[0], pl[0] - hi[0]
            g0 = b if b > a else a
            if 0.0 > g0:
                g0 = 0.0
            a, b = lo[1] - pl[1], pl[1] - hi[1]
            g1 = b if b > a else a
            if 0.0 > g1:
                g1 = 0.0
            g = math.sqrt(g0 * g0 + g1 * g1)
        else:
            g = _box_gap(pl, lo, hi)
        if type(p) is np.ndarray and not p.flags.writeable and p.base is None:
            self._gap_last = (p, g)
        return g

    def obstacles_near(self, p, radius: float):
        """Indices of the obstacles whose bounding box is within ``radius`` of p.

        First against the box of all obstacles (the same formula: every obstacle's gap is at least
        that box's along each axis, and rounding is monotone, so none is near when that box is not);
        up to 16 obstacles in Python floats (each operation rounded as numpy rounds it: the same
        indices), beyond that on arrays."""
        if self._ob_box is None:
            return _NO_OBSTACLES
        if self._gap_all(p) > radius:
            return _NO_OBSTACLES
        near = self._near(p, radius)
        return near if type(near) is not list else np.array(near, np.intp)

    def obstacles_near_list(self, p, radius: float) -> list:
        """:meth:`obstacles_near` as a list of ints (its ``tolist()``), without the array."""
        if self._ob_box is None or self._gap_all(p) > radius:
            return []
        near = self._near(p, radius)
        return near if type(near) is list else near.tolist()

    def _near(self, p, radius: float):
        """:meth:`obstacles_near` past the test of the box of all obstacles: a list (up to 16
        obstacles) or an index array."""
        if self._ob_boxes is not None:       # a few obstacles: _box_gap's formula in Python floats, inline
            hit = self._near_last
            if hit is not None and hit[0] is p:       # (kept for a point that cannot change, as _gap_all)
                gaps = hit[1]
            else:
                pl = p.tolist()
                gaps = []
                sqrt = math.sqrt
                if len(pl) == 2:             # the loop below, unrolled (as _box_gap; 0.0 + x = x, x >= 0)
                    p0, p1 = pl
                    for (l0, l1), (h0, h1) in self._ob_boxes:
                        a, b = l0 - p0, p0 - h0
                        g0 = b if b > a else a
                        if 0.0 > g0:
                            g0 = 0.0
                        a, b = l1 - p1, p1 - h1
                        g1 = b if b > a else a
                        if 0.0 > g1:
                            g1 = 0.0
                        gaps.append(sqrt(g0 * g0 + g1 * g1))
                else:
                    for lo, hi in self._ob_boxes:
                        s = 0.0
                        for pk, lk, hk in zip(pl, lo, hi):
                            a, b = lk - pk, pk - hk
                            gk = b if b > a else a        # max(max(a, b), 0.0), as the builtin picks
                            if 0.0 > gk:
                                gk = 0.0
                            s += gk * gk
                        gaps.append(sqrt(s))
                if type(p) is np.ndarray and not p.flags.writeable and p.base is None:
                    self._near_last = (p, gaps)
            return [k for k, g in enumerate(gaps) if g <= radius]
        gap = np.maximum(np.maximum(self.ob_lo - p, p - self.ob_hi), 0.0)
        # the Euclidean norm of each row, as np.linalg.norm(gap, axis=1) computes it
        return np.flatnonzero(np.sqrt(np.add.reduce(gap * gap, axis=1)) <= radius)


def _box_gap(pl, lo, hi) -> float:
    """The distance from point ``pl`` to the box [lo, hi] (sequences of floats), each operation
    rounded as numpy rounds it in :meth:`Team.obstacles_near`'s array form (squares summed in axis order)."""
    if len(pl) == 2:                 # the loop below, unrolled: the builtins' picks, 0.0 + x = x (x >= 0)
        a, b = lo[0] - pl[0], pl[0] - hi[0]
        g0 = b if b > a else a
        if 0.0 > g0:
            g0 = 0.0
        a, b = lo[1] - pl[1], pl[1] - hi[1]
        g1 = b if b > a else a
        if 0.0 > g1:
            g1 = 0.0
        return math.sqrt(g0 * g0 + g1 * g1)
    s = 0.0
    for pk, lk, hk in zip(pl, lo, hi):
        gk = max(max(lk - pk, pk - hk), 0.0)
        s += gk * gk
    return math.sqrt(s)


_NO_OBSTACLES = np.zeros(0, np.intp)
_NO_OBSTACLES.setflags(write=False)


def _edge_normals(poly) -> np.ndarray:
    """Outward unit normals of a convex polygon's edges (either vertex order), (k, 2); of a convex
    polyhedron's facets in 3-D, (k, 3)."""
    P = np.asarray(poly, float)
    if P.shape[1] == 3:
        from .obstacles import facet_normals
        return facet_normals(P)
    if P.shape[1] != 2:
        return np.zeros((0, P.shape[1]))
    e = np.roll(P, -1, axis=0) - P
    n = np.column_stack([e[:, 1], -e[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1), 1e-12)[:, None]
    c = P.mean(axis=0)
    sign = np.sign(np.sum(n * (P - c), axis=1))
    return n * np.where(sign == 0, 1.0, sign)[:, None]


def communication(sc) -> dict:
    """The scenario's communication model with defaults (CONTRACT.md ``communication``)."""
    return {"radius": sc.comm_radius, "max_delay": int(sc.max_delay),
            "reference_step": sc.reference_step,
            "relay_radius": float(sc.relay_radius if sc.relay_radius is not None else 2.0 * sc.comm_radius),
            "relay_age": int(sc.relay_age), "relay_max": int(sc.relay_max)}
