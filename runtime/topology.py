"""Grid topology from an ordering of UAV ids and the level sizes (LF-Dis refills levels in exit order)."""
from __future__ import annotations

import numpy as np


def topology(order, sizes):
    """Map each id of ``order`` to (level, pre, lateral, neighbours).

    Level s holds the next ``sizes[s-1]`` ids of ``order``. A member's predecessor is the member of
    the level above with the nearest centred index; its lateral slot coordinate is its
    predecessor's plus −1, 0 or +1 by the sign of its own centred index. The reference grid
    {1}, {2, 3}, {4, 5} gives pre(2) = pre(3) = 1, pre(4) = 2, pre(5) = 3 and laterals 0, −1, 1, −2, 2.
    """
    out, start, prev = {}, 0, []
    for s, q in enumerate(sizes, start=1):
        members = list(order[start:start + q])
        start += q
        if not members:
            break
        cen = np.arange(len(members)) - (len(members) - 1) / 2.0
        for k, uid in enumerate(members):
            if prev:
                pcen = np.arange(len(prev)) - (len(prev) - 1) / 2.0
                p = int(np.argmin(np.abs(pcen - cen[k] * (len(prev) / len(members)))))
                pre = prev[p]
                lat = out[pre][2] + int(np.sign(cen[k]))
            else:
                pre, lat = None, 0
            out[uid] = (s, pre, lat, [m for m in members if m != uid])
        prev = members
    return out
