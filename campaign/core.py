"""Campaign engine; the public names are re-exported by :mod:`setsynth.campaign`."""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from setsynth import __version__

COLUMNS = ("index", "seed", "exit_status", "min_pairwise_distance", "max_constraint_violation",
           "obstacle_penetration", "fallbacks", "infeasible_solves", "mission_time", "solve_time_p99",
           "safe", "complete", "fallbacks_hold", "fallbacks_governor", "fallbacks_dmpc", "safety_bound_min",
           "safety_bound_slack_min")
_INT_COLUMNS = ("index", "seed", "exit_status", "fallbacks", "infeasible_solves", "safe", "complete",
                "fallbacks_hold", "fallbacks_governor", "fallbacks_dmpc")
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


@dataclass(frozen=True)
class Options:
    scenario: str
    families: str
    disturbance: str = "uniform"
    drop: float = 0.0
    delay: int = 0
    steps: int | None = None


def spawn_seeds(seed: int, n: int) -> list[int]:
    return [int(s.generate_state(1, dtype=np.uint32)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


_CACHE: dict = {}


def run_batch(opts: Options, items) -> list[dict]:
    """Run ``items`` = [(index, seed)] in this process; the scenario is parsed once per process."""
    from setsynth.runtime.simulator import simulate
    from setsynth.scenario import load_scenario
    if opts.scenario not in _CACHE:
        _CACHE[opts.scenario] = load_scenario(opts.scenario)
    sc = _CACHE[opts.scenario]
    out = []
    for index, seed in items:
        r = simulate(sc, opts.families, seed=seed, steps=opts.steps, disturbance=opts.disturbance,
                     drop=opts.drop, delay=opts.delay)
        m = r.metrics
        out.append({"index": int(index), "seed": int(seed), "exit_status": 0 if r.ok else 1,
                    "min_pairwise_distance": m["min_pairwise_distance"],
                    "max_constraint_violation": max(m["max_input_violation"], m["max_state_violation"]),
                    "obstacle_penetration": m["obstacle_penetration"], "fallbacks": int(m["fallbacks"]),
                    "infeasible_solves": int(m["infeasible_solves"]), "mission_time": m["mission_time"],
                    "solve_time_p99": m["solve_time_p99"], "safe": bool(m["safe"]),
                    "complete": bool(m["complete"]), "fallbacks_hold": int(m["fallbacks_hold"]),
                    "fallbacks_governor": int(m["fallbacks_governor"]), "fallbacks_dmpc": int(m["fallbacks_dmpc"]),
                    "safety_bound_min": float(m["safety_bound_min"]),
                    "safety_bound_slack_min": float(m["safety_bound_slack_min"])})
    return out


def _init_worker():
    for v in _THREAD_VARS:
        os.environ[v] = "1"
    try:
        from threadpoolctl import threadpool_limits
        threadpool_limits(1)
    except ImportError:
        pass


# ------------------------------------------------------------------ journal and file
def read_journal(path: Path) -> dict:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
                done[int(row["index"])] = row
            except (ValueError, KeyError, TypeError):
                continue          # a line cut short by a kill
    return done


def write_campaign(path: Path, rows: dict, meta: dict, alpha_min: float) -> dict:
    from setsynth.store import atomic_h5
    ordered = [rows[k] for k in sorted(rows)]
    summary = summarize(ordered, alpha_min)

    def writer(f):
        f.attrs.update({"schema": "setsynth.campaign", "schema_version": 1, "setsynth_version": __version__,
                        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **meta})
        g = f.create_group("runs")
        for c in COLUMNS:
            # rows of an older journal lack the newer columns: NaN (or -1) there
            g.create_dataset(c, data=np.array([r.get(c, -1 if c in _INT_COLUMNS else np.nan) for r in ordered],
                                              dtype=np.int64 if c in _INT_COLUMNS else float))
        g.attrs["description"] = "one entry per finished run, sorted by index; replay with run --seed"
        s = f.create_group("summary")
        s.attrs.update(summary)

    atomic_h5(path, writer)
    return summary


def summarize(rows: list, alpha_min: float) -> dict:
    if not rows:
        return {"success_rate": 0.0, "worst_min_pairwise_distance": float("nan"), "worst_seed": -1,
                "mission_time_p50": float("nan"), "mission_time_p95": float("nan"), "runs_done": 0,
                "unsafe_runs": 0}
    d = np.array([r["min_pairwise_distance"] for r in rows])
    t = np.array([r["mission_time"] for r in rows])
    w = int(np.argmin(d))
    return {"success_rate": float(np.mean([r["exit_status"] == 0 for r in rows])),
            "worst_min_pairwise_distance": float(d[w]), "worst_seed": int(rows[w]["seed"]),
            "mission_time_p50": float(np.percentile(t, 50)), "mission_time_p95": float(np.percentile(t, 95)),
            "runs_done": len(rows), "unsafe_runs": int(sum(not r.get("safe", r["min_pairwise_distance"] >= alpha_min)
                                                          for r in rows)),
            "complete_rate": float(np.mean([bool(r.get("complete", r["exit_status"] == 0)) for r in rows])),
            "fallbacks_hold_mean": float(np.mean([r.get("fallbacks_hold", np.nan) for r in rows])),
            "fallbacks_governor_mean": float(np.mean([r.get("fallbacks_governor", np.nan) for r in rows])),
            "fallbacks_dmpc_mean": float(np.mean([r.get("fallbacks_dmpc", np.nan) for r in rows])),
            "safety_bound_min": float(np.min([r.get("safety_bound_min", np.nan) for r in rows])),
            "alpha_min": alpha_min}


def plot_campaign(rows: list, alpha_min: float, path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].hist([r["min_pairwise_distance"] for r in rows], bins=30, color="tab:blue")
    ax[0].axvline(alpha_min, color="r", ls="--", label=r"$\alpha_{min}$")
    ax[0].set_xlabel("minimum pairwise distance of a run [m]")
    ax[0].legend()
    ax[1].hist([r["mission_time"] for r in rows], bins=30, color="tab:green")
    ax[1].set_xlabel("mission time [s]")
    for a in ax:
        a.set_ylabel("runs")
    fig.suptitle(f"{len(rows)} runs")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ------------------------------------------------------------------ engine
def _batches(items, size):
    for i in range(0, len(items), size):
        yield items[i:i + size]


def run_campaign(scenario_path, families_path, out, *, runs: int, seed: int = 0, workers: int = 2,
                 scheduler: str | None = None, disturbance: str = "uniform", drop: float = 0.0, delay: int = 0,
                 resume: bool = False, steps: int | None = None, batch: int | None = None, engine: str = "auto",
                 progress=None) -> dict:
    """Run (or finish, with ``resume``) a campaign; return the summary."""
    from setsynth.scenario import load_scenario
    sc = load_scenario(scenario_path)
    out = Path(out)
    journal = out.with_name(out.name + ".journal.jsonl")
    fam_sha = __import__("hashlib").sha256(Path(families_path).read_bytes()).hexdigest()
    meta = {"scenario_sha256": sc.sha256(), "families_sha256": fam_sha, "seed": seed, "runs_requested": runs,
            "disturbance": disturbance, "drop": drop, "delay": delay}
    done = read_journal(journal) if resume else {}
    if resume and journal.exists():
        head = json.loads(journal.read_text().splitlines()[0]) if journal.read_text() else {}
        if head.get("meta") and any(head["meta"].get(k) != meta[k] for k in ("scenario_sha256", "seed", "disturbance",
                                                                               "drop", "delay")):
            from setsynth.errors import ScenarioError
            raise ScenarioError("--resume: the journal belongs to a campaign with other settings", file=str(journal))
    if not resume:
        journal.unlink(missing_ok=True)
    if not journal.exists():
        journal.write_text(json.dumps({"meta": meta}) + "\n")
    seeds = spawn_seeds(seed, runs)
    todo = [(i, s) for i, s in enumerate(seeds) if i not in done]
    opts = Options(str(Path(scenario_path).resolve()), str(Path(families_path).resolve()), disturbance, drop, delay,
                   steps)
    size = batch or max(1, min(8, len(todo) // (4 * max(workers, 1)) or 1))
    summary = write_campaign(out, done, meta, sc.alpha_min)
    total = len(seeds)

    def land(rows):
        with open(journal, "a") as fh:
            for r in rows:
                fh.write(json.dumps(r) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        for r in rows:
            done[r["index"]] = r
        s = write_campaign(out, done, meta, sc.alpha_min)
        if progress:
            progress(len(done), total, s)
        return s

    if todo:
        use_dask = engine == "dask" or (engine == "auto" and _has_dask())
        if use_dask:
            summary = _dask(opts, todo, size, workers, scheduler, land)
        else:
            if scheduler:
                raise RuntimeError("--scheduler needs Dask (pip install 'setsynth[campaign]')")
            summary = _pool(opts, todo, size, workers, land)
    return summary


def _has_dask() -> bool:
    try:
        import dask.distributed  # noqa: F401
        return True
    except ImportError:
        return False


def _pool(opts, todo, size, workers, land):
    from concurrent.futures import ProcessPoolExecutor, as_completed
    s = None
    with ProcessPoolExecutor(max_workers=workers, initializer=_init_worker) as ex:
        futs = [ex.submit(run_batch, opts, b) for b in _batches(todo, size)]
        for f in as_completed(futs):
            s = land(f.result())
    return s


def _dask(opts, todo, size, workers, scheduler, land):
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="20s")
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, env={v: "1" for v in _THREAD_VARS})
        client = Client(cluster)
    s = None
    try:
        client.run(_init_worker)
        futs = [client.submit(run_batch, opts, b, pure=False) for b in _batches(todo, size)]
        for f in as_completed(futs):
            s = land(f.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return s
