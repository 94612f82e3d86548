"""What the offline pipeline produces: the families of a scenario (shared by pipeline and store).

:mod:`setsynth.pipeline` computes these objects and :mod:`setsynth.store` writes and reads them;
neither imports the other for them. This module is light (numpy and the set types only), so the
runtime can import :mod:`setsynth.store` without the engine.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .sets import Polytope

if TYPE_CHECKING:                                    # annotations only: no engine import
    from .certify import Certificate
    from .scenario import Scenario
    from .synthesis import Family


@dataclass
class CorridorFamilies:
    """Everything the runtime needs for one corridor (all chain positions share the family).

    Attributes
    ----------
    name : str
    entrance, exit : ndarray, shape (n,)
    R_in, R_fin : float
    region : Polytope
        O_free, position space (dimension ``dim``).
    Xc : Polytope
        ``X ∩ O_free``, state space (dimension ``n``).
    F : ndarray, shape (m, n)
        Terminal gain, ``u = F (x − exit)``.
    family : Family
        ``T_0 ⊆ … ⊆ T_N`` with the stop reason.
    ellipsoids : list of Ellipsoid
        ``In[T_j]``, one per set.
    certificate : Certificate
    coordination : dict
        ``axis`` (ndarray, shape (dim,)), ``margin``, ``gap``, ``alpha_min``, ``alpha_max``,
        ``axial_max``, ``width`` (m).
    n_chain : int
        Chain positions stored (all share this family).
    terminal_info : dict
        How ``T_0`` was computed (``kind``, ``k_star`` or the min-RPI data).
    timings : dict
        Seconds per build stage.
    frame : FrameData or None
        The frame construction (docs/method.md §1.1), None for the exact recursion.
    """

    name: str
    entrance: np.ndarray
    exit: np.ndarray
    R_in: float
    R_fin: float
    region: Polytope
    Xc: Polytope
    F: np.ndarray
    family: Family
    ellipsoids: list
    certificate: Certificate
    coordination: dict
    n_chain: int = 1
    terminal_info: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    frame: object = None

    @property
    def sets(self) -> list:
        """``[T_0, …, T_N]`` (Polytope)."""
        return self.family.sets


@dataclass
class GridTerminal:
    """The grid command governor's terminal pair: u = K (x − x̄), x − x̄ ∈ Ξ_0 (RPI).

    Attributes
    ----------
    K : ndarray, shape (m, n)
    Xi0 : Polytope
        Dimension n (deviation coordinates).
    vertices : ndarray, shape (k, n)
        Vertices of ``Xi0``.
    """

    K: np.ndarray
    Xi0: Polytope
    vertices: np.ndarray


@dataclass
class TypeFamilies:
    """The families of one UAV type (heterogeneous teams): per corridor and the grid terminal pair,
    built with the type's own model, boxes and disturbance (:meth:`Scenario.type_view
    <setsynth.scenario.Scenario.type_view>`).

    Attributes
    ----------
    name : str
    corridors : dict str -> CorridorFamilies
        ``Xc``, ``F``, the family, ellipsoids and certificate are the type's; the region, entrance
        and exit are the corridor's.
    grid : GridTerminal
        The type's own grid gain K and RPI set Ξ_0.
    """

    name: str
    corridors: dict
    grid: GridTerminal

    def __getitem__(self, name: str) -> CorridorFamilies:
        return self.corridors[name]


@dataclass
class Families:
    """The result of :func:`setsynth.pipeline.build`: per-corridor families, and where they are stored.

    Attributes
    ----------
    scenario : Scenario
        The scenario asked for (on a cache hit: the caller's, whose offline part equals the file's).
    corridors : dict str -> CorridorFamilies
    grid : GridTerminal or None
    path : Path or None
        The families file.
    cache_hit : bool
        True when an up-to-date file was reused.
    timings : dict
        Seconds per stage.
    types : dict str -> TypeFamilies
        Heterogeneous teams: the families of each UAV type ({} without types).
    """

    scenario: Scenario
    corridors: dict
    grid: GridTerminal | None = None
    path: Path | None = None
    cache_hit: bool = False
    timings: dict = field(default_factory=dict)
    types: dict = field(default_factory=dict)

    def all_corridor_families(self):
        """``(type name or None, CorridorFamilies)`` of every family: the top level's, then each type's."""
        out = [(None, cf) for cf in self.corridors.values()]
        for name, tf in self.types.items():
            out += [(name, cf) for cf in tf.corridors.values()]
        return out

    def __getitem__(self, name: str) -> CorridorFamilies:
        return self.corridors[name]


def state_box(sc: Scenario) -> Polytope:
    """The state constraint set X: the arena box in position times the velocity box.

    Returns
    -------
    Polytope
        Dimension ``n = 2 dim``.
    """
    c = sc.constraints
    return Polytope.box(np.r_[c.arena_lower, -c.velocity_box], np.r_[c.arena_upper, c.velocity_box])
