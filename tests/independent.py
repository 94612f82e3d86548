"""A third, sampling-based oracle for the families file, written against raw HDF5 arrays only.

It uses neither setsynth.geometry nor setsynth.certify: points are drawn in each set by rejection
from its bounding box (bounding box by scipy LPs), and every property is checked on them with a
fresh scipy LP. It can only find violations (a necessary check), complementing the certificates.
"""
import h5py
import numpy as np
from scipy.optimize import linprog


def load(path, corridor):
    with h5py.File(path, "r") as f:
        g = f[f"corridors/{corridor}"]
        k1 = g["chain/1"]
        sets = [(k1["sets"][n]["A"][()], k1["sets"][n]["b"][()]) for n in sorted(k1["sets"])]
        return {
            "A": f["model/A"][()], "B": f["model/B"][()], "Bd": f["model/Bd"][()],
            "U": (f["model/U/A"][()], f["model/U/b"][()]), "D": (f["model/D/A"][()], f["model/D/b"][()]),
            "Xc": (g["Xc/A"][()], g["Xc/b"][()]), "F": k1["F"][()], "exit": g.attrs["exit"],
            "entrance": g.attrs["entrance"], "sets": sets,
            "centers": k1["ellipsoids/center"][()], "shapes": k1["ellipsoids/shape"][()],
        }


def load_type(path, corridor, tname):
    """The family of UAV type ``tname`` (``/corridors/<c>/types/<TYPE>/``, with its own model,
    U, D and Xc), in the same form as :func:`load`."""
    with h5py.File(path, "r") as f:
        g = f[f"corridors/{corridor}"]
        t = g[f"types/{tname}"]
        sets = [(t["sets"][n]["A"][()], t["sets"][n]["b"][()]) for n in sorted(t["sets"])]
        return {
            "A": t["model/A"][()], "B": t["model/B"][()], "Bd": t["model/Bd"][()],
            "U": (t["model/U/A"][()], t["model/U/b"][()]), "D": (t["model/D/A"][()], t["model/D/b"][()]),
            "Xc": (t["Xc/A"][()], t["Xc/b"][()]), "F": t["F"][()], "exit": g.attrs["exit"],
            "entrance": g.attrs["entrance"], "sets": sets,
            "centers": t["ellipsoids/center"][()], "shapes": t["ellipsoids/shape"][()],
        }


def sample(H, h, k, rng):
    n = H.shape[1]
    lo, hi = np.empty(n), np.empty(n)
    for i in range(n):
        e = np.zeros(n)
        e[i] = 1
        lo[i] = linprog(e, A_ub=H, b_ub=h, bounds=(None, None), method="highs").fun
        hi[i] = -linprog(-e, A_ub=H, b_ub=h, bounds=(None, None), method="highs").fun
    out = []
    while len(out) < k:
        X = rng.uniform(lo, hi, size=(4000, n))
        out.extend(X[np.all(X @ H.T <= h, axis=1)])
    return np.array(out[:k])


def box_half(P):
    """Half-widths of a symmetric box stored as {x : A x <= b} with A = [I; -I]."""
    A, b = P
    n = A.shape[1]
    assert np.allclose(A[:n], np.eye(n)) and np.allclose(A[n:], -np.eye(n))
    return b[:n]


def check(fam, k=60, seed=0):
    """Return a dict of worst residuals found on samples (all must be <= ~0)."""
    rng = np.random.default_rng(seed)
    A, B, Bd, F, xf = fam["A"], fam["B"], fam["Bd"], fam["F"], fam["exit"]
    ub, db = box_half(fam["U"]), box_half(fam["D"])
    dverts = np.array(np.meshgrid(*[[-w, w] for w in db])).reshape(len(db), -1).T
    worst = {"rpi": -np.inf, "Xc": -np.inf, "nested": -np.inf, "one_step": -np.inf, "ellipsoid": -np.inf}
    H0, h0 = fam["sets"][0]
    for x in sample(H0, h0, k, rng):
        u = F @ (x - xf)
        nxt = A @ x + B @ u + dverts @ Bd.T
        worst["rpi"] = max(worst["rpi"], float(np.max(nxt @ H0.T - h0)), float(np.max(np.abs(u) - ub)))
    XH, Xb = fam["Xc"]
    for j, (H, h) in enumerate(fam["sets"]):
        pts = sample(H, h, k, rng)
        worst["Xc"] = max(worst["Xc"], float(np.max(pts @ XH.T - Xb)))
        if j + 1 < len(fam["sets"]):
            Hn, hn = fam["sets"][j + 1]
            worst["nested"] = max(worst["nested"], float(np.max(pts @ Hn.T - hn)))
        if j:
            Hp, hp = fam["sets"][j - 1]
            hp_t = hp - np.abs(Hp @ Bd) @ db
            for x in pts[:15]:
                # min s s.t. Hp (A x + B u) - hp_t <= s, |u| <= ub
                c = np.r_[np.zeros(B.shape[1]), 1.0]
                Aub = np.hstack([Hp @ B, -np.ones((len(hp), 1))])
                r = linprog(c, A_ub=Aub, b_ub=hp_t - Hp @ A @ x,
                            bounds=[(-v, v) for v in ub] + [(None, None)], method="highs")
                worst["one_step"] = max(worst["one_step"], float(r.fun))
        # ellipsoid boundary points must be in the set
        c, P = fam["centers"][j], fam["shapes"][j]
        L = np.linalg.cholesky(P)
        dirs = rng.normal(size=(200, len(c)))
        bnd = c + (dirs / np.linalg.norm(dirs, axis=1)[:, None]) @ L.T
        worst["ellipsoid"] = max(worst["ellipsoid"], float(np.max(bnd @ H.T - h)))
    return worst
