"""The vocabulary of the formation expression language and the shape of a validated tree.

The names, constants and functions an expression may use, the size limits of its text and
tree, and the two walks of a tree that the rest of the package shares (`names`, `unparse`).
"""

from __future__ import annotations

import math
from typing import Callable

__all__ = ["MAX_LENGTH", "MAX_NODES", "MAX_DEPTH", "NAMES", "CONSTANTS", "FUNCTIONS", "Tree",
           "names", "unparse"]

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

# A validated tree is made of tuples, so that it is immutable and hashable:
#   ("num", float) | ("name", str) | ("const", str) | ("neg", x) | ("pos", x)
#   | ("bin", op, left, right) with op in "+-*/" or "**" | ("call", fname, (args...))
Tree = tuple


def unparse(tree: Tree) -> str:
    """A fully parenthesised text of ``tree`` (re-parses to the same tree)."""
    tag = tree[0]
    if tag == "num":
        return repr(tree[1])
    if tag in ("name", "const"):
        return tree[1]
    if tag == "neg":
        return f"(-{unparse(tree[1])})"
    if tag == "pos":
        return unparse(tree[1])
    if tag == "bin":
        return f"({unparse(tree[2])} {tree[1]} {unparse(tree[3])})"
    return f"{tree[1]}({', '.join(unparse(a) for a in tree[2])})"


def names(tree: Tree, out: set[str]) -> None:
    """Add the variables ``tree`` uses (of `NAMES`) to ``out``."""
    tag = tree[0]
    if tag == "name":
        out.add(tree[1])
    elif tag in ("neg", "pos"):
        names(tree[1], out)
    elif tag == "bin":
        names(tree[2], out)
        names(tree[3], out)
    elif tag == "call":
        for a in tree[2]:
            names(a, out)
