"""Section (d), ``et``: what the event-triggered baseline costs per monitoring check.

The paper scenario under ET over Zenoh and in-process at a short horizon: at every monitoring
check every agent publishes its estimate to its neighbours and evaluates its triggering
conditions, so the loop time over the checks (and over the agents) is the cost of the ET
baseline's periodic monitoring, which the self-triggered rules exist to avoid.
"""

from __future__ import annotations

from typing import Any

from .common import Context, stat_of
from .paper_st import TRANSPORTS
from .runs import rates, timed_run


def measure(ctx: Context) -> dict[str, Any]:
    """Section (d) over both transports."""
    from ..scenario import load_scenario

    He = ctx.cfg["et_horizon_s"]
    sc = load_scenario("paper", horizon=He)
    dz = ctx.paper_design()
    checks = int(round(He / sc.monitor_period))
    n = sc.n_agents
    et: dict[str, Any] = {"scenario": "paper", "horizon_s": He, "monitor_period_s": sc.monitor_period,
                          "checks": checks, "agents": n}
    for transport in TRANSPORTS:
        runs = ctx.repeated(f"[d] paper ET over {transport}, horizon {He:g} s",
                            lambda: timed_run(sc, dz, "et", transport, ctx.tmp))
        r = rates(runs)
        et[transport] = {
            "triggers": r["triggers"], "messages": r["messages"], "wall_s": r["wall_s"], "loop_s": r["loop_s"],
            "us_per_check": stat_of(runs, lambda x: 1e6 * x["loop_s"] / checks),
            "us_per_agent_check": stat_of(runs, lambda x: 1e6 * x["loop_s"] / checks / n),
            "messages_per_s": r["messages_per_s"],
        }
    return et
