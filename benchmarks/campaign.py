"""Campaign throughput: runs per second on 1 and 2 workers, and the scaling efficiency.

    python benchmarks/campaign.py [--runs 16] [--engine dask|pool]

Both configurations run the same spawned seeds of the reference scenario in the same process;
efficiency = (runs/s with 2 workers) / (2 × runs/s with 1 worker). Start-up (cluster or pool) is
included, as a user sees it.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import setsynth
from setsynth.campaign import run_campaign

SC = Path(__file__).resolve().parents[1] / "data" / "paper_fig3.yaml"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--engine", default="dask")
    a = ap.parse_args()
    fams = setsynth.build(SC, progress=None)
    rate = {}
    with tempfile.TemporaryDirectory() as d:
        for w in (1, 2):
            t = time.perf_counter()
            s = run_campaign(SC, fams.path, Path(d) / f"c{w}.h5", runs=a.runs, seed=1, workers=w, engine=a.engine)
            dt = time.perf_counter() - t
            rate[w] = a.runs / dt
            print(f"{a.engine}, {w} worker(s): {a.runs} runs in {dt:.1f} s = {rate[w]:.2f} runs/s "
                  f"(success {100 * s['success_rate']:.0f}%)", flush=True)
    print(f"scaling efficiency 1 -> 2 workers: {rate[2] / (2 * rate[1]):.2f}")


if __name__ == "__main__":
    main()
