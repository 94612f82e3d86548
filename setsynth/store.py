"""HDF5 families files (CONTRACT.md, "Families file"): atomic writes, validated reads."""
from __future__ import annotations

import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import __version__
from .errors import ScenarioError, StoreError

SCHEMA = "setsynth.families"
SCHEMA_VERSION = 1
_GZ = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


def _now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def atomic_h5(path: Path, writer):
    """Run ``writer(h5file)`` on a temporary file beside ``path``, then rename it into place."""
    import h5py
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            writer(f)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)          # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _hrep(group, name, P, desc, units=None):
    g = group.create_group(name)
    opts = _GZ if P.A.size > 256 else {}
    g.create_dataset("A", data=P.A, **opts)
    g.create_dataset("b", data=P.b, **opts)
    g.attrs["description"] = desc + " = {x : A x <= b}, rows of unit norm"
    if units:
        g.attrs["units"] = units
    return g


def write_families(path, fams) -> None:
    """Write a :class:`~setsynth.pipeline.Families` (atomically)."""
    from .pipeline import state_box
    from .geometry import chebyshev_center, volume
    from .sets import Polytope
    sc = fams.scenario
    units = "m, m, m/s, m/s" if sc.model.n == 4 else "state units"

    def writer(f):
        f.attrs.update({"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "setsynth_version": __version__,
                        "scenario_sha256": sc.sha256(), "created": _now(), "scenario_name": sc.name})
        f.create_dataset("scenario", data=sc.canonical_yaml())
        f["scenario"].attrs["description"] = "the validated scenario, canonical YAML"
        mg = f.create_group("model")
        mg.attrs.update({"Ts": sc.model.Ts, "Ts_units": "s", "kind": sc.model.kind, "state_units": units,
                         "description": "x+ = A x + B u + Bd d"})
        for k, v in (("A", sc.model.A), ("B", sc.model.B), ("Bd", sc.disturbance.Bd)):
            mg.create_dataset(k, data=v)
        _hrep(mg, "X", state_box(sc), "state constraints X", units)
        e = np.eye(sc.model.m)
        _hrep(mg, "U", Polytope(np.vstack([e, -e]), np.tile(sc.constraints.input_box, 2)), "input constraints U",
              "m/s^2")
        ed = np.eye(len(sc.disturbance.box))
        _hrep(mg, "D", Polytope(np.vstack([ed, -ed]), np.tile(sc.disturbance.box, 2)), "disturbance set D",
              "m/s^2")
        gg = f.create_group("grid")
        gg.attrs["description"] = ("grid command governor: u = K (x − x̄), x − x̄ ∈ Xi0 (robust positively "
                                   "invariant for A + BK), x̄ an equilibrium (zero velocity)")
        gg.create_dataset("K", data=fams.grid.K)
        xi = _hrep(gg, "Xi0", fams.grid.Xi0, "grid terminal set Ξ_0 (deviation coordinates)", units)
        xi.create_dataset("vertices", data=fams.grid.vertices)
        cg = f.create_group("corridors")
        for name, cf in fams.corridors.items():
            g = cg.create_group(name)
            g.attrs.update({"entrance": cf.entrance, "exit": cf.exit, "R_in": cf.R_in, "R_fin": cf.R_fin,
                            "stop_reason": cf.family.stop_reason, "n_sets": len(cf.sets),
                            "entrance_depth": cf.family.entrance_depth,
                            "terminal": json.dumps(cf.terminal_info), "timings_s": json.dumps(cf.timings)})
            _hrep(g, "region", cf.region, "corridor free region O_free (position space)", "m")
            _hrep(g, "Xc", cf.Xc, "corridor state constraints X ∩ O_free", units)
            co = g.create_group("coordination")
            co.attrs.update({k: v for k, v in cf.coordination.items()})
            co.attrs["description"] = ("platoon separation, linear along the corridor axis: a follower keeps "
                                       "axis·(p_pre − p) >= gap = alpha_min + 2 margin (docs/method.md)")
            ch = g.create_group("chain")
            k1 = ch.create_group("1")
            k1.create_dataset("F", data=cf.F)
            k1["F"].attrs["description"] = "terminal gain, u = F (x − exit)"
            sg = k1.create_group("sets")
            w = len(str(len(cf.sets) - 1)) if len(cf.sets) > 100 else 2
            for j, T in enumerate(cf.sets):
                s = _hrep(sg, f"{j:0{w}d}", T, "T_0, the terminal RPI set" if j == 0 else f"T_{j}", units)
                _, r = chebyshev_center(T)
                s.attrs.update({"n_facets": T.n_facets, "chebyshev_radius": r, "volume": volume(T),
                                "conversion_path": cf.family.paths[j] if j < len(cf.family.paths) else "",
                                "volume_ratio": (cf.family.volume_ratio[j] if j < len(cf.family.volume_ratio)
                                                 else float("nan"))})
            eg = k1.create_group("ellipsoids")
            eg.attrs["description"] = "In[T_j] = {x : (x − c_j)ᵀ P_j⁻¹ (x − c_j) <= 1}"
            eg.create_dataset("center", data=np.array([E.center for E in cf.ellipsoids]))
            eg.create_dataset("shape", data=np.array([E.shape for E in cf.ellipsoids]), **_GZ)
            cert = k1.create_group("certificates")
            c = cf.certificate
            cert.attrs.update({"rpi": c.rpi, "inside_Xc": c.inside_Xc, "one_step": c.one_step, "nested": c.nested,
                               "ellipsoid_inside": c.ellipsoid_inside, "max_residual": c.max_residual,
                               "exact": c.exact, "residuals": json.dumps(c.details),
                               "description": "independent checks of METHOD §5 (setsynth.certify)"})
            import h5py
            for k in range(2, cf.n_chain + 1):
                ch[str(k)] = h5py.SoftLink(f"/corridors/{name}/chain/1")

    atomic_h5(Path(path), writer)


def open_h5(path):
    """Open an HDF5 file for reading, or raise a one-line StoreError naming it."""
    import h5py
    try:
        return h5py.File(path, "r")
    except (OSError, ValueError) as exc:
        raise StoreError(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0]})") from None


def _req(f, key, path):
    if key not in f:
        raise StoreError(f"{path}: missing /{key.lstrip('/')}: not a complete setsynth families file")
    return f[key]


def read_families(path, expect_sha: str | None = None):
    """Load a families file into geometry objects.

    Raises
    ------
    StoreError
        Unreadable, corrupt, foreign or (with ``expect_sha``) stale file.
    """
    from .pipeline import CorridorFamilies, Families
    from .certify import Certificate
    from .scenario import validate
    from .sets import Ellipsoid, Polytope
    from .synthesis import Family
    from ruamel.yaml import YAML
    path = Path(path)
    with open_h5(path) as f:
        try:
            if f.attrs.get("schema") != SCHEMA:
                raise StoreError(f"{path}: @schema is {f.attrs.get('schema')!r}, expected {SCHEMA!r}")
            if int(f.attrs.get("schema_version", -1)) != SCHEMA_VERSION:
                raise StoreError(f"{path}: @schema_version {f.attrs.get('schema_version')} is not supported")
            sha = f.attrs.get("scenario_sha256")
            if expect_sha is not None and sha != expect_sha:
                raise StoreError(f"{path}: built for another scenario (sha {sha})")
            if expect_sha is not None and f.attrs.get("setsynth_version") != __version__:
                raise StoreError(f"{path}: built by setsynth {f.attrs.get('setsynth_version')}")
            text = _req(f, "scenario", path)[()]
            text = text.decode() if isinstance(text, bytes) else str(text)
            try:
                sc = validate(YAML(typ="safe", pure=True).load(text), file=f"{path}:/scenario")
            except ScenarioError as exc:
                raise StoreError(str(exc)) from None
            if sc.sha256() != sha:
                raise StoreError(f"{path}: /scenario does not match @scenario_sha256")
            corridors = {}
            for c in sc.corridors:
                g = _req(f, f"corridors/{c.name}", path)
                k1 = _req(g, "chain/1", f"{path}:/corridors/{c.name}")
                names = sorted(_req(k1, "sets", path).keys())
                sets = [Polytope(k1["sets"][n]["A"][()], k1["sets"][n]["b"][()]) for n in names]
                paths = [str(k1["sets"][n].attrs.get("conversion_path", "")) for n in names]
                ctr, shp = k1["ellipsoids/center"][()], k1["ellipsoids/shape"][()]
                if len(ctr) != len(sets) or len(shp) != len(sets):
                    raise StoreError(f"{path}:/corridors/{c.name}/chain/1/ellipsoids: {len(ctr)} ellipsoids "
                                     f"for {len(sets)} sets")
                ells = [Ellipsoid(a, b) for a, b in zip(ctr, shp)]
                ca = k1["certificates"].attrs
                cert = Certificate(bool(ca["rpi"]), bool(ca["inside_Xc"]), bool(ca["one_step"]), bool(ca["nested"]),
                                   bool(ca["ellipsoid_inside"]), float(ca["max_residual"]), bool(ca["exact"]),
                                   json.loads(ca.get("residuals", "{}")))
                if not cert.passed:
                    raise StoreError(f"{path}:/corridors/{c.name}/chain/1/certificates: a certificate failed")
                fam = Family(sets, str(g.attrs["stop_reason"]), paths, float(g.attrs.get("entrance_depth", np.nan)),
                             [float(k1["sets"][n].attrs.get("volume_ratio", np.nan)) for n in names])
                coord = {k: (np.array(v) if np.ndim(v) else float(v)) for k, v in g["coordination"].attrs.items()
                         if k != "description"}
                n_chain = len(g["chain"])
                corridors[c.name] = CorridorFamilies(
                    c.name, np.array(g.attrs["entrance"]), np.array(g.attrs["exit"]), float(g.attrs["R_in"]),
                    float(g.attrs["R_fin"]), Polytope(g["region/A"][()], g["region/b"][()]),
                    Polytope(g["Xc/A"][()], g["Xc/b"][()]), k1["F"][()], fam, ells, cert, coord, n_chain,
                    json.loads(g.attrs.get("terminal", "{}")), json.loads(g.attrs.get("timings_s", "{}")))
            from .pipeline import GridTerminal
            gg = _req(f, "grid", path)
            grid = GridTerminal(gg["K"][()], Polytope(gg["Xi0/A"][()], gg["Xi0/b"][()]), gg["Xi0/vertices"][()])
            return Families(sc, corridors, grid, path, False)
        except StoreError:
            raise
        except (KeyError, ValueError, TypeError, OSError, json.JSONDecodeError) as exc:
            raise StoreError(f"{path}: corrupt families file ({type(exc).__name__}: {exc})") from None
