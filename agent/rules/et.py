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
        cfg = self.cfg
        reading = cfg.reading_14
        if reading != "stale" and reading != "literal":   # et_check names the problem
            trg.et_check(ctx.p_now, ctx.p_held, ctx.eps_now, ctx.eps_at_event, cfg.mu_e, cfg.mu_E,
                         reading)
        # `trg.et_check`'s norms and comparisons, in its order, without its verdict object
        p_now, norm = ctx.p_now, trg.norm
        n_e = norm(ctx.p_held - p_now)
        n_p = norm(p_now)
        n_w = norm(ctx.eps_now - ctx.eps_at_event if reading == "stale" else ctx.eps_now)
        if n_e > 0.0 and n_e >= cfg.mu_e * n_p:
            condition: str | None = trg.COND_13
        elif n_w > 0.0 and n_w >= cfg.mu_E * n_p:
            condition = trg.COND_14
        else:
            condition = None
        return Verdict(condition, n_e, {"eps_watched": n_w})
