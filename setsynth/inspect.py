"""Summaries of setsynth HDF5 files (``setsynth inspect``)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import StoreError


def _value(v):
    """An HDF5 attribute as plain JSON data: ints stay ints, bools bools, arrays lists."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


def summarize(path) -> tuple[dict, str]:
    """Summarise a families, run or campaign file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    summary : dict
        Plain JSON data (``setsynth inspect --json``); counts are integers, and ``schema`` and
        ``schema_version`` name the file's layout.
    text : str
        The same, for people.

    Raises
    ------
    StoreError
        Unreadable, foreign or corrupt file.
    """
    from .store import open_h5
    path = Path(path)
    with open_h5(path) as f:
        schema = f.attrs.get("schema")
        if schema == "setsynth.families":
            return _families(path, f)
        if schema == "setsynth.run":
            return _run(path, f)
        if schema == "setsynth.campaign":
            return _campaign(path, f)
        raise StoreError(f"{path}: @schema is {schema!r}: not a setsynth families or run file")


def _campaign(path, f):
    try:
        sm = {k: _value(v) for k, v in f["summary"].attrs.items()}
        a = {k: _value(v) for k, v in f.attrs.items()}
        out = {"file": str(path), "schema": "setsynth.campaign", "schema_version": int(a.get("schema_version", 1)),
               "attrs": a, "summary": sm}
        text = (f"{path}: setsynth campaign ({int(sm['runs_done'])}/{int(a['runs_requested'])} runs, disturbance "
                f"{a['disturbance']}, drop {a['drop']}, delay {a['delay']}, root seed {a['seed']})\n"
                f"  success {100 * sm['success_rate']:.1f}%, unsafe {int(sm.get('unsafe_runs', 0))}, worst min distance "
                f"{sm['worst_min_pairwise_distance']:.3f} m (seed {int(sm['worst_seed'])}), mission time p50 "
                f"{sm['mission_time_p50']:.1f} s, p95 {sm['mission_time_p95']:.1f} s")
        return out, text
    except (KeyError, ValueError, TypeError) as exc:
        raise StoreError(f"{path}: corrupt campaign file ({type(exc).__name__}: {exc})") from None


def _run(path, f):
    try:
        m = {k: _value(v) for k, v in f["metrics"].attrs.items() if k != "description"}
        for k in ("fallbacks", "infeasible_solves", "fallbacks_dmpc"):      # counts (older files: floats)
            if isinstance(m.get(k), float) and float(m[k]).is_integer():
                m[k] = int(m[k])
        ev = f["events"][()]
        kinds = {}
        for k in ev["kind"]:
            kinds[k.decode()] = kinds.get(k.decode(), 0) + 1
        T, L = f["uav/state"].shape[:2]
        out = {"file": str(path), "schema": "setsynth.run", "schema_version": int(f.attrs.get("schema_version", 1)),
               "seed": int(f.attrs["seed"]),
               "scenario_sha256": str(f.attrs["scenario_sha256"]), "families_sha256": str(f.attrs["families_sha256"]),
               "created": str(f.attrs["created"]), "steps": T - 1, "uavs": L, "metrics": m, "events": kinds}
        text = (f"{path}: setsynth run (seed {out['seed']}, {L} UAVs, {T - 1} steps, created {out['created']})\n"
                f"  safe {m.get('safe')}, goal reached {m.get('goal_reached')}, complete {m.get('complete')}\n"
                f"  min pairwise distance {m['min_pairwise_distance']:.3f} m, mission time {m['mission_time']:.1f} s, "
                f"fallbacks {int(m['fallbacks'])}, infeasible {int(m['infeasible_solves'])}\n"
                f"  max input violation {m['max_input_violation']:.2g}, max state violation "
                f"{m['max_state_violation']:.2g}, obstacle penetration {m['obstacle_penetration']:.2g} m\n"
                f"  solve time per UAV per step p50 {1e6 * m['solve_time_p50']:.0f} us, p99 "
                f"{1e6 * m['solve_time_p99']:.0f} us\n"
                f"  events: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items())))
        return out, text
    except (KeyError, ValueError, TypeError) as exc:
        raise StoreError(f"{path}: corrupt run file ({type(exc).__name__}: {exc})") from None


def _family_summary(c) -> dict:
    """Set count, facets, volumes and certificate flags of a ``chain/<k>`` or ``types/<TYPE>`` group."""
    sets = c["sets"]
    facets = [int(sets[s].attrs["n_facets"]) for s in sorted(sets)]
    vols = [float(sets[s].attrs["volume"]) for s in sorted(sets)]
    ca = {a: _value(v) for a, v in c["certificates"].attrs.items()
          if a not in ("residuals", "description", "units") and not a.startswith("residual_")}
    return {"n_sets": len(facets), "facets_min": min(facets), "facets_max": max(facets),
            "volume_T0": vols[0], "volume_TN": vols[-1], "certificates": ca}


def _family_phrase(fs: dict, stop) -> str:
    """``N sets (T_0..T_N-1), stop …, facets …, volume …, certificates …`` of one family summary."""
    cert = fs["certificates"]
    ok = all(cert[k] for k in ("rpi", "inside_Xc", "one_step", "nested", "ellipsoid_inside"))
    return (f"{fs['n_sets']} sets (T_0..T_{fs['n_sets'] - 1}), stop {stop}, facets {fs['facets_min']}-"
            f"{fs['facets_max']}, volume T_0 {fs['volume_T0']:.4g} T_N {fs['volume_TN']:.4g}, certificates "
            f"{'pass' if ok else 'FAIL'} (max residual {cert['max_residual']:.2g}, exact "
            f"{'yes' if cert['exact'] else 'no'})")


def _families(path, f):
    try:
        out = {"file": str(path), "schema": "setsynth.families", "schema_version": int(f.attrs["schema_version"]),
               "setsynth_version": str(f.attrs["setsynth_version"]), "scenario_sha256": str(f.attrs["scenario_sha256"]),
               "offline_sha256": _value(f.attrs.get("offline_sha256", "")),
               "created": str(f.attrs["created"]), "corridors": {}}
        lines = [f"{path}: setsynth families (schema {out['schema_version']}, setsynth {out['setsynth_version']}, "
                 f"created {out['created']})"]
        for name, g in f["corridors"].items():
            chains = {}
            for k in sorted(g["chain"], key=int):
                link = g["chain"].get(k, getlink=True)
                chains[k] = {**_family_summary(g["chain"][k]), "shares": getattr(link, "path", None)}
            first = chains["1"]
            sets = g["chain/1/sets"]
            ratios = [float(sets[s].attrs.get("volume_ratio", np.nan)) for s in sorted(sets)]
            known = [r for r in ratios[1:] if np.isfinite(r)]
            out["corridors"][name] = {"stop_reason": str(g.attrs["stop_reason"]),
                                      "entrance_depth": float(g.attrs["entrance_depth"]), "chain": chains,
                                      "synthesis": str(g.attrs.get("synthesis", "exact")),
                                      "volume_ratio_min": min(known) if known else None}
            types = {}
            for tname in sorted(g["types"]) if "types" in g else []:
                tg = g["types"][tname]
                types[tname] = {**_family_summary(tg), "stop_reason": str(tg.attrs["stop_reason"]),
                                "entrance_depth": float(tg.attrs["entrance_depth"])}
            if types:
                out["corridors"][name]["types"] = types
            lines.append(f"  {name}: {_family_phrase(first, g.attrs['stop_reason'])}, "
                         f"chain positions {len(chains)} (shared family), synthesis "
                         f"{out['corridors'][name]['synthesis']}"
                         + (f" (volume ratio >= {min(known):.3f})" if known else ""))
            for tname, ty in types.items():
                lines.append(f"    type {tname}: {_family_phrase(ty, ty['stop_reason'])}")
        return out, "\n".join(lines)
    except (KeyError, ValueError, TypeError) as exc:
        raise StoreError(f"{path}: corrupt families file ({type(exc).__name__}: {exc})") from None
