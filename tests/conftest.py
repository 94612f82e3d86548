import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SETSYNTH_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="session")
def reference(tmp_path_factory):
    """The reference scenario built once per test session."""
    from setsynth.pipeline import build
    out = tmp_path_factory.mktemp("ref") / "paper_fig3.h5"
    return build(DATA / "paper_fig3.yaml", out, progress=None)


@pytest.fixture(scope="module")
def team(reference):
    """The reference scenario's runtime Team (its families loaded from the built file)."""
    from setsynth.runtime.families import load_runtime_families
    from setsynth.runtime.team import Team
    cors, grid, _ = load_runtime_families(reference.path, reference.scenario)
    return Team(reference.scenario, cors, grid)


# property tests: reproducible in CI (same examples every run), random locally
from hypothesis import settings as _hs  # noqa: E402

_hs.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    _hs.load_profile("ci")


def _import_package():
    """Import every module of the package (the optional ones that fail to import skipped).

    Hypothesis (6.13x and later) also draws examples from the constants of the local modules
    already imported when a property test runs; with only the modules earlier tests happened to
    import, the derandomised examples depended on the order of the tests (a boundary case found in
    one CI run and not in the next, session 8). Importing them all before any test makes that pool,
    and so every property test's examples, the same whatever the order or the subset of tests run
    before it. Returns the names imported."""
    import importlib
    import pkgutil
    done = []
    for pkg in ("setsynth", "setsynth.runtime", "setsynth.cli", "setsynth.campaign"):
        try:
            p = importlib.import_module(pkg)
        except ImportError:
            continue
        done.append(pkg)
        for m in pkgutil.walk_packages(p.__path__, pkg + "."):
            try:
                importlib.import_module(m.name)
            except ImportError:         # an optional extra not installed
                continue
            done.append(m.name)
    return done


PACKAGE_MODULES = _import_package()


def deliveries(due, sent):
    """The arrays ``merge_inboxes`` takes for deliveries ``due`` ((receiver row, sender row, step),
    sorted) of the messages ``sent[step][sender row]``: R, S, TS (k,) int64 and the messages (k,) object."""
    import numpy as np
    R, S, TS = (np.array([x[i] for x in due], np.int64) for i in range(3))
    M = np.empty(len(due), object)
    for i, (_, s, ts) in enumerate(due):
        M[i] = sent[ts][s]
    return R, S, TS, M


def assumed_eager(team, preds, r, H):
    """The assumed trajectory (16) computed at once, as ``Agent._assumed`` did before it became lazy
    and row by row (the reference of the tests of both): the plan's positions, then the hold law."""
    import numpy as np
    tb, d = team.tube, team.model.dim
    if not len(preds):
        return np.repeat(r[None, :], H, axis=0)
    out = np.empty((max(len(preds), H), d))
    for i, z in enumerate(preds):
        out[i] = z[:d]
    z, Sr = preds[-1], tb.S @ r
    for i in range(len(preds), H):
        z = tb.AK @ (z - Sr) + Sr
        out[i] = z[:d]
    return out


def store_team(ids, starts):
    """A team-wide Store and every UAV's Knowledge attached to its row (the batched path's tables):
    ``(store, [Knowledge])``."""
    import numpy as np

    from setsynth.runtime.knowledge import Knowledge, Store
    store = Store(ids, np.array([starts[u] for u in ids]))
    team = [Knowledge(u, starts) for u in ids]
    for k, kn in enumerate(team):
        kn.attach(store, k)
    return store, team


def store_arrays():
    """The names of every array of a Store that two merges of the same deliveries leave equal."""
    from setsynth.runtime.knowledge import Store
    return Store.FIELDS + ("cu", "col_ids", "pos", "tsm", "cnt", "mc", "mr")


def store_differ(a, b) -> list:
    """The names of the arrays of two Stores (:func:`store_arrays`, and ``K``) in which they differ:
    values, shape and dtype (``lm``, the latest messages: by identity)."""
    import numpy as np
    bad = [] if a.K == b.K else ["K"]
    for f in store_arrays():
        x, y = getattr(a, f), getattr(b, f)
        ok = x.shape == y.shape and (all(p is q for p, q in zip(x.ravel(), y.ravel())) if f == "lm"
                                     else x.dtype == y.dtype and np.array_equal(x, y))
        if not ok:
            bad.append(f)
    return bad
