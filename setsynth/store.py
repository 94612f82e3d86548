"""HDF5 families files (CONTRACT.md, "Families file"): atomic writes, validated reads.

Files read well without the docs: every dataset carries ``description`` and ``units`` attributes,
and attributes are numbers, arrays, booleans or plain strings (no JSON text). Files written by
earlier versions (JSON ``@terminal``, ``@timings_s``, ``@residuals``; no ``@offline_sha256``) are
still read.
"""
from __future__ import annotations

import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import __version__
from .errors import OutputPathError, ScenarioError, StoreError
from .family_types import CorridorFamilies, Families, GridTerminal, TypeFamilies, state_box

SCHEMA = "setsynth.families"
SCHEMA_VERSION = 1
_GZ = {"compression": "gzip", "compression_opts": 4, "shuffle": True}


def _now() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def check_output(path, *, create_parents: bool = False) -> Path:
    """Check, before any long work, that an output file can be written at ``path``.

    The file is written later to a temporary name beside ``path`` and renamed into place, so the
    folder must exist (or, with ``create_parents``, be creatable) and be writable; ``path``
    itself must not be a directory. The check probes the folder with a temporary file (removed).

    Parameters
    ----------
    path : str or Path
    create_parents : bool
        Accept a missing folder if its nearest existing ancestor is a writable folder (the cache).

    Returns
    -------
    Path

    Raises
    ------
    OutputPathError
        One line naming the path and the problem.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{path}: is a directory; give a file name (e.g. {path / 'out.h5'})")
    parent = path.parent if str(path.parent) else Path(".")
    probe = parent
    while create_parents and not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.exists():
        raise OutputPathError(f"{path}: folder {parent} does not exist")
    if not probe.is_dir():
        raise OutputPathError(f"{path}: {probe} is not a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".setsynth-probe.", dir=probe)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputPathError(f"{path}: cannot write into folder {probe} ({exc.strerror or exc})") from None
    return path


def atomic_h5(path: Path, writer):
    """Run ``writer(h5file)`` on a temporary file beside ``path``, then rename it into place.

    Parameters
    ----------
    path : str or Path
    writer : callable(h5py.File)
        Fills the file; if it raises, the temporary file is removed and nothing is left behind.
    """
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


def _hrep(group, name, P, desc, units):
    """A set ``{x : A x <= b}`` as a group with datasets A and b, each self-described."""
    g = group.create_group(name)
    opts = _GZ if P.A.size > 256 else {}
    _ds(g, "A", P.A, f"normals a_i (rows, unit norm) of {desc} = {{x : A x <= b}}; x in {units}", "1", **opts)
    _ds(g, "b", P.b, f"offsets b_i of {desc} = {{x : A x <= b}}", units, **opts)
    g.attrs["description"] = desc + " = {x : A x <= b}, rows of unit norm"
    g.attrs["units"] = units
    return g


def _ds(group, name, data, description, units, **opts):
    d = group.create_dataset(name, data=data, **opts)
    d.attrs["description"] = description
    d.attrs["units"] = units
    return d


def _plain(v):
    """An attribute value HDF5 stores natively: number, bool, string or numeric array."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    if isinstance(v, str):
        return v
    return np.asarray(v, dtype=float)


def _attr_group(parent, name, values: dict, description: str, units: str | None = None):
    g = parent.create_group(name)
    g.attrs.update({k: _plain(v) for k, v in values.items()})
    g.attrs["description"] = description
    if units:
        g.attrs["units"] = units
    return g


def _units(sc):
    d = sc.model.dim
    pos = ", ".join(["m"] * d)
    return {"x": f"{pos}, {', '.join(['m/s'] * d)}" if sc.model.kind == "double_integrator" else "state units",
            "u": "m/s^2" if sc.model.kind == "double_integrator" else "input units", "p": pos}


def write_families(path, fams: Families) -> None:
    """Write the families of a scenario to an HDF5 file, atomically (CONTRACT.md, "Families file").

    Parameters
    ----------
    path : str or Path
    fams : Families
        As returned by :func:`setsynth.pipeline.build`.
    """
    import h5py
    sc = fams.scenario
    un = _units(sc)
    ux, uu = un["x"], un["u"]

    def writer(f):
        f.attrs.update({"schema": SCHEMA, "schema_version": SCHEMA_VERSION, "setsynth_version": __version__,
                        "scenario_sha256": sc.sha256(), "offline_sha256": sc.offline_sha256(), "created": _now(),
                        "scenario_name": sc.name,
                        "description": "certified corridor families of one scenario (setsynth build); "
                                       "offline_sha256 hashes the part of the scenario they depend on"})
        f.create_dataset("scenario", data=sc.canonical_yaml())
        f["scenario"].attrs["description"] = "the validated scenario, canonical YAML"
        _write_model(f, sc, ux, uu)
        gg = f.create_group("grid")
        gg.attrs["description"] = ("grid command governor: u = K (x − x̄), x − x̄ ∈ Xi0 (robust positively "
                                   "invariant for A + BK), x̄ an equilibrium (zero velocity)")
        _write_grid(gg, fams.grid, ux, uu)
        if fams.types:
            tg = gg.create_group("types")
            tg.attrs["description"] = "heterogeneous teams: each UAV type's own grid gain K and Ξ_0"
            for tname, tf in fams.types.items():
                _write_grid(tg.create_group(tname), tf.grid, ux, uu)
        cg = f.create_group("corridors")
        cg.attrs["description"] = "one group per corridor of the scenario"
        for name, cf in fams.corridors.items():
            g = _write_corridor(cg, name, cf, ux, uu, un["p"], h5py)
            if fams.types:
                tg = g.create_group("types")
                tg.attrs["description"] = ("heterogeneous teams: the family of UAVs of each type, built with the "
                                           "type's own model, boxes and disturbance")
                for tname, tf in fams.types.items():
                    _write_type(tg, tname, sc.type_view(tname), tf.corridors[name], ux, uu)

    atomic_h5(Path(path), writer)


def _write_model(parent, sc, ux, uu):
    """``model/{A, B, Bd, X, U, D}`` of a scenario (or of a type's view of it)."""
    from .sets import Polytope
    mg = parent.create_group("model")
    mg.attrs.update({"Ts": sc.model.Ts, "Ts_units": "s", "kind": sc.model.kind, "state_units": ux,
                     "input_units": uu, "description": "x+ = A x + B u + Bd d"})
    _ds(mg, "A", sc.model.A, "state matrix A of x+ = A x + B u + Bd d", "1 (per step)")
    _ds(mg, "B", sc.model.B, "input matrix B of x+ = A x + B u + Bd d", f"x ({ux}) per u ({uu})")
    _ds(mg, "Bd", sc.disturbance.Bd, "disturbance matrix Bd of x+ = A x + B u + Bd d", f"x ({ux}) per d ({uu})")
    _hrep(mg, "X", state_box(sc), "state constraints X", ux)
    e = np.eye(sc.model.m)
    _hrep(mg, "U", Polytope(np.vstack([e, -e]), np.tile(sc.constraints.input_box, 2)), "input constraints U", uu)
    ed = np.eye(len(sc.disturbance.box))
    _hrep(mg, "D", Polytope(np.vstack([ed, -ed]), np.tile(sc.disturbance.box, 2)), "disturbance set D", uu)
    return mg


def _write_grid(gg, grid, ux, uu):
    _ds(gg, "K", grid.K, "grid gain, u = K (x − x̄)", f"u ({uu}) per x ({ux})")
    xi = _hrep(gg, "Xi0", grid.Xi0, "grid terminal set Ξ_0 (deviation coordinates)", ux)
    _ds(xi, "vertices", grid.vertices, "vertices of Ξ_0, one per row", ux)


def _frame_attrs(g, cf):
    """``@synthesis`` and, for the frame construction, the ``frame`` attribute group."""
    g.attrs["synthesis"] = "frame" if cf.frame is not None else "exact"
    if cf.frame is not None:
        fr = cf.frame
        _attr_group(g, "frame", {"Q": fr.Q, "u_half": fr.u_half, "v_half": fr.v_half, "lo": fr.lo, "hi": fr.hi,
                                 "dropped": np.asarray(fr.dropped, int), "exact_constraints": fr.exact_constraints},
                    "the corridor's frame construction (docs/method.md §1.1): axes Q (columns, axis 0 along "
                    "the corridor), inner input/velocity half-widths, position box [lo, hi] in frame "
                    "coordinates about the exit, vertices dropped per set by the facet bound",
                    "Q: 1; u_half: input units; v_half: m/s; lo, hi: m")


def _family_attrs(g, cf, ux):
    g.attrs.update({"stop_reason": cf.family.stop_reason, "n_sets": len(cf.sets),
                    "entrance_depth": cf.family.entrance_depth})
    _attr_group(g, "terminal", cf.terminal_info, "how T_0 was computed (kind, k_star: determination index)")
    _frame_attrs(g, cf)
    _attr_group(g, "timings", cf.timings, "wall-clock seconds per build stage", "s")
    _hrep(g, "Xc", cf.Xc, "corridor state constraints X ∩ O_free", ux)
    _attr_group(g, "coordination", cf.coordination,
                "platoon separation, linear along the corridor axis: a follower keeps "
                "axis·(p_pre − p) >= gap = alpha_min + 2 margin (docs/method.md)",
                "m (axis: unit vector)")


def _write_type(tg, tname, view, cf, ux, uu):
    """``/corridors/<c>/types/<TYPE>/``: the content of ``chain/<k>/`` for the type's family, plus
    its own ``model/{A, B, Bd, U, D}`` (and X) and ``Xc``, and (extensions) the family's attributes."""
    g = tg.create_group(tname)
    g.attrs["description"] = (f"UAVs of type {tname}: T_0 ⊆ … ⊆ T_N of this corridor built with the type's "
                              f"model, input box, velocity box and disturbance")
    g.attrs["units"] = "entrance_depth: m"
    _write_model(g, view, ux, uu)
    _family_attrs(g, cf, ux)
    _write_family(g, cf, ux, uu)


def _write_corridor(cg, name, cf, ux, uu, up, h5py):
    g = cg.create_group(name)
    g.attrs.update({"entrance": cf.entrance, "exit": cf.exit, "R_in": cf.R_in, "R_fin": cf.R_fin,
                    "stop_reason": cf.family.stop_reason, "n_sets": len(cf.sets),
                    "entrance_depth": cf.family.entrance_depth,
                    "units": f"entrance, exit: {ux}; R_in, R_fin, entrance_depth: m",
                    "description": f"corridor {name}: T_0 ⊆ … ⊆ T_N in chain/1, N = n_sets − 1"})
    _attr_group(g, "terminal", cf.terminal_info, "how T_0 was computed (kind, k_star: determination index)")
    _frame_attrs(g, cf)
    _attr_group(g, "timings", cf.timings, "wall-clock seconds per build stage", "s")
    _hrep(g, "region", cf.region, "corridor free region O_free (position space)", up)
    _hrep(g, "Xc", cf.Xc, "corridor state constraints X ∩ O_free", ux)
    co = _attr_group(g, "coordination", cf.coordination,
                     "platoon separation, linear along the corridor axis: a follower keeps "
                     "axis·(p_pre − p) >= gap = alpha_min + 2 margin (docs/method.md)",
                     "m (axis: unit vector)")
    del co
    ch = g.create_group("chain")
    ch.attrs["description"] = "platoon chain positions 1 (head), 2, …; all share one family (soft links to 1)"
    _write_family(ch.create_group("1"), cf, ux, uu)
    for k in range(2, cf.n_chain + 1):
        ch[str(k)] = h5py.SoftLink(f"/corridors/{name}/chain/1")
    return g


def _write_family(k1, cf, ux, uu):
    """F, sets/<j>, ellipsoids and certificates of one family (the content of ``chain/<k>/``)."""
    from .geometry import chebyshev_center, volume
    _ds(k1, "F", cf.F, "terminal gain, u = F (x − exit)", f"u ({uu}) per x ({ux})")
    sg = k1.create_group("sets")
    sg.attrs["description"] = "T_j = {x : A x <= b}, j = 0 … N (zero-padded names); 00 is the terminal set"
    w = max(2, len(str(len(cf.sets) - 1)))
    for j, T in enumerate(cf.sets):
        s = _hrep(sg, f"{j:0{w}d}", T, "T_0, the terminal RPI set" if j == 0 else f"T_{j}", ux)
        _, r = chebyshev_center(T)
        fam = cf.family
        s.attrs.update({"n_facets": T.n_facets, "chebyshev_radius": r,
                        "volume": fam.volumes[j] if j < len(fam.volumes) else volume(T),
                        "volume_ratio": fam.volume_ratio[j] if j < len(fam.volume_ratio) else float("nan"),
                        "conversion_path": fam.paths[j] if j < len(fam.paths) else ""})
    eg = k1.create_group("ellipsoids")
    eg.attrs["description"] = "In[T_j] = {x : (x − c_j)ᵀ P_j⁻¹ (x − c_j) <= 1}"
    _ds(eg, "center", np.array([E.center for E in cf.ellipsoids]), "c_j, one row per set T_j", ux)
    _ds(eg, "shape", np.array([E.shape for E in cf.ellipsoids]), "P_j (symmetric positive definite), one per set",
        f"products of x units ({ux})", **_GZ)
    c = cf.certificate
    cert = k1.create_group("certificates")
    cert.attrs.update({"rpi": c.rpi, "inside_Xc": c.inside_Xc, "one_step": c.one_step, "nested": c.nested,
                       "ellipsoid_inside": c.ellipsoid_inside, "max_residual": c.max_residual, "exact": c.exact,
                       "method": c.method,
                       "description": "independent checks of METHOD §5 (setsynth.certify); residual_<check>: "
                                      "worst residual (<= 0 or within tolerance: passed)",
                       "units": "residuals in state units (row-normalised)"})
    cert.attrs.update({f"residual_{k}": float(v) for k, v in c.details.items()})


def open_h5(path):
    """Open an HDF5 file for reading.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    h5py.File
        Opened read-only (use as a context manager).

    Raises
    ------
    StoreError
        One line naming the file: missing, unreadable or not HDF5.
    """
    import h5py
    try:
        return h5py.File(path, "r")
    except (OSError, ValueError) as exc:
        raise StoreError(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0]})") from None


def _req(f, key, path):
    if key not in f:
        raise StoreError(f"{path}: missing /{key.lstrip('/')}: not a complete setsynth families file")
    return f[key]


def _json_or_attrs(g, old_attr: str, sub: str) -> dict:
    """A dict stored as the attributes of subgroup ``sub``, or (old files) JSON text in ``@old_attr``."""
    if sub in g:
        return {k: (v.item() if hasattr(v, "item") and np.ndim(v) == 0 else
                    (v.tolist() if isinstance(v, np.ndarray) else v))
                for k, v in g[sub].attrs.items() if k not in ("description", "units")}
    return json.loads(g.attrs.get(old_attr, "{}"))


def _residuals(attrs) -> dict:
    if "residuals" in attrs:                                     # old files: one JSON string
        return json.loads(attrs["residuals"])
    return {k[len("residual_"):]: float(v) for k, v in attrs.items() if k.startswith("residual_")}


def read_families(path, expect_offline_sha: str | None = None) -> Families:
    """Load a families file into geometry objects.

    Parameters
    ----------
    path : str or Path
    expect_offline_sha : str, optional
        The :meth:`~setsynth.scenario.Scenario.offline_sha256` the file must have been built for
        (and the setsynth version must be this one); a mismatch is a stale file.

    Returns
    -------
    Families
        ``.scenario`` is the scenario stored in the file.

    Raises
    ------
    StoreError
        Unreadable, corrupt, foreign or (with ``expect_offline_sha``) stale file.
    """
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
            text = _req(f, "scenario", path)[()]
            text = text.decode() if isinstance(text, bytes) else str(text)
            try:
                sc = validate(YAML(typ="safe", pure=True).load(text), file=f"{path}:/scenario")
            except ScenarioError as exc:
                raise StoreError(str(exc)) from None
            stored = f.attrs.get("offline_sha256")
            if stored is not None and sc.offline_sha256() != stored:
                raise StoreError(f"{path}: /scenario does not match @offline_sha256")
            if expect_offline_sha is not None and sc.offline_sha256() != expect_offline_sha:
                raise StoreError(f"{path}: built for another scenario (its model, constraints, disturbance, "
                                 f"terminal, corridors, grid or coordination differ)")
            if expect_offline_sha is not None and f.attrs.get("setsynth_version") != __version__:
                raise StoreError(f"{path}: built by setsynth {f.attrs.get('setsynth_version')}")
            corridors = {c.name: _read_corridor(f, c, path, Polytope, Ellipsoid, Certificate, Family)
                         for c in sc.corridors}
            gg = _req(f, "grid", path)
            grid = _read_grid(gg, Polytope)
            types = {}
            for tname in sc.type_names():
                view = sc.type_view(tname)
                tgrid = _read_grid(_req(gg, f"types/{tname}", f"{path}:/grid"), Polytope)
                tcors = {c.name: _read_type(f, c, tname, view, path, Polytope, Ellipsoid, Certificate, Family)
                         for c in sc.corridors}
                types[tname] = TypeFamilies(tname, tcors, tgrid)
            return Families(sc, corridors, grid, path, False, types=types)
        except StoreError:
            raise
        except (KeyError, ValueError, TypeError, OSError, json.JSONDecodeError) as exc:
            raise StoreError(f"{path}: corrupt families file ({type(exc).__name__}: {exc})") from None


def _read_grid(gg, Polytope) -> GridTerminal:
    return GridTerminal(gg["K"][()], Polytope(gg["Xi0/A"][()], gg["Xi0/b"][()]), gg["Xi0/vertices"][()])


def _read_type(f, c, tname, view, path, Polytope, Ellipsoid, Certificate, Family) -> CorridorFamilies:
    where = f"{path}:/corridors/{c.name}/types/{tname}"
    g = _req(f, f"corridors/{c.name}", path)
    tg = _req(g, f"types/{tname}", f"{path}:/corridors/{c.name}")
    for key, want in (("A", view.model.A), ("B", view.model.B), ("Bd", view.disturbance.Bd)):
        if not np.array_equal(_req(tg, f"model/{key}", where)[()], want):
            raise StoreError(f"{where}/model/{key}: differs from type {tname} of /scenario")
    sets, ells, cert, paths, F = _read_family(tg, where, Polytope, Ellipsoid, Certificate)
    fam, coord = _family_and_coordination(tg, tg, sets, paths, Family)
    return CorridorFamilies(
        c.name, np.array(g.attrs["entrance"]), np.array(g.attrs["exit"]), float(g.attrs["R_in"]),
        float(g.attrs["R_fin"]), Polytope(g["region/A"][()], g["region/b"][()]),
        Polytope(tg["Xc/A"][()], tg["Xc/b"][()]), F, fam, ells, cert, coord, 1,
        _json_or_attrs(tg, "terminal", "terminal"), _json_or_attrs(tg, "timings_s", "timings"))


def _family_and_coordination(g, k1, sets, paths, Family):
    """The Family (stop reason and entrance depth of group ``g``, per-set volumes of ``k1``) and the
    coordination attributes of ``g``: a corridor group with its chain/1, or a types/<TYPE> group."""
    fam = Family(sets, str(g.attrs["stop_reason"]), paths, float(g.attrs.get("entrance_depth", np.nan)),
                 _per_set(k1, "volume"), _per_set(k1, "volume_ratio"))
    coord = {k: (np.array(v) if np.ndim(v) else float(v)) for k, v in g["coordination"].attrs.items()
             if k not in ("description", "units")}
    return fam, coord


def _per_set(k1, attr: str) -> list:
    """One float attribute of every ``sets/<j>`` (NaN where absent: older files)."""
    return [float(k1["sets"][n].attrs.get(attr, np.nan)) for n in sorted(k1["sets"].keys())]


def _read_family(k1, where, Polytope, Ellipsoid, Certificate):
    """(sets, ellipsoids, certificate, conversion paths, F) of a ``chain/<k>`` or ``types/<TYPE>`` group."""
    names = sorted(_req(k1, "sets", where).keys())
    sets = [Polytope(k1["sets"][n]["A"][()], k1["sets"][n]["b"][()]) for n in names]
    paths = [str(k1["sets"][n].attrs.get("conversion_path", "")) for n in names]
    ctr, shp = k1["ellipsoids/center"][()], k1["ellipsoids/shape"][()]
    if len(ctr) != len(sets) or len(shp) != len(sets):
        raise StoreError(f"{where}/ellipsoids: {len(ctr)} ellipsoids for {len(sets)} sets")
    ells = [Ellipsoid(a, b) for a, b in zip(ctr, shp)]
    ca = k1["certificates"].attrs
    cert = Certificate(bool(ca["rpi"]), bool(ca["inside_Xc"]), bool(ca["one_step"]), bool(ca["nested"]),
                       bool(ca["ellipsoid_inside"]), float(ca["max_residual"]), bool(ca["exact"]), _residuals(ca),
                       method=str(ca.get("method", "vertices")))
    if not cert.passed:
        raise StoreError(f"{where}/certificates: a certificate failed")
    return sets, ells, cert, paths, k1["F"][()]


def _read_corridor(f, c, path, Polytope, Ellipsoid, Certificate, Family) -> CorridorFamilies:
    g = _req(f, f"corridors/{c.name}", path)
    k1 = _req(g, "chain/1", f"{path}:/corridors/{c.name}")
    sets, ells, cert, paths, F = _read_family(k1, f"{path}:/corridors/{c.name}/chain/1", Polytope, Ellipsoid,
                                              Certificate)
    fam, coord = _family_and_coordination(g, k1, sets, paths, Family)
    return CorridorFamilies(
        c.name, np.array(g.attrs["entrance"]), np.array(g.attrs["exit"]), float(g.attrs["R_in"]),
        float(g.attrs["R_fin"]), Polytope(g["region/A"][()], g["region/b"][()]),
        Polytope(g["Xc/A"][()], g["Xc/b"][()]), F, fam, ells, cert, coord, len(g["chain"]),
        _json_or_attrs(g, "terminal", "terminal"), _json_or_attrs(g, "timings_s", "timings"))
