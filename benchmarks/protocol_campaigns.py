"""The coordination protocol's campaign matrix (issue 8): delay × drop × disturbance on the reference.

For each delay K the scenario is copied with ``communication: {max_delay: K}`` (the formation is
sized for the delay; safety does not depend on it), and ``setsynth campaign`` runs N missions with
spawned seeds. Prints a markdown table: unsafe runs, completion rate, mission time p50/p95,
fallbacks by kind (mean per run), the smallest certified bound, wall time.

    python benchmarks/protocol_campaigns.py --runs 200 --delays 0 1 2 3 --drops 0 0.1 0.3 \
        --disturbances uniform vertex [--worst-runs 200] [--workers 2]
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def scenario_for(delay: int, out: Path) -> Path:
    text = (ROOT / "data" / "paper_fig3.yaml").read_text()
    p = out / f"paper_fig3_maxdelay{delay}.yaml"
    p.write_text(text.rstrip() + f"\ncommunication: {{max_delay: {delay}}}\n")
    return p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--delays", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--drops", type=float, nargs="+", default=[0.0, 0.1, 0.3])
    ap.add_argument("--disturbances", nargs="+", default=["uniform", "vertex"])
    ap.add_argument("--worst-runs", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="out/protocol_campaigns")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    import setsynth
    from setsynth.campaign import run_campaign
    from setsynth.scenario import load_scenario
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    fams = setsynth.build(load_scenario(ROOT / "data" / "paper_fig3.yaml"))
    cases = [(k, p, dist, a.runs) for dist in a.disturbances for k in a.delays for p in a.drops]
    if a.worst_runs:
        cases.append((0, 0.0, "worst", a.worst_runs))
    print("| disturbance | delay | drop | runs | unsafe | complete | mission time p50 / p95 (s) | "
          "fallbacks hold / governor / dmpc (mean) | min certified bound (m) | min distance (m) | wall (s) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for k, p, dist, n in cases:
        sc_path = scenario_for(k, out)
        f = out / f"c_{dist}_d{k}_p{p}.h5"
        t0 = time.time()
        s = run_campaign(str(sc_path), str(fams.path), f, runs=n, seed=a.seed, workers=a.workers,
                         disturbance=dist, drop=p, delay=k, engine="pool")
        dt = time.time() - t0
        import h5py
        with h5py.File(f, "r") as h:
            r = {c: h[f"runs/{c}"][()] for c in h["runs"]}
        unsafe = int(np.sum(r["safe"] == 0))
        print(f"| {dist} | {k} | {p} | {len(r['seed'])} | {unsafe} | {100 * np.mean(r['complete'] == 1):.1f} % | "
              f"{np.percentile(r['mission_time'], 50):.1f} / {np.percentile(r['mission_time'], 95):.1f} | "
              f"{np.mean(r['fallbacks_hold']):.0f} / {np.mean(r['fallbacks_governor']):.0f} / "
              f"{np.mean(r['fallbacks_dmpc']):.0f} | {np.min(r['safety_bound_min']):.3f} | "
              f"{np.min(r['min_pairwise_distance']):.3f} | {dt:.0f} |", flush=True)
        del s


if __name__ == "__main__":
    main()
