"""The formation rule: grid topology from an ordering of UAV ids and the level sizes
(LF-Dis refills levels in exit order).

The formation rule (docs/method.md §5, "Formation"): level s (1-based) with q members takes the
lateral coordinates −(q − 1)/2, …, (q − 1)/2 (one unit apart, centred), so that

* members of one level are one lateral unit apart and levels one longitudinal unit apart: every
  slot is distinct and at least ``spacing`` from every other (slot = leader + spacing · (lateral ·
  right − (s − 1) · heading)), whatever the level sizes (a level wider than the one above
  included), and the formation is as compact as that allows (it fits goal pockets);
* the paper's grid {1}, {2, 3}, {4, 5} gives laterals 0 | −½, ½ | −½, ½ with
  pre(2) = pre(3) = 1, pre(4) = 2, pre(5) = 3.

A member's predecessor is the member of the level above with the nearest lateral coordinate (ties:
the first) when that one is at most ``reach`` lateral units aside (``reach >= 1``); else (a level
much wider than the one above) its neighbour in its own level one unit nearer that member. Its
slot is the predecessor's position plus ``spacing · ((lat − lat_pre) right − (s − s_pre) heading)``,
so every predecessor's slot is within ``spacing · hypot(reach, 1)`` of the member's
(docs/method.md §5, "Formation"). The runtime takes ``reach`` from the communication radius (half of
it, at the team's spacing), so that a follower in formation hears its predecessor: a predecessor in
the level above 36 m away, beyond the default radius of 13 m, was never heard, and its follower
flew the route instead of its slot. ``reach = inf`` (the default) is the rule without chains.
"""
from __future__ import annotations

import numpy as np


def laterals(q: int, s: int) -> np.ndarray:
    """Lateral coordinates of the q members of level s, (q,)."""
    if q == 1:
        return np.zeros(1)
    w = (q - 1) / 2.0
    return np.linspace(-w, w, q)


def topology(order, sizes, reach: float = float("inf")):
    """Map each id of ``order`` to (level, pre, lateral, neighbours).

    Level s holds the next ``sizes[s-1]`` ids of ``order`` (a last, partial level takes what is
    left; ids beyond the sizes form further levels of the last size). ``reach`` (>= 1, lateral
    units): how far aside a member may follow the level above (see the module docstring).
    """
    if not reach >= 1.0:
        raise ValueError(f"topology: reach must be >= 1 lateral unit, got {reach}")
    out, start, prev, s = {}, 0, None, 0
    order = list(order)
    sizes = list(sizes)
    while start < len(order):
        q = sizes[s] if s < len(sizes) else sizes[-1]
        s += 1
        members = order[start:start + q]
        start += len(members)
        lat = laterals(len(members), s)
        for k, uid in enumerate(members):
            if prev is not None:
                pm, pl = prev
                p = int(np.argmin(np.abs(pl - lat[k])))
                if abs(pl[p] - lat[k]) <= reach:
                    pre = pm[p]                     # one level up, at most reach lateral units aside
                else:                               # the neighbour one unit nearer the level above
                    pre = members[k + 1] if lat[k] < pl[p] else members[k - 1]
            else:
                pre = None
            out[uid] = (s, pre, float(lat[k]), [m for m in members if m != uid])
        prev = (members, lat)
    return out


def right_of(h):
    """The lateral unit vector of a heading (horizontal in 3-D)."""
    if len(h) == 2:
        return np.array([h[1], -h[0]])
    r = np.array([h[1], -h[0], 0.0])
    n = np.linalg.norm(r)
    return r / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
