"""Online runtime: light imports, solver oracles, missions, metrics recomputed from run files."""
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from conftest import DATA
from setsynth.runtime import simulate
from setsynth.runtime.qp import lp2, qp2
from setsynth.scenario import load_scenario


def test_runtime_is_light():
    code = ("import sys; import setsynth.runtime, setsynth.runtime.simulator, setsynth.runtime.agent, "
            "setsynth.runtime.runfile, setsynth.runtime.families; "
            "bad = [m for m in ('cvxpy', 'cdd', 'clarabel', 'setsynth.geometry', 'setsynth.synthesis') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


# ------------------------------------------------------------------ solvers against a cvxpy oracle
def cvx_qp(Q, q, G, g):
    import cvxpy as cp
    u = cp.Variable(2)
    p = cp.Problem(cp.Minimize(0.5 * cp.quad_form(u, Q) + q @ u), [G @ u <= g])
    p.solve(solver="CLARABEL")
    return (u.value, p.value) if p.status == "optimal" else (None, None)


@pytest.mark.parametrize("seed", range(30))
def test_qp2_matches_cvxpy_on_random_problems(seed):
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(2, 2))
    Q = M @ M.T + 0.1 * np.eye(2)
    q = rng.normal(size=2) * 3
    G = rng.normal(size=(12, 2))
    g = rng.uniform(-0.5, 1.0, size=12)
    u, val = cvx_qp(Q, q, G, g)
    mine = qp2(Q, q, G, g)
    if u is None:
        assert mine is None
    else:
        assert mine is not None and np.all(G @ mine <= g + 1e-8)
        assert abs((0.5 * mine @ Q @ mine + q @ mine) - val) < 1e-6 * max(1, abs(val))


def test_lp2_vertex_enumeration():
    G = np.vstack([np.eye(2), -np.eye(2), [[1.0, 1.0]]])
    g = np.array([1, 1, 1, 1, 1.5])
    assert np.allclose(lp2(np.array([-1.0, -1.0]), G, g), [0.5, 1.0]) or np.allclose(
        lp2(np.array([-1.0, -1.0]), G, g), [1.0, 0.5])
    assert lp2(np.array([1.0, 0.0]), np.vstack([G, [[1.0, 0.0]]]), np.r_[g, -2.0]) is None


def test_one_step_problem_matches_cvxpy(reference):
    """The DRHC-LF problem (30)-(32) on the stored C1 family: our exact solver vs cvxpy."""
    import cvxpy as cp
    from setsynth.runtime.families import load_runtime_families
    sc = reference.scenario
    cors, _, _ = load_runtime_families(reference.path, sc)
    c = cors[0]
    A, B = sc.model.A, sc.model.B
    rng = np.random.default_rng(0)
    checked = 0
    for j in range(1, len(c.sets)):
        H, h = c.sets[j]
        # a point of T_j: a random convex combination pushed towards the Chebyshev-ish interior
        from scipy.optimize import linprog
        for _ in range(3):
            d = rng.normal(size=4)
            x = linprog(-d, A_ub=H, b_ub=h, bounds=(None, None), method="highs").x
            x = 0.7 * x + 0.3 * c.centers[j]
            Ht, ht = c.tightened[j - 1]
            Pinv = c.shape_inv[j - 1]
            u = cp.Variable(2)
            s = A @ x + B @ u
            prob = cp.Problem(cp.Minimize(cp.quad_form(s - c.centers[j - 1], Pinv)),
                              [Ht @ s <= ht, cp.abs(u) <= sc.constraints.input_box])
            prob.solve(solver="CLARABEL")
            G = np.vstack([Ht @ B, np.eye(2), -np.eye(2)])
            g = np.r_[ht - Ht @ A @ x, np.tile(sc.constraints.input_box, 2)]
            mine = qp2(2 * B.T @ Pinv @ B, 2 * B.T @ Pinv @ (A @ x - c.centers[j - 1]), G, g)
            assert prob.status == "optimal" and mine is not None       # x ∈ T_j: always feasible
            sm = A @ x + B @ mine - c.centers[j - 1]
            assert abs(sm @ Pinv @ sm - prob.value) < 1e-5 * max(1.0, prob.value)
            checked += 1
    assert checked >= 60


# ------------------------------------------------------------------ missions
def recompute(path, sc):
    """Metrics from the run file's arrays only, written apart from setsynth.runtime.metrics."""
    with h5py.File(path, "r") as f:
        X = f["uav/state"][()]
        U = f["uav/input"][()]
        mode = f["uav/mode"][()]
        level = f["uav/level"][()]
        labels = __import__("json").loads(f["uav/mode"].attrs["labels"])
        ev = f["events"][()]
    P = X[:, :, :2]
    L = P.shape[1]
    dmin = min(np.linalg.norm(P[:, a] - P[:, b], axis=1).min() for a in range(L) for b in range(a + 1, L))
    u_over = np.max(np.abs(U)) - sc.constraints.input_box.max()
    v_over = np.max(np.abs(X[:, :, 2:])) - sc.constraints.velocity_box.max()
    lo, hi = sc.constraints.arena_lower, sc.constraints.arena_upper
    arena_ok = np.all(P >= lo - 1e-9) and np.all(P <= hi + 1e-9)
    inside = 0
    flat = P.reshape(-1, 2)
    for ob in sc.obstacles:                 # strictly inside a convex polygon (any vertex order)
        ob = np.asarray(ob)
        e = np.roll(ob, -1, axis=0) - ob
        cr = e[None, :, 0] * (flat[:, None, 1] - ob[None, :, 1]) - e[None, :, 1] * (flat[:, None, 0] - ob[None, :, 0])
        inside += int(np.sum(np.all(cr > 1e-9, axis=1) | np.all(cr < -1e-9, axis=1)))
    leader = int(np.where(level[-1] == 1)[0][0])
    goal_err = np.linalg.norm(X[-1, leader] - sc.team.goal)
    kinds = [k.decode() for k in ev["kind"]]
    crossings = {(int(u), c.decode()) for u, k, c in zip(ev["uav"], ev["kind"], ev["corridor"]) if k == b"aggregate"}
    final_modes = {labels[str(m)] for m in mode[-1]}
    return dict(dmin=dmin, u_over=u_over, v_over=v_over, arena_ok=arena_ok, inside=inside, goal_err=goal_err,
                infeasible=kinds.count("infeasible"), crossings=crossings, final_modes=final_modes)


def assert_mission_ok(path, sc, run):
    r = recompute(path, sc)
    assert r["dmin"] >= sc.alpha_min, r
    assert r["u_over"] <= 1e-9 and r["v_over"] <= 1e-9 and r["arena_ok"] and r["inside"] == 0, r
    assert r["goal_err"] <= 1.0 and r["infeasible"] == 0, r
    ids = sorted(sc.team.start)
    assert r["crossings"] == {(u, c.name) for u in ids for c in sc.corridors}, r["crossings"]
    assert r["final_modes"] <= {"grid", "done"}
    # and the runtime's own metrics agree with the recomputation
    m = run.metrics
    assert abs(m["min_pairwise_distance"] - r["dmin"]) < 1e-12 and m["goal_reached"] and m["complete"] and m["safe"]
    from test_protocol import check_run_file
    check_run_file(path, sc)


@pytest.mark.parametrize("seed", [0, 1] + [pytest.param(s, marks=pytest.mark.slow) for s in range(2, 20)])
def test_reference_mission_seeds(reference, tmp_path, seed):
    sc = reference.scenario
    out = tmp_path / "run.h5"
    run = simulate(sc, reference, seed=seed, output=out)
    assert_mission_ok(out, sc, run)


@pytest.mark.parametrize("seed", [*range(2), *(pytest.param(s, marks=pytest.mark.slow) for s in range(2, 5))])
def test_reference_mission_vertex_disturbances(reference, tmp_path, seed):
    sc = reference.scenario
    out = tmp_path / "run.h5"
    run = simulate(sc, reference, seed=seed, disturbance="vertex", output=out)
    assert_mission_ok(out, sc, run)


def _gusty(tmp_path):
    p = tmp_path / "gusty.yaml"
    p.write_text((DATA / "paper_fig3.yaml").read_text().replace("box: [0.05, 0.05]}", "box: [0.1, 0.1]}"))
    return p


@pytest.mark.parametrize("name", [pytest.param("eastward_3levels.yaml", marks=pytest.mark.slow), "diagonal.yaml",
                                  pytest.param("gusty", marks=pytest.mark.slow),
                                  pytest.param("rot30_nine.yaml", marks=pytest.mark.slow)])
def test_unseen_scenarios(tmp_path, name):
    """Geometry and sizes the runtime was not tuned on: an east-west corridor with six UAVs on
    three levels, a corridor at 45 degrees, and the reference with twice the disturbance."""
    from setsynth.pipeline import build
    sc = load_scenario(_gusty(tmp_path) if name == "gusty" else DATA / name)
    fams = build(sc, tmp_path / "f.h5", progress=None)
    for seed in range(3):
        run = simulate(sc, fams, seed=seed, output=tmp_path / f"r{seed}.h5")
        assert_mission_ok(tmp_path / f"r{seed}.h5", sc, run)


MISSIONS = sorted(p.name for p in DATA.glob("*.yaml") if "\nteam:" in p.read_text())


@pytest.mark.slow
@pytest.mark.parametrize("name", MISSIONS)
def test_every_shipped_mission_passes_the_preflight_checks(tmp_path, name):
    """Each mission in data/ builds and starts (the assumptions of docs/method.md §7.3 hold); a data
    file that drifted from a check added later (a region touching a wall by rounding) fails here."""
    from setsynth.pipeline import build
    sc = load_scenario(DATA / name)
    fams = build(sc, tmp_path / "f.h5", progress=None)
    run = simulate(sc, fams, seed=0, steps=2, output=tmp_path / "r.h5")
    assert run.metrics["min_pairwise_distance"] >= sc.alpha_min


def test_run_is_deterministic_and_seed_matters(reference):
    sc = reference.scenario
    a = simulate(sc, reference, seed=7, steps=120)
    b = simulate(sc, reference, seed=7, steps=120)
    c = simulate(sc, reference, seed=8, steps=120)
    assert np.array_equal(a.state, b.state) and not np.array_equal(a.state, c.state)


def test_run_file_layout(reference, tmp_path):
    out = tmp_path / "r.h5"
    simulate(reference.scenario, reference, seed=0, steps=60, output=out)
    with h5py.File(out, "r") as f:
        assert f.attrs["schema"] == "setsynth.run" and f.attrs["seed"] == 0
        for a in ("scenario_sha256", "families_sha256", "setsynth_version", "created"):
            assert a in f.attrs
        T = f["time"].shape[0]
        assert f["uav/state"].shape == (T, 5, 4) and f["uav/input"].shape == (T - 1, 5, 2)
        for k in ("mode", "set_index", "level", "chain_position"):
            assert f[f"uav/{k}"].shape == (T, 5)
        assert f["uav/mode"].dtype == np.int8 and f["uav/set_index"].dtype == np.int16
        assert set(f["events"].dtype.names) == {"t", "uav", "kind", "corridor"}
        for a in ("min_pairwise_distance", "max_input_violation", "max_state_violation", "obstacle_penetration",
                  "infeasible_solves", "fallbacks", "goal_reached", "goal_error", "mission_time",
                  "solve_time_p50", "solve_time_p99"):
            assert a in f["metrics"].attrs


# ------------------------------------------------------------------ command line
def cli(*args):
    return subprocess.run([sys.executable, "-m", "setsynth.cli.main", *map(str, args)], capture_output=True,
                          text=True, env={**os.environ})


def test_cli_run_exit_codes(reference, tmp_path):
    out = tmp_path / "ok.h5"
    r = cli("run", DATA / "paper_fig3.yaml", "--families", reference.path, "-o", out, "--seed", "2",
            "--plot", tmp_path / "fig.png")
    assert r.returncode == 0, r.stderr
    assert "safe and complete" in r.stdout and "min distance" in r.stdout
    assert out.exists() and (tmp_path / "fig.png").stat().st_size > 10000
    r = cli("inspect", out)
    assert r.returncode == 0 and "setsynth run" in r.stdout
    short = tmp_path / "short.h5"
    r = cli("run", DATA / "paper_fig3.yaml", "--families", reference.path, "-o", short, "--steps", "40")
    assert r.returncode == 1 and "FAILED" in r.stdout and short.exists()      # ran, goal not reached
    r = cli("run", DATA / "corridor_c1.yaml", "-o", tmp_path / "x.h5")
    assert r.returncode == 2 and "team" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "x.h5").exists()
    r = cli("run", DATA / "paper_fig3.yaml", "--families", tmp_path / "fig.png", "-o", tmp_path / "y.h5")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and not (tmp_path / "y.h5").exists()


# ------------------------------------------------------------------ governor and DMPC vs cvxpy
def _captured(reference, n_steps=160):
    """Problem data of the governor and the follower DMPC as met in a real mission."""
    from setsynth.runtime import controllers, dmpc
    from setsynth.runtime.simulator import simulate as sim
    cg_calls, mpc_calls = [], []
    cg_solve, mpc_solve = controllers.Governor.move, dmpc.FollowerDMPC.solve

    def cg_rec(self, x, r_prev, target, free_options, rows):
        out = cg_solve(self, x, r_prev, target, free_options, rows)
        cg_calls.append((self, x.copy(), r_prev.copy(), np.array(target), free_options, rows, out))
        return out

    def mpc_rec(self, x, pbar_prev, slots, free_options, sep):
        out = mpc_solve(self, x, pbar_prev, slots, free_options, sep)
        mpc_calls.append((self, x.copy(), pbar_prev.copy(), np.array(slots), free_options, sep, out))
        return out

    controllers.Governor.move, dmpc.FollowerDMPC.solve = cg_rec, mpc_rec
    try:
        sim(reference.scenario, reference, seed=0, steps=n_steps)
    finally:
        controllers.Governor.move, dmpc.FollowerDMPC.solve = cg_solve, mpc_solve
    return cg_calls, mpc_calls


def test_governor_and_dmpc_match_cvxpy(reference):
    import cvxpy as cp
    cg_calls, mpc_calls = _captured(reference)
    rng = np.random.default_rng(1)
    checked = 0
    for k in rng.choice(len(cg_calls), 25, replace=False):
        self, x, pprev, target, options, sep, pbar = cg_calls[k]
        tb = self.tube
        best = np.inf
        for G, g in options:
            p = cp.Variable(2)
            cons = [-tb.HS @ p <= tb.h0 - tb.H0 @ x, G @ p <= g]
            if len(sep[1]):
                cons.append(sep[0] @ p <= sep[1])
            pr = cp.Problem(cp.Minimize(cp.sum_squares(p - target)), cons)
            pr.solve(solver="CLARABEL")
            if pr.status == "optimal":
                best = min(best, pr.value)
        if pbar is not None:
            assert abs(np.sum((pbar - target) ** 2) - best) <= 1e-5 * max(1.0, best)
            checked += 1
        else:
            assert best == np.inf
    assert checked >= 15
    assert len(mpc_calls) >= 10
    for k in rng.choice(len(mpc_calls), 10, replace=False):
        self, x, pprev, slots, options, sep, out = mpc_calls[k]
        m, N = self.m, self.N
        best = np.inf
        for G, g in options:
            u = cp.Variable((N, 2))
            p = cp.Variable(2)
            xk, cost, cons = x, 0, [cp.abs(u) <= np.tile(m.u_box, (N, 1))]
            for i in range(N):
                xk = m.A @ xk + m.B @ u[i]
                cons.append(self.cg.H0 @ (xk - self.cg.S @ p) <= self.h_tight[i])
                cost += cp.sum_squares(m.P @ xk - slots[i]) + 0.1 * cp.sum_squares(u[i])
            cost += self.w * cp.sum_squares(p - slots[-1])
            cons += [-self.cg.H0 @ self.cg.S @ p <= self.cg.h0 - self.cg.H0 @ (self.cg.S @ pprev), G @ p <= g - 1e-7]
            if len(sep[1]):
                cons.append(sep[0] @ p <= sep[1] - 1e-7)
            pr = cp.Problem(cp.Minimize(cost), cons)
            pr.solve(solver="CLARABEL")
            if pr.status == "optimal":
                best = min(best, pr.value)
        if out is None:
            continue                    # the agent fell back to the governor: nothing to compare
        u0, pbar, preds = out
        # our objective, recomputed from the returned plan (inputs recovered from the states)
        prev, mine = x, self.w * np.sum((pbar - slots[-1]) ** 2)
        for i in range(N):
            ui = np.linalg.lstsq(m.B, preds[i] - m.A @ prev, rcond=None)[0]
            assert np.allclose(m.A @ prev + m.B @ ui, preds[i], atol=1e-9) and np.all(np.abs(ui) <= m.u_box + 1e-9)
            mine += np.sum((m.P @ preds[i] - slots[i]) ** 2) + 0.1 * np.sum(ui ** 2)
            prev = preds[i]
        assert np.allclose(u0, np.linalg.lstsq(m.B, preds[0] - m.A @ x, rcond=None)[0], atol=1e-9)
        assert best < np.inf and abs(mine - best) <= 1e-4 * max(1.0, best), (mine, best)
