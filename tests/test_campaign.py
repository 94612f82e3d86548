"""Campaigns: engines (process pool, embedded Dask cluster, a separately started scheduler),
seed replay, crash safety (SIGKILL) and resume."""
import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import DATA
from setsynth.campaign import read_journal, run_campaign, spawn_seeds

SC = DATA / "paper_fig3.yaml"


def runs_table(path):
    with h5py.File(path, "r") as f:
        return {k: f["runs"][k][()] for k in f["runs"]}, dict(f["summary"].attrs), dict(f.attrs)


def test_pool_campaign_and_replay(reference, tmp_path):
    out = tmp_path / "c.h5"
    s = run_campaign(SC, reference.path, out, runs=3, seed=11, workers=2, engine="pool", steps=900)
    t, summary, attrs = runs_table(out)
    assert summary["runs_done"] == 3 and s["success_rate"] == 1.0
    assert attrs["schema"] == "setsynth.campaign" and attrs["runs_requested"] == 3
    assert list(t["seed"]) == spawn_seeds(11, 3)
    assert np.all(t["min_pairwise_distance"] >= reference.scenario.alpha_min)
    # any run replays from its stored seed
    from setsynth.runtime import simulate
    r = simulate(reference.scenario, reference, seed=int(t["seed"][1]), steps=900)
    assert r.metrics["min_pairwise_distance"] == t["min_pairwise_distance"][1]
    assert r.metrics["mission_time"] == t["mission_time"][1]


@pytest.mark.slow
def test_dask_local_cluster_with_faults(reference, tmp_path):
    pytest.importorskip("dask.distributed")
    out = tmp_path / "d.h5"
    run_campaign(SC, reference.path, out, runs=4, seed=3, workers=2, engine="dask", drop=0.1,
                     disturbance="vertex", steps=500)
    t, summary, attrs = runs_table(out)
    assert summary["runs_done"] == 4 and attrs["drop"] == 0.1 and attrs["disturbance"] == "vertex"
    assert len(set(t["index"])) == 4


def test_dask_external_scheduler(reference, tmp_path):
    pytest.importorskip("dask.distributed")
    sf = tmp_path / "sched.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    sched = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                              "--port", "0", "--no-dashboard", "--scheduler-file", str(sf)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True)
    worker = None
    try:
        for _ in range(100):
            if sf.exists() and sf.stat().st_size:
                break
            time.sleep(0.2)
        address = json.loads(sf.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                                   "--no-dashboard", "--host", "127.0.0.1"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                  start_new_session=True)
        out = tmp_path / "e.h5"
        s = run_campaign(SC, reference.path, out, runs=2, seed=5, scheduler=address, engine="dask", steps=500)
        assert s["runs_done"] == 2
    finally:
        for p in (worker, sched):
            if p is not None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def _runs_in_file(path) -> int:
    try:
        with h5py.File(path, "r") as f:
            return int(f["summary"].attrs["runs_done"])
    except (OSError, KeyError):       # not written yet
        return 0


@pytest.mark.slow
def test_sigkill_then_resume(reference, tmp_path):
    """SIGKILL once the file holds a finished run: the file stays readable and agrees with the
    journal, and --resume runs exactly the missing indices."""
    out = tmp_path / "k.h5"
    journal = out.with_name(out.name + ".journal.jsonl")
    cmd = [sys.executable, "-m", "setsynth.cli.main", "campaign", str(SC), "--runs", "10", "--workers", "1",
           "--engine", "pool", "--steps", "500", "-o", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        # no time limit but a safeguard: the first run lands after the build, however busy the machine
        for _ in range(20000):
            if _runs_in_file(out) >= 1 or p.poll() is not None:
                break
            time.sleep(0.05)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    done = read_journal(journal)
    assert 1 <= len(done) < 10, len(done)
    t, summary, _ = runs_table(out)                  # readable after SIGKILL
    # the file is rewritten after each journal append, so it holds the journal's runs or lags by a batch
    assert 1 <= summary["runs_done"] <= len(done)
    assert set(t["index"]) <= set(done)
    assert all(done[int(i)]["seed"] == s for i, s in zip(t["index"], t["seed"]))
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    t, summary, _ = runs_table(out)
    assert summary["runs_done"] == 10 and sorted(t["index"]) == list(range(10))
    assert list(t["seed"]) == spawn_seeds(0, 10)
    rows = [json.loads(line) for line in journal.read_text().splitlines()[1:]]
    assert sorted(r["index"] for r in rows) == list(range(10))     # no run done twice
