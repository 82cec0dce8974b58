"""Parsed expressions: a scalar `Expr` (one component of h_i(t)) and a vector `FormationExpr`.

Every value they return is a finite float; one that is not, or whose evaluation raises, is an
`ExpressionError` naming the expression and the point (t, i, N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from agent.errors import ExpressionError, shown

from .compiler import bind_tree, compile_tree
from .language import Tree, names, unparse
from .parser import to_tree

__all__ = ["Expr", "FormationExpr", "bind_all", "parse", "parse_vector"]


def _checked(text: str, fn: Callable[[float, float, float], float], t: float, i: int, N: int,
             fi: float, fN: float) -> float:
    """fn(t, i, N) as a finite float, or an `ExpressionError` naming the expression and the point."""
    try:
        value = fn(float(t), fi, fN)
    except (OverflowError, ValueError, ZeroDivisionError) as exc:
        raise ExpressionError(
            f"expression {text!r} cannot be evaluated at t={shown(t)}, i={shown(i)}, N={shown(N)}: {exc}"
        ) from None
    if not math.isfinite(value):
        raise ExpressionError(f"expression {text!r} is not finite at t={shown(t)}, i={shown(i)}, N={shown(N)}: {shown(value)}")
    return value


@dataclass(frozen=True)
class Expr:
    """A parsed, validated expression. Build it with :func:`parse`.

    ``tree`` is the validated syntax tree as nested tuples (see `agent.expressions.language.Tree`);
    ``names`` the variables it uses.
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
        return bind_tree(self.tree, fi, fN)

    @property
    def canonical(self) -> str:
        """A fully parenthesised text of the tree (re-parses to the same tree)."""
        return unparse(self.tree)


def bind_all(exprs: tuple[Expr, ...], i: int, N: int) -> Callable[[float], list[float]]:
    """The components ``exprs`` for agent ``i`` of ``N`` as one function of t: their values as
    `Expr.bind` gives them, at one finiteness check for all; a component that fails raises the
    error of `Expr.evaluate` (the first that fails, in order)."""
    fi, fN = float(i), float(N)
    fns = tuple(e._bound(fi, fN) for e in exprs)
    checked = tuple(e.bind(i, N) for e in exprs)
    isfinite = math.isfinite

    def slow(t: float) -> list[float]:
        return [f(t) for f in checked]   # raises where `evaluate` raises

    if len(fns) == 3:   # the usual state of three components, without a comprehension's frame
        f0, f1, f2 = fns

        def at3(t: float) -> list[float]:
            t = float(t)
            try:
                values = [f0(t), f1(t), f2(t)]
                if isfinite(values[0] + values[1] + values[2]):   # as sum(values): 0.0 + ...
                    return values
            except (OverflowError, ValueError, ZeroDivisionError):
                pass
            return slow(t)

        return at3

    def at(t: float) -> list[float]:
        t = float(t)
        try:
            values = [f(t) for f in fns]
            if isfinite(sum(values)):  # else some value is not finite, or the sum overflowed
                return values
        except (OverflowError, ValueError, ZeroDivisionError):
            pass
        return slow(t)

    return at


def parse(text: str) -> Expr:
    """Parse ``text`` in the safe expression language; raise ExpressionError if it is not."""
    tree = to_tree(text)
    used: set[str] = set()
    names(tree, used)
    return Expr(text=text, tree=tree, names=frozenset(used), _fn=compile_tree(tree))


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
