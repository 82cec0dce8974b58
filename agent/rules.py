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

from dataclasses import dataclass, field
from typing import Callable, ClassVar

import numpy as np

from . import triggering as trg
from .config import AgentConfig
from .errors import AgentError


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


RULES: dict[str, type[Rule]] = {}


def register(cls: type[Rule]) -> type[Rule]:
    """Class decorator: make a rule available by its ``name`` (scenario ``strategy`` / ``--strategy``)."""
    if cls.mode not in ("scheduled", "monitored"):
        raise AgentError(f"rule {cls.__name__}.mode = {cls.mode!r}; expected 'scheduled' or 'monitored'")
    RULES[cls.name] = cls
    return cls


def get_rule(name: str) -> type[Rule]:
    try:
        return RULES[name]
    except KeyError:
        raise AgentError(f"unknown triggering rule {name!r}; expected one of {sorted(RULES)}") from None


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
        phi1 = trg.phi_1(ctx.p, ctx.eps, ((w, p_j, e_j) for _, w, p_j, e_j in ctx.neighbours),
                         cfg.kappa, self.norms)
        n_p = trg.norm(ctx.p)
        T1 = trg.st_T1(n_p, phi1, cfg.mu_e, cfg.norm_A)
        T2 = trg.st_T2(n_p, trg.norm(ctx.eps), cfg.mu_e, cfg.mu_E, cfg.norm_AGC)
        s = trg.st_schedule(T1, T2)
        return Decision(s.dt, s.condition, {"T1": T1, "T2": T2, "phi1": phi1})


RuleFactory = Callable[[AgentConfig], Rule]
