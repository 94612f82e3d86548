"""Run files (CONTRACT.md, "Run file"), written atomically."""
from __future__ import annotations

import json
from datetime import datetime, timezone

import numpy as np

from .simulator import MODES

SCHEMA = "setsynth.run"


def write_run(path, run) -> None:
    from setsynth import __version__
    from setsynth.store import atomic_h5
    sc = run.scenario

    def writer(f):
        f.attrs.update({"schema": SCHEMA, "schema_version": 1, "scenario_sha256": sc.sha256(),
                        "families_sha256": run.families_sha256, "seed": run.seed, "setsynth_version": __version__,
                        "created": datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
                        "scenario_name": sc.name, "disturbance": getattr(run, "disturbance", "uniform")})
        f.create_dataset("scenario", data=sc.canonical_yaml())
        f.create_dataset("time", data=run.time).attrs["units"] = "s"
        g = f.create_group("uav")
        g.attrs["ids"] = np.array(sorted(sc.team.start))
        gz = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
        g.create_dataset("state", data=run.state, **gz).attrs.update(
            {"units": "m, m, m/s, m/s", "description": "row k is UAV k+1: [p_x, p_y, v_x, v_y]"})
        g.create_dataset("input", data=run.input, **gz).attrs.update({"units": "m/s^2"})
        g.create_dataset("mode", data=run.mode, **gz).attrs["labels"] = json.dumps({str(v): k for k, v in MODES.items()})
        g.create_dataset("set_index", data=run.set_index, **gz).attrs["description"] = "j(t), -1 outside the platoon"
        g.create_dataset("level", data=run.level, **gz).attrs["description"] = "grid level, 0 in the platoon"
        g.create_dataset("chain_position", data=run.chain, **gz).attrs["description"] = "0 outside the platoon"
        g.create_dataset("corridor", data=run.corridor, **gz).attrs["description"] = \
            "index of the corridor approached or crossed, -1 otherwise"
        g.create_dataset("solve_time", data=run.solve_times, **gz).attrs["units"] = "s"
        ev = np.array([(t, u, k.encode(), c.encode()) for t, u, k, c in run.events],
                      dtype=[("t", "f8"), ("uav", "i4"), ("kind", "S16"), ("corridor", "S32")])
        f.create_dataset("events", data=ev)
        mg = f.create_group("metrics")
        mg.attrs.update({k: v for k, v in run.metrics.items()})
        mg.attrs["description"] = "recomputed from /uav/state and /uav/input (setsynth.runtime.metrics)"

    atomic_h5(path, writer)


def read_run(path) -> dict:
    """The arrays and metrics of a run file, as a dict (for inspection and tests)."""
    from setsynth.errors import StoreError
    from setsynth.store import open_h5
    with open_h5(path) as f:
        if f.attrs.get("schema") != SCHEMA:
            raise StoreError(f"{path}: @schema is {f.attrs.get('schema')!r}: not a setsynth run file")
        try:
            out = {k: f[f"uav/{k}"][()] for k in ("state", "input", "mode", "set_index", "level", "chain_position")}
            out["time"] = f["time"][()]
            out["events"] = [(float(t), int(u), k.decode(), c.decode()) for t, u, k, c in f["events"][()]]
            out["metrics"] = dict(f["metrics"].attrs)
            out["attrs"] = dict(f.attrs)
            out["scenario"] = f["scenario"][()].decode()
        except KeyError as exc:
            raise StoreError(f"{path}: incomplete run file (missing {exc})") from None
    return out
