"""What UAVs tell each other. A message is all another agent ever learns about its sender."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Message:
    """One broadcast, sent every step to every UAV within the communication radius.

    Attributes
    ----------
    sender : int          UAV id (1-based)
    t : int               step it was sent at
    x : ndarray (n,)      the sender's measured state
    mode : str            "grid", "approach", "platoon", "done"
    corridor : int        index of the corridor it is approaching / crossing, −1 otherwise
    chain : int           platoon chain position (0 outside the platoon)
    j : int               DRHC-LF set index j(t) (−1 outside the platoon)
    level : int           grid level (0 in the platoon)
    heading : ndarray     unit direction of travel its followers build their slots in
    planned : ndarray     its nominal next position when it has already chosen its input this
                          step, else None (then receivers use its whole one-step reachable set)
    pbar : ndarray        grid/approach: the equilibrium x̄ of its moving terminal set x̄ ⊕ Ξ_0
                          (the new one if it has stepped this step); None in the platoon
    events : tuple        ("detect", c) | ("aggregate", c, chain) | ("disaggregate", c, order):
                          everything the sender knows of the team's topology changes (its own and
                          what it heard), re-sent every step so that UAVs out of range when a
                          change happened learn it later (gossip)
    assumed : ndarray     (k, dim) its assumed future positions (16): its plan over its horizon,
                          then its terminal law; None in the platoon
    """

    sender: int
    t: int
    x: np.ndarray
    mode: str
    corridor: int
    chain: int
    j: int
    level: int
    heading: np.ndarray
    planned: np.ndarray | None = None
    pbar: np.ndarray | None = None
    events: tuple = field(default_factory=tuple)
    assumed: np.ndarray | None = None
