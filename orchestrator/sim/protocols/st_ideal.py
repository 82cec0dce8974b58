"""The paper's self-triggered rule on ideal links (Theorem 3, rule (49)).

At its instant t_k an agent is granted (`wire.Grant`): it queries its neighbours for their state
at t_k, updates its control and asks for its next instant t_{k+1} = t_k + min(T1 (56), T2 (59)).
Neighbours due at the same instant sample together first, then plan together (`wire.Schedule`),
each with the p_j its neighbours have just sampled (docs/paper.md, "Same instant"): their grants
are one group of the SAMPLE phase, their schedules one of the PLANNING phase.
"""

from __future__ import annotations

from agent import wire

from ..environment import Environment
from ..events import Event, Phase, Planning, Sample
from ..release import Footprint, union


class SelfTriggeredIdeal:
    """Handlers of a scheduled rule on ideal links."""

    def __init__(self, adj: dict[int, tuple[int, ...]]) -> None:
        self.fp = {i: Footprint(frozenset((i,)), frozenset(adj[i])) for i in adj}
        self.adj = adj

    def start(self, env: Environment) -> None:
        for i in env.agents:
            env.schedule(0, Sample(i))

    def footprint(self, event: Event) -> Footprint:
        return self.fp[event.agent]

    def handle(self, env: Environment, t: int, phase: Phase, events: list[Event]) -> None:
        if len(events) == 1 and phase == Phase.SAMPLE:   # alone at its instant: no Schedule
            i = events[0].agent

            def alone(reports: dict[int, wire.Report]) -> None:
                rep = reports[i]
                env.record_report(i, rep)
                env.schedule(env.later_instant(i, t, rep.next_ns), Sample(i))

            env.command({i: wire.Grant(env.run_id, t, [])}, f"Grant of agent {i} at t = {t} ns",
                        alone, self.fp[i])
            return
        due = sorted(ev.agent for ev in events)
        fp = union(self.fp[i] for i in due)
        group = set(due)
        cot = {i: [j for j in self.adj[i] if j in group] for i in due}
        if phase == Phase.SAMPLE:

            def granted(reports: dict[int, wire.Report]) -> None:
                for i, rep in reports.items():
                    env.record_report(i, rep)
                    if cot[i]:
                        env.schedule(t, Planning(i))
                    else:
                        env.schedule(env.later_instant(i, t, rep.next_ns), Sample(i))

            env.command({i: wire.Grant(env.run_id, t, cot[i]) for i in due},
                        _what("Grant", t, due), granted, fp)
        else:  # PLANNING: the same-instant neighbours, after every one of them sampled

            def scheduled(reports: dict[int, wire.Report]) -> None:
                for i, rep in reports.items():
                    env.record_report(i, rep)
                    env.schedule(env.later_instant(i, t, rep.next_ns), Sample(i))

            env.command({i: wire.Schedule(env.run_id, t, cot[i]) for i in due},
                        _what("Schedule", t, due), scheduled, fp)


def _what(kind: str, t: int, agents: list[int]) -> str:
    return f"{kind} at t = {t} ns" if len(agents) > 1 else f"{kind} of agent {agents[0]} at t = {t} ns"
