"""The safe formation expression language.

A formation component h_i(t) is written as a small arithmetic expression in ``t`` (time, s),
``i`` (the 1-based agent index), ``N`` (the number of agents) and the constants ``pi`` and ``E``,
for example ``"5*cos(t + (i-1)*pi/4)"``.

The text is parsed with :func:`ast.parse` (``mode="eval"``) and only a whitelist of node kinds is
accepted: numbers, those names, ``+ - * / **``, unary ``+ -`` and calls of the functions in
:data:`FUNCTIONS` with positional arguments. Everything else (attribute access, subscripts,
lambdas, comprehensions, strings, keywords, unknown names, ...) is refused with an
:class:`~agent.errors.ExpressionError` that names the construct and the allowed set. The accepted
tree is compiled once into nested Python closures; no text is ever passed to ``eval``, ``exec``
or ``compile``.

This module imports only the standard library (``ast``, ``math``): agents import it at start-up.
The conversion to sympy (for the derivative h_dot) lives on the orchestrator side and walks
:attr:`Expr.tree`.

``Abs`` and ``sign`` are accepted so that sympy's printed derivatives (``d|x|/dx = sign(x)``)
re-parse.
"""

from __future__ import annotations

import ast
import math
from dataclasses import dataclass, field
from typing import Any, Callable

from agent.errors import ExpressionError

__all__ = [
    "MAX_LENGTH",
    "MAX_NODES",
    "MAX_DEPTH",
    "NAMES",
    "CONSTANTS",
    "FUNCTIONS",
    "Expr",
    "FormationExpr",
    "bind_all",
    "parse",
    "parse_vector",
]

MAX_LENGTH = 2000
MAX_NODES = 1000
MAX_DEPTH = 200

#: Variables, bound at evaluation.
NAMES = ("t", "i", "N")
#: Named constants.
CONSTANTS = {"pi": math.pi, "E": math.e}


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def _log(x: float, base: float | None = None) -> float:
    return math.log(x) if base is None else math.log(x, base)


def _min(*args: float) -> float:
    return min(args)


def _max(*args: float) -> float:
    return max(args)


#: Allowed functions: name -> (implementation, min arity, max arity or None for unbounded).
FUNCTIONS: dict[str, tuple[Callable[..., float], int, int | None]] = {
    "sin": (math.sin, 1, 1),
    "cos": (math.cos, 1, 1),
    "tan": (math.tan, 1, 1),
    "asin": (math.asin, 1, 1),
    "acos": (math.acos, 1, 1),
    "atan": (math.atan, 1, 1),
    "atan2": (math.atan2, 2, 2),
    "sinh": (math.sinh, 1, 1),
    "cosh": (math.cosh, 1, 1),
    "tanh": (math.tanh, 1, 1),
    "exp": (math.exp, 1, 1),
    "log": (_log, 1, 2),
    "sqrt": (math.sqrt, 1, 1),
    "abs": (math.fabs, 1, 1),
    "Abs": (math.fabs, 1, 1),
    "sign": (_sign, 1, 1),
    "min": (_min, 2, None),
    "max": (_max, 2, None),
}

_BINOPS = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/", ast.Pow: "**"}
_UNARYOPS = {ast.UAdd: "+", ast.USub: "-"}

_DESCRIBE = {
    "Attribute": "attribute access",
    "Subscript": "subscript",
    "Lambda": "lambda",
    "ListComp": "list comprehension",
    "SetComp": "set comprehension",
    "DictComp": "dict comprehension",
    "GeneratorExp": "generator expression",
    "Compare": "comparison",
    "BoolOp": "boolean operator",
    "IfExp": "conditional expression",
    "NamedExpr": "assignment expression",
    "JoinedStr": "f-string",
    "List": "list",
    "Tuple": "tuple",
    "Dict": "dict",
    "Set": "set",
    "Starred": "starred argument",
    "Await": "await",
    "Yield": "yield",
    "YieldFrom": "yield",
}


def _allowed() -> str:
    return (
        "allowed: numbers, names " + ", ".join(NAMES) + ", constants " + ", ".join(CONSTANTS)
        + ", operators + - * / ** and unary + -, functions " + ", ".join(FUNCTIONS)
        + " (positional arguments only)"
    )


def _refuse(text: str, what: str) -> ExpressionError:
    return ExpressionError(f"expression {text!r}: {what} is not allowed; {_allowed()}")


# A validated tree is made of tuples, so that it is immutable and hashable:
#   ("num", float) | ("name", str) | ("const", str) | ("neg", x) | ("pos", x)
#   | ("bin", op, left, right) with op in "+-*/" or "**" | ("call", fname, (args...))
Tree = tuple


def _convert(node: ast.AST, text: str, depth: int, count: list[int]) -> Tree:
    count[0] += 1
    if count[0] > MAX_NODES:
        raise ExpressionError(f"expression {text[:60]!r}...: more than {MAX_NODES} nodes")
    if depth > MAX_DEPTH:
        raise ExpressionError(f"expression {text[:60]!r}...: nested deeper than {MAX_DEPTH}")
    kind = type(node).__name__
    if isinstance(node, ast.Constant):
        value = node.value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _refuse(text, f"the constant {value!r} ({type(value).__name__})")
        try:
            value = float(value)  # floats only: 9**9**9 must overflow, not build a huge int
        except OverflowError:
            raise _refuse(text, f"the constant {str(value)[:30]}... (too large for a float)") from None
        if not math.isfinite(value):
            raise _refuse(text, f"the non-finite constant {node.value!r}")
        return ("num", value)
    if isinstance(node, ast.Name):
        if node.id in NAMES:
            return ("name", node.id)
        if node.id in CONSTANTS:
            return ("const", node.id)
        raise _refuse(text, f"the name {node.id!r}")
    if isinstance(node, ast.UnaryOp):
        op = _UNARYOPS.get(type(node.op))
        if op is None:
            raise _refuse(text, f"the unary operator {type(node.op).__name__}")
        return ("neg" if op == "-" else "pos", _convert(node.operand, text, depth + 1, count))
    if isinstance(node, ast.BinOp):
        op = _BINOPS.get(type(node.op))
        if op is None:
            raise _refuse(text, f"the operator {type(node.op).__name__}")
        return (
            "bin",
            op,
            _convert(node.left, text, depth + 1, count),
            _convert(node.right, text, depth + 1, count),
        )
    if isinstance(node, ast.Call):
        if not isinstance(node.func, ast.Name):
            what = _DESCRIBE.get(type(node.func).__name__, type(node.func).__name__)
            raise _refuse(
                text, f"calling {ast.unparse(node.func)!r} ({what}; only plain function names)"
            )
        name = node.func.id
        if name not in FUNCTIONS:
            raise _refuse(text, f"the function {name!r}")
        if node.keywords:
            raise _refuse(text, f"keyword arguments in the call of {name}")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise _refuse(text, f"starred arguments in the call of {name}")
        _, lo, hi = FUNCTIONS[name]
        nargs = len(node.args)
        if nargs < lo or (hi is not None and nargs > hi):
            want = str(lo) if lo == hi else (f"{lo} or more" if hi is None else f"{lo} to {hi}")
            raise ExpressionError(
                f"expression {text!r}: {name} takes {want} argument(s); got {nargs}"
            )
        args = tuple(_convert(a, text, depth + 1, count) for a in node.args)
        return ("call", name, args)
    raise _refuse(text, f"the construct {kind} ({_DESCRIBE.get(kind, kind)})")


def _compile(tree: Tree) -> Callable[[float, float, float], float]:
    """Compile a validated tree into a closure f(t, i, N) -> float."""
    tag = tree[0]
    if tag == "num":
        value = tree[1]
        return lambda t, i, N: value
    if tag == "const":
        value = CONSTANTS[tree[1]]
        return lambda t, i, N: value
    if tag == "name":
        name = tree[1]
        if name == "t":
            return lambda t, i, N: t
        if name == "i":
            return lambda t, i, N: i
        return lambda t, i, N: N
    if tag == "neg":
        f = _compile(tree[1])
        return lambda t, i, N: -f(t, i, N)
    if tag == "pos":
        return _compile(tree[1])
    if tag == "bin":
        op, a, b = tree[1], _compile(tree[2]), _compile(tree[3])
        if op == "+":
            return lambda t, i, N: a(t, i, N) + b(t, i, N)
        if op == "-":
            return lambda t, i, N: a(t, i, N) - b(t, i, N)
        if op == "*":
            return lambda t, i, N: a(t, i, N) * b(t, i, N)
        if op == "/":
            return lambda t, i, N: a(t, i, N) / b(t, i, N)
        pow_ = math.pow  # raises on overflow and on negative ** fractional (no complex)
        return lambda t, i, N: pow_(a(t, i, N), b(t, i, N))
    if tag == "call":
        fn = FUNCTIONS[tree[1]][0]
        args = tuple(_compile(x) for x in tree[2])
        if len(args) == 1:
            (f,) = args
            return lambda t, i, N: fn(f(t, i, N))
        if len(args) == 2:
            f, g = args
            return lambda t, i, N: fn(f(t, i, N), g(t, i, N))
        return lambda t, i, N: fn(*(f(t, i, N) for f in args))
    raise AssertionError(f"unknown tree node {tag!r}")  # pragma: no cover


#: The arithmetic operators of a bound expression (`_bound`) by operand shapes: "f" an operand
#: computed from t, "c" a constant, "t" t itself; a constant or t is inlined instead of called.
#: Each computes ``a op b`` exactly as `_compile` does, so the floats are the same.
_BOUND_OPS: dict[tuple[str, str], Callable[[Any, Any], Callable[[float], float]]] = {
    ("+", "ff"): lambda a, b: lambda t: a(t) + b(t),
    ("+", "fc"): lambda a, b: lambda t: a(t) + b,
    ("+", "cf"): lambda a, b: lambda t: a + b(t),
    ("+", "tc"): lambda a, b: lambda t: t + b,
    ("+", "ct"): lambda a, b: lambda t: a + t,
    ("-", "ff"): lambda a, b: lambda t: a(t) - b(t),
    ("-", "fc"): lambda a, b: lambda t: a(t) - b,
    ("-", "cf"): lambda a, b: lambda t: a - b(t),
    ("-", "tc"): lambda a, b: lambda t: t - b,
    ("-", "ct"): lambda a, b: lambda t: a - t,
    ("*", "ff"): lambda a, b: lambda t: a(t) * b(t),
    ("*", "fc"): lambda a, b: lambda t: a(t) * b,
    ("*", "cf"): lambda a, b: lambda t: a * b(t),
    ("*", "tc"): lambda a, b: lambda t: t * b,
    ("*", "ct"): lambda a, b: lambda t: a * t,
    ("/", "ff"): lambda a, b: lambda t: a(t) / b(t),
    ("/", "fc"): lambda a, b: lambda t: a(t) / b,
    ("/", "cf"): lambda a, b: lambda t: a / b(t),
    ("/", "tc"): lambda a, b: lambda t: t / b,
    ("/", "ct"): lambda a, b: lambda t: a / t,
}

#: A one-argument function of ``t op c`` or ``c op t`` (op not ``**``), as one closure: the
#: argument of the formation's ``cos(t + (i-1)*pi/4)``, computed as `_BOUND_OPS` computes it.
_CALL_OF_LINEAR: dict[tuple[str, str], Callable[[Any, float], Callable[[float], float]]] = {
    ("+", "tc"): lambda fn, c: lambda t: fn(t + c),
    ("+", "ct"): lambda fn, c: lambda t: fn(c + t),
    ("-", "tc"): lambda fn, c: lambda t: fn(t - c),
    ("-", "ct"): lambda fn, c: lambda t: fn(c - t),
    ("*", "tc"): lambda fn, c: lambda t: fn(t * c),
    ("*", "ct"): lambda fn, c: lambda t: fn(c * t),
    ("/", "tc"): lambda fn, c: lambda t: fn(t / c),
    ("/", "ct"): lambda fn, c: lambda t: fn(c / t),
}

#: A bound operand: ("c", value), ("t", None) or ("f", function of t).
_Part = tuple[str, Any]


def _as_fn(part: _Part) -> Callable[[float], float]:
    kind, x = part
    if kind == "f":
        return x
    if kind == "t":
        return lambda t: t
    return lambda t: x


def _bound(tree: Tree, fi: float, fN: float) -> _Part:
    """Compile a tree for agent i of N (``fi``, ``fN``) into a function of t alone: the
    operations of `_compile`, in the same order. Nothing is evaluated here: a constant subtree
    left unfolded (because it raises, or is not finite) fails when evaluated, as in `_compile`."""
    tag = tree[0]
    if tag == "num":
        return ("c", tree[1])
    if tag == "const":
        return ("c", CONSTANTS[tree[1]])
    if tag == "name":
        name = tree[1]
        return ("t", None) if name == "t" else ("c", fi if name == "i" else fN)
    if tag == "neg":
        part = _bound(tree[1], fi, fN)
        if part[0] == "t":
            return ("f", lambda t: -t)
        f = _as_fn(part)
        return ("f", lambda t: -f(t))
    if tag == "pos":
        return _bound(tree[1], fi, fN)
    if tag == "bin":
        op, a, b = tree[1], _bound(tree[2], fi, fN), _bound(tree[3], fi, fN)
        if op == "**":
            pow_, fa, fb = math.pow, _as_fn(a), _as_fn(b)
            return ("f", lambda t: pow_(fa(t), fb(t)))
        make = _BOUND_OPS.get((op, a[0] + b[0]))
        if make is not None:
            return ("f", make(a[1], b[1]))
        return ("f", _BOUND_OPS[op, "ff"](_as_fn(a), _as_fn(b)))
    if tag == "call":
        fn = FUNCTIONS[tree[1]][0]
        parts = [_bound(x, fi, fN) for x in tree[2]]
        if len(parts) == 1:
            if parts[0][0] == "t":
                return ("f", fn)
            arg = tree[2][0]
            if arg[0] == "bin" and arg[1] != "**":
                a, b = _bound(arg[2], fi, fN), _bound(arg[3], fi, fN)
                shape = a[0] + b[0]
                if shape in ("tc", "ct"):
                    return ("f", _CALL_OF_LINEAR[arg[1], shape](fn, b[1] if shape == "tc" else a[1]))
            f = _as_fn(parts[0])
            return ("f", lambda t: fn(f(t)))
        fs = tuple(_as_fn(p) for p in parts)
        if len(fs) == 2:
            f, g = fs
            return ("f", lambda t: fn(f(t), g(t)))
        return ("f", lambda t: fn(*(f(t) for f in fs)))
    raise AssertionError(f"unknown tree node {tag!r}")  # pragma: no cover


def _checked(text: str, fn: Callable[[float, float, float], float], t: float, i: int, N: int,
             fi: float, fN: float) -> float:
    """fn(t, i, N) as a finite float, or an `ExpressionError` naming the expression and the point."""
    try:
        value = fn(float(t), fi, fN)
    except (OverflowError, ValueError, ZeroDivisionError) as exc:
        raise ExpressionError(
            f"expression {text!r} cannot be evaluated at t={t!r}, i={i!r}, N={N!r}: {exc}"
        ) from None
    if not math.isfinite(value):
        raise ExpressionError(f"expression {text!r} is not finite at t={t!r}, i={i!r}, N={N!r}: {value!r}")
    return value


def _fold(tree: Tree, i: float, N: float) -> Tree:
    """``tree`` with every subtree that does not use t replaced by its value for (i, N); a subtree
    whose value raises or is not finite is kept, so that it fails where `Expr.evaluate` fails."""
    tag = tree[0]
    if tag == "num":
        return tree
    names: set[str] = set()
    _names(tree, names)
    if "t" not in names:
        try:
            value = _compile(tree)(0.0, i, N)
        except (OverflowError, ValueError, ZeroDivisionError):
            value = math.nan
        if math.isfinite(value):
            return ("num", value)
    if tag in ("neg", "pos"):
        return (tag, _fold(tree[1], i, N))
    if tag == "bin":
        return ("bin", tree[1], _fold(tree[2], i, N), _fold(tree[3], i, N))
    if tag == "call":
        return ("call", tree[1], tuple(_fold(a, i, N) for a in tree[2]))
    return tree


def _unparse(tree: Tree) -> str:
    tag = tree[0]
    if tag == "num":
        return repr(tree[1])
    if tag in ("name", "const"):
        return tree[1]
    if tag == "neg":
        return f"(-{_unparse(tree[1])})"
    if tag == "pos":
        return _unparse(tree[1])
    if tag == "bin":
        return f"({_unparse(tree[2])} {tree[1]} {_unparse(tree[3])})"
    return f"{tree[1]}({', '.join(_unparse(a) for a in tree[2])})"


def _names(tree: Tree, out: set[str]) -> None:
    tag = tree[0]
    if tag == "name":
        out.add(tree[1])
    elif tag in ("neg", "pos"):
        _names(tree[1], out)
    elif tag == "bin":
        _names(tree[2], out)
        _names(tree[3], out)
    elif tag == "call":
        for a in tree[2]:
            _names(a, out)


@dataclass(frozen=True)
class Expr:
    """A parsed, validated expression. Build it with :func:`parse`.

    ``tree`` is the validated syntax tree as nested tuples (see ``Tree`` above); ``names`` the
    variables it uses.
    """

    text: str
    tree: Tree = field(repr=False)
    names: frozenset[str] = field(repr=False)
    _fn: Callable[[float, float, float], float] = field(repr=False, compare=False)

    def evaluate(self, t: float, i: int, N: int) -> float:
        """The value at time ``t`` for agent ``i`` (1-based) of ``N``. Always a finite float."""
        return _checked(self.text, self._fn, t, i, N, float(i), float(N))

    __call__ = evaluate

    def bind(self, i: int, N: int) -> Callable[[float], float]:
        """This expression for agent ``i`` of ``N`` as a function of t alone, with its t-free
        parts folded to numbers once: the very floats `evaluate` computes, at a third of the
        calls for a formation like ``5*cos(t + (i-1)*pi/4)``. Errors as in `evaluate`."""
        fi, fN = float(i), float(N)
        bound = self._bound(fi, fN)
        fn: Callable[[float, float, float], float] = lambda t, i, N: bound(t)
        text = self.text

        def at(t: float) -> float:
            return _checked(text, fn, t, i, N, fi, fN)

        return at

    def _bound(self, fi: float, fN: float) -> Callable[[float], float]:
        """The unchecked function of t of this expression for agent ``fi`` of ``fN``."""
        return _as_fn(_bound(_fold(self.tree, fi, fN), fi, fN))

    @property
    def canonical(self) -> str:
        """A fully parenthesised text of the tree (re-parses to the same tree)."""
        return _unparse(self.tree)


def bind_all(exprs: tuple[Expr, ...], i: int, N: int) -> Callable[[float], list[float]]:
    """The components ``exprs`` for agent ``i`` of ``N`` as one function of t: their values as
    `Expr.bind` gives them, at one finiteness check for all; a component that fails raises the
    error of `Expr.evaluate` (the first that fails, in order)."""
    fi, fN = float(i), float(N)
    fns = tuple(e._bound(fi, fN) for e in exprs)
    checked = tuple(e.bind(i, N) for e in exprs)
    isfinite = math.isfinite

    def at(t: float) -> list[float]:
        t = float(t)
        try:
            values = [f(t) for f in fns]
            if isfinite(sum(values)):  # else some value is not finite, or the sum overflowed
                return values
        except (OverflowError, ValueError, ZeroDivisionError):
            pass
        return [f(t) for f in checked]   # raises where `evaluate` raises

    return at


def parse(text: str) -> Expr:
    """Parse ``text`` in the safe expression language; raise ExpressionError if it is not."""
    if not isinstance(text, str):
        raise ExpressionError(
            f"an expression must be a string; got {type(text).__name__} {text!r}"
        )
    if len(text) > MAX_LENGTH:
        raise ExpressionError(
            f"expression {text[:60]!r}... is {len(text)} characters long; at most {MAX_LENGTH}"
        )
    if not text.strip():
        raise ExpressionError("an expression must not be empty")
    try:
        module = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"expression {text!r} is not valid syntax: {exc.msg}") from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise ExpressionError(f"expression {text[:60]!r} cannot be parsed: {exc}") from None
    tree = _convert(module.body, text, 0, [0])
    names: set[str] = set()
    _names(tree, names)
    return Expr(text=text, tree=tree, names=frozenset(names), _fn=_compile(tree))


@dataclass(frozen=True)
class FormationExpr:
    """A vector of expressions, e.g. a whole h_i(t); build it with :func:`parse_vector`."""

    components: tuple[Expr, ...]

    @property
    def texts(self) -> tuple[str, ...]:
        return tuple(c.text for c in self.components)

    def __len__(self) -> int:
        return len(self.components)

    def evaluate(self, t: float, i: int, N: int) -> tuple[float, ...]:
        """All components at (t, i, N)."""
        return tuple(c.evaluate(t, i, N) for c in self.components)

    __call__ = evaluate


def parse_vector(texts: list[str] | tuple[str, ...]) -> FormationExpr:
    """Parse each text; an error names the (0-based) component that failed."""
    if isinstance(texts, str) or not isinstance(texts, (list, tuple)):
        raise ExpressionError(
            f"a vector expression must be a list of strings; got {type(texts).__name__}"
        )
    if not texts:
        raise ExpressionError("a vector expression needs at least one component")
    parts = []
    for k, text in enumerate(texts):
        try:
            parts.append(parse(text))
        except ExpressionError as exc:
            raise ExpressionError(f"component [{k}]: {exc}") from None
    return FormationExpr(components=tuple(parts))
