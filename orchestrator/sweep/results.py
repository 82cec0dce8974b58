"""What a sweep found: one `SweepRow` per cell, the `Sweep` holding them, and its JSON.

From each run the sweep takes the messages and events (the tallies), the settling times and the
final formation error D(T) (the run's figures), the wall time, and the violations of (13)
sampled on the recording grid, read back from the log's ``/agent_<i>/state`` records: a grid
sample of agent i violates (13) when ``e_norm > mu_e * p_norm``
(||p_i(t_k) - p_i(t)|| > mu_e ||p_i(t)||).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .plan import combos


def violations_13(path: str | Path, mu_e: float, n_agents: int) -> tuple[int, int]:
    """(violations, samples): grid samples of ``/agent_<i>/state`` with e_norm > mu_e * p_norm."""
    from agent.records import agent_topics

    from ..log import iter_records

    bad = total = 0
    for _topic, _t, rec in iter_records(path, topics=agent_topics(n_agents, ("state",))):
        total += 1
        if rec["e_norm"] > mu_e * rec["p_norm"]:
            bad += 1
    return bad, total


@dataclass(frozen=True)
class SweepRow:
    """One run of a sweep."""

    rule: str
    seed: int | None
    params: dict
    messages: int
    events: int
    by_condition: dict
    settling_5pct_D0: float | None
    settling_2pct_D0: float | None
    settling_5pct_peak: float | None
    D0: float | None
    D_final: float | None
    violations_13: int
    samples: int
    wall_time_s: float
    log: str
    diverged_at: float | None = None    # s: the formation diverged there and the run stopped
    delivered: int | None = None        # under a network: messages delivered, lost
    lost: int | None = None
    age_mean_s: float | None = None     # under a network: mean age of the values used
    network: str | None = None          # the run's `network_words.describe` line (None: not known)

    @classmethod
    def of_run(cls, rule: str, seed: int | None, params: dict, log: Path, result: Any,
               wall_time_s: float, violations: tuple[int, int]) -> SweepRow:
        """The row of one finished run (`simulation.RunResult`) and its (13) count
        (`violations_13`): triggers summed over the agents by condition, a diverged run's
        final error left out (its time given instead), and the network it ran under, as its
        log records it (`network_words.describe`)."""
        from ..report import network_of_log

        by_cond: dict[str, int] = {}
        for a in result.agents:
            for c, k in a["triggers"]["by_condition"].items():
                by_cond[c] = by_cond.get(c, 0) + int(k)
        st = result.settling
        tot = result.tallies["totals"]
        div = result.diverged
        bad, samples = violations
        return cls(
            rule=rule, seed=seed, params=dict(params), messages=result.total_messages,
            events=result.total_triggers, by_condition=by_cond,
            settling_5pct_D0=st.get("settling_5pct_D0"), settling_2pct_D0=st.get("settling_2pct_D0"),
            settling_5pct_peak=st.get("settling_5pct_peak"),
            D0=st.get("D0"), D_final=None if div else st.get("D_final"), violations_13=bad,
            samples=samples, wall_time_s=wall_time_s, log=str(log),
            diverged_at=div["t"] if div else None, delivered=tot.get("delivered"),
            lost=tot.get("lost"), age_mean_s=(tot.get("age_of_information") or {}).get("mean_s"),
            network=network_of_log(log))

    def to_json(self) -> dict:
        """The row as a JSON object (its fields by name)."""
        return asdict(self)


@dataclass
class Sweep:
    """A sweep's rows, in run order, and what produced them. In a campaign, ``skipped`` counts
    the cells finished by an earlier run (their rows are among ``rows``) and ``failed`` names
    each cell whose run failed this time, with what went wrong (its row is not in ``rows``)."""

    scenario: str
    horizon: float
    transport: str
    rules: list[str]
    seeds: list[int]
    params: dict[str, list[float]]
    rows: list[SweepRow] = field(default_factory=list)
    skipped: int = 0
    failed: list[tuple[str, str]] = field(default_factory=list)

    def combos(self) -> list[dict[str, float]]:
        """Every combination of the swept values, in the order the cells run them."""
        return combos(self.params)

    def summary(self) -> list[dict]:
        """Per (parameters, rule): sums over the seeds, and the saving of messages against ``st``
        (or the first rule) with the same parameters."""
        out = []
        for combo in self.combos():
            groups = {}
            for rule in self.rules:
                rs = [r for r in self.rows if r.rule == rule and r.params == combo]
                if not rs:
                    continue
                settle = [r.settling_5pct_D0 for r in rs]
                groups[rule] = {
                    "rule": rule, "params": combo, "runs": len(rs),
                    "messages": sum(r.messages for r in rs), "events": sum(r.events for r in rs),
                    "violations_13": sum(r.violations_13 for r in rs),
                    "settling_5pct_D0": settle,
                    "D_final_max": max((r.D_final for r in rs if r.D_final is not None), default=None),
                    "diverged": sum(r.diverged_at is not None for r in rs),
                    "wall_time_s": sum(r.wall_time_s for r in rs),
                }
            ref = "st" if "st" in groups else (next(iter(groups)) if groups else None)
            for rule, g in groups.items():
                base = groups[ref]["messages"] if ref else 0
                g["reference"] = ref
                g["message_saving_vs_reference"] = (1 - g["messages"] / base) if base else None
                out.append(g)
        return out

    def to_json(self) -> dict:
        """The sweep as one JSON object: what produced it, every run, and the sums."""
        out = {"scenario": self.scenario, "horizon": self.horizon, "transport": self.transport,
               "rules": self.rules, "seeds": self.seeds, "params": self.params,
               "runs": [r.to_json() for r in self.rows], "summary": self.summary()}
        if self.skipped:
            out["skipped"] = self.skipped
        if self.failed:
            out["failed"] = [{"cell": c, "error": e} for c, e in self.failed]
        return out


def to_json_text(sw: Sweep) -> str:
    """`Sweep.to_json` as indented text (what ``sweep --json`` prints)."""
    return json.dumps(sw.to_json(), indent=2)
