"""Scale: the online runtime with L = 10, 100, 1000 UAVs (issue 9), far from any corridor.

    python benchmarks/scale.py [--sizes 10,100,1000] [--steps 40] [--png scale.png] [--profile]
                               [--big 3000 --big-steps 5] [--no-reference]

For every L, a generated mission (``setsynth.generate.grid_scenario(L, round(√L), corridor=False)``:
a leader, levels about √L wide, the corridor 1000 m ahead) flies ``--steps`` steps in its own
process (so that the peak resident memory, ``ru_maxrss``, is that of this L alone). Measured in the
same run:

* wall and CPU time per step and per UAV per step of ``simulate`` (everything: agents, network,
  evidence, metrics), and the split: agent steps (the agent-by-agent path, the only one the runtime
  has — there is no batched path to compare), message delivery (k-d tree, ``runtime/network.py``),
  the ``/safety`` evidence, the metrics;
* baselines on the same positions: the brute-force O(L²) delivery ``network.brute_force_pairs``
  against the k-d tree ``Network.pairs`` (timed on sampled steps; the pair sets must be equal), and
  the run without the safety log (the evidence time; for L <= 100 also a second full run with
  ``safety_log=False``, whose states must equal the first run's bit for bit);
* messages delivered per step (``Network.delivered``), the smallest pairwise distance (k-d tree, every
  logged step) against α_min, and the fallbacks by kind (``run.metrics``).

Also: the wall time of the reference mission (data/paper_fig3.yaml, seed 0), and with ``--profile``
the cProfile top hot spots of L = 1000 (5 steps). The figure (log-log) needs matplotlib.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ one L, in its own process
class Timers:
    """Accumulated wall time of wrapped functions, by label."""

    def __init__(self):
        self.t: dict = {}

    def wrap(self, owner, name, label):
        f = getattr(owner, name)

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                self.t[label] = self.t.get(label, 0.0) + time.perf_counter() - t0
        setattr(owner, name, timed)


def one(L: int, steps: int, profile: bool, compare_off: bool, brute_samples: int) -> dict:
    from scipy.spatial import cKDTree

    import setsynth
    from setsynth.generate import grid_scenario
    from setsynth.runtime import agent, network, safety, simulator
    from setsynth.scenario import load_scenario
    width = max(1, round(math.sqrt(L)))
    with tempfile.TemporaryDirectory() as d:
        yml = Path(d) / f"grid{L}.yaml"
        yml.write_text(grid_scenario(L, width, corridor=False, steps=steps))
        t0 = time.perf_counter()
        sc = load_scenario(yml)
        t_load = time.perf_counter() - t0
        fams = setsynth.build(sc, Path(d) / "f.h5", progress=None)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        tm = Timers()
        delivered = []
        tm.wrap(agent.Agent, "step", "agents")
        tm.wrap(network.Network, "send", "network")
        inb = network.Network.inboxes

        def inboxes(self, t):
            t0 = time.perf_counter()
            box = inb(self, t)
            tm.t["network"] = tm.t.get("network", 0.0) + time.perf_counter() - t0
            delivered.append(self.delivered)
            return box
        network.Network.inboxes = inboxes
        tm.wrap(safety.Evidence, "step", "evidence")
        tm.wrap(simulator, "compute_metrics", "metrics")
        tm.wrap(simulator, "_check_starts", "start_check")
        prof = None
        if profile:
            import cProfile
            prof = cProfile.Profile()
            prof.enable()
        w0, c0 = time.perf_counter(), time.process_time()
        run = simulator.simulate(sc, fams.path, seed=0, steps=steps)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        if prof is not None:
            prof.disable()
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        T = len(run.state) - 1
        P = run.state[:, :, :sc.model.dim]
        # safety from the states alone: nearest other UAV of every UAV at every logged step
        dmin = min(float(cKDTree(p).query(p, k=2)[0][:, 1].min()) for p in P) if L > 1 else math.inf
        out = {"L": L, "width": width, "steps": T, "wall": wall, "cpu": cpu, "load_scenario": t_load,
               "timers": dict(tm.t), "delivered_per_step": float(np.mean(delivered[1:])) if len(delivered) > 1 else 0.0,
               "rss_before_mb": rss0 / 1024, "rss_peak_mb": rss1 / 1024, "min_distance": dmin,
               "alpha_min": sc.alpha_min, "safe": bool(run.metrics["safe"]),
               "fallbacks": {k: int(run.metrics[k]) for k in
                             ("fallbacks_hold", "fallbacks_governor", "fallbacks_dmpc", "infeasible_solves")},
               "safety_rows": int(len(run.safety)), "spacing": float(run.protocol["spacing"])}
        # baseline 1: brute-force delivery on the same positions
        net = network.Network(list(range(L)), run.protocol["comm_radius"])
        ks = np.unique(np.linspace(0, T - 1, max(1, brute_samples)).astype(int)) if brute_samples else []
        tk, tb, same = 0.0, 0.0, True
        for k in ks:
            t0 = time.perf_counter()
            a = net.pairs(P[k])
            tk += time.perf_counter() - t0
            t0 = time.perf_counter()
            b = network.brute_force_pairs(P[k], run.protocol["comm_radius"])
            tb += time.perf_counter() - t0
            same &= {tuple(r) for r in a.tolist()} == {tuple(r) for r in b.tolist()}
        if len(ks):
            out.update(pairs_kdtree=tk / len(ks), pairs_brute=tb / len(ks), pairs_equal=bool(same))
        # baseline 2: the same run without the safety log (states must not change)
        if compare_off:
            w0 = time.perf_counter()
            off = simulator.simulate(sc, fams.path, seed=0, steps=steps, safety_log=False)
            out["wall_safety_off"] = time.perf_counter() - w0
            out["safety_off_same_states"] = bool(np.array_equal(off.state, run.state))
    if prof is not None:
        import io
        import pstats
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
        out["profile"] = s.getvalue()
    return out


def reference_wall() -> dict:
    import setsynth
    from setsynth.runtime import simulate
    fams = setsynth.build(ROOT / "data" / "paper_fig3.yaml", progress=None)
    w0, c0 = time.perf_counter(), time.process_time()
    run = simulate(fams.scenario, fams, seed=0)
    return {"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0, "steps": len(run.state) - 1,
            "ok": bool(run.ok)}


# ------------------------------------------------------------------ the driver
def child(args) -> dict:
    cmd = [sys.executable, __file__, "--one", str(args[0]), "--steps", str(args[1])]
    cmd += ["--profile"] * args[2] + ["--compare-off"] * args[3] + ["--brute-samples", str(args[4])]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1",
                                                                   "OPENBLAS_NUM_THREADS": "1"})
    if res.returncode != 0:
        raise RuntimeError(f"L={args[0]} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def table(rows) -> str:
    hd = (f"{'L':>5} {'w':>3} {'steps':>5} {'ms/step':>9} {'ms/UAV/step':>11} {'cpu ms/UAV/st':>13} "
          f"{'agents':>7} {'net':>6} {'evid':>6} {'metr':>6} {'deliv/step':>10} {'kd ms':>7} {'brute ms':>9} "
          f"{'peak MB':>8} {'min dist':>8}  fallbacks (hold/gov/dmpc)")
    out = [hd]
    for r in rows:
        n, L = r["steps"], r["L"]
        tt = r["timers"]
        pct = {k: 100 * tt.get(k, 0.0) / r["wall"] for k in ("agents", "network", "evidence", "metrics")}
        f = r["fallbacks"]
        out.append(f"{L:>5} {r['width']:>3} {n:>5} {1e3 * r['wall'] / n:>9.1f} {1e3 * r['wall'] / n / L:>11.3f} "
                   f"{1e3 * r['cpu'] / n / L:>13.3f} {pct['agents']:>6.0f}% {pct['network']:>5.1f}% "
                   f"{pct['evidence']:>5.1f}% {pct['metrics']:>5.1f}% {r['delivered_per_step']:>10.0f} "
                   f"{1e3 * r.get('pairs_kdtree', math.nan):>7.2f} {1e3 * r.get('pairs_brute', math.nan):>9.1f} "
                   f"{r['rss_peak_mb']:>8.0f} {r['min_distance']:>8.3f}  "
                   f"{f['fallbacks_hold']}/{f['fallbacks_governor']}/{f['fallbacks_dmpc']}")
    return "\n".join(out)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    L = np.array([r["L"] for r in rows], float)
    n = np.array([r["steps"] for r in rows], float)
    g = lambda k: np.array([r["timers"].get(k, 0.0) for r in rows]) / n   # noqa: E731
    wall = np.array([r["wall"] for r in rows]) / n
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    a = ax[0]
    a.loglog(L, 1e3 * wall, "o-", label="simulate, total")
    a.loglog(L, 1e3 * g("agents"), "s-", label="agent steps (agent-by-agent)")
    a.loglog(L, 1e3 * g("network"), "^-", label="delivery, k-d tree (in the run)")
    if all("pairs_brute" in r for r in rows):
        a.loglog(L, 1e3 * np.array([r["pairs_brute"] for r in rows]), "v--", label="pair search, brute force O(L²)")
        a.loglog(L, 1e3 * np.array([r["pairs_kdtree"] for r in rows]), "v-", label="pair search, k-d tree")
    a.loglog(L, 1e3 * g("evidence"), "d-", label="/safety evidence")
    a.axhline(50, color="grey", ls=":", label="aim: 50 ms/step at L=1000")
    a.set(xlabel="UAVs L", ylabel="ms per step", title="wall time per step")
    a.legend(fontsize=7)
    a = ax[1]
    a.loglog(L, 1e3 * wall / L, "o-", label="total, wall")
    a.loglog(L, 1e3 * np.array([r["cpu"] for r in rows]) / n / L, "o--", label="total, CPU")
    a.loglog(L, 1e3 * g("agents") / L, "s-", label="agent steps")
    a.loglog(L, 2e3 * wall[0] / L[0] * np.ones_like(L), ":", color="grey", label="2× the L=10 cost")
    a.set(xlabel="UAVs L", ylabel="ms per UAV per step", title="cost per UAV per step")
    a.legend(fontsize=7)
    a = ax[2]
    a.loglog(L, [max(r["delivered_per_step"], 1) for r in rows], "o-", label="messages delivered / step")
    a.loglog(L, [r["rss_peak_mb"] for r in rows], "s-", label="peak RSS (MB)")
    a.set(xlabel="UAVs L", title="deliveries and memory")
    a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,100,1000")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--big", type=int, default=0, help="also this L (e.g. 3000) with --big-steps steps")
    ap.add_argument("--big-steps", type=int, default=5)
    ap.add_argument("--png", default="scale.png")
    ap.add_argument("--profile", action="store_true", help="cProfile of L = 1000, 5 steps")
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--json", default=None, help="also write the raw measurements here")
    # internal: one L in this process
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--compare-off", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--brute-samples", type=int, default=3, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one is not None:
        print(json.dumps(one(a.one, a.steps, a.profile, a.compare_off, a.brute_samples)))
        return
    sizes = [int(s) for s in a.sizes.split(",")]
    rows = []
    for L in sizes:
        print(f"L = {L} ...", file=sys.stderr, flush=True)
        rows.append(child((L, a.steps, False, L <= 100, 3 if L <= 1000 else 1)))
    if a.big:
        print(f"L = {a.big} ({a.big_steps} steps) ...", file=sys.stderr, flush=True)
        rows.append(child((a.big, a.big_steps, False, False, 1)))
    print(table(rows))
    for r in rows:
        extra = []
        if "pairs_equal" in r:
            extra.append(f"k-d pairs == brute-force pairs: {r['pairs_equal']}")
        if "wall_safety_off" in r:
            extra.append(f"safety log off: {1e3 * r['wall_safety_off'] / r['steps']:.1f} ms/step "
                         f"(states identical: {r['safety_off_same_states']})")
        extra.append(f"min distance {r['min_distance']:.3f} >= alpha_min {r['alpha_min']}: "
                     f"{r['min_distance'] >= r['alpha_min']}; /safety rows {r['safety_rows']}; "
                     f"start check {r['timers'].get('start_check', 0):.2f} s, load {r['load_scenario']:.2f} s")
        print(f"L={r['L']}: " + "; ".join(extra))
    if a.profile:
        p = child((1000, 5, True, False, 0))
        print("\ncProfile, L = 1000, 5 steps (sorted by own time):\n" + p["profile"])
    if not a.no_reference:
        ref = reference_wall()
        print(f"reference mission (paper_fig3, seed 0): {ref['steps']} steps, wall {ref['wall']:.2f} s, "
              f"CPU {ref['cpu']:.2f} s, safe and complete: {ref['ok']}")
    try:
        plot(rows, a.png)
        print(f"figure: {a.png}")
    except ImportError:
        print("figure skipped (matplotlib not installed)")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
