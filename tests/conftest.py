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

# property tests: reproducible in CI (same examples every run), random locally
from hypothesis import settings as _hs  # noqa: E402

_hs.register_profile("ci", derandomize=True, deadline=None)
if os.environ.get("CI"):
    _hs.load_profile("ci")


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
