"""Certificates of product families, factor by factor (docs/method.md §3, "Product families").

A family whose every set is ``{x : H x <= h}`` with each row of ``H`` in one of a few mutually
orthogonal subspaces ``S_1 ⊕ … ⊕ S_r = R^n`` is a product ``P = ⊕_k P_k``, ``P_k ⊂ S_k``. Its
vertices are all sums of factor vertices (thousands in R⁶), but every check of METHOD §5 needs
only the factors:

* a support function of a product is the sum of the factors' (``inside_Xc``, ``nested``);
* when ``A S_k ⊆ S_k`` and ``B`` sends one input direction ``g_k`` into ``S_k`` and none of the
  others (``E_kᵀ B g_l = 0`` for ``l ≠ k``, the ``g_k`` orthonormal), a row of factor k sees only
  factor k of ``A x + B u`` and the input component ``c_k = g_k·u``. If every vertex ``y`` of every
  factor has a ``c_{k,y}`` with ``|c_{k,y}| <= h_k`` that reaches the target's factor k, and
  ``Σ_k |g_k[i]| h_k <= ū_i``, then every vertex ``x = Σ_k y_k`` of ``T_j`` reaches the target with
  ``u = Σ_k c_{k,y_k} g_k ∈ U``: one LP per set, over the ``h`` and the ``c`` together
  (``one_step``; sufficient, so sound);
* the RPI check of ``T_0`` under ``u = F (x − x_fin)`` splits likewise when ``(A + BF) S_k ⊆ S_k``;
  ``|F(x − x_fin)|_i`` is largest at a sum of the factors' extremes.

Everything is derived here from the raw arrays — the subspaces from the rows, the input directions
from ``B`` — and checked; nothing is taken from the construction. When a family is not of this
form, :func:`certify_product` returns None and the vertex certificate of :mod:`.checks` runs.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

_ORTH = 1e-10       # |cos| below this: orthogonal rows
_STRUCT = 1e-10     # relative residual of the structural identities (A S_k ⊆ S_k, …)


def factor_subspaces(H: np.ndarray) -> list | None:
    """Orthonormal bases ``E_k`` (n × r_k) of the subspaces the rows of ``H`` fall into, or None.

    Rows are grouped by non-orthogonality (connected components); the groups' spans are then
    mutually orthogonal. None unless they add up to ``R^n`` with at least two factors.
    """
    n = H.shape[1]
    Hn = H / np.linalg.norm(H, axis=1)[:, None]
    adj = np.abs(Hn @ Hn.T) > _ORTH
    k, lab = connected_components(csr_matrix(adj), directed=False)
    if k < 2:
        return None
    bases = []
    for c in range(k):
        _, s, Vt = np.linalg.svd(Hn[lab == c], full_matrices=False)
        r = int(np.sum(s > 1e-9 * s[0]))
        bases.append(Vt[:r].T)
    if sum(E.shape[1] for E in bases) != n:
        return None
    G = np.hstack(bases)
    if np.abs(G.T @ G - np.eye(n)).max() > 1e-9:
        return None
    return bases


def _assign(H: np.ndarray, bases) -> np.ndarray | None:
    """Factor index of each row of H (its normal lies in that subspace), or None."""
    Hn = H / np.linalg.norm(H, axis=1)[:, None]
    out = np.empty(len(H), int)
    for i, a in enumerate(Hn):
        res = [np.linalg.norm(a - E @ (E.T @ a)) for E in bases]
        k = int(np.argmin(res))
        if res[k] > 1e-9:
            return None
        out[i] = k
    return out


def _invariant(M, E) -> bool:
    ME = M @ E
    return float(np.linalg.norm(ME - E @ (E.T @ ME))) <= _STRUCT * max(1.0, float(np.linalg.norm(M)))


def _input_directions(B, bases):
    """Unit input directions ``g_k`` with ``B g_k ∈ S_k`` and ``E_lᵀ B g_k = 0`` (l ≠ k), or None."""
    m = B.shape[1]
    if len(bases) != m:
        return None
    g = []
    for E in bases:
        _, s, Vt = np.linalg.svd(E.T @ B)
        if np.sum(s > 1e-9 * max(1.0, s[0])) != 1:
            return None
        g.append(Vt[0])
    g = np.array(g)                                           # (r, m), rows g_k
    if np.abs(g @ g.T - np.eye(m)).max() > 1e-9:
        return None
    scale = max(1.0, float(np.linalg.norm(B)))
    for k, E in enumerate(bases):
        for l in range(len(bases)):
            if l != k and np.linalg.norm(E.T @ B @ g[l]) > _STRUCT * scale:
                return None
    return g


def _interval_completeness(H, h, V) -> float:
    """1-D factor: how far the LP extremes of ``{y : H y <= h}`` lie beyond the enumerated ends."""
    out = -np.inf
    for sgn in (1.0, -1.0):
        res = linprog([-sgn], A_ub=H, b_ub=h, bounds=[(None, None)], method="highs")
        if res.status != 0:
            return float("inf")
        out = max(out, float(sgn * res.x[0] - np.max(sgn * V[:, 0])))
    return out


class _Factored:
    """One set ``{x : H x <= h}`` split into factor polytopes ``{y : H_k E_k y <= h_k}``."""

    def __init__(self, H, h, bases, lab, cdd_vertices, vertex_completeness):
        self.rows = []
        self.verts = []
        self.worst_in = -np.inf
        self.worst_complete = -np.inf
        for k, E in enumerate(bases):
            Hk, hk = H[lab == k], h[lab == k]
            Hl = Hk @ E                                       # rows in factor coordinates
            V = cdd_vertices(Hl, hk)
            if E.shape[1] > 1 and vertex_completeness(Hl, hk, V) > 1e-9:     # float lost some: GMP
                V = cdd_vertices(Hl, hk, exact=True)
            self.worst_in = max(self.worst_in, float(np.max(V @ Hl.T - hk)))
            self.worst_complete = max(self.worst_complete, vertex_completeness(Hl, hk, V) if E.shape[1] > 1
                                      else _interval_completeness(Hl, hk, V))
            self.rows.append((Hk, hk))
            self.verts.append(V @ E.T)                        # factor vertices, in R^n

    def support(self, c) -> float:
        """``max c·x`` over the set: the sum of the factors' maxima."""
        return float(sum(np.max(V @ c) for V in self.verts))


def certify_product(fam, worst: dict, cdd_vertices, vertex_completeness, h_box_image) -> dict | None:
    """Fill ``worst`` (check -> worst residual) factor by factor; None when the family is no product.

    Parameters
    ----------
    fam : FamilyData
        Rows already normalised by the caller.
    worst : dict
        Updated in place.
    cdd_vertices, vertex_completeness, h_box_image : callables
        The vertex enumeration, completeness check and box support of :mod:`.checks`.

    Returns
    -------
    dict or None
        ``worst``, or None (nothing was checked: use the vertex certificate).
    """
    H0 = fam.sets[0][0]
    bases = factor_subspaces(H0)
    if bases is None:
        return None
    labs = []
    for H, _ in fam.sets:
        lab = _assign(H, bases)
        if lab is None or len(np.unique(lab)) != len(bases):
            return None
        labs.append(lab)
    AK = fam.A + fam.B @ fam.F
    if not all(_invariant(fam.A, E) and _invariant(AK, E) for E in bases):
        return None
    g = _input_directions(fam.B, bases)
    if g is None:
        return None
    sets = [_Factored(H, h, bases, lab, cdd_vertices, vertex_completeness)
            for (H, h), lab in zip(fam.sets, labs)]
    # The factors use the rows' projections E_kᵀa; the part r_a = a − E_kE_kᵀa they drop moves any
    # a·x, x in a set or its image, by at most ‖r_a‖·‖x‖. Such a family is a product only to
    # rounding: accept it when that is below 1e-10 m, and add the bound (times the largest gain
    # of the maps the checks apply) to every residual, so that no verdict depends on it.
    R = max(np.sqrt(sum(float(np.max(np.sum(V ** 2, axis=1))) for V in s.verts)) for s in sets)
    R = max(R, float(np.linalg.norm(fam.exit)))
    drift = max(float(np.max([np.linalg.norm(a - bases[k] @ (bases[k].T @ a)) for a, k in zip(H, lab)]))
                for (H, _), lab in zip(fam.sets, labs))
    eps = drift * 3.0 * R
    if eps > 1e-10:
        return None
    eps *= 1.0 + float(np.linalg.norm(fam.A, 2)) + float(np.linalg.norm(AK, 2))
    worst["vertices_in_set"] = max(s.worst_in for s in sets)
    worst["vertex_completeness"] = max(s.worst_complete for s in sets)
    # RPI of T_0 under u = F (x − exit), per factor; |F(x − exit)| at sums of factor extremes
    T0 = sets[0]
    r_rpi = -np.inf
    Fz_max, Fz_min = 0.0, 0.0
    for k, E in enumerate(bases):
        Hk, hk = T0.rows[k]
        P = E @ E.T
        Z = T0.verts[k] - P @ fam.exit                        # factor k of x − exit
        succ = Z @ AK.T + P @ fam.exit
        r_rpi = max(r_rpi, float(np.max(succ @ Hk.T + h_box_image(Hk, fam.Bd, fam.d_box) - hk)))
        FZ = Z @ fam.F.T
        Fz_max, Fz_min = Fz_max + FZ.max(axis=0), Fz_min + FZ.min(axis=0)
    r_u = float(np.max(np.maximum(Fz_max, -Fz_min) - fam.u_box))
    worst["rpi"] = max(r_rpi, r_u)
    Xh, Xb = fam.Xc
    worst["inside_Xc"] = max(max(s.support(c) - b for c, b in zip(Xh, Xb)) for s in sets)
    worst["nested"] = max([max(sets[j - 1].support(a) - b for a, b in zip(*fam.sets[j]))
                           for j in range(1, len(sets))], default=-np.inf)
    worst["one_step"] = max([_one_step_lp(fam, sets[j], sets[j - 1], bases, g, h_box_image)
                             for j in range(1, len(sets))], default=-np.inf)
    for key in ("vertices_in_set", "vertex_completeness", "rpi", "inside_Xc", "nested", "one_step"):
        worst[key] = float(worst[key]) + eps
    worst["product_drift"] = eps
    return worst


def _one_step_lp(fam, cur: _Factored, prev: _Factored, bases, g, h_box_image) -> float:
    """Smallest t such that every factor vertex of ``cur`` reaches ``prev ⊖ B_d D`` within t.

    Variables: ``h`` (one per factor), ``c`` (one per factor vertex), ``t``. Rows: for factor k,
    vertex y and target row (a, b): ``a·(A y) + (a·B g_k) c <= b − h_W(a) + t``; ``|c| <= h_k``;
    ``Σ_k |g_k[i]| h_k <= ū_i``.
    """
    r = len(bases)
    nv = [len(V) for V in cur.verts]
    off = np.r_[0, np.cumsum(nv)]
    ncol = r + off[-1] + 1                                    # h, c, t
    rows, rhs = [], []
    for k in range(r):
        Hk, hk = prev.rows[k]
        tight = hk - h_box_image(Hk, fam.Bd, fam.d_box)
        bg = Hk @ fam.B @ g[k]                                # (rows_k,)
        AY = cur.verts[k] @ fam.A.T @ Hk.T                    # (nv_k, rows_k)
        for i in range(nv[k]):
            R = np.zeros((len(hk), ncol))
            R[:, r + off[k] + i] = bg
            R[:, -1] = -1.0
            rows.append(R)
            rhs.append(tight - AY[i])
        C = np.zeros((2 * nv[k], ncol))
        idx = r + off[k] + np.arange(nv[k])
        C[np.arange(nv[k]), idx] = 1.0
        C[nv[k] + np.arange(nv[k]), idx] = -1.0
        C[:, k] = -1.0
        rows.append(C)
        rhs.append(np.zeros(2 * nv[k]))
    Uh = np.zeros((len(fam.u_box), ncol))
    Uh[:, :r] = np.abs(g).T
    rows.append(Uh)
    rhs.append(np.asarray(fam.u_box, float))
    c = np.zeros(ncol)
    c[-1] = 1.0
    bounds = [(0, None)] * r + [(None, None)] * (ncol - r)
    res = linprog(c, A_ub=csr_matrix(np.vstack(rows)), b_ub=np.concatenate(rhs), bounds=bounds, method="highs")
    return float(res.x[-1]) if res.status == 0 else float("inf")
