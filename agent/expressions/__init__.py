"""The safe formation expression language.

A formation component h_i(t) is written as a small arithmetic expression in ``t`` (time, s),
``i`` (the 1-based agent index), ``N`` (the number of agents) and the constants ``pi`` and ``E``,
for example ``"5*cos(t + (i-1)*pi/4)"``.

The text is parsed with :func:`ast.parse` (``mode="eval"``) and only a whitelist of node kinds is
accepted (`agent.expressions.parser`): numbers, those names, ``+ - * / **``, unary ``+ -`` and
calls of the functions in :data:`FUNCTIONS` with positional arguments. Everything else
(attribute access, subscripts, lambdas, comprehensions, strings, keywords, unknown names, ...) is
refused with an :class:`~agent.errors.ExpressionError` that names the construct and the allowed
set. The accepted tree (`agent.expressions.language`) is compiled once into nested Python
closures (`agent.expressions.compiler`); no text is ever passed to ``eval``, ``exec`` or
``compile``. `agent.expressions.expr` holds the parsed expressions themselves.

This package imports only the standard library (``ast``, ``math``): agents import it at start-up.
The conversion to sympy (for the derivative h_dot) lives on the orchestrator side and walks
:attr:`Expr.tree`.

``Abs`` and ``sign`` are accepted so that sympy's printed derivatives (``d|x|/dx = sign(x)``)
re-parse.
"""

from .expr import Expr, FormationExpr, bind_all, parse, parse_vector
from .language import CONSTANTS, FUNCTIONS, MAX_DEPTH, MAX_LENGTH, MAX_NODES, NAMES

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
