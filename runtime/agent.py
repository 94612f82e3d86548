"""One UAV: ``u, outbox = agent.step(measurement, inbox)``.

The agent knows the shared, public data (scenario, families) and what its inbox tells it; it
never reads another agent's state. Its mode follows the paper's DMPC algorithm (steps 1-26):
grid → (corridor detected) approach → (in B(x_in, R_in) ∩ ∪T_j: LF-Agg) platoon / DRHC-LF →
(in B(x_fin, R_fin): LF-Dis) grid again, for every corridor in turn; the leader then flies to x_f.
"""
from __future__ import annotations

import numpy as np

from .controllers import CommandGovernor, Model, OneStep, separation_rows
from .messages import Message
from .topology import topology


class Team:
    """Public, static mission data every agent holds (from the scenario and the families file)."""

    def __init__(self, scenario, corridors, grid):
        sc = scenario
        self.sc, self.corridors = sc, corridors
        m = sc.model
        self.model = Model(m.A, m.B, sc.disturbance.Bd, sc.constraints.input_box, sc.disturbance.box, m.dim,
                           sc.constraints.arena_lower, sc.constraints.arena_upper, sc.constraints.velocity_box,
                           m.Ts)
        self.cg = CommandGovernor(self.model, grid.K, grid.Xi0, grid.vertices)
        self.onestep = [OneStep(self.model, c) for c in corridors]
        self.sizes = [len(l) for l in sc.team.levels]
        self.initial_order = [u for l in sc.team.levels for u in l]
        self.n_uav = len(self.initial_order)
        self.obstacles = [np.asarray(o, float) for o in sc.obstacles]
        self.alpha_min, self.R, self.comm = sc.alpha_min, sc.perception_radius, sc.comm_radius
        self.spacing = sc.team.spacing
        self.goal = sc.team.goal
        self.queue_spacing = 2 * self.cg.radius + sc.alpha_min + 0.2
        self.margin = 1e-6
        from .dmpc import FollowerDMPC
        self.dmpc = {N: FollowerDMPC(self.model, self.cg, N) for N in range(1, len(self.sizes))}


def closest_point(poly: np.ndarray, p: np.ndarray):
    """Closest point of a convex polygon (CCW vertices) to p, and whether p is inside."""
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    t = np.clip(np.sum((p - a) * e, axis=1) / np.sum(e * e, axis=1), 0.0, 1.0)
    q = a + t[:, None] * e
    k = int(np.argmin(np.sum((q - p) ** 2, axis=1)))
    cross = e[:, 0] * (p[1] - a[:, 1]) - e[:, 1] * (p[0] - a[:, 0])
    return q[k], bool(np.all(cross >= 0))


class Agent:
    def __init__(self, uid: int, team: Team, x0):
        self.id, self.T = uid, team
        topo = topology(team.initial_order, team.sizes)
        self.level, self.pre, self.lateral, self.neighbours = topo[uid]
        self.pre_lateral = topo[self.pre][2] if self.pre is not None else 0
        self.mode = "grid"
        self.corridor = -1          # corridor being approached / crossed
        self.crossed = set()
        self.chain, self.j = 0, -1
        self.pbar = np.asarray(x0, float)[: team.model.dim].copy()
        self.heading = np.array([0.0, 1.0])
        self.view: dict[int, Message] = {}
        self.detected, self.aggregated, self.exited = set(), {}, {}
        self.t = 0
        self.log = []                # events of this agent: (t, kind, corridor)
        self._my_exit = None
        self._depart_to = None
        self._slots = None

    # ------------------------------------------------------------------ helpers
    def _next_corridor(self):
        n = len(self.T.corridors)
        return min(set(range(n)) - self.crossed) if len(self.crossed) < n else -1

    def _read(self, inbox):
        for msg in inbox:
            if msg.sender == self.id:
                continue
            old = self.view.get(msg.sender)
            if old is None or msg.t >= old.t:
                self.view[msg.sender] = msg
            for ev in msg.events:
                self._apply(ev, msg.sender)

    def _apply(self, ev, sender):
        who = ev[3] if len(ev) > 3 else sender
        if ev[0] == "detect":
            self.detected.add(ev[1])
        elif ev[0] == "aggregate":
            self.aggregated.setdefault(ev[1], {})[who] = ev[2]
        elif ev[0] == "disaggregate":
            self.exited.setdefault(ev[1], {})[who] = ev[2]

    def _walls_near(self, c, p):
        cor = self.T.corridors[c]
        return any(np.linalg.norm(closest_point(self.T.obstacles[k], p)[0] - p) <= self.T.R for k in cor.walls)

    # ------------------------------------------------------------------ constraints
    def _free_options(self, x):
        """Convex pieces of the free space for the moving terminal set (rows on p̄)."""
        T, cg = self.T, self.T.cg
        d = T.model.dim
        p = x[:d]
        # arena
        E = np.vstack([np.eye(d), -np.eye(d)])
        ga = np.concatenate([T.model.arena_hi, -T.model.arena_lo]) - np.array([cg.ext(r) for r in E]) - T.margin
        rows, rhs = [E], [ga]
        for ob in T.obstacles:
            q, inside = closest_point(ob, self.pbar)
            if np.linalg.norm(q - p) > T.R and np.linalg.norm(q - self.pbar) > T.R:
                continue
            v = self.pbar - q
            if inside or np.linalg.norm(v) < 1e-9:
                continue
            n = v / np.linalg.norm(v)
            rows.append(-n[None, :])
            rhs.append(np.array([-(n @ q + cg.ext(-n) + T.margin)]))
        if self.mode in ("grid", "depart", "done"):
            for c, cor in enumerate(T.corridors):
                # keep the exit clear while someone has still to come out of it (METHOD §3)
                if len(self.exited.get(c, {})) >= T.n_uav or c not in self.aggregated:
                    continue
                e = cor.exit[:d]
                v = self.pbar - e
                n = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else cor.axis
                r = cor.R_fin + 2 * cg.radius + T.alpha_min
                rows.append(-n[None, :])
                rhs.append(np.array([-(n @ e + min(r, n @ v))]))      # never closer than now
        options = [(np.vstack(rows), np.concatenate(rhs))]
        for cor in T.corridors:        # a corridor's free region, while Ξ(t−1) lies in it
            A, b = cor.region
            ext = np.array([cg.ext(a) for a in A])
            if np.all(A @ self.pbar + ext <= b + 1e-9):
                options.append((np.vstack([E, A]), np.concatenate([ga, b - ext - T.margin])))
        return options

    MAX_AGE = 30        # steps: older information is dropped (its sender is taken to be out of range)

    def _age(self, msg) -> int:
        """0: sent this step (the sender has already acted); 1: last step (the normal case); more
        when messages were lost or delayed."""
        return self.t - msg.t

    def _fresh(self):
        return {uid: msg for uid, msg in self.view.items() if self._age(msg) <= self.MAX_AGE}

    def _others(self, x):
        p = x[: self.T.model.dim]
        for uid, msg in self._fresh().items():
            reach = self.T.comm + self._age(msg) * float(np.max(self.T.model.velocity_box)) * self.T.model.Ts
            if np.linalg.norm(msg.x[: self.T.model.dim] - p) <= reach:
                yield uid, msg

    def _next_of(self, msg):
        """(centre, reach support) of another UAV's position at t+1, from its message of age a:
        its nominal plan if it has acted this step, otherwise its state of step t−a propagated
        a+1 steps under any admissible input and disturbance (a sound over-approximation)."""
        m = self.T.model
        a = self._age(msg)
        if msg.planned is not None and a == 0:
            return msg.planned, m.dist_reach
        M, G, w = m.reach(a + 1 if a >= 1 else 1)
        return M @ msg.x, (lambda n: float(np.abs(n @ G) @ w))

    def _rank(self, mode, corridor, chain, level, uid):
        """The public step order (the simulator's, and any real deployment's): platoon members by
        chain position, then everyone else by level and id."""
        return (0, corridor, chain, 0) if mode == "platoon" else (1, level, uid, 0)

    def _moves(self, msg) -> int:
        """How many times the sender may have moved its x̄ since the message: once per step that
        has passed, plus once more if it acts before this UAV in the current step."""
        a = self._age(msg)
        if a == 0:
            return 0
        before = self._rank(msg.mode, msg.corridor, msg.chain, msg.level, msg.sender) < \
            self._rank(self.mode, self.corridor, self.chain, self.level, self.id)
        return a if before else a - 1

    def _disk(self, msg) -> float:
        """Radius around the sender's x̄ that holds all its positions until t+1: ρ, plus ρ for every
        move of x̄ it may have made since the message (|Δp̄| <= ρ per move, by (13))."""
        return self.T.cg.radius * (1 + self._moves(msg))

    def _clear(self, pbar) -> bool:
        """Would a moving set at ``pbar`` meet the governors' separation rows against every grid UAV
        in range? LF-Dis waits for that (otherwise both governors could be stuck holding)."""
        for uid, msg in self._fresh().items():
            if msg.pbar is not None and \
                    np.linalg.norm(pbar - msg.pbar) < self.T.cg.radius + self._disk(msg) + self.T.alpha_min:
                return False
        return True

    def _cg_separation(self, x):
        """Rows on p̄ keeping this UAV's moving terminal set clear of every UAV in range.

        Against a grid/approach UAV j: ``n·(p̄ − p̄_j) >= 2ρ + α_min`` with n along p̄_{t−1} − p̄_j,
        ρ the radius of Ξ_0's positions: both sets are disks of radius ρ, and every future position
        of each UAV stays in its set while its x̄ is held, so holding x̄ stays feasible for both
        (recursive feasibility). Against a platoon UAV: its next position and reach, one step.
        """
        T = self.T
        rho = T.cg.radius
        ns, rs = [], []
        for uid, msg in self._others(x):
            if msg.pbar is not None:
                v = self.pbar - msg.pbar
                n = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
                ns.append(n)
                rs.append(n @ msg.pbar + rho + self._disk(msg) + T.alpha_min)
            else:
                c, reach = self._next_of(msg)
                v = self.pbar - c
                n = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
                ns.append(n)
                rs.append(n @ c + reach(n) + rho + T.alpha_min)
        if not ns:
            return np.zeros((0, T.model.dim)), np.zeros(0)
        N = np.array(ns)
        # never closer than now: a row the current p̄ already violates (a UAV that just left the
        # platoon, stale information) asks only not to come closer, so that holding stays feasible
        # and moving away is allowed; the other UAV's own rows keep it clear meanwhile
        r = np.minimum(np.array(rs), N @ self.pbar)
        return -N, -r

    def _platoon_separation(self, x, lin, pre):
        """Rows on u keeping the successor clear: of the predecessor along the corridor axis
        (axis·(p_pre − p) >= α_min + margins, docs/method.md §4), of everyone else radially."""
        T = self.T
        m = T.model
        d = m.dim
        p = x[:d]
        ns, rs = [], []
        for uid, msg in self._others(x):
            if msg.pbar is not None:                    # a grid/approach UAV: its disk x̄ ⊕ Ξ_0
                v = p - msg.pbar
                n = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
                ns.append(n)
                rs.append(n @ msg.pbar + self._disk(msg) + m.dist_reach(-n) + T.alpha_min)
                continue
            c, reach = self._next_of(msg)
            if pre is not None and uid == pre[0]:
                n = -pre[1]
            else:
                v = p - msg.x[:d]
                n = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-9 else np.array([1.0, 0.0])
            ns.append(n)
            rs.append(n @ c + reach(n) + m.dist_reach(-n) + T.alpha_min)
        G, g = separation_rows(m, lin, ns, rs)
        axis = T.corridors[self.corridor].axis
        behind = np.array([n @ axis > 0 for n in ns], dtype=bool)   # the other UAV is behind this one
        return G, g, behind

    # ------------------------------------------------------------------ targets
    def _assumed(self, x, preds, horizon=12):
        """The assumed trajectory (16) sent to the followers: positions of the plan (predicted
        states ``preds``), continued under the terminal law ``u = K (x − x̄)``."""
        T = self.T
        cg = T.cg
        out = [T.model.P @ z for z in preds]
        z = preds[-1] if len(preds) else x
        while len(out) < horizon:
            z = cg.AK @ (z - cg.S @ self.pbar) + cg.S @ self.pbar
            out.append(T.model.P @ z)
        return np.array(out)

    def _grid_target(self, x):
        T = self.T
        d = T.model.dim
        self._slots = None
        if self.level == 1:
            c = self._next_corridor()
            tgt = T.corridors[c].entrance[:d] if c >= 0 else T.goal[:d]
            v = tgt - x[:d]
            if np.linalg.norm(v) > 0.5:
                self.heading = v / np.linalg.norm(v)
            return tgt
        pm = self.view.get(self.pre)
        if pm is None or pm.mode not in ("grid", "done") or pm.pbar is None:
            c = self._next_corridor()          # no formation to keep: fly the route
            return T.corridors[c].entrance[:d] if c >= 0 else T.goal[:d]
        self.heading = pm.heading
        right = np.array([self.heading[1], -self.heading[0]])
        pre_lat = self.pre_lateral
        offset = T.spacing * ((self.lateral - pre_lat) * right - self.heading)
        shift = self._age(pm)                   # (16): the predecessor's plan, shifted by its age
        if pm.assumed is not None and len(pm.assumed) >= shift + self.level - 1:
            self._slots = pm.assumed[shift: shift + self.level - 1] + offset
        return pm.pbar + offset

    def _order(self):
        last = max(self.crossed) if self.crossed else None
        if last is None:
            return self.T.initial_order
        ex = dict(self.exited.get(last, {}))
        ex[self.id] = self._my_exit
        return [u for u, _ in sorted(ex.items(), key=lambda kv: kv[1])]

    def _queue_target(self, x):
        T = self.T
        cor = T.corridors[self.corridor]
        d = T.model.dim
        xin = cor.entrance[:d]
        mine = np.linalg.norm(x[:d] - xin)
        rank = sum(1 for uid, msg in self._fresh().items() if self._age(msg) <= 2
                   if msg.mode == "approach" and msg.corridor == self.corridor
                   and (np.linalg.norm(msg.x[:d] - xin), uid) < (mine, self.id))
        # the front-runner flies to x_in; the others queue behind it, one free slot back, so that
        # the way in stays open for the front-runner
        return xin - (rank + 1 if rank else 0) * T.queue_spacing * cor.axis

    # ------------------------------------------------------------------ the verb
    def step(self, x, inbox):
        """One control step. Returns (u, outbox message)."""
        T = self.T
        d = T.model.dim
        x = np.asarray(x, float)
        self._read(inbox)
        events = []
        # --- mode transitions (DMPC steps 9-26)
        nxt = self._next_corridor()
        if self.mode == "grid" and self.level == 1 and nxt >= 0 and nxt not in self.detected \
                and self._walls_near(nxt, x[:d]):
            self.detected.add(nxt)
            events.append(("detect", nxt))
            self.log.append((self.t, "detect", nxt))
        if self.mode == "depart" and self._dep_axis @ (x[:d] - self._depart_to) >= -1.0:
            self.mode = "grid"          # past the departure line (not a point: several UAVs leave)
        if self.mode == "grid" and nxt >= 0 and nxt in self.detected:
            self.mode, self.corridor = "approach", nxt
        if self.mode == "approach":
            cor = T.corridors[self.corridor]
            if np.linalg.norm(x - cor.entrance) <= cor.R_in and cor.index_of(x) >= 0:
                self.chain = len(self.aggregated.get(self.corridor, {})) + 1
                self.aggregated.setdefault(self.corridor, {})[self.id] = self.chain
                events.append(("aggregate", self.corridor, self.chain))
                self.log.append((self.t, "aggregate", self.corridor))
                self.mode, self.level = "platoon", 0
        if self.mode == "platoon":
            cor = T.corridors[self.corridor]
            if np.linalg.norm(x - cor.exit) <= cor.R_fin:
                pb = T.cg.entry_point(x)
                if pb is not None and self._clear(pb):
                    c = self.corridor
                    self._my_exit = len(self.exited.get(c, {}))
                    self.exited.setdefault(c, {})[self.id] = self._my_exit
                    events.append(("disaggregate", c, self._my_exit))
                    self.log.append((self.t, "disaggregate", c))
                    self.crossed.add(c)
                    topo = topology(self._order(), T.sizes)
                    self.level, self.pre, self.lateral, self.neighbours = topo[self.id]
                    self.pre_lateral = topo[self.pre][2] if self.pre is not None else 0
                    self.pbar, self.chain, self.j, self.corridor = pb, 0, -1, -1
                    self.mode, self._depart_to, self._dep_axis = "depart", cor.departure, cor.axis
        if self.mode == "grid" and self.level == 1 and self._next_corridor() < 0 \
                and np.linalg.norm(x - T.goal) <= 1.0:
            self.mode = "done"
        # --- control
        status = "ok"
        if self.mode == "platoon":
            u, planned, status = self._platoon(x)
            assumed = None
        else:
            if self.mode == "approach":
                target = self._queue_target(x)
            elif self.mode == "depart":
                target = self._depart_to
            elif self.mode == "done":
                target = T.goal[:d]
            else:
                target = self._grid_target(x)
            sep = self._cg_separation(x)
            options = self._free_options(x)
            u = None
            if self.mode == "grid" and self.level > 1 and self._slots is not None:
                sol = T.dmpc[self.level - 1].solve(x, self.pbar, self._slots, options, sep)
                if sol is None:
                    self.log.append((self.t, "fallback_dmpc", -1))
                else:
                    u, self.pbar, preds = sol
                    planned = T.model.P @ preds[0]
                    assumed = self._assumed(x, preds)
            if u is None:
                pbar, status = T.cg.solve(x, self.pbar, target, options, sep)
                self.pbar = pbar
                u = T.cg.control(x, pbar)
                planned = T.model.PA @ x + T.model.PB @ u
                assumed = self._assumed(x, [])
        if status in ("fallback", "infeasible"):
            self.log.append((self.t, status, self.corridor))
        known = tuple([("detect", c) for c in sorted(self.detected)]
                      + [("aggregate", c, k) + (u,) for c, a in self.aggregated.items() for u, k in a.items()]
                      + [("disaggregate", c, k) + (u,) for c, a in self.exited.items() for u, k in a.items()])
        out = Message(self.id, self.t, x.copy(), self.mode, self.corridor, self.chain, self.j, self.level,
                      self.heading.copy(), planned, None if self.mode == "platoon" else self.pbar.copy(), known,
                      assumed)
        self.t += 1
        return u, out

    def _platoon(self, x):
        T = self.T
        cor = T.corridors[self.corridor]
        j = cor.index_of(x)
        if j < 0:
            j = len(cor.sets) - 1
            self.log.append((self.t, "outside_family", self.corridor))
        pre = None
        if self.chain > 1:
            for uid, k in self.aggregated.get(self.corridor, {}).items():
                msg = self.view.get(uid)
                if k == self.chain - 1 and msg is not None and msg.mode == "platoon" and msg.corridor == self.corridor:
                    pre = uid
                    if msg.j >= 0:
                        j = max(j, msg.j)
        self.j = j
        lin = T.onestep[self.corridor].next_position(x)
        sep = self._platoon_separation(x, lin, (pre, cor.axis) if pre is not None else None)
        u, status = T.onestep[self.corridor].solve(x, j, sep, cor.axis)
        return u, T.model.PA @ x + T.model.PB @ u, status
