"""Public, static mission data every agent holds (from the scenario and the families file)."""
from __future__ import annotations

import numpy as np

from .controllers import Governor, Model, PlatoonStep, Tube


class Team:
    """Everything an agent may know without a message: the scenario, the families, the protocol's
    constants (docs/method.md §7)."""

    def __init__(self, scenario, corridors, grid):
        sc = scenario
        self.sc, self.corridors = sc, corridors
        m = sc.model
        self.model = Model(m.A, m.B, sc.disturbance.Bd, sc.constraints.input_box, sc.disturbance.box, m.dim,
                           sc.constraints.arena_lower, sc.constraints.arena_upper, sc.constraints.velocity_box,
                           m.Ts)
        self.tube = Tube(self.model, grid.K, grid.Xi0, grid.vertices)
        from .assumptions import check_tube
        check_tube(self.tube)
        self.shape = self.tube.shape
        self.governor = Governor(self.tube)
        self.platoon = [PlatoonStep(self.tube, c) for c in corridors]
        self.sizes = [len(lv) for lv in sc.team.levels]
        #: DMPC-P_F horizon cap: N = min(level − 1, max_horizon). The paper's N = level − 1 makes a
        #: follower's QP grow with its depth; the safety argument (docs §7) never uses N.
        self.max_horizon = 4
        self.initial_order = [u for lv in sc.team.levels for u in lv]
        self.n_uav = len(self.initial_order)
        self.starts = {int(k): np.asarray(v, float)[: m.dim] for k, v in sc.team.start.items()}
        self.obstacles = [np.asarray(o, float) for o in sc.obstacles]
        self.ob_normals = [_edge_normals(o) for o in self.obstacles]
        last = corridors[-1].exit[: m.dim] if corridors else np.asarray(sc.team.start[min(sc.team.start)])[: m.dim]
        v = sc.team.goal[: m.dim] - last
        #: the last leg's direction (from the last corridor's exit to the goal): UAVs on it promise not
        #: to come back along it (docs §7.2, step 6), a public constant so that promises share an axis
        self.final_axis = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.eye(m.dim)[0]
        self.ob_lo = np.array([o.min(axis=0) for o in self.obstacles]).reshape(-1, m.dim)
        self.ob_hi = np.array([o.max(axis=0) for o in self.obstacles]).reshape(-1, m.dim)
        self.alpha_min, self.R, self.comm = sc.alpha_min, sc.perception_radius, sc.comm_radius
        self.goal = sc.team.goal
        com = communication(sc)
        #: δ: the scenario's, else 0.95 Ts × the smallest per-axis speed of Ξ_0 (a reference moving
        #: faster than the tube's velocity extent could not be followed)
        vmax = float(np.min(np.max(np.abs(self.tube.vertices[:, m.dim:]), axis=0)))
        self.delta = com["reference_step"] if com["reference_step"] is not None else 0.95 * m.Ts * vmax
        self.max_delay = com["max_delay"]
        self.relay_radius = com["relay_radius"]
        self.relay_age = com["relay_age"]
        #: a platoon UAV promises never to move back along its corridor's axis for this many steps
        #: (rolling; docs §7.2): the UAVs behind it may then rely on a half-space, not a growing disk
        self.side_horizon = 60
        #: a UAV held by a higher-priority one promises to hold this many more steps (§7.4)
        self.yield_steps = 3 + 2 * self.max_delay
        # formation spacing: the scenario's, raised to what the protocol can hold at rest under the
        # delay bound (a follower's slot meets (C) against its predecessor with age 1 + max_delay)
        sig = self.shape.diameter
        need = sig + sc.alpha_min + self.delta * (1 + self.max_delay) + 0.05
        self.spacing = max(sc.team.spacing, need)
        self.queue_spacing = sig + sc.alpha_min + self.delta * (2 + self.max_delay) + 0.2
        # a disk beyond this distance (after the disk's growth) cannot constrain a move
        self.reach = sig + sc.alpha_min + 1e-3

    def dmpc(self, N: int):
        """A fresh DMPC-P_F solver of horizon N. Each agent owns its solvers: OSQP keeps state
        between solves (warm start, adapted rho), so a shared one would make an agent's answer
        depend on which agent solved before it."""
        from .dmpc import FollowerDMPC
        return FollowerDMPC(self.model, self.tube, N)


    def clip_slot(self, p):
        """A slot moved into the arena shrunk by the tube's extent (the references' feasible box)."""
        lo = self.model.arena_lo - self.shape.support(-np.eye(self.model.dim))
        hi = self.model.arena_hi - self.shape.support(np.eye(self.model.dim))
        return np.clip(p, lo, hi)

    def obstacles_near(self, p, radius: float):
        """Indices of the obstacles whose bounding box is within ``radius`` of p."""
        gap = np.maximum(np.maximum(self.ob_lo - p, p - self.ob_hi), 0.0)
        return np.flatnonzero(np.linalg.norm(gap, axis=1) <= radius)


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
            "relay_age": int(sc.relay_age)}
