"""setsynth: set-theoretic distributed MPC for rotorcraft UAV teams.

``setsynth.build(path)`` computes (or loads from the cache) the certified corridor families of a
scenario; see :mod:`setsynth.pipeline`. Sets and operations: :mod:`setsynth.sets`,
:mod:`setsynth.geometry`.
"""
__version__ = "0.1.0"


def build(scenario, output=None, **kwargs):
    """Build (or load from the cache) every corridor family; see :func:`setsynth.pipeline.build`."""
    from .pipeline import build as _build
    return _build(scenario, output, **kwargs)


def load_scenario(path):
    """Read and validate a scenario file; see :func:`setsynth.scenario.load_scenario`."""
    from .scenario import load_scenario as _load
    return _load(path)


def load_families(path):
    """Read a families file; see :func:`setsynth.store.read_families`."""
    from .store import read_families
    return read_families(path)
