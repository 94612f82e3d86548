"""The simulator: true plants, disturbances, message delivery, logging. Agents only see messages."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .agent import Agent, Team
from .families import load_runtime_families
from .metrics import compute_metrics

MODES = {"grid": 0, "approach": 1, "platoon": 2, "done": 3, "depart": 4}


@dataclass
class RunResult:
    """Logged arrays (rows: time, UAV) and metrics recomputed from them."""

    scenario: object
    seed: int
    time: np.ndarray
    state: np.ndarray           # (T, L, n)
    input: np.ndarray           # (T-1, L, m)
    mode: np.ndarray            # (T, L) int8
    set_index: np.ndarray       # (T, L) int16
    level: np.ndarray           # (T, L) int8
    chain: np.ndarray           # (T, L) int8
    corridor: np.ndarray        # (T, L) int8, −1 outside approach/platoon
    events: list                # (t_seconds, uav, kind, corridor name)
    solve_times: np.ndarray     # (T-1, L) seconds
    families_sha256: str = ""
    metrics: dict = field(default_factory=dict)
    disturbance: str = "uniform"
    drop: float = 0.0
    delay: int = 0

    @property
    def ok(self) -> bool:
        return bool(self.metrics.get("safe") and self.metrics.get("goal_reached") and self.metrics.get("complete"))

    def write(self, path):
        from .runfile import write_run
        write_run(path, self)


DISTURBANCES = ("uniform", "vertex", "worst")


def disturbances(rng, kind, steps, L, box):
    """d(t) for every UAV: uniform in the box, or a random vertex of it every step ("worst" is
    chosen online from the states, see :func:`worst_disturbance`; this returns zeros for it)."""
    if kind == "uniform":
        return rng.uniform(-box, box, size=(steps, L, box.size))
    if kind == "vertex":
        return rng.choice([-1.0, 1.0], size=(steps, L, box.size)) * box
    if kind == "worst":
        return np.zeros((steps, L, box.size))
    raise ValueError(f"unknown disturbance kind {kind!r} ({', '.join(DISTURBANCES)})")


def worst_disturbance(x, sc):
    """A cheap adversary, one step ahead: every UAV gets the vertex of D that pushes its next
    position towards its nearest other UAV (shrinking the minimum pairwise distance)."""
    d = sc.model.dim
    P = x[:, :d]
    PBd = sc.disturbance.Bd[:d]
    D = np.zeros((len(x), len(sc.disturbance.box)))
    for k in range(len(x)):
        dist = np.linalg.norm(P - P[k], axis=1)
        dist[k] = np.inf
        w = P[int(np.argmin(dist))] - P[k]
        D[k] = np.sign(PBd.T @ w) * sc.disturbance.box
    return D


def simulate(scenario, families, *, seed: int | None = None, steps: int | None = None,
             disturbance: str = "uniform", drop: float = 0.0, delay: int = 0, progress=None) -> RunResult:
    """Fly the mission. ``families`` is a families file path (or a Families from ``setsynth.build``).

    Fault injection in the message layer: every (message, receiver) delivery is lost with
    probability ``drop``; with ``delay`` = K every message arrives K steps late (and no message
    reaches a later agent within its own step). The faults are drawn from their own seeded stream.
    """
    if not 0.0 <= drop < 1.0:
        raise ValueError(f"drop must be in [0, 1), got {drop}")
    if delay < 0:
        raise ValueError(f"delay must be >= 0, got {delay}")
    sc = scenario
    if sc.team is None:
        from setsynth.errors import ScenarioError
        raise ScenarioError("a mission needs a team section", file=sc.source, key="team")
    path = getattr(families, "path", families)
    corridors, grid, sha = load_runtime_families(path, sc)
    team = Team(sc, corridors, grid)
    seed = sc.seed if seed is None else int(seed)
    steps = sc.steps if steps is None else int(steps)
    ids = sorted(sc.team.start)
    L, m = len(ids), sc.model.m
    x = np.array([sc.team.start[i] for i in ids])
    agents = {}
    for k, i in enumerate(ids):
        agents[i] = Agent(i, team, x[k])
        if progress:                                 # the caller throttles (cli: at most twice a second)
            progress(f"setting up UAV {k + 1}/{L}")
    rng = np.random.default_rng(seed)
    D = disturbances(rng, disturbance, steps, L, sc.disturbance.box)
    faults = np.random.default_rng([seed, 1])
    pending = {}                                     # delivery step -> messages
    A, B, Bd = sc.model.A, sc.model.B, sc.disturbance.Bd
    S, U = [x.copy()], []
    modes, jidx, lev, chn, cor, st = [], [], [], [], [], []
    events = []
    nlog = {i: 0 for i in ids}

    def snapshot():
        modes.append([MODES[agents[i].mode] for i in ids])
        jidx.append([agents[i].j if agents[i].mode == "platoon" else -1 for i in ids])
        lev.append([agents[i].level for i in ids])
        chn.append([agents[i].chain for i in ids])
        cor.append([agents[i].corridor for i in ids])

    snapshot()
    for t in range(steps):
        order = sorted(ids, key=lambda i: (0, agents[i].corridor, agents[i].chain) if agents[i].mode == "platoon"
                       else (1, agents[i].level, i))
        u = np.zeros((L, m))
        times = np.zeros(L)
        now = []
        for n, i in enumerate(order):
            if progress:
                progress(f"step {t}/{steps}, UAV {n + 1}/{L}")
            k = ids.index(i)
            pi = x[k, : sc.model.dim]
            arriving = pending.get(t, []) + (now if delay == 0 else [])
            inbox = [msg for msg in arriving
                     if msg.sender != i and np.linalg.norm(msg.x[: sc.model.dim] - pi) <= sc.comm_radius
                     and not (drop > 0 and faults.random() < drop)]
            t0 = time.perf_counter()
            u[k], out = agents[i].step(x[k], inbox)
            times[k] = time.perf_counter() - t0
            now.append(out)
            for ev in agents[i].log[nlog[i]:]:
                events.append((ev[0] * sc.model.Ts, i, ev[1], corridors[ev[2]].name if ev[2] >= 0 else ""))
            nlog[i] = len(agents[i].log)
        pending.setdefault(t + 1 + delay, []).extend(now)
        pending.pop(t, None)
        if disturbance == "worst":
            D[t] = worst_disturbance(x, sc)
        x = x @ A.T + u @ B.T + D[t] @ Bd.T
        S.append(x.copy())
        U.append(u)
        st.append(times)
        snapshot()
        complete = all(len(agents[i].crossed) == len(corridors) and agents[i].mode in ("grid", "done") for i in ids)
        if complete and any(agents[i].mode == "done" for i in ids):
            break
    res = RunResult(sc, seed, np.arange(len(S)) * sc.model.Ts, np.array(S), np.array(U), np.array(modes, np.int8),
                    np.array(jidx, np.int16), np.array(lev, np.int8), np.array(chn, np.int8),
                    np.array(cor, np.int8), events, np.array(st), sha)
    res.disturbance, res.drop, res.delay = disturbance, drop, delay
    res.metrics = compute_metrics(res, corridors)
    return res
