"""The offline pipeline (METHOD §1, steps 1-7): scenario -> certified families -> HDF5 cache."""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .certify import FamilyData, certify_family
from .errors import (
    CertificateError,
    EmptySetError,
    FacetBoundError,
    MissingDependencyError,
    RegionBoxError,
    ScenarioError,
    StoreError,
)
from .family_types import CorridorFamilies, Families, GridTerminal, TypeFamilies, state_box
from .geometry import contains_polytope, inscribed_ellipsoid, intersection, support, translate
from .scenario import Corridor, Scenario, load_scenario
from .sets import Polytope, Zonotope
from .synthesis import controllable_family, lqr_gain, max_rpi, min_rpi, one_step_set
from .synthesis.frame import axis_form, frame_family
from .tolerance import Tolerance, get_tolerance


# ------------------------------------------------------------------ sets of the scenario
def polygon_polytope(V: np.ndarray) -> Polytope:
    """H-form of a counter-clockwise convex polygon.

    Parameters
    ----------
    V : ndarray, shape (k, 2)
        Vertices, counter-clockwise (as :func:`setsynth.scenario.validate` stores them).

    Returns
    -------
    Polytope
        ``{p : N p <= N·V}``, one row per edge (outward normals, not normalised).
    """
    E = np.roll(V, -1, axis=0) - V
    N = np.column_stack([E[:, 1], -E[:, 0]])
    return Polytope(N, np.sum(N * V, axis=1))


def region_polytope(points: np.ndarray, tol: Tolerance | None = None) -> Polytope:
    """H-form of a corridor region or obstacle as the scenario stores it.

    Parameters
    ----------
    points : ndarray, shape (k, 2) or (k, 3)
        2-D: the polygon's vertices, counter-clockwise; 3-D: points whose convex hull is the set.
    tol : Tolerance, optional

    Returns
    -------
    Polytope
        2-D: :func:`polygon_polytope` (one row per edge); 3-D: the hull's facets (Qhull, coplanar
        triangles merged), unit rows.
    """
    V = np.asarray(points, float)
    if V.shape[1] == 2:
        return polygon_polytope(V)
    from .geometry import hull
    return hull(V, tol)[0]


def lift_positions(P: Polytope, n: int) -> Polytope:
    """``P × R^(n − dim)``: a position-space set as a state-space set (velocity unconstrained).

    Parameters
    ----------
    P : Polytope
        Dimension ``dim``.
    n : int
        State dimension (``n >= dim``).

    Returns
    -------
    Polytope
        Dimension n.
    """
    return Polytope(np.hstack([P.A, np.zeros((P.n_facets, n - P.dim))]), P.b)


def input_set(sc: Scenario) -> Zonotope:
    """U = {u : |u_k| <= input_box_k}, a box zonotope of dimension m."""
    return Zonotope.box(sc.constraints.input_box)


def disturbance_set(sc: Scenario) -> Zonotope:
    """B_d D, the disturbance as it enters the state: a zonotope of dimension n."""
    return Zonotope.box(sc.disturbance.box).linear_image(sc.disturbance.Bd)


def coordination_data(sc: Scenario, cor: Corridor, region: Polytope) -> dict:
    """Data of the platoon's linear separation constraint along the corridor axis (docs/method.md).

    Returns
    -------
    dict
        ``axis`` (ndarray, shape (dim,), unit), ``margin`` (one-step disturbance reach along the
        axis, m), ``gap`` (``alpha_min + 2 margin``), ``alpha_min``, ``alpha_max``, ``width``
        (region width across the axis), ``axial_max`` (m).
    """
    d = sc.model.dim
    axis = cor.exit[:d] - cor.entrance[:d]
    axis = axis / np.linalg.norm(axis)
    Wpos = Zonotope.box(sc.disturbance.box).linear_image(sc.disturbance.Bd[:d])
    margin = float(Wpos.support(axis))                          # one-step disturbance reach along the axis
    if d == 2:
        perp = np.array([-axis[1], axis[0]])
        width = float(support(region, perp) + support(region, -perp))
    else:       # the diameter of the region's projection onto the plane normal to the axis
        Q = np.asarray(cor.region, float)
        Q = Q - np.outer(Q @ axis, axis)
        width = float(np.max(np.linalg.norm(Q[:, None] - Q[None], axis=2)))
    gap = sc.alpha_min + 2.0 * margin
    axial_max = float(np.sqrt(max(sc.alpha_max ** 2 - width ** 2, 0.0)))
    return {"axis": axis, "margin": margin, "gap": gap, "alpha_min": sc.alpha_min, "alpha_max": sc.alpha_max,
            "width": width, "axial_max": axial_max}


# ------------------------------------------------------------------ one corridor
def build_corridor(sc: Scenario, ci: int, tol: Tolerance | None = None, progress=None,
                   volume_ratios: str = "sample") -> CorridorFamilies:
    """Terminal set, controllable family, inner ellipsoids and certificates of corridor ``ci``.

    Parameters
    ----------
    sc : Scenario
    ci : int
        Index into ``sc.corridors``.
    tol : Tolerance, optional
    progress : callable(str), optional
        Called once per computed set.
    volume_ratios : {"sample", "all", "none"}
        Which sets get ``vol(T_j) / vol(exact one-step set)`` computed (:func:`_volume_ratios`):
        ``sample`` is ``T_1``, the middle set and the last.

    Returns
    -------
    CorridorFamilies

    Raises
    ------
    ScenarioError
        The terminal set is empty (a disturbance too large for the constraints).
    CertificateError
        A set failed its certificate.
    """
    tol = get_tolerance(tol)
    cor = sc.corridors[ci]
    m = sc.model
    t0 = time.perf_counter()
    region = region_polytope(cor.region, tol)
    Xc = intersection(state_box(sc), lift_positions(region, m.n))
    U = input_set(sc)
    W = disturbance_set(sc)

    def report(j, T):
        if progress:
            progress(f"{cor.name}: T_{j}: {T.n_facets} facets")

    form = axis_form(m.A, m.B) if cor.synthesis != "exact" else None
    if cor.synthesis == "frame" and form is None:
        raise ScenarioError(f"corridor {cor.name}: synthesis 'frame' needs a model of per-axis form "
                            f"(A = A1 ⊗ I, B = B1 ⊗ I, as the double integrator)", file=sc.source,
                            key=f"corridors[{ci}].synthesis")
    frame = None
    try:
        if form is not None:
            arena = Polytope.box(sc.constraints.arena_lower, sc.constraints.arena_upper)
            try:
                F, fam, info, frame = frame_family(
                    form, sc.disturbance.Bd, sc.disturbance.box, sc.constraints.input_box,
                    sc.constraints.velocity_box, intersection(region, arena), cor.entrance, cor.exit,
                    Qw=sc.terminal.Q, Rw=sc.terminal.R, terminal_kind=sc.terminal.kind,
                    epsilon=sc.terminal.epsilon, max_sets=cor.max_sets, max_facets=cor.max_facets, tol=tol,
                    progress=report)
            except EmptySetError as exc:                 # (a facet bound the frame cannot keep, the
                if cor.synthesis == "frame" or m.n > 4:  # exact recursion cannot either: no fallback;
                    raise                                # nor in 3-D, where it takes hours)
                fam, why = None, str(exc)
            else:
                why = f"the frame family stopped {fam.stop_reason} without covering the entrance"
            t2 = time.perf_counter()
            t1 = t2 - (frame.seconds["families"] if frame is not None else 0.0)
            if cor.synthesis == "auto" and (fam is None or fam.stop_reason != "covered") and m.n <= 4:
                # auto: the frame's inner boxes may be too small for this region (or its terminal
                # set empty): the exact recursion may still cover; it is tried, and the reason kept
                frame_result = (F, fam, info, frame) if fam is not None else None
                try:
                    F2, O, info2 = _terminal_exact(sc, cor, Xc, W, tol)
                    t1 = time.perf_counter()
                    fam2 = controllable_family(translate(O, cor.exit), m.A, m.B, U, W, Xc, cor.entrance,
                                               max_sets=cor.max_sets, max_facets=cor.max_facets or "default",
                                               tol=tol,
                                               progress=report)
                except (EmptySetError, FacetBoundError):
                    if frame_result is None:
                        raise
                    fam2 = None
                t2 = time.perf_counter()
                if fam2 is not None and (frame_result is None or fam2.stop_reason == "covered"):
                    F, fam, info, frame = F2, fam2, {**info2, "frame_fallback": why}, None
                else:
                    assert frame_result is not None          # (fam2 is None only when frame_result is not)
                    F, fam, info, frame = frame_result
        else:
            F, O, info = _terminal_exact(sc, cor, Xc, W, tol)
            t1 = time.perf_counter()
            fam = controllable_family(translate(O, cor.exit), m.A, m.B, U, W, Xc, cor.entrance,
                                      max_sets=cor.max_sets, max_facets=cor.max_facets or "default", tol=tol,
                                      progress=report)
            t2 = time.perf_counter()
    except RegionBoxError as exc:
        raise ScenarioError(f"corridor {cor.name}: {exc} (synthesis: frame; synthesis: exact uses the whole "
                            f"region)", file=sc.source, key=f"corridors[{ci}].region") from None
    except EmptySetError as exc:
        if frame is None and form is not None and cor.synthesis == "frame":
            raise ScenarioError(f"terminal set of corridor {cor.name} is empty in its frame (inner input and "
                                f"velocity boxes, outer disturbance: docs/method.md §1.1): {exc}; "
                                f"synthesis: exact may still have one", file=sc.source,
                                key=f"corridors[{ci}].synthesis") from None
        raise ScenarioError(f"terminal set of corridor {cor.name} is empty: {exc} "
                            f"(disturbance too large for the constraints)", file=sc.source,
                            key="disturbance.box") from None
    except FacetBoundError as exc:
        raise ScenarioError(f"corridor {cor.name}: {exc}", file=sc.source, key=f"corridors[{ci}].max_facets") from None
    exact = (lambda j: j >= 1) if frame is None else frame.exact_step
    N = len(fam) - 1
    wanted = {"all": range(1, N + 1), "none": (), "sample": sorted({1, (N + 1) // 2, N} - {0})}[volume_ratios]
    fam.volume_ratio = _volume_ratios(fam, m.A, m.B, U, W, Xc, tol, exact=exact, which=set(wanted))
    t2v = time.perf_counter()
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
                            {"terminal": t1 - t0, "families": t2 - t1, "volume_ratio": t2v - t2,
                             "ellipsoids": t3 - t2v, "certificates": t4 - t3}, frame)


def _terminal_exact(sc: Scenario, cor: Corridor, Xc: Polytope, W: Zonotope, tol: Tolerance):
    """Terminal gain and set of the exact path (state space, deviation coordinates)."""
    m = sc.model
    F = lqr_gain(m.A, m.B, sc.terminal.Q, sc.terminal.R)
    AK = m.A + m.B @ F
    Ezu = np.vstack([np.eye(m.m), -np.eye(m.m)])
    Z = Polytope(np.vstack([Xc.A, Ezu @ F]),
                 np.concatenate([Xc.b - Xc.A @ cor.exit, np.tile(sc.constraints.input_box, 2)]))
    info = {"kind": sc.terminal.kind, "synthesis": "exact"}
    if sc.terminal.kind == "max_rpi":
        O, kstar = max_rpi(AK, Z, W, tol=tol)
        info["k_star"] = kstar
    else:
        O, mi = min_rpi(AK, W, epsilon=sc.terminal.epsilon, tol=tol)
        info.update(mi)
        if not contains_polytope(Z, O, tol):
            raise EmptySetError("the minimal RPI approximation violates the constraints")
    return F, O, info


def _volume_ratios(fam, A, B, U: Zonotope, W: Zonotope, Xc: Polytope, tol: Tolerance | None = None,
                   max_dim: int = 4, exact=lambda j: False, which=None) -> list:
    """``vol(T_j) / vol(exact one-step set of T_{j−1})`` per set (NaN for ``T_0`` and above ``max_dim``).

    The exact set is :func:`setsynth.synthesis.one_step_set` of the stored ``T_{j−1}`` with the
    true U, B_d D and X_c; computing it is what the frame construction avoids, so it is done only
    in dimension ``<= max_dim`` (one step, not a recursion: affordable there). Sets that are the
    exact one-step set by construction (``exact(j)``: the exact recursion, or a frame step of
    docs/method.md §1.1 Lemma 1) get 1 without computing; sets not in ``which`` (all by default)
    get NaN.

    Returns
    -------
    list of float
        One per set; 1 means nothing was lost in that step.
    """
    from .geometry import volume
    out = [float("nan")]
    for j in range(1, len(fam.sets)):
        if exact(j):
            out.append(1.0)
            continue
        if fam.sets[j].dim > max_dim or (which is not None and j not in which):
            out.append(float("nan"))
            continue
        S = one_step_set(fam.sets[j - 1], A, B, U, W, Xc, tol)
        vj = fam.volumes[j] if j < len(fam.volumes) else volume(fam.sets[j], tol)
        vs = volume(S, tol)
        out.append(float(vj / vs) if vs > 0 else float("nan"))
    return out


def family_data(sc: Scenario, Xc: Polytope, F, exit_, sets, ells) -> FamilyData:
    """The raw arrays the certificates check (:mod:`setsynth.certify`), from built objects.

    Parameters
    ----------
    sc : Scenario
    Xc : Polytope
        Dimension n.
    F : ndarray, shape (m, n)
    exit_ : ndarray, shape (n,)
    sets : list of Polytope
        ``T_0 … T_N``.
    ells : list of Ellipsoid
        One per set.

    Returns
    -------
    FamilyData
    """
    return FamilyData(A=sc.model.A, B=sc.model.B, Bd=sc.disturbance.Bd, d_box=sc.disturbance.box,
                      u_box=sc.constraints.input_box, Xc=(Xc.A, Xc.b), F=F, exit=exit_,
                      sets=[(T.A, T.b) for T in sets], centers=np.array([E.center for E in ells]),
                      shapes=np.array([E.shape for E in ells]))


def build_grid(sc: Scenario, tol: Tolerance | None = None) -> GridTerminal:
    """Ξ_0 = max RPI set of A + BK inside |p| <= position_box, the velocity box and K z ∈ U.

    Returns
    -------
    GridTerminal

    Raises
    ------
    ScenarioError
        Ξ_0 is empty (``grid.position_box`` too small for the disturbance).
    """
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


def build_type(sc: Scenario, name: str, tol: Tolerance | None = None, progress=None,
               volume_ratios: str = "sample") -> TypeFamilies:
    """Every corridor family and the grid terminal pair of UAV type ``name`` (heterogeneous teams).

    The type's view of the scenario (:meth:`Scenario.type_view`: its model, boxes and disturbance
    in place of the top level's) goes through the unchanged :func:`build_corridor` and
    :func:`build_grid`, so a type's families are built and certified exactly as the top level's.

    Parameters
    ----------
    sc : Scenario
    name : str
        A name in ``sc.types``.
    tol : Tolerance, optional
    progress : callable(str), optional
    volume_ratios : {"sample", "all", "none"}
        As in :func:`build_corridor`.

    Returns
    -------
    TypeFamilies

    Raises
    ------
    ScenarioError
        A set of the type is empty; the key names the type (``types.NAME.disturbance.box``, …).
    CertificateError
        A set of the type failed its certificate.
    """
    view = sc.type_view(name)
    report = (lambda msg: progress(f"[{name}] {msg}")) if progress else None
    try:
        corridors = {cor.name: build_corridor(view, ci, tol, report, volume_ratios)
                     for ci, cor in enumerate(view.corridors)}
        grid = build_grid(view, tol)
    except ScenarioError as exc:               # corridor keys are shared by every type: keep them as they are
        key = exc.key if exc.key and exc.key.startswith("corridors") else \
            (f"types.{name}.{exc.key}" if exc.key else f"types.{name}")
        raise ScenarioError(f"type {name}: {exc.reason}", file=sc.source, key=key) from None
    except CertificateError as exc:
        raise CertificateError(f"type {name}: {exc}") from None
    return TypeFamilies(name, corridors, grid)


# ------------------------------------------------------------------ cache and entry point
#: Python modules of the ``engine`` extra (pip name in parentheses) that a build needs.
ENGINE_MODULES = {"cdd": "pycddlib", "cvxpy": "cvxpy", "clarabel": "clarabel", "highspy": "highspy"}


def require_engine() -> None:
    """Raise a one-line :class:`MissingDependencyError` if an engine library is not installed.

    Raises
    ------
    MissingDependencyError
        Naming the missing packages and the extra that installs them.
    """
    import importlib.util
    missing = []
    for mod, pip_name in ENGINE_MODULES.items():
        try:
            found = importlib.util.find_spec(mod) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            missing.append(pip_name)
    if missing:
        raise MissingDependencyError(f"building families needs the engine libraries ({', '.join(missing)} "
                                     f"missing): pip install 'setsynth[engine]'")


def cache_dir() -> Path:
    """The families cache folder: ``$SETSYNTH_CACHE``, default ``~/.cache/setsynth``."""
    return Path(os.environ.get("SETSYNTH_CACHE") or Path.home() / ".cache" / "setsynth")


def cache_key(sc: Scenario) -> str:
    """Cache file stem: the offline hash of the scenario and the setsynth version (24 hex digits)."""
    import hashlib
    return hashlib.sha256(f"{sc.offline_sha256()}:{__version__}".encode()).hexdigest()[:24]


def families_path(sc: Scenario, output=None) -> Path:
    """Where :func:`build` writes (``output``, or the cache file of the scenario)."""
    return Path(output) if output is not None else cache_dir() / f"{cache_key(sc)}.h5"


def _stderr_progress():
    if sys.stderr.isatty():
        return lambda msg: print(f"\r\033[K{msg}", end="", file=sys.stderr, flush=True)
    return None


def build(scenario, output=None, *, force: bool = False, exact: bool = False, progress="auto",
          tol: Tolerance | None = None, volume_ratios: str = "sample") -> Families:
    """Compute (or load from the cache) every corridor family of a scenario.

    Parameters
    ----------
    scenario : str, Path or Scenario
    output : str or Path, optional
        Write the families file here; without it, into the cache
        (``$SETSYNTH_CACHE``, default ``~/.cache/setsynth``), keyed by
        :meth:`Scenario.offline_sha256 <setsynth.scenario.Scenario.offline_sha256>` (only the part
        of the scenario the families depend on) and the setsynth version.
    force : bool
        Rebuild even when an up-to-date file exists.
    exact : bool
        Add the rational-arithmetic re-check of the certificates.
    progress : "auto", None or callable(str)
        "auto": progress lines on stderr when it is a terminal.
    tol : Tolerance, optional
    volume_ratios : {"sample", "all", "none"}
        See :func:`build_corridor`.

    Returns
    -------
    Families
        ``.scenario`` is the scenario asked for, also on a cache hit.

    Raises
    ------
    ScenarioError
        Invalid scenario, or one whose sets are empty (e.g. a disturbance too large).
    OutputPathError
        ``output`` (or the cache folder) cannot be written: checked before any work.
    MissingDependencyError
        A build is needed and an engine library is missing.
    CertificateError
        A computed set failed its certificate (nothing is written).

    Examples
    --------
    >>> fams = build("data/paper_fig3.yaml")                   # doctest: +SKIP
    >>> len(fams["C1"].sets), fams["C1"].family.stop_reason    # doctest: +SKIP
    (22, 'covered')
    """
    from .store import check_output, read_families, write_families
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if progress == "auto":
        progress = _stderr_progress()
    path = families_path(sc, output)
    check_output(path, create_parents=output is None)
    if not force and path.exists():
        try:
            fams = read_families(path, expect_offline_sha=sc.offline_sha256())
            if (not exact or all(c.certificate.exact for _, c in fams.all_corridor_families())):
                fams.cache_hit = True
                fams.scenario = sc
                return fams
        except StoreError:
            pass  # corrupt, foreign or stale: rebuild, never trust
    require_engine()
    t = time.perf_counter()
    corridors = {}
    for ci, cor in enumerate(sc.corridors):
        corridors[cor.name] = build_corridor(sc, ci, tol, progress, volume_ratios)
    types = {name: build_type(sc, name, tol, progress, volume_ratios) for name in sc.type_names()}
    if exact:
        from .certify.exact import certify_exact
        views = {name: sc.type_view(name) for name in types}
        families = [(None, cf) for cf in corridors.values()] + [(n, cf) for n, tf in types.items()
                                                                 for cf in tf.corridors.values()]
        for tname, cf in families:
            te = time.perf_counter()
            what = cf.name if tname is None else f"{cf.name} [{tname}]"
            if progress:
                progress(f"{what}: exact re-check (cdd GMP)")
            ok, resid = certify_exact(family_data(views.get(tname, sc), cf.Xc, cf.F, cf.exit, cf.sets,
                                                  cf.ellipsoids))
            cf.timings["exact"] = time.perf_counter() - te
            if not ok:
                raise CertificateError(f"corridor {what}: exact certificate failed (worst residuals {resid})")
            cf.certificate.exact = True
            cf.certificate.details.update({f"exact_{k}": v for k, v in resid.items()})
    if progress:
        print(file=sys.stderr)
    fams = Families(sc, corridors, build_grid(sc, tol), path, False, {"total": time.perf_counter() - t}, types)
    write_families(path, fams)
    return fams
