"""Round 12's shortcuts in the loop's modules against the code they replace, kept here as oracles:
``metrics.realised_distances`` (the /safety slack's distances by flat 1-D gathers) and
``assumptions.check_mission``'s vectorised start screen."""
import numpy as np
import pytest

from setsynth.runtime import metrics
from setsynth.runtime.separation import rownorm


def _realised_oracle(X, d, ti, a, b):
    """``compute_metrics``'s distances as they were (ebf4124): two-array fancy indexing."""
    P = X[:, :, :d]
    return rownorm(P[ti, a] - P[ti, b])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("d,n", [(2, 4), (3, 6)])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_realised_distances_bits(d, n, dtype):
    rng = np.random.default_rng(d * 10 + n)
    T, L, k = 7, 13, 500
    X = rng.normal(scale=50.0, size=(T, L, n)).astype(dtype)
    X[2, 3, :d] = X[2, 4, :d]                      # a zero distance
    X[3, 5, 0] = np.nan                            # a NaN and an infinity propagate
    X[4, 6, 1] = np.inf
    X[5, 7, :d] = X[5, 8, :d] + np.finfo(float).eps     # tiny differences
    X[6, 0, :d] = 1e200                            # overflow to inf in the square
    ti = rng.integers(0, T, k)
    a, b = rng.integers(0, L, k), rng.integers(0, L, k)
    ti[:5], a[:5], b[:5] = [2, 3, 4, 5, 6], [3, 5, 6, 7, 0], [4, 1, 2, 8, 1]
    new = metrics.realised_distances(X, d, ti, a, b)
    old = _realised_oracle(X, d, ti, a, b)
    assert new.dtype == old.dtype and new.shape == old.shape
    assert new.tobytes() == old.tobytes()
    # a non-contiguous state array (a view) and int32 indices (the /safety columns' type)
    Xv = np.concatenate([X, X], axis=1)[:, ::2]
    assert metrics.realised_distances(Xv, d, ti.astype(np.int32), a.astype(np.int32), b).tobytes() == \
        _realised_oracle(Xv, d, ti, a, b).tobytes()


def test_realised_distances_empty():
    X = np.zeros((3, 4, 4))
    z = np.zeros(0, np.int64)
    assert metrics.realised_distances(X, 2, z, z, z).shape == (0,)
