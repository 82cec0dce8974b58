"""Scenarios: a TOML file, validated all at once, into a frozen :class:`Scenario`.

The file layout is that of ``orchestrator/scenarios/paper.toml`` (the paper's Section 4 example,
the default). :func:`load_scenario` collects every problem it finds and raises them together as
one :class:`~orchestrator.errors.ScenarioError`, each naming its field as a dotted path
(``model.B``, ``graph.edges[3]``, ``formation.h[1]``; list indices are 0-based as in the file),
the value, and what was expected.

What is refused here (a run cannot be meaningful without it): malformed or non-finite numbers,
wrong shapes, unknown keys, C not of full row rank, Assumption 2 ((A, B) stabilisable, (C, A)
observable), A - GC not Hurwitz, a disconnected graph (Assumption 1), an infeasible formation
(condition (15), Remark 4), alpha, kappa, beta, gamma <= 0 (beta, gamma > 0 are needed to solve
(32) at all), mu_e not in (0, 1), mu_E <= 0, a <= 0, more than MAX_AGENTS agents, bad run
settings (a horizon or period below the 1 ns of the virtual clock, a horizon above MAX_HORIZON).
Numbers too large for the float range (a TOML integer can be) are refused as non-finite.

What is *not* refused (the design report lists it as held / violated, see
:mod:`orchestrator.design`): beta < 2 lambda_2, gamma >= lambda_N, the range (30) of a, M1 < 0,
the ranges of m1 and m2, m1 + m2 = 1, 0 < tau, sigma < 0.5.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from agent.errors import ExpressionError
from agent.expressions import Expr, FormationExpr, parse, parse_vector
from orchestrator import graphs
from orchestrator.errors import ScenarioError
from orchestrator.graphs import Graph, GraphError

__all__ = [
    "Formation",
    "Scenario",
    "RUN_DEFAULTS",
    "READINGS_14",
    "builtin_scenarios",
    "load_scenario",
    "scenario_from_dict",
    "derive_h_dot",
    "to_sympy",
    "place_observer",
]

READINGS_14 = ("stale", "literal")
RUN_DEFAULTS: dict[str, Any] = {
    "horizon": 1.5,
    "strategy": "both",
    "monitor_period": 1e-4,
    "reading_14": "stale",
    "record_period": 1e-3,
}
MAX_HORIZON = 1e4
#: The virtual clock counts integer nanoseconds: shorter horizons and periods round to 0.
CLOCK_RESOLUTION = 1e-9
#: At most this many agents (each is an OS process; the Laplacian is a dense N x N matrix).
MAX_AGENTS = 1024
#: x_i(0) ~ U(X0_LOW, X0_HIGH) from numpy.random.default_rng(seed), one (N, n) draw.
X0_LOW, X0_HIGH = -10.0, 10.0
#: Feasibility of (15) is checked on this many grid points over [0, horizon] ...
FEASIBILITY_GRID = 101
#: ... plus these off-grid fractions of the horizon.
FEASIBILITY_OFFGRID = (0.0123, 0.3717, 0.6931, 0.9871)
#: Relative tolerance of the residual of (15).
FEASIBILITY_RTOL = 1e-9

_SECTIONS = {
    "name": None,
    "description": None,
    "model": ("A", "B", "C"),
    "observer": ("G", "poles"),
    "control": ("alpha", "beta", "gamma", "kappa"),
    "thresholds": ("mu_e", "mu_E", "a", "tau", "sigma", "m1", "m2"),
    "graph": ("n", "edges", "family", "chords", "step", "seed", "max_degree", "extra_edges"),
    "formation": ("h", "h_dot", "v"),
    "initial": ("seed", "x", "x_hat"),
    "run": tuple(RUN_DEFAULTS),
}
_REQUIRED_SECTIONS = ("model", "observer", "control", "thresholds", "graph", "formation", "initial")
_FAMILY_PARAMS = {
    "ring": (),
    "ring_chords": ("chords", "step"),
    "path": (),
    "star": (),
    "complete": (),
    "random_connected": ("seed", "max_degree", "extra_edges"),
}


# ---- small validators ---------------------------------------------------------------------

class _Problems:
    def __init__(self) -> None:
        self.items: list[tuple[str, object, str]] = []

    def add(self, field_: str, value: object, expected: str) -> None:
        self.items.append((field_, value, expected))

    def __bool__(self) -> bool:
        return bool(self.items)


def _is_number(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _finite(x: object) -> bool:
    """math.isfinite that is False (not OverflowError) for an int beyond the float range."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


def _real(p: _Problems, name: str, value: object, *, positive: bool = False) -> float | None:
    if not _is_number(value):
        p.add(name, value, f"expected a number; got {type(value).__name__}")
        return None
    if not _finite(value):
        p.add(name, value, "expected a finite number (not NaN or inf, |x| < 1.8e308)")
        return None
    if positive and value <= 0:
        p.add(name, value, "expected a number > 0")
        return None
    return float(value)


def _int(p: _Problems, name: str, value: object, least: int = 0) -> int | None:
    if isinstance(value, bool) or not isinstance(value, int):
        p.add(name, value, f"expected an integer; got {type(value).__name__}")
        return None
    if value < least:
        p.add(name, value, f"expected an integer >= {least}")
        return None
    return value


def _matrix(p: _Problems, name: str, value: object) -> np.ndarray | None:
    """A list of rows of finite numbers -> 2-D float array, or None (problems added)."""
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(r, list) for r in value)
    ):
        hint = ""
        if isinstance(value, list) and value and all(_is_number(x) for x in value):
            hint = f" (for one row write [{value!r}]; for one column [[x], [y], ...])"
        p.add(name, value, "expected a non-empty list of rows, each a list of numbers" + hint)
        return None
    width = len(value[0])
    ok = True
    if width == 0:
        p.add(f"{name}[0]", value[0], "expected a non-empty row")
        return None
    for r, row in enumerate(value):
        if len(row) != width:
            p.add(
                f"{name}[{r}]", row,
                f"has {len(row)} entries; expected {width} (the length of {name}[0])",
            )
            ok = False
            continue
        for c, x in enumerate(row):
            if not _is_number(x):
                p.add(f"{name}[{r}][{c}]", x, f"expected a number; got {type(x).__name__}")
                ok = False
            elif not _finite(x):
                p.add(f"{name}[{r}][{c}]", x,
                      "expected a finite number (not NaN or inf, |x| < 1.8e308)")
                ok = False
    if not ok:
        return None
    return np.array(value, dtype=float)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def _rows(k: int) -> str:
    return f"{k} row" + ("" if k == 1 else "s")


def _cols(k: int) -> str:
    return f"{k} column" + ("" if k == 1 else "s")


def _rank(M: np.ndarray) -> int:
    return int(np.linalg.matrix_rank(M))


def _obsv(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    n = A.shape[0]
    blocks = [C]
    for _ in range(n - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def _fmt_c(z: complex) -> str:
    z = complex(z)
    if abs(z.imag) < 1e-12 * max(1.0, abs(z.real)):
        return f"{z.real:.6g}"
    return f"{z.real:.6g}{z.imag:+.6g}j"


# ---- observer placement -------------------------------------------------------------------

def place_observer(A: np.ndarray, C: np.ndarray, poles) -> np.ndarray:
    """G such that eig(A - G C) = poles.

    With one output (q = 1) this is Ackermann's formula on the dual pair, which also places
    repeated poles (the paper's G places (s+9)(s+10)^2); otherwise
    ``scipy.signal.place_poles(A.T, C.T, poles).gain_matrix.T``. Raises ValueError when the poles
    cannot be placed.
    """
    A = np.asarray(A, float)
    C = np.asarray(C, float)
    n = A.shape[0]
    poles = np.asarray(poles, dtype=complex)
    if C.shape[0] == 1:
        O = _obsv(A, C)
        if _rank(O) < n:
            raise ValueError("(C, A) is not observable")
        coeffs = np.real(np.poly(poles))
        phi = np.zeros_like(A)
        for c in coeffs:  # Horner: phi(A) = A^n + c1 A^(n-1) + ... + cn I
            phi = phi @ A + c * np.eye(n)
        e_n = np.zeros(n)
        e_n[-1] = 1.0
        G = (phi @ np.linalg.solve(O, e_n)).reshape(n, 1)
    else:
        from scipy.signal import place_poles

        result = place_poles(A.T, C.T, poles)
        G = np.asarray(result.gain_matrix).T
    want = np.real(np.poly(poles))
    got = np.real(np.poly(A - G @ C))
    if not np.allclose(got, want, rtol=1e-6, atol=1e-8 * max(1.0, float(np.max(np.abs(want))))):
        raise ValueError(
            "placement is inaccurate: char. polynomial of A - GC is "
            f"{np.round(got, 6).tolist()}; expected {np.round(want, 6).tolist()}"
        )
    return G


# ---- formation ----------------------------------------------------------------------------

def to_sympy(expr: Expr):
    """The sympy expression of a parsed safe expression, built by walking its tree (no text is
    ever given to sympify). ``t`` is a real symbol, ``i`` and ``N`` positive integers. Powers of
    two constants whose size would exceed 1e300 are refused with ExpressionError."""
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
                    raise ExpressionError(f"expression {expr.text!r} divides by zero")
                return a / b
            if a.is_number and b.is_number:
                try:
                    size = abs(float(b)) * math.log10(max(abs(float(a)), 1e-300))
                except (TypeError, ValueError, OverflowError):
                    size = math.inf
                if not size < 300:
                    raise ExpressionError(
                        f"expression {expr.text!r}: the constant power ({a})**({b}) overflows"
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
            f"expression {expr.text[:60]!r}... is nested too deeply to differentiate; "
            "give formation.h_dot explicitly or simplify it"
        ) from None
    try:
        return parse(text)
    except ExpressionError as exc:
        raise ExpressionError(
            f"the derivative of {expr.text!r} is {text[:200]!r}, which is not in the expression "
            f"language ({exc}); give formation.h_dot explicitly"
        ) from None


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
            A=_readonly(A), B=_readonly(B), _h=h, _h_dot=h_dot, _v=v,
            _B_pinv=_readonly(np.linalg.pinv(B)),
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


# ---- the scenario -------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. Arrays are float64 and read-only. Build with :func:`load_scenario`."""

    name: str
    description: str
    source: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    G: np.ndarray
    observer_poles: tuple | None
    alpha: float
    beta: float
    gamma: float
    kappa: float
    mu_e: float | None
    mu_E: float | None
    a: float | None
    tau: float | None
    sigma: float | None
    m1: float | None
    m2: float | None
    graph: Graph
    formation: Formation
    x0: np.ndarray
    xhat0: np.ndarray
    seed: int | None
    horizon: float
    strategy: str
    monitor_period: float
    reading_14: str
    record_period: float
    _raw: dict = field(repr=False, default_factory=dict)

    @property
    def n_agents(self) -> int:
        return self.graph.n

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def q(self) -> int:
        return self.C.shape[0]

    def with_overrides(
        self,
        seed: int | None = None,
        horizon: float | None = None,
        strategy: str | None = None,
        monitor_period: float | None = None,
        reading_14: str | None = None,
        record_period: float | None = None,
    ) -> "Scenario":
        """A copy with run settings (or the seed) replaced, validated again. A new seed redraws
        x0 (an explicit ``initial.x`` is then dropped)."""
        raw = _apply_overrides(
            self._raw,
            dict(seed=seed, horizon=horizon, strategy=strategy, monitor_period=monitor_period,
                 reading_14=reading_14, record_period=record_period),
        )
        return _build(raw, self.source, self.name, h_dot_known=self.formation.h_dot
                      if raw.get("formation") == self._raw.get("formation") else None)

    def to_dict(self) -> dict:
        """The resolved scenario as JSON-able data, in the TOML layout (load_scenario of its
        TOML, or :func:`scenario_from_dict`, gives the same scenario back)."""
        observer: dict[str, Any] = {"G": self.G.tolist()}
        if self.observer_poles is not None:
            observer["poles"] = [
                p if isinstance(p, float) else [p.real, p.imag] for p in self.observer_poles
            ]
        thresholds = {
            k: getattr(self, k)
            for k in ("mu_e", "mu_E", "a", "tau", "sigma", "m1", "m2")
            if getattr(self, k) is not None
        }
        formation: dict[str, Any] = {"h": list(self.formation.h), "h_dot": list(self.formation.h_dot)}
        if self.formation.v is not None:
            formation["v"] = list(self.formation.v)
        initial: dict[str, Any] = {}
        if self.seed is not None:
            initial["seed"] = self.seed
        initial["x"] = self.x0.tolist()
        initial["x_hat"] = self.xhat0.tolist()
        return {
            "name": self.name,
            "description": self.description,
            "model": {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist()},
            "observer": observer,
            "control": {"alpha": self.alpha, "beta": self.beta, "gamma": self.gamma,
                        "kappa": self.kappa},
            "thresholds": thresholds,
            "graph": {"n": self.graph.n, "edges": self.graph.edge_list()},
            "formation": formation,
            "initial": initial,
            "run": {
                "horizon": self.horizon,
                "strategy": self.strategy,
                "monitor_period": self.monitor_period,
                "reading_14": self.reading_14,
                "record_period": self.record_period,
            },
        }

    def to_toml(self) -> str:
        """:meth:`to_dict` as TOML text."""
        return _to_toml(self.to_dict())


# ---- loading ------------------------------------------------------------------------------

def _builtin_dir():
    return resources.files("orchestrator") / "scenarios"


def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios (``paper`` first)."""
    names = sorted(
        p.name[: -len(".toml")] for p in _builtin_dir().iterdir() if p.name.endswith(".toml")
    )
    if "paper" in names:
        names.remove("paper")
        names.insert(0, "paper")
    return names


def _read_source(source: str | Path | None) -> tuple[str, str, str]:
    """(text, source label, default name)."""
    if source is None:
        source = "paper"
    if isinstance(source, str) and source in builtin_scenarios():
        text = (_builtin_dir() / f"{source}.toml").read_text(encoding="utf-8")
        return text, f"builtin:{source}", source
    path = Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(
            [("source", str(source),
              f"no such file, and not a built-in scenario ({', '.join(builtin_scenarios())})")],
            str(source),
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError([("source", str(source), f"cannot be read: {exc}")], str(source)) from None
    return text, str(path), path.stem


def load_scenario(source: str | Path | None = None, **overrides) -> Scenario:
    """Load and validate a scenario.

    ``source``: None or ``"paper"`` for the built-in paper scenario, another built-in's name
    (:func:`builtin_scenarios`), or a path to a TOML file. ``overrides``: as
    :meth:`Scenario.with_overrides` (``seed``, ``horizon``, ``strategy``, ``monitor_period``,
    ``reading_14``, ``record_period``), applied before validation.
    """
    text, label, default_name = _read_source(source)
    try:
        raw = tomllib.loads(text)
    except ValueError as exc:  # TOMLDecodeError, or an integer of more than 4300 digits
        raise ScenarioError([("toml", label, f"is not valid TOML: {exc}")], label) from None
    except RecursionError:
        raise ScenarioError(
            [("toml", label, "is not valid TOML here: arrays or tables nested too deeply")], label
        ) from None
    raw = _apply_overrides(raw, overrides)
    return _build(raw, label, default_name)


def scenario_from_dict(data: dict, source: str = "dict") -> Scenario:
    """Validate a scenario given as data in the TOML layout (e.g. :meth:`Scenario.to_dict`)."""
    return _build(copy.deepcopy(data), source, str(data.get("name", source)))


_OVERRIDE_KEYS = ("seed",) + tuple(RUN_DEFAULTS)


def _apply_overrides(raw: dict, overrides: dict) -> dict:
    unknown = set(overrides) - set(_OVERRIDE_KEYS)
    if unknown:
        raise TypeError(
            f"unknown override(s) {sorted(unknown)}; expected some of {list(_OVERRIDE_KEYS)}"
        )
    raw = copy.deepcopy(raw)
    for key, value in overrides.items():
        if value is None:
            continue
        if key == "seed":
            initial = raw.get("initial")
            if not isinstance(initial, dict):
                initial = raw["initial"] = {}
            initial["seed"] = value
            initial.pop("x", None)
        else:
            run = raw.get("run")
            if not isinstance(run, dict):
                run = raw["run"] = {}
            run[key] = value
    return raw


def _build(raw: dict, source: str, default_name: str, h_dot_known=None) -> Scenario:
    p = _Problems()
    if not isinstance(raw, dict):
        raise ScenarioError([("scenario", raw, "expected a table")], source)

    # keys and sections
    for key in raw:
        if key not in _SECTIONS:
            p.add(key, raw[key], f"unknown key; expected one of {', '.join(_SECTIONS)}")
    sec: dict[str, dict] = {}
    for name, keys in _SECTIONS.items():
        if keys is None:
            continue
        value = raw.get(name)
        if value is None:
            if name in _REQUIRED_SECTIONS:
                p.add(name, None, f"missing section [{name}]")
            sec[name] = {}
            continue
        if not isinstance(value, dict):
            p.add(name, value, f"expected a table [{name}]")
            sec[name] = {}
            continue
        for key in value:
            if key not in keys:
                p.add(f"{name}.{key}", value[key], f"unknown key; expected one of {', '.join(keys)}")
        sec[name] = value

    name = raw.get("name", default_name)
    if not isinstance(name, str) or not name:
        p.add("name", name, "expected a non-empty string")
        name = default_name
    description = raw.get("description", "")
    if not isinstance(description, str):
        p.add("description", description, "expected a string")
        description = ""

    # model
    model = sec["model"]
    A = B = C = None
    for key in ("A", "B", "C"):
        if key not in model and "model" in raw:
            p.add(f"model.{key}", None, "missing")
    if "A" in model:
        A = _matrix(p, "model.A", model["A"])
        if A is not None and A.shape[0] != A.shape[1]:
            p.add("model.A", model["A"],
                  f"has {_rows(A.shape[0])} and {_cols(A.shape[1])}; expected a square matrix")
            A = None
    if "B" in model:
        B = _matrix(p, "model.B", model["B"])
        if B is not None and A is not None and B.shape[0] != A.shape[0]:
            p.add("model.B", model["B"],
                  f"has {_rows(B.shape[0])}; expected {A.shape[0]} (the rows of A)")
            B = None
    if "C" in model:
        C = _matrix(p, "model.C", model["C"])
        if C is not None and A is not None and C.shape[1] != A.shape[0]:
            p.add("model.C", model["C"],
                  f"has {_cols(C.shape[1])}; expected {A.shape[0]} (the columns of A)")
            C = None
        if C is not None and _rank(C) < C.shape[0]:
            p.add("model.C", model["C"],
                  f"has rank {_rank(C)} with {_rows(C.shape[0])}; expected full row rank "
                  "(Section 2.2)")
            C = None
    n = A.shape[0] if A is not None else None
    if A is not None and B is not None:
        bad = []
        for lam in np.linalg.eigvals(A):
            if lam.real >= -1e-12 and _rank(np.hstack([A - lam * np.eye(n), B])) < n:
                bad.append(lam)
        if bad:
            p.add("model.B", model["B"],
                  "(A, B) is not stabilisable (Assumption 2): the mode(s) "
                  f"{', '.join(_fmt_c(z) for z in bad)} of A with Re >= 0 are not controllable "
                  "(PBH rank test)")
    observable = False
    if A is not None and C is not None:
        O = _obsv(A, C)
        if not np.all(np.isfinite(O)):
            p.add("model.C", model["C"],
                  "with model.A is too large to analyse: the observability matrix "
                  "[C; CA; ...; CA^(n-1)] overflows the float range; expected entries of "
                  "moderate size")
            r = None
        else:
            r = _rank(O)
        if r is None:
            pass
        elif r < n:
            bad = [lam for lam in np.linalg.eigvals(A)
                   if _rank(np.vstack([A - lam * np.eye(n), C])) < n]
            p.add("model.C", model["C"],
                  f"(C, A) is not observable (Assumption 2): the observability matrix has rank "
                  f"{r}; expected {n}; unobservable mode(s) "
                  f"{', '.join(_fmt_c(z) for z in bad) or '?'}")
        else:
            observable = True

    # observer
    obs = sec["observer"]
    G = None
    poles: tuple | None = None
    if "G" not in obs and "poles" not in obs and "observer" in raw:
        p.add("observer", obs, "expected observer.G (n x q) or observer.poles (n values)")
    if "G" in obs:
        G = _matrix(p, "observer.G", obs["G"])
        if G is not None and A is not None and G.shape[0] != n:
            p.add("observer.G", obs["G"], f"has {_rows(G.shape[0])}; expected {n} (the rows of A)")
            G = None
        if G is not None and C is not None and G.shape[1] != C.shape[0]:
            p.add("observer.G", obs["G"],
                  f"has {_cols(G.shape[1])}; expected {C.shape[0]} (the rows of C)")
            G = None
        if (G is not None and A is not None and C is not None
                and not np.all(np.isfinite(A - G @ C))):
            p.add("observer.G", obs["G"],
                  "is too large: A - GC overflows the float range; expected entries of "
                  "moderate size")
            G = None
    if "poles" in obs:
        poles = _poles(p, obs["poles"], n)
    if poles is not None and A is not None and C is not None and observable:
        if G is None and "G" not in obs:
            try:
                G = place_observer(A, C, poles)
            except (ValueError, np.linalg.LinAlgError) as exc:
                p.add("observer.poles", obs["poles"], f"cannot be placed: {exc}")
        elif G is not None:
            want = np.real(np.poly(np.array(poles, dtype=complex)))
            got = np.real(np.poly(A - G @ C))
            if not np.allclose(got, want, rtol=1e-6, atol=1e-8 * max(1.0, float(np.max(np.abs(want))))):
                p.add("observer.G", obs["G"],
                      "does not place observer.poles (both given): eig(A - GC) = "
                      f"{', '.join(_fmt_c(z) for z in np.linalg.eigvals(A - G @ C))}")
                G = None
    if G is not None and A is not None and C is not None:
        eig = np.linalg.eigvals(A - G @ C)
        if np.max(eig.real) >= 0:
            p.add("observer.poles" if "G" not in obs else "observer.G",
                  obs.get("G", obs.get("poles")),
                  "A - GC is not Hurwitz: its eigenvalues are "
                  f"{', '.join(_fmt_c(z) for z in sorted(eig, key=lambda z: (z.real, z.imag)))}; "
                  "expected all with negative real part (Remark 3)")
            G = None

    # control
    ctl = sec["control"]
    control: dict[str, float | None] = {}
    for key, why in (("alpha", "alpha > 0 (4)"), ("beta", "beta > 0 to solve (32)"),
                     ("gamma", "gamma > 0 to solve (32)"), ("kappa", "kappa > 0 (50)")):
        if key not in ctl:
            if "control" in raw:
                p.add(f"control.{key}", None, f"missing; expected {why}")
            control[key] = None
            continue
        v = _real(p, f"control.{key}", ctl[key])
        if v is not None and v <= 0:
            p.add(f"control.{key}", ctl[key], f"expected {why}")
            v = None
        control[key] = v

    # thresholds
    thr = sec["thresholds"]
    th: dict[str, float | None] = {}
    for key in _SECTIONS["thresholds"]:
        th[key] = _real(p, f"thresholds.{key}", thr[key]) if key in thr else None
    if th["mu_e"] is not None and not 0 < th["mu_e"] < 1:
        p.add("thresholds.mu_e", thr["mu_e"], "expected 0 < mu_e < 1 ((13), (39))")
    if th["mu_E"] is not None and th["mu_E"] <= 0:
        p.add("thresholds.mu_E", thr["mu_E"], "expected mu_E > 0 (14)")
    if th["a"] is not None and th["a"] <= 0:
        p.add("thresholds.a", thr["a"], "expected a > 0 (the a of (24), (30))")
    given_mu = [k for k in ("mu_e", "mu_E") if k in thr]
    if "thresholds" in raw:
        if len(given_mu) == 1:
            other = "mu_E" if given_mu[0] == "mu_e" else "mu_e"
            p.add(f"thresholds.{other}", None,
                  f"missing; expected both mu_e and mu_E when {given_mu[0]} is given")
        elif not given_mu:
            missing = [k for k in ("a", "tau", "sigma", "m1", "m2") if k not in thr]
            if missing:
                p.add("thresholds", thr,
                      "expected mu_e and mu_E, or all of a, tau, sigma, m1, m2 to derive them "
                      f"from (13), (14); missing {', '.join(missing)}")

    # graph
    graph = _graph(p, sec["graph"], "graph" in raw)
    N = graph.n if graph is not None else None

    # run
    run = {**RUN_DEFAULTS, **sec["run"]}
    horizon = _real(p, "run.horizon", run["horizon"], positive=True)
    if horizon is not None and horizon > MAX_HORIZON:
        p.add("run.horizon", run["horizon"], f"expected a horizon <= {MAX_HORIZON:g} s")
        horizon = None
    strategy = run["strategy"]
    if not _known_strategy(strategy):
        p.add("run.strategy", strategy, f"expected 'both' or a registered triggering rule "
                                        f"({', '.join(map(repr, _rule_names()))})")
    if horizon is not None and horizon < CLOCK_RESOLUTION:
        p.add("run.horizon", run["horizon"],
              f"expected a horizon >= {CLOCK_RESOLUTION:g} s (the virtual clock counts ns)")
        horizon = None
    monitor = _real(p, "run.monitor_period", run["monitor_period"], positive=True)
    if monitor is not None and monitor < CLOCK_RESOLUTION:
        p.add("run.monitor_period", run["monitor_period"],
              f"expected a period >= {CLOCK_RESOLUTION:g} s (the virtual clock counts ns)")
        monitor = None
    if monitor is not None and horizon is not None and monitor >= horizon:
        p.add("run.monitor_period", run["monitor_period"],
              f"expected a period < the horizon ({horizon:g} s)")
    reading = run["reading_14"]
    if reading not in READINGS_14:
        p.add("run.reading_14", reading, f"expected one of {', '.join(map(repr, READINGS_14))}")
    record = _real(p, "run.record_period", run["record_period"], positive=True)
    if record is not None and record < CLOCK_RESOLUTION:
        p.add("run.record_period", run["record_period"],
              f"expected a period >= {CLOCK_RESOLUTION:g} s (the virtual clock counts ns)")
        record = None

    # formation
    formation = None
    fsec = sec["formation"]
    if "formation" in raw and "h" not in fsec:
        p.add("formation.h", None, "missing; expected one expression per state component")
    if "h" in fsec:
        formation = _formation(p, fsec, A, B, N, horizon, h_dot_known)

    # initial
    ini = sec["initial"]
    seed = None
    x0 = xhat0 = None
    if "initial" in raw and "seed" not in ini and "x" not in ini:
        p.add("initial", ini, "expected initial.seed or initial.x (N x n)")
    if "seed" in ini:
        seed = _int(p, "initial.seed", ini["seed"], 0)
    if N is not None and n is not None:
        drawn = None
        if seed is not None:
            drawn = np.random.default_rng(seed).uniform(X0_LOW, X0_HIGH, (N, n))
        if "x" in ini:
            x0 = _agents_matrix(p, "initial.x", ini["x"], N, n)
            if x0 is not None and drawn is not None and not np.allclose(x0, drawn, rtol=0, atol=1e-12):
                p.add("initial.x", ini["x"],
                      f"differs from the draw of initial.seed = {seed}; give one of them")
                x0 = None
        else:
            x0 = drawn
        if "x_hat" in ini:
            xhat0 = _agents_matrix(p, "initial.x_hat", ini["x_hat"], N, n)
        else:
            xhat0 = np.zeros((N, n))

    if p:
        raise ScenarioError(p.items, source)
    assert A is not None and B is not None and C is not None and G is not None
    assert graph is not None and formation is not None and x0 is not None and xhat0 is not None

    clean = copy.deepcopy(raw)
    return Scenario(
        name=name, description=description, source=source,
        A=_readonly(A), B=_readonly(B), C=_readonly(C), G=_readonly(G),
        observer_poles=poles,
        alpha=control["alpha"], beta=control["beta"], gamma=control["gamma"],
        kappa=control["kappa"],
        mu_e=th["mu_e"], mu_E=th["mu_E"], a=th["a"], tau=th["tau"], sigma=th["sigma"],
        m1=th["m1"], m2=th["m2"],
        graph=graph, formation=formation, x0=_readonly(x0), xhat0=_readonly(xhat0), seed=seed,
        horizon=horizon, strategy=strategy, monitor_period=monitor, reading_14=reading,
        record_period=record, _raw=clean,
    )


def _rule_names() -> list[str]:
    from agent.rules import RULES

    return sorted(RULES)


def _known_strategy(name: object) -> bool:
    """'both' (et, then st) or any registered rule, plugins of FORMATION_COSIM_RULES included."""
    if not isinstance(name, str):
        return False
    if name == "both":
        return True
    from agent.errors import AgentError
    from agent.rules import get_rule

    try:
        get_rule(name)
    except AgentError:
        return False
    return True


def _poles(p: _Problems, value: object, n: int | None) -> tuple | None:
    if not isinstance(value, list) or not value:
        p.add("observer.poles", value, "expected a list of n reals or [re, im] pairs")
        return None
    out: list = []
    ok = True
    for k, v in enumerate(value):
        if _is_number(v):
            if not _finite(v):
                p.add(f"observer.poles[{k}]", v, "expected a finite number")
                ok = False
            else:
                out.append(float(v))
        elif (isinstance(v, list) and len(v) == 2 and all(_is_number(x) for x in v)
              and all(_finite(x) for x in v)):
            out.append(float(v[0]) if v[1] == 0 else complex(v[0], v[1]))
        else:
            p.add(f"observer.poles[{k}]", v, "expected a real number or an [re, im] pair")
            ok = False
    if not ok:
        return None
    if n is not None and len(out) != n:
        p.add("observer.poles", value, f"has {len(out)} poles; expected {n} (the order of A)")
        return None
    for k, z in enumerate(out):
        if complex(z).real >= 0:
            p.add(f"observer.poles[{k}]", value[k], "expected a pole with negative real part")
            ok = False
    cplx = sorted((z for z in out if isinstance(z, complex)), key=lambda z: (z.real, z.imag))
    conj = sorted((z.conjugate() for z in cplx), key=lambda z: (z.real, z.imag))
    if not np.allclose(np.array(cplx, dtype=complex), np.array(conj, dtype=complex)):
        p.add("observer.poles", value, "complex poles must come in conjugate pairs")
        ok = False
    return tuple(out) if ok else None


def _graph(p: _Problems, g: dict, present: bool) -> Graph | None:
    if not present:
        return None
    n = None
    if "n" in g:
        n = _int(p, "graph.n", g["n"], 1)
        if n is not None and n > MAX_AGENTS:
            p.add("graph.n", g["n"], f"expected at most {MAX_AGENTS} agents")
            return None
    if "edges" in g and "family" in g:
        p.add("graph", g, "expected either graph.edges or graph.family, not both")
        return None
    if "edges" in g:
        for key in ("chords", "step", "seed", "max_degree", "extra_edges"):
            if key in g:
                p.add(f"graph.{key}", g[key], "only with graph.family")
        edges = g["edges"]
        if not isinstance(edges, list):
            p.add("graph.edges", edges, "expected a list of [i, j] or [i, j, w]")
            return None
        ok = True
        for k, e in enumerate(edges):
            if (not isinstance(e, list) or len(e) not in (2, 3)
                    or not all(isinstance(x, int) and not isinstance(x, bool) for x in e[:2])
                    or (len(e) == 3 and not _is_number(e[2]))):
                p.add(f"graph.edges[{k}]", e,
                      "expected [i, j] or [i, j, w] with 1-based integer nodes and a weight > 0")
                ok = False
            elif len(e) == 3 and (not _finite(e[2]) or e[2] <= 0):
                p.add(f"graph.edges[{k}]", e, "expected a finite weight > 0")
                ok = False
            elif e[0] < 1 or e[1] < 1 or max(e[:2]) > (n if n is not None else MAX_AGENTS):
                p.add(f"graph.edges[{k}]", e, f"expected nodes in 1..{n if n else MAX_AGENTS}")
                ok = False
            elif e[0] == e[1]:
                p.add(f"graph.edges[{k}]", e, "a self loop; expected i != j")
                ok = False
        if not ok:
            return None
        if n is None:
            n = max((max(e[0], e[1]) for e in edges), default=None)
            if n is None:
                p.add("graph", g, "expected graph.n or at least one edge")
                return None
        try:
            graph = graphs.from_edges(n, [tuple(e) for e in edges])
        except GraphError as exc:
            p.add("graph.edges", edges, str(exc))
            return None
    elif "family" in g:
        fam = g["family"]
        if not isinstance(fam, str) or fam not in _FAMILY_PARAMS:
            p.add("graph.family", fam, f"expected one of {', '.join(graphs.FAMILIES)}")
            return None
        if n is None:
            if "n" not in g:
                p.add("graph.n", None, f"missing; expected the number of agents for family {fam!r}")
            return None
        params = {}
        for key in ("chords", "step", "seed", "max_degree", "extra_edges"):
            if key in g:
                if key not in _FAMILY_PARAMS[fam]:
                    p.add(f"graph.{key}", g[key], f"not a parameter of family {fam!r}")
                else:
                    params[key] = g[key]
        if fam == "random_connected" and "seed" not in g:
            p.add("graph.seed", None, "missing; expected a seed for family 'random_connected'")
            return None
        if fam == "ring_chords" and not params:
            p.add("graph", g, "expected graph.chords or graph.step for family 'ring_chords'")
            return None
        try:
            graph = graphs.family(fam, n, **params)
        except GraphError as exc:
            # name the parameter the message is about (graphs' messages start with "step = ...")
            msg = str(exc)
            where = next((f"graph.{key}" for key in params if msg.startswith(f"{key} =")), None)
            if where is None and "chords" in params:
                where = "graph.chords"  # the chords are the only other input of the family
            p.add(where or "graph", g[where[6:]] if where else g, msg)
            return None
    else:
        p.add("graph", g, "expected graph.edges (with optional n) or graph.family with n")
        return None
    if not graph.is_connected():
        comps = graph.components()
        p.add("graph", g,
              f"is not connected (Assumption 1): {len(comps)} components "
              f"{'; '.join(str(c) for c in comps[:5])}")
        return None
    return graph


def _agents_matrix(p: _Problems, name: str, value: object, N: int, n: int) -> np.ndarray | None:
    M = _matrix(p, name, value)
    if M is None:
        return None
    if M.shape != (N, n):
        p.add(name, value,
              f"has shape {M.shape[0]} x {M.shape[1]}; expected {N} x {n} (agents x states)")
        return None
    return M


def _exprs(p: _Problems, name: str, value: object, count: int | None, what: str):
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


def _grid(horizon: float) -> np.ndarray:
    return np.concatenate(
        [np.linspace(0.0, horizon, FEASIBILITY_GRID), horizon * np.array(FEASIBILITY_OFFGRID)]
    )


#: Relative tolerance of h_dot against a central difference of h.
FD_RTOL = 1e-5


def _fd_error(formation: Formation, i: int, t: float, hv: np.ndarray, hd: np.ndarray) -> np.ndarray:
    """Relative error of h_dot_i(t) against central differences of h_i, per component.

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


def _formation(p, fsec, A, B, N, horizon, h_dot_known) -> Formation | None:
    n = A.shape[0] if A is not None else None
    m = B.shape[1] if B is not None else None
    h = _exprs(p, "formation.h", fsec["h"], n, "state component")
    v = _exprs(p, "formation.v", fsec["v"], m, "input") if "v" in fsec else None
    if "v" in fsec and v is None:
        return None
    h_dot = None
    if h is not None and "h_dot" in fsec:
        h_dot = _exprs(p, "formation.h_dot", fsec["h_dot"], n, "state component")
        if h_dot is None:
            return None
    elif h is not None:
        if h_dot_known is not None:  # same h as an already validated scenario: skip sympy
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

    # evaluate on the grid; check h_dot against central differences, then the residual of (15)
    times = _grid(horizon)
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
                where = "formation.h_dot" if "h_dot" in fsec else "formation.h"
                hd = formation.h_dot_at(i, t)
                where = "formation.h"
                err = _fd_error(formation, i, t, hv, hd)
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
        p.add(where, fsec.get(where.split(".")[1]), f"cannot be evaluated over [0, horizon]: {exc}")
        return None
    if worst_fd[0] > FD_RTOL:
        _, i, t, k = worst_fd
        where = "formation.h_dot" if "h_dot" in fsec else "formation.h"
        p.add(f"{where}[{k}]", formation.h_dot[k],
              f"is not the time derivative of formation.h[{k}] = {formation.h[k]!r}: "
              f"at agent {i}, t = {t:.6g} it differs from a central difference by "
              f"{worst_fd[0]:.3g} (relative)")
        return None
    tol = FEASIBILITY_RTOL * (1.0 + scale)
    if worst[0] > tol:
        rn, i, t, r = worst
        if v is None:
            p.add("formation.h", list(formation.h),
                  "is infeasible: condition (15) has no solution v (Remark 4); the residual "
                  f"(I - B B^+)(h_dot_i - A h_i) at agent {i}, t = {t:.6g} is "
                  f"{np.array2string(r, precision=4)} (max |r| = {rn:.3g} > {tol:.3g})")
        else:
            p.add("formation.v", list(formation.v),
                  "does not satisfy condition (15) A h_i + B v_i - h_dot_i = 0: at agent "
                  f"{i}, t = {t:.6g} the residual is {np.array2string(r, precision=4)} "
                  f"(max |r| = {rn:.3g} > {tol:.3g})")
        return None
    return formation


# ---- TOML output ----------------------------------------------------------------------------

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        out = v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
        return f'"{out}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _to_toml(data: dict) -> str:
    lines = []
    for k, v in data.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append("")
            lines.append(f"[{k}]")
            for kk, vv in v.items():
                lines.append(f"{kk} = {_toml_value(vv)}")
    return "\n".join(lines) + "\n"
