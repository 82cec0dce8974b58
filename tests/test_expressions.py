"""The safe expression language: what it accepts, what it refuses, and that it computes right."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from agent.errors import ExpressionError
from agent.expressions import FUNCTIONS, MAX_LENGTH, bind_all, parse, parse_vector

POINTS = [(0.0, 1, 8), (0.37, 3, 8), (1.5, 8, 8), (-2.25, 5, 16), (12.0, 2, 3)]


@pytest.mark.parametrize(
    "text, reference",
    [
        ("5*cos(t + (i-1)*pi/4)", lambda t, i, N: 5 * math.cos(t + (i - 1) * math.pi / 4)),
        ("-5*cos(t + (i-1)*pi/4)", lambda t, i, N: -5 * math.cos(t + (i - 1) * math.pi / 4)),
        ("5*sin(t + 2*pi*(i-1)/N)", lambda t, i, N: 5 * math.sin(t + 2 * math.pi * (i - 1) / N)),
        ("t**2 - 3*t + 1/2", lambda t, i, N: t**2 - 3 * t + 0.5),
        ("E**(-t) + exp(-t)", lambda t, i, N: 2 * math.exp(-t)),
        ("atan2(sin(t), cos(t) + 2) + tanh(t)", lambda t, i, N: math.atan2(math.sin(t), math.cos(t) + 2) + math.tanh(t)),
        ("sqrt(1 + t**2) * log(2 + i)", lambda t, i, N: math.sqrt(1 + t * t) * math.log(2 + i)),
        ("log(8, 2) + abs(t) + Abs(-t)", lambda t, i, N: 3 + 2 * abs(t)),
        ("sign(t) * sinh(t/4) + cosh(t/8)", lambda t, i, N: ((t > 0) - (t < 0)) * math.sinh(t / 4) + math.cosh(t / 8)),
        ("min(t, i, N) + max(t, 1)", lambda t, i, N: min(t, i, N) + max(t, 1)),
        ("+t - -t", lambda t, i, N: 2 * t),
        ("2**3**2", lambda t, i, N: 2.0**9),
        ("tan(t/10) + asin(0.5) + acos(0.5) + atan(t)", lambda t, i, N: math.tan(t / 10) + math.pi / 2 + math.atan(t)),
    ],
)
def test_evaluation_matches_math(text, reference):
    expr = parse(text)
    assert expr.text == text
    for t, i, N in POINTS:
        assert expr.evaluate(t, i, N) == pytest.approx(reference(t, i, N), rel=1e-12, abs=1e-12)
        # bound to (i, N), t-free parts folded: the very same float, not just a close one
        assert expr.bind(i, N)(t) == expr.evaluate(t, i, N)


def test_sign_at_zero_and_names():
    assert parse("sign(t)").evaluate(0.0, 1, 1) == 0.0
    assert parse("sign(t)").evaluate(-3.0, 1, 1) == -1.0
    assert parse("t*i + pi").names == frozenset({"t", "i"})
    assert parse("3").evaluate(1.0, 1, 1) == 3.0


def test_canonical_text_reparses_to_same_tree():
    expr = parse("5*cos(t + (i-1)*pi/4) - -2**t")
    again = parse(expr.canonical)
    assert again.tree == expr.tree
    for t, i, N in POINTS:
        assert again.evaluate(t, i, N) == expr.evaluate(t, i, N)


@pytest.mark.parametrize(
    "text, says",
    [
        ("__import__('os').system('x')", "attribute"),
        ("__import__('os')", "__import__"),
        ("t.real", "attribute"),
        ("(t, i)[0]", "subscript"),
        ("(lambda: 1)()", "calling"),
        ("[x for x in (1, 2)]", "comprehension"),
        ("'abc'", "str"),
        ("True + t", "bool"),
        ("1j * t", "complex"),
        ("x + 1", "'x'"),
        ("e", "'e'"),
        ("sin(x=t)", "keyword"),
        ("sin(*t)", "starred"),
        ("t if t else i", "conditional"),
        ("t < 1", "comparison"),
        ("t % 2", "Mod"),
        ("t // 2", "FloorDiv"),
        ("~i", "Invert"),
        ("floor(t)", "'floor'"),
        ("eval('1')", "'eval'"),
        ("sin(t, i)", "takes 1"),
        ("atan2(t)", "takes 2"),
        ("min(t)", "2 or more"),
        ("(y := 3)", "assignment"),
        ("", "empty"),
        ("5*cos(t", "syntax"),
        ("t; i", "syntax"),
    ],
)
def test_refused(text, says):
    with pytest.raises(ExpressionError) as info:
        parse(text)
    assert says in str(info.value)


def test_refusal_lists_the_allowed_set():
    with pytest.raises(ExpressionError) as info:
        parse("t.real")
    message = str(info.value)
    for name in ("t", "i", "N", "pi", "E", "sin", "Abs", "sign", "**"):
        assert name in message


def test_unsafe_expression_does_not_run(tmp_path):
    marker = tmp_path / "ran"
    text = f"__import__('os').system('touch {marker}')"
    with pytest.raises(ExpressionError):
        parse(text).evaluate(0, 1, 1)
    assert not marker.exists()


def test_non_string_and_limits():
    with pytest.raises(ExpressionError, match="string"):
        parse(3.0)  # type: ignore[arg-type]
    with pytest.raises(ExpressionError, match="characters long"):
        parse("t+" * MAX_LENGTH + "t")
    with pytest.raises(ExpressionError, match="nested"):
        parse("(" * 300 + "t" + ")" * 300)
    with pytest.raises(ExpressionError, match="nested deeper"):
        parse("-" * 300 + "t")
    with pytest.raises(ExpressionError, match="nodes"):
        parse("+".join(["(" + "+".join(["t"] * 150) + ")"] * 6))
    assert parse("+".join(["t"] * 150)).evaluate(1.0, 1, 1) == 150.0


@pytest.mark.parametrize(
    "text, t",
    [
        ("exp(t)", 1000.0),
        ("9**9**9", 0.0),
        ("1/(t - 1)", 1.0),
        ("log(t)", -1.0),
        ("sqrt(t)", -1.0),
        ("(-8)**(1/3)", 0.0),
        ("asin(t)", 2.0),
        ("1e300*1e300*t", 1.0),
    ],
)
def test_evaluation_errors_name_expression_and_point(text, t):
    expr = parse(text)
    with pytest.raises(ExpressionError) as info:
        expr.evaluate(t, 2, 8)
    message = str(info.value)
    assert repr(text) in message and f"t={t!r}" in message and "i=2" in message
    with pytest.raises(ExpressionError) as info:  # the folded form fails where evaluate fails
        expr.bind(2, 8)(t)
    assert str(info.value) == message


def test_vector():
    h = parse_vector(["5*cos(t + (i-1)*pi/4)", "5*sin(t + (i-1)*pi/4)", "-5*cos(t + (i-1)*pi/4)"])
    assert len(h) == 3
    assert h.texts[1] == "5*sin(t + (i-1)*pi/4)"
    value = h.evaluate(0.5, 3, 8)
    assert isinstance(value, tuple)
    phase = 0.5 + 2 * math.pi / 4
    assert value == pytest.approx((5 * math.cos(phase), 5 * math.sin(phase), -5 * math.cos(phase)))
    with pytest.raises(ExpressionError, match=r"component \[1\]"):
        parse_vector(["t", "t.x"])
    with pytest.raises(ExpressionError):
        parse_vector("t")  # type: ignore[arg-type]
    with pytest.raises(ExpressionError):
        parse_vector([])


def test_frozen():
    expr = parse("t")
    with pytest.raises(AttributeError):
        expr.text = "i"  # type: ignore[misc]


def test_module_imports_only_stdlib():
    code = (
        "import sys, agent.expressions\n"
        "bad = [m for m in ('numpy', 'sympy', 'scipy') if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_every_function_is_callable():
    for name, (_, lo, _hi) in FUNCTIONS.items():
        args = ", ".join(["0.5"] * lo)
        assert math.isfinite(parse(f"{name}({args})").evaluate(0, 1, 1))


def test_to_sympy_walks_the_tree():
    """orchestrator.formation.to_sympy builds the sympy expression from the parsed tree (no
    text is given to sympy); the constant power that would overflow is refused."""
    import sympy

    from orchestrator.formation import derive_h_dot, to_sympy

    sym, t = to_sympy(parse("5*cos(t + (i-1)*pi/4) + 2**3 - abs(t)/N"))
    i = sympy.Symbol("i", integer=True, positive=True)
    N = sympy.Symbol("N", integer=True, positive=True)
    want = 5 * sympy.cos(t + (i - 1) * sympy.pi / 4) + 8 - sympy.Abs(t) / N
    assert sympy.simplify(sym - want) == 0
    with pytest.raises(ExpressionError, match="overflows"):
        to_sympy(parse("9**9**9 * t"))
    with pytest.raises(ExpressionError, match="divides by zero"):
        to_sympy(parse("t/0"))
    d = derive_h_dot(parse("t**2 * sin(t)"))
    assert d.evaluate(0.5, 1, 1) == pytest.approx(2 * 0.5 * math.sin(0.5) + 0.25 * math.cos(0.5))


@pytest.mark.parametrize("text", ["cos(t - 2)", "sin(3 - t)", "exp(t * 2)", "log(2 * t)", "sqrt(t / 4)",
                                  "atan(4 / t)", "tan(t + i)", "cosh(N - t)", "5*cos(t + (i-1)*pi/4)"])
def test_bound_calls_of_linear_arguments(text):
    """A call of ``t op c`` bound as one closure: the floats and the errors of `evaluate`."""
    expr = parse(text)
    for t, i, N in POINTS + [(0.0, 2, 8), (-1.0, 2, 8)]:
        try:
            want = expr.evaluate(t, i, N)
        except ExpressionError as exc:
            with pytest.raises(ExpressionError) as info:
                expr.bind(i, N)(t)
            assert str(info.value) == str(exc)
            continue
        assert expr.bind(i, N)(t) == want


def test_bind_all_gives_the_values_and_errors_of_each_component():
    exprs = tuple(parse(s) for s in ("5*cos(t + (i-1)*pi/4)", "5*sin(t + (i-1)*pi/4)", "-5*cos(t + (i-1)*pi/4)"))
    for t, i, N in POINTS:
        assert bind_all(exprs, i, N)(t) == [e.evaluate(t, i, N) for e in exprs]
    # the sum of the values overflows, each is finite: no error
    big = tuple(parse(s) for s in ("1e308 + t", "1e308 + t"))
    assert bind_all(big, 1, 1)(0.0) == [1e308, 1e308]
    # the first component that fails, in order, names the error
    bad = tuple(parse(s) for s in ("t", "1/t", "log(t)"))
    with pytest.raises(ExpressionError) as info:
        bind_all(bad, 2, 8)(0.0)
    with pytest.raises(ExpressionError) as one:
        bad[1].evaluate(0.0, 2, 8)
    assert str(info.value) == str(one.value)
    inf = tuple(parse(s) for s in ("t", "t * 1e300 * 1e300", "log(t)"))
    with pytest.raises(ExpressionError, match="not finite"):
        bind_all(inf, 2, 8)(1000.0)


def test_formation_cache_gives_the_bound_values_read_only_and_shared():
    from agent.formation import Formation

    texts = ("5*cos(t + (i-1)*pi/4)", "5*sin(t + (i-1)*pi/4)", "-5*cos(t + (i-1)*pi/4)")
    f = Formation.shared(texts, 8)
    assert Formation.shared(list(texts), 8) is f      # one per (expressions, N) in a process
    assert Formation.shared(texts, 9) is not f
    for i, t_ns in [(1, 0), (3, 123_456_789), (8, 1_500_000_000)]:
        h = f.h(i, t_ns)
        assert h.tolist() == [parse(s).bind(i, 8)(t_ns / 1e9) for s in texts]
        assert f.h(i, t_ns) is h                        # cached
        with pytest.raises(ValueError):
            h[0] = 0.0                                  # shared: read-only
