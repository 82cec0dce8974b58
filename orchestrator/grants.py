"""How a scheduled rule's instants are granted to the agents, without a network.

Sequentially (`sequential_loop`): one instant at a time, in time order; the agents due at that
instant are granted together (the same-instant rule: they first sample, then schedule with the
p_j of their neighbours that sampled too).

In conservative parallel rounds (`parallel_loop`, the default): a round grants at once every
agent i whose pending instant t_i comes no later than those of all its neighbours, and whose
neighbours due at t_i are granted too. Such events cannot change one another's results: an
event of agent i reads the states of its neighbours at t_i, and no neighbour has an event
before t_i that is still to run; two neighbours are in one round only at one instant, where the
same-instant rule orders them as it does sequentially. Chandy and Misra's conservative
synchronisation keeps the same safety condition; ns-3's distributed scheduler grants windows
on the same grounds. The events and every record are those of the sequential order (the
recorder writes them in log-time order); only the number of hand-offs, and the wall time, change.
"""

from __future__ import annotations

from typing import Callable

from agent import wire

from .clock import Clock
from .errors import RunError
from .swarm import Swarm

Nbrs = dict[int, tuple[tuple[int, float], ...]]

__all__ = ["grant_round", "parallel_batch", "parallel_loop", "sequential_loop"]


def grant_round(swarm: Swarm, due: dict[int, int], cot: dict[int, list[int]],
                what: str) -> dict[int, wire.Report]:
    """Grant each agent i of ``due`` its instant ``due[i]``; ``cot[i]``: its neighbours due at
    the same instant (they sample first, then all of them schedule). Returns each agent's
    report, its two parts joined, with its next instant checked to be later."""
    reports = swarm.command({i: wire.Grant(swarm.run, t, cot[i]).encode() for i, t in due.items()},
                            f"Grant {what}")
    second = {i: wire.Schedule(swarm.run, due[i], cot[i]).encode() for i in due if cot[i]}
    if second:
        later = swarm.command(second, f"Schedule {what}")
        for i, r in later.items():  # each agent's two reports, in order
            a = reports[i]
            reports[i] = wire.Report(a.run, a.agent, None, -1, r.next_ns, a.events + r.events,
                                     a.messages + r.messages, a.telemetry + r.telemetry)
    for i, t in due.items():
        if reports[i].next_ns <= t:
            raise RunError(f"agent {i} asked for t = {reports[i].next_ns} ns at t = {t} ns; "
                           f"expected a later instant", agent=i)
    return reports


def sequential_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable) -> int:
    """Grant each agent its instants in (time, agent id) order, one instant per round.
    Returns the number of rounds."""
    for i in sorted(nbrs):
        clock.schedule(0, i)
    rounds = 0
    while clock.pending():
        t, due = clock.pop_due()
        rounds += 1
        batch = sorted(due)
        cot = {i: [j for j, _ in nbrs[i] if j in due] for i in batch}
        reports = grant_round(swarm, dict.fromkeys(batch, t), cot, f"at t = {t} ns")
        absorb(reports)
        for i in batch:
            clock.schedule(reports[i].next_ns, i)
    return rounds


def parallel_batch(pending: dict[int, int], adj: dict[int, tuple[int, ...]],
                   horizon_ns: int) -> list[int]:
    """The agents a conservative round grants: i with t_i = ``pending[i]`` before the horizon,
    no neighbour pending before t_i, and every neighbour pending at t_i in the round too.
    In agent-id order; never empty while an instant is pending (the earliest ones qualify)."""
    ok = {i for i, t in pending.items()
          if t < horizon_ns and all(pending[j] >= t for j in adj[i])}
    changed = True
    while changed:  # a same-instant neighbour left out takes its neighbours at that instant along
        changed = False
        for i in list(ok):
            t = pending[i]
            if any(pending[j] == t and j not in ok for j in adj[i]):
                ok.discard(i)
                changed = True
    return sorted(ok)


def parallel_loop(swarm: Swarm, clock: Clock, nbrs: Nbrs, absorb: Callable) -> int:
    """Grant in conservative parallel rounds (`parallel_batch`) until every agent's next
    instant is at or past the horizon. Returns the number of rounds."""
    adj = {i: tuple(j for j, _ in nbrs[i]) for i in nbrs}
    pending = dict.fromkeys(sorted(nbrs), 0)
    horizon = clock.horizon_ns
    rounds = 0
    while True:
        batch = parallel_batch(pending, adj, horizon)
        if not batch:
            return rounds
        rounds += 1
        due = {i: pending[i] for i in batch}
        cot = {i: [j for j in adj[i] if j in due and due[j] == due[i]] for i in batch}
        lo, hi = min(due.values()), max(due.values())
        what = f"at t = {lo} ns" if lo == hi else f"of a round at t = {lo}..{hi} ns"
        reports = grant_round(swarm, due, cot, what)
        absorb(reports)
        for i in batch:
            pending[i] = reports[i].next_ns
        clock.advance(min(pending.values()))
