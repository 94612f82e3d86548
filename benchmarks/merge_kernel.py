"""The batched inbox merge, compiled (runtime/kernels_merge.py, numba) against numpy, per step.

    python benchmarks/merge_kernel.py [--sizes 10,30,100,300,1000] [--steps 20] [--reference] [--json out.json]

For every L, the grid mission of benchmarks/scale.py (``grid_scenario(L, round(√L), corridor=False)``)
flies ``--steps`` batched steps twice, each in its own process: every merge on numpy
(``kernels_merge.MIN_DELIVERIES`` set above any step) and every merge compiled (set to 0). Both
runs must give the same run (the hash of scale.py); the merge's wall and CPU time are taken per
call, with the step's number of deliveries. Reported: deliveries per step, the mean merge time per
step on each path over the steps after the first compiled call (the first one also loads the
compiled functions), that first call, and apart, in a fresh process, the one-time costs of the
compiled path: ``import numba`` and loading the four functions from numba's disk cache (a first
run on a machine also compiles them: several seconds, once). ``--reference``: also the reference
mission (data/paper_fig3.yaml, seed 0, 5 UAVs; row L = 0) on both paths, with the whole run's wall
and CPU time (the compiled one includes the one-time costs). The machine's load is printed:
compare CPU times when it is high.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def one(L: int, steps: int, path: str) -> dict:
    """L > 0: the grid mission; L = 0: the reference mission (data/paper_fig3.yaml, seed 0, to its end)."""
    from scale import ROOT, run_hash

    import setsynth
    from setsynth.generate import grid_scenario
    from setsynth.runtime import batch, kernels, kernels_merge, simulator
    from setsynth.scenario import load_scenario
    kernels_merge.MIN_DELIVERIES = 0 if path == "numba" else 1 << 62
    calls = []
    f = batch.merge_inboxes

    def timed(store, knows, R, *a, **k):
        w, c = time.perf_counter(), time.process_time()
        f(store, knows, R, *a, **k)
        calls.append((len(R), time.perf_counter() - w, time.process_time() - c))
    batch.merge_inboxes = timed
    if L == 0:
        fams = setsynth.build(ROOT / "data" / "paper_fig3.yaml", progress=None)
        w, c = time.perf_counter(), time.process_time()
        run = simulator.simulate(fams.scenario, fams, seed=0, batched=True)
        return {"L": 0, "path": path, "calls": calls, "hash": run_hash(run), "kernels": kernels.path(),
                "run_wall": time.perf_counter() - w, "run_cpu": time.process_time() - c}
    with tempfile.TemporaryDirectory() as d:
        yml = Path(d) / f"grid{L}.yaml"
        yml.write_text(grid_scenario(L, max(1, round(math.sqrt(L))), corridor=False, steps=steps))
        sc = load_scenario(yml)
        fams = setsynth.build(sc, Path(d) / "f.h5", progress=None)
        run = simulator.simulate(sc, fams.path, seed=0, steps=steps, batched=True)
    return {"L": L, "path": path, "calls": calls, "hash": run_hash(run), "kernels": kernels.path()}


def _other(x):
    return x + 1


def load_costs() -> dict:
    """import numba; the first call of another compiled function (numba's own start: the first
    kernel of a process pays it, whichever it is); then the first call of each merge kernel
    (loaded from the disk cache) on tiny data with the argument types of a run (a type not in the
    cache would be compiled: counted as misses). CPU times."""
    import numpy as np

    from setsynth.runtime import kernels
    other = kernels.kernel(_other)
    t0 = time.process_time()
    import numba  # noqa: F401
    ta = time.process_time()
    other(1)
    t1 = time.process_time()
    from setsynth.runtime import kernels_merge as km
    i1 = np.zeros(1, np.int64)
    first, inv = km.message_index(i1, i1, 1)
    B = np.zeros((1, 9))
    B[0, 0] = -1.0
    p = np.full((1, 2), -1, np.int32)
    tab = (np.zeros((1, 1, 2)), np.zeros((1, 1), np.int64), np.zeros((1, 1), np.int32), np.zeros((1, 1, 2)),
           np.zeros((1, 1)), np.zeros((1, 1), np.int32))
    D, _ = km.scan(i1, i1, inv, np.array([0, 1], np.int64), B, np.zeros(1, np.int64), p, p, *tab)
    km.apply(D, B, p, *tab, p)
    z = np.zeros((1, 1), np.int32)
    km.latest(i1, i1, i1, inv, i1, np.zeros((1, 2), np.int32), z, z.copy(), np.zeros(1, np.int64))
    t2 = time.process_time()
    ks = (km.message_index, km.scan, km.apply, km.latest)
    return {"import_numba_s": ta - t0, "first_kernel_s": t1 - ta, "load_kernels_s": t2 - t1,
            "cache_misses": sum(sum(k._c.stats.cache_misses.values()) for k in ks)}


def child(*args):
    res = subprocess.run([sys.executable, __file__, "--one", json.dumps(args)], capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
    if res.returncode != 0:
        raise RuntimeError(f"{args} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,30,100,300,1000")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--reference", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    ap.add_argument("--load", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.one:
        print(json.dumps(one(*json.loads(a.one))))
        return 0
    if a.load:
        print(json.dumps(load_costs()))
        return 0
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    child_load = subprocess.run([sys.executable, __file__, "--load"], capture_output=True, text=True, check=True)
    child_load = subprocess.run([sys.executable, __file__, "--load"], capture_output=True, text=True, check=True)
    load = json.loads(child_load.stdout.strip().splitlines()[-1])     # (the second: the cache written)
    rows = []
    print(f"{'L':>5} {'deliv/step':>10} {'numpy ms':>9} {'cpu':>6} {'numba ms':>9} {'cpu':>6} {'first ms':>9} "
          f"{'speed-up cpu':>12} same run")
    for L in [int(x) for x in a.sizes.split(",") if x] + ([0] if a.reference else []):
        r = {p: child(L, a.steps, p) for p in ("numpy", "numba")}
        cn, cc = r["numpy"]["calls"], r["numba"]["calls"]
        k0 = next((i for i, c in enumerate(cc) if c[0] > 0), len(cc))      # the first call with deliveries
        rest = range(k0 + 1, len(cc))
        n = max(len(rest), 1)
        mean = {p: (1e3 * sum(c[i][1] for i in rest) / n, 1e3 * sum(c[i][2] for i in rest) / n)
                for p, c in (("numpy", cn), ("numba", cc))}
        row = {"L": L, "deliveries_per_step": sum(c[0] for c in cn) / max(len(cn), 1),
               "numpy_ms": mean["numpy"][0], "numpy_cpu_ms": mean["numpy"][1],
               "numba_ms": mean["numba"][0], "numba_cpu_ms": mean["numba"][1],
               "numba_first_ms": 1e3 * cc[k0][1] if k0 < len(cc) else 0.0,
               "same_run": r["numpy"]["hash"] == r["numba"]["hash"], "hash": r["numpy"]["hash"],
               "kernels": [r["numpy"]["kernels"], r["numba"]["kernels"]]}
        if L == 0:
            row.update({f"run_{k}_{p}": r[p][f"run_{k}"] for k in ("wall", "cpu") for p in ("numpy", "numba")})
        rows.append(row)
        print(f"{L:>5} {row['deliveries_per_step']:>10.0f} {row['numpy_ms']:>9.3f} {row['numpy_cpu_ms']:>6.2f} "
              f"{row['numba_ms']:>9.3f} {row['numba_cpu_ms']:>6.2f} {row['numba_first_ms']:>9.1f} "
              f"{row['numpy_cpu_ms'] / max(row['numba_cpu_ms'], 1e-9):>11.1f}x {row['same_run']}")
        if L == 0:
            print(f"      (L = 0: the reference mission, {len(cn)} steps; the whole run: numpy "
                  f"{row['run_wall_numpy']:.3f} s "
                  f"wall, {row['run_cpu_numpy']:.3f} s CPU; compiled {row['run_wall_numba']:.3f} s wall, "
                  f"{row['run_cpu_numba']:.3f} s CPU)")
    print(f"one-time, compiled path (fresh process, CPU): import numba {load['import_numba_s']:.3f} s, the first "
          f"compiled call (numba's start) {load['first_kernel_s']:.3f} s, then the four merge kernels loaded "
          f"from the cache {load['load_kernels_s']:.3f} s (cache misses: {load['cache_misses']})")
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"rows": rows, "load": load}, indent=1))
    return 0 if all(r["same_run"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
