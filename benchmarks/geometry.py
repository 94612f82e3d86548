"""Per-step time of the robust one-step recursion and of the inscribed ellipsoid, against naive baselines;
the frame construction against the exact recursion on rotated corridors.

    python benchmarks/geometry.py [--steps 60] [--rot-steps 30] [--angles 0 15 30 45] [--exact-budget 120]
    python benchmarks/geometry.py --only-angles            # just the rotated-corridor comparison

Ours: setsynth.synthesis.one_step_set (Qhull first, fallback chain, minimal H-form).
Baseline 1 (as a plain pycddlib pipeline would do it, e.g. pycvxset's): every conversion by cddlib in
float mode, redundancy removal by cddlib's canonicalisation; run until it raises or the step limit.
Baseline 2: the inscribed ellipsoid as a fresh cvxpy problem per set (no DPP re-use).
Both run in the same process on the same sets, so machine noise hits both alike.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from setsynth.pipeline import disturbance_set, input_set, intersection, lift_positions, polygon_polytope, state_box
from setsynth.geometry import inscribed_ellipsoid, preimage, pontryagin_diff
from setsynth.scenario import load_scenario
from setsynth.sets import Polytope
from setsynth.synthesis import lqr_gain, max_rpi, one_step_set
from setsynth.pipeline import translate

DATA = Path(__file__).resolve().parents[1] / "data"


def corridor_problem(path, rot_len=None):
    sc = load_scenario(path)
    cor = sc.corridors[0]
    m = sc.model
    Xc = intersection(state_box(sc), lift_positions(polygon_polytope(cor.region), m.n))
    F = lqr_gain(m.A, m.B, sc.terminal.Q, sc.terminal.R)
    E = np.vstack([np.eye(m.m), -np.eye(m.m)])
    Z = Polytope(np.vstack([Xc.A, E @ F]), np.r_[Xc.b - Xc.A @ cor.exit, np.tile(sc.constraints.input_box, 2)])
    O, _ = max_rpi(m.A + m.B @ F, Z, disturbance_set(sc))
    return sc, Xc, translate(O, cor.exit)


def ours(sc, Xc, T0, steps):
    T, times, facets = T0, [], []
    for _ in range(steps):
        t = time.perf_counter()
        T = one_step_set(T, sc.model.A, sc.model.B, input_set(sc), disturbance_set(sc), Xc)
        times.append(time.perf_counter() - t)
        facets.append(T.n_facets)
    return times, facets


def naive_cdd(sc, Xc, T0, steps, budget=60.0):
    import cdd
    A, B = sc.model.A, sc.model.B
    VU = input_set(sc).linear_image(-B).vertices()
    W = disturbance_set(sc)
    H, h = T0.A, T0.b
    times, facets, failure = [], [], None
    for j in range(steps):
        t = time.perf_counter()
        try:
            Tt = pontryagin_diff(Polytope(H, h), W)
            mat = cdd.matrix_from_array(np.hstack([Tt.b[:, None], -Tt.A]).tolist(), rep_type=cdd.RepType.INEQUALITY)
            G = np.array(cdd.copy_generators(cdd.polyhedron_from_matrix(mat)).array)
            V = G[:, 1:]
            S = (V[:, None, :] + VU[None]).reshape(-1, V.shape[1])
            gm = cdd.matrix_from_array(np.hstack([np.ones((len(S), 1)), S]).tolist(), rep_type=cdd.RepType.GENERATOR)
            Hs = np.array(cdd.copy_inequalities(cdd.polyhedron_from_matrix(gm)).array)
            P = intersection(preimage(Polytope(-Hs[:, 1:], Hs[:, 0]), A), Xc)
            m2 = cdd.matrix_from_array(np.hstack([P.b[:, None], -P.A]).tolist(), rep_type=cdd.RepType.INEQUALITY)
            cdd.matrix_canonicalize(m2)
            R = np.array(m2.array)
            H, h = -R[:, 1:], R[:, 0]
        except (RuntimeError, ValueError, IndexError) as exc:
            failure = f"step {j + 1}: {type(exc).__name__}: {str(exc).splitlines()[0][:70]}"
            break
        times.append(time.perf_counter() - t)
        facets.append(len(h))
        if sum(times) > budget:
            failure = f"step {j + 1}: time budget of {budget:.0f} s used up"
            break
    return times, facets, failure


def naive_mvie(P):
    import cvxpy as cp
    n = P.dim
    L = cp.Variable((n, n), PSD=True)
    c = cp.Variable(n)
    cp.Problem(cp.Maximize(cp.log_det(L)), [cp.norm(P.A @ L, 2, axis=1) + P.A @ c <= P.b]).solve(solver="CLARABEL")
    return L.value, c.value


def ms(xs):
    return f"median {1e3 * statistics.median(xs):7.1f} ms, max {1e3 * max(xs):7.1f} ms" if xs else "no step"


def rotated_comparison(angles, exact_budget: float, dim: int = 2):
    """Frame construction (docs/method.md §1.1) against the exact recursion, corridors of C1's length.

    For each angle: the frame build (families, certificates: what `setsynth build` does), and the
    exact recursion from the exact terminal set until it covers the entrance or ``exact_budget``
    seconds are used. "volume kept" is vol(frame T_j) / vol(exact T_j) at the last j both reached
    (both families are nested and start from their own T_0; the exact one is the largest possible).
    """
    import tempfile
    from setsynth.generate import corridor_scenario
    from setsynth.pipeline import build_corridor
    from setsynth.synthesis import controllable_family  # noqa: F401  (the exact recursion's driver)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for ang in angles:
            p = Path(d) / f"r{ang}.yaml"
            p.write_text(corridor_scenario(ang, dim=dim))
            sc = load_scenario(p)
            t = time.perf_counter()
            cf = build_corridor(sc, 0, volume_ratios="none")
            t_frame = time.perf_counter() - t
            row = {"angle": ang, "frame_sets": len(cf.sets) - 1, "frame_stop": cf.family.stop_reason,
                   "frame_facets": max(T.n_facets for T in cf.sets), "frame_s": t_frame,
                   "frame_cert": cf.certificate.passed, "cert_s": cf.timings["certificates"]}
            if dim == 2:
                steps = _exact_in_subprocess(str(p), exact_budget)       # [(seconds, facets, volume, covered)]
                row.update({"exact_sets": len(steps), "exact_s": sum(st[0] for st in steps),
                            "exact_covered": bool(steps and steps[-1][3]),
                            "exact_facets": max((st[1] for st in steps), default=0)})
                j = min(len(steps), len(cf.sets) - 1)
                row["kept_j"] = j
                row["kept"] = cf.family.volumes[j] / steps[j - 1][2] if j else float("nan")
            rows.append(row)
            print(_row_text(row), flush=True)
    return rows


def _exact_worker(path, q):
    sc = load_scenario(path)
    _, Xc, T = corridor_problem(path)
    from setsynth.geometry import volume
    x_in = sc.corridors[0].entrance
    for _ in range(80):
        t = time.perf_counter()
        T = one_step_set(T, sc.model.A, sc.model.B, input_set(sc), disturbance_set(sc), Xc)
        dt = time.perf_counter() - t
        cov = bool(T.contains(x_in))
        q.put((dt, T.n_facets, volume(T), cov))
        if cov:
            break
    q.put(None)


def _exact_in_subprocess(path, budget):
    """The exact recursion's steps, in a process killed after ``budget`` s (one step may take minutes)."""
    import multiprocessing as mp
    import queue
    q = mp.Queue()
    pr = mp.Process(target=_exact_worker, args=(path, q), daemon=True)
    pr.start()
    steps, end = [], time.perf_counter() + budget
    while True:
        try:
            item = q.get(timeout=max(0.05, end - time.perf_counter()))
        except queue.Empty:
            break
        if item is None:
            break
        steps.append(item)
        if time.perf_counter() > end:
            break
    pr.kill()
    pr.join()
    return steps


def _row_text(r):
    out = (f"  {r['angle']:>5}°  frame: {r['frame_sets']:>2} sets, {r['frame_stop']}, <= {r['frame_facets']} facets, "
           f"{r['frame_s']:.2f} s with certificates ({r['cert_s']:.2f} s), certified {r['frame_cert']}")
    if "exact_sets" in r:
        out += (f"\n          exact: {r['exact_sets']:>2} sets in {r['exact_s']:.1f} s, "
                f"{'covered' if r['exact_covered'] else 'NOT covered (killed at the budget)'}, "
                f"up to {r['exact_facets']} facets; "
                f"volume kept at T_{r['kept_j']}: {r['kept']:.3f}")
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--rot-steps", type=int, default=30)
    ap.add_argument("--angles", type=float, nargs="*", default=[0, 15, 30, 45])
    ap.add_argument("--exact-budget", type=float, default=120.0, help="seconds for each exact recursion")
    ap.add_argument("--only-angles", action="store_true")
    ap.add_argument("--dim", type=int, default=2, help="3: frame builds of 3-D corridors (no exact recursion)")
    a = ap.parse_args()
    print(f"rotated corridors of C1's length (21.5 m), dim {a.dim}: frame construction vs exact recursion")
    rotated_comparison(a.angles, a.exact_budget, a.dim)
    if a.only_angles:
        return
    for label, path, steps in (("C1 (axis-aligned)", DATA / "corridor_c1.yaml", a.steps),
                               ("R45 (45 degrees)", DATA / "corridor_rot45.yaml", a.rot_steps)):
        sc, Xc, T0 = corridor_problem(path)
        t_ours, f_ours = ours(sc, Xc, T0, steps)
        t_cdd, f_cdd, fail = naive_cdd(sc, Xc, T0, steps)
        print(f"{label}: recursion, {steps} steps", flush=True)
        print(f"  setsynth     : {len(t_ours)} steps, {ms(t_ours)}, total {sum(t_ours):.2f} s, facets {f_ours[0]}..{max(f_ours)}")
        diverged = next((j + 1 for j, (x, y) in enumerate(zip(f_ours, f_cdd)) if x != y), None)
        print(f"  plain cddlib : {len(t_cdd)} steps, {ms(t_cdd)}, total {sum(t_cdd):.2f} s"
              + (f", stopped at {fail}" if fail else "")
              + (f", facet count differs from ours from step {diverged}" if diverged else ""))
    sc, Xc, T0 = corridor_problem(DATA / "corridor_c1.yaml")
    sets = [T0]
    for _ in range(20):
        sets.append(one_step_set(sets[-1], sc.model.A, sc.model.B, input_set(sc), disturbance_set(sc), Xc))
    t1, t2 = [], []
    for P in sets:
        t = time.perf_counter(); inscribed_ellipsoid(P); t1.append(time.perf_counter() - t)
        t = time.perf_counter(); naive_mvie(P); t2.append(time.perf_counter() - t)
    print(f"inscribed ellipsoid, {len(sets)} sets of C1:")
    print(f"  setsynth (DPP, re-used) : {ms(t1[1:])} (first, with compilation: {1e3 * t1[0]:.0f} ms)")
    print(f"  fresh cvxpy per set     : {ms(t2)}")


if __name__ == "__main__":
    main()
