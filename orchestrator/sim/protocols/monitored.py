"""A monitored (event-triggered) rule: triggers (13) and (14) checked at every monitoring check.

The agents run the checks of a window on their own (`wire.Window`): at each check every agent
publishes its estimate to its neighbours and evaluates its triggers, so the orchestrator hands
over one window at a time, not one check. Through a network (docs/network.md, "ET (push)") each
publication goes on its link when it is sent (`Links.send`, in the order of the checks), and each
check uses, per neighbour, the newest publication that has arrived by then (`wire.NetWindow`
names it; an older one arriving later is ignored); the agents' publications are checked against
the links' records, which are the ones recorded.
"""

from __future__ import annotations

import math

from agent import wire
from agent.records import KIND_PUBLICATION, MessageRecord
from agent.units import NS

from ..environment import Environment
from ..events import Checks, Event, Phase
from ..links import Mailbox, match_sent_wire
from ..release import Footprint


class Monitored:
    """Handlers of a monitored rule: windows of ``window_s`` of checks every ``period_ns``."""

    def __init__(self, adj: dict[int, tuple[int, ...]], period_ns: int, window_s: float,
                 n: int) -> None:
        self.adj = adj
        self.period_ns = period_ns
        self.per = max(1, int(math.floor(window_s * NS / period_ns)))
        self.n = n
        self.everyone = Footprint(frozenset(adj))
        self.mailbox = Mailbox((i, j) for i in adj for j in adj[i])   # under a network

    def start(self, env: Environment) -> None:
        env.schedule(0, Checks(0, self._end(env, 0)))

    def footprint(self, event: Event) -> Footprint:
        return self.everyone

    def _end(self, env: Environment, t0: int) -> int:
        return min(env.horizon_ns, t0 + self.per * self.period_ns)

    def handle(self, env: Environment, t0: int, phase: Phase, events: list[Event]) -> None:
        (ev,) = events
        t1 = ev.until_ns   # type: ignore[attr-defined]
        what = f"Window [{t0}, {t1}) ns"
        if env.links.ideal:
            cmds = {i: wire.Window(env.run_id, t0, t1).encode() for i in env.agents}

            def checked(reports: dict[int, wire.Report]) -> None:
                for i, rep in reports.items():
                    env.record_report(i, rep)
        else:
            cmds, sent = self._through_links(env, t0, t1)

            def checked(reports: dict[int, wire.Report]) -> None:
                for i, rep in reports.items():
                    env.record_report(i, rep, match_sent_wire(i, rep.messages, sent[i],
                                                              f"the window [{t0}, {t1}) ns"))
        if t1 < env.horizon_ns:
            env.schedule(t1, Checks(0, self._end(env, t1)))
        env.command(cmds, what, checked, self.everyone)

    def _through_links(self, env: Environment, t0: int, t1: int):
        """The window's commands, with the publication each check uses, and the links' records
        of every publication sent in it, by sender."""
        agents, adj, period = env.agents, self.adj, self.period_ns
        first = -(-t0 // period) * period
        use: dict[int, list[int]] = {i: [] for i in agents}
        sent: dict[int, list[MessageRecord]] = {i: [] for i in agents}
        send_all, run, n = env.links.send_all, env.run_id, self.n
        post, newest = self.mailbox.post_all, self.mailbox.newest_all
        kind = KIND_PUBLICATION
        for t in range(first, min(t1, env.horizon_ns), period):
            for j in agents:
                nbytes = wire.estimate_size(run, t, j, n)
                ms = send_all(t, j, adj[j], kind, nbytes)
                sent[j] += ms
                post(ms)
            for i in agents:
                use[i] += newest(i, adj[i], t)
        cmds = {i: wire.NetWindow(run, t0, t1, use[i]).encode() for i in agents}
        return cmds, sent
