"""What UAVs tell each other. A message is all another agent ever learns about its sender.

Also the mode codes of the run file (``MODES``): the names a message carries in ``mode``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: mode name -> code stored in ``/uav/mode`` (run file). "hold" is not a mode: it is an action.
MODES = {"grid": 0, "approach": 1, "platoon": 2, "done": 3, "depart": 4}


@dataclass(frozen=True)
class Message:
    """One broadcast, sent every step by every UAV (docs/method.md §7, the protocol).

    Attributes
    ----------
    sender : int          UAV id (1-based)
    t : int               the step it was sent at (its reference ``ref`` was chosen at that step)
    x : ndarray (n,)      the sender's measured state at ``t``
    ref : ndarray (d,)    the sender's committed reference r(t): its positions at t+1 lie in
                          ``ref + P Ξ_0`` whatever the disturbance, and stay there while it holds
    mode : str            a key of :data:`MODES`
    corridor : int        index of the corridor it is approaching / crossing, −1 otherwise
    chain : int           platoon chain position (0 outside the platoon)
    j : int               DRHC-LF set index j(t) (−1 outside the family)
    level : int           grid level (0 in the platoon)
    heading : ndarray (d,) unit direction of travel its followers build their slots in
    events : tuple        ("detect", c) | ("aggregate", c, chain, uid) | ("disaggregate", c, order, uid):
                          every topology change the sender knows of, re-sent every step (gossip)
    assumed : ndarray     (k, d) its assumed future positions (16), for its grid followers' slots
    relay : tuple         ((uid, ref, t, frozen, axis, b, until), …): the freshest entries the sender
                          knows of other UAVs near it, with their commitments (multi-hop knowledge;
                          never needed for safety, see §7)
    frozen : int          the sender promises to hold ``ref`` up to this step (−1: no promise)
    side : tuple | None   (axis (d,), b, until): the sender promises ``axis·r >= b`` for its reference at
                          every step up to ``until`` (platoon members: never back along the corridor)
    """

    sender: int
    t: int
    x: np.ndarray
    ref: np.ndarray
    mode: str
    corridor: int
    chain: int
    j: int
    level: int
    heading: np.ndarray
    events: tuple = field(default_factory=tuple)
    assumed: np.ndarray | None = None
    relay: tuple = field(default_factory=tuple)
    frozen: int = -1
    side: tuple | None = None
