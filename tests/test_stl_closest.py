"""The compiled closest-approach search (cospec.stl.closest) against a brute-force scan.

Its sums of squares are computed as numpy computes ``dx * dx + dy * dy``, so the values it
returns are compared for equality with a dense numpy scan; its ``close`` flag must be set
exactly where another step (a different sample, or another point) lies within its tolerance
of the best, which the caller relies on to stay exact.
"""

import numpy as np
import pytest

from cospec.stl.closest import BLOCK, GROUP, closest_steps, tolerance


def _dense(X, valid, C):
    """(H, M, N, T) sums of squares, inf at invalid steps."""
    d = 0.0
    for j in range(X.shape[-1]):
        diff = X[None, None, :, :, j] - C[:, :, None, None, j]
        d = d + diff * diff
    return np.where(valid[None, None], d, np.inf)


def _traces(rng, n, T):
    """Random walks with stationary stretches (repeated samples) and exact repeats."""
    X = np.cumsum(rng.normal(scale=0.05, size=(n, T, 2)), axis=1) + rng.uniform(-1, 1, (n, 1, 2))
    for j in range(n):
        if rng.random() < 0.5:
            t0 = int(rng.integers(0, max(1, T - 5)))
            X[j, t0 : t0 + int(rng.integers(2, 30))] = X[j, t0]
    return X


@pytest.mark.parametrize("T", [1, 7, BLOCK * GROUP, BLOCK * GROUP + 3, 300])
def test_each_point_finds_the_closest_step_and_flags_near_ties(T):
    rng = np.random.default_rng(T)
    n, H, M = 13, 3, 5
    X = _traces(rng, n, T)
    C = rng.uniform(-1, 1, size=(H, M, 2))
    C[1] = C[0]  # two points in the same place
    X[0, -1] = C[2, 0]  # a step exactly on a point
    lengths = rng.integers(0, T + 1, size=n)
    valid = np.arange(T)[None] < lengths[:, None]
    keep = rng.random((H, M, n)) < 0.8
    start = np.where(rng.random((H, n)) < 0.5, rng.integers(0, T, size=(H, n)), -1)
    point, step, close, value = closest_steps(X, valid, C, keep, start)
    dense = _dense(X, valid, C)
    best = dense.min(axis=-1)
    rel, tiny = tolerance(2)
    for h, m, j in zip(*np.nonzero(keep)):
        if lengths[j] == 0:
            assert point[h, m, j] == -1 and value[h, m, j] == np.inf
            continue
        t = step[h, m, j]
        assert point[h, m, j] == h and valid[j, t]
        assert value[h, m, j] == best[h, m, j] == dense[h, m, j, t]
        others = np.flatnonzero(
            (dense[h, m, j] <= best[h, m, j] * rel + tiny) & (X[j, :, :] != X[j, t]).any(axis=1)
        )
        assert close[h, m, j] == (len(others) > 0), (h, m, j)
    assert (point[~keep] == -1).all()


def test_union_finds_the_closest_point_of_each_vector():
    rng = np.random.default_rng(1)
    n, T, H, M = 40, 257, 8, 30
    X = _traces(rng, n, T)
    centre = rng.uniform(-1, 1, size=(H, 1, 2))
    for spread in (0.0, 0.05, 0.3, 3.0):
        C = centre + rng.uniform(-spread, spread, size=(H, M, 2))
        C[3] = C[2]  # two hazards in the same place: a tie between points
        valid = np.arange(T)[None] < rng.integers(1, T + 1, size=n)[:, None]
        point, step, close, value = closest_steps(X, valid, C, union=True)
        dense = _dense(X, valid, C)  # (H, M, N, T)
        best = dense.min(axis=(0, 3))
        assert point.shape == (1, M, n)
        np.testing.assert_array_equal(value[0], best)
        m, j = np.indices((M, n))
        np.testing.assert_array_equal(dense[point[0], m, j, step[0]], best)
        rel, tiny = tolerance(2)
        near = dense <= best[None, :, :, None] * rel + tiny
        for mm, jj in zip(m.ravel(), j.ravel()):
            hs, ts = np.nonzero(near[:, mm, jj])
            distinct = {(h, *X[jj, t]) for h, t in zip(hs, ts)}  # a repeated sample is no tie
            assert close[0, mm, jj] == (len(distinct) > 1), (spread, mm, jj)
        # two hazards in one place always tie when one of them is picked
        assert close[0][np.isin(point[0], (2, 3))].all()


def test_bad_keep_shape_is_refused():
    X = np.zeros((2, 10, 2))
    C = np.zeros((3, 4, 2))
    with pytest.raises(ValueError, match="keep must be shaped"):
        closest_steps(X, None, C, np.ones((3, 4, 3), dtype=bool))
