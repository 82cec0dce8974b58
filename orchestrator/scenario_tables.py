"""The tables of a scenario file, one function each: what
:func:`orchestrator.scenario.load_scenario` validates, and the limits it validates against.

Each ``read_<table>(p, table, ...)`` takes the table as parsed from TOML (an empty dict when it is
absent or not a table) and what it needs of the tables read before it, returns its part (None
where it cannot), and adds every problem it finds to the shared collector ``p``
(:class:`orchestrator.validate.Problems`), so that all problems of a file are reported at once.
The tables are read in this order: [model], [observer], [control], [thresholds], [graph], [run],
[rule], [formation], [initial] (the layout of the file, its sections and keys, name and
description, is checked first by :mod:`orchestrator.scenario`).
"""

from __future__ import annotations

import functools
import types
from typing import Any, Mapping, NamedTuple

import numpy as np

from agent import rules as agent_rules
from agent.errors import RuleError
from orchestrator import graph_families, graphs
from orchestrator.formation import Formation, formation_from_table
from orchestrator.graphs import Graph, GraphError
from orchestrator.lti import (
    fmt_complex, obsv, place_observer, places_poles, rank, uncontrollable_modes,
    unobservable_modes,
)
from orchestrator.validate import (
    Problems, cols, integer, is_finite, is_number, matrix, poles as valid_poles, real, rows,
    toml_text,
)

__all__ = [
    "BOTH", "CLOCK_RESOLUTION", "MAX_AGENTS", "MAX_HORIZON", "READINGS_14", "RUN_ALIASES",
    "RUN_DEFAULTS", "THRESHOLDS", "X0_HIGH", "X0_LOW", "Model", "Run", "read_control",
    "read_formation", "read_graph", "read_initial", "read_model", "read_observer",
    "read_rule_params", "read_run", "read_thresholds", "run_rules",
]

READINGS_14 = ("stale", "literal")
RUN_DEFAULTS: dict[str, Any] = {
    "horizon": 1.5,
    "rule": "both",
    "monitor_period": 1e-4,
    "reading_14": "stale",
    "record_period": 1e-3,
}
#: Former names of [run] keys, still read: former name -> name.
RUN_ALIASES = {"strategy": "rule"}
#: ``run.rule = "both"`` runs these rules, one after the other.
BOTH = ("et", "st")
MAX_HORIZON = 1e4
#: The virtual clock counts integer nanoseconds: shorter horizons and periods round to 0.
CLOCK_RESOLUTION = 1e-9
#: At most this many agents (each is an OS process; the Laplacian is a dense N x N matrix).
MAX_AGENTS = 1024
#: Why N = 1 is refused: nothing to form, and the rules degenerate.
ONE_AGENT = ("expected at least 2 agents: a formation needs a connected graph of two or more "
             "(with one agent L = [0]: no lambda_2 > 0, no neighbour, p_i = 0 always, and st's "
             "next instant, proportional to ||p_i||, would come every nanosecond)")
#: x_i(0) ~ U(X0_LOW, X0_HIGH) from numpy.random.default_rng(seed), one (N, n) draw.
X0_LOW, X0_HIGH = -10.0, 10.0

#: The keys of [thresholds].
THRESHOLDS = ("mu_e", "mu_E", "a", "tau", "sigma", "m1", "m2")

_FAMILY_PARAMS = {
    "ring": (),
    "ring_chords": ("chords", "step"),
    "path": (),
    "star": (),
    "complete": (),
    "random_connected": ("seed", "max_degree", "extra_edges"),
    # orchestrator.graph_families; the drawn ones default their seed to initial.seed
    "random_geometric": ("seed", "radius"),
    "knn": ("seed", "k", "mutual"),
    "delaunay": ("seed",),
    "watts_strogatz": ("seed", "k", "p"),
    "random_regular": ("seed", "d"),
    "grid": ("rows", "cols"),
}
#: Every parameter key of a family (the keys of [graph] besides n, edges, family).
FAMILY_KEYS = tuple(dict.fromkeys(k for keys in _FAMILY_PARAMS.values() for k in keys))
_CLOCK = "(the virtual clock counts ns)"


def run_rules(rule: str) -> list[str]:
    """The rules a run of ``rule`` runs: ["et", "st"] for "both", else [rule]."""
    return list(BOTH) if rule == "both" else [rule]


# ---- one function per table ---------------------------------------------------------------

class Model(NamedTuple):
    """[model] as read: None where refused; ``observable`` (C, A) (Assumption 2)."""

    A: np.ndarray | None
    B: np.ndarray | None
    C: np.ndarray | None
    observable: bool

    @property
    def n(self) -> int | None:
        return self.A.shape[0] if self.A is not None else None


def read_model(p: Problems, model: dict, present: bool) -> Model:
    """[model]: A square, B with n rows, C with n columns and full row rank (Section 2.2),
    Assumption 2 by the PBH test and the observability matrix (:mod:`orchestrator.lti`)."""
    A = B = C = None
    for key in ("A", "B", "C"):
        if key not in model and present:
            p.add(f"model.{key}", None, "missing")
    if "A" in model:
        A = matrix(p, "model.A", model["A"])
        if A is not None and A.shape[0] != A.shape[1]:
            p.add("model.A", model["A"],
                  f"has {rows(A.shape[0])} and {cols(A.shape[1])}; expected a square matrix")
            A = None
    if "B" in model:
        B = matrix(p, "model.B", model["B"])
        if B is not None and A is not None and B.shape[0] != A.shape[0]:
            p.add("model.B", model["B"],
                  f"has {rows(B.shape[0])}; expected {A.shape[0]} (the rows of A)")
            B = None
    if "C" in model:
        C = matrix(p, "model.C", model["C"])
        if C is not None and A is not None and C.shape[1] != A.shape[0]:
            p.add("model.C", model["C"],
                  f"has {cols(C.shape[1])}; expected {A.shape[0]} (the columns of A)")
            C = None
        if C is not None and rank(C) < C.shape[0]:
            p.add("model.C", model["C"],
                  f"has rank {rank(C)} with {rows(C.shape[0])}; expected full row rank "
                  "(Section 2.2)")
            C = None
    if A is not None and B is not None:
        bad = uncontrollable_modes(A, B)
        if bad:
            p.add("model.B", model["B"],
                  "(A, B) is not stabilisable (Assumption 2): the mode(s) "
                  f"{', '.join(fmt_complex(z) for z in bad)} of A with Re >= 0 are not "
                  "controllable (PBH rank test)")
    observable = False
    if A is not None and C is not None:
        n = A.shape[0]
        O = obsv(A, C)
        if not np.all(np.isfinite(O)):
            p.add("model.C", model["C"],
                  "with model.A is too large to analyse: the observability matrix "
                  "[C; CA; ...; CA^(n-1)] overflows the float range; expected entries of "
                  "moderate size")
        elif (r := rank(O)) < n:
            bad = unobservable_modes(A, C)
            p.add("model.C", model["C"],
                  f"(C, A) is not observable (Assumption 2): the observability matrix has rank "
                  f"{r}; expected {n}; unobservable mode(s) "
                  f"{', '.join(fmt_complex(z) for z in bad) or '?'}")
        else:
            observable = True
    return Model(A, B, C, observable)


def read_observer(p: Problems, obs: dict, present: bool, model: Model) -> tuple:
    """[observer]: G (n x q), or poles placed by :func:`orchestrator.lti.place_observer`, or
    both when G places the poles; A - GC Hurwitz (Remark 3). Returns (G, poles)."""
    A, C, n = model.A, model.C, model.n
    G = None
    poles: tuple | None = None
    if "G" not in obs and "poles" not in obs and present:
        p.add("observer", obs, "expected observer.G (n x q) or observer.poles (n values)")
    if "G" in obs:
        G = matrix(p, "observer.G", obs["G"])
        if G is not None and A is not None and G.shape[0] != n:
            p.add("observer.G", obs["G"], f"has {rows(G.shape[0])}; expected {n} (the rows of A)")
            G = None
        if G is not None and C is not None and G.shape[1] != C.shape[0]:
            p.add("observer.G", obs["G"],
                  f"has {cols(G.shape[1])}; expected {C.shape[0]} (the rows of C)")
            G = None
        if (G is not None and A is not None and C is not None
                and not np.all(np.isfinite(A - G @ C))):
            p.add("observer.G", obs["G"],
                  "is too large: A - GC overflows the float range; expected entries of "
                  "moderate size")
            G = None
    if "poles" in obs:
        poles = valid_poles(p, "observer.poles", obs["poles"], n)
    if poles is not None and A is not None and C is not None and model.observable:
        if G is None and "G" not in obs:
            try:
                G = place_observer(A, C, poles)
            except (ValueError, np.linalg.LinAlgError) as exc:
                p.add("observer.poles", obs["poles"], f"cannot be placed: {exc}")
        elif G is not None and not places_poles(A - G @ C, poles):
            p.add("observer.G", obs["G"],
                  "does not place observer.poles (both given): eig(A - GC) = "
                  f"{', '.join(fmt_complex(z) for z in np.linalg.eigvals(A - G @ C))}")
            G = None
    if G is not None and A is not None and C is not None:
        eig = np.linalg.eigvals(A - G @ C)
        if np.max(eig.real) >= 0:
            eig = sorted(eig, key=lambda z: (z.real, z.imag))
            p.add("observer.poles" if "G" not in obs else "observer.G",
                  obs.get("G", obs.get("poles")),
                  "A - GC is not Hurwitz: its eigenvalues are "
                  f"{', '.join(fmt_complex(z) for z in eig)}; "
                  "expected all with negative real part (Remark 3)")
            G = None
    return G, poles


def read_control(p: Problems, ctl: dict, present: bool) -> dict[str, float | str | None]:
    """[control]: alpha, beta, gamma, kappa, each > 0; beta and gamma may be "auto" (then the
    value is the string "auto", resolved from the graph by orchestrator.gains)."""
    control: dict[str, float | str | None] = {}
    for key, why in (("alpha", "alpha > 0 (4)"), ("beta", "beta > 0 to solve (32)"),
                     ("gamma", "gamma > 0 to solve (32)"), ("kappa", "kappa > 0 (50)")):
        if key not in ctl:
            if present:
                p.add(f"control.{key}", None, f"missing; expected {why}")
            control[key] = None
            continue
        if key in ("beta", "gamma") and isinstance(ctl[key], str):
            if ctl[key] == "auto":
                control[key] = "auto"
            else:
                p.add(f"control.{key}", ctl[key],
                      f"expected a number > 0 or \"auto\" (from the graph by (12))")
                control[key] = None
            continue
        v = real(p, f"control.{key}", ctl[key])
        if v is not None and v <= 0:
            p.add(f"control.{key}", ctl[key], f"expected {why}")
            v = None
        control[key] = v
    return control


def read_thresholds(p: Problems, thr: dict, present: bool) -> dict[str, float | None]:
    """[thresholds]: mu_e and mu_E, or a, tau, sigma, m1, m2 to derive them from (13), (14)."""
    th: dict[str, float | None] = {}
    for key in THRESHOLDS:
        th[key] = real(p, f"thresholds.{key}", thr[key]) if key in thr else None
    if th["mu_e"] is not None and not 0 < th["mu_e"] < 1:
        p.add("thresholds.mu_e", thr["mu_e"], "expected 0 < mu_e < 1 ((13), (39))")
    if th["mu_E"] is not None and th["mu_E"] <= 0:
        p.add("thresholds.mu_E", thr["mu_E"], "expected mu_E > 0 (14)")
    if th["a"] is not None and th["a"] <= 0:
        p.add("thresholds.a", thr["a"], "expected a > 0 (the a of (24), (30))")
    given_mu = [k for k in ("mu_e", "mu_E") if k in thr]
    if present:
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
    return th


def read_graph(p: Problems, g: dict, present: bool, default_seed: int | None = None
               ) -> Graph | None:
    """[graph]: explicit edges (1-based, optional weights, optional n) or a family with n; at
    most MAX_AGENTS nodes; connected (Assumption 1). ``default_seed`` (the scenario's
    initial.seed) seeds a drawn family of orchestrator.graph_families without graph.seed."""
    if not present:
        return None
    n = None
    if "n" in g:
        n = integer(p, "graph.n", g["n"], 1)
        if n is not None and n > MAX_AGENTS:
            p.add("graph.n", g["n"], f"expected at most {MAX_AGENTS} agents")
            return None
        if n == 1:
            p.add("graph.n", 1, ONE_AGENT)
            return None
    if "edges" in g and "family" in g:
        p.add("graph", g, "expected either graph.edges or graph.family, not both")
        return None
    if "edges" in g:
        graph = _graph_edges(p, g, n)
    elif "family" in g:
        graph = _graph_family(p, g, n, default_seed)
    else:
        p.add("graph", g, "expected graph.edges (with optional n) or graph.family with n")
        return None
    if graph is None:
        return None
    if not graph.is_connected():
        comps = graph.components()
        p.add("graph", g,
              f"is not connected (Assumption 1): {len(comps)} components "
              f"{'; '.join(str(c) for c in comps[:5])}")
        return None
    return graph


def _graph_edges(p: Problems, g: dict, n: int | None) -> Graph | None:
    for key in FAMILY_KEYS:
        if key in g:
            p.add(f"graph.{key}", g[key], "only with graph.family")
    edges = g["edges"]
    if not isinstance(edges, list):
        p.add("graph.edges", edges, "expected a list of [i, j] or [i, j, w]")
        return None
    # every bad edge, each with all that is wrong with it (graphs.edge_problems); nodes up to
    # graph.n, or up to MAX_AGENTS when n is left to the edges
    bad = graphs.edge_problems(n if n is not None else MAX_AGENTS,
                               [e if isinstance(e, list) else None for e in edges])
    for k, what in bad:
        p.add(f"graph.edges[{k}]", edges[k], what)
    if bad:
        return None
    if n is None:
        n = max((max(e[0], e[1]) for e in edges), default=None)
        if n is None:
            p.add("graph", g, "expected graph.n or at least one edge")
            return None
    try:
        return graphs.from_edges(n, [tuple(e) for e in edges])
    except GraphError as exc:
        p.add("graph.edges", edges, str(exc))
        return None


def _graph_family(p: Problems, g: dict, n: int | None, default_seed: int | None = None
                  ) -> Graph | None:
    fam = g["family"]
    if not isinstance(fam, str) or fam not in _FAMILY_PARAMS:
        p.add("graph.family", fam, f"expected one of {', '.join(graphs.FAMILIES)}")
        return None
    if n is None and fam == "grid" and "n" not in g:
        rows, cols = g.get("rows"), g.get("cols")
        if all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in (rows, cols)):
            n = rows * cols  # type: ignore[operator]
            if n > MAX_AGENTS:
                p.add("graph", g, f"has rows x cols = {n} agents; expected at most {MAX_AGENTS}")
                return None
        else:
            for key in ("rows", "cols"):
                if key not in g:
                    p.add(f"graph.{key}", None, "missing; expected an integer >= 1 for family \"grid\"")
                else:
                    integer(p, f"graph.{key}", g[key], 1)
            return None
    if n is None:
        if "n" not in g:
            p.add("graph.n", None, f"missing; expected the number of agents for family {toml_text(fam)}")
        return None
    params = {}
    for key in FAMILY_KEYS:
        if key in g:
            if key not in _FAMILY_PARAMS[fam]:
                p.add(f"graph.{key}", g[key], f"not a parameter of family {toml_text(fam)}")
            else:
                params[key] = g[key]
    if fam == "grid" and not {"rows", "cols"} <= set(params):
        p.add("graph", g, "expected graph.rows and graph.cols for family \"grid\"")
        return None
    if fam in graph_families.DRAWN and "seed" not in params:
        if default_seed is None:
            p.add("graph.seed", None, f"missing; expected a seed (an integer >= 0) for family "
                                      f"{toml_text(fam)}, here or as initial.seed")
            return None
        params["seed"] = default_seed
    if fam == "random_connected" and "seed" not in g:
        p.add("graph.seed", None, "missing; expected a seed for family \"random_connected\"")
        return None
    if fam == "ring_chords" and not params:
        p.add("graph", g, "expected graph.chords or graph.step for family \"ring_chords\"")
        return None
    try:
        return graphs.family(fam, n, **params)
    except GraphError as exc:
        # name the parameter the message is about (graphs' messages start with "step = ...")
        msg = str(exc)
        where = next((f"graph.{key}" for key in params if msg.startswith(f"{key} =")), None)
        if where is None and "chords" in params:
            where = "graph.chords"  # the chords are the only other input of the family
        p.add(where or "graph", params[where[6:]] if where else g, msg)
        return None


class Run(NamedTuple):
    """[run] as read: None where refused."""

    horizon: float | None
    rule: str | None
    monitor_period: float | None
    reading_14: str
    record_period: float | None


def read_run(p: Problems, t: dict) -> Run:
    """[run]: horizon, rule (or its former name strategy), periods at least one clock tick."""
    run = {**RUN_DEFAULTS, **t}
    horizon = real(p, "run.horizon", run["horizon"], positive=True)
    if horizon is not None and horizon > MAX_HORIZON:
        p.add("run.horizon", run["horizon"], f"expected a horizon <= {MAX_HORIZON:g} s")
        horizon = None
    rule = _rule_name(p, t)
    if horizon is not None and horizon < CLOCK_RESOLUTION:
        p.add("run.horizon", run["horizon"],
              f"expected a horizon >= {CLOCK_RESOLUTION:g} s {_CLOCK}")
        horizon = None
    monitor = real(p, "run.monitor_period", run["monitor_period"], positive=True)
    if monitor is not None and monitor < CLOCK_RESOLUTION:
        p.add("run.monitor_period", run["monitor_period"],
              f"expected a period >= {CLOCK_RESOLUTION:g} s {_CLOCK}")
        monitor = None
    if monitor is not None and horizon is not None and monitor >= horizon:
        p.add("run.monitor_period", run["monitor_period"],
              f"expected a period < the horizon ({horizon:g} s)")
    reading = run["reading_14"]
    if reading not in READINGS_14:
        p.add("run.reading_14", reading, f"expected one of {', '.join(map(toml_text, READINGS_14))}")
    record = real(p, "run.record_period", run["record_period"], positive=True)
    if record is not None and record < CLOCK_RESOLUTION:
        p.add("run.record_period", run["record_period"],
              f"expected a period >= {CLOCK_RESOLUTION:g} s {_CLOCK}")
        record = None
    return Run(horizon, rule, monitor, reading, record)


def _rule_name(p: Problems, t: dict) -> str | None:
    """run.rule (or run.strategy, not both): "both" or a rule :func:`agent.rules.get_rule`
    knows. A name it does not know yet may be a plugin's: the plugins of FORMATION_COSIM_RULES
    are loaded (:func:`agent.rules.load_plugins`) and the name looked up once more."""
    if "rule" in t and "strategy" in t:
        p.add("run.rule", {"rule": t["rule"], "strategy": t["strategy"]},
              "given together with run.strategy (the former name of run.rule); "
              "expected only one of them")
        return None
    key = "strategy" if "strategy" in t else "rule"
    name = t.get(key, RUN_DEFAULTS["rule"])
    if isinstance(name, str):
        if name == "both" or _registered(name):
            return name
        try:
            if agent_rules.load_plugins() and _registered(name):
                return name
        except RuleError as exc:  # a plugin that cannot be imported
            p.add(f"run.{key}", name, str(exc))
            return None
    p.add(f"run.{key}", name, "expected \"both\" or a registered triggering rule "
          f"({', '.join(map(toml_text, agent_rules.rule_names()))})")
    return None


def _registered(name: str) -> bool:
    try:
        agent_rules.get_rule(name)
    except RuleError:
        return False
    return True


def read_rule_params(p: Problems, t: dict,
                     rule: str | None) -> Mapping[str, bool | int | float | str]:
    """[rule]: flat scalar parameters (booleans, finite numbers, strings), checked by the rules
    of the run (:func:`agent.rules.param_problems`: names and values) when ``rule`` is valid.
    Returned read-only."""
    params: dict[str, bool | int | float | str] = {}
    for key, value in t.items():
        if not isinstance(value, (bool, int, float, str)):
            p.add(f"rule.{key}", value,
                  "expected a boolean, a number or a string (rule parameters are flat keys "
                  f"of [rule]); got {type(value).__name__}")
        elif is_number(value) and not is_finite(value):  # as every number of the file
            p.add(f"rule.{key}", value, "expected a finite number (not NaN or inf, |x| < 1.8e308)")
        else:
            params[key] = value
    if rule is not None:
        p.extend(agent_rules.param_problems(run_rules(rule), dict(params)))
    return types.MappingProxyType(params)


def read_formation(p: Problems, t: dict, present: bool, model: Model, N: int | None,
                   horizon: float | None, h_dot_known) -> Formation | None:
    """[formation]: see :func:`orchestrator.formation.formation_from_table`."""
    if present and "h" not in t:
        p.add("formation.h", None, "missing; expected one expression per state component")
    if "h" not in t:
        return None
    return formation_from_table(p, t, model.A, model.B, N, horizon, h_dot_known)


def read_initial(p: Problems, ini: dict, present: bool, N: int | None, n: int | None) -> tuple:
    """[initial]: seed (x0 drawn, see X0_LOW) or x (N x n), optional x_hat (default 0).
    Returns (seed, x0, xhat0)."""
    seed = None
    x0 = xhat0 = None
    if present and "seed" not in ini and "x" not in ini:
        p.add("initial", ini, "expected initial.seed or initial.x (N x n)")
    if "seed" in ini:
        seed = integer(p, "initial.seed", ini["seed"], 0)
    if N is not None and n is not None:
        drawn = None
        if seed is not None:
            drawn = initial_draw(seed, N, n)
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
    return seed, x0, xhat0


@functools.lru_cache(maxsize=64)
def initial_draw(seed: int, N: int, n: int) -> np.ndarray:
    """x(0) drawn from ``seed``: U(X0_LOW, X0_HIGH), one (N, n) draw of
    ``numpy.random.default_rng(seed)``; kept per (seed, N, n) and read-only (a sweep draws each
    seed's once per cell)."""
    x = np.random.default_rng(seed).uniform(X0_LOW, X0_HIGH, (N, n))
    x.setflags(write=False)
    return x


def _agents_matrix(p: Problems, name: str, value: object, N: int, n: int) -> np.ndarray | None:
    M = matrix(p, name, value)
    if M is None:
        return None
    if M.shape != (N, n):
        p.add(name, value,
              f"has shape {M.shape[0]} x {M.shape[1]}; expected {N} x {n} (agents x states)")
        return None
    return M
