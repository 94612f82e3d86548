"""The batched path of the simulator (issue 9): work of many agents in one vectorised call.

Each agent's result still depends only on its own table and its own inbox; the batched call merely
does all agents' work at once on team-wide arrays (:class:`~.knowledge.Store`). Today: the inbox
merge of step 1 of the protocol (docs §7.2) — freshest-wins over every delivery of the step, the
latest message of every sender, the event logs — which is what dominated the agent-by-agent path.
:func:`merge_inboxes` gives bit-identical tables to every agent calling ``Knowledge.read`` on its
own inbox (``tests/test_scale.py``).
"""
from __future__ import annotations

import numpy as np

from .knowledge import freshest


def merge_inboxes(store, knows, R, S, TS, messages) -> None:
    """Merge the deliveries of one step into every receiver's table, as ``Knowledge.read`` would.

    Parameters
    ----------
    store : Store            the team-wide tables (every ``knows[a]`` attached to row a)
    knows : list of Knowledge (L,)
    R, S, TS : ndarray (k,) int   receiver rows, sender rows, sending steps, sorted by (R, S, TS)
                             (``Network.due``): the order in which ``read`` merges an inbox
    messages : ndarray (k,) object   the message of each delivery
    """
    if not len(R):
        return
    L = store.L
    # the distinct messages of the step and their packed entries (own first, then relayed)
    mid = TS * L + S
    _, first, inv = np.unique(mid, return_index=True, return_inverse=True)
    blocks = [messages[k]._block for k in first.tolist()]
    blen = np.fromiter((len(b) for b in blocks), np.int64, len(blocks))
    B = np.concatenate(blocks)
    boff = np.concatenate([[0], np.cumsum(blen)[:-1]])
    # every delivery's entries, in merge order (receiver, sender, step, entry)
    n = blen[inv]
    E = int(n.sum())
    start = np.repeat(boff[inv] - np.concatenate([[0], np.cumsum(n)[:-1]]), n)
    src = start + np.arange(E)
    rec = np.repeat(R, n)
    urow = store.row_of_uid[B[src, 0].astype(np.int64)]
    ok = urow != rec                              # entries about the receiver itself are not kept
    src, rec, urow = src[ok], rec[ok], urow[ok]
    cell = rec * (L - 1) + urow - (urow > rec)
    ts = B[src, 1].astype(np.int64)
    sel = freshest(cell, ts, store.ts.reshape(-1))
    if len(sel):
        c, b = cell[sel], B[src[sel]]
        d = store.C.shape[2]
        store.C.reshape(-1, d)[c] = b[:, 4:4 + d]
        store.ts.reshape(-1)[c] = b[:, 1].astype(np.int64)
        store.fz.reshape(-1)[c] = b[:, 2].astype(np.int64)
        store.sa.reshape(-1, d)[c] = b[:, 4 + d:4 + 2 * d]
        store.sb.reshape(-1)[c] = b[:, -1]
        store.su.reshape(-1)[c] = b[:, 3].astype(np.int64)
    # the latest message of each sender
    lc = R * (L - 1) + S - (S > R)
    sel = freshest(lc, TS, store.lt.reshape(-1))
    if len(sel):
        store.lt.reshape(-1)[lc[sel]] = TS[sel]
        store.lm.reshape(-1)[lc[sel]] = messages[sel]
    # event logs: only deliveries that carry events the receiver has not applied from that sender
    nev = np.fromiter((len(messages[k].events) for k in first.tolist()), np.int64, len(first))[inv]
    new = np.flatnonzero(nev > store.sn.reshape(-1)[lc])
    for k in new.tolist():
        knows[int(R[k])].merge_events(messages[k])
