"""The runtime's dense QPs: DAQP (the runtime's solver) against OSQP (the solver before issue 9), same run.

    python benchmarks/runtime_qp.py [--repeats 3] [--threed data/window3d.yaml] [--json out.json]

1. **The reference mission** (data/paper_fig3.yaml, seed 0): ``simulate`` with DAQP as the primary
   solver (the default) and with OSQP as the primary solver (``smallqp.use_solver("osqp")``),
   interleaved, ``--repeats`` times each: wall and CPU time (median), steps, whether the mission is
   safe and complete, and how many solves took each path (``smallqp.qp_counts``: ``daqp`` accepted,
   ``daqp_infeasible``, ``fallback`` to OSQP, ``fallback_none``; ``osqp``/``osqp_none`` when OSQP is
   primary).
2. **The QP calls themselves**: every platoon (DRHC-LF) and follower-DMPC problem of one reference
   run, and every 3-D governor problem of one ``--threed`` run, captured and re-solved by each solver:
   time per solve (p50, p99), answers that differ (one solved, the other not), and the largest
   difference between the two answers where both solved.

Each solver keeps every exact acceptance check (docs/method.md §7), so both missions are certified;
the runs differ (two solvers find slightly different optima). The machine's load is printed: other
jobs inflate wall times, so compare CPU times when it is high.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

import setsynth
from setsynth.runtime import controllers, dmpc, simulate, smallqp


def mission(fams, solver):
    smallqp.reset_counts()
    with smallqp.use_solver(solver):
        t0, c0 = time.perf_counter(), time.process_time()
        run = simulate(fams.scenario, fams, seed=0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"wall": wall, "cpu": cpu, "steps": len(run.time), "ok": bool(run.ok),
            "min_distance": float(run.metrics["min_pairwise_distance"]), "paths": smallqp.qp_counts()}


def capture(fams, steps=None):
    """The platoon, DMPC and dense (3-D governor) QP calls of one run (DAQP), as replayable closures."""
    plat, mpc, dense = [], [], []
    p_move, m_solve, s_qp = controllers.PlatoonStep.move, dmpc.FollowerDMPC.solve, controllers.solve_qp

    def p_rec(self, x, j, rows, qp=None):
        plat.append((self, x.copy(), j, rows))
        return p_move(self, x, j, rows, qp)

    def m_rec(self, x, pbar_prev, slots, free_options, sep):
        mpc.append((self, x.copy(), pbar_prev.copy(), np.array(slots), free_options, sep))
        return m_solve(self, x, pbar_prev, slots, free_options, sep)

    def s_rec(Q, q, G, g, warm=None):
        dense.append((np.array(Q), np.array(q), np.array(G), np.array(g)))
        return s_qp(Q, q, G, g, warm)

    controllers.PlatoonStep.move, dmpc.FollowerDMPC.solve, controllers.solve_qp = p_rec, m_rec, s_rec
    try:
        simulate(fams.scenario, fams, seed=0, steps=steps)
    finally:
        controllers.PlatoonStep.move, dmpc.FollowerDMPC.solve, controllers.solve_qp = p_move, m_solve, s_qp
    return plat, mpc, dense


def replay(kind, calls, solver):
    """Solve every captured call with ``solver``: (times (k,) s, answers list)."""
    times, out = [], []
    qps: dict = {}
    with smallqp.use_solver(solver):
        for c in calls:
            t = time.perf_counter()
            if kind == "platoon":
                st, x, j, rows = c
                qp = qps.setdefault(id(st), smallqp.DenseQP(st.tube.m.B.shape[1] + st.tube.m.dim))
                res = st.move(x, j, rows, qp)
                z = None if res is None else np.concatenate(res)
            elif kind == "dmpc":
                st, x, pprev, slots, options, sep = c
                res = st.solve(x, pprev, slots, options, sep)
                z = None if res is None else np.concatenate([res[0], res[1]])
            else:
                z = smallqp.solve_qp(*c)
            times.append(time.perf_counter() - t)
            out.append(z)
    return np.array(times), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threed", default="data/window3d.yaml", help="a 3-D mission for the governor's QPs ('' to skip)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    fams = setsynth.build("data/paper_fig3.yaml", progress=None)
    simulate(fams.scenario, fams, seed=0, steps=5)                      # warm imports and caches
    runs: dict = {"daqp": [], "osqp": []}
    for _ in range(a.repeats):
        for s in ("daqp", "osqp"):
            runs[s].append(mission(fams, s))
    report: dict = {"mission": {}, "qp": {}}
    print("\n1. reference mission (data/paper_fig3.yaml, seed 0), median of", a.repeats)
    for s, rs in runs.items():
        w, c = statistics.median(r["wall"] for r in rs), statistics.median(r["cpu"] for r in rs)
        r0 = rs[0]
        report["mission"][s] = {"wall": w, "cpu": c, "steps": r0["steps"], "ok": r0["ok"],
                                "min_distance": r0["min_distance"], "paths": r0["paths"]}
        print(f"  {s:5s}: wall {w:6.3f} s  cpu {c:6.3f} s  steps {r0['steps']}  safe&complete {r0['ok']}  "
              f"min distance {r0['min_distance']:.4f} m  paths {r0['paths']}")
    print(f"  speed-up (CPU): x{report['mission']['osqp']['cpu'] / report['mission']['daqp']['cpu']:.2f}")

    plat, mpc, _ = capture(fams)
    groups = [("platoon", plat), ("dmpc", mpc)]
    if a.threed:
        f3 = setsynth.build(a.threed, progress=None)
        groups.append(("governor3d", capture(f3)[2]))
    print("\n2. the QP calls of one run, re-solved by each solver")
    for kind, calls in groups:
        if not calls:
            print(f"  {kind}: no calls")
            continue
        res = {s: replay(kind, calls, s) for s in ("daqp", "osqp")}
        zd, zo = res["daqp"][1], res["osqp"][1]
        both = [np.max(np.abs(x - y)) for x, y in zip(zd, zo) if x is not None and y is not None]
        differ = sum((x is None) != (y is None) for x, y in zip(zd, zo))
        row = {s: {"p50_us": 1e6 * float(np.percentile(t, 50)), "p99_us": 1e6 * float(np.percentile(t, 99)),
                   "solved": int(sum(z is not None for z in zs))} for s, (t, zs) in res.items()}
        row.update(calls=len(calls), one_solved_only=differ, max_diff=float(max(both)) if both else None)
        report["qp"][kind] = row
        print(f"  {kind:10s} {len(calls):5d} calls: " + "   ".join(
            f"{s} p50 {row[s]['p50_us']:7.1f} us p99 {row[s]['p99_us']:7.1f} us solved {row[s]['solved']}"
            for s in ("daqp", "osqp")) + f"   one solved only {differ}   max |Δz| {row['max_diff']:.2e}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(report, fh, indent=1)


if __name__ == "__main__":
    main()
