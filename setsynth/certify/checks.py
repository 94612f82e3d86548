"""Floating-point certificates, by LPs and vertex arithmetic written apart from the construction."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import csr_matrix, hstack as sp_hstack, identity, kron
from scipy.spatial import ConvexHull


@dataclass
class FamilyData:
    """Raw arrays of one family, as stored: sets ``{x : H_j x <= h_j}``, j = 0..N."""

    A: np.ndarray
    B: np.ndarray
    Bd: np.ndarray
    d_box: np.ndarray          # |d_k| <= d_box_k
    u_box: np.ndarray          # |u_k| <= u_box_k
    Xc: tuple                  # (H, h)
    F: np.ndarray
    exit: np.ndarray
    sets: list                 # [(H_j, h_j)]
    centers: np.ndarray        # (N+1, n)
    shapes: np.ndarray         # (N+1, n, n)


@dataclass
class Certificate:
    rpi: bool = False
    inside_Xc: bool = False
    one_step: bool = False
    nested: bool = False
    ellipsoid_inside: bool = False
    max_residual: float = float("inf")
    exact: bool = False
    details: dict = field(default_factory=dict)   # check -> worst residual
    failures: list = field(default_factory=list)
    method: str = "vertices"                      # "vertices", or "product" (factor by factor, .product)

    @property
    def passed(self) -> bool:
        return self.rpi and self.inside_Xc and self.one_step and self.nested and self.ellipsoid_inside


def h_box_image(dirs: np.ndarray, M: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Support of ``{M d : |d| <= half}`` along the rows of ``dirs``."""
    return np.abs(dirs @ M) @ half


def cdd_vertices(H: np.ndarray, h: np.ndarray, exact: bool = False) -> np.ndarray:
    """Vertices of ``{x : H x <= h}`` by cddlib: float first, GMP rationals if float fails.

    cddlib in float mode may also return an incomplete list without an error (thin sets of many
    facets); callers check completeness and call again with ``exact=True``.
    """
    import cdd
    rows = np.hstack([h[:, None], -H])
    try:
        if exact:
            raise RuntimeError("exact arithmetic asked for")
        mat = cdd.matrix_from_array(rows.tolist(), rep_type=cdd.RepType.INEQUALITY)
        G = np.array(cdd.copy_generators(cdd.polyhedron_from_matrix(mat)).array, dtype=float)
    except RuntimeError:   # "numerical inconsistency" (or exact asked for): redo exactly
        from fractions import Fraction
        import cdd.gmp
        mat = cdd.gmp.matrix_from_array([[Fraction(float(v)) for v in r] for r in rows],
                                        rep_type=cdd.RepType.INEQUALITY)
        G = np.array([[float(v) for v in r] for r in cdd.gmp.copy_generators(cdd.gmp.polyhedron_from_matrix(mat)).array])
    if G.size == 0 or np.any(G[:, 0] == 0):
        raise ValueError("set is empty or unbounded")
    return G[:, 1:] / G[:, :1]


def vertex_completeness(H, h, V) -> float:
    """Worst ``max_{x∈P} g·x − γ`` over the facets (g, γ) of conv(V): <= 0 iff P ⊆ conv(V)."""
    c = V.mean(axis=0)                                       # hull about the centroid: rounding does not
    hull = ConvexHull(V - c)                                 # grow with the distance from the origin
    eq = np.unique(np.round(hull.equations, 9), axis=0)      # merge Qhull's simplicial pieces of one facet
    G, gam = eq[:, :-1], -eq[:, -1] + eq[:, :-1] @ c
    k, n = G.shape
    # one block LP: max Σ g_i·x_i over x_i ∈ P (separable, so each block is its own optimum)
    Aub = kron(identity(k, format="csr"), csr_matrix(H), format="csr")
    bub = np.tile(h, k)
    res = linprog(-G.ravel(), A_ub=Aub, b_ub=bub, bounds=(None, None), method="highs")
    if res.status != 0:
        return float("inf")
    X = res.x.reshape(k, n)
    return float(np.max(np.sum(G * X, axis=1) - gam))


def one_step_residuals(fam: FamilyData, V: np.ndarray, Hn: np.ndarray, hn: np.ndarray) -> np.ndarray:
    """For each vertex v: ``min_{u∈U} max_i [Hn(Av + Bu) − hn]_i`` (<= 0: an admissible u reaches the target)."""
    m = fam.B.shape[1]
    k = len(V)
    HB = Hn @ fam.B
    r = len(hn)
    block = sp_hstack([csr_matrix(HB), csr_matrix(-np.ones((r, 1)))], format="csr")
    Aub = kron(identity(k, format="csr"), block, format="csr")
    bub = (hn[None, :] - V @ (Hn @ fam.A).T).ravel()
    c = np.tile(np.r_[np.zeros(m), 1.0], k)
    bounds = [(-ub, ub) for ub in fam.u_box] + [(None, None)]
    res = linprog(c, A_ub=Aub, b_ub=bub, bounds=bounds * k, method="highs")
    if res.status != 0:
        return np.full(k, np.inf)
    return res.x.reshape(k, m + 1)[:, -1]


def _vertex_checks(fam: FamilyData, norm: list, Xh, Xb, worst: dict) -> None:
    """Every check of METHOD §5 on the vertices of the sets (any polytope; fills ``worst``)."""
    verts = []
    for j, (H, h) in enumerate(norm):
        V = cdd_vertices(H, h)
        if vertex_completeness(H, h, V) > 1e-9:          # cddlib float lost vertices silently: redo in GMP
            V = cdd_vertices(H, h, exact=True)
        worst.setdefault("vertices_in_set", -np.inf)
        worst["vertices_in_set"] = max(worst["vertices_in_set"], float(np.max(V @ H.T - h)))
        worst.setdefault("vertex_completeness", -np.inf)
        worst["vertex_completeness"] = max(worst["vertex_completeness"], vertex_completeness(H, h, V))
        verts.append(V)
    # RPI of T0 under u = F (x − exit)
    H0, h0 = norm[0]
    V0 = verts[0]
    AK = fam.A + fam.B @ fam.F
    succ = (V0 - fam.exit) @ AK.T + fam.exit
    r_rpi = float(np.max(succ @ H0.T + h_box_image(H0, fam.Bd, fam.d_box) - h0))
    r_u = float(np.max(np.abs((V0 - fam.exit) @ fam.F.T) - fam.u_box))
    worst["rpi"] = max(r_rpi, r_u)
    # inside Xc
    worst["inside_Xc"] = max(float(np.max(V @ Xh.T - Xb)) for V in verts)
    # nested
    worst["nested"] = max([float(np.max(verts[j - 1] @ norm[j][0].T - norm[j][1])) for j in range(1, len(verts))],
                          default=-np.inf)
    # one step: every vertex of T_j reaches T_{j-1} ⊖ B_d D
    r1 = -np.inf
    for j in range(1, len(verts)):
        Hn, hn = norm[j - 1]
        hn_t = hn - h_box_image(Hn, fam.Bd, fam.d_box)
        r1 = max(r1, float(np.max(one_step_residuals(fam, verts[j], Hn, hn_t))))
    worst["one_step"] = r1


def certify_family(fam: FamilyData, tol: float = 1e-6, method: str = "auto") -> Certificate:
    """Check every property of METHOD §5; residuals are in state units (row-normalised).

    Parameters
    ----------
    method : {"auto", "vertices", "product"}
        ``vertices``: on the vertices of every set (any polytope); ``product``: factor by factor
        (:mod:`.product`; the family must be a product of the form checked there, else every
        check fails); ``auto``: product when the family is one, else vertices.
    """
    cert = Certificate()
    norm = [(H / np.linalg.norm(H, axis=1)[:, None], h / np.linalg.norm(H, axis=1)) for H, h in fam.sets]
    Xh, Xb = fam.Xc
    s = np.linalg.norm(Xh, axis=1)
    Xh, Xb = Xh / s[:, None], Xb / s
    worst = {}
    from .product import certify_product
    product = None
    if method != "vertices":
        product = certify_product(FamilyData(**{**fam.__dict__, "sets": norm, "Xc": (Xh, Xb)}), worst, cdd_vertices,
                                  vertex_completeness, h_box_image)
    cert.method = "product" if product is not None else "vertices"
    if product is None and method == "product":
        worst.update({k: float("inf") for k in ("vertices_in_set", "vertex_completeness", "rpi", "inside_Xc",
                                                  "nested", "one_step")})
    elif product is None:
        _vertex_checks(fam, norm, Xh, Xb, worst)
    # ellipsoids inside their polytopes
    re = -np.inf
    for j, (H, h) in enumerate(norm):
        c, P = fam.centers[j], fam.shapes[j]
        sup = H @ c + np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", H, P, H), 0.0))
        re = max(re, float(np.max(sup - h)))
        if np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) <= 0:
            re = np.inf
    worst["ellipsoid_inside"] = re
    complete = worst["vertex_completeness"] <= tol and worst["vertices_in_set"] <= tol
    cert.rpi = complete and worst["rpi"] <= tol
    cert.inside_Xc = complete and worst["inside_Xc"] <= tol
    cert.one_step = complete and worst["one_step"] <= tol
    cert.nested = complete and worst["nested"] <= tol
    cert.ellipsoid_inside = worst["ellipsoid_inside"] <= tol
    cert.details = worst
    cert.max_residual = float(max(worst[k] for k in ("rpi", "inside_Xc", "one_step", "nested", "ellipsoid_inside",
                                                     "vertex_completeness", "vertices_in_set")))
    cert.failures = [k for k, v in worst.items() if not v <= tol]
    return cert
