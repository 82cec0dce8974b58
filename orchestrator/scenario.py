"""Scenarios: a TOML file, validated all at once, into a frozen :class:`Scenario`.

The file layout is that of ``orchestrator/scenarios/paper.toml`` (the paper's Section 4 example,
the default). :func:`load_scenario` collects every problem it finds and raises them together as
one :class:`~orchestrator.errors.ScenarioError`, each naming its field as a dotted path
(``model.B``, ``graph.edges[3]``, ``formation.h[1]``; list indices are 0-based as in the file),
the value, and what was expected. The layout of the file (sections, keys) is checked first
(:mod:`orchestrator.scenario_layout`); each table is then read by its own function of
:mod:`orchestrator.scenario_tables`, all adding their problems to one collector
(:class:`orchestrator.validate.Problems`); the costly ones are read once per content
(:mod:`orchestrator.scenario_memo`). TOML output is :mod:`orchestrator.scenario_toml`. The linear-system tests are
in :mod:`orchestrator.lti`, the formation and condition (15) in :mod:`orchestrator.formation`.

What is refused (a run cannot be meaningful without it): malformed or non-finite numbers,
wrong shapes, unknown keys, C not of full row rank, Assumption 2 ((A, B) stabilisable, (C, A)
observable), A - GC not Hurwitz, a disconnected graph (Assumption 1), an infeasible formation
(condition (15), Remark 4), alpha, kappa, beta, gamma <= 0 (beta, gamma > 0 are needed to solve
(32) at all), mu_e not in (0, 1), mu_E <= 0, a <= 0, more than MAX_AGENTS agents, bad run
settings (a horizon or period below the 1 ns of the virtual clock, a horizon above MAX_HORIZON),
an unknown triggering rule (``run.rule``; ``run.strategy``, its former name, is still read, but
not both), and rule parameters (the optional ``[rule]`` table of flat scalar keys) that are not
scalars or that the rules of the run refuse (``agent.rules.param_problems``). Numbers too large
for the float range (a TOML integer can be) are refused as non-finite.

What is *not* refused (the design report lists it as held / violated, see
:mod:`orchestrator.design`): beta < 2 lambda_2, gamma >= lambda_N, the range (30) of a, M1 < 0,
the ranges of m1 and m2, m1 + m2 = 1, 0 < tau, sigma < 0.5.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from orchestrator.data_copy import copy_data
from orchestrator.errors import ScenarioError
from orchestrator.formation import Formation, derive_h_dot, to_sympy
from orchestrator.gains import AUTO, auto_beta, auto_gamma
from orchestrator.graphs import Graph
from orchestrator.lti import place_observer
from orchestrator.network import NetworkSpec, read_network
from orchestrator.scenario_layout import header, tables
from orchestrator.scenario_memo import kept_formation, kept_graph, kept_model, kept_observer
from orchestrator.scenario_tables import (
    BOTH, CLOCK_RESOLUTION, MAX_AGENTS, MAX_HORIZON, READINGS_14, RUN_ALIASES, RUN_DEFAULTS, X0_HIGH,
    X0_LOW, read_control, read_initial, read_rule_params, read_run, read_thresholds, run_rules,
)
from orchestrator.scenario_toml import to_toml as _to_toml
from orchestrator.validate import Problems, readonly

__all__ = [
    "Formation",
    "Scenario",
    "RUN_DEFAULTS",
    "READINGS_14",
    "builtin_scenarios",
    "load_scenario",
    "run_rules",
    "scenario_from_dict",
    # limits, defined in orchestrator.scenario_tables
    "BOTH", "CLOCK_RESOLUTION", "MAX_AGENTS", "MAX_HORIZON", "RUN_ALIASES", "X0_HIGH", "X0_LOW",
    # defined in orchestrator.formation / orchestrator.lti, importable from here as before
    "derive_h_dot",
    "to_sympy",
    "place_observer",
]


# ---- the scenario -------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class Scenario:
    """A validated scenario. Arrays are float64 and read-only. Build with :func:`load_scenario`.

    ``rule``: a registered triggering rule or "both" (et, then st); ``rule_params``: the [rule]
    table, a read-only mapping of flat scalar values (empty when the file has none).
    """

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
    rule: str
    rule_params: Mapping[str, bool | int | float | str]
    monitor_period: float
    reading_14: str
    record_period: float
    network: NetworkSpec | None = None
    #: [formation] planar: the two state components (1-based) that are coordinates in a plane,
    #: for the formation_shape figure (None: the file does not say)
    planar: tuple[int, int] | None = None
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

    @property
    def auto_gains(self) -> tuple[str, ...]:
        """The gains of [control] chosen from the graph (``"beta"``, ``"gamma"``: the file says
        "auto"; orchestrator.gains)."""
        ctl = self._raw.get("control")
        return tuple(k for k in ("beta", "gamma")
                     if isinstance(ctl, dict) and ctl.get(k) == AUTO)

    @property
    def rules(self) -> list[str]:
        """The rules this scenario runs (:func:`run_rules` of ``rule``)."""
        return run_rules(self.rule)

    def with_overrides(
        self,
        seed: int | None = None,
        horizon: float | None = None,
        rule: str | None = None,
        monitor_period: float | None = None,
        reading_14: str | None = None,
        record_period: float | None = None,
    ) -> "Scenario":
        """A copy with run settings (or the seed) replaced, validated again (the rule
        parameters too, against the new rule). A new seed redraws x0 (an explicit
        ``initial.x`` is then dropped)."""
        raw = _apply_overrides(
            self._raw,
            dict(seed=seed, horizon=horizon, rule=rule, monitor_period=monitor_period,
                 reading_14=reading_14, record_period=record_period),
        )
        return _build(raw, self.source, self.name, h_dot_known=self.formation.h_dot
                      if raw.get("formation") == self._raw.get("formation") else None)

    def with_network(self, table: dict | None) -> "Scenario":
        """A copy whose ``[network]`` table is ``table`` (None: no network), validated again."""
        raw = copy_data(self._raw)
        raw.pop("network", None)
        if table is not None:
            raw["network"] = copy_data(table)
        return _build(raw, self.source, self.name, h_dot_known=self.formation.h_dot)

    def to_dict(self) -> dict:
        """The resolved scenario as JSON-able data, in the TOML layout (load_scenario of its
        TOML, or :func:`scenario_from_dict`, gives the same scenario back). The [rule] table
        is there only when it is not empty."""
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
        if self.planar is not None:
            formation["planar"] = list(self.planar)
        initial: dict[str, Any] = {}
        if self.seed is not None:
            initial["seed"] = self.seed
        initial["x"] = self.x0.tolist()
        initial["x_hat"] = self.xhat0.tolist()
        out = {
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
                "rule": self.rule,
                "monitor_period": self.monitor_period,
                "reading_14": self.reading_14,
                "record_period": self.record_period,
            },
        }
        if self.rule_params:
            out["rule"] = dict(self.rule_params)
        if self.network is not None:
            out["network"] = self.network.to_dict()
        return out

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

    Every table is checked at once: all the problems found are reported together.

    Parameters
    ----------
    source : str or path, optional
        None or ``"paper"`` for the built-in paper scenario, another built-in's name
        (:func:`builtin_scenarios`: ``ring32``, ``ring64``, ``ring128``, ``ws256``,
        ``regular256``, ``regular1000``), or the path of a TOML
        file (docs/scenario.md).
    **overrides
        As :meth:`Scenario.with_overrides`: ``seed``, ``horizon``, ``rule``,
        ``monitor_period``, ``reading_14``, ``record_period``, applied before validation (None:
        the file's value). A seed redraws x0, dropping an explicit ``[initial] x``.

    Returns
    -------
    Scenario
        The validated scenario, frozen (arrays read-only); derive others with
        :meth:`Scenario.with_overrides` and :meth:`Scenario.with_network`.

    Raises
    ------
    ScenarioError
        ``source`` is neither a built-in nor a readable file, is not valid TOML, or holds
        invalid values; ``problems`` lists each as ``(field, value, expected)``, e.g.
        ``run.horizon = -1: expected a number > 0``.
    TypeError
        An unknown override.

    Examples
    --------
    >>> from orchestrator.scenario import load_scenario
    >>> sc = load_scenario("paper", horizon=0.5)
    >>> sc.name, sc.n_agents, sc.horizon, sc.rule, sc.x0.shape
    ('paper', 8, 0.5, 'both', (8, 3))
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
    return _build(copy_data(data), source, str(data.get("name", source)))


_OVERRIDE_KEYS = ("seed",) + tuple(RUN_DEFAULTS)


def _apply_overrides(raw: dict, overrides: dict) -> dict:
    unknown = set(overrides) - set(_OVERRIDE_KEYS)
    if unknown:
        raise TypeError(
            f"unknown override(s) {sorted(unknown)}; expected some of {list(_OVERRIDE_KEYS)}"
        )
    raw = copy_data(raw)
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
            for old, new in RUN_ALIASES.items():
                if new == key:
                    run.pop(old, None)  # the override replaces the value under its former name
            run[key] = value
    return raw


def _build(raw: dict, source: str, default_name: str, h_dot_known=None) -> Scenario:
    p = Problems()
    if not isinstance(raw, dict):
        raise ScenarioError([("scenario", raw, "expected a table")], source)
    t = tables(p, raw)
    name, description = header(p, raw, default_name)
    model = kept_model(p, t["model"], "model" in raw)
    G, poles = kept_observer(p, t["observer"], "observer" in raw, model)
    control = read_control(p, t["control"], "control" in raw)
    th = read_thresholds(p, t["thresholds"], "thresholds" in raw)
    seed0 = t["initial"].get("seed")
    graph = kept_graph(p, t["graph"], "graph" in raw,
                       seed0 if isinstance(seed0, int) and not isinstance(seed0, bool)
                       and seed0 >= 0 else None)
    _auto_gains(p, control, graph)
    N = graph.n if graph is not None else None
    run = read_run(p, t["run"])
    rule_params = read_rule_params(p, t["rule"], run.rule)
    formation = kept_formation(p, t["formation"], "formation" in raw, model, N, run.horizon,
                               h_dot_known)
    seed, x0, xhat0 = read_initial(p, t["initial"], "initial" in raw, N, model.n)
    network = read_network(p, raw.get("network"), seed, N)
    planar = read_planar(p, t["formation"], model.n)

    if p:
        raise ScenarioError(p.items, source)
    A, B, C = model.A, model.B, model.C
    assert A is not None and B is not None and C is not None and G is not None
    assert graph is not None and formation is not None and x0 is not None and xhat0 is not None
    assert run.horizon is not None and run.rule is not None

    clean = copy_data(raw)
    return Scenario(
        name=name, description=description, source=source,
        A=readonly(A), B=readonly(B), C=readonly(C), G=readonly(G),
        observer_poles=poles,
        alpha=control["alpha"], beta=control["beta"], gamma=control["gamma"],
        kappa=control["kappa"],
        mu_e=th["mu_e"], mu_E=th["mu_E"], a=th["a"], tau=th["tau"], sigma=th["sigma"],
        m1=th["m1"], m2=th["m2"],
        graph=graph, formation=formation, x0=readonly(x0), xhat0=readonly(xhat0), seed=seed,
        horizon=run.horizon, rule=run.rule, rule_params=rule_params,
        monitor_period=run.monitor_period, reading_14=run.reading_14,
        record_period=run.record_period, network=network, planar=planar, _raw=clean,
    )


def _auto_gains(p: Problems, control: dict, graph: Graph | None) -> None:
    """control.beta / control.gamma = "auto": their values from the graph's lambda_2 and
    lambda_N (orchestrator.gains), in place; None (and no problem) when the graph is bad."""
    for key, lam, pick, name in (("beta", "lambda_2", auto_beta, "2 lambda_2"),
                                 ("gamma", "lambda_N", auto_gamma, "lambda_N")):
        if control.get(key) != AUTO:
            continue
        control[key] = None
        if graph is None:
            continue
        value = pick(getattr(graph, lam))
        if value > 0:
            control[key] = value
        else:
            p.add(f"control.{key}", AUTO,
                  f"the graph has {lam} = 0 ({graph.n} agent), so {name} gives no {key} > 0; "
                  f"expected a number > 0")


def read_planar(p: Problems, t: dict, n: int | None) -> tuple[int, int] | None:
    """[formation] planar: two distinct state components, 1-based (e.g. ``[1, 2]``), or None."""
    if "planar" not in t:
        return None
    v = t["planar"]
    top = f"1..{n}" if n is not None else "1..n"
    if (not isinstance(v, list) or len(v) != 2 or any(type(k) is not int for k in v)
            or v[0] == v[1] or (n is not None and not all(1 <= k <= n for k in v))):
        p.add("formation.planar", v, f"expected two different state components in {top}, e.g. [1, 2]")
        return None
    return (v[0], v[1])
