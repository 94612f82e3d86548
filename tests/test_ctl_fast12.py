"""Issue 9, round 12: the controllers' calls made cheaper without changing a bit.

Each new path is checked here against the code it replaces, kept below as ``_ref_*`` (the code of
main ebf4124, verbatim but for its docstrings), bit for bit, on random inputs that reach the edge
cases. The run hashes themselves are checked by tests/test_batch.py and benchmarks/scale.py.
"""
import os

from setsynth.runtime import kernels


# ------------------------------------------------------------------ the code replaced (main ebf4124)
def _ref_enabled():
    if os.environ.get("SETSYNTH_JIT", "1") == "0":
        return False
    if kernels._NUMBA is None:
        try:
            import numba
            kernels._NUMBA = numba
        except ImportError:
            kernels._NUMBA = False
    return kernels._NUMBA is not False


# ------------------------------------------------------------------ kernels.enabled, kept
def test_enabled_follows_every_change_of_the_environment(monkeypatch):
    """The kept answer against the environment read afresh, after every kind of change: set, set to
    the same value again, another value, deleted, the whole environment cleared or replaced by
    another mapping, and ``_NUMBA`` changed (a missing numba)."""
    steps = [("set", "0"), ("set", "0"), ("set", "1"), ("del", None), ("set", "yes"), ("set", "0"),
             ("clear", None), ("set", ""), ("numba", False), ("set", "1"), ("numba", None), ("del", None),
             ("set", "0"), ("dict", {"SETSYNTH_JIT": "0"}), ("dict", {}), ("back", None), ("set", "1")]
    real = os.environ
    monkeypatch.setattr(kernels, "_NUMBA", kernels._NUMBA)
    monkeypatch.setattr(kernels, "_LAST", (None, None, None, False))
    saved = dict(real)
    try:
        for what, v in steps:
            if what == "set":
                monkeypatch.setenv("SETSYNTH_JIT", v)
            elif what == "del":
                monkeypatch.delenv("SETSYNTH_JIT", raising=False)
            elif what == "clear":
                os.environ.clear()
            elif what == "numba":
                kernels._NUMBA = v
            elif what == "dict":
                monkeypatch.setattr(os, "environ", dict(v))
            elif what == "back":
                monkeypatch.setattr(os, "environ", real)
            for _ in range(3):                               # the first call reads, the others keep
                numba_state = kernels._NUMBA
                got = kernels.enabled()
                kernels._NUMBA = numba_state                 # the reference reads the same state
                assert got == _ref_enabled(), (what, v)
    finally:
        real.clear()
        real.update(saved)


def test_enabled_is_kept_between_changes(monkeypatch):
    """Between two changes the answer comes from ``_LAST`` (not read again): a stale entry planted
    with the current objects is returned, and any change of the variable drops it."""
    monkeypatch.setenv("SETSYNTH_JIT", "1")
    truth = kernels.enabled()
    last = kernels._LAST
    assert last[0] is os.environ and last[3] == truth
    monkeypatch.setattr(kernels, "_LAST", last[:3] + (not truth,))
    assert kernels.enabled() is (not truth)                  # kept
    monkeypatch.setenv("SETSYNTH_JIT", "0")                  # another value: read afresh
    assert kernels.enabled() is False
    monkeypatch.setenv("SETSYNTH_JIT", "1")
    assert kernels.enabled() == truth
    monkeypatch.setattr(kernels, "_LAST", kernels._LAST[:3] + (not truth,))
    monkeypatch.delenv("SETSYNTH_JIT")                       # deleted: read afresh
    assert kernels.enabled() == truth
