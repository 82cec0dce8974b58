"""The formation: h_i(t) given as expressions bound to agent i of N, its derivative, the
feed-forward v_i(t) of (15), and the check that (15) has a solution (Remark 4).

* h is one expression per state component in t, i (1-based) and N (:mod:`agent.expressions`);
  h_dot is given or derived with sympy (:func:`derive_h_dot`) and checked against central
  differences of h (:func:`fd_error`).
* (15) A h_i + B v_i = h_dot_i: v_i = B^+ (h_dot_i - A h_i) unless ``v`` is given. It is
  feasible when the residual (I - B B^+)(h_dot_i - A h_i) (or, for a given v,
  A h_i + B v_i - h_dot_i) vanishes; :func:`check_formation` checks it for every agent on
  FEASIBILITY_GRID points of [0, horizon] plus the off-grid FEASIBILITY_OFFGRID fractions.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from agent.errors import ExpressionError
from agent.expressions import Expr, FormationExpr, parse, parse_vector
from agent.expressions.language import CONSTANTS
from orchestrator.validate import Problem, Problems, readonly, toml_text

__all__ = [
    "FD_RTOL",
    "FEASIBILITY_GRID",
    "FEASIBILITY_OFFGRID",
    "FEASIBILITY_RTOL",
    "Formation",
    "check_formation",
    "check_formation_pointwise",
    "derive_h_dot",
    "fd_error",
    "feasibility_times",
    "formation_from_table",
    "formation_grid_clear",
    "parse_exprs",
    "to_sympy",
]

#: Feasibility of (15) is checked on this many grid points over [0, horizon] ...
FEASIBILITY_GRID = 101
#: ... plus these off-grid fractions of the horizon.
FEASIBILITY_OFFGRID = (0.0123, 0.3717, 0.6931, 0.9871)
#: Relative tolerance of the residual of (15).
FEASIBILITY_RTOL = 1e-9
#: Relative tolerance of h_dot against a central difference of h.
FD_RTOL = 1e-5


# ---- expressions and their derivative -------------------------------------------------------

def to_sympy(expr: Expr):
    """The sympy expression of a parsed safe expression, built by walking its tree (no text is
    ever given to sympify), and the symbol t. ``t`` is a real symbol, ``i`` and ``N`` positive
    integers. Powers of two constants whose size would exceed 1e300 are refused with
    ExpressionError."""
    import sympy

    t = sympy.Symbol("t", real=True)
    i = sympy.Symbol("i", integer=True, positive=True)
    N = sympy.Symbol("N", integer=True, positive=True)
    names = {"t": t, "i": i, "N": N}
    consts = {"pi": sympy.pi, "E": sympy.E}
    funcs = {
        "sin": sympy.sin, "cos": sympy.cos, "tan": sympy.tan, "asin": sympy.asin,
        "acos": sympy.acos, "atan": sympy.atan, "atan2": sympy.atan2, "sinh": sympy.sinh,
        "cosh": sympy.cosh, "tanh": sympy.tanh, "exp": sympy.exp, "log": sympy.log,
        "sqrt": sympy.sqrt, "abs": sympy.Abs, "Abs": sympy.Abs, "sign": sympy.sign,
        "min": sympy.Min, "max": sympy.Max,
    }

    def walk(tree):
        tag = tree[0]
        if tag == "num":
            v = tree[1]
            if v.is_integer() and abs(v) < 2**53:
                return sympy.Integer(int(v))
            return sympy.Float(v)
        if tag == "name":
            return names[tree[1]]
        if tag == "const":
            return consts[tree[1]]
        if tag == "neg":
            return -walk(tree[1])
        if tag == "pos":
            return walk(tree[1])
        if tag == "bin":
            op, a, b = tree[1], walk(tree[2]), walk(tree[3])
            if op == "+":
                return a + b
            if op == "-":
                return a - b
            if op == "*":
                return a * b
            if op == "/":
                if b.is_zero:
                    raise ExpressionError(f"expression {toml_text(expr.text)} divides by zero")
                return a / b
            if a.is_number and b.is_number:
                try:
                    size = abs(float(b)) * math.log10(max(abs(float(a)), 1e-300))
                except (TypeError, ValueError, OverflowError):
                    size = math.inf
                if not size < 300:
                    raise ExpressionError(
                        f"expression {toml_text(expr.text)}: the constant power ({a})**({b}) overflows"
                    )
            return a**b
        if tag == "call":
            return funcs[tree[1]](*(walk(x) for x in tree[2]))
        raise AssertionError(tag)  # pragma: no cover

    return walk(expr.tree), t


def derive_h_dot(expr: Expr) -> Expr:
    """d expr / dt with sympy, printed and re-parsed by the safe parser so that agents can
    evaluate it. Raises ExpressionError when the derivative falls outside the language."""
    import sympy

    try:
        sym, t = to_sympy(expr)
        d = sympy.diff(sym, t)
        text = str(d)
    except RecursionError:  # sympy walks its trees recursively; deep nesting exhausts the stack
        raise ExpressionError(
            f"expression {toml_text(expr.text[:60])}... is nested too deeply to differentiate; "
            "give formation.h_dot explicitly or simplify it"
        ) from None
    try:
        return parse(text)
    except ExpressionError as exc:
        raise ExpressionError(
            f"the derivative of {toml_text(expr.text)} is {toml_text(text[:200])}, which is not in the expression "
            f"language ({exc}); give formation.h_dot explicitly"
        ) from None


# ---- the formation --------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Formation:
    """The formation h_i(t) (one expression per state component), its derivative and the
    feed-forward v_i(t) of (15): v_i = B^+ (h_dot_i - A h_i), or the explicit ``v`` texts."""

    h: tuple[str, ...]
    h_dot: tuple[str, ...]
    v: tuple[str, ...] | None
    n_agents: int
    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    _h: FormationExpr = field(repr=False)
    _h_dot: FormationExpr = field(repr=False)
    _v: FormationExpr | None = field(repr=False)
    _B_pinv: np.ndarray = field(repr=False)

    @classmethod
    def build(
        cls, h: FormationExpr, h_dot: FormationExpr, v: FormationExpr | None,
        n_agents: int, A: np.ndarray, B: np.ndarray,
    ) -> "Formation":
        return cls(
            h=h.texts, h_dot=h_dot.texts, v=None if v is None else v.texts, n_agents=n_agents,
            A=readonly(A), B=readonly(B), _h=h, _h_dot=h_dot, _v=v,
            _B_pinv=readonly(np.linalg.pinv(B)),
        )

    @property
    def h_expr(self) -> FormationExpr:
        return self._h

    @property
    def h_dot_expr(self) -> FormationExpr:
        return self._h_dot

    @property
    def v_expr(self) -> FormationExpr | None:
        return self._v

    @property
    def B_pinv(self) -> np.ndarray:
        return self._B_pinv

    def h_at(self, i: int, t: float) -> np.ndarray:
        return np.array(self._h.evaluate(t, i, self.n_agents))

    def h_dot_at(self, i: int, t: float) -> np.ndarray:
        return np.array(self._h_dot.evaluate(t, i, self.n_agents))

    def v_at(self, i: int, t: float) -> np.ndarray:
        """v_i(t): the explicit v if given, else B^+ (h_dot_i - A h_i) (15)."""
        if self._v is not None:
            return np.array(self._v.evaluate(t, i, self.n_agents))
        return self._B_pinv @ (self.h_dot_at(i, t) - self.A @ self.h_at(i, t))

    def residual_at(self, i: int, t: float) -> np.ndarray:
        """The residual of (15) for agent i: A h_i + B v_i - h_dot_i."""
        return self.A @ self.h_at(i, t) + self.B @ self.v_at(i, t) - self.h_dot_at(i, t)


# ---- the feasibility check of (15) ----------------------------------------------------------

def feasibility_times(horizon: float) -> np.ndarray:
    """The instants at which (15) and h_dot are checked: the grid, then the off-grid points."""
    return np.concatenate(
        [np.linspace(0.0, horizon, FEASIBILITY_GRID), horizon * np.array(FEASIBILITY_OFFGRID)]
    )


def fd_error(formation: Formation, i: int, t: float, hv: np.ndarray, hd: np.ndarray) -> np.ndarray:
    """Relative error of h_dot_i(t) = ``hd`` against central differences of h_i (``hv`` =
    h_i(t)), per component.

    A correct h_dot is within FD_RTOL at some step. The step starts at 1e-5 sqrt(1 + t) (its
    rounding error eps t / step stays small over a long horizon) and is quartered while the error
    is above FD_RTOL, so that a fast formation (cos(300 t)) or a long horizon is not refused for
    the difference's own truncation error (step^2 |h'''| / 6). A wrong h_dot is wrong at every
    step.
    """
    step = 1e-5 * math.sqrt(1.0 + abs(t))
    best = None
    for _ in range(5):
        t_plus, t_minus = t + step, t - step
        fd = (formation.h_at(i, t_plus) - formation.h_at(i, t_minus)) / (t_plus - t_minus)
        err = np.abs(fd - hd) / (1.0 + np.abs(hd) + np.abs(hv))
        best = err if best is None else np.minimum(best, err)
        if float(np.max(best)) <= FD_RTOL:
            break
        step /= 4
    return best


def check_formation(formation: Formation, horizon: float, *, h_dot_given: bool) -> Problem | None:
    """The first problem of ``formation`` over [0, horizon] (:func:`feasibility_times`), or None:
    an expression that cannot be evaluated, an h_dot that is not the derivative of h (reported
    at ``formation.h_dot[k]`` when given, else ``formation.h[k]``), or a residual of (15) above
    FEASIBILITY_RTOL (1 + max |h_dot_i - A h_i|, |h_i|) (Remark 4).

    Every agent at every instant is checked at once over numpy arrays
    (:func:`formation_grid_clear`, milliseconds at N = 1000); only a formation that this does not
    clear with a margin is checked point by point (:func:`check_formation_pointwise`), which
    names the problem."""
    if formation_grid_clear(formation, horizon):
        return None
    return check_formation_pointwise(formation, horizon, h_dot_given=h_dot_given)


def check_formation_pointwise(formation: Formation, horizon: float, *,
                              h_dot_given: bool) -> Problem | None:
    """:func:`check_formation` one agent and instant at a time, with the agents' own scalar
    evaluation (`agent.expressions`): the first problem, with where and why."""
    A, B, v = formation.A, formation.B, formation.v
    n = A.shape[0]
    N = formation.n_agents
    values = {"h": list(formation.h), "h_dot": list(formation.h_dot),
              "v": None if v is None else list(v)}
    h_dot_field = "formation.h_dot" if h_dot_given else "formation.h"
    times = feasibility_times(horizon)
    B_perp = np.eye(n) - B @ np.linalg.pinv(B)
    worst = (0.0, 0, 0.0, None)  # residual, agent, time, vector
    worst_fd = (0.0, 0, 0.0, 0)
    scale = 0.0
    where = "formation.h"  # the field whose evaluation is under way, for the message
    try:
        for i in range(1, N + 1):
            for t in times:
                where = "formation.h"
                hv = formation.h_at(i, t)
                where = h_dot_field
                hd = formation.h_dot_at(i, t)
                where = "formation.h"
                err = fd_error(formation, i, t, hv, hd)
                k = int(np.argmax(err))
                if err[k] > worst_fd[0]:
                    worst_fd = (float(err[k]), i, float(t), k)
                drift = hd - A @ hv
                scale = max(scale, float(np.max(np.abs(drift))), float(np.max(np.abs(hv))))
                if v is None:
                    r = B_perp @ drift
                else:
                    where = "formation.v"
                    r = B @ formation.v_at(i, t) - drift
                rn = float(np.max(np.abs(r)))
                if rn > worst[0]:
                    worst = (rn, i, float(t), r)
    except ExpressionError as exc:
        return (where, values[where.split(".")[1]],
                f"cannot be evaluated over [0, horizon]: {exc}")
    if worst_fd[0] > FD_RTOL:
        _, i, t, k = worst_fd
        return (f"{h_dot_field}[{k}]", formation.h_dot[k],
                f"is not the time derivative of formation.h[{k}] = {toml_text(formation.h[k])}: "
                f"at agent {i}, t = {t:.6g} it differs from a central difference by "
                f"{worst_fd[0]:.3g} (relative)")
    tol = FEASIBILITY_RTOL * (1.0 + scale)
    if worst[0] > tol:
        rn, i, t, r = worst
        if v is None:
            return ("formation.h", list(formation.h),
                    "is infeasible: condition (15) has no solution v (Remark 4); the residual "
                    f"(I - B B^+)(h_dot_i - A h_i) at agent {i}, t = {t:.6g} is "
                    f"{np.array2string(r, precision=4)} (max |r| = {rn:.3g} > {tol:.3g})")
        return ("formation.v", list(v),
                "does not satisfy condition (15) A h_i + B v_i - h_dot_i = 0: at agent "
                f"{i}, t = {t:.6g} the residual is {np.array2string(r, precision=4)} "
                f"(max |r| = {rn:.3g} > {tol:.3g})")
    return None


# ---- the same check over arrays ------------------------------------------------------------

#: The functions of the expression language (`agent.expressions.language.FUNCTIONS`) over numpy
#: arrays. Where the scalar one raises (a domain error, an overflow, a division by zero) the
#: array one gives a value that is not finite, which sends the check to the pointwise path.
_ARRAY_FUNCTIONS: dict[str, Callable[..., np.ndarray]] = {
    "sin": np.sin, "cos": np.cos, "tan": np.tan, "asin": np.arcsin, "acos": np.arccos,
    "atan": np.arctan, "atan2": np.arctan2, "sinh": np.sinh, "cosh": np.cosh, "tanh": np.tanh,
    "exp": np.exp, "sqrt": np.sqrt, "abs": np.abs, "Abs": np.abs, "sign": np.sign,
    "log": lambda x, base=None: np.log(x) if base is None else np.log(x) / np.log(base),
    "min": lambda *xs: functools.reduce(np.minimum, xs),
    "max": lambda *xs: functools.reduce(np.maximum, xs),
}
_ARRAY_OPS: dict[str, Callable[[Any, Any], Any]] = {
    "+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide, "**": np.power,
}


def _array_eval(tree: tuple, t: np.ndarray, i: np.ndarray, N: float) -> Any:
    """A validated expression tree (`agent.expressions.language.Tree`) over arrays t and i
    (broadcast together): the operations of `agent.expressions.compiler`, elementwise, up to
    the last bit of the math library."""
    tag = tree[0]
    if tag == "num":
        return tree[1]
    if tag == "const":
        return CONSTANTS[tree[1]]
    if tag == "name":
        return t if tree[1] == "t" else (i if tree[1] == "i" else N)
    if tag == "neg":
        return np.negative(_array_eval(tree[1], t, i, N))
    if tag == "pos":
        return _array_eval(tree[1], t, i, N)
    if tag == "bin":
        return _ARRAY_OPS[tree[1]](_array_eval(tree[2], t, i, N), _array_eval(tree[3], t, i, N))
    if tag == "call":
        return _ARRAY_FUNCTIONS[tree[1]](*(_array_eval(x, t, i, N) for x in tree[2]))
    raise AssertionError(f"unknown tree node {tag!r}")  # pragma: no cover


def _array_vector(expr: FormationExpr, t: np.ndarray, i: np.ndarray, N: int) -> np.ndarray:
    """Every component of ``expr`` at every (i, t): shape (components, *broadcast(i, t))."""
    shape = np.broadcast_shapes(np.shape(t), np.shape(i))
    return np.stack([np.broadcast_to(np.asarray(_array_eval(c.tree, t, i, float(N)), float), shape)
                     for c in expr.components])


def formation_grid_clear(formation: Formation, horizon: float, margin: float = 0.5) -> bool:
    """True when every agent at every instant of :func:`feasibility_times` passes the checks of
    :func:`check_formation` with room: every value finite, the h_dot error of :func:`fd_error`
    (the same steps, quartered per point while above FD_RTOL) at most ``margin`` FD_RTOL and the
    residual of (15) at most ``margin`` times its tolerance. False says only "not cleared here":
    the pointwise check then decides, so a formation near a bound, or one whose scalar
    evaluation raises, gets that check's verdict and message. The margin is many orders above
    the difference between array and scalar evaluation (a few ulp of h)."""
    A, B = formation.A, formation.B
    N = formation.n_agents
    t = feasibility_times(horizon)[None, :]
    i = np.arange(1.0, N + 1.0)[:, None]
    with np.errstate(all="ignore"):
        try:
            hv = _array_vector(formation.h_expr, t, i, N)
            hd = _array_vector(formation.h_dot_expr, t, i, N)
            v = None if formation.v_expr is None else _array_vector(formation.v_expr, t, i, N)
        except (ArithmeticError, ValueError, TypeError):  # pragma: no cover - numpy warns instead
            return False
        if not (np.isfinite(hv).all() and np.isfinite(hd).all() and (v is None or np.isfinite(v).all())):
            return False
        tt = np.broadcast_to(t, hv.shape[1:])
        step = 1e-5 * np.sqrt(1.0 + np.abs(tt))
        best = np.full(hv.shape, np.inf)
        open_ = np.ones(hv.shape[1:], bool)
        scale_fd = 1.0 + np.abs(hd) + np.abs(hv)
        for _ in range(5):
            t_plus, t_minus = tt + step, tt - step
            fd = (_array_vector(formation.h_expr, t_plus, i, N)
                  - _array_vector(formation.h_expr, t_minus, i, N)) / (t_plus - t_minus)
            err = np.abs(fd - hd) / scale_fd
            best = np.where(open_, np.fmin(best, err), best)
            open_ &= ~(np.max(best, axis=0) <= FD_RTOL)
            if not open_.any():
                break
            step = np.where(open_, step / 4, step)
        if not np.isfinite(best).all() or float(np.max(best)) > margin * FD_RTOL:
            return False
        drift = hd - np.einsum("ab,bnt->ant", A, hv)
        scale = max(float(np.max(np.abs(drift))), float(np.max(np.abs(hv))))
        if v is None:
            r = np.einsum("ab,bnt->ant", np.eye(A.shape[0]) - B @ np.linalg.pinv(B), drift)
        else:
            r = np.einsum("ab,bnt->ant", B, v) - drift
        return bool(np.isfinite(r).all()) and float(np.max(np.abs(r))) <= margin * FEASIBILITY_RTOL * (1.0 + scale)


# ---- the [formation] table ------------------------------------------------------------------

def parse_exprs(p: Problems, name: str, value: object, count: int | None,
                what: str) -> FormationExpr | None:
    """A list of ``count`` expression texts (one per ``what``) parsed into a FormationExpr, or
    None (problems added at ``name`` or ``name[k]``)."""
    if not isinstance(value, list) or not value:
        p.add(name, value, f"expected a list of expressions, one per {what}")
        return None
    out = []
    ok = True
    for k, text in enumerate(value):
        try:
            out.append(parse(text))
        except ExpressionError as exc:
            p.add(f"{name}[{k}]", text, str(exc))
            ok = False
    if not ok:
        return None
    if count is not None and len(out) != count:
        p.add(name, value, f"has {len(out)} expressions; expected {count} (one per {what})")
        return None
    return FormationExpr(components=tuple(out))


def formation_from_table(
    p: Problems, table: Mapping[str, object], A: np.ndarray | None, B: np.ndarray | None,
    N: int | None, horizon: float | None, h_dot_known: tuple[str, ...] | None = None,
) -> Formation | None:
    """The [formation] table (``h``, optional ``h_dot`` and ``v``) as a checked Formation, or
    None with problems added. A, B, N or horizon None (refused elsewhere): only the
    expressions are checked. ``h_dot_known``: the h_dot texts already derived for this same h
    (sympy is then skipped)."""
    n = A.shape[0] if A is not None else None
    m = B.shape[1] if B is not None else None
    h = parse_exprs(p, "formation.h", table["h"], n, "state component")
    v = parse_exprs(p, "formation.v", table["v"], m, "input") if "v" in table else None
    if "v" in table and v is None:
        return None
    h_dot = None
    if h is not None and "h_dot" in table:
        h_dot = parse_exprs(p, "formation.h_dot", table["h_dot"], n, "state component")
        if h_dot is None:
            return None
    elif h is not None:
        if h_dot_known is not None:
            h_dot = parse_vector(list(h_dot_known))
        else:
            parts = []
            for k, expr in enumerate(h.components):
                try:
                    parts.append(derive_h_dot(expr))
                except ExpressionError as exc:
                    p.add(f"formation.h[{k}]", expr.text, str(exc))
            if len(parts) != len(h):
                return None
            h_dot = FormationExpr(components=tuple(parts))
    if h is None or h_dot is None or A is None or B is None or N is None or horizon is None:
        return None
    formation = Formation.build(h, h_dot, v, N, A, B)
    problem = check_formation(formation, horizon, h_dot_given="h_dot" in table)
    if problem is not None:
        p.add(*problem)
        return None
    return formation
