"""affine_image on its vertex path (a non-square or singular map) keeps the offset c.

(tests/test_geometry.py checks the offset on the exact H-form path of an invertible map only.)
"""
import numpy as np
import pytest

from setsynth import geometry as g
from setsynth.sets import Polytope


def same_set(P, Q):
    return g.contains_polytope(P, Q) and g.contains_polytope(Q, P)


@pytest.mark.parametrize("c", [[1.0, -2.0], [0.0, 0.0], [-3.5, 0.25]])
def test_projection_of_a_box_with_offset(c):
    """{M x + c : |x_i| <= 1}, M = [[1, 0, 0], [0, 1, 1]]: the box [-1, 1] × [-2, 2] moved by c."""
    cube = Polytope.box([-1, -1, -1], [1, 1, 1])
    M = np.array([[1.0, 0, 0], [0, 1.0, 1.0]])
    c = np.array(c)
    assert same_set(g.affine_image(cube, M, c), Polytope.box(np.array([-1, -2]) + c, np.array([1, 2]) + c))


def test_wide_map_with_offset_is_the_translated_image():
    """R³ -> R², the image of the unit cube: with c it is the image without c, translated by c."""
    M = np.array([[2.0, 1.0, 0.0], [0.0, 1.0, 3.0]])
    cube = Polytope.box([0, 0, 0], [1, 1, 1])
    c = np.array([-4.0, 2.0])
    shifted = g.affine_image(cube, M, c)
    plain = g.affine_image(cube, M)
    assert same_set(shifted, g.translate(plain, c))
    # a vertex of the image: M · (1, 1, 1) + c = (3, 4) + (-4, 2)
    assert shifted.contains(np.array([-1.0, 6.0])) and not plain.contains(np.array([-1.0, 6.0]))
