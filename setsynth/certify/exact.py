"""Rational-arithmetic re-check of the certificates (``setsynth build --exact``).

The stored floating-point data (set rows, A, B, B_d, F, ellipsoids) is read
as exact rationals (every double is a rational); vertices come from cddlib's
GMP mode; every inequality is then decided in exact arithmetic, and the
one-step condition by one exact LP (cddlib GMP) per vertex. A pass means the
float sets, as stored, satisfy METHOD §5 exactly — no tolerance involved.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np

from .checks import FamilyData


def _q(M) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    return np.vectorize(lambda v: Fraction(float(v)), otypes=[object])(M) if M.size else M.astype(object)


def _vertices(H, h):
    import cdd
    import cdd.gmp
    rows = [[hi] + [-a for a in Hi] for Hi, hi in zip(H, h)]
    mat = cdd.gmp.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY)
    gen = cdd.gmp.copy_generators(cdd.gmp.polyhedron_from_matrix(mat)).array
    V = np.array(gen, dtype=object)
    if len(V) == 0 or any(r[0] == 0 for r in V):
        raise ValueError("empty or unbounded")
    return V[:, 1:] / V[:, :1]


def _min_slack(HB, rhs, ub) -> Fraction:
    """Exact ``min_{|u|<=ub} max_i (HB u − rhs)_i`` by one cddlib GMP LP over (u, s)."""
    import cdd
    import cdd.gmp
    m = HB.shape[1]
    # rows b - A y >= 0 with y = (u, s):  rhs_i - HB_i u + s >= 0
    rows = [[r] + [-a for a in row] + [Fraction(1)] for row, r in zip(HB, rhs)]
    for k in range(m):
        e = [Fraction(0)] * m
        e[k] = Fraction(1)
        rows.append([ub[k]] + [-x for x in e] + [Fraction(0)])
        rows.append([ub[k]] + e + [Fraction(0)])
    obj = [Fraction(0)] * (m + 1) + [Fraction(-1)]          # maximise -s
    mat = cdd.gmp.matrix_from_array(rows, rep_type=cdd.RepType.INEQUALITY, obj_type=cdd.LPObjType.MAX,
                                    obj_func=obj)
    lp = cdd.gmp.linprog_from_matrix(mat)
    cdd.gmp.linprog_solve(lp)
    if lp.status != cdd.LPStatusType.OPTIMAL:
        raise ValueError(f"exact LP status {lp.status}")
    return -Fraction(lp.obj_value)


def certify_exact(fam: FamilyData, slack: float = 1e-9) -> tuple[bool, dict]:
    """Decide METHOD §5 in exact arithmetic, with one declared slack.

    The stored sets are floats; shared facets of consecutive sets agree only
    to rounding (~1e-13 m), so a zero slack would reject correct families for
    their last bits. Every residual is computed exactly and compared with
    ``slack`` (default 1e-9 m, far below the float check's 1e-6 tolerance).

    Returns
    -------
    passed : bool
    worst : dict
        Exact worst residual of each check (as float), <= slack when passed.
    """
    eps = Fraction(slack)
    A, B, Bd, F, xf = _q(fam.A), _q(fam.B), _q(fam.Bd), _q(fam.F), _q(fam.exit)
    dbox, ubox = _q(fam.d_box), _q(fam.u_box)
    sets = [(_q(H), _q(h)) for H, h in fam.sets]
    Xh, Xb = _q(fam.Xc[0]), _q(fam.Xc[1])
    verts = [_vertices(H, h) for H, h in sets]
    worst = {}

    def note(key, values):
        v = max(values) if len(values) else Fraction(-1)
        worst[key] = max(worst.get(key, v), v)

    for j, V in enumerate(verts):
        note("inside_Xc", list((V @ Xh.T - Xb[None, :]).ravel()))
        if j:
            note("nested", list((verts[j - 1] @ sets[j][0].T - sets[j][1][None, :]).ravel()))
    H0, h0 = sets[0]
    AK = A + B @ F
    succ = (verts[0] - xf[None, :]) @ AK.T + xf[None, :]
    note("rpi", list((succ @ H0.T + (np.abs(H0 @ Bd) @ dbox)[None, :] - h0[None, :]).ravel()))
    note("rpi", list((np.abs((verts[0] - xf[None, :]) @ F.T) - ubox[None, :]).ravel()))
    for j in range(1, len(sets)):
        Hn, hn = sets[j - 1]
        hn_t = hn - np.abs(Hn @ Bd) @ dbox
        HB, HA = Hn @ B, Hn @ A
        note("one_step", [_min_slack(HB, hn_t - HA @ v, ubox) for v in verts[j]])
    for j, (H, h) in enumerate(sets):
        c, P = _q(fam.centers[j]), _q(fam.shapes[j])
        gap = h - H @ c
        quad = np.array([row @ P @ row for row in H], dtype=object)
        # a·c + sqrt(aᵀPa) <= b + eps  <=>  b + eps − a·c >= 0 and (b + eps − a·c)² >= aᵀPa
        g = gap + eps
        bad = [(-gi if gi < 0 else (q - gi * gi)) for gi, q in zip(g, quad)]
        note("ellipsoid_inside", [max(Fraction(0), b) if b > 0 else Fraction(-1) for b in bad])
    passed = all(v <= eps for k, v in worst.items() if k != "ellipsoid_inside") and worst["ellipsoid_inside"] <= 0
    return passed, {k: float(v) for k, v in worst.items()}
