"""Robustness of cospec.stl against rtamt and against its own definitions."""

import re
from pathlib import Path

import numpy as np
import pytest

from cospec.stl import cost, parse, pointwise, robustness, satisfied

SIGNALS = ["x", "y", "z"]
CIRCLE = "G(not((x < a) or (x > b)))"
PAPER = Path(__file__).resolve().parents[2] / "shared" / "data" / "paper_initial_traces"


# ---------------------------------------------------------------------------- random formulas


def _random_expr(rng, depth):
    kind = rng.integers(0, 6) if depth > 0 else rng.integers(0, 2)
    if kind == 0:
        return str(rng.choice(SIGNALS))
    if kind == 1:
        return f"{rng.uniform(-2, 2):.3f}"
    left, right = _random_expr(rng, depth - 1), _random_expr(rng, depth - 1)
    if kind == 2:
        return f"({left} {rng.choice(['+', '-', '*'])} {right})"
    if kind == 3:
        return f"abs({left})"
    if kind == 4:
        return f"sqrt(abs({left}))"
    return f"pow({left}, 2)"


def _interval(rng):
    if rng.random() < 0.4:
        return ""
    a = int(rng.integers(0, 4))
    return f"[{a}:{a + int(rng.integers(0, 5))}]"


_UNARY = ["not", "always", "eventually", "historically", "once"]
_STEP = ["prev", "s_prev", "next", "s_next", "rise", "fall"]
_BINARY = ["and", "or", "implies", "iff", "xor", "until", "since", "unless"]


def _random_formula(rng, depth, ops=None):
    """A random formula in rtamt's syntax, fully parenthesised. ``ops`` limits the operators."""
    kinds = ops or (_UNARY + _STEP + _BINARY)
    if depth == 0 or rng.random() < 0.15:
        op = rng.choice(["<", "<=", ">", ">=", "==", "!=="] if ops is None else ["<", ">="])
        return f"({_random_expr(rng, 1)} {op} {_random_expr(rng, 1)})"
    kind = str(rng.choice(kinds))
    sub = lambda: _random_formula(rng, depth - 1, ops)  # noqa: E731
    if kind == "not" or kind in _STEP:
        return f"({kind}({sub()}))"
    if kind in _UNARY:
        return f"({kind}{_interval(rng)} {sub()})"
    if kind in ("until", "since"):
        return f"({sub()} {kind}{_interval(rng)} {sub()})"
    if kind == "unless":  # rtamt 0.4.10 fails on unbounded unless
        a = int(rng.integers(0, 3))
        return f"({sub()} unless[{a}:{a + int(rng.integers(0, 4))}] {sub()})"
    return f"({sub()} {kind} {sub()})"


def _rtamt_signal(text, trace):
    """rtamt's discrete-time offline robustness at every step."""
    rtamt = pytest.importorskip("rtamt")
    spec = rtamt.StlDiscreteTimeSpecification()
    for name in SIGNALS:
        spec.declare_var(name, "float")
    spec.spec = text
    spec.parse()
    data = {"time": list(range(trace.shape[0]))}
    for i, name in enumerate(SIGNALS):
        data[name] = [float(v) for v in trace[:, i]]
    return np.array([v for _, v in spec.evaluate(data)])


def _rtamt_value(text, trace):
    return _rtamt_signal(text, trace)[0]


def test_matches_rtamt_on_random_formulas():
    """Time-0 robustness equals rtamt's discrete-time offline value on 300 random formulas
    over the operators of the original language."""
    pytest.importorskip("rtamt")
    rng = np.random.default_rng(7)
    ops = ["not", "and", "or", "implies", "always", "eventually", "until"]
    for _ in range(300):
        text = _random_formula(rng, int(rng.integers(1, 4)), ops)
        T = int(rng.integers(2, 12))  # rtamt fails on one-sample traces
        trace = rng.normal(size=(T, len(SIGNALS)))
        ours = float(robustness(parse(text, SIGNALS), trace))
        theirs = _rtamt_value(text, trace)
        assert ours == pytest.approx(theirs, rel=1e-12, abs=1e-12), text


def test_matches_rtamt_at_every_step_on_random_formulas_with_every_operator():
    """The robustness signal equals rtamt's offline output at every step, on 400 random
    formulas mixing every operator (past and future, bounded and unbounded), and the time-0
    shortcut equals the signal's first value."""
    pytest.importorskip("rtamt")
    rng = np.random.default_rng(11)
    seen, with_nan = set(), 0
    for _ in range(400):
        text = _random_formula(rng, int(rng.integers(1, 4)))
        T = int(rng.integers(2, 12))
        trace = rng.normal(size=(T, len(SIGNALS)))
        theirs = _rtamt_signal(text, trace)
        if np.isnan(theirs).any():
            # iff/xor of two equal infinities is NaN, and Python's min/max then depend on the
            # argument order where numpy's propagate NaN: not comparable
            with_nan += 1
            continue
        f = parse(text, SIGNALS)
        ours = robustness(f, trace, at="all")
        assert ours.shape == (T,)
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-12, err_msg=text)
        assert float(robustness(f, trace)) == pytest.approx(ours[0], rel=1e-12, abs=1e-12), text
        seen.update(w for w in re.findall(r"[a-z_]+", text) if w not in SIGNALS)
    assert with_nan < 40
    for op in _UNARY + _STEP + _BINARY:
        assert op in seen, op


def test_paper_circle_formula_matches_rtamt_exactly_on_paper_traces():
    if not PAPER.exists():
        pytest.skip("paper traces not available")
    data = np.load(PAPER / "circle.npz")
    traces = np.concatenate([data["safe"][:3], data["unsafe"][:3]])
    f = parse(CIRCLE, ["x", "y"]).bind(a=-1.2, b=1.0)
    ours = robustness(f, traces)
    rtamt = pytest.importorskip("rtamt")
    spec = rtamt.StlDiscreteTimeSpecification()
    spec.declare_var("x", "float")
    spec.declare_var("y", "float")
    spec.spec = "always(not((x < -1.2) or (x > 1.0)))"
    spec.parse()
    for i, tr in enumerate(traces):
        data_i = {"time": list(range(len(tr))), "x": list(tr[:, 0]), "y": list(tr[:, 1])}
        assert ours[i] == spec.evaluate(data_i)[0][1]


# ---------------------------------------------------------------------------- definitions


def test_table_semantics_by_hand():
    tr = np.array([[0.0, 1.0, 0.0], [2.0, -1.0, 0.0], [1.0, 0.5, 0.0]])
    r = lambda text: float(robustness(parse(text, SIGNALS), tr))  # noqa: E731
    assert r("x > 0.5") == -0.5  # at time 0: x - c
    assert r("x < 0.5") == 0.5  # c - x
    assert r("G(x > 0.5)") == -0.5
    assert r("F(x > 0.5)") == 1.5
    assert r("F[1:2](y > 0)") == 0.5
    assert r("G[1:5](x > 0)") == 1.0  # window truncated at the end of the trace
    assert r("F[5:9](x > 0)") == -np.inf  # empty window
    assert r("G[5:9](x > 0)") == np.inf
    assert r("(x > 0.5) and (y > 0)") == -0.5
    assert r("(x > 0.5) or (y > 0)") == 1.0
    assert r("(x > 0.5) -> (y > 2)") == max(0.5, -1.0)
    assert r("true") == np.inf and r("false") == -np.inf
    # strict until: y > 0 must hold on [0, t') only, so the x at t' = 1 counts with y(0)
    assert r("(y > 0) U (x > 1.5)") == min(1.0, 0.5)


def test_batched_parameters_equal_one_binding_at_a_time():
    rng = np.random.default_rng(0)
    traces = rng.normal(size=(20, 30, 3))
    f = parse("G(not((x < a) or (x > b))) and F[0:5](sqrt((y - c)**2 + (z - d)**2) < 1.5)", SIGNALS)
    P = rng.uniform(-1, 1, size=(7, 4))
    batch = robustness(f, traces, params=P)
    assert batch.shape == (7, 20)
    for m, row in enumerate(P):
        bound = f.bind(dict(zip(f.parameters, row)))
        np.testing.assert_array_equal(batch[m], robustness(bound, traces))
        np.testing.assert_array_equal(batch[m], robustness(f, traces, params=row))
    mapping = {name: P[:, i] for i, name in enumerate(f.parameters)}
    np.testing.assert_array_equal(robustness(f, traces, params=mapping), batch)


def test_pushdown_equals_plain_evaluation():
    """The reduction pushed into G equals the full time-series evaluation, with lengths too."""
    from cospec.stl.semantics import Context, evaluate

    rng = np.random.default_rng(1)
    traces = rng.normal(size=(15, 40, 3))
    lengths = rng.integers(1, 41, size=15)
    text = (
        "G(not("
        + " or ".join(f"(sqrt((x - cx{i})**2 + (y - cy{i})**2) < 0.4)" for i in range(4))
        + ")) and G((z > lo) and (2 - z > lo))"
    )
    f = parse(text, SIGNALS)
    P = rng.uniform(-1, 1, size=(5, len(f.parameters)))
    fast = robustness(f, traces, params=P, lengths=lengths)
    valid = np.arange(40)[None] < lengths[:, None]
    ctx = Context.from_traces(traces, P, {n: i for i, n in enumerate(f.parameters)}, valid)
    slow = np.broadcast_to(evaluate(f.tree, ctx), (5, 15, 40))[..., 0]
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "text",
    ["G(x > a)", "F[1:3](x > a) or G(y < a)", "(x > a) U[0:4] (y > 0)", "(x > a) U (y > 0)"],
)
def test_lengths_equal_truncated_traces(text):
    rng = np.random.default_rng(2)
    traces = rng.normal(size=(6, 25, 3))
    lengths = np.array([25, 1, 7, 12, 3, 24])
    traces_padded = traces.copy()
    for i, L in enumerate(lengths):
        traces_padded[i, L:] = 1e6  # padding must not matter
    f = parse(text, SIGNALS).bind(a=0.1)
    batched = robustness(f, traces_padded, lengths=lengths)
    each = [float(robustness(f, traces[i, :L])) for i, L in enumerate(lengths)]
    np.testing.assert_array_equal(batched, each)


def test_pointwise_and_cost():
    f = parse(CIRCLE, ["x", "y"]).bind(a=-1.2, b=1.0)
    states = np.array([[[0.0, 0.0], [1.5, 0.0], [-1.3, 2.0], [1.0, 0.0]]])
    rho = pointwise(f, states)
    assert rho.shape == (1, 4)
    np.testing.assert_allclose(rho[0], [1.0, -0.5, -0.1, 0.0], atol=1e-12)
    np.testing.assert_array_equal(cost(f, states)[0], [0.0, 1.0, 1.0, 0.0])
    assert cost(f, np.array([1.5, 0.0])) == 1.0  # one state
    assert cost(f, states).dtype == np.float32
    # the robustness of a trace is the minimum of the pointwise values for G(not psi)
    assert float(robustness(f, states[0])) == rho.min()
    # several parameter vectors at once
    g = parse(CIRCLE, ["x", "y"])
    both = pointwise(g, states, params=np.array([[-1.2, 1.0], [-2.0, 2.0]]))
    assert both.shape == (2, 1, 4)
    assert (both[1] > 0).all()


def test_satisfied_is_robustness_strictly_positive():
    f = parse("G(x < 1)", SIGNALS)
    traces = np.zeros((3, 4, 3))
    traces[1, 2, 0] = 1.0  # robustness exactly 0: not satisfied
    traces[2, 3, 0] = 2.0
    np.testing.assert_array_equal(satisfied(f, traces), [True, False, False])


def test_input_errors_name_the_problem():
    f = parse(CIRCLE, ["x", "y"])
    traces = np.zeros((2, 5, 2))
    with pytest.raises(ValueError, match="unbound parameter.*a, b"):
        robustness(f, traces)
    with pytest.raises(ValueError, match="reads 2 signal.*x, y.*3 column"):
        robustness(f.bind(a=0, b=1), np.zeros((2, 5, 3)))
    bad = traces.copy()
    bad[1, 3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN in trace 1 at step 3, signal 'y'"):
        robustness(f.bind(a=0, b=1), bad)
    # NaN past a trace's length is padding and is ignored
    assert robustness(f.bind(a=-1, b=1), bad, lengths=[5, 3]).shape == (2,)
    with pytest.raises(ValueError, match=r"params must be shaped \(m, 2\)"):
        robustness(f, traces, params=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="no value for parameter.*b"):
        robustness(f, traces, params={"a": 1.0})
    with pytest.raises(ValueError, match="length of trace 0 is 9"):
        robustness(f.bind(a=0, b=1), traces, lengths=[9, 2])


def test_large_batches_are_chunked_consistently(monkeypatch):
    import cospec.stl.formula as formula_module

    rng = np.random.default_rng(3)
    traces = rng.normal(size=(30, 50, 2))
    f = parse("G(not(sqrt((x - cx)**2 + (y - cy)**2) < 0.5))", ["x", "y"])
    P = rng.uniform(-1, 1, size=(9, 2))
    whole = robustness(f, traces, params=P)
    g = parse("H[0:k](x > cx) and ((y > cy) S[1:3] (x < 0)) and F(y > cy)", ["x", "y"])
    Q = np.column_stack([rng.integers(0, 4, size=9), P])
    signal = robustness(g, traces, params=Q, at="all")
    monkeypatch.setattr(formula_module, "CHUNK_ELEMENTS", 64)
    monkeypatch.setattr(formula_module, "SIGNAL_CHUNK_ELEMENTS", 64)
    np.testing.assert_array_equal(robustness(f, traces, params=P), whole)
    np.testing.assert_array_equal(robustness(g, traces, params=Q, at="all"), signal)


def test_lengths_equal_truncated_traces_for_every_operator():
    """Padding past a trace's length never changes a value, at any step, for any operator."""
    rng = np.random.default_rng(5)
    for _ in range(60):
        f = parse(_random_formula(rng, int(rng.integers(1, 4))), SIGNALS)
        traces = rng.normal(size=(4, 9, 3))
        lengths = np.array([9, 1, 4, 6])
        padded = traces.copy()
        for i, L in enumerate(lengths):
            padded[i, L:] = 1e6
        with np.errstate(invalid="ignore"):
            every = robustness(f, padded, lengths=lengths, at="all")
            first = robustness(f, padded, lengths=lengths)
            for i, L in enumerate(lengths):
                alone = robustness(f, traces[i, :L], at="all")
                np.testing.assert_array_equal(every[i, :L], alone, err_msg=str(f))
                np.testing.assert_array_equal(first[i], alone[0], err_msg=str(f))


def test_time_zero_shortcuts_equal_the_definition_with_parameters():
    """The exact shortcuts (fast.py) give the definition's value at time 0 for templates."""
    rng = np.random.default_rng(8)
    templates = [
        "G(not((x < a) or (x > b))) and F[0:3](y > a)",
        "G(sqrt((x - a)**2 + (y - b)**2) > 0.3) or (z > a) U[1:3] (y < b)",
        "G(not(abs(x - a) < 0.2 or pow(y - b, 2) < 0.1)) and H(z > a - 3)",
        "F(once[0:2](x > a)) and G((y > b) -> X(z > a)) and rise(x > b)",
    ]
    traces = rng.normal(size=(12, 20, 3))
    lengths = rng.integers(1, 21, size=12)
    for text in templates:
        f = parse(text, SIGNALS)
        P = rng.uniform(-1, 1, size=(6, len(f.parameters)))
        fast = robustness(f, traces, params=P, lengths=lengths)
        every = robustness(f, traces, params=P, lengths=lengths, at="all")
        np.testing.assert_array_equal(fast, every[..., 0], err_msg=text)
