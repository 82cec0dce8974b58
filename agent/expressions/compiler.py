"""Validated tree to closures: no text is ever evaluated.

`compile_tree` makes f(t, i, N) of a tree; `bind_tree` makes the function of t alone of one
agent i of N, with its t-free subtrees folded to numbers once and a constant or t inlined
instead of called. Both perform the very floating-point operations of the tree, in its order,
so their values agree to the bit.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from .language import CONSTANTS, FUNCTIONS, Tree, names

__all__ = ["compile_tree", "bind_tree"]


def compile_tree(tree: Tree) -> Callable[[float, float, float], float]:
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
        f = compile_tree(tree[1])
        return lambda t, i, N: -f(t, i, N)
    if tag == "pos":
        return compile_tree(tree[1])
    if tag == "bin":
        op, a, b = tree[1], compile_tree(tree[2]), compile_tree(tree[3])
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
        args = tuple(compile_tree(x) for x in tree[2])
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
#: Each computes ``a op b`` exactly as `compile_tree` does, so the floats are the same.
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
    operations of `compile_tree`, in the same order. Nothing is evaluated here: a constant
    subtree left unfolded (because it raises, or is not finite) fails when evaluated, as in
    `compile_tree`."""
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


def _fold(tree: Tree, i: float, N: float) -> Tree:
    """``tree`` with every subtree that does not use t replaced by its value for (i, N); a subtree
    whose value raises or is not finite is kept, so that it fails where `Expr.evaluate` fails."""
    tag = tree[0]
    if tag == "num":
        return tree
    used: set[str] = set()
    names(tree, used)
    if "t" not in used:
        try:
            value = compile_tree(tree)(0.0, i, N)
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


def bind_tree(tree: Tree, fi: float, fN: float) -> Callable[[float], float]:
    """The unchecked function of t of ``tree`` for agent ``fi`` of ``fN``: its t-free parts
    folded (`_fold`), the rest bound (`_bound`)."""
    return _as_fn(_bound(_fold(tree, fi, fN), fi, fN))
