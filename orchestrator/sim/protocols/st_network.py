"""A scheduled (self-triggered) rule through a network (docs/network.md, "ST (pull)").

At its instant t_k agent i sends a query to each neighbour j; the query reaches j at t_k + d_ij
(unless lost) and j answers with its state at that instant (`wire.Fetch`, run by i, reads j); the
reply reaches i at its arrival. Agent i applies its new control (`wire.Apply`) when its last reply
arrives, or at t_k + ``timeout_ns`` when one is missing, with the newest reply it holds of each
neighbour (re-sending the missing queries first, up to ``retries`` times). Within one instant:
samples, deliveries, arrivals, timeouts, applications (`Phase`): an answer reports the state its
agent holds before any application at that same instant.

A reply's vectors have fixed lengths, so its size, and so its fate on its link, is known before
its agent makes it: the records of queries and replies are the links' (`Links.send`), made when
they are sent; the agents' Fetch reports are checked against them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agent import wire
from agent.core import fetch_rounds
from agent.records import KIND_QUERY, KIND_REPLY, MessageRecord

from ...errors import RunError
from ..environment import Environment
from ..events import Application, Arrival, Delivery, Event, Phase, Sample, Timeout
from ..links import arrival_of, match_sent_wire
from ..release import Footprint, union


@dataclass
class _Round:
    """One event of an agent, from its instant t_k to its application."""

    rid: int
    t_k: int
    waiting: set[int]
    attempt: int = 0
    done: bool = False


@dataclass
class SelfTriggeredNetwork:
    """Handlers of a scheduled rule through the links of ``env``."""

    adj: dict[int, tuple[int, ...]]
    timeout_ns: int
    retries: int
    n: int        # the state's length (a reply's x_hat and p)
    q: int        # the output's length (a reply's eps)
    rounds: dict[int, _Round] = field(default_factory=dict)
    held: dict[int, dict[int, int]] = field(default_factory=dict)   # i -> j -> answered at, newest
    _rid: int = 0

    def __post_init__(self) -> None:
        self.wide = {i: Footprint(frozenset((i,)), frozenset(self.adj[i])) for i in self.adj}
        self.held = {i: {} for i in self.adj}

    def start(self, env: Environment) -> None:
        for i in env.agents:
            env.schedule(0, Sample(i))

    def footprint(self, event: Event) -> Footprint:
        # every event of agent i writes i and reads its neighbours: a delivery reads its target,
        # an arrival leads to an application, which leads to queries on every link of i
        return self.wide[event.agent]

    def handle(self, env: Environment, t: int, phase: Phase, events: list[Event]) -> None:
        if phase == Phase.SAMPLE:
            for ev in events:
                i = ev.agent
                self._rid += 1
                self.rounds[i] = _Round(self._rid, t, set(self.adj[i]))
                env.record(i, messages=self._send_queries(env, i, self.adj[i], t, False))
        elif phase == Phase.DELIVERY:
            self._deliver(env, t, events)
        elif phase == Phase.ARRIVAL:
            for ev in events:
                i, j = ev.agent, ev.sender
                if ev.answered_ns > self.held[i].get(j, -1):
                    self.held[i][j] = ev.answered_ns
                r = self.rounds.get(i)
                if r is not None and r.rid == ev.round_id and not r.done and j in r.waiting:
                    r.waiting.discard(j)
                    if not r.waiting:
                        r.done = True
                        env.schedule(t, Application(i))
        elif phase == Phase.TIMEOUT:
            for ev in events:
                i = ev.agent
                r = self.rounds.get(i)
                if r is None or r.rid != ev.round_id or r.done or r.attempt != ev.attempt:
                    continue
                if r.attempt < self.retries:
                    r.attempt += 1
                    env.record(i, messages=self._send_queries(env, i, r.waiting, t, True))
                else:
                    r.done = True
                    env.schedule(t, Application(i))
        else:  # APPLICATION
            self._apply(env, t, sorted(ev.agent for ev in events))

    def _send_queries(self, env: Environment, i: int, targets, t: int,
                      resent: bool) -> list[MessageRecord]:
        r = self.rounds[i]
        recs = []
        for j in sorted(targets):
            nbytes = wire.query_size(env.run_id, t, i, j)
            m = env.links.send(t, i, j, KIND_QUERY, nbytes, resent)
            recs.append(m)
            if (a := arrival_of(m)) >= 0:
                env.schedule(a, Delivery(i, j, t, r.rid))
        env.schedule(t + self.timeout_ns, Timeout(i, r.rid, r.attempt))
        return recs

    def _deliver(self, env: Environment, t: int, events: list[Event]) -> None:
        fetch: dict[int, list[Delivery]] = {}
        for ev in events:
            fetch.setdefault(ev.agent, []).append(ev)   # type: ignore[arg-type]
        cmds, sent = {}, {}
        for i in sorted(fetch):
            f = fetch[i]
            rids = {d.target: d.round_id for d in f}
            targets = [d.target for d in f]
            stamps = [d.sent_ns for d in f]
            cmds[i] = wire.Fetch(env.run_id, t, targets, stamps).encode()
            msgs = []
            for j in (j for once in fetch_rounds(targets, stamps) for j in once):   # as i makes them
                nbytes = wire.reply_size(env.run_id, t, j, self.n, self.q)
                m = env.links.send(t, j, i, KIND_REPLY, nbytes)
                msgs.append(m)
                if (a := arrival_of(m)) >= 0:
                    env.schedule(a, Arrival(i, j, t, rids[j]))
            sent[i] = msgs
            env.record(i, messages=msgs)

        def fetched(reports: dict[int, wire.Report]) -> None:
            for i, rep in reports.items():
                what = f"its Fetch at t = {t} ns"
                match_sent_wire(i, rep.messages, sent[i], what)
                if rep.events or rep.telemetry:
                    raise RunError(f"agent {i} reported events or samples in {what}; expected "
                                   f"only the replies it received", agent=i)

        env.command(cmds, f"Fetch at t = {t} ns", fetched, union(self.wide[i] for i in cmds))

    def _apply(self, env: Environment, t: int, agents: list[int]) -> None:
        cmds = {i: wire.Apply(env.run_id, t, self.rounds[i].t_k,
                              [self.held[i].get(j, -1) for j in self.adj[i]]).encode() for i in agents}

        def applied(reports: dict[int, wire.Report]) -> None:
            for i, rep in reports.items():
                nxt = env.later_instant(i, t, rep.next_ns)
                del self.rounds[i]
                env.schedule(nxt, Sample(i))
                env.record_report(i, rep)

        env.command(cmds, f"Apply at t = {t} ns", applied, union(self.wide[i] for i in agents))
