"""The loop of a predictive rule (`agent.rules.predict`): pushes, control events and plans.

Each agent plans its next instant from what it holds; at an instant the clock hands over the
agents due then and the pushes that arrive then. Within the instant (docs/paper.md, "Same
instant", for the rule's reading): the agents take the pushes that arrive and push if their push
condition holds, until no push arrives at that instant any more (pushes first); then those whose
inputs changed have a control event if (13) or (14) holds, and may push with it (then pushes
again); and every agent that took part plans its next instant. A push travels on its links as a
publication does (`orchestrator.network.Network` under a network: delayed, lost), and reaches
its receivers at its arrival.
"""

from __future__ import annotations

from typing import Callable

from agent import wire
from agent.records import KIND_PUSH, MessageRecord

from .clock import Clock
from .errors import RunError
from .network import Network
from .swarm import Swarm

Nbrs = dict[int, tuple[tuple[int, float], ...]]

#: Rounds of pushes and control events within one instant before the run is failed (each agent
#: has at most one control event and two pushes per instant, so this is never reached by a rule
#: that keeps to its reading).
MAX_ROUNDS = 64


def run_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable, net: Network | None) -> None:
    """Run a predictive rule from t = 0 to the horizon; ``net`` None: the ideal network."""
    run = swarm.run
    seq = dict.fromkeys(nbrs, 0)          # pushes each agent has sent
    nxt = dict.fromkeys(nbrs, 0)          # each agent's planned instant
    for i in sorted(nbrs):
        clock.schedule(0, ("due", i))

    def pushes(t: int, reps: dict[int, wire.Report], arrivals: dict[int, list[tuple[int, int]]]) -> None:
        """Annotate the push records of ``reps`` with their fate; arrivals now go to
        ``arrivals``, later ones to the clock."""
        for i in sorted(reps):
            rep = reps[i]
            if not rep.messages:
                continue
            msgs = []
            s = seq[i]
            for v in rep.messages:
                m = MessageRecord.from_wire(v)
                if m.kind != KIND_PUSH or m.sender != i or m.t_ns != t:
                    raise RunError(f"agent {i} reported a {m.kind} from {m.sender} at {m.t_ns} ns "
                                   f"in a push step at {t} ns", agent=i)
                if net is None:
                    arrival, fate = t, ""
                else:
                    tr = net.send(t, i, m.receiver, m.nbytes)
                    arrival, fate = tr.arrival_ns, tr.fate
                    m = MessageRecord(m.t_ns, i, m.receiver, m.kind, m.nbytes, arrival, fate)
                msgs.append(m.to_wire())
                if arrival == t:
                    arrivals.setdefault(m.receiver, []).append((i, s))
                elif arrival > t:
                    clock.schedule(arrival, ("arrive", m.receiver, i, s))
            seq[i] += 1
            reps[i] = wire.Report(rep.run, i, None, -1, rep.next_ns, rep.events, msgs, rep.telemetry)

    while clock.pending():
        t, items = clock.pop_due()
        arrivals: dict[int, list[tuple[int, int]]] = {}
        due: set[int] = set()
        for it in items:
            if it[0] == "due":
                if nxt[it[1]] == t:
                    due.add(it[1])
            else:
                _, i, j, s = it
                arrivals.setdefault(i, []).append((j, s))
        involved: set[int] = set()
        changed = set(due)          # agents whose inputs changed since their control check
        fired: set[int] = set()     # agents with a control event at t
        step = set(due) | set(arrivals)
        for _ in range(MAX_ROUNDS):
            while step:   # pushes first: take the arrivals, push if the condition holds
                cmds = {}
                for i in sorted(step):
                    got = sorted(arrivals.get(i, ()))
                    cmds[i] = wire.PushStep(run, t, [j for j, _ in got], [s for _, s in got]).encode()
                changed |= set(arrivals)
                involved |= step
                arrivals = {}
                reps = swarm.command(cmds, f"PushStep at t = {t} ns")
                pushes(t, reps, arrivals)
                absorb(reps)
                step = set(arrivals)
            todo = changed - fired
            changed = set()
            if not todo:
                break
            reps = swarm.command({i: wire.ControlStep(run, t).encode() for i in sorted(todo)},
                                 f"ControlStep at t = {t} ns")
            fired |= {i for i, r in reps.items() if r.events}
            pushes(t, reps, arrivals)
            absorb(reps)
            step = set(arrivals)
            if not step:
                break
        else:
            raise RunError(f"the pushes and control events at t = {t} ns did not settle in "
                           f"{MAX_ROUNDS} rounds")
        reps = swarm.command({i: wire.PlanStep(run, t).encode() for i in sorted(involved)},
                             f"PlanStep at t = {t} ns")
        for i in sorted(reps):
            n = reps[i].next_ns
            if n <= t:
                raise RunError(f"agent {i} planned t = {n} ns at t = {t} ns; expected a later "
                               f"instant", agent=i)
            nxt[i] = n
            if n < clock.horizon_ns:
                clock.schedule(n, ("due", i))
        absorb(reps)
