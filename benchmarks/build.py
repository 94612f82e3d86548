"""Per-stage time of the reference build (terminal set, families, ellipsoids, certificates, file).

    python benchmarks/build.py [--repeat 3] [--scenario data/paper_fig3.yaml]

Baseline in the same run: the cache hit of the same scenario (what a second `setsynth build` costs).
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from setsynth.pipeline import build

DATA = Path(__file__).resolve().parents[1] / "data"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--scenario", default=str(DATA / "paper_fig3.yaml"))
    a = ap.parse_args()
    stages = {}
    totals, hits = [], []
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "f.h5"
        for _ in range(a.repeat):
            t = time.perf_counter()
            fams = build(a.scenario, out, force=True, progress=None)
            totals.append(time.perf_counter() - t)
            for name, cf in fams.corridors.items():
                for k, v in cf.timings.items():
                    stages.setdefault((name, k), []).append(v)
            t = time.perf_counter()
            assert build(a.scenario, out, progress=None).cache_hit
            hits.append(time.perf_counter() - t)
    print(f"{a.scenario}: {a.repeat} builds (median of each stage, seconds)")
    for (name, k), v in stages.items():
        print(f"  {name:4s} {k:13s} {statistics.median(v):7.3f}")
    print(f"  whole build (incl. HDF5 write, volumes): median {statistics.median(totals):.2f} s, "
          f"min {min(totals):.2f} s")
    print(f"  cache hit (baseline)                   : median {statistics.median(hits):.3f} s")


if __name__ == "__main__":
    main()
