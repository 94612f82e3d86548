"""Grid topology: the formation rule lives in :mod:`setsynth.formation` (shared with the scenario
generator, which must not import the runtime); re-exported here for the runtime."""
from setsynth.formation import laterals, topology

__all__ = ["laterals", "topology"]
