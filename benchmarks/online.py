"""Online solve times: our exact two-variable solver against cvxpy on the same problems, same run.

    python benchmarks/online.py [--samples 300]

1. The DRHC-LF one-step problem (30)-(32) on states sampled in the C1 family of the reference:
   setsynth.runtime.qp.qp2 vs a cvxpy problem with parameters (compiled once, re-solved: the fair
   modelling-layer baseline) with Clarabel.
2. The whole agent step (message handling, constraints, solve) per UAV per step over reference
   missions, and the wall time of one mission.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import linprog

import setsynth
from setsynth.runtime import simulate
from setsynth.runtime.families import load_runtime_families
from setsynth.runtime.qp import qp2


def pct(xs, q):
    return 1e6 * float(np.percentile(xs, q))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=300)
    ap.add_argument("--missions", type=int, default=3)
    a = ap.parse_args()
    import cvxpy as cp
    fams = setsynth.build("data/paper_fig3.yaml", progress=None)
    sc = fams.scenario
    cors, _, _ = load_runtime_families(fams.path, sc)
    c = cors[0]
    A, B, ub = sc.model.A, sc.model.B, sc.constraints.input_box
    rng = np.random.default_rng(0)
    problems = []
    while len(problems) < a.samples:
        j = int(rng.integers(1, len(c.sets)))
        H, h = c.sets[j]
        x = linprog(-rng.normal(size=4), A_ub=H, b_ub=h, bounds=(None, None), method="highs").x
        x = 0.6 * x + 0.4 * c.centers[j]
        problems.append((j, x))
    # cvxpy baseline: one parametrised problem per target set size (DPP), compiled before timing
    cache = {}

    def cvx(j, x):
        Ht, ht = c.tightened[j - 1]
        key = Ht.shape[0]
        if key not in cache:
            u = cp.Variable(2)
            HB, rhs, Lr = cp.Parameter((key, 2)), cp.Parameter(key), cp.Parameter(4)
            L = cp.Parameter((4, 4))
            prob = cp.Problem(cp.Minimize(cp.sum_squares(L @ (B @ u) + Lr)), [HB @ u <= rhs, cp.abs(u) <= ub])
            cache[key] = (prob, u, HB, rhs, Lr, L)
        prob, u, HB, rhs, Lr, L = cache[key]
        Lc = np.linalg.cholesky(c.shape_inv[j - 1]).T
        HB.value, rhs.value = Ht @ B, ht - Ht @ A @ x
        L.value, Lr.value = Lc, Lc @ (A @ x - c.centers[j - 1])
        prob.solve(solver="CLARABEL")
        return u.value

    HB = [H @ B for H, _ in c.tightened]                 # per-set constants, as the runtime keeps them
    BP = [B.T @ P for P in c.shape_inv]
    BPB = [2 * M @ B for M in BP]

    def ours(j, x):
        Ht, ht = c.tightened[j - 1]
        return qp2(BPB[j - 1], 2 * BP[j - 1] @ (A @ x - c.centers[j - 1]), HB[j - 1], ht - Ht @ (A @ x), box=ub)

    for j, x in problems[:20]:       # compile / warm up both
        cvx(j, x), ours(j, x)
    t_ours, t_cvx, gap = [], [], []
    for j, x in problems:
        t = time.perf_counter(); u1 = ours(j, x); t_ours.append(time.perf_counter() - t)
        t = time.perf_counter(); u2 = cvx(j, x); t_cvx.append(time.perf_counter() - t)
        gap.append(np.max(np.abs(u1 - u2)))
    print(f"one-step DRHC-LF problem, {len(problems)} states of the C1 family (solve time per problem):")
    print(f"  setsynth qp2 (exact)        : p50 {pct(t_ours, 50):8.1f} us   p99 {pct(t_ours, 99):8.1f} us")
    print(f"  cvxpy + Clarabel (DPP)      : p50 {pct(t_cvx, 50):8.1f} us   p99 {pct(t_cvx, 99):8.1f} us")
    print(f"  speed-up (median)           : {np.median(t_cvx) / np.median(t_ours):.0f}x; "
          f"largest input difference {max(gap):.1e}")
    walls, steps = [], []
    for seed in range(a.missions):
        t = time.perf_counter()
        run = simulate(sc, fams, seed=seed)
        walls.append(time.perf_counter() - t)
        steps.append(run.solve_times.ravel())
    st = np.concatenate(steps)
    print(f"reference mission, {a.missions} seeds: wall time median {np.median(walls):.2f} s "
          f"({len(run.time) - 1} steps of {sc.model.Ts} s, 5 UAVs)")
    print(f"  agent step per UAV per step (everything): p50 {pct(st, 50):.0f} us  p99 {pct(st, 99):.0f} us")


if __name__ == "__main__":
    main()
