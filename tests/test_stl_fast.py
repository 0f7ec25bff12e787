"""The exact shortcuts of cospec.stl.fast against the definition (semantics.evaluate).

The ranked reduction of parameter-and-signal expressions (the goal template's distances) is
checked bit for bit, on traces built to hold near-ties: many steps (and several hazards) at
distances equal up to a few ulps, where a ranking that rounds differently from the
expression picks the wrong step unless the ties are settled by the expression itself.
"""

import numpy as np
import pytest

from cospec.stl import parse, robustness
from cospec.stl.fast import DISTANCE_MIN_STEPS, DISTANCE_MIN_VECTORS
from cospec.stl.semantics import Context, evaluate, full_time

SIGNALS = ["x", "y"]


def _definition(f, traces, P, lengths=None):
    """Robustness at time 0 by the definition alone (no shortcut), (m, n)."""
    n, T, _ = traces.shape
    valid = None if lengths is None else np.arange(T)[None] < np.asarray(lengths)[:, None]
    ctx = Context.from_traces(traces, P, {p: i for i, p in enumerate(f.parameters)}, valid)
    with np.errstate(all="ignore"):
        return np.array(full_time(evaluate(f.tree, ctx), ctx)[..., 0])


def _distance(rng, i):
    """A distance-like expression to hazard i, in one of several spellings."""
    a, b = f"cx{i}", f"cy{i}"
    forms = [
        f"sqrt((x - {a})**2 + (y - {b})**2)",
        f"sqrt(({a} - x)**2 + ({b} - y)**2)",
        f"sqrt(pow(x - {a}, 2) + pow(y - {b}, 2))",
        f"((x - {a})**2 + (y - {b})**2)",
        f"sqrt((x - {a}) * (x - {a}) + (y - {b}) * (y - {b}))",
    ]
    return forms[rng.integers(len(forms))]


def _goal_like(rng):
    """A random template built like the goal case (one or more parametric discs)."""
    k = int(rng.integers(1, 5))
    r = f"{rng.uniform(0.1, 0.6):.3f}"
    discs = [f"({_distance(rng, i)} < {r})" for i in range(k)]
    shapes = [
        "G(not(" + " or ".join(discs) + "))",
        "G(" + " and ".join(f"({_distance(rng, i)} > {r})" for i in range(k)) + ")",
        "F(" + " or ".join(discs) + ")",
        f"G({_distance(rng, 0)} < {r})",  # a maximum over time of the distance
        "G(not(" + " or ".join(discs) + ")) and G(x > lo)",
    ]
    return shapes[rng.integers(len(shapes))]


def _near_tie_traces(rng, P, f, n, T):
    """Traces whose steps sit on circles around the first vector's hazard centres, at radii
    equal up to a few ulps (so several steps, and several hazards, nearly tie), plus noise."""
    names = f.parameters
    centres = [
        (P[0, names.index(f"cx{i}")], P[0, names.index(f"cy{i}")])
        for i in range(8)
        if f"cx{i}" in names
    ]
    radius = rng.uniform(0.2, 1.0)
    X = np.empty((n, T, 2))
    for j in range(n):
        cx, cy = centres[rng.integers(len(centres))]
        angle = rng.uniform(0, 2 * np.pi, size=T)
        rho = radius * (1 + rng.integers(-4, 5, size=T) * 2.0**-52)
        X[j, :, 0] = cx + rho * np.cos(angle)
        X[j, :, 1] = cy + rho * np.sin(angle)
        if rng.random() < 0.3:  # some ordinary steps too
            X[j, : T // 3] = rng.normal(size=(T // 3, 2))
    return X


def test_ranked_reduction_equals_the_definition_on_near_ties():
    rng = np.random.default_rng(11)
    for _ in range(60):
        f = parse(_goal_like(rng), SIGNALS)
        m = int(rng.choice([1, 3, 9, 14]))  # 2 or more: the closest-approach search (fast.py)
        P = rng.uniform(-1.5, 1.5, size=(m, len(f.parameters)))
        if "cx1" in f.parameters:  # two hazards at the same place: hazard-level ties
            names = f.parameters
            P[:, names.index("cx1")] = P[:, names.index("cx0")]
            P[:, names.index("cy1")] = P[:, names.index("cy0")]
        n, T = int(rng.integers(1, 12)), int(rng.integers(1, 2 * DISTANCE_MIN_STEPS))
        X = _near_tie_traces(rng, P, f, n, T)
        lengths = rng.integers(1, T + 1, size=n)
        padded = X.copy()
        for j, L in enumerate(lengths):
            padded[j, L:] = np.nan  # NaN past a trace's length is allowed
        for L in (None, lengths):
            traces = X if L is None else padded
            batch = robustness(f, traces, params=P, lengths=L)
            np.testing.assert_array_equal(batch, _definition(f, traces, P, L), err_msg=str(f))
            for j in range(m):  # one vector at a time gives the same numbers
                alone = robustness(f, traces, params=P[j], lengths=L)
                np.testing.assert_array_equal(alone, batch[j], err_msg=str(f))


def test_ranked_reduction_equals_the_definition_on_random_walks():
    rng = np.random.default_rng(12)
    for _ in range(30):
        f = parse(_goal_like(rng), SIGNALS)
        P = rng.uniform(-2, 2, size=(int(rng.integers(1, 8)), len(f.parameters)))
        X = np.cumsum(rng.normal(scale=0.05, size=(20, 130, 2)), axis=1)
        lengths = rng.integers(1, 131, size=20)
        batch = robustness(f, X, params=P, lengths=lengths)
        np.testing.assert_array_equal(batch, _definition(f, X, P, lengths), err_msg=str(f))


@pytest.mark.parametrize("scale", [1e-160, 1e20, 1e155, 1e300])
def test_ranked_reduction_is_exact_where_float32_would_underflow_or_overflow(scale):
    """Tiny and huge samples: the float32 ranking is not trusted, every step is evaluated."""
    rng = np.random.default_rng(13)
    f = parse(
        "G(not((sqrt((x - a)**2 + (y - b)**2) < c) or ((x - d)**2 + (y - e)**2 < c)))", SIGNALS
    )
    P = rng.normal(size=(3, len(f.parameters))) * scale
    X = rng.normal(size=(6, 40, 2)) * scale
    X[0, 5] = X[0, 9]  # an exact tie
    np.testing.assert_array_equal(robustness(f, X, params=P), _definition(f, X, P))


def test_non_separable_expressions_fall_back_to_the_definition():
    rng = np.random.default_rng(14)
    texts = [
        "G(not(abs(x - a) + abs(y - b) < 0.3))",  # abs: no expansion
        "G(not(sqrt((x - a)**2 + (y - b)**2) * x < 0.3))",  # sqrt of a mixed sum, times x
        "G(not(exp(x - a) < 0.5 or (y - b)**5 < 0.1))",  # exp and a fifth power
    ]
    X = rng.normal(size=(9, 33, 2))
    for text in texts:
        f = parse(text, SIGNALS)
        P = rng.normal(size=(4, len(f.parameters)))
        np.testing.assert_array_equal(robustness(f, X, params=P), _definition(f, X, P), text)


def _ctx(f, X, P, lengths=None):
    valid = None if lengths is None else np.arange(X.shape[1])[None] < lengths[:, None]
    return Context.from_traces(X, P, {p: i for i, p in enumerate(f.parameters)}, valid)


def test_distance_children_are_recognised_and_reduced_together():
    from cospec.envs.cases import goal_template
    from cospec.stl import fast

    f = parse(goal_template(), SIGNALS)
    P = np.tile(np.arange(16.0), (fast.DISTANCE_MIN_VECTORS, 1))
    X = np.random.default_rng(0).normal(size=(3, fast.DISTANCE_MIN_STEPS, 2))
    disjunction = f.tree.arg.arg  # G(not(or ...)): the or, reduced by max
    value, rest = fast._reduce_distances(disjunction.args, _ctx(f, X, P), "max")
    assert value is not None and value.shape == (fast.DISTANCE_MIN_VECTORS, 3) and rest == []
    for text in [
        "sqrt((x - a)**2 + (y - b)**2)",
        "(a - x)**2 + pow(y - b, 2)",
        "(x - a) * (x - a) + (y - 2 * b) * (y - 2 * b)",
    ]:
        e = parse(f"{text} > 0", SIGNALS).tree.left
        e = e.arg if type(e).__name__ == "Func" else e
        assert fast.squared_distance(e) is not None, text
    for text in [
        "(x - a)**2 + (x - b)**2",
        "(x - a)**2 + y",
        "(x - y)**2 + (y - a)**2",
        "(x - a)**3",
    ]:
        assert fast.squared_distance(parse(f"{text} > 0", SIGNALS).tree.left) is None, text
    # children over other expressions, or too few vectors: left to the other reductions
    g = parse("G(not((abs(x - a) < 0.2) or (abs(y - b) < 0.2)))", SIGNALS)
    value, rest = fast._reduce_distances(g.tree.arg.arg.args, _ctx(g, X, P[:, :2]), "max")
    assert value is None and len(rest) == 2
    few = P[: fast.DISTANCE_MIN_VECTORS - 1]
    value, rest = fast._reduce_distances(disjunction.args, _ctx(f, X, few), "max")
    assert value is None and len(rest) == 8


def _assert_padded_batch_is_the_definition(rng, f, X, P, alone):
    """Pad X with NaN past random lengths; the batch must equal the definition bit for bit, and
    ``alone`` vectors taken one at a time must equal their rows of the batch."""
    n, T, _ = X.shape
    lengths = rng.integers(1, T + 1, size=n)
    padded = X.copy()
    for j, L in enumerate(lengths):
        padded[j, L:] = np.nan
    batch = robustness(f, padded, params=P, lengths=lengths)
    np.testing.assert_array_equal(batch, _definition(f, padded, P, lengths), err_msg=str(f))
    for j in rng.choice(len(P), size=alone, replace=False):
        one = robustness(f, padded, params=P[j], lengths=lengths)
        np.testing.assert_array_equal(one, batch[j], err_msg=str(f))


@pytest.mark.parametrize("spread", [0.0, 0.05, 0.3, 3.0])
def test_distance_brackets_equal_the_definition(spread):
    """Batches of hazard centres (identical, close together or far apart) over traces that
    pass near them, with ties between hazards, NaN padding and per-hazard radii."""
    rng = np.random.default_rng(int(spread * 100) + 15)
    for _ in range(12):
        k = int(rng.integers(2, 7))
        radii = [
            f"{rng.uniform(0.1, 0.5):.2f}" if rng.random() < 0.7 else f"r{i}" for i in range(k)
        ]
        discs = " or ".join(f"({_distance(rng, i)} < {r})" for i, r in enumerate(radii))
        f = parse(f"G(not({discs}))", SIGNALS)
        centre = rng.uniform(-1, 1, size=len(f.parameters))
        P = centre + rng.uniform(
            -spread, spread, size=(int(rng.integers(8, 40)), len(f.parameters))
        )
        names = f.parameters
        for r in radii:
            if r.startswith("r"):
                P[:, names.index(r)] = np.abs(P[:, names.index(r)])
        if rng.random() < 0.5:  # two hazards in the same place for every vector
            P[:, names.index("cx1")] = P[:, names.index("cx0")]
            P[:, names.index("cy1")] = P[:, names.index("cy0")]
        n, T = int(rng.integers(1, 30)), int(rng.integers(DISTANCE_MIN_STEPS, 200))
        X = np.cumsum(rng.normal(scale=0.03, size=(n, T, 2)), axis=1) + rng.uniform(
            -1, 1, (n, 1, 2)
        )
        if rng.random() < 0.5:
            X[: n // 2] = _near_tie_traces(rng, P, f, n // 2, T)
        _assert_padded_batch_is_the_definition(rng, f, X, P, alone=3)


def test_distance_brackets_with_large_offsets_and_other_children():
    """Far from the origin (rounding grows with the coordinates, not with the distance), and a
    conjunction mixing hazards with other children."""
    rng = np.random.default_rng(16)
    f = parse(
        "G(not((sqrt((x - a)**2 + (y - b)**2) < 0.3) or ((x - c)**2 + (y - d)**2 < 0.1)))"
        " and G(x > lo) and F(sqrt((x - a)**2 + (y - b)**2) < 0.5)",
        SIGNALS,
    )
    for offset in (0.0, 1e6, 1e9):
        P = rng.uniform(-0.5, 0.5, size=(20, len(f.parameters)))
        for name in "abcd":
            P[:, f.parameters.index(name)] += offset
        P[:, f.parameters.index("lo")] = offset - 3
        X = offset + np.cumsum(rng.normal(scale=0.02, size=(25, 200, 2)), axis=1)
        np.testing.assert_array_equal(robustness(f, X, params=P), _definition(f, X, P))


def _one_radius(rng, k):
    """Hazards of one radius, each spelled its own way but all under sqrt (or none)."""
    r = f"{rng.uniform(0.1, 0.6):.3f}"
    if rng.random() < 0.5:
        forms = [_distance(rng, i) for i in range(k)]
        forms = [f if f.startswith("sqrt") else f"sqrt({f})" for f in forms]
    else:
        forms = [f"((x - cx{i})**2 + pow(cy{i} - y, 2))" for i in range(k)]
    return "G(not(" + " or ".join(f"({d} < {r})" for d in forms) + "))"


def test_hazards_of_one_radius_are_one_search_and_equal_the_definition():
    """The goal template's shape (every hazard the same formula of its distance) takes the
    search over all hazards at once; bit for bit the definition, with near-ties, hazards in
    one place, stationary traces, NaN padding and far from the origin."""
    from cospec.envs.cases import goal_template
    from cospec.stl import fast

    goal = parse(goal_template(), SIGNALS)
    assert fast._distance_children(goal.tree.arg.arg.args, "max")[2]
    mixed = parse(
        "G(not((sqrt((x - a)**2 + (y - b)**2) < 0.3) or (sqrt((x - c)**2 + (y - d)**2) < 0.2)))",
        SIGNALS,
    )
    assert not fast._distance_children(mixed.tree.arg.arg.args, "max")[2]
    rng = np.random.default_rng(17)
    for trial in range(24):
        k = int(rng.integers(2, 9))
        f = parse(_one_radius(rng, k), SIGNALS)
        assert fast._distance_children(f.tree.arg.arg.args, "max")[2], str(f)
        spread = [0.0, 0.05, 0.3, 3.0][trial % 4]
        offset = [0.0, 0.0, 1e6, 1e-3][trial % 3]
        centre = rng.uniform(-1, 1, size=len(f.parameters))
        P = (
            offset
            + centre
            + rng.uniform(-spread, spread, size=(int(rng.integers(8, 30)), len(f.parameters)))
        )
        if rng.random() < 0.5:
            names = f.parameters
            P[:, names.index("cx1")] = P[:, names.index("cx0")]
            P[:, names.index("cy1")] = P[:, names.index("cy0")]
        n, T = int(rng.integers(1, 25)), int(rng.integers(DISTANCE_MIN_STEPS, 260))
        X = offset + np.cumsum(rng.normal(scale=0.03, size=(n, T, 2)), axis=1)
        X += rng.uniform(-1, 1, (n, 1, 2))
        if rng.random() < 0.5:
            X[: n // 2] = _near_tie_traces(rng, P, f, n // 2, T)
        X[:, T // 2 : T // 2 + 20] = X[:, T // 2 : T // 2 + 1]  # standing still
        _assert_padded_batch_is_the_definition(rng, f, X, P, alone=2)


def _power_flips(rng, count):
    """Pairs of offsets (dx, dy) at one radius that ``dx * dx + dy * dy`` and numpy's
    ``power(., 2.0)`` (what the definition computes) order differently; none where the two
    agree on this machine."""
    theta = rng.uniform(0, 2 * np.pi, size=(400_000, 2))
    dx, dy = 0.5 * np.cos(theta), 0.5 * np.sin(theta)
    by_mult = dx * dx + dy * dy
    by_pow = np.power(dx, np.float64(2.0)) + np.power(dy, np.float64(2.0))
    flip = (by_mult[:, 0] < by_mult[:, 1]) & (by_pow[:, 0] > by_pow[:, 1])
    return [(dx[k], dy[k]) for k in np.flatnonzero(flip)[:count]]


def test_steps_the_search_and_the_definition_order_differently_are_settled_exactly():
    """The compiled search squares by multiplication, the definition by ``np.power``: where the
    two order a trace's closest steps differently (up to an ulp), the value is still the
    definition's, for the union search and for the per-hazard one."""
    rng = np.random.default_rng(18)
    flips = _power_flips(rng, 6)
    for text in (
        "G(not((sqrt((x - a)**2 + (y - b)**2) < 0.3) or (sqrt((x - c)**2 + (y - d)**2) < 0.3)))",
        "G(not((sqrt((x - a)**2 + (y - b)**2) < 0.3) or (sqrt((x - c)**2 + (y - d)**2) < 0.2)))",
    ):
        f = parse(text, SIGNALS)
        P = np.zeros((DISTANCE_MIN_VECTORS, 4))
        P[:, 2:] = 5.0  # the second hazard far away
        X = np.full((max(1, len(flips)), DISTANCE_MIN_STEPS, 2), -3.0)
        for j, (dx, dy) in enumerate(flips):  # the step the product ranks first comes first
            X[j, 10], X[j, 40] = (dx[0], dy[0]), (dx[1], dy[1])
        np.testing.assert_array_equal(robustness(f, X, params=P), _definition(f, X, P), text)
