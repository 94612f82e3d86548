"""The offline pipeline (METHOD §1, steps 1-7): scenario -> certified families -> HDF5 cache."""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__
from .certify import Certificate, FamilyData, certify_family
from .errors import CertificateError, EmptySetError, ScenarioError, StoreError
from .geometry import contains_polytope, inscribed_ellipsoid, intersection, support, translate
from .scenario import Corridor, Scenario, load_scenario
from .sets import Polytope, Zonotope
from .synthesis import Family, controllable_family, lqr_gain, max_rpi, min_rpi
from .synthesis.family import FacetBudgetError
from .tolerance import Tolerance, get_tolerance


@dataclass
class CorridorFamilies:
    """Everything the runtime needs for one corridor (all chain positions share the family)."""

    name: str
    entrance: np.ndarray
    exit: np.ndarray
    R_in: float
    R_fin: float
    region: Polytope            # O_free, position space
    Xc: Polytope                # X ∩ O_free, state space
    F: np.ndarray               # u = F (x − exit)
    family: Family              # T_0 … T_N
    ellipsoids: list            # In[T_j]
    certificate: Certificate
    coordination: dict          # axis, margin, gap, alpha_min, alpha_max, axial_max, width
    n_chain: int = 1
    terminal_info: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

    @property
    def sets(self) -> list:
        return self.family.sets


@dataclass
class GridTerminal:
    """The grid command governor's terminal pair: u = K (x − x̄), x − x̄ ∈ Ξ_0 (RPI)."""

    K: np.ndarray
    Xi0: Polytope
    vertices: np.ndarray


@dataclass
class Families:
    """The result of :func:`build`: per-corridor families, and where they are stored."""

    scenario: Scenario
    corridors: dict             # name -> CorridorFamilies
    grid: GridTerminal | None = None
    path: Path | None = None
    cache_hit: bool = False
    timings: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> CorridorFamilies:
        return self.corridors[name]


# ------------------------------------------------------------------ sets of the scenario
def state_box(sc: Scenario) -> Polytope:
    c = sc.constraints
    return Polytope.box(np.r_[c.arena_lower, -c.velocity_box], np.r_[c.arena_upper, c.velocity_box])


def polygon_polytope(V: np.ndarray) -> Polytope:
    """H-form of a counter-clockwise convex polygon."""
    E = np.roll(V, -1, axis=0) - V
    N = np.column_stack([E[:, 1], -E[:, 0]])
    return Polytope(N, np.sum(N * V, axis=1))


def lift_positions(P: Polytope, n: int) -> Polytope:
    return Polytope(np.hstack([P.A, np.zeros((P.n_facets, n - P.dim))]), P.b)


def input_set(sc: Scenario) -> Zonotope:
    return Zonotope.box(sc.constraints.input_box)


def disturbance_set(sc: Scenario) -> Zonotope:
    return Zonotope.box(sc.disturbance.box).linear_image(sc.disturbance.Bd)


def coordination_data(sc: Scenario, cor: Corridor, region: Polytope) -> dict:
    """Data of the platoon's linear separation constraint along the corridor axis (docs/method.md)."""
    d = sc.model.dim
    axis = cor.exit[:d] - cor.entrance[:d]
    axis = axis / np.linalg.norm(axis)
    Wpos = Zonotope.box(sc.disturbance.box).linear_image(sc.disturbance.Bd[:d])
    margin = float(Wpos.support(axis))                          # one-step disturbance reach along the axis
    if d == 2:
        perp = np.array([-axis[1], axis[0]])
        width = float(support(region, perp) + support(region, -perp))
    else:
        width = float(np.max(support(region, np.vstack([np.eye(d), -np.eye(d)]))) * 2)
    gap = sc.alpha_min + 2.0 * margin
    axial_max = float(np.sqrt(max(sc.alpha_max ** 2 - width ** 2, 0.0)))
    return {"axis": axis, "margin": margin, "gap": gap, "alpha_min": sc.alpha_min, "alpha_max": sc.alpha_max,
            "width": width, "axial_max": axial_max}


# ------------------------------------------------------------------ one corridor
def build_corridor(sc: Scenario, ci: int, tol: Tolerance | None = None, progress=None) -> CorridorFamilies:
    tol = get_tolerance(tol)
    cor = sc.corridors[ci]
    m = sc.model
    t0 = time.perf_counter()
    region = polygon_polytope(cor.region)
    Xc = intersection(state_box(sc), lift_positions(region, m.n))
    U = input_set(sc)
    W = disturbance_set(sc)
    F = lqr_gain(m.A, m.B, sc.terminal.Q, sc.terminal.R)
    AK = m.A + m.B @ F
    Ezu = np.vstack([np.eye(m.m), -np.eye(m.m)])
    Z = Polytope(np.vstack([Xc.A, Ezu @ F]),
                 np.concatenate([Xc.b - Xc.A @ cor.exit, np.tile(sc.constraints.input_box, 2)]))
    info = {"kind": sc.terminal.kind}
    try:
        if sc.terminal.kind == "max_rpi":
            O, kstar = max_rpi(AK, Z, W, tol=tol)
            info["k_star"] = kstar
        else:
            O, mi = min_rpi(AK, W, epsilon=sc.terminal.epsilon, tol=tol)
            info.update(mi)
            if not contains_polytope(Z, O, tol):
                raise EmptySetError("the minimal RPI approximation violates the constraints")
    except EmptySetError as exc:
        raise ScenarioError(f"terminal set of corridor {cor.name} is empty: {exc} "
                            f"(disturbance too large for the constraints)", file=sc.source,
                            key="disturbance.box") from None
    T0 = translate(O, cor.exit)
    t1 = time.perf_counter()

    def report(j, T):
        if progress:
            progress(f"{cor.name}: T_{j}: {T.n_facets} facets")

    try:
        fam = controllable_family(T0, m.A, m.B, U, W, Xc, cor.entrance, max_sets=cor.max_sets,
                                  max_facets=cor.max_facets, exit=cor.exit, tol=tol, progress=report)
    except FacetBudgetError as exc:
        raise ScenarioError(f"corridor {cor.name}: {exc}", file=sc.source,
                            key=f"corridors[{ci}].max_facets") from None
    t2 = time.perf_counter()
    ells = [inscribed_ellipsoid(T, tol) for T in fam.sets]
    t3 = time.perf_counter()
    cert = certify_family(family_data(sc, Xc, F, cor.exit, fam.sets, ells), tol=tol.cert)
    t4 = time.perf_counter()
    if not cert.passed:
        raise CertificateError(f"corridor {cor.name}: certificate failed ({', '.join(cert.failures)}; "
                               f"worst residual {cert.max_residual:.3g})")
    n_chain = len([u for lv in sc.team.levels for u in lv]) if sc.team else 1
    return CorridorFamilies(cor.name, cor.entrance, cor.exit, cor.R_in, cor.R_fin, region, Xc, F, fam, ells, cert,
                            coordination_data(sc, cor, region), n_chain, info,
                            {"terminal": t1 - t0, "families": t2 - t1, "ellipsoids": t3 - t2, "certificates": t4 - t3})


def family_data(sc: Scenario, Xc: Polytope, F, exit_, sets, ells) -> FamilyData:
    return FamilyData(A=sc.model.A, B=sc.model.B, Bd=sc.disturbance.Bd, d_box=sc.disturbance.box,
                      u_box=sc.constraints.input_box, Xc=(Xc.A, Xc.b), F=F, exit=exit_,
                      sets=[(T.A, T.b) for T in sets], centers=np.array([E.center for E in ells]),
                      shapes=np.array([E.shape for E in ells]))


def build_grid(sc: Scenario, tol: Tolerance | None = None) -> GridTerminal:
    """Ξ_0 = max RPI set of A + BK inside |p| <= position_box, the velocity box and K z ∈ U."""
    from .geometry import vertices
    m = sc.model
    K = lqr_gain(m.A, m.B, sc.grid.Q, sc.grid.R)
    box = Polytope.symmetric_box(np.r_[sc.grid.position_box, sc.constraints.velocity_box])
    E = np.vstack([np.eye(m.m), -np.eye(m.m)])
    Z = Polytope(np.vstack([box.A, E @ K]), np.r_[box.b, np.tile(sc.constraints.input_box, 2)])
    try:
        O, _ = max_rpi(m.A + m.B @ K, Z, disturbance_set(sc), tol=tol)
    except EmptySetError as exc:
        raise ScenarioError(f"grid terminal set is empty: {exc}", file=sc.source, key="grid.position_box") from None
    return GridTerminal(K, O, vertices(O, tol))


# ------------------------------------------------------------------ cache and entry point
def cache_dir() -> Path:
    return Path(os.environ.get("SETSYNTH_CACHE") or Path.home() / ".cache" / "setsynth")


def cache_key(sc: Scenario) -> str:
    import hashlib
    return hashlib.sha256(f"{sc.sha256()}:{__version__}".encode()).hexdigest()[:24]


def _stderr_progress():
    if sys.stderr.isatty():
        return lambda msg: print(f"\r\033[K{msg}", end="", file=sys.stderr, flush=True)
    return None


def build(scenario, output=None, *, force: bool = False, exact: bool = False, progress="auto",
          tol: Tolerance | None = None) -> Families:
    """Compute (or load from the cache) every corridor family of a scenario.

    Parameters
    ----------
    scenario : str, Path or Scenario
    output : str or Path, optional
        Write the families file here; without it, into the cache
        (``$SETSYNTH_CACHE``, default ``~/.cache/setsynth``), keyed by the
        hash of the validated scenario and the setsynth version.
    force : bool
        Rebuild even when an up-to-date file exists.
    exact : bool
        Add the rational-arithmetic re-check of the certificates.
    progress : "auto", None or callable(str)
        "auto": progress lines on stderr when it is a terminal.

    Returns
    -------
    Families

    Examples
    --------
    >>> fams = build("data/paper_fig3.yaml")                   # doctest: +SKIP
    >>> len(fams["C1"].sets), fams["C1"].family.stop_reason    # doctest: +SKIP
    """
    from .store import read_families, write_families
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if progress == "auto":
        progress = _stderr_progress()
    path = Path(output) if output is not None else cache_dir() / f"{cache_key(sc)}.h5"
    if not force and path.exists():
        try:
            fams = read_families(path, expect_sha=sc.sha256())
            if (not exact or all(c.certificate.exact for c in fams.corridors.values())):
                fams.cache_hit = True
                return fams
        except StoreError:
            pass  # corrupt, foreign or stale: rebuild, never trust
    t = time.perf_counter()
    corridors = {}
    for ci, cor in enumerate(sc.corridors):
        corridors[cor.name] = build_corridor(sc, ci, tol, progress)
    if exact:
        from .certify.exact import certify_exact
        for ci, cf in enumerate(corridors.values()):
            te = time.perf_counter()
            if progress:
                progress(f"{cf.name}: exact re-check (cdd GMP)")
            ok, resid = certify_exact(family_data(sc, cf.Xc, cf.F, cf.exit, cf.sets, cf.ellipsoids))
            cf.timings["exact"] = time.perf_counter() - te
            if not ok:
                raise CertificateError(f"corridor {cf.name}: exact certificate failed (worst residuals {resid})")
            cf.certificate.exact = True
            cf.certificate.details.update({f"exact_{k}": v for k, v in resid.items()})
    if progress:
        print(file=sys.stderr)
    fams = Families(sc, corridors, build_grid(sc, tol), path, False, {"total": time.perf_counter() - t})
    write_families(path, fams)
    return fams
