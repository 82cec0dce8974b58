"""The rule ``et``: the paper's event-triggered baseline (Theorem 1), (13) or (14) at every check.

Its thresholds mu_e, mu_E and the reading of (14) come from the scenario's ``[thresholds]`` and
``[run]`` tables (through `AgentConfig`); it has no rule parameters.
"""

from __future__ import annotations

from .. import triggering as trg
from . import CheckContext, Rule, Verdict, register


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
