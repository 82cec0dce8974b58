"""Triggering rules, registered by name: what an agent does at an event and how it picks the next.

A rule is one of two modes, and the orchestrator only knows the mode:

- ``scheduled``: at each of its events the agent samples p_i with one neighbour query and the rule
  returns the next instant (self-triggered control). The orchestrator grants agents at the
  instants they chose.
- ``monitored``: the orchestrator ticks a monitoring period; at every check each agent publishes
  its estimate to its neighbours and the rule decides from p_i(t) whether to resample
  (event-triggered control with continuous communication).
- ``predictive``: agents predict their neighbours from the model between pushes; the rule says
  what holds at an instant (`Rule.fires`: a push, a control event), whether to push right after
  a control event (``push_after_control``) and the next instant at which something will
  (`Rule.plan`), from what the agent holds (`agent.rules.predict`, `agent.rules.st_resilient`).

The paper's two schemes are the rules ``et`` (Theorem 1, `agent.rules.et`) and ``st`` (Theorem 3,
`agent.rules.st`); ``st-local`` (`agent.rules.st_local`) is T1 (56) with a local output-error
watch. A new rule is a class with ``name``, ``mode``, ``conditions``, optionally ``params``, and
`Rule.next_instant` or `Rule.check`, decorated with `register`; the transport, the orchestrator
and the recorder need no change. The agent calls `Rule.decide` / `Rule.verdict`, which check the
answer against what the rule declares.

Parameters: a rule declares them as `Param`s; the scenario's values are resolved once by the
orchestrator (`resolve_params`: defaults filled in, every value checked) into
``AgentConfig.rule_params``, and the rule reads them as ``self.rule_params[name]``. The scenario
loader reports bad keys and values with `param_problems`.

Names: `get_rule` is the one place a rule name is validated; it is a pure look-up. Rules defined
outside this package are plugins, imported by explicit `load_plugins` calls at the entry points
(the orchestrator at the start of a run, every agent process when it starts).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar, Union, final

import numpy as np

from ..config import AgentConfig
from ..errors import RuleError, shown
from .plugins import PLUGINS_ENV, load_plugins, pending_plugins  # noqa: F401  (load_plugins re-exported)

__all__ = [
    "PLUGINS_ENV", "RULES", "CheckContext", "Decision", "EventContext", "Param", "Rule", "RuleError",
    "Verdict", "get_rule", "load_plugins", "param_problems", "register", "resolve_params",
    "rule_names",
]


# ------------------------------------------------------------------ what a rule sees and answers
@dataclass(frozen=True)
class EventContext:
    """What a scheduled rule sees at an event of agent i at ``t_ns``, after sampling.

    ``neighbours``: (j, w_ij, p_j, eps_j) with p_j as j holds it (not yet clamped) and eps_j now.
    ``E``: agent i's own estimation error x - x_hat at t (its own signal; rules that monitor their
    own output error locally may use it, with ``cfg`` for A, G, C).
    Under a network (the event applies at ``t_ns`` what was asked at ``t_sample_ns``):
    ``ages_ns``, per neighbour in ``neighbours``' order, the age at ``t_ns`` of the reply used
    (-1: never heard from it); on ideal links ``t_sample_ns`` = -1 and ``ages_ns`` is empty.
    ``p_norm``, ``eps_norm``: ||p|| and ||eps|| as `agent.triggering.norm` gives them, when the
    agent has them already (its event record holds them); None: not given.
    """

    cfg: AgentConfig
    t_ns: int
    p: np.ndarray
    eps: np.ndarray
    E: np.ndarray
    neighbours: tuple[tuple[int, float, np.ndarray, np.ndarray], ...]
    t_sample_ns: int = -1
    ages_ns: tuple[int, ...] = ()
    p_norm: float | None = None
    eps_norm: float | None = None


@dataclass(frozen=True)
class Decision:
    """A scheduled rule's answer: the next instant is t + dt seconds, attributed to ``condition``."""

    dt: float
    condition: str
    details: dict = field(default_factory=dict)


@dataclass(frozen=True)
class CheckContext:
    """What a monitored rule sees at one check: p_i now and as held, eps_i now and at the event."""

    cfg: AgentConfig
    t_ns: int
    p_now: np.ndarray
    p_held: np.ndarray
    eps_now: np.ndarray
    eps_at_event: np.ndarray


@dataclass(frozen=True)
class Verdict:
    """A monitored rule's answer: the condition that fired (None: no event) and what it measured."""

    condition: str | None
    norm_e: float
    details: dict = field(default_factory=dict)


# ------------------------------------------------------------------ parameters
Scalar = Union[bool, int, float, str]

#: The kinds a parameter may have, and how `Param.expected` names them.
_KINDS: dict[type, str] = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _num(x: float) -> str:
    """A bound as the scenario would write it: 0, 3, 2e-06, 0.01."""
    x = float(x)
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


@dataclass(frozen=True)
class Param:
    """One parameter of a rule, set in the scenario and read by the rule as ``self.rule_params[name]``.

    ``kind`` is bool, int, float or str (a float parameter takes an integer too, as a float);
    ``lo`` / ``hi`` bound numbers (inclusive unless ``lo_open`` / ``hi_open``); ``choices`` lists
    the values of a str parameter; ``doc`` is one line (it goes into error messages).
    """

    name: str
    default: Scalar
    kind: type = float
    doc: str = ""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    #: A number parameter that also takes "auto:RULE": matched by the orchestrator to a
    #: reference run of rule RULE before the agents start (`orchestrator.matched`).
    auto: bool = False

    def __post_init__(self) -> None:
        what = f"Param {self.name!r}"
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise RuleError(f"{what}: expected a name that is an identifier")
        if self.kind not in _KINDS:
            raise RuleError(f"{what}: kind = {self.kind!r}; expected bool, int, float or str")
        if not isinstance(self.doc, str) or "\n" in self.doc:
            raise RuleError(f"{what}: doc = {self.doc!r}; expected one line")
        for b in (self.lo, self.hi):
            if b is not None and (self.kind not in (int, float) or isinstance(b, bool)
                                  or not isinstance(b, (int, float)) or math.isnan(b)):
                raise RuleError(f"{what}: bound {shown(b)}; expected numbers, on an int or float parameter")
        object.__setattr__(self, "choices", tuple(self.choices))
        if self.choices and (self.kind is not str or not all(isinstance(c, str) for c in self.choices)):
            raise RuleError(f"{what}: choices = {shown(self.choices)}; expected strings, on a str parameter")
        if not self.accepts(self.default):
            raise RuleError(f"{what}: default = {shown(self.default)}; expected {self.expected()}")
        object.__setattr__(self, "default", self.coerce(self.default))

    def expected(self) -> str:
        """What a value must be, e.g. "a number > 0", "an integer in [1, 64]", "one of 'a', 'b'"."""
        if self.choices:
            return "one of " + ", ".join(map(repr, self.choices))
        text = _KINDS[self.kind]
        if self.auto:
            return self._bounds(text) + ', or "auto:RULE" (RULE: a registered rule)'
        return self._bounds(text)

    def _bounds(self, text: str) -> str:
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            return (f"{text} in {'(' if self.lo_open else '['}{_num(lo)}, "
                    f"{_num(hi)}{')' if self.hi_open else ']'}")
        if lo is not None:
            return f"{text} {'>' if self.lo_open else '>='} {_num(lo)}"
        if hi is not None:
            return f"{text} {'<' if self.hi_open else '<='} {_num(hi)}"
        return "a finite number" if self.kind is float else text

    def accepts(self, value: object) -> bool:
        """Whether ``value`` is a valid value of this parameter (before `coerce`)."""
        if self.kind is bool:
            return isinstance(value, bool)
        if self.kind is str:
            return isinstance(value, str) and (not self.choices or value in self.choices)
        if self.auto and isinstance(value, str):
            return auto_reference(value) is not None
        if isinstance(value, bool) or not isinstance(value, (int, float) if self.kind is float else int):
            return False
        if not math.isfinite(value):
            return False
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        if self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi):
            return False
        return True

    def coerce(self, value: Scalar) -> Scalar:
        """An accepted value in this parameter's kind (an integer given to a float parameter: float)."""
        if isinstance(value, str):   # "auto:RULE", resolved by the orchestrator
            return value
        return float(value) if self.kind is float else value


def auto_reference(value: object) -> str | None:
    """The rule RULE of a parameter value "auto:RULE" when RULE is registered, else None."""
    if not isinstance(value, str) or not value.startswith("auto:"):
        return None
    ref = value[len("auto:"):].strip()
    return ref if ref in _RULES else None


# ------------------------------------------------------------------ the rule interface
class Rule:
    """Base of triggering rules. Subclasses set the class attributes and one method.

    ``next_instant`` (scheduled) or ``check`` (monitored) is what a rule implements; the agent
    calls the final wrappers `decide` / `verdict`, which refuse an answer outside the declaration.
    """

    name: ClassVar[str]
    mode: ClassVar[str]                 # "scheduled" | "monitored" | "predictive"
    conditions: ClassVar[tuple[str, ...]]
    params: ClassVar[tuple[Param, ...]] = ()

    def __init__(self, cfg: AgentConfig) -> None:
        self.cfg = cfg
        #: This rule's parameters from ``cfg.rule_params``, checked, defaults filled in.
        self.rule_params: dict[str, Scalar] = _resolve(type(self), cfg.rule_params)

    def next_instant(self, ctx: EventContext) -> Decision:  # scheduled rules
        raise NotImplementedError

    def check(self, ctx: CheckContext) -> Verdict:  # monitored rules
        raise NotImplementedError

    def plan(self, t_ns: int, state):  # predictive rules: (next instant, what fires then)
        raise NotImplementedError

    def neighbour_z(self, j: int, s_ns: int, t_ns: int, z_s: np.ndarray, p_j: np.ndarray,
                    eps_j: np.ndarray, t_sample_ns: int = -1) -> np.ndarray | None:
        """Scheduled rules under a network: the z_j = x_hat_j - h_j that agent i uses at ``t_ns``
        in its event asked at ``t_sample_ns``, from neighbour j's reply answered at ``s_ns``
        (``z_s``, ``p_j``, ``eps_j``: z_j, the p_j it held and eps_j then), or None to leave j
        out of p_i. Default: ``z_s`` itself, the value as answered (held)."""
        return z_s

    @classmethod
    def network_timing(cls, params: Mapping[str, Scalar], timeout_ns: int, retries: int,
                       round_trip_ns: int) -> tuple[int, int]:
        """Scheduled rules under a network: (reply timeout in ns, re-sends) of the orchestrator's
        protocol, from the rule's resolved ``params``, the network's ``timeout_ns`` and
        ``retries`` and the nominal round trip of the slowest link. Default: the network's."""
        return timeout_ns, retries

    @final
    def decide(self, ctx: EventContext) -> Decision:
        """`next_instant`, checked: a `Decision` with a declared condition and a dt in seconds
        >= 0 (0: the 1 ns minimum step; inf: no event needed before the horizon)."""
        d = self.next_instant(ctx)
        if not isinstance(d, Decision):
            raise RuleError(f"rule {self.name!r}: next_instant returned {type(d).__name__}; "
                            f"expected a Decision")
        self._declared(d.condition)
        dt = d.dt
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not dt >= 0:
            raise RuleError(f"rule {self.name!r}: next_instant returned dt = {shown(dt)} (condition "
                            f"{shown(d.condition)}); expected a number of seconds >= 0")
        return d

    @final
    def verdict(self, ctx: CheckContext) -> Verdict:
        """`check`, checked: a `Verdict` whose condition is None or a declared one."""
        v = self.check(ctx)
        if not isinstance(v, Verdict):
            raise RuleError(f"rule {self.name!r}: check returned {type(v).__name__}; expected a Verdict")
        if v.condition is not None:
            self._declared(v.condition)
        return v

    def _declared(self, condition: object) -> None:
        if not isinstance(condition, str) or condition not in self.conditions:
            raise RuleError(f"rule {self.name!r} returned condition {condition!r}, which it does not "
                            f"declare; its conditions: {', '.join(map(repr, self.conditions))}")


# ------------------------------------------------------------------ the registry
#: The modes, and the method a rule of each mode implements.
MODES = {"scheduled": "next_instant", "monitored": "check", "predictive": "plan"}

_RULES: dict[str, type[Rule]] = {}

#: name -> rule class, read-only: `register` adds to it (prefer `get_rule` and `rule_names`).
RULES: Mapping[str, type[Rule]] = MappingProxyType(_RULES)


def register(cls: type[Rule]) -> type[Rule]:
    """Class decorator: make a rule available by its ``name`` (the scenario's and the CLI's rule)."""
    what = f"rule {getattr(cls, '__name__', cls)!r}"
    if not isinstance(cls, type) or not issubclass(cls, Rule):
        raise RuleError(f"{what}: expected a subclass of agent.rules.Rule")
    mode = getattr(cls, "mode", None)
    if mode not in MODES:
        raise RuleError(f"rule {cls.__name__}.mode = {mode!r}; expected 'scheduled', 'monitored' "
                        f"or 'predictive'")
    name, conditions = getattr(cls, "name", None), getattr(cls, "conditions", None)
    if not isinstance(name, str) or not name or not isinstance(conditions, tuple) or not conditions \
            or not all(isinstance(c, str) and c for c in conditions) or len(set(conditions)) < len(conditions):
        raise RuleError(f"{what}: expected a class attribute name (a non-empty str) and conditions "
                        f"(a tuple of distinct non-empty condition names); got name = {name!r}, "
                        f"conditions = {conditions!r}")
    params = cls.params
    if not isinstance(params, tuple) or not all(isinstance(p, Param) for p in params) \
            or len({p.name for p in params}) < len(params):
        raise RuleError(f"rule {name!r}: params = {shown(params)}; expected a tuple of Params with distinct names")
    if cls.decide is not Rule.decide or cls.verdict is not Rule.verdict:
        raise RuleError(f"rule {name!r} overrides decide or verdict; implement next_instant or check")
    method = MODES[mode]
    if getattr(cls, method) is getattr(Rule, method):
        raise RuleError(f"rule {name!r}: a {mode} rule implements {method}")
    old = _RULES.get(name)
    if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        raise RuleError(f"rule {name!r} of {cls.__module__}.{cls.__qualname__}: that name is "
                        f"already registered by {old.__module__}.{old.__qualname__}")
    _RULES[name] = cls
    return cls


def rule_names() -> list[str]:
    """The registered rule names, sorted (the built-in ones and the plugins loaded so far)."""
    return sorted(_RULES)


def get_rule(name: str) -> type[Rule]:
    """The rule class registered as ``name``; `RuleError` (naming the registered ones) if none is.

    A pure look-up: it imports nothing. Plugins are imported by `load_plugins`, which the entry
    points call.
    """
    cls = _RULES.get(name) if isinstance(name, str) else None
    if cls is not None:
        return cls
    pending = pending_plugins()
    hint = (f"; ${PLUGINS_ENV} names {', '.join(pending)}, not loaded yet (load_plugins())"
            if pending else "")
    raise RuleError(f"unknown triggering rule {name!r}; expected one of {', '.join(rule_names())} "
                    f"(a rule defined elsewhere: name its module in ${PLUGINS_ENV}){hint}")


# ------------------------------------------------------------------ parameter resolution
def _resolve(cls: type[Rule], given: Mapping | None, strict: bool = True) -> dict[str, Scalar]:
    if given is None:
        given = {}
    if not isinstance(given, Mapping):
        raise RuleError(f"rule {cls.name!r}: parameters {shown(given)}; expected a map of name -> value")
    declared = {p.name: p for p in cls.params}
    problems = []
    for key, value in given.items():
        p = declared.get(key)
        if p is None:
            if strict:
                problems.append(f"{key} = {shown(value)}: not a parameter of rule {cls.name!r} "
                                f"(its parameters: {', '.join(declared) or 'none'})")
        elif not p.accepts(value):
            problems.append(f"{key} = {shown(value)}: expected {p.expected()} ({p.doc})")
    if problems:
        raise RuleError(f"rule {cls.name!r}: " + "; ".join(problems))
    return {p.name: p.coerce(given[p.name]) if p.name in given else p.default for p in cls.params}


def resolve_params(rule_name: str, given: Mapping | None, *, strict: bool = True) -> dict[str, Scalar]:
    """The parameters of rule ``rule_name`` from ``given`` (the scenario's values): every
    declared one, in declaration order, its default where ``given`` has none; every value checked.

    Raises `RuleError` for an unknown rule, a bad value or (``strict``) a key the rule does not
    declare. ``strict=False`` leaves such keys out: for one table shared by the rules of a run
    (``both``, a sweep), which `param_problems` has checked as a whole.
    """
    return _resolve(get_rule(rule_name), given, strict)


def param_problems(rule_names: Iterable[str], given: Mapping | None,
                   prefix: str = "rule") -> list[tuple[str, object, str]]:
    """Every problem of the parameter table ``given`` for a run of the rules ``rule_names``, as
    (field, value, expected) for a scenario error, e.g. ``("rule.scan_step", -1.0, "a number > 0
    (rule st-local: ...)")``. A key must be declared by at least one of the rules; its value must
    be valid for each rule that declares it. Names not registered are skipped (`get_rule` is what
    reports them).
    """
    classes = [_RULES[n] for n in dict.fromkeys(rule_names) if isinstance(n, str) and n in _RULES]
    if given is None:
        return []
    if not isinstance(given, Mapping):
        return [(prefix, given, "a table of rule parameters (name = value)")]
    out: list[tuple[str, object, str]] = []
    for key, value in given.items():
        where = f"{prefix}.{key}"
        owners = [(c, p) for c in classes for p in c.params if p.name == key]
        if not owners:
            who = " or ".join(c.name for c in classes) or "(none)"
            names = sorted({p.name for c in classes for p in c.params})
            whose = "its" if len(classes) == 1 else "their"
            out.append((where, value, f"unknown key: not a parameter of rule {who} ({whose} "
                                      f"parameters: {', '.join(names) or 'none'})"))
            continue
        seen: set[str] = set()
        for c, p in owners:
            if not p.accepts(value):
                text = f"{p.expected()} (rule {c.name}: {p.doc})"
                if text not in seen:
                    seen.add(text)
                    out.append((where, value, text))
    return out


# The built-in rules register themselves (after everything above, which they import).
from . import et, et_dynamic, periodic, predict, st, st_local, st_requery, st_resilient  # noqa: E402,F401
