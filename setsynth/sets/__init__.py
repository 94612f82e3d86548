"""Set types: data and their invariants. Operations live in :mod:`setsynth.geometry`."""
from .polytope import Polytope
from .ellipsoid import Ellipsoid
from .zonotope import Zonotope

__all__ = ["Polytope", "Ellipsoid", "Zonotope"]
