"""A predictive rule (`agent.rules.predict`): pushes, control events and plans.

Each agent plans its next instant from what it holds (`wire.PlanStep`). At an instant, the agents
whose planned instant it is, and those that pushes reach, take their pushes and push if their
push condition holds (`wire.PushStep`, phase PUSH); pushes that arrive at this same instant are
taken in a further push step. Then every agent whose inputs changed, and that has not had one yet
at this instant, has a control event if (13) or (14) holds (`wire.ControlStep`, phase CONTROL),
and may push with it (its pushes arriving now open a further micro-step of the instant). Last,
every agent that took part plans its next instant (phase PLANNING). A push travels on its links
as a publication does (`Links.send`: delayed or lost under a network), and reaches its receivers
at its arrival.
"""

from __future__ import annotations

from agent import wire
from agent.records import KIND_PUSH, MessageRecord

from ...errors import RunError
from ..environment import Environment
from ..events import Control, Due, Event, Phase, Planning, PushArrival
from ..links import arrival_of
from ..release import Footprint


class Predictive:
    """Handlers of a predictive rule."""

    def __init__(self, adj: dict[int, tuple[int, ...]]) -> None:
        self.adj = adj
        self.seq = dict.fromkeys(adj, 0)        # pushes each agent has sent
        self.planned = dict.fromkeys(adj, 0)    # each agent's planned instant
        self.fired: dict[int, int] = {}         # agent -> the instant of its last control event
        self.to_control: set[int] = set()       # agents with a Control event pending
        self.to_plan: dict[int, int] = {}       # agent -> the instant it plans at next
        # A push reaches the neighbours at once (ideal links) and may set off their control
        # events and pushes at that same instant, and theirs: within one instant the work of
        # one agent can reach every agent. With no lookahead, every event writes every agent,
        # so the release runs this protocol one group at a time, whatever its policy.
        self.everyone = Footprint(frozenset(adj))

    def start(self, env: Environment) -> None:
        for i in env.agents:
            env.schedule(0, Due(i))

    def footprint(self, event: Event) -> Footprint:
        return self.everyone

    def handle(self, env: Environment, t: int, phase: Phase, events: list[Event]) -> None:
        if phase == Phase.PUSH:
            self._push_step(env, t, events)
        elif phase == Phase.CONTROL:
            self._control_step(env, t, sorted(ev.agent for ev in events))
        else:
            self._plan_step(env, t, sorted(ev.agent for ev in events))

    def _push_step(self, env: Environment, t: int, events: list[Event]) -> None:
        step: dict[int, list[tuple[int, int]]] = {}
        for ev in events:
            if type(ev) is Due:
                if self.planned[ev.agent] == t:     # else: planned again since
                    step.setdefault(ev.agent, [])
            else:
                step.setdefault(ev.agent, []).append((ev.sender, ev.seq))   # type: ignore[attr-defined]
        if not step:
            return
        for i in step:   # their inputs changed; they plan at the end of the instant
            if i not in self.to_control and self.fired.get(i) != t:
                self.to_control.add(i)
                env.schedule(t, Control(i))
            if self.to_plan.get(i) != t:
                self.to_plan[i] = t
                env.schedule(t, Planning(i))
        cmds = {}
        for i in sorted(step):
            got = sorted(step[i])
            cmds[i] = wire.PushStep(env.run_id, t, [j for j, _ in got], [s for _, s in got]).encode()
        env.command(cmds, f"PushStep at t = {t} ns", lambda reps: self._pushed(env, t, reps),
                    self.everyone)

    def _control_step(self, env: Environment, t: int, agents: list[int]) -> None:
        self.to_control.difference_update(agents)
        todo = [i for i in agents if self.fired.get(i) != t]
        if not todo:
            return

        def controlled(reports: dict[int, wire.Report]) -> None:
            for i, r in reports.items():
                if r.events:
                    self.fired[i] = t
            self._pushed(env, t, reports)

        env.command({i: wire.ControlStep(env.run_id, t).encode() for i in todo},
                    f"ControlStep at t = {t} ns", controlled, self.everyone)

    def _plan_step(self, env: Environment, t: int, agents: list[int]) -> None:
        def planned(reports: dict[int, wire.Report]) -> None:
            for i, rep in reports.items():
                n = env.later_instant(i, t, rep.next_ns)
                self.planned[i] = n
                if n < env.horizon_ns:
                    env.schedule(n, Due(i))
                env.record_report(i, rep)

        env.command({i: wire.PlanStep(env.run_id, t).encode() for i in agents},
                    f"PlanStep at t = {t} ns", planned, self.everyone)

    def _pushed(self, env: Environment, t: int, reports: dict[int, wire.Report]) -> None:
        """Put the pushes of ``reports`` on their links; those arriving now are taken in a
        further push step of this instant, later ones at their arrival."""
        for i, rep in reports.items():
            if not rep.messages:
                env.record_report(i, rep)
                continue
            s = self.seq[i]
            msgs = []
            for v in rep.messages:
                m = MessageRecord.from_wire(v)
                if m.kind != KIND_PUSH or m.sender != i or m.t_ns != t:
                    raise RunError(f"agent {i} reported a {m.kind} from {m.sender} at {m.t_ns} ns "
                                   f"in a push step at {t} ns", agent=i)
                if not env.links.ideal:
                    m = env.links.send(t, i, m.receiver, m.kind, m.nbytes)
                msgs.append(m)
                if (a := arrival_of(m)) >= t:
                    env.schedule(a, PushArrival(m.receiver, i, s))
            self.seq[i] += 1
            env.record_report(i, rep, msgs)
