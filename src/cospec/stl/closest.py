"""Closest approach of traces to many parametric points, as a compiled kernel (numba).

``closest_steps`` finds, for every (point, trace) pair wanted, the step at which the trace comes
closest to the point, ``argmin_t sum_j (s_j(t) - a_j)**2``, without visiting most steps: each
trace is cut into blocks of ``BLOCK`` steps, and blocks into groups of ``GROUP`` blocks, each
with its bounding box. Boxes are visited nearest first, and a box farther than the best step
found so far cannot hold the minimum, so the search stops there. The boxes are built once per
trace and serve all points, which is what makes a batch of parameter vectors cheap. With
``union=True`` the points of one vector (the hazards of a template) are searched together for
the one closest to the trace, so a hazard far from the trace costs a few box tests.

The kernel squares by multiplication, and so does the definition (``semantics``) for an
exponent of 2 (other exponents go through ``np.power``); the sums may still differ in the last
bit where the two add in another order. So the kernel only picks steps: it also reports
whether any other step came within ``tolerance`` of the best (relative, a few ulps), and the caller
evaluates the original expression at the step picked, or at every step where it was that close.
The search keeps every step within that tolerance in view, so a step the definition ranks first
is never skipped. No approximation reaches the result.
"""

from __future__ import annotations

import numpy as np
from numba import njit

BLOCK = 8  # steps per block
GROUP = 8  # blocks per group
SLACK = 2.0**-30  # relative allowance for rounding where distances are bounded from an anchor


@njit(cache=True, nogil=True)
def _boxes(X, valid, n, lo, hi, glo, ghi):  # pragma: no cover - compiled
    """Bounding boxes of the valid steps of trace ``n``'s blocks and groups (empty: +inf, -inf)."""
    T, S = X.shape[1], X.shape[2]
    nb = lo.shape[0]
    lo[:] = np.inf
    hi[:] = -np.inf
    for t in range(T):
        if valid[n, t]:
            k = t // BLOCK
            for j in range(S):
                v = X[n, t, j]
                if v < lo[k, j]:
                    lo[k, j] = v
                if v > hi[k, j]:
                    hi[k, j] = v
    glo[:] = np.inf
    ghi[:] = -np.inf
    for k in range(nb):
        g = k // GROUP
        for j in range(S):
            if lo[k, j] < glo[g, j]:
                glo[g, j] = lo[k, j]
            if hi[k, j] > ghi[g, j]:
                ghi[g, j] = hi[k, j]


@njit(cache=True, nogil=True, inline="always")
def _gaps(lo, hi, first, count, point, out):  # pragma: no cover - compiled
    """Squared distance from ``point`` to boxes ``first .. first + count`` (inf when empty)."""
    for i in range(count):
        gap = 0.0
        for j in range(point.shape[0]):
            a = point[j]
            d = max(lo[first + i, j] - a, 0.0, a - hi[first + i, j])
            gap += d * d
        out[i] = gap


@njit(cache=True, nogil=True, inline="always")
def _nearest_unvisited(gaps, count):  # pragma: no cover - compiled
    """Index of the smallest gap not yet visited (visited ones are NaN), or -1."""
    best, pick = np.inf, -1
    for i in range(count):
        if gaps[i] <= best and (pick < 0 or gaps[i] < best):
            best, pick = gaps[i], i
    return pick


@njit(cache=True, nogil=True)
def _descend(X, valid, n, C, m, h, start, boxes, gaps, bgap, tol, tiny, state):  # pragma: no cover
    """Search trace ``n`` for point ``C[h, m]``, nearest box first, from ``state`` (best,
    second, point, step); the boxes farther than the best so far are never opened."""
    best, second, ph, pt = state
    lo, hi, glo, ghi = boxes
    T = X.shape[1]
    nb, ng = lo.shape[0], glo.shape[0]
    _gaps(glo, ghi, 0, ng, C[h, m], gaps)
    while True:  # groups
        g = _nearest_unvisited(gaps, ng)
        if g < 0 or not gaps[g] <= best * tol + tiny:  # an empty box gives inf
            break
        gaps[g] = np.nan
        k0 = g * GROUP
        kn = min(nb, k0 + GROUP) - k0
        _gaps(lo, hi, k0, kn, C[h, m], bgap)
        while True:  # its blocks
            b = _nearest_unvisited(bgap, kn)
            if b < 0 or not bgap[b] <= best * tol + tiny:
                break
            bgap[b] = np.nan
            for t in range((k0 + b) * BLOCK, min(T, (k0 + b) * BLOCK + BLOCK)):
                if valid[n, t] and t != start[h, n]:
                    best, second, ph, pt = _offer(X, n, C, m, h, t, best, second, ph, pt)
    return best, second, ph, pt


@njit(cache=True, nogil=True, inline="always")
def _offer(X, n, C, m, h, t, best, second, ph, pt):  # pragma: no cover - compiled
    """The best and second-best values (and the best's point and step) after seeing step t."""
    dist = 0.0
    for j in range(X.shape[2]):
        d = X[n, t, j] - C[h, m, j]
        dist += d * d
    if ph >= 0 and not dist < second:
        return best, second, ph, pt
    if ph == h:
        same = True
        for j in range(X.shape[2]):
            same = same and X[n, t, j] == X[n, pt, j]
        if same:  # the same sample for the same point: the same value
            return best, second, ph, pt
    if ph < 0 or dist < best:
        return dist, best, h, t
    return best, dist, ph, pt


@njit(cache=True, nogil=True, inline="always")
def _start(X, valid, n, C, m, h, start, state):  # pragma: no cover - compiled
    t = start[h, n]
    if t >= 0 and valid[n, t]:
        return _offer(X, n, C, m, h, t, state[0], state[1], state[2], state[3])
    return state


@njit(cache=True, nogil=True)
def _kernel(X, valid, C, keep, start, tol, tiny, out):  # pragma: no cover - compiled
    """Each wanted (point, vector, trace) on its own."""
    hpick, tpick, close, value = out
    N, T, S = X.shape
    H, M, _ = C.shape
    boxes, gaps, bgap = _buffers(T, S)
    for n in range(N):
        _boxes(X, valid, n, boxes[0], boxes[1], boxes[2], boxes[3])
        for h in range(H):
            for m in range(M):
                if keep[h, m, n]:
                    state = _start(X, valid, n, C, m, h, start, (np.inf, np.inf, -1, -1))
                    state = _descend(
                        X, valid, n, C, m, h, start, boxes, gaps, bgap, tol, tiny, state
                    )
                    _store(out, h, m, n, state, tol, tiny)


@njit(cache=True, nogil=True)
def _union_kernel(X, valid, C, anchors, offsets, keep, slack, tol, tiny, out):  # pragma: no cover
    """Each wanted (vector, trace) over all points. Per trace, the closest approach A_h to each
    point's anchor (a point among the vectors' points, ``offsets`` (H, M) from them) is found
    first; vector m's closest approach to point h is then at least A_h - offset, so once a
    step closer than that is known the point is not searched (``slack``: a relative allowance
    for rounding, far beyond it)."""
    N, T, S = X.shape
    H, M, _ = C.shape
    boxes, gaps, bgap = _buffers(T, S)
    A = anchors.reshape(H, 1, S)
    none = np.full((H, N), -1, dtype=np.int64)
    start = np.full((H, N), -1, dtype=np.int64)
    reach = np.empty(H)
    grow, shrink = 1.0 + slack, 1.0 - slack
    for n in range(N):
        _boxes(X, valid, n, boxes[0], boxes[1], boxes[2], boxes[3])
        for h in range(H):
            state = _descend(
                X, valid, n, A, 0, h, none, boxes, gaps, bgap, tol, tiny, (np.inf, np.inf, -1, -1)
            )
            start[h, n] = state[3]
            reach[h] = np.sqrt(state[0]) * shrink
        for m in range(M):
            if not keep[0, m, n]:
                continue
            state = (np.inf, np.inf, -1, -1)
            for h in range(H):
                state = _start(X, valid, n, C, m, h, start, state)
            for h in range(H):
                low = max(reach[h] - offsets[h, m] * grow, 0.0) * shrink
                if low * low * shrink <= state[0] * tol + tiny:
                    state = _descend(
                        X, valid, n, C, m, h, start, boxes, gaps, bgap, tol, tiny, state
                    )
            _store(out, 0, m, n, state, tol, tiny)


@njit(cache=True, nogil=True)
def _buffers(T, S):  # pragma: no cover - compiled
    nb = (T + BLOCK - 1) // BLOCK
    ng = (nb + GROUP - 1) // GROUP
    boxes = (np.empty((nb, S)), np.empty((nb, S)), np.empty((ng, S)), np.empty((ng, S)))
    return boxes, np.empty(ng), np.empty(GROUP)


@njit(cache=True, nogil=True, inline="always")
def _store(out, r, m, n, state, tol, tiny):  # pragma: no cover - compiled
    best, second, ph, pt = state
    out[0][r, m, n] = ph
    out[1][r, m, n] = pt
    out[2][r, m, n] = ph >= 0 and not (second > best * tol + tiny)
    out[3][r, m, n] = best


def tolerance(n_signals: int) -> tuple[float, float]:
    """(relative factor, absolute allowance) within which the kernel's sum of squares and the
    definition's may order two steps differently: ``np.power`` within 1 ulp of the square,
    the kernel's product within half an ulp, one rounding per addition; subnormal squares lose
    up to an ulp of the smallest subnormal each. Taken four times over."""
    eps = 2.0**-52
    return 1.0 + 4 * (2 * n_signals + 2) * eps, 4 * n_signals * 2.0**-1074 + 1e-300


def closest_steps(
    X: np.ndarray,
    valid: np.ndarray | None,
    C: np.ndarray,
    keep: np.ndarray | None = None,
    start: np.ndarray | None = None,
    union: bool = False,
):
    """Closest steps of traces ``X`` (N, T, S) to points ``C`` (H, M, S).

    Per point (``union=False``): for each (point, vector, trace) wanted (``keep`` (H, M, N),
    default all), the step of the trace closest to that point. ``union=True``: for each
    (vector, trace) (``keep`` (1, M, N)), the point and step closest over all H points.
    ``start`` (H, N): a step of each trace to try first for each point (for instance the
    closest to a nearby point), or -1; ``union`` finds its own. Signals and points must be
    finite (the caller checks).

    Returns, each (rows, M, N) with rows H or 1: the point picked (-1 where not wanted or no
    step is valid), the step picked, whether another step (at a different sample, or of another
    point) came within ``tolerance`` of it, and the kernel's sum of squares there (inf where
    none), within rounding of the definition's.
    """
    N, T, S = X.shape
    H, M, _ = C.shape
    rows = 1 if union else H
    X = np.ascontiguousarray(X, dtype=np.float64)
    valid = np.ones((N, T), dtype=np.bool_) if valid is None else np.ascontiguousarray(valid)
    C = np.ascontiguousarray(C, dtype=np.float64)
    keep = np.ones((rows, M, N), dtype=np.bool_) if keep is None else np.ascontiguousarray(keep)
    if keep.shape != (rows, M, N):
        raise ValueError(f"keep must be shaped {(rows, M, N)}, got {keep.shape}")
    start = np.full((H, N), -1, dtype=np.int64) if start is None else start.astype(np.int64)
    out = (
        np.full((rows, M, N), -1, dtype=np.int64),  # point
        np.full((rows, M, N), -1, dtype=np.int64),  # step
        np.zeros((rows, M, N), dtype=np.bool_),  # close
        np.full((rows, M, N), np.inf),  # sum of squares
    )
    tol, tiny = tolerance(S)
    if union:
        anchors = (C.min(axis=1) + C.max(axis=1)) / 2  # (H, S)
        offsets = np.sqrt(((C - anchors[:, None]) ** 2).sum(axis=-1))  # (H, M)
        _union_kernel(X, valid, C, anchors, offsets, keep, SLACK, tol, tiny, out)
    else:
        _kernel(X, valid, C, keep, start, tol, tiny, out)
    return out
