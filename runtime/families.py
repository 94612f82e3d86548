"""Read a families file into plain arrays for the runtime (h5py and numpy only)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from itertools import compress
from operator import not_

import numpy as np

from .qp import le_all


@dataclass
class CorridorData:
    name: str
    index: int
    entrance: np.ndarray
    exit: np.ndarray
    R_in: float
    R_fin: float
    region: tuple               # (A, b) position space
    F: np.ndarray
    sets: list                  # [(H_j, h_j)]
    tightened: list             # [(H_j, h_j − h_{B_dD}(H_j))]
    centers: np.ndarray
    shape_inv: np.ndarray       # P_j⁻¹
    axis: np.ndarray
    walls: list                 # obstacle indices touching the region
    departure: np.ndarray = None  # where a UAV leaving the exit goes first: clear of the region


    def index_of(self, x, tol: float = 1e-9) -> int:
        """``min {j : x ∈ T_j}``, −1 outside every set (``H x <= h + tol``; ``h + tol`` computed once
        per set and tolerance, the same values).

        Every set is first screened at once, with one product of all the sets' rows stacked: a set
        with a row above its bound by more than :data:`SCREEN` of the row's scale (``‖H_i‖₁ ‖x‖_∞ +
        |h_i + tol|``, far above the rounding of any order of summation of ``H_i x``) fails the exact
        test ``H x <= h + tol`` too, and is skipped; the exact test decides for the others, in order.
        """
        sets = self.sets
        hit = getattr(self, "_htol", None)
        if hit is None or hit[0] != tol or hit[1] is not sets or len(hit[2]) != len(sets):
            hit = self._htol = (tol, sets, [(H, h, h + tol) for H, h in sets], _screen(sets, tol))
        x = np.asarray(x, float)
        tests = hit[2]
        if hit[3] is None:
            keep = range(len(tests))
        else:
            Hall, lim, scale, starts, bounds = hit[3]
            xm = max(map(abs, x.tolist()))                          # ‖x‖_∞ (NaN: no set is skipped)
            if 0.0 < xm < _BIG:
                # the bound for ‖x‖_∞ rounded up to a power of two 2^e (cached per e): at least the
                # bound for ‖x‖_∞ itself, so a set it skips fails the exact test too (docstring)
                e = math.frexp(xm)[1]
                lim_x = bounds.get(e)
                if lim_x is None:
                    if len(bounds) > 64:
                        bounds.clear()
                    lim_x = bounds[e] = lim + scale * math.ldexp(1.0, e)
            else:
                lim_x = lim + scale * xm
            keep = compress(range(len(tests)), map(not_, np.logical_or.reduceat(Hall.dot(x) > lim_x, starts).tolist()))
        for j in keep:                                  # the sets not skipped, in order
            H, _, ht = tests[j]
            if le_all(H.dot(x), ht):                    # (ndarray.dot: @'s bits)
                return j
        return -1


_BIG = math.ldexp(1.0, 1023)      # (2^e for ‖x‖_∞ below it: e <= 1023, a finite power of two)

#: the screen of :meth:`CorridorData.index_of`, relative to a row's scale: any floating-point
#: evaluation of an n-term dot product ``H_i x`` is within n·2⁻⁵³/(1 − n·2⁻⁵³) ``Σ|H_ik x_k|`` of the
#: exact value, and ``Σ|H_ik x_k| <= ‖H_i‖₁ ‖x‖_∞``; 1e-12 leaves room for both products (the
#: screen's and the exact test's) and the rounding of the screen's bound, for n up to ~1000
SCREEN = 1e-12


def _screen(sets, tol):
    """All the sets' rows stacked (read-only): H (K, n), the screen's bound ``h + tol + SCREEN |h + tol|``
    and scale ``SCREEN ‖H_i‖₁`` (K,), each set's first row, and an empty dict for the bounds
    ``bound + scale 2^e`` by exponent e (:meth:`CorridorData.index_of`); None when a set has no rows (or no set)."""
    if not sets or any(len(h) == 0 for _, h in sets):
        return None
    H = np.vstack([H for H, _ in sets])
    ht = np.concatenate([h + tol for _, h in sets])
    starts = np.cumsum([0] + [len(h) for _, h in sets[:-1]])
    out = (H, ht + SCREEN * np.abs(ht), SCREEN * np.abs(H).sum(axis=1), starts)
    for a in out:
        a.setflags(write=False)
    return out + ({},)


@dataclass
class GridData:
    K: np.ndarray
    Xi0: tuple
    vertices: np.ndarray


_LOADED: dict = {}


def _cache_key(path, scenario):
    """(path, size, modification time, scenario hash) of a families file, None if it cannot be read."""
    import os
    try:
        st = os.stat(path)
        return (os.path.abspath(str(path)), st.st_size, st.st_mtime_ns, scenario.sha256())
    except OSError:
        return None


def load_runtime_families(path, scenario):
    """Return (corridors: list[CorridorData], grid: GridData, sha256 of the file).

    Loaded once per process for a given file (path, size, modification time) and scenario: a
    campaign worker reads the families file once, whatever the number of runs it is given.
    """
    key = _cache_key(path, scenario)
    if key is not None and key in _LOADED:
        return _LOADED[key]
    out = _load(path, scenario)
    if key is not None:
        _LOADED.clear()
        _LOADED[key] = out
    return out


_LOADED_TYPES: dict = {}


def load_runtime_types(path, scenario) -> dict:
    """Heterogeneous teams: ``{type name: (corridors: list[CorridorData], grid: GridData)}``, each
    read from ``/corridors/<c>/types/<TYPE>/`` and ``/grid/types/<TYPE>/`` and tightened with the
    type's own disturbance; ``{}`` for a scenario without types. Loaded once per process and file,
    like :func:`load_runtime_families` (which checks the file's offline hash)."""
    if not scenario.types:
        return {}
    key = _cache_key(path, scenario)
    if key is not None and key in _LOADED_TYPES:
        return _LOADED_TYPES[key]
    from setsynth.errors import StoreError
    from setsynth.store import open_h5
    out = {}
    with open_h5(str(path)) as f:
        try:
            for name in scenario.type_names():
                view = scenario.type_view(name)
                cors = _read(f, view, lambda c, name=name: f"corridors/{c}/types/{name}")
                gg = f[f"grid/types/{name}"]
                out[name] = (cors, GridData(gg["K"][()], (gg["Xi0/A"][()], gg["Xi0/b"][()]), gg["Xi0/vertices"][()]))
        except KeyError as exc:
            raise StoreError(f"{path}: incomplete families file (missing {exc}; a type's families)") from None
    if key is not None:
        _LOADED_TYPES.clear()
        _LOADED_TYPES[key] = out
    return out


def _read(f, scenario, family_group) -> list:
    """CorridorData of every corridor: geometry from ``/corridors/<c>``, the family from
    ``family_group(c)``, tightened with ``scenario``'s disturbance."""
    Bd, dbox = scenario.disturbance.Bd, scenario.disturbance.box
    out = []
    for ci, c in enumerate(scenario.corridors):
        g = f[f"corridors/{c.name}"]
        k1 = f[family_group(c.name)]
        sets = [(k1["sets"][n]["A"][()], k1["sets"][n]["b"][()]) for n in sorted(k1["sets"])]
        tight = [(H, h - np.abs(H @ Bd) @ dbox) for H, h in sets]
        shapes = k1["ellipsoids/shape"][()]
        reg = (g["region/A"][()], g["region/b"][()])
        walls = [k for k, ob in enumerate(scenario.obstacles) if _poly_dist(ob, reg) <= 0.1]
        out.append(CorridorData(c.name, ci, g.attrs["entrance"], g.attrs["exit"], float(g.attrs["R_in"]),
                                float(g.attrs["R_fin"]), reg, k1["F"][()], sets, tight,
                                k1["ellipsoids/center"][()], np.linalg.inv(shapes),
                                np.array(g["coordination"].attrs["axis"]), walls))
        out[-1].departure = _departure(out[-1], scenario)
    return out


def _load(path, scenario):
    import hashlib

    from setsynth.errors import StoreError
    from setsynth.store import open_h5
    path = str(path)
    with open_h5(path) as f:
        if f.attrs.get("schema") != "setsynth.families":
            raise StoreError(f"{path}: @schema is {f.attrs.get('schema')!r}: not a setsynth families file")
        if f.attrs.get("offline_sha256") != scenario.offline_sha256():
            raise StoreError(f"{path}: built for another scenario (@offline_sha256 differs: model, constraints, "
                             f"disturbance, terminal, corridors, grid or coordination changed); rebuild with "
                             f"`setsynth build {scenario.source or 'SCENARIO.yaml'} -o {path}`")
        try:
            out = _read(f, scenario, lambda c: f"corridors/{c}/chain/1")
            gg = f["grid"]
            grid = GridData(gg["K"][()], (gg["Xi0/A"][()], gg["Xi0/b"][()]), gg["Xi0/vertices"][()])
        except KeyError as exc:
            raise StoreError(f"{path}: incomplete families file (missing {exc})") from None
    with open(path, "rb") as fh:
        sha = hashlib.sha256(fh.read()).hexdigest()
    return out, grid, sha


def _departure(c, scenario) -> np.ndarray:
    """The exit position moved along the corridor axis past the end of the region, by the grid's
    moving-terminal-set diameter plus α_min, so that a UAV waiting there leaves the exit free."""
    d = scenario.model.dim
    A, b = c.region
    p = c.exit[:d]
    s = A @ c.axis
    t = np.min((b - A @ p)[s > 1e-12] / s[s > 1e-12])
    return p + (t + 2.0 + scenario.alpha_min) * c.axis


def _poly_dist(vertices, region) -> float:
    """Distance between an obstacle (vertices, or 3-D points) and a region {A p <= b} (0 if they touch)."""
    from scipy.optimize import linprog
    V = np.asarray(vertices)
    A, b = region
    k, dim = V.shape
    # min ‖q − p‖_inf  with q ∈ conv(V), p ∈ region:  variables (λ (k), p (dim), s)
    c = np.r_[np.zeros(k + dim), 1.0]
    rows, rhs = [], []
    for sgn in (1, -1):
        for d in range(dim):
            r = np.zeros(k + dim + 1)
            r[:k] = sgn * V[:, d]
            r[k + d] = -sgn
            r[-1] = -1
            rows.append(r)
            rhs.append(0.0)
    for a, bb in zip(A, b):
        r = np.zeros(k + dim + 1)
        r[k:k + dim] = a
        rows.append(r)
        rhs.append(bb)
    res = linprog(c, A_ub=np.array(rows), b_ub=np.array(rhs), A_eq=np.r_[np.ones(k), np.zeros(dim + 1)][None, :],
                  b_eq=[1.0], bounds=[(0, None)] * k + [(None, None)] * (dim + 1), method="highs")
    return float(res.fun) if res.status == 0 else np.inf
