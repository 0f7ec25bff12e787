"""Parsing, printing, binding and syntax errors of cospec.stl."""

import re

import pytest

from cospec.stl import STLSyntaxError, parse

SIGNALS = ["x", "y", "v_x"]

ROUND_TRIP = [
    "G(not((x < x_neg) or (x > x_pos)))",
    "G(not(v_x > u_max))",
    "F[0:5](x >= 0.5) and G[2:10](y <= -1.0)",
    "always[0,3](x > a) -> eventually(y < b)",
    "(x > 0) U (y > 1)",
    "(x > 0) until[1:4] (y > 1)",
    "!(x > 1) & (y < 2) | (v_x >= 3)",
    "not(true) or false",
    "abs(x - y) < sqrt(pow(x, 2) + y**2)",
    "-x**2 + (-2.0)**2 > exp(-1.5) * 3 / 4",
    "x - -1.5 > 2e-3",
    "prev(x > 0) and s_prev(y > 0) and next(x > 1) and s_next(y < 1)",
    "rise(x > 0) or fall(y == 1) or (v_x !== 2)",
    "(x > 0) iff ((y > 0) xor (v_x > 0))",
    "once[1:3](x > 0) -> historically(y > a)",
    "(x > 0) since[0:k] (y > 1) and (x > 0) S (y > 1)",
    "(x > 0) unless[1:2] (y > 1)",
    "G[a:b](F[0:k](x > c))",
    "G(not("
    + " or ".join(f"(sqrt((x - cx{i})**2 + (y - cy{i})**2) < 0.4)" for i in (1, 2, 3))
    + "))",
]


@pytest.mark.parametrize("text", ROUND_TRIP)
def test_print_then_parse_gives_the_same_formula(text):
    f = parse(text, SIGNALS)
    again = parse(str(f), SIGNALS)
    assert again == f
    assert str(again) == str(f)


def test_parameters_in_order_of_first_appearance():
    f = parse("G(not((y < b) or (x > a) or (x < b) or (v_x > c)))", SIGNALS)
    assert f.parameters == ("b", "a", "c")
    goal = parse(ROUND_TRIP[-1], SIGNALS)
    assert goal.parameters == ("cx1", "cy1", "cx2", "cy2", "cx3", "cy3")


def test_bind_replaces_parameters_and_prints_numbers():
    f = parse("G(not((x < x_neg) or (x > x_pos)))", SIGNALS)
    g = f.bind(x_neg=-1.2, x_pos=1.0)
    assert g.parameters == ()
    assert g.is_bound and not f.is_bound
    assert str(g) == "G(not((x < -1.2) or (x > 1.0)))"
    assert f.bind({"x_neg": -1.2}).parameters == ("x_pos",)
    assert f.bind({"x_neg": -1.2}, x_pos=1.0) == g
    assert parse(str(g), SIGNALS) == g


def test_bind_unknown_parameter_is_an_error():
    f = parse("G(x < a)", SIGNALS)
    with pytest.raises(ValueError, match="unknown parameter.*'b'.*free parameters are: a"):
        f.bind(b=1.0)
    with pytest.raises(ValueError, match="finite"):
        f.bind(a=float("nan"))


def test_display_rounding():
    f = parse("x > a", SIGNALS).bind(a=0.123456789)
    assert f.to_text(digits=4) == "x > 0.1235"
    assert str(f) == "x > 0.123456789"


def test_keyword_synonyms_parse_to_the_same_tree():
    a = parse("G[0:3](not(x > 1) and (y < 2) or (v_x > 0))", SIGNALS)
    b = parse("always[0,3](!(x > 1) && (y < 2) || (v_x > 0))", SIGNALS)
    assert a == b
    assert parse("(x > 1) -> (y > 1)", SIGNALS) == parse("(x > 1) implies (y > 1)", SIGNALS)
    assert parse("F(x > 1)", SIGNALS) == parse("eventually(x > 1)", SIGNALS)
    assert parse("(x > 1) U (y > 1)", SIGNALS) == parse("(x > 1) until (y > 1)", SIGNALS)
    assert parse("pow(x, 2) > 1", SIGNALS) != parse("x**2 > 1", SIGNALS)  # kept as written


def test_rtamt_synonyms_parse_to_the_same_tree():
    pairs = [
        ("historically(x > 1)", "H(x > 1)"),
        ("once[0:2](x > 1)", "O[0,2](x > 1)"),
        ("(x > 1) since (y > 1)", "(x > 1) S (y > 1)"),
        ("(x > 1) unless[0:1] (y > 1)", "(x > 1) W[0:1] (y > 1)"),
        ("next(x > 1)", "X(x > 1)"),
        ("prev(x > 1)", "Y(x > 1)"),
        ("(x > 1) iff (y > 1)", "(x > 1) <-> (y > 1)"),
        ("out = G(x > 1)", "G(x > 1)"),
    ]
    for a, b in pairs:
        assert parse(a, SIGNALS) == parse(b, SIGNALS), a


def test_new_precedence():
    # iff/xor bind loosest (left-associative), then implies; since/unless like until
    f = parse("x > 1 -> y > 1 iff v_x > 1 xor x > 2", SIGNALS)
    assert str(f) == "(((x > 1.0) -> (y > 1.0)) iff (v_x > 1.0)) xor (x > 2.0)"
    g = parse("x > 1 and y > 1 S v_x > 1", SIGNALS)
    assert str(g) == "(x > 1.0) and ((y > 1.0) S (v_x > 1.0))"
    h = parse("not prev x > 1", SIGNALS)
    assert str(h) == "not(prev(x > 1.0))"


def test_interval_bounds_may_be_parameters_in_text_order():
    f = parse("G[lo:hi]((x > a) U[0:k] (y > b))", SIGNALS)
    assert f.parameters == ("lo", "hi", "a", "k", "b")
    assert f.step_parameters == ("lo", "hi", "k")
    assert str(f.bind(lo=1, hi=4, k=2)) == "G[1:4]((x > a) U[0:2] (y > b))"


def test_precedence():
    # and binds tighter than or, or tighter than implies; implies is right-associative
    f = parse("x > 1 or y > 1 and v_x > 1", SIGNALS)
    assert str(f) == "(x > 1.0) or ((y > 1.0) and (v_x > 1.0))"
    g = parse("x > 1 -> y > 1 -> v_x > 1", SIGNALS)
    assert str(g) == "(x > 1.0) -> ((y > 1.0) -> (v_x > 1.0))"
    h = parse("x + 2 * y - 3 > -x ** 2", SIGNALS)
    assert str(h) == "x + 2.0 * y - 3.0 > -x**2"


@pytest.mark.parametrize(
    "text, column, message",
    [
        ("G(x <", 6, "expected a number, signal or parameter"),
        ("G(not((x < a) or x > b)", 24, "expected ')'"),
        ("x != 1", 3, "not-equal is written '!=='"),
        ("F[3:1](x > 0)", 5, "empty interval"),
        ("F[0:1.5](x > 0)", 5, "whole numbers of steps"),
        ("F[0:x](x > 0)", 5, "an interval bound cannot be the signal 'x'"),
        ("x > 1 -> = y", 10, "expected a formula"),
        ("x > 1 $ y", 7, "unexpected character '$'"),
        ("G(x)", 5, "expected a comparison"),
        ("x > 1 y > 2", 7, "unexpected 'y'"),
        ("", 1, "expected a formula"),
    ],
)
def test_syntax_errors_show_the_column(text, column, message):
    with pytest.raises(STLSyntaxError, match=re.escape(message)) as info:
        parse(text, SIGNALS)
    err = info.value
    assert err.column + 1 == column
    lines = str(err).splitlines()
    assert f"at column {column}" in lines[0]
    assert lines[1] == "  " + text
    assert lines[2] == "  " + " " * (column - 1) + "^"
    assert isinstance(err, ValueError)


def test_bad_signal_declarations():
    with pytest.raises(ValueError, match="keyword"):
        parse("G > 1", ["G"])
    with pytest.raises(ValueError, match="declared twice"):
        parse("x > 1", ["x", "x"])
    assert parse("x > 1", "x, y").signals == ("x", "y")


def test_formulas_pickle_and_hash():
    import pickle

    f = parse(ROUND_TRIP[0], SIGNALS)
    assert pickle.loads(pickle.dumps(f)) == f
    assert len({f, parse(ROUND_TRIP[0], SIGNALS)}) == 1
