"""Scale: the online runtime with L = 10, 100, 1000 (3000) UAVs (issue 9), far from any corridor.

    python benchmarks/scale.py [--sizes 10,100,1000] [--steps 40] [--png scale.png] [--profile]
                               [--big 3000 --big-steps 5] [--no-reference] [--json out.json]
                               [--relay-radius M] [--relay-max N]

For every L, a generated mission (``setsynth.generate.grid_scenario(L, round(√L), corridor=False)``:
a leader, levels about √L wide, the corridor 1000 m ahead; its relay radius spans the team unless
``--relay-radius`` is given, and its relay budget is the generator's, 8 ⌈√L / 8⌉ when above 16, unless
``--relay-max`` is given) flies ``--steps`` steps, once on the
**batched** path (``simulate(batched=True)``: every inbox merged in one vectorised pass, and every
agent's rows (C) before its step and its evidence and relay block after it in one pass each) and once
**agent by agent** (``batched=False``), each in its own process (so that the peak resident memory,
``ru_maxrss``, is that of this L and path alone). Measured in the same run:

* wall and CPU time per step and per UAV per step of the stepping loop (``simulate`` minus its
  set-up: loading the families, the assumption checks, building the agents — reported apart), and
  the split: agent steps, the batched inbox merge, the batched passes (``batch.Step.before`` and
  ``after``), message delivery (k-d tree), the ``/safety`` evidence, the metrics;
* the two paths' runs must be bit-identical (states, references, /safety, events): the benchmark
  compares them (a hash of each run, computed in each child);
* baselines on the same positions: the brute-force O(L²) delivery ``network.brute_force_pairs``
  against the k-d tree ``Network.pairs`` (timed on sampled steps; the pair sets must be equal);
* messages delivered per step (``Network.delivered``), the smallest pairwise distance (k-d tree, every
  logged step) against α_min, and the fallbacks by kind (``run.metrics``);
* the loop by part (``split`` in the JSON, ms per step, printed as a table): agent steps, merge,
  passes, the pair query (``Network.near_pairs``), ``send``, ``due``, ``messages``, the evidence
  (``Evidence.step``) and ``other`` — the loop's wall time minus those (the log, actions, events,
  dynamics, the end test) — taken between the loop's first and last progress call; apart, the
  final metrics (``metrics_s``) and writing the run file (``write_s``, not part of ``simulate``).

Also: the wall and CPU time of the reference mission (data/paper_fig3.yaml, seed 0) on both paths
(then the same split, from a second, instrumented run; in the JSON as rows with ``"mission":
"paper_fig3"``, the grid rows have ``"mission": "grid"``), and with ``--profile`` the cProfile top
hot spots of L = 1000 (5 steps, batched). The figure (log-log) needs matplotlib. The machine's
load is printed: other jobs inflate wall times, so compare CPU times when it is high.
"""
from __future__ import annotations

import argparse
import hashlib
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
PATHS = ("batched", "agent")


# ------------------------------------------------------------------ one (L, path), in its own process
class Timers:
    """Accumulated wall time of wrapped functions, by label."""

    def __init__(self):
        self.t: dict = {}

    def wrap(self, owner, name, *labels):
        f = getattr(owner, name)

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                dt = time.perf_counter() - t0
                for label in labels:
                    self.t[label] = self.t.get(label, 0.0) + dt
        setattr(owner, name, timed)


#: the parts of the stepping loop timed apart (``split`` in the JSON, ms per step); "other" is the
#: rest of the loop: the log (snapshot), actions, events, dynamics, the end test
PARTS = ("agents", "merge", "passes", "pairs", "send", "due", "messages", "evidence")


def instrument(tm, delivered=None):
    """Wrap the loop's parts (``simulate`` and what it calls) with timers ``tm``; ``delivered``: a
    list that collects ``Network.delivered`` after every ``due``."""
    from setsynth.runtime import agent, batch, network, safety, simulator
    tm.wrap(agent.Agent, "step", "agents")
    tm.wrap(batch, "merge_inboxes", "merge")
    tm.wrap(batch.Step, "before", "passes")
    tm.wrap(batch.Step, "after", "passes")
    tm.wrap(network.Network, "send", "network", "send")
    tm.wrap(network.Network, "messages", "network", "messages")
    tm.wrap(network.Network, "near_pairs", "network", "pairs")   # the k-d tree query (shared with /safety)
    due = network.Network.due

    def timed_due(self, t):
        t0 = time.perf_counter()
        out = due(self, t)
        dt = time.perf_counter() - t0
        tm.t["network"] = tm.t.get("network", 0.0) + dt
        tm.t["due"] = tm.t.get("due", 0.0) + dt
        if delivered is not None:
            delivered.append(self.delivered)
        return out
    network.Network.due = timed_due
    tm.wrap(safety.Evidence, "step", "evidence")
    tm.wrap(simulator, "compute_metrics", "metrics")


class LoopMarks:
    """A ``progress`` callback marking the stepping loop: the first call of step 0 and the last
    "step t/steps" call (wall, CPU and the timers' totals at both)."""

    def __init__(self, tm):
        self.tm = tm
        self.m: dict = {}

    def __call__(self, msg):
        if msg.startswith("step ") and "loop0" not in self.m:
            self.m["loop0"] = (time.perf_counter(), time.process_time(), dict(self.tm.t))
        if msg.startswith("step ") and "UAV" not in msg:
            self.m["loop1"] = (time.perf_counter(), time.process_time(), dict(self.tm.t))

    def split(self, steps: int) -> dict:
        """ms per step of every part inside the loop, and "other" (the loop's wall time minus them)."""
        (w0, _, a), (w1, _, b) = self.m["loop0"], self.m["loop1"]
        out = {k: 1e3 * (b.get(k, 0.0) - a.get(k, 0.0)) / steps for k in PARTS}
        out["other"] = 1e3 * (w1 - w0) / steps - sum(out.values())
        return out


def run_hash(run) -> str:
    h = hashlib.sha256()
    for a in (run.state, run.reference, run.input, run.safety):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr(run.events).encode())
    return h.hexdigest()[:16]


def one(L: int, steps: int, path: str, profile: bool, brute_samples: int, relay: float | None = None,
        relay_max: int | None = None) -> dict:
    from scipy.spatial import cKDTree

    import setsynth
    from setsynth.generate import grid_scenario
    from setsynth.runtime import network, simulator
    from setsynth.scenario import load_scenario
    width = max(1, round(math.sqrt(L)))
    with tempfile.TemporaryDirectory() as d:
        yml = Path(d) / f"grid{L}.yaml"
        yml.write_text(grid_scenario(L, width, corridor=False, steps=steps, relay_radius=relay,
                                       relay_max=relay_max))
        t0 = time.perf_counter()
        sc = load_scenario(yml)
        t_load = time.perf_counter() - t0
        fams = setsynth.build(sc, Path(d) / "f.h5", progress=None)
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        tm = Timers()
        delivered: list = []
        instrument(tm, delivered)
        marks = LoopMarks(tm)
        progress = marks
        prof = None
        if profile:
            import cProfile
            prof = cProfile.Profile()
            prof.enable()
        w0, c0 = time.perf_counter(), time.process_time()
        run = simulator.simulate(sc, fams.path, seed=0, steps=steps, progress=progress, batched=path == "batched")
        w1, c1 = time.perf_counter(), time.process_time()
        if prof is not None:
            prof.disable()
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        T = len(run.state) - 1
        t0 = time.perf_counter()
        run.write(Path(d) / "run.h5")              # the run file (gzip), not part of simulate
        t_write = time.perf_counter() - t0
        P = run.state[:, :, :sc.model.dim]
        dmin = min(float(cKDTree(p).query(p, k=2)[0][:, 1].min()) for p in P) if L > 1 else math.inf
        (lw0, lc0, _), (lw1, lc1, _) = marks.m["loop0"], marks.m["loop1"]
        out = {"L": L, "width": width, "path": path, "steps": T, "wall_total": w1 - w0, "cpu_total": c1 - c0,
               "setup": lw0 - w0, "wall": lw1 - lw0, "cpu": lc1 - lc0, "load_scenario": t_load,
               "timers": dict(tm.t), "split": marks.split(T), "metrics_s": tm.t.get("metrics", 0.0),
               "write_s": t_write, "mission": "grid",
               "delivered_per_step": float(np.mean(delivered[1:])) if len(delivered) > 1 else 0.0,
               "rss_before_mb": rss0 / 1024, "rss_peak_mb": rss1 / 1024, "min_distance": dmin,
               "alpha_min": sc.alpha_min, "safe": bool(run.metrics["safe"]), "hash": run_hash(run),
               "fallbacks": {k: int(run.metrics[k]) for k in
                             ("fallbacks_hold", "fallbacks_governor", "fallbacks_dmpc", "infeasible_solves")},
               "safety_rows": int(len(run.safety)), "spacing": float(run.protocol["spacing"])}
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
    if prof is not None:
        import io
        import pstats
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(15)
        out["profile"] = s.getvalue()
    return out


def reference(path: str) -> dict:
    """The reference mission on one path: wall and CPU of a plain run, then the split of the loop
    from a second, instrumented run (the timers' own cost stays out of the plain figures)."""
    import setsynth
    from setsynth.runtime import simulate
    fams = setsynth.build(ROOT / "data" / "paper_fig3.yaml", progress=None)
    w0, c0 = time.perf_counter(), time.process_time()
    run = simulate(fams.scenario, fams, seed=0, batched=path == "batched")
    out = {"path": path, "wall": time.perf_counter() - w0, "cpu": time.process_time() - c0,
           "steps": len(run.state) - 1, "ok": bool(run.ok), "hash": run_hash(run), "mission": "paper_fig3",
           "L": len(run.state[0])}
    tm = Timers()
    instrument(tm)
    marks = LoopMarks(tm)
    w0 = time.perf_counter()
    again = simulate(fams.scenario, fams, seed=0, batched=path == "batched", progress=marks)
    out["wall_instrumented"] = time.perf_counter() - w0
    out["split"] = marks.split(len(again.state) - 1)
    out["setup"] = marks.m["loop0"][0] - w0
    out["metrics_s"] = tm.t.get("metrics", 0.0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        run.write(Path(d) / "run.h5")
        out["write_s"] = time.perf_counter() - t0
    if run_hash(again) != out["hash"]:
        raise RuntimeError("the instrumented reference run differs from the plain one")
    return out


def split_table(rows) -> str:
    """The loop's parts, ms per step (JSON ``split``), then the metrics and the run file (s)."""
    hd = f"{'run':>18} {'path':>8} " + " ".join(f"{k:>8}" for k in PARTS + ("other",)) + \
        f" {'metrics s':>9} {'write s':>7}"
    out = [hd]
    for r in rows:
        name = f"L = {r['L']}" if r.get("mission") == "grid" else f"{r['mission']} (L={r['L']})"
        sp = r["split"]
        out.append(f"{name:>18} {r['path']:>8} " + " ".join(f"{sp[k]:>8.2f}" for k in PARTS + ("other",)) +
                   f" {r['metrics_s']:>9.3f} {r['write_s']:>7.3f}")
    return "\n".join(out)


# ------------------------------------------------------------------ the driver
def child(*args) -> dict:
    cmd = [sys.executable, __file__, "--one", json.dumps(args)]
    res = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1",
                                                                   "OPENBLAS_NUM_THREADS": "1"})
    if res.returncode != 0:
        raise RuntimeError(f"{args} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def table(rows) -> str:
    hd = (f"{'L':>5} {'w':>3} {'path':>8} {'steps':>5} {'ms/step':>9} {'ms/UAV/st':>9} {'cpu ms/UAV':>10} "
          f"{'setup s':>7} {'agents':>6} {'merge':>6} {'passes':>6} {'net':>5} {'evid':>5} {'deliv/step':>10} "
          f"{'kd ms':>6} {'brute ms':>8} {'peak MB':>7} {'min dist':>8}  fallbacks h/g/d")
    out = [hd]
    for r in rows:
        n, L = r["steps"], r["L"]
        tt = r["timers"]
        pct = {k: 100 * tt.get(k, 0.0) / r["wall"] for k in ("agents", "merge", "passes", "network", "evidence")}
        f = r["fallbacks"]
        out.append(f"{L:>5} {r['width']:>3} {r['path']:>8} {n:>5} {1e3 * r['wall'] / n:>9.1f} "
                   f"{1e3 * r['wall'] / n / L:>9.3f} {1e3 * r['cpu'] / n / L:>10.3f} {r['setup']:>7.1f} "
                   f"{pct['agents']:>5.0f}% {pct['merge']:>5.1f}% {pct['passes']:>5.1f}% {pct['network']:>4.1f}% "
                   f"{pct['evidence']:>4.1f}% "
                   f"{r['delivered_per_step']:>10.0f} {1e3 * r.get('pairs_kdtree', math.nan):>6.2f} "
                   f"{1e3 * r.get('pairs_brute', math.nan):>8.1f} {r['rss_peak_mb']:>7.0f} {r['min_distance']:>8.3f}  "
                   f"{f['fallbacks_hold']}/{f['fallbacks_governor']}/{f['fallbacks_dmpc']}")
    return "\n".join(out)


def plot(rows, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 3, figsize=(15, 6.2))
    for pth, ls in (("batched", "-"), ("agent", "--")):
        rr = [r for r in rows if r["path"] == pth]
        if not rr:
            continue
        L = np.array([r["L"] for r in rr], float)
        n = np.array([r["steps"] for r in rr], float)
        wall = np.array([r["wall"] for r in rr]) / n
        cpu = np.array([r["cpu"] for r in rr]) / n
        g = lambda k, rr=rr, n=n: np.array([r["timers"].get(k, 0.0) for r in rr]) / n   # noqa: E731
        ax[0].loglog(L, 1e3 * wall, "o" + ls, label=f"{pth}: step, wall")
        ax[0].loglog(L, 1e3 * g("agents"), "s" + ls, label=f"{pth}: agent steps")
        if pth == "batched":
            ax[0].loglog(L, 1e3 * g("merge"), "x" + ls, label="batched: inbox merge (all agents)")
            ax[0].loglog(L, 1e3 * g("passes"), "+" + ls, label="batched: rows, evidence, relay passes")
            ax[0].loglog(L, 1e3 * g("network"), "^" + ls, label="delivery, k-d tree")
            ax[0].loglog(L, 1e3 * g("evidence"), "d" + ls, label="/safety evidence")
            if all("pairs_brute" in r for r in rr):
                ax[0].loglog(L, 1e3 * np.array([r["pairs_brute"] for r in rr]), "v:", label="pair search, brute O(L²)")
        ax[1].loglog(L, 1e3 * wall / L, "o" + ls, label=f"{pth}: wall")
        ax[1].loglog(L, 1e3 * cpu / L, "s" + ls, label=f"{pth}: CPU")
        if pth == "batched":
            ax[1].loglog(L, 2e3 * cpu[0] / L[0] * np.ones_like(L), ":", color="grey", label="2× the L=10 CPU cost")
        ax[2].loglog(L, [max(r["delivered_per_step"], 1) for r in rr], "o" + ls, label=f"{pth}: deliveries / step")
        ax[2].loglog(L, [r["rss_peak_mb"] for r in rr], "s" + ls, label=f"{pth}: peak RSS (MB)")
    ax[0].axhline(50, color="grey", ls=":", label="aim: 50 ms/step at L=1000")
    ax[0].set(xlabel="UAVs L", ylabel="ms per step", title="time per step (stepping loop)")
    ax[1].set(xlabel="UAVs L", ylabel="ms per UAV per step", title="cost per UAV per step")
    ax[2].set(xlabel="UAVs L", title="deliveries and memory")
    for a in ax:                         # below the axes: the lines stay visible
        a.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,100,1000")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--big", type=int, default=0, help="also this L (e.g. 3000) with --big-steps steps")
    ap.add_argument("--big-steps", type=int, default=5)
    ap.add_argument("--png", default="scale.png")
    ap.add_argument("--profile", action="store_true", help="cProfile of L = 1000, 5 steps, batched")
    ap.add_argument("--no-reference", action="store_true")
    ap.add_argument("--json", default=None, help="also write the raw measurements here")
    ap.add_argument("--relay-radius", type=float, default=None,
                    help="the grid missions' relay radius (m; default: the generator's, spanning the team)")
    ap.add_argument("--relay-max", type=int, default=None,
                    help="the grid missions' relay budget (entries per message; default: the generator's)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one is not None:
        args = json.loads(a.one)
        print(json.dumps(reference(args[1]) if args[0] == "reference" else one(*args)))
        return
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores", flush=True)
    sizes = [(int(s), a.steps) for s in a.sizes.split(",")] + ([(a.big, a.big_steps)] if a.big else [])
    rows = []
    for L, n in sizes:
        for pth in PATHS:
            print(f"L = {L}, {pth}, {n} steps ...", file=sys.stderr, flush=True)
            rows.append(child(L, n, pth, False, 3 if L <= 1000 else 1, a.relay_radius, a.relay_max))
    print(table(rows))
    for L, _ in sizes:
        b, g = (next(r for r in rows if r["L"] == L and r["path"] == p) for p in PATHS)
        print(f"L={L}: batched == agent-by-agent (states, references, inputs, /safety, events): "
              f"{b['hash'] == g['hash']}; speed-up of the loop {g['wall'] / b['wall']:.2f}x wall, "
              f"{g['cpu'] / b['cpu']:.2f}x CPU; set-up {b['setup']:.1f} s (load {b['load_scenario']:.2f} s); "
              f"min distance {b['min_distance']:.3f} >= alpha_min {b['alpha_min']}: "
              f"{b['min_distance'] >= b['alpha_min']}; /safety rows {b['safety_rows']}; "
              f"k-d pairs == brute-force pairs: {b.get('pairs_equal')}")
    base = next(r for r in rows if r["path"] == "batched")
    for r in rows:
        if r["path"] == "batched" and r is not base:
            print(f"per-UAV CPU cost, batched, L={r['L']} / L={base['L']}: "
                  f"{(r['cpu'] / r['steps'] / r['L']) / (base['cpu'] / base['steps'] / base['L']):.2f}x")
    if a.profile:
        p = child(1000, 5, "batched", True, 0, a.relay_radius, a.relay_max)
        print("\ncProfile, L = 1000, 5 steps, batched (sorted by own time):\n" + p["profile"])
    refs = []
    if not a.no_reference:
        for pth in PATHS:
            ref = child("reference", pth)
            refs.append(ref)
            print(f"reference mission (paper_fig3, seed 0), {pth}: {ref['steps']} steps, wall {ref['wall']:.2f} s, "
                  f"CPU {ref['cpu']:.2f} s, safe and complete: {ref['ok']}, run hash {ref['hash']}")
    print("\nthe stepping loop by part, ms per step (the reference: a second, instrumented run; "
          "other = the loop's wall time minus the parts):\n" + split_table(rows + refs))
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    try:
        plot(rows, a.png)
        print(f"figure: {a.png}")
    except ImportError:
        print("figure skipped (matplotlib not installed)")
    if a.json:
        Path(a.json).write_text(json.dumps(rows + refs, indent=1))


if __name__ == "__main__":
    main()
