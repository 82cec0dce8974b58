"""The limits a scenario is validated against, and the defaults of its [run] table (what
`orchestrator.scenario_tables` and its table readers check)."""

from __future__ import annotations

from typing import Any

__all__ = [
    "BOTH", "CLOCK_RESOLUTION", "CLOCK_NOTE", "MAX_AGENTS", "MAX_HORIZON", "ONE_AGENT", "READINGS_14",
    "RUN_ALIASES", "RUN_DEFAULTS", "THRESHOLDS", "X0_HIGH", "X0_LOW", "run_rules",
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
#: How a period below CLOCK_RESOLUTION is explained.
CLOCK_NOTE = "(the virtual clock counts ns)"


def run_rules(rule: str) -> list[str]:
    """The rules a run of ``rule`` runs: ["et", "st"] for "both", else [rule]."""
    return list(BOTH) if rule == "both" else [rule]

