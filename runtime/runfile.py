"""Run files (CONTRACT.md, "Run file"), written atomically."""
from __future__ import annotations

import json
from datetime import datetime, timezone

import numpy as np

from . import kernels
from .messages import MODES

SCHEMA = "setsynth.run"


def write_run(path, run) -> None:
    from setsynth import __version__
    from setsynth.store import atomic_h5
    sc = run.scenario

    def writer(f):
        f.attrs.update({"schema": SCHEMA, "schema_version": 1, "scenario_sha256": sc.sha256(),
                        "families_sha256": run.families_sha256, "seed": run.seed, "setsynth_version": __version__,
                        "created": datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
                        "scenario_name": sc.name, "disturbance": getattr(run, "disturbance", "uniform"),
                        "kernels": kernels.path()})
        f.create_dataset("scenario", data=sc.canonical_yaml()).attrs["description"] = \
            "the validated scenario, canonical YAML text"
        f.create_dataset("time", data=run.time).attrs.update({"units": "s", "description": "time of each logged row"})
        g = f.create_group("uav")
        g.attrs["ids"] = np.array(sorted(sc.team.start))
        proto_data = dict(getattr(run, "protocol", None) or {})
        if "uav_types" in proto_data:         # heterogeneous teams: every UAV's type ("" = top level)
            g.attrs["types"] = [str(t) for t in proto_data.pop("uav_types")]
        gz = {"compression": "gzip", "compression_opts": 1, "shuffle": True}      # (level 1: docs §7.8)
        g.create_dataset("state", data=run.state, **gz).attrs.update(
            {"units": "m, m, m/s, m/s", "description": "row k is UAV k+1: [p_x, p_y, v_x, v_y]"})
        g.create_dataset("input", data=run.input, **gz).attrs.update(
            {"units": "m/s^2", "description": "input applied at step t (row t) by each UAV"})
        mode = g.create_dataset("mode", data=run.mode, **gz)
        mode.attrs["labels"] = json.dumps({str(v): k for k, v in MODES.items()})
        mode.attrs["description"] = "mode of each UAV; @labels maps code -> name (JSON object, CONTRACT.md)"
        g.create_dataset("set_index", data=run.set_index, **gz).attrs["description"] = "j(t), -1 outside the platoon"
        g.create_dataset("level", data=run.level, **gz).attrs["description"] = "grid level, 0 in the platoon"
        g.create_dataset("chain_position", data=run.chain, **gz).attrs["description"] = "0 outside the platoon"
        g.create_dataset("corridor", data=run.corridor, **gz).attrs["description"] = \
            "index of the corridor approached or crossed, -1 otherwise"
        g.create_dataset("solve_time", data=run.solve_times, **gz).attrs.update(
            {"units": "s", "description": "wall time of each agent's step (not deterministic)"})
        if getattr(run, "reference", None) is not None:
            from .simulator import ACTIONS
            g.create_dataset("reference", data=run.reference, **gz).attrs.update(
                {"units": "m", "description": "row t: the committed reference r(t-1); p(t) lies in r + P Xi_0 "
                 "(row 0: the starts). docs/method.md section 7"})
            a = g.create_dataset("action", data=run.action, **gz)
            a.attrs.update({"description": "what each agent did at step t (hold: kept r, the certified fallback)",
                            "labels": json.dumps({str(v): k for k, v in ACTIONS.items()})})
            g.create_dataset("predecessor", data=run.predecessor, **gz).attrs["description"] = \
                "grid predecessor id (0: none, the leader or in a corridor)"
            g.create_dataset("lateral", data=run.lateral, **gz).attrs["description"] = \
                "lateral slot coordinate of the grid topology (docs/method.md section 5)"
            g.create_dataset("heading", data=run.heading, **gz).attrs.update(
                {"units": "1", "description": "unit direction of travel the UAV's grid slot is built in"})
        if getattr(run, "safety", None) is not None:
            sf = f.create_dataset("safety", data=run.safety, **gz)
            sf.attrs.update({
                "description": "per step t, every pair within communication range: the certified lower bound "
                               "on their distance at t+1 that the protocol relied on (docs/method.md section 7.5)",
                "columns": "t (step), uav_i, uav_j (ids, i < j), bound (m), by (id of the UAV whose certified move "
                           "gave the bound; 0: both held, the bound of their unchanged references; -1: none), "
                           "age (steps: age of the knowledge the certifier used)",
                "units": "bound: m",
                "alpha_min": float(sc.alpha_min)})
        proto = f.create_group("protocol")
        for k, v in proto_data.items():
            if k == "types":                  # heterogeneous teams: each type's tube and δ (docs §7.7)
                tg = proto.create_group("types")
                tg.attrs["description"] = "per UAV type: its tube cross-section and reference step"
                for name, val in v.items():
                    ty = tg.create_group(name)
                    ty.create_dataset("tube_vertices", data=val["tube_vertices"]).attrs["description"] = \
                        f"positions of the vertices of type {name}'s Xi_0 (m)"
                    ty.attrs["reference_step"] = float(val["reference_step"])
                    ty.attrs["units"] = "reference_step: m per step"
            elif k == "qp_paths":             # the QP solve paths of this run (runtime/smallqp.py)
                proto.attrs[k] = json.dumps({str(a): int(b) for a, b in v.items()}, sort_keys=True)
            elif isinstance(v, np.ndarray):
                proto.create_dataset(k, data=v).attrs["description"] = \
                    "positions of the vertices of Xi_0: the tube cross-section P Xi_0 is their hull (m)"
            else:
                proto.attrs[k] = v
        proto.attrs["description"] = "constants of the coordination protocol used in this run (docs/method.md section 7)"
        ev = np.array([(t, u, k.encode(), c.encode()) for t, u, k, c in run.events],
                      dtype=[("t", "f8"), ("uav", "i4"), ("kind", "S24"), ("corridor", "S32")])
        f.create_dataset("events", data=ev).attrs.update(
            {"description": "topology events and fallbacks: t (s), uav (id), kind, corridor (name or empty)",
             "units": "t: s"})
        mg = f.create_group("metrics")
        mg.attrs.update({k: (int(v) if isinstance(v, (int, np.integer)) and not isinstance(v, bool) else v)
                         for k, v in run.metrics.items()})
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
            for k in ("reference", "action", "predecessor", "lateral", "heading"):
                if f"uav/{k}" in f:
                    out[k] = f[f"uav/{k}"][()]
            if "safety" in f:
                out["safety"] = f["safety"][()]
            if "protocol" in f:
                out["protocol"] = dict(f["protocol"].attrs)
                if "qp_paths" in out["protocol"]:
                    out["protocol"]["qp_paths"] = json.loads(out["protocol"]["qp_paths"])
                if "tube_vertices" in f["protocol"]:
                    out["protocol"]["tube_vertices"] = f["protocol/tube_vertices"][()]
                if "types" in f["protocol"]:
                    out["protocol"]["types"] = {k: {"tube_vertices": v["tube_vertices"][()], **dict(v.attrs)}
                                                for k, v in f["protocol/types"].items()}
            if "types" in f["uav"].attrs:
                out["uav_types"] = [str(t) for t in f["uav"].attrs["types"]]
            out["events"] = [(float(t), int(u), k.decode(), c.decode()) for t, u, k, c in f["events"][()]]
            out["metrics"] = dict(f["metrics"].attrs)
            out["attrs"] = dict(f.attrs)
            out["scenario"] = f["scenario"][()].decode()
        except KeyError as exc:
            raise StoreError(f"{path}: incomplete run file (missing {exc})") from None
    return out
