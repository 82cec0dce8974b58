"""The tables of a scenario file, one function each: what
:func:`orchestrator.scenario.load_scenario` validates, and the limits it validates against.

Each ``read_<table>(p, table, ...)`` takes the table as parsed from TOML (an empty dict when it is
absent or not a table) and what it needs of the tables read before it, returns its part (None
where it cannot), and adds every problem it finds to the shared collector ``p``
(:class:`orchestrator.validate.Problems`), so that all problems of a file are reported at once.
The tables are read in this order: [model], [observer], [control], [thresholds], [graph], [run],
[rule], [formation], [initial] (the layout of the file, its sections and keys, name and
description, is checked first by :mod:`orchestrator.scenario_layout`). The [graph] table is read
in :mod:`orchestrator.scenario_graph_table`, [run] and [rule] in
:mod:`orchestrator.scenario_run_table`, the limits are :mod:`orchestrator.scenario_limits`; all
are importable from here.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from orchestrator.formation import Formation, formation_from_table
from orchestrator.lti import (
    fmt_complex, obsv, place_observer, places_poles, rank, uncontrollable_modes,
    unobservable_modes,
)
# the limits, and the [graph], [run] and [rule] tables: defined there, importable from here
from orchestrator.scenario_graph_table import FAMILY_KEYS, read_graph
from orchestrator.scenario_limits import (
    BOTH, CLOCK_RESOLUTION, MAX_AGENTS, MAX_HORIZON, ONE_AGENT, READINGS_14, RUN_ALIASES,
    RUN_DEFAULTS, THRESHOLDS, X0_HIGH, X0_LOW, run_rules,
)
from orchestrator.scenario_run_table import Run, read_rule_params, read_run
from orchestrator.validate import Problems, cols, integer, matrix, poles as valid_poles, real, rows

__all__ = [
    "BOTH", "CLOCK_RESOLUTION", "FAMILY_KEYS", "MAX_AGENTS", "MAX_HORIZON", "ONE_AGENT",
    "READINGS_14", "RUN_ALIASES", "RUN_DEFAULTS", "THRESHOLDS", "X0_HIGH", "X0_LOW", "Model", "Run",
    "initial_draw", "read_control", "read_formation", "read_graph", "read_initial", "read_model",
    "read_observer", "read_rule_params", "read_run", "read_thresholds", "run_rules",
]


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
