"""Campaigns (`setsynth campaign`; installed as ``setsynth.campaign``): many missions over spawned
seeds, on Dask or a local process pool.

* Seeds: ``numpy.random.SeedSequence(S).spawn(N)``; run i uses the 32-bit integer
  ``spawn[i].generate_state(1)[0]``, stored in the table, so ``setsynth run --seed <it>`` (with the
  same --disturbance/--drop/--delay) replays it exactly.
* Engine: ``dask.distributed`` (the ``campaign`` extra) — an embedded ``LocalCluster`` with K
  single-threaded worker processes (BLAS capped to one thread), or an existing cluster at
  ``--scheduler``; without Dask, a ``ProcessPoolExecutor``. Runs go in batches; each worker loads
  the families once (cached per process).
* Crash safety: every finished batch is appended to a journal (``<out>.journal.jsonl``, flushed
  and fsynced) and the HDF5 file is rewritten from it atomically (temporary file, rename), so a
  killed campaign — SIGKILL included — leaves a readable file; ``--resume`` runs only the missing
  indices.

The package sits above both halves: it uses the offline engine (scenario, store) and the runtime
(simulator); neither of them imports it.
"""
from .core import (
    COLUMNS,
    Options,
    plot_campaign,
    read_journal,
    run_batch,
    run_campaign,
    spawn_seeds,
    summarize,
    write_campaign,
)

__all__ = ["COLUMNS", "Options", "plot_campaign", "read_journal", "run_batch", "run_campaign", "spawn_seeds",
           "summarize", "write_campaign"]
