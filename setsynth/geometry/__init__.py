"""Operations on sets (free functions). See :mod:`setsynth.sets` for the types."""
from .conversion import Conversion, hull, vertices_and_facets
from .ellipsoid_fit import inscribed_ellipsoid
from .lp import chebyshev_center, is_bounded, is_empty, is_full_dimensional
from .operations import (affine_image, ball_inside, contains_ellipsoid, contains_polytope, depth, equal,
                         intersection, minimal, minkowski_sum, polygon, preimage, projection, pontryagin_diff,
                         slice_, support, translate, vertices, volume)

__all__ = [
    "Conversion", "hull", "vertices_and_facets", "inscribed_ellipsoid", "chebyshev_center", "is_bounded",
    "is_empty", "is_full_dimensional", "affine_image", "ball_inside", "contains_ellipsoid", "contains_polytope",
    "depth", "equal", "intersection", "minimal", "minkowski_sum", "polygon", "preimage", "projection",
    "pontryagin_diff", "slice_", "support", "translate", "vertices", "volume",
]
