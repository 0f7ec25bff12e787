"""One table per operator on a small signal, with the values worked out by hand.

The signal has four steps; ``p = (x > 0)`` has robustness ``x`` and ``q = (y > 0)`` has ``y``:

    t      0   1   2   3
    p = x  1   3  -2   0
    q = y  0   2   1  -1
"""

import numpy as np
import pytest

from cospec.stl import STLSyntaxError, parse, robustness

INF = np.inf
SIGNALS = ["x", "y"]
TRACE = np.array([[1.0, 0.0], [3.0, 2.0], [-2.0, 1.0], [0.0, -1.0]])
P, Q = "(x > 0)", "(y > 0)"


def signal(text, **kw):
    return robustness(parse(text, SIGNALS, **kw), TRACE, at="all")


TABLE = [
    # next: the value one step later; past the end +inf (weak) or -inf (strong)
    (f"next {P}", [3, -2, 0, INF]),
    (f"X {P}", [3, -2, 0, INF]),
    (f"s_next {P}", [3, -2, 0, -INF]),
    # prev: the value one step earlier; before the start +inf (weak) or -inf (strong)
    (f"prev {P}", [INF, 1, 3, -2]),
    (f"Y {P}", [INF, 1, 3, -2]),
    (f"s_prev {P}", [-INF, 1, 3, -2]),
    # rise: min(-p(t-1), p(t)) with p(-1) = -inf: min(inf,1), min(-1,3), min(-3,-2), min(2,0)
    (f"rise {P}", [1, -1, -3, 0]),
    # fall: min(p(t-1), -p(t)) with p(-1) = +inf: min(inf,-1), min(1,-3), min(3,2), min(-2,0)
    (f"fall {P}", [-1, -3, 2, -2]),
    # iff: -|p - q| = -|1-0|, -|3-2|, -|-2-1|, -|0+1|; xor: |p - q|
    (f"{P} iff {Q}", [-1, -1, -3, -1]),
    (f"{P} <-> {Q}", [-1, -1, -3, -1]),
    (f"{P} xor {Q}", [1, 1, 3, 1]),
    # == is -|x - y|, !== is |x - y|
    ("x == y", [-1, -1, -3, -1]),
    ("x !== y", [1, 1, 3, 1]),
    # implies: max(-p, q) = max(-1,0), max(-3,2), max(2,1), max(0,-1)
    (f"{P} -> {Q}", [0, 2, 2, 0]),
    # once: running max 1, 3, 3, 3; historically: running min 1, 1, -2, -2
    (f"once {P}", [1, 3, 3, 3]),
    (f"O {P}", [1, 3, 3, 3]),
    (f"historically {P}", [1, 1, -2, -2]),
    (f"H {P}", [1, 1, -2, -2]),
    # once[1:2]: max over [t-2, t-1]: {}, {p0}, {p0,p1}, {p1,p2}
    (f"once[1:2] {P}", [-INF, 1, 3, 3]),
    # historically[1:2]: min over the same windows
    (f"historically[1:2] {P}", [INF, 1, 1, -2]),
    # always / eventually: suffix min -2,-2,-2,0 and suffix max 3,3,0,0
    (f"always {P}", [-2, -2, -2, 0]),
    (f"eventually {P}", [3, 3, 0, 0]),
    # G[1:2]: min over [t+1, t+2] cut at the end: {3,-2}, {-2,0}, {0}, {}
    (f"G[1:2] {P}", [-2, -2, 0, INF]),
    (f"F[1:2] {P}", [3, 0, 0, -INF]),
    # since: S(t) = max(q(t), min(p(t), S(t-1))), S(-1) = -inf:
    #   max(0, -inf) = 0; max(2, min(3, 0)) = 2; max(1, min(-2, 2)) = 1; max(-1, min(0, 1)) = 0
    (f"{P} since {Q}", [0, 2, 1, 0]),
    (f"{P} S {Q}", [0, 2, 1, 0]),
    # since[1:2]: max over t' in [t-2, t-1] of min(q(t'), p on (t', t]):
    #   t=0: none; t=1: t'=0 min(0, 3) = 0; t=2: t'=1 min(2, -2), t'=0 min(0, 3, -2) -> -2;
    #   t=3: t'=2 min(1, 0) = 0, t'=1 min(2, -2, 0) = -2 -> 0
    (f"{P} since[1:2] {Q}", [-INF, 0, -2, 0]),
    # until: U(t) = max(q(t), min(p(t), U(t+1))), U(4) = -inf:
    #   t=3: -1; t=2: max(1, min(-2, -1)) = 1; t=1: max(2, .) = 2; t=0: max(0, min(1, 2)) = 1
    (f"{P} until {Q}", [1, 2, 1, -1]),
    # until[1:2]: max over t' in [t+1, t+2] of min(q(t'), p on [t, t')):
    #   t=0: min(2, 1) = 1, min(1, 1, 3) = 1; t=1: min(1, 3) = 1, min(-1, 3, -2) = -2 -> 1;
    #   t=2: min(-1, -2) = -2; t=3: none -> -inf
    (f"{P} U[1:2] {Q}", [1, 1, -2, -INF]),
    # unless[1:2]: max(G[0:2] p, p U[1:2] q); G[0:2] p = -2, -2, -2, 0
    (f"{P} unless[1:2] {Q}", [1, 1, -2, 0]),
    (f"{P} W[1:2] {Q}", [1, 1, -2, 0]),
    # a named constant stands for its number: x > c with c = 1 is x - 1
    ("x > c", [0, 2, -3, -1]),
    # rtamt's assignment form: the output name is dropped
    (f"out = once {P}", [1, 3, 3, 3]),
]


@pytest.mark.parametrize("text, expected", TABLE, ids=[t for t, _ in TABLE])
def test_operator_table(text, expected):
    values = signal(text, constants={"c": 1.0})
    np.testing.assert_array_equal(values, np.array(expected, dtype=float))
    # the time-0 shortcut agrees with the signal
    f = parse(text, SIGNALS, constants={"c": 1.0})
    assert float(robustness(f, TRACE)) == expected[0]


def test_table_agrees_with_rtamt():
    rtamt = pytest.importorskip("rtamt")
    for text, expected in TABLE:
        spec = rtamt.StlDiscreteTimeSpecification()
        for name in SIGNALS:
            spec.declare_var(name, "float")
        spec.declare_const("c", "float", "1.0")
        if text.startswith("out"):
            spec.declare_var("out", "float")
        spec.spec = text
        spec.parse()
        data = {"time": [0, 1, 2, 3], "x": list(TRACE[:, 0]), "y": list(TRACE[:, 1])}
        theirs = [v for _, v in spec.evaluate(data)]
        assert theirs == expected, text


def test_parametric_interval_bounds_per_vector():
    f = parse("F[0:k](x > a)", SIGNALS)
    assert f.parameters == ("k", "a") and f.step_parameters == ("k",)
    P = np.array([[0, 0.0], [1, 0.0], [2, 0.5], [3, 0.0], [1, 0.0]])
    batch = robustness(f, TRACE, params=P, at="all")
    assert batch.shape == (5, 4)
    # F[0:0] p = p; F[0:1] p = 3, 3, 0, 0; F[0:2](x > 0.5) = 2.5, 2.5, -0.5, -0.5
    np.testing.assert_array_equal(batch[0], [1, 3, -2, 0])
    np.testing.assert_array_equal(batch[1], [3, 3, 0, 0])
    np.testing.assert_array_equal(batch[2], [2.5, 2.5, -0.5, -0.5])
    for row, values in zip(P, batch):
        bound = f.bind(k=row[0], a=row[1])
        np.testing.assert_array_equal(robustness(bound, TRACE, at="all"), values)
    np.testing.assert_array_equal(robustness(f, TRACE, params=P), batch[:, 0])


def test_parametric_interval_errors():
    f = parse("G[a:b](x > 0)", SIGNALS)
    with pytest.raises(ValueError, match="interval bound 'a' must be a whole number"):
        robustness(f, TRACE, params=[0.5, 2])
    with pytest.raises(ValueError, match="empty interval"):
        robustness(f, TRACE, params=[3, 2])
    with pytest.raises(ValueError, match="'b' is an interval bound: it must be a whole number"):
        f.bind(b=1.5)
    with pytest.raises(ValueError, match=r"empty interval \[3:2\] after binding"):
        f.bind(a=3, b=2)


def test_every_step_shapes_and_lengths():
    f = parse(f"once[0:1] {P} and next {Q}", SIGNALS)
    traces = np.stack([TRACE, TRACE[::-1]])
    out = robustness(f, traces, at="all", lengths=[4, 2])
    assert out.shape == (2, 4)
    assert np.isnan(out[1, 2:]).all()  # past the second trace's length
    np.testing.assert_array_equal(out[1, :2], robustness(f, TRACE[::-1][:2], at="all"))
    np.testing.assert_array_equal(out[0], robustness(f, TRACE, at="all"))
    with pytest.raises(ValueError, match="at must be 0"):
        robustness(f, TRACE, at=1)


def test_assignment_and_constant_errors():
    with pytest.raises(STLSyntaxError, match="cannot assign to the input signal 'x'"):
        parse("x = x > 1", SIGNALS)
    with pytest.raises(STLSyntaxError, match="'=' only assigns a whole formula"):
        parse("x > 1 = y", SIGNALS)
    with pytest.raises(ValueError, match="both as a signal and as a constant"):
        parse("x > 1", SIGNALS, constants={"x": 1.0})
    with pytest.raises(ValueError, match="constant 'c' must be a number"):
        parse("x > c", SIGNALS, constants={"c": "one"})
    with pytest.raises(STLSyntaxError, match="whole numbers of steps, got constant 'c' = 1.5"):
        parse("F[0:c](x > 0)", SIGNALS, constants={"c": 1.5})
    # a constant bound is a number of steps; constants are not parameters
    f = parse("F[0:c](x > d)", SIGNALS, constants={"c": 2, "d": 0.5})
    assert f.parameters == () and str(f) == "F[0:2](x > 0.5)"
