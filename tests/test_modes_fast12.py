"""Issue 9, round 12: ``Modes.follower_slots`` with its helpers' first tests inline (the breadcrumb
screens of ``_far_l``, the remembered slot offset, the 2-D clip, ``visible``'s no-obstacle-near
screen) checked bit for bit against the code it replaces (kept here, main ebf4124), on states and
inputs that reach every branch and the ties of each screen, and on a whole run."""
import copy

import numpy as np
import pytest

from setsynth.runtime import modes as modes_mod
from setsynth.runtime.modes import Modes, _far_l


def _follower_slots_old(self, t, know, r):
    """Modes.follower_slots of main ebf4124 (the oracle)."""
    pre = self.pre
    pm = know.message(pre)
    if pm is None or pm.mode not in ("grid", "done"):
        return None, None
    ref = know.reference(pre)
    rl = ref.tolist()
    trail = self.trail
    if trail:
        q = trail[-1]
        tl = self._trail_l
        if tl is None or tl[0] is not q:
            tl = self._trail_l = (q, q.tolist())
        far = _far_l(tl[1], rl, q, ref, 0.5)
    if not trail or far:
        ref.setflags(write=False)
        trail.append(ref)
        if len(trail) > 200:
            del trail[:-200]
    h = self.heading = pm.heading
    off, ol = self._slot_offset(h)
    T = self.T
    tl = T.clip_slot_l(rl, ol)
    target = np.array(tl)
    if T.obstacles:
        vis = _visible_old(self, r, target, r.tolist(), tl)
    else:
        vis = True
    if not vis:
        E = np.array(self.trail) - r
        k0 = int(np.argmin(np.sqrt(np.add.reduce(E * E, axis=1))))
        for q in reversed(self.trail[k0 + 1:]):
            if _visible_old(self, r, q):
                return q, None
        return self.trail[min(k0 + 1, len(self.trail) - 1)], None
    shift = t - pm.t
    A = pm.assumed
    if A is not None:
        b = shift + self.level - 1
        if len(A) >= b:
            return target, A[shift: b] + off
    return target, None


def _visible_old(self, a, b, al=None, bl=None) -> bool:
    """Modes.visible of main ebf4124 (the oracle)."""
    T = self.T
    if not T.obstacles:
        return True
    hw = self._rho
    if hw is None or hw[0] is not T.shape:
        hw = self._rho = (T.shape, modes_mod._half_width(T.shape))
    rho = hw[1]                                      # the hold set's smallest half-width
    if T.obstacles_far(a, modes_mod._length_bound(a, b, al, bl) + rho):
        return True                                  # no obstacle near (see _length_bound)
    D = b - a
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
    S = modes_mod._samples(max(2, int(L / 0.25) + 1))
    # first one sample per 2-D obstacle, in Python floats (the one nearest the obstacle's middle):
    # a sample blocked there is blocked in segment_clear_2d too (blocked_sample), and the answer
    # (False when any obstacle blocks) does not depend on the order the obstacles are tested in
    if d2 := [k for k in near if T.obstacles[k].shape[1] == 2]:
        al, Dl = a.tolist(), D.tolist()
        if all(abs(v) < 1e100 for v in al + Dl):
            n = len(S)
            for k in d2:
                pd = modes_mod._probe_data(T.obstacles[k])
                if pd is not None and pd[3] and len(pd[0]) <= modes_mod.PROBE_EDGES:
                    rows, c0, c1, _ = pd
                    if modes_mod.blocked_sample(rows, al, Dl, float(S[modes_mod._probe_index(c0, c1, al, Dl, n)]), rho):
                        return False
                    for r in rows:                  # then the samples nearest its vertices
                        i = modes_mod._probe_index(r[0], r[1], al, Dl, n)
                        if modes_mod.blocked_sample(rows, al, Dl, float(S[i]), rho):
                            return False
    for k in near:
        ob = T.obstacles[k]
        if ob.shape[1] == 2:                        # every sample at once
            if not modes_mod.segment_clear_2d(ob, a + S[:, None] * D, rho):
                return False
            continue
        for s in S:
            p = a + s * D
            q, inside = modes_mod.closest_point(ob, p)
            if inside or np.linalg.norm(q - p) < rho:
                return False
    return True


class _Msg:
    def __init__(self, mode, heading, t, assumed):
        self.mode, self.heading, self.t, self.assumed = mode, heading, t, assumed


class _Know:
    """What follower_slots reads of a knowledge table: the predecessor's message and reference."""

    def __init__(self):
        self.pm, self.ref = None, None

    def message(self, uid):
        return self.pm

    def reference(self, uid):
        return self.ref.copy()


def _ro(v):
    v = np.array(v, float)
    v.setflags(write=False)
    return v


def _bits(v):
    return None if v is None else (np.asarray(v).shape, np.asarray(v).tobytes())


def _state(md):
    off = md._off
    return ([q.tobytes() for q in md.trail], md.heading.tobytes() if md.heading is not None else None,
            None if off is None else (off[0], off[1], off[2], off[3], off[4].tobytes(), off[5] is not None, off[6]))


def _pair(team, uid):
    """Two Modes of the same follower, one for the oracle (their own trails and caches)."""
    a, b = Modes(uid, team), Modes(uid, team)
    assert a.level > 1 and a.pre is not None
    return a, b


def _refs_near(rng, q, team):
    """Predecessor references round the last breadcrumb q: at 0.5 along an axis (and an ulp either
    side), on the diagonal at 0.5 (the sum-of-squares branch), near and far, NaN and infinite ones."""
    q = np.asarray(q, float)
    u = rng.random()
    if u < 0.15:
        k = int(rng.integers(2))
        v = q.copy()
        step = [0.5, np.nextafter(0.5, 0), np.nextafter(0.5, 1), modes_mod._FAR_HI,
                np.nextafter(modes_mod._FAR_HI, 0)][int(rng.integers(5))]
        v[k] += step * (1 if rng.random() < 0.5 else -1)
        return v
    if u < 0.3:
        ang = rng.uniform(0, 2 * np.pi)
        return q + 0.5 * np.array([np.cos(ang), np.sin(ang)]) * (1 + rng.normal() * 1e-9)
    if u < 0.35:
        return q + np.array([np.nan, 0.0]) if rng.random() < 0.5 else q + np.array([np.inf, -1.0])
    if u < 0.6:
        return q + rng.normal(size=2) * 0.3
    return q + rng.normal(size=2) * rng.uniform(0.5, 6.0)


def _obstacle_points(rng, team):
    """Own references r: near the team's obstacles (at the tube's half width from an edge, on a
    vertex, inside) and far from them."""
    rho = modes_mod._half_width(team.shape)
    k = int(rng.integers(len(team.obstacles)))
    ob = team.obstacles[k]
    c, n = ob.mean(axis=0), team.ob_normals[k]
    u = rng.random()
    if u < 0.2:
        i = int(rng.integers(len(ob)))
        return 0.5 * (ob[i] + ob[(i + 1) % len(ob)]) + rho * n[i] * (1 + rng.normal() * 1e-3)
    if u < 0.3:
        return ob[int(rng.integers(len(ob)))] + 0.0
    if u < 0.7:
        return c + rng.normal(size=2) * rng.uniform(0.5, 10.0)
    return c + rng.normal(size=2) * rng.uniform(10.0, 80.0)


def _call(f, md, t, know, r):
    try:
        return f(md, t, know, r)
    except (OverflowError, ValueError) as e:
        return type(e).__name__


def _drive(team, seed, steps=120, obstacle_free=False):
    """Random sequences of calls on twin Modes (oracle / new): every output and the state after each
    call the same bits. Returns the set of outcomes seen (to show the branches were reached)."""
    rng = np.random.default_rng(seed)
    uids = [u for u in team.initial_order if Modes(u, team).level > 1]
    seen = set()
    for rep in range(3):
        uid = uids[int(rng.integers(len(uids)))]
        old, new = _pair(team, uid)
        ko, kn = _Know(), _Know()
        heads = [team.initial_heading, _ro([1.0, 0.0]), _ro([0.6, 0.8]), np.array([0.0, 1.0])]
        h = heads[0]
        ref = np.asarray(team.starts[uid], float) + 3.0
        r = _ro(ref)
        A = None
        for t in range(steps):
            u = rng.random()
            if u < 0.03:
                pm = None
            else:
                if rng.random() < 0.3:                       # a new heading: same object, new object, bits
                    w = rng.random()
                    h = heads[int(rng.integers(len(heads)))] if w < 0.5 else \
                        (_ro(h) if w < 0.8 else _ro(rng.normal(size=2)))
                if rng.random() < 0.4:
                    n = int(rng.integers(0, 12))
                    A = None if n == 0 else _ro(rng.normal(size=(n, 2)) + ref)
                mode = "grid" if rng.random() < 0.9 else ["done", "platoon", "approach"][int(rng.integers(3))]
                pm = _Msg(mode, h, t - int(rng.integers(0, 4)), A)
            trail = new.trail
            q = trail[-1] if trail else ref
            ref = _refs_near(rng, q, team) if rng.random() < 0.8 else ref + 0.0
            if rng.random() < 0.02:                         # far outside the arena: clipped at lo / hi
                ref = ref + rng.choice([-1.0, 1.0], size=2) * 60.0
            if rng.random() < 0.1:
                ref = ref + 0.0                            # the same bits again
            if not np.all(np.isfinite(ref)) and rng.random() < 0.7:
                ref = np.asarray(team.starts[uid], float) + rng.normal(size=2)
            w = rng.random()
            if obstacle_free or w < 0.4:
                r = _ro(ref + rng.normal(size=2) * 0.5)
            elif w < 0.8:
                r = _ro(_obstacle_points(rng, team))
            elif w < 0.9:
                r = np.array(r, float)                     # a writable r: no remembered gap
            # else the same r object again
            if rng.random() < 0.05:                         # a topology change: the offset's Δlateral
                for md in (old, new):
                    md.lateral += 1
            if rng.random() < 0.05:
                team._gap_last = None
            if rng.random() < 0.05:
                team._slot_last = None                     # clip_slot_l looks its box up again
            ko.pm = kn.pm = pm
            ko.ref, kn.ref = np.array(ref, float), np.array(ref, float)
            if rng.random() < 0.5:                          # the agent asked for r's gap first (free space)
                team.obstacles_near_list(r, team.R)
            if rng.random() < 0.5:                          # either first (the shared gap memory)
                go = _call(_follower_slots_old, old, t, ko, r)
                gn = _call(Modes.follower_slots, new, t, kn, r)
            else:
                gn = _call(Modes.follower_slots, new, t, kn, r)
                go = _call(_follower_slots_old, old, t, ko, r)
            if isinstance(go, str) or isinstance(gn, str):   # (an infinite length: both raise)
                assert go == gn, (seed, rep, t)
                seen.add(go)
                continue
            assert _bits(go[0]) == _bits(gn[0]) and _bits(go[1]) == _bits(gn[1]), (seed, rep, t)
            assert _state(old) == _state(new), (seed, rep, t)
            assert (old.heading is pm.heading if pm is not None and pm.mode in ("grid", "done") else True)
            assert (new.heading is old.heading)
            if go[0] is None:
                seen.add("none")
            elif go[1] is not None:
                seen.add("slots")
            elif any(go[0] is q for q in old.trail):
                seen.add("trail")
            else:
                seen.add("target")
    return seen


# (NaN and infinite references among the inputs: numpy warns on their differences, as on the old code)
@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_follower_slots_same_bits_as_before(team):
    """The reference team (obstacles, 2-D): every branch, screens at their ties, NaN and infinite
    references, writable r, changed topology, forgotten boxes."""
    seen = set()
    for seed in range(3):
        seen |= _drive(team, 120 + seed)
    assert {"none", "slots", "trail", "target"} <= seen


def test_follower_slots_by_a_vertex_of_the_obstacles_box(team):
    """r outside the box of all obstacles by less than the tube's half width, next to the vertex on
    that box, the slot a few cm away: the no-obstacle-near screen cannot decide (the gap is above
    the length bound, not above it plus ρ) and the segment is blocked (the trail is followed)."""
    rho = modes_mod._half_width(team.shape)
    lo = np.array(team._ob_box[0])
    k = int(np.argmin(team.ob_lo[:, 1]))                  # (below: the arena is wider than the box)
    P = team.obstacles[k]
    v = max((q for q in P if q[1] == P[:, 1].min()), key=lambda q: q[0])    # its lower right corner
    assert v[1] == lo[1]
    uid = next(u for u in team.initial_order if Modes(u, team).level > 1)
    outs = []
    for f in (_follower_slots_old, Modes.follower_slots):
        md = Modes(uid, team)
        for g in (0.3 * rho, 0.9 * rho, 1.2 * rho):
            r = _ro(v - [0.0, g])
            off, _ = md._slot_offset(team.initial_heading)
            k = _Know()
            k.pm = _Msg("grid", team.initial_heading, 0, None)
            k.ref = np.array(r - off + [0.02, 0.0])
            team.obstacles_near_list(r, team.R)
            out = f(md, 1, k, r)
            outs.append((_bits(out[0]), _bits(out[1]), any(out[0] is q for q in md.trail)))
    assert outs[:3] == outs[3:]
    assert [o[2] for o in outs[:3]] == [True, True, False]


def test_follower_slots_same_bits_without_obstacles(team):
    """A team without obstacles (visible is True without a test)."""
    T = copy.copy(team)
    T.obstacles = []
    T._ob_box, T._ob_boxes = None, None
    seen = _drive(T, 7, steps=300, obstacle_free=True)
    assert "trail" not in seen and "slots" in seen


def test_follower_slots_other_box_or_heterogeneous_view(team):
    """A remembered clip box of another model/shape is not used inline (clip_slot_l looks its own up)."""
    T = copy.copy(team)
    T._slot_box = {}
    lo = team.model.arena_lo + 100.0
    T._slot_last = (object(), team.shape, lo, lo + 1.0, lo.tolist(), (lo + 1.0).tolist())
    uid = next(u for u in T.initial_order if Modes(u, T).level > 1)
    old, new = Modes(uid, T), Modes(uid, T)
    k = _Know()
    k.pm = _Msg("grid", T.initial_heading, 0, None)
    k.ref = np.asarray(T.starts[uid], float) + 1.0
    T._slot_last = (object(),) + T._slot_last[1:]
    want = _follower_slots_old(old, 1, k, _ro(k.ref))
    T._slot_last = (object(),) + T._slot_last[1:]
    got = new.follower_slots(1, k, _ro(k.ref))
    assert _bits(want[0]) == _bits(got[0])
    assert T._slot_last[0] is T.model


@pytest.mark.slow
def test_reference_run_same_with_the_old_follower_slots(reference, monkeypatch):
    """(slow: two runs of ~0.5 s each.) The reference mission's first 590 steps (batched; the agent
    path calls the same function),
    through the obstacles round the corridors and the trail following of steps 513-580: with the
    old follower_slots and the new, the same run arrays and events."""
    from setsynth.runtime import simulator
    seen = []
    new_fs = Modes.follower_slots

    def spy(self, t, know, r):
        out = new_fs(self, t, know, r)
        if out[0] is not None and out[1] is None and any(out[0] is q for q in self.trail):
            seen.append(t)
        return out
    monkeypatch.setattr(Modes, "follower_slots", spy)
    new = simulator.simulate(reference.scenario, reference, seed=0, steps=590, batched=True)
    assert len(seen) > 20                                  # the trail was followed
    monkeypatch.setattr(Modes, "follower_slots", _follower_slots_old)
    monkeypatch.setattr(Modes, "visible", _visible_old)
    old = simulator.simulate(reference.scenario, reference, seed=0, steps=590, batched=True)
    for a, b in ((old.state, new.state), (old.reference, new.reference), (old.input, new.input),
                 (old.safety, new.safety)):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    assert repr(old.events) == repr(new.events)


def _segments(rng, team, n):
    """Segments round the team's obstacles: from one point to many (a trail walked back), ends on
    vertices, at ρ from edges, inside, far; coordinates beyond 1e100 and non-finite ones."""
    rho = modes_mod._half_width(team.shape)
    out = []
    for _ in range(n):
        k = int(rng.integers(len(team.obstacles)))
        ob = team.obstacles[k]
        c, nrm = ob.mean(axis=0), team.ob_normals[k]
        u = rng.random()
        if u < 0.15:
            a = ob[int(rng.integers(len(ob)))] + 0.0
        elif u < 0.3:
            i = int(rng.integers(len(ob)))
            a = 0.5 * (ob[i] + ob[(i + 1) % len(ob)]) + rho * nrm[i]
        elif u < 0.33:
            a = c + np.array([1e100, 0.0]) if rng.random() < 0.5 else c + np.array([np.nan, 0.0])
        else:
            a = c + rng.normal(size=2) * rng.uniform(0.5, 12.0)
        a = _ro(a)
        for _ in range(int(rng.integers(1, 8))):
            w = rng.random()
            if w < 0.1:
                b = ob[int(rng.integers(len(ob)))] + 0.0
            elif w < 0.15:
                b = a + np.array([0.0, 0.0])
            else:
                b = c + rng.normal(size=2) * rng.uniform(0.5, 12.0)
            out.append((a, _ro(b)))
    return out


@pytest.mark.parametrize("probe_edges", [modes_mod.PROBE_EDGES, 0])
def test_visible_same_answer_as_before(team, monkeypatch, probe_edges):
    """Modes.visible (its 2-D path of few obstacles, with the remembered probe) against the code of
    ebf4124, on segments from one point to many; the remembered probe set to any obstacle and point
    first (it may only spare probes); with the array path of many obstacles too; without probes
    (``PROBE_EDGES`` 0: the full sampled test decides every case)."""
    monkeypatch.setattr(modes_mod, "PROBE_EDGES", probe_edges)
    rng = np.random.default_rng(12)
    md = Modes(min(team.starts), team)
    ref = Modes(min(team.starts), team)
    big = copy.copy(team)
    big._ob_boxes = None
    mb = Modes(min(team.starts), big)
    seen = set()
    for a, b in _segments(rng, team, 300):
        want = _call_v(_visible_old, ref, a, b)
        if rng.random() < 0.2:                                 # any remembered probe
            k = int(rng.integers(len(team.obstacles)))
            md._probe_last = (k, *rng.normal(size=2).tolist()) if probe_edges else None
        got = _call_v(Modes.visible, md, a, b)
        assert got == want
        assert _call_v(Modes.visible, md, a, b, a.tolist(), b.tolist()) == want
        assert _call_v(Modes.visible, mb, a, b) == want
        seen.add(want)
    assert seen >= {True, False}
    assert (md._probe_last is not None) == (probe_edges > 0)


def _call_v(f, md, a, b, al=None, bl=None):
    try:
        return f(md, a, b, al, bl)
    except (OverflowError, ValueError) as e:
        return type(e).__name__


def _fake_team(obstacles, d):
    """A Team with just the obstacle boxes (what _gap_all and obstacles_near read)."""
    from setsynth.runtime.team import Team
    T = object.__new__(Team)
    T.obstacles = obstacles
    T.ob_lo = np.array([o.min(axis=0) for o in obstacles]).reshape(-1, d)
    T.ob_hi = np.array([o.max(axis=0) for o in obstacles]).reshape(-1, d)
    T._ob_box = (T.ob_lo.min(axis=0).tolist(), T.ob_hi.max(axis=0).tolist())
    T._ob_boxes = list(zip(T.ob_lo.tolist(), T.ob_hi.tolist())) if len(obstacles) <= 16 else None
    T._gap_last = T._near_last = None
    return T


@pytest.mark.parametrize("d", [2, 3])
def test_gap_all_same_bits_as_box_gap(d):
    """Team._gap_all (2-D inline) against ``_box_gap`` of the box of all obstacles (the code it
    replaces): points inside, on faces and corners, outside along one axis and diagonally, tiny and
    huge gaps (underflow and overflow of the squares), signed zeros, NaN and infinities; read-only
    points remembered, writable ones not."""
    from setsynth.runtime.team import _box_gap
    rng = np.random.default_rng(70 + d)
    obs = [c + rng.uniform(0.2, 2.0, size=(5, d)) for c in rng.uniform(-10, 10, size=(4, d))]
    T = _fake_team(obs, d)
    lo, hi = (np.array(v) for v in T._ob_box)
    pts = []
    for _ in range(400):
        u = rng.random()
        p = lo + rng.random(d) * (hi - lo)
        if u < 0.3:
            k = int(rng.integers(d))
            p[k] = [lo[k], hi[k]][int(rng.integers(2))]            # on a face
            if rng.random() < 0.5:
                p[k] += rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-200, 200)
        elif u < 0.5:
            p = np.where(rng.random(d) < 0.5, lo, hi)             # a corner, then out of it
            p = p + rng.normal(size=d) * 10.0 ** rng.uniform(-170, 160)
        elif u < 0.55:
            p[int(rng.integers(d))] = [np.nan, np.inf, -np.inf, -0.0][int(rng.integers(4))]
        elif u < 0.8:
            p = p + rng.normal(size=d) * 30.0
        pts.append(p)
    for p in pts:
        want = _box_gap(p.tolist(), *T._ob_box)
        for q in (_ro(p), np.array(p)):
            T._gap_last = None
            g = T._gap_all(q)
            assert np.float64(g).tobytes() == np.float64(want).tobytes(), (p, g, want)
            assert (T._gap_last is not None) == (not q.flags.writeable)
            assert T._gap_all(q) == g or (g != g)
