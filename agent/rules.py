"""Triggering rules, registered by name: what an agent does at an event and how it picks the next.

A rule is one of two modes, and the orchestrator only knows the mode:

- ``scheduled``: at each of its events the agent samples p_i with one neighbour query and the rule
  returns the next instant (self-triggered control). The orchestrator grants agents at the
  instants they chose.
- ``monitored``: the orchestrator ticks a monitoring period; at every check each agent publishes
  its estimate to its neighbours and the rule decides from p_i(t) whether to resample
  (event-triggered control with continuous communication).

The paper's two schemes are the rules ``et`` (Theorem 1) and ``st`` (Theorem 3). A new rule is a
class with ``name``, ``mode``, ``conditions`` and `next_instant` or `check`, decorated with
`register`; the transport, the orchestrator and the recorder need no change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, ClassVar

import numpy as np

from . import triggering as trg
from .config import AgentConfig
from .errors import AgentError
from .rules_local import COND_14L, crossing_for, local_threshold


@dataclass(frozen=True)
class EventContext:
    """What a scheduled rule sees at an event of agent i at ``t_ns``, after sampling.

    ``neighbours``: (j, w_ij, p_j, eps_j) with p_j as j holds it (not yet clamped) and eps_j now.
    ``E``: agent i's own estimation error x - x_hat at t (its own signal; rules that monitor their
    own output error locally may use it, with ``cfg`` for A, G, C).
    """

    cfg: AgentConfig
    t_ns: int
    p: np.ndarray
    eps: np.ndarray
    E: np.ndarray
    neighbours: tuple[tuple[int, float, np.ndarray, np.ndarray], ...]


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


class Rule:
    """Base of triggering rules. Subclasses set the class attributes and one method."""

    name: ClassVar[str]
    mode: ClassVar[str]                 # "scheduled" | "monitored"
    conditions: ClassVar[tuple[str, ...]]

    def __init__(self, cfg: AgentConfig) -> None:
        self.cfg = cfg

    def next_instant(self, ctx: EventContext) -> Decision:  # scheduled rules
        raise NotImplementedError

    def check(self, ctx: CheckContext) -> Verdict:  # monitored rules
        raise NotImplementedError


#: Environment variable naming plugin modules that define rules: comma-separated dotted module
#: names (``mypkg.my_rules``) or paths of ``.py`` files. They are imported the first time a rule
#: name is not found, in every process that looks one up (the orchestrator and each agent process,
#: which inherit the orchestrator's environment), so a rule defined outside `agent` reaches the
#: agents over Zenoh too.
PLUGINS_ENV = "FORMATION_COSIM_RULES"

_loaded_plugins: set[str] = set()


def load_plugins(spec: str | None = None) -> list[str]:
    """Import the plugin modules named by ``spec`` (default: ``$FORMATION_COSIM_RULES``) that are
    not imported yet; returns the newly imported ones. Their ``@register`` adds their rules."""
    import importlib
    import importlib.util
    import os
    import sys

    spec = os.environ.get(PLUGINS_ENV, "") if spec is None else spec
    done = []
    for item in (s.strip() for s in spec.split(",")):
        if not item or item in _loaded_plugins:
            continue
        _loaded_plugins.add(item)
        try:
            if item.endswith(".py") or os.sep in item:
                path = os.path.abspath(item)
                mod_name = "formation_cosim_rules_" + os.path.splitext(os.path.basename(path))[0]
                mod_spec = importlib.util.spec_from_file_location(mod_name, path)
                if mod_spec is None or mod_spec.loader is None:
                    raise ImportError(f"not a Python file: {path}")
                module = importlib.util.module_from_spec(mod_spec)
                sys.modules[mod_name] = module
                mod_spec.loader.exec_module(module)
            else:
                importlib.import_module(item)
        except Exception as exc:
            _loaded_plugins.discard(item)
            raise AgentError(f"{PLUGINS_ENV}: cannot import rule plugin {item!r}: "
                             f"{type(exc).__name__}: {exc}") from None
        done.append(item)
    return done


class _Registry(dict):
    """name -> rule class; a name not found loads the plugins of ``$FORMATION_COSIM_RULES`` once."""

    def __contains__(self, name: object) -> bool:
        if not dict.__contains__(self, name):
            load_plugins()
        return dict.__contains__(self, name)


RULES: dict[str, type[Rule]] = _Registry()


def register(cls: type[Rule]) -> type[Rule]:
    """Class decorator: make a rule available by its ``name`` (scenario ``strategy`` / ``--strategy``)."""
    if cls.mode not in ("scheduled", "monitored"):
        raise AgentError(f"rule {cls.__name__}.mode = {cls.mode!r}; expected 'scheduled' or 'monitored'")
    if not getattr(cls, "name", None) or not isinstance(getattr(cls, "conditions", None), tuple):
        raise AgentError(f"rule {cls.__name__}: expected a class attribute name (str) and "
                         f"conditions (a tuple of condition names)")
    RULES[cls.name] = cls
    return cls


def get_rule(name: str) -> type[Rule]:
    """The rule class registered as ``name`` (loading the plugins of ``$FORMATION_COSIM_RULES`` if
    it is not registered yet)."""
    if name in RULES:
        return RULES[name]
    raise AgentError(f"unknown triggering rule {name!r}; expected one of {sorted(RULES)} "
                     f"(rules defined elsewhere: name their module in ${PLUGINS_ENV})")


@register
class EventTriggered(Rule):
    """The paper's event-triggered baseline: (13) or (14) checked at every monitoring check."""

    name = "et"
    mode = "monitored"
    conditions = (trg.COND_13, trg.COND_14)

    def check(self, ctx: CheckContext) -> Verdict:
        v = trg.et_check(ctx.p_now, ctx.p_held, ctx.eps_now, ctx.eps_at_event,
                         self.cfg.mu_e, self.cfg.mu_E, self.cfg.reading_14)
        return Verdict(v.condition, v.norm_e, {"eps_watched": v.norm_eps_watched})


def _phi1_T1(cfg: AgentConfig, norms: trg.StNorms, ctx: EventContext) -> tuple[float, float, float]:
    """(Phi_1 (49) with clamp (50), ||p_i||, T1 (56)) at an event: what both self-triggered rules use."""
    phi1 = trg.phi_1(ctx.p, ctx.eps, ((w, p_j, e_j) for _, w, p_j, e_j in ctx.neighbours),
                     cfg.kappa, norms)
    n_p = trg.norm(ctx.p)
    return phi1, n_p, trg.st_T1(n_p, phi1, cfg.mu_e, cfg.norm_A)


@register
class SelfTriggered(Rule):
    """The paper's self-triggered rule (49): t_{k+1} = t_k + min(T1 (56), T2 (59)), clamp (50)."""

    name = "st"
    mode = "scheduled"
    conditions = (trg.COND_55, trg.COND_58)

    def __init__(self, cfg: AgentConfig) -> None:
        super().__init__(cfg)
        self.norms = trg.StNorms(cfg.norm_A, cfg.norm_AGC, cfg.norm_aBBP, cfg.norm_G)

    def next_instant(self, ctx: EventContext) -> Decision:
        cfg = self.cfg
        phi1, n_p, T1 = _phi1_T1(cfg, self.norms, ctx)
        T2 = trg.st_T2(n_p, trg.norm(ctx.eps), cfg.mu_e, cfg.mu_E, cfg.norm_AGC)
        s = trg.st_schedule(T1, T2)
        return Decision(s.dt, s.condition, {"T1": T1, "T2": T2, "phi1": phi1})


RuleFactory = Callable[[AgentConfig], Rule]


@register
class SelfTriggeredLocal(Rule):
    """Self-triggered T1 (56) with clamp (50); instead of T2 (59), the first crossing of the local
    watch ||eps_i(t) - eps_i(t_k)|| >= mu_E ||p_i(t_k)|| / (1 + mu_e) ("14L"), computed exactly at
    t_k from E_i(t_k), since E' = (A - GC) E needs no neighbour (see `agent.rules_local`).

    t_{k+1} = t_k + min(T1, T_local); attributed to (55) if T1 <= T_local, else "14L".
    """

    name = "st-local"
    mode = "scheduled"
    conditions = (trg.COND_55, COND_14L)

    def __init__(self, cfg: AgentConfig) -> None:
        super().__init__(cfg)
        self.norms = trg.StNorms(cfg.norm_A, cfg.norm_AGC, cfg.norm_aBBP, cfg.norm_G)
        self.crossing = crossing_for(cfg)

    def next_instant(self, ctx: EventContext) -> Decision:
        cfg = self.cfg
        phi1, _, T1 = _phi1_T1(cfg, self.norms, ctx)
        # Nothing beyond the horizon matters; T1 caps the scan (the event comes at T1 anyway).
        cap = min(T1, (cfg.horizon_ns - ctx.t_ns) / 1e9)
        s = self.crossing.first(ctx.E, ctx.eps, local_threshold(ctx.p, cfg.mu_e, cfg.mu_E), cap)
        T_local = math.inf if s is None else s
        if T1 <= T_local:
            return Decision(T1, trg.COND_55, {"T1": T1, "T_local": T_local, "phi1": phi1})
        return Decision(T_local, COND_14L, {"T1": T1, "T_local": T_local, "phi1": phi1})
