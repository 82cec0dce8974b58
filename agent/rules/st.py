"""The rule ``st``: the paper's self-triggered rule (49) (Theorem 3), and what ``st-local`` shares.

Its thresholds come from the scenario's ``[thresholds]`` table (through `AgentConfig`). Its one
rule parameter, ``min_interval`` (`MIN_INTERVAL`, shared with ``st-local``), is time
regularisation as in Dolk, Borgers and Heemels (output-based event-triggered control with
guaranteed L-infinity gain and improved and decentralized event-triggering, IEEE TAC 2017): the
next instant is max(t_k + min_interval, the one the rule computed), so that an agent at consensus
(p_i = 0 gives T1 (56) = 0) cannot fire faster than that.
"""

from __future__ import annotations

import math

from .. import triggering as trg
from ..config import AgentConfig
from . import Decision, EventContext, Param, Rule, register

#: Time regularisation of the self-triggered rules (this module's docstring); 0 is off.
MIN_INTERVAL = Param("min_interval", 0.0, float, lo=0.0, hi=1e4,
                     doc="time regularisation in seconds: the next instant is at least this long "
                         "after the event (0: off)")


def regularised(d: Decision, min_interval: float) -> Decision:
    """``d`` with its next instant at least ``min_interval`` s away: max(t_k + min_interval,
    t_k + d.dt). The regularised dt is a whole number of ns plus half a ns, so that the
    agent's floor to ns lands on t_k + min_interval exactly."""
    if min_interval <= 0 or d.dt >= min_interval:
        return d
    return Decision((round(min_interval * 1e9) + 0.5) / 1e9, d.condition, d.details)


def st_norms(cfg: AgentConfig) -> trg.StNorms:
    """The matrix norms of Phi_1 (49) and T2 (59), from the design."""
    return trg.StNorms(cfg.norm_A, cfg.norm_AGC, cfg.norm_aBBP, cfg.norm_G)


def phi1_T1(cfg: AgentConfig, norms: trg.StNorms, ctx: EventContext) -> tuple[float, float, float]:
    """(Phi_1 (49) with clamp (50), ||p_i||, T1 (56)) at an event: what both self-triggered rules use."""
    return phi1_T1_clamped(cfg, norms, ctx)[:3]


def phi1_T1_clamped(cfg: AgentConfig, norms: trg.StNorms,
                    ctx: EventContext) -> tuple[float, float, float, int]:
    """`phi1_T1` and `clamped`, the norms of the p_j taken once for both."""
    n_p = trg.norm(ctx.p) if ctx.p_norm is None else ctx.p_norm
    sqrt = math.sqrt   # trg.norm of an array, inlined
    nj = [sqrt(p_j.dot(p_j)) for _, _, p_j, _ in ctx.neighbours]
    phi1 = trg.phi_1(ctx.p, ctx.eps, [(w, p_j, e_j) for _, w, p_j, e_j in ctx.neighbours],
                     cfg.kappa, norms, norm_p=n_p, norms_j=nj)
    limit = cfg.kappa * n_p
    return (phi1, n_p, trg.st_T1(n_p, phi1, cfg.mu_e, cfg.norm_A),
            sum(1 for n_j in nj if n_j >= limit and n_j > 0.0))


def clamped(cfg: AgentConfig, n_p: float, ctx: EventContext) -> int:
    """How many neighbours' p_j the clamp (50) shortens in Phi_1: ||p_j|| >= kappa ||p_i||
    (and p_j != 0), as `triggering.phi_1` applies it."""
    limit = cfg.kappa * n_p
    return sum(1 for _, _, p_j, _ in ctx.neighbours if (n_j := trg.norm(p_j)) >= limit and n_j > 0.0)


@register
class SelfTriggered(Rule):
    """The paper's self-triggered rule (49): t_{k+1} = t_k + min(T1 (56), T2 (59)), clamp (50)."""

    name = "st"
    mode = "scheduled"
    conditions = (trg.COND_55, trg.COND_58)
    params = (MIN_INTERVAL,)

    def __init__(self, cfg: AgentConfig) -> None:
        super().__init__(cfg)
        self.norms = st_norms(cfg)
        self.min_interval = float(self.rule_params["min_interval"])

    def next_instant(self, ctx: EventContext) -> Decision:
        cfg = self.cfg
        phi1, n_p, T1, n_clamped = phi1_T1_clamped(cfg, self.norms, ctx)
        n_eps = trg.norm(ctx.eps) if ctx.eps_norm is None else ctx.eps_norm
        T2 = trg.st_T2(n_p, n_eps, cfg.mu_e, cfg.mu_E, cfg.norm_AGC)
        s = trg.st_schedule(T1, T2)
        return regularised(Decision(s.dt, s.condition, {"T1": T1, "T2": T2, "phi1": phi1,
                                                        "clamped": n_clamped}),
                           self.min_interval)
